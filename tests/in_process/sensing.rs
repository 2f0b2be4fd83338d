//! Runs on what a lab measures (`[plant.sensors]`): the controller is given
//! the estimator's state from a late, noisy tip tracker and a length
//! encoder; the metrics are of the true robot.

use sprout::metrics::Metrics;
use sprout::{Ended, SimResult, build_controller, simulate};
use sprout_common::Scenario;
use sprout_controller::StepStatus;

fn run(scenario: &Scenario) -> (SimResult, Metrics) {
    let mut controller = build_controller(scenario).unwrap();
    let run = simulate(scenario, controller.as_mut());
    let metrics = Metrics::compute(scenario, &run);
    (run, metrics)
}

/// The scenario with exact measurements (its actuators kept).
fn ideal(scenario: &Scenario) -> Scenario {
    let mut s = scenario.clone();
    s.plant.sensors = None;
    s
}

#[test]
fn tracking_camera_tracks_as_well_as_exact_measurements() {
    let scenario = Scenario::load("tracking-camera").unwrap();
    let (_, sensed) = run(&scenario);
    let (_, exact) = run(&ideal(&scenario));
    let e = sensed
        .estimation
        .expect("a sensed run has estimation metrics");
    assert!(exact.estimation.is_none());
    let ratio = sensed.tip_rmse_m / exact.tip_rmse_m;
    assert!(
        (ratio - 1.0).abs() <= 0.10,
        "tip RMSE {} vs {} with exact measurements",
        sensed.tip_rmse_m,
        exact.tip_rmse_m
    );
    assert!(
        e.tip_error_m.p99 <= 0.005,
        "estimator tip error p99 {} m",
        e.tip_error_m.p99
    );
    // Every frame of the 40 s run at 30 Hz went through the filter.
    assert_eq!(e.tip_frames, Some(1201));
    assert!(e.tips_fused >= 1190, "{e:?}");
    assert_eq!((e.rejected, e.dropped, e.hold_episodes), (0, 0, 0));
}

#[test]
fn obstacle_camera_reaches_the_goal_with_the_true_body_clear() {
    let scenario = Scenario::load("obstacle-camera").unwrap();
    let (run, m) = run(&scenario);
    assert_eq!(run.ended, Ended::GoalReached);
    let clearance = m.min_body_clearance_m.unwrap();
    assert!(clearance >= -1e-4, "true body clearance {clearance} m");
    let swept = m.min_swept_body_clearance_m.unwrap();
    assert!(
        swept >= -1e-4,
        "true body clearance between samples {swept} m"
    );
}

#[test]
fn a_wrong_blob_every_two_seconds_is_rejected_and_leaves_the_input_alone() {
    let clean = Scenario::load("tracking-camera").unwrap();
    let mut scenario = clean.clone();
    let tracker = &mut scenario.plant.sensors.as_mut().unwrap().tracker;
    tracker.outlier_every = 2.0;
    tracker.outlier_size = 0.5;
    // The same run with those frames (captured at t = 2, 4, …, 40) lost
    // instead: a rejected blob must leave the estimate, and so the input,
    // exactly as a frame that never came.
    let mut lost = clean.clone();
    lost.plant.sensors.as_mut().unwrap().tracker.dropouts = (1..=20)
        .map(|k| [2.0 * k as f64 - 1e-6, 2.0 * k as f64 + 1e-6])
        .collect();
    let (with, m) = run(&scenario);
    let (without, m_lost) = run(&lost);
    let e = m.estimation.unwrap();
    // One per 2 s of the 40 s run; each rejected but the last, captured at
    // the run's final instant and delivered after it.
    assert_eq!(e.outliers_sent, Some(20));
    assert_eq!(e.rejected, 19, "{e:?}");
    assert_eq!(m_lost.estimation.unwrap().tip_frames_lost, Some(20));
    // Never fused: a 0.5 m blob in the estimate would be a 0.5 m error.
    assert!(e.tip_error_m.max < 0.01, "{:?}", e.tip_error_m);
    let jump = with
        .samples
        .iter()
        .zip(&without.samples)
        .filter_map(|(a, b)| Some((a.step?.u - b.step?.u).amax()))
        .fold(0.0, f64::max);
    assert!(
        jump <= 1e-9,
        "input moved by {jump} against the run without those frames"
    );
}

#[test]
fn a_lost_tracker_stops_growth_within_a_period_and_resumes_after() {
    let mut scenario = Scenario::load("tracking-camera").unwrap();
    let (from, to) = (10.0, 11.0);
    let spec = scenario.plant.sensors.as_mut().unwrap();
    spec.tracker.dropouts = vec![[from, to]];
    let lost_after = spec.lost_after();
    let (run, m) = run(&scenario);
    let e = m.estimation.unwrap();
    assert_eq!(e.hold_episodes, 1, "{e:?}");
    let ts = scenario.ts;
    let held: Vec<f64> = run
        .samples
        .iter()
        .filter(|s| {
            s.step
                .is_some_and(|r| r.status == StepStatus::HeldUncertain)
        })
        .map(|s| s.t)
        .collect();
    let (first, last) = (held[0], *held.last().unwrap());
    // The estimate is flagged once the newest frame (captured just before
    // `from`) is `lost_after` old; the next sample holds.
    assert!(
        first <= from + lost_after + ts + 1e-9,
        "first held step at {first} s (lost at {from} s, flagged after {lost_after} s)"
    );
    for s in run.samples.iter().filter(|s| (first..=last).contains(&s.t)) {
        let r = s.step.unwrap();
        assert_eq!(r.status, StepStatus::HeldUncertain, "t = {}", s.t);
        assert_eq!(r.u[0], 0.0, "growth stopped at t = {}", s.t);
    }
    // The first frame after the dropout arrives `latency` later; control
    // resumes within two periods of the dropout's end.
    assert!(
        last + ts <= to + 2.0 * ts + 1e-9,
        "held until {last} s, the tracker is back at {to} s"
    );
    let resumed = run.samples.iter().find(|s| s.t > last).unwrap();
    assert_ne!(resumed.step.unwrap().status, StepStatus::HeldUncertain);
}

#[test]
fn bad_sensor_keys_exit_2_naming_the_key() {
    let camera = include_str!("../../scenarios/tracking-camera.toml");
    let cases = [
        (
            "rate_hz = 30.0",
            "rate_hz = -30.0",
            "plant.sensors.tracker.rate_hz",
        ),
        (
            "latency = 0.05",
            "latency = 5.0",
            "plant.sensors.tracker.latency",
        ),
        (
            "noise = 0.002",
            "noise = nan",
            "plant.sensors.tracker.noise",
        ),
        (
            "noise = 0.002",
            "noise = 0.002\noutlier_probability = 1.5",
            "plant.sensors.tracker.outlier_probability",
        ),
        (
            "noise = 0.002",
            "noise = 0.002\ndropouts = [[3.0, 2.0]]",
            "plant.sensors.tracker.dropouts",
        ),
        (
            "noise = 0.0005",
            "noise = -0.001",
            "plant.sensors.encoder.noise",
        ),
        ("noise = 0.002", "noise = 0.002\nblob = 1", "blob"),
        (
            "noise = 0.0005",
            "noise = 0.0005\n\n[plant.sensors.estimator]\nactuator_noise = [0.01, -0.1, 0.0]",
            "plant.sensors.estimator.actuator_noise",
        ),
    ];
    let dir = crate::support::tmp("sensing-bad-keys");
    for (from, to, key) in cases {
        assert!(camera.contains(from));
        std::fs::write(dir.join("bad.toml"), camera.replacen(from, to, 1)).unwrap();
        let (file, out) = (dir.join("bad.toml"), dir.join("out"));
        let args = [
            "sim",
            file.to_str().unwrap(),
            "--no-plots",
            "--out",
            out.to_str().unwrap(),
        ];
        let out = crate::support::run(&dir, &args, std::time::Duration::from_secs(60));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{to}: {err}");
        assert!(err.contains(key), "{to}: the error names {key}: {err}");
    }
    // An estimator key of its own table.
    let text = format!("{camera}\n[plant.sensors.estimator]\ngate = 0\n");
    let scenario = Scenario::from_toml(&text, "camera");
    let err = scenario.unwrap_err().to_string();
    assert!(err.contains("plant.sensors.estimator.gate"), "{err}");
}

/// Three sections seen by a tracker of the tip alone leave the proximal
/// bending to the motion model; markers at the section ends observe it.
#[test]
fn section_end_markers_make_every_sections_bending_observable() {
    let camera = Scenario::load("tracking-camera").unwrap();
    let mut scenario = Scenario::load("three-section-tracking").unwrap();
    scenario.plant.sensors = camera.plant.sensors.clone();
    let (_, tip_only) = run(&scenario);
    scenario.plant.sensors.as_mut().unwrap().tracker.markers = true;
    let (_, marked) = run(&scenario);
    let (a, b) = (tip_only.estimation.unwrap(), marked.estimation.unwrap());
    assert!(
        b.angle_error_rad.p99 < 0.5 * a.angle_error_rad.p99,
        "angle error p99 {} rad with markers, {} rad without",
        b.angle_error_rad.p99,
        a.angle_error_rad.p99
    );
    assert!(b.tip_error_m.p99 <= 0.005, "{:?}", b.tip_error_m);
    assert!(b.tips_fused > 1000 && b.rejected <= 5, "{b:?}");
}

/// A command disturbed on its way to a lagging actuator (an input
/// disturbance, as an actuator off its model): with `actuator_noise` the
/// filter estimates each actuator's rate deviation and the late frames'
/// prediction to the present follows the robot instead of the model.
#[test]
fn estimated_actuator_states_follow_a_disturbed_actuator() {
    let mut scenario = Scenario::load("tracking-camera").unwrap();
    scenario.plant.actuators.lag = vec![0.3];
    scenario.plant.disturbance = Some(sprout_common::scenario::DisturbanceSpec {
        sigma: [0.02, 0.03, 0.03],
        bias: [0.0; 3],
        seed: 1,
    });
    // A motion-capture grade tracker (σ = 0.2 mm): the rate deviation
    // shows between frames.
    let sensors = scenario.plant.sensors.as_mut().unwrap();
    sensors.tracker.noise = 0.0002;
    assert_eq!(sensors.estimator.actuator_noise, [0.0; 3], "the default");
    let (_, without) = run(&scenario);
    let sensors = scenario.plant.sensors.as_mut().unwrap();
    sensors.estimator.actuator_noise = [0.02, 0.03, 0.03];
    let (_, with) = run(&scenario);
    let (a, b) = (
        with.estimation.unwrap().tip_error_m,
        without.estimation.unwrap().tip_error_m,
    );
    eprintln!(
        "tip error p99 {:.2} mm with actuator states, {:.2} mm without",
        a.p99 * 1e3,
        b.p99 * 1e3
    );
    assert!(a.p99 < 0.8 * b.p99, "p99 {} vs {}", a.p99, b.p99);
    assert!(a.max < b.max, "max {} vs {}", a.max, b.max);
}
