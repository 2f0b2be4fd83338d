//! `sprout-bridge` end to end against the fake device (a kinematic robot
//! behind the bridge protocol on a localhost TCP port, in this test process), with
//! the real `sprout-reference` and `sprout-controller` on the wall clock:
//! clean run, disconnect + reconnect, garbage, silence, a controller that
//! dies, no device at all. Plus the device-side watchdog rule itself.
//!
//! Every wait is bounded and every child reaped.

use sprout_common::sections::{Shape, shape_from3};
use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::msg::{PlantFlags, PlantState};
use sprout_plant::bridge::fake::{FakeConfig, FakeDevice, FakeLog};
use sprout_plant::bridge::protocol::{self, Frame};

use crate::serial;
use crate::support::*;

fn bridge_cmd(instance: &str, scenario: &std::path::Path, dev: &FakeDevice) -> Command {
    let mut c = Command::new(&*BRIDGE);
    c.args(process_args(instance, scenario)).args([
        "--tcp",
        &dev.addr().to_string(),
        "--connect-timeout",
        "5",
    ]);
    c
}

fn run_against(tag: &str, cfg: FakeConfig) -> (Recording, FakeLog) {
    let dir = tmp(tag);
    let scenario = write_goal_scenario(&dir);
    run_device(&dir, tag, cfg, &scenario, Duration::from_secs(45))
}

/// The three processes with sprout-bridge against a fake device of `cfg`
/// on `scenario`; the device's log once the run is over.
fn run_device(
    dir: &std::path::Path,
    tag: &str,
    cfg: FakeConfig,
    scenario: &std::path::Path,
    timeout: Duration,
) -> (Recording, FakeLog) {
    let dev = FakeDevice::spawn(cfg).expect("fake device");
    let inst = instance(tag);
    let rec = run_scenario(
        dir,
        &inst,
        scenario,
        "bridge",
        &mut bridge_cmd(&inst, scenario, &dev),
        timeout,
    );
    let log = dev.log();
    drop(dev);
    if std::env::var_os("SPROUT_TEST_VERBOSE").is_some() {
        eprintln!("=== {tag}\n{}", rec.report());
        let stale = rec.states.iter().filter(|s| stale(s)).count();
        eprintln!(
            "stale states: {stale}, span {:?}, device {:?}",
            stale_span(&rec),
            (
                log.connections,
                log.disconnected_at,
                log.silence_window,
                log.garbage_window,
                log.commands.len(),
                log.watchdog_trips,
                log.max_loop_gap
            )
        );
    }
    (rec, log)
}

fn stale(s: &PlantState) -> bool {
    s.has(PlantFlags::DEVICE_STALE)
}

/// Sim time (s) covered by stale states (the bridge publishes at 200 Hz).
fn stale_time(rec: &Recording) -> f64 {
    rec.states.iter().filter(|s| stale(s)).count() as f64 / 200.0
}

/// A healthy link may still see a scheduling hiccup on a loaded machine (a
/// process not running for tens of ms, under the 200 ms staleness limit):
/// allow a blip, not an outage.
fn assert_no_outage(rec: &Recording) {
    let t = stale_time(rec);
    assert!(
        t < 0.3,
        "stale for {t} s on a healthy link\n{}",
        rec.report()
    );
}

/// Stale states carry SAFE_INPUT and u_applied = 0.
fn assert_stale_states_safe(rec: &Recording) {
    for s in rec.states.iter().filter(|s| stale(s)) {
        assert!(s.has(PlantFlags::SAFE_INPUT), "{s:?}");
        assert_eq!(s.u_applied, [0.0; 9], "{s:?}");
    }
}

/// (first, last) sim time of the stale states.
fn stale_span(rec: &Recording) -> Option<(f64, f64)> {
    let first = rec.states.iter().find(|s| stale(s))?.sim_time;
    let last = rec.states.iter().rfind(|s| stale(s))?.sim_time;
    Some((first, last))
}

#[test]
fn bridge_reaches_the_goal_with_a_healthy_device() {
    let _g = serial();
    let (rec, log) = run_against("clean", FakeConfig::default());
    rec.assert_goal_reached();
    assert_eq!(log.connections, 1, "{}", rec.report());
    assert_no_outage(&rec);
    // The robot really moved under the controller's inputs.
    assert!(log.commands.iter().any(|c| c.2[0] > 0.01));
    let err = rec.stderr_of("bridge");
    assert!(err.contains("device says hello: `fake-kinematic`"), "{err}");
    assert!(err.contains("stopping: sent u = 0"), "{err}");
    // The last command the device got is the safe input.
    assert_eq!(log.commands.last().map(|c| c.2), Some(Shape::zeros()));
}

#[test]
fn bridge_survives_a_disconnect_and_recovers() {
    let _g = serial();
    let cfg = FakeConfig {
        disconnect_after_frames: Some(100),
        down_for: Duration::from_millis(800),
        ..FakeConfig::default()
    };
    let (rec, log) = run_against("disconnect", cfg);
    let r = rec.report();
    rec.assert_goal_reached();
    assert!(log.disconnected_at.is_some(), "{r}");
    assert!(log.connections >= 2, "no reconnect: {log:?}\n{r}");
    assert!(stale_span(&rec).is_some(), "no DEVICE_STALE state\n{r}");
    assert_stale_states_safe(&rec);
    let err = rec.stderr_of("bridge");
    assert!(err.contains("device link lost"), "{err}");
    // The port was closed for 0.8 s: refused connects, retried with backoff.
    assert!(err.contains("cannot connect to device"), "{err}");
    let (s0, s1) = stale_span(&rec).unwrap();
    assert!(s1 - s0 >= 0.7, "stale only {s0}..{s1}\n{r}");
    assert_eq!(
        err.matches("connected to device at").count() as u64,
        log.connections,
        "{err}"
    );
    // Fresh states again after the reconnect, before the goal.
    let (_, last_stale) = stale_span(&rec).unwrap();
    assert!(
        rec.states
            .iter()
            .filter(|s| s.sim_time > last_stale && !stale(s))
            .count()
            > 10,
        "{r}"
    );
}

#[test]
fn bridge_ignores_garbage() {
    let _g = serial();
    let cfg = FakeConfig {
        garbage_after_frames: Some(60),
        garbage_for: Duration::from_millis(1500),
        ..FakeConfig::default()
    };
    let (rec, log) = run_against("garbage", cfg);
    let r = rec.report();
    rec.assert_goal_reached();
    assert!(log.garbage_window.is_some(), "{r}");
    assert_eq!(log.connections, 1, "garbage must not drop the link\n{r}");
    // The wrong-checksum line claimed q = [9, 9, 9]: never published.
    assert!(rec.states.iter().all(|s| s.q[0] < 5.0), "{r}");
    // Valid frames between the garbage kept the measurement fresh.
    assert_no_outage(&rec);
    let err = rec.stderr_of("bridge");
    assert!(err.contains("ignoring a bad line from the device"), "{err}");
    assert!(err.contains("bad line(s) from the device"), "{err}");
    // Rate-limited: a couple of summary lines, not one per bad line.
    assert!(err.lines().count() < 40, "{err}");
}

#[test]
fn bridge_commands_zero_while_the_device_is_silent_and_recovers() {
    let _g = serial();
    let silence = Duration::from_millis(1500);
    let cfg = FakeConfig {
        silence: Some((100, silence)),
        ..FakeConfig::default()
    };
    let (rec, log) = run_against("silence", cfg);
    let r = rec.report();
    rec.assert_goal_reached();
    let (w0, w1) = log.silence_window.expect("silence happened");
    assert_eq!(
        log.connections, 1,
        "a 1.5 s silence must not reconnect\n{r}"
    );
    assert_stale_states_safe(&rec);
    let (s0, s1) = stale_span(&rec).expect("stale states during the silence");
    let span = s1 - s0;
    assert!(
        (1.0..=2.0).contains(&span),
        "stale for {span} s, silence {silence:?}\n{r}"
    );
    // From 350 ms into the silence on (staleness limit 200 ms + margin),
    // the bridge sent only u = 0.
    let during: Vec<_> = log
        .commands
        .iter()
        .filter(|c| c.0 > w0 + 0.35 && c.0 < w1)
        .collect();
    assert!(
        during.len() > 20,
        "keep-alives during the silence: {}",
        during.len()
    );
    assert!(during.iter().all(|c| c.2 == Shape::zeros()), "{during:?}");
    // The robot barely moved while nobody could see it.
    let before = rec.states.iter().rev().find(|s| s.sim_time < s0).unwrap();
    let after = rec.states.iter().find(|s| s.sim_time > s1).unwrap();
    let dq = (0..3)
        .map(|i| (after.q[i] - before.q[i]).abs())
        .fold(0.0, f64::max);
    assert!(dq < 0.15, "moved {dq} during the silence\n{r}");
    let err = rec.stderr_of("bridge");
    assert!(err.contains("device silent for"), "{err}");
    assert!(err.contains("device answering again"), "{err}");
    // The plant role's episode: once when its states turn DEVICE_STALE,
    // once when they are current again (not per tick).
    assert_eq!(
        err.matches("device stale: no current measurement").count(),
        1,
        "{err}"
    );
    assert_eq!(
        err.matches("device measurement current again").count(),
        1,
        "{err}"
    );
}

/// The plant-role watchdog: when the controller dies, the bridge's states
/// say STALE_INPUT and the device gets u = 0.
#[test]
fn bridge_commands_zero_when_the_controller_dies() {
    let _g = serial();
    let dir = tmp("ctl-dies");
    let scenario = write_goal_scenario(&dir);
    let dev = FakeDevice::spawn(FakeConfig::default()).expect("fake device");
    let inst = instance("ctl-dies");
    let args = process_args(&inst, &scenario);
    let link =
        sprout_ipc::link::Link::open("recorder", &sprout_ipc::msg::Instance::new(&inst).unwrap())
            .unwrap();
    let sub = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let bridge = Guard::spawn("bridge", &mut bridge_cmd(&inst, &scenario, &dev), &dir);
    let _reference = Guard::spawn("reference", Command::new(&*REFERENCE).args(&args), &dir);
    let mut controller = Guard::spawn("controller", Command::new(&*CONTROLLER).args(&args), &dir);
    // Let it move for a while, then kill the controller.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut moving = false;
    while Instant::now() < deadline && !moving {
        if let Some(s) = sub.wait(Duration::from_millis(50)).unwrap() {
            moving = s.input_seq > 5 && s.u_applied.iter().any(|v| v.abs() > 1e-3);
        }
    }
    assert!(moving, "robot never moved: {}", bridge.stderr_text());
    let _ = controller.wait(Duration::ZERO); // kills and reaps
    let killed_at = Instant::now();
    let mut flagged = None;
    while Instant::now() < killed_at + Duration::from_secs(5) {
        if let Some(s) = sub.wait(Duration::from_millis(50)).unwrap()
            && s.has(PlantFlags::STALE_INPUT)
        {
            flagged = Some(s);
            break;
        }
    }
    let s = flagged.expect("no STALE_INPUT state after the controller died");
    assert!(s.has(PlantFlags::SAFE_INPUT), "{s:?}");
    std::thread::sleep(Duration::from_millis(300));
    let log = dev.log();
    let last = log.commands.last().expect("commands");
    assert_eq!(
        last.2,
        Shape::zeros(),
        "device still driven after the watchdog"
    );
    drop(bridge);
    drop(dev);
}

/// No device at all: exit 1 within the connect timeout, with a message.
#[test]
fn bridge_without_a_device_exits_1() {
    let dir = tmp("nodev");
    let scenario = write_goal_scenario(&dir);
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let inst = instance("nodev");
    let mut b = Guard::spawn(
        "bridge",
        Command::new(&*BRIDGE)
            .args(process_args(&inst, &scenario))
            .args([
                "--tcp",
                &format!("127.0.0.1:{port}"),
                "--connect-timeout",
                "1",
            ]),
        &dir,
    );
    let st = b.wait(Duration::from_secs(15)).expect("bridge hung");
    let err = b.stderr_text();
    assert_eq!(st.code(), Some(1), "{err}");
    assert!(err.contains("cannot connect to device"), "{err}");
    assert!(
        err.contains("no valid measurement from the device"),
        "{err}"
    );
}

/// Lockstep makes no sense for hardware: refused, exit 1.
#[test]
fn bridge_refuses_lockstep() {
    let dir = tmp("lockstep");
    let scenario = write_goal_scenario(&dir);
    let mut b = Guard::spawn(
        "bridge",
        Command::new(&*BRIDGE).args([
            "--instance",
            &instance("ls"),
            "--scenario",
            scenario.to_str().unwrap(),
            "--tcp",
            "127.0.0.1:9",
        ]),
        &dir,
    );
    let st = b.wait(Duration::from_secs(15)).expect("bridge hung");
    assert_eq!(st.code(), Some(1));
    assert!(
        b.stderr_text().contains("--clock realtime"),
        "{}",
        b.stderr_text()
    );
}

/// The device-side rule of the protocol, on the fake device: it applies a
/// command, and stops (u = 0, ack 0) by itself 100 ms after the last one.
#[test]
fn fake_device_honours_the_device_watchdog() {
    let dev = FakeDevice::spawn(FakeConfig::default()).unwrap();
    let mut s = TcpStream::connect(dev.addr()).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    s.write_all(protocol::encode_host_hello(1).as_bytes())
        .unwrap();
    let u = shape_from3(&[0.1, 0.0, 0.0].into());
    s.write_all(protocol::encode_command(7, 1, &u).as_bytes())
        .unwrap();
    let sent = Instant::now();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut saw_hello = false;
    let mut saw_applied = false;
    let mut stopped_after = None;
    let mut line = Vec::new();
    while sent.elapsed() < Duration::from_secs(2) && stopped_after.is_none() {
        line.clear();
        if r.read_until(b'\n', &mut line).unwrap_or(0) == 0 {
            break;
        }
        line.pop();
        match protocol::decode_line(&line) {
            Ok(Frame::Hello { version, .. }) => saw_hello = version == protocol::VERSION,
            Ok(Frame::Measurement(m)) => {
                if m.ack == 7 && m.u_applied == u {
                    saw_applied = true;
                } else if saw_applied && m.ack == 0 && m.u_applied == Shape::zeros() {
                    stopped_after = Some(sent.elapsed());
                }
            }
            other => panic!("unexpected line from the device: {other:?}"),
        }
    }
    assert!(saw_hello && saw_applied);
    let t = stopped_after.expect("device never stopped");
    let wd = Duration::from_millis(protocol::DEVICE_WATCHDOG_MS);
    assert!(
        t >= wd && t < wd + Duration::from_millis(150),
        "stopped after {t:?}"
    );
    assert_eq!(dev.log().watchdog_trips, 1);
}

/// A two-section device (protocol v2, five fields per vector) behind
/// sprout-bridge, with the real reference and controller: the built-in
/// `two-section-around` reaches its goal behind the sphere; the device got
/// five-entry commands and the states say two sections.
#[test]
fn bridge_drives_a_two_section_device_around_the_sphere() {
    let _g = serial();
    let dir = tmp("two-section");
    let scenario =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two-section-around.toml");
    let mut q0 = Shape::zeros();
    q0[0] = 0.05;
    let cfg = FakeConfig {
        layout: sprout_common::sections::SectionLayout::new(&[0.4]).unwrap(),
        q0,
        ..FakeConfig::default()
    };
    let (rec, log) = run_device(&dir, "two-section", cfg, &scenario, Duration::from_secs(60));
    let r = rec.report();
    let last = rec.last();
    assert!(last.has(PlantFlags::FINAL), "no FINAL state\n{r}");
    assert_eq!(last.sections, 2, "{r}");
    let goal = nalgebra::Vector3::new(0.05, 0.0, 1.15);
    let e = (last.p_vector() - goal).norm();
    assert!(e < 0.01, "tip error {e}\n{r}");
    let err = rec.stderr_of("bridge");
    assert!(
        err.contains("device says hello: `fake-kinematic`, protocol 2, 2 section(s)"),
        "{err}"
    );
    // The second section was really commanded.
    assert!(log.commands.iter().any(|c| c.2[3].abs() > 0.01), "{r}");
    assert!(
        log.commands
            .iter()
            .all(|c| c.2.as_slice()[5..].iter().all(|v| *v == 0.0))
    );
}

/// A device that measures only its tip (a tracker, 30 ms late) and its
/// length (an encoder) — no q at all: the bridge's estimator turns the
/// `T` and `L` frames into the state, and the robot reaches the goal of
/// `obstacle-avoidance`.
#[test]
fn a_device_of_raw_sensors_reaches_the_obstacle_avoidance_goal() {
    let _g = serial();
    let dir = tmp("raw-sensors");
    let mut text = include_str!("../../scenarios/obstacle-avoidance.toml").to_string();
    text.push_str(
        "\n[plant.sensors.tracker]\nrate_hz = 100.0\nlatency = 0.03\nnoise = 0.001\n\
         \n[plant.sensors.encoder]\nrate_hz = 100.0\nnoise = 0.0005\n",
    );
    let scenario = dir.join("raw-sensors.toml");
    std::fs::write(&scenario, text).unwrap();
    let cfg = FakeConfig {
        raw_sensors: Some(Duration::from_millis(30)),
        ..FakeConfig::default()
    };
    let (rec, log) = run_device(&dir, "raw-sensors", cfg, &scenario, Duration::from_secs(90));
    let r = rec.report();
    let last = rec.last();
    assert!(last.has(PlantFlags::FINAL), "no FINAL state\n{r}");
    assert!(
        rec.states.iter().all(|s| s.has(PlantFlags::ESTIMATED)),
        "{r}"
    );
    let goal = nalgebra::Vector3::new(1.0, 1.0, 1.0);
    let estimated = (last.p_vector() - goal).norm();
    assert!(
        estimated < 0.01,
        "estimated tip {estimated} m from the goal\n{r}"
    );
    // The device's own robot is there too, within the estimate's error.
    let layout = sprout_common::sections::SectionLayout::SINGLE;
    let truth = (sprout_common::sections::shape_tip(&layout, &log.q) - goal).norm();
    eprintln!("raw sensors: estimated tip {estimated:.4} m, true tip {truth:.4} m from the goal");
    assert!(truth < 0.015, "true tip {truth} m from the goal\n{r}");
    let err = rec.stderr_of("bridge");
    assert!(!err.contains("DEVICE_STALE"), "{err}");
}
