//! Checks of the swept rows (`swept`): their gradients against finite
//! differences, the tip distance's curvature, that a row's value bounds
//! the clearance along the whole segment, and that the bound behind the
//! obstacle relevance covers every segment a step can plan — over
//! θ ∈ [−π, π] (0 exactly a quarter of the time) for 1 to 4 sections
//! (NQ = 3, 5, 7, 9).

use nalgebra::Vector3;
use sprout_common::rng::SplitMix64;
use sprout_common::scenario::{AvoidMode, SweptRule};
use sprout_common::sections::{self, SectionLayout};
use sprout_common::{Bounds, Obstacle, Scenario};

use super::NmpcConfig;
use super::constraints::{Constraints, Row};
use super::prediction::{Prediction, Q};
use super::reach::RowGroups;
use super::reach::{obstacle_key, reach_threshold};
use super::swept::{self, Part, SMOOTHING};
use super::tests::random_rate_plan;

/// A layout of `(NQ − 1)/2` sections with proximal lengths in [0.2, 0.6).
pub(super) fn layout<const NQ: usize>(rng: &mut SplitMix64) -> SectionLayout {
    let lengths: Vec<f64> = (1..(NQ - 1) / 2).map(|_| rng.uniform(0.2, 0.6)).collect();
    SectionLayout::new(&lengths).unwrap()
}

/// `s ∈ [0.2, 1.5]`, every θ_i ∈ [−π, π] (0 a quarter of the time), φ_i
/// ∈ [−π, π].
pub(super) fn config<const NQ: usize>(rng: &mut SplitMix64) -> Q<NQ> {
    let pi = std::f64::consts::PI;
    Q::<NQ>::from_fn(|i, _| match i {
        0 => rng.uniform(0.2, 1.5),
        i if i % 2 == 1 && rng.chance(0.25) => 0.0,
        _ => rng.uniform(-pi, pi),
    })
}

/// An end of a segment from `a`: a step of a controller (small), or far;
/// some entries unchanged (where the smoothing matters).
fn other_end<const NQ: usize>(rng: &mut SplitMix64, a: &Q<NQ>) -> Q<NQ> {
    let far = rng.chance(0.3);
    let mut b = *a;
    for i in 0..NQ {
        if rng.chance(0.2) {
            continue;
        }
        b[i] += if far {
            rng.uniform(-1.0, 1.0)
        } else {
            rng.uniform(-0.05, 0.05)
        };
    }
    b[0] = b[0].max(0.05);
    b
}

/// An obstacle near a random point of the body.
pub(super) fn obstacle_near<const NQ: usize>(
    rng: &mut SplitMix64,
    layout: &SectionLayout,
    q: &Q<NQ>,
) -> Obstacle {
    let i = (rng.next_u64() % layout.sections() as u64) as usize;
    let c = sections::body_point(layout, q, i, rng.uniform(0.0, 1.0))
        + Vector3::new(
            rng.uniform(-0.3, 0.3),
            rng.uniform(-0.3, 0.3),
            rng.uniform(-0.3, 0.3),
        );
    Obstacle {
        center: [c.x, c.y, c.z],
        radius: rng.uniform(0.0, 0.1),
    }
}

pub(super) fn config_for(layout: SectionLayout, tip_radius: f64, body_radius: f64) -> NmpcConfig {
    let mut cfg = NmpcConfig::from_scenario(&Scenario::load("obstacle-avoidance").unwrap());
    cfg.layout = layout;
    cfg.bounds = Bounds::default().for_layout(&layout);
    cfg.tip_radius = tip_radius;
    cfg.body_radius = body_radius;
    cfg.avoid = AvoidMode::Body;
    cfg.swept_rows = SweptRule::Bound;
    cfg
}

fn gradient_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let (mut checked, mut kinks) = (0, 0);
    for _ in 0..300 {
        let layout = layout::<NQ>(&mut rng);
        let cfg = config_for(layout, 0.05, 0.03);
        let a = config::<NQ>(&mut rng);
        let b = other_end(&mut rng, &a);
        let o = obstacle_near(&mut rng, &layout, &a);
        for part in [Part::Body, Part::Tip] {
            let (ga, gb) = swept::gradient(&layout, part, &a, &b, &o);
            let f = |a: &Q<NQ>, b: &Q<NQ>| swept::value(&cfg, part, a, b, &o);
            for i in 0..NQ {
                let mut e = Q::<NQ>::zeros();
                for (end, g) in [(0, ga[i]), (1, gb[i])] {
                    // Central differences at two steps: where they disagree
                    // the nearest point switches within the step (d is only
                    // C⁰ there); elsewhere both must match the gradient.
                    let fd = |h: f64, e: &mut Q<NQ>| {
                        e[i] = h;
                        let v = if end == 0 {
                            (f(&(a + *e), &b) - f(&(a - *e), &b)) / (2.0 * h)
                        } else {
                            (f(&a, &(b + *e)) - f(&a, &(b - *e))) / (2.0 * h)
                        };
                        e[i] = 0.0;
                        v
                    };
                    let (f1, f2) = (fd(2e-7, &mut e), fd(4e-7, &mut e));
                    let scale = 1.0 + g.abs();
                    if (f1 - f2).abs() > 1e-5 * scale {
                        kinks += 1;
                        continue;
                    }
                    checked += 1;
                    assert!(
                        (f1 - g).abs() < 1e-5 * scale,
                        "NQ {NQ} {part:?} end {end} entry {i}: fd {f1} vs {g} (a {a:?} b {b:?})"
                    );
                }
            }
        }
    }
    assert!(
        checked > 20 * kinks.max(1),
        "checked {checked}, kinks {kinks}"
    );
}

#[test]
fn swept_row_gradients_match_finite_differences() {
    gradient_check::<3>(31);
    gradient_check::<5>(32);
    gradient_check::<7>(33);
    gradient_check::<9>(34);
}

fn tip_hessian_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for _ in 0..100 {
        let layout = layout::<NQ>(&mut rng);
        let q = config::<NQ>(&mut rng);
        let o = obstacle_near(&mut rng, &layout, &q);
        let h = Part::Tip.hessian(&layout, &q, &o);
        let e = 1e-5;
        for i in 0..NQ {
            let mut dq = Q::<NQ>::zeros();
            dq[i] = e;
            let fd = (Part::Tip.gradient(&layout, &(q + dq), &o)
                - Part::Tip.gradient(&layout, &(q - dq), &o))
                / (2.0 * e);
            for r in 0..NQ {
                assert!(
                    (fd[r] - h[(r, i)]).abs() < 1e-5 * (1.0 + h[(r, i)].abs()),
                    "NQ {NQ} ({r},{i}): fd {} vs {}",
                    fd[r],
                    h[(r, i)]
                );
            }
        }
    }
}

#[test]
fn tip_distance_curvature_matches_finite_differences() {
    tip_hessian_check::<3>(41);
    tip_hessian_check::<5>(42);
    tip_hessian_check::<7>(43);
    tip_hessian_check::<9>(44);
}

/// Along the segment, the clearance never drops below minus half the row's
/// value: a row ≤ 0 clears the segment (dense in λ; the nearest point is
/// exact in σ).
fn soundness_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let mut tight = 0;
    for _ in 0..300 {
        let layout = layout::<NQ>(&mut rng);
        let cfg = config_for(layout, 0.05, 0.03);
        let a = config::<NQ>(&mut rng);
        let b = other_end(&mut rng, &a);
        let o = obstacle_near(&mut rng, &layout, &a);
        for part in [Part::Body, Part::Tip] {
            let bound = -0.5 * swept::value(&cfg, part, &a, &b, &o);
            let r = part.radius(&cfg, &o);
            let lowest = (0..=400)
                .map(|j| a + (b - a) * (j as f64 / 400.0))
                .map(|q| part.distance(&layout, &q, &o) - r)
                .fold(f64::INFINITY, f64::min);
            assert!(
                lowest >= bound - 1e-12,
                "NQ {NQ} {part:?}: clearance {lowest} below the bound {bound}"
            );
            if lowest - bound < 0.5 * (lowest.abs() + 1e-3) {
                tight += 1;
            }
        }
    }
    // The bound is not vacuous: often within a factor of the truth.
    assert!(tight > 30, "tight {tight}");
}

#[test]
fn a_satisfied_swept_row_clears_the_whole_segment() {
    soundness_check::<3>(51);
    soundness_check::<5>(52);
    soundness_check::<7>(53);
    soundness_check::<9>(54);
}

/// Every segment a step can plan from q̂ within the input bounds has its M
/// below [`swept::step_motion_bound`], and an obstacle beyond the reach
/// threshold has every such segment's swept row strictly satisfied.
fn relevance_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let mut far = 0;
    for _ in 0..100 {
        let layout = layout::<NQ>(&mut rng);
        let cfg = config_for(layout, 0.05, 0.03);
        let q_hat = config::<NQ>(&mut rng);
        let m_max = swept::step_motion_bound(&cfg, &q_hat);
        let thr = reach_threshold(&cfg, &q_hat);
        assert!(m_max.is_finite() && thr.is_finite());
        let plan = random_rate_plan(&mut rng, &cfg, &q_hat);
        // Obstacles just beyond the threshold, in random directions.
        let obstacles: Vec<Obstacle> = (0..5)
            .map(|_| {
                let r = rng.uniform(0.0, 0.2);
                let c = rng.direction() * (thr + r + rng.uniform(1e-6, 1e-2));
                Obstacle {
                    center: [c.x, c.y, c.z],
                    radius: r,
                }
            })
            .collect();
        for k in 1..=cfg.horizon {
            let (qa, qb) = (&plan[k - 1], &plan[k]);
            let m = sections::segment_speed_bound(&layout, qa, qb, SMOOTHING).value;
            assert!(m <= m_max, "NQ {NQ}: M {m} above the step bound {m_max}");
            for o in &obstacles {
                assert!(obstacle_key(o) > thr);
                far += 1;
                for part in [Part::Body, Part::Tip] {
                    let v = swept::value(&cfg, part, qa, qb, o);
                    assert!(
                        v < 0.0,
                        "NQ {NQ} {part:?}: an obstacle out of reach binds ({v})"
                    );
                }
            }
        }
    }
    assert!(far > 1000);
}

#[test]
fn obstacles_out_of_reach_cannot_bind_a_swept_row() {
    relevance_check::<3>(61);
    relevance_check::<5>(62);
    relevance_check::<7>(63);
    relevance_check::<9>(64);
}

/// A segment at rest (`a = b`) has `M(q, q)/2` at most the rest margin for
/// every configuration within the bounds: a stage that keeps the margin
/// can start a step that stops.
fn rest_margin_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for _ in 0..300 {
        let layout = layout::<NQ>(&mut rng);
        let mut q = config::<NQ>(&mut rng);
        q[0] = rng.uniform(0.0, 10.0);
        let (a, b) = swept::rest_margin(&layout);
        let margin = a + b * q[0];
        let m = sections::segment_speed_bound(&layout, &q, &q, SMOOTHING).value;
        assert!(m > 0.0, "NQ {NQ}: the smoothed bound at rest is {m}");
        assert!(
            0.5 * m <= margin,
            "NQ {NQ}: M(q, q)/2 = {} above the rest margin {margin}",
            0.5 * m
        );
    }
}

#[test]
fn a_stage_with_the_rest_margin_can_stop() {
    rest_margin_check::<3>(71);
    rest_margin_check::<5>(72);
    rest_margin_check::<7>(73);
    rest_margin_check::<9>(74);
}

/// The stage rows' gradients in A (the rest margin's slope in s included)
/// match central differences of the rows' values, at plans within the
/// rate limits near obstacles; rows whose nearest point switches within
/// the difference step are skipped, and counted.
fn stage_row_gradient_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let (mut checked, mut kinks) = (0, 0);
    for _ in 0..40 {
        let layout = layout::<NQ>(&mut rng);
        // r_tip > r_body: both the body and the tip rows are built.
        let mut cfg = config_for(layout, 0.05, 0.03);
        let q_hat = config::<NQ>(&mut rng);
        let obstacles: Vec<Obstacle> = (0..2)
            .map(|_| obstacle_near(&mut rng, &layout, &q_hat))
            .collect();
        cfg.obstacles = obstacles.clone();
        let (mut con, _) = Constraints::<NQ>::new(&cfg, RowGroups::ALL, obstacles.len());
        let plan = random_rate_plan(&mut rng, &cfg, &q_hat);
        let mut x: Vec<f64> = plan[1..].iter().flat_map(|q| q.iter().copied()).collect();
        let mut pred = Prediction::<NQ>::new(layout, cfg.model, cfg.horizon);
        pred.eval(&x, &q_hat, true);
        con.refresh_nonlinear_rows(&cfg, &obstacles, &pred);
        let m = con.len();
        let values = |x: &[f64], pred: &mut Prediction<NQ>| {
            pred.eval(x, &q_hat, false);
            let mut g = vec![0.0; m];
            con.values(&cfg, &obstacles, x, &q_hat, &Q::zeros(), &pred.tip, &mut g);
            g
        };
        for r in 0..m {
            let entries = con
                .row_entries(r)
                .filter(|_| matches!(con.row(r), Row::Body { .. } | Row::Obstacle { .. }));
            for (col, g) in entries.into_iter().flatten() {
                let fd = |h: f64, x: &mut Vec<f64>, pred: &mut Prediction<NQ>| {
                    let x0 = x[col];
                    x[col] = x0 + h;
                    let up = values(x, pred)[r];
                    x[col] = x0 - h;
                    let down = values(x, pred)[r];
                    x[col] = x0;
                    (up - down) / (2.0 * h)
                };
                let (f1, f2) = (fd(1e-7, &mut x, &mut pred), fd(2e-7, &mut x, &mut pred));
                let scale = 1.0 + g.abs();
                if (f1 - f2).abs() > 1e-5 * scale {
                    kinks += 1;
                    continue;
                }
                checked += 1;
                assert!(
                    (f1 - g).abs() < 1e-5 * scale,
                    "NQ {NQ} row {r} {:?} column {col}: fd {f1} vs {g}",
                    con.row(r)
                );
            }
        }
    }
    assert!(
        checked > 20 * kinks.max(1),
        "checked {checked}, kinks {kinks}"
    );
}

#[test]
fn stage_rows_with_the_rest_margin_match_finite_differences() {
    stage_row_gradient_check::<3>(81);
    stage_row_gradient_check::<5>(82);
    stage_row_gradient_check::<7>(83);
    stage_row_gradient_check::<9>(84);
}
