//! A new tip goal sent at run time (`sprout goal`, a ROS 2 or script
//! client): the reference takes it from its next window on.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;

use super::{Message, Topic};

/// A tip goal (m, base frame) that replaces the scenario's reference from
/// the reference's next window on. The reference validates it (finite,
/// within the model's reach) and refuses it with a logged reason otherwise.
///
/// Layout (bytes): size 48, align 8.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::Goal")]
pub struct Goal {
    /// Sender's sequence number (starts at 1).
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// The goal tip position `[x, y, z]` (m).
    pub position: [f64; 3],
    /// The sender's identity (a random 64-bit number per sender run), for
    /// the reference's log.
    pub sender_id: u64,
}

impl Goal {
    /// No goal, all zeros.
    pub const ZERO: Self = Self {
        seq: 0,
        stamp_ns: 0,
        position: [0.0; 3],
        sender_id: 0,
    };

    /// The goal position.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position)
    }
}

impl Default for Goal {
    fn default() -> Self {
        Self::ZERO
    }
}

message_on_topic!(Goal, Topic::Goal);
