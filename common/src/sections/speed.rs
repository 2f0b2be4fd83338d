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

use nalgebra::SVector;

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
    /// `∂²M/∂b_i²` of the smoothed `|Δq_i|` terms alone, their
    /// coefficients held (the diagonal where M bends fastest: `L_i/ε`
    /// within ε of `Δq_i = 0`, else 0); zero at ε = 0.
    pub kink_b: SVector<f64, NQ>,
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
    let mut kink_b = SVector::<f64, NQ>::zeros();
    let (s, ds_a, ds_b) = soft_max(a[0], b[0], eps);
    let (m_s, dm_s, kink_s) = step_abs(b[0] - a[0], eps);
    let mut m = m_s;
    d_a[0] -= dm_s;
    d_b[0] += dm_s;
    kink_b[0] = kink_s;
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
        let (w_theta, dw_theta, kink_theta) = step_abs(b[it] - a[it], eps);
        let (w_phi, dw_phi, kink_phi) = step_abs(b[ip] - a[ip], eps);
        m += l_theta * w_theta + l_phi * w_phi;
        d_a[it] -= l_theta * dw_theta;
        d_b[it] += l_theta * dw_theta;
        d_a[ip] -= l_phi * dw_phi;
        d_b[ip] += l_phi * dw_phi;
        kink_b[it] = l_theta * kink_theta;
        kink_b[ip] = l_phi * kink_phi;
        // l_φ through θ̄.
        let dlphi_dth = (len * dm1 * 0.5 + dm2 * beyond) * w_phi;
        d_a[it] += dlphi_dth * dth_a * dta;
        d_b[it] += dlphi_dth * dth_b * dtb;
        dm_dsbar += (0.5 * dlen + dbeyond) * w_theta + (dlen * m1 + m2 * dbeyond) * w_phi;
        beyond += len;
        dbeyond += dlen;
    }
    d_a[0] += dm_dsbar * ds_a;
    d_b[0] += dm_dsbar * ds_b;
    SpeedBound {
        value: m,
        d_a,
        d_b,
        kink_b,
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

    /// For a φ entry the coefficient does not depend on it: `kink_b` is
    /// the whole second derivative there.
    fn check_phi_curvature<const NQ: usize>(layout: &SectionLayout, rng: &mut SplitMix64) {
        let eps = 1e-2;
        for _ in 0..100 {
            let a = config::<NQ>(rng);
            let mut b = a + (config::<NQ>(rng) - a) * 0.01;
            for j in 0..layout.sections() {
                let ip = SectionLayout::phi_index(j);
                if rng.chance(0.3) {
                    b[ip] = a[ip];
                }
                let h = 1e-5;
                let mut e = SVector::<f64, NQ>::zeros();
                e[ip] = h;
                let g = |b: &SVector<f64, NQ>| segment_speed_bound(layout, &a, b, eps).d_b[ip];
                let fd = (g(&(b + e)) - g(&(b - e))) / (2.0 * h);
                let k = segment_speed_bound(layout, &a, &b, eps).kink_b[ip];
                assert!((fd - k).abs() < 1e-5 * (1.0 + k.abs()), "{fd} vs {k}");
            }
        }
    }

    #[test]
    fn phi_curvature_matches_finite_differences() {
        let mut rng = SplitMix64::new(14);
        let l = layouts();
        check_phi_curvature::<3>(&l[0], &mut rng);
        check_phi_curvature::<5>(&l[1], &mut rng);
        check_phi_curvature::<7>(&l[2], &mut rng);
        check_phi_curvature::<9>(&l[3], &mut rng);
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
