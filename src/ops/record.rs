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
use sprout_ipc::link::Link;
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, Instance, PlantFlags, PlantState, PredictedPath, ReferenceWindow,
};
use sprout_node::log::{info, warn};

use crate::launcher::{CsvWriters, Taps, drain};
use crate::recording::convert::{Messages, setup, write_merged};
use crate::recording::live::LiveView;
use crate::recording::{McapRecorder, STATE_TOPIC, SceneSetup};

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
    /// Also serve every recorded message live to Foxglove (WebSocket, the
    /// channels of run.mcap) on HOST:PORT.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = crate::recording::live::DEFAULT_ADDR)]
    pub foxglove: Option<String>,
    /// With --foxglove: wait up to this long (s) for a viewer to subscribe
    /// to /plant/state before recording starts.
    #[arg(long, value_name = "SECONDS", requires = "foxglove")]
    pub foxglove_wait: Option<f64>,
    /// Lower this process's priority (nice 0–19), so that a recorder or
    /// live view on the robot's machine never preempts the loop.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: Option<i32>,
    /// Run at SCHED_IDLE: only when a core has nothing else to do (the
    /// loop's processes preempt it at once; under load it may fall behind
    /// and lose old messages, counted in record.json).
    #[arg(long, conflicts_with = "nice")]
    pub background: bool,
}

/// What one topic's sequence numbers say about a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SeqCount {
    /// Messages recorded.
    pub recorded: u64,
    /// First and last sequence number seen.
    pub first: Option<u64>,
    /// Last sequence number seen.
    pub last: Option<u64>,
    /// Sequence numbers skipped (gaps): messages published and not recorded.
    pub lost: u64,
    /// Times the numbering started over (a restarted publisher).
    pub restarts: u64,
}

impl SeqCount {
    /// Count one message numbered `seq`: a gap is lost messages, a step back a restart.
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
    /// The instance recorded.
    pub instance: String,
    /// Why the recording stopped.
    pub stopped: String,
    /// Plant states.
    pub states: SeqCount,
    /// Control inputs.
    pub inputs: SeqCount,
    /// Reference windows.
    pub windows: SeqCount,
    /// Predicted paths.
    pub plans: SeqCount,
    /// Growth-planning attempts (none with the planner off).
    pub growth_plans: SeqCount,
}

/// How often the recorder drains its queues (each holds 256 messages:
/// 0.25 s of 1 kHz plant states).
const POLL: Duration = Duration::from_millis(10);

/// Run `sprout record`; returns the summary (also in `record.json`).
pub fn record(args: &RecordArgs) -> Result<RecordSummary> {
    let instance = Instance::new(&args.instance).context("--instance")?;
    // Before any thread starts (the live view's too): they inherit it.
    if let Some(n) = args.nice {
        sprout_node::sched::lower_priority(n);
    }
    if args.background {
        sprout_node::sched::idle_policy().context("--background")?;
    }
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
    let taps = Taps::open(&link, false)?;
    let layout = scene.layout;
    let mut mcap = McapRecorder::create(
        &out.join("run.mcap"),
        scene,
        true,
        &[
            ("source", "sprout record".into()),
            ("instance", args.instance.clone()),
        ],
    )?;
    if let Some(addr) = &args.foxglove {
        mcap.attach_live(LiveView::start(addr)?)?;
        let at = mcap
            .live()
            .map(|l| l.addr().to_string())
            .unwrap_or_default();
        info!("Foxglove live view on ws://{at} (Open connection → Foxglove WebSocket)");
        if let Some(wait) = args.foxglove_wait {
            let seen = mcap.live().is_some_and(|l| {
                l.wait_for_viewer(STATE_TOPIC, Duration::from_secs_f64(wait.max(0.0)))
            });
            if seen {
                info!("a Foxglove viewer subscribed");
            } else {
                warn!("no Foxglove viewer subscribed within {wait} s; recording anyway");
            }
        }
    }
    info!(
        "recording instance {} into {}",
        args.instance,
        out.display()
    );
    let mut rec = Attached {
        args,
        out: &out,
        layout,
        taps: &taps,
        mcap,
        csv: None,
        started: Instant::now(),
        limit: args.duration.map(Duration::from_secs_f64),
        counts: [SeqCount::default(); 5],
        s: Vec::new(),
        w: Vec::new(),
        u: Vec::new(),
        p: Vec::new(),
        g: Vec::new(),
        held: Vec::new(),
        plans_flow: false,
    };
    let stopped = rec.until_stopped(&link)?;
    if let Some(csv) = rec.csv.as_mut() {
        csv.flush()?;
    }
    let (path, _) = rec.mcap.finish()?;
    let [states, inputs, windows, plans, growth_plans] = rec.counts;
    let summary = RecordSummary {
        instance: args.instance.clone(),
        stopped,
        states,
        inputs,
        windows,
        plans,
        growth_plans,
    };
    write_summary(&out, &summary)?;
    info!(
        "stopped: {}; recorded {} states ({} lost), {} inputs ({} lost), {} windows ({} lost), \
         {} plans ({} lost), {} growth plans ({} lost) into {}",
        summary.stopped,
        summary.states.recorded,
        summary.states.lost,
        summary.inputs.recorded,
        summary.inputs.lost,
        summary.windows.recorded,
        summary.windows.lost,
        summary.plans.recorded,
        summary.plans.lost,
        summary.growth_plans.recorded,
        summary.growth_plans.lost,
        path.display()
    );
    Ok(summary)
}

/// A recording attached to a running instance: its outputs, the counts
/// per topic and the messages of the current poll.
struct Attached<'a> {
    args: &'a RecordArgs,
    out: &'a Path,
    layout: SectionLayout,
    taps: &'a Taps,
    mcap: McapRecorder,
    /// The CSV columns follow the robot's section count, which the messages
    /// carry: the files are created at the first state or input (windows
    /// and paths wait in their queues until then).
    csv: Option<CsvWriters>,
    started: Instant,
    limit: Option<Duration>,
    /// States, inputs, windows, plans, growth plans.
    counts: [SeqCount; 5],
    s: Vec<PlantState>,
    w: Vec<ReferenceWindow>,
    u: Vec<ControlInput>,
    p: Vec<PredictedPath>,
    g: Vec<GrowthPlan>,
    /// Inputs whose predicted path (published right after them) has not
    /// arrived yet wait one poll, so their scene shows the path.
    held: Vec<ControlInput>,
    plans_flow: bool,
}

impl Attached<'_> {
    /// Poll until the final state, `--duration` or Ctrl-C; returns why it
    /// stopped.
    fn until_stopped(&mut self, link: &Link) -> Result<String> {
        loop {
            drain(&self.taps.states, &mut self.s)?;
            drain(&self.taps.windows, &mut self.w)?;
            drain(&self.taps.inputs, &mut self.u)?;
            drain(&self.taps.plans, &mut self.p)?;
            drain(&self.taps.growth_plans, &mut self.g)?;
            if self.csv.is_none() {
                let seen = self
                    .s
                    .first()
                    .map(|m| m.sections)
                    .or_else(|| self.u.first().map(|m| m.sections));
                let stopping = self.stop_reason(link).is_some();
                if seen.is_none() && !stopping {
                    std::thread::sleep(POLL);
                    continue;
                }
                self.csv = Some(open_csv(
                    self.out,
                    seen,
                    &self.layout,
                    self.args.scenario.is_some(),
                )?);
            }
            if self.write_poll()? {
                self.after_final_state()?;
                return Ok("the plant's final state".to_string());
            }
            if let Some(why) = self.stop_reason(link) {
                let rest = Messages {
                    inputs: &self.held,
                    ..Messages::default()
                };
                write_merged(&mut self.mcap, &rest)?;
                return Ok(why);
            }
            // Poll rather than wake per message: a 1 kHz wake-up would compete
            // with the loop it records for the cores.
            std::thread::sleep(POLL);
        }
    }

    fn stop_reason(&self, link: &Link) -> Option<String> {
        if link.termination_requested() {
            Some("interrupted (SIGINT/SIGTERM)".to_string())
        } else if self.limit.is_some_and(|l| self.started.elapsed() >= l) {
            Some(format!(
                "--duration {} s",
                self.args.duration.unwrap_or(0.0)
            ))
        } else {
            None
        }
    }

    /// Count, write to CSV and to the MCAP what this poll drained; true
    /// when it held the plant's final state.
    fn write_poll(&mut self) -> Result<bool> {
        let Some(csv) = self.csv.as_mut() else {
            unreachable!("created before the first write")
        };
        let mut final_seen = false;
        for m in &self.s {
            self.counts[0].see(m.seq);
            csv.state(m)?;
            final_seen |= m.has(PlantFlags::FINAL);
            if let Some(t) = Some(m.sim_time).filter(|t| t.is_finite()) {
                sprout_node::log::set_sim_time(t);
            }
        }
        rows(&mut self.counts[1], &self.u, |m| csv.input(m))?;
        rows(&mut self.counts[2], &self.w, |m| csv.window(m))?;
        rows(&mut self.counts[3], &self.p, |m| csv.plan(m))?;
        rows(&mut self.counts[4], &self.g, |m| csv.growth_plan(m))?;
        self.plans_flow |= !self.p.is_empty();
        let mut batch: Vec<ControlInput> = self.held.drain(..).chain(self.u.drain(..)).collect();
        if self.plans_flow && !final_seen {
            let covered = self.p.last().map_or(0, |m| m.seq);
            let split = batch.partition_point(|m| m.seq <= covered);
            self.held.extend(batch.drain(split..));
        }
        let poll = Messages {
            states: &self.s,
            windows: &self.w,
            growth_plans: &self.g,
            inputs: &batch,
            plans: &self.p,
        };
        write_merged(&mut self.mcap, &poll)?;
        self.s.clear();
        self.w.clear();
        self.p.clear();
        self.g.clear();
        Ok(final_seen)
    }

    /// The controller's answer to the state before FINAL may still be in
    /// flight: one more short drain.
    fn after_final_state(&mut self) -> Result<()> {
        std::thread::sleep(POLL);
        drain(&self.taps.inputs, &mut self.u)?;
        drain(&self.taps.plans, &mut self.p)?;
        drain(&self.taps.growth_plans, &mut self.g)?;
        let Some(csv) = self.csv.as_mut() else {
            unreachable!("created before the first write")
        };
        rows(&mut self.counts[1], &self.u, |m| csv.input(m))?;
        rows(&mut self.counts[3], &self.p, |m| csv.plan(m))?;
        rows(&mut self.counts[4], &self.g, |m| csv.growth_plan(m))?;
        let last = Messages {
            growth_plans: &self.g,
            inputs: &self.u,
            plans: &self.p,
            ..Messages::default()
        };
        write_merged(&mut self.mcap, &last)?;
        Ok(())
    }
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

fn write_summary(dir: &Path, summary: &RecordSummary) -> Result<()> {
    let path = dir.join("record.json");
    std::fs::write(&path, serde_json::to_string_pretty(summary)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}
