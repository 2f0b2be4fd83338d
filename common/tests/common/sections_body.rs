//! Multi-section kinematics (`docs/model.md` §7), `sprout_common::sections`:
//!
//! 4. the nearest body point against dense sampling;
//! 5. the `Shape` wrappers and `ShapeBounds`.

use std::f64::consts::PI;

use nalgebra::{SVector, Vector3};
use sprout_common::rng::SplitMix64;
use sprout_common::sections::{
    self, MAX_DOF, SectionLayout, Shape, body_point, closest_body_point, tip_jacobian,
};
use sprout_common::types::{Bounds, Obstacle, ShapeBounds};

use super::sections::{layout_of, random_case};

// ---------------------------------------------------------------------------
// 4. Nearest body point
// ---------------------------------------------------------------------------

/// Best of `m + 1` samples of section `i` on `[lo, hi]`: (distance, σ).
fn sample_best<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    c: &Vector3<f64>,
    i: usize,
    lo: f64,
    hi: f64,
    m: usize,
) -> Vec<(f64, f64)> {
    (0..=m)
        .map(|k| {
            let sigma = lo + (hi - lo) * k as f64 / m as f64;
            ((body_point(layout, q, i, sigma) - c).norm(), sigma)
        })
        .collect()
}

fn check_closest<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>, c: &Vector3<f64>) {
    let got = closest_body_point(layout, q, c);
    let ctx = format!("q = {:?}, c = {c:?}, got {got:?}", q.as_slice());
    assert!(
        got.section < layout.sections() && (0.0..=1.0).contains(&got.sigma),
        "{ctx}"
    );
    let on_body = body_point(layout, q, got.section, got.sigma);
    assert!((on_body - got.point).norm() < 1e-12, "{ctx}");
    assert!(
        (got.distance - (got.point - c).norm()).abs() < 1e-15,
        "{ctx}"
    );
    const M: usize = 2000;
    let mut coarse = f64::INFINITY;
    let mut refined = f64::INFINITY;
    for i in 0..layout.sections() {
        let mut samples = sample_best(layout, q, c, i, 0.0, 1.0, M);
        samples.sort_by(|a, b| a.0.total_cmp(&b.0));
        coarse = coarse.min(samples[0].0);
        // Refine around the three best samples of the section.
        for &(_, sigma) in samples.iter().take(3) {
            let (lo, hi) = (
                (sigma - 1.0 / M as f64).max(0.0),
                (sigma + 1.0 / M as f64).min(1.0),
            );
            for (d, _) in sample_best(layout, q, c, i, lo, hi, M) {
                refined = refined.min(d);
            }
        }
    }
    assert!(
        got.distance <= coarse + 1e-12,
        "farther than a sample ({coarse}): {ctx}"
    );
    assert!(
        (got.distance - refined).abs() <= 1e-9,
        "not within 1e-9 of the best refined sample ({refined}): {ctx}"
    );
    // d2_sigma: the second σ-derivative of the distance at an interior σ*.
    if got.d2_sigma > 0.0 && got.sigma > 1e-3 && got.sigma < 1.0 - 1e-3 {
        let f = |sg: f64| (body_point(layout, q, got.section, sg) - c).norm();
        // The distance's curvature changes over σ ~ distance / length: the
        // step stays well inside that (a point near the body is sharp).
        let length = layout.length(got.section, q[0]);
        let h = 1e-4 * (got.distance / length).min(1.0);
        let fd = (f(got.sigma + h) - 2.0 * f(got.sigma) + f(got.sigma - h)) / (h * h);
        assert!(
            (fd - got.d2_sigma).abs() <= 1e-4 * (1.0 + got.d2_sigma),
            "d2_sigma {} vs FD {fd}: {ctx}",
            got.d2_sigma
        );
    }
}

fn check_closest_seeded<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for zeros in 0..=5 {
        for _ in 0..40 {
            let (layout, q) = random_case::<NQ>(&mut rng, zeros);
            for _ in 0..3 {
                // Points near the body (obstacle centres worth avoiding).
                let section = (rng.next_u64() % layout.sections() as u64) as usize;
                let b = body_point(&layout, &q, section, rng.uniform(0.0, 1.0));
                let c = b + Vector3::new(
                    rng.uniform(-0.5, 0.5),
                    rng.uniform(-0.5, 0.5),
                    rng.uniform(-0.5, 0.5),
                );
                check_closest(&layout, &q, &c);
            }
            let c = Vector3::new(
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
            );
            check_closest(&layout, &q, &c);
        }
    }
}

#[test]
fn closest_point_beats_dense_sampling_one_section() {
    check_closest_seeded::<3>(30);
}

/// The closed form on arcs of more than a turn and on nearly straight
/// ones (θ within 1e-8 of 0, where the projection onto the line is used),
/// against dense sampling of the one-section centreline.
#[test]
fn one_section_closest_point_on_long_and_straight_arcs() {
    let mut rng = SplitMix64::new(34);
    let layout = SectionLayout::SINGLE;
    for case in 0..600 {
        let theta = match case % 3 {
            0 => rng.uniform(-3.0 * PI, 3.0 * PI),
            1 => rng.uniform(-1e-8, 1e-8),
            _ => rng.uniform(-1e-3, 1e-3),
        };
        let q = Vector3::new(rng.uniform(0.05, 2.0), theta, rng.uniform(-3.2, 3.2));
        let b = body_point(&layout, &q, 0, rng.uniform(0.0, 1.0));
        let c = b + Vector3::new(
            rng.uniform(-0.6, 0.6),
            rng.uniform(-0.6, 0.6),
            rng.uniform(-0.6, 0.6),
        );
        check_closest(&layout, &q, &c);
    }
}

#[test]
fn closest_point_beats_dense_sampling_two_sections() {
    check_closest_seeded::<5>(31);
}

#[test]
fn closest_point_beats_dense_sampling_three_sections() {
    check_closest_seeded::<7>(32);
}

#[test]
fn closest_point_beats_dense_sampling_four_sections() {
    check_closest_seeded::<9>(33);
}

#[test]
fn closest_point_tie_at_a_junction_goes_to_the_proximal_section() {
    // Straight robot; c level with the junction, off the axis: the nearest
    // point is the junction, σ = 1 of section 0 = σ = 0 of section 1.
    let layout = layout_of(&[0.5]);
    let q = SVector::<f64, 5>::from_column_slice(&[0.5, 0.0, 0.0, 0.0, 0.0]);
    let got = closest_body_point(&layout, &q, &Vector3::new(0.3, 0.0, 0.5));
    assert_eq!(
        (got.section, got.sigma, got.d2_sigma),
        (0, 1.0, 0.0),
        "{got:?}"
    );
    assert!((got.distance - 0.3).abs() < 1e-15);
}

// ---------------------------------------------------------------------------
// 5. Shape wrappers and ShapeBounds
// ---------------------------------------------------------------------------

fn pad<const NQ: usize>(q: &SVector<f64, NQ>) -> Shape {
    let mut s = Shape::zeros();
    s.fixed_rows_mut::<NQ>(0).copy_from(q);
    s
}

fn check_wrappers<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for zeros in 0..=5 {
        for _ in 0..10 {
            let (layout, q) = random_case::<NQ>(&mut rng, zeros);
            let shape = pad(&q);
            let (p, j) = tip_jacobian(&layout, &q);
            assert_eq!(sections::shape_tip(&layout, &shape), p);
            let (sp, sj) = sections::shape_tip_jacobian(&layout, &shape);
            assert_eq!(sp, p);
            assert_eq!(sj.fixed_columns::<NQ>(0).into_owned(), j);
            assert!(sj.columns(NQ, MAX_DOF - NQ).iter().all(|v| *v == 0.0));
            let c = Vector3::new(0.2, -0.1, 0.6);
            assert_eq!(
                sections::shape_closest_body_point(&layout, &shape, &c),
                closest_body_point(&layout, &q, &c)
            );
            // The dense clearance against a brute force over body_point.
            let obstacles = [
                Obstacle {
                    center: [0.2, -0.1, 0.6],
                    radius: 0.1,
                },
                Obstacle {
                    center: [-0.5, 0.4, 1.2],
                    radius: 0.2,
                },
            ];
            let (rb, rt) = (0.02, 0.04);
            let (mut want, mut body) = (f64::INFINITY, f64::INFINITY);
            for o in &obstacles {
                let c = o.center_vector();
                want = want.min((p - c).norm() - o.radius - rt);
                for i in 0..layout.sections() {
                    for m in 0..=256 {
                        let b = body_point(&layout, &q, i, m as f64 / 256.0);
                        body = body.min((b - c).norm() - o.radius - rb);
                    }
                }
            }
            want = want.min(body);
            let got = sections::shape_body_clearance(&layout, &shape, &obstacles, rb, rt).unwrap();
            assert_eq!(got, want, "{q:?}");
            // The exact nearest point is never farther than the samples.
            let exact = obstacles
                .iter()
                .map(|o| {
                    closest_body_point(&layout, &q, &o.center_vector()).distance - o.radius - rb
                })
                .fold(f64::INFINITY, f64::min);
            assert!(exact <= body + 1e-12, "{exact} > {body}");
        }
    }
}

#[test]
fn shape_wrappers_dispatch_on_the_layout() {
    check_wrappers::<5>(41);
    check_wrappers::<7>(42);
    check_wrappers::<9>(43);
}

#[test]
fn bounds_for_a_layout_repeat_the_angle_entries_per_section() {
    let b = Bounds::default();
    let layout = layout_of(&[0.3, 0.4]);
    let sb = b.for_layout(&layout);
    for (k, (lo, hi)) in [
        (0, (b.q_min[0], b.q_max[0])),
        (1, (b.q_min[1], b.q_max[1])),
        (2, (b.q_min[2], b.q_max[2])),
        (3, (b.q_min[1], b.q_max[1])),
        (6, (b.q_min[2], b.q_max[2])),
    ] {
        assert_eq!((sb.q_min[k], sb.q_max[k]), (lo, hi), "q entry {k}");
    }
    assert_eq!((sb.u_min[5], sb.u_max[5]), (b.u_min[1], b.u_max[1]));
    assert_eq!((sb.u_min[0], sb.u_max[0]), (b.u_min[0], b.u_max[0]));
    for k in 7..MAX_DOF {
        assert_eq!(
            (sb.q_min[k], sb.q_max[k], sb.u_min[k], sb.u_max[k]),
            (0.0, 0.0, 0.0, 0.0)
        );
    }
    assert_eq!((sb.p_min, sb.p_max), (b.p_min, b.p_max));

    // Saturation: clamp, padding forced to 0, any non-finite entry → u = 0.
    let mut u = Shape::from_element(1.0);
    let sat = sb.saturate_input(&u);
    assert_eq!(sat[0], b.u_max[0]);
    assert_eq!(sat[3], b.u_max[1]);
    assert!(sat.rows(7, 2).iter().all(|v| *v == 0.0));
    assert_eq!(sb.input_violation(&layout, &sat), 0.0);
    assert!((sb.input_violation(&layout, &u) - (1.0 - b.u_max[0])).abs() < 1e-15);
    u[8] = f64::NAN;
    let zero = sb.saturate_input(&u);
    assert_eq!(zero, sb.saturate_input(&Shape::zeros()));
    assert_eq!(zero, Shape::zeros());

    // One section: the old Bounds methods on the first three entries.
    let one = b.for_layout(&SectionLayout::SINGLE);
    let u3 = Vector3::new(0.5, -1.0, 0.2);
    let s3 = one.saturate_input(&sections::shape_from3(&u3));
    assert_eq!(sections::shape_head3(&s3), b.saturate_input(&u3));
    let q3 = Vector3::new(11.0, 0.3, -4.0);
    let p = Vector3::new(0.0, 5.0, 0.0);
    assert_eq!(
        one.state_violation(&SectionLayout::SINGLE, &sections::shape_from3(&q3), &p),
        b.state_violation(&q3, &p)
    );
    // State violation looks at every section's entries.
    let mut q = Shape::zeros();
    q[0] = 1.0;
    q[5] = 3.5;
    assert!((sb.state_violation(&layout, &q, &Vector3::zeros()) - (3.5 - PI)).abs() < 1e-15);

    let free = ShapeBounds::unbounded(&layout);
    let big = Shape::from_fn(|i, _| if i < 7 { -1e9 } else { 0.0 });
    assert_eq!(free.saturate_input(&big), big);
    assert_eq!(
        free.state_violation(&layout, &big, &Vector3::new(1e9, 0.0, 0.0)),
        0.0
    );
}
