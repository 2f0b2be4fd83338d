//! The plant's binaries refuse a command line they cannot run with exit 2
//! and a message naming the problem, before touching iceoryx2.

use std::process::Command;

fn refused(bin: &str, args: &[&str], expect: &str) {
    let out = Command::new(bin)
        .args(args)
        .output()
        .expect("run the binary");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{bin} {args:?}: {err}");
    assert!(
        err.contains(expect),
        "{bin} {args:?}: `{err}` lacks `{expect}`"
    );
}

#[test]
fn sprout_plant_refuses_a_bad_instance_or_scenario() {
    let plant = env!("CARGO_BIN_EXE_sprout-plant");
    refused(
        plant,
        &["--instance", "a/b", "--scenario", "tracking"],
        "--instance",
    );
    refused(
        plant,
        &["--scenario", "no-such-scenario"],
        "no-such-scenario",
    );
    refused(
        plant,
        &["--scenario", "tracking", "--mode", "realtime"],
        "--clock",
    );
}

#[test]
fn sprout_bridge_refuses_a_bad_instance() {
    let bridge = env!("CARGO_BIN_EXE_sprout-bridge");
    refused(
        bridge,
        &[
            "--instance",
            "a b",
            "--scenario",
            "tracking",
            "--tcp",
            "127.0.0.1:9",
        ],
        "--instance",
    );
}
