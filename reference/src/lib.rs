//! Tip references of docs/model.md §4 and the reference windows the controller reads.
//!
//! A [`Reference`] is built once from a scenario's [`ReferenceSpec`]; after
//! that [`Reference::at`] and [`Reference::window_into`] are pure functions
//! of time that never allocate. Every point carries the configuration
//! `q_ref = inverse(p_ref)` (closed-form IK, θ ∈ [0, π] branch) so a
//! controller can weight configuration errors too.
//!
//! Behind the `node` feature: the reference's process (`node`,
//! `sprout-reference`) and the growth plan as a message (`wire`).

#![warn(missing_docs)]

use nalgebra::Vector3;
use sprout_common::ReferencePoint;
use sprout_common::kinematics;
use sprout_common::scenario::{ReferenceSpec, TimedPoint};

pub mod goals;
#[cfg(feature = "node")]
pub mod node;
pub mod plan;
#[cfg(feature = "node")]
pub mod wire;

/// Sample times are `k·Ts` in floating point (`250·0.1` may land a hair
/// below 25 s); a switch time this close (s) counts as reached, so a set
/// point change at 25 s is seen at the sample meant to be 25 s.
pub const SWITCH_TOLERANCE: f64 = 1e-9;

/// A tip reference `p_ref(t)` (m) over time (s).
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// One fixed goal.
    Goal(Vector3<f64>),
    /// Piecewise constant: the last point whose `t ≤ t`; the first point
    /// before its own time.
    Setpoints(Vec<TimedPoint>),
    /// `x = cx + a cos ωt`, `y = cy + a sin ωt`, `z = z0 + vz t`.
    Helix {
        /// `a` (m).
        radius: f64,
        /// `ω` (rad/s).
        omega: f64,
        /// `[cx, cy]` (m).
        center: [f64; 2],
        /// Height at t = 0 (m).
        z0: f64,
        /// Climb rate (m/s).
        vz: f64,
    },
    /// Linear interpolation between timed points, held at both ends.
    Path(Vec<TimedPoint>),
}

impl Reference {
    /// Build from a validated spec (points in increasing time, at least one).
    pub fn from_spec(spec: &ReferenceSpec) -> Self {
        match spec {
            ReferenceSpec::Goal { position } => Reference::Goal(Vector3::from(*position)),
            ReferenceSpec::Setpoints { points } => Reference::Setpoints(points.clone()),
            ReferenceSpec::Helix {
                radius,
                omega,
                center,
                z0,
                vz,
            } => Reference::Helix {
                radius: *radius,
                omega: *omega,
                center: *center,
                z0: *z0,
                vz: *vz,
            },
            ReferenceSpec::Path { points } => Reference::Path(points.clone()),
        }
    }

    /// The goal of a goal reference (what `stop_at_goal` measures against).
    pub fn goal(&self) -> Option<Vector3<f64>> {
        match self {
            Reference::Goal(p) => Some(*p),
            _ => None,
        }
    }

    /// Tip reference at time `t` (s) → m.
    pub fn position(&self, t: f64) -> Vector3<f64> {
        match self {
            Reference::Goal(p) => *p,
            Reference::Setpoints(points) => setpoint_at(points, t),
            Reference::Helix {
                radius,
                omega,
                center,
                z0,
                vz,
            } => {
                let (sin, cos) = (omega * t).sin_cos();
                Vector3::new(
                    center[0] + radius * cos,
                    center[1] + radius * sin,
                    z0 + vz * t,
                )
            }
            Reference::Path(points) => path_at(points, t),
        }
    }

    /// Reference sample at `t` (s): tip position and its IK configuration.
    pub fn at(&self, t: f64) -> ReferencePoint {
        let p = self.position(t);
        ReferencePoint {
            p,
            q: kinematics::inverse(&p),
        }
    }

    /// The window a controller sees at time `t`: `out[k-1] = at(t + k·ts)`
    /// for k = 1..=out.len() (docs/model.md §5: stage k is the reference at t + k·Ts).
    pub fn window_into(&self, t: f64, ts: f64, out: &mut [ReferencePoint]) {
        for (i, slot) in out.iter_mut().enumerate() {
            *slot = self.at(t + (i + 1) as f64 * ts);
        }
    }
}

fn position_of(point: &TimedPoint) -> Vector3<f64> {
    Vector3::from(point.position)
}

/// Index of the last point with `point.t ≤ t` (with the switch tolerance),
/// or `None` if `t` is before every point.
fn last_reached(points: &[TimedPoint], t: f64) -> Option<usize> {
    points
        .partition_point(|p| p.t <= t + SWITCH_TOLERANCE)
        .checked_sub(1)
}

fn setpoint_at(points: &[TimedPoint], t: f64) -> Vector3<f64> {
    let i = last_reached(points, t).unwrap_or(0);
    position_of(&points[i])
}

fn path_at(points: &[TimedPoint], t: f64) -> Vector3<f64> {
    let Some(i) = last_reached(points, t) else {
        return position_of(&points[0]);
    };
    let Some(next) = points.get(i + 1) else {
        return position_of(&points[i]);
    };
    let a = &points[i];
    let alpha = ((t - a.t) / (next.t - a.t)).clamp(0.0, 1.0);
    position_of(a) + alpha * (position_of(next) - position_of(a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sprout_common::Scenario;

    fn close(a: &Vector3<f64>, b: [f64; 3]) -> bool {
        (a - Vector3::from(b)).norm() < 1e-12
    }

    fn point(t: f64, position: [f64; 3]) -> TimedPoint {
        TimedPoint { t, position }
    }

    #[test]
    fn point_stabilization_schedule_boundaries() {
        let scenario = Scenario::load("point-stabilization").unwrap();
        let r = Reference::from_spec(&scenario.reference);
        assert!(close(&r.position(0.0), [1.0, 1.0, 1.0]));
        assert!(close(&r.position(24.99), [1.0, 1.0, 1.0]));
        assert!(close(&r.position(25.0), [1.0, 1.0, 2.0]));
        assert!(close(&r.position(49.99), [1.0, 1.0, 2.0]));
        assert!(close(&r.position(50.0), [1.0, 1.0, 1.0]));
        assert!(close(&r.position(60.0), [1.0, 1.0, 1.0]));
        // Sample times as the simulation computes them.
        assert!(close(&r.position(250.0 * scenario.ts), [1.0, 1.0, 2.0]));
        assert!(close(&r.position(249.0 * 0.1 + 0.1), [1.0, 1.0, 2.0]));
        assert!(close(&r.position(500.0 * scenario.ts), [1.0, 1.0, 1.0]));
        assert_eq!(r.goal(), None);
    }

    #[test]
    fn setpoints_hold_the_first_point_before_its_time() {
        let r = Reference::Setpoints(vec![point(5.0, [1.0, 2.0, 3.0]), point(6.0, [0.0; 3])]);
        assert!(close(&r.position(-1.0), [1.0, 2.0, 3.0]));
        assert!(close(&r.position(4.0), [1.0, 2.0, 3.0]));
        assert!(close(&r.position(5.5), [1.0, 2.0, 3.0]));
        assert!(close(&r.position(6.0), [0.0; 3]));
        assert!(close(&r.position(1e6), [0.0; 3]));
    }

    #[test]
    fn goal_is_constant() {
        let scenario = Scenario::load("obstacle-avoidance").unwrap();
        let r = Reference::from_spec(&scenario.reference);
        assert_eq!(r.goal(), Some(Vector3::new(1.0, 1.0, 1.0)));
        for t in [0.0, 3.3, 60.0] {
            assert!(close(&r.position(t), [1.0, 1.0, 1.0]));
        }
    }

    #[test]
    fn helix_of_the_tracking_scenario() {
        let scenario = Scenario::load("tracking").unwrap();
        let r = Reference::from_spec(&scenario.reference);
        assert!(close(&r.position(0.0), [1.0, 0.0, 2.0]));
        let t = 2.0 * std::f64::consts::PI; // ωt = π/2
        assert!(close(&r.position(t), [0.0, 1.0, 2.0 + 0.2 * t]));
        let t = 17.3;
        let p = r.position(t);
        assert!(close(
            &p,
            [(0.25 * t).cos(), (0.25 * t).sin(), 2.0 + 0.2 * t]
        ));

        let shifted = Reference::Helix {
            radius: 0.5,
            omega: 1.0,
            center: [1.0, -1.0],
            z0: 0.0,
            vz: 0.0,
        };
        assert!(close(&shifted.position(0.0), [1.5, -1.0, 0.0]));
    }

    #[test]
    fn path_interpolates_and_holds_both_ends() {
        let r = Reference::Path(vec![
            point(1.0, [0.0, 0.0, 1.0]),
            point(3.0, [2.0, 0.0, 1.0]),
            point(4.0, [2.0, 1.0, 1.0]),
        ]);
        assert!(close(&r.position(0.0), [0.0, 0.0, 1.0]));
        assert!(close(&r.position(1.0), [0.0, 0.0, 1.0]));
        assert!(close(&r.position(2.0), [1.0, 0.0, 1.0]));
        assert!(close(&r.position(3.0), [2.0, 0.0, 1.0]));
        assert!(close(&r.position(3.5), [2.0, 0.5, 1.0]));
        assert!(close(&r.position(4.0), [2.0, 1.0, 1.0]));
        assert!(close(&r.position(9.0), [2.0, 1.0, 1.0]));
        let single = Reference::Path(vec![point(1.0, [1.0, 2.0, 3.0])]);
        assert!(close(&single.position(0.0), [1.0, 2.0, 3.0]));
        assert!(close(&single.position(2.0), [1.0, 2.0, 3.0]));
    }

    #[test]
    fn reference_configuration_is_the_inverse_kinematics() {
        let scenario = Scenario::load("tracking").unwrap();
        let r = Reference::from_spec(&scenario.reference);
        for t in [0.0, 1.0, 12.5, 39.9] {
            let point = r.at(t);
            assert_eq!(point.q, kinematics::inverse(&point.p));
            assert!((kinematics::forward(&point.q) - point.p).norm() < 1e-9);
        }
    }

    #[test]
    fn window_stage_k_is_the_reference_at_t_plus_k_ts() {
        let scenario = Scenario::load("point-stabilization").unwrap();
        let r = Reference::from_spec(&scenario.reference);
        let mut window = [ReferencePoint::default(); 10];
        r.window_into(24.5, 0.1, &mut window);
        for (i, w) in window.iter().enumerate() {
            assert_eq!(*w, r.at(24.5 + (i + 1) as f64 * 0.1));
        }
        // Stages 1..4 are before the switch at 25 s, stage 5 (25.0) after.
        assert!(close(&window[3].p, [1.0, 1.0, 1.0]));
        assert!(close(&window[4].p, [1.0, 1.0, 2.0]));
        // An empty window is fine.
        r.window_into(0.0, 0.1, &mut []);
    }
}
