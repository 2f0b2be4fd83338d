//! `sprout-gateway`: forwards a Sprout instance's topics between iceoryx2
//! (this machine's shared memory) and zenoh (the network), so a controller,
//! a monitor or a second robot can run on another machine.
//!
//! * **Export** (iceoryx2 → zenoh): one thread per topic subscribes through
//!   the link, wakes on the topic's event, drains the queue and puts only
//!   the newest message on `sprout/<instance>/<topic>` ([`wire`] header +
//!   the pinned bytes); with `--json` also as JSON on
//!   `sprout/<instance>/json/<topic>`.
//! * **Import** (zenoh → iceoryx2): the zenoh callback overwrites a
//!   one-slot mailbox (only the newest sample waits); one thread per topic
//!   takes it, refuses a foreign layout with the link's own
//!   `LayoutMismatch` message, and publishes through the link's
//!   [`Publisher`](sprout_ipc::link::Publisher) — send, then the paired event notify — with the
//!   message's age kept (`stamp_ns` = now − age), so local readers cannot
//!   tell the gateway from a local peer.
//! * **Safety**: an input older than the watchdog rule (`--max-input-age`,
//!   or `plant.watchdog_periods · ts` of `--scenario`) is never forwarded,
//!   on either side, and an input is as old as the state it answers
//!   (`state_stamp_ns`): a late answer, or the newest input that the
//!   controller's publisher replays from its history to a gateway that has
//!   just restarted, does not cross; zenoh samples are sent with congestion control `Drop`
//!   and no batching, so nothing queues behind a stall; a lost link simply
//!   stops the inputs, and the plant's ordinary watchdog makes it safe.
//! * **Link up/down**: every gateway declares a zenoh liveliness token
//!   `sprout/<instance>/gateway/<zid>` and watches the others' tokens; one
//!   `sprout-gateway:` line on stderr per change.

#![warn(missing_docs)]

pub mod wire;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use sprout_common::takeover::InputGate;
use sprout_ipc::link::{Link, LinkError};
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, Instance, PlantState, PredictedPath, ReferenceWindow, Topic,
    elapsed_since_ns, now_ns,
};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use wire::Wire;

/// Prefix of every line the gateway writes.
pub const LOG: &str = "sprout-gateway:";

/// How often a waiting thread looks at the stop flag and for signals.
const POLL: Duration = Duration::from_millis(100);

/// What one gateway does.
#[derive(Debug, Clone)]
pub struct Options {
    /// The instance whose topics are forwarded.
    pub instance: Instance,
    /// zenoh endpoints to connect to (`tcp/127.0.0.1:7447`).
    pub connect: Vec<String>,
    /// zenoh endpoints to listen on.
    pub listen: Vec<String>,
    /// Topics forwarded iceoryx2 → zenoh.
    pub export: Vec<Topic>,
    /// Topics forwarded zenoh → iceoryx2.
    pub import: Vec<Topic>,
    /// Also publish exported messages as JSON.
    pub json: bool,
    /// Inputs older than this (aged by the state they answer) are never forwarded.
    pub max_input_age: Duration,
    /// zenoh lease: a silent peer is declared lost after this long.
    pub lease: Duration,
}

/// `state,input,reference` (or `all`, or empty) as topics
/// ([`Topic::as_str`] names them).
pub fn parse_topics(s: &str) -> Result<Vec<Topic>> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        if part == "all" {
            for t in Topic::ALL {
                if !out.contains(&t) {
                    out.push(t);
                }
            }
            continue;
        }
        let t = Topic::ALL
            .into_iter()
            .find(|t| t.as_str() == part)
            .ok_or_else(|| {
                anyhow!(
                    "unknown topic `{part}` (state, input, reference, plan, growth_plan or all)"
                )
            })?;
        if !out.contains(&t) {
            out.push(t);
        }
    }
    Ok(out)
}

impl Options {
    /// Refuse what cannot work: no endpoint, nothing to forward, a topic
    /// both ways (it would echo), a zero input age.
    pub fn validate(&self) -> Result<()> {
        if self.connect.is_empty() && self.listen.is_empty() {
            bail!("give --connect ENDPOINT or --listen ENDPOINT");
        }
        if self.export.is_empty() && self.import.is_empty() {
            bail!("nothing to forward: give --export and/or --import TOPICS");
        }
        if let Some(t) = self.export.iter().find(|t| self.import.contains(t)) {
            bail!("topic `{t}` is both exported and imported: it would echo between the gateways");
        }
        if self.max_input_age.is_zero() {
            bail!("--max-input-age must be > 0");
        }
        for e in self.connect.iter().chain(&self.listen) {
            if !e.starts_with("tcp/") {
                bail!("endpoint `{e}`: this build speaks TCP only (tcp/HOST:PORT)");
            }
        }
        Ok(())
    }

    /// The zenoh configuration: a peer on exactly the given endpoints, no
    /// multicast or gossip discovery (nothing is announced beyond them).
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| anyhow!("zenoh config {key} = {value}: {e}"))
        };
        set(&mut c, "mode", "\"peer\"".into())?;
        set(
            &mut c,
            "connect/endpoints",
            serde_json::to_string(&self.connect)?,
        )?;
        set(
            &mut c,
            "listen/endpoints",
            serde_json::to_string(&self.listen)?,
        )?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "false".into())?;
        set(
            &mut c,
            "transport/link/tx/lease",
            self.lease.as_millis().max(100).to_string(),
        )?;
        // A connecting gateway keeps retrying until its peer is up.
        set(&mut c, "connect/exit_on_failure", "false".into())?;
        set(&mut c, "connect/timeout_ms", "-1".into())?;
        Ok(c)
    }
}

/// Log one line when a condition starts and one when it ends.
struct Episode {
    what: String,
    on: bool,
}

impl Episode {
    fn new(what: String) -> Self {
        Self { what, on: false }
    }
    fn set(&mut self, on: bool, detail: impl FnOnce() -> String) {
        if on && !self.on {
            eprintln!("{LOG} {}: {}", self.what, detail());
        } else if !on && self.on {
            eprintln!("{LOG} {}: over", self.what);
        }
        self.on = on;
    }
}

/// Run the gateway until SIGINT/SIGTERM (exit 0) or a failure (error).
pub fn run(opts: &Options) -> Result<()> {
    opts.validate()?;
    // A gateway restarted after a crash: what its dead nodes left behind.
    let _ = sprout_ipc::link::cleanup_dead_nodes(
        sprout_ipc::link::NodeFilter::Instance(&opts.instance),
        Duration::from_secs(2),
    );
    let session = zenoh::open(opts.zenoh_config()?)
        .wait()
        .map_err(|e| anyhow!("cannot open the zenoh session: {e}"))?;
    let zid = session.zid().to_string();
    let inst = opts.instance.clone();
    let (token, peers) = watch_gateways(&session, &inst, &zid)?;

    let stop = Arc::new(AtomicBool::new(false));
    let (done_tx, done_rx) = mpsc::channel::<(String, Result<()>)>();
    let threads = spawn_forwarders(opts, &session, &stop, &done_tx);
    drop(done_tx);
    let names = |ts: &[Topic]| {
        if ts.is_empty() {
            "-".to_string()
        } else {
            ts.iter().map(|t| t.as_str()).collect::<Vec<_>>().join(",")
        }
    };
    eprintln!(
        "{LOG} instance {inst}, zenoh id {zid}, {}, export {}, import {}{}, inputs older than {:.1} ms dropped",
        endpoints(opts),
        names(&opts.export),
        names(&opts.import),
        if opts.json { ", JSON mirror on" } else { "" },
        opts.max_input_age.as_secs_f64() * 1e3,
    );
    // The first thread to end (a signal or a failure) ends them all.
    let mut result = Ok(());
    if let Ok((name, r)) = done_rx.recv() {
        result = r.with_context(|| name.clone());
    }
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    for (name, r) in done_rx.try_iter() {
        if result.is_ok()
            && let Err(e) = r
        {
            result = Err(e.context(name));
        }
    }
    drop(peers);
    drop(token);
    let _ = session.close().wait();
    eprintln!("{LOG} stopped");
    result
}

/// Link up/down: declare this gateway's liveliness token and log the other
/// gateways' tokens appearing and going. Both live as long as the returned
/// handles.
fn watch_gateways(
    session: &zenoh::Session,
    inst: &Instance,
    zid: &str,
) -> Result<(
    zenoh::liveliness::LivelinessToken,
    zenoh::pubsub::Subscriber<()>,
)> {
    let token_key = format!("sprout/{inst}/gateway/{zid}");
    let token = session
        .liveliness()
        .declare_token(token_key)
        .wait()
        .map_err(|e| anyhow!("zenoh liveliness token: {e}"))?;
    let own = zid.to_string();
    let peers = session
        .liveliness()
        .declare_subscriber(format!("sprout/{inst}/gateway/*"))
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let peer = key.rsplit('/').next().unwrap_or(key);
            if peer == own {
                return;
            }
            match sample.kind() {
                SampleKind::Put => eprintln!("{LOG} link up: gateway {peer} reachable"),
                SampleKind::Delete => eprintln!(
                    "{LOG} link down: gateway {peer} lost (nothing is forwarded to or from it; \
                     the plant's watchdog stops a plant without inputs)"
                ),
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh liveliness subscriber: {e}"))?;
    Ok((token, peers))
}

/// One thread per forwarded topic and direction; each sends its name and
/// result on `done` when it ends.
fn spawn_forwarders(
    opts: &Options,
    session: &zenoh::Session,
    stop: &Arc<AtomicBool>,
    done: &mpsc::Sender<(String, Result<()>)>,
) -> Vec<std::thread::JoinHandle<()>> {
    let max_age_ns = u64::try_from(opts.max_input_age.as_nanos()).unwrap_or(u64::MAX);
    let directions = opts.export.iter().map(|&t| (true, t));
    let mut threads = Vec::new();
    for (export_it, topic) in directions.chain(opts.import.iter().map(|&t| (false, t))) {
        let ctx = Ctx {
            session: session.clone(),
            instance: opts.instance.clone(),
            // The JSON mirror is published by the exporting side only.
            json: export_it && opts.json,
            max_age_ns,
            stop: stop.clone(),
        };
        let done = done.clone();
        let name = format!("{} {topic}", if export_it { "export" } else { "import" });
        threads.push(std::thread::spawn(move || {
            let r = match (export_it, topic) {
                (true, Topic::State) => export::<PlantState>(&ctx),
                (true, Topic::Input) => export::<ControlInput>(&ctx),
                (true, Topic::Reference) => export::<ReferenceWindow>(&ctx),
                (true, Topic::Plan) => export::<PredictedPath>(&ctx),
                (true, Topic::GrowthPlan) => export::<GrowthPlan>(&ctx),
                (false, Topic::State) => import::<PlantState>(&ctx),
                (false, Topic::Input) => import::<ControlInput>(&ctx),
                (false, Topic::Reference) => import::<ReferenceWindow>(&ctx),
                (false, Topic::Plan) => import::<PredictedPath>(&ctx),
                (false, Topic::GrowthPlan) => import::<GrowthPlan>(&ctx),
            };
            let _ = done.send((name, r));
        }));
    }
    threads
}

fn endpoints(opts: &Options) -> String {
    let mut parts = Vec::new();
    if !opts.listen.is_empty() {
        parts.push(format!("listening on {}", opts.listen.join(" ")));
    }
    if !opts.connect.is_empty() {
        parts.push(format!("connecting to {}", opts.connect.join(" ")));
    }
    parts.join(", ")
}

struct Ctx {
    session: zenoh::Session,
    instance: Instance,
    json: bool,
    max_age_ns: u64,
    stop: Arc<AtomicBool>,
}

impl Ctx {
    fn key(&self, topic: Topic) -> String {
        format!("sprout/{}/{}", self.instance, topic.as_str())
    }
    fn stopping(&self, link: &Link) -> bool {
        self.stop.load(Ordering::Relaxed) || link.termination_requested()
    }
}

fn priority(topic: Topic) -> Priority {
    match topic {
        Topic::Input | Topic::State => Priority::RealTime,
        Topic::Reference => Priority::InteractiveHigh,
        Topic::Plan | Topic::GrowthPlan => Priority::DataLow,
    }
}

/// iceoryx2 → zenoh for `M`'s topic.
impl Ctx {
    /// An input older than the watchdog rule at `now`, aged by the state it
    /// answers ([`Wire::information_stamp_ns`]); `stale` logs when dropping
    /// starts and ends. Other topics are never too old.
    fn input_too_old<M: Wire>(&self, m: &M, now: u64, stale: &mut Episode) -> bool {
        if M::TOPIC != Topic::Input {
            return false;
        }
        let info_age = now.saturating_sub(m.information_stamp_ns());
        let old = info_age > self.max_age_ns;
        stale.set(old, || {
            format!(
                "input {} answers a state {:.1} ms old",
                m.seq(),
                info_age as f64 / 1e6
            )
        });
        old
    }
}

fn export<M: Wire>(ctx: &Ctx) -> Result<()> {
    let topic = M::TOPIC;
    let link = Link::open(&format!("gwx_{topic}"), &ctx.instance)?;
    let sub = link.subscriber::<M>()?;
    let key = ctx.key(topic);
    let publisher = ctx
        .session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Drop)
        .priority(priority(topic))
        .express(true)
        .wait()
        .map_err(|e| anyhow!("zenoh publisher {key}: {e}"))?;
    let json_key = format!("sprout/{}/json/{}", ctx.instance, topic.as_str());
    let json = if ctx.json {
        Some(
            ctx.session
                .declare_publisher(json_key.clone())
                .congestion_control(CongestionControl::Drop)
                .encoding(Encoding::APPLICATION_JSON)
                .wait()
                .map_err(|e| anyhow!("zenoh publisher {json_key}: {e}"))?,
        )
    } else {
        None
    };
    let mut stale = Episode::new(format!(
        "export {topic}: dropping inputs older than the watchdog rule (aged by the state they answer)"
    ));
    let mut send_err = Episode::new(format!("export {topic}: zenoh put failing"));
    let mut buf = Vec::with_capacity(wire::FIXED_HEADER + 64 + size_of::<M>());
    while !ctx.stopping(&link) {
        let m = match sub.wait(POLL) {
            Ok(Some(m)) => m,
            Ok(None) => continue,
            Err(LinkError::Interrupted { .. }) => break,
            Err(e) => return Err(e.into()),
        };
        let age = elapsed_since_ns(m.stamp_ns());
        if ctx.input_too_old(&m, now_ns(), &mut stale) {
            continue;
        }
        wire::encode(&m, age, wire::unix_ns(), &mut buf);
        let r = publisher.put(buf.clone()).wait();
        send_err.set(r.is_err(), || format!("{:?}", r.as_ref().err()));
        if let Some(j) = &json {
            let text = serde_json::to_vec(&m.to_json())?;
            let _ = j.put(text).wait();
        }
    }
    Ok(())
}

/// The newest undelivered sample of one topic (older ones are overwritten).
#[derive(Default)]
struct Mailbox {
    slot: Mutex<Option<Vec<u8>>>,
    ready: Condvar,
}

impl Mailbox {
    fn put(&self, bytes: Vec<u8>) {
        *lock(&self.slot) = Some(bytes);
        self.ready.notify_one();
    }

    fn take(&self, timeout: Duration) -> Option<Vec<u8>> {
        let guard = lock(&self.slot);
        let (mut guard, _) = self
            .ready
            .wait_timeout_while(guard, timeout, |s| s.is_none())
            .unwrap_or_else(|e| e.into_inner());
        guard.take()
    }
}

/// Whether an imported sample may go on to the mailbox: an input must
/// pass the takeover rule (`sprout_common::takeover`) here, before the
/// one-sample mailbox, so that another publisher's samples (a replay, a
/// forger, a flood) cannot overwrite the controller's input there. Other
/// topics, and bytes that do not decode (reported by the forwarding
/// loop), pass.
fn admit_sample<M: Wire>(key: &str, bytes: &[u8], gate: &Mutex<InputGate>, now_s: f64) -> bool {
    let Ok((m, _)) = wire::decode::<M>(key, bytes) else {
        return true;
    };
    match m.command_source() {
        Some((id, seq)) => lock(gate).admit(id, seq, now_s).taken(),
        None => true,
    }
}

/// The mutex's guard; a panicked holder's data is still usable (a slot or
/// a counter state, never left half-written).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// zenoh → iceoryx2 for `M`'s topic.
fn import<M: Wire>(ctx: &Ctx) -> Result<()> {
    let topic = M::TOPIC;
    let link = Link::open(&format!("gwi_{topic}"), &ctx.instance)?;
    let publisher = link.publisher::<M>()?;
    let key = ctx.key(topic);
    let mailbox = Arc::new(Mailbox::default());
    let mb = mailbox.clone();
    let gate = Mutex::new(InputGate::new(ctx.max_age_ns as f64 * 1e-9));
    let dropped = Arc::new(AtomicU64::new(0));
    let dropped_cb = dropped.clone();
    let cb_key = key.clone();
    let _sub = ctx
        .session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            if admit_sample::<M>(&cb_key, &bytes, &gate, now_ns() as f64 * 1e-9) {
                mb.put(bytes.into_owned());
            } else {
                dropped_cb.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh subscriber {key}: {e}"))?;
    let mut gated = Episode::new(format!(
        "import {topic}: dropping samples the takeover rule refuses (another publisher, or not newer)"
    ));
    let (mut dropped_seen, mut last_drop) = (0u64, Instant::now());
    let mut refused = Episode::new(format!("import {topic}: refusing samples"));
    let mut stale = Episode::new(format!(
        "import {topic}: dropping inputs older than the watchdog rule (aged by the state they answer)"
    ));
    while !ctx.stopping(&link) {
        let taken = mailbox.take(POLL);
        let now_dropped = dropped.load(Ordering::Relaxed);
        if now_dropped != dropped_seen {
            let n = now_dropped - dropped_seen;
            gated.set(true, || format!("{n} so far"));
            dropped_seen = now_dropped;
            last_drop = Instant::now();
        } else if last_drop.elapsed() >= Duration::from_secs(1) {
            gated.set(false, String::new);
        }
        let Some(bytes) = taken else {
            continue;
        };
        let (mut m, h) = match wire::decode::<M>(&key, &bytes) {
            Ok(x) => x,
            Err(e) => {
                refused.set(true, || e.to_string());
                continue;
            }
        };
        refused.set(false, String::new);
        let age = wire::age_now(&h, wire::unix_ns());
        // Keep the age: stamped as if published here `age` ago; the other
        // CLOCK_MONOTONIC fields move by the same offset into this clock.
        let now = now_ns();
        let stamp = now.saturating_sub(age);
        let offset = stamp as i128 - m.stamp_ns() as i128;
        m.set_stamp_ns(stamp);
        m.shift_clock(offset);
        if ctx.input_too_old(&m, now, &mut stale) {
            continue;
        }
        match publisher.publish_stamped(&m) {
            Ok(()) | Err(LinkError::Notify { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// The CLI's exit code for a configuration error (2) or runtime failure (1).
pub fn exit_code(r: Result<()>, config_error: bool) -> std::process::ExitCode {
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{LOG} {e:#}");
            std::process::ExitCode::from(if config_error { 2 } else { 1 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(id: u64, seq: u64) -> Vec<u8> {
        let mut m = ControlInput::ZERO;
        m.controller_id = id;
        m.seq = seq;
        let mut buf = Vec::new();
        wire::encode(&m, 0, 0, &mut buf);
        buf
    }

    /// Inputs pass the takeover rule before the mailbox: the controller's
    /// newer inputs pass, its replays and another publisher's do not until
    /// the controller has been silent for the watchdog span; states and
    /// undecodable bytes pass (the loop reports the latter).
    #[test]
    fn imported_inputs_pass_the_takeover_rule_before_the_mailbox() {
        let gate = Mutex::new(InputGate::new(0.3));
        let k = "sprout/x/input";
        assert!(admit_sample::<ControlInput>(k, &input(7, 1), &gate, 10.0));
        assert!(admit_sample::<ControlInput>(k, &input(7, 2), &gate, 10.1));
        assert!(!admit_sample::<ControlInput>(k, &input(7, 2), &gate, 10.15));
        assert!(!admit_sample::<ControlInput>(
            k,
            &input(9, 1_000),
            &gate,
            10.2
        ));
        assert!(admit_sample::<ControlInput>(
            k,
            &input(9, 1_001),
            &gate,
            10.45
        ));
        assert!(admit_sample::<ControlInput>(k, b"garbage", &gate, 10.5));
        let mut state = Vec::new();
        wire::encode(&PlantState::default(), 0, 0, &mut state);
        assert!(admit_sample::<PlantState>(
            "sprout/x/state",
            &state,
            &gate,
            10.6
        ));
    }
}
