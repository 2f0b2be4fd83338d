//! `sprout-ros2` against a DDS peer that is not Sprout's code: Python
//! Cyclone DDS (`examples/python/ros2_peer.py`, the standard messages in
//! IDL under ROS 2's names) reads what a lockstep `sprout run --ros2`
//! publishes — every joint state, tip and body marker equal to
//! `states.csv` to 1e-9, every predicted path and reference tip equal to
//! `plans.csv` / `windows.csv` — and sends a goal that a realtime robot
//! then reaches. DDS stays on loopback: Cyclone through `CYCLONEDDS_URI`,
//! sprout-ros2 by its default `--network 127.0.0.1`; each test has a
//! domain id of its own.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use sprout_ipc::link::Link;
use sprout_ipc::msg::{Instance, PlantState};

use crate::support::{
    CONTROLLER, GOAL, GOAL_SCENARIO, Guard, PLANT, REFERENCE, SPROUT, bin, instance, logs,
    require_tool, runs, start, tmp, wait_stderr,
};

/// Cyclone DDS on 127.0.0.1 only, multicast off, the peer found by
/// unicast on loopback.
const LOOPBACK_CYCLONEDDS: &str = "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
    <NetworkInterface address=\"127.0.0.1\"/></Interfaces><AllowMulticast>false</AllowMulticast>\
    </General><Discovery><ParticipantIndex>auto</ParticipantIndex><Peers>\
    <Peer address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>";

fn have_cyclonedds() -> bool {
    require_tool(
        "python3 with cyclonedds (python3 -m pip install cyclonedds==11.0.1)",
        || runs("python3", &["-c", "import cyclonedds.domain"]),
    )
}

/// `ros2_peer.py --domain-id DOMAIN ARGS…` on loopback.
fn peer(domain: u16, args: &[&str]) -> Command {
    let script: PathBuf = [env!("CARGO_MANIFEST_DIR"), "examples/python/ros2_peer.py"]
        .iter()
        .collect();
    let mut cmd = Command::new("python3");
    cmd.env("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS)
        .arg(script)
        .args(["--domain-id", &domain.to_string()])
        .args(args);
    cmd
}

fn csv_rows(path: &Path) -> Vec<BTreeMap<String, f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            head.iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.parse().unwrap_or(f64::NAN)))
                .collect()
        })
        .collect()
}

fn stamp(m: &Value) -> f64 {
    let s = &m["header"]["stamp"];
    s["sec"].as_f64().unwrap() + s["nanosec"].as_f64().unwrap() * 1e-9
}

fn xyz(p: &Value) -> [f64; 3] {
    ["x", "y", "z"].map(|k| p[k].as_f64().unwrap())
}

fn close(what: &str, a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len(), "{what}: {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= 1e-9, "{what}: {a:?} vs {b:?}");
    }
}

#[test]
fn a_ros2_peer_receives_what_a_lockstep_run_records() {
    if !have_cyclonedds() {
        return;
    }
    const DOMAIN: u16 = 61;
    let dir = tmp("ros2-lockstep");
    let inst = instance("ros2-lockstep");
    let out = dir.join("run");
    let mut listener = Guard::spawn(
        "ros2-peer",
        &mut peer(DOMAIN, &["listen", "--seconds", "120", "--idle", "3"]),
        &dir,
    );
    let run = Guard::spawn(
        "sprout-run",
        Command::new(SPROUT)
            .env("ROS_DOMAIN_ID", DOMAIN.to_string())
            .args(["run", "obstacle-avoidance", "--clock", "lockstep"])
            .args(["--ros2", "--ros2-wait", "30", "--quiet", "--no-plots"])
            .args(["--instance", &inst, "--out", out.to_str().unwrap()]),
        &dir,
    )
    .output(Duration::from_secs(120));
    assert!(run.status.success(), "sprout run\n{}", logs(&dir));
    let st = listener.wait(Duration::from_secs(30));
    assert!(st.is_some_and(|s| s.success()), "peer\n{}", logs(&dir));

    let mut got: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for line in listener.stdout_text().lines() {
        let v: Value = serde_json::from_str(line).expect("a JSON line");
        if let Some(t) = v["topic"].as_str() {
            got.entry(t.to_string())
                .or_default()
                .push(v["message"].clone());
        }
    }
    let count = |t: &str| got.get(t).map_or(0, Vec::len);
    let states = csv_rows(&out.join("states.csv"));
    let plans = csv_rows(&out.join("plans.csv"));
    let windows = csv_rows(&out.join("windows.csv"));
    eprintln!(
        "received {} joint states, {} tips, {} marker arrays ({} states), {} predicted paths \
         ({} plans), {} reference tips ({} windows), {} diagnostics",
        count("joint_states"),
        count("tip"),
        count("markers"),
        states.len(),
        count("predicted_path"),
        plans.len(),
        count("reference_tip"),
        windows.len(),
        count("/diagnostics"),
    );
    // A lockstep state every Ts (0.1 s): none thinned at the default rate,
    // none lost.
    assert_eq!(count("joint_states"), states.len(), "{}", logs(&dir));
    assert_eq!(count("tip"), states.len());
    assert_eq!(count("markers"), states.len());
    assert_eq!(count("predicted_path"), plans.len());
    assert_eq!(count("reference_tip"), windows.len());
    assert!(count("/diagnostics") >= 1);

    let scenario = sprout_common::Scenario::load("obstacle-avoidance").unwrap();
    for (k, row) in states.iter().enumerate() {
        let js = &got["joint_states"][k];
        close("stamp", &[stamp(js)], &[row["sim_time"]]);
        let num = |v: &Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        close(
            "position",
            &num(&js["position"]),
            &[row["s"], row["theta"], row["phi"]],
        );
        close(
            "velocity",
            &num(&js["velocity"]),
            &[
                row["u_s_applied"],
                row["u_theta_applied"],
                row["u_phi_applied"],
            ],
        );
        let p = [row["x"], row["y"], row["z"]];
        close("tip", &xyz(&got["tip"][k]["point"]), &p);
        let markers = got["markers"][k]["markers"].as_array().unwrap();
        let body = markers.iter().find(|m| m["ns"] == "body").unwrap();
        let strip = body["points"].as_array().unwrap();
        close("body tip", &xyz(strip.last().unwrap()), &p);
        close("body base", &xyz(&strip[0]), &[0.0; 3]);
        let spheres: Vec<&Value> = markers.iter().filter(|m| m["ns"] == "obstacles").collect();
        assert_eq!(spheres.len(), scenario.obstacles.len());
        for (m, o) in spheres.iter().zip(&scenario.obstacles) {
            close("obstacle", &xyz(&m["pose"]["position"]), &o.center);
            close(
                "obstacle size",
                &[m["scale"]["x"].as_f64().unwrap()],
                &[2.0 * o.radius],
            );
        }
    }
    for (k, row) in plans.iter().enumerate() {
        let path = &got["predicted_path"][k];
        let poses = path["poses"].as_array().unwrap();
        assert_eq!(poses.len() as f64, row["len"]);
        close("path time", &[stamp(path)], &[row["sim_time"]]);
        let first = xyz(&poses[0]["pose"]["position"]);
        let last = xyz(&poses[poses.len() - 1]["pose"]["position"]);
        close(
            "path first",
            &first,
            &[row["x_first"], row["y_first"], row["z_first"]],
        );
        close(
            "path last",
            &last,
            &[row["x_last"], row["y_last"], row["z_last"]],
        );
        close(
            "path stage time",
            &[stamp(&poses[0])],
            &[row["sim_time"] + row["dt"]],
        );
    }
    for (k, row) in windows.iter().enumerate() {
        let tip = &got["reference_tip"][k];
        close("reference time", &[stamp(tip)], &[row["t0"] + row["dt"]]);
        close(
            "reference tip",
            &xyz(&tip["point"]),
            &[row["x_first"], row["y_first"], row["z_first"]],
        );
    }
}

/// Farther out than [`GOAL`]: the robot reaches it by growing on.
const SECOND_GOAL: [f64; 3] = [0.15, 0.3, 0.8];

fn distance(s: &PlantState, g: [f64; 3]) -> f64 {
    s.p.iter()
        .zip(g)
        .map(|(p, g)| (p - g).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn a_goal_from_ros2_moves_a_realtime_robot() {
    if !have_cyclonedds() {
        return;
    }
    const DOMAIN: u16 = 62;
    let dir = tmp("ros2-goal");
    let inst = instance("ros2-goal");
    let sc = dir.join("goal.toml");
    std::fs::write(
        &sc,
        GOAL_SCENARIO
            .replace("duration = 30.0", "duration = 16.0")
            .replace("stop_at_goal = true", "stop_at_goal = false"),
    )
    .unwrap();
    let link = Link::open("ros2test", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let bridge = Guard::spawn(
        "sprout-ros2",
        Command::new(bin("sprout-ros2")).args([
            "--instance",
            &inst,
            "--scenario",
            sc.to_str().unwrap(),
            "--domain-id",
            &DOMAIN.to_string(),
        ]),
        &dir,
    );
    wait_stderr(&bridge, "INFO ready:", Duration::from_secs(20));
    let _plant = start(&PLANT, &inst, &sc, &[]);
    let _reference = start(&REFERENCE, &inst, &sc, &[]);
    let _controller = start(&CONTROLLER, &inst, &sc, &[]);
    let wait_until = |what: &str, timeout: Duration, goal: [f64; 3]| -> PlantState {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap()
                && distance(&s, goal) < 0.01
            {
                return s;
            }
        }
        panic!("timed out waiting for {what}\n{}", logs(&dir));
    };
    wait_until("the scenario's goal", Duration::from_secs(20), GOAL);
    // A goal that is not a point: refused by the bridge, nothing sent.
    let nan = peer(DOMAIN, &["goal", "nan", "0.3", "0.8", "--no-wait"])
        .output()
        .unwrap();
    assert!(
        nan.status.success(),
        "{}",
        String::from_utf8_lossy(&nan.stderr)
    );
    wait_stderr(
        &bridge,
        "goal from ROS 2 refused: not finite",
        Duration::from_secs(10),
    );
    let xyz = SECOND_GOAL.map(|v| v.to_string());
    let sent = peer(DOMAIN, &["goal", &xyz[0], &xyz[1], &xyz[2]])
        .output()
        .unwrap();
    assert!(
        sent.status.success(),
        "{}{}",
        String::from_utf8_lossy(&sent.stdout),
        String::from_utf8_lossy(&sent.stderr)
    );
    let s = wait_until(
        "the goal sent over ROS 2",
        Duration::from_secs(12),
        SECOND_GOAL,
    );
    eprintln!(
        "goal from ROS 2 reached at t = {:.2} s, tip error {:.4} m",
        s.sim_time,
        distance(&s, SECOND_GOAL)
    );
    let log = bridge.stderr_text();
    assert_eq!(
        log.matches("forwarded to the reference").count(),
        1,
        "{log}"
    );
}
