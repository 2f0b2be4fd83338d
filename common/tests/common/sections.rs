//! Multi-section kinematics (`docs/model.md` §7), `sprout_common::sections`:
//!
//! 1. n = 1 is the one-section kinematics bit for bit;
//! 2. closed-form checks (straight robots, a bent section then a straight
//!    one);
//! 3. central-difference checks of every derivative for n = 1..4 at seeded
//!    random configurations (θ_i = 0 exactly for some and for all i) and
//!    under proptest;
//!
//! (4, the nearest body point against dense sampling, and 5, the `Shape`
//! wrappers and `ShapeBounds`, are in `sections_body.rs`.)

use std::f64::consts::PI;

use nalgebra::{SMatrix, SVector, Vector3};
use proptest::prelude::*;
use sprout_common::kinematics;
use sprout_common::rng::SplitMix64;
use sprout_common::sections::{
    self, SectionLayout, Shape, body_hessians, body_jacobian, body_point, body_tangent,
    body_tangent_jacobian, closest_body_point, tip, tip_hessians, tip_jacobian,
};
use sprout_common::types::{Obstacle, body_clearance};

// ---------------------------------------------------------------------------
// Seeded random configurations
// ---------------------------------------------------------------------------

pub(super) fn layout_of(proximal: &[f64]) -> SectionLayout {
    SectionLayout::new(proximal).unwrap()
}

/// Random layout with `n` sections and a configuration; `zeros` picks
/// which θ_i are exactly 0: 0 none, 1 all, 2 a random subset, 3 only the
/// first, 4 only the last, 5 θ near the Taylor switch and 0.
pub(super) fn random_case<const NQ: usize>(
    rng: &mut SplitMix64,
    zeros: usize,
) -> (SectionLayout, SVector<f64, NQ>) {
    let n = (NQ - 1) / 2;
    let proximal: Vec<f64> = (0..n - 1).map(|_| rng.uniform(0.1, 1.5)).collect();
    let layout = layout_of(&proximal);
    let mut q = SVector::<f64, NQ>::zeros();
    q[0] = rng.uniform(0.05, 2.0);
    for i in 0..n {
        let it = SectionLayout::theta_index(i);
        q[it] = rng.uniform(-PI, PI);
        q[SectionLayout::phi_index(i)] = rng.uniform(-PI, PI);
        let zero = match zeros {
            1 => true,
            2 => rng.next_u64().is_multiple_of(2),
            3 => i == 0,
            4 => i + 1 == n,
            _ => false,
        };
        if zeros == 5 {
            q[it] = match rng.next_u64() % 4 {
                0 => 0.0,
                1 => kinematics::TAYLOR_SWITCH * (1.0 + rng.uniform(-1e-6, 1e-6)),
                2 => -kinematics::TAYLOR_SWITCH,
                _ => rng.uniform(-0.2, 0.2),
            };
        }
        if zero {
            q[it] = 0.0;
        }
    }
    (layout, q)
}

/// Total length of the robot (scales every derivative).
fn total_length<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>) -> f64 {
    layout.proximal().iter().sum::<f64>() + q[0].abs()
}

// ---------------------------------------------------------------------------
// Finite differences
// ---------------------------------------------------------------------------

const H: f64 = 1e-5;

fn unit<const NQ: usize>(k: usize) -> SVector<f64, NQ> {
    let mut e = SVector::<f64, NQ>::zeros();
    e[k] = H;
    e
}

/// Central-difference Jacobian of a point function of q.
fn fd_jacobian<const NQ: usize>(
    f: impl Fn(&SVector<f64, NQ>) -> Vector3<f64>,
    q: &SVector<f64, NQ>,
) -> SMatrix<f64, 3, NQ> {
    let mut j = SMatrix::<f64, 3, NQ>::zeros();
    for k in 0..NQ {
        let e = unit::<NQ>(k);
        j.set_column(k, &((f(&(q + e)) - f(&(q - e))) / (2.0 * H)));
    }
    j
}

/// Central-difference Hessians from an analytic Jacobian:
/// `H_c[(a, b)] = ∂J_{c,a}/∂q_b`.
fn fd_hessians<const NQ: usize>(
    jac: impl Fn(&SVector<f64, NQ>) -> SMatrix<f64, 3, NQ>,
    q: &SVector<f64, NQ>,
) -> [SMatrix<f64, NQ, NQ>; 3] {
    let mut h = [SMatrix::<f64, NQ, NQ>::zeros(); 3];
    for b in 0..NQ {
        let e = unit::<NQ>(b);
        let dj = (jac(&(q + e)) - jac(&(q - e))) / (2.0 * H);
        for (c, hc) in h.iter_mut().enumerate() {
            for a in 0..NQ {
                hc[(a, b)] = dj[(c, a)];
            }
        }
    }
    h
}

fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// Every derivative of the tip and of body points of every section
/// against central differences (tolerance 1e-7·(1 + L)² — truncation
/// ≈ H²·L³, rounding ≈ 1e-16·L/H — relative to derivatives of size ≈ L).
fn check_derivatives<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> Result<(), String> {
    let n = layout.sections();
    let l = total_length(layout, q);
    let tol = 1e-7 * (1.0 + l) * (1.0 + l);
    let ctx = || {
        format!(
            "n = {n}, layout {:?}, q = {:?}",
            layout.proximal(),
            q.as_slice()
        )
    };
    let close = |what: &str, got: &[f64], want: &[f64]| -> Result<(), String> {
        if got.iter().any(|v| !v.is_finite()) {
            return Err(format!("{what} not finite at {}", ctx()));
        }
        let err = got
            .iter()
            .zip(want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if err > tol {
            return Err(format!(
                "{what}: error {err:e} > {tol:e} at {}\ngot  {got:?}\nwant {want:?}",
                ctx()
            ));
        }
        Ok(())
    };

    // Tip.
    let (p, j) = tip_jacobian(layout, q);
    if p != tip(layout, q) {
        return Err(format!("tip_jacobian's p differs from tip at {}", ctx()));
    }
    close(
        "tip J",
        j.as_slice(),
        fd_jacobian(|q| tip(layout, q), q).as_slice(),
    )?;
    let h = tip_hessians(layout, q);
    let hd = fd_hessians(|q| tip_jacobian(layout, q).1, q);
    for c in 0..3 {
        if h[c] != h[c].transpose() {
            return Err(format!("tip H[{c}] not symmetric at {}", ctx()));
        }
        close(&format!("tip H[{c}]"), h[c].as_slice(), hd[c].as_slice())?;
    }
    // The tip is the distal section's σ = 1.
    if body_jacobian(layout, q, n - 1, 1.0) != j {
        return Err(format!("body_jacobian(n − 1, 1) ≠ tip J at {}", ctx()));
    }

    // Body points of every section, σ in the interior and at both ends.
    for section in 0..n {
        for sigma in [0.0, 0.37, 0.81, 1.0] {
            let what = |name: &str| format!("{name} (section {section}, σ = {sigma})");
            let jb = body_jacobian(layout, q, section, sigma);
            let jd = fd_jacobian(|q| body_point(layout, q, section, sigma), q);
            close(&what("body J"), jb.as_slice(), jd.as_slice())?;
            let hb = body_hessians(layout, q, section, sigma);
            let hd = fd_hessians(|q| body_jacobian(layout, q, section, sigma), q);
            for c in 0..3 {
                if hb[c] != hb[c].transpose() {
                    return Err(format!("{} not symmetric at {}", what("body H"), ctx()));
                }
                close(
                    &what(&format!("body H[{c}]")),
                    hb[c].as_slice(),
                    hd[c].as_slice(),
                )?;
            }
            let t = body_tangent(layout, q, section, sigma);
            let td = (body_point(layout, q, section, sigma + H)
                - body_point(layout, q, section, sigma - H))
                / (2.0 * H);
            close(&what("tangent"), t.as_slice(), td.as_slice())?;
            let tj = body_tangent_jacobian(layout, q, section, sigma);
            let tjd = fd_jacobian(|q| body_tangent(layout, q, section, sigma), q);
            close(&what("tangent J"), tj.as_slice(), tjd.as_slice())?;
            // Nothing of a point depends on the sections after it.
            for k in SectionLayout::phi_index(section) + 1..NQ {
                if jb.column(k).iter().any(|v| *v != 0.0) {
                    return Err(format!(
                        "{}: column {k} not zero at {}",
                        what("body J"),
                        ctx()
                    ));
                }
            }
        }
    }
    Ok(())
}

/// ≥ 40 seeded configurations per zero pattern for one dimension.
fn check_seeded<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for zeros in 0..=5 {
        for _ in 0..40 {
            let (layout, q) = random_case::<NQ>(&mut rng, zeros);
            if let Err(e) = check_derivatives(&layout, &q) {
                panic!("{e}");
            }
        }
    }
}

#[test]
fn derivatives_match_finite_differences_one_section() {
    check_seeded::<3>(1);
}

#[test]
fn derivatives_match_finite_differences_two_sections() {
    check_seeded::<5>(2);
}

#[test]
fn derivatives_match_finite_differences_three_sections() {
    check_seeded::<7>(3);
}

#[test]
fn derivatives_match_finite_differences_four_sections() {
    check_seeded::<9>(4);
}

fn theta() -> impl Strategy<Value = f64> {
    prop_oneof![4 => -PI..=PI, 1 => Just(0.0), 1 => -0.2f64..=0.2]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn derivatives_match_finite_differences_proptest_two(
        l1 in 0.05f64..2.0, s in 0.0f64..2.0,
        th in proptest::array::uniform2(theta()), ph in proptest::array::uniform2(-PI..=PI),
    ) {
        let layout = layout_of(&[l1]);
        let q = SVector::<f64, 5>::from_column_slice(&[s, th[0], ph[0], th[1], ph[1]]);
        check_derivatives(&layout, &q).map_err(TestCaseError::fail)?;
    }

    #[test]
    fn derivatives_match_finite_differences_proptest_four(
        l in proptest::array::uniform3(0.05f64..1.5), s in 0.0f64..2.0,
        th in proptest::array::uniform4(theta()), ph in proptest::array::uniform4(-PI..=PI),
    ) {
        let layout = layout_of(&l);
        let q = SVector::<f64, 9>::from_column_slice(&[
            s, th[0], ph[0], th[1], ph[1], th[2], ph[2], th[3], ph[3],
        ]);
        check_derivatives(&layout, &q).map_err(TestCaseError::fail)?;
    }

    #[test]
    fn finite_for_any_angles(
        l in proptest::array::uniform3(0.0f64..1e3), s in -1e3f64..1e3,
        th in proptest::array::uniform4(-1e6f64..1e6), ph in proptest::array::uniform4(-1e6f64..1e6),
    ) {
        let layout = layout_of(&l.map(|v| v + 1e-9));
        let q = SVector::<f64, 9>::from_column_slice(&[
            s, th[0], ph[0], th[1], ph[1], th[2], ph[2], th[3], ph[3],
        ]);
        prop_assert!(finite_everywhere(&layout, &q));
    }
}

/// Every output of every function finite at `q`.
fn finite_everywhere<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>) -> bool {
    let (p, j) = tip_jacobian(layout, q);
    let mut ok = all_finite(&p) && all_finite(&j) && all_finite(&tip(layout, q));
    ok &= tip_hessians(layout, q).iter().all(all_finite);
    for section in 0..layout.sections() {
        for sigma in [0.0, 0.5, 1.0] {
            ok &= all_finite(&body_point(layout, q, section, sigma));
            ok &= all_finite(&body_jacobian(layout, q, section, sigma));
            ok &= body_hessians(layout, q, section, sigma)
                .iter()
                .all(all_finite);
            ok &= all_finite(&body_tangent(layout, q, section, sigma));
            ok &= all_finite(&body_tangent_jacobian(layout, q, section, sigma));
        }
    }
    let b = closest_body_point(layout, q, &Vector3::new(0.3, -0.2, 0.5));
    ok && all_finite(&b.point) && b.distance.is_finite() && b.d2_sigma.is_finite()
}

#[test]
fn finite_at_theta_zero_for_some_and_all_sections() {
    let mut rng = SplitMix64::new(7);
    for zeros in 0..=5 {
        for _ in 0..40 {
            let (l, q) = random_case::<9>(&mut rng, zeros);
            assert!(finite_everywhere(&l, &q), "{q:?}");
            let (l, q) = random_case::<5>(&mut rng, zeros);
            assert!(finite_everywhere(&l, &q), "{q:?}");
        }
    }
    // Everything straight, s = 0 and a zero-length base too.
    let layout = layout_of(&[1.0, 1e-300, 0.5]);
    assert!(finite_everywhere(&layout, &SVector::<f64, 9>::zeros()));
}

// ---------------------------------------------------------------------------
// 1. n = 1 is kinematics, bit for bit
// ---------------------------------------------------------------------------

#[test]
fn one_section_is_the_kinematics_module_bit_for_bit() {
    let layout = SectionLayout::SINGLE;
    let mut rng = SplitMix64::new(11);
    for zeros in 0..=5 {
        for _ in 0..200 {
            let (_, q) = random_case::<3>(&mut rng, zeros);
            let q3 = Vector3::new(q[0], q[1], q[2]);
            let (p, j) = kinematics::forward_jacobian(&q3);
            assert_eq!(tip(&layout, &q), kinematics::forward(&q3));
            let (tp, tj) = tip_jacobian(&layout, &q);
            assert_eq!(tp, p);
            assert_eq!(tj, j);
            assert_eq!(tip_hessians(&layout, &q), kinematics::hessians(&q3));
            for sigma in [0.0, rng.uniform(0.0, 1.0), 1.0] {
                assert_eq!(
                    body_point(&layout, &q, 0, sigma),
                    kinematics::body_point(&q3, sigma)
                );
                assert_eq!(
                    body_jacobian(&layout, &q, 0, sigma),
                    kinematics::body_jacobian(&q3, sigma)
                );
                assert_eq!(
                    body_hessians(&layout, &q, 0, sigma),
                    kinematics::body_hessians(&q3, sigma)
                );
                assert_eq!(
                    body_tangent(&layout, &q, 0, sigma),
                    kinematics::body_tangent(&q3, sigma)
                );
                assert_eq!(
                    body_tangent_jacobian(&layout, &q, 0, sigma),
                    kinematics::body_tangent_jacobian(&q3, sigma)
                );
            }
            let c = Vector3::new(
                rng.uniform(-2.0, 2.0),
                rng.uniform(-2.0, 2.0),
                rng.uniform(-1.0, 3.0),
            );
            let want = kinematics::closest_body_point(&q3, &c);
            let got = closest_body_point(&layout, &q, &c);
            assert_eq!(
                (
                    got.section,
                    got.sigma,
                    got.point,
                    got.distance,
                    got.d2_sigma
                ),
                (0, want.sigma, want.point, want.distance, want.d2_sigma)
            );
            // The Shape wrappers.
            let shape = sections::shape_from3(&q3);
            assert_eq!(sections::shape_tip(&layout, &shape), p);
            let (sp, sj) = sections::shape_tip_jacobian(&layout, &shape);
            assert_eq!(sp, p);
            assert_eq!(sj.fixed_columns::<3>(0).into_owned(), j);
            assert!(sj.fixed_columns::<6>(3).iter().all(|v| *v == 0.0));
            assert_eq!(sections::shape_closest_body_point(&layout, &shape, &c), got);
            let obstacles = [
                Obstacle {
                    center: c.into(),
                    radius: 0.1,
                },
                Obstacle {
                    center: [0.2, 0.1, 0.4],
                    radius: 0.05,
                },
            ];
            assert_eq!(
                sections::shape_body_clearance(&layout, &shape, &obstacles, 0.03, 0.05),
                body_clearance(&q3, &obstacles, 0.03, 0.05)
            );
        }
    }
    assert_eq!(
        sections::shape_body_clearance(&layout, &Shape::zeros(), &[], 0.1, 0.1),
        None
    );
}

// ---------------------------------------------------------------------------
// 2. Closed forms
// ---------------------------------------------------------------------------

#[test]
fn straight_robots_point_up_the_z_axis() {
    let mut rng = SplitMix64::new(21);
    for _ in 0..50 {
        let l1 = rng.uniform(0.1, 2.0);
        let s = rng.uniform(0.0, 2.0);
        let q = SVector::<f64, 5>::from_column_slice(&[
            s,
            0.0,
            rng.uniform(-PI, PI),
            0.0,
            rng.uniform(-PI, PI),
        ]);
        let layout = layout_of(&[l1]);
        let p = tip(&layout, &q);
        assert_eq!(p, Vector3::new(0.0, 0.0, l1 + s), "{q:?}");
        assert_eq!(tip_jacobian(&layout, &q).0, p);
        // The junction is at height ℓ1, halfway up section 1 at ℓ1/2.
        assert_eq!(body_point(&layout, &q, 1, 0.0), Vector3::new(0.0, 0.0, l1));
        assert!(
            (body_point(&layout, &q, 0, 0.5) - Vector3::new(0.0, 0.0, 0.5 * l1)).norm() < 1e-15
        );
    }
    // Four straight sections.
    let layout = layout_of(&[0.3, 0.2, 0.1]);
    let mut q = SVector::<f64, 9>::zeros();
    q[0] = 0.4;
    assert!((tip(&layout, &q) - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-15);
}

#[test]
fn a_bent_section_then_a_straight_one_lands_at_the_analytic_point() {
    // θ1 = π/2, φ1 = 0, ℓ1 = 1: the first arc ends at (2/π, 0, 2/π) pointing
    // along +x; a straight distal section of length s continues along x.
    let layout = layout_of(&[1.0]);
    let s = 0.7;
    let q = SVector::<f64, 5>::from_column_slice(&[s, PI / 2.0, 0.0, 0.0, 1.3]);
    let want = Vector3::new(2.0 / PI + s, 0.0, 2.0 / PI);
    assert!(
        (tip(&layout, &q) - want).norm() < 1e-15,
        "{}",
        tip(&layout, &q)
    );
    // Any bend: t1 + s·(end tangent of section 1), the tangent
    // (cos φ sin θ, sin φ sin θ, cos θ).
    let mut rng = SplitMix64::new(22);
    for _ in 0..100 {
        let (l1, s) = (rng.uniform(0.1, 2.0), rng.uniform(0.0, 2.0));
        let (th, ph) = (rng.uniform(-PI, PI), rng.uniform(-PI, PI));
        let layout = layout_of(&[l1]);
        let q = SVector::<f64, 5>::from_column_slice(&[s, th, ph, 0.0, rng.uniform(-PI, PI)]);
        let t1 = kinematics::forward(&Vector3::new(l1, th, ph));
        let m = Vector3::new(ph.cos() * th.sin(), ph.sin() * th.sin(), th.cos());
        assert!((tip(&layout, &q) - (t1 + s * m)).norm() < 1e-14, "{q:?}");
        // Its midpoint: σ = ½ of a straight segment.
        let mid = body_point(&layout, &q, 1, 0.5);
        assert!((mid - (t1 + 0.5 * s * m)).norm() < 1e-14);
    }
    // Two sections bent in the same plane by θ1, θ2 make one arc of θ1 + θ2
    // when their curvatures match (θ1/ℓ1 = θ2/s).
    let (l1, s, kappa, ph) = (0.8, 0.5, 1.7, 0.4);
    let layout = layout_of(&[l1]);
    let q = SVector::<f64, 5>::from_column_slice(&[s, kappa * l1, ph, kappa * s, ph]);
    let one = kinematics::forward(&Vector3::new(l1 + s, kappa * (l1 + s), ph));
    assert!((tip(&layout, &q) - one).norm() < 1e-14);
}
