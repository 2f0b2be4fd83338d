//! Goal configurations: where the tip is at the goal (inverse kinematics).
//!
//! One section: the closed form [`kinematics::inverse`] and the same body
//! mirrored, `(s, −θ, φ ∓ π)`, each with its φ shifted by whole turns into
//! the bounds — every solution with |θ| < 2π. Several sections are
//! redundant (2n + 1 coordinates for 3 tip coordinates): damped
//! least-squares solves from seeded starts each land on one point of the
//! goal's solution set, clamped to the bounds at every step.

use nalgebra::{Matrix3, Vector3};
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{ShapeBounds, kinematics};

use std::f64::consts::{PI, TAU};

/// Damping of the least-squares step (m): keeps the step bounded near
/// singular configurations (straight sections).
const DAMPING: f64 = 0.05;
/// Largest change of any coordinate in one least-squares step (m or rad).
const MAX_STEP: f64 = 0.25;
/// Least-squares iterations per seed.
const ITERATIONS: usize = 80;

/// The configuration box a goal candidate must lie in: the bounds, with
/// `s` at least the start's (growth is irreversible).
#[derive(Debug, Clone, Copy)]
pub(crate) struct GoalBox {
    pub lo: Shape,
    pub hi: Shape,
    pub dof: usize,
}

impl GoalBox {
    pub(crate) fn new(layout: &SectionLayout, bounds: &ShapeBounds, s_start: f64) -> Self {
        let mut lo = bounds.q_min;
        lo[0] = lo[0].max(s_start);
        Self {
            lo,
            hi: bounds.q_max,
            dof: layout.dof(),
        }
    }

    pub(crate) fn contains(&self, q: &Shape) -> bool {
        (0..self.dof).all(|i| q[i] >= self.lo[i] - 1e-12 && q[i] <= self.hi[i] + 1e-12)
    }

    fn clamp(&self, q: &mut Shape) {
        for i in 0..self.dof {
            q[i] = q[i].clamp(self.lo[i], self.hi[i]);
        }
    }
}

/// Every one-section solution for `goal` inside `bx`; `phi_hint` is the
/// plane used when the goal is on the axis (θ = 0, φ free).
pub(crate) fn single_section(goal: &Vector3<f64>, bx: &GoalBox, phi_hint: f64) -> Vec<Shape> {
    let q = kinematics::inverse(goal);
    let mut out = Vec::new();
    let mut push = |s: f64, theta: f64, phi: f64| {
        for k in -2..=2 {
            let c = sections::shape_from3(&Vector3::new(s, theta, phi + k as f64 * TAU));
            if bx.contains(&c) && !out.iter().any(|o: &Shape| (o - c).amax() < 1e-9) {
                out.push(c);
            }
        }
    };
    if q[1] == 0.0 {
        push(q[0], 0.0, phi_hint);
    } else {
        push(q[0], q[1], q[2]);
        push(q[0], -q[1], q[2] - PI);
    }
    out
}

/// One damped least-squares solve from `seed`, kept inside `bx`; the
/// solution if the tip ends within `tolerance` of `goal`.
pub(crate) fn solve_from(
    layout: &SectionLayout,
    goal: &Vector3<f64>,
    bx: &GoalBox,
    seed: &Shape,
    tolerance: f64,
) -> Option<Shape> {
    let mut q = *seed;
    bx.clamp(&mut q);
    for _ in 0..ITERATIONS {
        let (p, j) = sections::shape_tip_jacobian(layout, &q);
        let e = goal - p;
        if e.norm() <= tolerance {
            return Some(q);
        }
        let jjt = j * j.transpose() + Matrix3::identity() * (DAMPING * DAMPING);
        let x = jjt.cholesky()?.solve(&e);
        let mut dq = j.transpose() * x;
        let big = dq.amax();
        if big > MAX_STEP {
            dq *= MAX_STEP / big;
        }
        q += dq;
        bx.clamp(&mut q);
    }
    let e = goal - sections::shape_tip(layout, &q);
    (e.norm() <= tolerance).then_some(q)
}

/// The tip's largest reach from the base: every section straight, the
/// distal one at its largest length.
pub(crate) fn reach(layout: &SectionLayout, s_max: f64) -> f64 {
    layout.proximal().iter().sum::<f64>() + s_max
}

/// Whether the model can put its tip at `goal` at all, obstacles aside:
/// within the longest robot's reach and, for one section, with an
/// inverse-kinematics solution inside the configuration bounds (several
/// sections: a solution from the straight robot at full length, else
/// [`crate::Unreachable::OutsideBounds`]). What a goal sent at run time is
/// checked against before it replaces the reference.
pub fn within_reach(
    layout: &SectionLayout,
    bounds: &ShapeBounds,
    goal: &Vector3<f64>,
) -> Result<(), crate::Unreachable> {
    const TOLERANCE: f64 = 1e-3;
    if !goal.iter().all(|v| v.is_finite()) {
        return Err(crate::Unreachable::OutsideBounds);
    }
    if goal.norm() > reach(layout, bounds.q_max[0]) + TOLERANCE {
        return Err(crate::Unreachable::BeyondReach);
    }
    let free = GoalBox::new(layout, bounds, f64::NEG_INFINITY);
    let found = if layout.sections() == 1 {
        !single_section(goal, &free, 0.0).is_empty()
    } else {
        let mut seeds = Vec::new();
        for k in 0..8 {
            let mut q = Shape::zeros();
            q[0] = bounds.q_max[0];
            for s in 0..layout.sections() {
                // Straight and a few bent starts around the axis.
                q[1 + 2 * s] = if k == 0 { 0.0 } else { 0.3 };
                q[2 + 2 * s] = -PI + k as f64 * PI / 4.0;
            }
            free.clamp(&mut q);
            seeds.push(q);
        }
        seeds
            .iter()
            .any(|s| solve_from(layout, goal, &free, s, TOLERANCE).is_some())
    };
    if found {
        Ok(())
    } else {
        Err(crate::Unreachable::OutsideBounds)
    }
}
