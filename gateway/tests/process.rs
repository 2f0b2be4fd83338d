//! `sprout-gateway` refuses a command line it cannot run with exit 2 and a
//! message naming the problem, before it opens zenoh or iceoryx2. (Being an
//! integration test of this crate, it also makes `cargo test --workspace`
//! build the binary that the root package's gateway tests start.)

use std::process::Command;

fn refused(args: &[&str], expect: &str) {
    let out = Command::new(env!("CARGO_BIN_EXE_sprout-gateway"))
        .args(args)
        .output()
        .expect("run sprout-gateway");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(expect), "{args:?}: `{err}` lacks `{expect}`");
}

#[test]
fn sprout_gateway_refuses_a_bad_instance_or_a_missing_age_rule() {
    refused(
        &[
            "--instance",
            "a/b",
            "--listen",
            "tcp/127.0.0.1:1",
            "--max-input-age",
            "0.3",
        ],
        "instance",
    );
    refused(
        &["--instance", "gw-cli", "--listen", "tcp/127.0.0.1:1"],
        "--max-input-age",
    );
    refused(
        &[
            "--instance",
            "gw-cli",
            "--listen",
            "tcp/127.0.0.1:1",
            "--max-input-age=0",
        ],
        "> 0 s",
    );
}
