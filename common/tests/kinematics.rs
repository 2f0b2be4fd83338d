//! Independent test suite for `sprout_common::kinematics` (SPEC §1).
//!
//! 1. helper accuracy against high-precision reference values (mpmath),
//!    including a dense sweep across the Taylor switch, and continuity there;
//! 2. finite-difference checks of J against fk and of the Hessians against J;
//! 3. no NaN / Inf for any finite q (and for inverse of finite p);
//! 4. IK ∘ FK and FK ∘ IK round trips on the documented branch;
//! 5. symmetries (c odd, sc even, the mirrored configuration);
//! 6. the structure of J at θ = 0.

// The reference tables hold values such as 1/π and 2/π at θ = π on purpose.
#![allow(clippy::approx_constant)]

use std::f64::consts::PI;

use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;
use sprout_common::kinematics::{
    Helper, TAYLOR_SWITCH, forward, forward_jacobian, hessians, inverse, jacobian, sinc,
    versine_ratio,
};

// ---------------------------------------------------------------------------
// 1. Helper accuracy
// ---------------------------------------------------------------------------

/// `(θ, [c, c', c'', sc, sc', sc''])`.
type Row = (f64, [f64; 6]);

/// Reference values produced by `common/tests/data/helper_reference.py table`
/// (mpmath 1.3.0, 80 significant digits, closed forms evaluated at the exact
/// binary64 θ, cross-checked against mpmath's numerical differentiation and,
/// for |θ| < 1e-3, against the Taylor series summed to 30 terms; rounded to
/// the nearest binary64). The script is the reproducible source of this table:
///
/// ```text
/// python3 common/tests/data/helper_reference.py table
/// ```
///
/// The θ list: 0, ±1e-9, ±1e-6, ±1e-4, ±1e-3, ±1e-2, ±TAYLOR_SWITCH·(1 ∓ 1e-9),
/// ±TAYLOR_SWITCH, ±0.05, ±0.3, ±1, ±2, ±π, ±10.
#[rustfmt::skip]
const TABLE: &[Row] = &[
    (0.0, [0.0, 0.5, 0.0, 1.0, 0.0, -0.3333333333333333]),
    (1e-09, [5e-10, 0.5, -2.5e-10, 1.0, -3.3333333333333337e-10, -0.3333333333333333]),
    (-1e-09, [-5e-10, 0.5, 2.5e-10, 1.0, 3.3333333333333337e-10, -0.3333333333333333]),
    (1e-06, [4.999999999999583e-07, 0.499999999999875, -2.499999999999722e-07, 0.9999999999998334, -3.333333333333e-07, -0.33333333333323334]),
    (-1e-06, [-4.999999999999583e-07, 0.499999999999875, 2.499999999999722e-07, 0.9999999999998334, 3.333333333333e-07, -0.33333333333323334]),
    (0.0001, [4.9999999958333334e-05, 0.49999999875, -2.4999999972222223e-05, 0.9999999983333333, -3.33333333e-05, -0.33333333233333334]),
    (-0.0001, [-4.9999999958333334e-05, 0.49999999875, 2.4999999972222223e-05, 0.9999999983333333, 3.33333333e-05, -0.33333333233333334]),
    (0.001, [0.0004999999583333348, 0.4999998750000069, -0.0002499999722222233, 0.9999998333333416, -0.0003333333000000012, -0.3333332333333393]),
    (-0.001, [-0.0004999999583333348, 0.4999998750000069, 0.0002499999722222233, 0.9999998333333416, 0.0003333333000000012, -0.3333332333333393]),
    (0.01, [0.004999958333472222, 0.49998750006944426, -0.0024999722223263887, 0.9999833334166665, -0.0033333000001190475, -0.33332333339285697]),
    (-0.01, [-0.004999958333472222, 0.49998750006944426, 0.0024999722223263887, 0.9999833334166665, 0.0033333000001190475, -0.33332333339285697]),
    (0.09999999990000001, [0.04995834716986727, 0.49875069427335533, -0.024972232611988276, 0.9983341664716116, -0.03330001186932418, -0.33233392841912773]),
    (-0.09999999990000001, [-0.04995834716986727, 0.49875069427335533, 0.024972232611988276, 0.9983341664716116, 0.03330001186932418, -0.33233392841912773]),
    (0.10000000010000001, [0.04995834726961741, 0.4987506942683609, -0.024972232661821712, 0.9983341664649515, -0.03330001193579097, -0.3323339284151325]),
    (-0.10000000010000001, [-0.04995834726961741, 0.4987506942683609, 0.024972232661821712, 0.9983341664649515, 0.03330001193579097, -0.3323339284151325]),
    (0.1, [0.04995834721974234, 0.4987506942708581, -0.024972232636904994, 0.9983341664682815, -0.033300011902557575, -0.3323339284171301]),
    (-0.1, [-0.04995834721974234, 0.4987506942708581, 0.024972232636904994, 0.9983341664682815, 0.033300011902557575, -0.3323339284171301]),
    (0.05, [0.02499479210067507, 0.4996875434000652, -0.012496528103283111, 0.9995833854135666, -0.01666250037200659, -0.3330833705333031]),
    (-0.05, [-0.02499479210067507, 0.4996875434000652, 0.012496528103283111, 0.9995833854135666, 0.01666250037200659, -0.3330833705333031]),
    (0.3, [0.14887836958131326, 0.4888061236000877, -0.07425252691523121, 0.9850673555377986, -0.09910288804064188, -0.3243814352668527]),
    (-0.3, [-0.14887836958131326, 0.4888061236000877, 0.07425252691523121, 0.9850673555377986, 0.09910288804064188, -0.3243814352668527]),
    (1.0, [0.4596976941318603, 0.3817732906760362, -0.22324427548393272, 0.8414709848078965, -0.3011686789397568, -0.23913362692838294]),
    (-1.0, [-0.4596976941318603, 0.3817732906760362, 0.22324427548393272, 0.8414709848078965, 0.3011686789397568, -0.23913362692838294]),
    (2.0, [0.7080734182735712, 0.10061200427605525, -0.30868542254962644, 0.45464871341284085, -0.4353977749799916, -0.01925093843284923]),
    (-2.0, [-0.7080734182735712, 0.10061200427605525, 0.30868542254962644, 0.45464871341284085, 0.4353977749799916, -0.01925093843284923]),
    (3.141592653589793, [0.6366197723675814, -0.20264236728467552, -0.18930374845099274, 3.8981718325193755e-17, -0.3183098861837907, 0.20264236728467552]),
    (-3.141592653589793, [-0.6366197723675814, -0.20264236728467552, 0.18930374845099274, 3.8981718325193755e-17, 0.3183098861837907, 0.20264236728467552]),
    (10.0, [0.18390715290764525, -0.07279282637970151, -0.06934858763170494, -0.05440211108893698, -0.07846694179875155, 0.07009549944868729]),
    (-10.0, [-0.18390715290764525, -0.07279282637970151, 0.06934858763170494, -0.05440211108893698, 0.07846694179875155, 0.07009549944868729]),
];

/// 4034 values of θ with |θ| ∈ [0.05, 0.2] (step 7.5e-5, both signs) plus
/// TAYLOR_SWITCH ± up to 8 ulps, produced by
/// `python3 common/tests/data/helper_reference.py dense`.
const DENSE: &[Row] = include!("data/helpers_near_switch.rs");

const HELPER_NAMES: [&str; 6] = ["c", "c'", "c''", "sc", "sc'", "sc''"];

/// Spec tolerance for the helpers: absolute 1e-12, relative where |value| > 1.
const HELPER_TOL: f64 = 1e-12;

fn helper_values(theta: f64) -> [f64; 6] {
    let c = versine_ratio(theta);
    let s = sinc(theta);
    [c.value, c.d1, c.d2, s.value, s.d1, s.d2]
}

/// Absolute error, relative where the reference is larger than 1.
fn helper_error(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs().max(1.0)
}

/// Worst error per helper over `rows`, split into (below, at/above) the switch.
/// Per helper: (worst error, θ where it occurs).
type Worst = [(f64, f64); 6];

fn worst_errors(rows: &[Row]) -> (Worst, Worst) {
    let mut below = [(0.0, 0.0); 6];
    let mut above = [(0.0, 0.0); 6];
    for &(theta, want) in rows {
        let got = helper_values(theta);
        let side = if theta.abs() < TAYLOR_SWITCH {
            &mut below
        } else {
            &mut above
        };
        for i in 0..6 {
            let e = helper_error(got[i], want[i]);
            assert!(
                e.is_finite() && e <= HELPER_TOL,
                "{}({theta:e}) = {:e}, reference {:e}, error {e:e} > {HELPER_TOL:e}",
                HELPER_NAMES[i],
                got[i],
                want[i]
            );
            if e >= side[i].0 {
                side[i] = (e, theta);
            }
        }
    }
    (below, above)
}

fn print_worst(label: &str, below: &Worst, above: &Worst) {
    eprintln!("{label}: worst error vs mpmath (error @ θ)");
    for i in 0..6 {
        eprintln!(
            "  {:5} Taylor {:9.2e} @ {:+.6e}   direct {:9.2e} @ {:+.6e}",
            HELPER_NAMES[i], below[i].0, below[i].1, above[i].0, above[i].1
        );
    }
}

#[test]
fn helpers_match_mpmath_at_fixed_points() {
    let (below, above) = worst_errors(TABLE);
    print_worst("fixed table", &below, &above);
}

#[test]
fn helpers_match_mpmath_across_the_switch() {
    let (below, above) = worst_errors(DENSE);
    print_worst("dense |θ| ∈ [0.05, 0.2]", &below, &above);
}

/// The tables were generated for TAYLOR_SWITCH = 0.1; if the constant moves,
/// they must be regenerated so that they still bracket it.
#[test]
fn reference_tables_bracket_the_switch() {
    for rows in [TABLE, DENSE] {
        for sign in [1.0, -1.0] {
            let sw = sign * TAYLOR_SWITCH;
            assert!(
                rows.iter()
                    .any(|r| r.0.abs() < TAYLOR_SWITCH && (r.0 - sw).abs() <= 1e-9 * TAYLOR_SWITCH),
                "no reference just inside {sw}"
            );
            assert!(
                rows.iter()
                    .any(|r| r.0.abs() >= TAYLOR_SWITCH && (r.0 - sw).abs() <= 1e-9 * TAYLOR_SWITCH),
                "no reference just outside {sw}"
            );
        }
    }
}

fn ulps_from(x: f64, k: i64) -> f64 {
    // x > 0 here; k ulps up (k > 0) or down (k < 0).
    f64::from_bits((x.to_bits() as i64 + k) as u64)
}

/// Values and both derivatives are continuous across the switch: the jump
/// between the last Taylor point and the first direct point is ≤ 1e-12, and
/// at larger offsets δ the difference matches 2δ·f' to the same accuracy.
#[test]
fn helpers_are_continuous_across_the_switch() {
    let mut worst = [0.0f64; 6];
    for sign in [1.0, -1.0] {
        // Adjacent binary64 numbers on either side of |θ| = TAYLOR_SWITCH.
        for k in 1..=16 {
            let lo = sign * ulps_from(TAYLOR_SWITCH, -k);
            let hi = sign * ulps_from(TAYLOR_SWITCH, k - 1);
            assert!(lo.abs() < TAYLOR_SWITCH && hi.abs() >= TAYLOR_SWITCH);
            let (a, b) = (helper_values(lo), helper_values(hi));
            for i in 0..6 {
                let jump = (a[i] - b[i]).abs();
                worst[i] = worst[i].max(jump);
                assert!(
                    jump <= HELPER_TOL,
                    "{} jumps by {jump:e} between {lo:e} and {hi:e}",
                    HELPER_NAMES[i]
                );
            }
        }
        // Symmetric offsets: f(T+δ) − f(T−δ) ≈ 2δ f'(T) (f'' of c'' and sc''
        // is not available: bound it by |c'''|, |sc'''| ≤ 0.3 instead).
        for delta in [1e-12, 1e-10, 1e-8, 1e-6] {
            let t = sign * TAYLOR_SWITCH;
            let (a, b, m) = (
                helper_values(t - delta),
                helper_values(t + delta),
                helper_values(t),
            );
            let slopes = [m[1], m[2], f64::NAN, m[4], m[5], f64::NAN];
            for i in 0..6 {
                let diff = b[i] - a[i];
                let ok = if slopes[i].is_nan() {
                    diff.abs() <= HELPER_TOL + 2.0 * delta * 0.3
                } else {
                    (diff - 2.0 * delta * slopes[i]).abs() <= HELPER_TOL + delta * delta
                };
                assert!(
                    ok,
                    "{}: f(T+{delta:e}) − f(T−{delta:e}) = {diff:e} at T = {t}",
                    HELPER_NAMES[i]
                );
            }
        }
    }
    eprintln!(
        "largest jump across the switch (±1..16 ulps): {}",
        HELPER_NAMES
            .iter()
            .zip(worst)
            .map(|(n, w)| format!("{n} {w:.1e}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
}

#[test]
fn helper_limits_at_zero_are_exact() {
    let c = versine_ratio(0.0);
    let s = sinc(0.0);
    assert_eq!(
        c,
        Helper {
            value: 0.0,
            d1: 0.5,
            d2: 0.0
        }
    );
    assert_eq!(
        s,
        Helper {
            value: 1.0,
            d1: 0.0,
            d2: -1.0 / 3.0
        }
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// d1 and d2 are the derivatives of value and d1 (central differences),
    /// on both branches and across the switch.
    #[test]
    fn helper_derivatives_match_finite_differences(theta in -20.0f64..20.0) {
        let h = 1e-5;
        for f in [versine_ratio as fn(f64) -> Helper, sinc] {
            let (m, p, c) = (f(theta - h), f(theta + h), f(theta));
            let fd1 = (p.value - m.value) / (2.0 * h);
            let fd2 = (p.d1 - m.d1) / (2.0 * h);
            // truncation h²/6·|f'''| ≤ 1e-11, rounding ≈ 1e-16/h ≈ 1e-11
            prop_assert!((fd1 - c.d1).abs() <= 1e-9, "θ={theta}: d1 {} vs FD {fd1}", c.d1);
            prop_assert!((fd2 - c.d2).abs() <= 1e-9, "θ={theta}: d2 {} vs FD {fd2}", c.d2);
        }
    }

    /// 5. c is odd (c' even, c'' odd), sc is even (sc' odd, sc'' even).
    #[test]
    fn helper_parity(theta in -20.0f64..20.0) {
        let (a, b) = (helper_values(theta), helper_values(-theta));
        let parity = [-1.0, 1.0, -1.0, 1.0, -1.0, 1.0];
        for i in 0..6 {
            prop_assert!(
                (b[i] - parity[i] * a[i]).abs() <= 1e-15 * a[i].abs().max(1.0),
                "{} parity at θ={theta}: {} vs {}", HELPER_NAMES[i], a[i], b[i]
            );
        }
    }
}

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
