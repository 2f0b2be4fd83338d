//! The growth planner's plan as the reference follows it, for viewers and
//! recorders.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;
use sprout_common::sections::{MAX_DOF, Shape};

use super::{Message, Topic};

/// Most path points a [`GrowthPlan`] carries.
pub const GROWTH_PLAN_POINTS: usize = 64;
/// Bytes of [`GrowthPlan::reason`].
pub const GROWTH_PLAN_REASON_LEN: usize = 64;

/// What the growth planner's last attempt came to: the statuses of
/// docs/planner.md, as a code on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum PlannerStatus {
    /// No attempt yet (a message never published).
    None = 0,
    /// A plan was made; the windows follow its tip path.
    Found = 1,
    /// The time budget or the sample count ran out; a path may still exist.
    NoPathWithinBudget = 2,
    /// The goal cannot be reached by growing; `detail` says why
    /// ([`UnreachableReason`]).
    GoalUnreachable = 3,
    /// The start penetrates an obstacle; `detail` is its index.
    StartInCollision = 4,
    /// NaN, empty bounds or bad settings; `reason` says which.
    InvalidInput = 5,
}

impl PlannerStatus {
    /// Every status, in code order.
    pub const ALL: [PlannerStatus; 6] = [
        PlannerStatus::None,
        PlannerStatus::Found,
        PlannerStatus::NoPathWithinBudget,
        PlannerStatus::GoalUnreachable,
        PlannerStatus::StartInCollision,
        PlannerStatus::InvalidInput,
    ];

    /// The status of a wire code; an unknown code reads as
    /// [`PlannerStatus::InvalidInput`] (a reader never trusts a path it
    /// cannot tell was found).
    pub fn from_code(code: u32) -> Self {
        Self::ALL
            .into_iter()
            .find(|s| *s as u32 == code)
            .unwrap_or(PlannerStatus::InvalidInput)
    }

    /// The name JSON, CSV and the monitor use (`found`, `goal_unreachable`, …).
    pub fn name(self) -> &'static str {
        match self {
            PlannerStatus::None => "none",
            PlannerStatus::Found => "found",
            PlannerStatus::NoPathWithinBudget => "no_path_within_budget",
            PlannerStatus::GoalUnreachable => "goal_unreachable",
            PlannerStatus::StartInCollision => "start_in_collision",
            PlannerStatus::InvalidInput => "invalid_input",
        }
    }
}

/// Why a goal is unreachable ([`PlannerStatus::GoalUnreachable`]'s
/// `detail`), as docs/planner.md lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum UnreachableReason {
    /// Farther from the base than the longest robot the bounds allow.
    BeyondReach = 1,
    /// Every solution needs a shorter robot than the current one.
    NeedsRetraction = 2,
    /// No inverse-kinematics solution inside the configuration bounds.
    OutsideBounds = 3,
    /// Every solution puts the body inside an obstacle or the tip outside
    /// its bounds.
    GoalBlocked = 4,
}

impl UnreachableReason {
    /// The name JSON and the monitor use (`beyond_reach`, …).
    pub fn name(self) -> &'static str {
        match self {
            UnreachableReason::BeyondReach => "beyond_reach",
            UnreachableReason::NeedsRetraction => "needs_retraction",
            UnreachableReason::OutsideBounds => "outside_bounds",
            UnreachableReason::GoalBlocked => "goal_blocked",
        }
    }

    /// The reason of a wire code, `None` for an unknown one.
    pub fn from_code(code: u32) -> Option<Self> {
        [
            Self::BeyondReach,
            Self::NeedsRetraction,
            Self::OutsideBounds,
            Self::GoalBlocked,
        ]
        .into_iter()
        .find(|r| *r as u32 == code)
    }
}

/// One planning attempt of the reference's growth planner, published when a
/// plan is made or an attempt fails (a failure drops the plan in use: the
/// windows then lead to the goal itself). Nobody in the loop reads it; the
/// windows carry what the controller needs.
///
/// The path is the plan sampled at `times[i]` (s of plan time after
/// `made_at`), `i < len`: every knot and points evenly in time between
/// them, or, for a plan of more than [`GROWTH_PLAN_POINTS`] knots, points
/// evenly in time over the whole plan. Entries past `len` are zero; `len = 0`
/// without a plan.
///
/// Layout (bytes): size 6792, align 8.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::GrowthPlan")]
pub struct GrowthPlan {
    /// Publisher's sequence number: 1 for the first attempt.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// `seq` of the reference window published at the same time (the first
    /// that follows this plan, or the goal after a failure).
    pub window_seq: u64,
    /// Run clock (s) at the attempt: the plant time the reference planned
    /// from; plan time 0 is this instant.
    pub made_at: f64,
    /// Wall-clock time the attempt took (s).
    pub planning_time: f64,
    /// The plan's motion time (s), timed by the rate bounds; 0 without a plan.
    pub duration: f64,
    /// [`PlannerStatus`] code.
    pub status: u32,
    /// [`UnreachableReason`] code for `GoalUnreachable`, the obstacle's
    /// index for `StartInCollision`, else 0.
    pub detail: u32,
    /// Sections n of the robot (entries `0..2n+1` of each configuration).
    pub sections: u32,
    /// Knots of the plan before sampling (0 without a plan).
    pub knots: u32,
    /// Valid path points, `0..=GROWTH_PLAN_POINTS`.
    pub len: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
    /// Why an attempt failed, UTF-8, zero-padded (empty when found).
    pub reason: [u8; GROWTH_PLAN_REASON_LEN],
    /// Plan time of each point (s after `made_at`).
    pub times: [f64; GROWTH_PLAN_POINTS],
    /// Planned tip positions `[x, y, z]` (m).
    pub tips: [[f64; 3]; GROWTH_PLAN_POINTS],
    /// Planned configurations `[s, θ_1, φ_1, …]` (zero past `2n + 1`).
    pub configurations: [[f64; MAX_DOF]; GROWTH_PLAN_POINTS],
}

impl GrowthPlan {
    /// No attempt, all zeros.
    pub const EMPTY: Self = Self {
        seq: 0,
        stamp_ns: 0,
        window_seq: 0,
        made_at: 0.0,
        planning_time: 0.0,
        duration: 0.0,
        status: PlannerStatus::None as u32,
        detail: 0,
        sections: 0,
        knots: 0,
        len: 0,
        _reserved: 0,
        reason: [0; GROWTH_PLAN_REASON_LEN],
        times: [0.0; GROWTH_PLAN_POINTS],
        tips: [[0.0; 3]; GROWTH_PLAN_POINTS],
        configurations: [[0.0; MAX_DOF]; GROWTH_PLAN_POINTS],
    };

    /// The status of the attempt.
    pub fn status(&self) -> PlannerStatus {
        PlannerStatus::from_code(self.status)
    }

    /// Replace the path with `points` (plan time, tip, configuration; at
    /// most [`GROWTH_PLAN_POINTS`], the rest are dropped) and zero the
    /// entries past them.
    pub fn set_path(&mut self, points: impl IntoIterator<Item = (f64, Vector3<f64>, Shape)>) {
        self.times = [0.0; GROWTH_PLAN_POINTS];
        self.tips = [[0.0; 3]; GROWTH_PLAN_POINTS];
        self.configurations = [[0.0; MAX_DOF]; GROWTH_PLAN_POINTS];
        let mut n = 0;
        for (i, (t, tip, q)) in points.into_iter().take(GROWTH_PLAN_POINTS).enumerate() {
            self.times[i] = t;
            self.tips[i] = [tip.x, tip.y, tip.z];
            self.configurations[i].copy_from_slice(q.as_slice());
            n = i + 1;
        }
        self.len = n as u32;
    }

    /// The valid points' count (`len` clamped to [`GROWTH_PLAN_POINTS`]).
    pub fn points(&self) -> usize {
        (self.len as usize).min(GROWTH_PLAN_POINTS)
    }

    /// The planned tips (m), in path order.
    pub fn tips(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        self.tips[..self.points()].iter().map(|t| Vector3::from(*t))
    }

    /// The planned configurations, in path order.
    pub fn configurations(&self) -> impl Iterator<Item = Shape> + '_ {
        self.configurations[..self.points()]
            .iter()
            .map(super::shape)
    }

    /// Set [`GrowthPlan::reason`] to `text`, cut at a character boundary
    /// to fit.
    pub fn set_reason(&mut self, text: &str) {
        self.reason = [0; GROWTH_PLAN_REASON_LEN];
        let mut end = text.len().min(GROWTH_PLAN_REASON_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.reason[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    /// [`GrowthPlan::reason`] as text (up to the first zero byte; invalid
    /// UTF-8 up to where it stops being valid).
    pub fn reason(&self) -> &str {
        let end = self
            .reason
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(GROWTH_PLAN_REASON_LEN);
        match core::str::from_utf8(&self.reason[..end]) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(&self.reason[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

impl Default for GrowthPlan {
    fn default() -> Self {
        Self::EMPTY
    }
}

message_on_topic!(GrowthPlan, Topic::GrowthPlan);
