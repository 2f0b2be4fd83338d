//! The live Foxglove view: a WebSocket client that is not Sprout's code
//! (Python `websockets`, the protocol's few framing rules by hand, in
//! `examples/python/foxglove_client.py`) subscribes to `sprout record
//! --foxglove` before a lockstep run and receives exactly what the
//! recording holds: every state equal to `states.csv` to 1e-9, every scene
//! equal to the `/scene` message of `run.mcap`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::support::{
    Guard, edit_scenario, instance, logs, require_tool, run_lockstep_roles, runs, spawn_sprout,
    tmp, wait_stderr,
};

#[test]
fn a_foxglove_client_receives_what_the_recording_holds() {
    if !require_tool(
        "python3 with the websockets package (python3 -m pip install websockets==15.0.1)",
        || runs("python3", &["-c", "import websockets"]),
    ) {
        return;
    }
    let dir = tmp("foxglove-live");
    let inst = instance("foxglove-live");
    let sc = edit_scenario(&dir, "short.toml", "point-stabilization", |s| {
        s.duration = 5.0
    });
    let out = dir.join("rec");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("127.0.0.1:{port}");
    let mut recorder = spawn_sprout(
        "record",
        &dir,
        &[
            "record",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
            "--scenario",
            sc.to_str().unwrap(),
            "--foxglove",
            &addr,
            "--foxglove-wait",
            "30",
        ],
    );
    wait_stderr(&recorder, "Foxglove live view on", Duration::from_secs(20));
    let script: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "examples/python/foxglove_client.py",
    ]
    .iter()
    .collect();
    let mut client = Guard::spawn(
        "python-foxglove",
        Command::new("python3")
            .arg(&script)
            .arg(format!("ws://{addr}"))
            .args(["/plant/state", "/scene"]),
        &dir,
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while !client.stdout_text().contains("subscribed") {
        assert!(Instant::now() < deadline, "no subscription\n{}", logs(&dir));
        std::thread::sleep(Duration::from_millis(20));
    }
    wait_stderr(&recorder, "recording instance", Duration::from_secs(30));
    run_lockstep_roles(&inst, &sc, &dir);
    let st = recorder.wait(Duration::from_secs(20));
    assert!(st.is_some_and(|s| s.success()), "recorder\n{}", logs(&dir));
    // The server closed with the recording: the client ends by itself.
    let st = client.wait(Duration::from_secs(20));
    assert!(st.is_some_and(|s| s.success()), "client\n{}", logs(&dir));

    let mut live: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for line in client.stdout_text().lines() {
        let v: Value = serde_json::from_str(line).expect("a JSON line");
        if let Some(topic) = v["topic"].as_str() {
            live.entry(topic.to_string())
                .or_default()
                .push(v["message"].clone());
        }
    }
    // Every state of states.csv, with the same tip and configuration.
    let csv = std::fs::read_to_string(out.join("states.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    let states = &live["/plant/state"];
    assert_eq!(states.len(), rows.len(), "states live vs states.csv");
    for (m, r) in states.iter().zip(&rows) {
        assert_eq!(m["seq"].as_f64().unwrap(), r[col("seq")]);
        for (key, name) in [("x", "x"), ("y", "y"), ("z", "z")] {
            let v = m["p"][key].as_f64().unwrap();
            assert!((v - r[col(name)]).abs() <= 1e-9, "{m} vs {r:?}");
        }
        for key in ["s", "theta", "phi"] {
            let v = m["q"][key].as_f64().unwrap();
            assert!((v - r[col(key)]).abs() <= 1e-9, "{m} vs {r:?}");
        }
    }
    // Every scene of run.mcap, message for message.
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let scenes: Vec<Value> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/scene")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    assert!(!scenes.is_empty());
    assert_eq!(live["/scene"], scenes, "scenes live vs run.mcap");
    eprintln!(
        "Foxglove live: {} states and {} scenes, equal to the recording",
        states.len(),
        scenes.len()
    );
}
