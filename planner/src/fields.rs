//! Seeded obstacle fields for the planner's tests and benchmark.
//!
//! Every field starts from the straight robot (`s = 0.4`, every angle 0)
//! and asks for the tip of a random goal configuration `q_g`; spheres have
//! the tip and body radius [`TIP_RADIUS`]. Feasibility is shown by a path
//! the field was built around, with dense body clearance ≥ [`PROOF_MARGIN`]
//! at 201 points per segment (`shape_body_clearance`):
//! - [`random_field`]: 1–6 spheres (radius 0.05–0.12 m) near the straight
//!   start → goal tip line, as `sprout bench obstacles` draws them; the
//!   straight configuration path to `q_g` is clear.
//! - [`wall_field`]: a wall of 3–6 spheres across the tip's straight
//!   configuration path at its middle, which that path hits; a detour
//!   through one intermediate configuration is clear.

use nalgebra::Vector3;
use sprout_common::rng::SplitMix64;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{Obstacle, ShapeBounds};

use crate::PlanningProblem;

/// Tip and body radius of every field (m).
pub const TIP_RADIUS: f64 = 0.05;
/// Clearance of the path that proves a field feasible (m).
pub const PROOF_MARGIN: f64 = 0.02;
/// Distal length of every start (m).
pub const START_S: f64 = 0.4;

/// One generated field.
#[derive(Debug, Clone)]
pub struct Field {
    /// The robot.
    pub layout: SectionLayout,
    /// Start configuration (straight).
    pub start: Shape,
    /// The goal configuration the field was drawn around.
    pub goal_shape: Shape,
    /// Its tip, the goal.
    pub goal: Vector3<f64>,
    /// The spheres.
    pub obstacles: Vec<Obstacle>,
}

impl Field {
    /// The planning problem of this field under `bounds`.
    pub fn problem<'a>(&'a self, bounds: &ShapeBounds) -> PlanningProblem<'a> {
        PlanningProblem {
            layout: self.layout,
            bounds: *bounds,
            obstacles: &self.obstacles,
            body_radius: TIP_RADIUS,
            tip_radius: TIP_RADIUS,
            start: self.start,
            goal: self.goal,
        }
    }
}

/// The robot of `sections` sections: proximal sections 0.3 m long.
pub fn layout(sections: usize) -> SectionLayout {
    SectionLayout::new(&vec![0.3; sections.saturating_sub(1)]).expect("1–4 sections")
}

fn straight_start(layout: &SectionLayout) -> Shape {
    let mut q = Shape::zeros();
    q[0] = START_S;
    let _ = layout;
    q
}

/// A random goal configuration: one section as `sprout bench obstacles`
/// (`s ∈ [1, 2.2]`, `θ ∈ [0.4, 2]`), several with `s ∈ [0.5, 1.4]` and
/// each `θ_i ∈ [−1, 1]`; every `φ_i ∈ [−π, π)`.
fn goal_shape(rng: &mut SplitMix64, layout: &SectionLayout) -> Shape {
    let pi = std::f64::consts::PI;
    let mut q = Shape::zeros();
    let n = layout.sections();
    q[0] = if n == 1 {
        rng.uniform(1.0, 2.2)
    } else {
        rng.uniform(0.5, 1.4)
    };
    for i in 0..n {
        q[SectionLayout::theta_index(i)] = if n == 1 {
            rng.uniform(0.4, 2.0)
        } else {
            rng.uniform(-1.0, 1.0)
        };
        q[SectionLayout::phi_index(i)] = rng.uniform(-pi, pi);
    }
    q
}

/// Whether the straight segment `a → b` keeps dense body clearance ≥
/// `margin` at 201 points (stops at the first that does not).
pub fn segment_clear(
    layout: &SectionLayout,
    obstacles: &[Obstacle],
    a: &Shape,
    b: &Shape,
    margin: f64,
) -> bool {
    // Ends and middle first: most rejected segments fail there.
    let order = [0, 200, 100].into_iter().chain(1..200);
    order.into_iter().all(|i| {
        let q = a + (b - a) * (i as f64 / 200.0);
        sections::shape_body_clearance(layout, &q, obstacles, TIP_RADIUS, TIP_RADIUS)
            .is_none_or(|c| c >= margin)
    })
}

/// A random field whose straight configuration path is clear (see the
/// module doc).
pub fn random_field(rng: &mut SplitMix64, layout: &SectionLayout) -> Field {
    let start = straight_start(layout);
    let start_tip = sections::shape_tip(layout, &start);
    let count = 1 + (rng.next_u64() % 6) as usize;
    loop {
        let goal_shape = goal_shape(rng, layout);
        let goal = sections::shape_tip(layout, &goal_shape);
        let obstacles: Vec<Obstacle> = (0..count)
            .map(|_| {
                let radius = rng.uniform(0.05, 0.12);
                let lambda = rng.uniform(0.15, 0.85);
                let offset = rng.direction() * rng.uniform(0.0, 0.25);
                let c = start_tip + lambda * (goal - start_tip) + offset;
                Obstacle {
                    center: [c.x, c.y, c.z],
                    radius,
                }
            })
            .collect();
        if segment_clear(layout, &obstacles, &start, &goal_shape, PROOF_MARGIN) {
            return Field {
                layout: *layout,
                start,
                goal_shape,
                goal,
                obstacles,
            };
        }
    }
}

/// A wall field (see the module doc): the straight path is blocked, a
/// one-corner detour is clear.
pub fn wall_field(rng: &mut SplitMix64, layout: &SectionLayout) -> Field {
    let start = straight_start(layout);
    let n = layout.sections();
    loop {
        let goal_shape = goal_shape(rng, layout);
        let goal = sections::shape_tip(layout, &goal_shape);
        let at = |l: f64| sections::shape_tip(layout, &(start + (goal_shape - start) * l));
        let mid = at(0.5);
        let along = (at(0.55) - at(0.45)).normalize();
        // Two unit vectors spanning the wall's plane.
        let helper = if along.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = along.cross(&helper).normalize();
        let e2 = along.cross(&e1);
        let count = 3 + (rng.next_u64() % 4) as usize;
        let mut obstacles = vec![Obstacle {
            center: mid.into(),
            radius: rng.uniform(0.08, 0.12),
        }];
        for _ in 1..count {
            let angle = rng.uniform(0.0, std::f64::consts::TAU);
            let c = mid + (e1 * angle.cos() + e2 * angle.sin()) * rng.uniform(0.1, 0.22);
            obstacles.push(Obstacle {
                center: c.into(),
                radius: rng.uniform(0.05, 0.1),
            });
        }
        let clear = |q: &Shape| {
            sections::shape_body_clearance(layout, q, &obstacles, TIP_RADIUS, TIP_RADIUS)
                .is_some_and(|c| c >= PROOF_MARGIN)
        };
        if !clear(&start)
            || !clear(&goal_shape)
            || segment_clear(layout, &obstacles, &start, &goal_shape, 0.0)
        {
            continue;
        }
        let detour = (0..200).any(|_| {
            let mut m = goal_shape;
            m[0] = rng.uniform(START_S, goal_shape[0]);
            for i in 0..n {
                m[SectionLayout::theta_index(i)] = rng.uniform(-2.0, 2.0);
                m[SectionLayout::phi_index(i)] =
                    rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            }
            segment_clear(layout, &obstacles, &start, &m, PROOF_MARGIN)
                && segment_clear(layout, &obstacles, &m, &goal_shape, PROOF_MARGIN)
        });
        if detour {
            return Field {
                layout: *layout,
                start,
                goal_shape,
                goal,
                obstacles,
            };
        }
    }
}
