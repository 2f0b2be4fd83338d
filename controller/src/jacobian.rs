//! Jacobian baseline (report §3.3.8): `u = sat(Jᵀ K (p_ref − p))` for one
//! section, and its redundant-robot form for n > 1 sections.
//!
//! # n > 1: damped least squares
//! With `n > 1` sections the task Jacobian `J` is 3 × (2n + 1): the robot
//! is redundant. The transpose law still descends `½‖e‖²`, but its speed
//! along each direction scales with `‖J‖²`, which grows with the lever arm
//! of the proximal sections (their θ columns carry every distal length),
//! so the gain that is right for one section is wrong for another, and
//! the proximal sections would do most of the work. The multi-section
//! baseline is therefore the damped least-squares (Levenberg–Marquardt)
//! resolved-rate law
//!
//! ```text
//! u = sat( Jᵀ (J Jᵀ + λ² I)⁻¹ K (p_ref − p) ),   λ = DLS_DAMPING
//! ```
//!
//! — the minimum-norm joint rate that moves the tip at `K e` (the
//! pseudo-inverse `J⁺`) where `J` is well conditioned, and a bounded,
//! transpose-like step (`≈ Jᵀ K e / λ²`) near singular configurations
//! (a straight robot: every φ column vanishes at θ_i = 0, and with all
//! φ_i equal `J` has rank 2). `J Jᵀ + λ²I` is 3×3 symmetric positive
//! definite for λ > 0, so it is always solvable (Cholesky), no allocation.
//! For one section the report's transpose law is kept exactly (docs/model.md §3).
//! Both saturate to the per-entry input bounds (`ShapeBounds`) and know
//! nothing of state, tip or obstacle bounds.

use std::time::Instant;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{ShapeBounds, kinematics};

use crate::{GrowthController, StepInput, StepReport, StepStatus};

/// λ of the damped least-squares law for n > 1 (m): below singular values
/// of `J` of about λ the step turns into a damped transpose step.
pub const DLS_DAMPING: f64 = 0.1;

/// Task-space resolved-rate controller. It only saturates its inputs; it
/// knows nothing of state, tip or obstacle bounds.
#[derive(Debug, Clone)]
pub struct JacobianController {
    gain: Matrix3<f64>,
    layout: SectionLayout,
    bounds: ShapeBounds,
}

impl JacobianController {
    /// `gain` is K's diagonal (per tip axis, 1/s); the input saturates to
    /// `bounds`' input rates, the only bounds the baseline knows.
    pub fn new(gain: [f64; 3], layout: SectionLayout, bounds: ShapeBounds) -> Self {
        Self {
            gain: Matrix3::from_diagonal(&Vector3::from(gain)),
            layout,
            bounds,
        }
    }

    /// The raw (unsaturated) input for a finite q̂ and target.
    fn raw_input(&self, q: &Shape, p_ref: &Vector3<f64>) -> Shape {
        if self.layout.sections() == 1 {
            let q3 = sections::shape_head3(q);
            let (p, j) = kinematics::forward_jacobian(&q3);
            return sections::shape_from3(&(j.transpose() * self.gain * (p_ref - p)));
        }
        let (p, j) = sections::shape_tip_jacobian(&self.layout, q);
        // None only with a non-finite J.
        dls(&j, &(self.gain * (p_ref - p)), DLS_DAMPING).unwrap_or_else(Shape::zeros)
    }
}

/// `Jᵀ (J Jᵀ + λ²I)⁻¹ v` with damping λ (zero columns of `J` give zero
/// entries); None when `J Jᵀ + λ²I` does not factor.
pub(crate) fn dls<const C: usize>(
    j: &SMatrix<f64, 3, C>,
    v: &Vector3<f64>,
    damping: f64,
) -> Option<SVector<f64, C>> {
    let jjt = j * j.transpose() + Matrix3::identity() * (damping * damping);
    jjt.cholesky().map(|ch| j.transpose() * ch.solve(v))
}

impl GrowthController for JacobianController {
    fn step(&mut self, input: &StepInput<'_>) -> StepReport {
        let start = Instant::now();
        let finite = input.q.iter().all(|v| v.is_finite());
        let target = input.window.first().map(|r| r.p);
        let (mut u, status) = match (finite, target) {
            (true, Some(p_ref)) if p_ref.iter().all(|v| v.is_finite()) => (
                self.bounds
                    .saturate_input(&self.raw_input(&input.q, &p_ref)),
                StepStatus::Converged,
            ),
            _ => (
                self.bounds.saturate_input(&Shape::zeros()),
                StepStatus::RejectedInput,
            ),
        };
        // Zero past the robot's entries whatever the bounds say there.
        u.as_mut_slice()[self.layout.dof()..].fill(0.0);
        StepReport {
            u,
            status,
            solve_time: start.elapsed().as_secs_f64(),
            qp_iterations: 0,
            sqp_iterations: 0,
            kkt_residual: f64::NAN,
            switched_basin: false,
            tally: None,
        }
    }

    fn name(&self) -> &'static str {
        "jacobian"
    }
}
