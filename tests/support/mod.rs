//! The helper module every root test binary shares (`#[path =
//! "../support/mod.rs"] mod support;` in each `tests/<area>/main.rs`):
//!
//! - [`Guard`]: a child process whose stdout and stderr go to files in the
//!   test's directory (never a pipe a chatty child could fill), waited on
//!   with a bounded timeout, killed and reaped when dropped — also when the
//!   test panics;
//! - [`tmp`]: a fresh directory per test, removed when the test passes and
//!   kept (with the children's output) when it fails;
//! - [`instance`]: an iceoryx2 instance name per test and call, so parallel
//!   tests never share a service;
//! - [`bin`], [`SPROUT`]: the binaries under test; [`start`],
//!   [`start_clock`]: one of them on a scenario; [`spawn_sprout`]: a
//!   `sprout` command left running; [`wait_stderr`]: a bounded wait for a
//!   log line;
//! - [`run`], [`run_ok`], [`summary`]: one bounded `sprout` command and its
//!   `summary.json`;
//! - [`scenario`], [`scenario_text`], [`write_scenario`], [`edit_scenario`]:
//!   scenario files written from an edited [`Scenario`] with
//!   `toml::to_string`, never by patching TOML text;
//! - [`require_tool`]: the one rule for a tool outside the workspace that a
//!   test needs (skip outside CI, fail under `CI=true`);
//! - [`goal_run`]: the bridge and gateway tests' goal scenario, realtime
//!   process flags and a recorder of `PlantState` ([`run_scenario`],
//!   [`Recording`]).
#![allow(dead_code)]

pub mod goal_run;

// Not every test binary runs the goal scenario.
#[allow(unused_imports)]
pub use goal_run::*;

use std::fs::File;
use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use sprout_common::Scenario;
use sprout_ipc::msg::Instance;

pub const SPROUT: &str = env!("CARGO_BIN_EXE_sprout");

/// A process binary of another workspace crate (`sprout-plant`, …): cargo
/// builds it next to `sprout` when the whole workspace is tested.
pub fn bin(name: &str) -> String {
    let p = Path::new(SPROUT).with_file_name(name);
    assert!(
        p.exists(),
        "{} is not built: it belongs to another crate of the workspace; run `cargo test --release --workspace`",
        p.display()
    );
    p.to_string_lossy().into_owned()
}

pub static PLANT: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| bin("sprout-plant"));
pub static REFERENCE: std::sync::LazyLock<String> =
    std::sync::LazyLock::new(|| bin("sprout-reference"));
pub static CONTROLLER: std::sync::LazyLock<String> =
    std::sync::LazyLock::new(|| bin("sprout-controller"));
pub static BRIDGE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| bin("sprout-bridge"));

/// Numbers temp dirs, instances and output files of this test process.
static COUNTER: AtomicUsize = AtomicUsize::new(0);

fn next() -> usize {
    COUNTER.fetch_add(1, Ordering::Relaxed)
}

// ---- temp dirs and instance names ----

/// A test's own directory: removed on drop when the test passed, kept when
/// it panicked (the children's output files are in it).
pub struct TempDir(PathBuf);

impl Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept {} (test failed)", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A fresh, empty directory for the test `name`.
pub fn tmp(name: &str) -> TempDir {
    let d = std::env::temp_dir().join(format!(
        "sprout-test-{}-{}-{name}",
        std::process::id(),
        next()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TempDir(d)
}

/// An iceoryx2 instance name no other test (of this or a parallel test
/// process) uses: the process id, a per-process counter and `tag`.
pub fn instance(tag: &str) -> String {
    let name = format!("t{}-{}-{tag}", std::process::id(), next());
    Instance::new(&name).unwrap_or_else(|e| panic!("instance name {name:?}: {e}"));
    name
}

// ---- child processes ----

/// A child process killed and reaped when dropped. Its stdout and stderr
/// go to `<dir>/<n>-<name>.stdout` / `.stderr`; stdin is /dev/null.
pub struct Guard {
    child: Option<Child>,
    pub name: String,
    pub stdout: PathBuf,
    pub stderr: PathBuf,
}

impl Guard {
    pub fn spawn(name: &str, cmd: &mut Command, dir: &Path) -> Self {
        let n = next();
        let stdout = dir.join(format!("{n:03}-{name}.stdout"));
        let stderr = dir.join(format!("{n:03}-{name}.stderr"));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(File::create(&stdout).expect("stdout file"))
            .stderr(File::create(&stderr).expect("stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        Guard {
            child: Some(child),
            name: name.into(),
            stdout,
            stderr,
        }
    }

    /// The process id (the child has not been reaped yet).
    pub fn id(&self) -> u32 {
        self.child.as_ref().expect("child already reaped").id()
    }

    /// Send `signal` to the child.
    pub fn signal(&self, signal: i32) {
        let r = unsafe { libc::kill(self.id() as i32, signal) };
        assert_eq!(r, 0, "kill({}, {signal})", self.name);
    }

    /// SIGKILL the child and reap it.
    pub fn kill(&mut self) {
        let mut c = self.child.take().expect("child already reaped");
        c.kill().expect("kill");
        c.wait().expect("reap");
    }

    /// The exit status if the child has exited, without waiting.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        let st = self.child.as_mut()?.try_wait().ok()??;
        self.child = None;
        Some(st)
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
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Wait for exit up to `timeout` and return status and output; panics
    /// (after killing) on timeout, with the output so far.
    pub fn output(mut self, timeout: Duration) -> Output {
        let Some(status) = self.wait(timeout) else {
            panic!(
                "{} timed out after {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                self.name,
                self.stdout_text(),
                self.stderr_text()
            );
        };
        Output {
            status,
            stdout: std::fs::read(&self.stdout).unwrap_or_default(),
            stderr: std::fs::read(&self.stderr).unwrap_or_default(),
        }
    }

    /// What the child wrote to stdout so far.
    pub fn stdout_text(&self) -> String {
        String::from_utf8_lossy(&std::fs::read(&self.stdout).unwrap_or_default()).into_owned()
    }

    /// What the child wrote to stderr so far.
    pub fn stderr_text(&self) -> String {
        String::from_utf8_lossy(&std::fs::read(&self.stderr).unwrap_or_default()).into_owned()
    }

    /// Kill the child (if still running) and return its stderr.
    pub fn kill_and_stderr(mut self) -> String {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.stderr_text()
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // A stopped child (SIGSTOP in a stall test) must be continued
            // to die of SIGKILL promptly.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGCONT);
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One process binary in realtime on `scenario` under `inst` (plus
/// `extra` flags); its output goes next to the scenario file.
pub fn start(bin: &str, inst: &str, scenario: &Path, extra: &[&str]) -> Guard {
    start_clock(bin, inst, scenario, "realtime", extra)
}

/// Wait up to `timeout` for each of `procs` to exit 0; panics naming the
/// first that did not, with the logs of `dir`.
pub fn wait_all_ok(procs: &mut [Guard], timeout: Duration, dir: &Path) {
    for p in procs {
        let st = p.wait(timeout);
        assert!(
            st.is_some_and(|s| s.success()),
            "{} failed\n{}",
            p.name,
            logs(dir)
        );
    }
}

/// Plant, reference and controller of `inst` in lockstep on `scenario`,
/// run to their end: each must exit 0 within 60 s.
pub fn run_lockstep_roles(inst: &str, scenario: &Path, dir: &Path) {
    let mut procs = [
        start_clock(&PLANT, inst, scenario, "lockstep", &[]),
        start_clock(&REFERENCE, inst, scenario, "lockstep", &[]),
        start_clock(&CONTROLLER, inst, scenario, "lockstep", &[]),
    ];
    wait_all_ok(&mut procs, Duration::from_secs(60), dir);
}

/// [`start`] with the clock `clock` (lockstep | realtime).
pub fn start_clock(bin: &str, inst: &str, scenario: &Path, clock: &str, extra: &[&str]) -> Guard {
    let name = Path::new(bin).file_name().unwrap().to_string_lossy();
    Guard::spawn(
        &name,
        Command::new(bin)
            .args([
                "--instance",
                inst,
                "--scenario",
                scenario.to_str().unwrap(),
                "--clock",
                clock,
            ])
            .args(extra),
        scenario.parent().unwrap(),
    )
}

/// `sprout <args>` started in `dir` (not waited for).
pub fn spawn_sprout(name: &str, dir: &Path, args: &[&str]) -> Guard {
    Guard::spawn(name, Command::new(SPROUT).args(args), dir)
}

/// Wait (bounded by `timeout`) until `guard`'s stderr contains `text`.
pub fn wait_stderr(guard: &Guard, text: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while !guard.stderr_text().contains(text) {
        assert!(
            Instant::now() < deadline,
            "{} never logged {text:?} within {timeout:?}:\n{}",
            guard.name,
            guard.stderr_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every child's stderr file in `dir`, for failure messages.
pub fn logs(dir: &Path) -> String {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "stderr"))
        .collect();
    files.sort();
    let mut out = String::new();
    for p in files {
        out += &format!(
            "--- {}\n{}\n",
            p.display(),
            String::from_utf8_lossy(&std::fs::read(&p).unwrap_or_default())
        );
    }
    out
}

/// `sprout <args>` with its output in `dir`; bounded by `timeout`.
pub fn run(dir: &Path, args: &[&str], timeout: Duration) -> Output {
    Guard::spawn("sprout", Command::new(SPROUT).args(args), dir).output(timeout)
}

/// [`run`], asserting that `sprout` exited 0.
pub fn run_ok(dir: &Path, args: &[&str], timeout: Duration) -> Output {
    let out = run(dir, args, timeout);
    assert!(
        out.status.success(),
        "sprout {args:?} failed: {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `sprout sim SCENARIO --no-plots --out OUT`, asserting exit 0.
pub fn sim_ok(dir: &Path, scenario: &str, out: &Path, timeout: Duration) -> Output {
    run_ok(
        dir,
        &[
            "sim",
            scenario,
            "--no-plots",
            "--out",
            out.to_str().unwrap(),
        ],
        timeout,
    )
}

/// A quiet lockstep `sprout run` of `scenario` on instance `inst` into
/// `out`, without plots, asserting exit 0.
pub fn run_lockstep_ok(
    dir: &Path,
    scenario: &Path,
    inst: &str,
    out: &Path,
    timeout: Duration,
) -> Output {
    run_ok(
        dir,
        &[
            "run",
            scenario.to_str().unwrap(),
            "--quiet",
            "--no-plots",
            "--instance",
            inst,
            "--out",
            out.to_str().unwrap(),
        ],
        timeout,
    )
}

/// The `summary.json` of a run's output directory.
pub fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary parses")
}

// ---- scenario files ----

/// A built-in scenario (or a scenario file), parsed and validated.
pub fn scenario(name_or_path: &str) -> Scenario {
    Scenario::load(name_or_path).unwrap_or_else(|e| panic!("{e}"))
}

/// `scenario` as TOML (`toml::to_string`), checked to parse back to the
/// same scenario. Not validated: a test may write an invalid value on
/// purpose.
pub fn scenario_text(scenario: &Scenario) -> String {
    let text = toml::to_string(scenario).expect("scenario serialises");
    let back: Scenario = toml::from_str(&text)
        .unwrap_or_else(|e| panic!("written scenario does not parse: {e}\n{text}"));
    assert_eq!(
        &back, scenario,
        "TOML round trip changed the scenario:\n{text}"
    );
    text
}

/// `dir/jam.toml`: a sphere on the growth axis between the straight robot
/// and its goal, whole-body avoidance, `duration` s. The body grows into
/// contact and holds still there (θ = 0 is a stationary point by symmetry,
/// and the robot cannot retract): a run that stalls.
pub fn jam_on_axis(dir: &Path, duration: f64) -> PathBuf {
    let path = dir.join("jam.toml");
    let text = format!(
        r#"name = "jam-on-axis"
ts = 0.1
duration = {duration:?}
stop_at_goal = true
initial = {{ s = 0.4, theta = 0, phi = 0 }}
avoid = "body"
obstacles = [ {{ center = [0.0, 0.0, 0.9], radius = 0.1 }} ]

[reference]
kind = "goal"
position = [0.0, 0.0, 1.3]
"#
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// [`scenario_text`] written to `dir/file`.
pub fn write_scenario(dir: &Path, file: &str, scenario: &Scenario) -> PathBuf {
    let path = dir.join(file);
    std::fs::write(&path, scenario_text(scenario)).unwrap();
    path
}

/// The scenario `base` with `edit` applied, written to `dir/file`.
pub fn edit_scenario(
    dir: &Path,
    file: &str,
    base: &str,
    edit: impl FnOnce(&mut Scenario),
) -> PathBuf {
    let mut s = scenario(base);
    edit(&mut s);
    write_scenario(dir, file, &s)
}

// ---- tools a test needs ----

/// Whether `what`, a tool the calling test needs beyond the workspace (a
/// Python package, a C compiler), is here; `probe` says why not. Missing
/// outside CI, the test is skipped and says so on stderr and stdout; under
/// `CI=true`, where `.ci/run` installs every tool, missing is a failure.
pub fn require_tool(what: &str, probe: impl FnOnce() -> Result<(), String>) -> bool {
    let Err(why) = probe() else {
        return true;
    };
    let test = std::thread::current()
        .name()
        .unwrap_or("this test")
        .to_string();
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{test} needs {what} under CI=true: {why}"
    );
    let line = format!("SKIPPED: {test} needs {what}: {why}");
    eprintln!("{line}");
    println!("{line}");
    false
}

/// A [`require_tool`] probe: `program args` starts and exits 0. Its
/// reason is the last line of stderr (a Python traceback ends with the
/// error itself).
pub fn runs(program: &str, args: &[&str]) -> Result<(), String> {
    match Command::new(program).args(args).output() {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => {
            let stderr = String::from_utf8_lossy(&o.stderr);
            let last = stderr.lines().rev().find(|l| !l.trim().is_empty());
            Err(format!(
                "`{program} {}` exited with {}: {}",
                args.join(" "),
                o.status,
                last.unwrap_or("").trim()
            ))
        }
        Err(e) => Err(format!("{program}: {e}")),
    }
}
