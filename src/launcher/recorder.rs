//! The recorder: claims an instance, starts the children and records every
//! state and input until the plant's final state (or a failure).

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use sprout_ipc::link::{self, Link, NodeFilter, Reader, Subscriber, Tap};
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, Instance, Message, PlantFlags, PlantState, PredictedPath,
    ReferenceWindow, StateEstimate, now_ns,
};
use sprout_node::Clock;
use sprout_reference::Reference;

use super::children::{BACKGROUND_NICE, Children, ResidentMemory, pinned_cpus, spawn};
use super::{RunEnd, RunRequest};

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

/// Everything a run recorded.
pub struct Recording {
    /// Every plant state, in arrival order.
    pub states: Vec<PlantState>,
    /// Every control input, in arrival order.
    pub inputs: Vec<ControlInput>,
    /// Every reference window.
    pub windows: Vec<ReferenceWindow>,
    /// Every predicted path (one per input).
    pub plans: Vec<PredictedPath>,
    /// Every growth-planning attempt of the reference (none with the
    /// planner off).
    pub growth_plans: Vec<GrowthPlan>,
    /// The plant estimator's side of each state (`[plant.sensors]`; none
    /// otherwise).
    pub estimates: Vec<StateEstimate>,
    /// How the run ended.
    pub end: RunEnd,
    /// The instance the processes ran under.
    pub instance: String,
    /// Each child's resident memory early and late in the run.
    pub memory: Vec<ResidentMemory>,
}

/// How often the realtime recorder drains its queues.
const REALTIME_POLL: Duration = Duration::from_millis(10);

/// Start the three processes and record until the plant's final state.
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

/// The six topics a recorder listens to, each with the largest queue so a
/// poll every few milliseconds loses nothing. Taps, not subscribers: a
/// polling reader adds no wake-up to the loop's publishes. Only a lockstep
/// run's recorder is woken by each state (it paces nothing, it just does not
/// lag behind a run that is over in a second).
pub(crate) struct Taps {
    pub(crate) states: StateFeed,
    pub(crate) inputs: Tap<ControlInput>,
    pub(crate) windows: Tap<ReferenceWindow>,
    pub(crate) plans: Tap<PredictedPath>,
    pub(crate) growth_plans: Tap<GrowthPlan>,
    pub(crate) estimates: Tap<StateEstimate>,
}

/// The recorder's states: woken per state (lockstep) or polled.
pub(crate) enum StateFeed {
    Woken(Box<Subscriber<PlantState>>),
    Polled(Tap<PlantState>),
}

impl StateFeed {
    /// The oldest unread state, waiting up to `timeout` (polled: one short
    /// sleep when none is queued).
    pub(crate) fn wait_next(
        &self,
        timeout: Duration,
    ) -> Result<Option<PlantState>, link::LinkError> {
        match self {
            StateFeed::Woken(s) => s.wait_next(timeout),
            StateFeed::Polled(t) => match t.next()? {
                Some(m) => Ok(Some(m)),
                None => {
                    std::thread::sleep(timeout.min(Duration::from_millis(1)));
                    t.next()
                }
            },
        }
    }
}

impl Reader<PlantState> for StateFeed {
    fn next_message(&self) -> Result<Option<PlantState>, link::LinkError> {
        match self {
            StateFeed::Woken(s) => s.next(),
            StateFeed::Polled(t) => t.next(),
        }
    }
}

impl Taps {
    /// `woken`: the states wake [`StateFeed::wait_next`] (a lockstep recorder).
    pub(crate) fn open(link: &Link, woken: bool) -> Result<Self> {
        let buffer = link::settings::SUBSCRIBER_MAX_BUFFER_SIZE;
        Ok(Self {
            states: if woken {
                StateFeed::Woken(Box::new(link.subscriber_with_buffer(buffer)?))
            } else {
                StateFeed::Polled(link.tap(buffer)?)
            },
            inputs: link.tap(buffer)?,
            windows: link.tap(buffer)?,
            plans: link.tap(buffer)?,
            growth_plans: link.tap(buffer)?,
            estimates: link.tap(buffer)?,
        })
    }
}

/// Append everything queued on `sub` to `into`; true when anything came.
pub(crate) fn drain<M: Message>(sub: &impl Reader<M>, into: &mut Vec<M>) -> Result<bool> {
    let mut any = false;
    while let Some(m) = sub.next_message()? {
        into.push(m);
        any = true;
    }
    Ok(any)
}

fn record_on_this_thread(req: &RunRequest) -> Result<Recording> {
    let instance_name = req.instance.clone().unwrap_or_else(fresh_instance);
    let instance = Instance::new(&instance_name)?;
    claim_instance(&instance)?;
    let link = Link::open("recorder", &instance)?;
    let taps = Taps::open(&link, req.clock == Clock::Lockstep)?;
    // Not one of the children: a viewer that fails does not end the run.
    let mut live_view = match &req.foxglove {
        Some(addr) => Some(Observer(spawn_live_view(req, &instance_name, addr)?)),
        None => None,
    };
    let mut ros2 = match req.ros2 {
        true => Some(Observer(spawn_ros2(req, &instance_name)?)),
        false => None,
    };
    let children = start_children(req, &instance_name)?;
    let steps = req.scenario.steps() as u64;
    let mut run = LiveRecording {
        req,
        taps: &taps,
        children,
        bar: progress_bar(req.progress, steps),
        reference: Reference::from_spec(&req.scenario.reference),
        steps,
        states: Vec::with_capacity(steps as usize + 1),
        inputs: Vec::with_capacity(steps as usize + 1),
        windows: Vec::new(),
        plans: Vec::with_capacity(steps as usize + 1),
        growth_plans: Vec::new(),
        estimates: Vec::new(),
        memory: Vec::new(),
        rss_start_done: false,
        rss_end_done: false,
    };
    let end = run.until_end(&link)?;
    run.bar.finish_and_clear();
    drop(run.children);
    for o in [live_view.as_mut(), ros2.as_mut()].into_iter().flatten() {
        o.finish(Duration::from_secs(5));
    }
    // Anything still queued.
    drain(&taps.inputs, &mut run.inputs)?;
    drain(&taps.windows, &mut run.windows)?;
    drain(&taps.plans, &mut run.plans)?;
    drain(&taps.growth_plans, &mut run.growth_plans)?;
    drain(&taps.estimates, &mut run.estimates)?;
    Ok(Recording {
        states: run.states,
        inputs: run.inputs,
        windows: run.windows,
        plans: run.plans,
        growth_plans: run.growth_plans,
        estimates: run.estimates,
        end,
        instance: instance_name,
        memory: run.memory,
    })
}

/// An observer's process (live view, ROS 2 bridge): it stops at the
/// plant's final state by itself; killed and reaped if it has not.
struct Observer(std::process::Child);

impl Observer {
    fn finish(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while matches!(self.0.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Observer {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// `sprout record --foxglove ADDR` on the instance, into
/// `out/foxglove-live/`: the live view runs in a process of its own, off
/// the loop and off this recorder. Returns once it records (and, with
/// `foxglove_wait`, once a viewer subscribed or the wait ran out).
fn spawn_live_view(req: &RunRequest, instance: &str, addr: &str) -> Result<std::process::Child> {
    let exe = std::env::current_exe().context("the sprout executable")?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args([
        "record",
        "--instance",
        instance,
        "--scenario",
        &req.scenario_arg,
    ])
    .arg("--out")
    .arg(req.out.join("foxglove-live"))
    .args(["--foxglove", addr]);
    if let Some(w) = req.foxglove_wait {
        cmd.args(["--foxglove-wait", &w.to_string()]);
    }
    let what = format!("sprout record --foxglove {addr}");
    spawn_observer(req, cmd, &what, "recording instance", req.foxglove_wait)
}

/// `sprout-ros2` on the instance (its defaults: domain `ROS_DOMAIN_ID`,
/// namespace `/sprout`, DDS on loopback). Returns once it is ready (and,
/// with `ros2_wait`, once a ROS 2 subscriber appeared or the wait ran out).
fn spawn_ros2(req: &RunRequest, instance: &str) -> Result<std::process::Child> {
    let mut cmd = std::process::Command::new(req.bin_dir.join("sprout-ros2"));
    cmd.args(["--instance", instance, "--scenario", &req.scenario_arg]);
    if let Some(w) = req.ros2_wait {
        cmd.args(["--wait-subscribers", &w.to_string()]);
    }
    spawn_observer(req, cmd, "sprout-ros2", "INFO ready:", req.ros2_wait)
}

/// Start an observer of the run (a live view, a ROS 2 bridge) and wait
/// until its log says `ready` (within `wait` plus 20 s). In realtime it
/// runs at SCHED_IDLE (`--background`): the loop's processes preempt it at
/// once. Its warnings and errors go on to this terminal.
fn spawn_observer(
    req: &RunRequest,
    mut cmd: std::process::Command,
    what: &str,
    ready: &'static str,
    wait: Option<f64>,
) -> Result<std::process::Child> {
    use std::io::BufRead;
    if req.clock == Clock::Realtime {
        cmd.arg("--background");
    }
    // Its ready line is at info: whatever RUST_LOG says here (this process
    // passes on only its warnings and errors), with the DDS stack quiet.
    cmd.env("RUST_LOG", "info,rustdds=error,ros2_client=error");
    let mut child = cmd
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {what}"))?;
    let stderr = child.stderr.take().context("its stderr")?;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains(ready) {
                let _ = ready_tx.send(());
            }
            if line.contains("WARN") || line.contains("ERROR") || line.contains("Foxglove") {
                eprintln!("{line}");
            }
        }
    });
    let wait = Duration::from_secs_f64(wait.unwrap_or(0.0).max(0.0) + 20.0);
    if ready_rx.recv_timeout(wait).is_err() {
        let _ = child.kill();
        let _ = child.wait();
        bail!("{what} did not get ready within {wait:?}");
    }
    Ok(child)
}

/// Spawn the three processes on a shared epoch; in realtime, then move
/// this process out of their way (nice, CPUs).
fn start_children(req: &RunRequest, instance_name: &str) -> Result<Children> {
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
        children
            .0
            .push((name, spawn(req, cpus.as_ref(), instance_name, epoch, name)?));
    }

    if req.clock == Clock::Realtime {
        // After the spawns: children inherit both.
        sprout_node::sched::lower_priority(BACKGROUND_NICE);
        if let Some(cpus) = &cpus {
            sprout_node::sched::run_on_cpus(&cpus.all_but_plant())?;
        }
    }
    Ok(children)
}

fn progress_bar(shown: bool, steps: u64) -> ProgressBar {
    if !shown {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} t = {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// A run being recorded: the children, what came so far and the progress
/// shown.
struct LiveRecording<'a> {
    req: &'a RunRequest,
    taps: &'a Taps,
    children: Children,
    bar: ProgressBar,
    reference: Reference,
    steps: u64,
    states: Vec<PlantState>,
    inputs: Vec<ControlInput>,
    windows: Vec<ReferenceWindow>,
    plans: Vec<PredictedPath>,
    growth_plans: Vec<GrowthPlan>,
    estimates: Vec<StateEstimate>,
    memory: Vec<ResidentMemory>,
    rss_start_done: bool,
    rss_end_done: bool,
}

impl LiveRecording<'_> {
    /// Record until the plant's final state, a failure, silence or Ctrl-C.
    fn until_end(&mut self, link: &Link) -> Result<RunEnd> {
        let req = self.req;
        let silence = Duration::from_secs_f64(req.peer_timeout)
            + if req.clock == Clock::Realtime {
                Duration::from_secs_f64(req.scenario.duration)
            } else {
                Duration::ZERO
            };
        let mut last_news = Instant::now();
        loop {
            if link.termination_requested() {
                return Ok(RunEnd::Interrupted);
            }
            if self.drain_all()? {
                last_news = Instant::now();
                self.on_news();
            }
            if self.final_seen() {
                return Ok(self.at_final_state());
            }
            if let Some(f) = self.children.failed() {
                return Ok(RunEnd::ChildFailed(f));
            }
            if self.children.all_exited() {
                // Exited without failure but before the final state: drain once more.
                drain(&self.taps.states, &mut self.states)?;
                if !self.final_seen() {
                    return Ok(RunEnd::ChildFailed(
                        "the processes exited before the final state".into(),
                    ));
                }
                continue;
            }
            if last_news.elapsed() > silence {
                return Ok(RunEnd::Timeout(format!("no message for {:?}", silence)));
            }
            if req.clock == Clock::Realtime {
                // Poll, not woken per state: a 1 kHz wake-up of the recorder
                // would compete for the cores with the control loop it records
                // (the queues hold 256 messages, 0.25 s of plant ticks).
                std::thread::sleep(REALTIME_POLL);
                continue;
            }
            match self.taps.states.wait_next(Duration::from_millis(20)) {
                Ok(Some(s)) => {
                    self.states.push(s);
                    last_news = Instant::now();
                }
                Ok(None) => {}
                // Ctrl-C lands here while waiting: end the run, keep the recording.
                Err(link::LinkError::Interrupted { .. }) => return Ok(RunEnd::Interrupted),
                Err(e) => return Ok(RunEnd::ChildFailed(format!("recorder: {e}"))),
            }
        }
    }

    /// Everything queued on the five topics; true when anything came.
    fn drain_all(&mut self) -> Result<bool> {
        let mut news = drain(&self.taps.states, &mut self.states)?;
        news |= drain(&self.taps.inputs, &mut self.inputs)?;
        news |= drain(&self.taps.windows, &mut self.windows)?;
        news |= drain(&self.taps.plans, &mut self.plans)?;
        news |= drain(&self.taps.growth_plans, &mut self.growth_plans)?;
        news |= drain(&self.taps.estimates, &mut self.estimates)?;
        Ok(news)
    }

    /// Memory samples at 10 % and 99 % of the run, and the progress bar.
    fn on_news(&mut self) {
        let scenario = &self.req.scenario;
        let progress = self
            .states
            .last()
            .map_or(0.0, |s| s.sim_time / scenario.duration);
        if !self.rss_start_done && progress >= 0.1 {
            self.children.sample_rss(&mut self.memory, false);
            self.rss_start_done = true;
        }
        if !self.rss_end_done && progress >= 0.99 {
            self.children.sample_rss(&mut self.memory, true);
            self.rss_end_done = true;
        }
        if let Some(s) = self.states.last() {
            let err = (s.p_vector() - self.reference.position(s.sim_time)).norm();
            self.bar
                .set_position((s.sim_time / scenario.ts).round() as u64);
            self.bar
                .set_message(format!("{:.1} s, tip error {:.3} m", s.sim_time, err));
        }
    }

    fn final_seen(&self) -> bool {
        self.states.last().is_some_and(|s| s.has(PlantFlags::FINAL))
    }

    /// The final state came: let the children exit, then say whether the
    /// run stopped early at the goal.
    fn at_final_state(&mut self) -> RunEnd {
        self.children.finish(Duration::from_secs(5));
        if let Some(f) = self.children.failed() {
            return RunEnd::ChildFailed(f);
        }
        let scenario = &self.req.scenario;
        let s = self.states.last().expect("final state");
        let goal_reached =
            scenario.stop_at_goal && (s.sim_time / scenario.ts).round() < self.steps as f64;
        if goal_reached {
            RunEnd::GoalReached
        } else {
            RunEnd::Completed
        }
    }
}
