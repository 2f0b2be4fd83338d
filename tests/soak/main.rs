//! One hour of robot time through the three processes. Its own test binary,
//! so its CPU load never overlaps the realtime fault tests (cargo runs test
//! binaries one after another).

#[path = "../support/mod.rs"]
mod support;

use std::time::Duration;

use support::{edit_scenario, instance, run_lockstep_ok, summary, tmp};

/// One hour of robot time in lockstep (36,000 steps): no NaN, and each
/// process's private memory flat. The whole resident set also counts the
/// iceoryx2 pools' shared pages, which the kernel maps as chunks are first
/// used; they are bounded by the pools and printed, not compared.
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
    let memory = s["resident_memory"].as_array().unwrap();
    assert_eq!(memory.len(), 3, "one entry per process: {memory:?}");
    for m in memory {
        let kib = |key: &str| m[key].as_u64().unwrap_or_else(|| panic!("{key} in {m}"));
        let (a, b) = (kib("anon_start_kib"), kib("anon_end_kib"));
        println!(
            "{}: RSS {} → {} KiB (private {a} → {b}, shared {} → {}) from 10 % to 99 %",
            m["process"],
            kib("start_kib"),
            kib("end_kib"),
            kib("shmem_start_kib"),
            kib("shmem_end_kib"),
        );
        assert!(
            b <= a + 1024,
            "{}: private memory grew from {a} to {b} KiB",
            m["process"]
        );
    }
}
