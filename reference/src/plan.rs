//! Following a growth plan (`[planner]`): with the planner on, the tip
//! reference of the windows is the plan's timed tip path instead of the
//! goal itself, so the NMPC tracks a path that is known to get past the
//! obstacles; past the plan's end (or without a plan) it is the goal.
//!
//! The plan is followed by progress, not by the clock: each update moves
//! the plan's time forward to the point of the path nearest the measured
//! tip (searched ahead of the last one, no farther than twice the elapsed
//! time), so a robot that lags behind the plan's rate-limited timing is
//! waited for instead of chased. The reference runs `planner.lookahead`
//! ahead of that progress (by default 3 s with one section, 0.5 s with
//! several): tracking the plan's tip at the robot's own progress, the NMPC
//! trails the rate-timed path and moves slower than it could, while a
//! reference further along it still keeps the horizon in the plan's basin.
//! The plan is made again when the tip is farther than `replan_distance`
//! from that point, when its progress has not moved for [`STALL_TIME`]
//! short of the plan's end, or when the obstacles change; after a failed
//! plan the goal is the reference and planning is tried again only every
//! [`RETRY_INTERVAL`].

use nalgebra::Vector3;
use sprout_common::scenario::ReferenceSpec;
use sprout_common::scenario::planner::PlannerConfig;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{Obstacle, ReferencePoint, Scenario, ShapeBounds, kinematics};
use sprout_planner::{GrowthPlanner, Plan, PlanOutcome, PlannerSettings, PlanningProblem};

/// Time between two planning attempts after one failed (s).
pub const RETRY_INTERVAL: f64 = 1.0;
/// Points tried when the progress along the plan is searched.
const PROGRESS_POINTS: usize = 16;
/// Time without progress along an unfinished plan after which it is made
/// again (s).
pub const STALL_TIME: f64 = 3.0;
/// Progress (s of the plan) that counts as moving.
const PROGRESS_EPSILON: f64 = 1e-3;

/// What [`PlanFollower::update`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum FollowEvent {
    /// The plan in use still describes the robot (or a retry is not due).
    Kept,
    /// A new plan was made from the measured configuration.
    Planned,
    /// Planning failed; the reference is the goal until the next retry.
    Failed(PlanOutcome),
}

/// The robot and world a follower plans in.
#[derive(Debug, Clone)]
pub struct PlanWorld {
    /// The robot's sections.
    pub layout: SectionLayout,
    /// The bounds the controller uses.
    pub bounds: ShapeBounds,
    /// Spheres to keep the body out of.
    pub obstacles: Vec<Obstacle>,
    /// Body tube radius (m).
    pub body_radius: f64,
    /// Tip radius (m).
    pub tip_radius: f64,
    /// Goal tip position (m).
    pub goal: Vector3<f64>,
}

/// A plan being followed: plan time `progress` reached at clock `t`.
#[derive(Debug, Clone)]
struct Active {
    plan: Plan,
    progress: f64,
    t: f64,
    /// When the progress last moved.
    moved_at: f64,
}

/// The reference's plan follower (see the module doc).
#[derive(Debug, Clone)]
pub struct PlanFollower {
    planner: GrowthPlanner,
    world: PlanWorld,
    replan_distance: f64,
    /// `planner.lookahead` for this robot (s).
    lookahead: f64,
    active: Option<Active>,
    stale: bool,
    failed_at: Option<f64>,
}

impl PlanFollower {
    /// A follower for `world` with the `[planner]` settings `config`.
    pub fn new(world: PlanWorld, config: &PlannerConfig) -> Self {
        let settings = PlannerSettings::default()
            .time_budget(std::time::Duration::from_secs_f64(
                config.time_budget_ms * 1e-3,
            ))
            .margin(config.margin);
        let lookahead = config.lookahead.seconds(world.layout.sections());
        Self {
            planner: GrowthPlanner::new(settings),
            world,
            replan_distance: config.replan_distance,
            lookahead,
            active: None,
            stale: true,
            failed_at: None,
        }
    }

    /// The follower of a scenario whose planner is on (`planner.enabled`;
    /// "auto": obstacles and `avoid = "body"`) and whose reference is one
    /// goal; `None` otherwise (the reference is then the spec's own).
    pub fn from_scenario(s: &Scenario) -> Option<Self> {
        let ReferenceSpec::Goal { position } = s.reference else {
            return None;
        };
        if !s.plans() {
            return None;
        }
        let world = PlanWorld {
            layout: s.layout(),
            bounds: s.shape_bounds(),
            obstacles: s.obstacles.clone(),
            body_radius: s.body_radius(),
            tip_radius: s.tip_radius,
            goal: Vector3::from(position),
        };
        Some(Self::new(world, &s.planner))
    }

    /// The plan in use, if any.
    pub fn plan(&self) -> Option<&Plan> {
        self.active.as_ref().map(|a| &a.plan)
    }

    /// A new goal (sent at run time): the next update plans for it.
    pub fn set_goal(&mut self, goal: Vector3<f64>) {
        if self.world.goal != goal {
            self.world.goal = goal;
            self.active = None;
            self.stale = true;
            self.failed_at = None;
        }
    }

    /// Replace the obstacles; a change makes the next update plan again.
    pub fn set_obstacles(&mut self, obstacles: &[Obstacle]) {
        if self.world.obstacles != obstacles {
            self.world.obstacles = obstacles.to_vec();
            self.stale = true;
            self.failed_at = None;
        }
    }

    /// Take the measured configuration `q` at clock time `t` (s): advance
    /// along the plan, plan again where the module doc says.
    pub fn update(&mut self, t: f64, q: &Shape) -> FollowEvent {
        let tip = sections::shape_tip(&self.world.layout, q);
        let strayed = match &mut self.active {
            Some(a) => {
                let off = advance(a, t, &tip);
                // A robot that stops following the plan short of its end
                // (the NMPC cannot shape its body to the plan's tip path
                // there) is planned for again from where it stands.
                let stuck = t - a.moved_at > STALL_TIME && a.progress < a.plan.duration();
                off > self.replan_distance || stuck
            }
            None => true,
        };
        if !(self.stale || strayed) {
            return FollowEvent::Kept;
        }
        let retry_due = self.failed_at.is_none_or(|f| t - f >= RETRY_INTERVAL);
        if !self.stale && self.active.is_none() && !retry_due {
            return FollowEvent::Kept;
        }
        self.stale = false;
        let b = &self.world.bounds;
        // A measured configuration a rounding error outside its bounds is
        // planned from the nearest one inside.
        let start = Shape::from_fn(|i, _| q[i].clamp(b.q_min[i], b.q_max[i]));
        let problem = PlanningProblem {
            layout: self.world.layout,
            bounds: *b,
            obstacles: &self.world.obstacles,
            body_radius: self.world.body_radius,
            tip_radius: self.world.tip_radius,
            start,
            goal: self.world.goal,
        };
        match self.planner.plan(&problem) {
            PlanOutcome::Found(plan) => {
                self.active = Some(Active {
                    plan,
                    progress: 0.0,
                    t,
                    moved_at: t,
                });
                self.failed_at = None;
                FollowEvent::Planned
            }
            other => {
                self.active = None;
                self.failed_at = Some(t);
                FollowEvent::Failed(other)
            }
        }
    }

    /// Tip reference `k·ts` after the last update's time: the plan's tip
    /// at its progress plus that, the goal past its end or without a plan.
    fn position_ahead(&self, dt: f64) -> Vector3<f64> {
        match &self.active {
            Some(a) if a.progress + dt < a.plan.duration() => a.plan.tip_at(a.progress + dt),
            _ => self.world.goal,
        }
    }

    /// The window at time `t`: `out[k-1]` is the reference `k·ts` ahead
    /// (as [`crate::Reference::window_into`]) of the lookahead's point on
    /// the plan, `q` its closed-form IK.
    pub fn window_into(&self, t: f64, ts: f64, out: &mut [ReferencePoint]) {
        let since = self.active.as_ref().map_or(0.0, |a| (t - a.t).max(0.0)) + self.lookahead;
        for (i, slot) in out.iter_mut().enumerate() {
            let p = self.position_ahead(since + (i + 1) as f64 * ts);
            *slot = ReferencePoint {
                p,
                q: kinematics::inverse(&p),
            };
        }
    }
}

/// At most `max` plan times showing a plan whose knots are at `knot_times`
/// (ascending): every knot, and the points left over spread evenly in time
/// over the segments (each gets a share by its duration), since between
/// knots the tip moves on a curve, not the chord. A plan of `max` knots or
/// more is shown at `max` times evenly over its duration instead.
pub fn display_times(knot_times: &[f64], max: usize) -> Vec<f64> {
    let k = knot_times.len();
    let (Some(&first), Some(&last)) = (knot_times.first(), knot_times.last()) else {
        return Vec::new();
    };
    let total = last - first;
    // A zero or NaN duration has nothing between its knots to show.
    if max < 2 || k < 2 || total.is_nan() || total <= 0.0 {
        return knot_times.iter().copied().take(max).collect();
    }
    if k >= max {
        return (0..max)
            .map(|i| first + total * i as f64 / (max - 1) as f64)
            .collect();
    }
    // Largest-remainder shares of the spare points by segment duration.
    let extra = max - k;
    let spans: Vec<f64> = knot_times.windows(2).map(|w| w[1] - w[0]).collect();
    let exact: Vec<f64> = spans.iter().map(|d| extra as f64 * d / total).collect();
    let mut share: Vec<usize> = exact.iter().map(|x| x.floor() as usize).collect();
    let mut order: Vec<usize> = (0..spans.len()).collect();
    order.sort_by(|&a, &b| (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())));
    let left = extra - share.iter().sum::<usize>();
    for &j in order.iter().take(left) {
        share[j] += 1;
    }
    let mut out = Vec::with_capacity(max);
    for (j, (&t, &m)) in knot_times.iter().zip(&share).enumerate() {
        out.push(t);
        for i in 1..=m {
            out.push(t + spans[j] * i as f64 / (m + 1) as f64);
        }
    }
    out.push(last);
    out
}

/// `plan` at its [`display_times`]: (plan time, tip, configuration).
pub fn display_points(plan: &Plan, max: usize) -> Vec<(f64, Vector3<f64>, Shape)> {
    let times: Vec<f64> = plan.knots().iter().map(|k| k.t).collect();
    display_times(&times, max)
        .into_iter()
        .map(|t| (t, plan.tip_at(t), plan.configuration_at(t)))
        .collect()
}

/// Move `a`'s progress to the plan time nearest the measured `tip`, at
/// most twice the clock time since the last update ahead; the distance
/// from there (m).
fn advance(a: &mut Active, t: f64, tip: &Vector3<f64>) -> f64 {
    let reach = (2.0 * (t - a.t)).max(0.0);
    let end = (a.progress + reach).min(a.plan.duration());
    let mut best = ((a.plan.tip_at(a.progress) - tip).norm(), a.progress);
    for k in 1..=PROGRESS_POINTS {
        let tau = a.progress + (end - a.progress) * k as f64 / PROGRESS_POINTS as f64;
        let d = (a.plan.tip_at(tau) - tip).norm();
        if d < best.0 {
            best = (d, tau);
        }
    }
    if best.1 > a.progress + PROGRESS_EPSILON {
        a.moved_at = t;
    }
    a.progress = best.1;
    a.t = t;
    best.0
}

#[cfg(test)]
mod tests;
