//! How far the body's motion along a straight configuration segment can
//! bend away from straight lines (docs/model.md §6): the bound `P` on
//! `‖∂²b/∂λ²‖` that, with the speed bound `M`, certifies the body clear
//! between checked points of the segment.
//!
//! Along `q(λ) = a + λ(b − a)` with rates `Δq_i = b_i − a_i` per unit λ,
//! a point of section j is `b = o_{j−1} + R_{j−1}·c_j`: the frame at the
//! end of section j − 1 (origin o, rotation R) and the section's own arc
//! point `c = a_σ·R_z(φ)·e(σθ)`, `e(x) = ((1 − cos x)/x, 0, sin x/x)`,
//! arc length `a_σ = σℓ`. Differentiating twice:
//! `b̈ = ö + Ω̇×Rc + Ω×(Ω×Rc) + 2Ω×Rċ + Rc̈`, Ω the frame's angular
//! velocity. A section's end frame `R_z(φ)R_y(θ)R_z(−φ)` turns at
//! `ω = φ̇(z − Rz) + θ̇·R_z(φ)y`, so `|ω| ≤ |Δθ| + min(θ̄, 2)|Δφ|` and
//! `|ω̇| ≤ |Δφ|(|ω| + |Δθ|)`; with `|e| ≤ 1`, `|e′| ≤ 1/2`, `|e″| ≤ 1/3`
//! and `|e₁| ≤ min(θ̄/2, c_max)`:
//! `|ċ| ≤ |ȧ| + ℓ(h|Δφ| + |Δθ|/2)`,
//! `|c̈| ≤ |ȧ|(2h|Δφ| + |Δθ|) + ℓ(hΔφ² + |ΔφΔθ| + Δθ²/3)`
//! (h = min(θ̄/2, c_max), ȧ = Δs for the distal section, else 0). Summing
//! the frames from the base gives the bound for every point, the tip
//! included.

use nalgebra::SVector;

use super::{SectionLayout, VERSINE_RATIO_MAX};

/// `sup |e″|` (at x = 0), rounded up.
const E_CURVATURE: f64 = 0.33334;

/// `P` for rates `rate[i] = |Δq_i|` per unit λ, the distal length at most
/// `s_max` and section i's `|θ_i|` at most `theta_max[i]` along the
/// segment: `‖∂²b/∂λ²‖ ≤ P` for every body point.
pub fn acceleration_bound(
    layout: &SectionLayout,
    rate: &[f64],
    s_max: f64,
    theta_max: &[f64],
) -> f64 {
    let n = layout.sections();
    let (mut w_total, mut wd_total, mut p) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let len = layout.length(i, s_max).abs();
        let grow = if i + 1 == n { rate[0].abs() } else { 0.0 };
        let dt = rate[SectionLayout::theta_index(i)].abs();
        let dp = rate[SectionLayout::phi_index(i)].abs();
        let th = theta_max[i].abs();
        let h = (0.5 * th).min(VERSINE_RATIO_MAX);
        let c = th.min(2.0);
        let v = grow + len * (h * dp + 0.5 * dt);
        let acc =
            grow * (2.0 * h * dp + dt) + len * (h * dp * dp + dp * dt + E_CURVATURE * dt * dt);
        p += (wd_total + w_total * w_total) * len + 2.0 * w_total * v + acc;
        let w = dt + c * dp;
        wd_total += dp * (w + dt) + w_total * w;
        w_total += w;
    }
    p
}

/// [`acceleration_bound`] of the segment `a → b`.
pub fn segment_acceleration_bound<const NQ: usize>(
    layout: &SectionLayout,
    a: &SVector<f64, NQ>,
    b: &SVector<f64, NQ>,
) -> f64 {
    let rate: SVector<f64, NQ> = (b - a).abs();
    let n = layout.sections();
    let mut theta = [0.0; super::MAX_SECTIONS];
    for (i, t) in theta.iter_mut().enumerate().take(n) {
        let k = SectionLayout::theta_index(i);
        *t = a[k].abs().max(b[k].abs());
    }
    acceleration_bound(
        layout,
        rate.as_slice(),
        a[0].abs().max(b[0].abs()),
        &theta[..n],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::sections::body_point;

    /// The largest `‖∂²b/∂λ²‖` over σ and λ grids, by central differences.
    fn largest_acceleration<const NQ: usize>(
        layout: &SectionLayout,
        a: &SVector<f64, NQ>,
        b: &SVector<f64, NQ>,
    ) -> f64 {
        let h = 1e-3;
        let at =
            |l: f64, sec: usize, sigma: f64| body_point(layout, &(a + (b - a) * l), sec, sigma);
        let mut most: f64 = 0.0;
        for sec in 0..layout.sections() {
            for is in 0..=16 {
                let sigma = is as f64 / 16.0;
                for il in 0..=10 {
                    let l = h + (1.0 - 2.0 * h) * il as f64 / 10.0;
                    let d2 = (at(l + h, sec, sigma) - 2.0 * at(l, sec, sigma)
                        + at(l - h, sec, sigma))
                        / (h * h);
                    most = most.max(d2.norm());
                }
            }
        }
        most
    }

    fn check<const NQ: usize>(layout: &SectionLayout, seed: u64) {
        let mut rng = SplitMix64::new(seed);
        let pi = std::f64::consts::PI;
        let mut tightest: f64 = 0.0;
        for case in 0..300 {
            let config = |rng: &mut SplitMix64| {
                SVector::<f64, NQ>::from_fn(|i, _| match i {
                    0 => rng.uniform(0.05, 1.5),
                    i if i % 2 == 1 && rng.chance(0.2) => 0.0,
                    _ => rng.uniform(-pi, pi),
                })
            };
            let a = config(&mut rng);
            let mut b = config(&mut rng);
            // Short segments as a step makes them, long ones, and θ through 0.
            let scale = [0.02, 0.2, 1.0][case % 3];
            b = a + (b - a) * scale;
            if case % 5 == 0 {
                for sec in 0..layout.sections() {
                    let k = SectionLayout::theta_index(sec);
                    b[k] = -a[k];
                }
            }
            let bound = segment_acceleration_bound(layout, &a, &b);
            let seen = largest_acceleration(layout, &a, &b);
            assert!(
                seen <= bound * (1.0 + 1e-6) + 1e-7,
                "case {case}: ‖b̈‖ {seen} above the bound {bound} ({a:?} → {b:?})"
            );
            if bound > 1e-6 {
                tightest = tightest.max(seen / bound);
            }
        }
        // The bound is a bound, not a wild over-estimate.
        assert!(
            tightest > 0.2,
            "the largest seen is {tightest} of the bound"
        );
    }

    #[test]
    fn no_body_point_bends_faster_than_the_bound() {
        check::<3>(&SectionLayout::SINGLE, 11);
        check::<5>(&SectionLayout::new(&[0.4]).unwrap(), 12);
        check::<7>(&SectionLayout::new(&[0.3, 0.5]).unwrap(), 13);
        check::<9>(&SectionLayout::new(&[0.2, 0.3, 0.25]).unwrap(), 14);
    }

    #[test]
    fn a_segment_at_rest_does_not_bend() {
        let l = SectionLayout::new(&[0.3]).unwrap();
        let q = SVector::<f64, 5>::new(0.7, 0.4, -1.0, 0.2, 2.0);
        assert_eq!(segment_acceleration_bound(&l, &q, &q), 0.0);
    }
}
