//! `sprout-bridge`: the plant role served by a real robot's microcontroller
//! over a byte stream (TCP or a serial port), speaking the line protocol of
//! [`protocol`] (`docs/bridge.md`).
//!
//! [`DeviceRobot`] implements [`crate::Robot`], so
//! [`crate::node::serve_robot`] runs it with exactly the timing, watchdog,
//! publishing and shutdown of `sprout-plant`. All device I/O happens on one
//! background thread; [`Robot::apply`](crate::Robot::apply) only stores the command and reads the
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
//! Nothing here panics on device input; logs go to stderr through
//! `sprout_node::log`, each line starting `sprout-bridge[<instance>]`.

pub mod fake;
pub mod protocol;

use std::path::PathBuf;
use std::time::Duration;

mod device_io;
mod robot;
mod transport;

use device_io::*;
pub use robot::*;
use transport::*;
pub use transport::{BAUD_RATES, check_baud};

/// Where the device is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `HOST:PORT`.
    Tcp(String),
    /// A tty device path and its baud rate (8N1, raw, no flow control).
    Serial {
        /// The tty device, e.g. `/dev/ttyUSB0`.
        path: PathBuf,
        /// Its baud rate (one of [`BAUD_RATES`]).
        baud: u32,
    },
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
