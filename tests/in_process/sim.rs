//! The in-process closed loop, the metrics of `docs/model.md` §5 and the
//! `sprout` CLI.

use sprout_common::sections::{SectionLayout, shape_from3, shape_head3};
use std::time::Duration;

use nalgebra::Vector3;
use sprout::metrics::{self, Metrics};
use sprout::report::TRAJECTORY_COLUMNS;
use sprout::{Ended, Sample, SimResult, build_controller, robustness, simulate};
use sprout_common::scenario::ControllerKind;
use sprout_common::{Bounds, Obstacle, Scenario};
use sprout_controller::{StepReport, StepStatus};

use crate::support::tmp;

fn run(name: &str) -> (Scenario, SimResult, Metrics) {
    let scenario = Scenario::load(name).unwrap();
    let mut controller = build_controller(&scenario).unwrap();
    let result = simulate(&scenario, controller.as_mut());
    let metrics = Metrics::compute(&scenario, &result);
    (scenario, result, metrics)
}

fn assert_metrics_finite(m: &Metrics) {
    for (name, v) in [
        ("tip_rmse_m", m.tip_rmse_m),
        ("final_tip_error_m", m.final_tip_error_m),
        ("closed_loop_cost", m.closed_loop_cost),
        ("max_bound_violation", m.max_bound_violation),
        ("solve p50", m.solve_us.p50),
        ("solve p99", m.solve_us.p99),
        ("solve max", m.solve_us.max),
        ("qp_iterations_mean", m.qp_iterations_mean),
        ("sqp_iterations_mean", m.sqp_iterations_mean),
    ] {
        assert!(v.is_finite(), "{name} = {v}");
    }
}

#[test]
fn jacobian_run_stays_inside_input_bounds() {
    let (scenario, result, m) = run("jacobian");
    assert_eq!(result.controller, "jacobian");
    assert_eq!(result.ended, Ended::Completed);
    assert_eq!(result.samples.len(), scenario.steps() + 1);
    assert_eq!(m.steps, 400);
    assert!(result.samples.last().unwrap().step.is_none());
    assert_metrics_finite(&m);
    let b = &scenario.bounds;
    let mut s_prev = f64::NEG_INFINITY;
    for (k, s) in result.samples.iter().enumerate() {
        assert!((s.t - k as f64 * scenario.ts).abs() < 1e-12);
        assert!(s.q[0] >= s_prev, "s shrank at k = {k}");
        assert!(s.q[0] >= b.q_min[0] && s.q[0] <= b.q_max[0]);
        s_prev = s.q[0];
        if let Some(step) = &s.step {
            assert_eq!(
                b.input_violation(&shape_head3(&step.u)),
                0.0,
                "u = {:?} at k = {k}",
                step.u
            );
            assert!(step.u[0] >= 0.0);
        }
    }
    assert_eq!(m.bound_violation.input, 0.0);
    assert_eq!(m.fallback_steps, 0);
    assert_eq!(m.status_counts.get("converged"), Some(&400));
    assert_eq!(m.min_obstacle_clearance_m, None);
    // ṡ ≤ 0.1 m/s: the 0.2 m/s climb of the helix is out of reach.
    assert!(m.final_tip_error_m > 1.0);
}

#[test]
fn unconstrained_jacobian_tracks_better() {
    let (_, _, mc) = run("jacobian");
    let (scenario, result, m) = run("jacobian-unconstrained");
    assert_eq!(result.samples.len(), scenario.steps() + 1);
    assert_metrics_finite(&m);
    assert!(
        m.tip_rmse_m < mc.tip_rmse_m,
        "{} vs {}",
        m.tip_rmse_m,
        mc.tip_rmse_m
    );
    // Measured against the scenario's nominal bounds, unconstrained inputs
    // leave them.
    assert!(m.bound_violation.input > 0.0);
    let fastest = result
        .samples
        .iter()
        .filter_map(|s| s.step)
        .map(|r| r.u[0])
        .fold(0.0, f64::max);
    assert!(fastest > scenario.bounds.u_max[0], "ṡ max {fastest}");
}

#[test]
fn simulation_is_deterministic() {
    let (_, a, ma) = run("jacobian");
    let (_, b, mb) = run("jacobian");
    let states = |r: &SimResult| r.samples.iter().map(|s| (s.q, s.p)).collect::<Vec<_>>();
    assert_eq!(states(&a), states(&b));
    assert_eq!(ma.tip_rmse_m, mb.tip_rmse_m);
    assert_eq!(ma.closed_loop_cost, mb.closed_loop_cost);
}

#[test]
fn goal_reaching_run_stops_before_the_controller_acts() {
    let mut scenario = Scenario::load("obstacle-avoidance").unwrap();
    scenario.controller.kind = ControllerKind::Jacobian;
    let mut controller = build_controller(&scenario).unwrap();
    let result = simulate(&scenario, controller.as_mut());
    assert_eq!(result.ended, Ended::GoalReached);
    let last = result.samples.last().unwrap();
    assert!(last.step.is_none());
    assert!((last.p - Vector3::new(1.0, 1.0, 1.0)).norm() < scenario.goal_tolerance);
    // Every earlier sample was still outside the tolerance.
    for s in &result.samples[..result.samples.len() - 1] {
        assert!(s.step.is_some());
        assert!((s.p - Vector3::new(1.0, 1.0, 1.0)).norm() >= scenario.goal_tolerance);
    }
    let m = Metrics::compute(&scenario, &result);
    assert_eq!(m.steps, result.samples.len() - 1);
    assert!(m.min_obstacle_clearance_m.is_some());
}

/// A sphere on the growth axis between the straight robot and its goal:
/// the body grows into contact and holds still (θ = 0 is a stationary
/// point by symmetry, and the robot cannot retract).
#[test]
fn a_goal_run_that_holds_still_away_from_the_goal_ends_stalled() {
    let dir = tmp("stall");
    let path = crate::support::jam_on_axis(&dir, 30.0);
    let scenario = Scenario::load(path.to_str().unwrap()).unwrap();
    let mut controller = build_controller(&scenario).unwrap();
    let result = simulate(&scenario, controller.as_mut());
    assert_eq!(result.ended, Ended::Stalled);
    // It ended long before the 300 scheduled steps, after STALL_STEPS
    // steps of u = 0, in contact and not in collision.
    let steps: Vec<_> = result.samples.iter().filter_map(|s| s.step).collect();
    assert!(steps.len() < 100, "{} steps", steps.len());
    let tail = &steps[steps.len() - Scenario::STALL_STEPS..];
    assert!(tail.iter().all(|r| r.u.amax() <= Scenario::STALL_INPUT));
    assert!(steps[steps.len() - Scenario::STALL_STEPS - 1].u.amax() > Scenario::STALL_INPUT);
    let m = Metrics::compute(&scenario, &result);
    assert!(m.final_tip_error_m > 0.4, "{}", m.final_tip_error_m);
    let body = m.min_body_clearance_m.unwrap();
    assert!((-1e-4..1e-3).contains(&body), "body clearance {body}");
    let text =
        sprout::report::human_summary(&sprout::report::Summary::new(&scenario, &result, &m, None));
    assert!(
        text.contains("stalled") && text.contains("fixed point"),
        "{text}"
    );
}

fn step(u: [f64; 3]) -> Option<StepReport> {
    Some(StepReport {
        u: shape_from3(&Vector3::from(u)),
        status: StepStatus::Converged,
        solve_time: 1e-6,
        qp_iterations: 3,
        sqp_iterations: 1,
        kkt_residual: 0.0,
        switched_basin: false,
        tally: None,
    })
}

fn sample(t: f64, p: [f64; 3], p_ref: [f64; 3], step: Option<StepReport>) -> Sample {
    Sample {
        t,
        q: shape_from3(&Vector3::new(1.0, 0.0, 0.0)),
        p: Vector3::from(p),
        p_ref: Vector3::from(p_ref),
        estimate: None,
        step,
    }
}

/// Three samples, two steps:
/// errors² 1, 0.25 + 4, 0 → RMSE = √(5.25 / 3) = √1.75;
/// cost with Q_p = (2, 1, 1), R = 0.5·I, u₀ = (1,0,0), u₁ = (1,2,0):
/// k=0: 2·0.25 + 1·4 + 0.5·1 = 5.0;  k=1: 0 + 0.5·4 = 2.0;  total 7.0.
fn synthetic() -> Vec<Sample> {
    vec![
        sample(0.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], step([1.0, 0.0, 0.0])),
        sample(0.1, [0.5, 0.0, 0.0], [0.0, 2.0, 0.0], step([1.0, 2.0, 0.0])),
        sample(0.2, [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], None),
    ]
}

#[test]
fn rmse_and_cost_by_hand() {
    let samples = synthetic();
    assert!((metrics::tip_rmse(&samples) - 1.75_f64.sqrt()).abs() < 1e-15);
    let cost =
        metrics::closed_loop_cost(&samples, &SectionLayout::SINGLE, [2.0, 1.0, 1.0], [0.5; 3]);
    assert!((cost - 7.0).abs() < 1e-15, "cost = {cost}");
    assert_eq!(metrics::tip_error(&samples[2]), 0.0);
}

#[test]
fn metrics_compute_uses_the_scenario_weights() {
    let mut scenario = Scenario::load("jacobian").unwrap();
    scenario.controller.weights.q = [2.0, 1.0, 1.0, 9.0, 9.0, 9.0];
    scenario.controller.weights.r = [0.5; 3];
    let run = SimResult {
        controller: "test",
        layout: SectionLayout::SINGLE,
        samples: synthetic(),
        ended: Ended::Completed,
        sensing: None,
    };
    let m = Metrics::compute(&scenario, &run);
    assert_eq!(m.steps, 2);
    assert!((m.tip_rmse_m - 1.75_f64.sqrt()).abs() < 1e-15);
    assert!((m.closed_loop_cost - 7.0).abs() < 1e-15);
    assert_eq!(m.final_tip_error_m, 0.0);
    assert_eq!(m.qp_iterations_mean, 3.0);
    assert_eq!(m.sqp_iterations_mean, 1.0);
    assert!((m.solve_us.max - 1.0).abs() < 1e-12);
    // u₁ = (1, 2, 0) is far outside the default input bounds.
    assert!((m.bound_violation.input - (2.0 - std::f64::consts::PI / 10.0)).abs() < 1e-12);
}

#[test]
fn bound_violation_by_group() {
    let bounds = Bounds::default().for_layout(&SectionLayout::SINGLE);
    let mut samples = synthetic();
    samples[0].q = shape_from3(&Vector3::new(-0.1, 0.0, 0.0));
    samples[1].p = Vector3::new(0.0, 0.0, 4.5);
    samples[0].step = step([0.3, 0.0, 0.0]);
    samples[1].step = step([0.05, 0.0, 0.0]);
    let v = metrics::bound_violation(&samples, &SectionLayout::SINGLE, &bounds);
    assert!((v.configuration - 0.1).abs() < 1e-15);
    assert!((v.tip - 0.5).abs() < 1e-15);
    assert!((v.input - 0.2).abs() < 1e-15);
    assert!((v.max() - 0.5).abs() < 1e-15);
}

#[test]
fn obstacle_clearance_is_the_smallest_over_samples() {
    let mut samples = synthetic();
    samples[0].p = Vector3::new(1.0, 0.0, 0.0);
    samples[1].p = Vector3::new(0.3, 0.4, 0.0);
    samples[2].p = Vector3::new(0.0, 0.0, 2.0);
    let obstacle = Obstacle {
        center: [0.0; 3],
        radius: 0.1,
    };
    let c = metrics::min_obstacle_clearance(&samples, &[obstacle], 0.1).unwrap();
    assert!((c - 0.3).abs() < 1e-15);
    assert_eq!(metrics::min_obstacle_clearance(&samples, &[], 0.1), None);
}

#[test]
fn percentiles_and_spread() {
    let p = metrics::percentiles(&mut [5.0, 1.0, 3.0, 2.0, 4.0]);
    assert_eq!((p.p50, p.p99, p.max), (3.0, 5.0, 5.0));
    let mut hundred: Vec<f64> = (1..=100).map(f64::from).collect();
    let p = metrics::percentiles(&mut hundred);
    assert_eq!((p.p50, p.p99, p.max), (50.0, 99.0, 100.0));
    assert!(metrics::percentiles(&mut []).p50.is_nan());
    let (mean, std) = metrics::mean_std(&[1.0, 2.0, 3.0, 4.0]);
    assert_eq!(mean, 2.5);
    assert!((std - (5.0_f64 / 3.0).sqrt()).abs() < 1e-15);
    assert_eq!(metrics::mean_std(&[7.0]), (7.0, 0.0));
}

#[test]
fn robustness_plan_covers_grid_seeds_and_constraint_modes() {
    let scenario = Scenario::load("robustness").unwrap();
    let plan = robustness::plan(&scenario, "robustness").unwrap();
    assert_eq!(plan.len(), 4 * 2 * 5);
    let third = &plan[2];
    assert_eq!(
        (third.grid_index, third.constraints, third.seed),
        (0, true, 3)
    );
    assert_eq!(third.scenario.plant.disturbance.unwrap().seed, 3);
    let last = plan.last().unwrap();
    assert_eq!(
        (last.grid_index, last.constraints, last.seed),
        (3, false, 5)
    );
    assert_eq!(
        last.scenario.controller.weights.q,
        [10.0, 10.0, 1.0, 0.0, 0.0, 0.0]
    );
    assert_eq!(last.scenario.controller.weights.r, [0.05; 3]);
    assert!(last.scenario.robustness.is_none());
}

#[test]
fn robustness_study_runs_with_the_jacobian_baseline() {
    let mut scenario = Scenario::load("robustness").unwrap();
    scenario.controller.kind = ControllerKind::Jacobian;
    let plan = robustness::plan(&scenario, "robustness").unwrap();
    let outcome = robustness::run(&scenario, &plan).unwrap();
    assert_eq!(outcome.rows.len(), 8);
    for row in &outcome.rows {
        assert_eq!(row.runs, 5);
        assert_eq!(row.seeds, vec![1, 2, 3, 4, 5]);
        assert!(row.rmse_mean.is_finite() && row.rmse_std.is_finite());
        // Different seeds, different disturbances.
        assert!(row.rmse_std > 0.0);
    }
    assert_eq!(outcome.first_scenario.plant.disturbance.unwrap().seed, 1);
    assert_eq!(outcome.first_metrics.tip_rmse_m, outcome.rows[0].rmse[0]);
}

// ---- the CLI ----

/// `sprout <args>`, bounded; its output files go to `dir`.
fn sprout(dir: &std::path::Path, args: &[&str]) -> std::process::Output {
    crate::support::run(dir, args, Duration::from_secs(120))
}

#[test]
fn cli_list_prints_every_builtin() {
    let dir = tmp("cli-list");
    let out = sprout(&dir, &["list"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for name in sprout_common::builtin::NAMES {
        assert!(text.lines().any(|l| l.starts_with(name)), "{name} missing");
    }
    assert!(text.contains("Jacobian baseline"));
}

#[test]
fn cli_sim_jacobian_writes_trajectory_and_summary() {
    let dir = tmp("cli-sim-jacobian");
    let out = sprout(&dir, &["sim", "jacobian", "--out", dir.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(stdout.contains("tip RMSE"));

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for key in [
        "scenario",
        "controller",
        "mode",
        "horizon",
        "steps",
        "tip_rmse_m",
        "final_tip_error_m",
        "closed_loop_cost",
        "max_bound_violation",
        "min_obstacle_clearance_m",
        "solve_us",
        "qp_iterations_mean",
        "sqp_iterations_mean",
        "fallback_steps",
        "ended",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks `{key}`");
    }
    for key in ["p50", "p99", "max"] {
        assert!(summary["solve_us"][key].is_number());
    }
    assert_eq!(summary["scenario"], "jacobian");
    assert_eq!(summary["controller"], "jacobian");
    assert_eq!(summary["steps"], 400);
    assert_eq!(summary["ended"], "completed");
    let (_, _, m) = run("jacobian");
    assert_eq!(summary["tip_rmse_m"].as_f64().unwrap(), m.tip_rmse_m);

    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), TRAJECTORY_COLUMNS.join(","));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 401);
    for (k, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), TRAJECTORY_COLUMNS.len(), "row {k}");
        for v in &row[..10] {
            v.parse::<f64>().unwrap();
        }
        if k < 400 {
            for v in &row[10..17] {
                v.parse::<f64>().unwrap();
            }
            assert_eq!(row[17], "converged");
        } else {
            assert!(row[10..].iter().all(|v| v.is_empty()), "final row {row:?}");
        }
    }
    assert_eq!(rows[400][0].parse::<f64>().unwrap(), 40.0);
}

#[test]
fn cli_rejects_an_unknown_key_with_exit_code_2() {
    let dir = tmp("cli-bad-scenario");
    let path = dir.join("bad.toml");
    std::fs::write(
        &path,
        "name = \"bad\"\nduration = 1.0\ninitial = { s = 1.0, theta = 0.0, phi = 0.0 }\n\
         growth_speed = 3\n[reference]\nkind = \"goal\"\nposition = [1.0, 1.0, 1.0]\n",
    )
    .unwrap();
    let out_dir = dir.join("out");
    let out = sprout(
        &dir,
        &[
            "sim",
            path.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains("growth_speed"), "{stderr}");
    assert!(!dir.join("out").exists(), "nothing may start");
}

#[test]
fn cli_rejects_an_invalid_override_with_exit_code_2() {
    let dir = tmp("cli-bad-override");
    let out = sprout(&dir, &["sim", "jacobian", "--horizon", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8(out.stderr)
            .unwrap()
            .contains("controller.horizon")
    );
}

#[test]
fn an_obstacle_benchmark_without_fields_is_refused() {
    let dir = tmp("cli-bench-no-fields");
    let out = sprout(&dir, &["bench", "obstacles", "--fields", "0"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--fields"), "{err}");
    assert!(!dir.join("out").exists(), "nothing may run");
}

#[test]
fn old_spellings_of_mode_and_solve_fail_naming_the_new_flag() {
    for (args, expect) in [
        (
            &["run", "tracking", "--mode", "realtime"][..],
            "--clock realtime",
        ),
        (&["run", "tracking", "--solve", "rti"][..], "--mode rti"),
        (&["sim", "tracking", "--mode", "lockstep"][..], "sqp"),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_sprout"))
            .args(args)
            .output()
            .expect("run sprout");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: `{err}` lacks `{expect}`");
    }
}
