//! Warm starts: the solution of a neighbouring QP (the same P and A
//! patterns) as the next solve's start, its slacks and multipliers lifted
//! off the boundary by a floor.

use super::BandedQp;

/// Slacks and multipliers of a warm start are at least this (relative to
/// `1 + ‖b‖∞`): barely off the boundary, so a start at the solution of a
/// neighbouring QP begins almost complementary and the predictor takes
/// nearly full steps. A start whose active set changed stalls instead; it
/// is tried again at [`WARM_FLOOR_WIDE`], then cold ([`WARM_MIN_STEP`]).
pub(super) const WARM_FLOOR: f64 = 1e-9;

/// The floor of a second warm attempt when the first stalls
/// ([`BandedQp::widen_warm_start`]): better centred, more iterations.
pub(super) const WARM_FLOOR_WIDE: f64 = 1e-3;

/// A warm start's μ for the refinement rule: refinement waits for
/// `μ < 1e-6·max(μ₁, this)`, the μ a cold start would have reached (the
/// first μ of a warm start is near the floor's, far below a cold start's).
pub(super) const WARM_REFINE_MU: f64 = 1e-3;

/// A warm-started solve whose step falls below this fails at once (the
/// caller starts cold): only a start that cannot move is dropped, since a
/// warm start whose first step is short still ends sooner than a cold
/// start from the origin.
pub(super) const WARM_MIN_STEP: f64 = 0.01;

/// A kept start: the step d, slacks s and multipliers z of every row from
/// an earlier solve, used once.
pub(super) struct WarmStart {
    d: Vec<f64>,
    s: Vec<f64>,
    z: Vec<f64>,
    kept: bool,
    /// The floor the kept start is lifted to.
    floor: f64,
}

impl WarmStart {
    pub fn new(n: usize, m: usize) -> Self {
        Self {
            d: vec![0.0; n],
            s: vec![0.0; m],
            z: vec![0.0; m],
            kept: false,
            floor: WARM_FLOOR,
        }
    }

    /// Take the kept start, if any, for this solve (it is used once).
    pub fn take(&mut self) -> bool {
        std::mem::replace(&mut self.kept, false)
    }

    /// Write the kept start into the step `x` and the held rows' slacks
    /// and multipliers (`rows` the rows held), lifted to the floor times
    /// `1 + ‖b‖∞`.
    pub fn apply(&self, bn: f64, rows: &[usize], x: &mut [f64], s: &mut [f64], z: &mut [f64]) {
        let floor = self.floor * (1.0 + bn);
        x.copy_from_slice(&self.d);
        for (i, &r) in rows.iter().enumerate() {
            s[i] = self.s[r].max(floor);
            z[i] = self.z[r].max(floor);
        }
    }
}

impl BandedQp {
    /// Keep the last solution (around `origin`) as the next solve's start.
    /// For RTI's feedback phase: the preparation solves the QP for the
    /// predicted state, the feedback QP differs from it only in b and c
    /// (the measured state and input enter linearly), so its solution is
    /// near — but the measured state is off the predicted one on a real
    /// robot, and its active set may differ: slacks and multipliers are
    /// lifted off the boundary by [`WARM_FLOOR_WIDE`], not the tight
    /// [`WARM_FLOOR`], whose starts stall there and are retried.
    pub fn keep_warm_start(&mut self, origin: &[f64]) {
        for ((d, &x), &o) in self.warm.d.iter_mut().zip(&self.x).zip(origin) {
            *d = x - o;
        }
        self.keep_slacks_and_multipliers(WARM_FLOOR_WIDE);
    }

    /// Keep the last solution's slacks and multipliers (the step d = 0)
    /// as the next solve's start: the next SQP iteration's QP, linearised
    /// at the point this one's step reached.
    pub fn keep_warm_duals(&mut self) {
        self.warm.d.fill(0.0);
        self.keep_slacks_and_multipliers(WARM_FLOOR);
    }

    fn keep_slacks_and_multipliers(&mut self, floor: f64) {
        self.warm.s.copy_from_slice(&self.s);
        self.warm.z.copy_from_slice(&self.z);
        self.warm.kept = true;
        self.warm.floor = floor;
    }

    /// Drop a kept warm start (P or A changed).
    pub fn clear_warm_start(&mut self) {
        self.warm.kept = false;
    }

    /// The kept start solved this very QP (RTI feedback with the measured
    /// state exactly the predicted one): lift it only to [`WARM_FLOOR`].
    pub fn tighten_warm_start(&mut self) {
        if self.warm.kept {
            self.warm.floor = WARM_FLOOR;
        }
    }

    /// After a warm start that stalled: start again from the same one,
    /// lifted to [`WARM_FLOOR_WIDE`], once; false when that was tried (the
    /// caller starts cold).
    pub fn widen_warm_start(&mut self) -> bool {
        if self.warm.floor >= WARM_FLOOR_WIDE {
            return false;
        }
        self.warm.floor = WARM_FLOOR_WIDE;
        self.warm.kept = true;
        true
    }

    /// Whether the next solve starts warm.
    pub fn has_warm_start(&self) -> bool {
        self.warm.kept
    }
}
