//! Shared helpers of the bridge tests: child guards, a short goal scenario,
//! and a recorder of PlantState over iceoryx2.
#![allow(dead_code)]

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use sprout_ipc::link::Link;
use sprout_ipc::msg::{Instance, PlantFlags, PlantState};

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

pub static REFERENCE: std::sync::LazyLock<String> =
    std::sync::LazyLock::new(|| bin("sprout-reference"));
pub static CONTROLLER: std::sync::LazyLock<String> =
    std::sync::LazyLock::new(|| bin("sprout-controller"));
pub static BRIDGE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| bin("sprout-bridge"));

/// The goal of [`SCENARIO`].
pub const GOAL: [f64; 3] = [0.25, 0.15, 0.75];
pub const GOAL_TOLERANCE: f64 = 0.02;

/// A point goal reached in ≈ 4 s from s = 0.4 (`sprout sim`: 41 steps).
pub const SCENARIO: &str = r#"
name = "bridge-goal"
description = "short point goal for the bridge tests"
ts = 0.1
duration = 30.0
stop_at_goal = true
goal_tolerance = 0.02
initial = { s = 0.4, theta = 0.0, phi = 0.0 }

[reference]
kind = "goal"
position = [0.25, 0.15, 0.75]

[controller]
horizon = 10
weights = { q = [10.0, 10.0, 10.0, 0.0, 0.0, 0.0], r = [0.1, 0.1, 0.1] }
"#;

/// A child process killed and reaped when dropped; its stderr goes to a
/// file (no pipe to fill up).
pub struct Guard {
    child: Option<Child>,
    pub name: String,
    pub stderr: PathBuf,
}

impl Guard {
    pub fn spawn(name: &str, cmd: &mut Command, dir: &Path) -> Self {
        let stderr = dir.join(format!("{name}.stderr"));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&stderr).expect("stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        Guard {
            child: Some(child),
            name: name.into(),
            stderr,
        }
    }

    /// Exit status within `timeout`, or `None` (then killed and reaped).
    pub fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut()?;
        loop {
            if let Ok(Some(st)) = child.try_wait() {
                self.child = None;
                return Some(st);
            }
            if Instant::now() > deadline {
                // A Python plant prints its stack on SIGUSR1 (faulthandler):
                // say where a hung child hangs before killing it.
                if self.name.starts_with("python") {
                    unsafe {
                        libc::kill(child.id() as i32, libc::SIGUSR1);
                    }
                    std::thread::sleep(Duration::from_millis(300));
                }
                let _ = child.kill();
                let _ = child.wait();
                self.child = None;
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sprout-bridge-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn write_scenario(dir: &Path) -> PathBuf {
    let p = dir.join("bridge-goal.toml");
    std::fs::write(&p, SCENARIO).unwrap();
    p
}

pub fn instance(tag: &str) -> String {
    format!("tb-{}-{tag}", std::process::id())
}

/// The realtime flags every process of a run takes.
pub fn process_args(instance: &str, scenario: &Path) -> Vec<String> {
    [
        "--instance",
        instance,
        "--scenario",
        scenario.to_str().unwrap(),
        "--clock",
        "realtime",
        "--peer-timeout",
        "10",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// What one run produced.
pub struct Recording {
    pub states: Vec<PlantState>,
    /// Exit status per process, in start order (`None`: had to be killed).
    pub exits: Vec<(String, Option<ExitStatus>, String)>,
}

impl Recording {
    pub fn last(&self) -> &PlantState {
        self.states.last().expect("no state recorded")
    }

    pub fn report(&self) -> String {
        let mut s = String::new();
        for (name, st, err) in &self.exits {
            s += &format!("--- {name}: {st:?}\n{err}\n");
        }
        if let Some(l) = self.states.last() {
            s += &format!("last state: {l:?}\n");
        }
        s += &format!("{} states\n", self.states.len());
        s
    }

    pub fn stderr_of(&self, name: &str) -> &str {
        self.exits
            .iter()
            .find(|(n, _, _)| n == name)
            .map_or("", |(_, _, e)| e.as_str())
    }

    /// Every process exited 0, the last state is FINAL, fresh, and within
    /// the goal tolerance before the duration ran out.
    pub fn assert_goal_reached(&self) {
        let r = self.report();
        for (name, st, _) in &self.exits {
            assert!(
                st.is_some_and(|s| s.success()),
                "{name} did not exit 0\n{r}"
            );
        }
        let last = self.last();
        assert!(last.has(PlantFlags::FINAL), "no FINAL state\n{r}");
        assert!(!last.has(PlantFlags::DEVICE_STALE), "{r}");
        let e = ((last.p[0] - GOAL[0]).powi(2)
            + (last.p[1] - GOAL[1]).powi(2)
            + (last.p[2] - GOAL[2]).powi(2))
        .sqrt();
        assert!(
            e < GOAL_TOLERANCE,
            "tip error {e} at t = {}\n{r}",
            last.sim_time
        );
        assert!(
            last.sim_time < 25.0,
            "goal reached only at {}\n{r}",
            last.sim_time
        );
        for s in &self.states {
            assert_eq!(
                s.flags & !PlantFlags::KNOWN.bits(),
                0,
                "unknown flag bits {s:?}"
            );
            assert!(s.q.iter().chain(s.p.iter()).all(|v| v.is_finite()), "{s:?}");
        }
    }
}

/// Start `plant` (the plant role, already configured), the reference and
/// the controller on `instance`, record every PlantState until FINAL (at
/// most `limit`), then reap everything.
pub fn run_scenario(
    dir: &Path,
    instance: &str,
    scenario: &Path,
    plant_name: &str,
    plant: &mut Command,
    limit: Duration,
) -> Recording {
    let inst = Instance::new(instance).unwrap();
    let link = Link::open("recorder", &inst).expect("recorder link");
    let sub = link
        .subscriber_with_buffer::<PlantState>(256)
        .expect("state subscriber");
    let args = process_args(instance, scenario);
    let mut children = vec![Guard::spawn(plant_name, plant, dir)];
    children.push(Guard::spawn(
        "reference",
        Command::new(&*REFERENCE).args(&args),
        dir,
    ));
    children.push(Guard::spawn(
        "controller",
        Command::new(&*CONTROLLER).args(&args),
        dir,
    ));
    let deadline = Instant::now() + limit;
    let mut states: Vec<PlantState> = Vec::new();
    while Instant::now() < deadline {
        let Some(s) = sub.wait_next(Duration::from_millis(50)).expect("receive") else {
            continue;
        };
        if states.last().is_none_or(|l| s.seq > l.seq) {
            states.push(s);
        }
        if s.has(PlantFlags::FINAL) {
            break;
        }
    }
    let mut exits = Vec::new();
    for mut c in children {
        let st = c.wait(Duration::from_secs(15));
        exits.push((c.name.clone(), st, c.stderr_text()));
    }
    Recording { states, exits }
}
