//! Jacobian baseline `u = sat(Jᵀ K (p_ref − p))` (report §3.3.8).

use std::time::Instant;

use nalgebra::{Matrix3, Vector3};
use sprout_common::sections::{shape_from3, shape_head3};
use sprout_common::{Bounds, kinematics};

use crate::{GrowthController, StepInput, StepReport, StepStatus};

/// Transpose-Jacobian task-space controller. It only saturates its inputs; it
/// knows nothing of state, tip or obstacle bounds.
#[derive(Debug, Clone)]
pub struct JacobianController {
    gain: Matrix3<f64>,
    bounds: Bounds,
}

impl JacobianController {
    pub fn new(gain: [f64; 3], bounds: Bounds) -> Self {
        Self {
            gain: Matrix3::from_diagonal(&Vector3::from(gain)),
            bounds,
        }
    }
}

impl GrowthController for JacobianController {
    fn step(&mut self, input: &StepInput<'_>) -> StepReport {
        let start = Instant::now();
        let q = shape_head3(&input.q);
        let finite = input.q.iter().all(|v| v.is_finite());
        let target = input.window.first().map(|r| r.p);
        let (u, status) = match (finite, target) {
            (true, Some(p_ref)) if p_ref.iter().all(|v| v.is_finite()) => {
                let (p, j) = kinematics::forward_jacobian(&q);
                let raw = j.transpose() * self.gain * (p_ref - p);
                (self.bounds.saturate_input(&raw), StepStatus::Converged)
            }
            _ => (
                self.bounds.saturate_input(&Vector3::zeros()),
                StepStatus::RejectedInput,
            ),
        };
        StepReport {
            u: shape_from3(&u),
            status,
            solve_time: start.elapsed().as_secs_f64(),
            qp_iterations: 0,
            sqp_iterations: 0,
            kkt_residual: f64::NAN,
        }
    }

    fn name(&self) -> &'static str {
        "jacobian"
    }
}
