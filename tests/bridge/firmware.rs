//! The portable firmware core of `examples/firmware/` for real: compiled on
//! the host with `cc` and the POSIX TCP shim, run as the device against
//! sprout-bridge (goal reached), and spoken to directly (bad frames are
//! ignored, the 100 ms device watchdog stops it on silence). Without a C
//! compiler they are skipped as `support::require_tool` says.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use sprout_common::sections::{Shape, shape_from3};
use sprout_plant::bridge::protocol::{self, Frame};

use crate::serial;
use crate::support::{Guard, instance, require_tool, runs};

/// Compile the shim into `dir`; `None` (skip) without a C compiler.
fn build_shim(dir: &Path) -> Option<PathBuf> {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    if !require_tool("a C compiler ($CC or cc)", || runs(&cc, &["--version"])) {
        return None;
    }
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/firmware");
    let out = dir.join("posix_shim");
    let o = Command::new(&cc)
        .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o"])
        .arg(&out)
        .arg(src.join("posix_shim.c"))
        .arg(src.join("sprout_device.c"))
        .arg("-lm")
        .output()
        .unwrap_or_else(|e| panic!("{cc}: {e}"));
    assert!(
        o.status.success(),
        "{cc} failed to compile examples/firmware:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    Some(out)
}

/// Start the shim (`args`: its section count and initial q); returns it and
/// the port it printed (`PORT n`).
fn start_shim(bin: &Path, dir: &Path, args: &[&str]) -> (Guard, u16) {
    start_shim_env(bin, dir, args, &[])
}

/// [`start_shim`] with environment variables (`SPROUT_SHIM_RAW=1`: raw
/// sensor frames instead of `Q`).
fn start_shim_env(bin: &Path, dir: &Path, args: &[&str], env: &[(&str, &str)]) -> (Guard, u16) {
    let mut cmd = Command::new(bin);
    cmd.args(args).envs(env.iter().copied());
    start_device(&mut cmd, dir)
}

/// Start a device that prints `PORT n` once it listens; returns it and n.
fn start_device(cmd: &mut Command, dir: &Path) -> (Guard, u16) {
    let shim = Guard::spawn("device", cmd, dir);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let out = shim.stdout_text();
        if let Some(line) = out.lines().find(|l| l.starts_with("PORT ")) {
            let port = line["PORT ".len()..]
                .trim()
                .parse()
                .unwrap_or_else(|_| panic!("device said {line:?}"));
            return (shim, port);
        }
        assert!(
            Instant::now() < deadline,
            "device printed no port: {out:?}\n{}",
            shim.stderr_text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn c_firmware_reaches_the_goal_through_sprout_bridge() {
    firmware_goal_run("fw-goal", false);
}

/// The C core's raw sensor frames (`sd_send_tip`, `sd_send_length`): the
/// bridge estimates q from them and the robot reaches the goal.
#[test]
fn c_firmware_of_raw_sensors_reaches_the_goal() {
    firmware_goal_run("fw-raw", true);
}

fn firmware_goal_run(tag: &str, raw: bool) {
    let _g = serial();
    let dir = crate::support::tmp(tag);
    let Some(shim) = build_shim(&dir) else { return };
    let env: &[(&str, &str)] = if raw {
        &[("SPROUT_SHIM_RAW", "1")]
    } else {
        &[]
    };
    let (_shim, port) = start_shim_env(&shim, &dir, &[], env);
    goal_run_through_the_bridge(&dir, tag, port, raw, "posix-shim");
}

/// `examples/python/device.py`: a device of raw sensors in Python (a
/// tracker 30 ms late and an encoder), standard library only.
#[test]
fn python_device_of_raw_sensors_reaches_the_goal() {
    if !require_tool("python3", || runs("python3", &["--version"])) {
        return;
    }
    let _g = serial();
    let tag = "py-device";
    let dir = crate::support::tmp(tag);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/device.py");
    let mut cmd = Command::new("python3");
    cmd.arg(script).args(["--port", "0", "--latency", "0.03"]);
    let (_device, port) = start_device(&mut cmd, &dir);
    goal_run_through_the_bridge(&dir, tag, port, true, "python-device");
}

/// The goal scenario through `sprout-bridge` against the device on `port`
/// (`raw`: it sends sensor frames, the scenario gets `[plant.sensors]`).
fn goal_run_through_the_bridge(dir: &Path, tag: &str, port: u16, raw: bool, name: &str) {
    let scenario = crate::support::write_goal_scenario(dir);
    if raw {
        let mut text = std::fs::read_to_string(&scenario).unwrap();
        text.push_str(
            "\n[plant.sensors.tracker]\nrate_hz = 100.0\nlatency = 0.03\nnoise = 0.001\n\
             \n[plant.sensors.encoder]\nrate_hz = 100.0\nnoise = 0.0005\n",
        );
        std::fs::write(&scenario, text).unwrap();
    }
    let inst = instance(tag);
    let args = [
        "--instance",
        &inst,
        "--scenario",
        scenario.to_str().unwrap(),
        "--clock",
        "realtime",
        "--peer-timeout",
        "10",
    ];
    let spawn = |name: &str, extra: &[&str]| {
        Guard::spawn(
            name,
            Command::new(crate::support::bin(name))
                .args(args)
                .args(extra),
            dir,
        )
    };
    let tcp = format!("127.0.0.1:{port}");
    let mut bridge = spawn("sprout-bridge", &["--tcp", &tcp, "--connect-timeout", "5"]);
    let _reference = spawn("sprout-reference", &[]);
    let _controller = spawn("sprout-controller", &[]);
    let status = bridge.wait(Duration::from_secs(45));
    let err = bridge.stderr_text();
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{err}");
    assert!(
        err.contains(&format!(
            "device says hello: `{name}`, protocol 2, 1 section(s)"
        )),
        "{err}"
    );
    assert!(err.contains("run ended: goal reached"), "{err}");
}

/// Bad frames (garbage, a wrong checksum on a nonzero command, an overlong
/// line, a non-finite number) are ignored; a valid `U` is applied and
/// acked; 100 ms of silence stops the device (ack 0, u = 0).
#[test]
fn c_firmware_ignores_bad_frames_and_stops_on_silence() {
    let dir = crate::support::tmp("fw-wd");
    let Some(shim) = build_shim(&dir) else { return };
    let (device, port) = start_shim(&shim, &dir, &[]);
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let next = |r: &mut BufReader<TcpStream>| {
        let mut line = Vec::new();
        r.read_until(b'\n', &mut line).expect("read");
        line.pop();
        protocol::decode_line(&line).unwrap_or_else(|e| panic!("{line:?}: {e:?}"))
    };
    s.write_all(protocol::encode_host_hello(1).as_bytes())
        .unwrap();
    let mut bad =
        protocol::encode_command(3, 1, &shape_from3(&[0.5, 0.0, 0.0].into())).into_bytes();
    let n = bad.len();
    bad[n - 2] = if bad[n - 2] == b'0' { b'1' } else { b'0' };
    s.write_all(b"\x00\xffgarbage\n$U,4,nan,0,0*00\n").unwrap();
    s.write_all(&bad).unwrap();
    s.write_all(&[b'#'; 300]).unwrap();
    s.write_all(b"\n").unwrap();
    let t0 = Instant::now();
    let mut hello = false;
    while t0.elapsed() < Duration::from_millis(200) {
        match next(&mut r) {
            Frame::Hello {
                version,
                sections,
                name,
            } => hello = version == 2 && sections == Some(1) && name == "posix-shim",
            Frame::Measurement(m) => {
                assert_eq!(
                    (m.ack, m.sections, m.u_applied),
                    (0, 1, Shape::zeros()),
                    "a bad frame was applied"
                )
            }
            f => panic!("{f:?}"),
        }
    }
    assert!(hello, "no hello answer");
    let u = shape_from3(&[0.05, -0.25, 0.125].into());
    s.write_all(protocol::encode_command(5, 1, &u).as_bytes())
        .unwrap();
    let sent = Instant::now();
    let mut applied = None;
    let mut stopped = None;
    while sent.elapsed() < Duration::from_secs(1) && stopped.is_none() {
        if let Frame::Measurement(m) = next(&mut r) {
            if m.ack == 5 && m.u_applied == u {
                applied.get_or_insert(sent.elapsed());
            } else if applied.is_some() && m.ack == 0 && m.u_applied == Shape::zeros() {
                stopped = Some(sent.elapsed());
            }
        }
    }
    assert!(applied.is_some(), "valid U not applied");
    let t = stopped.expect("the watchdog never stopped the device");
    let wd = Duration::from_millis(protocol::DEVICE_WATCHDOG_MS);
    assert!(
        t >= wd && t < wd + Duration::from_millis(100),
        "stopped after {t:?}"
    );
    drop(s);
    std::thread::sleep(Duration::from_millis(50));
    let log = device.stderr_text();
    assert!(log.contains("watchdog: stopped"), "{log}");
    assert!(log.contains("rejected lines: 4"), "{log}");
}

/// A two-section device (`posix_shim 2 …`): its hello says 2 sections, it
/// applies a `U` with one field per entry of u (5) and reports q and u of
/// 5 entries; a one-section `U` (3 inputs) is not for it and is ignored.
#[test]
fn c_firmware_speaks_two_sections() {
    let dir = crate::support::tmp("fw-two");
    let Some(shim) = build_shim(&dir) else { return };
    let (device, port) = start_shim(&shim, &dir, &["2", "0.3", "0.1", "0.2", "0.0", "0.0"]);
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut next = || {
        let mut line = Vec::new();
        r.read_until(b'\n', &mut line).expect("read");
        line.pop();
        protocol::decode_line(&line).unwrap_or_else(|e| panic!("{line:?}: {e:?}"))
    };
    s.write_all(protocol::encode_host_hello(2).as_bytes())
        .unwrap();
    let mut u = Shape::zeros();
    u.as_mut_slice()[..5].copy_from_slice(&[0.05, 0.0, 0.0, 0.25, -0.125]);
    // A one-section command: the wrong field count for this device.
    s.write_all(protocol::encode_command(1, 1, &u).as_bytes())
        .unwrap();
    s.write_all(protocol::encode_command(2, 2, &u).as_bytes())
        .unwrap();
    let t0 = Instant::now();
    let (mut hello, mut applied) = (false, false);
    while t0.elapsed() < Duration::from_millis(500) && !(hello && applied) {
        match next() {
            Frame::Hello {
                version, sections, ..
            } => {
                hello = version == 2 && sections == Some(2);
            }
            Frame::Measurement(m) => {
                assert_eq!(m.sections, 2, "{m:?}");
                assert_ne!(m.ack, 1, "a one-section command was applied");
                if m.ack == 2 {
                    assert_eq!(m.u_applied, u);
                    assert!((m.q[1] - 0.1).abs() < 1e-6 && (m.q[2] - 0.2).abs() < 1e-6);
                    applied = true;
                }
            }
            f => panic!("{f:?}"),
        }
    }
    assert!(hello, "no two-section hello answer");
    assert!(applied, "the two-section command was not applied");
    drop(s);
    std::thread::sleep(Duration::from_millis(50));
    assert!(
        device.stderr_text().contains("rejected lines: 1"),
        "{}",
        device.stderr_text()
    );
}
