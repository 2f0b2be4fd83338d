//! `sprout record`: attach to a running instance (three hand-started
//! processes, a hardware bridge, a `sprout run`) and record every message
//! to `run.mcap` and the CSVs of `sprout run`, until the plant's final
//! state, `--duration` or Ctrl-C. Publishes nothing; the processes only
//! see one more subscriber (and log it as a peer).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;
use sprout_common::Scenario;
use sprout_common::sections::{MAX_SECTIONS, SectionLayout};
use sprout_ipc::link::{self, Link};
use sprout_ipc::msg::{
    ControlInput, Instance, PlantFlags, PlantState, PredictedPath, ReferenceWindow,
};
use sprout_node::log::{info, warn};

use crate::launcher::CsvWriters;
use crate::recording::convert::{setup, write_merged};
use crate::recording::{McapRecorder, SceneSetup};

/// Record a running instance.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// The instance to record (`--instance` of its processes).
    #[arg(long)]
    pub instance: String,
    /// Output directory (default: `out/record-<instance>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Stop after this many seconds (default: at the plant's final state
    /// or Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// The scenario the instance runs (built-in name or file): only for the
    /// 3-D scene (obstacles; the proximal lengths of a multi-section body).
    #[arg(long)]
    pub scenario: Option<String>,
}

/// What one topic's sequence numbers say about a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SeqCount {
    /// Messages recorded.
    pub recorded: u64,
    /// First and last sequence number seen.
    pub first: Option<u64>,
    pub last: Option<u64>,
    /// Sequence numbers skipped (gaps): messages published and not recorded.
    pub lost: u64,
    /// Times the numbering started over (a restarted publisher).
    pub restarts: u64,
}

impl SeqCount {
    pub fn see(&mut self, seq: u64) {
        match self.last {
            Some(last) if seq <= last => self.restarts += 1,
            Some(last) => self.lost += seq - last - 1,
            None => self.first = Some(seq),
        }
        self.last = Some(seq);
        self.recorded += 1;
    }
}

/// `record.json`: why the recording stopped and what it holds.
#[derive(Debug, Clone, Serialize)]
pub struct RecordSummary {
    pub instance: String,
    pub stopped: String,
    pub states: SeqCount,
    pub inputs: SeqCount,
    pub windows: SeqCount,
    pub plans: SeqCount,
}

/// How often the recorder drains its queues (each holds 256 messages:
/// 0.25 s of 1 kHz plant states).
const POLL: Duration = Duration::from_millis(10);

/// Run `sprout record`; returns the summary (also in `record.json`).
pub fn record(args: &RecordArgs) -> Result<RecordSummary> {
    let instance = Instance::new(&args.instance).context("--instance")?;
    let scene = match &args.scenario {
        Some(s) => setup(&Scenario::load(s)?),
        None => SceneSetup::default(),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(format!("record-{}", args.instance)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    sprout_node::log::set_instance(&args.instance);
    let link = Link::open("record", &instance)?;
    let buffer = link::settings::SUBSCRIBER_MAX_BUFFER_SIZE;
    let states = link.subscriber_with_buffer::<PlantState>(buffer)?;
    let inputs = link.subscriber_with_buffer::<ControlInput>(buffer)?;
    let windows = link.subscriber_with_buffer::<ReferenceWindow>(buffer)?;
    let layout = scene.layout;
    let plans = link.subscriber_with_buffer::<PredictedPath>(buffer)?;
    let mut mcap = McapRecorder::create(
        &out.join("run.mcap"),
        scene,
        true,
        &[
            ("source", "sprout record".into()),
            ("instance", args.instance.clone()),
        ],
    )?;
    // The CSV columns follow the robot's section count, which the messages
    // carry: the files are created at the first state or input (windows and
    // paths wait in their queues until then).
    let mut csv: Option<CsvWriters> = None;
    info!(
        "recording instance {} into {}",
        args.instance,
        out.display()
    );
    let started = Instant::now();
    let limit = args.duration.map(Duration::from_secs_f64);
    let mut counts = [SeqCount::default(); 4];
    let (mut s, mut w, mut u, mut p) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // Inputs whose predicted path (published right after them) has not
    // arrived yet wait one poll, so their scene shows the path.
    let mut held: Vec<ControlInput> = Vec::new();
    let mut plans_flow = false;
    let stopped = loop {
        let mut final_seen = false;
        drain(&states, &mut s)?;
        drain(&windows, &mut w)?;
        drain(&inputs, &mut u)?;
        drain(&plans, &mut p)?;
        if csv.is_none() {
            let seen = s
                .first()
                .map(|m| m.sections)
                .or_else(|| u.first().map(|m| m.sections));
            let stopping =
                link.termination_requested() || limit.is_some_and(|l| started.elapsed() >= l);
            if seen.is_none() && !stopping {
                std::thread::sleep(POLL);
                continue;
            }
            csv = Some(open_csv(&out, seen, &layout, args.scenario.is_some())?);
        }
        let Some(csv) = csv.as_mut() else {
            unreachable!("created above")
        };
        for m in &s {
            counts[0].see(m.seq);
            csv.state(m)?;
            final_seen |= m.has(PlantFlags::FINAL);
            if let Some(t) = Some(m.sim_time).filter(|t| t.is_finite()) {
                sprout_node::log::set_sim_time(t);
            }
        }
        rows(&mut counts[1], &u, |m| csv.input(m))?;
        rows(&mut counts[2], &w, |m| csv.window(m))?;
        rows(&mut counts[3], &p, |m| csv.plan(m))?;
        plans_flow |= !p.is_empty();
        let mut batch: Vec<ControlInput> = held.drain(..).chain(u.drain(..)).collect();
        if plans_flow && !final_seen {
            let covered = p.last().map_or(0, |m| m.seq);
            let split = batch.partition_point(|m| m.seq <= covered);
            held.extend(batch.drain(split..));
        }
        write_merged(&mut mcap, &s, &w, &batch, &p)?;
        s.clear();
        w.clear();
        p.clear();
        if final_seen {
            // The controller's answer to the state before FINAL may still
            // be in flight: one more short drain.
            std::thread::sleep(POLL);
            drain(&inputs, &mut u)?;
            drain(&plans, &mut p)?;
            rows(&mut counts[1], &u, |m| csv.input(m))?;
            rows(&mut counts[3], &p, |m| csv.plan(m))?;
            write_merged(&mut mcap, &[], &[], &u, &p)?;
            break "the plant's final state".to_string();
        }
        let stop = if link.termination_requested() {
            Some("interrupted (SIGINT/SIGTERM)".to_string())
        } else if limit.is_some_and(|l| started.elapsed() >= l) {
            Some(format!("--duration {} s", args.duration.unwrap_or(0.0)))
        } else {
            None
        };
        if let Some(why) = stop {
            write_merged(&mut mcap, &[], &[], &held, &[])?;
            break why;
        }
        // Poll rather than wake per message: a 1 kHz wake-up would compete
        // with the loop it records for the cores.
        std::thread::sleep(POLL);
    };
    if let Some(csv) = csv.as_mut() {
        csv.flush()?;
    }
    let (path, _) = mcap.finish()?;
    let summary = RecordSummary {
        instance: args.instance.clone(),
        stopped,
        states: counts[0],
        inputs: counts[1],
        windows: counts[2],
        plans: counts[3],
    };
    write_summary(&out, &summary)?;
    info!(
        "stopped: {}; recorded {} states ({} lost), {} inputs ({} lost), {} windows ({} lost), \
         {} plans ({} lost) into {}",
        summary.stopped,
        summary.states.recorded,
        summary.states.lost,
        summary.inputs.recorded,
        summary.inputs.lost,
        summary.windows.recorded,
        summary.windows.lost,
        summary.plans.recorded,
        summary.plans.lost,
        path.display()
    );
    Ok(summary)
}

/// The CSV files for a robot of `seen` sections (the first message's
/// count), else of the scenario's `layout`. A count outside 1..=4 or one
/// that disagrees with `--scenario` is logged; the messages win.
fn open_csv(
    dir: &Path,
    seen: Option<u32>,
    layout: &SectionLayout,
    from_scenario: bool,
) -> Result<CsvWriters> {
    let sections = match seen {
        Some(n) if (1..=MAX_SECTIONS as u32).contains(&n) => {
            if from_scenario && n as usize != layout.sections() {
                warn!(
                    "the instance's robot has {n} sections, --scenario {}: the CSV columns \
                     follow the robot",
                    layout.sections()
                );
            }
            n as usize
        }
        Some(n) => {
            warn!(
                "the first message says {n} sections (not 1..={MAX_SECTIONS}): CSV columns for {}",
                layout.sections()
            );
            layout.sections()
        }
        None => layout.sections(),
    };
    CsvWriters::create(dir, sections)
}

/// Count each of `msgs` by its sequence number and write its CSV row.
fn rows<M: sprout_ipc::msg::Message>(
    count: &mut SeqCount,
    msgs: &[M],
    mut write: impl FnMut(&M) -> Result<()>,
) -> Result<()> {
    for m in msgs {
        count.see(m.seq());
        write(m)?;
    }
    Ok(())
}

fn drain<M: sprout_ipc::msg::Message>(
    sub: &sprout_ipc::link::Subscriber<M>,
    into: &mut Vec<M>,
) -> Result<()> {
    while let Some(m) = sub.next()? {
        into.push(m);
    }
    Ok(())
}

fn write_summary(dir: &Path, summary: &RecordSummary) -> Result<()> {
    let path = dir.join("record.json");
    std::fs::write(&path, serde_json::to_string_pretty(summary)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}
