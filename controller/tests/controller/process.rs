//! `sprout-controller` refuses a command line it cannot run with exit 2 and
//! a message naming the problem, before touching iceoryx2.

use std::process::Command;

fn refused(args: &[&str], expect: &str) {
    let out = Command::new(env!("CARGO_BIN_EXE_sprout-controller"))
        .args(args)
        .output()
        .expect("run sprout-controller");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(expect), "{args:?}: `{err}` lacks `{expect}`");
}

#[test]
fn sprout_controller_refuses_a_bad_instance_or_mode() {
    refused(
        &["--instance", "a/b", "--scenario", "tracking"],
        "--instance",
    );
    // `--mode` is the solve mode; a clock value is not one.
    refused(&["--scenario", "tracking", "--mode", "lockstep"], "--clock");
    refused(&["--scenario", "tracking", "--horizon", "0"], "horizon");
}
