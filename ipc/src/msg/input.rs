//! A controller's answer to one plant state.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;

use super::{Message, PlantState, Topic, arr3, vec3};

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
    /// 5 rejected_input, 6 rti_step (one RTI iteration, KKT above tolerance), 7 infeasible (an obstacle contains the base).
    pub status: u32,
    /// QPs solved in the step (SQP iterations).
    pub sqp_iterations: u32,
    /// Total QP solver iterations in the step.
    pub qp_iterations: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
}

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
