//! `run.mcap` of `sprout sim` and `sprout run`: read back with the `mcap`
//! crate and with the official Python reader (`pip install mcap`), message
//! counts equal to the CSV rows, every schema valid JSON and every message
//! carrying its schema's required fields; the Foxglove layout in `docs/`
//! names only topics a recording has; a run with the growth planner records
//! its plans.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serde_json::Value;

use crate::support::{Guard, edit_scenario, require_tool, run_lockstep_ok, run_ok, runs, tmp};

/// Per topic: message count, schema name, and every message parsed.
struct Read {
    counts: BTreeMap<String, usize>,
    schemas: BTreeMap<String, String>,
}

/// Read `path` with the mcap crate; checks schemas and messages on the way.
fn read(path: &Path) -> Read {
    let bytes = std::fs::read(path).expect("run.mcap");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary readable")
        .expect("summary present");
    let mut schemas = BTreeMap::new();
    let mut required: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema", "{}", ch.topic);
        assert_eq!(ch.message_encoding, "json", "{}", ch.topic);
        let doc: Value = serde_json::from_slice(&schema.data)
            .unwrap_or_else(|e| panic!("schema of {} is not JSON: {e}", ch.topic));
        assert_eq!(doc["type"], "object", "{}", ch.topic);
        assert_eq!(doc["title"], schema.name.as_str(), "{}", ch.topic);
        let req = doc["required"]
            .as_array()
            .map(|a| a.iter().map(|v| v.as_str().unwrap().to_string()).collect())
            .unwrap_or_default();
        required.insert(ch.topic.clone(), req);
        schemas.insert(ch.topic.clone(), schema.name.clone());
    }
    let mut counts: BTreeMap<String, usize> = schemas.keys().map(|t| (t.clone(), 0)).collect();
    for m in mcap::MessageStream::new(&bytes).expect("message stream") {
        let m = m.expect("message");
        let v: Value = serde_json::from_slice(&m.data)
            .unwrap_or_else(|e| panic!("message on {} is not JSON: {e}", m.channel.topic));
        for key in &required[&m.channel.topic] {
            assert!(
                v.get(key).is_some(),
                "{} message lacks `{key}`: {v}",
                m.channel.topic
            );
        }
        *counts.get_mut(&m.channel.topic).unwrap() += 1;
    }
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count as usize, counts.values().sum::<usize>());
    Read { counts, schemas }
}

/// Data rows of a CSV file (lines after the header).
fn rows(path: &Path) -> usize {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines().count() - 1
}

/// The topics the Foxglove layout plots or draws.
fn layout_topics() -> Vec<String> {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove-layout.json"),
    )
    .unwrap();
    let layout: Value = serde_json::from_str(&text).expect("layout is JSON");
    let mut topics = Vec::new();
    for (id, cfg) in layout["configById"].as_object().unwrap() {
        if id.starts_with("Plot!") {
            for p in cfg["paths"].as_array().unwrap() {
                let v = p["value"].as_str().unwrap();
                topics.push(v.split('.').next().unwrap().to_string());
            }
        }
        if id.starts_with("3D!") {
            topics.extend(cfg["topics"].as_object().unwrap().keys().cloned());
        }
        if let Some(t) = cfg.get("topicPath").and_then(Value::as_str) {
            topics.push(t.to_string());
        }
    }
    for panel in ["3D!", "Plot!"] {
        assert!(
            layout["configById"]
                .as_object()
                .unwrap()
                .keys()
                .any(|k| k.starts_with(panel)),
            "layout has no {panel} panel"
        );
    }
    topics
}

#[test]
fn sim_mcap_has_every_topic_with_counts_equal_to_the_trajectory() {
    let dir = tmp("mcap-sim");
    let out = dir.join("out");
    run_ok(
        &dir,
        &[
            "sim",
            "obstacle-avoidance",
            "--out",
            out.to_str().unwrap(),
            "--no-plots",
        ],
        Duration::from_secs(120),
    );
    let r = read(&out.join("run.mcap"));
    let samples = rows(&out.join("trajectory.csv"));
    let steps = samples - 1; // the final sample has no step
    assert_eq!(r.counts["/plant/state"], samples);
    for topic in [
        "/controller/input",
        "/reference/window",
        "/reference/tip",
        "/controller/plan",
        "/scene",
    ] {
        assert_eq!(r.counts[topic], steps, "{topic}");
    }
    assert_eq!(r.schemas["/scene"], "foxglove.SceneUpdate");
    assert_eq!(r.schemas["/plant/state"], "sprout.PlantState");
    // The scene draws the body, the obstacle and the predicted path.
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let scene = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .find(|m| m.channel.topic == "/scene")
        .unwrap();
    let v: Value = serde_json::from_slice(&scene.data).unwrap();
    let ids: Vec<_> = v["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(ids, ["body", "obstacles", "reference", "predicted_path"]);
    assert_eq!(
        v["entities"][0]["lines"][0]["points"]
            .as_array()
            .unwrap()
            .len(),
        41
    );
    assert!(!v["entities"][1]["spheres"].as_array().unwrap().is_empty());
    for topic in layout_topics() {
        assert!(
            r.counts.contains_key(&topic),
            "layout topic {topic} not recorded"
        );
    }
}

/// A short lockstep `sprout run`: its run.mcap, and the CSVs of the same
/// messages.
fn lockstep_run(dir: &Path) -> std::path::PathBuf {
    let sc = edit_scenario(dir, "short.toml", "tracking", |s| s.duration = 3.0);
    let out = dir.join("out");
    run_lockstep_ok(
        dir,
        &sc,
        crate::support::instance("mcap").as_str(),
        &out,
        Duration::from_secs(120),
    );
    out
}

#[test]
fn run_mcap_counts_equal_the_csv_rows() {
    let dir = tmp("mcap-run");
    let out = lockstep_run(&dir);
    let r = read(&out.join("run.mcap"));
    assert_eq!(r.counts["/plant/state"], rows(&out.join("states.csv")));
    assert_eq!(r.counts["/controller/input"], rows(&out.join("inputs.csv")));
    assert_eq!(
        r.counts["/reference/window"],
        rows(&out.join("windows.csv"))
    );
    assert_eq!(r.counts["/reference/tip"], rows(&out.join("windows.csv")));
    assert_eq!(r.counts["/scene"], rows(&out.join("inputs.csv")));
    // 3 s at Ts = 0.1: 31 states, 30 inputs, 30 windows.
    assert_eq!(r.counts["/plant/state"], 31);
    assert_eq!(r.counts["/controller/input"], 30);
    // The controller publishes its predicted path after every input, and
    // each input's scene draws the path of the same step.
    assert_eq!(r.counts["/controller/plan"], rows(&out.join("plans.csv")));
    assert_eq!(r.counts["/controller/plan"], 30);
    assert_eq!(r.schemas["/controller/plan"], "sprout.PredictedPath");
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let messages: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let json_of = |m: &mcap::Message| -> Value { serde_json::from_slice(&m.data).unwrap() };
    let plans: Vec<Value> = messages
        .iter()
        .filter(|m| m.channel.topic == "/controller/plan")
        .map(json_of)
        .collect();
    // Tracking at horizon N = 20: a converged NMPC leaves a plan every step.
    let horizon = crate::support::scenario("tracking").controller.horizon;
    for p in &plans {
        assert_eq!(p["tips"].as_array().unwrap().len(), horizon, "{p}");
    }
    let scenes: Vec<Value> = messages
        .iter()
        .filter(|m| m.channel.topic == "/scene")
        .map(json_of)
        .collect();
    let with_path = scenes
        .iter()
        .filter(|v| {
            v["entities"]
                .as_array()
                .unwrap()
                .iter()
                .any(|e| e["id"] == "predicted_path")
        })
        .count();
    assert_eq!(with_path, scenes.len(), "every scene shows its step's path");
    let s = crate::support::summary(&out);
    assert_eq!(s["windows_received"], 30);
}

/// A lockstep `sprout run` of `two-section-around` (planner on; the budget
/// raised so a loaded machine still plans): every planning attempt is in
/// `growth_plans.csv`, `summary.json` and `run.mcap`'s
/// `/reference/growth_plan` (the same count), the first one found with a
/// path that ends at the goal, and the scenes after it draw the plan.
#[test]
fn run_records_the_growth_plans() {
    let dir = tmp("mcap-growth");
    let sc = edit_scenario(&dir, "short.toml", "two-section-around", |s| {
        s.duration = 2.0;
        s.planner.time_budget_ms = 2000.0;
    });
    let goal = match crate::support::scenario("two-section-around").reference {
        sprout_common::scenario::ReferenceSpec::Goal { position } => position,
        other => panic!("two-section-around has a goal, not {other:?}"),
    };
    let out = dir.join("out");
    run_lockstep_ok(
        &dir,
        &sc,
        crate::support::instance("mcapg").as_str(),
        &out,
        Duration::from_secs(120),
    );
    let r = read(&out.join("run.mcap"));
    let n = rows(&out.join("growth_plans.csv"));
    assert!(n >= 1, "no growth plan recorded");
    assert_eq!(r.counts["/reference/growth_plan"], n);
    assert_eq!(r.schemas["/reference/growth_plan"], "sprout.GrowthPlan");
    let s = crate::support::summary(&out);
    assert_eq!(s["growth_plans_received"], n as u64, "{s}");
    assert_eq!(s["planner"]["attempts"], n as u64, "{s}");
    assert!(s["planner"]["plans_made"].as_u64().unwrap() >= 1, "{s}");
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let messages: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let json_of = |m: &mcap::Message| -> Value { serde_json::from_slice(&m.data).unwrap() };
    let first = messages
        .iter()
        .find(|m| m.channel.topic == "/reference/growth_plan")
        .map(json_of)
        .unwrap();
    assert_eq!(first["status"], "found", "{first}");
    assert_eq!(first["seq"], 1, "{first}");
    let tips = first["tips"].as_array().unwrap();
    assert!(tips.len() >= 2, "{first}");
    assert_eq!(tips.len(), first["times"].as_array().unwrap().len());
    let end = tips.last().unwrap();
    let miss = (0..3)
        .map(|i| (end[["x", "y", "z"][i]].as_f64().unwrap() - goal[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(miss < 0.02, "the plan ends {miss} m from the goal: {first}");
    let drawn = messages
        .iter()
        .filter(|m| m.channel.topic == "/scene")
        .map(json_of)
        .filter(|v| {
            v["entities"]
                .as_array()
                .unwrap()
                .iter()
                .any(|e| e["id"] == "growth_plan")
        })
        .count();
    assert!(drawn >= 1, "no scene draws the growth plan");
}

/// The official Python reader (`pip install mcap`), skipped as
/// `support::require_tool` says when it is missing.
#[test]
fn python_mcap_reader_reads_run_mcap() {
    if !require_tool(
        "python3 with the mcap package (python3 -m pip install mcap==1.6.0)",
        || runs("python3", &["-c", "import mcap.reader"]),
    ) {
        return;
    }
    let dir = tmp("mcap-python");
    let out = lockstep_run(&dir);
    let script = r#"
import json, sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages():
        json.loads(message.data)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    summary = reader.get_summary()
    for s in summary.schemas.values():
        assert s.encoding == "jsonschema", s.encoding
        json.loads(s.data)
print(json.dumps(counts))
"#;
    let mcap = out.join("run.mcap");
    let o = Guard::spawn(
        "python3",
        Command::new("python3").args(["-c", script, mcap.to_str().unwrap()]),
        &dir,
    )
    .output(Duration::from_secs(60));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let counts: BTreeMap<String, usize> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(counts["/plant/state"], rows(&out.join("states.csv")));
    assert_eq!(counts["/controller/input"], rows(&out.join("inputs.csv")));
    assert_eq!(counts["/reference/window"], rows(&out.join("windows.csv")));
    assert_eq!(counts["/scene"], rows(&out.join("inputs.csv")));
    assert_eq!(counts["/controller/plan"], rows(&out.join("plans.csv")));
}
