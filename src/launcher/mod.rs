//! `sprout run`: start the three processes under a fresh instance, record
//! every message, and write the same outputs as `sprout sim` (plus message
//! latencies in realtime mode).
//!
//! `children` starts and stops the processes, `recorder` records their
//! messages, `samples` turns a recording into samples and latencies, `csv`
//! writes every message.

mod children;
mod csv;
mod recorder;
mod samples;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;
use sprout_common::Scenario;

use crate::metrics::Metrics;
use crate::report::{Summary, human_summary, write_trajectory_csv};
use crate::sim::{Ended, SimResult};
use sprout_node::Clock;

pub use children::{PinnedCpus, RT_PRIORITY, ResidentMemory, pinned_cpus};
pub use csv::{CsvWriters, write_messages_csv};
pub use recorder::{Recording, record};
pub(crate) use recorder::{Taps, drain};
pub use samples::{Latencies, input_taken_ns, latencies, samples, states_lost};

/// What `sprout run` was asked to do.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// Built-in name or path, passed on to the children.
    pub scenario_arg: String,
    /// The scenario itself (the launcher needs its duration, Ts, reference).
    pub scenario: Scenario,
    /// Simulated (as fast as possible) or realtime.
    pub clock: Clock,
    /// Output directory.
    pub out: PathBuf,
    /// Instance name; `None` picks a fresh one.
    pub instance: Option<String>,
    /// Override of the horizon N, passed on to the controller.
    pub horizon: Option<usize>,
    /// Override of the solve mode, passed on to the controller.
    pub solve_mode: Option<String>,
    /// Override of the plant's rate (Hz).
    pub plant_rate_hz: Option<f64>,
    /// Realtime plant busy-polls (`sprout-plant --spin`).
    pub plant_spin: bool,
    /// Pin the plant and the controller to CPUs of their own (the last two).
    pub pin: bool,
    /// Run the controller at SCHED_FIFO (`--fifo`).
    pub rt: bool,
    /// Rate of the reference windows (Hz).
    pub reference_rate_hz: f64,
    /// Seconds without any message before the run is given up.
    pub peer_timeout: f64,
    /// Show a progress bar.
    pub progress: bool,
    /// Render PNG plots next to the recording.
    pub plots: bool,
    /// Directory holding the `sprout-plant`, `sprout-reference` and
    /// `sprout-controller` binaries.
    pub bin_dir: PathBuf,
    /// Serve the run live to Foxglove on this `HOST:PORT` (a `sprout
    /// record --foxglove` beside the roles, its recording in
    /// `out/foxglove-live/`).
    pub foxglove: Option<String>,
    /// With `foxglove`: wait up to this long (s) for a viewer before the
    /// roles start.
    pub foxglove_wait: Option<f64>,
    /// Show the run on ROS 2 (`sprout-ros2` beside the roles).
    pub ros2: bool,
    /// With `ros2`: wait up to this long (s) for a ROS 2 subscriber before
    /// the roles start.
    pub ros2_wait: Option<f64>,
}

/// How a live run ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunEnd {
    /// The plant reached the scenario's duration.
    Completed,
    /// The run stopped early at the goal (`stop_at_goal`).
    GoalReached,
    /// SIGINT or SIGTERM; the recording is kept.
    Interrupted,
    /// A child exited with failure (which, and how).
    ChildFailed(String),
    /// No message for longer than the peer timeout.
    Timeout(String),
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
    windows_received: usize,
    /// Growth-planning attempts recorded (`growth_plan` topic).
    growth_plans_received: usize,
    /// Plant states missing from the recording (sequence gaps).
    states_lost: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    latency_us: Option<&'a Latencies>,
    /// Resident memory of each process at 10 % and 99 % of the run.
    resident_memory: &'a [ResidentMemory],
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
        layout: req.scenario.layout(),
        samples,
        ended,
        // The plant's estimator counts, as of its last state.
        sensing: rec.estimates.last().map(|e| crate::sim::Sensing {
            sensors: None,
            tips_fused: e.tips_fused,
            lengths_fused: e.lengths_fused,
            rejected: e.rejected,
            dropped: e.dropped,
        }),
    };
    let mut metrics = Metrics::compute(&req.scenario, &result);
    // The input message does not say which start a plan came from.
    metrics.basin_switches = None;
    let lat = if req.clock == Clock::Realtime {
        latencies(&rec).map(|mut l| {
            l.controller_phases = samples::controller_phases(&req.out.join(children::PHASES_CSV));
            l
        })
    } else {
        None
    };
    let states_lost = states_lost(&rec.states);
    std::fs::create_dir_all(&req.out)
        .with_context(|| format!("cannot create {}", req.out.display()))?;
    let summary = RunSummary {
        base: Summary::new(&req.scenario, &result, &metrics, None).with_planner(&rec.growth_plans),
        clock: req.clock.as_str(),
        instance: &rec.instance,
        run_end: &rec.end,
        states_received: rec.states.len(),
        inputs_received: rec.inputs.len(),
        windows_received: rec.windows.len(),
        growth_plans_received: rec.growth_plans.len(),
        states_lost,
        latency_us: lat.as_ref(),
        resident_memory: &rec.memory,
    };
    let csv = req.out.join("trajectory.csv");
    let json = req.out.join("summary.json");
    write_trajectory_csv(&csv, &result, &req.scenario)?;
    write_messages_csv(&req.out, &rec, &req.scenario.layout())?;
    let (mcap, _) = crate::recording::convert::write_run(&req.out, &req.scenario, &rec)?;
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
        for (name, p) in l.controller_phases.iter().flat_map(|c| c.rows()) {
            text.push_str(&format!(
                "  period  {name:<20} p50 {:>9.1} µs  p99 {:>9.1} µs  max {:>9.1} µs\n",
                p.p50, p.p99, p.max
            ));
        }
    }
    text.push_str(&format!(
        "  wrote {}, {} and {}\n",
        csv.display(),
        json.display(),
        mcap.display()
    ));
    if req.plots {
        let plots = crate::plots::Figures {
            samples: &result.samples,
            growth_plans: &rec.growth_plans,
        };
        for png in crate::plots::render_run(&req.out, &req.scenario, &plots)? {
            text.push_str(&format!("  wrote {}\n", png.display()));
        }
    }
    Ok((rec.end, text))
}

fn write_run_summary(path: &Path, summary: &RunSummary<'_>) -> Result<()> {
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

/// The directory of the running executable (where cargo puts the three
/// process binaries next to `sprout`).
pub fn default_bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the sprout executable")?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| anyhow!("executable has no parent directory"))
}
