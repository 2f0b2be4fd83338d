//! Bad input (README "Failure behaviour"): malformed messages, an instance
//! already in use, invalid configurations and an infeasible start. Each
//! test starts the real binaries under its own instance, bounds every wait,
//! and kills and reaps its children on every path.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use sprout_common::Scenario;
use sprout_controller::StepStatus;
use sprout_ipc::link::{Link, NodeFilter, list_nodes};
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, ReferenceWindow};

use super::faults::{long_tracking, wait_for};
use crate::support::{
    CONTROLLER, Guard, PLANT, REFERENCE, edit_scenario, instance, run, run_lockstep_ok, run_ok,
    scenario, scenario_text, sim_ok, start, summary, tmp,
};

/// Bad messages never reach the solver: a NaN state or window, or an arc
/// length out of range, gets the safe input with status rejected_input.
#[test]
fn bad_states_and_windows_get_the_safe_input() {
    let dir = tmp("bad-msg");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("badmsg");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    // The test plays plant and reference.
    let states = link.publisher::<PlantState>().unwrap();
    let windows = link.publisher::<ReferenceWindow>().unwrap();
    let inputs = link.subscriber_with_buffer::<ControlInput>(64).unwrap();
    let controller = start(&CONTROLLER, &inst, &sc, &[]);
    let scenario = sprout_common::Scenario::load(sc.to_str().unwrap()).unwrap();
    let reference = sprout_reference::Reference::from_spec(&scenario.reference);
    let start_t = Instant::now();
    let mut seq = 0u64;
    let mut run =
        |q: [f64; 3], bad_window: bool, want: &dyn Fn(&ControlInput) -> bool, what: &str| {
            let deadline = Instant::now() + Duration::from_secs(10);
            loop {
                assert!(Instant::now() < deadline, "timed out waiting for {what}");
                let t = start_t.elapsed().as_secs_f64();
                seq += 1;
                let qv = nalgebra::Vector3::from(q);
                let p = if q.iter().all(|v| v.is_finite()) {
                    sprout_common::kinematics::forward(&qv)
                } else {
                    qv
                };
                states
                    .publish(&PlantState::new(
                        seq,
                        t,
                        1,
                        &sprout_common::sections::shape_from3(&qv),
                        &p,
                        &sprout_common::sections::Shape::zeros(),
                        PlantFlags::NONE,
                    ))
                    .unwrap();
                let mut pts = [sprout_common::ReferencePoint::default(); 64];
                reference.window_into(t, 0.1, &mut pts);
                if bad_window {
                    pts[5].p.x = f64::NAN;
                }
                windows
                    .publish(&ReferenceWindow::from_points(seq, t, 0.1, &pts).unwrap())
                    .unwrap();
                std::thread::sleep(Duration::from_millis(1));
                while let Some(i) = inputs.next().unwrap() {
                    if (i.state_seq == seq || i.state_seq + 30 > seq) && want(&i) {
                        return i;
                    }
                }
            }
        };
    let good = run(
        [0.9, 0.0, 0.0],
        false,
        &|i| {
            matches!(
                StepStatus::from_code(i.status),
                StepStatus::Converged | StepStatus::MaxIterations
            )
        },
        "a normal step",
    );
    assert!(good.sqp_iterations > 0);
    for (q, bad_window, what) in [
        ([0.9, f64::NAN, 0.0], false, "NaN state"),
        ([0.9, f64::INFINITY, 0.0], false, "Inf state"),
        ([-5.0, 0.0, 0.0], false, "arc length out of range"),
        ([0.9, 0.0, 0.0], true, "NaN reference window"),
    ] {
        let i = run(
            q,
            bad_window,
            &|i| i.status == StepStatus::RejectedInput.code(),
            what,
        );
        assert_eq!(i.u, [0.0; 9], "{what}");
        assert_eq!(i.sqp_iterations, 0, "{what}: reached the solver");
    }
    let log = controller.kill_and_stderr();
    assert!(log.contains("rejected plant state"), "{log}");
    assert!(log.contains("rejected reference window"), "{log}");
}

/// A second system on an instance in use is refused; a second plant too.
#[test]
fn instance_in_use_is_refused() {
    let dir = tmp("in-use");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("inuse");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let _plant = start(&PLANT, &inst, &sc, &[]);
    wait_for(&states, Duration::from_secs(15), "states", &dir, |_| true);
    let second = Guard::spawn(
        "second-plant",
        Command::new(&*PLANT).args([
            "--instance",
            &inst,
            "--scenario",
            sc.to_str().unwrap(),
            "--clock",
            "realtime",
        ]),
        &dir,
    )
    .output(Duration::from_secs(20));
    assert_eq!(second.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&second.stderr).contains("already has a running plant"));
    let second_run = run(
        &dir,
        &["run", "jacobian", "--quiet", "--instance", &inst],
        Duration::from_secs(20),
    );
    assert!(!second_run.status.success());
    assert!(
        String::from_utf8_lossy(&second_run.stderr).contains("in use"),
        "{}",
        String::from_utf8_lossy(&second_run.stderr)
    );
}

/// Invalid configurations: exit 2, a message naming the file, key and
/// problem, and nothing started (no node on the instance).
#[test]
fn invalid_configurations_exit_2_and_start_nothing() {
    let dir = tmp("config");
    let base = scenario("obstacle-avoidance");
    // obstacle-avoidance with one field set to an invalid value.
    let edited = |edit: fn(&mut Scenario)| {
        let mut s = base.clone();
        edit(&mut s);
        scenario_text(&s)
    };
    // A key Scenario does not have can only be added to the TOML table.
    let mut unknown: toml::Table = toml::from_str(&scenario_text(&base)).unwrap();
    unknown.insert("speed".into(), toml::Value::Integer(3));
    let cases: Vec<(&str, String, &str)> = vec![
        // Not TOML at all: raw text on purpose.
        ("syntax", "name = \"x\"\nduration = [".into(), "syntax.toml"),
        ("unknown", toml::to_string(&unknown).unwrap(), "speed"),
        (
            "minmax",
            edited(|s| s.bounds.u_min = [0.2, -0.3, -0.3]),
            "bounds.u_min[0]",
        ),
        (
            "horizon0",
            edited(|s| s.controller.horizon = 0),
            "controller.horizon",
        ),
        (
            "horizon65",
            edited(|s| s.controller.horizon = 65),
            "controller.horizon",
        ),
        ("ts", edited(|s| s.ts = -0.1), "ts"),
        // TOML reads `nan`; raw text, since a NaN does not compare equal
        // after the round trip `scenario_text` checks.
        (
            "nancenter",
            sprout_common::builtin::get("cluttered").unwrap().replacen(
                "center = [0.211, 0.0, 0.434]",
                "center = [nan, 0, 0.3]",
                1,
            ),
            "obstacles[0].center",
        ),
        (
            "radius",
            edited(|s| s.obstacles[0].radius = -0.1),
            "obstacles[0].radius",
        ),
    ];
    for (name, text, key) in cases {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let inst = instance(&format!("cfg{name}"));
        for cmd in [
            vec![
                "run",
                path.to_str().unwrap(),
                "--quiet",
                "--instance",
                &inst,
            ],
            vec!["sim", path.to_str().unwrap(), "--no-plots"],
        ] {
            let out = run(&dir, &cmd, Duration::from_secs(20));
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{name} {cmd:?}: {err}");
            assert!(
                err.contains(&format!("{name}.toml")),
                "{name}: file not named: {err}"
            );
            assert!(err.contains(key), "{name}: key `{key}` not named: {err}");
        }
        let nodes = list_nodes(NodeFilter::Instance(&Instance::new(&inst).unwrap())).unwrap();
        assert!(nodes.is_empty(), "{name}: something started: {nodes:?}");
    }
    // The process binaries check the same way.
    let path = dir.join("horizon0.toml");
    let out = Guard::spawn(
        "controller",
        Command::new(&*CONTROLLER).args([
            "--scenario",
            path.to_str().unwrap(),
            "--instance",
            &instance("cfgbin"),
        ]),
        &dir,
    )
    .output(Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(2));
    // A CPU the machine does not have, a nice value out of range.
    let inst = instance("cfgcpu");
    for (flag, value, says) in [("--cpu", "4096", "no CPU 4096"), ("--nice", "25", "25")] {
        let out = Guard::spawn(
            "plant",
            Command::new(&*PLANT).args([
                "--scenario",
                "tracking",
                "--instance",
                &inst,
                "--clock",
                "realtime",
                flag,
                value,
            ]),
            &dir,
        )
        .output(Duration::from_secs(20));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: {err}");
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
    let nodes = list_nodes(NodeFilter::Instance(&Instance::new(&inst).unwrap())).unwrap();
    assert!(nodes.is_empty(), "something started: {nodes:?}");
}

/// Infeasible problems fall back and are reported; no bound is violated.
/// `sprout sim` on obstacle-avoidance with its obstacle moved to `center`
/// and the run shortened to `duration`; returns the summary.
fn sim_with_obstacle(dir: &Path, name: &str, center: [f64; 3], duration: f64) -> serde_json::Value {
    let path = edit_scenario(dir, &format!("{name}.toml"), "obstacle-avoidance", |s| {
        s.obstacles[0].center = center;
        s.duration = duration;
    });
    let out = dir.join(name);
    let (path, out_s) = (path.to_str().unwrap(), out.to_str().unwrap());
    run_ok(
        dir,
        &["sim", path, "--no-plots", "--out", out_s],
        Duration::from_secs(60),
    );
    summary(&out)
}

#[test]
fn infeasible_start_falls_back_without_violating_bounds() {
    let dir = tmp("infeasible");
    // The tip starts inside the keep-out zone of an obstacle.
    let s = sim_with_obstacle(&dir, "inside", [0.0, 0.0, 0.45], 2.0);
    assert_eq!(s["fallback_steps"], s["steps"], "{s}");
    assert_eq!(s["bound_violation"]["input"], 0.0);
    assert_eq!(s["status_counts"]["fallback_zero"], s["steps"]);
    // A goal inside an obstacle: the tip stops at the keep-out boundary.
    let s = sim_with_obstacle(&dir, "goal-inside", [1.0, 1.0, 1.0], 30.0);
    assert!(
        s["min_obstacle_clearance_m"].as_f64().unwrap() >= -1e-6,
        "{s}"
    );
    assert!(s["max_bound_violation"].as_f64().unwrap() <= 1e-6, "{s}");
}

// ---- the growth planner's bad input (docs/planner.md) ----

/// `sprout run NAME --out DIR` in lockstep on its own instance; the output
/// with the children's log lines on stderr.
fn run_lockstep(dir: &Path, path: &Path, tag: &str) -> (std::process::Output, std::path::PathBuf) {
    let out = dir.join(tag);
    let inst = instance(tag);
    let o = run_lockstep_ok(dir, path, &inst, &out, Duration::from_secs(90));
    (o, out)
}

/// The growth-planner warnings of a run's log.
fn planner_warnings(stderr: &[u8]) -> Vec<String> {
    String::from_utf8_lossy(stderr)
        .lines()
        .filter(|l| l.contains("growth planner:"))
        .map(str::to_string)
        .collect()
}

/// A goal beyond the robot's reach: the planner says unreachable, the
/// reference is the goal (the run is the planner-free one, number for
/// number), and the failure is logged once although it is retried every
/// second.
#[test]
fn an_unreachable_goal_runs_without_the_plan_and_is_logged_once() {
    let dir = tmp("unreachable");
    let far = |s: &mut Scenario| {
        s.reference = sprout_common::scenario::ReferenceSpec::Goal {
            position: [0.0, 0.0, 20.0],
        };
        s.duration = 3.5;
    };
    let path = edit_scenario(&dir, "far.toml", "cluttered", far);
    let (o, out) = run_lockstep(&dir, &path, "unreach");
    let warnings = planner_warnings(&o.stderr);
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].contains("GoalUnreachable(BeyondReach)"),
        "{warnings:?}"
    );
    let on = summary(&out);
    assert_eq!(on["steps"], 35, "{on}");
    let off = edit_scenario(&dir, "far-off.toml", "cluttered", |s| {
        far(s);
        s.planner.enabled = sprout_common::scenario::planner::PlannerEnabled::Off;
    });
    let off_out = dir.join("off");
    sim_ok(
        &dir,
        off.to_str().unwrap(),
        &off_out,
        Duration::from_secs(60),
    );
    let off = summary(&off_out);
    for key in ["closed_loop_cost", "final_tip_error_m", "steps"] {
        let (a, b) = (on[key].as_f64().unwrap(), off[key].as_f64().unwrap());
        assert!(
            (a - b).abs() <= 1e-9 * b.abs().max(1.0),
            "{key}: {a} vs {b}"
        );
    }
}

/// A planner time budget that no plan fits in: each attempt fails, the
/// step runs with the goal as its reference, one warning for the whole
/// episode, and the run completes.
#[test]
fn a_planner_budget_too_small_runs_without_the_plan_and_completes() {
    let dir = tmp("tiny-budget");
    let path = edit_scenario(&dir, "tiny.toml", "two-section-cluttered", |s| {
        s.planner.time_budget_ms = 0.001;
        s.duration = 6.0;
    });
    let (o, out) = run_lockstep(&dir, &path, "tinybudget");
    let warnings = planner_warnings(&o.stderr);
    assert_eq!(warnings.len(), 1, "once per episode: {warnings:?}");
    assert!(warnings[0].contains("NoPathWithinBudget"), "{warnings:?}");
    let s = summary(&out);
    assert_eq!(s["steps"], 60, "{s}");
}

/// A start inside an obstacle with the planner on is refused at
/// validation, naming the obstacle and its centre, by `sprout run`,
/// `sprout sim` and the reference process, before anything starts. With
/// the planner off the same start runs (the NMPC falls back).
#[test]
fn a_start_inside_an_obstacle_with_the_planner_on_exits_2() {
    let dir = tmp("start-inside");
    let inside = |s: &mut Scenario| {
        s.initial.s = 0.5;
        s.initial.theta = sprout_common::scenario::PerSection::One(0.9);
        s.duration = 1.0;
    };
    let path = edit_scenario(&dir, "inside.toml", "cluttered", inside);
    let p = path.to_str().unwrap();
    let inst = instance("inside");
    let reference = Guard::spawn(
        "reference",
        Command::new(&*REFERENCE).args(["--scenario", p, "--instance", &inst]),
        &dir,
    )
    .output(Duration::from_secs(20));
    for (what, out) in [
        (
            "run",
            run(
                &dir,
                &["run", p, "--quiet", "--instance", &inst],
                Duration::from_secs(20),
            ),
        ),
        (
            "sim",
            run(&dir, &["sim", p, "--no-plots"], Duration::from_secs(20)),
        ),
        ("sprout-reference", reference),
    ] {
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{what}: {err}");
        assert!(
            err.contains("`obstacles[0]`") && err.contains("[0.211, 0, 0.434]"),
            "{what}: obstacle or centre not named: {err}"
        );
    }
    let nodes = list_nodes(NodeFilter::Instance(&Instance::new(&inst).unwrap())).unwrap();
    assert!(nodes.is_empty(), "something started: {nodes:?}");
    let off = edit_scenario(&dir, "inside-off.toml", "cluttered", |s| {
        inside(s);
        s.planner.enabled = sprout_common::scenario::planner::PlannerEnabled::Off;
    });
    let off_out = dir.join("off");
    sim_ok(
        &dir,
        off.to_str().unwrap(),
        &off_out,
        Duration::from_secs(60),
    );
}
