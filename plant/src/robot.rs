//! The thing being driven: a [`Robot`] turns a held input into motion.
//!
//! [`KinematicRobot`] is the exact simulation of SPEC §2; a hardware bridge
//! implements the same trait so the hold/watchdog logic in
//! [`Plant`](crate::Plant) is shared.

use nalgebra::Vector3;
use sprout_common::{Bounds, kinematics};

/// A robot that can be driven with a constant input for a while and asked
/// where it is.
pub trait Robot {
    /// Drive with the constant input `u = [ṡ, θ̇, φ̇]` (m/s, rad/s, rad/s)
    /// for `dt` seconds. Returns the input actually realised over that time
    /// (after the actuators' own limits), i.e. `(q_after − q_before) / dt`.
    fn apply(&mut self, u: &Vector3<f64>, dt: f64) -> Vector3<f64>;

    /// Current configuration `q = [s, θ, φ]` (m, rad, rad).
    fn configuration(&self) -> Vector3<f64>;

    /// Current tip position (m). Exact `fk(q)` unless a robot measures it.
    fn tip_position(&self) -> Vector3<f64> {
        kinematics::forward(&self.configuration())
    }

    /// True while `configuration()` is not a current measurement (a hardware
    /// bridge whose device is disconnected or silent): the plant role then
    /// flags its states `DEVICE_STALE` (see `docs/bridge.md`). A simulator
    /// is never stale.
    fn measurement_stale(&self) -> bool {
        false
    }
}

/// What the actuators can do: rate limits and the arc-length range.
///
/// The arc length is a hard physical range (the robot has only so much
/// material, and cannot retract below its base), so it is clamped on the
/// integrated `s`, not only on `ṡ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLimits {
    /// Lower input limit `[ṡ, θ̇, φ̇]` (m/s, rad/s, rad/s).
    pub u_min: [f64; 3],
    /// Upper input limit `[ṡ, θ̇, φ̇]`.
    pub u_max: [f64; 3],
    /// Arc-length range `[s_min, s_max]` (m).
    pub s_range: [f64; 2],
}

impl ActuatorLimits {
    /// Limits from the bounds the plant uses. With `growth_only`, `ṡ ≥ 0` is
    /// enforced even if the bounds would allow retraction.
    pub fn from_bounds(bounds: &Bounds, growth_only: bool) -> Self {
        let mut u_min = bounds.u_min;
        if growth_only {
            u_min[0] = u_min[0].max(0.0);
        }
        Self {
            u_min,
            u_max: bounds.u_max,
            s_range: [bounds.q_min[0], bounds.q_max[0]],
        }
    }

    /// No limits at all: SPEC §3's "without constraints" reference mode.
    pub fn unlimited() -> Self {
        Self {
            u_min: [f64::NEG_INFINITY; 3],
            u_max: [f64::INFINITY; 3],
            s_range: [f64::NEG_INFINITY, f64::INFINITY],
        }
    }

    /// Clamp `u` into the rate limits; an input that is not
    /// [`sprout_common::valid_input`] becomes `u = 0` (a garbage command must
    /// not move the robot).
    pub fn saturate(&self, u: &Vector3<f64>) -> Vector3<f64> {
        sprout_common::clamp_input(u, &self.u_min, &self.u_max)
    }

    /// Clamp an arc length into its range (m).
    pub fn clamp_arc_length(&self, s: f64) -> f64 {
        s.clamp(self.s_range[0], self.s_range[1])
    }
}

/// The exact zero-order-hold kinematic plant `q(t+dt) = q(t) + dt·sat(u)`,
/// `p = fk(q)`: the configuration integrates exactly (pure integrators), so
/// the tip has no Euler drift.
#[derive(Debug, Clone)]
pub struct KinematicRobot {
    limits: ActuatorLimits,
    q: Vector3<f64>,
}

impl KinematicRobot {
    /// Start at `q0`; its arc length is clamped into range so `s` never
    /// leaves it, not even at t = 0.
    pub fn new(limits: ActuatorLimits, q0: Vector3<f64>) -> Self {
        let q = Vector3::new(limits.clamp_arc_length(q0[0]), q0[1], q0[2]);
        Self { limits, q }
    }

    pub fn limits(&self) -> &ActuatorLimits {
        &self.limits
    }
}

impl Robot for KinematicRobot {
    fn apply(&mut self, u: &Vector3<f64>, dt: f64) -> Vector3<f64> {
        let sat = self.limits.saturate(u);
        if dt.is_nan() || dt <= 0.0 {
            return sat;
        }
        let s_free = self.q[0] + dt * sat[0];
        let s_new = self.limits.clamp_arc_length(s_free);
        // The effective ṡ is what actually moved s: less than commanded at
        // the end of the range.
        let s_dot = if s_new != s_free {
            (s_new - self.q[0]) / dt
        } else {
            sat[0]
        };
        self.q = Vector3::new(s_new, self.q[1] + dt * sat[1], self.q[2] + dt * sat[2]);
        Vector3::new(s_dot, sat[1], sat[2])
    }

    fn configuration(&self) -> Vector3<f64> {
        self.q
    }
}
