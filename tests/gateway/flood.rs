//! The flood's cost to the plant's tick, as figures (ignored: a timed
//! tail is a benchmark's business, and the run takes a minute):
//! `cargo test --release --test gateway flood -- --ignored --nocapture`.

use crate::Net;
use crate::split_run::{Run, Setup, goal_run_with};
use crate::support::{GOAL_SCENARIO, tmp};
use crate::write_certs;

/// One split run of 12 s (the goal scenario without its stop at the goal)
/// with the given rogue; prints the plant's tick period p50/p99 and the
/// states the recorder missed.
fn measure(label: &str, tag: &str, setup: Setup) -> Run {
    let scenario = GOAL_SCENARIO
        .replace("duration = 30.0", "duration = 12.0")
        .replace("stop_at_goal = true", "stop_at_goal = false");
    let setup = Setup {
        scenario: Some(&scenario),
        ..setup
    };
    let (run, _d) = goal_run_with(tag, true, setup);
    let (p50, p99, missed) = run.tick_figures();
    let rogue = run
        .exits
        .iter()
        .find(|e| e.0 == "rogue")
        .map(|e| e.2.lines().last().unwrap_or("").to_string())
        .unwrap_or_default();
    let mut applied: Vec<u64> = run.states.iter().map(|s| s.input_seq).collect();
    applied.dedup();
    let forged = run
        .states
        .iter()
        .filter(|s| s.input_seq >= 1_000_000)
        .count();
    eprintln!(
        "{label}: plant tick p50 {p50:.3} ms, p99 {p99:.3} ms, {missed} states missed, \
         {} inputs applied, {forged} states under a forged input; rogue: {rogue}",
        applied.len()
    );
    run
}

#[test]
#[ignore = "figures, not a pass/fail test: run with --ignored --nocapture"]
fn flood_tick_figures() {
    let certs_dir = tmp("gw-flood-certs");
    let certs = certs_dir.join("certs");
    write_certs(&certs);
    for (sched, plant_args) in [("", &[][..]), (" plant --fifo 80", &["--fifo", "80"][..])] {
        let quiet = Setup {
            plant_args,
            ..Setup::default()
        };
        let plain = Setup {
            rogue_s: Some(10.0),
            plant_args,
            ..Setup::default()
        };
        let tls = Setup {
            rogue_s: Some(10.0),
            net: Some(Net::Tls(&certs)),
            rogue_cert: Some("viewer"),
            plant_args,
            ..Setup::default()
        };
        measure(&format!("quiet{sched}"), "gw-flood-quiet", quiet);
        measure(&format!("flood, plain TCP{sched}"), "gw-flood-plain", plain);
        measure(&format!("flood, TLS viewer{sched}"), "gw-flood-tls", tls);
    }
}
