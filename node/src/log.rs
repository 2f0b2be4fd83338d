//! Logs of every Sprout process: the `tracing` ecosystem, one line per event
//! on stderr, filtered like `RUST_LOG` (default `info`).
//!
//! A line names the process, its instance and the simulated time of its
//! loop, then the level and the event:
//!
//! ```text
//! sprout-plant[lab1] t=12.300 WARN watchdog: no fresh input for 0.300 s, safe input u = 0 (last input 122)
//! ```
//!
//! The loops stay quiet at their rates: they log an *episode* (watchdog,
//! stale or rejected messages, a device that stopped answering) once when
//! it begins and once when it ends, never per tick. [`set_sim_time`] is an
//! atomic store, cheap enough for a 1 kHz loop.

use std::fmt;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tracing::{Event, Subscriber};
pub use tracing::{debug, error, info, warn};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

use sprout_ipc::msg::Instance;

static PROCESS: OnceLock<String> = OnceLock::new();
static INSTANCE: OnceLock<String> = OnceLock::new();
/// `f64` bits of the loop's simulated time; NaN before the first.
static SIM_TIME: AtomicU64 = AtomicU64::new(f64::NAN.to_bits());

/// Install the subscriber of process `name` (once; later calls only keep
/// the first name). The filter comes from `RUST_LOG` (e.g. `warn`,
/// `sprout_plant=debug`), default `info`; an unparsable `RUST_LOG` falls
/// back to `info` and says so.
pub fn init(name: &str) {
    init_with_default(name, "info");
}

/// [`init`] with another filter than `info` when `RUST_LOG` is unset (a
/// process whose libraries log their internals at info, e.g. a DDS stack:
/// `info,rustdds=error`).
pub fn init_with_default(name: &str, default: &str) {
    if PROCESS.set(name.to_string()).is_err() {
        return;
    }
    use tracing_subscriber::EnvFilter;
    let (filter, bad) = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => match EnvFilter::try_new(&v) {
            Ok(f) => (f, None),
            Err(e) => (EnvFilter::new(default), Some(format!("{v:?}: {e}"))),
        },
        _ => (EnvFilter::new(default), None),
    };
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .event_format(Line)
        .try_init()
        .is_ok();
    if let (true, Some(bad)) = (installed, bad) {
        warn!("ignoring RUST_LOG {bad}; logging at {default}");
    }
}

/// The instance this process serves (shown in every line from now on).
pub fn set_instance(name: &str) {
    let _ = INSTANCE.set(name.to_string());
}

/// The simulated time of the process's loop (s), shown in every line.
pub fn set_sim_time(t: f64) {
    SIM_TIME.store(t.to_bits(), Ordering::Relaxed);
}

/// The simulated time last set, if any.
pub fn sim_time() -> Option<f64> {
    let t = f64::from_bits(SIM_TIME.load(Ordering::Relaxed));
    t.is_finite().then_some(t)
}

/// One line: `process[instance] t=… LEVEL message key=value…`.
struct Line;

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let process = PROCESS.get().map_or("sprout", String::as_str);
        write!(w, "{process}")?;
        if let Some(i) = INSTANCE.get() {
            write!(w, "[{i}]")?;
        }
        match sim_time() {
            Some(t) => write!(w, " t={t:.3}")?,
            None => write!(w, " t=-")?,
        }
        write!(w, " {} ", event.metadata().level())?;
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

/// The start line every process logs once its role is claimed.
pub fn started(args: &crate::ProcessArgs, scenario: &str, details: fmt::Arguments<'_>) {
    info!(
        "started: instance {}, scenario {}, clock {}, {details}",
        args.instance,
        scenario,
        args.clock.as_str()
    );
}

/// Watch the instance for other processes (peers) appearing and
/// disappearing, from a background thread, every `period`, and log each
/// change. The thread costs one directory scan per period; it never
/// touches the caller's ports.
pub fn watch_peers(instance: &Instance, period: Duration) {
    let instance = instance.clone();
    let own = std::process::id();
    let _ = std::thread::Builder::new()
        .name("peer-watch".into())
        .spawn(move || {
            let mut known = std::collections::BTreeMap::<String, Option<u32>>::new();
            loop {
                if let Some(now) = crate::peers::alive(&instance, own) {
                    for (name, pid) in &now {
                        if !known.contains_key(name) {
                            let pid = pid.map_or("?".into(), |p| p.to_string());
                            info!("peer appeared: {name} (pid {pid})");
                        }
                    }
                    for name in known.keys() {
                        if !now.contains_key(name) {
                            info!("peer gone: {name}");
                        }
                    }
                    known = now;
                }
                std::thread::sleep(period);
            }
        });
}
