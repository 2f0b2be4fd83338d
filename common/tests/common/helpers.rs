//! The kinematics helpers `c(θ) = (1 − cos θ)/θ` and `sc(θ) = sin θ / θ`
//! with their derivatives (`docs/model.md` §1): accuracy against
//! high-precision reference values (mpmath), including a dense sweep across
//! the Taylor switch, continuity there, exact limits at 0, and parity.

// The reference tables hold values such as 1/π and 2/π at θ = π on purpose.
#![allow(clippy::approx_constant)]

use proptest::prelude::*;
use sprout_common::kinematics::{Helper, TAYLOR_SWITCH, sinc, versine_ratio};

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

/// 4036 rows: θ with |θ| ∈ [0.05, 0.2] (step 7.5e-5, both signs) plus
/// TAYLOR_SWITCH ± up to 8 ulps, produced by
/// `python3 common/tests/data/helper_reference.py dense` as text (one row
/// per line, `repr` of each binary64, which `str::parse` reads back to the
/// same value).
const DENSE_TEXT: &str = include_str!("../data/helpers_near_switch.txt");

/// [`DENSE_TEXT`] parsed.
fn dense() -> Vec<Row> {
    DENSE_TEXT
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().unwrap_or_else(|e| panic!("{x:?} in {l:?}: {e}")))
                .collect();
            assert_eq!(v.len(), 7, "{l:?}");
            (v[0], [v[1], v[2], v[3], v[4], v[5], v[6]])
        })
        .collect()
}

const HELPER_NAMES: [&str; 6] = ["c", "c'", "c''", "sc", "sc'", "sc''"];

/// The helpers' accuracy (`docs/model.md` §1): absolute 1e-12, relative
/// where |value| > 1.
const HELPER_TOL: f64 = 1e-12;

pub(super) fn helper_values(theta: f64) -> [f64; 6] {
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
    let (below, above) = worst_errors(&dense());
    print_worst("dense |θ| ∈ [0.05, 0.2]", &below, &above);
}

/// The tables were generated for TAYLOR_SWITCH = 0.1; if the constant moves,
/// they must be regenerated so that they still bracket it.
#[test]
fn reference_tables_bracket_the_switch() {
    let dense = dense();
    for rows in [TABLE, &dense[..]] {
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

pub(super) fn ulps_from(x: f64, k: i64) -> f64 {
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
