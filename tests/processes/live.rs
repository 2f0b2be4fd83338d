//! The three real processes over iceoryx2, started through `sprout run`.
//!
//! Every test uses its own instance name, bounds every wait with a timeout
//! and kills + reaps its children on every path (the guard's `Drop`).

use std::time::Duration;

use crate::support::{edit_scenario, instance, run, run_ok, summary, tmp};

/// Keys that must be equal between `sprout sim` and a lockstep `sprout run`
/// (everything but wall-clock timing).
const SAME: &[&str] = &[
    "steps",
    "tip_rmse_m",
    "final_tip_error_m",
    "closed_loop_cost",
    "max_bound_violation",
    "qp_iterations_mean",
    "sqp_iterations_mean",
    "fallback_steps",
];

fn assert_close(key: &str, a: &serde_json::Value, b: &serde_json::Value, tol: f64, what: &str) {
    let (x, y) = (a[key].as_f64(), b[key].as_f64());
    match (x, y) {
        (Some(x), Some(y)) => assert!(
            (x - y).abs() <= tol * (1.0 + x.abs()),
            "{what}: {key}: {x} vs {y}"
        ),
        _ => assert_eq!(a[key], b[key], "{what}: {key}"),
    }
}

fn lockstep_equals_sim(scenario: &str) {
    let dir = tmp(scenario);
    let (sim_dir, run_dir) = (dir.join("sim"), dir.join("run"));
    run_ok(
        &dir,
        &["sim", scenario, "--out", sim_dir.to_str().unwrap()],
        Duration::from_secs(120),
    );
    let instance = instance(scenario);
    let out = run_ok(
        &dir,
        &[
            "run",
            scenario,
            "--clock",
            "lockstep",
            "--quiet",
            "--no-plots",
            "--instance",
            &instance,
            "--out",
            run_dir.to_str().unwrap(),
        ],
        Duration::from_secs(180),
    );
    let (a, b) = (summary(&sim_dir), summary(&run_dir));
    for key in SAME {
        assert_close(key, &a, &b, 1e-9, scenario);
    }
    assert_eq!(
        a["min_obstacle_clearance_m"].is_null(),
        b["min_obstacle_clearance_m"].is_null()
    );
    if !a["min_obstacle_clearance_m"].is_null() {
        assert_close("min_obstacle_clearance_m", &a, &b, 1e-9, scenario);
    }
    assert_eq!(a["ended"], b["ended"], "{scenario}");
    assert_eq!(b["states_lost"], 0, "{scenario}");
    let csv = std::fs::read_to_string(run_dir.join("trajectory.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        b["steps"].as_u64().unwrap() as usize + 2,
        "header + K+1 samples"
    );
    let _ = out;
}

/// A goal behind a sphere on the growth axis: the live controller logs,
/// once, that it holds still away from the goal (the sim ends such a run
/// `stalled`; a live run goes on until its duration, the operator decides).
#[test]
fn the_live_controller_says_when_it_stalls() {
    let dir = tmp("stall-live");
    let file = crate::support::jam_on_axis(&dir, 8.0);
    let run_dir = dir.join("run");
    let out = run_ok(
        &dir,
        &[
            "run",
            file.to_str().unwrap(),
            "--clock",
            "lockstep",
            "--no-plots",
            "--instance",
            &instance("stall-live"),
            "--out",
            run_dir.to_str().unwrap(),
        ],
        Duration::from_secs(120),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("stalled: holding u = 0 away from the goal"))
        .collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with("sprout-controller") && lines[0].contains("the goal 0.500 m away"),
        "{}",
        lines[0]
    );
    assert_eq!(summary(&run_dir)["ended"], "completed");
}

#[test]
fn lockstep_point_stabilization_equals_sim() {
    lockstep_equals_sim("point-stabilization");
}
#[test]
fn lockstep_obstacle_avoidance_equals_sim() {
    lockstep_equals_sim("obstacle-avoidance");
}
#[test]
fn lockstep_obstacle_avoidance_high_equals_sim() {
    lockstep_equals_sim("obstacle-avoidance-high");
}
#[test]
fn lockstep_tracking_equals_sim() {
    lockstep_equals_sim("tracking");
}
#[test]
fn lockstep_tracking_unconstrained_equals_sim() {
    lockstep_equals_sim("tracking-unconstrained");
}
#[test]
fn lockstep_jacobian_equals_sim() {
    lockstep_equals_sim("jacobian");
}
#[test]
fn lockstep_jacobian_unconstrained_equals_sim() {
    lockstep_equals_sim("jacobian-unconstrained");
}

/// Multi-section robots through the three processes (wire v3,
/// `docs/model.md` §7).
#[test]
fn lockstep_two_section_around_equals_sim() {
    lockstep_equals_sim("two-section-around");
}

#[test]
fn lockstep_three_section_tracking_equals_sim() {
    lockstep_equals_sim("three-section-tracking");
}

/// A short realtime run (plant 1 kHz, controller 10 Hz, wall clock) tracks
/// as well as lockstep and reports latencies.
#[test]
fn realtime_tracking_matches_lockstep_and_reports_latencies() {
    let dir = tmp("realtime");
    let scenario = edit_scenario(&dir, "tracking-short.toml", "tracking", |s| {
        s.duration = 6.0;
        s.name = "tracking-short".into();
    });
    let sc = scenario.to_str().unwrap();
    let (ls, rt) = (dir.join("ls"), dir.join("rt"));
    let inst = instance("rt");
    run_ok(
        &dir,
        &[
            "run",
            sc,
            "--quiet",
            "--no-plots",
            "--instance",
            &format!("{inst}-ls"),
            "--out",
            ls.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    run_ok(
        &dir,
        &[
            "run",
            sc,
            "--clock",
            "realtime",
            "--quiet",
            "--no-plots",
            "--instance",
            &inst,
            "--out",
            rt.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    // The dedicated-core setup: plant and controller pinned, plant
    // busy-polling, controller at SCHED_FIFO where this machine allows it.
    let pinned = dir.join("pinned");
    let pin_instance = format!("{inst}-pin");
    let mut args = vec![
        "run",
        sc,
        "--clock",
        "realtime",
        "--pin",
        "--quiet",
        "--no-plots",
        "--instance",
        &pin_instance,
        "--out",
        pinned.to_str().unwrap(),
    ];
    if sprout_node::sched::fifo_permitted() {
        args.push("--rt");
    }
    run_ok(&dir, &args, Duration::from_secs(60));
    let (a, b) = (summary(&ls), summary(&rt));
    let (r1, r2) = (
        a["tip_rmse_m"].as_f64().unwrap(),
        b["tip_rmse_m"].as_f64().unwrap(),
    );
    assert!(
        ((r2 - r1) / r1).abs() <= 0.02,
        "realtime RMSE {r2} vs lockstep {r1}"
    );
    let c = summary(&pinned);
    let r3 = c["tip_rmse_m"].as_f64().unwrap();
    assert!(
        ((r3 - r1) / r1).abs() <= 0.02,
        "pinned realtime RMSE {r3} vs lockstep {r1}"
    );
    assert_eq!(c["run_end"], "completed", "{c}");
    assert_eq!(b["clock"], "realtime");
    for key in [
        "state_to_controller",
        "controller_compute",
        "controller_to_plant",
        "full_loop",
    ] {
        let p50 = b["latency_us"][key]["p50"].as_f64();
        assert!(
            p50.is_some_and(|v| v.is_finite() && v >= 0.0),
            "latency {key}: {:?}",
            b["latency_us"][key]
        );
    }
    assert_eq!(
        b["inputs_received"].as_u64().map(|n| n >= 55),
        Some(true),
        "{b}"
    );
    // Where the controller's periods went: every phase measured, a CSV
    // row for every input it answered (the recorder may miss some).
    for key in ["wake_late", "prepare", "wait", "feedback", "publish"] {
        let p = &b["latency_us"]["controller_phases"][key];
        assert!(
            ["p50", "p99", "max"]
                .iter()
                .all(|q| p[q].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0)),
            "phase {key}: {p}"
        );
    }
    let rows = std::fs::read_to_string(rt.join("controller-phases.csv")).unwrap();
    let inputs = b["inputs_received"].as_u64().unwrap() as usize;
    let answered = rows.lines().count() - 1;
    assert!(
        answered >= inputs,
        "{answered} rows, {inputs} inputs recorded"
    );
}

#[test]
fn bad_scenario_exits_2_and_starts_nothing() {
    let dir = tmp("bad");
    let bad = edit_scenario(&dir, "bad.toml", "tracking", |s| s.controller.horizon = 0);
    let out = run(
        &dir,
        &["run", bad.to_str().unwrap(), "--quiet"],
        Duration::from_secs(20),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("controller.horizon"), "{err}");
}

/// `sprout run` leaves the recording and the four figures.
#[test]
fn run_writes_csv_summary_and_plots() {
    let test_dir = tmp("plots");
    let dir = test_dir.join("out");
    let instance = instance("plots");
    let out = run_ok(
        &test_dir,
        &[
            "run",
            "jacobian",
            "--quiet",
            "--instance",
            &instance,
            "--out",
            dir.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    for f in [
        "trajectory.csv",
        "summary.json",
        "tip.png",
        "configuration.png",
        "inputs.png",
        "path.png",
    ] {
        let path = dir.join(f);
        let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000 || f.ends_with(".json"), "{f}: {len} bytes");
        if f.ends_with(".png") {
            assert!(stdout.contains(f), "{f} not reported: {stdout}");
        }
    }
    let sum = summary(&dir);
    assert_eq!(sum["run_end"], "completed");
    // Every message is recorded: one row per plant state and per input.
    for (file, key) in [
        ("states.csv", "states_received"),
        ("inputs.csv", "inputs_received"),
    ] {
        let rows = std::fs::read_to_string(dir.join(file))
            .unwrap()
            .lines()
            .count()
            - 1;
        assert_eq!(rows as u64, sum[key].as_u64().unwrap(), "{file}");
    }
}

/// With `[plant.sensors]` the plant process publishes its estimator's
/// state and, beside it, the true configuration (`StateEstimate`): a
/// lockstep run gives the controller exactly the estimate of `sprout sim`,
/// answers with the same inputs and scores the same true robot.
#[test]
fn lockstep_obstacle_camera_equals_sim_estimate_and_truth() {
    let scenario = "obstacle-camera";
    let dir = tmp(scenario);
    let (sim_dir, run_dir) = (dir.join("sim"), dir.join("run"));
    let sim_args = [
        "sim",
        scenario,
        "--no-plots",
        "--out",
        sim_dir.to_str().unwrap(),
    ];
    run_ok(&dir, &sim_args, Duration::from_secs(120));
    let instance = instance(scenario);
    let run_args = [
        "run",
        scenario,
        "--clock",
        "lockstep",
        "--quiet",
        "--no-plots",
        "--instance",
        &instance,
        "--out",
        run_dir.to_str().unwrap(),
    ];
    run_ok(&dir, &run_args, Duration::from_secs(180));
    let (a, b) = (summary(&sim_dir), summary(&run_dir));
    for key in SAME {
        assert_close(key, &a, &b, 1e-9, scenario);
    }
    assert_close("min_body_clearance_m", &a, &b, 1e-9, scenario);
    let (ea, eb) = (&a["estimation"], &b["estimation"]);
    for key in ["tips_fused", "lengths_fused", "rejected", "dropped"] {
        assert_eq!(ea[key], eb[key], "estimation.{key}");
    }
    assert_close(
        "p99",
        &ea["tip_error_m"],
        &eb["tip_error_m"],
        1e-9,
        scenario,
    );
    let read = |d: &std::path::Path| std::fs::read_to_string(d.join("trajectory.csv")).unwrap();
    let (sim, run) = (read(&sim_dir), read(&run_dir));
    assert_eq!(sim.lines().next(), run.lines().next(), "same columns");
    assert!(
        sim.lines()
            .next()
            .unwrap()
            .contains(",est_s,est_theta,est_phi")
    );
    assert_eq!(sim.lines().count(), run.lines().count(), "same samples");
    for (x, y) in sim.lines().zip(run.lines()).skip(1) {
        // The state, the inputs and the estimate (solve times are the run's
        // own).
        let cols: Vec<&str> = sim.lines().next().unwrap().split(',').collect();
        let (xs, ys): (Vec<&str>, Vec<&str>) = (x.split(',').collect(), y.split(',').collect());
        for name in [
            "s",
            "theta",
            "phi",
            "x",
            "y",
            "z",
            "u_s",
            "u_theta",
            "u_phi",
            "est_s",
            "est_theta",
            "est_phi",
        ] {
            let c = cols.iter().position(|c| *c == name).unwrap();
            match (xs[c].parse::<f64>(), ys[c].parse::<f64>()) {
                (Ok(u), Ok(v)) => assert!((u - v).abs() <= 1e-9, "{name}: {u} vs {v}"),
                _ => assert_eq!(xs[c], ys[c], "{name}"),
            }
        }
    }
}
