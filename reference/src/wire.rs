//! The one conversion of a planning attempt into a [`GrowthPlan`] message,
//! shared by the reference process and `sprout sim`, so a recording of
//! either shows the same plan.

use sprout_ipc::msg::{GROWTH_PLAN_POINTS, GrowthPlan, PlannerStatus, UnreachableReason};
use sprout_planner::{Plan, PlanOutcome, Unreachable};

use crate::plan::{FollowEvent, display_points};

/// The message of a planning attempt at run clock `made_at` (s) that took
/// `planning_time` (s): `plan` is the follower's plan after a
/// [`FollowEvent::Planned`]. `None` for [`FollowEvent::Kept`] (nothing
/// happened). `seq` and `window_seq` are left 0 for the publisher.
pub fn growth_plan(
    event: &FollowEvent,
    plan: Option<&Plan>,
    made_at: f64,
    planning_time: f64,
) -> Option<GrowthPlan> {
    if *event == FollowEvent::Kept {
        return None;
    }
    let mut m = GrowthPlan {
        made_at,
        planning_time,
        ..GrowthPlan::EMPTY
    };
    match event {
        FollowEvent::Kept => {}
        FollowEvent::Planned => {
            m.status = PlannerStatus::Found as u32;
            if let Some(plan) = plan {
                m.sections = plan.layout().sections() as u32;
                m.knots = plan.knots().len() as u32;
                m.duration = plan.duration();
                m.set_path(display_points(plan, GROWTH_PLAN_POINTS));
            }
        }
        FollowEvent::Failed(outcome) => {
            let (status, detail) = status_of(outcome);
            m.status = status as u32;
            m.detail = detail;
            m.set_reason(&reason(outcome));
        }
    }
    Some(m)
}

/// Status and detail code of an outcome.
fn status_of(outcome: &PlanOutcome) -> (PlannerStatus, u32) {
    match outcome {
        PlanOutcome::Found(_) => (PlannerStatus::Found, 0),
        PlanOutcome::NoPathWithinBudget => (PlannerStatus::NoPathWithinBudget, 0),
        PlanOutcome::GoalUnreachable(why) => (
            PlannerStatus::GoalUnreachable,
            unreachable_reason(*why) as u32,
        ),
        PlanOutcome::StartInCollision { obstacle } => {
            (PlannerStatus::StartInCollision, *obstacle as u32)
        }
        PlanOutcome::InvalidInput(_) => (PlannerStatus::InvalidInput, 0),
    }
}

fn unreachable_reason(why: Unreachable) -> UnreachableReason {
    match why {
        Unreachable::BeyondReach => UnreachableReason::BeyondReach,
        Unreachable::NeedsRetraction => UnreachableReason::NeedsRetraction,
        Unreachable::OutsideBounds => UnreachableReason::OutsideBounds,
        Unreachable::GoalBlocked => UnreachableReason::GoalBlocked,
    }
}

/// A short text for a failed outcome (the message keeps 64 bytes of it).
fn reason(outcome: &PlanOutcome) -> String {
    match outcome {
        PlanOutcome::Found(_) => String::new(),
        PlanOutcome::NoPathWithinBudget => "time budget or sample count ran out".into(),
        PlanOutcome::GoalUnreachable(why) => unreachable_reason(*why).name().replace('_', " "),
        PlanOutcome::StartInCollision { obstacle } => {
            format!("start penetrates obstacle {obstacle}")
        }
        PlanOutcome::InvalidInput(why) => why.clone(),
    }
}
