//! The messages the three processes exchange, their service names and the
//! clock they are stamped with.
//!
//! Every message is a fixed-size `#[repr(C)]` value without heap data, so it
//! can live in iceoryx2 shared memory and be read by a peer written in another
//! language (e.g. Python `ctypes.Structure` with the same field order and a
//! static `type_name()` returning the `#[type_name]` given here). The layout of
//! each message is pinned by compile-time assertions below and by the layout
//! test in `common/tests/link.rs`: changing a field changes the size or an
//! offset and fails the build, so a layout change is always deliberate.
//! iceoryx2 refuses a peer whose type name, size or alignment differ
//! (`IncompatibleTypes`, reported as [`crate::link::LinkError::LayoutMismatch`]).
//! A change that keeps size and alignment (reordering or retyping fields) is
//! invisible to that check: give the type a new name then (e.g.
//! `sprout::PlantState2`) so old and new peers refuse each other instead of
//! misreading bytes.
//!
//! # Topics and their event services
//!
//! Each topic is one iceoryx2 publish/subscribe service plus one *paired event
//! service*:
//!
//! | topic                | pub/sub service             | event service                     | publisher  |
//! |----------------------|-----------------------------|-----------------------------------|------------|
//! | [`Topic::State`]     | `sprout/<instance>/state`   | `sprout/<instance>/state/event`   | plant      |
//! | [`Topic::Input`]     | `sprout/<instance>/input`   | `sprout/<instance>/input/event`   | controller |
//! | [`Topic::Reference`] | `sprout/<instance>/reference` | `sprout/<instance>/reference/event` | reference |
//!
//! Why the pairing: an iceoryx2 `Subscriber` has no file descriptor and
//! cannot block. The only iceoryx2 port a process can sleep on is an event
//! `Listener` (directly with `Listener::timed_wait`, or through a `WaitSet`,
//! which can attach only listeners). So the publishing side sends the sample
//! and *then* notifies the topic's event service; the receiving side sleeps on
//! its listener and, once woken, drains the subscriber. Notifying after the
//! send guarantees the sample is visible when the receiver wakes. A wake-up
//! without a new sample (a notification whose sample was already drained) is
//! harmless: the receiver finds nothing new and waits again.
//! [`crate::link`] does both halves; no process talks to iceoryx2 directly.

use core::fmt;
use core::mem::{align_of, offset_of, size_of};
use std::str::FromStr;

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;

use crate::scenario::MAX_HORIZON;
use crate::types::{Configuration, GrowthInput, ReferencePoint, TipPosition};

// ---------------------------------------------------------------------------
// Clock
// ---------------------------------------------------------------------------

/// `CLOCK_MONOTONIC` in nanoseconds.
///
/// One clock for every process on the machine (unlike `std::time::Instant`,
/// whose value cannot be sent), so `now_ns() - msg.stamp_ns` measured in the
/// receiving process is the message's latency. Monotonic, not wall time: it
/// does not jump with NTP and starts at an arbitrary point (boot).
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always
    // available on Linux, so the call cannot fail.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// Nanoseconds elapsed since a `now_ns()` stamp taken in any process on this
/// machine (0 if the stamp lies in the future, e.g. an unset stamp of 0 gives
/// the time since boot).
pub fn elapsed_since_ns(stamp_ns: u64) -> u64 {
    now_ns().saturating_sub(stamp_ns)
}

// ---------------------------------------------------------------------------
// Messages
// ---------------------------------------------------------------------------

/// What every message on a Sprout topic provides; used by [`crate::link`].
pub trait Message: ZeroCopySend + fmt::Debug + Copy + 'static {
    /// The topic the message travels on.
    const TOPIC: Topic;
    /// Publisher's sequence number (starts at 1; 0 = never published).
    fn seq(&self) -> u64;
    /// `CLOCK_MONOTONIC` (ns) when the message was published.
    fn stamp_ns(&self) -> u64;
    /// Set by [`crate::link::Publisher::publish`] right before the send.
    fn set_stamp_ns(&mut self, stamp_ns: u64);
}

/// Bits of [`PlantState::flags`].
///
/// The plant sets them; the controller, the recorder and the summary read
/// them. Unknown bits must be ignored by readers (forward compatible) and are
/// never set by this build (see [`plant_flags::KNOWN`]).
pub mod plant_flags {
    /// The plant is applying the safe input `u = 0` instead of a controller
    /// input (watchdog fired, or no input received yet). `u_applied` is then
    /// all zeros and `input_seq` still names the last input received (0 if
    /// none).
    pub const SAFE_INPUT: u32 = 1 << 0;
    /// The watchdog fired: no fresh `ControlInput` arrived within the
    /// watchdog time (SPEC §2, default 3 controller periods). Always set
    /// together with [`SAFE_INPUT`]; cleared by the next fresh input.
    pub const STALE_INPUT: u32 = 1 << 1;
    /// No `ControlInput` has been received since the plant started (set
    /// together with [`SAFE_INPUT`]). Lets a reader tell start-up from a
    /// controller that went silent.
    pub const NO_INPUT_YET: u32 = 1 << 2;
    /// The actuator limits clipped the commanded input (plus disturbance):
    /// `u_applied` differs from what the controller asked for.
    pub const INPUT_SATURATED: u32 = 1 << 3;
    /// The arc length `s` is held at `s_min` or `s_max` by the plant.
    pub const S_AT_LIMIT: u32 = 1 << 4;
    /// An input disturbance `w` (noise or bias) is active in this run.
    pub const DISTURBED: u32 = 1 << 5;
    /// The last state of the run: the plant stops publishing after it, so
    /// peers can finish cleanly instead of timing out.
    pub const FINAL: u32 = 1 << 6;
    /// A hardware bridge lost its device (disconnected, or no valid
    /// measurement within its staleness limit): `q` and `p` are the last
    /// measured values, not current ones, and `u_applied` is zero (the device
    /// stops by the protocol's device-side watchdog; the bridge commands
    /// zero while it can). Set together with [`SAFE_INPUT`]; cleared by the
    /// next valid measurement. See `docs/bridge.md`.
    pub const DEVICE_STALE: u32 = 1 << 7;
    /// All bits this build knows.
    pub const KNOWN: u32 = SAFE_INPUT
        | STALE_INPUT
        | NO_INPUT_YET
        | INPUT_SATURATED
        | S_AT_LIMIT
        | DISTURBED
        | FINAL
        | DEVICE_STALE;
}

/// The plant's measured state, published at the plant's own rate.
///
/// Layout (bytes): size 120, align 8; see the compile-time assertions.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::PlantState")]
pub struct PlantState {
    /// Sequence number, 1, 2, … per plant run.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// Simulated time of this state (s).
    pub sim_time: f64,
    /// Configuration `q = [s, θ, φ]` (m, rad, rad).
    pub q: [f64; 3],
    /// Tip position `p = fk(q) = [x, y, z]` (m).
    pub p: [f64; 3],
    /// Input applied over the last integration step, after saturation and
    /// disturbance `[ṡ, θ̇, φ̇]` (m/s, rad/s, rad/s).
    pub u_applied: [f64; 3],
    /// `seq` of the `ControlInput` the plant holds (0 = none received yet).
    pub input_seq: u64,
    /// `CLOCK_MONOTONIC` (ns) when the plant took that input (0 = none).
    pub input_received_ns: u64,
    /// Bit set of [`plant_flags`].
    pub flags: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
}

/// A controller's answer to one `PlantState`.
///
/// Carries the stamps of the state it answers, so any reader (the plant, the
/// recorder) gets the three latencies of SPEC §5 from one message and its own
/// receive time `t_rx`:
/// state → controller = `state_received_ns − state_stamp_ns`,
/// controller → plant = `t_rx − stamp_ns`,
/// full loop = `t_rx − state_stamp_ns`.
///
/// Layout (bytes): size 104, align 8.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::ControlInput")]
pub struct ControlInput {
    /// Sequence number, 1, 2, … per controller run.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// `seq` of the `PlantState` this input answers.
    pub state_seq: u64,
    /// `stamp_ns` of that `PlantState` (copied).
    pub state_stamp_ns: u64,
    /// `CLOCK_MONOTONIC` (ns) when the controller read that state.
    pub state_received_ns: u64,
    /// `sim_time` of that state (s).
    pub sim_time: f64,
    /// Input to hold `[ṡ, θ̇, φ̇]` (m/s, rad/s, rad/s).
    pub u: [f64; 3],
    /// Wall time of the controller step (µs).
    pub solve_time_us: f64,
    /// KKT residual (∞-norm) of the plan; NaN when not computed.
    pub kkt_residual: f64,
    /// `StepStatus::code()` of sprout-controller: 0 converged,
    /// 1 max_iterations, 2 out_of_time, 3 fallback_shifted, 4 fallback_zero,
    /// 5 rejected_input.
    pub status: u32,
    /// QPs solved in the step (SQP iterations).
    pub sqp_iterations: u32,
    /// Total QP solver iterations in the step.
    pub qp_iterations: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
}

/// The reference over the controller's horizon, from the reference process.
///
/// `samples[k-1]` is the reference `[x, y, z, s, θ, φ]` (`[p; q]`; m, m, m,
/// m, rad, rad) at `t0 + k·dt`, for `k = 1..=len`; entries past `len` are
/// zero and meaningless. A window shorter than the controller's horizon means
/// the reference ends; the controller holds the last sample.
///
/// Layout (bytes): size 3112, align 8.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::ReferenceWindow")]
pub struct ReferenceWindow {
    /// Sequence number, 1, 2, … per reference run.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// Time the window was taken at (s).
    pub t0: f64,
    /// Spacing of the samples (s), normally the controller's `Ts`.
    pub dt: f64,
    /// Number of valid samples, `0..=MAX_HORIZON`.
    pub len: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
    /// `[p; q]` per sample.
    pub samples: [[f64; 6]; MAX_HORIZON],
}

// Layouts are part of the wire format: pin them at compile time.
const _: () = {
    assert!(size_of::<PlantState>() == 120 && align_of::<PlantState>() == 8);
    assert!(offset_of!(PlantState, q) == 24);
    assert!(offset_of!(PlantState, flags) == 112);
    assert!(size_of::<ControlInput>() == 104 && align_of::<ControlInput>() == 8);
    assert!(offset_of!(ControlInput, u) == 48);
    assert!(offset_of!(ControlInput, status) == 88);
    assert!(size_of::<ReferenceWindow>() == 40 + 48 * MAX_HORIZON);
    assert!(align_of::<ReferenceWindow>() == 8);
    assert!(offset_of!(ReferenceWindow, samples) == 40);
};

fn vec3(a: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn arr3(v: &Vector3<f64>) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

impl PlantState {
    /// All zeros (seq 0 = "no state yet").
    pub const ZERO: Self = Self {
        seq: 0,
        stamp_ns: 0,
        sim_time: 0.0,
        q: [0.0; 3],
        p: [0.0; 3],
        u_applied: [0.0; 3],
        input_seq: 0,
        input_received_ns: 0,
        flags: 0,
        _reserved: 0,
    };

    /// A state with the input bookkeeping (`input_seq`, `input_received_ns`)
    /// zero; `stamp_ns` is set when published.
    pub fn new(
        seq: u64,
        sim_time: f64,
        q: &Vector3<f64>,
        p: &Vector3<f64>,
        u_applied: &Vector3<f64>,
        flags: u32,
    ) -> Self {
        Self {
            seq,
            sim_time,
            q: arr3(q),
            p: arr3(p),
            u_applied: arr3(u_applied),
            flags,
            ..Self::ZERO
        }
    }

    pub fn q_vector(&self) -> Vector3<f64> {
        vec3(&self.q)
    }
    pub fn p_vector(&self) -> Vector3<f64> {
        vec3(&self.p)
    }
    pub fn u_applied_vector(&self) -> Vector3<f64> {
        vec3(&self.u_applied)
    }
    pub fn configuration(&self) -> Configuration {
        Configuration::from_vector(&self.q_vector())
    }
    pub fn tip(&self) -> TipPosition {
        TipPosition::from_vector(&self.p_vector())
    }
    pub fn u_applied_input(&self) -> GrowthInput {
        GrowthInput::from_vector(&self.u_applied_vector())
    }
    /// True if every bit of `flag` is set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }
}

/// `Message` for a type with `seq` and `stamp_ns` fields, on `topic`.
macro_rules! message_on_topic {
    ($ty:ty, $topic:expr) => {
        impl Message for $ty {
            const TOPIC: Topic = $topic;
            fn seq(&self) -> u64 {
                self.seq
            }
            fn stamp_ns(&self) -> u64 {
                self.stamp_ns
            }
            fn set_stamp_ns(&mut self, stamp_ns: u64) {
                self.stamp_ns = stamp_ns;
            }
        }
    };
}

impl Default for PlantState {
    fn default() -> Self {
        Self::ZERO
    }
}

message_on_topic!(PlantState, Topic::State);

impl ControlInput {
    /// All zeros, `kkt_residual` 0.
    pub const ZERO: Self = Self {
        seq: 0,
        stamp_ns: 0,
        state_seq: 0,
        state_stamp_ns: 0,
        state_received_ns: 0,
        sim_time: 0.0,
        u: [0.0; 3],
        solve_time_us: 0.0,
        kkt_residual: 0.0,
        status: 0,
        sqp_iterations: 0,
        qp_iterations: 0,
        _reserved: 0,
    };

    /// An input answering `state` (copies its `seq`, `stamp_ns` and
    /// `sim_time`); `state_received_ns` is when the controller read it. The
    /// solver statistics start at zero (`kkt_residual` NaN); fill them in.
    pub fn answering(
        seq: u64,
        state: &PlantState,
        state_received_ns: u64,
        u: &Vector3<f64>,
    ) -> Self {
        Self {
            seq,
            state_seq: state.seq,
            state_stamp_ns: state.stamp_ns,
            state_received_ns,
            sim_time: state.sim_time,
            u: arr3(u),
            kkt_residual: f64::NAN,
            ..Self::ZERO
        }
    }

    pub fn u_vector(&self) -> Vector3<f64> {
        vec3(&self.u)
    }
    pub fn growth_input(&self) -> GrowthInput {
        GrowthInput::from_vector(&self.u_vector())
    }
    /// State → controller latency (ns) recorded in this message.
    pub fn state_to_controller_ns(&self) -> u64 {
        self.state_received_ns.saturating_sub(self.state_stamp_ns)
    }
}

impl Default for ControlInput {
    fn default() -> Self {
        Self::ZERO
    }
}

message_on_topic!(ControlInput, Topic::Input);

/// A reference window would not fit in [`ReferenceWindow`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("reference window of {len} samples exceeds the largest window ({MAX_HORIZON})")]
pub struct WindowTooLong {
    pub len: usize,
}

impl ReferenceWindow {
    /// No samples, all zeros.
    pub const EMPTY: Self = Self {
        seq: 0,
        stamp_ns: 0,
        t0: 0.0,
        dt: 0.0,
        len: 0,
        _reserved: 0,
        samples: [[0.0; 6]; MAX_HORIZON],
    };

    /// A window of `points` (`points[k-1]` at `t0 + k·dt`).
    pub fn from_points(
        seq: u64,
        t0: f64,
        dt: f64,
        points: &[ReferencePoint],
    ) -> Result<Self, WindowTooLong> {
        let mut w = Self {
            seq,
            t0,
            dt,
            ..Self::EMPTY
        };
        w.set_points(points)?;
        Ok(w)
    }

    /// Replace the samples with `points` (entries past them are zeroed).
    pub fn set_points(&mut self, points: &[ReferencePoint]) -> Result<(), WindowTooLong> {
        if points.len() > MAX_HORIZON {
            return Err(WindowTooLong { len: points.len() });
        }
        self.samples = [[0.0; 6]; MAX_HORIZON];
        for (slot, r) in self.samples.iter_mut().zip(points) {
            *slot = [r.p[0], r.p[1], r.p[2], r.q[0], r.q[1], r.q[2]];
        }
        self.len = points.len() as u32;
        Ok(())
    }

    /// Number of valid samples (clamped to `MAX_HORIZON` if a peer sent more).
    pub fn len(&self) -> usize {
        (self.len as usize).min(MAX_HORIZON)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `i` (0-based: the reference at `t0 + (i+1)·dt`), if valid.
    pub fn point(&self, i: usize) -> Option<ReferencePoint> {
        (i < self.len()).then(|| {
            let s = &self.samples[i];
            ReferencePoint {
                p: Vector3::new(s[0], s[1], s[2]),
                q: Vector3::new(s[3], s[4], s[5]),
            }
        })
    }

    /// Time of sample `i` (s): `t0 + (i+1)·dt`.
    pub fn time_of(&self, i: usize) -> f64 {
        self.t0 + (i as f64 + 1.0) * self.dt
    }

    /// The valid samples in order.
    pub fn points(&self) -> impl Iterator<Item = ReferencePoint> + '_ {
        (0..self.len()).filter_map(|i| self.point(i))
    }

    /// Copy the valid samples into `out` without allocating; returns how many
    /// were written (`min(len, out.len())`).
    pub fn write_points(&self, out: &mut [ReferencePoint]) -> usize {
        let n = self.len().min(out.len());
        for (i, slot) in out.iter_mut().take(n).enumerate() {
            if let Some(r) = self.point(i) {
                *slot = r;
            }
        }
        n
    }
}

impl Default for ReferenceWindow {
    fn default() -> Self {
        Self::EMPTY
    }
}

message_on_topic!(ReferenceWindow, Topic::Reference);

// ---------------------------------------------------------------------------
// Names
// ---------------------------------------------------------------------------

/// Longest instance name.
pub const MAX_INSTANCE_LEN: usize = 64;
/// Longest role name (the middle of a node name).
pub const MAX_ROLE_LEN: usize = 32;
/// Prefix of every Sprout service name.
pub const SERVICE_PREFIX: &str = "sprout";
/// Prefix of every Sprout node name.
pub const NODE_PREFIX: &str = "sprout-";

/// A bad instance or role name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("invalid {what} name {name:?}: it is empty")]
    Empty { what: &'static str, name: String },
    #[error("invalid {what} name {name:?}: longer than {max} bytes")]
    TooLong {
        what: &'static str,
        name: String,
        max: usize,
    },
    #[error(
        "invalid {what} name {name:?}: character {found:?} is not allowed (use ASCII letters, digits{extra})"
    )]
    BadChar {
        what: &'static str,
        name: String,
        found: char,
        extra: &'static str,
    },
    #[error("invalid {what} name {name:?}: it must start with an ASCII letter or digit")]
    BadStart { what: &'static str, name: String },
}

/// The name of one running Sprout system; every service and node name
/// contains it, so several systems (or tests) run side by side.
///
/// 1..=64 bytes of ASCII letters, digits, `-` and `_`, starting with a letter
/// or digit (no `/`: it would change the service hierarchy).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Instance(String);

fn validate(what: &'static str, name: &str, max: usize, allow_dash: bool) -> Result<(), NameError> {
    let owned = || name.to_string();
    if name.is_empty() {
        return Err(NameError::Empty {
            what,
            name: owned(),
        });
    }
    if name.len() > max {
        return Err(NameError::TooLong {
            what,
            name: owned(),
            max,
        });
    }
    let ok = |c: char| c.is_ascii_alphanumeric() || c == '_' || (allow_dash && c == '-');
    if let Some(found) = name.chars().find(|&c| !ok(c)) {
        return Err(NameError::BadChar {
            what,
            name: owned(),
            found,
            extra: if allow_dash {
                ", '-' and '_'"
            } else {
                " and '_'"
            },
        });
    }
    if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        return Err(NameError::BadStart {
            what,
            name: owned(),
        });
    }
    Ok(())
}

impl Instance {
    pub fn new(name: &str) -> Result<Self, NameError> {
        validate("instance", name, MAX_INSTANCE_LEN, true)?;
        Ok(Self(name.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl FromStr for Instance {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl fmt::Display for Instance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Check a role name: 1..=32 bytes of ASCII letters, digits and `_` (no `-`,
/// so a node name `sprout-<role>-<instance>` splits unambiguously).
pub fn validate_role(role: &str) -> Result<(), NameError> {
    validate("role", role, MAX_ROLE_LEN, false)
}

/// `sprout-<role>-<instance>`, e.g. `sprout-plant-demo`.
pub fn node_name(role: &str, instance: &Instance) -> Result<String, NameError> {
    validate_role(role)?;
    Ok(format!("{NODE_PREFIX}{role}-{instance}"))
}

/// Split a node name made by [`node_name`] into `(role, instance)`.
pub fn parse_node_name(name: &str) -> Option<(&str, &str)> {
    name.strip_prefix(NODE_PREFIX)?.split_once('-')
}

/// One pub/sub topic of a Sprout system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// [`PlantState`], plant → controller, recorder.
    State,
    /// [`ControlInput`], controller → plant, recorder.
    Input,
    /// [`ReferenceWindow`], reference → controller, recorder.
    Reference,
}

impl Topic {
    pub const ALL: [Topic; 3] = [Topic::State, Topic::Input, Topic::Reference];

    /// Last path segment of the service name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Input => "input",
            Topic::Reference => "reference",
        }
    }

    /// The pub/sub service, `sprout/<instance>/<topic>`.
    pub fn service_name(self, instance: &Instance) -> String {
        format!("{SERVICE_PREFIX}/{instance}/{}", self.as_str())
    }

    /// The paired event service, `sprout/<instance>/<topic>/event` (see the
    /// module docs for why it exists).
    pub fn event_service_name(self, instance: &Instance) -> String {
        format!("{SERVICE_PREFIX}/{instance}/{}/event", self.as_str())
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_names() {
        assert!(Instance::new("demo").is_ok());
        assert!(Instance::new("t-123_ab").is_ok());
        assert!(matches!(Instance::new(""), Err(NameError::Empty { .. })));
        assert!(matches!(
            Instance::new("a/b"),
            Err(NameError::BadChar { found: '/', .. })
        ));
        assert!(matches!(
            Instance::new("-x"),
            Err(NameError::BadStart { .. })
        ));
        let long = "x".repeat(MAX_INSTANCE_LEN + 1);
        assert!(matches!(
            Instance::new(&long),
            Err(NameError::TooLong { .. })
        ));
        let msg = Instance::new("a b").unwrap_err().to_string();
        assert!(msg.contains("\"a b\"") && msg.contains("' '"), "{msg}");
    }

    #[test]
    fn names() {
        let i = Instance::new("demo-1").unwrap();
        assert_eq!(Topic::State.service_name(&i), "sprout/demo-1/state");
        assert_eq!(
            Topic::Reference.event_service_name(&i),
            "sprout/demo-1/reference/event"
        );
        let n = node_name("plant", &i).unwrap();
        assert_eq!(n, "sprout-plant-demo-1");
        assert_eq!(parse_node_name(&n), Some(("plant", "demo-1")));
        assert!(node_name("pl-ant", &i).is_err());
    }

    #[test]
    fn clock_is_monotonic() {
        let a = now_ns();
        let b = now_ns();
        assert!(a > 0 && b >= a);
    }

    #[test]
    fn window_round_trip() {
        let pts: Vec<_> = (0..5)
            .map(|k| ReferencePoint {
                p: Vector3::new(k as f64, 1.0, 2.0),
                q: Vector3::new(0.5, k as f64 * 0.1, -0.2),
            })
            .collect();
        let w = ReferenceWindow::from_points(7, 1.0, 0.1, &pts).unwrap();
        assert_eq!(w.len(), 5);
        assert_eq!(w.points().collect::<Vec<_>>(), pts);
        assert!((w.time_of(0) - 1.1).abs() < 1e-12);
        let mut out = [ReferencePoint::default(); 3];
        assert_eq!(w.write_points(&mut out), 3);
        assert_eq!(out[2], pts[2]);
        let too_long = vec![ReferencePoint::default(); MAX_HORIZON + 1];
        assert!(ReferenceWindow::from_points(1, 0.0, 0.1, &too_long).is_err());
    }
}
