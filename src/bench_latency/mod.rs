//! `sprout bench latency`: how fast the messages move, measured on this
//! machine, and the same payloads over a Unix domain socket for comparison.
//!
//! 1. **Raw one-way latency** of each message type (`PlantState` 120 B,
//!    `ControlInput` 104 B, `ReferenceWindow` 3112 B). The sender is a second
//!    process (this binary re-executed as the hidden `sprout bench-peer`); it
//!    stamps `now_ns()` (CLOCK_MONOTONIC, one clock for every process) into
//!    the message right before sending, paced every `--interval-us`, so the
//!    figure is latency, not queueing. The receiver (this process) takes
//!    `now_ns() − stamp` right after reading the message:
//!    - iceoryx2 through `sprout_ipc::link` (what Sprout's processes use:
//!      loan, copy in, send, notify), received by **busy-polling**
//!      `Subscriber::next` or **event-woken**: asleep in an iceoryx2
//!      `WaitSet` on the topic's listener until the sender's notification;
//!    - a `UnixStream` with the same bytes in fixed-size frames: a blocking
//!      `read` (the event-woken analogue) and a non-blocking spin.
//! 2. **A live realtime run** of the three processes (`sprout::launcher`,
//!    tracking scenario shortened to `--live-seconds`, plant at 1 kHz):
//!    state → controller, controller compute, controller → plant, the full
//!    loop, the loop overhead (full loop − compute, per input), the plant's
//!    tick jitter |Δstamp − 1 ms| and the controller's period jitter.
//!
//! 3. **Through a gateway pair** (`sprout-gateway`, zenoh over TCP on
//!    127.0.0.1, the far end in a second iceoryx2 domain) beside the same
//!    exchange locally: one-way state latency and the state → input loop
//!    (`gateway.rs`); skipped when `sprout-gateway` is not built.
//!
//! Percentiles come from HdrHistogram (ns resolution, 3 significant digits).
//! Writes `DIR/latency.json` and `DIR/latency.png` and prints a table.

mod gateway;
mod host;
mod live;
mod peer;
mod raw;
mod report;

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};

pub use host::{Interference, InterferenceMark, Machine, machine};
pub use live::LiveSetup;
pub use peer::{MsgKind, PeerArgs, Transport, run_peer};
pub use report::{Dist, Series};

use host::{read_trim, set_fifo, try_sched_fifo};
use live::{LiveReport, live_run};
use raw::{Wake, raw_test};
use report::{RawEntry, Report, Speedup, table, targets};

/// Messages sent before the measured ones (connection set-up, page faults,
/// caches); not recorded.
pub const WARMUP: u64 = 200;

/// What `sprout bench latency` was asked to do.
#[derive(Debug, Clone)]
pub struct LatencyRequest {
    /// Measured messages per raw test.
    pub samples: u64,
    /// Gap between two sends of a raw test (µs).
    pub interval_us: u64,
    /// Length of the live realtime run (s); 0 skips it.
    pub live_seconds: f64,
    /// Directory of `latency.json` and `latency.png`.
    pub out: PathBuf,
    /// Run everything (this process and its children) under SCHED_FIFO.
    pub sched_fifo: bool,
    /// The live run's plant busy-polls (`sprout-plant --spin`).
    pub plant_spin: bool,
    /// The `sprout` executable (re-executed as the sender).
    pub exe: PathBuf,
    /// Directory of `sprout-plant`, `sprout-reference`, `sprout-controller`.
    pub bin_dir: PathBuf,
    /// The command line, for the report.
    pub command: String,
}

/// Run every measurement, write `latency.json` and `latency.png`, return
/// the text to print.
pub fn run(req: &LatencyRequest) -> Result<String> {
    if req.samples == 0 {
        bail!("--samples must be at least 1");
    }
    std::fs::create_dir_all(&req.out)
        .with_context(|| format!("cannot create {}", req.out.display()))?;
    let scheduling = if req.sched_fifo {
        try_sched_fifo()
    } else {
        "SCHED_OTHER (default)".into()
    };
    let mut machine = machine(scheduling);
    let started = Instant::now();

    let raw_mark = InterferenceMark::now();
    let mut table = Collected::default();
    let (raw, p50) = raw_tests(req, &mut table)?;
    let speedups = speedups(&p50);

    if req.sched_fifo {
        set_fifo(true);
    }
    let raw_interference = InterferenceMark::now().since(&raw_mark);
    let live = live_runs(req, &mut table)?;

    let gateway = gateway::gateway_test(req).context("gateway latency")?;
    for g in gateway.iter().flatten() {
        table
            .rows
            .push((format!("{}: one-way PlantState", g.setup), g.one_way_us));
        table
            .rows
            .push((format!("{}: loop state → input", g.setup), g.loop_us));
    }

    machine.loadavg_end = read_trim("/proc/loadavg");
    let targets = targets(&raw, &speedups, &live);
    let report = Report {
        command: &req.command,
        machine: &machine,
        samples_per_raw_test: req.samples,
        warmup_messages: WARMUP,
        send_interval_us: req.interval_us,
        raw,
        raw_interference,
        p50_speedup_vs_uds: speedups,
        live,
        gateway: gateway.as_deref(),
        targets,
    };
    let json = req.out.join("latency.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    let png = req.out.join("latency.png");
    crate::latency_plot::render(&png, &table.series, &machine)?;

    let mut text = summary(req, &report, &table.rows);
    text.push_str(&format!(
        "\nwrote {} and {} in {:.0} s\n",
        json.display(),
        png.display(),
        started.elapsed().as_secs_f64()
    ));
    Ok(text)
}

/// What goes into the printed table and into latency.png, in order.
#[derive(Default)]
struct Collected {
    rows: Vec<(String, Dist)>,
    series: Vec<Series>,
}

/// The p50 of each raw test, keyed by what it measured.
type P50s = HashMap<(Transport, MsgKind, Wake), f64>;

fn transport_name(transport: Transport) -> &'static str {
    match transport {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::Uds => "unix socket",
    }
}

/// Every transport × wake × message raw test, in the table's order.
fn raw_tests(req: &LatencyRequest, table: &mut Collected) -> Result<(Vec<RawEntry>, P50s)> {
    let mut raw = Vec::new();
    let mut p50 = HashMap::new();
    for (transport, wake) in [
        (Transport::Iceoryx2, Wake::BusyPoll),
        (Transport::Iceoryx2, Wake::Event),
        (Transport::Uds, Wake::BusyPoll),
        (Transport::Uds, Wake::Event),
    ] {
        // A spinning SCHED_FIFO receiver is throttled by the kernel (RT
        // bandwidth, 950 ms per s) and loses samples: spin at SCHED_OTHER.
        if req.sched_fifo {
            set_fifo(wake == Wake::Event);
        }
        for msg in MsgKind::ALL {
            let r = raw_test(req, transport, msg, wake).with_context(|| {
                format!("raw test {transport:?} {} {}", msg.type_name(), wake.name())
            })?;
            let dist = Dist::of(&r.hist);
            let tname = transport_name(transport);
            let label = format!(
                "{tname} {} {} ({} B)",
                wake.name(),
                msg.type_name(),
                msg.bytes()
            );
            p50.insert((transport, msg, wake), dist.p50);
            table.rows.push((label.clone(), dist));
            raw.push(RawEntry {
                transport: tname,
                wake: wake.name(),
                message: msg.type_name(),
                bytes: msg.bytes(),
                lost: r.lost,
                latency_us: dist,
            });
            table.series.push(Series {
                group: match (transport, wake) {
                    (Transport::Iceoryx2, Wake::BusyPoll) => "iceoryx2 busy-poll",
                    (Transport::Iceoryx2, Wake::Event) => "iceoryx2 event-woken",
                    (Transport::Uds, Wake::BusyPoll) => "unix socket spin",
                    (Transport::Uds, Wake::Event) => "unix socket blocking",
                },
                label,
                hist: r.hist,
            });
        }
    }
    Ok((raw, p50))
}

/// Unix socket p50 over iceoryx2 p50 for each message and wake mode.
fn speedups(p50: &P50s) -> Vec<Speedup> {
    let mut speedups = Vec::new();
    for wake in [Wake::BusyPoll, Wake::Event] {
        for msg in MsgKind::ALL {
            let i = p50[&(Transport::Iceoryx2, msg, wake)];
            let u = p50[&(Transport::Uds, msg, wake)];
            speedups.push(Speedup {
                message: msg.type_name(),
                wake: wake.name(),
                iceoryx2_p50_us: i,
                uds_p50_us: u,
                ratio: u / i,
            });
        }
    }
    speedups
}

/// One live realtime run per setup (none with `--live-seconds 0`).
fn live_runs(req: &LatencyRequest, table: &mut Collected) -> Result<Vec<LiveReport>> {
    let mut live = Vec::new();
    if req.live_seconds > 0.0 {
        for setup in LiveSetup::ALL {
            let (report, s) = live_run(req, setup)
                .with_context(|| format!("live realtime run ({})", setup.name()))?;
            for x in s {
                table
                    .rows
                    .push((format!("live {}", x.label), Dist::of(&x.hist)));
                // The plot keeps the four latencies of the loop itself.
                if PLOTTED_LIVE.iter().any(|k| x.label.ends_with(k)) {
                    table.series.push(x);
                }
            }
            live.push(report);
        }
    }
    Ok(live)
}

/// The printed text up to the "wrote" line: machine, table, ratios,
/// interference, gateway losses and targets.
fn summary(req: &LatencyRequest, report: &Report, rows: &[(String, Dist)]) -> String {
    let machine = report.machine;
    let mut text = format!(
        "machine: {} × {} ({}), kernel {}, clocksource {}, {}\n",
        machine.nproc,
        machine.cpu_model,
        if machine.virtualised {
            "virtualised"
        } else {
            "bare metal"
        },
        machine.kernel,
        machine.clocksource,
        machine.scheduling
    );
    text.push_str(&format!(
        "load average at start / end: {} / {}\n",
        machine.loadavg_start, machine.loadavg_end
    ));
    text.push_str(&format!(
        "raw tests: {} messages each after {} warm-up, one every {} µs, sender in a separate process\n\n",
        req.samples, WARMUP, req.interval_us
    ));
    text.push_str(&table(rows));
    text.push('\n');
    for s in &report.p50_speedup_vs_uds {
        text.push_str(&format!(
            "p50 unix socket / iceoryx2, {} {}: {:.1}×\n",
            s.wake, s.message, s.ratio
        ));
    }
    let line = |what: &str, i: &Interference| {
        format!(
            "{what}: host steal {:.0} ms, kdamond {:.1} ms of CPU\n",
            i.steal_ms, i.kdamond_ms
        )
    };
    text.push_str(&line(
        "taken during the raw tests",
        &report.raw_interference,
    ));
    for l in &report.live {
        text.push_str(&line(
            &format!("taken during the live run, {}", l.setup.name()),
            &l.interference,
        ));
    }
    match &report.gateway {
        Some(g) => {
            for e in g.iter().filter(|e| e.lost > 0) {
                text.push_str(&format!(
                    "{}: {} of {} exchanges unanswered within 100 ms\n",
                    e.setup, e.lost, e.exchanges
                ));
            }
        }
        None => text.push_str("gateway row skipped: sprout-gateway is not built\n"),
    }
    text.push('\n');
    for t in &report.targets {
        text.push_str(&format!(
            "[{}] {}: target {}, measured {}\n",
            if t.met { "met " } else { "MISS" },
            t.name,
            t.target,
            t.measured
        ));
    }
    text
}

/// The live series drawn in latency.png (all are in the table and JSON).
const PLOTTED_LIVE: [&str; 4] = [
    "state → controller",
    "controller → plant",
    "loop overhead (full − compute)",
    "plant tick jitter (1 kHz)",
];
