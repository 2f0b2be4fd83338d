//! The bridge's I/O thread: connect, hello, frames in and out, reconnect with backoff.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::{self};
use std::time::{Duration, Instant};

use sprout_common::sections::{SectionLayout, Shape};
use sprout_ipc::msg::now_ns;

use protocol::{Decoder, Frame, Reject};

use super::*;
use sprout_node::log::{info, warn};

/// How often the I/O thread looks for a new held command between reads.
pub(super) const COMMAND_POLL: Duration = Duration::from_millis(2);

/// Sleep up to `d` in small steps; false if asked to stop meanwhile.
pub(super) fn nap(d: Duration, stop: &AtomicBool) -> bool {
    let end = Instant::now() + d;
    while Instant::now() < end {
        if stop.load(Ordering::SeqCst) {
            return false;
        }
        thread::sleep(Duration::from_millis(10).min(end.saturating_duration_since(Instant::now())));
    }
    !stop.load(Ordering::SeqCst)
}

pub(super) fn io_thread(
    ep: &Endpoint,
    t: &LinkTiming,
    layout: &SectionLayout,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
) {
    let mut backoff = t.backoff.0;
    let mut failures = 0u64;
    // Connections in a row that ended unhealthy (the device refused).
    let mut refused = 0u64;
    let mut seq = 0u64;
    // The first failures are logged, then every 10th: a device refused
    // again and again (another version) or missing must not flood the log.
    let worth_logging = |n: u64| n <= 3 || n.is_multiple_of(10);
    while !stop.load(Ordering::SeqCst) {
        match connect(ep, t) {
            Ok(mut conn) => {
                if worth_logging(refused) {
                    info!("connected to device at {ep}");
                }
                {
                    let mut s = lock(shared);
                    s.connected = true;
                    s.sent = None;
                    s.stats.connects += 1;
                }
                let end = session(conn.as_mut(), t, layout, shared, stop, &mut seq);
                {
                    let mut s = lock(shared);
                    s.connected = false;
                    s.sent = None;
                    if end.is_some() {
                        s.stats.disconnects += 1;
                    }
                }
                match end {
                    None => return, // asked to stop; zero already sent
                    Some(SessionEnd { why, healthy }) => {
                        if healthy {
                            // A connection that worked: start over with the
                            // shortest delay.
                            failures = 0;
                            refused = 0;
                            backoff = t.backoff.0;
                        } else {
                            failures += 1;
                            refused += 1;
                            lock(shared).problem = Some(why.clone());
                        }
                        if refused <= 1 {
                            warn!(
                                "device link lost ({why}); states flagged DEVICE_STALE, reconnecting in {} ms",
                                backoff.as_millis()
                            );
                        } else if worth_logging(refused) {
                            warn!(
                                "device link lost again ({why}; {refused} connections in a row without a healthy link), reconnecting in {} ms",
                                backoff.as_millis()
                            );
                        }
                    }
                }
            }
            Err(e) => {
                failures += 1;
                if worth_logging(failures) {
                    warn!(
                        "cannot connect to device at {ep}: {e} (attempt {failures}, next in {} ms)",
                        backoff.as_millis()
                    );
                }
            }
        }
        if !nap(backoff, stop) {
            return;
        }
        backoff = (backoff * 2).min(t.backoff.1);
    }
}

/// Rate-limited report of rejected lines.
pub(super) struct RejectLog {
    pub(super) count: u64,
    pub(super) last: Option<Reject>,
    pub(super) since: Instant,
    pub(super) logged_any: bool,
}

impl RejectLog {
    fn new() -> Self {
        Self {
            count: 0,
            last: None,
            since: Instant::now(),
            logged_any: false,
        }
    }
    fn add(&mut self, r: Reject) {
        self.count += 1;
        self.last = Some(r);
        if !self.logged_any {
            warn!("ignoring a bad line from the device ({})", r.as_str());
            self.logged_any = true;
            self.count = 0;
            self.since = Instant::now();
        }
    }
    fn flush(&mut self, force: bool) {
        if self.count > 0 && (force || self.since.elapsed() >= Duration::from_secs(1)) {
            warn!(
                "ignored {} bad line(s) from the device in the last {:.1} s (last: {})",
                self.count,
                self.since.elapsed().as_secs_f64(),
                self.last.map_or("", Reject::as_str)
            );
            self.count = 0;
            self.since = Instant::now();
        }
    }
}

/// Why a connection ended; `healthy`: the device answered the hello with
/// our version and number of sections and sent valid measurements (resets
/// the reconnect backoff).
pub(super) struct SessionEnd {
    pub(super) why: String,
    pub(super) healthy: bool,
}

/// Bytes each way over one-second windows, against the link's baud rate.
pub(super) struct Traffic {
    pub(super) since: Instant,
    pub(super) rx: u64,
    pub(super) tx: u64,
    pub(super) warned: Option<Instant>,
}

impl Traffic {
    /// Warn above this share of what 8N1 carries (baud / 10 bytes per
    /// second and direction).
    const LIMIT: f64 = 0.9;

    fn new() -> Self {
        Self {
            since: Instant::now(),
            rx: 0,
            tx: 0,
            warned: None,
        }
    }

    fn check(&mut self, baud: Option<u32>) {
        let dt = self.since.elapsed().as_secs_f64();
        if dt < 1.0 {
            return;
        }
        let (rx, tx) = (self.rx as f64 / dt, self.tx as f64 / dt);
        (self.since, self.rx, self.tx) = (Instant::now(), 0, 0);
        let Some(baud) = baud else { return };
        let cap = f64::from(baud) / 10.0;
        let quiet = self
            .warned
            .is_some_and(|w| w.elapsed() < Duration::from_secs(10));
        if (rx > Self::LIMIT * cap || tx > Self::LIMIT * cap) && !quiet {
            warn!(
                "device traffic does not fit {baud} Bd: {:.2} kB/s from the device, {:.2} kB/s to it, 8N1 carries {:.2} kB/s each way (warning above {:.0} %); raise --baud or lower the device's Q rate (docs/bridge.md, frames and baud rates)",
                rx / 1e3,
                tx / 1e3,
                cap / 1e3,
                Self::LIMIT * 100.0
            );
            self.warned = Some(Instant::now());
        }
    }
}

/// Serve one connection. `None` when asked to stop, else why it ended.
pub(super) fn session(
    conn: &mut dyn Conn,
    t: &LinkTiming,
    layout: &SectionLayout,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
    seq: &mut u64,
) -> Option<SessionEnd> {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 512];
    let mut session = Session::new(t, layout, shared);
    if let Err(e) = conn.write_frame(session.hello_frame.as_bytes()) {
        return session.end(format!("write failed: {e}"));
    }
    session.traffic.tx += session.hello_frame.len() as u64;
    loop {
        if stop.load(Ordering::SeqCst) {
            *seq += 1;
            let _ = conn.write_frame(
                protocol::encode_command(*seq, session.sections, &Shape::zeros()).as_bytes(),
            );
            session.rejects.flush(true);
            info!("stopping: sent u = 0 to the device");
            return None;
        }
        let fresh = match session.freshness() {
            Ok(fresh) => fresh,
            Err(why) => return session.end(why),
        };
        if let Err(why) = session.command(conn, fresh, seq) {
            return session.end(why);
        }
        // Read until the next keep-alive, at most COMMAND_POLL (a new held
        // command is sent within that).
        let wait = session
            .next_keepalive
            .saturating_duration_since(Instant::now())
            .min(COMMAND_POLL);
        match conn.read_for(&mut buf, wait) {
            Ok(ReadOutcome::Closed) => {
                return session.end("device closed the connection".into());
            }
            Ok(ReadOutcome::Idle) => {}
            Ok(ReadOutcome::Data(n)) => {
                session.traffic.rx += n as u64;
                let mut err = None;
                decoder.feed(&buf[..n], &mut |r| {
                    if let Some(e) = session.frame(r) {
                        err = Some(e);
                    }
                });
                if let Some(e) = err {
                    return session.end(e);
                }
                if session.silent_logged
                    && session.last_valid.is_some_and(|at| at.elapsed() <= t.stale)
                {
                    info!("device answering again");
                    session.silent_logged = false;
                }
            }
            Err(e) => return session.end(format!("read failed: {e}")),
        }
        session.rejects.flush(false);
        session.traffic.check(t.baud);
    }
}

/// What one connection knows: whether the device said hello in our
/// version, when it last sent a valid measurement, what was last written.
struct Session<'a> {
    t: &'a LinkTiming,
    shared: &'a Mutex<Shared>,
    sections: usize,
    hello_frame: String,
    started: Instant,
    last_valid: Option<Instant>,
    /// The version of the device's hello answer (`None`: none yet, or a
    /// robot of another section count).
    hello: Option<u32>,
    silent_logged: bool,
    /// Frames go out on a deadline grid (next = previous deadline +
    /// period), plus one whenever the value changes.
    next_keepalive: Instant,
    last_value: Option<Shape>,
    rejects: RejectLog,
    traffic: Traffic,
}

impl<'a> Session<'a> {
    fn new(t: &'a LinkTiming, layout: &SectionLayout, shared: &'a Mutex<Shared>) -> Self {
        let sections = layout.sections();
        Self {
            t,
            shared,
            sections,
            hello_frame: protocol::encode_host_hello(sections),
            started: Instant::now(),
            last_valid: None,
            hello: None,
            silent_logged: false,
            next_keepalive: Instant::now(),
            last_value: None,
            rejects: RejectLog::new(),
            traffic: Traffic::new(),
        }
    }

    /// The connection ends `why`; it was healthy (the backoff starts over)
    /// if the device answered in our version and sent a valid measurement.
    fn end(&self, why: String) -> Option<SessionEnd> {
        Some(SessionEnd {
            why,
            healthy: self.last_valid.is_some() && self.speaks_our_frames(),
        })
    }

    /// The device answered the hello in a version whose frames this robot
    /// shares: v2, or v1 for one section (v1 is v2 without the section
    /// count, so a one-section v1 device's frames are v2's).
    fn speaks_our_frames(&self) -> bool {
        match self.hello {
            Some(protocol::VERSION) => true,
            Some(1) => self.sections == 1,
            _ => false,
        }
    }

    /// Whether the newest measurement is fresh; `Err(why)` when the device
    /// stayed silent long enough to reopen the connection.
    fn freshness(&mut self) -> Result<bool, String> {
        let quiet_for = self.last_valid.unwrap_or(self.started).elapsed();
        let fresh = quiet_for <= self.t.stale && self.last_valid.is_some();
        if !fresh && !self.silent_logged && self.last_valid.is_some() {
            warn!(
                "device silent for {} ms: commanding u = 0, states flagged DEVICE_STALE",
                quiet_for.as_millis()
            );
            self.silent_logged = true;
        }
        if quiet_for >= self.t.silence_reconnect {
            return Err(match self.hello {
                None => format!(
                    "no answer to the hello `{}` in {:.1} s",
                    self.hello_frame.trim_end(),
                    quiet_for.as_secs_f64()
                ),
                Some(_) => format!("silent for {:.1} s", quiet_for.as_secs_f64()),
            });
        }
        Ok(fresh)
    }

    /// Write a `U` frame when the value changes or a keep-alive is due: the
    /// held input while measurements are fresh and the input is young
    /// enough (checked again right before each write), else 0.
    fn command(&mut self, conn: &mut dyn Conn, fresh: bool, seq: &mut u64) -> Result<(), String> {
        let target = if fresh {
            let s = lock(self.shared);
            gated(s.command, s.inputs, self.t.max_input_age, now_ns())
        } else {
            Shape::zeros()
        };
        let now = Instant::now();
        let keepalive_due = now >= self.next_keepalive;
        if !keepalive_due && self.last_value == Some(target) {
            return Ok(());
        }
        *seq += 1;
        let frame = protocol::encode_command(*seq, self.sections, &target);
        conn.write_frame(frame.as_bytes())
            .map_err(|e| format!("write failed: {e}"))?;
        self.traffic.tx += frame.len() as u64;
        let mut s = lock(self.shared);
        s.stats.frames_sent += 1;
        if s.sent.is_none_or(|(v, _)| v != target) {
            s.sent = Some((target, *seq));
        }
        drop(s);
        self.last_value = Some(target);
        if keepalive_due {
            self.next_keepalive += self.t.keepalive;
            if self.next_keepalive <= now {
                // Fell behind by a whole period (the process was not
                // running): restart the grid rather than burst.
                self.next_keepalive = now + self.t.keepalive;
            }
        }
        Ok(())
    }

    /// Take one decoded line; `Some(why)` when the device is refused
    /// (another protocol version or robot).
    fn frame(&mut self, r: Result<Frame, Reject>) -> Option<String> {
        let sections = self.sections;
        match r {
            // Measurements count only once the device has said it speaks
            // our version.
            Ok(Frame::Measurement(_)) if !self.speaks_our_frames() => {
                lock(self.shared).stats.before_hello += 1;
            }
            // A measurement of another robot (field count) is a bad line,
            // not a state.
            Ok(Frame::Measurement(m)) if m.sections != sections => {
                lock(self.shared).stats.rejected_lines += 1;
                self.rejects.add(Reject::BadFields);
            }
            Ok(Frame::Measurement(m)) => {
                let mut s = lock(self.shared);
                s.measurement = Some((m, Instant::now()));
                s.stats.measurements += 1;
                self.last_valid = Some(Instant::now());
            }
            Ok(Frame::Hello {
                version,
                sections: theirs,
                name,
            }) => {
                self.hello = Some(version);
                if version == 1 && sections == 1 {
                    info!(
                        "device says hello: `{name}`, protocol v1 (a one-section device: its frames are v2's, accepted)"
                    );
                    return None;
                }
                if version != protocol::VERSION {
                    let v1 = if version == 1 {
                        format!(" (v1 devices have one section, the scenario's robot {sections})")
                    } else {
                        String::new()
                    };
                    return Some(format!(
                        "device speaks protocol v{version}, this bridge speaks v{}{v1}",
                        protocol::VERSION
                    ));
                } else if theirs != Some(sections as u32) {
                    // Same protocol, another robot: refused like a version
                    // mismatch (and not counted healthy).
                    self.hello = None;
                    return Some(format!(
                        "device `{name}` has {} section(s), the scenario's robot {sections} (proximal_lengths)",
                        theirs.unwrap_or(0)
                    ));
                }
                info!("device says hello: `{name}`, protocol {version}, {sections} section(s)");
            }
            Ok(Frame::Sensor(_)) if !self.speaks_our_frames() => {
                lock(self.shared).stats.before_hello += 1;
            }
            Ok(Frame::Sensor(f)) => {
                let captured_ns = now_ns().saturating_sub(f.age_us.saturating_mul(1000));
                let mut s = lock(self.shared);
                if s.sensed.len() == SENSED {
                    s.sensed.pop_front();
                }
                s.sensed.push_back((f, captured_ns));
                if let protocol::SensorReading::Tip(p) = f.reading {
                    s.last_tip = Some(p);
                }
                s.last_sensor = Some(Instant::now());
                s.stats.sensor_frames += 1;
                self.last_valid = Some(Instant::now());
            }
            Ok(Frame::DeviceError(text)) => warn!("device: {text}"),
            Ok(Frame::Command { .. }) => self.rejects.add(Reject::BadFields),
            Err(r) => {
                lock(self.shared).stats.rejected_lines += 1;
                self.rejects.add(r);
            }
        }
        None
    }
}
