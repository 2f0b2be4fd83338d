//! `sprout run`: start the three processes under a fresh instance, record
//! every message, and write the same outputs as `sprout sim` (plus message
//! latencies in realtime mode).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use sprout_common::Scenario;
use sprout_controller::StepStatus;
use sprout_controller::node::wire::step_report;
use sprout_ipc::link::{self, Link, NodeFilter};
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, now_ns};
use sprout_reference::Reference;

use crate::metrics::{Metrics, Percentiles, percentiles};
use crate::report::{Summary, human_summary, write_trajectory_csv};
use crate::sim::{Ended, Sample, SimResult};
use sprout_node::Clock;

/// What `sprout run` was asked to do.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// Built-in name or path, passed on to the children.
    pub scenario_arg: String,
    pub scenario: Scenario,
    pub clock: Clock,
    pub out: PathBuf,
    pub instance: Option<String>,
    pub horizon: Option<usize>,
    pub solve_mode: Option<String>,
    pub plant_rate_hz: Option<f64>,
    /// Realtime plant busy-polls (`sprout-plant --spin`).
    pub plant_spin: bool,
    /// Pin the plant and the controller to CPUs of their own (the last two).
    pub pin: bool,
    /// Run the controller at SCHED_FIFO (`--fifo`).
    pub rt: bool,
    pub reference_rate_hz: f64,
    pub peer_timeout: f64,
    pub progress: bool,
    /// Render PNG plots next to the recording.
    pub plots: bool,
    /// Directory holding the `sprout-plant`, `sprout-reference` and
    /// `sprout-controller` binaries.
    pub bin_dir: PathBuf,
}

/// How a live run ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunEnd {
    Completed,
    GoalReached,
    Interrupted,
    ChildFailed(String),
    Timeout(String),
}

/// Message latencies of SPEC §5 (µs).
#[derive(Debug, Clone, Serialize)]
pub struct Latencies {
    /// State publication → controller read.
    pub state_to_controller: Percentiles,
    /// Controller step (solve) time.
    pub controller_compute: Percentiles,
    /// Input publication → plant takes it.
    pub controller_to_plant: Percentiles,
    /// State publication → plant applies the answer.
    pub full_loop: Percentiles,
}

#[derive(Serialize)]
struct RunSummary<'a> {
    #[serde(flatten)]
    base: Summary<'a>,
    clock: &'static str,
    instance: &'a str,
    run_end: &'a RunEnd,
    states_received: usize,
    inputs_received: usize,
    /// Plant states missing from the recording (sequence gaps).
    states_lost: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    latency_us: Option<&'a Latencies>,
    /// Resident memory of each process at 10 % and 99 % of the run.
    resident_memory: &'a [ResidentMemory],
}

/// Children, killed and reaped on drop whatever happened.
struct Children(Vec<(&'static str, Child)>);

/// Resident set size of a process (KiB), from /proc.
fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

/// A child's resident memory early in the run and near its end (KiB).
#[derive(Debug, Clone, Serialize)]
pub struct ResidentMemory {
    pub process: &'static str,
    /// At 10 % of the run (after warm-up).
    pub start_kib: Option<u64>,
    /// At 99 % of the run (before the processes exit).
    pub end_kib: Option<u64>,
}

impl Children {
    fn sample_rss(&self, into: &mut Vec<ResidentMemory>, end: bool) {
        for (name, child) in &self.0 {
            let v = rss_kib(child.id());
            match into.iter_mut().find(|m| m.process == *name) {
                Some(m) if end => m.end_kib = v,
                Some(_) => {}
                None => into.push(ResidentMemory {
                    process: name,
                    start_kib: if end { None } else { v },
                    end_kib: if end { v } else { None },
                }),
            }
        }
    }

    /// The first child that exited with failure, if any; forgets children
    /// that exited successfully.
    fn failed(&mut self) -> Option<String> {
        for (name, child) in &mut self.0 {
            if let Ok(Some(status)) = child.try_wait()
                && !status.success()
            {
                return Some(format!("{name} exited with {status}"));
            }
        }
        None
    }

    fn all_exited(&mut self) -> bool {
        self.0
            .iter_mut()
            .all(|(_, c)| matches!(c.try_wait(), Ok(Some(_))))
    }

    /// Wait up to `timeout` for every child to exit; kill stragglers.
    fn finish(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !self.all_exited() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.kill();
    }

    fn terminate(&mut self) {
        for (_, child) in &mut self.0 {
            if let Ok(None) = child.try_wait() {
                // SIGTERM first so children can leave iceoryx2 cleanly.
                unsafe {
                    libc::kill(child.id() as i32, libc::SIGTERM);
                }
            }
        }
    }

    fn kill(&mut self) {
        for (_, child) in &mut self.0 {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.terminate();
        let deadline = Instant::now() + Duration::from_millis(500);
        while !self.all_exited() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.kill();
    }
}

/// A fresh instance name for one run.
fn fresh_instance() -> String {
    format!("run-{}-{:x}", std::process::id(), now_ns() & 0xffff_ffff)
}

/// Refuse an instance that has live nodes; clean up dead ones.
fn claim_instance(instance: &Instance) -> Result<()> {
    let nodes = link::list_nodes(NodeFilter::Instance(instance))?;
    let alive: Vec<_> = nodes
        .iter()
        .filter(|n| n.liveness == link::Liveness::Alive)
        .map(|n| n.name.clone().unwrap_or_else(|| n.id.clone()))
        .collect();
    if !alive.is_empty() {
        bail!(
            "instance `{}` is in use by running processes ({}); pick another --instance",
            instance.as_str(),
            alive.join(", ")
        );
    }
    link::cleanup_dead_nodes(NodeFilter::Instance(instance), Duration::from_secs(2))?;
    Ok(())
}

/// SCHED_FIFO priority of the controller with `--rt`.
pub const RT_PRIORITY: i32 = 50;

/// CPUs of `--pin`: the plant alone on the last, the controller on the one
/// before (with the reference and the recorder at a lower priority when
/// there are only two).
pub struct PinnedCpus {
    pub plant: usize,
    pub controller: usize,
}

pub fn pinned_cpus() -> Result<PinnedCpus> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    if n < 2 {
        anyhow::bail!("--pin needs at least 2 CPUs, this machine has {n}");
    }
    Ok(PinnedCpus {
        plant: n - 1,
        controller: n - 2,
    })
}

impl PinnedCpus {
    /// Every CPU but the plant's: for the recorder.
    pub fn all_but_plant(&self) -> Vec<usize> {
        (0..self.plant).collect()
    }
}

fn spawn(
    req: &RunRequest,
    cpus: Option<&PinnedCpus>,
    instance: &str,
    epoch: u64,
    name: &'static str,
) -> Result<Child> {
    let path = req.bin_dir.join(name);
    let mut cmd = Command::new(&path);
    cmd.arg("--instance")
        .arg(instance)
        .arg("--scenario")
        .arg(&req.scenario_arg)
        .arg("--clock")
        .arg(req.clock.as_str())
        .arg("--epoch-ns")
        .arg(epoch.to_string())
        .arg("--peer-timeout")
        .arg(req.peer_timeout.to_string());
    if let Some(n) = req.horizon {
        cmd.arg("--horizon").arg(n.to_string());
    }
    if let Some(m) = &req.solve_mode {
        cmd.arg("--mode").arg(m);
    }
    // The controller only: the pinned plant busy-polls its whole core, and
    // at SCHED_FIFO it must rest 10 % of each tick (FIFO_REST in live.rs),
    // which measured worse (tick jitter p99 80–88 µs, controller → plant
    // p99 110–130 µs) than busy-polling at SCHED_OTHER.
    if req.rt && name == "sprout-controller" {
        cmd.arg("--fifo").arg(RT_PRIORITY.to_string());
    }
    if let Some(cpus) = cpus {
        match name {
            "sprout-plant" => cmd.arg("--cpu").arg(cpus.plant.to_string()),
            "sprout-controller" => cmd.arg("--cpu").arg(cpus.controller.to_string()),
            // Off the plant's core, and never preempting the controller.
            _ => cmd
                .arg("--cpu")
                .arg(cpus.controller.to_string())
                .arg("--nice")
                .arg(BACKGROUND_NICE.to_string()),
        };
    }
    match name {
        "sprout-plant" => {
            if let Some(r) = req.plant_rate_hz {
                cmd.arg("--rate-hz").arg(r.to_string());
            }
            if req.plant_spin {
                cmd.arg("--spin");
            }
        }
        "sprout-reference" => {
            cmd.arg("--rate-hz").arg(req.reference_rate_hz.to_string());
        }
        _ => {}
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    cmd.spawn().with_context(|| {
        format!(
            "cannot start {} (build it with `cargo build --release`)",
            path.display()
        )
    })
}

/// Everything a run recorded.
pub struct Recording {
    pub states: Vec<PlantState>,
    pub inputs: Vec<ControlInput>,
    pub end: RunEnd,
    pub instance: String,
    pub memory: Vec<ResidentMemory>,
}

/// Start the three processes and record until the plant's final state.
/// How often the realtime recorder drains its queues.
const REALTIME_POLL: Duration = Duration::from_millis(10);

pub fn record(req: &RunRequest) -> Result<Recording> {
    // On a thread of its own, so lowering its priority (realtime) leaves
    // the caller's alone.
    std::thread::scope(|scope| {
        scope
            .spawn(|| record_on_this_thread(req))
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the recorder thread panicked")))
    })
}

/// Niceness of the realtime recorder (an observer) and, with `--pin`, of
/// the reference (its windows are needed only by the next sampling
/// instant): both yield the cores to the control loop (no privilege needed
/// to lower one's own priority).
const BACKGROUND_NICE: i32 = 10;

fn record_on_this_thread(req: &RunRequest) -> Result<Recording> {
    let instance_name = req.instance.clone().unwrap_or_else(fresh_instance);
    let instance = Instance::new(&instance_name)?;
    claim_instance(&instance)?;
    let link = Link::open("recorder", &instance)?;
    let state_sub =
        link.subscriber_with_buffer::<PlantState>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;
    let input_sub =
        link.subscriber_with_buffer::<ControlInput>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;

    // Realtime: give the children a moment to start before t = 0.
    let epoch = now_ns()
        + if req.clock == Clock::Realtime {
            300_000_000
        } else {
            0
        };
    // --pin: which CPU is whose, settled before anything starts.
    let cpus = if req.pin { Some(pinned_cpus()?) } else { None };
    let mut children = Children(Vec::new());
    // Controller and reference first, so they are subscribed when the plant
    // publishes its first state (history covers a late start anyway).
    for name in ["sprout-controller", "sprout-reference", "sprout-plant"] {
        children.0.push((
            name,
            spawn(req, cpus.as_ref(), &instance_name, epoch, name)?,
        ));
    }

    if req.clock == Clock::Realtime {
        // After the spawns: children inherit both.
        sprout_node::sched::lower_priority(BACKGROUND_NICE);
        if let Some(cpus) = &cpus {
            sprout_node::sched::run_on_cpus(&cpus.all_but_plant())?;
        }
    }
    let steps = req.scenario.steps() as u64;
    let bar = if req.progress {
        let bar = ProgressBar::new(steps);
        bar.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} t = {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    } else {
        ProgressBar::hidden()
    };
    let reference = Reference::from_spec(&req.scenario.reference);
    let mut states: Vec<PlantState> = Vec::with_capacity(steps as usize + 1);
    let mut inputs: Vec<ControlInput> = Vec::with_capacity(steps as usize + 1);
    let silence = Duration::from_secs_f64(req.peer_timeout)
        + if req.clock == Clock::Realtime {
            Duration::from_secs_f64(req.scenario.duration)
        } else {
            Duration::ZERO
        };
    let mut last_news = Instant::now();
    let mut memory = Vec::new();
    let (mut rss_start_done, mut rss_end_done) = (false, false);
    let end = loop {
        if link.termination_requested() {
            break RunEnd::Interrupted;
        }
        let mut news = false;
        while let Some(s) = state_sub.next()? {
            news = true;
            states.push(s);
        }
        while let Some(i) = input_sub.next()? {
            news = true;
            inputs.push(i);
        }
        if news {
            last_news = Instant::now();
            let progress = states
                .last()
                .map_or(0.0, |s| s.sim_time / req.scenario.duration);
            if !rss_start_done && progress >= 0.1 {
                children.sample_rss(&mut memory, false);
                rss_start_done = true;
            }
            if !rss_end_done && progress >= 0.99 {
                children.sample_rss(&mut memory, true);
                rss_end_done = true;
            }
            if let Some(s) = states.last() {
                let err = (s.p_vector() - reference.position(s.sim_time)).norm();
                bar.set_position((s.sim_time / req.scenario.ts).round() as u64);
                bar.set_message(format!("{:.1} s, tip error {:.3} m", s.sim_time, err));
            }
        }
        if states.last().is_some_and(|s| s.has(PlantFlags::FINAL)) {
            children.finish(Duration::from_secs(5));
            if let Some(f) = children.failed() {
                break RunEnd::ChildFailed(f);
            }
            let s = states.last().expect("final state");
            let goal_reached =
                req.scenario.stop_at_goal && (s.sim_time / req.scenario.ts).round() < steps as f64;
            break if goal_reached {
                RunEnd::GoalReached
            } else {
                RunEnd::Completed
            };
        }
        if let Some(f) = children.failed() {
            break RunEnd::ChildFailed(f);
        }
        if children.all_exited() {
            // Exited without failure but before the final state: drain once more.
            while let Some(s) = state_sub.next()? {
                states.push(s);
            }
            if !states.last().is_some_and(|s| s.has(PlantFlags::FINAL)) {
                break RunEnd::ChildFailed("the processes exited before the final state".into());
            }
            continue;
        }
        if last_news.elapsed() > silence {
            break RunEnd::Timeout(format!("no message for {:?}", silence));
        }
        if req.clock == Clock::Realtime {
            // Poll, not woken per state: a 1 kHz wake-up of the recorder
            // would compete for the cores with the control loop it records
            // (the queues hold 256 messages, 0.25 s of plant ticks).
            std::thread::sleep(REALTIME_POLL);
            continue;
        }
        match state_sub.wait_next(Duration::from_millis(20)) {
            Ok(Some(s)) => {
                states.push(s);
                last_news = Instant::now();
            }
            Ok(None) => {}
            // Ctrl-C lands here while waiting: end the run, keep the recording.
            Err(link::LinkError::Interrupted { .. }) => break RunEnd::Interrupted,
            Err(e) => break RunEnd::ChildFailed(format!("recorder: {e}")),
        }
    };
    bar.finish_and_clear();
    drop(children);
    // Anything still queued.
    while let Some(i) = input_sub.next()? {
        inputs.push(i);
    }
    Ok(Recording {
        states,
        inputs,
        end,
        instance: instance_name,
        memory,
    })
}

/// The samples of a recording: each answered state with its answer, in
/// order, plus the final state.
pub fn samples(scenario: &Scenario, rec: &Recording) -> Vec<Sample> {
    let reference = Reference::from_spec(&scenario.reference);
    let mut by_seq: std::collections::HashMap<u64, &PlantState> = std::collections::HashMap::new();
    for s in &rec.states {
        by_seq.insert(s.seq, s);
    }
    let mut out = Vec::with_capacity(rec.inputs.len() + 1);
    let mut answered = std::collections::HashSet::new();
    for input in &rec.inputs {
        let Some(state) = by_seq.get(&input.state_seq) else {
            continue;
        };
        if !answered.insert(input.state_seq) {
            continue;
        }
        let t = state.sim_time;
        out.push(Sample {
            t,
            q: state.q_vector(),
            p: state.p_vector(),
            p_ref: reference.position(t),
            step: Some(step_report(input)),
        });
    }
    if let Some(last) = rec
        .states
        .iter()
        .rev()
        .find(|s| s.has(PlantFlags::FINAL))
        .or(rec.states.last())
    {
        let t = last.sim_time;
        if out.last().is_none_or(|s| s.t < t) {
            out.push(Sample {
                t,
                q: last.q_vector(),
                p: last.p_vector(),
                p_ref: reference.position(t),
                step: None,
            });
        }
    }
    out
}

/// When the plant took each input (input seq → CLOCK_MONOTONIC ns): the
/// first recorded state that reports it.
pub fn input_taken_ns(rec: &Recording) -> std::collections::HashMap<u64, u64> {
    let mut taken = std::collections::HashMap::new();
    for s in &rec.states {
        if s.input_seq != 0 {
            taken.entry(s.input_seq).or_insert(s.input_received_ns);
        }
    }
    taken
}

/// Latencies from the recorded stamps (all CLOCK_MONOTONIC).
pub fn latencies(rec: &Recording) -> Option<Latencies> {
    if rec.inputs.is_empty() {
        return None;
    }
    let taken = input_taken_ns(rec);
    let us = |ns: u64| ns as f64 * 1e-3;
    let mut s2c = Vec::new();
    let mut compute = Vec::new();
    let mut c2p = Vec::new();
    let mut full = Vec::new();
    let dump = std::env::var_os("SPROUT_DUMP_LATENCY").is_some();
    for i in &rec.inputs {
        if dump {
            eprintln!(
                "input {} state {} t {:.3} s2c {:.1}us solve {:.1}us",
                i.seq,
                i.state_seq,
                i.sim_time,
                us(i.state_received_ns.saturating_sub(i.state_stamp_ns)),
                i.solve_time_us
            );
        }
        s2c.push(us(i.state_received_ns.saturating_sub(i.state_stamp_ns)));
        compute.push(i.solve_time_us);
        if let Some(&rx) = taken.get(&i.seq) {
            c2p.push(us(rx.saturating_sub(i.stamp_ns)));
            full.push(us(rx.saturating_sub(i.state_stamp_ns)));
        }
    }
    if c2p.is_empty() {
        return None;
    }
    Some(Latencies {
        state_to_controller: percentiles(&mut s2c),
        controller_compute: percentiles(&mut compute),
        controller_to_plant: percentiles(&mut c2p),
        full_loop: percentiles(&mut full),
    })
}

/// Run, record and write `trajectory.csv`, `summary.json` (and plots).
/// Returns the run's end and the summary text.
pub fn run(req: &RunRequest) -> Result<(RunEnd, String)> {
    let rec = record(req)?;
    let samples = samples(&req.scenario, &rec);
    if samples.is_empty() {
        bail!("the run recorded no state ({:?})", rec.end);
    }
    let ended = if rec.end == RunEnd::GoalReached {
        Ended::GoalReached
    } else {
        Ended::Completed
    };
    let controller_name = match req.scenario.controller.kind {
        sprout_common::scenario::ControllerKind::Nmpc => "nmpc",
        sprout_common::scenario::ControllerKind::Jacobian => "jacobian",
    };
    let result = SimResult {
        controller: controller_name,
        samples,
        ended,
    };
    let metrics = Metrics::compute(&req.scenario, &result);
    let lat = if req.clock == Clock::Realtime {
        latencies(&rec)
    } else {
        None
    };
    let states_lost = states_lost(&rec.states);
    std::fs::create_dir_all(&req.out)
        .with_context(|| format!("cannot create {}", req.out.display()))?;
    let summary = RunSummary {
        base: Summary::new(&req.scenario, &result, &metrics, None),
        clock: req.clock.as_str(),
        instance: &rec.instance,
        run_end: &rec.end,
        states_received: rec.states.len(),
        inputs_received: rec.inputs.len(),
        states_lost,
        latency_us: lat.as_ref(),
        resident_memory: &rec.memory,
    };
    let csv = req.out.join("trajectory.csv");
    let json = req.out.join("summary.json");
    write_trajectory_csv(&csv, &result)?;
    write_messages_csv(&req.out, &rec)?;
    write_run_summary(&json, &summary)?;
    let mut text = human_summary(&summary.base);
    text.push_str(&format!(
        "  live run ({}, instance {}): {} states, {} inputs, {} states lost, ended: {:?}\n",
        req.clock.as_str(),
        rec.instance,
        rec.states.len(),
        rec.inputs.len(),
        states_lost,
        rec.end
    ));
    if let Some(l) = &lat {
        for (name, p) in [
            ("state → controller", &l.state_to_controller),
            ("controller compute", &l.controller_compute),
            ("controller → plant", &l.controller_to_plant),
            ("full loop", &l.full_loop),
        ] {
            text.push_str(&format!(
                "  latency {name:<20} p50 {:>9.1} µs  p99 {:>9.1} µs  max {:>9.1} µs\n",
                p.p50, p.p99, p.max
            ));
        }
    }
    text.push_str(&format!(
        "  wrote {} and {}\n",
        csv.display(),
        json.display()
    ));
    if req.plots {
        for png in crate::plots::render_all(&req.out, &req.scenario, &result.samples)? {
            text.push_str(&format!("  wrote {}\n", png.display()));
        }
    }
    Ok((rec.end, text))
}

/// Every recorded message, one file per topic: `states.csv` (every plant
/// state, 1 kHz in realtime) and `inputs.csv` (every controller answer).
pub fn write_messages_csv(dir: &Path, rec: &Recording) -> Result<()> {
    use std::io::Write;
    let path = dir.join("states.csv");
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(
        out,
        "seq,stamp_ns,sim_time,s,theta,phi,x,y,z,u_s_applied,u_theta_applied,u_phi_applied,input_seq,input_received_ns,flags"
    )?;
    for m in &rec.states {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.seq,
            m.stamp_ns,
            m.sim_time,
            m.q[0],
            m.q[1],
            m.q[2],
            m.p[0],
            m.p[1],
            m.p[2],
            m.u_applied[0],
            m.u_applied[1],
            m.u_applied[2],
            m.input_seq,
            m.input_received_ns,
            m.flags
        )?;
    }
    out.flush()?;
    let path = dir.join("inputs.csv");
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(
        out,
        "seq,stamp_ns,state_seq,state_stamp_ns,state_received_ns,sim_time,u_s,u_theta,u_phi,solve_us,kkt_residual,status,sqp_iterations,qp_iterations"
    )?;
    for m in &rec.inputs {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.seq,
            m.stamp_ns,
            m.state_seq,
            m.state_stamp_ns,
            m.state_received_ns,
            m.sim_time,
            m.u[0],
            m.u[1],
            m.u[2],
            m.solve_time_us,
            m.kkt_residual,
            StepStatus::from_code(m.status).name(),
            m.sqp_iterations,
            m.qp_iterations
        )?;
    }
    out.flush()?;
    Ok(())
}

fn write_run_summary(path: &Path, summary: &RunSummary<'_>) -> Result<()> {
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

/// Sequence gaps among recorded plant states.
pub fn states_lost(states: &[PlantState]) -> u64 {
    let mut seqs: Vec<u64> = states.iter().map(|s| s.seq).collect();
    seqs.sort_unstable();
    seqs.dedup();
    match (seqs.first(), seqs.last()) {
        (Some(&a), Some(&b)) => (b - a + 1) - seqs.len() as u64,
        _ => 0,
    }
}

/// The directory of the running executable (where cargo puts the three
/// process binaries next to `sprout`).
pub fn default_bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the sprout executable")?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| anyhow!("executable has no parent directory"))
}
