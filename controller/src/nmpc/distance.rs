//! The body's distance to an obstacle's centre, `d(q) = min_{i,σ}
//! ‖b_i(σ; q) − c‖` (docs/model.md §6, every section), with its gradient and
//! curvature: what the body rows and the swept rows linearise.

use nalgebra::{Matrix3, Vector3};
use sprout_common::Obstacle;
use sprout_common::sections::{self, SectionClosest, SectionLayout};

use super::prediction::{Block, Q};

/// `∇d(q)` of the body distance `d(q) = min_{i,σ} ‖b_i(σ; q) − c‖`
/// (Danskin: the gradient at the minimiser (i*, σ*)).
pub(super) fn body_distance_gradient<const NQ: usize>(
    layout: &SectionLayout,
    q: &Q<NQ>,
    o: &Obstacle,
) -> Q<NQ> {
    let (cl, nvec) = body_geometry(layout, q, o);
    sections::body_jacobian(layout, q, cl.section, cl.sigma).transpose() * nvec
}

/// `∇²d(q)` of the body distance. At fixed σ, with `F = ‖b(σ; q) − c‖`:
/// `∇²F = Bᵀ(I − nnᵀ)B/h + Σ n_i ∇²b_i`. An interior σ* moves with q and
/// adds the envelope term `−v vᵀ/F_σσ`, `v = ∂²F/∂q∂σ = B_σᵀ n + Bᵀ b_σ/h`
/// (`nᵀ b_σ = 0` there). All at the nearest section i*; a nearest point
/// at a joint between sections is an end of both (no envelope term), and
/// the two sections' points agree there for every q, so either gives the
/// same gradient.
pub(super) fn body_distance_hessian<const NQ: usize>(
    layout: &SectionLayout,
    q: &Q<NQ>,
    o: &Obstacle,
) -> Block<NQ> {
    let (cl, nvec) = body_geometry(layout, q, o);
    let (i, sigma) = (cl.section, cl.sigma);
    let h = cl.distance.max(1e-9);
    let bj = sections::body_jacobian(layout, q, i, sigma);
    let proj = Matrix3::identity() - nvec * nvec.transpose();
    let mut hess = bj.transpose() * proj * bj / h;
    let bh = sections::body_hessians(layout, q, i, sigma);
    for (i, hi) in bh.iter().enumerate() {
        hess += hi * nvec[i];
    }
    if cl.d2_sigma > 0.0 {
        let bs = sections::body_tangent_jacobian(layout, q, i, sigma);
        let v = bs.transpose() * nvec
            + bj.transpose() * sections::body_tangent(layout, q, i, sigma) / h;
        hess -= v * v.transpose() / cl.d2_sigma;
    }
    hess
}

/// Geometry of a body row at the plan: nearest point over every section,
/// unit normal from the centre, and the distance.
pub(super) fn body_geometry<const NQ: usize>(
    layout: &SectionLayout,
    q: &Q<NQ>,
    o: &Obstacle,
) -> (SectionClosest, Vector3<f64>) {
    let c = o.center_vector();
    let cl = sections::closest_body_point(layout, q, &c);
    let v = cl.point - c;
    (cl, v / v.norm().max(1e-12))
}
