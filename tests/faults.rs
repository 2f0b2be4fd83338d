//! Faults and bad input (README "Failure behaviour"): each test starts the
//! real binaries under its own instance, bounds every wait, and kills and
//! reaps its children on every path.

mod support;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use sprout_controller::StepStatus;
use sprout_ipc::link::{Link, NodeFilter, Subscriber, list_nodes};
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, ReferenceWindow};
use support::{Guard, SPROUT, bin, run_ok, summary, tmp};

static PLANT: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| bin("sprout-plant"));
static REFERENCE: std::sync::LazyLock<String> =
    std::sync::LazyLock::new(|| bin("sprout-reference"));
static CONTROLLER: std::sync::LazyLock<String> =
    std::sync::LazyLock::new(|| bin("sprout-controller"));

fn instance(test: &str) -> String {
    format!("f{}-{test}", std::process::id())
}

/// Start one process binary in realtime on `scenario`; its stderr goes to
/// a log file next to the scenario (printed when a wait times out).
fn start(bin: &str, inst: &str, scenario: &Path, extra: &[&str]) -> Guard {
    let dir = scenario.parent().unwrap();
    let name = Path::new(bin)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    let n = std::fs::read_dir(dir).unwrap().count();
    let log = std::fs::File::create(dir.join(format!("{name}-{n}.log"))).unwrap();
    Guard(Some(
        Command::new(bin)
            .args([
                "--instance",
                inst,
                "--scenario",
                scenario.to_str().unwrap(),
                "--clock",
                "realtime",
            ])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::from(log))
            .spawn()
            .expect("spawn"),
    ))
}

/// Every process log of a test directory, for failure messages.
fn logs(dir: &Path) -> String {
    let mut out = String::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        if e.path().extension().is_some_and(|x| x == "log") {
            out += &format!(
                "--- {}\n{}\n",
                e.path().display(),
                std::fs::read_to_string(e.path()).unwrap_or_default()
            );
        }
    }
    out
}

fn sigkill(g: &mut Guard) {
    let c: &mut Child = g.0.as_mut().expect("child");
    c.kill().expect("kill");
    c.wait().expect("reap");
}

/// Kill a child and return its log (the newest log file of its binary).
fn stderr_of(mut g: Guard, dir: &Path, bin: &str) -> String {
    let mut c = g.0.take().expect("child");
    let _ = c.kill();
    let _ = c.wait();
    let name = Path::new(bin)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    let mut all: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with(&name))
        .collect();
    all.sort();
    all.iter()
        .map(|p| std::fs::read_to_string(p).unwrap_or_default())
        .collect::<Vec<_>>()
        .join("\n")
}

/// A long realtime tracking scenario file (runs until killed).
fn long_tracking(dir: &Path, seconds: f64) -> std::path::PathBuf {
    let p = dir.join("long.toml");
    let text = sprout_common::builtin::get("tracking")
        .unwrap()
        .replace("duration = 40.0", &format!("duration = {seconds}"));
    std::fs::write(&p, text).unwrap();
    p
}

/// Wait until `pred` holds for a received message; panics after `timeout`.
fn wait_for<M: sprout_ipc::msg::Message>(
    sub: &Subscriber<M>,
    timeout: Duration,
    what: &str,
    dir: &Path,
    mut pred: impl FnMut(&M) -> bool,
) -> M {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(m) = sub.wait_next(Duration::from_millis(50)).unwrap()
            && pred(&m)
        {
            return m;
        }
    }
    panic!(
        "timed out after {timeout:?} waiting for {what}\n{}",
        logs(dir)
    );
}

/// Controller SIGKILLed: the plant's watchdog applies u = 0 and flags it
/// within 3 periods; a controller restarted on the instance takes over.
#[test]
fn controller_killed_plant_goes_safe_then_new_controller_takes_over() {
    let dir = tmp("ctl-killed");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("ctlkill");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let _plant = start(&*PLANT, &inst, &sc, &[]);
    let _reference = start(&*REFERENCE, &inst, &sc, &[]);
    let mut controller = start(&*CONTROLLER, &inst, &sc, &[]);
    let active = wait_for(
        &states,
        Duration::from_secs(15),
        "inputs applied",
        &dir,
        |s| s.input_seq > 2,
    );
    assert!(!active.has(PlantFlags::SAFE_INPUT));
    sigkill(&mut controller);
    let killed_at = wait_for(
        &states,
        Duration::from_secs(2),
        "a state after the kill",
        &dir,
        |_| true,
    )
    .sim_time;
    let safe = wait_for(
        &states,
        Duration::from_secs(3),
        "the safe input",
        &dir,
        |s| s.has(PlantFlags::SAFE_INPUT) && s.has(PlantFlags::STALE_INPUT),
    );
    // Watchdog: 3 controller periods (0.3 s) after the last input, plus the
    // one period that input covered.
    assert!(
        safe.sim_time - killed_at <= 0.45,
        "safe input after {:.3} s",
        safe.sim_time - killed_at
    );
    let still = wait_for(
        &states,
        Duration::from_secs(2),
        "a full safe tick",
        &dir,
        |s| s.seq > safe.seq && s.has(PlantFlags::SAFE_INPUT),
    );
    assert_eq!(still.u_applied, [0.0; 3], "safe input is u = 0");
    let last_input = still.input_seq;
    let controller2 = start(&*CONTROLLER, &inst, &sc, &[]);
    let deadline = Instant::now() + Duration::from_secs(15);
    let back = loop {
        if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap()
            && !s.has(PlantFlags::STALE_INPUT)
            && !s.has(PlantFlags::SAFE_INPUT)
            && s.input_seq != last_input
        {
            break s;
        }
        if Instant::now() > deadline {
            panic!(
                "the new controller never took over; its log:\n{}",
                stderr_of(controller2, &dir, &*CONTROLLER)
            );
        }
    };
    assert!(back.sim_time > still.sim_time);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Plant SIGKILLed: the controller stops publishing and says so; a new
/// plant on the instance brings it back.
#[test]
fn plant_killed_controller_stops_commanding_then_resumes() {
    let dir = tmp("plant-killed");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("plantkill");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let inputs = link.subscriber_with_buffer::<ControlInput>(256).unwrap();
    let mut plant = start(&*PLANT, &inst, &sc, &[]);
    let reference = start(&*REFERENCE, &inst, &sc, &[]);
    let controller = start(&*CONTROLLER, &inst, &sc, &[]);
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if inputs
            .wait_next(Duration::from_millis(50))
            .unwrap()
            .is_some_and(|i| i.seq > 3)
        {
            break;
        }
        if Instant::now() > deadline {
            panic!(
                "no inputs: plant {}\nreference {}\ncontroller {}",
                stderr_of(plant, &dir, &*PLANT),
                stderr_of(reference, &dir, &*REFERENCE),
                stderr_of(controller, &dir, &*CONTROLLER)
            );
        }
    }
    sigkill(&mut plant);
    // Drain what was in flight, then nothing may come for a second.
    std::thread::sleep(Duration::from_millis(300));
    while inputs.next().unwrap().is_some() {}
    let quiet_until = Instant::now() + Duration::from_secs(1);
    while Instant::now() < quiet_until {
        if let Some(i) = inputs.wait_next(Duration::from_millis(50)).unwrap() {
            panic!("controller commanded without a plant: {i:?}");
        }
    }
    let _plant2 = start(&*PLANT, &inst, &sc, &[]);
    wait_for(
        &inputs,
        Duration::from_secs(15),
        "inputs to the new plant",
        &dir,
        |_| true,
    );
    let log = stderr_of(controller, &dir, &*CONTROLLER);
    assert!(log.contains("not commanding"), "{log}");
    assert!(log.contains("cleared"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Reference SIGKILLed: the controller follows the last window to its end
/// (64 samples · Ts = 6.4 s), then holds u = 0.
#[test]
fn reference_killed_controller_follows_last_window_then_holds() {
    let dir = tmp("ref-killed");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("refkill");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let inputs = link.subscriber_with_buffer::<ControlInput>(256).unwrap();
    let windows = link.subscriber::<ReferenceWindow>().unwrap();
    let _plant = start(&*PLANT, &inst, &sc, &[]);
    let mut reference = start(&*REFERENCE, &inst, &sc, &[]);
    let _controller = start(&*CONTROLLER, &inst, &sc, &[]);
    wait_for(&inputs, Duration::from_secs(15), "inputs", &dir, |i| {
        i.seq > 3
    });
    // Samples live in the publisher's memory: copy the newest window out
    // before the reference dies (its queue goes with it).
    let mut last: Option<ReferenceWindow> = None;
    let until = Instant::now() + Duration::from_millis(300);
    while Instant::now() < until {
        if let Some(w) = windows.wait(Duration::from_millis(20)).unwrap() {
            last = Some(w);
        }
    }
    sigkill(&mut reference);
    // The reference publishes every 50 ms: the true last window ends at most
    // one period after the newest seen.
    let end = last
        .map(|w| w.time_of(w.len() - 1))
        .expect("a window was seen")
        + 0.05;
    // Before the end: normal steps; after it: u = 0, fallback_zero.
    let before = wait_for(
        &inputs,
        Duration::from_secs(3),
        "an input before the end",
        &dir,
        |i| i.sim_time < end - 1.0,
    );
    assert_ne!(before.status, 4);
    let held = wait_for(&inputs, Duration::from_secs(12), "the hold", &dir, |i| {
        i.sim_time > end + 0.15
    });
    assert_eq!(held.u, [0.0; 3]);
    assert_eq!(held.status, 4, "fallback_zero");
    assert_eq!(held.sqp_iterations, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A relaunch after SIGKILL works under the same instance: the dead nodes'
/// resources are removed through iceoryx2's dead-node API.
#[test]
fn relaunch_after_sigkill_on_the_same_instance() {
    let dir = tmp("relaunch");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("relaunch");
    let iox = Instance::new(&inst).unwrap();
    {
        let link = Link::open("tester", &iox).unwrap();
        let states = link.subscriber::<PlantState>().unwrap();
        let mut plant = start(&*PLANT, &inst, &sc, &[]);
        let mut controller = start(&*CONTROLLER, &inst, &sc, &[]);
        wait_for(&states, Duration::from_secs(15), "states", &dir, |s| {
            s.seq > 10
        });
        sigkill(&mut plant);
        sigkill(&mut controller);
    }
    let out = run_ok(
        &[
            "run",
            "jacobian",
            "--quiet",
            "--no-plots",
            "--instance",
            &inst,
            "--out",
            dir.join("out").to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("0 states lost"));
    let left: Vec<_> = list_nodes(NodeFilter::Instance(&iox)).unwrap();
    assert!(left.is_empty(), "nodes left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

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
    let controller = start(&*CONTROLLER, &inst, &sc, &[]);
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
                        &qv,
                        &p,
                        &nalgebra::Vector3::zeros(),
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
        assert_eq!(i.u, [0.0; 3], "{what}");
        assert_eq!(i.sqp_iterations, 0, "{what}: reached the solver");
    }
    let log = stderr_of(controller, &dir, &*CONTROLLER);
    assert!(log.contains("rejected plant state"), "{log}");
    assert!(log.contains("rejected reference window"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A second system on an instance in use is refused; a second plant too.
#[test]
fn instance_in_use_is_refused() {
    let dir = tmp("in-use");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("inuse");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let _plant = start(&*PLANT, &inst, &sc, &[]);
    wait_for(&states, Duration::from_secs(15), "states", &dir, |_| true);
    let second = Guard::spawn(Command::new(&*PLANT).args([
        "--instance",
        &inst,
        "--scenario",
        sc.to_str().unwrap(),
        "--clock",
        "realtime",
    ]))
    .wait(Duration::from_secs(20));
    assert_eq!(second.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&second.stderr).contains("already has a running plant"));
    let run = Guard::spawn(Command::new(SPROUT).args([
        "run",
        "jacobian",
        "--quiet",
        "--instance",
        &inst,
    ]))
    .wait(Duration::from_secs(20));
    assert!(!run.status.success());
    assert!(
        String::from_utf8_lossy(&run.stderr).contains("in use"),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Invalid configurations: exit 2, a message naming the file, key and
/// problem, and nothing started (no node on the instance).
#[test]
fn invalid_configurations_exit_2_and_start_nothing() {
    let dir = tmp("config");
    let base = sprout_common::builtin::get("obstacle-avoidance").unwrap();
    let cases: Vec<(&str, String, &str)> = vec![
        ("syntax", "name = \"x\"\nduration = [".into(), "syntax.toml"),
        (
            "unknown",
            base.replace("tip_radius = 0.1", "tip_radius = 0.1\nspeed = 3"),
            "speed",
        ),
        (
            "minmax",
            format!("{base}\n[bounds]\nu_min = [0.2, -0.3, -0.3]\n"),
            "bounds.u_min[0]",
        ),
        (
            "horizon0",
            base.replace("horizon = 10", "horizon = 0"),
            "controller.horizon",
        ),
        (
            "horizon65",
            base.replace("horizon = 10", "horizon = 65"),
            "controller.horizon",
        ),
        ("ts", base.replace("ts = 0.1", "ts = -0.1"), "ts"),
        (
            "radius",
            base.replace("radius = 0.1 }", "radius = -0.1 }"),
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
            let out = Guard::spawn(Command::new(SPROUT).args(&cmd)).wait(Duration::from_secs(20));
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
    let out = Guard::spawn(Command::new(&*CONTROLLER).args([
        "--scenario",
        path.to_str().unwrap(),
        "--instance",
        &instance("cfgbin"),
    ]))
    .wait(Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(2));
    // A CPU the machine does not have, a nice value out of range.
    let inst = instance("cfgcpu");
    for (flag, value, says) in [("--cpu", "4096", "no CPU 4096"), ("--nice", "25", "25")] {
        let out = Guard::spawn(Command::new(&*PLANT).args([
            "--scenario",
            "tracking",
            "--instance",
            &inst,
            "--clock",
            "realtime",
            flag,
            value,
        ]))
        .wait(Duration::from_secs(20));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: {err}");
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
    let nodes = list_nodes(NodeFilter::Instance(&Instance::new(&inst).unwrap())).unwrap();
    assert!(nodes.is_empty(), "something started: {nodes:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Infeasible problems fall back and are reported; no bound is violated.
/// `sprout sim` on obstacle-avoidance with its obstacle moved to `center`
/// and the run shortened to `duration`; returns the summary.
fn sim_with_obstacle(dir: &Path, name: &str, center: &str, duration: f64) -> serde_json::Value {
    let text = sprout_common::builtin::get("obstacle-avoidance")
        .unwrap()
        .replace(
            "center = [0.5, 0.5, 0.5], radius = 0.1",
            &format!("center = {center}, radius = 0.1"),
        )
        .replace("duration = 60.0", &format!("duration = {duration:.1}"));
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    let out = dir.join(name);
    let (path, out_s) = (path.to_str().unwrap(), out.to_str().unwrap());
    run_ok(
        &["sim", path, "--no-plots", "--out", out_s],
        Duration::from_secs(60),
    );
    summary(&out)
}

#[test]
fn infeasible_start_falls_back_without_violating_bounds() {
    let dir = tmp("infeasible");
    // The tip starts inside the keep-out zone of an obstacle.
    let s = sim_with_obstacle(&dir, "inside", "[0.0, 0.0, 0.45]", 2.0);
    assert_eq!(s["fallback_steps"], s["steps"], "{s}");
    assert_eq!(s["bound_violation"]["input"], 0.0);
    assert_eq!(s["status_counts"]["fallback_zero"], s["steps"]);
    // A goal inside an obstacle: the tip stops at the keep-out boundary.
    let s = sim_with_obstacle(&dir, "goal-inside", "[1.0, 1.0, 1.0]", 30.0);
    assert!(
        s["min_obstacle_clearance_m"].as_f64().unwrap() >= -1e-6,
        "{s}"
    );
    assert!(s["max_bound_violation"].as_f64().unwrap() <= 1e-6, "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Ctrl-C and a child's death still leave a parseable recording and a
/// summary that says how the run ended.
#[test]
fn recording_survives_interrupt_and_child_death() {
    let dir = tmp("recording");
    let sc = long_tracking(&dir, 30.0);
    // Ctrl-C (SIGINT to the launcher) during a realtime run.
    let out = dir.join("int");
    let inst = instance("sigint");
    let mut g = Guard::spawn(Command::new(SPROUT).args([
        "run",
        sc.to_str().unwrap(),
        "--mode",
        "realtime",
        "--quiet",
        "--no-plots",
        "--instance",
        &inst,
        "--out",
        out.to_str().unwrap(),
    ]));
    std::thread::sleep(Duration::from_secs(3));
    unsafe {
        libc::kill(g.0.as_ref().unwrap().id() as i32, libc::SIGINT);
    }
    let res = std::mem::replace(&mut g, Guard(None));
    let o = res.wait(Duration::from_secs(20));
    assert!(!o.status.success());
    let s = summary(&out);
    assert_eq!(s["run_end"], "interrupted", "{s}");
    check_csv(&out.join("trajectory.csv"));
    // A child killed during a lockstep run.
    let out = dir.join("child");
    let inst = instance("childdeath");
    let soak = dir.join("longls.toml");
    std::fs::write(
        &soak,
        sprout_common::builtin::get("tracking")
            .unwrap()
            .replace("duration = 40.0", "duration = 3000.0"),
    )
    .unwrap();
    let g = Guard::spawn(Command::new(SPROUT).args([
        "run",
        soak.to_str().unwrap(),
        "--quiet",
        "--no-plots",
        "--instance",
        &inst,
        "--out",
        out.to_str().unwrap(),
    ]));
    // Find the controller by its command line and kill it.
    let deadline = Instant::now() + Duration::from_secs(20);
    let pid = loop {
        assert!(Instant::now() < deadline, "controller never started");
        if let Some(pid) = find_process("sprout-controller", &inst) {
            break pid;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_millis(500));
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    let o = g.wait(Duration::from_secs(60));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("sprout-controller"), "{err}");
    let s = summary(&out);
    assert!(
        s["run_end"]["child_failed"]
            .as_str()
            .is_some_and(|m| m.contains("sprout-controller")),
        "{s}"
    );
    check_csv(&out.join("trajectory.csv"));
    let _ = std::fs::remove_dir_all(&dir);
}

fn check_csv(path: &Path) {
    let text = std::fs::read_to_string(path).expect("trajectory.csv");
    let mut lines = text.lines();
    let header = lines.next().expect("header");
    let cols = header.split(',').count();
    let mut rows = 0;
    for l in lines {
        assert_eq!(l.split(',').count(), cols, "ragged row: {l}");
        assert!(
            l.split(',').next().unwrap().parse::<f64>().is_ok(),
            "bad time: {l}"
        );
        rows += 1;
    }
    assert!(rows >= 2, "only {rows} rows");
}

fn find_process(bin: &str, inst: &str) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd);
        if cmd.contains(bin) && cmd.contains(inst) {
            return Some(pid);
        }
    }
    None
}
