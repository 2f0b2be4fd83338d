//! One hour of robot time through the three processes. Its own test binary,
//! so its CPU load never overlaps the realtime fault tests (cargo runs test
//! binaries one after another).

#[path = "../support/mod.rs"]
mod support;

use std::time::Duration;

use support::{edit_scenario, instance, run_lockstep_ok, summary, tmp};

/// One hour of robot time in lockstep (36,000 steps): resident memory flat,
/// no NaN.
#[test]
fn soak_one_hour_lockstep_memory_flat() {
    let dir = tmp("soak");
    let path = edit_scenario(&dir, "soak.toml", "point-stabilization", |s| {
        s.duration = 3600.0
    });
    let out = dir.join("out");
    let inst = instance("soak");
    run_lockstep_ok(&dir, &path, &inst, &out, Duration::from_secs(600));
    let s = summary(&out);
    assert_eq!(s["steps"], 36000);
    assert_eq!(s["states_lost"], 0);
    assert!(s["tip_rmse_m"].as_f64().unwrap().is_finite());
    assert!(s["max_bound_violation"].as_f64().unwrap() <= 1e-6);
    for m in s["resident_memory"].as_array().unwrap() {
        let (a, b) = (
            m["start_kib"].as_u64().unwrap(),
            m["end_kib"].as_u64().unwrap(),
        );
        println!("{}: RSS {a} KiB at 10 %, {b} KiB at 99 %", m["process"]);
        assert!(
            b <= a + 1024,
            "{}: RSS grew from {a} to {b} KiB",
            m["process"]
        );
    }
}
