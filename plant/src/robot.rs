//! The thing being driven: a [`Robot`] turns a held input into motion.
//!
//! [`KinematicRobot`] is the exact simulation of docs/model.md §2; a hardware bridge
//! implements the same trait so the hold/watchdog logic in
//! [`Plant`](crate::Plant) is shared.

use nalgebra::Vector3;
use sprout_common::ShapeBounds;
use sprout_common::sections::{self, SectionLayout, Shape};

/// A robot that can be driven with a constant input for a while and asked
/// where it is.
pub trait Robot {
    /// The robot's sections (docs/model.md §7): how many entries of a [`Shape`]
    /// are used, and the fixed proximal lengths.
    fn layout(&self) -> &SectionLayout;

    /// Drive with the constant input `u = [ṡ, θ̇_1, φ̇_1, …]` (m/s, rad/s,
    /// …; zero past `2n + 1`) for `dt` seconds. Returns the input actually
    /// realised over that time (after the actuators' own limits), i.e.
    /// `(q_after − q_before) / dt`.
    fn apply(&mut self, u: &Shape, dt: f64) -> Shape;

    /// Current configuration `q = [s, θ_1, φ_1, …, θ_n, φ_n]` (zero past
    /// `2n + 1`).
    fn configuration(&self) -> Shape;

    /// Current tip position (m). Exact `fk(q)` unless a robot measures it.
    fn tip_position(&self) -> Vector3<f64> {
        sections::shape_tip(self.layout(), &self.configuration())
    }

    /// True while `configuration()` is not a current measurement (a hardware
    /// bridge whose device is disconnected or silent): the plant role then
    /// flags its states `DEVICE_STALE` (see `docs/bridge.md`). A simulator
    /// is never stale.
    fn measurement_stale(&self) -> bool {
        false
    }

    /// Raw sensor readings that arrived since the last call, oldest first
    /// (a device that sends its tracker's and encoder's data instead of q,
    /// for the plant role's estimator). A simulator has none.
    fn take_readings(&mut self, _take: &mut dyn FnMut(Reading)) {}
}

/// A raw sensor reading, stamped with its capture time on the host's
/// `CLOCK_MONOTONIC` (ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reading {
    /// A tip position (m).
    Tip {
        /// Capture time (ns).
        captured_ns: u64,
        /// Tip position (m).
        p: Vector3<f64>,
    },
    /// The distal end of section `section` (not the last) (m).
    Marker {
        /// Capture time (ns).
        captured_ns: u64,
        /// Which section's end.
        section: usize,
        /// Its position (m).
        p: Vector3<f64>,
    },
    /// An everted length (m).
    Length {
        /// Capture time (ns).
        captured_ns: u64,
        /// `s` (m).
        s: f64,
    },
}

/// What the actuators can do: rate limits and the arc-length range.
///
/// The arc length is a hard physical range (the robot has only so much
/// material, and cannot retract below its base), so it is clamped on the
/// integrated `s`, not only on `ṡ`. Entries past the robot's `2n + 1` are
/// limited to `0..0`, so the padding of a [`Shape`] stays zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLimits {
    /// Lower input limit `[ṡ, θ̇_1, φ̇_1, …]` (m/s, rad/s, …).
    pub u_min: Shape,
    /// Upper input limit.
    pub u_max: Shape,
    /// Arc-length range `[s_min, s_max]` (m).
    pub s_range: [f64; 2],
}

impl ActuatorLimits {
    /// Limits from the bounds the plant uses. With `growth_only`, `ṡ ≥ 0` is
    /// enforced even if the bounds would allow retraction.
    pub fn from_bounds(bounds: &ShapeBounds, growth_only: bool) -> Self {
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

    /// No limits at all on the robot's `2n + 1` entries: docs/model.md §3's "without
    /// constraints" reference mode.
    pub fn unlimited(layout: &SectionLayout) -> Self {
        let b = ShapeBounds::unbounded(layout);
        Self {
            u_min: b.u_min,
            u_max: b.u_max,
            s_range: [f64::NEG_INFINITY, f64::INFINITY],
        }
    }

    /// Clamp `u` into the rate limits; an input with a non-finite entry
    /// becomes `u = 0` (a garbage command must not move the robot).
    pub fn saturate(&self, u: &Shape) -> Shape {
        let u = if sprout_common::valid_shape_input(u) {
            *u
        } else {
            Shape::zeros()
        };
        Shape::from_fn(|i, _| u[i].clamp(self.u_min[i], self.u_max[i]))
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
    layout: SectionLayout,
    limits: ActuatorLimits,
    q: Shape,
}

impl KinematicRobot {
    /// Start at `q0`; its arc length is clamped into range so `s` never
    /// leaves it, not even at t = 0 (entries past `2n + 1` are zeroed).
    pub fn new(layout: SectionLayout, limits: ActuatorLimits, q0: Shape) -> Self {
        let dof = layout.dof();
        let mut q = Shape::from_fn(|i, _| if i < dof { q0[i] } else { 0.0 });
        q[0] = limits.clamp_arc_length(q0[0]);
        Self { layout, limits, q }
    }

    /// The limits every input is saturated to.
    pub fn limits(&self) -> &ActuatorLimits {
        &self.limits
    }
}

impl Robot for KinematicRobot {
    fn layout(&self) -> &SectionLayout {
        &self.layout
    }

    fn apply(&mut self, u: &Shape, dt: f64) -> Shape {
        let mut sat = self.limits.saturate(u);
        if dt.is_nan() || dt <= 0.0 {
            return sat;
        }
        let s_free = self.q[0] + dt * sat[0];
        let s_new = self.limits.clamp_arc_length(s_free);
        // The effective ṡ is what actually moved s: less than commanded at
        // the end of the range.
        if s_new != s_free {
            sat[0] = (s_new - self.q[0]) / dt;
        }
        self.q[0] = s_new;
        for i in 1..self.layout.dof() {
            self.q[i] += dt * sat[i];
        }
        sat
    }

    fn configuration(&self) -> Shape {
        self.q
    }
}
