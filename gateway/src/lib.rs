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
//! * **Who may publish**: between machines the links are TLS with mutual
//!   authentication ([`tls`]), and zenoh's access rules let any certificate
//!   of the CA subscribe but only the `--tls-peer` certificates publish the
//!   imported keys; plain TCP is for loopback (or `--insecure`). Imported
//!   inputs also pass the takeover rule, and every imported topic a rate
//!   limit, before they reach the local processes.
//! * **Link up/down**: every gateway declares a zenoh liveliness token
//!   `sprout/<instance>/gateway/<zid>` and watches the others' tokens; one
//!   `sprout-gateway:` line on stderr per change.

#![warn(missing_docs)]

pub mod certs;
mod config;
mod forward;
pub mod tls;
pub mod wire;

pub use config::{CERTS_HINT, Options, RateLimits, is_loopback, parse_topics};

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use sprout_ipc::msg::{Instance, Topic};
use zenoh::Wait;
use zenoh::sample::SampleKind;

/// Prefix of every line the gateway writes.
pub const LOG: &str = "sprout-gateway:";

/// How often a waiting thread looks at the stop flag and for signals.
const POLL: Duration = Duration::from_millis(100);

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
    let threads = forward::spawn_forwarders(opts, &session, &stop, &done_tx);
    drop(done_tx);
    let names = |ts: &[Topic]| {
        if ts.is_empty() {
            "-".to_string()
        } else {
            ts.iter().map(|t| t.as_str()).collect::<Vec<_>>().join(",")
        }
    };
    let security = match &opts.tls {
        Some(t) if t.peers.is_empty() => "mutual TLS".to_string(),
        Some(t) => format!(
            "mutual TLS, imports published only by {}",
            t.peers.join(",")
        ),
        None if opts.zenoh_config.is_some() => "security from --zenoh-config".to_string(),
        None => "plain TCP (no authentication)".to_string(),
    };
    eprintln!(
        "{LOG} instance {inst}, zenoh id {zid}, {}, {security}, export {}, import {}{}, inputs older than {:.1} ms dropped",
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
