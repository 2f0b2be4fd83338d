//! The messages the three processes exchange, their service names and the
//! clock they are stamped with.
//!
//! Every message is a fixed-size `#[repr(C)]` value without heap data, so it
//! can live in iceoryx2 shared memory and be read by a peer written in another
//! language (e.g. Python `ctypes.Structure` with the same field order and a
//! static `type_name()` returning the `#[type_name]` given here). The layout of
//! each message is pinned by compile-time assertions below and by the layout
//! test in `ipc/tests/link.rs`: changing a field changes the size or an
//! offset and fails the build, so a layout change is always deliberate.
//! iceoryx2 refuses a peer whose type name, size or alignment differ
//! (`IncompatibleTypes`, reported as [`crate::link::LinkError::LayoutMismatch`]).
//! A change that keeps size and alignment (reordering or retyping fields) is
//! invisible to that check: give the type a new name then (e.g.
//! `sprout::PlantState2`) so old and new peers refuse each other instead of
//! misreading bytes.
//!
//! # Wire versions
//!
//! [`WIRE_VERSION`] 2 (multi-section robots, docs/model.md §7): `PlantState` and
//! `ControlInput` carry `sections: u32` and `[f64; MAX_DOF]` arrays for `q`
//! and `u`, under the new type names `sprout::PlantState2` and
//! `sprout::ControlInput2`. Version 1 (`sprout::PlantState`,
//! `sprout::ControlInput`: one section, `[f64; 3]`) is refused by iceoryx2;
//! the link names both versions in its error ([`wire_version`]).
//! `ReferenceWindow` and `PredictedPath` are the same in both versions;
//! `GrowthPlan` (the reference's growth plan) came with version 2 and has no
//! older form.
//!
//! Version 3: `ControlInput` carries `controller_id: u64` (the controller
//! run's identity, for the plant's takeover rule) as
//! `sprout::ControlInput3`; every other message is version 2's. `Goal`
//! (a tip goal at run time) and `StateEstimate` (the plant estimator's
//! covariance and, simulated, the true configuration) came with version 3
//! and have no older form.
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
//! | [`Topic::Plan`]      | `sprout/<instance>/plan`    | `sprout/<instance>/plan/event`    | controller |
//! | [`Topic::GrowthPlan`] | `sprout/<instance>/growth_plan` | `sprout/<instance>/growth_plan/event` | reference |
//! | [`Topic::Goal`]      | `sprout/<instance>/goal`    | `sprout/<instance>/goal/event`    | `sprout goal`, any client |
//! | [`Topic::Estimate`]  | `sprout/<instance>/estimate` | `sprout/<instance>/estimate/event` | plant (with `[plant.sensors]`) |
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

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;
use sprout_common::scenario::MAX_HORIZON;
use sprout_common::sections::{MAX_DOF, MAX_SECTIONS, SectionLayout, Shape};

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

mod clock;
mod estimate;
mod goal;
mod growth;
mod input;
mod names;
mod plan;
mod state;
mod window;

pub use clock::{elapsed_since_ns, now_ns, run_identity};
pub use estimate::{COVARIANCE_ENTRIES, StateEstimate};
pub use goal::Goal;
pub use growth::{
    GROWTH_PLAN_POINTS, GROWTH_PLAN_REASON_LEN, GrowthPlan, PlannerStatus, UnreachableReason,
};
pub use input::ControlInput;
pub use names::*;
pub use plan::PredictedPath;
pub use sprout_common::PlantFlags;
pub use state::PlantState;
pub use window::{ReferenceWindow, UnusableWindow, WindowTooLong, window_at};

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

/// The version of the message layouts this build speaks (see the module
/// documentation).
pub const WIRE_VERSION: u32 = 3;

/// The wire version a Sprout message type name belongs to (`None`: not a
/// Sprout type name). `sprout::ReferenceWindow` and `sprout::PredictedPath`
/// are in every version; they report the current one, as do
/// `sprout::GrowthPlan` and `sprout::PlantState2` (versions 2 and 3).
pub fn wire_version(type_name: &str) -> Option<u32> {
    match type_name {
        "sprout::PlantState" | "sprout::ControlInput" => Some(1),
        "sprout::ControlInput2" => Some(2),
        "sprout::PlantState2"
        | "sprout::ControlInput3"
        | "sprout::ReferenceWindow"
        | "sprout::PredictedPath"
        | "sprout::GrowthPlan"
        | "sprout::Goal"
        | "sprout::StateEstimate" => Some(WIRE_VERSION),
        _ => None,
    }
}

/// True when a message claiming `sections` sections fits `layout` (a
/// reader refuses a message of another robot).
pub fn sections_ok(sections: u32, layout: &SectionLayout) -> bool {
    sections as usize == layout.sections() && (1..=MAX_SECTIONS).contains(&layout.sections())
}

/// The `#[type_name]` of `M` (e.g. `sprout::PlantState`): with its size and
/// alignment, what iceoryx2 compares when a peer opens a service, and what
/// a gateway sends along with the bytes.
pub fn type_name<M: Message>() -> &'static str {
    // SAFETY: `type_name` is unsafe only because implementors promise layout
    // equality across languages; reading it is fine.
    unsafe { <M as ZeroCopySend>::type_name() }
}

// Layouts are part of the wire format: pin them at compile time.
const _: () = {
    assert!(MAX_DOF == 9);
    assert!(size_of::<PlantState>() == 216 && align_of::<PlantState>() == 8);
    assert!(offset_of!(PlantState, q) == 24);
    assert!(offset_of!(PlantState, p) == 96);
    assert!(offset_of!(PlantState, u_applied) == 120);
    assert!(offset_of!(PlantState, flags) == 208);
    assert!(offset_of!(PlantState, sections) == 212);
    assert!(size_of::<ControlInput>() == 160 && align_of::<ControlInput>() == 8);
    assert!(offset_of!(ControlInput, u) == 48);
    assert!(offset_of!(ControlInput, status) == 136);
    assert!(offset_of!(ControlInput, sections) == 148);
    assert!(offset_of!(ControlInput, controller_id) == 152);
    assert!(size_of::<ReferenceWindow>() == 40 + 48 * MAX_HORIZON);
    assert!(align_of::<ReferenceWindow>() == 8);
    assert!(offset_of!(ReferenceWindow, samples) == 40);
    assert!(size_of::<PredictedPath>() == 48 + 24 * MAX_HORIZON);
    assert!(align_of::<PredictedPath>() == 8);
    assert!(offset_of!(PredictedPath, len) == 40);
    assert!(offset_of!(PredictedPath, tips) == 48);
    assert!(GROWTH_PLAN_POINTS == 64 && GROWTH_PLAN_REASON_LEN == 64);
    assert!(size_of::<GrowthPlan>() == 6792 && align_of::<GrowthPlan>() == 8);
    assert!(offset_of!(GrowthPlan, status) == 48);
    assert!(offset_of!(GrowthPlan, len) == 64);
    assert!(offset_of!(GrowthPlan, reason) == 72);
    assert!(offset_of!(GrowthPlan, times) == 136);
    assert!(offset_of!(GrowthPlan, tips) == 648);
    assert!(offset_of!(GrowthPlan, configurations) == 2184);
    assert!(size_of::<Goal>() == 48 && align_of::<Goal>() == 8);
    assert!(offset_of!(Goal, position) == 16);
    assert!(offset_of!(Goal, sender_id) == 40);
    assert!(COVARIANCE_ENTRIES == 45);
    assert!(size_of::<StateEstimate>() == 512 && align_of::<StateEstimate>() == 8);
    assert!(offset_of!(StateEstimate, q_true) == 32);
    assert!(offset_of!(StateEstimate, covariance) == 104);
    assert!(offset_of!(StateEstimate, tip_sigma) == 464);
    assert!(offset_of!(StateEstimate, dropped) == 504);
};

fn vec3(a: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn arr3(v: &Vector3<f64>) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

fn shape(a: &[f64; MAX_DOF]) -> Shape {
    Shape::from_column_slice(a)
}

fn arr_dof(v: &Shape) -> [f64; MAX_DOF] {
    let mut a = [0.0; MAX_DOF];
    a.copy_from_slice(v.as_slice());
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use sprout_common::ReferencePoint;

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
    fn plan_round_trip() {
        let tips: Vec<_> = (0..4).map(|k| Vector3::new(k as f64, -1.0, 0.5)).collect();
        let mut p = PredictedPath::EMPTY;
        p.set_tips(&tips);
        assert_eq!(p.len, 4);
        assert_eq!(p.tips().collect::<Vec<_>>(), tips);
        assert_eq!(p.tips[4], [0.0; 3]);
        let many = vec![Vector3::new(1.0, 2.0, 3.0); MAX_HORIZON + 5];
        p.set_tips(&many);
        assert_eq!(p.len as usize, MAX_HORIZON);
        p.set_tips(&[]);
        assert_eq!((p.len, p.tips[0]), (0, [0.0; 3]));
    }

    #[test]
    fn growth_plan_round_trip() {
        let mut m = GrowthPlan::EMPTY;
        assert_eq!(m.status(), PlannerStatus::None);
        let q = Shape::from_fn(|i, _| i as f64);
        let points: Vec<_> = (0..3)
            .map(|k| (k as f64 * 0.5, Vector3::new(k as f64, 0.0, 1.0), q))
            .collect();
        m.set_path(points.clone());
        assert_eq!(m.points(), 3);
        assert_eq!(m.tips().nth(2), Some(points[2].1));
        assert_eq!(m.configurations().next(), Some(q));
        assert_eq!((m.times[1], m.times[3]), (0.5, 0.0));
        m.set_path(std::iter::repeat_n(points[0], GROWTH_PLAN_POINTS + 3));
        assert_eq!(m.points(), GROWTH_PLAN_POINTS);
        m.set_path([]);
        assert_eq!((m.len, m.tips[0]), (0, [0.0; 3]));
        m.set_reason("start penetrates obstacle 2");
        assert_eq!(m.reason(), "start penetrates obstacle 2");
        let long = "é".repeat(40);
        m.set_reason(&long);
        assert_eq!(m.reason(), "é".repeat(32));
        assert_eq!(PlannerStatus::from_code(4), PlannerStatus::StartInCollision);
        assert_eq!(PlannerStatus::from_code(99), PlannerStatus::InvalidInput);
        assert_eq!(
            UnreachableReason::from_code(4),
            Some(UnreachableReason::GoalBlocked)
        );
        for s in PlannerStatus::ALL {
            assert_eq!(PlannerStatus::from_code(s as u32), s);
        }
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
