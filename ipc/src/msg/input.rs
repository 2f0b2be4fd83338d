//! A controller's answer to one plant state.

use iceoryx2::prelude::ZeroCopySend;
use sprout_common::sections::{MAX_DOF, Shape};

use super::{Message, PlantState, Topic, arr_dof, shape};

/// A controller's answer to one `PlantState`.
///
/// Carries the stamps of the state it answers, so any reader (the plant, the
/// recorder) gets the three latencies of docs/model.md §5 from one message and its own
/// receive time `t_rx`:
/// state → controller = `state_received_ns − state_stamp_ns`,
/// controller → plant = `t_rx − stamp_ns`,
/// full loop = `t_rx − state_stamp_ns`.
///
/// Wire v3 (`sprout::ControlInput3`): `u` holds up to
/// [`sprout_common::sections::MAX_SECTIONS`] sections, `sections` says how
/// many (the entries past `2·sections + 1` are zero); `controller_id`
/// names the controller run that sent it (the plant's takeover rule).
///
/// Layout (bytes): size 160, align 8.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::ControlInput3")]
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
    /// Input to hold `[ṡ, θ̇_1, φ̇_1, …, θ̇_n, φ̇_n]` (m/s, rad/s, …), zero
    /// past `2n + 1`.
    pub u: [f64; MAX_DOF],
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
    /// Number of sections n the input is for (that of the state answered).
    pub sections: u32,
    /// A random 64-bit identity of the controller run, the same in every
    /// input it sends (0: none). The plant takes inputs of another
    /// identity only once the current controller has been silent for its
    /// watchdog span (docs/bridge.md, "Who commands the robot").
    pub controller_id: u64,
}

impl ControlInput {
    /// All zeros, `kkt_residual` 0, one section.
    pub const ZERO: Self = Self {
        seq: 0,
        stamp_ns: 0,
        state_seq: 0,
        state_stamp_ns: 0,
        state_received_ns: 0,
        sim_time: 0.0,
        u: [0.0; MAX_DOF],
        solve_time_us: 0.0,
        kkt_residual: 0.0,
        status: 0,
        sqp_iterations: 0,
        qp_iterations: 0,
        sections: 1,
        controller_id: 0,
    };

    /// An input answering `state` (copies its `seq`, `stamp_ns`, `sim_time`
    /// and `sections`); `state_received_ns` is when the controller read it.
    /// The solver statistics start at zero (`kkt_residual` NaN); fill them in.
    pub fn answering(seq: u64, state: &PlantState, state_received_ns: u64, u: &Shape) -> Self {
        Self {
            seq,
            state_seq: state.seq,
            state_stamp_ns: state.stamp_ns,
            state_received_ns,
            sim_time: state.sim_time,
            u: arr_dof(u),
            kkt_residual: f64::NAN,
            sections: state.sections,
            ..Self::ZERO
        }
    }

    /// Number of sections the message claims (not checked).
    pub fn sections(&self) -> usize {
        self.sections as usize
    }
    /// The input `[ṡ, θ̇_1, φ̇_1, …]` for the math.
    pub fn u_shape(&self) -> Shape {
        shape(&self.u)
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
