//! The sending side of a raw test: the messages it sends and the hidden
//! `sprout bench-peer` process that sends them.

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use sprout_ipc::link::Link;
use sprout_ipc::msg::{ControlInput, Instance, Message, PlantState, ReferenceWindow, now_ns};

// ------------------------------------------------------------ messages --

/// Which message a raw test sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum)]
pub enum MsgKind {
    /// `PlantState` (120 B).
    State,
    /// `ControlInput` (104 B).
    Input,
    /// `ReferenceWindow` (3112 B).
    Reference,
}

impl MsgKind {
    /// Every message type, in the table's order.
    pub const ALL: [MsgKind; 3] = [MsgKind::State, MsgKind::Input, MsgKind::Reference];

    /// The message's type name, for labels.
    pub fn type_name(self) -> &'static str {
        match self {
            MsgKind::State => "PlantState",
            MsgKind::Input => "ControlInput",
            MsgKind::Reference => "ReferenceWindow",
        }
    }

    pub(super) fn arg(self) -> &'static str {
        match self {
            MsgKind::State => "state",
            MsgKind::Input => "input",
            MsgKind::Reference => "reference",
        }
    }

    pub(super) fn bytes(self) -> usize {
        match self {
            MsgKind::State => size_of::<PlantState>(),
            MsgKind::Input => size_of::<ControlInput>(),
            MsgKind::Reference => size_of::<ReferenceWindow>(),
        }
    }
}

/// A message the bench can make with a given sequence number.
pub(super) trait BenchMsg: Message {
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
pub(super) fn from_bytes<M: BenchMsg>(b: &[u8]) -> M {
    assert_eq!(b.len(), size_of::<M>());
    // SAFETY: length checked; every field type accepts any bit pattern.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<M>()) }
}

// --------------------------------------------------------------- peers --

/// The transport a raw test uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum)]
pub enum Transport {
    /// Sprout's own transport (`sprout_ipc::link`).
    Iceoryx2,
    /// A Unix domain socket, the baseline it is compared with.
    Uds,
}

/// The hidden `sprout bench-peer`: the sending side of a raw test.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    /// The transport the receiver listens on.
    pub transport: Transport,
    #[arg(long, value_enum)]
    /// The message type sent (its size is what varies).
    pub msg: MsgKind,
    /// Messages to send (warm-up included).
    #[arg(long)]
    pub count: u64,
    #[arg(long)]
    /// Gap between two sends (µs), so the receiver measures latency, not queueing.
    pub interval_us: u64,
    /// iceoryx2 instance name.
    #[arg(long)]
    pub instance: Option<String>,
    /// Unix socket path.
    #[arg(long)]
    pub socket: Option<PathBuf>,
    /// Answer `--count` states with inputs instead of sending (the gateway
    /// row; `--transport iceoryx2 --msg state`).
    #[arg(long)]
    pub echo: bool,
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
    if args.echo {
        let name = args.instance.as_deref().context("--instance is required")?;
        return super::gateway::run_echo(name, args.count);
    }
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
pub(super) struct Peer(Option<Child>);

impl Peer {
    pub(super) fn spawn(exe: &Path, args: &[String]) -> Result<Self> {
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
    pub(super) fn exited(&mut self) -> Option<bool> {
        let child = self.0.as_mut()?;
        match child.try_wait() {
            Ok(Some(status)) => Some(status.success()),
            Ok(None) => None,
            Err(_) => Some(false),
        }
    }

    /// Wait up to `timeout` for a clean exit; kill otherwise.
    pub(super) fn finish(mut self, timeout: Duration) -> Result<()> {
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
