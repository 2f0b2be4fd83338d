//! The plant's measured state.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;
use sprout_common::PlantFlags;
use sprout_common::sections::{MAX_DOF, MAX_SECTIONS, Shape};

use super::{Message, Topic, arr_dof, arr3, shape, vec3};

/// The plant's measured state, published at the plant's own rate.
///
/// Wire v2 (`sprout::PlantState2`): `q` and `u_applied` hold up to
/// [`MAX_SECTIONS`] sections, `sections` says how many; the entries past
/// `2·sections + 1` are zero.
///
/// Layout (bytes): size 216, align 8; see the compile-time assertions.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::PlantState2")]
pub struct PlantState {
    /// Sequence number, 1, 2, … per plant run.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// Simulated time of this state (s).
    pub sim_time: f64,
    /// Configuration `q = [s, θ_1, φ_1, …, θ_n, φ_n]` (m, rad, …), zero past
    /// `2n + 1`.
    pub q: [f64; MAX_DOF],
    /// Tip position `p = fk(q) = [x, y, z]` (m).
    pub p: [f64; 3],
    /// Input applied over the last integration step, after saturation and
    /// disturbance `[ṡ, θ̇_1, φ̇_1, …]` (m/s, rad/s, …), zero past `2n + 1`.
    pub u_applied: [f64; MAX_DOF],
    /// `seq` of the `ControlInput` the plant holds (0 = none received yet).
    pub input_seq: u64,
    /// `CLOCK_MONOTONIC` (ns) when the plant took that input (0 = none).
    pub input_received_ns: u64,
    /// Bit set of [`PlantFlags`] (raw, so unknown bits survive a round trip).
    pub flags: u32,
    /// Number of sections n of the robot (1..=[`MAX_SECTIONS`]).
    pub sections: u32,
}

impl PlantState {
    /// All zeros (seq 0 = "no state yet"), one section.
    pub const ZERO: Self = Self {
        seq: 0,
        stamp_ns: 0,
        sim_time: 0.0,
        q: [0.0; MAX_DOF],
        p: [0.0; 3],
        u_applied: [0.0; MAX_DOF],
        input_seq: 0,
        input_received_ns: 0,
        flags: 0,
        sections: 1,
    };

    /// A state of a robot with `sections` sections, with the input
    /// bookkeeping (`input_seq`, `input_received_ns`) zero; `stamp_ns` is set
    /// when published.
    pub fn new(
        seq: u64,
        sim_time: f64,
        sections: usize,
        q: &Shape,
        p: &Vector3<f64>,
        u_applied: &Shape,
        flags: PlantFlags,
    ) -> Self {
        debug_assert!((1..=MAX_SECTIONS).contains(&sections));
        Self {
            seq,
            sim_time,
            q: arr_dof(q),
            p: arr3(p),
            u_applied: arr_dof(u_applied),
            flags: flags.bits(),
            sections: sections as u32,
            ..Self::ZERO
        }
    }

    /// Number of sections the message claims (not checked: compare it with
    /// your layout, see [`super::sections_ok`]).
    pub fn sections(&self) -> usize {
        self.sections as usize
    }
    /// Configuration dimension `2n + 1` (clamped to [`MAX_DOF`]).
    pub fn dof(&self) -> usize {
        (2 * self.sections() + 1).min(MAX_DOF)
    }
    /// The configuration for the math.
    pub fn q_shape(&self) -> Shape {
        shape(&self.q)
    }
    /// The tip position for the math.
    pub fn p_vector(&self) -> Vector3<f64> {
        vec3(&self.p)
    }
    /// The applied input for the math.
    pub fn u_applied_shape(&self) -> Shape {
        shape(&self.u_applied)
    }
    /// True if every bit of `flag` is set.
    pub fn has(&self, flag: PlantFlags) -> bool {
        self.flags().contains(flag)
    }
    /// The status bits, unknown ones kept.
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
