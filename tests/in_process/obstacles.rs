//! Whole-body obstacle avoidance (`docs/model.md` §6), closed in-process:
//! on a goal scene with two spheres, tip-only avoidance (`docs/model.md`
//! §3) lets the body centreline pass through the first sphere while the
//! tip stays clear; the exact body rows keep the dense body clearance at
//! every sample. Also: an obstacle that contains the fixed base is
//! reported, never run into. (The allocation check of the body rows is in
//! the `no_alloc` test binary, which owns the counting allocator.)

use sprout::metrics::Metrics;
use sprout::{Ended, SimResult, build_controller, simulate};
use sprout_common::Scenario;
use sprout_common::scenario::{AvoidMode, SolveMode};

/// The two-sphere goal scene (its comment says where the spheres sit).
const TWO_OBSTACLES: &str = include_str!("../support/two-obstacles.toml");

fn run(avoid: AvoidMode, mode: SolveMode) -> (Scenario, SimResult, Metrics) {
    let mut scenario = Scenario::from_toml(TWO_OBSTACLES, "two-obstacles").unwrap();
    scenario.avoid = avoid;
    scenario.controller.mode = mode;
    let mut controller = build_controller(&scenario).unwrap();
    let result = simulate(&scenario, controller.as_mut());
    let metrics = Metrics::compute(&scenario, &result);
    (scenario, result, metrics)
}

/// Dense body clearance (`docs/model.md` §6) of every sample.
fn clearances(scenario: &Scenario, result: &SimResult) -> Vec<f64> {
    result
        .samples
        .iter()
        .map(|s| {
            sprout_common::body_clearance(
                &sprout_common::sections::shape_head3(&s.q),
                &scenario.obstacles,
                scenario.body_radius(),
                scenario.tip_radius,
            )
            .unwrap()
        })
        .collect()
}

#[test]
fn the_default_is_whole_body_avoidance_with_the_tip_radius() {
    let scenario = Scenario::from_toml(TWO_OBSTACLES, "two-obstacles").unwrap();
    assert_eq!(scenario.avoid, AvoidMode::Body);
    assert_eq!(scenario.body_radius(), 0.05);
    for name in sprout_common::builtin::NAMES {
        let s = Scenario::load(name).unwrap();
        if s.layout().sections() > 1 || ["cluttered", "obstacle-camera"].contains(name) {
            continue; // not the report's: the planner and lab scenes avoid with the body
        }
        assert_eq!(
            s.avoid,
            AvoidMode::Tip,
            "{name}: the report's scenarios keep tip-only avoidance"
        );
    }
}

#[test]
fn tip_only_avoidance_lets_the_body_into_an_obstacle() {
    let (sc, r, m) = run(AvoidMode::Tip, SolveMode::Sqp);
    assert_eq!(r.ended, Ended::GoalReached);
    let tip = m.min_obstacle_clearance_m.unwrap();
    assert!(tip >= -1e-6, "tip clearance {tip}");
    let body = m.min_body_clearance_m.unwrap();
    assert!(body < -0.05, "tip-only avoidance should penetrate: {body}");
    let worst = clearances(&sc, &r)
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    assert_eq!(worst, body);
}

#[test]
fn whole_body_avoidance_keeps_the_dense_clearance_at_every_sample() {
    for mode in [SolveMode::Sqp, SolveMode::Rti] {
        let (sc, r, m) = run(AvoidMode::Body, mode);
        assert_eq!(r.ended, Ended::GoalReached, "{mode:?}");
        for (s, c) in r.samples.iter().zip(clearances(&sc, &r)) {
            assert!(c >= -1e-4, "{mode:?}: body clearance {c} at t = {}", s.t);
        }
        assert!(m.max_bound_violation <= 1e-6, "{mode:?}");
        assert_eq!(m.fallback_steps, 0, "{mode:?}");
        assert!(m.min_body_clearance_m.unwrap() >= -1e-4);
    }
}

#[test]
fn an_obstacle_that_contains_the_base_is_reported_not_run() {
    let text = TWO_OBSTACLES.replace(
        "{ center = [0.75, 0.75, 0.7], radius = 0.1 }",
        "{ center = [0.0, 0.05, 0.0], radius = 0.1 }",
    );
    let err = Scenario::from_toml(&text, "base").unwrap_err().to_string();
    assert!(
        err.contains("obstacles[1]") && err.contains("base"),
        "{err}"
    );
    // Tip-only avoidance does not constrain the base: the file is valid.
    let tip = text.replace("tip_radius = 0.05", "tip_radius = 0.05\navoid = \"tip\"");
    Scenario::from_toml(&tip, "base").unwrap();

    // A controller given such an obstacle directly reports every step as
    // infeasible and holds still (u = 0): no collision, no bound violation.
    let mut scenario = Scenario::from_toml(TWO_OBSTACLES, "two-obstacles").unwrap();
    scenario.obstacles[1].center = [0.0, 0.05, 0.0];
    scenario.duration = 1.0;
    let mut controller = build_controller(&scenario).unwrap();
    let result = simulate(&scenario, controller.as_mut());
    let m = Metrics::compute(&scenario, &result);
    assert_eq!(m.status_counts.get("infeasible"), Some(&m.steps));
    assert_eq!(m.max_bound_violation, 0.0);
    for s in &result.samples {
        assert_eq!(s.q, scenario.initial_shape());
    }
}

/// Every SQP step of the two-obstacle scene converges within the cap, in
/// both modes.
#[test]
fn every_sqp_step_of_the_two_obstacle_scene_converges() {
    for avoid in [AvoidMode::Tip, AvoidMode::Body] {
        let (_, r, m) = run(avoid, SolveMode::Sqp);
        assert_eq!(
            m.status_counts.get("converged").copied(),
            Some(r.steps()),
            "{avoid:?}: {:?}",
            m.status_counts
        );
    }
}

/// `trajectory.csv` carries the dense body clearance per sample, and
/// `summary.json`'s `min_body_clearance_m` is its minimum, in both modes.
#[test]
fn body_clearance_is_in_the_trajectory_and_the_summary() {
    use sprout::report::{Summary, TRAJECTORY_COLUMNS, write_trajectory_csv};
    let dir = crate::support::tmp("obstacles-csv");
    for avoid in [AvoidMode::Tip, AvoidMode::Body] {
        let (sc, r, m) = run(avoid, SolveMode::Sqp);
        let csv = dir.join(format!("{}.csv", avoid.name()));
        write_trajectory_csv(&csv, &r, &sc).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(header, TRAJECTORY_COLUMNS);
        let col = header.iter().position(|h| *h == "body_clearance").unwrap();
        let values: Vec<f64> = lines
            .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
            .collect();
        assert_eq!(values.len(), r.samples.len());
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(Some(min), m.min_body_clearance_m);
        let json = serde_json::to_value(Summary::new(&sc, &r, &m, None)).unwrap();
        assert_eq!(json["min_body_clearance_m"].as_f64(), Some(min));
        assert_eq!(json["avoid"], avoid.name());
    }
}

/// The body is bounded only at the samples: a sphere the tip passes
/// halfway through a sampling period, 1 mm inside it at the midpoint,
/// is missed by the sampled clearance and found by the swept one.
#[test]
fn the_swept_clearance_sees_a_cut_between_two_clear_samples() {
    use nalgebra::Vector3;
    use sprout::Sample;
    use sprout::metrics::{min_body_clearance, min_swept_body_clearance};
    use sprout_common::sections::{SectionLayout, Shape};
    use sprout_common::{Obstacle, kinematics};

    let layout = SectionLayout::new(&[]).unwrap();
    let (radius, tip_radius) = (0.05, 0.05);
    let q = |phi: f64| Vector3::new(1.0, 0.6, phi);
    let mid = q(std::f64::consts::FRAC_PI_4);
    // Centre on the tangent past the tip: the tip is the body's nearest
    // point, 1 mm inside (r + r_tip − 1 mm from the centre).
    let tip = kinematics::forward(&mid);
    let tangent = (tip - kinematics::forward(&Vector3::new(1.0 - 1e-6, 0.6 * (1.0 - 1e-6), mid.z)))
        .normalize();
    let c = tip + tangent * (radius + tip_radius - 1e-3);
    let obstacles = [Obstacle {
        center: [c.x, c.y, c.z],
        radius,
    }];
    let sample = |t: f64, qv: Vector3<f64>| {
        let mut shape = Shape::zeros();
        shape.fixed_rows_mut::<3>(0).copy_from(&qv);
        Sample {
            t,
            q: shape,
            p: kinematics::forward(&qv),
            p_ref: Vector3::zeros(),
            estimate: None,
            step: None,
        }
    };
    // φ from 0 to π/2 in one period: the midpoint (j = 4 of 8) is `mid`.
    let samples = [
        sample(0.0, q(0.0)),
        sample(0.1, q(std::f64::consts::FRAC_PI_2)),
    ];
    let at_samples = min_body_clearance(&samples, &layout, &obstacles, radius, tip_radius).unwrap();
    let between =
        min_swept_body_clearance(&samples, &layout, &obstacles, radius, tip_radius).unwrap();
    assert!(at_samples > 0.1, "the samples are clear: {at_samples}");
    assert!(
        (between + 1e-3).abs() < 1e-6,
        "1 mm inside at the midpoint: {between}"
    );
}

/// With either rule of `controller.swept_rows` every SQP step converges,
/// also where the robot jams against spheres (the cluttered pocket,
/// planner off), and the body stays clear between the samples as well as
/// at them; with the stages alone the jammed robot cuts the spheres
/// between them.
#[test]
fn with_swept_rows_every_step_converges_and_the_motion_stays_clear() {
    use sprout_common::scenario::SweptRule;
    let two = Scenario::from_toml(TWO_OBSTACLES, "two-obstacles").unwrap();
    let mut pocket = Scenario::load("cluttered").unwrap();
    pocket.planner.enabled = sprout_common::scenario::planner::PlannerEnabled::Off;
    for (name, s) in [("two-obstacles", two), ("cluttered, planner off", pocket)] {
        for rule in [SweptRule::Points, SweptRule::Bound, SweptRule::Off] {
            let mut s = s.clone();
            s.avoid = AvoidMode::Body;
            s.controller.swept_rows = rule;
            let mut controller = build_controller(&s).unwrap();
            let r = simulate(&s, controller.as_mut());
            let m = Metrics::compute(&s, &r);
            assert_eq!(
                m.status_counts.get("converged").copied(),
                Some(r.steps()),
                "{name}, {rule:?}: {:?}",
                m.status_counts
            );
            let between = m.min_swept_body_clearance_m.unwrap();
            if rule == SweptRule::Off {
                // Jammed against the pocket's spheres the body slides along
                // them and cuts the chords; the open scene stays clear.
                if name.starts_with("cluttered") {
                    assert!(
                        between < -1e-5,
                        "{name}, {rule:?}: {between} m between the samples"
                    );
                }
            } else {
                assert!(
                    between >= -1e-9,
                    "{name}, {rule:?}: {between} m between the samples"
                );
            }
        }
    }
}

// ---- the growth planner's scenes (docs/planner.md) ----

/// `name` in closed loop with its `[planner]` as written or switched off.
fn planned_run(name: &str, planner_off: bool) -> (SimResult, Metrics) {
    let mut s = Scenario::load(name).unwrap();
    if planner_off {
        s.planner.enabled = sprout_common::scenario::planner::PlannerEnabled::Off;
    }
    let mut controller = build_controller(&s).unwrap();
    let result = simulate(&s, controller.as_mut());
    let metrics = Metrics::compute(&s, &result);
    (result, metrics)
}

/// The cluttered built-ins are pockets the NMPC alone grows into and
/// stalls in, short of the goal; with the planner (on by "auto") the robot
/// reaches the goal with the body clear at the samples.
#[test]
fn the_cluttered_scenes_trap_the_nmpc_alone_and_the_planner_gets_out() {
    for name in ["cluttered", "two-section-cluttered"] {
        let (off, m_off) = planned_run(name, true);
        assert_eq!(off.ended, Ended::Stalled, "{name}, planner off");
        assert!(m_off.final_tip_error_m > 0.3, "{name}: {m_off:?}");
        let (on, m_on) = planned_run(name, false);
        assert_eq!(on.ended, Ended::GoalReached, "{name}, planner on");
        let body = m_on.min_body_clearance_m.unwrap();
        assert!(body >= -1e-6, "{name}: body clearance {body}");
    }
}

/// A goal beyond the robot's reach: every attempt (the first, then one a
/// second) says unreachable, and the closed loop is the planner-free one.
#[test]
fn an_unreachable_goal_leaves_the_nmpc_as_without_the_planner() {
    use sprout_planner::{PlanOutcome, Unreachable};
    use sprout_reference::plan::FollowEvent;
    let mut s = Scenario::load("cluttered").unwrap();
    s.reference = sprout_common::scenario::ReferenceSpec::Goal {
        position: [0.0, 0.0, 20.0],
    };
    s.duration = 3.5;
    let (on, events) = sprout::sim::simulate_planned(&s, build_controller(&s).unwrap().as_mut());
    let times: Vec<f64> = events.iter().map(|e| e.t).collect();
    assert_eq!(times.len(), 4, "{times:?}");
    for (k, e) in events.iter().enumerate() {
        assert!((e.t - k as f64).abs() < 1e-9, "{times:?}");
        assert_eq!(
            e.event,
            FollowEvent::Failed(PlanOutcome::GoalUnreachable(Unreachable::BeyondReach))
        );
    }
    s.planner.enabled = sprout_common::scenario::planner::PlannerEnabled::Off;
    let off = simulate(&s, build_controller(&s).unwrap().as_mut());
    assert_eq!(on.samples.len(), off.samples.len());
    for (a, b) in on.samples.iter().zip(&off.samples) {
        assert_eq!(a.q, b.q, "t = {}", a.t);
    }
}

/// `sprout bench obstacles --write-fields DIR` writes every field with the
/// planner off, and each file runs as the bench's planner-off run did.
#[test]
fn bench_obstacles_writes_the_fields_it_ran() {
    let dir = crate::support::tmp("bench-fields");
    let (out, fields) = (dir.join("bench"), dir.join("fields"));
    crate::support::run_ok(
        &dir,
        &[
            "bench",
            "obstacles",
            "--fields",
            "2",
            "--out",
            out.to_str().unwrap(),
            "--write-fields",
            fields.to_str().unwrap(),
        ],
        std::time::Duration::from_secs(120),
    );
    let bench: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("obstacles.json")).unwrap())
            .unwrap();
    for run in bench["runs"].as_array().unwrap() {
        let name = run["name"].as_str().unwrap();
        let path = fields.join(format!("{name}.toml"));
        let s = Scenario::load(path.to_str().unwrap()).unwrap();
        assert!(!s.plans(), "{name}: the planner is on");
        let result = simulate(&s, build_controller(&s).unwrap().as_mut());
        let m = Metrics::compute(&s, &result);
        let want = &run["planner_off"];
        assert_eq!(result.ended.name(), want["ended"], "{name}");
        assert_eq!(m.steps as u64, want["steps"].as_u64().unwrap(), "{name}");
        let cost = want["closed_loop_cost"].as_f64().unwrap();
        assert!((m.closed_loop_cost - cost).abs() <= 1e-9 * cost, "{name}");
    }
}
