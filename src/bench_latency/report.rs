//! What the bench reports: distributions, the JSON layout, the printed
//! table and the targets it checks.

use hdrhistogram::Histogram;
use serde::Serialize;

use super::gateway::GatewayEntry;
use super::host::{Interference, Machine};
use super::live::LiveReport;

/// Percentiles of one distribution (µs).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Dist {
    /// Values recorded.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile: the tail a 1 kHz loop meets every second.
    pub p99_9: f64,
    /// Largest value.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Dist {
    pub(super) fn of(h: &Histogram<u64>) -> Self {
        let us = |ns: u64| ns as f64 * 1e-3;
        if h.is_empty() {
            return Self {
                count: 0,
                p50: f64::NAN,
                p90: f64::NAN,
                p99: f64::NAN,
                p99_9: f64::NAN,
                max: f64::NAN,
                mean: f64::NAN,
            };
        }
        Self {
            count: h.len(),
            p50: us(h.value_at_quantile(0.50)),
            p90: us(h.value_at_quantile(0.90)),
            p99: us(h.value_at_quantile(0.99)),
            p99_9: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
            mean: h.mean() * 1e-3,
        }
    }
}

/// One distribution with its label and histogram (for the table and plot).
pub struct Series {
    /// The plot's group (one colour per transport and wake mode).
    pub group: &'static str,
    /// The table row's name.
    pub label: String,
    /// The latencies (ns).
    pub hist: Histogram<u64>,
}

#[derive(Debug, Serialize)]
pub(super) struct RawEntry {
    pub(super) transport: &'static str,
    pub(super) wake: &'static str,
    pub(super) message: &'static str,
    pub(super) bytes: usize,
    pub(super) lost: u64,
    pub(super) latency_us: Dist,
}

#[derive(Debug, Serialize)]
pub(super) struct Target {
    pub(super) name: String,
    pub(super) target: String,
    pub(super) measured: String,
    pub(super) met: bool,
}

#[derive(Debug, Serialize)]
pub(super) struct Report<'a> {
    pub(super) command: &'a str,
    pub(super) machine: &'a Machine,
    pub(super) samples_per_raw_test: u64,
    pub(super) warmup_messages: u64,
    pub(super) send_interval_us: u64,
    pub(super) raw: Vec<RawEntry>,
    /// CPU time taken by the host and by kdamond during the raw tests.
    pub(super) raw_interference: Interference,
    /// UDS p50 / iceoryx2 p50, same message and wake mode.
    pub(super) p50_speedup_vs_uds: Vec<Speedup>,
    /// One live run per setup (empty with `--live-seconds 0`).
    pub(super) live: Vec<LiveReport>,
    /// Local and through a gateway pair (`None`: sprout-gateway not built).
    pub(super) gateway: Option<&'a [GatewayEntry]>,
    pub(super) targets: Vec<Target>,
}

#[derive(Debug, Serialize)]
pub(super) struct Speedup {
    pub(super) message: &'static str,
    pub(super) wake: &'static str,
    pub(super) iceoryx2_p50_us: f64,
    pub(super) uds_p50_us: f64,
    pub(super) ratio: f64,
}

fn fmt_us(v: f64) -> String {
    if !v.is_finite() {
        "—".into()
    } else if v < 10.0 {
        format!("{v:.2}")
    } else if v < 1000.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

/// The printed table (also the README's).
pub(super) fn table(rows: &[(String, Dist)]) -> String {
    let width = rows
        .iter()
        .map(|(n, _)| n.chars().count())
        .max()
        .unwrap_or(10);
    let mut t = format!(
        "{:<width$}  {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}\n",
        "latency (µs)", "p50", "p90", "p99", "p99.9", "max", "n"
    );
    for (name, d) in rows {
        let pad = width - name.chars().count();
        t.push_str(&format!(
            "{name}{:pad$}  {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}\n",
            "",
            fmt_us(d.p50),
            fmt_us(d.p90),
            fmt_us(d.p99),
            fmt_us(d.p99_9),
            fmt_us(d.max),
            d.count
        ));
    }
    t
}

pub(super) fn targets(raw: &[RawEntry], speedups: &[Speedup], live: &[LiveReport]) -> Vec<Target> {
    let worst_p99 = |wake: &str| {
        raw.iter()
            .filter(|r| r.transport == "iceoryx2" && r.wake == wake)
            .map(|r| (r.latency_us.p99, r.message))
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap_or((f64::NAN, ""))
    };
    let mut out = Vec::new();
    for (wake, limit, name) in [
        ("busy-poll", 5.0, "iceoryx2 one-way p99, busy-polling"),
        ("event-woken", 30.0, "iceoryx2 one-way p99, event-woken"),
    ] {
        let (v, m) = worst_p99(wake);
        out.push(Target {
            name: name.into(),
            target: format!("≤ {limit} µs"),
            measured: format!("{} µs (worst message: {m})", fmt_us(v)),
            met: v <= limit,
        });
    }
    let worst = speedups
        .iter()
        .min_by(|a, b| a.ratio.total_cmp(&b.ratio))
        .map(|s| (s.ratio, s.wake, s.message))
        .unwrap_or((f64::NAN, "", ""));
    out.push(Target {
        name: "p50 speed-up over the Unix socket".into(),
        target: "≥ 5×".into(),
        measured: format!("{:.1}× (worst: {} {})", worst.0, worst.1, worst.2),
        met: worst.0 >= 5.0,
    });
    for l in live {
        out.push(Target {
            name: format!("full-loop overhead p99 (loop − solve), {}", l.setup.name()),
            target: "≤ 50 µs".into(),
            measured: format!("{} µs", fmt_us(l.loop_overhead.p99)),
            met: l.loop_overhead.p99 <= 50.0,
        });
        out.push(Target {
            name: format!("plant tick jitter p99 (1 kHz), {}", l.setup.name()),
            target: "≤ 100 µs".into(),
            measured: format!("{} µs", fmt_us(l.plant_tick_jitter.p99)),
            met: l.plant_tick_jitter.p99 <= 100.0,
        });
    }
    out
}
