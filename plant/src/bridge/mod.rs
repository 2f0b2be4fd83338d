//! `sprout-bridge`: the plant role served by a real robot's microcontroller
//! over a byte stream (TCP or a serial port), speaking the line protocol of
//! [`protocol`] (`docs/bridge.md`).
//!
//! [`DeviceRobot`] implements [`crate::Robot`], so
//! [`crate::node::serve_robot`] runs it with exactly the timing, watchdog,
//! publishing and shutdown of `sprout-plant`. All device I/O happens on one
//! background thread; [`Robot::apply`] only stores the command and reads the
//! newest measurement under a mutex (never blocks on the device):
//!
//! - the thread sends a `U` frame when the command changes and every
//!   [`protocol::KEEPALIVE_MS`] otherwise, reads `Q` frames and keeps the
//!   newest;
//! - no valid measurement for `stale` (default 200 ms), or no connection:
//!   the robot is *stale* — states are flagged `DEVICE_STALE | SAFE_INPUT`
//!   with `u_applied = 0`, and the thread commands u = 0 as long as the link
//!   is up (the device's own watchdog stops it when the link is down);
//! - a broken or refused connection is retried with exponential backoff
//!   (50 ms … 1 s); a connection silent for `silence_reconnect` is dropped
//!   and reopened; garbage is counted and logged at most once a second.
//!
//! Nothing here panics on device input; logs go to stderr, prefixed
//! `sprout-bridge:`.

pub mod fake;
pub mod protocol;

use std::io::{self, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use crate::Robot;
use nalgebra::Vector3;
use sprout_common::kinematics;
use sprout_ipc::msg::{ControlInput, now_ns};

use protocol::{Decoder, Frame, Measurement, Reject};

/// Where the device is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `HOST:PORT`.
    Tcp(String),
    /// A tty device path and its baud rate (8N1, raw, no flow control).
    Serial { path: PathBuf, baud: u32 },
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Tcp(a) => write!(f, "tcp {a}"),
            Endpoint::Serial { path, baud } => write!(f, "serial {} @ {baud} Bd", path.display()),
        }
    }
}

/// Timing of the device link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkTiming {
    /// No valid measurement for this long → stale (flagged, u = 0 sent).
    pub stale: Duration,
    /// Schedule period of the keep-alive frames (below the promised
    /// [`protocol::KEEPALIVE_MS`], leaving room for a late wake-up).
    pub keepalive: Duration,
    /// Drop and reopen a connection that stayed silent this long.
    pub silence_reconnect: Duration,
    /// Bound on one connect attempt and on one frame write.
    pub io_timeout: Duration,
    /// First and largest reconnect delay.
    pub backoff: (Duration, Duration),
    /// The watchdog rule (`plant.watchdog_periods · Ts`): a `U` frame never
    /// carries an input older than this at the moment it is written; u = 0
    /// is sent instead.
    pub max_input_age: Duration,
    /// The serial link's baud rate (8N1), if any — also for a TCP endpoint
    /// that is a serial link behind a network adapter (`--tcp … --baud`):
    /// the bridge warns when the measured traffic does not fit.
    pub baud: Option<u32>,
}

impl Default for LinkTiming {
    fn default() -> Self {
        Self {
            stale: Duration::from_millis(200),
            keepalive: Duration::from_millis(protocol::KEEPALIVE_SEND_MS),
            silence_reconnect: Duration::from_secs(5),
            io_timeout: Duration::from_millis(200),
            backoff: (Duration::from_millis(50), Duration::from_secs(1)),
            max_input_age: Duration::from_millis(300),
            baud: None,
        }
    }
}

// ------------------------------------------------------------ transport --

/// Outcome of one bounded read.
enum ReadOutcome {
    Data(usize),
    Idle,
    Closed,
}

/// An open byte stream to the device.
trait Conn: Send {
    /// Read what is there, waiting at most `timeout`.
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<ReadOutcome>;
    /// Write all of `bytes` within the connection's write bound.
    fn write_frame(&mut self, bytes: &[u8]) -> io::Result<()>;
}

/// Wait up to `timeout` for `events` on `fd`, with nanosecond resolution:
/// `ppoll` sleeps on an hrtimer, whereas a socket's `SO_RCVTIMEO` is rounded
/// up to whole jiffies (a 1 ms read timeout lasts 4–8 ms), which made the
/// keep-alives late. `Ok(0)` on timeout or EINTR.
fn poll_fd(fd: libc::c_int, events: libc::c_short, timeout: Duration) -> io::Result<libc::c_short> {
    let mut pfd = libc::pollfd {
        fd,
        events,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(3600) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, count 1, a valid timespec, no signal mask.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = io::Error::last_os_error();
        if e.kind() == io::ErrorKind::Interrupted {
            return Ok(0);
        }
        return Err(e);
    }
    Ok(pfd.revents)
}

/// A non-blocking descriptor (a TCP socket or a tty) read and written with
/// `ppoll` waits.
struct FdConn<T> {
    io: T,
    write_timeout: Duration,
}

impl<T: Read + Write + std::os::unix::io::AsRawFd + Send> Conn for FdConn<T> {
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<ReadOutcome> {
        let rev = poll_fd(self.io.as_raw_fd(), libc::POLLIN, timeout)?;
        if rev & libc::POLLNVAL != 0 {
            return Ok(ReadOutcome::Closed);
        }
        if rev & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) == 0 {
            return Ok(ReadOutcome::Idle);
        }
        match self.io.read(buf) {
            Ok(0) => Ok(ReadOutcome::Closed),
            Ok(n) => Ok(ReadOutcome::Data(n)),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(ReadOutcome::Idle)
            }
            Err(e) if e.raw_os_error() == Some(libc::EIO) => Ok(ReadOutcome::Closed),
            Err(e) => Err(e),
        }
    }

    fn write_frame(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + self.write_timeout;
        while !bytes.is_empty() {
            match self.io.write(bytes) {
                Ok(0) => return Err(io::Error::new(io::ErrorKind::WriteZero, "wrote 0 bytes")),
                Ok(n) => bytes = &bytes[n..],
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
                    ) =>
                {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(io::Error::new(io::ErrorKind::TimedOut, "write timed out"));
                    }
                    poll_fd(self.io.as_raw_fd(), libc::POLLOUT, left)?;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

fn connect_tcp(addr: &str, t: &LinkTiming) -> io::Result<Box<dyn Conn>> {
    let mut last = io::Error::new(io::ErrorKind::NotFound, "address resolves to nothing");
    for a in addr.to_socket_addrs()? {
        match TcpStream::connect_timeout(&a, t.io_timeout) {
            Ok(s) => {
                s.set_nodelay(true)?;
                s.set_nonblocking(true)?;
                return Ok(Box::new(FdConn {
                    io: s,
                    write_timeout: t.io_timeout,
                }));
            }
            Err(e) => last = e,
        }
    }
    Err(last)
}

fn baud_constant(baud: u32) -> Option<libc::speed_t> {
    Some(match baud {
        1200 => libc::B1200,
        2400 => libc::B2400,
        4800 => libc::B4800,
        9600 => libc::B9600,
        19200 => libc::B19200,
        38400 => libc::B38400,
        57600 => libc::B57600,
        115200 => libc::B115200,
        230400 => libc::B230400,
        460800 => libc::B460800,
        500000 => libc::B500000,
        921600 => libc::B921600,
        1000000 => libc::B1000000,
        2000000 => libc::B2000000,
        _ => return None,
    })
}

/// The baud rates `--baud` accepts.
pub const BAUD_RATES: &[u32] = &[
    1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000,
    2000000,
];

fn connect_serial(path: &std::path::Path, baud: u32, t: &LinkTiming) -> io::Result<Box<dyn Conn>> {
    use std::os::unix::fs::OpenOptionsExt;
    use std::os::unix::io::AsRawFd;
    let speed = baud_constant(baud).ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("unsupported baud rate {baud}"),
        )
    })?;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
        .open(path)?;
    let fd = file.as_raw_fd();
    // SAFETY: `fd` is an open descriptor owned by `file`; `tio` is a plain
    // C struct filled by tcgetattr before use.
    unsafe {
        let mut tio: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut tio) != 0 {
            return Err(io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut tio);
        tio.c_cflag |= libc::CLOCAL | libc::CREAD;
        tio.c_cflag &= !(libc::CSTOPB | libc::CRTSCTS | libc::PARENB);
        tio.c_cc[libc::VMIN] = 0;
        tio.c_cc[libc::VTIME] = 0;
        if libc::cfsetispeed(&mut tio, speed) != 0
            || libc::cfsetospeed(&mut tio, speed) != 0
            || libc::tcsetattr(fd, libc::TCSANOW, &tio) != 0
        {
            return Err(io::Error::last_os_error());
        }
        libc::tcflush(fd, libc::TCIOFLUSH);
    }
    Ok(Box::new(FdConn {
        io: file,
        write_timeout: t.io_timeout,
    }))
}

fn connect(ep: &Endpoint, t: &LinkTiming) -> io::Result<Box<dyn Conn>> {
    match ep {
        Endpoint::Tcp(a) => connect_tcp(a, t),
        Endpoint::Serial { path, baud } => connect_serial(path, *baud, t),
    }
}

/// Check a baud rate before starting (for the command line).
pub fn check_baud(baud: u32) -> Result<(), String> {
    match baud_constant(baud) {
        Some(_) => Ok(()),
        None => Err(format!(
            "unsupported baud rate {baud}; one of {BAUD_RATES:?}"
        )),
    }
}

// ----------------------------------------------------------------- robot --

fn log(msg: impl std::fmt::Display) {
    eprintln!("sprout-bridge: {msg}");
}

/// The newest input the plant role took: its value and when it was made
/// (the controller's publication stamp, or its receipt if that is unset).
#[derive(Debug, Clone, Copy, PartialEq)]
struct TakenInput {
    u: [f64; 3],
    origin_ns: u64,
}

/// The watchdog rule at the moment a frame is written: the held command
/// only while it is the value of an input no older than `max_age`, else
/// u = 0. (After a stall the plant loop may replay the held input for a
/// while; the age, not the replay, decides.)
fn gated(command: [f64; 3], input: Option<TakenInput>, max_age: Duration, now: u64) -> [f64; 3] {
    let max_age_ns = u64::try_from(max_age.as_nanos()).unwrap_or(u64::MAX);
    match input {
        Some(i) if i.u == command && now.saturating_sub(i.origin_ns) <= max_age_ns => command,
        _ => [0.0; 3],
    }
}

/// What the application thread and the I/O thread share.
#[derive(Debug, Default)]
struct Shared {
    /// The input the plant role holds (what to send while fresh).
    command: [f64; 3],
    /// The newest input taken, for the age gate.
    input: Option<TakenInput>,
    /// The value currently on the wire and the first `seq` that carried it.
    sent: Option<([f64; 3], u64)>,
    /// The newest valid measurement and when it arrived.
    measurement: Option<(Measurement, Instant)>,
    connected: bool,
    /// Why the last connection was no good (wrong protocol version, no
    /// hello answer), for the start-up error.
    problem: Option<String>,
    /// Counters, for tests and logs.
    stats: BridgeStats,
}

/// Counters of the device link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeStats {
    pub connects: u64,
    pub disconnects: u64,
    pub frames_sent: u64,
    pub measurements: u64,
    pub rejected_lines: u64,
    /// `Q` frames ignored because the device had not answered the hello.
    pub before_hello: u64,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A robot behind a device link: implements [`Robot`] for
/// [`crate::node::serve_robot`].
pub struct DeviceRobot {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    timing: LinkTiming,
}

impl std::fmt::Debug for DeviceRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceRobot")
            .field("timing", &self.timing)
            .finish_non_exhaustive()
    }
}

impl DeviceRobot {
    /// Start the I/O thread (it connects, and reconnects, by itself).
    pub fn start(endpoint: Endpoint, timing: LinkTiming) -> io::Result<Self> {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            thread::Builder::new()
                .name("device-io".into())
                .spawn(move || io_thread(&endpoint, &timing, &shared, &stop))?
        };
        Ok(Self {
            shared,
            stop,
            thread: Some(thread),
            timing,
        })
    }

    /// Wait up to `timeout` for the first valid measurement.
    pub fn wait_for_measurement(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            if lock(&self.shared).measurement.is_some() {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn stats(&self) -> BridgeStats {
        lock(&self.shared).stats
    }

    /// Why the connections so far were no good, if they were not (e.g.
    /// "device speaks protocol v2, this bridge speaks v1").
    pub fn problem(&self) -> Option<String> {
        lock(&self.shared).problem.clone()
    }

    /// A handle that outlives the move of the robot into the plant loop.
    pub fn monitor(&self) -> DeviceMonitor {
        DeviceMonitor {
            shared: self.shared.clone(),
        }
    }

    /// The hook for [`crate::node::serve_robot`]: records every input the
    /// plant role takes (value and age), so that each `U` frame is gated by
    /// the age of the input it carries when it is written.
    pub fn input_observer(&self) -> impl FnMut(&ControlInput, u64) + Send + 'static {
        let shared = self.shared.clone();
        move |input, received_ns| {
            let origin_ns = if input.stamp_ns != 0 && input.stamp_ns <= received_ns {
                input.stamp_ns
            } else {
                received_ns
            };
            lock(&shared).input = Some(TakenInput {
                u: input.u,
                origin_ns,
            });
        }
    }

    fn fresh(&self, s: &Shared) -> Option<Measurement> {
        match s.measurement {
            Some((m, at)) if s.connected && at.elapsed() <= self.timing.stale => Some(m),
            _ => None,
        }
    }
}

/// Read-only view of a [`DeviceRobot`]'s link (for the end-of-run message).
#[derive(Debug, Clone)]
pub struct DeviceMonitor {
    shared: Arc<Mutex<Shared>>,
}

impl DeviceMonitor {
    /// The newest valid measurement, if any.
    pub fn last_measurement(&self) -> Option<Measurement> {
        lock(&self.shared).measurement.map(|(m, _)| m)
    }

    /// The measured tip (or `fk(q)` of the measured q), if any.
    pub fn tip(&self) -> Option<[f64; 3]> {
        self.last_measurement().map(|m| {
            m.p.unwrap_or_else(|| {
                let p = kinematics::forward(&m.q.into());
                [p[0], p[1], p[2]]
            })
        })
    }

    pub fn stats(&self) -> BridgeStats {
        lock(&self.shared).stats
    }
}

impl Drop for DeviceRobot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Robot for DeviceRobot {
    fn apply(&mut self, u: &Vector3<f64>, _dt: f64) -> Vector3<f64> {
        let mut s = lock(&self.shared);
        s.command = [u[0], u[1], u[2]];
        // What the I/O thread may send of it now (u = 0 for an old input).
        let u = gated(s.command, s.input, self.timing.max_input_age, now_ns());
        let Some(m) = self.fresh(&s) else {
            // Stale: the device is (by its watchdog) or will be (by our zero
            // command) stopped.
            return Vector3::zeros();
        };
        match s.sent {
            // The device has acknowledged a frame carrying this command:
            // believe what it says it applies, up to the wire's rounding.
            Some((v, first)) if v == u && m.ack >= first => {
                let tol = 2.0 * 10f64.powi(-(protocol::INPUT_DECIMALS as i32));
                let close = (0..3).all(|i| (m.u_applied[i] - u[i]).abs() <= tol);
                if close { u.into() } else { m.u_applied.into() }
            }
            // In flight: the device applies it within a frame time.
            _ => u.into(),
        }
    }

    fn configuration(&self) -> Vector3<f64> {
        lock(&self.shared)
            .measurement
            .map_or_else(Vector3::zeros, |(m, _)| m.q.into())
    }

    fn tip_position(&self) -> Vector3<f64> {
        match lock(&self.shared).measurement {
            Some((m, _)) => match m.p {
                Some(p) => p.into(),
                None => kinematics::forward(&m.q.into()),
            },
            None => kinematics::forward(&Vector3::zeros()),
        }
    }

    fn measurement_stale(&self) -> bool {
        self.fresh(&lock(&self.shared)).is_none()
    }
}

// ------------------------------------------------------------- I/O loop --

/// How often the I/O thread looks for a new held command between reads.
const COMMAND_POLL: Duration = Duration::from_millis(2);

/// Sleep up to `d` in small steps; false if asked to stop meanwhile.
fn nap(d: Duration, stop: &AtomicBool) -> bool {
    let end = Instant::now() + d;
    while Instant::now() < end {
        if stop.load(Ordering::SeqCst) {
            return false;
        }
        thread::sleep(Duration::from_millis(10).min(end.saturating_duration_since(Instant::now())));
    }
    !stop.load(Ordering::SeqCst)
}

fn io_thread(ep: &Endpoint, t: &LinkTiming, shared: &Mutex<Shared>, stop: &AtomicBool) {
    let mut backoff = t.backoff.0;
    let mut failures = 0u64;
    let mut seq = 0u64;
    while !stop.load(Ordering::SeqCst) {
        match connect(ep, t) {
            Ok(mut conn) => {
                log(format!("connected to device at {ep}"));
                {
                    let mut s = lock(shared);
                    s.connected = true;
                    s.sent = None;
                    s.stats.connects += 1;
                }
                let end = session(conn.as_mut(), t, shared, stop, &mut seq);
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
                            backoff = t.backoff.0;
                        } else {
                            failures += 1;
                            lock(shared).problem = Some(why.clone());
                        }
                        log(format!(
                            "device link lost ({why}); states flagged DEVICE_STALE, reconnecting in {} ms",
                            backoff.as_millis()
                        ));
                    }
                }
            }
            Err(e) => {
                failures += 1;
                // Log the first failures, then every 10th: a missing device
                // must not flood the log.
                if failures <= 3 || failures.is_multiple_of(10) {
                    log(format!(
                        "cannot connect to device at {ep}: {e} (attempt {failures}, next in {} ms)",
                        backoff.as_millis()
                    ));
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
struct RejectLog {
    count: u64,
    last: Option<Reject>,
    since: Instant,
    logged_any: bool,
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
            log(format!(
                "ignoring a bad line from the device ({})",
                r.as_str()
            ));
            self.logged_any = true;
            self.count = 0;
            self.since = Instant::now();
        }
    }
    fn flush(&mut self, force: bool) {
        if self.count > 0 && (force || self.since.elapsed() >= Duration::from_secs(1)) {
            log(format!(
                "ignored {} bad line(s) from the device in the last {:.1} s (last: {})",
                self.count,
                self.since.elapsed().as_secs_f64(),
                self.last.map_or("", Reject::as_str)
            ));
            self.count = 0;
            self.since = Instant::now();
        }
    }
}

/// Why a connection ended; `healthy`: the device answered the hello with
/// our version and sent valid measurements (resets the reconnect backoff).
struct SessionEnd {
    why: String,
    healthy: bool,
}

/// Bytes each way over one-second windows, against the link's baud rate.
struct Traffic {
    since: Instant,
    rx: u64,
    tx: u64,
    warned: Option<Instant>,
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
            log(format!(
                "device traffic does not fit {baud} Bd: {:.2} kB/s from the device, {:.2} kB/s                  to it, 8N1 carries {:.2} kB/s each way (warning above {:.0} %); raise --baud                  or lower the device's Q rate (docs/bridge.md, frames and baud rates)",
                rx / 1e3,
                tx / 1e3,
                cap / 1e3,
                Self::LIMIT * 100.0
            ));
            self.warned = Some(Instant::now());
        }
    }
}

/// Serve one connection. `None` when asked to stop, else why it ended.
fn session(
    conn: &mut dyn Conn,
    t: &LinkTiming,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
    seq: &mut u64,
) -> Option<SessionEnd> {
    let mut decoder = Decoder::new();
    let mut rejects = RejectLog::new();
    let mut buf = [0u8; 512];
    let started = Instant::now();
    let mut last_valid: Option<Instant> = None;
    let mut hello: Option<u32> = None;
    let mut traffic = Traffic::new();
    let mut silent_logged = false;
    // Frames go out on a deadline grid (next = previous deadline + period),
    // plus one whenever the value changes.
    let mut next_keepalive = Instant::now();
    let mut last_value: Option<[f64; 3]> = None;
    let end = |why: String, last_valid: Option<Instant>, hello: Option<u32>| {
        Some(SessionEnd {
            why,
            healthy: last_valid.is_some() && hello == Some(protocol::VERSION),
        })
    };
    let hello_frame = protocol::encode_host_hello();
    if let Err(e) = conn.write_frame(hello_frame.as_bytes()) {
        return end(format!("write failed: {e}"), None, None);
    }
    traffic.tx += hello_frame.len() as u64;
    loop {
        if stop.load(Ordering::SeqCst) {
            *seq += 1;
            let _ = conn.write_frame(protocol::encode_command(*seq, &[0.0; 3]).as_bytes());
            rejects.flush(true);
            log("stopping: sent u = 0 to the device");
            return None;
        }
        // Silence bookkeeping.
        let quiet_for = last_valid.unwrap_or(started).elapsed();
        let fresh = quiet_for <= t.stale && last_valid.is_some();
        if !fresh && !silent_logged && last_valid.is_some() {
            log(format!(
                "device silent for {} ms: commanding u = 0, states flagged DEVICE_STALE",
                quiet_for.as_millis()
            ));
            silent_logged = true;
        }
        if quiet_for >= t.silence_reconnect {
            let why = match hello {
                None => format!(
                    "no answer to the hello `{}` in {:.1} s",
                    hello_frame.trim_end(),
                    quiet_for.as_secs_f64()
                ),
                Some(_) => format!("silent for {:.1} s", quiet_for.as_secs_f64()),
            };
            return end(why, last_valid, hello);
        }
        // Command: the held input while measurements are fresh and the input
        // is young enough (checked again right before each write), else 0.
        let target = if fresh {
            let s = lock(shared);
            gated(s.command, s.input, t.max_input_age, now_ns())
        } else {
            [0.0; 3]
        };
        let now = Instant::now();
        let keepalive_due = now >= next_keepalive;
        if keepalive_due || last_value != Some(target) {
            *seq += 1;
            let frame = protocol::encode_command(*seq, &target);
            if let Err(e) = conn.write_frame(frame.as_bytes()) {
                return end(format!("write failed: {e}"), last_valid, hello);
            }
            traffic.tx += frame.len() as u64;
            let mut s = lock(shared);
            s.stats.frames_sent += 1;
            if s.sent.is_none_or(|(v, _)| v != target) {
                s.sent = Some((target, *seq));
            }
            drop(s);
            last_value = Some(target);
            if keepalive_due {
                next_keepalive += t.keepalive;
                if next_keepalive <= now {
                    // Fell behind by a whole period (the process was not
                    // running): restart the grid rather than burst.
                    next_keepalive = now + t.keepalive;
                }
            }
        }
        // Read until the next keep-alive, at most COMMAND_POLL (a new held
        // command is sent within that).
        let wait = next_keepalive
            .saturating_duration_since(Instant::now())
            .min(COMMAND_POLL);
        match conn.read_for(&mut buf, wait) {
            Ok(ReadOutcome::Closed) => {
                return end("device closed the connection".into(), last_valid, hello);
            }
            Ok(ReadOutcome::Idle) => {}
            Ok(ReadOutcome::Data(n)) => {
                traffic.rx += n as u64;
                let mut err = None;
                decoder.feed(&buf[..n], &mut |r| match r {
                    // Measurements count only once the device has said it
                    // speaks our version.
                    Ok(Frame::Measurement(_)) if hello != Some(protocol::VERSION) => {
                        lock(shared).stats.before_hello += 1;
                    }
                    Ok(Frame::Measurement(m)) => {
                        let mut s = lock(shared);
                        s.measurement = Some((m, Instant::now()));
                        s.stats.measurements += 1;
                        last_valid = Some(Instant::now());
                    }
                    Ok(Frame::Hello { version, name }) => {
                        hello = Some(version);
                        if version == protocol::VERSION {
                            log(format!("device says hello: `{name}`, protocol {version}"));
                        } else {
                            err = Some(format!(
                                "device speaks protocol v{version}, this bridge speaks v{}",
                                protocol::VERSION
                            ));
                        }
                    }
                    Ok(Frame::DeviceError(text)) => log(format!("device: {text}")),
                    Ok(Frame::Command { .. }) => rejects.add(Reject::BadFields),
                    Err(r) => {
                        lock(shared).stats.rejected_lines += 1;
                        rejects.add(r);
                    }
                });
                if let Some(e) = err {
                    return end(e, last_valid, hello);
                }
                if silent_logged && last_valid.is_some_and(|at| at.elapsed() <= t.stale) {
                    log("device answering again");
                    silent_logged = false;
                }
            }
            Err(e) => return end(format!("read failed: {e}"), last_valid, hello),
        }
        rejects.flush(false);
        traffic.check(t.baud);
    }
}
