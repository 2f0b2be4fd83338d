//! Configurations the gateway refuses, and the gateway rows of
//! `sprout bench latency`.

use std::process::Command;
use std::time::Duration;

use sprout_ipc::link::DOMAIN_ENV;

use crate::GATEWAY;
use crate::support::{self, Guard, instance, tmp};

#[test]
fn gateway_refuses_bad_configurations_with_exit_2() {
    let dir = tmp("gw-cli");
    let inst = instance("gw-cli");
    for (args, says) in [
        (vec!["--instance", &inst, "--export", "state"], "--connect"),
        (
            vec![
                "--instance",
                &inst,
                "--listen",
                "tcp/127.0.0.1:1",
                "--max-input-age",
                "0.3",
            ],
            "nothing to forward",
        ),
        (
            vec![
                "--instance",
                &inst,
                "--listen",
                "tcp/127.0.0.1:1",
                "--export",
                "input",
                "--import",
                "input",
                "--max-input-age",
                "0.3",
            ],
            "both exported and imported",
        ),
        (
            vec![
                "--instance",
                &inst,
                "--listen",
                "tcp/127.0.0.1:1",
                "--export",
                "input",
            ],
            "--max-input-age",
        ),
        (
            vec![
                "--instance",
                "a/b",
                "--listen",
                "tcp/127.0.0.1:1",
                "--export",
                "state",
                "--max-input-age",
                "0.3",
            ],
            "invalid instance name",
        ),
        (
            vec![
                "--instance",
                &inst,
                "--listen",
                "udp/127.0.0.1:1",
                "--export",
                "state",
                "--max-input-age",
                "0.3",
            ],
            "TCP and TLS only",
        ),
    ] {
        let out = Guard::spawn(
            "gateway",
            Command::new(&*GATEWAY).env_remove(DOMAIN_ENV).args(&args),
            &dir,
        )
        .output(Duration::from_secs(20));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    // A domain that cannot name iceoryx2 files.
    let out = Guard::spawn(
        "gateway",
        Command::new(&*GATEWAY).env(DOMAIN_ENV, "a/b").args([
            "--instance",
            &inst,
            "--listen",
            "tcp/127.0.0.1:1",
            "--export",
            "state",
            "--max-input-age",
            "0.3",
        ]),
        &dir,
    )
    .output(Duration::from_secs(20));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("invalid domain name"), "{err}");
}

#[test]
fn bench_latency_has_the_gateway_rows() {
    let dir = tmp("gw-bench");
    let out = dir.join("out");
    let o = support::run_ok(
        &dir,
        &[
            "bench",
            "latency",
            "--samples",
            "300",
            "--live-seconds",
            "0",
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(300),
    );
    let text = String::from_utf8_lossy(&o.stdout);
    for setup in ["TCP", "mutual TLS"] {
        assert!(
            text.contains(&format!(
                "gateway pair (zenoh, {setup} on 127.0.0.1): loop state → input"
            )),
            "{text}"
        );
    }
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("latency.json")).unwrap()).unwrap();
    let g = j["gateway"].as_array().expect("gateway section");
    assert_eq!(g.len(), 3, "local and through the pair, TCP and TLS");
    for e in g {
        for key in ["one_way_us", "loop_us"] {
            let d = &e[key];
            assert_eq!(d["count"].as_u64(), Some(300), "{e}");
            let p = |k: &str| d[k].as_f64().unwrap();
            assert!(
                p("p50") > 0.0 && p("p50") <= p("p99") && p("p99") <= p("max"),
                "{e}"
            );
        }
        // The loop contains the one-way trip.
        assert!(
            e["loop_us"]["p50"].as_f64() >= e["one_way_us"]["p50"].as_f64(),
            "{e}"
        );
    }
}
