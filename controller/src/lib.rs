//! Growth controllers: the NMPC of docs/model.md §3 (Gauss-Newton / exact-Hessian SQP
//! on a banded interior-point QP solver with Clarabel behind it, converged
//! or real-time iteration) and the Jacobian baseline,
//! for robots of 1 to `MAX_SECTIONS` constant-curvature sections (docs/model.md §7).
//! Configurations and inputs cross the API as [`Shape`]s
//! (`[s, θ_1, φ_1, …, θ_n, φ_n]`, zero past `2n + 1`); the section layout
//! comes from the scenario ([`Scenario::layout`]).
//!
//! Pure library: numbers in, numbers out. The clock is read only to report
//! solve times and honour the time budget. The process around it
//! (`sprout-controller`, iceoryx2) is the `node` module, behind the `node`
//! feature, so the solver builds and tests without IPC.

#![warn(missing_docs)]

use sprout_common::ReferencePoint;
use sprout_common::sections::Shape;

mod banded_qp;
pub mod hold;
pub mod jacobian;
pub mod nmpc;
#[cfg(feature = "node")]
pub mod node;
mod num;
mod sparse;

pub use hold::UncertaintyHold;
pub use jacobian::JacobianController;
pub use nmpc::{HessianApprox, Nmpc, NmpcConfig, NmpcError, QpSolver};

use sprout_common::Scenario;
use sprout_common::scenario::ControllerKind;

/// A scenario whose controller cannot be built.
#[derive(Debug, thiserror::Error)]
#[error("scenario `{scenario}`: cannot build the controller")]
pub struct BuildError {
    /// The scenario's name, so the message says which file to fix.
    pub scenario: String,
    /// What the NMPC refused.
    #[source]
    pub source: NmpcError,
}

/// The controller of `s.controller.kind`, with the scenario's effective
/// bounds (none when `constraints = false`).
pub fn build(s: &Scenario) -> Result<Box<dyn GrowthController + Send>, BuildError> {
    from_scenario(s).map_err(|source| BuildError {
        scenario: s.name.clone(),
        source,
    })
}

/// The controller a scenario asks for, with the NMPC's own error (for
/// callers that name the scenario themselves; [`build`] adds it).
pub fn from_scenario(s: &Scenario) -> Result<Box<dyn GrowthController + Send>, NmpcError> {
    Ok(match s.controller.kind {
        ControllerKind::Nmpc => Box::new(Nmpc::new(NmpcConfig::from_scenario(s))?),
        ControllerKind::Jacobian => Box::new(JacobianController::new(
            s.controller.jacobian_gain,
            s.layout(),
            s.shape_bounds(),
        )),
    })
}

/// What a controller needs at one sample.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// Sample time (s).
    pub t: f64,
    /// Measured configuration q̂ = [s, θ_1, φ_1, …, θ_n, φ_n] (zero past
    /// `2n + 1`, see [`Shape`]).
    pub q: Shape,
    /// The input applied over the previous period (u₋₁; zero at start),
    /// zero past `2n + 1`.
    pub u_prev: Shape,
    /// Reference at t + k·Ts for k = 1..=N (`window[k-1]`); may be shorter
    /// than N when the reference ends, then its last sample is held.
    pub window: &'a [ReferencePoint],
}

/// How a step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// KKT residual ≤ tolerance: the plan is a converged SQP solution (also
    /// an RTI step whose one iteration happens to meet the tolerance).
    Converged,
    /// SQP hit its iteration cap; the last iterate is used.
    MaxIterations,
    /// The step hit its time budget (checked before each SQP iteration and
    /// by the QP solver at each interior-point iteration): the last iterate is
    /// used, or, when not even the first QP finished, the fallback input
    /// (shifted previous plan, else u = 0).
    OutOfTime,
    /// QP failed; the shifted previous plan is applied.
    FallbackShifted,
    /// QP failed and no plan was left; u = 0 is applied.
    FallbackZero,
    /// The measurement was not finite: u = 0, solver untouched.
    RejectedInput,
    /// RTI: the one QP of the sample solved and its step was taken, KKT
    /// residual above the tolerance (one iteration is not convergence).
    RtiStep,
    /// No plan is feasible: an obstacle contains the fixed base with
    /// whole-body avoidance (docs/model.md §6); u = 0 (clamped) is applied.
    Infeasible,
    /// The plant's estimate was flagged too uncertain to act on
    /// (`ESTIMATE_UNCERTAIN`: tracker lost): u = 0 is held (no growth,
    /// bending held), solver untouched; it starts afresh when the flag
    /// clears.
    HeldUncertain,
}

impl StepStatus {
    /// The input is a safe fallback, not a plan's (for counting fallbacks
    /// in metrics and logs).
    pub fn is_fallback(self) -> bool {
        matches!(
            self,
            StepStatus::FallbackShifted
                | StepStatus::FallbackZero
                | StepStatus::RejectedInput
                | StepStatus::Infeasible
                | StepStatus::HeldUncertain
        )
    }
    /// Stable numeric code for messages and CSV.
    pub fn code(self) -> u32 {
        match self {
            StepStatus::Converged => 0,
            StepStatus::MaxIterations => 1,
            StepStatus::OutOfTime => 2,
            StepStatus::FallbackShifted => 3,
            StepStatus::FallbackZero => 4,
            StepStatus::RejectedInput => 5,
            StepStatus::RtiStep => 6,
            StepStatus::Infeasible => 7,
            StepStatus::HeldUncertain => 8,
        }
    }
    /// Inverse of [`StepStatus::code`]; unknown codes read as rejected.
    pub fn from_code(code: u32) -> Self {
        match code {
            0 => StepStatus::Converged,
            1 => StepStatus::MaxIterations,
            2 => StepStatus::OutOfTime,
            3 => StepStatus::FallbackShifted,
            4 => StepStatus::FallbackZero,
            6 => StepStatus::RtiStep,
            7 => StepStatus::Infeasible,
            8 => StepStatus::HeldUncertain,
            _ => StepStatus::RejectedInput,
        }
    }
    /// Stable snake_case name for logs and reports (the serde name).
    pub fn name(self) -> &'static str {
        match self {
            StepStatus::Converged => "converged",
            StepStatus::MaxIterations => "max_iterations",
            StepStatus::OutOfTime => "out_of_time",
            StepStatus::FallbackShifted => "fallback_shifted",
            StepStatus::FallbackZero => "fallback_zero",
            StepStatus::RejectedInput => "rejected_input",
            StepStatus::RtiStep => "rti_step",
            StepStatus::Infeasible => "infeasible",
            StepStatus::HeldUncertain => "held_uncertain",
        }
    }
}

/// What a step's QPs and Hessians needed beyond the plain path: where the
/// time of a slow step goes. Counted from the previous step's report, so an
/// RTI step includes its own preparation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepTally {
    /// Warm starts retried better centred after stalling.
    pub warm_retries: u32,
    /// QPs restarted cold after their warm starts failed.
    pub cold_starts: u32,
    /// QPs the banded solver left to Clarabel.
    pub clarabel_qps: u32,
    /// Hessians made convex (augmented, clipped or shifted).
    pub hessian_repairs: u32,
    /// RTI QPs stopped at their iteration cap, feasible but unsolved.
    pub capped_qps: u32,
}

/// What a controller returns for one sample.
#[derive(Debug, Clone, Copy)]
pub struct StepReport {
    /// Input to apply over [t, t + Ts); always inside the input bounds;
    /// zero past `2n + 1`.
    pub u: Shape,
    /// How the step ended (a fallback input says so here).
    pub status: StepStatus,
    /// Wall time spent in the step (s).
    pub solve_time: f64,
    /// Total interior-point iterations this step (banded solver, plus
    /// Clarabel's where it took over a QP).
    pub qp_iterations: u32,
    /// QPs solved this step (SQP iterations).
    pub sqp_iterations: u32,
    /// KKT residual (∞-norm) of the returned plan; NaN when not computed.
    pub kkt_residual: f64,
    /// The plan came from another start than the shifted warm start (the
    /// step left the previous plan's basin; see `controller.multi_start`).
    pub switched_basin: bool,
    /// The NMPC's retries and repairs this step (`None`: not an NMPC step,
    /// or one received over the wire, which does not carry them).
    pub tally: Option<StepTally>,
}

/// Anything that turns a measurement and a reference window into an input.
pub trait GrowthController {
    /// One sample: the input to apply over [t, t + Ts). Never fails: a
    /// controller that cannot solve falls back to a safe input and says so
    /// in [`StepReport::status`].
    fn step(&mut self, input: &StepInput<'_>) -> StepReport;
    /// Short name for reports ("nmpc", "jacobian").
    fn name(&self) -> &'static str;
    /// Forget any plan or warm start: the next step starts cold.
    fn reset(&mut self) {}
    /// Real-time iteration's preparation phase, before the sampling
    /// instant: `input` carries the *predicted* state and the window the
    /// next [`GrowthController::step`] will be given. That step then does
    /// only the feedback phase when its window is the same and its state
    /// within one period's actuator reach of the prediction (else it
    /// prepares itself). A no-op for controllers without one.
    fn prepare(&mut self, _input: &StepInput<'_>) {}
    /// The tip positions `p_1..p_N` the plan of the last step predicts,
    /// written into `out` (at most `out.len()`); returns how many. 0 when
    /// there is no plan (a controller without one, a cold start, a step
    /// that fell back to u = 0).
    fn predicted_tips(&self, _out: &mut [nalgebra::Vector3<f64>]) -> usize {
        0
    }
}
