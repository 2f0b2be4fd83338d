//! Multi-section robots (SPEC §7): `n` constant-curvature sections in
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

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::kinematics;
use crate::types::Obstacle;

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
    #[error(
        "{given} proximal lengths make {} sections, more than the {MAX_SECTIONS} supported",
        given + 1
    )]
    TooManySections { given: usize },
    #[error("proximal length {index} must be a finite number > 0, got {value}")]
    BadLength { index: usize, value: f64 },
}

impl Default for SectionLayout {
    fn default() -> Self {
        Self::SINGLE
    }
}

impl SectionLayout {
    /// Today's robot: one growing section (SPEC §1).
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

/// Rotation `R_i = Rz(φ)·Ry(θ)·Rz(−φ)` of one section.
fn section_rotation(theta: f64, phi: f64) -> Matrix3<f64> {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    let rz = Matrix3::new(cp, -sp, 0.0, sp, cp, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(ct, 0.0, st, 0.0, 1.0, 0.0, -st, 0.0, ct);
    rz * ry * rz.transpose()
}

/// Translation `t_i` of a section of length `l` (SPEC §7; the one-section
/// tip of [`kinematics::forward`]).
fn section_translation(l: f64, theta: f64, phi: f64) -> Vector3<f64> {
    kinematics::forward(&Vector3::new(l, theta, phi))
}

/// Base frame of section `i`: `(R, t)` of `T_1·…·T_{i−1}` (identity for
/// the first section).
fn section_base<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    i: usize,
) -> (Matrix3<f64>, Vector3<f64>) {
    let mut r = Matrix3::identity();
    let mut t = Vector3::zeros();
    for j in 0..i {
        let (th, ph) = (
            q[SectionLayout::theta_index(j)],
            q[SectionLayout::phi_index(j)],
        );
        t += r * section_translation(layout.length(j, q[0]), th, ph);
        r *= section_rotation(th, ph);
    }
    (r, t)
}

/// Tip position `p = fk(q)` (m): the translation of `T_1·…·T_n`.
pub fn tip<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::forward(&Vector3::new(q[0], q[1], q[2]));
    }
    body_point(layout, q, layout.sections() - 1, 1.0)
}

/// Point of section `i`'s centreline at `σ ∈ [0, 1]` along it (SPEC §6 for
/// each section): section i's own arc `fk([σℓ_i, σθ_i, φ_i])` placed by
/// `T_1·…·T_{i−1}`. `σ = 1` of section i is `σ = 0` of section i + 1.
pub fn body_point<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::body_point(&Vector3::new(q[0], q[1], q[2]), sigma);
    }
    let (r, t) = section_base(layout, q, section);
    let th = q[SectionLayout::theta_index(section)];
    let ph = q[SectionLayout::phi_index(section)];
    t + r * section_translation(sigma * layout.length(section, q[0]), sigma * th, ph)
}

/// [`tip`] of a [`Shape`] (the layout says how many entries are used).
pub fn shape_tip(layout: &SectionLayout, q: &Shape) -> Vector3<f64> {
    match layout.sections() {
        1 => tip::<3>(layout, &q.fixed_rows::<3>(0).into_owned()),
        2 => tip::<5>(layout, &q.fixed_rows::<5>(0).into_owned()),
        3 => tip::<7>(layout, &q.fixed_rows::<7>(0).into_owned()),
        _ => tip::<9>(layout, q),
    }
}

/// [`body_point`] of a [`Shape`].
pub fn shape_body_point(
    layout: &SectionLayout,
    q: &Shape,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    match layout.sections() {
        1 => body_point::<3>(layout, &q.fixed_rows::<3>(0).into_owned(), section, sigma),
        2 => body_point::<5>(layout, &q.fixed_rows::<5>(0).into_owned(), section, sigma),
        3 => body_point::<7>(layout, &q.fixed_rows::<7>(0).into_owned(), section, sigma),
        _ => body_point::<9>(layout, q, section, sigma),
    }
}

/// Tip and task Jacobian `J = ∂p/∂q` (3 × NQ).
pub fn tip_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> (Vector3<f64>, SMatrix<f64, 3, NQ>) {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let (p, j) = kinematics::forward_jacobian(&Vector3::new(q[0], q[1], q[2]));
        return (p, SMatrix::from_fn(|r, c| j[(r, c)]));
    }
    todo!("multi-section tip Jacobian")
}

/// `[∇²x, ∇²y, ∇²z]` of the tip, each symmetric NQ × NQ.
pub fn tip_hessians<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> [SMatrix<f64, NQ, NQ>; 3] {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let h = kinematics::hessians(&Vector3::new(q[0], q[1], q[2]));
        return h.map(|h| SMatrix::from_fn(|r, c| h[(r, c)]));
    }
    todo!("multi-section tip Hessians")
}

/// `∂b/∂q` of section `section`'s centreline point at fixed σ (3 × NQ;
/// zero columns for the sections past it, and for `s` unless `section` is
/// the distal one).
pub fn body_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> SMatrix<f64, 3, NQ> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let j = kinematics::body_jacobian(&Vector3::new(q[0], q[1], q[2]), sigma);
        return SMatrix::from_fn(|r, c| j[(r, c)]);
    }
    todo!("multi-section body Jacobian")
}

/// `[∇²b_x, ∇²b_y, ∇²b_z]` of section `section`'s point at fixed σ, each
/// symmetric NQ × NQ.
pub fn body_hessians<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> [SMatrix<f64, NQ, NQ>; 3] {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let h = kinematics::body_hessians(&Vector3::new(q[0], q[1], q[2]), sigma);
        return h.map(|h| SMatrix::from_fn(|r, c| h[(r, c)]));
    }
    todo!("multi-section body Hessians")
}

/// `∂b/∂σ` of section `section` at σ (world frame; length `ℓ_i`).
pub fn body_tangent<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::body_tangent(&Vector3::new(q[0], q[1], q[2]), sigma);
    }
    todo!("multi-section body tangent")
}

/// `∂/∂q (∂b/∂σ)` of section `section` at fixed σ (3 × NQ).
pub fn body_tangent_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> SMatrix<f64, 3, NQ> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let j = kinematics::body_tangent_jacobian(&Vector3::new(q[0], q[1], q[2]), sigma);
        return SMatrix::from_fn(|r, c| j[(r, c)]);
    }
    todo!("multi-section body tangent Jacobian")
}

/// The point of the whole body centreline (every section) nearest to a
/// point `c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionClosest {
    /// Section (0-based) of the nearest point.
    pub section: usize,
    /// Arc parameter within that section, σ* ∈ [0, 1].
    pub sigma: f64,
    /// The nearest point (world frame).
    pub point: Vector3<f64>,
    /// `‖point − c‖`.
    pub distance: f64,
    /// `∂²/∂σ² ‖b(σ) − c‖` at σ* when σ* is interior to its section (as in
    /// [`kinematics::BodyClosest`]), else 0.
    pub d2_sigma: f64,
}

/// Exact nearest point of the body centreline to `c`: each section's own
/// [`kinematics::closest_body_point`] in that section's base frame, the
/// smallest distance wins (ties: the more proximal section).
pub fn closest_body_point<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    c: &Vector3<f64>,
) -> SectionClosest {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let b = kinematics::closest_body_point(&Vector3::new(q[0], q[1], q[2]), c);
        return SectionClosest {
            section: 0,
            sigma: b.sigma,
            point: b.point,
            distance: b.distance,
            d2_sigma: b.d2_sigma,
        };
    }
    todo!("multi-section closest body point")
}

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

/// Copy a 3 × NQ matrix into a 3 × [`MAX_DOF`] one (zero columns past NQ).
fn pad_columns<const NQ: usize>(j: &SMatrix<f64, 3, NQ>) -> SMatrix<f64, 3, MAX_DOF> {
    let mut out = SMatrix::<f64, 3, MAX_DOF>::zeros();
    out.fixed_columns_mut::<NQ>(0).copy_from(j);
    out
}

/// [`tip_jacobian`] of a [`Shape`]: the tip and `∂p/∂q`, zero columns past
/// the robot's `2n + 1`.
pub fn shape_tip_jacobian(
    layout: &SectionLayout,
    q: &Shape,
) -> (Vector3<f64>, SMatrix<f64, 3, MAX_DOF>) {
    dispatch!(layout, q, |v| {
        let (p, j) = tip_jacobian(layout, v);
        (p, pad_columns(&j))
    })
}

/// [`closest_body_point`] of a [`Shape`].
pub fn shape_closest_body_point(
    layout: &SectionLayout,
    q: &Shape,
    c: &Vector3<f64>,
) -> SectionClosest {
    dispatch!(layout, q, |v| closest_body_point(layout, v, c))
}

/// Smallest dense body clearance (SPEC §6, the measure of
/// [`crate::types::body_clearance`]) of every section over `obstacles`
/// (m; < 0 inside): for each obstacle, `‖b(σ) − c‖ − (r + r_body)` at
/// σ = i/[`crate::types::BODY_CLEARANCE_INTERVALS`] (i = 0..=256) of every
/// section, and the tip's `‖p − c‖ − (r + r_tip)`. `None` without
/// obstacles. For one section exactly [`crate::types::body_clearance`].
pub fn shape_body_clearance(
    layout: &SectionLayout,
    q: &Shape,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    if layout.sections() == 1 {
        return crate::types::body_clearance(&shape_head3(q), obstacles, body_radius, tip_radius);
    }
    todo!("multi-section body clearance")
}
