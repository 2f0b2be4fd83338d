//! Operating a live system from outside (`sprout record`, `sprout echo`,
//! `sprout monitor`) on hand-started processes: each test starts the real
//! binaries under its own instance, bounds every wait and reaps every child.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;
use sprout_ipc::link::Link;
use sprout_ipc::msg::{Instance, PlantFlags, PlantState};

use crate::support::{
    CONTROLLER, PLANT, REFERENCE, edit_scenario, instance, logs, run, run_lockstep_roles,
    spawn_sprout, start, tmp, wait_stderr,
};

/// Messages per topic of an MCAP file (mcap crate).
fn mcap_counts(path: &Path) -> BTreeMap<String, u64> {
    let bytes = std::fs::read(path).expect("run.mcap");
    let mut counts = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        *counts
            .entry(m.expect("message").channel.topic.clone())
            .or_insert(0) += 1;
    }
    counts
}

fn rows(path: &Path) -> u64 {
    std::fs::read_to_string(path).expect("csv").lines().count() as u64 - 1
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("json")).expect("parses")
}

/// Per topic in record.json: recorded == last − first + 1 (no gap), from
/// seq 1 (the recorder was there first), no loss, no restart; the CSV rows
/// and the MCAP messages are the same count.
fn assert_complete(out: &Path, topic: &str, csv: &str, mcap_topic: &str, expect: Option<u64>) {
    let rec = json(&out.join("record.json"));
    let c = &rec[topic];
    let n = c["recorded"].as_u64().unwrap();
    assert!(n > 0, "{topic}: nothing recorded: {rec}");
    let (first, last) = (c["first"].as_u64().unwrap(), c["last"].as_u64().unwrap());
    assert_eq!(n, last - first + 1, "{topic}: {rec}");
    assert_eq!(c["lost"], 0, "{topic}: {rec}");
    assert_eq!(c["restarts"], 0, "{topic}: {rec}");
    if let Some(e) = expect {
        assert_eq!((first, n), (1, e), "{topic}: {rec}");
    }
    assert_eq!(rows(&out.join(csv)), n, "{csv}");
    assert_eq!(
        mcap_counts(&out.join("run.mcap"))[mcap_topic],
        n,
        "{mcap_topic}"
    );
}

/// `sprout record` (no `--scenario`) started before three hand-started
/// lockstep processes of `scenario` cut to `duration`; returns its output
/// directory after checking it stopped at the final state.
fn record_lockstep(
    tag: &str,
    scenario: &str,
    duration: f64,
) -> (crate::support::TempDir, std::path::PathBuf, String) {
    let dir = tmp(tag);
    // A growth planner's budget raised, so a loaded machine still plans.
    let sc = edit_scenario(&dir, "short.toml", scenario, |s| {
        s.duration = duration;
        s.planner.time_budget_ms = 2000.0;
    });
    let inst = instance(tag);
    let out = dir.join("rec");
    let mut recorder = spawn_sprout(
        "record",
        &dir,
        &[
            "record",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
        ],
    );
    wait_stderr(&recorder, "recording instance", Duration::from_secs(20));
    run_lockstep_roles(&inst, &sc, &dir);
    let st = recorder.wait(Duration::from_secs(20));
    assert!(st.is_some_and(|s| s.success()), "recorder\n{}", logs(&dir));
    assert_eq!(
        json(&out.join("record.json"))["stopped"],
        "the plant's final state"
    );
    let log = recorder.stderr_text();
    assert!(log.contains(&format!("sprout[{inst}]")), "{log}");
    (dir, out, log)
}

/// `sprout record` on hand-started lockstep processes: stops at the final
/// state with every message, by sequence number.
#[test]
fn record_hand_started_lockstep_run_loses_nothing() {
    let (_dir, out, log) = record_lockstep("rec", "tracking", 3.0);
    // 3 s at Ts = 0.1 s: 31 states, 30 inputs, 30 windows.
    assert_complete(&out, "states", "states.csv", "/plant/state", Some(31));
    assert_complete(&out, "inputs", "inputs.csv", "/controller/input", Some(30));
    assert_complete(
        &out,
        "windows",
        "windows.csv",
        "/reference/window",
        Some(30),
    );
    assert_complete(&out, "plans", "plans.csv", "/controller/plan", Some(30));
    assert!(log.contains("recorded 31 states (0 lost)"), "{log}");
}

/// A two-section robot recorded without `--scenario`: the CSV columns
/// follow the section count the messages carry (every q and u entry kept),
/// and the reference's growth plans are recorded, the first one found.
#[test]
fn record_of_a_two_section_robot_keeps_every_entry() {
    let (_dir, out, log) = record_lockstep("rec2", "two-section-around", 2.0);
    assert_complete(&out, "states", "states.csv", "/plant/state", Some(21));
    assert_complete(&out, "inputs", "inputs.csv", "/controller/input", Some(20));
    assert_complete(
        &out,
        "growth_plans",
        "growth_plans.csv",
        "/reference/growth_plan",
        None,
    );
    let growth = std::fs::read_to_string(out.join("growth_plans.csv")).unwrap();
    let first: Vec<_> = growth.lines().nth(1).unwrap().split(',').collect();
    assert_eq!((first[0], first[4]), ("1", "found"), "{growth}");
    assert!(log.contains(" growth plans (0 lost)"), "{log}");
    let text = std::fs::read_to_string(out.join("states.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<_> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        &header[3..8],
        ["s", "theta", "phi", "theta_2", "phi_2"],
        "{header:?}"
    );
    let last: Vec<_> = lines.last().unwrap().split(',').collect();
    assert_eq!(last.len(), header.len());
    // By t = 2 s the distal section has bent (θ_2 ≠ 0).
    let theta2: f64 = last[6].parse().unwrap();
    assert!(theta2.abs() > 1e-3, "θ_2 = {theta2}");
    let inputs = std::fs::read_to_string(out.join("inputs.csv")).unwrap();
    assert!(
        inputs
            .lines()
            .next()
            .unwrap()
            .contains(",u_s,u_theta,u_phi,u_theta_2,u_phi_2,"),
        "{inputs}"
    );
}

/// A realtime system (plant at 1 kHz): the recorder attaches, is stopped
/// by SIGINT (Ctrl-C), exits 0 and leaves complete files.
#[test]
fn record_stops_cleanly_on_ctrl_c() {
    let dir = tmp("record-sigint");
    let sc = edit_scenario(&dir, "long.toml", "tracking", |s| s.duration = 60.0);
    let inst = instance("recint");
    let out = dir.join("rec");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let recorder = spawn_sprout(
        "record",
        &dir,
        &[
            "record",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
        ],
    );
    wait_stderr(&recorder, "recording instance", Duration::from_secs(20));
    let _p = start(&PLANT, &inst, &sc, &[]);
    let _r = start(&REFERENCE, &inst, &sc, &[]);
    let _c = start(&CONTROLLER, &inst, &sc, &[]);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap()
            && s.input_seq > 5
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no inputs applied\n{}",
            logs(&dir)
        );
    }
    recorder.signal(libc::SIGINT);
    let o = recorder.output(Duration::from_secs(20));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        json(&out.join("record.json"))["stopped"],
        "interrupted (SIGINT/SIGTERM)"
    );
    for (topic, csv, mcap) in [
        ("states", "states.csv", "/plant/state"),
        ("inputs", "inputs.csv", "/controller/input"),
        ("windows", "windows.csv", "/reference/window"),
        ("plans", "plans.csv", "/controller/plan"),
    ] {
        assert_complete(&out, topic, csv, mcap, None);
    }
}

/// `sprout echo` prints JSON lines of a running system and detaches; the
/// system does not notice beyond a peer line.
#[test]
fn echo_prints_json_lines() {
    let dir = tmp("echo");
    let sc = edit_scenario(&dir, "long.toml", "tracking", |s| s.duration = 60.0);
    let inst = instance("echo");
    let plant = start(&PLANT, &inst, &sc, &[]);
    let _r = start(&REFERENCE, &inst, &sc, &[]);
    let _c = start(&CONTROLLER, &inst, &sc, &[]);
    for (topic, key) in [
        ("state", "flag_names"),
        ("input", "solve_us"),
        ("reference", "points"),
        ("plan", "tips"),
    ] {
        let o = run(
            &dir,
            &["echo", topic, "--instance", &inst, "--count", "3"],
            Duration::from_secs(30),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        let msgs: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(msgs.len(), 3, "{text}");
        assert!(msgs.iter().all(|m| m.get(key).is_some()), "{text}");
        let seqs: Vec<u64> = msgs.iter().map(|m| m["seq"].as_u64().unwrap()).collect();
        assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    }
    let o = run(
        &dir,
        &["echo", "bogus", "--instance", &inst],
        Duration::from_secs(10),
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown topic `bogus`"));
    // The plant kept running meanwhile and saw the listeners come.
    let log = plant.kill_and_stderr();
    assert!(!log.contains("watchdog: no fresh input"), "{log}");
}

/// A realtime `two-section-around` (planner on): `sprout monitor` shows the
/// planner's status and the age of its plan, and `sprout echo growth_plan`
/// prints the newest attempt (history: it was made before they attached).
#[test]
fn monitor_and_echo_show_the_growth_plan() {
    let dir = tmp("monitor-growth");
    let sc = edit_scenario(&dir, "long.toml", "two-section-around", |s| {
        s.duration = 60.0;
        s.planner.time_budget_ms = 2000.0;
    });
    let inst = instance("mong");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let _p = start(&PLANT, &inst, &sc, &[]);
    let _r = start(&REFERENCE, &inst, &sc, &[]);
    let _c = start(&CONTROLLER, &inst, &sc, &[]);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap()
            && s.input_seq > 3
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no inputs
{}",
            logs(&dir)
        );
    }
    let snap = monitor_snapshot(&dir, &inst, "1.0", "snap.txt");
    let line = snap
        .lines()
        .find(|l| l.contains("growth planner"))
        .unwrap_or_else(|| {
            panic!(
                "no planner line:
{snap}"
            )
        });
    assert!(
        line.contains("growth planner found  plan age "),
        "{line}
{snap}"
    );
    let row = snap
        .lines()
        .find(|l| {
            l.trim_start_matches('│')
                .trim_start()
                .starts_with("growth plan ")
        })
        .unwrap_or_else(|| {
            panic!(
                "no growth plan row:
{snap}"
            )
        });
    assert!(
        !row.contains("never"),
        "{row}
{snap}"
    );
    let o = run(
        &dir,
        &["echo", "growth_plan", "--instance", &inst, "--count", "1"],
        Duration::from_secs(30),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let m: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert_eq!(m["status"], "found", "{m}");
    assert!(m["tips"].as_array().unwrap().len() >= 2, "{m}");
}

/// `sprout monitor --snapshot` on a live system shows every topic; after
/// the controller is killed a new snapshot shows the watchdog episode.
#[test]
fn monitor_snapshot_shows_rates_and_the_watchdog_episode() {
    let dir = tmp("monitor");
    let sc = edit_scenario(&dir, "long.toml", "tracking", |s| s.duration = 60.0);
    let inst = instance("mon");
    let link = Link::open("tester", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let _p = start(&PLANT, &inst, &sc, &[]);
    let _r = start(&REFERENCE, &inst, &sc, &[]);
    let mut controller = start(&CONTROLLER, &inst, &sc, &[]);
    let wait_state = |what: &str, pred: &dyn Fn(&PlantState) -> bool| {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap()
                && pred(&s)
            {
                return;
            }
            assert!(Instant::now() < deadline, "no {what}\n{}", logs(&dir));
        }
    };
    wait_state("inputs", &|s| s.input_seq > 3);
    let snap = |name: &str| monitor_snapshot(&dir, &inst, "1.5", name);
    let live = snap("live.txt");
    for topic in ["state", "input", "reference"] {
        let row = live
            .lines()
            .find(|l| l.trim_start_matches('│').trim_start().starts_with(topic))
            .unwrap_or_else(|| panic!("no {topic} row:\n{live}"));
        assert!(
            row.contains(" Hz") && !row.contains("never"),
            "{row}\n{live}"
        );
    }
    assert!(
        live.contains("controller status ") && !live.contains("controller status –"),
        "{live}"
    );
    controller.kill();
    wait_state("the safe input", &|s| s.has(PlantFlags::STALE_INPUT));
    let safe = snap("safe.txt");
    assert!(safe.contains("watchdog: safe input u = 0"), "{safe}");
    assert!(safe.contains("SAFE_INPUT | STALE_INPUT"), "{safe}");
}

/// `sprout monitor --snapshot SECONDS` of `inst` into `dir/name`, asserting
/// exit 0: the snapshot's text.
fn monitor_snapshot(dir: &Path, inst: &str, seconds: &str, name: &str) -> String {
    let path = dir.join(name);
    let o = run(
        dir,
        &[
            "monitor",
            "--instance",
            inst,
            "--snapshot",
            seconds,
            "--snapshot-out",
            path.to_str().unwrap(),
        ],
        Duration::from_secs(30),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read_to_string(path).unwrap()
}
