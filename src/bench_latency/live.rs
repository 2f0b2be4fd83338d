//! The live realtime runs: `sprout run` setups recorded through the
//! launcher, and the latencies and jitters taken from their stamps.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use hdrhistogram::Histogram;
use serde::Serialize;
use sprout_common::Scenario;
use sprout_ipc::msg::{ControlInput, PlantFlags, PlantState};
use sprout_node::Clock;

use super::LatencyRequest;
use super::host::{Interference, InterferenceMark};
use super::raw::new_hist;
use super::report::{Dist, Series};
use crate::launcher::{self, Recording, RunRequest};

/// How a live run is set up (`sprout run --clock realtime [--pin]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LiveSetup {
    /// As launched by default: nothing pinned, busy-polls yield the core.
    Default,
    /// `--pin`: plant and controller on CPUs of their own, and at
    /// SCHED_FIFO (`--rt`) where the machine allows it.
    Pinned,
}

impl LiveSetup {
    /// Every setup, in the order they run.
    pub const ALL: [LiveSetup; 2] = [LiveSetup::Default, LiveSetup::Pinned];
    pub(super) fn name(self) -> &'static str {
        match self {
            LiveSetup::Default => "default",
            LiveSetup::Pinned => "pinned",
        }
    }
}

#[derive(Debug, Serialize)]
pub(super) struct LiveReport {
    pub(super) setup: LiveSetup,
    /// The controller at SCHED_FIFO (`--rt`; pinned setup, where
    /// permitted).
    pub(super) rt: bool,
    /// CPU time taken by the host and by kdamond during the run.
    pub(super) interference: Interference,
    /// The `sprout run` equivalent of this setup.
    pub(super) command: String,
    pub(super) scenario: String,
    pub(super) seconds: f64,
    pub(super) plant_rate_hz: f64,
    pub(super) controller_ts_s: f64,
    pub(super) run_end: String,
    pub(super) states: usize,
    pub(super) inputs: usize,
    pub(super) states_lost: u64,
    /// State publication → controller read (µs).
    pub(super) state_to_controller: Dist,
    /// Controller step wall time (µs).
    pub(super) controller_compute: Dist,
    /// Input publication → plant takes it (µs).
    pub(super) controller_to_plant: Dist,
    /// State publication → plant applies the answer (µs).
    pub(super) full_loop: Dist,
    /// Full loop − compute, per input (µs).
    pub(super) loop_overhead: Dist,
    /// |Δ publish stamp − 1/rate| between consecutive plant states (µs).
    pub(super) plant_tick_jitter: Dist,
    /// |Δ input publish stamp − Ts| between consecutive inputs (µs; includes
    /// the variation of the solve time).
    pub(super) controller_period_jitter: Dist,
    /// |Δ state read stamp − Ts| between consecutive inputs: the jitter of
    /// the controller's sampling instant (µs).
    pub(super) controller_sample_jitter: Dist,
}

/// The tracking scenario, shortened to `seconds`, as a file for the children.
fn live_scenario(dir: &Path, seconds: f64) -> Result<(PathBuf, Scenario)> {
    let text = sprout_common::builtin::get("tracking").context("built-in tracking")?;
    let mut out = String::new();
    for line in text.lines() {
        if line.trim_start().starts_with("duration") {
            out.push_str(&format!("duration = {seconds:?}\n"));
        } else if line.trim_start().starts_with("name") && !out.contains("name =") {
            out.push_str("name = \"tracking-latency\"\n");
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    let path = dir.join(format!("sprout-latency-{}.toml", std::process::id()));
    std::fs::write(&path, &out).with_context(|| format!("cannot write {}", path.display()))?;
    let scenario = Scenario::from_toml(&out, &path.display().to_string())?;
    Ok((path, scenario))
}

fn hist_of(values: impl IntoIterator<Item = u64>) -> Histogram<u64> {
    let mut h = new_hist();
    for v in values {
        h.saturating_record(v.max(1));
    }
    h
}

/// The live figures of a recording (all from CLOCK_MONOTONIC stamps).
fn live_series(rec: &Recording, rate_hz: f64, ts: f64) -> Vec<(&'static str, Histogram<u64>)> {
    let taken = launcher::input_taken_ns(rec);
    let mut s2c = Vec::new();
    let mut compute = Vec::new();
    let mut c2p = Vec::new();
    let mut full = Vec::new();
    let mut overhead = Vec::new();
    for i in &rec.inputs {
        s2c.push(i.state_to_controller_ns());
        let solve_ns = (i.solve_time_us * 1e3).round().max(0.0) as u64;
        compute.push(solve_ns);
        if let Some(&rx) = taken.get(&i.seq) {
            c2p.push(rx.saturating_sub(i.stamp_ns));
            let loop_ns = rx.saturating_sub(i.state_stamp_ns);
            full.push(loop_ns);
            overhead.push(loop_ns.saturating_sub(solve_ns));
        }
    }
    let mut states: Vec<&PlantState> = rec.states.iter().collect();
    states.sort_by_key(|s| s.seq);
    states.dedup_by_key(|s| s.seq);
    let tick_ns = (1e9 / rate_hz).round() as i64;
    let tick_jitter = states
        .windows(2)
        .filter(|w| w[1].seq == w[0].seq + 1 && !w[1].has(PlantFlags::FINAL))
        .map(|w| ((w[1].stamp_ns as i64 - w[0].stamp_ns as i64) - tick_ns).unsigned_abs());
    let ts_ns = (ts * 1e9).round() as i64;
    let mut inputs: Vec<&ControlInput> = rec.inputs.iter().collect();
    inputs.sort_by_key(|i| i.seq);
    let consecutive = || inputs.windows(2).filter(|w| w[1].seq == w[0].seq + 1);
    let period = consecutive()
        .map(|w| ((w[1].stamp_ns as i64 - w[0].stamp_ns as i64) - ts_ns).unsigned_abs());
    let sample = consecutive().map(|w| {
        ((w[1].state_received_ns as i64 - w[0].state_received_ns as i64) - ts_ns).unsigned_abs()
    });
    vec![
        ("state → controller", hist_of(s2c)),
        ("controller compute", hist_of(compute)),
        ("controller → plant", hist_of(c2p)),
        ("full loop", hist_of(full)),
        ("loop overhead (full − compute)", hist_of(overhead)),
        ("plant tick jitter (1 kHz)", hist_of(tick_jitter)),
        ("controller period jitter", hist_of(period)),
        ("controller sample jitter", hist_of(sample)),
    ]
}

pub(super) fn live_run(
    req: &LatencyRequest,
    setup: LiveSetup,
) -> Result<(LiveReport, Vec<Series>)> {
    // The dedicated setup runs the controller at SCHED_FIFO where the
    // machine allows it (the --sched-fifo bench already runs everything so).
    let rt = setup == LiveSetup::Pinned && !req.sched_fifo && sprout_node::sched::fifo_permitted();
    let (path, scenario) = live_scenario(&std::env::temp_dir(), req.live_seconds)?;
    struct Remove(PathBuf);
    impl Drop for Remove {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    let _remove = Remove(path.clone());
    let rate_hz = scenario.plant.rate_hz;
    let ts = scenario.ts;
    let run = RunRequest {
        scenario_arg: path.display().to_string(),
        scenario: scenario.clone(),
        clock: Clock::Realtime,
        out: req.out.clone(),
        instance: Some(format!(
            "bench-{}-live-{}",
            std::process::id(),
            setup.name()
        )),
        horizon: None,
        solve_mode: None,
        plant_rate_hz: None,
        plant_spin: req.plant_spin,
        pin: setup == LiveSetup::Pinned,
        rt,
        reference_rate_hz: 20.0,
        peer_timeout: 10.0,
        progress: false,
        plots: false,
        bin_dir: req.bin_dir.clone(),
        foxglove: None,
        foxglove_wait: None,
        ros2: false,
        ros2_wait: None,
    };
    let mark = InterferenceMark::now();
    let rec = launcher::record(&run)?;
    let interference = InterferenceMark::now().since(&mark);
    if !matches!(
        rec.end,
        launcher::RunEnd::Completed | launcher::RunEnd::GoalReached
    ) {
        bail!("the live run did not finish: {:?}", rec.end);
    }
    let series = live_series(&rec, rate_hz, ts);
    let d = |i: usize| Dist::of(&series[i].1);
    let states_lost = launcher::states_lost(&rec.states);
    let report = LiveReport {
        setup,
        interference,
        rt,
        command: format!(
            "sprout run tracking --clock realtime{}{}{}",
            if setup == LiveSetup::Pinned {
                " --pin"
            } else {
                ""
            },
            if rt { " --rt" } else { "" },
            if req.plant_spin {
                " (plant with --spin)"
            } else {
                ""
            }
        ),
        scenario: format!("tracking, {} s realtime", req.live_seconds),
        seconds: req.live_seconds,
        plant_rate_hz: rate_hz,
        controller_ts_s: ts,
        run_end: format!("{:?}", rec.end),
        states: rec.states.len(),
        inputs: rec.inputs.len(),
        states_lost,
        state_to_controller: d(0),
        controller_compute: d(1),
        controller_to_plant: d(2),
        full_loop: d(3),
        loop_overhead: d(4),
        plant_tick_jitter: d(5),
        controller_period_jitter: d(6),
        controller_sample_jitter: d(7),
    };
    let series = series
        .into_iter()
        .map(|(label, hist)| Series {
            group: "live",
            label: format!("{}: {label}", setup.name()),
            hist,
        })
        .collect();
    Ok((report, series))
}
