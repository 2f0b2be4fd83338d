//! `sprout bench latency` end to end with few samples and a short live run:
//! every section of latency.json is present with finite numbers and the PNG
//! exists. No timing assertions (shared, noisy machine).

use std::time::Duration;

use crate::support::{run, tmp};

fn finite(v: &serde_json::Value, what: &str) {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite() && x >= 0.0, "{what} = {x}");
}

fn check_dist(d: &serde_json::Value, what: &str) {
    for key in ["p50", "p90", "p99", "p99_9", "max", "mean"] {
        finite(&d[key], &format!("{what}.{key}"));
    }
    let count = d["count"].as_u64().unwrap_or(0);
    assert!(count > 0, "{what}: no samples");
    let p = |k: &str| d[k].as_f64().unwrap();
    assert!(p("p50") <= p("p90") && p("p90") <= p("p99") && p("p99") <= p("p99_9"));
    assert!(p("p99_9") <= p("max"), "{what}: p99.9 > max");
}

#[test]
fn bench_latency_writes_every_section() {
    let out = tmp("bench");
    let out_s = out.to_str().unwrap();
    let output = run(
        &out,
        &[
            "bench",
            "latency",
            "--samples",
            "500",
            "--live-seconds",
            "3",
            "--out",
            out_s,
        ],
        Duration::from_secs(120),
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "failed: {}\nstdout:\n{stdout}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("p99.9"), "no table:\n{stdout}");

    let text = std::fs::read_to_string(out.join("latency.json")).expect("latency.json");
    let j: serde_json::Value = serde_json::from_str(&text).expect("latency.json parses");
    for key in ["nproc", "cpu_model", "kernel"] {
        assert!(!j["machine"][key].is_null(), "machine.{key} missing");
    }
    let raw = j["raw"].as_array().expect("raw");
    assert_eq!(raw.len(), 12, "3 messages × 2 transports × 2 wake modes");
    for transport in ["iceoryx2", "unix socket"] {
        for wake in ["busy-poll", "event-woken"] {
            for msg in ["PlantState", "ControlInput", "ReferenceWindow"] {
                let e = raw
                    .iter()
                    .find(|e| {
                        e["transport"] == transport && e["wake"] == wake && e["message"] == msg
                    })
                    .unwrap_or_else(|| panic!("no raw entry {transport} {wake} {msg}"));
                check_dist(&e["latency_us"], &format!("{transport} {wake} {msg}"));
                assert_eq!(
                    e["latency_us"]["count"].as_u64().unwrap() + e["lost"].as_u64().unwrap(),
                    500
                );
            }
        }
    }
    let speedups = j["p50_speedup_vs_uds"].as_array().expect("speed-ups");
    assert_eq!(speedups.len(), 6);
    for s in speedups {
        finite(&s["ratio"], "speed-up ratio");
    }
    let live = j["live"].as_array().expect("live runs");
    assert_eq!(live.len(), 2, "one default and one pinned live run");
    assert_eq!(live[0]["setup"], "default");
    assert_eq!(live[1]["setup"], "pinned");
    for (live, key) in live.iter().flat_map(|l| {
        [
            "state_to_controller",
            "controller_compute",
            "controller_to_plant",
            "full_loop",
            "loop_overhead",
            "plant_tick_jitter",
            "controller_period_jitter",
            "controller_sample_jitter",
        ]
        .map(|k| (l, k))
    }) {
        check_dist(&live[key], &format!("live.{key}"));
    }
    assert_eq!(
        j["targets"].as_array().expect("targets").len(),
        7,
        "3 raw targets + 2 live targets per setup"
    );
    let png = std::fs::metadata(out.join("latency.png")).expect("latency.png");
    assert!(png.len() > 10_000, "latency.png is {} bytes", png.len());
}
