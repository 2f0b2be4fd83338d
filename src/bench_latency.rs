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
//! Percentiles come from HdrHistogram (ns resolution, 3 significant digits).
//! Writes `DIR/latency.json` and `DIR/latency.png` and prints a table.

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::ValueEnum;
use hdrhistogram::Histogram;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use serde::Serialize;
use sprout_common::Scenario;
use sprout_ipc::link::{self, Ipc, Link};
use sprout_ipc::msg::{
    ControlInput, Instance, Message, PlantFlags, PlantState, ReferenceWindow, now_ns,
};

use crate::launcher::{self, Recording, RunRequest};
use sprout_node::Clock;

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

// ------------------------------------------------------------ messages --

/// Which message a raw test sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum)]
pub enum MsgKind {
    State,
    Input,
    Reference,
}

impl MsgKind {
    pub const ALL: [MsgKind; 3] = [MsgKind::State, MsgKind::Input, MsgKind::Reference];

    pub fn type_name(self) -> &'static str {
        match self {
            MsgKind::State => "PlantState",
            MsgKind::Input => "ControlInput",
            MsgKind::Reference => "ReferenceWindow",
        }
    }

    fn arg(self) -> &'static str {
        match self {
            MsgKind::State => "state",
            MsgKind::Input => "input",
            MsgKind::Reference => "reference",
        }
    }

    fn bytes(self) -> usize {
        match self {
            MsgKind::State => size_of::<PlantState>(),
            MsgKind::Input => size_of::<ControlInput>(),
            MsgKind::Reference => size_of::<ReferenceWindow>(),
        }
    }
}

/// A message the bench can make with a given sequence number.
trait BenchMsg: Message {
    fn with_seq(seq: u64) -> Self;
}

impl BenchMsg for PlantState {
    fn with_seq(seq: u64) -> Self {
        Self { seq, ..Self::ZERO }
    }
}

impl BenchMsg for ControlInput {
    fn with_seq(seq: u64) -> Self {
        Self { seq, ..Self::ZERO }
    }
}

impl BenchMsg for ReferenceWindow {
    fn with_seq(seq: u64) -> Self {
        let mut w = Self::EMPTY;
        w.seq = seq;
        w.len = 64.min(sprout_common::scenario::MAX_HORIZON) as u32;
        for (k, s) in w.samples.iter_mut().enumerate() {
            *s = [k as f64; 6];
        }
        w
    }
}

/// The bytes of a `#[repr(C)]` message without padding holes (every field
/// is an integer or a float; the explicit `_reserved` fields fill the gaps).
fn as_bytes<M: BenchMsg>(m: &M) -> &[u8] {
    // SAFETY: M is a plain `#[repr(C)]` Copy struct of integers and floats
    // whose layout (no implicit padding) is pinned in sprout_ipc::msg.
    unsafe { std::slice::from_raw_parts((m as *const M).cast::<u8>(), size_of::<M>()) }
}

/// A message from its bytes (any bit pattern is a valid value).
fn from_bytes<M: BenchMsg>(b: &[u8]) -> M {
    assert_eq!(b.len(), size_of::<M>());
    // SAFETY: length checked; every field type accepts any bit pattern.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<M>()) }
}

// --------------------------------------------------------------- peers --

/// The transport a raw test uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum)]
pub enum Transport {
    Iceoryx2,
    Uds,
}

/// The hidden `sprout bench-peer`: the sending side of a raw test.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    pub transport: Transport,
    #[arg(long, value_enum)]
    pub msg: MsgKind,
    /// Messages to send (warm-up included).
    #[arg(long)]
    pub count: u64,
    #[arg(long)]
    pub interval_us: u64,
    /// iceoryx2 instance name.
    #[arg(long)]
    pub instance: Option<String>,
    /// Unix socket path.
    #[arg(long)]
    pub socket: Option<PathBuf>,
}

/// Sleep until `t` (for pacing; late is fine).
fn pace(t: Instant) {
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

/// Run the sender side.
pub fn run_peer(args: &PeerArgs) -> Result<()> {
    sprout_node::time::tight_timer_slack();
    match args.msg {
        MsgKind::State => peer_typed::<PlantState>(args),
        MsgKind::Input => peer_typed::<ControlInput>(args),
        MsgKind::Reference => peer_typed::<ReferenceWindow>(args),
    }
}

fn peer_typed<M: BenchMsg>(args: &PeerArgs) -> Result<()> {
    let interval = Duration::from_micros(args.interval_us);
    match args.transport {
        Transport::Iceoryx2 => {
            let name = args.instance.as_deref().context("--instance is required")?;
            let link = Link::open("benchpeer", &Instance::new(name)?)?;
            let publisher = link.publisher::<M>()?;
            publisher.update_connections()?;
            let start = Instant::now() + Duration::from_millis(20);
            for seq in 1..=args.count {
                pace(start + interval * (seq as u32));
                if link.termination_requested() {
                    bail!("bench-peer: terminated");
                }
                publisher.publish(&M::with_seq(seq))?;
            }
            // Let the receiver drain before the ports go away.
            std::thread::sleep(Duration::from_millis(50));
        }
        Transport::Uds => {
            let path = args.socket.as_deref().context("--socket is required")?;
            let deadline = Instant::now() + Duration::from_secs(5);
            let mut stream = loop {
                match UnixStream::connect(path) {
                    Ok(s) => break s,
                    Err(e) if Instant::now() > deadline => {
                        return Err(e).with_context(|| format!("connect {}", path.display()));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(2)),
                }
            };
            let start = Instant::now() + Duration::from_millis(20);
            for seq in 1..=args.count {
                pace(start + interval * (seq as u32));
                let mut m = M::with_seq(seq);
                m.set_stamp_ns(now_ns());
                stream.write_all(as_bytes(&m))?;
            }
            stream.flush()?;
        }
    }
    Ok(())
}

/// A sender process, killed and reaped on drop whatever happened.
struct Peer(Option<Child>);

impl Peer {
    fn spawn(exe: &Path, args: &[String]) -> Result<Self> {
        let child = Command::new(exe)
            .arg("bench-peer")
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {} bench-peer", exe.display()))?;
        Ok(Self(Some(child)))
    }

    /// `Some(success)` once the child has exited.
    fn exited(&mut self) -> Option<bool> {
        let child = self.0.as_mut()?;
        match child.try_wait() {
            Ok(Some(status)) => Some(status.success()),
            Ok(None) => None,
            Err(_) => Some(false),
        }
    }

    /// Wait up to `timeout` for a clean exit; kill otherwise.
    fn finish(mut self, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            match self.exited() {
                Some(true) => return Ok(()),
                Some(false) => bail!("bench-peer failed"),
                None => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        bail!("bench-peer did not exit within {timeout:?}")
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}

// ---------------------------------------------------------- receivers --

/// How the receiver waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Wake {
    /// Spin on a non-blocking receive.
    BusyPoll,
    /// Sleep until the kernel wakes the thread (WaitSet / blocking read).
    Event,
}

impl Wake {
    fn name(self) -> &'static str {
        match self {
            Wake::BusyPoll => "busy-poll",
            Wake::Event => "event-woken",
        }
    }
}

/// One-way latencies of one raw test.
struct Received {
    hist: Histogram<u64>,
    /// Measured messages that never arrived (sequence gaps).
    lost: u64,
}

fn new_hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

/// Bookkeeping shared by every receiver: what to record, when to stop.
struct Tally {
    hist: Histogram<u64>,
    warmup: u64,
    last: u64,
    newest: u64,
    received: u64,
}

impl Tally {
    fn new(warmup: u64, samples: u64) -> Self {
        Self {
            hist: new_hist(),
            warmup,
            last: warmup + samples,
            newest: 0,
            received: 0,
        }
    }

    fn take(&mut self, seq: u64, stamp: u64, now: u64) {
        if seq > self.warmup && seq <= self.last && seq > self.newest {
            self.hist
                .saturating_record(now.saturating_sub(stamp).max(1));
            self.received += 1;
        }
        self.newest = self.newest.max(seq);
    }

    fn done(&self) -> bool {
        self.newest >= self.last
    }

    fn finish(self) -> Received {
        Received {
            lost: (self.last - self.warmup) - self.received,
            hist: self.hist,
        }
    }
}

/// Bound on one raw test.
fn test_timeout(req: &LatencyRequest) -> Duration {
    let per = Duration::from_micros(req.interval_us.max(1) + 200);
    per * (req.samples + WARMUP) as u32 + Duration::from_secs(10)
}

fn peer_args(req: &LatencyRequest, transport: Transport, msg: MsgKind) -> Vec<String> {
    let t = match transport {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::Uds => "uds",
    };
    vec![
        "--transport".into(),
        t.into(),
        "--msg".into(),
        msg.arg().into(),
        "--count".into(),
        (req.samples + WARMUP).to_string(),
        "--interval-us".into(),
        req.interval_us.to_string(),
    ]
}

fn iox_test<M: BenchMsg>(req: &LatencyRequest, msg: MsgKind, wake: Wake) -> Result<Received> {
    let name = format!(
        "bench-{}-{}-{}",
        std::process::id(),
        msg.arg(),
        match wake {
            Wake::BusyPoll => "busy",
            Wake::Event => "event",
        }
    );
    let instance = Instance::new(&name)?;
    let link = Link::open("bench", &instance)?;
    let sub = link.subscriber_with_buffer::<M>(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;
    let mut args = peer_args(req, Transport::Iceoryx2, msg);
    args.extend(["--instance".into(), name.clone()]);
    let mut peer = Peer::spawn(&req.exe, &args)?;
    let deadline = Instant::now() + test_timeout(req);
    let mut tally = Tally::new(WARMUP, req.samples);
    let check = |peer: &mut Peer, tally: &Tally| -> Result<()> {
        if Instant::now() > deadline {
            bail!("{} {}: timed out", msg.type_name(), wake.name());
        }
        if peer.exited().is_some() && !sub.has_pending()? && !tally.done() {
            bail!(
                "{} {}: the sender exited after {} of {} messages",
                msg.type_name(),
                wake.name(),
                tally.newest,
                tally.last
            );
        }
        Ok(())
    };
    match wake {
        Wake::BusyPoll => {
            let mut spins = 0u32;
            while !tally.done() {
                match sub.next()? {
                    Some(m) => {
                        let now = now_ns();
                        tally.take(m.seq(), m.stamp_ns(), now);
                    }
                    None => {
                        spins = spins.wrapping_add(1);
                        if spins.is_multiple_of(8192) {
                            check(&mut peer, &tally)?;
                        }
                        std::hint::spin_loop();
                    }
                }
            }
        }
        Wake::Event => {
            let waitset = WaitSetBuilder::new()
                .create::<Ipc>()
                .map_err(|e| anyhow!("cannot create a WaitSet: {e:?}"))?;
            let _guard = waitset
                .attach_notification(&sub)
                .map_err(|e| anyhow!("cannot attach the listener: {e:?}"))?;
            let mut failure = None;
            while !tally.done() {
                waitset
                    .wait_and_process_once_with_timeout(
                        |_| {
                            if let Err(e) = sub.clear_wakeups() {
                                failure = Some(e);
                                return CallbackProgression::Stop;
                            }
                            loop {
                                match sub.next() {
                                    Ok(Some(m)) => {
                                        let now = now_ns();
                                        tally.take(m.seq(), m.stamp_ns(), now);
                                    }
                                    Ok(None) => break,
                                    Err(e) => {
                                        failure = Some(e);
                                        return CallbackProgression::Stop;
                                    }
                                }
                            }
                            CallbackProgression::Continue
                        },
                        Duration::from_millis(100),
                    )
                    .map_err(|e| anyhow!("WaitSet failed: {e:?}"))?;
                if let Some(e) = failure.take() {
                    return Err(e.into());
                }
                // Woken by the timeout: never leave a sample behind.
                while let Some(m) = sub.next()? {
                    let now = now_ns();
                    tally.take(m.seq(), m.stamp_ns(), now);
                }
                check(&mut peer, &tally)?;
            }
        }
    }
    peer.finish(Duration::from_secs(5))?;
    Ok(tally.finish())
}

fn uds_test<M: BenchMsg>(req: &LatencyRequest, msg: MsgKind, wake: Wake) -> Result<Received> {
    let path = std::env::temp_dir().join(format!(
        "sprout-bench-{}-{}-{}.sock",
        std::process::id(),
        msg.arg(),
        wake.name()
    ));
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).with_context(|| format!("bind {}", path.display()))?;
    struct Unlink<'a>(&'a Path);
    impl Drop for Unlink<'_> {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(self.0);
        }
    }
    let _unlink = Unlink(&path);
    let mut args = peer_args(req, Transport::Uds, msg);
    args.extend(["--socket".into(), path.display().to_string()]);
    let mut peer = Peer::spawn(&req.exe, &args)?;
    let deadline = Instant::now() + test_timeout(req);

    listener.set_nonblocking(true)?;
    let mut stream = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                if peer.exited().is_some() || Instant::now() > deadline {
                    bail!("uds {}: the sender never connected", msg.type_name());
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(e.into()),
        }
    };
    let size = size_of::<M>();
    let mut buf = vec![0u8; size];
    let mut filled = 0usize;
    let mut tally = Tally::new(WARMUP, req.samples);
    match wake {
        Wake::Event => {
            stream.set_nonblocking(false)?;
            stream.set_read_timeout(Some(Duration::from_millis(100)))?;
        }
        Wake::BusyPoll => stream.set_nonblocking(true)?,
    }
    let mut spins = 0u32;
    while !tally.done() {
        match stream.read(&mut buf[filled..]) {
            Ok(0) => bail!(
                "uds {} {}: the sender closed after {} of {} messages",
                msg.type_name(),
                wake.name(),
                tally.newest,
                tally.last
            ),
            Ok(n) => {
                filled += n;
                if filled == size {
                    let now = now_ns();
                    let m: M = from_bytes(&buf);
                    tally.take(m.seq(), m.stamp_ns(), now);
                    filled = 0;
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                spins = spins.wrapping_add(1);
                if wake == Wake::Event || spins.is_multiple_of(8192) {
                    if Instant::now() > deadline {
                        bail!("uds {} {}: timed out", msg.type_name(), wake.name());
                    }
                    if peer.exited() == Some(false) {
                        bail!("uds {} {}: the sender failed", msg.type_name(), wake.name());
                    }
                }
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    peer.finish(Duration::from_secs(5))?;
    Ok(tally.finish())
}

fn raw_test(
    req: &LatencyRequest,
    transport: Transport,
    msg: MsgKind,
    wake: Wake,
) -> Result<Received> {
    match (transport, msg) {
        (Transport::Iceoryx2, MsgKind::State) => iox_test::<PlantState>(req, msg, wake),
        (Transport::Iceoryx2, MsgKind::Input) => iox_test::<ControlInput>(req, msg, wake),
        (Transport::Iceoryx2, MsgKind::Reference) => iox_test::<ReferenceWindow>(req, msg, wake),
        (Transport::Uds, MsgKind::State) => uds_test::<PlantState>(req, msg, wake),
        (Transport::Uds, MsgKind::Input) => uds_test::<ControlInput>(req, msg, wake),
        (Transport::Uds, MsgKind::Reference) => uds_test::<ReferenceWindow>(req, msg, wake),
    }
}

// ------------------------------------------------------------- report --

/// Percentiles of one distribution (µs).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Dist {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p99_9: f64,
    pub max: f64,
    pub mean: f64,
}

impl Dist {
    fn of(h: &Histogram<u64>) -> Self {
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
    pub group: &'static str,
    pub label: String,
    pub hist: Histogram<u64>,
}

#[derive(Debug, Serialize)]
struct RawEntry {
    transport: &'static str,
    wake: &'static str,
    message: &'static str,
    bytes: usize,
    lost: u64,
    latency_us: Dist,
}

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
    pub const ALL: [LiveSetup; 2] = [LiveSetup::Default, LiveSetup::Pinned];
    fn name(self) -> &'static str {
        match self {
            LiveSetup::Default => "default",
            LiveSetup::Pinned => "pinned",
        }
    }
}

#[derive(Debug, Serialize)]
struct LiveReport {
    setup: LiveSetup,
    /// The controller at SCHED_FIFO (`--rt`; pinned setup, where
    /// permitted).
    rt: bool,
    /// CPU time taken by the host and by kdamond during the run.
    interference: Interference,
    /// The `sprout run` equivalent of this setup.
    command: String,
    scenario: String,
    seconds: f64,
    plant_rate_hz: f64,
    controller_ts_s: f64,
    run_end: String,
    states: usize,
    inputs: usize,
    states_lost: u64,
    /// State publication → controller read (µs).
    state_to_controller: Dist,
    /// Controller step wall time (µs).
    controller_compute: Dist,
    /// Input publication → plant takes it (µs).
    controller_to_plant: Dist,
    /// State publication → plant applies the answer (µs).
    full_loop: Dist,
    /// Full loop − compute, per input (µs).
    loop_overhead: Dist,
    /// |Δ publish stamp − 1/rate| between consecutive plant states (µs).
    plant_tick_jitter: Dist,
    /// |Δ input publish stamp − Ts| between consecutive inputs (µs; includes
    /// the variation of the solve time).
    controller_period_jitter: Dist,
    /// |Δ state read stamp − Ts| between consecutive inputs: the jitter of
    /// the controller's sampling instant (µs).
    controller_sample_jitter: Dist,
}

#[derive(Debug, Serialize)]
struct Target {
    name: String,
    target: String,
    measured: String,
    met: bool,
}

#[derive(Debug, Serialize)]
pub struct Machine {
    pub nproc: usize,
    pub cpu_model: String,
    pub kernel: String,
    pub clocksource: String,
    pub virtualised: bool,
    pub scheduling: String,
    /// /proc/loadavg when the bench started and when it ended (the machine
    /// is shared: other work on it shows up in the tails).
    pub loadavg_start: String,
    pub loadavg_end: String,
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    command: &'a str,
    machine: &'a Machine,
    samples_per_raw_test: u64,
    warmup_messages: u64,
    send_interval_us: u64,
    raw: Vec<RawEntry>,
    /// CPU time taken by the host and by kdamond during the raw tests.
    raw_interference: Interference,
    /// UDS p50 / iceoryx2 p50, same message and wake mode.
    p50_speedup_vs_uds: Vec<Speedup>,
    /// One live run per setup (empty with `--live-seconds 0`).
    live: Vec<LiveReport>,
    targets: Vec<Target>,
}

#[derive(Debug, Serialize)]
struct Speedup {
    message: &'static str,
    wake: &'static str,
    iceoryx2_p50_us: f64,
    uds_p50_us: f64,
    ratio: f64,
}

fn read_trim(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// CPU time the machine took from the measured processes during a test:
/// the hypervisor's steal time and the kernel's DAMON memory monitor
/// (`kdamond`, which runs for milliseconds at a time on some VMs). Where
/// the tails of a run come from, in numbers.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Interference {
    /// Steal time over all CPUs (ms, 10 ms resolution).
    pub steal_ms: f64,
    /// CPU time of kdamond threads (ms; 0 when DAMON is off).
    pub kdamond_ms: f64,
}

/// A reading of the counters behind [`Interference`].
#[derive(Debug, Clone, Copy)]
pub struct InterferenceMark {
    steal_ticks: Option<u64>,
    kdamond_ns: u64,
}

impl InterferenceMark {
    pub fn now() -> Self {
        let steal_ticks = std::fs::read_to_string("/proc/stat").ok().and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("cpu "))?;
            // cpu user nice system idle iowait irq softirq steal …
            line.split_whitespace().nth(8)?.parse().ok()
        });
        let mut kdamond_ns = 0;
        if let Ok(dir) = std::fs::read_dir("/proc") {
            for e in dir.flatten() {
                let path = e.path();
                let is_kdamond = std::fs::read_to_string(path.join("comm"))
                    .is_ok_and(|c| c.starts_with("kdamond"));
                if is_kdamond {
                    // schedstat: time on CPU (ns), wait time, timeslices
                    kdamond_ns += std::fs::read_to_string(path.join("schedstat"))
                        .ok()
                        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
                        .unwrap_or(0);
                }
            }
        }
        InterferenceMark {
            steal_ticks,
            kdamond_ns,
        }
    }

    pub fn since(&self, start: &InterferenceMark) -> Interference {
        // SAFETY: sysconf has no memory effects.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
        let steal = match (start.steal_ticks, self.steal_ticks) {
            (Some(a), Some(b)) => b.saturating_sub(a) as f64 * 1000.0 / hz,
            _ => f64::NAN,
        };
        Interference {
            steal_ms: steal,
            kdamond_ms: self.kdamond_ns.saturating_sub(start.kdamond_ns) as f64 * 1e-6,
        }
    }
}

pub fn machine(scheduling: String) -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu_model = cpuinfo
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .and_then(|r| r.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let virtualised = cpuinfo
        .lines()
        .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"));
    Machine {
        nproc: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_model,
        kernel: read_trim("/proc/sys/kernel/osrelease"),
        clocksource: read_trim("/sys/devices/system/clocksource/clocksource0/current_clocksource"),
        virtualised,
        scheduling,
        loadavg_start: read_trim("/proc/loadavg"),
        loadavg_end: String::new(),
    }
}

/// Switch this process between SCHED_FIFO 50 and SCHED_OTHER (best effort;
/// children started afterwards inherit it).
fn set_fifo(on: bool) {
    let (policy, prio) = if on {
        (libc::SCHED_FIFO, 50)
    } else {
        (libc::SCHED_OTHER, 0)
    };
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain syscall on this process with a valid parameter.
    unsafe {
        libc::sched_setscheduler(0, policy, &param);
    }
}

/// Try SCHED_FIFO for this process (inherited by its children).
fn try_sched_fifo() -> String {
    let param = libc::sched_param { sched_priority: 50 };
    // SAFETY: plain syscall on this process with a valid parameter.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        "SCHED_FIFO priority 50 (every process; busy-poll receivers at SCHED_OTHER)".into()
    } else {
        format!(
            "SCHED_OTHER (SCHED_FIFO refused: {})",
            std::io::Error::last_os_error()
        )
    }
}

// --------------------------------------------------------------- live --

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

fn live_run(req: &LatencyRequest, setup: LiveSetup) -> Result<(LiveReport, Vec<Series>)> {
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

// ---------------------------------------------------------------- run --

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
fn table(rows: &[(String, Dist)]) -> String {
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
    let mut raw = Vec::new();
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut p50 = std::collections::HashMap::new();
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
            let tname = match transport {
                Transport::Iceoryx2 => "iceoryx2",
                Transport::Uds => "unix socket",
            };
            let label = format!(
                "{tname} {} {} ({} B)",
                wake.name(),
                msg.type_name(),
                msg.bytes()
            );
            p50.insert((transport, msg, wake), dist.p50);
            rows.push((label.clone(), dist));
            raw.push(RawEntry {
                transport: tname,
                wake: wake.name(),
                message: msg.type_name(),
                bytes: msg.bytes(),
                lost: r.lost,
                latency_us: dist,
            });
            series.push(Series {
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

    if req.sched_fifo {
        set_fifo(true);
    }
    let raw_interference = InterferenceMark::now().since(&raw_mark);
    let mut live = Vec::new();
    if req.live_seconds > 0.0 {
        for setup in LiveSetup::ALL {
            let (report, s) = live_run(req, setup)
                .with_context(|| format!("live realtime run ({})", setup.name()))?;
            for x in s {
                rows.push((format!("live {}", x.label), Dist::of(&x.hist)));
                // The plot keeps the four latencies of the loop itself.
                if PLOTTED_LIVE.iter().any(|k| x.label.ends_with(k)) {
                    series.push(x);
                }
            }
            live.push(report);
        }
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
        targets,
    };
    let json = req.out.join("latency.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    let png = req.out.join("latency.png");
    crate::latency_plot::render(&png, &series, &machine)?;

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
    text.push_str(&table(&rows));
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
    text.push_str(&format!(
        "\nwrote {} and {} in {:.0} s\n",
        json.display(),
        png.display(),
        started.elapsed().as_secs_f64()
    ));
    Ok(text)
}

/// The live series drawn in latency.png (all are in the table and JSON).
const PLOTTED_LIVE: [&str; 4] = [
    "state → controller",
    "controller → plant",
    "loop overhead (full − compute)",
    "plant tick jitter (1 kHz)",
];

fn targets(raw: &[RawEntry], speedups: &[Speedup], live: &[LiveReport]) -> Vec<Target> {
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
