//! The safe behaviour under uncertainty: while the plant flags its estimate
//! `ESTIMATE_UNCERTAIN` (tracker lost), no plan is trusted — the robot
//! stops growing and holds its bending (`u = 0`) — and when the flag
//! clears the controller starts afresh, since its warm start predates the
//! hold. One rule for the controller process and the in-process
//! simulation.

use sprout_common::sections::Shape;

use crate::{GrowthController, StepInput, StepReport, StepStatus};

/// Holds `u = 0` while the estimate is uncertain; counts the episodes.
#[derive(Debug, Clone, Copy, Default)]
pub struct UncertaintyHold {
    holding: bool,
    episodes: u64,
    held_steps: u64,
}

impl UncertaintyHold {
    /// The step for `input`: the controller's, or the hold while
    /// `uncertain`.
    pub fn step(
        &mut self,
        controller: &mut dyn GrowthController,
        uncertain: bool,
        input: &StepInput<'_>,
    ) -> StepReport {
        if uncertain {
            if !self.holding {
                self.episodes += 1;
            }
            self.holding = true;
            self.held_steps += 1;
            return held();
        }
        if self.holding {
            self.holding = false;
            controller.reset();
        }
        controller.step(input)
    }

    /// Holding now.
    pub fn holding(&self) -> bool {
        self.holding
    }
    /// Holds begun so far.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }
    /// Steps held so far.
    pub fn held_steps(&self) -> u64 {
        self.held_steps
    }
}

/// The report of a held step.
pub fn held() -> StepReport {
    StepReport {
        u: Shape::zeros(),
        status: StepStatus::HeldUncertain,
        solve_time: 0.0,
        qp_iterations: 0,
        sqp_iterations: 0,
        kkt_residual: f64::NAN,
        switched_basin: false,
        tally: None,
    }
}
