//! The state the controller sees when the plant measures only a tip and a
//! length (`[plant.sensors]`): an extended Kalman filter over the
//! configuration q.
//!
//! - **Motion model**: a copy of the plant without its disturbance (same
//!   actuator limits, lag, delay and watchdog), fed the inputs the plant is
//!   sent. The kinematics are `q̇ = rate`, so the transition is the identity
//!   plus the model's motion `Δq` over the span, and the covariance grows
//!   by `Q·Δt` (the unmodelled rate, `process_noise`).
//! - **Actuator states**: with lagging actuators and `actuator_noise`, the
//!   filter also estimates each lagging input's output rate as a deviation
//!   `d` from the model's (an error state: the model's own rate is exact
//!   for the inputs sent). A deviation decays with the lag, `ḋ = −d/τ`,
//!   and moves q by `∫d`; its noise is set so that its stationary σ is
//!   `actuator_noise`. The tip sees it only through q's motion, so it is
//!   learnt from the cross-covariance: a robot that moves faster or slower
//!   than the model for a while (a disturbed command, an actuator off its
//!   model) is followed instead of lagged behind.
//! - **Measurements** (`tip = fk(q)`, `s`): fused in capture-time order. A
//!   late one goes back to its capture time: the filter keeps an *anchor*
//!   (every measurement older than `max_age` fused) and the measurements
//!   newer than that; a late arrival re-fuses the current estimate from the
//!   anchor through them in order, then predicts to the present (one newer
//!   than everything fused is simply fused into the current estimate).
//! - **Gate**: a measurement whose squared Mahalanobis distance from the
//!   prediction exceeds `gate` is rejected (counted once, when it leaves
//!   the span a late one may still revise).
//! - **Bad input** — not finite, stamped in the future, stamped before its
//!   sensor's previous one, older than `max_age` — is dropped and counted,
//!   never applied.
//! - **Coasting**: without tip frames the estimate follows the model and
//!   its covariance grows; it is flagged uncertain once the newest accepted
//!   frame is older than `lost_after` or the tip's σ exceeds
//!   `max_tip_sigma`.
//!
//! No allocation after construction.

use nalgebra::{SMatrix, Vector3};
use sprout_common::scenario::SensorSpec;
use sprout_common::sections::{MAX_DOF, MAX_SECTIONS, Shape, shape_tip_jacobian};

use crate::sensors::Measurement;
use crate::{PlantConfig, SimulatedPlant};
use filter::{Filter, Model};

mod filter;

/// A covariance over q (zero past the robot's `2n + 1`).
pub type Covariance = SMatrix<f64, MAX_DOF, MAX_DOF>;

/// Measurements waiting inside the span a late one may still revise.
const PENDING: usize = 1024;

/// The estimator's output at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The time it is for (s).
    pub t: f64,
    /// Estimated configuration (zero past `2n + 1`).
    pub q: Shape,
    /// `fk(q)` (m).
    pub p: Vector3<f64>,
    /// Covariance of `q`.
    pub covariance: Covariance,
    /// √trace of the tip's covariance `J P Jᵀ` (m).
    pub tip_sigma: f64,
    /// Age of the newest accepted tip frame (s).
    pub fix_age: f64,
    /// Too uncertain to act on (fix too old or tip σ too large).
    pub uncertain: bool,
    /// The lagging actuators' output rates minus the model's (zero for
    /// ideal inputs and without `actuator_noise`).
    pub actuator_deviation: Shape,
}

/// What happened to the measurements offered, for the run's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EstimatorCounts {
    /// Tip frames fused.
    pub tips_fused: u64,
    /// Length readings fused.
    pub lengths_fused: u64,
    /// Section-end markers fused.
    pub markers_fused: u64,
    /// Rejected by the gate.
    pub rejected: u64,
    /// Dropped: a value not finite.
    pub not_finite: u64,
    /// Dropped: stamped after the present.
    pub future: u64,
    /// Dropped: stamped before its sensor's previous measurement.
    pub out_of_order: u64,
    /// Dropped: older than `max_age`.
    pub too_old: u64,
    /// Dropped: a marker of a section end the robot does not have.
    pub foreign: u64,
}

impl EstimatorCounts {
    /// Measurements dropped as bad input (not finite, future, out of
    /// order, too old).
    pub fn dropped(&self) -> u64 {
        self.not_finite + self.future + self.out_of_order + self.too_old + self.foreign
    }
}

/// What [`Estimator::observe`] did with a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Taken; fused at its capture time.
    Taken,
    /// Dropped: a value not finite.
    NotFinite,
    /// Dropped: stamped after the present.
    Future,
    /// Dropped: stamped before its sensor's previous measurement.
    OutOfOrder,
    /// Dropped: older than `max_age`.
    TooOld,
    /// Dropped: a marker of a section end the robot does not have.
    Foreign,
}

/// The extended Kalman filter of one robot (module docs).
#[derive(Debug, Clone)]
pub struct Estimator {
    model: Model,
    plant: SimulatedPlant,
    /// `(t, q_model(t))` at the end of every advance, oldest first.
    history: Box<[(f64, Shape)]>,
    head: usize,
    len: usize,
    anchor: Filter,
    current: Filter,
    /// A measurement was taken since `current` was computed.
    dirty: bool,
    /// Taken measurements newer than the anchor, sorted by capture time.
    pending: Box<[Measurement]>,
    pending_len: usize,
    last_tip: f64,
    last_len: f64,
    last_marker: [f64; MAX_SECTIONS],
    counts: EstimatorCounts,
}

impl Estimator {
    /// A filter for `spec` whose motion model is `plant` (its disturbance
    /// ignored), starting at `q0` known at `t0`; estimates are kept inside
    /// `[q_min, q_max]`.
    pub fn new(
        spec: &SensorSpec,
        plant: &PlantConfig,
        q_min: Shape,
        q_max: Shape,
        q0: Shape,
        t0: f64,
    ) -> Self {
        let layout = plant.layout;
        let dof = layout.dof();
        let [ns, nt, np] = spec.estimator.process_noise;
        let q_rate = Shape::from_fn(|i, _| match i {
            0 => ns * ns,
            i if i < dof && i % 2 == 1 => nt * nt,
            i if i < dof => np * np,
            _ => 0.0,
        });
        let [as_, at, ap] = spec.estimator.actuator_noise;
        let tau = Shape::from_fn(|i, _| {
            if i < dof {
                plant.actuators.lag_of(i)
            } else {
                0.0
            }
        });
        // A Gauss-Markov deviation of time constant τ has the stationary σ
        // asked for with the intensity 2σ²/τ.
        let q_act = Shape::from_fn(|i, _| {
            let sigma = match i {
                0 => as_,
                i if i % 2 == 1 => at,
                _ => ap,
            };
            if i < dof && tau[i] > 0.0 {
                2.0 * sigma * sigma / tau[i]
            } else {
                0.0
            }
        });
        let actuated = q_act.iter().any(|&v| v > 0.0);
        let max_age = spec.max_age();
        let rates = plant.rate_hz + spec.tracker.rate_hz + spec.encoder.map_or(0.0, |e| e.rate_hz);
        let capacity = ((max_age + 1.0) * 2.0 * rates).ceil() as usize + 64;
        let model_config = PlantConfig {
            disturbance: None,
            ..plant.clone()
        };
        let mut p0 = Covariance::zeros();
        for i in 0..dof {
            p0[(i, i)] = 1e-10;
        }
        let start = Filter {
            t: t0,
            x: q0,
            p: p0,
            d: Shape::zeros(),
            c: Covariance::zeros(),
            a: Covariance::zeros(),
            fix: t0,
        };
        let mut history = vec![(t0, q0); capacity].into_boxed_slice();
        history[0] = (t0, q0);
        let filler = Measurement::Length {
            captured: 0.0,
            s: 0.0,
        };
        Self {
            model: Model {
                layout,
                q_rate,
                tau,
                q_act,
                actuated,
                r_tip: spec.tracker.noise.powi(2).max(1e-12),
                r_len: spec.encoder.map_or(1.0, |e| e.noise.powi(2).max(1e-12)),
                gate: spec.estimator.gate,
                lost_after: spec.lost_after(),
                max_tip_sigma: spec.estimator.max_tip_sigma,
                max_age,
                predict_to_now: spec.estimator.predict_to_now,
                q_min,
                q_max,
            },
            plant: SimulatedPlant::new(&model_config, q0),
            history,
            head: 0,
            len: 1,
            anchor: start,
            current: start,
            dirty: false,
            pending: vec![filler; PENDING].into_boxed_slice(),
            pending_len: 0,
            last_tip: f64::NEG_INFINITY,
            last_len: f64::NEG_INFINITY,
            last_marker: [f64::NEG_INFINITY; MAX_SECTIONS],
            counts: EstimatorCounts::default(),
        }
    }

    /// Start less sure of the initial configuration: σ per entry of q (a
    /// real robot is only roughly where the scenario says at t = 0).
    pub fn set_initial_sigma(&mut self, sigma: &Shape) {
        for i in 0..self.model.layout.dof() {
            self.anchor.p[(i, i)] = sigma[i] * sigma[i];
        }
        self.current = self.anchor;
    }

    /// What happened to the measurements so far.
    pub fn counts(&self) -> EstimatorCounts {
        self.counts
    }

    /// The plant was sent input `u` at `now` (s): the motion model takes it
    /// as the plant does.
    pub fn set_input(&mut self, u: &Shape, now: f64) {
        self.plant.set_input(u, now);
    }

    /// The plant integrated over `[now, now + dt)`: so does the model.
    pub fn advance(&mut self, dt: f64, now: f64) {
        self.plant.advance(dt, now);
        let cap = self.history.len();
        let slot = (self.head + self.len) % cap;
        self.history[slot] = (now + dt, self.plant.configuration());
        if self.len == cap {
            self.head = (self.head + 1) % cap;
        } else {
            self.len += 1;
        }
    }

    /// Offer a measurement that arrived at `now` (s). Bad input is dropped
    /// and counted, never applied.
    pub fn observe(&mut self, m: &Measurement, now: f64) -> Verdict {
        let verdict = self.check(m, now);
        match verdict {
            Verdict::Taken => {}
            Verdict::NotFinite => self.counts.not_finite += 1,
            Verdict::Future => self.counts.future += 1,
            Verdict::OutOfOrder => self.counts.out_of_order += 1,
            Verdict::TooOld => self.counts.too_old += 1,
            Verdict::Foreign => self.counts.foreign += 1,
        }
        if verdict != Verdict::Taken {
            return verdict;
        }
        match m {
            Measurement::Tip { captured, .. } => self.last_tip = *captured,
            Measurement::Marker {
                captured, section, ..
            } => self.last_marker[*section] = *captured,
            Measurement::Length { captured, .. } => self.last_len = *captured,
        }
        if self.pending_len == PENDING {
            let oldest = self.pending[0];
            self.retire_first(&oldest);
        }
        // Insertion into the sorted list (it is short: max_age × rates).
        let c = m.captured();
        let mut i = self.pending_len;
        while i > 0 && self.pending[i - 1].captured() > c {
            self.pending[i] = self.pending[i - 1];
            i -= 1;
        }
        self.pending[i] = *m;
        self.pending_len += 1;
        if !self.dirty && c >= self.current.t {
            // Newer than everything fused: the current estimate takes it as
            // it is, no refusal from the anchor needed.
            let mut f = self.current;
            self.predict(&mut f, c);
            self.update(&mut f, m);
            self.current = f;
        } else {
            self.dirty = true;
        }
        Verdict::Taken
    }

    fn check(&self, m: &Measurement, now: f64) -> Verdict {
        let (c, finite, last) = match *m {
            Measurement::Tip { captured, p } => (
                captured,
                captured.is_finite() && p.iter().all(|v| v.is_finite()),
                self.last_tip,
            ),
            Measurement::Marker {
                captured,
                section,
                p,
            } => {
                if section + 1 >= self.model.layout.sections() {
                    return Verdict::Foreign;
                }
                (
                    captured,
                    captured.is_finite() && p.iter().all(|v| v.is_finite()),
                    self.last_marker[section],
                )
            }
            Measurement::Length { captured, s } => (
                captured,
                captured.is_finite() && s.is_finite(),
                self.last_len,
            ),
        };
        if !finite {
            Verdict::NotFinite
        } else if c > now + 1e-9 {
            Verdict::Future
        } else if c <= last {
            Verdict::OutOfOrder
        } else if c < now - self.model.max_age || c < self.anchor.t {
            Verdict::TooOld
        } else {
            Verdict::Taken
        }
    }

    /// The estimate at `now` (s), after the model was advanced to `now`.
    pub fn estimate(&mut self, now: f64) -> Estimate {
        // Measurements past the span a late one may revise join the anchor
        // for good; the anchor itself moves up to the span's start.
        let horizon = now - self.model.max_age;
        while self.pending_len > 0 && self.pending[0].captured() <= horizon {
            let m = self.pending[0];
            self.retire_first(&m);
        }
        if self.anchor.t < horizon {
            let mut a = self.anchor;
            self.predict(&mut a, horizon);
            self.anchor = a;
        }
        if self.dirty {
            let mut f = self.anchor;
            for i in 0..self.pending_len {
                let m = self.pending[i];
                self.predict(&mut f, m.captured());
                self.update(&mut f, &m);
            }
            self.current = f;
            self.dirty = false;
        }
        let mut f = self.current;
        self.predict(&mut f, now);
        self.current = f;
        if !self.model.predict_to_now {
            // Back to the newest frame: the model's motion since then undone.
            let back = self.model_at(f.fix) - self.model_at(f.t);
            f.x += back;
            f.t = f.fix;
        }
        let (p, j) = shape_tip_jacobian(&self.model.layout, &f.x);
        let tip_sigma = (j * f.p * j.transpose()).trace().max(0.0).sqrt();
        let fix_age = now - self.current.fix;
        Estimate {
            t: f.t,
            q: f.x,
            p,
            covariance: f.p,
            tip_sigma,
            fix_age,
            uncertain: fix_age > self.model.lost_after || tip_sigma > self.model.max_tip_sigma,
            actuator_deviation: f.d,
        }
    }

    /// Fuse the oldest pending measurement into the anchor and drop it.
    fn retire_first(&mut self, m: &Measurement) {
        let mut a = self.anchor;
        self.predict(&mut a, m.captured());
        let accepted = self.update(&mut a, m);
        self.anchor = a;
        match (m, accepted) {
            (_, false) => self.counts.rejected += 1,
            (Measurement::Tip { .. }, true) => self.counts.tips_fused += 1,
            (Measurement::Marker { .. }, true) => self.counts.markers_fused += 1,
            (Measurement::Length { .. }, true) => self.counts.lengths_fused += 1,
        }
        self.pending.copy_within(1..self.pending_len, 0);
        self.pending_len -= 1;
    }

    /// The model's configuration at `t`, between the advances around it.
    fn model_at(&self, t: f64) -> Shape {
        let cap = self.history.len();
        let at = |i: usize| self.history[(self.head + i) % cap];
        let (first, last) = (at(0), at(self.len - 1));
        if t <= first.0 {
            return first.1;
        }
        if t >= last.0 {
            return last.1;
        }
        // The last entry at or before t.
        let (mut lo, mut hi) = (0, self.len - 1);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if at(mid).0 <= t {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (a, b) = (at(lo), at(hi));
        let w = if b.0 > a.0 {
            (t - a.0) / (b.0 - a.0)
        } else {
            0.0
        };
        a.1 + (b.1 - a.1) * w
    }

    /// Move `f` forward to `t` on the model's motion.
    fn predict(&self, f: &mut Filter, t: f64) {
        if t <= f.t {
            return;
        }
        let dq = self.model_at(t) - self.model_at(f.t);
        self.model.predict(f, dq, t);
    }

    /// Fuse one measurement at `f`'s time; false when the gate rejects it.
    fn update(&self, f: &mut Filter, m: &Measurement) -> bool {
        self.model.update(f, m)
    }
}

#[cfg(test)]
mod tests;
