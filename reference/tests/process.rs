//! `sprout-reference` refuses a command line it cannot run with exit 2 and a
//! message naming the problem, before touching iceoryx2.

use std::process::Command;

#[test]
fn sprout_reference_refuses_a_bad_instance() {
    let out = Command::new(env!("CARGO_BIN_EXE_sprout-reference"))
        .args(["--instance", "x y", "--scenario", "tracking"])
        .output()
        .expect("run sprout-reference");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--instance") && err.contains("x y"), "{err}");
}
