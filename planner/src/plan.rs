//! A found plan: timed configurations and the tip path they give.

use nalgebra::Vector3;
use sprout_common::ShapeBounds;
use sprout_common::sections::{self, SectionLayout, Shape};

/// One corner of a plan: the robot is at `q` at time `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Knot {
    /// Time from the plan's start (s).
    pub t: f64,
    /// Configuration `[s, θ_1, φ_1, …]`.
    pub q: Shape,
    /// Tip position `fk(q)` (m).
    pub tip: Vector3<f64>,
}

/// A configuration path with `s` non-decreasing, certified clear of every
/// obstacle by [`Plan::margin`] along every segment (not only at the
/// knots), timed so that no coordinate moves faster than its rate bound.
/// Between knots the configuration moves on a straight line at constant
/// rate; the tip follows `fk` of it (a curve, not the chord of the tips).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    layout: SectionLayout,
    knots: Vec<Knot>,
    margin: f64,
}

/// Time of the segment `a → b` at the rate bounds: the slowest coordinate,
/// `max_i |Δq_i| / rate_i` (the rate of the direction it moves in; a
/// coordinate that does not move needs no time).
pub fn segment_duration(layout: &SectionLayout, bounds: &ShapeBounds, a: &Shape, b: &Shape) -> f64 {
    let mut t: f64 = 0.0;
    for i in 0..layout.dof() {
        let d = b[i] - a[i];
        if d == 0.0 {
            continue;
        }
        let rate = if d > 0.0 {
            bounds.u_max[i]
        } else {
            -bounds.u_min[i]
        };
        t = t.max(d.abs() / rate);
    }
    t
}

impl Plan {
    /// Time the configuration path `path` (first entry the start) by the
    /// rate bounds.
    pub(crate) fn timed(
        layout: SectionLayout,
        bounds: &ShapeBounds,
        path: &[Shape],
        margin: f64,
    ) -> Self {
        let mut t = 0.0;
        let mut knots = Vec::with_capacity(path.len());
        for (i, q) in path.iter().enumerate() {
            if i > 0 {
                t += segment_duration(&layout, bounds, &path[i - 1], q);
            }
            knots.push(Knot {
                t,
                q: *q,
                tip: sections::shape_tip(&layout, q),
            });
        }
        Self {
            layout,
            knots,
            margin,
        }
    }

    /// The knots, first the start, last the goal configuration.
    pub fn knots(&self) -> &[Knot] {
        &self.knots
    }

    /// The robot's layout the plan is for.
    pub fn layout(&self) -> &SectionLayout {
        &self.layout
    }

    /// Clearance (m) the whole path keeps from every obstacle: the asked
    /// margin, or less when the start itself was closer.
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// Time at the goal configuration (s).
    pub fn duration(&self) -> f64 {
        self.knots.last().map_or(0.0, |k| k.t)
    }

    /// The last configuration (its tip is at the goal).
    pub fn goal_configuration(&self) -> Shape {
        self.knots.last().map_or_else(Shape::zeros, |k| k.q)
    }

    /// Index `i` of the segment `knots[i] → knots[i + 1]` holding `t`,
    /// and the fraction along it; `None` before the start or after the end.
    fn locate(&self, t: f64) -> Option<(usize, f64)> {
        let n = self.knots.len();
        if n < 2 || t <= self.knots[0].t || t >= self.knots[n - 1].t {
            return None;
        }
        let i = self
            .knots
            .partition_point(|k| k.t <= t)
            .saturating_sub(1)
            .min(n - 2);
        let (a, b) = (&self.knots[i], &self.knots[i + 1]);
        let span = b.t - a.t;
        let f = if span > 0.0 { (t - a.t) / span } else { 1.0 };
        Some((i, f.clamp(0.0, 1.0)))
    }

    /// Configuration at time `t` (s): linear between knots, held at both
    /// ends.
    pub fn configuration_at(&self, t: f64) -> Shape {
        match self.locate(t) {
            Some((i, f)) => self.knots[i].q + (self.knots[i + 1].q - self.knots[i].q) * f,
            None if t <= 0.0 || self.knots.len() < 2 => {
                self.knots.first().map_or_else(Shape::zeros, |k| k.q)
            }
            None => self.goal_configuration(),
        }
    }

    /// Tip at time `t` (s): `fk(configuration_at(t))`.
    pub fn tip_at(&self, t: f64) -> Vector3<f64> {
        sections::shape_tip(&self.layout, &self.configuration_at(t))
    }

    /// The plan's input `q̇` at time `t` (s): the constant rate of the
    /// segment holding `t`, zero outside the plan.
    pub fn rate_at(&self, t: f64) -> Shape {
        match self.locate(t) {
            Some((i, _)) => {
                let (a, b) = (&self.knots[i], &self.knots[i + 1]);
                let span = b.t - a.t;
                if span > 0.0 {
                    (b.q - a.q) / span
                } else {
                    Shape::zeros()
                }
            }
            None => Shape::zeros(),
        }
    }
}
