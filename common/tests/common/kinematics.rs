//! `sprout_common::kinematics` (`docs/model.md` §1) beyond the helpers:
//!
//! 2. finite-difference checks of J against fk and of the Hessians against J;
//! 3. no NaN / Inf for any finite q (and for inverse of finite p);
//! 4. IK ∘ FK and FK ∘ IK round trips on the documented branch;
//! 5. symmetries (the mirrored configuration, the bending plane);
//! 6. the structure of J at θ = 0.
//!
//! (1, the helpers' accuracy, is in `helpers.rs`.)

use std::f64::consts::PI;

use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;
use sprout_common::kinematics::{
    TAYLOR_SWITCH, forward, forward_jacobian, hessians, inverse, jacobian,
};

use crate::helpers::{helper_values, ulps_from};

// ---------------------------------------------------------------------------
// 2. Finite-difference checks of J and the Hessians
// ---------------------------------------------------------------------------

const FD_STEP: f64 = 1e-6;

/// Central-difference Jacobian of `forward`.
fn fd_jacobian(q: &Vector3<f64>) -> Matrix3<f64> {
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut e = Vector3::zeros();
        e[k] = FD_STEP;
        let col = (forward(&(q + e)) - forward(&(q - e))) / (2.0 * FD_STEP);
        j.set_column(k, &col);
    }
    j
}

/// Central-difference Hessians `H_i[j][k] = ∂J_ij/∂q_k`.
fn fd_hessians(q: &Vector3<f64>) -> [Matrix3<f64>; 3] {
    let mut h = [Matrix3::zeros(); 3];
    for k in 0..3 {
        let mut e = Vector3::zeros();
        e[k] = FD_STEP;
        let dj = (jacobian(&(q + e)) - jacobian(&(q - e))) / (2.0 * FD_STEP);
        for (i, hi) in h.iter_mut().enumerate() {
            for j in 0..3 {
                hi[(j, k)] = dj[(i, j)];
            }
        }
    }
    h
}

/// Tolerance for the FD checks, relative to the size of the quantities
/// (|p|, |J|, |H| ≤ 1 + s): rounding ≈ 1e-16·(1 + s)/h ≈ 1e-10·(1 + s),
/// truncation ≈ h²·(1 + s) — so 2e-8 leaves two orders of margin.
fn fd_tol(q: &Vector3<f64>) -> f64 {
    2e-8 * (1.0 + q[0].abs())
}

fn check_derivatives(q: &Vector3<f64>) -> Result<(), String> {
    let tol = fd_tol(q);
    let (p, j) = forward_jacobian(q);
    if p != forward(q) || j != jacobian(q) {
        return Err(format!(
            "forward_jacobian disagrees with forward/jacobian at {q:?}"
        ));
    }
    let jd = fd_jacobian(q);
    let ej = (j - jd).amax();
    if ej > tol {
        return Err(format!(
            "J vs FD at q={q:?}: error {ej:e} > {tol:e}\nJ={j}\nFD={jd}"
        ));
    }
    let h = hessians(q);
    let hd = fd_hessians(q);
    for i in 0..3 {
        if h[i] != h[i].transpose() {
            return Err(format!("Hessian {i} not symmetric at {q:?}"));
        }
        let eh = (h[i] - hd[i]).amax();
        if eh > tol {
            return Err(format!(
                "H[{i}] vs FD at q={q:?}: error {eh:e} > {tol:e}\nH={}\nFD={}",
                h[i], hd[i]
            ));
        }
    }
    Ok(())
}

fn special_thetas() -> Vec<f64> {
    let eps = 1e-9;
    let mut v = vec![0.0];
    for t in [
        1e-9,
        1e-4,
        TAYLOR_SWITCH,
        TAYLOR_SWITCH - eps,
        TAYLOR_SWITCH + eps,
        ulps_from(TAYLOR_SWITCH, -1),
        PI,
    ] {
        v.push(t);
        v.push(-t);
    }
    v
}

#[test]
fn derivatives_match_finite_differences_at_special_thetas() {
    for theta in special_thetas() {
        for s in [0.0, 1e-3, 0.4, 1.0, 10.0] {
            for phi in [0.0, 0.7, -2.0, PI, -PI / 2.0] {
                let q = Vector3::new(s, theta, phi);
                if let Err(e) = check_derivatives(&q) {
                    panic!("{e}");
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn derivatives_match_finite_differences(
        s in 0.0f64..=10.0, theta in -PI..=PI, phi in -PI..=PI,
    ) {
        let q = Vector3::new(s, theta, phi);
        check_derivatives(&q).map_err(TestCaseError::fail)?;
    }

    /// Same, concentrated where the switch and θ = 0 are.
    #[test]
    fn derivatives_match_finite_differences_near_switch(
        s in 0.0f64..=10.0, theta in -0.2f64..=0.2, phi in -PI..=PI,
    ) {
        let q = Vector3::new(s, theta, phi);
        check_derivatives(&q).map_err(TestCaseError::fail)?;
    }
}

// ---------------------------------------------------------------------------
// 3. No NaN / Inf for finite arguments
// ---------------------------------------------------------------------------

/// Any finite f64, both signs, including subnormals and ±0.
fn any_finite() -> impl Strategy<Value = f64> {
    use proptest::num::f64::{NEGATIVE, NORMAL, POSITIVE, SUBNORMAL, ZERO};
    POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO
}

/// Magnitudes from 1e-300 up to 10^max_exp (log-uniform), both signs, plus
/// ±0, a uniform range and the special values.
fn wide(max_exp: f64) -> impl Strategy<Value = f64> {
    let m = 10f64.powf(max_exp);
    prop_oneof![
        Just(0.0),
        Just(-0.0),
        -m..m,
        (any::<bool>(), -300.0..max_exp).prop_map(|(neg, e)| {
            let v = 10f64.powf(e);
            if neg { -v } else { v }
        }),
        prop::sample::select(special_thetas()),
    ]
}

fn all_finite(q: &Vector3<f64>) -> Result<(), TestCaseError> {
    let p = forward(q);
    prop_assert!(p.iter().all(|v| v.is_finite()), "forward({q:?}) = {p:?}");
    let (p2, j) = forward_jacobian(q);
    prop_assert!(
        p2.iter().all(|v| v.is_finite()),
        "forward_jacobian p at {q:?}"
    );
    prop_assert!(j.iter().all(|v| v.is_finite()), "jacobian({q:?}) = {j}");
    for (i, h) in hessians(q).iter().enumerate() {
        prop_assert!(
            h.iter().all(|v| v.is_finite()),
            "hessians({q:?})[{i}] = {h}"
        );
    }
    for t in [q[1], q[0], q[2]] {
        let v = helper_values(t);
        prop_assert!(v.iter().all(|x| x.is_finite()), "helpers({t:e}) = {v:?}");
        // |c| < 0.73, |c'| ≤ 1/2, |c''| < 1, |sc| ≤ 1, |sc'| < 0.44, |sc''| ≤ 1/3
        prop_assert!(
            v.iter().all(|x| x.abs() <= 1.0),
            "helpers({t:e}) = {v:?} not bounded by 1"
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn finite_in_wide_ranges(s in wide(6.0), theta in wide(6.0), phi in wide(6.0)) {
        all_finite(&Vector3::new(s, theta, phi))?;
    }

    /// Every helper is bounded by 1 in magnitude, so fk, J and the Hessians
    /// are s × (bounded) and stay finite for *any* finite q.
    #[test]
    fn finite_for_any_finite_q(s in any_finite(), theta in any_finite(), phi in any_finite()) {
        all_finite(&Vector3::new(s, theta, phi))?;
    }

    /// Inverse of any finite p with |p_i| ≤ 1e6 is finite (including points
    /// the section cannot reach, e.g. the negative z axis).
    #[test]
    fn inverse_finite(x in wide(6.0), y in wide(6.0), z in wide(6.0)) {
        let p = Vector3::new(x, y, z);
        let q = inverse(&p);
        prop_assert!(q.iter().all(|v| v.is_finite()), "inverse({p:?}) = {q:?}");
        prop_assert!(q[0] >= 0.0 && (0.0..=2.0 * PI).contains(&q[1]) && q[2].abs() <= PI);
    }
}

/// Regression: the direct second-derivative formulas divided by θ³ after
/// forming θ²·cos θ, which overflows to ∞/∞ = NaN for |θ| ≳ 1.34e154.
#[test]
fn finite_for_huge_theta() {
    for t in [1e102, 1e103, 1e154, 2e154, 1e200, 1e300, f64::MAX] {
        for theta in [t, -t] {
            let v = helper_values(theta);
            assert!(
                v.iter().all(|x| x.is_finite()),
                "helpers({theta:e}) = {v:?}"
            );
            for s in [0.0, 1.0, 1e6, f64::MAX] {
                let q = Vector3::new(s, theta, 0.3);
                all_finite(&q).unwrap();
            }
        }
    }
}

#[test]
fn inverse_finite_on_negative_z_axis() {
    for z in [-1e-300, -1e-6, -1.0, -1e6] {
        for rho in [0.0, -0.0, 1e-300] {
            let q = inverse(&Vector3::new(rho, 0.0, z));
            assert!(
                q.iter().all(|v| v.is_finite()),
                "inverse([{rho},0,{z}]) = {q:?}"
            );
        }
    }
}

// ---------------------------------------------------------------------------
// 4. Round trips
// ---------------------------------------------------------------------------

fn wrap_angle(a: f64) -> f64 {
    let r = a.rem_euclid(2.0 * PI);
    if r > PI { r - 2.0 * PI } else { r }
}

fn close(a: &Vector3<f64>, b: &Vector3<f64>, tol: f64) -> bool {
    (a - b).amax() <= tol * (1.0 + b.amax())
}

fn check_ik_fk(q: &Vector3<f64>) -> Result<(), TestCaseError> {
    let p = forward(q);
    let r = inverse(&p);
    prop_assert!(
        (r[0] - q[0]).abs() <= 1e-12 * q[0],
        "s: {q:?} → {p:?} → {r:?}"
    );
    prop_assert!((r[1] - q[1]).abs() <= 1e-12, "θ: {q:?} → {p:?} → {r:?}");
    if q[1] >= 1e-9 {
        prop_assert!(
            wrap_angle(r[2] - q[2]).abs() <= 1e-12,
            "φ: {q:?} → {p:?} → {r:?}"
        );
    } else {
        // straight robot: φ is undefined, the tip must be reproduced
        prop_assert!(
            close(&forward(&r), &p, 1e-13),
            "fk∘ik: {q:?} → {p:?} → {r:?}"
        );
    }
    Ok(())
}

fn check_fk_ik(p: &Vector3<f64>, tol: f64) -> Result<(), TestCaseError> {
    let q = inverse(p);
    let back = forward(&q);
    prop_assert!(close(&back, p, tol), "{p:?} → {q:?} → {back:?}");
    // the arc is never shorter than the chord
    prop_assert!(q[0] >= p.norm() * (1.0 - 1e-15), "s < chord: {p:?} → {q:?}");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    /// The documented branch θ ∈ [0, π), s > 0, φ ∈ (−π, π].
    #[test]
    fn ik_inverts_fk(
        s in 1e-3f64..=10.0,
        theta in prop_oneof![0.0f64..PI, Just(0.0), Just(1e-9), Just(1e-4),
                             Just(TAYLOR_SWITCH), Just(TAYLOR_SWITCH - 1e-9), Just(PI - 1e-8)],
        phi in (-PI..=PI).prop_filter("φ ∈ (−π, π]", |p| *p > -PI),
    ) {
        check_ik_fk(&Vector3::new(s, theta, phi))?;
    }

    #[test]
    fn fk_inverts_ik_above_the_base(x in -4.0f64..=4.0, y in -4.0f64..=4.0, z in 1e-9f64..=4.0) {
        let p = Vector3::new(x, y, z);
        check_fk_ik(&p, 1e-13)?;
        let q = inverse(&p);
        prop_assert!((0.0..PI).contains(&q[1]), "θ outside [0, π) for z > 0: {q:?}");
        prop_assert!(q[2] > -PI && q[2] <= PI);
    }

    /// Below the base plane the closed form still reaches p, with θ ∈ (π, 2π)
    /// (the documented `2·atan2(ρ, z) ∈ [0, 2π)` branch); away from the
    /// unreachable negative z axis.
    #[test]
    fn fk_inverts_ik_below_the_base(x in -4.0f64..=4.0, y in -4.0f64..=4.0, z in -4.0f64..=0.0) {
        let p = Vector3::new(x, y, z);
        prop_assume!(x.hypot(y) >= 1e-2 * z.abs());
        check_fk_ik(&p, 1e-11)?;
    }
}

#[test]
fn ik_on_the_z_axis() {
    for z in [1e-300, 1e-9, 0.4, 1.0, 10.0, 1e6] {
        for (x, y) in [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0)] {
            let p = Vector3::new(x, y, z);
            let q = inverse(&p);
            assert_eq!(q, Vector3::new(z, 0.0, 0.0), "inverse({p:?})");
            assert_eq!(forward(&q), Vector3::new(0.0, 0.0, z));
        }
        // just off the axis
        for (x, y) in [(1e-300 * z, 0.0), (1e-12 * z, -1e-12 * z), (0.0, 1e-8 * z)] {
            let p = Vector3::new(x, y, z);
            check_fk_ik(&p, 1e-13).unwrap();
            let q = inverse(&p);
            assert!(
                (q[0] - z).abs() <= 1e-12 * z && q[1] < 1e-7,
                "{p:?} → {q:?}"
            );
        }
    }
    // the base itself
    assert_eq!(inverse(&Vector3::zeros()), Vector3::zeros());
}

/// Exact textbook points: a quarter circle and a half circle.
#[test]
fn ik_fk_known_points() {
    // θ = π/2, s = π/2: tip at (1, 0, 1) for φ = 0 (radius 1).
    let p = forward(&Vector3::new(PI / 2.0, PI / 2.0, 0.0));
    assert!(close(&p, &Vector3::new(1.0, 0.0, 1.0), 1e-15), "{p:?}");
    let q = inverse(&Vector3::new(0.0, 1.0, 1.0));
    assert!(
        close(&q, &Vector3::new(PI / 2.0, PI / 2.0, PI / 2.0), 1e-15),
        "{q:?}"
    );
    // θ = π, s = π: half circle of radius 1, tip at (2, 0, 0).
    let p = forward(&Vector3::new(PI, PI, 0.0));
    assert!(close(&p, &Vector3::new(2.0, 0.0, 0.0), 1e-15), "{p:?}");
    let q = inverse(&Vector3::new(2.0, 0.0, 0.0));
    assert!(close(&q, &Vector3::new(PI, PI, 0.0), 1e-15), "{q:?}");
}

// ---------------------------------------------------------------------------
// 5. Symmetry
// ---------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// The mirrored configuration (−θ, φ + π) reaches the same tip.
    #[test]
    fn mirrored_configuration_same_tip(
        s in 0.0f64..=10.0, theta in -PI..=PI, phi in -PI..=PI,
    ) {
        let a = forward(&Vector3::new(s, theta, phi));
        let b = forward(&Vector3::new(s, -theta, phi + PI));
        prop_assert!(close(&a, &b, 1e-15), "{a:?} vs {b:?}");
    }

    /// Rotating the bending plane rotates the tip about z.
    #[test]
    fn bending_plane_rotates_about_z(
        s in 0.0f64..=10.0, theta in -PI..=PI, phi in -PI..=PI, dphi in -PI..=PI,
    ) {
        let a = forward(&Vector3::new(s, theta, phi));
        let b = forward(&Vector3::new(s, theta, phi + dphi));
        let (sn, cs) = dphi.sin_cos();
        let rot = Vector3::new(cs * a.x - sn * a.y, sn * a.x + cs * a.y, a.z);
        prop_assert!(close(&rot, &b, 1e-14), "{rot:?} vs {b:?}");
    }
}

// ---------------------------------------------------------------------------
// 6. Structure at θ = 0
// ---------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn jacobian_structure_at_zero_theta(s in 0.0f64..=10.0, phi in -PI..=PI) {
        let q = Vector3::new(s, 0.0, phi);
        let (sp, cp) = phi.sin_cos();
        prop_assert_eq!(forward(&q), Vector3::new(0.0, 0.0, s));
        let j = jacobian(&q);
        #[rustfmt::skip]
        let want = Matrix3::new(
            0.0, s / 2.0 * cp, 0.0,
            0.0, s / 2.0 * sp, 0.0,
            1.0, 0.0,          0.0,
        );
        prop_assert_eq!(j, want);
        // the φ column vanishes: φ is undefined for a straight robot
        prop_assert!(j.column(2).iter().all(|v| *v == 0.0));
        // and the corrected (3,2) entry s·sc'(θ) is 0, not the report's −1/θ
        prop_assert_eq!(j[(2, 1)], 0.0);
        // Hessians at θ = 0 from c(0) = c''(0) = 0, c'(0) = 1/2, sc''(0) = −1/3
        let [hx, hy, hz] = hessians(&q);
        #[rustfmt::skip]
        let wx = Matrix3::new(
            0.0,      cp / 2.0,      0.0,
            cp / 2.0, 0.0,           -s * sp / 2.0,
            0.0,      -s * sp / 2.0, 0.0,
        );
        #[rustfmt::skip]
        let wy = Matrix3::new(
            0.0,      sp / 2.0,     0.0,
            sp / 2.0, 0.0,          s * cp / 2.0,
            0.0,      s * cp / 2.0, 0.0,
        );
        #[rustfmt::skip]
        let wz = Matrix3::new(
            0.0, 0.0,      0.0,
            0.0, -s / 3.0, 0.0,
            0.0, 0.0,      0.0,
        );
        prop_assert!((hx - wx).amax() <= 1e-16 * (1.0 + s), "{hx} vs {wx}");
        prop_assert!((hy - wy).amax() <= 1e-16 * (1.0 + s), "{hy} vs {wy}");
        prop_assert!((hz - wz).amax() <= 1e-16 * (1.0 + s), "{hz} vs {wz}");
    }
}

/// Near θ = 0 the Jacobian is continuous (no 1/θ anywhere).
#[test]
fn jacobian_continuous_at_zero_theta() {
    for s in [0.4, 10.0] {
        let j0 = jacobian(&Vector3::new(s, 0.0, 0.3));
        for t in [1e-300, 1e-12, -1e-12, 1e-9, -1e-9] {
            let j = jacobian(&Vector3::new(s, t, 0.3));
            // every entry moves by O(θ): c ≈ θ/2, s·c ≈ sθ/2, s·sc' ≈ −sθ/3
            assert!((j - j0).amax() <= (1.0 + s) * t.abs(), "θ={t}: {j} vs {j0}");
        }
    }
}
