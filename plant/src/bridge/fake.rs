//! A fake device for tests (and a reference for firmware authors): a
//! kinematic robot `q += dt·u` of any number of sections behind protocol v2
//! on a localhost TCP port,
//! with fault knobs — drop the connection, send garbage, go silent.
//!
//! It implements the device side of `docs/bridge.md`: answers `$H` with its
//! hello, applies each valid `$U` (ṡ ≥ 0, |u| ≤ `u_max`), stops (u = 0, ack 0)
//! when no valid `$U` arrived for [`protocol::DEVICE_WATCHDOG_MS`] or the
//! connection drops, and sends a `$Q` every `period`.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use sprout_common::sections::{self, SectionLayout, Shape, shape_from3};

use super::protocol::{self, Decoder, Frame, Measurement, SensorFrame, SensorReading};
use std::collections::VecDeque;

/// Knobs of the fake device.
#[derive(Debug, Clone)]
pub struct FakeConfig {
    /// The name in the hello answer.
    pub name: String,
    /// The robot's sections (the hello answer says how many).
    pub layout: SectionLayout,
    /// Initial configuration `[s, θ_1, φ_1, …]`.
    pub q0: Shape,
    /// Input magnitude limit per entry (ṡ is also kept ≥ 0).
    pub u_max: Shape,
    /// Measurement period.
    pub period: Duration,
    /// Device-side watchdog.
    pub watchdog: Duration,
    /// Also report the tip position `p = fk(q)`.
    pub send_tip: bool,
    /// Drop the connection once after this many valid command frames (in
    /// total), then accept the reconnect.
    pub disconnect_after_frames: Option<u64>,
    /// After that disconnect, refuse connections (port closed) this long.
    pub down_for: Duration,
    /// After this many command frames, interleave garbage with the
    /// measurements for `garbage_for`.
    pub garbage_after_frames: Option<u64>,
    /// How long the garbage goes on.
    pub garbage_for: Duration,
    /// After this many command frames, send nothing for the duration (still
    /// reading and obeying commands, watchdog included).
    pub silence: Option<(u64, Duration)>,
    /// Protocol version the device answers `$H` with (a wrong one tests
    /// the bridge's version check).
    pub version: u32,
    /// Send raw sensor frames instead of `Q`: every period a tip `T`
    /// captured then and sent this much later (a tracker's latency, with
    /// its age), and the length `L` at once.
    pub raw_sensors: Option<Duration>,
}

impl Default for FakeConfig {
    fn default() -> Self {
        Self {
            name: "fake-kinematic".into(),
            layout: SectionLayout::SINGLE,
            q0: shape_from3(&[0.4, 0.0, 0.0].into()),
            u_max: Shape::repeat(1.0),
            period: Duration::from_millis(10),
            watchdog: Duration::from_millis(protocol::DEVICE_WATCHDOG_MS),
            send_tip: false,
            disconnect_after_frames: None,
            down_for: Duration::ZERO,
            garbage_after_frames: None,
            garbage_for: Duration::from_secs(1),
            silence: None,
            version: protocol::VERSION,
            raw_sensors: None,
        }
    }
}

/// What the fake device saw and did (seconds since it started).
#[derive(Debug, Clone, Default)]
pub struct FakeLog {
    /// `CLOCK_MONOTONIC` (ns, `sprout_ipc::msg::now_ns`) at the device's
    /// t = 0: `start_ns + t·1e9` puts the times below on the clock of the
    /// other processes.
    pub start_ns: u64,
    /// Connections accepted.
    pub connections: u64,
    /// Valid command frames: (t, seq, u).
    pub commands: Vec<(f64, u64, Shape)>,
    /// Lines from the host that did not decode.
    pub rejected: u64,
    /// When the configured disconnect happened.
    pub disconnected_at: Option<f64>,
    /// When garbage was sent: (start, end).
    pub garbage_window: Option<(f64, f64)>,
    /// When the device stayed silent: (start, end).
    pub silence_window: Option<(f64, f64)>,
    /// Times the device watchdog stopped the robot.
    pub watchdog_trips: u64,
    /// Current configuration.
    pub q: Shape,
    /// Longest time between two turns of the device loop (s): a scheduling
    /// hiccup of the test process shows here.
    pub max_loop_gap: f64,
}

/// A running fake device; stops (and joins its thread) when dropped.
pub struct FakeDevice {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<FakeLog>>,
    thread: Option<JoinHandle<()>>,
}

impl FakeDevice {
    /// Listen on `127.0.0.1:<free port>` and serve connections one at a time.
    pub fn spawn(cfg: FakeConfig) -> io::Result<Self> {
        let listener = TcpListener::bind(("127.0.0.1", 0))?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(FakeLog {
            start_ns: sprout_ipc::msg::now_ns(),
            q: cfg.q0,
            ..FakeLog::default()
        }));
        let thread = {
            let (stop, log) = (stop.clone(), log.clone());
            thread::Builder::new()
                .name("fake-device".into())
                .spawn(move || Device::new(cfg, log).serve(listener, addr, &stop))?
        };
        Ok(Self {
            addr,
            stop,
            log,
            thread: Some(thread),
        })
    }

    /// Where it listens (`--tcp` of the bridge).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A copy of what it saw so far.
    pub fn log(&self) -> FakeLog {
        self.log.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

impl Drop for FakeDevice {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Device {
    cfg: FakeConfig,
    log: Arc<Mutex<FakeLog>>,
    start: Instant,
    q: Shape,
    u: Shape,
    ack: u64,
    last_cmd: Option<Instant>,
    frames: u64,
    disconnected: bool,
    garbage_until: Option<Instant>,
    silent_until: Option<Instant>,
    tripped: bool,
    /// Tips captured and not yet sent (raw sensors).
    captured: VecDeque<(Instant, [f64; 3])>,
}

impl Device {
    fn new(cfg: FakeConfig, log: Arc<Mutex<FakeLog>>) -> Self {
        let start = Instant::now();
        log.lock().unwrap_or_else(|e| e.into_inner()).start_ns = sprout_ipc::msg::now_ns();
        Self {
            q: cfg.q0,
            cfg,
            log,
            start,
            u: Shape::zeros(),
            ack: 0,
            last_cmd: None,
            frames: 0,
            disconnected: false,
            garbage_until: None,
            silent_until: None,
            tripped: false,
            captured: VecDeque::new(),
        }
    }

    fn t(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn with_log(&self, f: impl FnOnce(&mut FakeLog)) {
        f(&mut self.log.lock().unwrap_or_else(|e| e.into_inner()));
    }

    fn serve(mut self, mut listener: TcpListener, addr: SocketAddr, stop: &AtomicBool) {
        let mut last = Instant::now();
        while !stop.load(Ordering::SeqCst) {
            match listener.accept() {
                Ok((stream, _)) => {
                    self.with_log(|l| l.connections += 1);
                    let was_down = self.disconnected;
                    let _ = self.connection(stream, stop, &mut last);
                    // Link down: the robot stops.
                    self.u = Shape::zeros();
                    self.ack = 0;
                    self.last_cmd = None;
                    if self.disconnected && !was_down && !self.cfg.down_for.is_zero() {
                        // Close the port for a while: connects are refused.
                        drop(listener);
                        let end = Instant::now() + self.cfg.down_for;
                        while Instant::now() < end && !stop.load(Ordering::SeqCst) {
                            self.integrate(&mut last);
                            thread::sleep(Duration::from_millis(5));
                        }
                        listener = match TcpListener::bind(addr) {
                            Ok(l) if l.set_nonblocking(true).is_ok() => l,
                            _ => return,
                        };
                    }
                }
                Err(_) => {
                    self.integrate(&mut last);
                    thread::sleep(Duration::from_millis(5));
                }
            }
        }
    }

    /// q += dt·u with the device watchdog.
    fn integrate(&mut self, last: &mut Instant) {
        let now = Instant::now();
        let dt = now.duration_since(*last).as_secs_f64();
        *last = now;
        let fresh = self
            .last_cmd
            .is_some_and(|t| now.duration_since(t) <= self.cfg.watchdog);
        if !fresh && self.u != Shape::zeros() {
            self.u = Shape::zeros();
            self.ack = 0;
            if !self.tripped {
                self.tripped = true;
                self.with_log(|l| l.watchdog_trips += 1);
            }
        }
        self.q += dt * self.u;
        let q = self.q;
        self.with_log(|l| l.q = q);
    }

    /// What the device sends this period: a `Q` frame, or (raw sensors)
    /// the tips due and the length.
    fn report(&mut self) -> String {
        let Some(latency) = self.cfg.raw_sensors else {
            return self.measurement();
        };
        let now = Instant::now();
        let p = sections::shape_tip(&self.cfg.layout, &self.q);
        self.captured.push_back((now, [p[0], p[1], p[2]]));
        let mut out = String::new();
        while let Some(&(at, p)) = self.captured.front() {
            if now.duration_since(at) < latency {
                break;
            }
            self.captured.pop_front();
            let age_us = now.duration_since(at).as_micros() as u64;
            out.push_str(&protocol::encode_sensor(&SensorFrame {
                age_us,
                reading: SensorReading::Tip(p),
            }));
        }
        out.push_str(&protocol::encode_sensor(&SensorFrame {
            age_us: 0,
            reading: SensorReading::Length(self.q[0]),
        }));
        out
    }

    fn measurement(&self) -> String {
        let p = self.cfg.send_tip.then(|| {
            let p = sections::shape_tip(&self.cfg.layout, &self.q);
            [p[0], p[1], p[2]]
        });
        protocol::encode_measurement(&Measurement {
            p,
            ..Measurement::new(&self.cfg.layout, self.ack, self.q, self.u)
        })
    }

    fn on_command(&mut self, seq: u64, u: Shape) {
        let t = self.t();
        self.with_log(|l| l.commands.push((t, seq, u)));
        let dof = self.cfg.layout.dof();
        let mut v = Shape::zeros();
        for i in 0..dof {
            v[i] = u[i].clamp(-self.cfg.u_max[i], self.cfg.u_max[i]);
        }
        v[0] = v[0].max(0.0);
        self.u = v;
        self.ack = seq;
        self.last_cmd = Some(Instant::now());
        self.tripped = false;
        self.frames += 1;
        let now = Instant::now();
        if self.cfg.garbage_after_frames == Some(self.frames) {
            self.garbage_until = Some(now + self.cfg.garbage_for);
            let w = (t, t + self.cfg.garbage_for.as_secs_f64());
            self.with_log(|l| l.garbage_window = Some(w));
        }
        if let Some((after, d)) = self.cfg.silence
            && after == self.frames
        {
            self.silent_until = Some(now + d);
            let w = (t, t + d.as_secs_f64());
            self.with_log(|l| l.silence_window = Some(w));
        }
    }

    fn garbage() -> Vec<u8> {
        let mut g = Vec::new();
        g.extend_from_slice(b"\x00\xff\xfe garbage \x13\x37\n");
        // A well-formed line with a wrong checksum.
        let mut bad = protocol::encode_measurement(&Measurement::new(
            &SectionLayout::SINGLE,
            1,
            Shape::repeat(9.0),
            Shape::zeros(),
        ))
        .into_bytes();
        let n = bad.len();
        bad[n - 2] = if bad[n - 2] == b'0' { b'1' } else { b'0' };
        g.extend_from_slice(&bad);
        g.extend_from_slice(&[b'#'; 300]); // overlong, no newline yet
        g.push(b'\n');
        g.extend_from_slice(b"$Q,1,nan,0,0,0,0,0*00\n$Q*ZZ\n");
        g
    }

    fn connection(
        &mut self,
        mut s: TcpStream,
        stop: &AtomicBool,
        last: &mut Instant,
    ) -> io::Result<()> {
        s.set_nonblocking(false)?;
        s.set_read_timeout(Some(Duration::from_millis(2)))?;
        s.set_write_timeout(Some(Duration::from_millis(200)))?;
        s.set_nodelay(true)?;
        let mut dec = Decoder::new();
        let mut buf = [0u8; 512];
        let mut next_q = Instant::now();
        let mut turn = Instant::now();
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(());
            }
            let gap = turn.elapsed().as_secs_f64();
            turn = Instant::now();
            self.with_log(|l| l.max_loop_gap = l.max_loop_gap.max(gap));
            match s.read(&mut buf) {
                Ok(0) => return Ok(()),
                Ok(n) => {
                    let mut frames = Vec::new();
                    let mut rejected = 0;
                    dec.feed(&buf[..n], &mut |r| match r {
                        Ok(f) => frames.push(f),
                        Err(_) => rejected += 1,
                    });
                    if rejected > 0 {
                        self.with_log(|l| l.rejected += rejected);
                    }
                    for f in frames {
                        self.integrate(last);
                        match f {
                            Frame::Hello { .. } if self.silent_until.is_none() => {
                                s.write_all(
                                    protocol::encode_device_hello_version(
                                        self.cfg.version,
                                        self.cfg.layout.sections(),
                                        &self.cfg.name,
                                    )
                                    .as_bytes(),
                                )?;
                            }
                            // A command for another robot is not obeyed.
                            Frame::Command { seq, sections, u }
                                if sections == self.cfg.layout.sections() =>
                            {
                                self.on_command(seq, u)
                            }
                            Frame::Command { .. } => self.with_log(|l| l.rejected += 1),
                            _ => {}
                        }
                    }
                    if !self.disconnected
                        && self
                            .cfg
                            .disconnect_after_frames
                            .is_some_and(|n| self.frames >= n)
                    {
                        self.disconnected = true;
                        let t = self.t();
                        self.with_log(|l| l.disconnected_at = Some(t));
                        let _ = s.shutdown(Shutdown::Both);
                        return Ok(());
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(e),
            }
            self.integrate(last);
            let now = Instant::now();
            if now >= next_q {
                next_q = now + self.cfg.period;
                let silent = self.silent_until.is_some_and(|t| now < t);
                if !silent {
                    if self.garbage_until.is_some_and(|t| now < t) {
                        s.write_all(&Self::garbage())?;
                    }
                    s.write_all(self.report().as_bytes())?;
                }
            }
        }
    }
}
