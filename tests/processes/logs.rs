//! The processes' logs: one line per event (`process[instance] t=… LEVEL
//! …`), start and end lines, start-up waits logged once (not as faults),
//! and `RUST_LOG` filtering.

use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::link::Link;
use sprout_ipc::msg::{Instance, PlantState};

use crate::support::{
    CONTROLLER, Guard, PLANT, REFERENCE, edit_scenario, instance, logs, start, tmp, wait_all_ok,
    wait_stderr,
};

/// Controller first, then the plant, then the reference: the controller
/// says once that it waits for a state, then for a window — never that a
/// window was exhausted or a plant went silent — and every line of every
/// process names the process and the instance.
#[test]
fn start_up_waits_are_logged_once_and_every_line_is_prefixed() {
    let dir = tmp("logs-startup");
    let sc = edit_scenario(&dir, "long.toml", "tracking", |s| s.duration = 60.0);
    let inst = instance("logs");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let controller = start(&CONTROLLER, &inst, &sc, &[]);
    wait_stderr(
        &controller,
        "waiting for the first plant state",
        Duration::from_secs(20),
    );
    let plant = start(&PLANT, &inst, &sc, &[]);
    wait_stderr(
        &controller,
        "waiting for the first reference window",
        Duration::from_secs(20),
    );
    let reference = start(&REFERENCE, &inst, &sc, &[]);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap()
            && s.input_seq > 3
        {
            break;
        }
        assert!(Instant::now() < deadline, "no inputs\n{}", logs(&dir));
    }
    wait_stderr(&plant, "peer appeared: reference", Duration::from_secs(10));
    let c = controller.kill_and_stderr();
    let p = plant.kill_and_stderr();
    let r = reference.kill_and_stderr();
    for (name, log) in [
        ("sprout-controller", &c),
        ("sprout-plant", &p),
        ("sprout-reference", &r),
    ] {
        let prefix = format!("{name}[{inst}] t=");
        assert!(!log.is_empty(), "{name} logged nothing");
        for line in log.lines() {
            assert!(line.starts_with(&prefix), "{name}: {line:?}\n{log}");
        }
        assert_eq!(log.matches("started: instance").count(), 1, "{log}");
        assert!(log.contains("scenario tracking, clock realtime"), "{log}");
    }
    assert_eq!(
        c.matches("waiting for the first plant state").count(),
        1,
        "{c}"
    );
    assert_eq!(
        c.matches("waiting for the first reference window").count(),
        1,
        "{c}"
    );
    assert!(!c.contains("exhausted"), "{c}");
    assert!(!c.contains("not commanding"), "{c}");
    assert!(c.contains("horizon"), "{c}");
    assert!(p.contains("plant 1000 Hz"), "{p}");
    assert!(r.contains("windows at 20 Hz"), "{r}");
    assert_eq!(p.matches("first input taken").count(), 1, "{p}");
}

/// A lockstep run ends with one summary line per process (why, and what it
/// published); `RUST_LOG=warn` leaves only warnings and errors.
#[test]
fn end_lines_and_rust_log_filtering() {
    let dir = tmp("logs-end");
    let sc = edit_scenario(&dir, "short.toml", "tracking", |s| s.duration = 2.0);
    let inst = instance("logend");
    let args = |bin: &str| {
        let mut c = Command::new(bin);
        c.args(["--instance", &inst, "--scenario", sc.to_str().unwrap()]);
        c
    };
    let mut plant = args(&PLANT);
    plant.env("RUST_LOG", "warn");
    let mut controller = args(&CONTROLLER);
    controller.env("RUST_LOG", "sprout=loud");
    let mut procs = [
        Guard::spawn("plant", &mut plant, &dir),
        Guard::spawn("reference", &mut args(&REFERENCE), &dir),
        Guard::spawn("controller", &mut controller, &dir),
    ];
    wait_all_ok(&mut procs, Duration::from_secs(60), &dir);
    let [plant, reference, controller] = procs;
    assert_eq!(plant.stderr_text(), "", "RUST_LOG=warn: nothing at info");
    let r = reference.stderr_text();
    let end: Vec<_> = r.lines().filter(|l| l.contains("stopped:")).collect();
    assert_eq!(end.len(), 1, "{r}");
    assert!(
        end[0].contains("stopped: run complete; published 0 states, 0 inputs, 20 windows, 0 plans"),
        "{r}"
    );
    let c = controller.stderr_text();
    assert!(c.contains("ignoring RUST_LOG"), "{c}");
    assert!(
        c.contains("published 0 states, 20 inputs, 0 windows, 20 plans"),
        "{c}"
    );
}
