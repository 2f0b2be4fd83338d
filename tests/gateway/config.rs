//! Configurations the gateway refuses, and the gateway rows of
//! `sprout bench latency`.

use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::link::DOMAIN_ENV;

use crate::support::{self, Guard, instance, logs, tmp};
use crate::{GATEWAY, domain_b, free_port, wait_for_log};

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

/// States published at 10 kHz on machine B's side cross the pair into A
/// through an import limited to 200/s: A's processes see at most the limit
/// (plus the burst), the newest still arrives, and gateway A logs the
/// episode once.
#[test]
fn an_imported_topic_is_rate_limited() {
    use sprout_ipc::link::Link;
    use sprout_ipc::msg::{Instance, PlantState};

    let dir = tmp("gw-rate");
    let inst = instance("gw-rate");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let link = Link::open("ratecount", &Instance::new(&inst).unwrap()).unwrap();
    let sub = link.subscriber_with_buffer::<PlantState>(64).unwrap();
    let a = Guard::spawn(
        "gateway-a",
        Command::new(&*GATEWAY).env_remove(DOMAIN_ENV).args([
            "--instance",
            &inst,
            "--listen",
            &endpoint,
            "--import",
            "state",
            "--max-input-age",
            "0.3",
            "--rate-limit",
            "200",
        ]),
        &dir,
    );
    wait_for_log(&a, "listening on", 1, Duration::from_secs(20));
    let b = Guard::spawn(
        "gateway-b",
        Command::new(&*GATEWAY)
            .env(DOMAIN_ENV, domain_b(&inst))
            .args(["--instance", &inst, "--connect", &endpoint])
            .args(["--export", "state", "--max-input-age", "0.3"]),
        &dir,
    );
    wait_for_log(&a, "link up", 1, Duration::from_secs(20));
    wait_for_log(&b, "link up", 1, Duration::from_secs(20));
    // 20,000 states 100 µs apart: 2 s at 10 kHz.
    let mut peer = Guard::spawn(
        "bench-peer",
        Command::new(support::SPROUT)
            .env(DOMAIN_ENV, domain_b(&inst))
            .args(["bench-peer", "--transport", "iceoryx2", "--msg", "state"])
            .args([
                "--count",
                "20000",
                "--interval-us",
                "100",
                "--instance",
                &inst,
            ]),
        &dir,
    );
    let (mut received, mut first, mut last_seq) = (0u64, None, 0u64);
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut peer_done_at = None;
    while Instant::now() < deadline {
        while let Some(s) = sub.next().unwrap() {
            received += 1;
            first.get_or_insert_with(Instant::now);
            last_seq = last_seq.max(s.seq);
        }
        if peer_done_at.is_none() && peer.exited().is_some() {
            peer_done_at = Some(Instant::now());
        }
        if peer_done_at.is_some_and(|t| t.elapsed() > Duration::from_millis(500)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let span = first.expect("no state crossed").elapsed().as_secs_f64();
    let r = format!(
        "{received} states in {span:.2} s, last seq {last_seq}\n{}",
        logs(&dir)
    );
    // At most the limit over the span, plus the burst and a period of slack.
    // No floor: how many fewer depends on the machine's load, a figure for
    // a benchmark, not a test.
    assert!(received as f64 <= 200.0 * span + 10.0, "{r}");
    // The newest is still the one forwarded: the last state sent arrived.
    assert!(last_seq >= 19_990, "{r}");
    let text = a.stderr_text();
    assert_eq!(
        text.matches("more than 200 samples/s (the rate limit)")
            .count(),
        1,
        "{text}"
    );
    eprintln!("rate limit 200/s: {r}");
}
