//! Checks of the interior points' rows (`SweptRule::Points`, `swept`): a
//! segment whose checked points keep the margin is clear everywhere, the
//! rows' gradients and curvature against finite differences, obstacles
//! beyond the reach threshold cannot bind them, and a stage that kept
//! its margin lets the next step stop — for 1 to 4 sections.

use sprout_common::rng::SplitMix64;
use sprout_common::scenario::SweptRule;
use sprout_common::sections::{self, SectionLayout};
use sprout_common::{Obstacle, Scenario};

use super::NmpcConfig;
use super::constraints::{Constraints, Row};
use super::prediction::{Block, Prediction, Q};
use super::reach::{RowGroups, obstacle_key, reach_threshold};
use super::swept::{self, BETWEEN_POINTS, Part};
use super::tests::random_rate_plan;
use super::tests_swept::{config, config_for, layout, obstacle_near};

fn points_config(layout: SectionLayout) -> NmpcConfig {
    let mut cfg = config_for(layout, 0.05, 0.03);
    cfg.swept_rows = SweptRule::Points;
    cfg
}

/// `λ` of every checked point of the applied segment, its ends included.
fn checked_lambdas() -> impl Iterator<Item = f64> {
    (0..=BETWEEN_POINTS + 1).map(|i| i as f64 / (BETWEEN_POINTS + 1) as f64)
}

/// Obstacles sized so that the checked points of a segment keep exactly
/// the margin: the dense clearance along it is never negative. (The step's
/// bounds cover its own segments' bounds.)
fn soundness_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let (mut cases, mut dipped) = (0, 0);
    let mut tightest = f64::INFINITY;
    for _ in 0..200 {
        let layout = layout::<NQ>(&mut rng);
        let cfg = points_config(layout);
        let q_hat = config::<NQ>(&mut rng);
        let step = random_rate_plan(&mut rng, &cfg, &q_hat)[1];
        assert!(
            sections::segment_speed_bound(&layout, &q_hat, &step, 0.0).value
                <= swept::step_motion_bound(&cfg, &q_hat)
        );
        assert!(
            sections::segment_acceleration_bound(&layout, &q_hat, &step)
                <= swept::step_acceleration_bound(&cfg, &q_hat)
        );
        // The rule for the segment's own bounds: a step's, or a longer one
        // (where the gaps dip further).
        let q_1 = if rng.chance(0.3) {
            step
        } else {
            q_hat + (config::<NQ>(&mut rng) - q_hat) * rng.uniform(0.05, 0.3)
        };
        let (motion, bend) = (
            sections::segment_speed_bound(&layout, &q_hat, &q_1, 0.0).value,
            sections::segment_acceleration_bound(&layout, &q_hat, &q_1),
        );
        let at = |l: f64| q_hat + (q_1 - q_hat) * l;
        let mut o = obstacle_near(&mut rng, &layout, &at(0.5));
        for part in [Part::Body, Part::Tip] {
            o.radius = 0.0;
            let r_part = part.radius(&cfg, &o);
            let reach = checked_lambdas()
                .map(|l| part.distance(&layout, &at(l), &o) - r_part)
                .fold(f64::INFINITY, f64::min);
            // The radius at which the nearest checked point keeps exactly δ.
            let excess = |r: f64| reach - r - swept::between_margin(r + r_part, motion, bend);
            if excess(0.0) <= 0.0 {
                continue;
            }
            let (mut lo, mut hi) = (0.0, reach);
            for _ in 0..100 {
                let mid = 0.5 * (lo + hi);
                if excess(mid) > 0.0 {
                    lo = mid
                } else {
                    hi = mid
                }
            }
            o.radius = lo;
            let radius = part.radius(&cfg, &o);
            let margin = swept::between_margin(radius, motion, bend);
            let dense = (0..=2000)
                .map(|i| part.distance(&layout, &at(i as f64 / 2000.0), &o) - radius)
                .fold(f64::INFINITY, f64::min);
            assert!(
                dense >= -1e-12,
                "NQ {NQ} {part:?}: {dense} m inside between points clear by {margin}"
            );
            cases += 1;
            if dense < margin - 1e-9 {
                dipped += 1;
            }
            tightest = tightest.min(dense / margin);
        }
    }
    // Some gaps do come nearer than the checked points (the margin is
    // needed); at most half of it is spare (M bounds the fastest point).
    assert!(
        cases > 200 && dipped >= cases / 20,
        "{dipped} of {cases} dipped"
    );
    assert!(
        tightest < 0.96,
        "the gaps used at most {tightest} of the margin"
    );
}

#[test]
fn checked_points_that_keep_the_margin_clear_the_whole_segment() {
    soundness_check::<3>(91);
    soundness_check::<5>(92);
    soundness_check::<7>(93);
    soundness_check::<9>(94);
}

/// The interior points' rows in A against central differences of their
/// values, and their curvature (multiplier 1) against differences of A.
fn derivative_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let (mut checked, mut kinks) = (0, 0);
    for _ in 0..40 {
        let layout = layout::<NQ>(&mut rng);
        let mut cfg = points_config(layout);
        let q_hat = config::<NQ>(&mut rng);
        let obstacles: Vec<Obstacle> = (0..2)
            .map(|_| obstacle_near(&mut rng, &layout, &q_hat))
            .collect();
        cfg.obstacles = obstacles.clone();
        let (mut con, _) = Constraints::<NQ>::new(&cfg, RowGroups::ALL, obstacles.len());
        let plan = random_rate_plan(&mut rng, &cfg, &q_hat);
        let x: Vec<f64> = plan[1..].iter().flat_map(|q| q.iter().copied()).collect();
        let m = con.len();
        let between: Vec<usize> = (0..m)
            .filter(|&r| matches!(con.row(r), Row::Between { .. }))
            .collect();
        assert_eq!(
            between.len(),
            2 * 2 * BETWEEN_POINTS,
            "body and tip, two obstacles"
        );
        // Row r of A (stage 1's columns) linearised at `x`.
        let row_at = |x: &[f64], r: usize, con: &mut Constraints<NQ>| {
            let mut pred = Prediction::<NQ>::new(layout, cfg.model, cfg.horizon);
            pred.eval(x, &q_hat, true);
            con.refresh_nonlinear_rows(&cfg, &obstacles, &pred);
            let mut v = Q::<NQ>::zeros();
            for (c, val) in con.row_entries(r).unwrap() {
                assert!(c < NQ, "a row of stage 1 only");
                v[c] = val;
            }
            v
        };
        let value = |x: &[f64], r: usize, con: &Constraints<NQ>| {
            let mut pred = Prediction::<NQ>::new(layout, cfg.model, cfg.horizon);
            pred.eval(x, &q_hat, false);
            let mut g = vec![0.0; m];
            con.values(&cfg, &obstacles, x, &q_hat, &Q::zeros(), &pred.tip, &mut g);
            g[r]
        };
        for &r in &between {
            let grad = row_at(&x, r, &mut con);
            for col in 0..NQ {
                let fd = |h: f64| {
                    let mut xp = x.clone();
                    xp[col] += h;
                    let up = value(&xp, r, &con);
                    xp[col] -= 2.0 * h;
                    (up - value(&xp, r, &con)) / (2.0 * h)
                };
                let (f1, f2, g) = (fd(1e-7), fd(2e-7), grad[col]);
                let scale = 1.0 + g.abs();
                if (f1 - f2).abs() > 1e-5 * scale {
                    kinks += 1;
                    continue;
                }
                checked += 1;
                assert!(
                    (f1 - g).abs() < 1e-5 * scale,
                    "NQ {NQ} row {r} col {col}: fd {f1} vs {g}"
                );
            }
            // ∇²g_r in stage 1's block (multiplier 1) against differences
            // of row r of A.
            let mut z = vec![0.0; m];
            z[r] = 1.0;
            let mut pred = Prediction::<NQ>::new(layout, cfg.model, cfg.horizon);
            pred.eval(&x, &q_hat, true);
            let mut weights = vec![nalgebra::Vector3::zeros(); cfg.horizon];
            let mut blocks = vec![Block::<NQ>::zeros(); cfg.horizon * cfg.horizon];
            con.add_multiplier_curvature(&cfg, &z, &obstacles, &pred, &mut weights, &mut blocks);
            for col in 0..NQ {
                let h = 1e-6;
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[col] += h;
                xm[col] -= h;
                let fd = (row_at(&xp, r, &mut con) - row_at(&xm, r, &mut con)) / (2.0 * h);
                for i in 0..NQ {
                    let hess = blocks[0][(i, col)];
                    if (fd[i] - hess).abs() > 1e-4 * (1.0 + hess.abs()) {
                        kinks += 1;
                    } else {
                        checked += 1;
                    }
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
fn interior_point_rows_match_finite_differences() {
    derivative_check::<3>(101);
    derivative_check::<5>(102);
    derivative_check::<7>(103);
    derivative_check::<9>(104);
}

/// Obstacles just beyond the reach threshold leave every obstacle row of
/// every plan within the rate limits strictly satisfied.
fn relevance_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let mut rows = 0;
    for _ in 0..60 {
        let layout = layout::<NQ>(&mut rng);
        let mut cfg = points_config(layout);
        let q_hat = config::<NQ>(&mut rng);
        let thr = reach_threshold(&cfg, &q_hat);
        assert!(thr.is_finite());
        let obstacles: Vec<Obstacle> = (0..4)
            .map(|_| {
                let r = rng.uniform(0.0, 0.2);
                let c = rng.direction() * (thr + r + rng.uniform(1e-6, 1e-2));
                Obstacle {
                    center: [c.x, c.y, c.z],
                    radius: r,
                }
            })
            .collect();
        assert!(obstacles.iter().all(|o| obstacle_key(o) > thr));
        cfg.obstacles = obstacles.clone();
        let (con, _) = Constraints::<NQ>::new(&cfg, RowGroups::ALL, obstacles.len());
        let plan = random_rate_plan(&mut rng, &cfg, &q_hat);
        let x: Vec<f64> = plan[1..].iter().flat_map(|q| q.iter().copied()).collect();
        let mut pred = Prediction::<NQ>::new(layout, cfg.model, cfg.horizon);
        pred.eval(&x, &q_hat, false);
        let mut g = vec![0.0; con.len()];
        con.values(&cfg, &obstacles, &x, &q_hat, &Q::zeros(), &pred.tip, &mut g);
        for (r, v) in g.iter().enumerate() {
            if matches!(
                con.row(r),
                Row::Between { .. } | Row::Body { .. } | Row::Obstacle { .. }
            ) {
                rows += 1;
                assert!(
                    *v < 0.0,
                    "NQ {NQ}: {:?} binds out of reach ({v})",
                    con.row(r)
                );
            }
        }
    }
    assert!(rows > 1000);
}

#[test]
fn obstacles_out_of_reach_cannot_bind_an_interior_point_row() {
    relevance_check::<3>(111);
    relevance_check::<5>(112);
    relevance_check::<7>(113);
    relevance_check::<9>(114);
}

/// The next step's interior points ask at most what this step's stage 1
/// kept: a robot at that margin can stop (plan q̂ everywhere).
fn stopping_check<const NQ: usize>(seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for _ in 0..300 {
        let layout = layout::<NQ>(&mut rng);
        let cfg = points_config(layout);
        let q_hat = config::<NQ>(&mut rng);
        let q_1 = random_rate_plan(&mut rng, &cfg, &q_hat)[1];
        for radius in [0.03, 0.05, 0.2] {
            let margin = |q: &Q<NQ>| {
                swept::between_margin(
                    radius,
                    swept::step_motion_bound(&cfg, q),
                    swept::step_acceleration_bound(&cfg, q),
                )
            };
            let (kept, asked) = (swept::STAGE_MARGIN_RATIO * margin(&q_hat), margin(&q_1));
            assert!(
                asked <= kept,
                "NQ {NQ}: the next step asks {asked} > {kept} kept"
            );
        }
    }
}

#[test]
fn a_stage_that_kept_its_margin_can_stop_at_the_next_step() {
    stopping_check::<3>(121);
    stopping_check::<5>(122);
    stopping_check::<7>(123);
    stopping_check::<9>(124);
}

#[test]
fn the_margins_of_a_bench_robot_are_a_millimetre() {
    // One section from 0.4 m, the bench's rate limits: the cost of the
    // certificate in clearance.
    let s = Scenario::load("obstacle-avoidance").unwrap();
    let mut cfg = NmpcConfig::from_scenario(&s);
    cfg.swept_rows = SweptRule::Points;
    let q = Q::<3>::new(0.4, 0.0, 0.0);
    let delta = swept::between_margin(
        0.1,
        swept::step_motion_bound(&cfg, &q),
        swept::step_acceleration_bound(&cfg, &q),
    );
    assert!(delta > 0.0 && delta < 1e-3, "δ = {delta}");
}
