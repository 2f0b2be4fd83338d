//! The recorder: claims an instance, starts the children and records every
//! state and input until the plant's final state (or a failure).

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use sprout_ipc::link::{self, Link, NodeFilter};
use sprout_ipc::msg::{
    ControlInput, Instance, PlantFlags, PlantState, PredictedPath, ReferenceWindow, now_ns,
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
    pub states: Vec<PlantState>,
    pub inputs: Vec<ControlInput>,
    /// Every reference window.
    pub windows: Vec<ReferenceWindow>,
    /// Every predicted path (one per input).
    pub plans: Vec<PredictedPath>,
    pub end: RunEnd,
    pub instance: String,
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

fn record_on_this_thread(req: &RunRequest) -> Result<Recording> {
    let instance_name = req.instance.clone().unwrap_or_else(fresh_instance);
    let instance = Instance::new(&instance_name)?;
    claim_instance(&instance)?;
    let link = Link::open("recorder", &instance)?;
    let state_sub =
        link.subscriber_with_buffer::<PlantState>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;
    let input_sub =
        link.subscriber_with_buffer::<ControlInput>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;
    let window_sub =
        link.subscriber_with_buffer::<ReferenceWindow>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;
    let plan_sub =
        link.subscriber_with_buffer::<PredictedPath>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;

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
    let mut windows: Vec<ReferenceWindow> = Vec::new();
    let mut plans: Vec<PredictedPath> = Vec::with_capacity(steps as usize + 1);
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
        while let Some(w) = window_sub.next()? {
            news = true;
            windows.push(w);
        }
        while let Some(p) = plan_sub.next()? {
            news = true;
            plans.push(p);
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
    while let Some(w) = window_sub.next()? {
        windows.push(w);
    }
    while let Some(p) = plan_sub.next()? {
        plans.push(p);
    }
    Ok(Recording {
        states,
        inputs,
        windows,
        plans,
        end,
        instance: instance_name,
        memory,
    })
}
