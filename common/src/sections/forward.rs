//! Forward kinematics of a multi-section robot: the tip, any body point and
//! tangent, with their Jacobians and Hessians; generic over `NQ` and for a
//! [`Shape`].

use nalgebra::{SMatrix, SVector, Vector3};

use super::derivatives::point_derivatives;
use super::frames::{Frames, section_q};
use super::{MAX_DOF, SectionLayout, Shape};
use crate::kinematics;

/// Tip position `p = fk(q)` (m): the translation of `T_1·…·T_n`.
pub fn tip<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::forward(&Vector3::new(q[0], q[1], q[2]));
    }
    body_point(layout, q, layout.sections() - 1, 1.0)
}

/// Point of section `i`'s centreline at `σ ∈ [0, 1]` along it (docs/model.md §6
/// for each section): section i's own arc `fk([σℓ_i, σθ_i, φ_i])` placed by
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
    let fr = Frames::new(layout, q, section);
    let qk = section_q(layout, q, section);
    fr.org[section] + fr.rot[section] * kinematics::body_point(&qk, sigma)
}

/// [`tip`] of a [`Shape`] (the layout says how many entries are used).
pub fn shape_tip(layout: &SectionLayout, q: &Shape) -> Vector3<f64> {
    dispatch!(layout, q, |v| tip(layout, v))
}

/// [`body_point`] of a [`Shape`].
pub fn shape_body_point(
    layout: &SectionLayout,
    q: &Shape,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    dispatch!(layout, q, |v| body_point(layout, v, section, sigma))
}

/// Tip and task Jacobian `J = ∂p/∂q` (3 × NQ).
pub fn tip_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> (Vector3<f64>, SMatrix<f64, 3, NQ>) {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let (p, j) = kinematics::forward_jacobian(&Vector3::new(q[0], q[1], q[2]));
        return (p, SMatrix::from_column_slice(j.as_slice()));
    }
    point_derivatives(layout, q, layout.sections() - 1, 1.0, None)
}

/// `[∇²x, ∇²y, ∇²z]` of the tip, each symmetric NQ × NQ.
pub fn tip_hessians<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> [SMatrix<f64, NQ, NQ>; 3] {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let h = kinematics::hessians(&Vector3::new(q[0], q[1], q[2]));
        return h.map(|h| SMatrix::from_column_slice(h.as_slice()));
    }
    let mut h = [SMatrix::zeros(); 3];
    point_derivatives(layout, q, layout.sections() - 1, 1.0, Some(&mut h));
    h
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
        return SMatrix::from_column_slice(j.as_slice());
    }
    point_derivatives(layout, q, section, sigma, None).1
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
        return h.map(|h| SMatrix::from_column_slice(h.as_slice()));
    }
    let mut h = [SMatrix::zeros(); 3];
    point_derivatives(layout, q, section, sigma, Some(&mut h));
    h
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
    let fr = Frames::new(layout, q, section);
    fr.rot[section] * kinematics::body_tangent(&section_q(layout, q, section), sigma)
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
        return SMatrix::from_column_slice(j.as_slice());
    }
    // ∂b/∂σ = R̄_k·τ_k(σ): section k's own columns are R̄_k times
    // kinematics::body_tangent_jacobian's, an upstream angle a turns it as
    // ω_a × (∂b/∂σ) (see `Frames::omegas`).
    let k = section;
    let fr = Frames::new(layout, q, k);
    let ra = fr.rot[k];
    let qk = section_q(layout, q, k);
    let tangent = ra * kinematics::body_tangent(&qk, sigma);
    let jl = kinematics::body_tangent_jacobian(&qk, sigma);
    let mut jac = SMatrix::<f64, 3, NQ>::zeros();
    jac.set_column(SectionLayout::theta_index(k), &(ra * jl.column(1)));
    jac.set_column(SectionLayout::phi_index(k), &(ra * jl.column(2)));
    if k + 1 == layout.sections() {
        jac.set_column(0, &(ra * jl.column(0)));
    }
    for j in 0..k {
        let (w_th, w_ph) = fr.omegas(j);
        jac.set_column(SectionLayout::theta_index(j), &w_th.cross(&tangent));
        jac.set_column(SectionLayout::phi_index(j), &w_ph.cross(&tangent));
    }
    jac
}

/// Copy a 3 × NQ matrix into a 3 × [`MAX_DOF`] one (zero columns past NQ).
fn pad_columns<const NQ: usize>(j: &SMatrix<f64, 3, NQ>) -> SMatrix<f64, 3, MAX_DOF> {
    let mut out = SMatrix::<f64, 3, MAX_DOF>::zeros();
    out.fixed_columns_mut::<NQ>(0).copy_from(j);
    out
}

/// [`body_point`] and [`body_jacobian`] of a [`Shape`]: the point of
/// section `section` at `σ` and its `∂b/∂q`, zero columns past the robot's
/// `2n + 1`.
pub fn shape_body_point_jacobian(
    layout: &SectionLayout,
    q: &Shape,
    section: usize,
    sigma: f64,
) -> (Vector3<f64>, SMatrix<f64, 3, MAX_DOF>) {
    dispatch!(layout, q, |v| {
        let p = body_point(layout, v, section, sigma);
        let j = body_jacobian(layout, v, section, sigma);
        (p, pad_columns(&j))
    })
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
