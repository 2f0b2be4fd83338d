//! Multi-section robots (docs/model.md §7): `n` constant-curvature sections in
//! series, base to tip. Section i (0-based here) has length `ℓ_i`, bending
//! angle `θ_i` and plane angle `φ_i` in the frame at the end of section
//! i − 1; the proximal lengths are fixed, the distal one is the state `s`.
//!
//! Configuration `q = [s, θ_1, φ_1, …, θ_n, φ_n]` (dimension `2n + 1`).
//! Outside the controller's inner math a configuration travels as a
//! [`Shape`]: `MAX_DOF` entries, the ones past `2n + 1` zero. The math is
//! generic over the dimension `NQ = 2n + 1` so that the one-section robot
//! keeps its 3×3 code path: for `NQ = 3` every function here is exactly the
//! function of the same name in [`crate::kinematics`] (bit for bit).
//!
//! The layout is here; `frames` chains the sections' transforms,
//! `derivatives` differentiates a body point through that chain, `forward`
//! is the public kinematics and Jacobians built on it, `clearance` the
//! nearest body point and the dense clearance to obstacles, `speed` the
//! bound on the body's motion along a configuration segment.

use nalgebra::{SVector, Vector3};

/// Call `$f::<NQ>` on the first `2n + 1` entries of a [`Shape`].
macro_rules! dispatch {
    ($layout:expr, $q:expr, |$v:ident| $body:expr) => {
        match $layout.sections() {
            1 => {
                let $v = &$q.fixed_rows::<3>(0).into_owned();
                $body
            }
            2 => {
                let $v = &$q.fixed_rows::<5>(0).into_owned();
                $body
            }
            3 => {
                let $v = &$q.fixed_rows::<7>(0).into_owned();
                $body
            }
            _ => {
                let $v: &SVector<f64, 9> = $q;
                $body
            }
        }
    };
}

mod bend;
mod clearance;
mod derivatives;
mod forward;
mod frames;
mod speed;

pub use bend::{acceleration_bound, segment_acceleration_bound};
pub use clearance::{
    SectionClosest, closest_body_point, shape_body_clearance, shape_closest_body_point,
};
pub use forward::{
    body_hessians, body_jacobian, body_point, body_tangent, body_tangent_jacobian,
    shape_body_point, shape_body_point_jacobian, shape_tip, shape_tip_jacobian, tip, tip_hessians,
    tip_jacobian,
};
pub use speed::{SpeedBound, VERSINE_RATIO_MAX, segment_speed_bound};

/// Most sections a robot may have (messages carry this many).
pub const MAX_SECTIONS: usize = 4;
/// Largest configuration dimension `2·MAX_SECTIONS + 1`.
pub const MAX_DOF: usize = 2 * MAX_SECTIONS + 1;

/// A configuration `q` or an input `u = q̇` of up to [`MAX_SECTIONS`]
/// sections, zero past the robot's `2n + 1` entries.
pub type Shape = SVector<f64, MAX_DOF>;

/// `q` (or `u`) of a one-section robot as a [`Shape`].
pub fn shape_from3(v: &Vector3<f64>) -> Shape {
    let mut q = Shape::zeros();
    q.fixed_rows_mut::<3>(0).copy_from(v);
    q
}

/// The first three entries `[s, θ_1, φ_1]`.
pub fn shape_head3(q: &Shape) -> Vector3<f64> {
    Vector3::new(q[0], q[1], q[2])
}

/// The robot's fixed geometry: how many sections, and the lengths of the
/// proximal ones (the distal length is the state `s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionLayout {
    sections: usize,
    /// `ℓ_1 … ℓ_{n−1}`; unused entries zero.
    proximal: [f64; MAX_SECTIONS - 1],
}

/// Why a [`SectionLayout`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// More proximal lengths than messages have room for
    /// ([`MAX_SECTIONS`] sections).
    #[error(
        "{given} proximal lengths make {} sections, more than the {MAX_SECTIONS} supported",
        given + 1
    )]
    TooManySections {
        /// How many were given.
        given: usize,
    },
    /// A proximal length that is not a finite positive number.
    #[error("proximal length {index} must be a finite number > 0, got {value}")]
    BadLength {
        /// Its position in the list (0-based).
        index: usize,
        /// The value given.
        value: f64,
    },
}

impl Default for SectionLayout {
    fn default() -> Self {
        Self::SINGLE
    }
}

impl SectionLayout {
    /// Today's robot: one growing section (docs/model.md §1).
    pub const SINGLE: Self = Self {
        sections: 1,
        proximal: [0.0; MAX_SECTIONS - 1],
    };

    /// `proximal` = `ℓ_1 … ℓ_{n−1}` (n − 1 entries, each > 0).
    pub fn new(proximal: &[f64]) -> Result<Self, LayoutError> {
        if proximal.len() > MAX_SECTIONS - 1 {
            return Err(LayoutError::TooManySections {
                given: proximal.len(),
            });
        }
        let mut out = [0.0; MAX_SECTIONS - 1];
        for (index, &value) in proximal.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(LayoutError::BadLength { index, value });
            }
            out[index] = value;
        }
        Ok(Self {
            sections: proximal.len() + 1,
            proximal: out,
        })
    }

    /// Number of sections n (1..=[`MAX_SECTIONS`]).
    pub fn sections(&self) -> usize {
        self.sections
    }

    /// Configuration dimension `2n + 1`.
    pub fn dof(&self) -> usize {
        2 * self.sections + 1
    }

    /// `ℓ_1 … ℓ_{n−1}`.
    pub fn proximal(&self) -> &[f64] {
        &self.proximal[..self.sections - 1]
    }

    /// Length of section `i` (0-based) when the distal length is `s`.
    pub fn length(&self, i: usize, s: f64) -> f64 {
        if i + 1 == self.sections {
            s
        } else {
            self.proximal[i]
        }
    }

    /// Index of `θ_i` in q (section `i` 0-based).
    pub const fn theta_index(i: usize) -> usize {
        1 + 2 * i
    }

    /// Index of `φ_i` in q (section `i` 0-based).
    pub const fn phi_index(i: usize) -> usize {
        2 + 2 * i
    }
}
