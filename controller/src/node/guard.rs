//! What the controller refuses to plan from: a state or window that is
//! not finite, or not plausible.

use sprout_common::Scenario;
use sprout_ipc::msg::{PlantState, ReferenceWindow, sections_ok};

/// Why a state or window is not fit for the solver (`None`: fine).
///
/// A state of another robot (`sections` is not the scenario's n) and
/// non-finite numbers are always rejected; with constraints on, so is an
/// arc length outside its range (beyond a small tolerance) — a sensor or
/// bridge fault, not a state to plan from. Angles are not range-checked:
/// the disturbance can push them slightly past their bounds and the OCP
/// recovers from that.
pub fn state_problem(state: &PlantState, scenario: &Scenario) -> Option<String> {
    let layout = scenario.layout();
    if !sections_ok(state.sections, &layout) {
        return Some(format!(
            "state {} is of a robot of {} section(s), the scenario's has {} (proximal_lengths)",
            state.seq,
            state.sections,
            layout.sections()
        ));
    }
    let dof = layout.dof();
    let vals = state
        .q
        .iter()
        .chain(&state.p)
        .chain(std::iter::once(&state.sim_time));
    if vals.clone().any(|v| !v.is_finite()) {
        return Some(format!(
            "non-finite value in state {}: q {:?} p {:?}",
            state.seq,
            &state.q[..dof],
            state.p
        ));
    }
    if scenario.controller.constraints {
        let (lo, hi) = (scenario.bounds.q_min[0], scenario.bounds.q_max[0]);
        let tol = 1e-6 * (1.0 + hi.abs());
        if state.q[0] < lo - tol || state.q[0] > hi + tol {
            return Some(format!(
                "arc length {} m of state {} outside [{lo}, {hi}]",
                state.q[0], state.seq
            ));
        }
    }
    if state.q[1..dof].iter().any(|a| a.abs() > 1e3) {
        return Some(format!(
            "implausible angles in state {}: {:?}",
            state.seq,
            &state.q[..dof]
        ));
    }
    None
}

/// Why a reference window is not fit for the solver (`None`: fine).
pub fn window_problem(w: &ReferenceWindow) -> Option<String> {
    if w.is_empty() || !(w.dt.is_finite() && w.dt > 0.0) || !w.t0.is_finite() {
        return Some(format!(
            "reference window {} is empty or has bad timing (t0 {}, dt {})",
            w.seq, w.t0, w.dt
        ));
    }
    for (i, r) in w.points().enumerate() {
        if r.p
            .iter()
            .chain(r.q.iter())
            .any(|v| !v.is_finite() || v.abs() > 1e6)
        {
            return Some(format!(
                "reference window {} sample {i} is not finite or out of range",
                w.seq
            ));
        }
    }
    None
}
