//! Goal configurations: where the tip is at the goal (inverse kinematics).
//!
//! One section: the closed form [`kinematics::inverse`] and the same body
//! mirrored, `(s, −θ, φ ∓ π)`, each with its φ shifted by whole turns into
//! the bounds — every solution with |θ| < 2π. Several sections are
//! redundant (2n + 1 coordinates for 3 tip coordinates): damped
//! least-squares solves from seeded starts each land on one point of the
//! goal's solution set, clamped to the bounds at every step.

use nalgebra::{Matrix, Matrix3, Vector3};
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
        (0..self.dof).all(|i| self.holds(i, q[i]))
    }

    /// Whether coordinate i may take the value v.
    fn holds(&self, i: usize, v: f64) -> bool {
        v >= self.lo[i] - 1e-12 && v <= self.hi[i] + 1e-12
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

/// The goal configuration nearest `anchor` in the metric `w` (per
/// coordinate: squared seconds per squared unit of motion, so the
/// distance is the move's duration at the rate bounds), reached from the
/// solution `from`: Gauss–Newton steps on `min ½ (q − anchor)ᵀ W (q −
/// anchor)` subject to `tip(q) = goal`, kept in `bx`. A redundant robot's
/// least-squares solve lands anywhere on the goal's solution set; the
/// straight move to this point is the shortest one near it.
pub(crate) fn nearest(
    layout: &SectionLayout,
    goal: &Vector3<f64>,
    bx: &GoalBox,
    from: &Shape,
    anchor: &Shape,
    w: &Shape,
    tolerance: f64,
) -> Option<Shape> {
    let dof = layout.dof();
    let w_inv = Shape::from_fn(|i, _| {
        if i < dof && w[i] > 0.0 {
            1.0 / w[i]
        } else {
            0.0
        }
    });
    let mut q = *from;
    for _ in 0..ITERATIONS {
        let (p, j) = sections::shape_tip_jacobian(layout, &q);
        let e = goal - p;
        let r = q - anchor;
        let jw = j * Matrix::from_diagonal(&w_inv);
        let mut m = jw * j.transpose();
        // Regularised only enough to factor at a singular shape; the step
        // cap keeps such a step bounded.
        let reg = 1e-9 * m.trace().max(1e-12);
        m += Matrix3::identity() * reg;
        let x = m.cholesky()?.solve(&(e + j * r));
        let mut dq = anchor + jw.transpose() * x - q;
        let big = dq.amax();
        if big > MAX_STEP {
            dq *= MAX_STEP / big;
        }
        q += dq;
        bx.clamp(&mut q);
        if big < 1e-9 {
            break;
        }
    }
    solve_from(layout, goal, bx, &q, tolerance)
}

/// `c` with every section's bend `(θᵢ, φᵢ)` replaced by whichever of its
/// same-body forms, `(θᵢ, φᵢ + 2πk)` or `(−θᵢ, φᵢ ∓ π + 2πk)`, inside `bx`
/// is nearest `anchor` in the metric `w` (see [`nearest`]): the body, and so
/// the tip and every clearance, stay as they are.
pub(crate) fn nearest_twin(
    layout: &SectionLayout,
    bx: &GoalBox,
    c: &Shape,
    anchor: &Shape,
    w: &Shape,
) -> Shape {
    let mut out = *c;
    for sec in 0..layout.sections() {
        let (it, ip) = (
            SectionLayout::theta_index(sec),
            SectionLayout::phi_index(sec),
        );
        let mut best = f64::INFINITY;
        for (theta, phi) in [(c[it], c[ip]), (-c[it], c[ip] - PI)] {
            for k in -2..=2 {
                let phi = phi + k as f64 * TAU;
                let d = w[it] * (theta - anchor[it]).powi(2) + w[ip] * (phi - anchor[ip]).powi(2);
                if bx.holds(it, theta) && bx.holds(ip, phi) && d < best - 1e-12 {
                    best = d;
                    out[it] = theta;
                    out[ip] = phi;
                }
            }
        }
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;
    use sprout_common::Bounds;

    fn two_sections() -> (SectionLayout, ShapeBounds) {
        let layout = crate::fields::layout(2);
        let b = Bounds::default().for_layout(&layout);
        (layout, b)
    }

    fn dist(w: &Shape, a: &Shape, b: &Shape) -> f64 {
        (a - b).component_mul(&(a - b)).dot(w)
    }

    #[test]
    fn a_twin_has_the_same_body_and_is_no_farther() {
        let (layout, b) = two_sections();
        let bx = GoalBox::new(&layout, &b, 0.0);
        let w = Shape::from_fn(|i, _| {
            if i < layout.dof() {
                1.0 + i as f64
            } else {
                0.0
            }
        });
        let mut anchor = Shape::zeros();
        anchor[0] = 0.4;
        for (t1, p1, t2, p2) in [
            (0.7, -2.7, 0.4, 0.5),
            (-0.3, 2.9, 1.1, -3.0),
            (0.0, 1.0, 0.2, 0.0),
        ] {
            let c = Shape::from_fn(|i, _| [0.9, t1, p1, t2, p2].get(i).copied().unwrap_or(0.0));
            let t = nearest_twin(&layout, &bx, &c, &anchor, &w);
            assert!(bx.contains(&t));
            assert!(dist(&w, &t, &anchor) <= dist(&w, &c, &anchor) + 1e-12);
            for sec in 0..layout.sections() {
                for k in 0..=10 {
                    let sigma = k as f64 / 10.0 * layout.length(sec, c[0]);
                    let pc = sections::shape_body_point(&layout, &c, sec, sigma);
                    let pt = sections::shape_body_point(&layout, &t, sec, sigma);
                    assert!((pc - pt).norm() < 1e-12, "{c:?} → {t:?}: {sec}, {sigma}");
                }
            }
        }
        // (0.7, −2.7) is nearer the straight start as (−0.7, 0.44).
        let c = Shape::from_fn(|i, _| [0.9, 0.7, -2.7, 0.4, 0.5].get(i).copied().unwrap_or(0.0));
        let t = nearest_twin(&layout, &bx, &c, &anchor, &w);
        assert!(
            (t[1] + 0.7).abs() < 1e-12 && (t[2] - (PI - 2.7)).abs() < 1e-12,
            "{t:?}"
        );
    }

    #[test]
    fn the_nearest_solution_is_on_the_goal_and_no_farther() {
        let (layout, b) = two_sections();
        let bx = GoalBox::new(&layout, &b, 0.4);
        let w = Shape::from_fn(|i, _| match i {
            0 => 100.0,
            i if i < layout.dof() => 10.0,
            _ => 0.0,
        });
        let mut anchor = Shape::zeros();
        anchor[0] = 0.4;
        // A curled solution of a goal a short move away reaches.
        let near = Shape::from_fn(|i, _| [0.7, 0.8, 0.35, 0.0, 0.4].get(i).copied().unwrap_or(0.0));
        let goal = sections::shape_tip(&layout, &near);
        let seed = Shape::from_fn(|i, _| [1.2, -0.9, 1.7, 2.9, 0.9].get(i).copied().unwrap_or(0.0));
        let far = solve_from(&layout, &goal, &bx, &seed, 1e-9).expect("a curled solution");
        let q = nearest(&layout, &goal, &bx, &far, &anchor, &w, 1e-9).expect("converges");
        assert!((sections::shape_tip(&layout, &q) - goal).norm() <= 1e-9);
        assert!(bx.contains(&q));
        assert!(
            dist(&w, &q, &anchor) < 0.5 * dist(&w, &far, &anchor),
            "{} against {}",
            dist(&w, &q, &anchor),
            dist(&w, &far, &anchor)
        );
    }
}
