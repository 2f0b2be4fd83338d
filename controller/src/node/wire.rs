//! The one conversion between a controller step and its message.

use sprout_ipc::msg::ControlInput;

use crate::{StepReport, StepStatus};

/// Write `report` (input and solver statistics) into `input`.
pub fn fill_input(input: &mut ControlInput, report: &StepReport) {
    input.u.copy_from_slice(report.u.as_slice());
    input.solve_time_us = report.solve_time * 1e6;
    input.kkt_residual = report.kkt_residual;
    input.status = report.status.code();
    input.sqp_iterations = report.sqp_iterations;
    input.qp_iterations = report.qp_iterations;
}

/// The step a received input reports (the inverse of [`fill_input`]).
pub fn step_report(input: &ControlInput) -> StepReport {
    StepReport {
        u: input.u_shape(),
        status: StepStatus::from_code(input.status),
        solve_time: input.solve_time_us * 1e-6,
        qp_iterations: input.qp_iterations,
        sqp_iterations: input.sqp_iterations,
        kkt_residual: input.kkt_residual,
        switched_basin: false,
        tally: None,
    }
}
