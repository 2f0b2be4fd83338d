//! `sprout-bridge` seen from the device: what the fake device
//! receives, frame by frame and with its arrival time, when the bridge is
//! stalled (SIGSTOP/SIGCONT), how regular the keep-alives are, what a
//! device speaking another protocol version gets, and the baud check.
//!
//! Children, temp dirs, instances and the goal scenario come from
//! `tests/support`; this module adds a recorder of `PlantState` and
//! `ControlInput`.

use std::path::Path;
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

use sprout_common::sections::Shape;
use sprout_ipc::link::Link;
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState};
use sprout_plant::bridge::fake::{FakeConfig, FakeDevice, FakeLog};
use sprout_plant::bridge::protocol;

use crate::serial;
use crate::support::{GOAL, GOAL_SCENARIO, Guard, instance, process_args};

/// The watchdog rule of the goal scenario: `watchdog_periods (3) · Ts (0.1 s)`.
const MAX_INPUT_AGE_S: f64 = 0.3;

fn bridge_cmd(instance: &str, scenario: &Path, dev: &FakeDevice, extra: &[&str]) -> Command {
    let mut c = Command::new(crate::support::bin("sprout-bridge"));
    c.args(process_args(instance, scenario))
        .args(["--tcp", &dev.addr().to_string(), "--connect-timeout", "5"])
        .args(extra);
    c
}

/// What a full run produced.
struct Run {
    states: Vec<PlantState>,
    inputs: Vec<ControlInput>,
    exits: Vec<(String, Option<ExitStatus>, String)>,
    log: FakeLog,
}

impl Run {
    fn report(&self) -> String {
        let mut s = String::new();
        for (name, st, err) in &self.exits {
            s += &format!("--- {name}: {st:?}\n{err}\n");
        }
        if let Some(l) = self.states.last() {
            s += &format!("last state: {l:?}\n");
        }
        s + &format!(
            "{} states, {} inputs, {} frames at the device\n",
            self.states.len(),
            self.inputs.len(),
            self.log.commands.len()
        )
    }

    fn stderr_of(&self, name: &str) -> &str {
        self.exits
            .iter()
            .find(|(n, _, _)| n == name)
            .map_or("", |(_, _, e)| e.as_str())
    }

    fn assert_goal_reached(&self) {
        let r = self.report();
        for (name, st, _) in &self.exits {
            assert!(
                st.is_some_and(|s| s.success()),
                "{name} did not exit 0\n{r}"
            );
        }
        let last = self.states.last().expect("no state");
        assert!(last.has(PlantFlags::FINAL), "no FINAL state\n{r}");
        let e = (0..3)
            .map(|i| (last.p[i] - GOAL[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(e < 0.02, "tip error {e}\n{r}");
    }

    /// Arrival times (CLOCK_MONOTONIC ns) of the frames at the device.
    fn frame_ns(&self) -> Vec<u64> {
        self.log
            .commands
            .iter()
            .map(|c| self.log.start_ns + (c.0 * 1e9) as u64)
            .collect()
    }
}

/// Bridge (configured by `bridge`), reference and controller on the fake
/// device; records states and inputs until FINAL; `during(elapsed, bridge)`
/// is called on every turn of the recording loop (to stall the bridge).
fn run(
    tag: &str,
    cfg: FakeConfig,
    extra: &[&str],
    mut during: impl FnMut(Duration, &Guard),
) -> Run {
    let dir = crate::support::tmp(&format!("bd-{tag}"));
    let scenario = dir.join("bridge-device.toml");
    std::fs::write(&scenario, GOAL_SCENARIO).unwrap();
    let dev = FakeDevice::spawn(cfg).expect("fake device");
    let inst = instance(tag);
    let link = Link::open("recorder", &Instance::new(&inst).unwrap()).expect("link");
    let state_sub = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let input_sub = link.subscriber_with_buffer::<ControlInput>(256).unwrap();
    let args = process_args(&inst, &scenario);
    let mut procs = vec![Guard::spawn(
        "bridge",
        &mut bridge_cmd(&inst, &scenario, &dev, extra),
        &dir,
    )];
    procs.push(Guard::spawn(
        "reference",
        Command::new(crate::support::bin("sprout-reference")).args(&args),
        &dir,
    ));
    procs.push(Guard::spawn(
        "controller",
        Command::new(crate::support::bin("sprout-controller")).args(&args),
        &dir,
    ));
    let start = Instant::now();
    let mut states: Vec<PlantState> = Vec::new();
    let mut inputs: Vec<ControlInput> = Vec::new();
    let mut done = false;
    while !done && start.elapsed() < Duration::from_secs(45) {
        during(start.elapsed(), &procs[0]);
        while let Some(i) = input_sub.next().expect("inputs") {
            if inputs.last().is_none_or(|l| i.seq > l.seq) {
                inputs.push(i);
            }
        }
        while let Some(s) = state_sub.next().expect("states") {
            if states.last().is_none_or(|l| s.seq > l.seq) {
                states.push(s);
            }
            done |= s.has(PlantFlags::FINAL);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut exits = Vec::new();
    for mut p in procs {
        let st = p.wait(Duration::from_secs(15));
        exits.push((p.name.clone(), st, p.stderr_text()));
    }
    let log = dev.log();
    drop(dev);
    let _ = std::fs::remove_dir_all(&dir);
    Run {
        states,
        inputs,
        exits,
        log,
    }
}

/// p-quantile (nearest rank) of sorted values.
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// Safety: the bridge is frozen for 1 s mid-run. The watchdog rule
/// says no frame may carry an input older than 0.3 s when written. The
/// protocol carries no input stamp, so the test decides from what it can
/// observe: every `ControlInput` the controller published (value and
/// publication stamp, recorded here) and every frame the device received
/// (value and arrival time, on the same clock). A nonzero frame is honest
/// only if some published input has its value (to the wire's 6 decimals)
/// and was at most 0.3 s old when the frame *arrived* — arrival is after
/// the write, so this is, if anything, stricter than the rule. The frame
/// after the resume is the case in point: re-sending the pre-stall input
/// would carry an input over 1 s old.
#[test]
fn a_stalled_bridge_never_sends_an_old_input() {
    let _g = serial();
    let mut stalled: Option<(Instant, u64)> = None;
    let mut resumed_ns = 0u64;
    let run = run("stall", FakeConfig::default(), &[], |t, bridge| {
        // Stall once, 2 s in (the robot is moving then: the goal takes ≈ 4 s).
        if stalled.is_none() && t >= Duration::from_secs(2) {
            unsafe {
                libc::kill(bridge.id() as i32, libc::SIGSTOP);
            }
            stalled = Some((Instant::now(), sprout_ipc::msg::now_ns()));
        }
        if let Some((at, _)) = stalled
            && resumed_ns == 0
            && at.elapsed() >= Duration::from_secs(1)
        {
            unsafe {
                libc::kill(bridge.id() as i32, libc::SIGCONT);
            }
            resumed_ns = sprout_ipc::msg::now_ns();
        }
    });
    let r = run.report();
    run.assert_goal_reached();
    let (_, stopped_ns) = stalled.expect("stalled");
    assert!(resumed_ns > 0, "never resumed\n{r}");
    let at = run.frame_ns();
    // The stall shows at the device: no frame for ≥ 0.9 s around it.
    let gap = at
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .max()
        .unwrap_or(0);
    assert!(
        gap >= 900_000_000,
        "no stall visible: max gap {gap} ns\n{r}"
    );
    // The robot was moving before the stall, so a stale re-send was possible.
    let before: Vec<_> = run
        .log
        .commands
        .iter()
        .zip(&at)
        .filter(|(_, t)| **t < stopped_ns)
        .collect();
    assert!(
        before
            .iter()
            .rev()
            .take(5)
            .any(|(c, _)| c.2 != Shape::zeros()),
        "robot idle before the stall: {:?}\n{r}",
        &before[before.len().saturating_sub(5)..]
    );
    let tol = 0.5e-6 + 1e-12;
    let mut nonzero = 0;
    let mut after_resume = 0;
    for (c, &t) in run.log.commands.iter().zip(&at) {
        if c.2 == Shape::zeros() {
            continue;
        }
        nonzero += 1;
        after_resume += usize::from(t > resumed_ns);
        let fresh = run.inputs.iter().any(|i| {
            (0..3).all(|k| (i.u[k] - c.2[k]).abs() <= tol)
                && i.stamp_ns <= t
                && (t - i.stamp_ns) as f64 * 1e-9 <= MAX_INPUT_AGE_S
        });
        let newest_match = run
            .inputs
            .iter()
            .filter(|i| (0..3).all(|k| (i.u[k] - c.2[k]).abs() <= tol))
            .map(|i| t as f64 * 1e-9 - i.stamp_ns as f64 * 1e-9)
            .filter(|a| *a >= 0.0)
            .fold(f64::INFINITY, f64::min);
        assert!(
            fresh,
            "frame seq {} u {:?} arrived {:.3} s after the resume carrying an input \
             {newest_match:.3} s old (rule: {MAX_INPUT_AGE_S} s)\n{r}",
            c.1,
            c.2,
            (t as f64 - resumed_ns as f64) * 1e-9
        );
    }
    assert!(nonzero > 50, "only {nonzero} nonzero frames\n{r}");
    assert!(after_resume > 10, "robot not driven after the resume\n{r}");
}

/// Intervals (ms) between consecutive frames at the device, from the first
/// to the last frame of the run.
fn intervals_ms(run: &Run) -> Vec<f64> {
    let at = run.frame_ns();
    let mut v: Vec<f64> = at.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-6).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// The keep-alive promise (`docs/bridge.md`: a `U` frame at least
/// every `KEEPALIVE_MS` = 20 ms), measured at the device over a whole run.
/// Asserted: the frames come on the bridge's grid (median interval within
/// 1 ms of `KEEPALIVE_SEND_MS` = 15 ms) and the device watchdog (100 ms)
/// never fires. Not asserted: the tail — a wake-up more than 5 ms late
/// (the bridge or the fake device descheduled on a loaded machine) makes
/// a gap over 20 ms, and the test suite loads the machine; the figures
/// print with `--nocapture`. A timed tail is a benchmark's business, not a
/// test's.
#[test]
fn keepalive_intervals_follow_the_grid_and_never_trip_the_device_watchdog() {
    let _g = serial();
    let run = run("keepalive", FakeConfig::default(), &[], |_, _| {});
    let r = run.report();
    run.assert_goal_reached();
    // The bridge says why it stopped and how far the tip was.
    let err = run.stderr_of("bridge");
    assert!(
        err.contains("run ended: goal reached; final tip error"),
        "{err}"
    );
    let v = intervals_ms(&run);
    assert!(v.len() > 150, "{} intervals\n{r}", v.len());
    let (p50, p90, p99, max) = (
        quantile(&v, 0.5),
        quantile(&v, 0.9),
        quantile(&v, 0.99),
        v[v.len() - 1],
    );
    let over = v
        .iter()
        .filter(|x| **x > protocol::KEEPALIVE_MS as f64)
        .count();
    eprintln!(
        "keep-alive intervals at the device: n {} p50 {p50:.2} ms p90 {p90:.2} ms \
         p99 {p99:.2} ms max {max:.2} ms, {over} over {} ms",
        v.len(),
        protocol::KEEPALIVE_MS
    );
    let grid = protocol::KEEPALIVE_SEND_MS as f64;
    assert!(
        (p50 - grid).abs() <= 1.0,
        "keep-alive p50 {p50:.2} ms, grid {grid} ms (p99 {p99:.2}, max {max:.2})\n{r}"
    );
    assert!(
        max < protocol::DEVICE_WATCHDOG_MS as f64,
        "a keep-alive gap of {max:.2} ms tripped the device watchdog ({} ms)\n{r}",
        protocol::DEVICE_WATCHDOG_MS
    );
}

/// Zero frames between two nonzero ones less than `gap_ms` apart: a
/// command that drops to u = 0 and comes back within a few frames (a
/// stutter on the motors), not a stop.
fn zero_pulses(log: &FakeLog, gap_ms: f64) -> Vec<(f64, usize)> {
    let zero = |u: &Shape| u.iter().all(|v| *v == 0.0);
    let mut pulses = Vec::new();
    let mut last_nonzero: Option<f64> = None;
    let mut zeros_since = 0;
    for (t, _, u) in &log.commands {
        if zero(u) {
            zeros_since += 1;
            continue;
        }
        if let Some(before) = last_nonzero
            && zeros_since > 0
            && (t - before) * 1e3 < gap_ms
        {
            pulses.push((*t, zeros_since));
        }
        last_nonzero = Some(*t);
        zeros_since = 0;
    }
    pulses
}

/// A new input replaces the held one without a u = 0 frame in between:
/// the frame written between the controller's publish and the plant
/// loop's next tick carries the old input (still young enough), not 0.
#[test]
fn a_new_input_follows_the_held_one_without_a_zero_frame() {
    let _g = serial();
    let run = run("nopulse", FakeConfig::default(), &[], |_, _| {});
    let r = run.report();
    run.assert_goal_reached();
    let nonzero = run
        .log
        .commands
        .iter()
        .filter(|c| c.2.iter().any(|v| *v != 0.0))
        .count();
    assert!(nonzero > 50, "{nonzero} nonzero frames\n{r}");
    let pulses = zero_pulses(&run.log, 30.0);
    assert!(
        pulses.is_empty(),
        "{} zero pulses between nonzero frames < 30 ms apart (t, frames): {:?}\n{r}",
        pulses.len(),
        &pulses[..pulses.len().min(10)]
    );
}

/// A device answering the hello with a protocol version the bridge does
/// not speak. The bridge must back off as for any other bad connection
/// (50 ms doubling to 1 s: within 3 s at most 7 connects), name the
/// mismatch, and exit 1 at `--connect-timeout` (3 s) saying why.
#[test]
fn a_device_with_another_protocol_version_is_named_and_backed_off() {
    refused_device(
        "version",
        GOAL_SCENARIO,
        FakeConfig {
            version: 3,
            ..FakeConfig::default()
        },
        "device speaks protocol v3, this bridge speaks v2",
    );
}

/// A v1 device (firmware of earlier builds: one section, a hello without
/// the section count) drives a one-section robot: its frames are v2's.
#[test]
fn a_v1_device_of_one_section_reaches_the_goal() {
    let _g = serial();
    let cfg = FakeConfig {
        version: 1,
        ..FakeConfig::default()
    };
    let run = run("v1", cfg, &[], |_, _| {});
    run.assert_goal_reached();
    let err = run.stderr_of("bridge");
    assert_eq!(err.matches("protocol v1").count(), 1, "{err}");
}

/// A v1 device cannot drive a robot of two sections: refused, naming
/// both versions and the scenario's section count.
#[test]
fn a_v1_device_is_refused_for_two_sections() {
    let scenario = GOAL_SCENARIO.replace(
        "initial = { s = 0.4, theta = 0.0, phi = 0.0 }",
        "proximal_lengths = [0.3]\ninitial = { s = 0.4, theta = [0.0, 0.0], phi = [0.0, 0.0] }",
    );
    assert_ne!(scenario, GOAL_SCENARIO);
    let mut q0 = sprout_common::sections::Shape::zeros();
    q0[0] = 0.4;
    refused_device(
        "v1-two",
        &scenario,
        FakeConfig {
            version: 1,
            layout: sprout_common::sections::SectionLayout::new(&[0.3]).unwrap(),
            q0,
            ..FakeConfig::default()
        },
        "device speaks protocol v1, this bridge speaks v2 (v1 devices have one section, the scenario's robot 2)",
    );
}

/// A device refused again and again (another version) for 12 s: the
/// backoff reaches 1 s, and the log keeps the first connections and every
/// 10th, not two lines per retry.
#[test]
fn a_device_refused_again_and_again_is_logged_thinly() {
    let _g = serial();
    let dir = crate::support::tmp("bd-thin");
    let scenario = dir.join("bridge-device.toml");
    std::fs::write(&scenario, GOAL_SCENARIO).unwrap();
    let dev = FakeDevice::spawn(FakeConfig {
        version: 3,
        ..FakeConfig::default()
    })
    .expect("fake device");
    let inst = instance("thin");
    let mut cmd = Command::new(crate::support::bin("sprout-bridge"));
    cmd.args(process_args(&inst, &scenario)).args([
        "--tcp",
        &dev.addr().to_string(),
        "--connect-timeout",
        "12",
    ]);
    let mut b = Guard::spawn("bridge", &mut cmd, &dir);
    let st = b.wait(Duration::from_secs(30)).expect("bridge hung");
    let err = b.stderr_text();
    assert_eq!(st.code(), Some(1), "{err}");
    let connections = dev.log().connections;
    let connected = err.matches("connected to device at").count() as u64;
    let lost = err.matches("device link lost").count() as u64;
    eprintln!("{connections} connections, {connected} connected lines, {lost} lost lines");
    assert!(connections >= 12, "{connections} connections\n{err}");
    // Logged: refusals 1, 2, 3 and 10 (and the connections before them).
    assert!(
        lost <= 4 && connected <= 5,
        "{lost} lost, {connected} connected lines for {connections} connections\n{err}"
    );
    assert!(
        err.contains("connections in a row without a healthy link"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A v2 device of two sections against a one-section scenario: refused
/// like a version mismatch, naming both section counts.
#[test]
fn a_device_with_another_number_of_sections_is_refused() {
    let mut q0 = sprout_common::sections::Shape::zeros();
    q0[0] = 0.4;
    refused_device(
        "sections",
        GOAL_SCENARIO,
        FakeConfig {
            layout: sprout_common::sections::SectionLayout::new(&[0.3]).unwrap(),
            q0,
            ..FakeConfig::default()
        },
        "device `fake-kinematic` has 2 section(s), the scenario's robot 1 (proximal_lengths)",
    );
}

fn refused_device(tag: &str, scenario_toml: &str, cfg: FakeConfig, msg: &str) {
    let _g = serial();
    let dir = crate::support::tmp(&format!("bd-{tag}"));
    let scenario = dir.join("bridge-device.toml");
    std::fs::write(&scenario, scenario_toml).unwrap();
    let dev = FakeDevice::spawn(cfg).expect("fake device");
    let inst = instance(tag);
    let mut cmd = Command::new(crate::support::bin("sprout-bridge"));
    cmd.args(process_args(&inst, &scenario)).args([
        "--tcp",
        &dev.addr().to_string(),
        "--connect-timeout",
        "3",
    ]);
    let started = Instant::now();
    let mut b = Guard::spawn("bridge", &mut cmd, &dir);
    let st = b.wait(Duration::from_secs(15)).expect("bridge hung");
    let took = started.elapsed();
    let err = b.stderr_text();
    let connections = dev.log().connections;
    eprintln!(
        "{connections} connections, {} log lines in {took:?}",
        err.lines().count()
    );
    assert_eq!(st.code(), Some(1), "{err}");
    assert!(took < Duration::from_secs(8), "took {took:?}\n{err}");
    assert!(err.contains(msg), "{err}");
    // The exit message names it too.
    let last = err.lines().last().unwrap_or("");
    assert!(
        last.contains("no valid measurement") && last.contains(msg),
        "{err}"
    );
    // Growing backoff: connects at ≈ 0, 0.05, 0.15, 0.35, 0.75, 1.55, 2.55 s.
    assert!(
        (2..=8).contains(&connections),
        "{connections} connects\n{err}"
    );
    assert!(err.lines().count() <= 2 * 8 + 2, "{err}");
    // Never a measurement from a device of another version or robot.
    assert!(!err.contains("device says hello"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The traffic check. The fake device sends 11-field `Q` frames
/// every 10 ms (≈ 8 kB/s); `--baud 9600` (a serial link behind a TCP
/// adapter) carries 0.96 kB/s: the bridge must say so, with numbers.
#[test]
fn the_bridge_warns_when_the_traffic_does_not_fit_the_baud_rate() {
    let _g = serial();
    let dir = crate::support::tmp("bd-baud");
    let scenario = dir.join("bridge-device.toml");
    std::fs::write(&scenario, GOAL_SCENARIO).unwrap();
    let dev = FakeDevice::spawn(FakeConfig {
        send_tip: true,
        ..FakeConfig::default()
    })
    .expect("fake device");
    let inst = instance("baud");
    let mut b = Guard::spawn(
        "bridge",
        &mut bridge_cmd(&inst, &scenario, &dev, &["--baud", "9600"]),
        &dir,
    );
    std::thread::sleep(Duration::from_millis(3500));
    unsafe {
        libc::kill(b.id() as i32, libc::SIGTERM);
    }
    let _ = b.wait(Duration::from_secs(10));
    let err = b.stderr_text();
    assert!(err.contains("device traffic does not fit 9600 Bd"), "{err}");
    assert!(err.contains("8N1 carries 0.96 kB/s"), "{err}");
    // Rate-limited: once per 10 s.
    assert_eq!(err.matches("does not fit").count(), 1, "{err}");
    assert!(err.contains("run ended: stopped by a signal"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
