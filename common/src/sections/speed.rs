//! How fast the body can move along a straight configuration segment
//! (docs/model.md §6, §7): the bound `M` behind every check of the motion
//! between two configurations (the planner's segment certificate, the
//! controller's rows between consecutive stages).
//!
//! Along `q(λ) = a + λ(b − a)`, λ ∈ [0, 1], every body point (the tip
//! included) moves at most `M = Σ_i L_i |Δq_i|` per unit λ, so any
//! distance from the body to a fixed point is `M`-Lipschitz in λ. With
//! `ℓ_j` the section lengths (the distal one at the larger end's `s`),
//! `A_j = Σ_{i>j} ℓ_i` the body beyond section j and
//! `θ̄_j = max(|θ_j(a)|, |θ_j(b)|)`: `‖∂b/∂s‖ ≤ 1`,
//! `‖∂b/∂θ_j‖ ≤ ℓ_j/2 + A_j` (the section's own arc moves ≤ ℓ/2, the rest
//! turns about a unit axis) and
//! `‖∂b/∂φ_j‖ ≤ ℓ_j·min(θ̄_j/2, c_max) + min(θ̄_j, 2)·A_j` (the arc's
//! distance from its base axis; the rest turns at `‖z_j − z_{j+1}‖ =
//! 2|sin(θ_j/2)|`).
//!
//! [`segment_speed_bound`] takes a smoothing `ε ≥ 0`: each `|Δq_i|`
//! becomes `(Δq_i² + ε²)/(2ε)` where `|Δq_i| < ε` (≥ `|Δq_i|`, equal
//! beyond ε, C¹ with curvature 1/ε), each `|θ|`, `max` and `min` a smooth
//! function never below it (`√(x² + ε²)`,
//! `(a + b)/2 + √(((a − b)/2)² + ε²)`,
//! `(a + b)/2 − √(((a − b)/2)² + ε²) + ε`), and every coefficient grows
//! with `s̄` and `θ̄`, so the smooth bound is still an upper bound, larger
//! by `O(ε)` (at most ε/2 per unit coefficient for a step at rest);
//! ε = 0 is the exact (non-smooth) bound.

use nalgebra::{SMatrix, SVector};

use super::SectionLayout;

/// Largest value of `c(θ) = (1 − cos θ)/θ` (at θ ≈ 2.3311), rounded up.
pub const VERSINE_RATIO_MAX: f64 = 0.7247;

/// [`segment_speed_bound`]'s value and its gradients with respect to
/// both ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedBound<const NQ: usize> {
    /// `M` (m per unit λ).
    pub value: f64,
    /// `∂M/∂a`.
    pub d_a: SVector<f64, NQ>,
    /// `∂M/∂b`.
    pub d_b: SVector<f64, NQ>,
    /// `∂²M/∂b²` (symmetric; where M is twice differentiable, which for
    /// ε > 0 is everywhere but `|Δq_i| = ε`).
    pub hess_b: SMatrix<f64, NQ, NQ>,
}

/// `|x|` smoothed by ε, with its derivative (the sign at ε = 0).
fn soft_abs(x: f64, eps: f64) -> (f64, f64) {
    if eps == 0.0 {
        let d = if x > 0.0 {
            1.0
        } else if x < 0.0 {
            -1.0
        } else {
            0.0
        };
        return (x.abs(), d);
    }
    let v = (x * x + eps * eps).sqrt();
    (v, x / v)
}

/// `∂²/∂x²` of [`soft_abs`] (0 at ε = 0, where it is not defined at 0).
fn soft_abs_dd(x: f64, eps: f64) -> f64 {
    if eps == 0.0 {
        return 0.0;
    }
    let v = (x * x + eps * eps).sqrt();
    eps * eps / (v * v * v)
}

/// `|x|` from above, exact beyond ε and quadratic within (the Huber
/// function plus ε/2), with its first and second derivatives.
fn step_abs(x: f64, eps: f64) -> (f64, f64, f64) {
    if x.abs() >= eps {
        let d = if x > 0.0 {
            1.0
        } else if x < 0.0 {
            -1.0
        } else {
            0.0
        };
        return (x.abs(), d, 0.0);
    }
    ((x * x + eps * eps) / (2.0 * eps), x / eps, 1.0 / eps)
}

/// `max(a, b)` smoothed from above, with `(∂/∂a, ∂/∂b)`.
fn soft_max(a: f64, b: f64, eps: f64) -> (f64, f64, f64) {
    if eps == 0.0 {
        return if a >= b { (a, 1.0, 0.0) } else { (b, 0.0, 1.0) };
    }
    let (h, dh) = soft_abs(0.5 * (a - b), eps);
    (0.5 * (a + b) + h, 0.5 + 0.5 * dh, 0.5 - 0.5 * dh)
}

/// `min(x, c)` smoothed from above (`√(y² + ε²) ≤ |y| + ε`), with `∂/∂x`.
fn soft_min(x: f64, c: f64, eps: f64) -> (f64, f64) {
    if eps == 0.0 {
        return if x <= c { (x, 1.0) } else { (c, 0.0) };
    }
    let (h, dh) = soft_abs(0.5 * (x - c), eps);
    (0.5 * (x + c) - h + eps, 0.5 - 0.5 * dh)
}

/// `M` of the segment `a → b` (see the module doc), smoothed by `eps`
/// (0: exact), with its gradients. Entries past `layout.dof()` are
/// ignored (a [`super::Shape`] works as it is).
pub fn segment_speed_bound<const NQ: usize>(
    layout: &SectionLayout,
    a: &SVector<f64, NQ>,
    b: &SVector<f64, NQ>,
    eps: f64,
) -> SpeedBound<NQ> {
    let n = layout.sections();
    let mut d_a = SVector::<f64, NQ>::zeros();
    let mut d_b = SVector::<f64, NQ>::zeros();
    let mut hess_b = SMatrix::<f64, NQ, NQ>::zeros();
    let (s, ds_a, ds_b) = soft_max(a[0], b[0], eps);
    // soft_max's ∂²/∂b², and the smoothed mins' ∂²/∂x².
    let max_dd = |x: f64, y: f64| 0.25 * soft_abs_dd(0.5 * (x - y), eps);
    let min_dd = |x: f64, c: f64| -0.25 * soft_abs_dd(0.5 * (x - c), eps);
    let s_bb = max_dd(a[0], b[0]);
    let (m_s, dm_s, dd_s) = step_abs(b[0] - a[0], eps);
    let mut m = m_s;
    d_a[0] -= dm_s;
    d_b[0] += dm_s;
    hess_b[(0, 0)] += dd_s;
    // ∂M/∂s̄, through the lengths (only the distal one depends on s).
    let mut dm_dsbar = 0.0;
    let (mut beyond, mut dbeyond) = (0.0, 0.0);
    for j in (0..n).rev() {
        let len = layout.length(j, s);
        let dlen = if j + 1 == n { 1.0 } else { 0.0 };
        let (it, ip) = (SectionLayout::theta_index(j), SectionLayout::phi_index(j));
        let (ta, dta) = soft_abs(a[it], eps);
        let (tb, dtb) = soft_abs(b[it], eps);
        let (th, dth_a, dth_b) = soft_max(ta, tb, eps);
        let (m1, dm1) = soft_min(0.5 * th, VERSINE_RATIO_MAX, eps);
        let (m2, dm2) = soft_min(th, 2.0, eps);
        let l_theta = 0.5 * len + beyond;
        let l_phi = len * m1 + m2 * beyond;
        let (w_theta, dw_theta, dd_theta) = step_abs(b[it] - a[it], eps);
        let (w_phi, dw_phi, dd_phi) = step_abs(b[ip] - a[ip], eps);
        m += l_theta * w_theta + l_phi * w_phi;
        d_a[it] -= l_theta * dw_theta;
        d_b[it] += l_theta * dw_theta;
        d_a[ip] -= l_phi * dw_phi;
        d_b[ip] += l_phi * dw_phi;
        // l_φ through θ̄.
        let dlphi_dth = (len * dm1 * 0.5 + dm2 * beyond) * w_phi;
        d_a[it] += dlphi_dth * dth_a * dta;
        d_b[it] += dlphi_dth * dth_b * dtb;
        let (c_theta, c_phi) = (0.5 * dlen + dbeyond, dlen * m1 + m2 * dbeyond);
        dm_dsbar += c_theta * w_theta + c_phi * w_phi;
        // ∂²/∂b²: l_θ and l_φ are linear in s̄; l_φ's derivatives in θ̄.
        let p_t = len * dm1 * 0.5 + dm2 * beyond;
        let p_tt = len * min_dd(0.5 * th, VERSINE_RATIO_MAX) * 0.25 + min_dd(th, 2.0) * beyond;
        let p_st = dlen * dm1 * 0.5 + dm2 * dbeyond;
        let th_b = dth_b * dtb;
        let th_bb = max_dd(ta, tb) * dtb * dtb + dth_b * soft_abs_dd(b[it], eps);
        hess_b[(0, 0)] += (c_theta * w_theta + c_phi * w_phi) * s_bb;
        let h_s_theta = (c_theta * dw_theta + p_st * th_b * w_phi) * ds_b;
        let h_s_phi = c_phi * dw_phi * ds_b;
        let h_theta_phi = p_t * th_b * dw_phi;
        for (i, j, v) in [(0, it, h_s_theta), (0, ip, h_s_phi), (it, ip, h_theta_phi)] {
            hess_b[(i, j)] += v;
            hess_b[(j, i)] += v;
        }
        hess_b[(it, it)] += l_theta * dd_theta + (p_tt * th_b * th_b + p_t * th_bb) * w_phi;
        hess_b[(ip, ip)] += l_phi * dd_phi;
        beyond += len;
        dbeyond += dlen;
    }
    d_a[0] += dm_dsbar * ds_a;
    d_b[0] += dm_dsbar * ds_b;
    SpeedBound {
        value: m,
        d_a,
        d_b,
        hess_b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::sections::{Shape, body_point};

    fn layouts() -> [SectionLayout; 4] {
        [
            SectionLayout::SINGLE,
            SectionLayout::new(&[0.4]).unwrap(),
            SectionLayout::new(&[0.3, 0.5]).unwrap(),
            SectionLayout::new(&[0.2, 0.3, 0.25]).unwrap(),
        ]
    }

    /// θ ∈ [−π, π], exactly 0 a quarter of the time; φ ∈ [−π, π].
    fn config<const NQ: usize>(rng: &mut SplitMix64) -> SVector<f64, NQ> {
        let pi = std::f64::consts::PI;
        SVector::<f64, NQ>::from_fn(|i, _| match i {
            0 => rng.uniform(0.05, 1.5),
            i if i % 2 == 1 && rng.chance(0.25) => 0.0,
            _ => rng.uniform(-pi, pi),
        })
    }

    fn check_gradient<const NQ: usize>(layout: &SectionLayout, rng: &mut SplitMix64) {
        for eps in [1e-3, 1e-2] {
            for _ in 0..200 {
                let a = config::<NQ>(rng);
                let mut b = config::<NQ>(rng);
                if rng.chance(0.3) {
                    // A short segment: the smoothing's curved part.
                    b = a + (b - a) * 1e-3;
                }
                let f = segment_speed_bound(layout, &a, &b, eps);
                let h = 1e-7;
                for i in 0..NQ {
                    let mut e = SVector::<f64, NQ>::zeros();
                    e[i] = h;
                    let fd_a = (segment_speed_bound(layout, &(a + e), &b, eps).value
                        - segment_speed_bound(layout, &(a - e), &b, eps).value)
                        / (2.0 * h);
                    let fd_b = (segment_speed_bound(layout, &a, &(b + e), eps).value
                        - segment_speed_bound(layout, &a, &(b - e), eps).value)
                        / (2.0 * h);
                    let tol = 1e-5 * (1.0 + fd_a.abs().max(fd_b.abs()));
                    assert!(
                        (fd_a - f.d_a[i]).abs() < tol,
                        "a[{i}] {fd_a} vs {}",
                        f.d_a[i]
                    );
                    assert!(
                        (fd_b - f.d_b[i]).abs() < tol,
                        "b[{i}] {fd_b} vs {}",
                        f.d_b[i]
                    );
                }
            }
        }
    }

    /// `hess_b` against central differences of `d_b`.
    fn check_curvature<const NQ: usize>(layout: &SectionLayout, rng: &mut SplitMix64) {
        let eps = 1e-2;
        let mut checked = 0;
        for _ in 0..200 {
            let a = config::<NQ>(rng);
            let mut b = a + (config::<NQ>(rng) - a) * 0.01;
            for i in 0..NQ {
                if rng.chance(0.2) {
                    b[i] = a[i];
                }
            }
            let hess = segment_speed_bound(layout, &a, &b, eps).hess_b;
            let g = |b: &SVector<f64, NQ>| segment_speed_bound(layout, &a, b, eps).d_b;
            for i in 0..NQ {
                let mut e = SVector::<f64, NQ>::zeros();
                // Two steps: where they disagree |Δq_i| = ε lies within.
                e[i] = 1e-6;
                let fd1 = (g(&(b + e)) - g(&(b - e))) / 2e-6;
                e[i] = 2e-6;
                let fd2 = (g(&(b + e)) - g(&(b - e))) / 4e-6;
                if (fd1 - fd2).norm() > 1e-4 * (1.0 + fd1.norm()) {
                    continue;
                }
                checked += 1;
                for r in 0..NQ {
                    let h = hess[(r, i)];
                    assert!(
                        (fd1[r] - h).abs() < 1e-4 * (1.0 + h.abs()),
                        "({r},{i}) {} vs {h}",
                        fd1[r]
                    );
                }
            }
        }
        assert!(checked > 150 * NQ, "checked {checked}");
    }

    #[test]
    fn curvature_matches_finite_differences() {
        let mut rng = SplitMix64::new(14);
        let l = layouts();
        check_curvature::<3>(&l[0], &mut rng);
        check_curvature::<5>(&l[1], &mut rng);
        check_curvature::<7>(&l[2], &mut rng);
        check_curvature::<9>(&l[3], &mut rng);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = SplitMix64::new(11);
        let l = layouts();
        check_gradient::<3>(&l[0], &mut rng);
        check_gradient::<5>(&l[1], &mut rng);
        check_gradient::<7>(&l[2], &mut rng);
        check_gradient::<9>(&l[3], &mut rng);
    }

    fn check_upper_bound<const NQ: usize>(layout: &SectionLayout, rng: &mut SplitMix64) {
        for _ in 0..300 {
            let a = config::<NQ>(rng);
            let b = config::<NQ>(rng);
            let exact = segment_speed_bound(layout, &a, &b, 0.0).value;
            for eps in [1e-6, 1e-3, 0.1] {
                let smooth = segment_speed_bound(layout, &a, &b, eps).value;
                assert!(smooth >= exact, "{smooth} < {exact}");
                assert!(smooth <= exact + 40.0 * eps * (1.0 + 2.0 * a[0].max(b[0])));
            }
            // No body point moves faster than M along the segment.
            let h = 1e-4;
            for _ in 0..10 {
                let l = rng.uniform(0.0, 1.0 - h);
                let (qa, qb) = (a + (b - a) * l, a + (b - a) * (l + h));
                for i in 0..layout.sections() {
                    for sigma in [0.0, 0.3, 0.7, 1.0] {
                        let d = (body_point(layout, &qb, i, sigma)
                            - body_point(layout, &qa, i, sigma))
                        .norm();
                        assert!(d <= exact * h * (1.0 + 1e-6) + 1e-12, "{d} > {}", exact * h);
                    }
                }
            }
        }
    }

    #[test]
    fn the_smooth_bound_is_above_the_exact_one_which_bounds_the_motion() {
        let mut rng = SplitMix64::new(12);
        let l = layouts();
        check_upper_bound::<3>(&l[0], &mut rng);
        check_upper_bound::<5>(&l[1], &mut rng);
        check_upper_bound::<7>(&l[2], &mut rng);
        check_upper_bound::<9>(&l[3], &mut rng);
    }

    #[test]
    fn a_shape_gives_the_bound_of_its_leading_entries() {
        let mut rng = SplitMix64::new(13);
        let layout = layouts()[1];
        let (a, b) = (config::<5>(&mut rng), config::<5>(&mut rng));
        let pad = |v: &SVector<f64, 5>| {
            let mut s = Shape::zeros();
            s.fixed_rows_mut::<5>(0).copy_from(v);
            s
        };
        let m5 = segment_speed_bound(&layout, &a, &b, 0.0).value;
        let m9 = segment_speed_bound(&layout, &pad(&a), &pad(&b), 0.0).value;
        assert_eq!(m5, m9);
    }
}
