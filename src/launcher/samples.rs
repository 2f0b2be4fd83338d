//! What a recording yields: the samples of the metrics, the message
//! latencies and the states lost.

use nalgebra::Vector3;
use serde::Serialize;
use sprout_common::Scenario;
use sprout_common::sections::Shape;
use sprout_controller::node::wire::step_report;
use sprout_ipc::msg::{PlantFlags, PlantState};
use sprout_reference::Reference;

use super::Recording;
use crate::metrics::{Percentiles, percentiles};
use crate::sim::Sample;

/// Message latencies of docs/model.md §5 (µs).
#[derive(Debug, Clone, Serialize)]
pub struct Latencies {
    /// State publication → controller read.
    pub state_to_controller: Percentiles,
    /// Controller step (solve) time.
    pub controller_compute: Percentiles,
    /// Input publication → plant takes it.
    pub controller_to_plant: Percentiles,
    /// State publication → plant applies the answer.
    pub full_loop: Percentiles,
    /// The controller's realtime periods, phase by phase.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller_phases: Option<ControllerPhases>,
}

/// Where the controller's realtime periods went (µs): how late it woke for
/// its instant, its preparation phase, the wait for the instant's state,
/// the feedback (state taken → input computed) and the publish.
#[derive(Debug, Clone, Serialize)]
pub struct ControllerPhases {
    /// Woken after it meant to (a timer wake-up, 1 ms before the instant).
    pub wake_late: Percentiles,
    /// The preparation phase (input slot, window, RTI's preparation).
    pub prepare: Percentiles,
    /// Preparation's end → the instant's state taken.
    pub wait: Percentiles,
    /// State taken → input computed (the step).
    pub feedback: Percentiles,
    /// Input computed → sent.
    pub publish: Percentiles,
}

impl ControllerPhases {
    /// The phases as named rows, for the summary text.
    pub fn rows(&self) -> [(&'static str, &Percentiles); 5] {
        [
            ("wake-up lateness", &self.wake_late),
            ("preparation", &self.prepare),
            ("wait for the state", &self.wait),
            ("feedback", &self.feedback),
            ("publish", &self.publish),
        ]
    }
}

/// The percentiles of the controller's `--phases` CSV; None when it is
/// missing or unreadable.
pub fn controller_phases(path: &std::path::Path) -> Option<ControllerPhases> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut cols: [Vec<f64>; 5] = Default::default();
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').filter_map(|f| f.parse().ok()).collect();
        if v.len() != 6 {
            return None;
        }
        for (c, x) in cols.iter_mut().zip(&v[1..]) {
            c.push(*x);
        }
    }
    let [a, b, c, d, e] = &mut cols;
    Some(ControllerPhases {
        wake_late: percentiles(a),
        prepare: percentiles(b),
        wait: percentiles(c),
        feedback: percentiles(d),
        publish: percentiles(e),
    })
}

/// The samples of a recording: each answered state with its answer, in
/// order, plus the final state.
pub fn samples(scenario: &Scenario, rec: &Recording) -> Vec<Sample> {
    let reference = Reference::from_spec(&scenario.reference);
    let mut by_seq: std::collections::HashMap<u64, &PlantState> = std::collections::HashMap::new();
    for s in &rec.states {
        by_seq.insert(s.seq, s);
    }
    // The true configuration of each state, where the plant knew it.
    let truth: std::collections::HashMap<u64, Shape> = rec
        .estimates
        .iter()
        .filter_map(|e| Some((e.seq, e.truth()?)))
        .collect();
    let mut out = Vec::with_capacity(rec.inputs.len() + 1);
    let mut answered = std::collections::HashSet::new();
    for input in &rec.inputs {
        let Some(state) = by_seq.get(&input.state_seq) else {
            continue;
        };
        if !answered.insert(input.state_seq) {
            continue;
        }
        let t = state.sim_time;
        let (q, p, estimate) = seen(scenario, state, &truth);
        out.push(Sample {
            t,
            q,
            p,
            estimate,
            p_ref: reference.position(t),
            step: Some(step_report(input)),
        });
    }
    if let Some(last) = rec
        .states
        .iter()
        .rev()
        .find(|s| s.has(PlantFlags::FINAL))
        .or(rec.states.last())
    {
        let t = last.sim_time;
        if out.last().is_none_or(|s| s.t < t) {
            let (q, p, estimate) = seen(scenario, last, &truth);
            out.push(Sample {
                t,
                q,
                p,
                p_ref: reference.position(t),
                estimate,
                step: None,
            });
        }
    }
    out
}

/// A state as the metrics see it: the true robot (`q`, `fk(q)`) and the
/// estimate it was given, when the state is an estimate whose truth the
/// plant published; else the state itself.
fn seen(
    scenario: &Scenario,
    state: &PlantState,
    truth: &std::collections::HashMap<u64, Shape>,
) -> (Shape, Vector3<f64>, Option<Shape>) {
    match truth.get(&state.seq) {
        Some(q) if state.has(PlantFlags::ESTIMATED) => (
            *q,
            sprout_common::sections::shape_tip(&scenario.layout(), q),
            Some(state.q_shape()),
        ),
        _ => (state.q_shape(), state.p_vector(), None),
    }
}

/// When the plant took each input (input seq → CLOCK_MONOTONIC ns): the
/// first recorded state that reports it.
pub fn input_taken_ns(rec: &Recording) -> std::collections::HashMap<u64, u64> {
    let mut taken = std::collections::HashMap::new();
    for s in &rec.states {
        if s.input_seq != 0 {
            taken.entry(s.input_seq).or_insert(s.input_received_ns);
        }
    }
    taken
}

/// Latencies from the recorded stamps (all CLOCK_MONOTONIC).
pub fn latencies(rec: &Recording) -> Option<Latencies> {
    if rec.inputs.is_empty() {
        return None;
    }
    let taken = input_taken_ns(rec);
    let us = |ns: u64| ns as f64 * 1e-3;
    let mut s2c = Vec::new();
    let mut compute = Vec::new();
    let mut c2p = Vec::new();
    let mut full = Vec::new();
    let dump = std::env::var_os("SPROUT_DUMP_LATENCY").is_some();
    for i in &rec.inputs {
        if dump {
            eprintln!(
                "input {} state {} t {:.3} s2c {:.1}us solve {:.1}us",
                i.seq,
                i.state_seq,
                i.sim_time,
                us(i.state_received_ns.saturating_sub(i.state_stamp_ns)),
                i.solve_time_us
            );
        }
        s2c.push(us(i.state_received_ns.saturating_sub(i.state_stamp_ns)));
        compute.push(i.solve_time_us);
        if let Some(&rx) = taken.get(&i.seq) {
            c2p.push(us(rx.saturating_sub(i.stamp_ns)));
            full.push(us(rx.saturating_sub(i.state_stamp_ns)));
        }
    }
    if c2p.is_empty() {
        return None;
    }
    Some(Latencies {
        state_to_controller: percentiles(&mut s2c),
        controller_compute: percentiles(&mut compute),
        controller_to_plant: percentiles(&mut c2p),
        full_loop: percentiles(&mut full),
        controller_phases: None,
    })
}

/// Sequence gaps among recorded plant states.
pub fn states_lost(states: &[PlantState]) -> u64 {
    let mut seqs: Vec<u64> = states.iter().map(|s| s.seq).collect();
    seqs.sort_unstable();
    seqs.dedup();
    match (seqs.first(), seqs.last()) {
        (Some(&a), Some(&b)) => (b - a + 1) - seqs.len() as u64,
        _ => 0,
    }
}
