//! The forwarding threads: iceoryx2 → zenoh ([`export`]) and zenoh →
//! iceoryx2 ([`import`]), one per topic and direction.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use sprout_common::rate::TokenBucket;
use sprout_common::takeover::InputGate;
use sprout_ipc::link::{Link, LinkError};
use sprout_ipc::msg::{
    ControlInput, Goal, GrowthPlan, Instance, PlantState, PredictedPath, ReferenceWindow,
    StateEstimate, Topic, elapsed_since_ns, now_ns,
};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};

use crate::wire::{self, Wire};
use crate::{LOG, Options, POLL};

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

/// One thread per forwarded topic and direction; each sends its name and
/// result on `done` when it ends.
pub(crate) fn spawn_forwarders(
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
            rate_limit_hz: opts.rate_limit.of(topic),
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
                (true, Topic::Goal) => export::<Goal>(&ctx),
                (true, Topic::Estimate) => export::<StateEstimate>(&ctx),
                (false, Topic::State) => import::<PlantState>(&ctx),
                (false, Topic::Input) => import::<ControlInput>(&ctx),
                (false, Topic::Reference) => import::<ReferenceWindow>(&ctx),
                (false, Topic::Plan) => import::<PredictedPath>(&ctx),
                (false, Topic::GrowthPlan) => import::<GrowthPlan>(&ctx),
                (false, Topic::Goal) => import::<Goal>(&ctx),
                (false, Topic::Estimate) => import::<StateEstimate>(&ctx),
            };
            let _ = done.send((name, r));
        }));
    }
    threads
}

struct Ctx {
    session: zenoh::Session,
    instance: Instance,
    json: bool,
    max_age_ns: u64,
    rate_limit_hz: f64,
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
        Topic::Plan | Topic::GrowthPlan | Topic::Estimate => Priority::DataLow,
        Topic::Goal => Priority::InteractiveLow,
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
    /// Whether an undelivered sample was overwritten.
    fn put(&self, bytes: Vec<u8>) -> bool {
        let replaced = lock(&self.slot).replace(bytes).is_some();
        self.ready.notify_one();
        replaced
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

/// At most `hz` samples per second on average, in bursts of up to
/// [`Self::BURST`]: the import loop takes a token before it takes the
/// newest sample, so a flood only overwrites the mailbox and the newest
/// sample is still the one forwarded.
struct RateLimiter {
    bucket: TokenBucket,
    /// The bucket's clock starts here.
    epoch: Instant,
}

impl RateLimiter {
    const BURST: f64 = 4.0;

    fn new(hz: f64) -> Self {
        Self {
            bucket: TokenBucket::new(hz, Self::BURST),
            epoch: Instant::now(),
        }
    }

    /// Refill to `now`; `None` if a token is there (and taken), else how
    /// long until the next one.
    fn take(&mut self, now: Instant) -> Option<Duration> {
        let now_s = now.saturating_duration_since(self.epoch).as_secs_f64();
        self.bucket.take(now_s).err().map(Duration::from_secs_f64)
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
    let overwritten = Arc::new(AtomicU64::new(0));
    let overwritten_cb = overwritten.clone();
    let cb_key = key.clone();
    let _sub = ctx
        .session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            if admit_sample::<M>(&cb_key, &bytes, &gate, now_ns() as f64 * 1e-9) {
                if mb.put(bytes.into_owned()) {
                    overwritten_cb.fetch_add(1, Ordering::Relaxed);
                }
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
    let mut limiter = RateLimiter::new(ctx.rate_limit_hz);
    let mut limited = Episode::new(format!(
        "import {topic}: more than {:.0} samples/s (the rate limit), the excess dropped",
        ctx.rate_limit_hz
    ));
    let (mut overwritten_seen, mut last_limited) = (0u64, Instant::now());
    let mut stale = Episode::new(format!(
        "import {topic}: dropping inputs older than the watchdog rule (aged by the state they answer)"
    ));
    while !ctx.stopping(&link) {
        if let Some(wait) = limiter.take(Instant::now()) {
            // Over the limit: what arrives meanwhile overwrites the
            // mailbox; the newest is forwarded when the token is there.
            std::thread::sleep(wait.min(POLL));
            let n = overwritten.load(Ordering::Relaxed);
            if n != overwritten_seen {
                limited.set(true, || format!("{} so far", n - overwritten_seen));
                last_limited = Instant::now();
            }
            continue;
        }
        let n = overwritten.load(Ordering::Relaxed);
        if n == overwritten_seen && last_limited.elapsed() >= Duration::from_secs(1) {
            limited.set(false, String::new);
        }
        overwritten_seen = n;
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
    /// Bursts of BURST, then one token per 1/hz; never more than the rate
    /// over a long span.
    #[test]
    fn the_rate_limiter_admits_its_rate() {
        let t0 = Instant::now();
        let mut l = RateLimiter::new(100.0);
        l.epoch = t0;
        for _ in 0..4 {
            assert_eq!(l.take(t0), None);
        }
        let wait = l.take(t0).expect("empty after the burst");
        assert!((wait.as_secs_f64() - 0.01).abs() < 1e-9, "{wait:?}");
        let mut admitted = 0;
        for k in 1..=10_000 {
            // 10 kHz of arrivals for 1 s.
            if l.take(t0 + Duration::from_micros(100 * k)).is_none() {
                admitted += 1;
            }
        }
        assert!((99..=101).contains(&admitted), "{admitted}");
    }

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
