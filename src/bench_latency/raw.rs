//! The raw transport tests: iceoryx2 and a Unix socket, busy-polled or
//! event-woken, one message type at a time, the sender in a second process.

use std::io::{ErrorKind, Read};
use std::os::unix::net::UnixListener;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use hdrhistogram::Histogram;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use sprout_ipc::link::{self, Ipc, Link, Subscriber};
use sprout_ipc::msg::{ControlInput, Instance, PlantState, ReferenceWindow, now_ns};

use super::peer::{BenchMsg, MsgKind, Peer, Transport, from_bytes};
use super::{LatencyRequest, WARMUP};

/// How the receiver waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(super) enum Wake {
    /// Spin on a non-blocking receive.
    BusyPoll,
    /// Sleep until the kernel wakes the thread (WaitSet / blocking read).
    Event,
}

impl Wake {
    pub(super) fn name(self) -> &'static str {
        match self {
            Wake::BusyPoll => "busy-poll",
            Wake::Event => "event-woken",
        }
    }
}

/// One-way latencies of one raw test.
pub(super) struct Received {
    pub(super) hist: Histogram<u64>,
    /// Measured messages that never arrived (sequence gaps).
    pub(super) lost: u64,
}

pub(super) fn new_hist() -> Histogram<u64> {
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
    let mut check = |tally: &Tally| -> Result<()> {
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
        Wake::BusyPoll => iox_busy_poll(&sub, &mut tally, &mut check)?,
        Wake::Event => iox_event_woken(&sub, &mut tally, &mut check)?,
    }
    peer.finish(Duration::from_secs(5))?;
    Ok(tally.finish())
}

/// Spin on `next`, checking the deadline and the sender every 8192 empty
/// polls (often enough to notice, rarely enough not to disturb the spin).
fn iox_busy_poll<M: BenchMsg>(
    sub: &Subscriber<M>,
    tally: &mut Tally,
    check: &mut dyn FnMut(&Tally) -> Result<()>,
) -> Result<()> {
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
                    check(tally)?;
                }
                std::hint::spin_loop();
            }
        }
    }
    Ok(())
}

/// Sleep in a WaitSet on the topic's listener, drain on each wake-up.
fn iox_event_woken<M: BenchMsg>(
    sub: &Subscriber<M>,
    tally: &mut Tally,
    check: &mut dyn FnMut(&Tally) -> Result<()>,
) -> Result<()> {
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow!("cannot create a WaitSet: {e:?}"))?;
    let _guard = waitset
        .attach_notification(sub)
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
        check(tally)?;
    }
    Ok(())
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

pub(super) fn raw_test(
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
