//! The bridge and gateway tests' short goal run: the scenario, the
//! realtime flags of its processes, and a recorder of `PlantState`.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

use sprout_ipc::link::Link;
use sprout_ipc::msg::{Instance, PlantFlags, PlantState};

use super::{CONTROLLER, Guard, REFERENCE};

/// The goal of [`GOAL_SCENARIO`].
pub const GOAL: [f64; 3] = [0.25, 0.15, 0.75];
pub const GOAL_TOLERANCE: f64 = 0.02;

/// A point goal reached in ≈ 4 s from s = 0.4 (`sprout sim`: 41 steps).
pub const GOAL_SCENARIO: &str = r#"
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

/// [`GOAL_SCENARIO`] as `dir/bridge-goal.toml`.
pub fn write_goal_scenario(dir: &Path) -> PathBuf {
    let p = dir.join("bridge-goal.toml");
    std::fs::write(&p, GOAL_SCENARIO).unwrap();
    p
}

/// The realtime flags every process of a bridge run takes.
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
    /// Exit status per process, in start order (`None`: had to be killed),
    /// and its stderr.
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
