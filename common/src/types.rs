//! Domain types shared by every crate. Units: m, rad, m/s, rad/s, s.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::sections::{MAX_DOF, SectionLayout, Shape};

macro_rules! vec3_type {
    ($(#[$doc:meta])* $name:ident { $a:ident, $b:ident, $c:ident }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(missing_docs)] // the components are named by the type's doc
        pub struct $name {
            pub $a: f64,
            pub $b: f64,
            pub $c: f64,
        }

        impl $name {
            /// From the three components, in order.
            pub const fn new($a: f64, $b: f64, $c: f64) -> Self {
                Self { $a, $b, $c }
            }
            /// As the `Vector3` the math works on.
            pub fn to_vector(&self) -> Vector3<f64> {
                Vector3::new(self.$a, self.$b, self.$c)
            }
            /// From the `Vector3` the math works on.
            pub fn from_vector(v: &Vector3<f64>) -> Self {
                Self { $a: v[0], $b: v[1], $c: v[2] }
            }
            /// As a plain array (messages, JSON).
            pub fn to_array(&self) -> [f64; 3] {
                [self.$a, self.$b, self.$c]
            }
            /// Every component finite.
            pub fn is_finite(&self) -> bool {
                self.$a.is_finite() && self.$b.is_finite() && self.$c.is_finite()
            }
        }
    };
}

vec3_type!(
    /// Robot configuration `q = [s, θ, φ]` by name: arc length (m), bending
    /// angle (rad), bending-plane angle (rad) of one section (the scenario's
    /// `initial` is [`crate::scenario::InitialShape`], any number of
    /// sections). The math works on `Vector3` (see [`crate::kinematics`]).
    Configuration { s, theta, phi }
);
/// The one validity rule for a growth input `u = [ṡ, θ̇, φ̇]`, wherever it
/// comes from (solver, message, device): every component finite. An input
/// that breaks it is replaced as a whole by the safe input `u = 0` — a NaN
/// has no nearest valid value, and keeping the finite components of a
/// corrupted command would move the robot in a direction nobody chose.
pub fn valid_input(u: &Vector3<f64>) -> bool {
    u.iter().all(|v| v.is_finite())
}

/// `u` clamped into `[lo, hi]` per component; `u = 0` (clamped) when `u` is
/// not [`valid_input`].
pub fn clamp_input(u: &Vector3<f64>, lo: &[f64; 3], hi: &[f64; 3]) -> Vector3<f64> {
    let u = if valid_input(u) { *u } else { Vector3::zeros() };
    Vector3::from_fn(|i, _| u[i].clamp(lo[i], hi[i]))
}

/// Box bounds on inputs, configuration and tip position.
///
/// Defaults are the report's §2.3.3 limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bounds {
    /// Lower input bound `[ṡ, θ̇, φ̇]`; `ṡ ≥ 0` is the robot's growth rule.
    pub u_min: [f64; 3],
    /// Upper input bound `[ṡ, θ̇, φ̇]`.
    pub u_max: [f64; 3],
    /// Lower configuration bound `[s, θ, φ]`.
    pub q_min: [f64; 3],
    /// Upper configuration bound `[s, θ, φ]`.
    pub q_max: [f64; 3],
    /// Lower tip workspace bound `[x, y, z]`.
    pub p_min: [f64; 3],
    /// Upper tip workspace bound `[x, y, z]`.
    pub p_max: [f64; 3],
}

impl Default for Bounds {
    fn default() -> Self {
        use std::f64::consts::PI;
        Self {
            u_min: [0.0, -PI / 10.0, -PI / 10.0],
            u_max: [0.1, PI / 10.0, PI / 10.0],
            q_min: [0.0, -PI, -PI],
            q_max: [10.0, PI, PI],
            p_min: [-4.0; 3],
            p_max: [4.0; 3],
        }
    }
}

impl Bounds {
    /// No bounds at all (the report's "without constraints" mode).
    pub fn unbounded() -> Self {
        Self {
            u_min: [f64::NEG_INFINITY; 3],
            u_max: [f64::INFINITY; 3],
            q_min: [f64::NEG_INFINITY; 3],
            q_max: [f64::INFINITY; 3],
            p_min: [f64::NEG_INFINITY; 3],
            p_max: [f64::INFINITY; 3],
        }
    }

    /// Clamp an input into `[u_min, u_max]` ([`clamp_input`]).
    pub fn saturate_input(&self, u: &Vector3<f64>) -> Vector3<f64> {
        clamp_input(u, &self.u_min, &self.u_max)
    }

    /// Largest violation of the configuration and tip bounds at `(q, p)`
    /// (absolute; 0 when inside).
    pub fn state_violation(&self, q: &Vector3<f64>, p: &Vector3<f64>) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..3 {
            worst = worst.max(self.q_min[i] - q[i]).max(q[i] - self.q_max[i]);
            worst = worst.max(self.p_min[i] - p[i]).max(p[i] - self.p_max[i]);
        }
        worst
    }

    /// Largest violation of the input bounds by `u` (absolute; 0 when inside).
    pub fn input_violation(&self, u: &Vector3<f64>) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..3 {
            worst = worst.max(self.u_min[i] - u[i]).max(u[i] - self.u_max[i]);
        }
        worst
    }
}

impl Bounds {
    /// These bounds for a robot of `layout` (docs/model.md §7): `s`/`ṡ` from entry
    /// `[0]`, every section's `θ_i`, `θ̇_i` from `[1]` and `φ_i`, `φ̇_i` from
    /// `[2]`; entries past `2n + 1` are `0..0`.
    pub fn for_layout(&self, layout: &SectionLayout) -> ShapeBounds {
        let spread = |v: &[f64; 3]| {
            Shape::from_fn(|i, _| match i {
                0 => v[0],
                i if i < layout.dof() => v[2 - i % 2],
                _ => 0.0,
            })
        };
        ShapeBounds {
            u_min: spread(&self.u_min),
            u_max: spread(&self.u_max),
            q_min: spread(&self.q_min),
            q_max: spread(&self.q_max),
            p_min: self.p_min,
            p_max: self.p_max,
        }
    }
}

/// Box bounds of a robot of any [`SectionLayout`] (docs/model.md §7): inputs and
/// configuration as [`Shape`]s (`[s, θ_1, φ_1, …]`; entries past `2n + 1`
/// are `0..0`, so saturation keeps the padding zero), tip workspace as in
/// [`Bounds`]. Built by [`Bounds::for_layout`] or
/// [`crate::Scenario::shape_bounds`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeBounds {
    /// Lower input bound `[ṡ, θ̇_1, φ̇_1, …]`.
    pub u_min: Shape,
    /// Upper input bound.
    pub u_max: Shape,
    /// Lower configuration bound `[s, θ_1, φ_1, …]`.
    pub q_min: Shape,
    /// Upper configuration bound.
    pub q_max: Shape,
    /// Lower tip workspace bound `[x, y, z]`.
    pub p_min: [f64; 3],
    /// Upper tip workspace bound `[x, y, z]`.
    pub p_max: [f64; 3],
}

/// [`valid_input`] for a [`Shape`]: every entry (padding included) finite.
pub fn valid_shape_input(u: &Shape) -> bool {
    u.iter().all(|v| v.is_finite())
}

impl ShapeBounds {
    /// No bounds on the robot's `2n + 1` entries (`constraints = false`);
    /// the padding stays `0..0`.
    pub fn unbounded(layout: &SectionLayout) -> Self {
        let inf = |sign: f64| {
            Shape::from_fn(|i, _| {
                if i < layout.dof() {
                    sign * f64::INFINITY
                } else {
                    0.0
                }
            })
        };
        Self {
            u_min: inf(-1.0),
            u_max: inf(1.0),
            q_min: inf(-1.0),
            q_max: inf(1.0),
            p_min: [f64::NEG_INFINITY; 3],
            p_max: [f64::INFINITY; 3],
        }
    }

    /// `u` clamped into `[u_min, u_max]` per entry; `u = 0` (clamped) when
    /// any entry is not finite (the rule of [`clamp_input`]).
    pub fn saturate_input(&self, u: &Shape) -> Shape {
        let u = if valid_shape_input(u) {
            *u
        } else {
            Shape::zeros()
        };
        Shape::from_fn(|i, _| u[i].clamp(self.u_min[i], self.u_max[i]))
    }

    /// Largest violation of the configuration bounds (the robot's `2n + 1`
    /// entries) and the tip bounds at `(q, p)` (absolute; 0 when inside).
    pub fn state_violation(&self, layout: &SectionLayout, q: &Shape, p: &Vector3<f64>) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..layout.dof().min(MAX_DOF) {
            worst = worst.max(self.q_min[i] - q[i]).max(q[i] - self.q_max[i]);
        }
        for i in 0..3 {
            worst = worst.max(self.p_min[i] - p[i]).max(p[i] - self.p_max[i]);
        }
        worst
    }

    /// Largest violation of the input bounds by `u` (the robot's `2n + 1`
    /// entries; absolute, 0 when inside).
    pub fn input_violation(&self, layout: &SectionLayout, u: &Shape) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..layout.dof().min(MAX_DOF) {
            worst = worst.max(self.u_min[i] - u[i]).max(u[i] - self.u_max[i]);
        }
        worst
    }
}

/// A spherical keep-out zone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre (m).
    pub center: [f64; 3],
    /// Radius (m).
    pub radius: f64,
}

impl Obstacle {
    /// The centre as the math's vector.
    pub fn center_vector(&self) -> Vector3<f64> {
        Vector3::from(self.center)
    }

    /// Signed clearance of a tip of radius `tip_radius` at `p` (m; < 0 inside).
    pub fn clearance(&self, p: &Vector3<f64>, tip_radius: f64) -> f64 {
        (p - self.center_vector()).norm() - self.radius - tip_radius
    }

    /// Dense body clearance of docs/model.md §6 for configuration `q`: the smallest
    /// `‖b(σ) − c‖ − (r + r_body)` over σ = i/[`BODY_CLEARANCE_INTERVALS`]
    /// (i = 0..=256, base and tip included), and the tip's own
    /// `‖p − c‖ − (r + r_tip)` (m; < 0 inside). A measure, independent of
    /// how the controller enforces it.
    pub fn body_clearance(&self, q: &Vector3<f64>, body_radius: f64, tip_radius: f64) -> f64 {
        let c = self.center_vector();
        let mut worst = self.clearance(&crate::kinematics::forward(q), tip_radius);
        for i in 0..=BODY_CLEARANCE_INTERVALS {
            let sigma = i as f64 / BODY_CLEARANCE_INTERVALS as f64;
            let b = crate::kinematics::body_point(q, sigma);
            worst = worst.min((b - c).norm() - self.radius - body_radius);
        }
        worst
    }
}

/// Grid intervals of the dense body clearance ([`Obstacle::body_clearance`]):
/// 257 points along the arc (docs/model.md §6 asks for ≥ 200), plus the tip.
pub const BODY_CLEARANCE_INTERVALS: usize = 256;

/// Smallest dense body clearance of `q` over `obstacles` (m); `None`
/// without obstacles.
pub fn body_clearance(
    q: &Vector3<f64>,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    obstacles
        .iter()
        .map(|o| o.body_clearance(q, body_radius, tip_radius))
        .reduce(f64::min)
}

/// Diagonal weights of the OCP (docs/model.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    /// Stage weights over `[x, y, z, s, θ, φ]`.
    pub q: [f64; 6],
    /// Input (or input-change) weights over `[ṡ, θ̇, φ̇]`; for several
    /// sections (docs/model.md §7) `r[1]` weights every `θ̇_i` and `r[2]` every
    /// `φ̇_i`, as the bounds spread.
    pub r: [f64; 3],
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            q: [1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
            r: [0.5, 0.5, 0.5],
        }
    }
}

/// One reference sample `r = [p_ref; q_ref]`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReferencePoint {
    /// Tip position `p_ref` (m).
    pub p: Vector3<f64>,
    /// Configuration `q_ref = inverse(p_ref)`, for configuration weights.
    pub q: Vector3<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_input_with_any_non_finite_component_is_replaced_by_zero() {
        let (lo, hi) = ([0.0, -1.0, -1.0], [0.1, 1.0, 1.0]);
        assert!(valid_input(&Vector3::new(0.05, -0.2, 0.3)));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let u = Vector3::new(0.05, bad, 0.3);
            assert!(!valid_input(&u));
            assert_eq!(clamp_input(&u, &lo, &hi), Vector3::zeros());
        }
        assert_eq!(
            clamp_input(&Vector3::new(0.5, -3.0, 0.2), &lo, &hi),
            Vector3::new(0.1, -1.0, 0.2)
        );
        let b = Bounds::default();
        assert_eq!(
            b.saturate_input(&Vector3::new(f64::NAN, 0.0, 0.0)),
            Vector3::zeros()
        );
    }
}
