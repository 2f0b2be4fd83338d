//! Faults (README "Failure behaviour"): a process killed mid-run and
//! restarted, a relaunch on the same instance, a run interrupted or losing
//! a child. Each test starts the real binaries under its own instance,
//! bounds every wait, and kills and reaps its children on every path.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::link::{Link, NodeFilter, Subscriber, list_nodes};
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, ReferenceWindow};

use crate::support::{
    CONTROLLER, Guard, PLANT, REFERENCE, SPROUT, edit_scenario, instance, logs, run_ok, start,
    summary, tmp, wait_stderr,
};

/// The built-in tracking scenario lasting `seconds` (a realtime run lasts
/// until killed).
pub(super) fn long_tracking(dir: &Path, seconds: f64) -> std::path::PathBuf {
    edit_scenario(dir, "long.toml", "tracking", |s| s.duration = seconds)
}

/// Wait until `pred` holds for a received message; panics after `timeout`.
pub(super) fn wait_for<M: sprout_ipc::msg::Message>(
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
    let plant = start(&PLANT, &inst, &sc, &[]);
    let _reference = start(&REFERENCE, &inst, &sc, &[]);
    let mut controller = start(&CONTROLLER, &inst, &sc, &[]);
    let active = wait_for(
        &states,
        Duration::from_secs(15),
        "inputs applied",
        &dir,
        |s| s.input_seq > 2,
    );
    assert!(!active.has(PlantFlags::SAFE_INPUT));
    controller.kill();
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
    assert_eq!(still.u_applied, [0.0; 9], "safe input is u = 0");
    let last_input = still.input_seq;
    let controller2 = start(&CONTROLLER, &inst, &sc, &[]);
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
                controller2.kill_and_stderr()
            );
        }
    };
    assert!(back.sim_time > still.sim_time);
    // The plant sees its peers (checked twice a second): wait, bounded, for
    // the new controller to be named.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !plant.stderr_text().contains("peer appeared: controller") {
        assert!(
            Instant::now() < deadline,
            "no peer line:\n{}",
            plant.stderr_text()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // The plant's log: one line when the watchdog applies the safe input,
    // one when the new controller takes over (each episode once, not per
    // tick), with the process, instance and sim time.
    let log = plant.kill_and_stderr();
    let safe_lines: Vec<_> = log
        .lines()
        .filter(|l| l.contains("watchdog: no fresh input"))
        .collect();
    assert_eq!(safe_lines.len(), 1, "{log}");
    assert!(
        safe_lines[0].starts_with(&format!("sprout-plant[{inst}] t=")),
        "{log}"
    );
    assert!(safe_lines[0].contains("safe input u = 0"), "{log}");
    let take_over: Vec<_> = log
        .lines()
        .filter(|l| l.contains("watchdog cleared") && l.contains("a new controller took over"))
        .collect();
    assert_eq!(take_over.len(), 1, "{log}");
    assert!(log.contains("waiting for the first input"), "{log}");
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
    let mut plant = start(&PLANT, &inst, &sc, &[]);
    let reference = start(&REFERENCE, &inst, &sc, &[]);
    let controller = start(&CONTROLLER, &inst, &sc, &[]);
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
                plant.kill_and_stderr(),
                reference.kill_and_stderr(),
                controller.kill_and_stderr()
            );
        }
    }
    plant.kill();
    // Drain what was in flight, then nothing may come for a second.
    std::thread::sleep(Duration::from_millis(300));
    while inputs.next().unwrap().is_some() {}
    let quiet_until = Instant::now() + Duration::from_secs(1);
    while Instant::now() < quiet_until {
        if let Some(i) = inputs.wait_next(Duration::from_millis(50)).unwrap() {
            panic!("controller commanded without a plant: {i:?}");
        }
    }
    let _plant2 = start(&PLANT, &inst, &sc, &[]);
    wait_for(
        &inputs,
        Duration::from_secs(15),
        "inputs to the new plant",
        &dir,
        |_| true,
    );
    let log = controller.kill_and_stderr();
    assert!(log.contains("not commanding"), "{log}");
    assert!(log.contains("cleared"), "{log}");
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
    let _plant = start(&PLANT, &inst, &sc, &[]);
    let mut reference = start(&REFERENCE, &inst, &sc, &[]);
    let _controller = start(&CONTROLLER, &inst, &sc, &[]);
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
    reference.kill();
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
    assert_eq!(held.u, [0.0; 9]);
    assert_eq!(held.status, 4, "fallback_zero");
    assert_eq!(held.sqp_iterations, 0);
}

/// A relaunch after SIGKILL works under the same instance: the dead nodes'
/// resources are removed through iceoryx2's dead-node API. Both are killed
/// once running (the controller has logged `started`: every service it
/// uses is open). A process killed while it is still creating a service
/// leaves that service half-created (iceoryx2: `HangsInCreation`), which
/// the dead-node cleanup does not remove; that case is not covered here.
#[test]
fn relaunch_after_sigkill_on_the_same_instance() {
    let dir = tmp("relaunch");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("relaunch");
    let iox = Instance::new(&inst).unwrap();
    {
        let link = Link::open("tester", &iox).unwrap();
        let states = link.subscriber::<PlantState>().unwrap();
        let mut plant = start(&PLANT, &inst, &sc, &[]);
        let mut controller = start(&CONTROLLER, &inst, &sc, &[]);
        wait_for(&states, Duration::from_secs(15), "states", &dir, |s| {
            s.seq > 10
        });
        wait_stderr(&controller, "started:", Duration::from_secs(15));
        plant.kill();
        controller.kill();
    }
    let out = run_ok(
        &dir,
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
    let g = Guard::spawn(
        "sprout",
        Command::new(SPROUT).args([
            "run",
            sc.to_str().unwrap(),
            "--clock",
            "realtime",
            "--quiet",
            "--no-plots",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
        ]),
        &dir,
    );
    wait_until_inputs_applied(&inst, &dir);
    g.signal(libc::SIGINT);
    let o = g.output(Duration::from_secs(20));
    assert!(!o.status.success());
    let s = summary(&out);
    assert_eq!(s["run_end"], "interrupted", "{s}");
    check_csv(&out.join("trajectory.csv"));
    // A child killed during a lockstep run.
    let out = dir.join("child");
    let inst = instance("childdeath");
    let soak = edit_scenario(&dir, "longls.toml", "tracking", |s| s.duration = 3000.0);
    let g = Guard::spawn(
        "sprout",
        Command::new(SPROUT).args([
            "run",
            soak.to_str().unwrap(),
            "--quiet",
            "--no-plots",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
        ]),
        &dir,
    );
    let pid = wait_until_inputs_applied(&inst, &dir);
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    let o = g.output(Duration::from_secs(60));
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
}

/// Wait until the launcher's controller runs and the plant has applied a
/// few of its inputs, so the recording has rows however slow the start-up
/// is; returns the controller's pid.
fn wait_until_inputs_applied(inst: &str, dir: &Path) -> i32 {
    // The tester joins only after the launcher has claimed the instance
    // (a live node before that would make the launcher refuse it).
    let deadline = Instant::now() + Duration::from_secs(30);
    let pid = loop {
        assert!(
            Instant::now() < deadline,
            "controller never started\n{}",
            logs(dir)
        );
        if let Some(pid) = find_process("sprout-controller", inst) {
            break pid;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let link = Link::open("tester", &Instance::new(inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    wait_for(
        &states,
        Duration::from_secs(30),
        "inputs applied",
        dir,
        |s| s.input_seq > 2,
    );
    pid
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
