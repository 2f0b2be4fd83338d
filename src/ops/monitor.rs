//! `sprout monitor`: a live terminal view of a running instance — per topic
//! the rate and the age of the last message, the plant's flags, the tip
//! error, the solve time p50/p99 and the loop latencies over the last
//! seconds, the growth planner's status and the age of its plan, and the
//! last safety episodes. A listener only.
//!
//! [`Monitor`] digests messages with the time they were seen (so a test
//! feeds it recorded messages and a clock of its own); [`render`] draws it
//! into any ratatui frame (the terminal, or a `TestBackend` buffer).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, List, ListItem, Paragraph, Row, Table};
use sprout_controller::StepStatus;
use sprout_ipc::link::{self, Link};
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, Instance, PlannerStatus, PlantFlags, PlantState, PredictedPath,
    ReferenceWindow, now_ns,
};

/// Watch a running instance in the terminal.
#[derive(Debug, Clone, clap::Args)]
pub struct MonitorArgs {
    /// The instance to watch.
    #[arg(long)]
    pub instance: String,
    /// Statistics (rates, percentiles) over this many seconds.
    #[arg(long, default_value_t = 5.0)]
    pub window: f64,
    /// No terminal UI: watch for S seconds, then print one frame as text
    /// and exit (for scripts and logs).
    #[arg(long, value_name = "S")]
    pub snapshot: Option<f64>,
    /// Write the snapshot here instead of stdout.
    #[arg(long, requires = "snapshot")]
    pub snapshot_out: Option<PathBuf>,
}

/// How many episodes the view keeps.
const EPISODES: usize = 8;

/// One topic's recent receipts.
#[derive(Debug, Default)]
struct TopicStats {
    /// Receipt times (ns) within the window.
    seen: VecDeque<u64>,
    first_seen: Option<u64>,
    last_seen: Option<u64>,
    total: u64,
}

impl TopicStats {
    fn see(&mut self, now: u64, window_ns: u64) {
        self.seen.push_back(now);
        self.first_seen.get_or_insert(now);
        self.last_seen = Some(now);
        self.total += 1;
        self.trim(now, window_ns);
    }
    fn trim(&mut self, now: u64, window_ns: u64) {
        while self
            .seen
            .front()
            .is_some_and(|&t| now.saturating_sub(t) > window_ns)
        {
            self.seen.pop_front();
        }
    }
    /// Messages per second over the window, or since the topic was first
    /// seen if that is shorter (a monitor just attached).
    fn rate(&self, now: u64, window_ns: u64) -> f64 {
        let Some(first) = self.first_seen else {
            return 0.0;
        };
        let span = now.saturating_sub(first).min(window_ns).max(1_000_000);
        self.seen.len() as f64 / (span as f64 * 1e-9)
    }
}

/// Everything the view shows, digested from messages.
#[derive(Debug)]
pub struct Monitor {
    /// The instance watched.
    pub instance: String,
    window_ns: u64,
    topics: [TopicStats; 5],
    state: Option<PlantState>,
    /// The newest growth-planning attempt (history delivers it on attach).
    growth: Option<GrowthPlan>,
    input: Option<ControlInput>,
    window: Option<ReferenceWindow>,
    /// (receipt ns, value) of solve times (µs) and latencies (µs).
    solve: VecDeque<(u64, f64)>,
    to_controller: VecDeque<(u64, f64)>,
    to_plant: VecDeque<(u64, f64)>,
    /// Recent inputs' publication stamps by seq (for controller → plant).
    input_stamps: VecDeque<(u64, u64)>,
    last_taken: u64,
    /// (sim time, text) of the last episodes, newest last.
    episodes: VecDeque<(f64, String)>,
    flags: PlantFlags,
    status: Option<StepStatus>,
    tip_error: Option<f64>,
}

fn push_window(q: &mut VecDeque<(u64, f64)>, now: u64, v: f64, window_ns: u64) {
    q.push_back((now, v));
    while q
        .front()
        .is_some_and(|&(t, _)| now.saturating_sub(t) > window_ns)
    {
        q.pop_front();
    }
}

/// p50 and p99 of the values.
fn p50_p99(q: &VecDeque<(u64, f64)>) -> Option<(f64, f64)> {
    if q.is_empty() {
        return None;
    }
    let mut v: Vec<f64> = q
        .iter()
        .map(|&(_, x)| x)
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Some((at(0.5), at(0.99)))
}

/// The reference tip at `t` from a window (linear between its samples,
/// held before the first and after the last).
fn reference_at(w: &ReferenceWindow, t: f64) -> Option<[f64; 3]> {
    let n = w.len();
    if n == 0 || w.dt.is_nan() || w.dt <= 0.0 {
        return None;
    }
    let x = (t - w.time_of(0)) / w.dt;
    let i = x.floor().clamp(0.0, (n - 1) as f64) as usize;
    let j = (i + 1).min(n - 1);
    let f = (x - i as f64).clamp(0.0, 1.0);
    let (a, b) = (w.samples[i], w.samples[j]);
    Some([0, 1, 2].map(|k| a[k] + f * (b[k] - a[k])))
}

impl Monitor {
    /// An empty view of `instance`, rates over the last `window_s` seconds.
    pub fn new(instance: &str, window_s: f64) -> Self {
        Self {
            instance: instance.to_string(),
            window_ns: (window_s.max(0.1) * 1e9) as u64,
            topics: Default::default(),
            state: None,
            growth: None,
            input: None,
            window: None,
            solve: VecDeque::new(),
            to_controller: VecDeque::new(),
            to_plant: VecDeque::new(),
            input_stamps: VecDeque::new(),
            last_taken: 0,
            episodes: VecDeque::new(),
            flags: PlantFlags::NONE,
            status: None,
            tip_error: None,
        }
    }

    fn episode(&mut self, t: f64, text: String) {
        self.episodes.push_back((t, text));
        while self.episodes.len() > EPISODES {
            self.episodes.pop_front();
        }
    }

    /// A plant state seen at `now` (CLOCK_MONOTONIC ns).
    pub fn state(&mut self, m: &PlantState, now: u64) {
        self.topics[0].see(now, self.window_ns);
        let flags = m.flags();
        let t = m.sim_time;
        for (flag, begin, end) in [
            (
                PlantFlags::STALE_INPUT,
                "watchdog: safe input u = 0 (no fresh input)",
                "watchdog cleared: input fresh again",
            ),
            (
                PlantFlags::DEVICE_STALE,
                "device stale: no current measurement",
                "device measurement current again",
            ),
            (
                PlantFlags::NO_INPUT_YET,
                "waiting for the first input",
                "first input taken",
            ),
        ] {
            match (self.flags.contains(flag), flags.contains(flag)) {
                (false, true) => self.episode(t, begin.into()),
                (true, false) => self.episode(t, end.into()),
                _ => {}
            }
        }
        if flags.contains(PlantFlags::FINAL) && !self.flags.contains(PlantFlags::FINAL) {
            self.episode(t, "final state: the run ended".into());
        }
        self.flags = flags;
        if m.input_seq != 0 && m.input_seq != self.last_taken {
            self.last_taken = m.input_seq;
            if let Some(&(_, stamp)) = self.input_stamps.iter().find(|(s, _)| *s == m.input_seq) {
                let us = m.input_received_ns.saturating_sub(stamp) as f64 * 1e-3;
                push_window(&mut self.to_plant, now, us, self.window_ns);
            }
        }
        self.tip_error = self
            .window
            .as_ref()
            .and_then(|w| reference_at(w, t))
            .map(|r| (0..3).map(|k| (m.p[k] - r[k]).powi(2)).sum::<f64>().sqrt());
        self.state = Some(*m);
    }

    /// A controller input seen at `now`.
    pub fn input(&mut self, m: &ControlInput, now: u64) {
        self.topics[1].see(now, self.window_ns);
        push_window(&mut self.solve, now, m.solve_time_us, self.window_ns);
        let s2c = m.state_to_controller_ns() as f64 * 1e-3;
        push_window(&mut self.to_controller, now, s2c, self.window_ns);
        self.input_stamps.push_back((m.seq, m.stamp_ns));
        while self.input_stamps.len() > 64 {
            self.input_stamps.pop_front();
        }
        let status = StepStatus::from_code(m.status);
        let was = self.status.is_some_and(|s| s.is_fallback());
        if status.is_fallback() && self.status != Some(status) {
            self.episode(m.sim_time, format!("controller: {}", status.name()));
        } else if was && !status.is_fallback() {
            self.episode(m.sim_time, format!("controller: {} again", status.name()));
        }
        self.status = Some(status);
        self.input = Some(*m);
    }

    /// A reference window seen at `now`.
    pub fn window(&mut self, m: &ReferenceWindow, now: u64) {
        self.topics[2].see(now, self.window_ns);
        self.window = Some(*m);
    }

    /// A predicted path seen at `now`.
    pub fn plan(&mut self, _m: &PredictedPath, now: u64) {
        self.topics[3].see(now, self.window_ns);
    }

    /// A growth-planning attempt seen at `now`.
    pub fn growth_plan(&mut self, m: &GrowthPlan, now: u64) {
        self.topics[4].see(now, self.window_ns);
        self.growth = Some(*m);
    }

    /// The planner line: the last attempt's status and how long ago it was
    /// made, on the run clock (the plant's time) when a state was seen,
    /// else by the message's stamp.
    fn planner_line(&self, now: u64) -> String {
        let Some(g) = &self.growth else {
            return "growth planner – (no attempt seen: planner off or not started)".into();
        };
        let age = match self.state.map(|s| s.sim_time).filter(|t| t.is_finite()) {
            Some(t) => (t - g.made_at).max(0.0),
            None => now.saturating_sub(g.stamp_ns) as f64 * 1e-9,
        };
        let status = g.status();
        let timing = format!("planned in {:.1} ms", g.planning_time * 1e3);
        match status {
            PlannerStatus::Found => format!(
                "growth planner found  plan age {age:.2} s (made at t {:.2} s, {:.2} s of motion, {timing})",
                g.made_at, g.duration
            ),
            _ => format!(
                "growth planner {}{}  {age:.2} s ago ({timing}); reference = goal",
                status.name(),
                if g.reason().is_empty() {
                    String::new()
                } else {
                    format!(" ({})", g.reason())
                }
            ),
        }
    }

    /// Forget receipts older than the window at `now` (rates decay when a
    /// topic goes silent).
    pub fn tick(&mut self, now: u64) {
        for t in &mut self.topics {
            t.trim(now, self.window_ns);
        }
    }

    fn window_s(&self) -> f64 {
        self.window_ns as f64 * 1e-9
    }
}

fn fmt_pair(p: Option<(f64, f64)>, unit: &str) -> String {
    p.map_or("–".into(), |(a, b)| {
        format!("p50 {a:.0} {unit}  p99 {b:.0} {unit}")
    })
}

/// Draw the view of `m` at `now` into `f`.
pub fn render(f: &mut Frame<'_>, m: &Monitor, now: u64) {
    let [top, middle, bottom] = Layout::vertical([
        Constraint::Length(8),
        Constraint::Length(9),
        Constraint::Min(4),
    ])
    .areas(f.area());
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let rows = [
        ("state", 0),
        ("input", 1),
        ("reference", 2),
        ("plan", 3),
        ("growth plan", 4),
    ]
    .map(|(name, i)| {
        let t = &m.topics[i];
        let age = t.last_seen.map_or("never".to_string(), |s| {
            format!("{:.3} s", now.saturating_sub(s) as f64 * 1e-9)
        });
        Row::new(vec![
            name.to_string(),
            format!("{:.1} Hz", t.rate(now, m.window_ns)),
            age,
            t.total.to_string(),
        ])
    });
    let table = Table::new(
        rows,
        [
            Constraint::Length(12),
            Constraint::Length(12),
            Constraint::Length(12),
            Constraint::Min(8),
        ],
    )
    .header(Row::new(vec!["topic", "rate", "last seen", "messages"]).style(bold))
    .block(Block::default().borders(Borders::ALL).title(format!(
        " sprout monitor · instance {} · last {:.0} s (q quits) ",
        m.instance,
        m.window_s()
    )));
    f.render_widget(table, top);

    let flags: Vec<_> = m.flags.names().collect();
    let t = m
        .state
        .map_or("–".into(), |s| format!("{:.3} s", s.sim_time));
    let tip = m.state.map_or("–".into(), |s| {
        format!("[{:.3}, {:.3}, {:.3}] m", s.p[0], s.p[1], s.p[2])
    });
    let err = m
        .tip_error
        .map_or("–".into(), |e| format!("{:.1} mm", e * 1e3));
    let status = m.status.map_or("–", StepStatus::name);
    let u = m.input.map_or("–".into(), |i| {
        let dof = (2 * i.sections() + 1).min(i.u.len());
        let entries: Vec<String> = i.u[..dof].iter().map(|v| format!("{v:.4}")).collect();
        format!("[{}]", entries.join(", "))
    });
    let lines = vec![
        Line::from(format!("plant t {t}  tip {tip}  tip error {err}")),
        Line::from(format!(
            "flags {}",
            if flags.is_empty() {
                "none".into()
            } else {
                flags.join(" | ")
            }
        )),
        Line::from(format!("controller status {status}  u {u}")),
        Line::from(format!("solve time {}", fmt_pair(p50_p99(&m.solve), "µs"))),
        Line::from(format!(
            "state → controller {}",
            fmt_pair(p50_p99(&m.to_controller), "µs")
        )),
        Line::from(format!(
            "input → plant {}",
            fmt_pair(p50_p99(&m.to_plant), "µs")
        )),
        Line::from(m.planner_line(now)),
    ];
    f.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" loop ")),
        middle,
    );
    let items: Vec<ListItem> = if m.episodes.is_empty() {
        vec![ListItem::new("none")]
    } else {
        m.episodes
            .iter()
            .rev()
            .map(|(t, s)| ListItem::new(format!("t = {t:>9.3} s  {s}")))
            .collect()
    };
    f.render_widget(
        List::new(items).block(
            Block::default()
                .borders(Borders::ALL)
                .title(" safety episodes (newest first) "),
        ),
        bottom,
    );
}

/// A rendered buffer as plain text, one line per row.
pub fn buffer_text(buf: &ratatui::buffer::Buffer) -> String {
    let w = buf.area.width as usize;
    let mut out = String::new();
    for (i, cell) in buf.content.iter().enumerate() {
        out.push_str(cell.symbol());
        if (i + 1) % w == 0 {
            out.push('\n');
        }
    }
    out
}

/// The subscribers of a monitor (or an echo): a listener only.
struct Ports {
    _link: Link,
    // Taps: the monitor polls, and adds no wake-up to the loop's publishes.
    states: sprout_ipc::link::Tap<PlantState>,
    inputs: sprout_ipc::link::Tap<ControlInput>,
    windows: sprout_ipc::link::Tap<ReferenceWindow>,
    plans: sprout_ipc::link::Tap<PredictedPath>,
    growth_plans: sprout_ipc::link::Tap<GrowthPlan>,
}

impl Ports {
    fn open(instance: &str) -> Result<Self> {
        let instance = Instance::new(instance).context("--instance")?;
        let link = Link::open("monitor", &instance)?;
        let n = link::settings::SUBSCRIBER_MAX_BUFFER_SIZE;
        Ok(Self {
            states: link.tap(n)?,
            inputs: link.tap(n)?,
            windows: link.tap(n)?,
            plans: link.tap(n)?,
            growth_plans: link.tap(n)?,
            _link: link,
        })
    }

    fn drain(&self, m: &mut Monitor) -> Result<()> {
        while let Some(s) = self.windows.next()? {
            m.window(&s, now_ns());
        }
        while let Some(s) = self.inputs.next()? {
            m.input(&s, now_ns());
        }
        while let Some(s) = self.states.next()? {
            m.state(&s, now_ns());
        }
        while let Some(s) = self.plans.next()? {
            m.plan(&s, now_ns());
        }
        while let Some(s) = self.growth_plans.next()? {
            m.growth_plan(&s, now_ns());
        }
        Ok(())
    }
}

/// Run `sprout monitor`.
pub fn monitor(args: &MonitorArgs) -> Result<()> {
    let ports = Ports::open(&args.instance)?;
    let mut m = Monitor::new(&args.instance, args.window);
    if let Some(secs) = args.snapshot {
        let end = now_ns() + (secs.max(0.0) * 1e9) as u64;
        while now_ns() < end && !ports._link.termination_requested() {
            ports.drain(&mut m)?;
            std::thread::sleep(Duration::from_millis(10));
        }
        ports.drain(&mut m)?;
        let now = now_ns();
        m.tick(now);
        let mut term = ratatui::Terminal::new(ratatui::backend::TestBackend::new(100, 24))?;
        term.draw(|f| render(f, &m, now))?;
        let text = buffer_text(term.backend().buffer());
        match &args.snapshot_out {
            Some(p) => {
                std::fs::write(p, text).with_context(|| format!("cannot write {}", p.display()))?
            }
            None => print!("{text}"),
        }
        return Ok(());
    }
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
    let mut term = ratatui::try_init().context("cannot open the terminal")?;
    let result = (|| -> Result<()> {
        loop {
            ports.drain(&mut m)?;
            let now = now_ns();
            m.tick(now);
            term.draw(|f| render(f, &m, now))?;
            if event::poll(Duration::from_millis(200))?
                && let Event::Key(k) = event::read()?
            {
                let ctrl_c =
                    k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                    return Ok(());
                }
            }
            if ports._link.termination_requested() {
                return Ok(());
            }
        }
    })();
    ratatui::restore();
    result
}
