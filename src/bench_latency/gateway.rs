//! The gateway rows of `sprout bench latency`: one-way and loop latency of
//! a `PlantState` → `ControlInput` exchange, locally (both ends in one
//! iceoryx2 domain) and through a `sprout-gateway` pair over zenoh on
//! 127.0.0.1, plain TCP and mutually authenticated TLS (certificates from
//! `sprout-gateway certs` in a temporary directory); the echo runs in a
//! second iceoryx2 domain (`SPROUT_IOX2_DOMAIN`: two machines simulated on
//! one).
//!
//! This process publishes a state stamped `t0` (CLOCK_MONOTONIC, carried in
//! the state's `input_seq`, a field no gateway touches); the echo peer
//! (`sprout bench-peer --echo`) takes `now − t0` as the one-way latency and
//! answers with a `ControlInput` carrying it; this process takes
//! `now − t0` on receipt as the loop. One exchange every millisecond (the
//! plant's rate), each waiting for its answer, so nothing queues.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use hdrhistogram::Histogram;
use serde::Serialize;
use sprout_ipc::link::{DOMAIN_ENV, Link, Publisher, Subscriber};
use sprout_ipc::msg::{ControlInput, Instance, PlantState, now_ns};

use super::report::Dist;
use super::{LatencyRequest, WARMUP};

/// Gap between two exchanges (µs): the plant's 1 kHz.
const INTERVAL_US: u64 = 1000;
/// Most measured exchanges per setup.
const MAX_SAMPLES: u64 = 5000;

#[derive(Debug, Serialize)]
pub(super) struct GatewayEntry {
    /// "local", "gateway pair (zenoh, TCP on 127.0.0.1)" or "… TLS …".
    pub(super) setup: &'static str,
    pub(super) exchanges: u64,
    /// Exchanges without an answer within 100 ms.
    pub(super) lost: u64,
    pub(super) one_way_us: Dist,
    pub(super) loop_us: Dist,
}

/// A child killed and reaped on drop.
struct Kid(Child);

impl Drop for Kid {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

fn spawn(cmd: &mut Command, what: &str) -> Result<Kid> {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map(Kid)
        .with_context(|| format!("cannot start {what}"))
}

/// The three setups; `None` when `sprout-gateway` is not built next to
/// the other binaries.
pub(super) fn gateway_test(req: &LatencyRequest) -> Result<Option<Vec<GatewayEntry>>> {
    let gw = req.bin_dir.join("sprout-gateway");
    if !gw.exists() {
        return Ok(None);
    }
    let certs = std::env::temp_dir().join(format!("sprout-bench-certs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&certs);
    let made = Command::new(&gw)
        .arg("certs")
        .arg(&certs)
        .stdout(Stdio::null())
        .output()
        .context("sprout-gateway certs")?;
    if !made.status.success() {
        bail!(
            "sprout-gateway certs: {}",
            String::from_utf8_lossy(&made.stderr)
        );
    }
    let entries = [
        echo_test(req, None),
        echo_test(req, Some((&gw, None))),
        echo_test(req, Some((&gw, Some(&certs)))),
    ];
    let _ = std::fs::remove_dir_all(&certs);
    Ok(Some(entries.into_iter().collect::<Result<_>>()?))
}

/// Through the pair `gateway` (its binary, and the certificates' directory
/// for TLS), or local.
fn echo_test(
    req: &LatencyRequest,
    gateway: Option<(&Path, Option<&Path>)>,
) -> Result<GatewayEntry> {
    let pid = std::process::id();
    let tag = match gateway {
        None => "local",
        Some((_, None)) => "tcp",
        Some((_, Some(_))) => "tls",
    };
    let name = format!("bench-gw-{pid}-{tag}");
    let instance = Instance::new(&name)?;
    let domain_b = gateway.map(|_| format!("benchgw{pid}{tag}"));
    let samples = req.samples.min(MAX_SAMPLES);
    let count = samples + WARMUP;

    let mut kids = Vec::new();
    if let (Some((gw, certs)), Some(domain)) = (gateway, &domain_b) {
        kids = start_gateway_pair(gw, certs, &name, domain)?;
    }
    kids.push(start_echo(req, &name, count, domain_b.as_deref())?);

    let link = Link::open("benchgw", &instance)?;
    let states = link.publisher::<PlantState>()?;
    let inputs = link.subscriber::<ControlInput>()?;
    wait_for_echo(&states, &inputs, tag)?;
    let measured = exchange(&states, &inputs, count)?;
    drop(kids);
    Ok(GatewayEntry {
        setup: match tag {
            "local" => "local (one iceoryx2 domain)",
            "tcp" => "gateway pair (zenoh, TCP on 127.0.0.1)",
            _ => "gateway pair (zenoh, mutual TLS on 127.0.0.1)",
        },
        exchanges: samples,
        lost: measured.lost,
        one_way_us: Dist::of(&measured.one_way),
        loop_us: Dist::of(&measured.round),
    })
}

/// The TLS flags of gateway `me` (a name `sprout-gateway certs` wrote)
/// that imports from `peer`.
fn tls_args(certs: &Path, me: &str, peer: &str) -> Vec<String> {
    let f = |n: String| certs.join(n).to_string_lossy().into_owned();
    vec![
        "--tls-cert".into(),
        f(format!("{me}.pem")),
        "--tls-key".into(),
        f(format!("{me}-key.pem")),
        "--tls-ca".into(),
        f("ca.pem".into()),
        "--tls-peer".into(),
        peer.into(),
    ]
}

/// Gateway A in this domain (exports states, imports inputs) listening on
/// a free local port, gateway B in `domain` connecting to it; over TLS
/// with the certificates in `certs`.
fn start_gateway_pair(
    gw: &Path,
    certs: Option<&Path>,
    instance: &str,
    domain: &str,
) -> Result<Vec<Kid>> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = match certs {
        Some(_) => format!("tls/127.0.0.1:{port}"),
        None => format!("tcp/127.0.0.1:{port}"),
    };
    let tls = |me: &str, peer: &str| certs.map(|c| tls_args(c, me, peer)).unwrap_or_default();
    let common = ["--instance", instance, "--max-input-age", "1"];
    let a = spawn(
        Command::new(gw)
            .env_remove(DOMAIN_ENV)
            .args(common)
            .args([
                "--listen", &endpoint, "--export", "state", "--import", "input",
            ])
            .args(tls("gateway-a", "gateway-b")),
        "sprout-gateway (A)",
    )?;
    // Let A listen first (B retries anyway).
    std::thread::sleep(Duration::from_millis(300));
    let b = spawn(
        Command::new(gw)
            .env(DOMAIN_ENV, domain)
            .args(common)
            .args([
                "--connect",
                &endpoint,
                "--export",
                "input",
                "--import",
                "state",
            ])
            .args(tls("gateway-b", "gateway-a")),
        "sprout-gateway (B)",
    )?;
    Ok(vec![a, b])
}

/// The echo peer, in `domain` (through the pair) or in this one (local).
fn start_echo(
    req: &LatencyRequest,
    instance: &str,
    count: u64,
    domain: Option<&str>,
) -> Result<Kid> {
    let mut echo = Command::new(&req.exe);
    echo.args([
        "bench-peer",
        "--echo",
        "--transport",
        "iceoryx2",
        "--msg",
        "state",
    ])
    .args(["--count", &count.to_string(), "--interval-us", "0"])
    .args(["--instance", instance]);
    match domain {
        Some(d) => echo.env(DOMAIN_ENV, d),
        None => echo.env_remove(DOMAIN_ENV),
    };
    spawn(&mut echo, "sprout bench-peer --echo")
}

/// Publish until the first answer (the gateways connect, the echo
/// subscribes), then drop whatever answers are still on their way.
fn wait_for_echo(
    states: &Publisher<PlantState>,
    inputs: &Subscriber<ControlInput>,
    tag: &str,
) -> Result<()> {
    let ready_by = Instant::now() + Duration::from_secs(30);
    loop {
        states.publish(&PlantState {
            input_seq: now_ns(),
            ..PlantState::ZERO
        })?;
        if inputs.wait(Duration::from_millis(20))?.is_some() {
            break;
        }
        if Instant::now() > ready_by {
            bail!("{tag}: no answer from the echo peer within 30 s");
        }
    }
    std::thread::sleep(Duration::from_millis(50));
    while inputs.latest()?.is_some() {}
    Ok(())
}

/// The latencies of the measured exchanges.
struct Exchanged {
    one_way: Histogram<u64>,
    round: Histogram<u64>,
    lost: u64,
}

/// `count` paced exchanges, each waiting up to 100 ms for its answer; the
/// first `WARMUP` are not recorded.
fn exchange(
    states: &Publisher<PlantState>,
    inputs: &Subscriber<ControlInput>,
    count: u64,
) -> Result<Exchanged> {
    let mut out = Exchanged {
        one_way: Histogram::<u64>::new(3)?,
        round: Histogram::<u64>::new(3)?,
        lost: 0,
    };
    let start = Instant::now();
    for seq in 1..=count {
        let due = start + Duration::from_micros(INTERVAL_US * seq);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let t0 = now_ns();
        states.publish(&PlantState {
            seq,
            input_seq: t0,
            ..PlantState::ZERO
        })?;
        let until = t0 + 100_000_000;
        let answer = loop {
            match inputs.latest_until(until, u64::MAX)? {
                Some(i) if i.state_seq == seq => break Some(i),
                Some(_) => continue,
                None => break None,
            }
        };
        let Some(a) = answer else {
            out.lost += 1;
            continue;
        };
        let t1 = now_ns();
        if seq > WARMUP {
            out.round.record((t1 - t0).max(1))?;
            out.one_way.record((a.kkt_residual.max(1.0)) as u64)?;
        }
    }
    Ok(out)
}

/// The echo side (`sprout bench-peer --echo`): answer each state with an
/// input carrying the state's one-way latency (ns, in `kkt_residual`).
pub(super) fn run_echo(instance: &str, count: u64) -> Result<()> {
    let link = Link::open("benchecho", &Instance::new(instance)?)?;
    let states = link.subscriber::<PlantState>()?;
    let inputs = link.publisher::<ControlInput>()?;
    let mut answered = 0u64;
    let mut idle_since = Instant::now();
    while answered < count && idle_since.elapsed() < Duration::from_secs(10) {
        if link.termination_requested() {
            break;
        }
        let Some(s) = states.wait(Duration::from_millis(100))? else {
            continue;
        };
        let one_way = now_ns().saturating_sub(s.input_seq);
        idle_since = Instant::now();
        let mut i = ControlInput {
            seq: s.seq,
            state_seq: s.seq,
            ..ControlInput::ZERO
        };
        i.kkt_residual = one_way as f64;
        inputs.publish(&i)?;
        if s.seq > 0 {
            answered += 1;
        }
    }
    Ok(())
}
