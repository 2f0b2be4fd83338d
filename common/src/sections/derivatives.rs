//! Exact first and second derivatives of a body point through the chain
//! of section frames (docs/model.md §7).

use nalgebra::{SMatrix, SVector, Vector3};

use super::SectionLayout;
use super::frames::{Frames, section_q};
use crate::kinematics;

/// Where a pair's second derivative goes: both (a, b) and (b, a).
fn set_pair<const NQ: usize>(
    h: &mut [SMatrix<f64, NQ, NQ>; 3],
    a: usize,
    b: usize,
    v: &Vector3<f64>,
) {
    for (c, hc) in h.iter_mut().enumerate() {
        hc[(a, b)] = v[c];
        hc[(b, a)] = v[c];
    }
}

/// Point `b` of section `k` at σ, its Jacobian `∂b/∂q` and (when `hess`
/// is given) its Hessians, exactly (docs/model.md §7).
///
/// With `o_j`, `R̄_j` the base frame of section j and `U_j = b − o_{j+1}`:
/// for j < k, `∂b/∂θ_j = R̄_j ∂t_j/∂θ + ω_θ × U_j` and
/// `∂b/∂φ_j = R̄_j ∂t_j/∂φ + ω_φ × U_j` ([`Frames::omegas`]); section k's
/// own columns are `R̄_k` times [`kinematics::body_jacobian`]'s (`s` only
/// when k is the distal section). Second derivatives: a pair (a, b) with
/// a of section i < j, b of section j, is `ω_a × ∂b/∂q_b` (angle a turns
/// everything after section i rigidly); within a section j < k the closed
/// forms below; within section k `R̄_k` times
/// [`kinematics::body_hessians`]'s. No allocation: fixed-size arrays of
/// [`MAX_SECTIONS`] frames.
pub(super) fn point_derivatives<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    k: usize,
    sigma: f64,
    mut hess: Option<&mut [SMatrix<f64, NQ, NQ>; 3]>,
) -> (Vector3<f64>, SMatrix<f64, 3, NQ>) {
    let n = (NQ - 1) / 2;
    debug_assert!(k < n);
    let distal = k + 1 == n;
    let fr = Frames::new(layout, q, k);
    let ra = fr.rot[k];
    let qk = section_q(layout, q, k);
    let qs = Vector3::new(sigma * qk[0], sigma * qk[1], qk[2]);
    let (f, jl) = kinematics::forward_jacobian(&qs);
    let p = fr.org[k] + ra * f;

    let mut jac = SMatrix::<f64, 3, NQ>::zeros();
    let (ik_th, ik_ph) = (SectionLayout::theta_index(k), SectionLayout::phi_index(k));
    // Section k's own columns (kinematics::body_jacobian: s, θ scaled by σ).
    jac.set_column(ik_th, &(ra * jl.column(1) * sigma));
    jac.set_column(ik_ph, &(ra * jl.column(2)));
    if distal {
        jac.set_column(0, &(ra * jl.column(0) * sigma));
    }
    if let Some(h) = hess.as_deref_mut() {
        for hc in h.iter_mut() {
            hc.fill(0.0);
        }
        // Section k's own block: R̄_k · kinematics::body_hessians.
        let hl = kinematics::hessians(&qs);
        let scale = [sigma, sigma, 1.0];
        let index = [0, ik_th, ik_ph];
        for a in 0..3 {
            for b in a..3 {
                if !distal && (a == 0 || b == 0) {
                    continue;
                }
                let local = Vector3::new(hl[0][(a, b)], hl[1][(a, b)], hl[2][(a, b)]);
                set_pair(h, index[a], index[b], &(ra * local * (scale[a] * scale[b])));
            }
        }
    }
    // ω of every upstream column (by q index).
    let mut omega = [Vector3::zeros(); NQ];
    for j in 0..k {
        let loc = fr.local[j].as_ref().expect("upstream section");
        let (w_th, w_ph) = fr.omegas(j);
        let u = p - fr.org[j + 1];
        let (it, ip) = (SectionLayout::theta_index(j), SectionLayout::phi_index(j));
        let wu_th = w_th.cross(&u);
        let wu_ph = w_ph.cross(&u);
        jac.set_column(it, &(fr.rot[j] * loc.t_th + wu_th));
        jac.set_column(ip, &(fr.rot[j] * loc.t_ph + wu_ph));
        omega[it] = w_th;
        omega[ip] = w_ph;
        if let Some(h) = hess.as_deref_mut() {
            // ∂²R/∂θ² = [e_φ]×²R, ∂²R/∂θ∂φ = ([−e_ρ]× + [e_φ]×[Ω]×)R and
            // ∂²R/∂φ² = ([−e_z × m]× + [Ω]×²)R with Ω = e_z − m, m = R e_z,
            // applied to the rest of the chain (R·w = U in the base frame),
            // everything rotated to the world by R̄_j.
            let z = fr.rot[j].column(2).into_owned();
            let m = fr.rot[j + 1].column(2).into_owned();
            let e_rho = fr.rot[j] * loc.e_rho;
            let h_thth = fr.rot[j] * loc.t_thth + w_th.cross(&wu_th);
            let h_thph = fr.rot[j] * loc.t_thph - e_rho.cross(&u) + w_th.cross(&wu_ph);
            let h_phph = fr.rot[j] * loc.t_phph - z.cross(&m).cross(&u) + w_ph.cross(&wu_ph);
            set_pair(h, it, it, &h_thth);
            set_pair(h, it, ip, &h_thph);
            set_pair(h, ip, ip, &h_phph);
        }
    }
    if let Some(h) = hess {
        // Pairs from different sections i < j ≤ k: ω_a × ∂b/∂q_b.
        for (a, w) in omega.iter().enumerate().take(2 * k + 1).skip(1) {
            let after = 2 * ((a - 1) / 2) + 3; // first column of the next section
            for b in after..=2 * k + 2 {
                set_pair(h, a, b, &w.cross(&jac.column(b).into_owned()));
            }
            if distal {
                set_pair(h, a, 0, &w.cross(&jac.column(0).into_owned()));
            }
        }
    }
    (p, jac)
}
