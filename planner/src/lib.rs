//! The growth planner: a collision-free configuration path from the robot's
//! current shape to a goal tip position, with the arc length `s` never
//! decreasing (the robot grows, it cannot retract), timed by the input
//! bounds. It looks as far ahead as the whole motion, where the NMPC sees
//! one horizon: the NMPC then tracks the plan's tip path instead of
//! walking straight at the goal into a pocket it cannot leave.
//!
//! # Method
//! 1. **Goal configurations**: one section, the closed-form
//!    inverse kinematics and its mirror `(s, −θ, φ ∓ π)` with φ shifted by
//!    whole turns into the bounds; several sections, damped least-squares
//!    solves from seeded starts (the start, then random shapes, later tree
//!    nodes), each joined by its nearest same-body twin (every section's
//!    bend as `(θᵢ, φᵢ)` or `(−θᵢ, φᵢ ∓ π)`, whichever is the shorter move)
//!    and by the goal configuration nearest the start from there. A
//!    candidate must lie in the configuration bounds with `s` at least the
//!    start's, and be clear.
//! 2. **Straight segments**: the straight configuration-space segment from
//!    the start to each candidate (fastest first) is checked densely; the
//!    first clear one is the plan.
//! 3. **RRT-Connect with monotone s** otherwise: a start tree grows toward
//!    random configurations (`s` between the start's and the largest
//!    candidate's), a goal tree rooted at the candidates grows back, and
//!    each new node is connected to the other tree. Monotone `s` makes the
//!    trees directed: a start-tree node may only hang below a node of
//!    smaller or equal `s`, a goal-tree node below one of larger or equal
//!    `s`, and a connection needs `s` to rise from the start side to the
//!    goal side. Coordinates whose rate bound forbids a direction are
//!    directed the same way.
//! 4. **Shortcuts**: random pairs of points along the path are joined by a
//!    straight segment when it is clear. Points along a monotone path keep
//!    `s` monotone, and a shortcut's duration never exceeds the part it
//!    replaces (the rate-weighted time is a norm).
//! 5. **Timing**: each segment takes `max_i |Δq_i| / rate_i`, the slowest
//!    coordinate at its bound ([`segment_duration`]).
//!
//! # Dense check
//! Every segment is certified, not sampled: along
//! `q(λ) = q_a + λ(q_b − q_a)` no body point (tip included) moves faster
//! than `M = Σ_i L_i |Δq_i|` per unit λ, with per-coordinate bounds from
//! the kinematics (`‖∂b/∂s‖ ≤ 1`, `‖∂b/∂θ_j‖ ≤ ℓ_j/2 + A_j`,
//! `‖∂b/∂φ_j‖ ≤ ℓ_j·min(θ̄_j/2, 0.7247) + min(θ̄_j, 2)·A_j`, `A_j` the body
//! length beyond section j). The clearance, an exact minimum over the
//! continuum of body points, is then `M`-Lipschitz in λ, so from a point
//! with slack `g − margin` the walk steps `(g − margin)/M` and stays clear
//! in between. A point with slack below [`PlannerSettings::resolution`]
//! counts as blocked, which bounds the walk's length. The tip workspace
//! bounds are certified the same way; the configuration bounds hold
//! because the box is convex and every knot is inside it.
//!
//! # Determinism
//! The same problem and settings give the same plan whenever the time
//! budget does not bind (samples come from one seeded SplitMix64; the
//! sample count, not the clock, ends the search).

#![warn(missing_docs)]

mod clearance;
pub mod fields;
mod goal;
mod plan;
mod search;

use std::time::Duration;

use nalgebra::Vector3;
use sprout_common::sections::{SectionLayout, Shape};
use sprout_common::{Obstacle, ShapeBounds};

pub use goal::within_reach;
pub use plan::{Knot, Plan, segment_duration};

/// How the planner searches. A plain struct: set fields directly or chain
/// the builder methods on [`PlannerSettings::default`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerSettings {
    /// Wall-clock limit of one [`GrowthPlanner::plan`] call.
    pub time_budget: Duration,
    /// Clearance every point of the plan keeps from every obstacle (m),
    /// on top of the body and tip radii.
    pub margin: f64,
    /// Slack below which the dense check stops stepping (m): a path that
    /// needs less room than `margin + resolution` is not found.
    pub resolution: f64,
    /// Seed of the sampler.
    pub seed: u64,
    /// Most random samples drawn by the tree search.
    pub max_samples: usize,
    /// Distance from the goal (m) at which an IK solve counts as solved.
    pub goal_tolerance: f64,
    /// Seeded IK solves for a multi-section robot's goal candidates.
    pub ik_seeds: usize,
    /// Longest tree extension, in seconds of motion at the rate bounds.
    pub step: f64,
    /// Shortcut attempts on a found path.
    pub shortcuts: usize,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            time_budget: Duration::from_millis(20),
            margin: 0.005,
            resolution: 5e-4,
            seed: 1,
            max_samples: 20_000,
            goal_tolerance: 1e-6,
            ik_seeds: 8,
            step: 4.0,
            shortcuts: 40,
        }
    }
}

macro_rules! builder {
    ($($(#[$doc:meta])* $name:ident: $ty:ty),* $(,)?) => {
        impl PlannerSettings {
            $($(#[$doc])* pub fn $name(mut self, value: $ty) -> Self {
                self.$name = value;
                self
            })*
        }
    };
}

builder!(
    /// Set [`PlannerSettings::time_budget`].
    time_budget: Duration,
    /// Set [`PlannerSettings::margin`].
    margin: f64,
    /// Set [`PlannerSettings::resolution`].
    resolution: f64,
    /// Set [`PlannerSettings::seed`].
    seed: u64,
    /// Set [`PlannerSettings::max_samples`].
    max_samples: usize,
    /// Set [`PlannerSettings::goal_tolerance`].
    goal_tolerance: f64,
    /// Set [`PlannerSettings::ik_seeds`].
    ik_seeds: usize,
    /// Set [`PlannerSettings::step`].
    step: f64,
    /// Set [`PlannerSettings::shortcuts`].
    shortcuts: usize,
);

/// One planning query: the robot, its bounds, the obstacles as the OCP
/// sees them, where the robot is and where its tip should go.
#[derive(Debug, Clone, Copy)]
pub struct PlanningProblem<'a> {
    /// The robot's sections.
    pub layout: SectionLayout,
    /// Configuration bounds (held at every point), rate bounds (timing and
    /// the allowed directions) and tip bounds (held along the path).
    pub bounds: ShapeBounds,
    /// Spherical obstacles.
    pub obstacles: &'a [Obstacle],
    /// Radius of the body tube around the centreline (m).
    pub body_radius: f64,
    /// Radius of the tip (m).
    pub tip_radius: f64,
    /// The current configuration.
    pub start: Shape,
    /// The goal tip position (m).
    pub goal: Vector3<f64>,
}

/// Why the goal cannot be reached whatever the obstacles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unreachable {
    /// Farther from the base than the longest robot the bounds allow.
    BeyondReach,
    /// Every solution needs a shorter robot than the current one.
    NeedsRetraction,
    /// No inverse-kinematics solution inside the configuration bounds (for
    /// several sections: none found from the seeds).
    OutsideBounds,
    /// Every solution found puts the body inside an obstacle (within the
    /// margin) or the tip outside its bounds.
    GoalBlocked,
}

/// What [`GrowthPlanner::plan`] found; inspect it before using a plan.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanOutcome {
    /// A plan from the start to the goal.
    Found(Plan),
    /// The search ran out of time or samples; a path may still exist.
    NoPathWithinBudget,
    /// The goal cannot be reached by growing (see [`Unreachable`]).
    GoalUnreachable(Unreachable),
    /// The start configuration penetrates obstacle `obstacle` (index).
    StartInCollision {
        /// Index into [`PlanningProblem::obstacles`].
        obstacle: usize,
    },
    /// The problem or the settings are malformed (NaN, empty bounds, …).
    InvalidInput(String),
}

impl PlanOutcome {
    /// The plan, if one was found.
    pub fn plan(&self) -> Option<&Plan> {
        match self {
            PlanOutcome::Found(p) => Some(p),
            _ => None,
        }
    }
}

/// What the last [`GrowthPlanner::plan`] call spent.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanStats {
    /// Random samples drawn.
    pub samples: usize,
    /// Clearance evaluations.
    pub evaluations: usize,
    /// Nodes in both trees.
    pub nodes: usize,
    /// Goal configurations tried.
    pub candidates: usize,
    /// Wall-clock time of the call.
    pub elapsed: Duration,
}

/// The planner: settings and a workspace reused from call to call.
#[derive(Debug, Clone)]
pub struct GrowthPlanner {
    settings: PlannerSettings,
    work: search::Workspace,
    stats: PlanStats,
}

impl GrowthPlanner {
    /// A planner with `settings`; its trees are allocated here and reused.
    pub fn new(settings: PlannerSettings) -> Self {
        Self {
            settings,
            work: search::Workspace::new(settings.max_samples),
            stats: PlanStats::default(),
        }
    }

    /// The settings in use.
    pub fn settings(&self) -> &PlannerSettings {
        &self.settings
    }

    /// What the last call spent.
    pub fn stats(&self) -> PlanStats {
        self.stats
    }

    /// Plan from `problem.start` to `problem.goal`.
    pub fn plan(&mut self, problem: &PlanningProblem) -> PlanOutcome {
        let clock = std::time::Instant::now();
        self.stats = PlanStats::default();
        let outcome = match validate(problem, &self.settings) {
            Err(reason) => PlanOutcome::InvalidInput(reason),
            Ok(()) => search::plan(
                &self.settings,
                problem,
                &mut self.work,
                clock,
                &mut self.stats,
            ),
        };
        self.stats.elapsed = clock.elapsed();
        outcome
    }
}

/// Reject what the search cannot work with, naming the offending part.
fn validate(p: &PlanningProblem, s: &PlannerSettings) -> Result<(), String> {
    let dof = p.layout.dof();
    let b = &p.bounds;
    for i in 0..dof {
        if !p.start[i].is_finite() {
            return Err(format!("start[{i}] is not finite"));
        }
        if b.q_min[i].is_nan() || b.q_max[i].is_nan() || b.q_min[i] > b.q_max[i] {
            return Err(format!("configuration bounds [{i}] are empty or NaN"));
        }
        if !(b.u_min[i] <= 0.0 && b.u_max[i] >= 0.0) {
            return Err(format!("rate bounds [{i}] must contain 0"));
        }
        if p.start[i] < b.q_min[i] - 1e-9 || p.start[i] > b.q_max[i] + 1e-9 {
            return Err(format!("start[{i}] is outside the configuration bounds"));
        }
    }
    if b.u_max[0].is_nan() || b.u_max[0] <= 0.0 {
        return Err("the growth rate bound u_max[0] must be > 0".into());
    }
    if !p.goal.iter().all(|v| v.is_finite()) {
        return Err("the goal is not finite".into());
    }
    for (j, o) in p.obstacles.iter().enumerate() {
        if !(o.center.iter().all(|v| v.is_finite()) && o.radius.is_finite() && o.radius >= 0.0) {
            return Err(format!("obstacle {j} is not a finite sphere"));
        }
    }
    for (name, r) in [("body radius", p.body_radius), ("tip radius", p.tip_radius)] {
        if !(r.is_finite() && r >= 0.0) {
            return Err(format!("the {name} must be finite and ≥ 0"));
        }
    }
    if b.p_min.iter().chain(&b.p_max).any(|v| v.is_nan()) {
        return Err("tip bounds are NaN".into());
    }
    if !(s.margin.is_finite() && s.margin >= 0.0) {
        return Err("settings: margin must be finite and ≥ 0".into());
    }
    if !(s.resolution.is_finite() && s.resolution > 0.0) {
        return Err("settings: resolution must be finite and > 0".into());
    }
    if !(s.step.is_finite()
        && s.step > 0.0
        && s.goal_tolerance.is_finite()
        && s.goal_tolerance > 0.0)
    {
        return Err("settings: step and goal_tolerance must be > 0".into());
    }
    Ok(())
}
