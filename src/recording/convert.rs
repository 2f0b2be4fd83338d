//! `run.mcap` from a finished `sprout sim` or `sprout run`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use sprout_common::sections::Shape;
use sprout_common::{PlantFlags, ReferencePoint, Scenario};
use sprout_ipc::msg::{ControlInput, GrowthPlan, PlantState, PredictedPath, ReferenceWindow};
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
/// and per step the window of the scenario's reference, the growth-planning
/// attempts of that step (`growth`, by `window_seq` = k + 1), the
/// controller's plan (when `plans` holds one per step) and its input (seq
/// k + 1, answering state k + 1). Stamps are the sample times (there is no
/// wire).
pub fn write_sim(
    dir: &Path,
    scenario: &Scenario,
    run: &SimResult,
    plans: Option<&[Vec<Shape>]>,
    growth: &[GrowthPlan],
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
        for m in growth.iter().filter(|m| m.window_seq == seq) {
            let mut m = *m;
            m.stamp_ns = stamp;
            rec.growth_plan(&m)?;
        }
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
/// publication order, each predicted path right before its input.
pub fn write_run(dir: &Path, scenario: &Scenario, rec: &Recording) -> Result<(PathBuf, Counts)> {
    let mut out = McapRecorder::create(
        &dir.join("run.mcap"),
        setup(scenario),
        true,
        &[
            ("source", "sprout run".into()),
            ("scenario", scenario.name.clone()),
            ("instance", rec.instance.clone()),
        ],
    )?;
    let messages = Messages {
        states: &rec.states,
        windows: &rec.windows,
        growth_plans: &rec.growth_plans,
        inputs: &rec.inputs,
        plans: &rec.plans,
    };
    write_merged(&mut out, &messages)?;
    out.finish()
}

/// Recorded messages of every topic, each in arrival order.
#[derive(Debug, Clone, Copy, Default)]
pub struct Messages<'a> {
    /// Plant states.
    pub states: &'a [PlantState],
    /// Reference windows.
    pub windows: &'a [ReferenceWindow],
    /// Growth-planning attempts.
    pub growth_plans: &'a [GrowthPlan],
    /// Controller inputs.
    pub inputs: &'a [ControlInput],
    /// Predicted paths.
    pub plans: &'a [PredictedPath],
}

/// Write states, windows, growth plans and inputs in publication-stamp
/// order (ties: state, window, growth plan, input — so an input's scene
/// shows the state it answers and the plan its window follows). A
/// predicted path is published right after its input (same `seq`); it is
/// written right before that input, so the input's scene shows it. Paths
/// whose input is not among `inputs` are written at the end.
pub fn write_merged(out: &mut McapRecorder, m: &Messages<'_>) -> Result<()> {
    let Messages {
        states,
        windows,
        growth_plans,
        inputs,
        plans,
    } = *m;
    let mut plan_used = vec![false; plans.len()];
    let mut next_plan = 0;
    let (mut i, mut j, mut g, mut k) = (0, 0, 0, 0);
    loop {
        let s = states.get(i).map(|m| m.stamp_ns);
        let w = windows.get(j).map(|m| m.stamp_ns);
        let p = growth_plans.get(g).map(|m| m.stamp_ns);
        let u = inputs.get(k).map(|m| m.stamp_ns);
        let min = [s, w, p, u].into_iter().flatten().min();
        let Some(min) = min else { break };
        if s == Some(min) {
            out.state(&states[i])?;
            i += 1;
        } else if w == Some(min) {
            out.window(&windows[j])?;
            j += 1;
        } else if p == Some(min) {
            out.growth_plan(&growth_plans[g])?;
            g += 1;
        } else {
            let seq = inputs[k].seq;
            // Plans come in input order (ascending seq): skip the ones
            // without an input, take the one of this input.
            while plans.get(next_plan).is_some_and(|p| p.seq < seq) {
                next_plan += 1;
            }
            if plans.get(next_plan).is_some_and(|p| p.seq == seq) {
                out.predicted_path(&plans[next_plan])?;
                plan_used[next_plan] = true;
                next_plan += 1;
            }
            out.input(&inputs[k])?;
            k += 1;
        }
    }
    for (p, used) in plans.iter().zip(plan_used) {
        if !used {
            out.predicted_path(p)?;
        }
    }
    Ok(())
}
