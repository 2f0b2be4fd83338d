//! The plant's measured state.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;
use sprout_common::PlantFlags;

use super::{Message, Topic, arr3, vec3};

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
    /// Bit set of [`PlantFlags`] (raw, so unknown bits survive a round trip).
    pub flags: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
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
        flags: PlantFlags,
    ) -> Self {
        Self {
            seq,
            sim_time,
            q: arr3(q),
            p: arr3(p),
            u_applied: arr3(u_applied),
            flags: flags.bits(),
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
    /// True if every bit of `flag` is set.
    pub fn has(&self, flag: PlantFlags) -> bool {
        self.flags().contains(flag)
    }
    pub fn flags(&self) -> PlantFlags {
        PlantFlags(self.flags)
    }
    /// Set the bits of `flag`.
    pub fn raise(&mut self, flag: PlantFlags) {
        self.flags |= flag.bits();
    }
}

impl Default for PlantState {
    fn default() -> Self {
        Self::ZERO
    }
}

message_on_topic!(PlantState, Topic::State);
