//! `run.mcap` from a finished `sprout sim` or `sprout run`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use sprout_common::sections::Shape;
use sprout_common::{PlantFlags, ReferencePoint, Scenario};
use sprout_ipc::msg::{ControlInput, PlantState, ReferenceWindow};
use sprout_reference::Reference;

use super::{Counts, McapRecorder, SceneSetup};
use crate::launcher::Recording;
use crate::sim::SimResult;

/// The scene's fixed part from a scenario.
pub fn setup(scenario: &Scenario) -> SceneSetup {
    SceneSetup {
        layout: scenario.layout(),
        obstacles: scenario.obstacles.clone(),
        tip_radius: scenario.tip_radius,
    }
}

/// `dir/run.mcap` of an in-process run: per sample k a state (seq k + 1),
/// and per step the window the controller saw, its plan (when `plans`
/// holds one per step) and its input (seq k + 1, answering state k + 1).
/// Stamps are the sample times (there is no wire).
pub fn write_sim(
    dir: &Path,
    scenario: &Scenario,
    run: &SimResult,
    plans: Option<&[Vec<Shape>]>,
) -> Result<(PathBuf, Counts)> {
    let mut rec = McapRecorder::create(
        &dir.join("run.mcap"),
        setup(scenario),
        plans.is_some(),
        &[
            ("source", "sprout sim".into()),
            ("scenario", scenario.name.clone()),
            ("controller", run.controller.into()),
        ],
    )?;
    let reference = Reference::from_spec(&scenario.reference);
    let mut points = vec![ReferencePoint::default(); scenario.controller.horizon];
    let mut u_prev = Shape::zeros();
    let sections = run.layout.sections();
    for (k, s) in run.samples.iter().enumerate() {
        let seq = k as u64 + 1;
        let stamp = (s.t * 1e9).round() as u64;
        let mut flags = PlantFlags::NONE;
        if s.step.is_none() {
            flags |= PlantFlags::FINAL;
        }
        let mut state = PlantState::new(seq, s.t, sections, &s.q, &s.p, &u_prev, flags);
        state.stamp_ns = stamp;
        if k > 0 {
            state.input_seq = seq - 1;
        }
        rec.state(&state)?;
        let Some(step) = &s.step else { continue };
        reference.window_into(s.t, scenario.ts, &mut points);
        let mut window = ReferenceWindow::from_points(seq, s.t, scenario.ts, &points)?;
        window.stamp_ns = stamp;
        rec.window(&window)?;
        if let Some(plan) = plans.and_then(|p| p.get(k)) {
            rec.plan(seq, s.t, stamp, plan)?;
        }
        let mut input = ControlInput::answering(seq, &state, stamp, &step.u);
        sprout_controller::node::wire::fill_input(&mut input, step);
        input.stamp_ns = stamp;
        rec.input(&input)?;
        u_prev = step.u;
    }
    rec.finish()
}

/// `dir/run.mcap` of a `sprout run`: every recorded message, merged in
/// publication order. The predicted path is not on the wire
/// (`ControlInput` carries u and solver statistics only), so a live run's
/// recording has no `/controller/plan` and its scene no predicted path.
pub fn write_run(dir: &Path, scenario: &Scenario, rec: &Recording) -> Result<(PathBuf, Counts)> {
    let mut out = McapRecorder::create(
        &dir.join("run.mcap"),
        setup(scenario),
        false,
        &[
            ("source", "sprout run".into()),
            ("scenario", scenario.name.clone()),
            ("instance", rec.instance.clone()),
        ],
    )?;
    write_merged(&mut out, &rec.states, &rec.windows, &rec.inputs)?;
    out.finish()
}

/// Write states, windows and inputs in publication-stamp order (ties:
/// state, window, input — so an input's scene shows the state it answers).
pub fn write_merged(
    out: &mut McapRecorder,
    states: &[PlantState],
    windows: &[ReferenceWindow],
    inputs: &[ControlInput],
) -> Result<()> {
    let (mut i, mut j, mut k) = (0, 0, 0);
    loop {
        let s = states.get(i).map(|m| m.stamp_ns);
        let w = windows.get(j).map(|m| m.stamp_ns);
        let u = inputs.get(k).map(|m| m.stamp_ns);
        let min = [s, w, u].into_iter().flatten().min();
        let Some(min) = min else { break };
        if s == Some(min) {
            out.state(&states[i])?;
            i += 1;
        } else if w == Some(min) {
            out.window(&windows[j])?;
            j += 1;
        } else {
            out.input(&inputs[k])?;
            k += 1;
        }
    }
    Ok(())
}
