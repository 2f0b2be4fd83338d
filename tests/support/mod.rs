//! Helpers shared by the multi-process tests: children are killed and
//! reaped on every path, every wait is bounded.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const SPROUT: &str = env!("CARGO_BIN_EXE_sprout");

/// A process binary of another workspace crate (`sprout-plant`, …): cargo
/// builds it next to `sprout` when the whole workspace is tested.
pub fn bin(name: &str) -> String {
    let p = std::path::Path::new(env!("CARGO_BIN_EXE_sprout")).with_file_name(name);
    assert!(
        p.exists(),
        "{} is not built: it belongs to another crate of the workspace; run `cargo test --release --workspace`",
        p.display()
    );
    p.to_string_lossy().into_owned()
}

/// A child process killed and reaped when dropped.
pub struct Guard(pub Option<Child>);

impl Guard {
    pub fn spawn(cmd: &mut Command) -> Self {
        Guard(Some(
            cmd.stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("spawn"),
        ))
    }

    /// Wait for exit up to `timeout`; panics (after killing) on timeout.
    pub fn wait(mut self, timeout: Duration) -> Output {
        let deadline = Instant::now() + timeout;
        let mut child = self.0.take().expect("child");
        loop {
            if child.try_wait().expect("try_wait").is_some() {
                return child.wait_with_output().expect("output");
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let out = child.wait_with_output().expect("output");
                panic!(
                    "timed out after {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sprout-live-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn run_ok(args: &[&str], timeout: Duration) -> Output {
    let out = Guard::spawn(Command::new(SPROUT).args(args)).wait(timeout);
    assert!(
        out.status.success(),
        "sprout {args:?} failed: {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary parses")
}
