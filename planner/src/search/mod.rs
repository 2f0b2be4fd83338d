//! The search behind [`crate::GrowthPlanner::plan`]: goal candidates,
//! straight segments, RRT-Connect with directed (monotone) coordinates,
//! shortcuts (see the crate doc). `direct`: the direct moves to a goal
//! candidate and what they cost; `smooth`: shortcutting a found path.

use std::time::Instant;

use sprout_common::rng::SplitMix64;
use sprout_common::sections::{self, Shape};

use crate::clearance::{Checker, World};
use crate::goal::{self, GoalBox};
use crate::{Plan, PlanOutcome, PlanStats, PlannerSettings, PlanningProblem, Unreachable};

mod direct;
mod smooth;

use direct::{each_at_its_rate, tip_cost};
use smooth::shortcut;

/// Parent index of a tree root.
const ROOT: usize = usize::MAX;
/// Most goal configurations kept (several sections add more while searching).
const MAX_CANDIDATES: usize = 32;
/// Samples between two extra IK solves seeded from the start tree.
const IK_EVERY: usize = 32;

#[derive(Debug, Clone, Copy)]
struct Node {
    q: Shape,
    parent: usize,
}

/// The trees and paths, allocated once per planner.
#[derive(Debug, Clone)]
pub(crate) struct Workspace {
    start: Vec<Node>,
    goal: Vec<Node>,
    candidates: Vec<Shape>,
    path: Vec<Shape>,
    /// The best direct move found so far.
    best: Vec<Shape>,
}

impl Workspace {
    pub(crate) fn new(max_samples: usize) -> Self {
        let cap = max_samples.min(8192) + MAX_CANDIDATES;
        Self {
            start: Vec::with_capacity(cap),
            goal: Vec::with_capacity(cap),
            candidates: Vec::with_capacity(MAX_CANDIDATES),
            path: Vec::with_capacity(64),
            best: Vec::with_capacity(sections::MAX_DOF + 1),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Start,
    Goal,
}

impl Side {
    fn other(self) -> Self {
        match self {
            Side::Start => Side::Goal,
            Side::Goal => Side::Start,
        }
    }
}

enum Extend {
    Trapped,
    Advanced,
    Reached,
}

/// One query's fixed data.
struct Query<'a> {
    settings: &'a PlannerSettings,
    problem: &'a PlanningProblem<'a>,
    checker: Checker<'a>,
    dof: usize,
    /// Seconds per unit of motion up / down (1 where the rate is unbounded).
    per_up: Shape,
    per_down: Shape,
    /// Whether coordinate i may increase / decrease (`s` never decreases).
    up: [bool; sections::MAX_DOF],
    down: [bool; sections::MAX_DOF],
    clock: Instant,
}

impl Query<'_> {
    /// `d` with every component the rates forbid set to 0.
    fn admissible(&self, d: &Shape) -> Shape {
        Shape::from_fn(|i, _| {
            let v = d[i];
            if (v > 0.0 && self.up[i]) || (v < 0.0 && self.down[i]) {
                v
            } else {
                0.0
            }
        })
    }

    /// Rate-weighted length of a move `d` (s of motion, Euclidean over
    /// the coordinates).
    fn cost(&self, d: &Shape) -> f64 {
        (0..self.dof)
            .map(|i| {
                let w = if d[i] > 0.0 {
                    self.per_up[i]
                } else {
                    self.per_down[i]
                };
                (d[i] * w).powi(2)
            })
            .sum::<f64>()
            .sqrt()
    }

    fn out_of_time(&self) -> bool {
        self.clock.elapsed() > self.settings.time_budget
    }
}

/// Clearance (m) above which a start counts as touching, not inside.
const TOUCHING: f64 = 1e-6;

/// Plan one query (validated by the caller).
pub(crate) fn plan(
    settings: &PlannerSettings,
    problem: &PlanningProblem,
    work: &mut Workspace,
    clock: Instant,
    stats: &mut PlanStats,
) -> PlanOutcome {
    let layout = problem.layout;
    let world = World::new(
        layout,
        &problem.bounds,
        problem.obstacles,
        problem.body_radius,
        problem.tip_radius,
    );
    let (g0, nearest) = world.clearance(&problem.start);
    // A start that only touches an obstacle (the NMPC slides along spheres
    // at round-off distance) still plans.
    if g0 < -TOUCHING {
        return PlanOutcome::StartInCollision {
            obstacle: nearest.unwrap_or(0),
        };
    }
    let res = settings.resolution;
    // A start closer than the margin is kept: the plan then keeps what it has.
    let margin = settings.margin.min(g0 - 2.0 * res);
    let checker = Checker {
        world,
        margin,
        resolution: res,
        node_slack: 4.0 * res,
    };
    if checker.slack(&problem.start) < res {
        return PlanOutcome::InvalidInput("the start tip is outside the tip bounds".into());
    }
    let b = &problem.bounds;
    let per = |rate: f64| {
        if rate.is_finite() && rate > 0.0 {
            1.0 / rate
        } else {
            1.0
        }
    };
    let q = Query {
        settings,
        problem,
        checker,
        dof: layout.dof(),
        per_up: Shape::from_fn(|i, _| per(b.u_max[i])),
        per_down: Shape::from_fn(|i, _| per(-b.u_min[i])),
        up: std::array::from_fn(|i| b.u_max[i] > 0.0),
        down: std::array::from_fn(|i| i > 0 && b.u_min[i] < 0.0),
        clock,
    };
    let mut rng = SplitMix64::new(settings.seed);
    if let Err(outcome) = goal_candidates(&q, &mut rng, work, stats) {
        return outcome;
    }
    // One section: every clear direct move to a goal configuration, both
    // timings of each; the plan is the one whose tip nears the goal
    // soonest (the NMPC follows a one-section plan with the plan's body,
    // so the plan's tip is the closed loop's). Several sections: the
    // fastest candidate's clear straight segment (the NMPC follows the tip
    // with a body of its own, and a plan that bends first can cost that
    // loop more: `two-section-around` +18 %).
    let staged_moves = layout.sections() == 1;
    let start = problem.start;
    work.candidates
        .sort_by(|a, c| q.cost(&(a - start)).total_cmp(&q.cost(&(c - start))));
    let mut best = f64::INFINITY;
    work.best.clear();
    for k in 0..work.candidates.len() {
        let c = &{ work.candidates[k] };
        if k > 0 && q.out_of_time() {
            break;
        }
        let d = c - start;
        if q.admissible(&d) != d {
            continue;
        }
        if staged_moves && each_at_its_rate(&q, &start, c, work, stats) {
            let j = tip_cost(&q, &work.path);
            if j < best {
                best = j;
                work.best.clone_from(&work.path);
            }
        }
        let cert = q.checker.certify(&start, c);
        stats.evaluations += cert.evaluations;
        if cert.clear {
            let j = tip_cost(&q, &[start, *c]);
            if j < best {
                best = j;
                work.best.clear();
                work.best.extend([start, *c]);
            }
            if !staged_moves {
                break;
            }
        }
    }
    if best.is_finite() {
        work.path.clone_from(&work.best);
        return found(&q, work, margin);
    }
    if q.out_of_time() {
        return PlanOutcome::NoPathWithinBudget;
    }
    match connect_trees(&q, &mut rng, work, stats) {
        true => {
            shortcut(&q, &mut rng, work, stats);
            found(&q, work, margin)
        }
        false => PlanOutcome::NoPathWithinBudget,
    }
}

fn found(q: &Query, work: &Workspace, margin: f64) -> PlanOutcome {
    PlanOutcome::Found(Plan::timed(
        q.problem.layout,
        &q.problem.bounds,
        &work.path,
        margin,
    ))
}

/// Fill `work.candidates` with clear goal configurations, or say why none
/// (out of time before any IK solution: no path within the budget).
fn goal_candidates(
    q: &Query,
    rng: &mut SplitMix64,
    work: &mut Workspace,
    stats: &mut PlanStats,
) -> Result<(), PlanOutcome> {
    let unreachable = |why| Err(PlanOutcome::GoalUnreachable(why));
    let p = q.problem;
    let b = &p.bounds;
    work.candidates.clear();
    let tol = q.settings.goal_tolerance;
    if p.goal.norm() > goal::reach(&p.layout, b.q_max[0]) + tol {
        return unreachable(Unreachable::BeyondReach);
    }
    let bx = GoalBox::new(&p.layout, b, p.start[0]);
    let mut solved = Vec::new();
    if p.layout.sections() == 1 {
        solved = goal::single_section(&p.goal, &bx, p.start[2]);
        if solved.is_empty() {
            let free = GoalBox::new(&p.layout, b, f64::NEG_INFINITY);
            return unreachable(
                if goal::single_section(&p.goal, &free, p.start[2]).is_empty() {
                    Unreachable::OutsideBounds
                } else {
                    Unreachable::NeedsRetraction
                },
            );
        }
    } else {
        for k in 0..2 * q.settings.ik_seeds.max(1) {
            if k > 0 && q.out_of_time() {
                if !solved.iter().any(|c| clear_goal(q, c)) {
                    return Err(PlanOutcome::NoPathWithinBudget);
                }
                break;
            }
            let seed = if k == 0 {
                p.start
            } else {
                random_shape(q, rng, &bx)
            };
            if let Some(c) = goal::solve_from(&p.layout, &p.goal, &bx, &seed, tol) {
                solved.push(c);
            }
            if k + 1 >= q.settings.ik_seeds && solved.iter().any(|c| clear_goal(q, c)) {
                break;
            }
        }
        if solved.is_empty() {
            let free = GoalBox::new(&p.layout, b, f64::NEG_INFINITY);
            let retract = goal::solve_from(&p.layout, &p.goal, &free, &p.start, tol);
            return unreachable(match retract {
                Some(c) if c[0] < p.start[0] => Unreachable::NeedsRetraction,
                _ => Unreachable::OutsideBounds,
            });
        }
    }
    if p.layout.sections() > 1 {
        // The least-squares solve lands anywhere on the goal's solution
        // set, on either twin of each section's bend: the same bodies
        // nearer the start, and the nearest solution near each, are
        // shorter straight moves.
        let w = q.per_up.component_mul(&q.per_up);
        for k in 0..solved.len() {
            let twin = goal::nearest_twin(&p.layout, &bx, &solved[k], &p.start, &w);
            if let Some(c) = goal::nearest(&p.layout, &p.goal, &bx, &twin, &p.start, &w, tol) {
                solved.push(goal::nearest_twin(&p.layout, &bx, &c, &p.start, &w));
            }
            solved.push(twin);
        }
    }
    for c in solved {
        stats.candidates += 1;
        if clear_goal(q, &c) && !work.candidates.iter().any(|o| (o - c).amax() < 1e-6) {
            work.candidates.push(c);
        }
    }
    if work.candidates.is_empty() {
        return unreachable(Unreachable::GoalBlocked);
    }
    Ok(())
}

fn clear_goal(q: &Query, c: &Shape) -> bool {
    q.checker.slack(c) >= q.checker.resolution
}

/// A random configuration in the goal box, `s` up to the distance to the
/// goal beyond the start's (an IK seed).
fn random_shape(q: &Query, rng: &mut SplitMix64, bx: &GoalBox) -> Shape {
    let p = q.problem;
    let reach = (p.goal - sections::shape_tip(&p.layout, &p.start)).norm();
    let s_hi = bx.hi[0].min(p.start[0] + 1.5 * reach + 0.1);
    Shape::from_fn(|i, _| match i {
        0 => rng.uniform(bx.lo[0], s_hi.max(bx.lo[0])),
        i if i < q.dof => {
            let (lo, hi) = angle_range(bx.lo[i], bx.hi[i]);
            rng.uniform(lo, hi)
        }
        _ => 0.0,
    })
}

/// Sampling range of an angle: its bounds within one turn about 0.
fn angle_range(lo: f64, hi: f64) -> (f64, f64) {
    let pi = std::f64::consts::PI;
    (lo.max(-pi).min(hi), hi.min(pi).max(lo))
}

/// The box random tree targets come from: `s` from the start's to the
/// largest candidate's, angles in their bounds (one turn), widened to
/// hold the start and every candidate.
fn sample_box(q: &Query, work: &Workspace) -> (Shape, Shape) {
    let b = &q.problem.bounds;
    let mut lo = Shape::zeros();
    let mut hi = Shape::zeros();
    for i in 0..q.dof {
        (lo[i], hi[i]) = if i == 0 {
            (q.problem.start[0], q.problem.start[0])
        } else {
            angle_range(b.q_min[i], b.q_max[i])
        };
        for c in work.candidates.iter().chain([&q.problem.start]) {
            lo[i] = lo[i].min(c[i]);
            hi[i] = hi[i].max(c[i]);
        }
    }
    (lo, hi)
}

/// Nearest node of `side`'s tree from which a move toward `x` keeps `s`
/// monotone (start tree: `s ≤ x.s`; goal tree: `s ≥ x.s`).
fn nearest(q: &Query, tree: &[Node], side: Side, x: &Shape) -> Option<usize> {
    let mut best = (f64::INFINITY, None);
    for (i, n) in tree.iter().enumerate() {
        let ok = match side {
            Side::Start => n.q[0] <= x[0],
            Side::Goal => n.q[0] >= x[0],
        };
        if ok {
            let d = q.cost(&(x - n.q));
            if d < best.0 {
                best = (d, Some(i));
            }
        }
    }
    best.1
}

/// Grow `side`'s tree from its nearest node toward `x`, at most one
/// `settings.step` when `limited`; a blocked move keeps its clear part.
fn extend(
    q: &Query,
    work: &mut Workspace,
    stats: &mut PlanStats,
    side: Side,
    x: &Shape,
    limited: bool,
) -> Extend {
    let tree = match side {
        Side::Start => &mut work.start,
        Side::Goal => &mut work.goal,
    };
    let Some(near) = nearest(q, tree, side, x) else {
        return Extend::Trapped;
    };
    let from = tree[near].q;
    // The path runs start → goal: in the goal tree the move is reversed.
    let mut d = match side {
        Side::Start => q.admissible(&(x - from)),
        Side::Goal => -q.admissible(&(from - x)),
    };
    let mut reached = d == x - from;
    let len = q.cost(&d);
    if limited && len > q.settings.step {
        d *= q.settings.step / len;
        reached = false;
    }
    let to = if reached { *x } else { from + d };
    let cert = q.checker.certify(&from, &to);
    stats.evaluations += cert.evaluations;
    if cert.clear {
        tree.push(Node {
            q: to,
            parent: near,
        });
        return if reached {
            Extend::Reached
        } else {
            Extend::Advanced
        };
    }
    // Keep the clear part when it is worth a node (a tenth of a step).
    if cert.safe_lambda * len > 0.1 * q.settings.step.min(len) && cert.safe_lambda < 1.0 {
        let mut part = from + d * cert.safe_lambda;
        part[0] = part[0].clamp(from[0].min(to[0]), from[0].max(to[0]));
        tree.push(Node {
            q: part,
            parent: near,
        });
        return Extend::Advanced;
    }
    Extend::Trapped
}

/// RRT-Connect between the start and the goal candidates; on success
/// `work.path` holds the path, start first.
fn connect_trees(
    q: &Query,
    rng: &mut SplitMix64,
    work: &mut Workspace,
    stats: &mut PlanStats,
) -> bool {
    let p = q.problem;
    work.start.clear();
    work.goal.clear();
    work.start.push(Node {
        q: p.start,
        parent: ROOT,
    });
    for c in &work.candidates {
        work.goal.push(Node {
            q: *c,
            parent: ROOT,
        });
    }
    let bx = GoalBox::new(&p.layout, &p.bounds, p.start[0]);
    let (mut lo, mut hi) = sample_box(q, work);
    let mut side = Side::Start;
    for k in 0..q.settings.max_samples {
        if q.out_of_time() {
            return false;
        }
        stats.samples += 1;
        stats.nodes = work.start.len() + work.goal.len();
        if p.layout.sections() > 1 && k % IK_EVERY == IK_EVERY - 1 {
            more_candidates(q, rng, work, stats, &bx);
            (lo, hi) = sample_box(q, work);
        }
        let x = Shape::from_fn(|i, _| {
            if i < q.dof {
                rng.uniform(lo[i], hi[i])
            } else {
                0.0
            }
        });
        if matches!(extend(q, work, stats, side, &x, true), Extend::Trapped) {
            side = side.other();
            continue;
        }
        let new = match side {
            Side::Start => work.start[work.start.len() - 1].q,
            Side::Goal => work.goal[work.goal.len() - 1].q,
        };
        if matches!(
            extend(q, work, stats, side.other(), &new, false),
            Extend::Reached
        ) {
            build_path(work);
            return true;
        }
        side = side.other();
    }
    false
}

/// A goal candidate from an IK solve seeded at a random start-tree node: a
/// goal configuration near where the search already is.
fn more_candidates(
    q: &Query,
    rng: &mut SplitMix64,
    work: &mut Workspace,
    stats: &mut PlanStats,
    bx: &GoalBox,
) {
    if work.candidates.len() >= MAX_CANDIDATES {
        return;
    }
    let seed = work.start[(rng.next_u64() % work.start.len() as u64) as usize].q;
    let p = q.problem;
    stats.candidates += 1;
    if let Some(c) = goal::solve_from(&p.layout, &p.goal, bx, &seed, q.settings.goal_tolerance)
        && clear_goal(q, &c)
        && !work.candidates.iter().any(|o| (o - c).amax() < 1e-6)
    {
        work.candidates.push(c);
        work.goal.push(Node { q: c, parent: ROOT });
    }
}

/// The start tree's chain to its newest node, then the goal tree's chain
/// from its newest node (the same configuration) to its root.
fn build_path(work: &mut Workspace) {
    work.path.clear();
    let mut i = work.start.len() - 1;
    loop {
        work.path.push(work.start[i].q);
        if work.start[i].parent == ROOT {
            break;
        }
        i = work.start[i].parent;
    }
    work.path.reverse();
    let mut i = work.goal[work.goal.len() - 1].parent;
    while i != ROOT {
        work.path.push(work.goal[i].q);
        i = work.goal[i].parent;
    }
}
