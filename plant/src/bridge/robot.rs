//! [`DeviceRobot`]: the device as a [`crate::Robot`], and the input-age gate on every command.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use crate::{Reading, Robot};
use nalgebra::Vector3;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_ipc::msg::{ControlInput, now_ns};
use std::collections::VecDeque;

use protocol::{Measurement, SensorFrame, SensorReading};

/// Sensor frames the I/O thread keeps for the plant loop (a second of a
/// 100 Hz tracker and encoder; older ones are dropped when it is full).
pub(super) const SENSED: usize = 256;

use super::*;

/// The newest input the plant role took: its value and when it was made
/// (the controller's publication stamp, or its receipt if that is unset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TakenInput {
    pub(super) u: Shape,
    pub(super) origin_ns: u64,
}

/// The watchdog rule at the moment a frame is written: the held command
/// only while it is the value of an input no older than `max_age`, else
/// u = 0. (After a stall the plant loop may replay the held input for a
/// while; the age, not the replay, decides.) The inputs are the newest
/// taken and the one before it: between taking a new input and its next
/// tick the plant loop still holds the previous one, which stays what the
/// device gets while it is young enough, rather than a u = 0 frame.
pub(super) fn gated(
    command: Shape,
    inputs: [Option<TakenInput>; 2],
    max_age: Duration,
    now: u64,
) -> Shape {
    let max_age_ns = u64::try_from(max_age.as_nanos()).unwrap_or(u64::MAX);
    let young = |i: &TakenInput| i.u == command && now.saturating_sub(i.origin_ns) <= max_age_ns;
    if inputs.iter().flatten().any(young) {
        command
    } else {
        Shape::zeros()
    }
}

/// What the application thread and the I/O thread share.
#[derive(Debug, Default)]
pub(super) struct Shared {
    /// The input the plant role holds (what to send while fresh).
    pub(super) command: Shape,
    /// The newest input taken and the one before it, for the age gate.
    pub(super) inputs: [Option<TakenInput>; 2],
    /// The value currently on the wire and the first `seq` that carried it.
    pub(super) sent: Option<(Shape, u64)>,
    /// The newest valid measurement and when it arrived.
    pub(super) measurement: Option<(Measurement, Instant)>,
    /// Sensor frames not yet taken by the plant loop, with their capture
    /// time (`CLOCK_MONOTONIC` ns: arrival minus their age).
    pub(super) sensed: VecDeque<(SensorFrame, u64)>,
    /// When the newest sensor frame arrived.
    pub(super) last_sensor: Option<Instant>,
    /// The newest tip a `T` frame reported.
    pub(super) last_tip: Option<[f64; 3]>,
    pub(super) connected: bool,
    /// Why the last connection was no good (wrong protocol version, no
    /// hello answer), for the start-up error.
    pub(super) problem: Option<String>,
    /// Counters, for tests and logs.
    pub(super) stats: BridgeStats,
}

/// Counters of the device link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// Connections opened to the device.
    pub connects: u64,
    /// Connections that ended (lost, refused, silent), not by stopping.
    pub disconnects: u64,
    /// `U` frames written.
    pub frames_sent: u64,
    /// Valid `Q` frames taken.
    pub measurements: u64,
    /// Valid `T` and `L` frames taken.
    pub sensor_frames: u64,
    /// Lines from the device that did not decode, or were of another robot.
    pub rejected_lines: u64,
    /// `Q` frames ignored because the device had not answered the hello.
    pub before_hello: u64,
}

pub(super) fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A robot behind a device link: implements [`Robot`] for
/// [`crate::node::serve_robot`].
pub struct DeviceRobot {
    layout: SectionLayout,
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
    /// Start the I/O thread (it connects, and reconnects, by itself) for a
    /// robot of `layout` (a device that reports another number of sections
    /// is refused).
    pub fn start(
        endpoint: Endpoint,
        timing: LinkTiming,
        layout: SectionLayout,
    ) -> io::Result<Self> {
        let shared = Arc::new(Mutex::new(Shared {
            sensed: VecDeque::with_capacity(SENSED),
            ..Shared::default()
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            thread::Builder::new()
                .name("device-io".into())
                .spawn(move || io_thread(&endpoint, &timing, &layout, &shared, &stop))?
        };
        Ok(Self {
            layout,
            shared,
            stop,
            thread: Some(thread),
            timing,
        })
    }

    /// Wait up to `timeout` for the first valid measurement (a `Q` frame
    /// or a sensor frame).
    pub fn wait_for_measurement(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let s = lock(&self.shared);
            if s.measurement.is_some() || s.last_sensor.is_some() {
                return true;
            }
            drop(s);
            if Instant::now() >= deadline {
                return false;
            }
            thread::sleep(Duration::from_millis(5));
        }
    }

    /// The link's counters so far.
    pub fn stats(&self) -> BridgeStats {
        lock(&self.shared).stats
    }

    /// Why the connections so far were no good, if they were not (e.g.
    /// "device speaks protocol v1, this bridge speaks v2").
    pub fn problem(&self) -> Option<String> {
        lock(&self.shared).problem.clone()
    }

    /// A handle that outlives the move of the robot into the plant loop.
    pub fn monitor(&self) -> DeviceMonitor {
        DeviceMonitor {
            layout: self.layout,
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
            let mut s = lock(&shared);
            s.inputs[1] = s.inputs[0];
            s.inputs[0] = Some(TakenInput {
                u: input.u_shape(),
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

    /// A sensor frame arrived within the staleness limit.
    fn sensing(&self, s: &Shared) -> bool {
        s.connected
            && s.last_sensor
                .is_some_and(|at| at.elapsed() <= self.timing.stale)
    }
}

/// Read-only view of a [`DeviceRobot`]'s link (for the end-of-run message).
#[derive(Debug, Clone)]
pub struct DeviceMonitor {
    layout: SectionLayout,
    shared: Arc<Mutex<Shared>>,
}

impl DeviceMonitor {
    /// The newest valid measurement, if any.
    pub fn last_measurement(&self) -> Option<Measurement> {
        lock(&self.shared).measurement.map(|(m, _)| m)
    }

    /// The measured tip (or `fk(q)` of the measured q; for a device of raw
    /// sensors its newest tracked tip), if any.
    pub fn tip(&self) -> Option<[f64; 3]> {
        let s = lock(&self.shared);
        let from_q = s.measurement.map(|(m, _)| {
            m.p.unwrap_or_else(|| {
                let p = sections::shape_tip(&self.layout, &m.q);
                [p[0], p[1], p[2]]
            })
        });
        from_q.or(s.last_tip)
    }

    /// The link's counters so far.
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
    fn layout(&self) -> &SectionLayout {
        &self.layout
    }

    fn apply(&mut self, u: &Shape, _dt: f64) -> Shape {
        let mut s = lock(&self.shared);
        s.command = *u;
        // What the I/O thread may send of it now (u = 0 for an old input).
        let u = gated(s.command, s.inputs, self.timing.max_input_age, now_ns());
        let Some(m) = self.fresh(&s) else {
            if self.sensing(&s) {
                // A device of raw sensors says nothing of what it applies:
                // it applies the command, within a frame time.
                return u;
            }
            // Stale: the device is (by its watchdog) or will be (by our zero
            // command) stopped.
            return Shape::zeros();
        };
        match s.sent {
            // The device has acknowledged a frame carrying this command:
            // believe what it says it applies, up to the wire's rounding.
            Some((v, first)) if v == u && m.ack >= first => {
                let tol = 2.0 * 10f64.powi(-(protocol::INPUT_DECIMALS as i32));
                let close = (0..self.layout.dof()).all(|i| (m.u_applied[i] - u[i]).abs() <= tol);
                if close { u } else { m.u_applied }
            }
            // In flight: the device applies it within a frame time.
            _ => u,
        }
    }

    fn configuration(&self) -> Shape {
        lock(&self.shared)
            .measurement
            .map_or_else(Shape::zeros, |(m, _)| m.q)
    }

    fn tip_position(&self) -> Vector3<f64> {
        match lock(&self.shared).measurement {
            Some((m, _)) => match m.p {
                Some(p) => p.into(),
                None => sections::shape_tip(&self.layout, &m.q),
            },
            None => sections::shape_tip(&self.layout, &Shape::zeros()),
        }
    }

    fn measurement_stale(&self) -> bool {
        let s = lock(&self.shared);
        self.fresh(&s).is_none() && !self.sensing(&s)
    }

    fn take_readings(&mut self, take: &mut dyn FnMut(Reading)) {
        let mut s = lock(&self.shared);
        while let Some((f, captured_ns)) = s.sensed.pop_front() {
            take(match f.reading {
                SensorReading::Tip(p) => Reading::Tip {
                    captured_ns,
                    p: p.into(),
                },
                SensorReading::Marker { section, p } => Reading::Marker {
                    captured_ns,
                    section,
                    p: p.into(),
                },
                SensorReading::Length(v) => Reading::Length { captured_ns, s: v },
            });
        }
    }
}
