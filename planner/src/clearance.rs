//! Clearance of a configuration and the dense certificate of a straight
//! configuration-space segment (docs/model.md §6, §7).
//!
//! The clearance `g(q)` is the smallest, over every obstacle, of the exact
//! body distance `min_σ ‖b(σ; q) − c‖ − (r + r_body)` (each section's
//! closed-form nearest point, [`kinematics::closest_body_point`]) and the
//! tip's `‖p − c‖ − (r + r_tip)`: the continuum in σ, not a grid, so it is
//! never larger than the grid measure of `shape_body_clearance`.
//!
//! Along a segment `q(λ) = q_a + λ(q_b − q_a)` every body point moves at
//! most `M = Σ_i L_i |Δq_i|` per unit λ ([`Segment::speed_bound`], the
//! bound of `sprout_common::sections::segment_speed_bound`), hence
//! `g(q(λ))` is `M`-Lipschitz in λ. [`Checker::certify`] walks the segment
//! with steps `(g(q_k) − target)/M`: each step stays inside the region
//! where `g ≥ target` is proven, so the whole segment is certified, with no
//! sampling gap, once the walk passes λ = 1.

use nalgebra::{Matrix3, Vector3};
use sprout_common::sections::{self, MAX_SECTIONS, SectionLayout, Shape};
use sprout_common::{Obstacle, ShapeBounds, kinematics};

/// One section placed in the world: its base frame and own `[ℓ, θ, φ]`.
#[derive(Debug, Clone, Copy)]
struct Placed {
    org: Vector3<f64>,
    rot: Matrix3<f64>,
    local: Vector3<f64>,
    /// World point at σ = ½; every point of the arc is within `ℓ/2` of it
    /// (arc length bounds chord length).
    mid: Vector3<f64>,
}

/// The body of one configuration: every section placed, and the tip.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Body {
    sections: [Placed; MAX_SECTIONS],
    n: usize,
    tip: Vector3<f64>,
}

/// `R = Rz(φ)·Ry(θ)·Rz(−φ)`, with `1 − cos θ = θ·c(θ)` (no cancellation).
fn section_rotation(theta: f64, phi: f64) -> Matrix3<f64> {
    let v = kinematics::versine_ratio(theta).value * theta;
    let st = theta.sin();
    let (sp, cp) = phi.sin_cos();
    #[rustfmt::skip]
    let r = Matrix3::new(
        1.0 - cp * cp * v, -cp * sp * v,      cp * st,
        -cp * sp * v,      1.0 - sp * sp * v, sp * st,
        -cp * st,          -sp * st,          1.0 - v,
    );
    r
}

impl Body {
    /// Place every section of `q` (the chain `T_1·…·T_n` of docs/model.md §7).
    pub(crate) fn new(layout: &SectionLayout, q: &Shape) -> Self {
        let n = layout.sections();
        let blank = Placed {
            org: Vector3::zeros(),
            rot: Matrix3::identity(),
            local: Vector3::zeros(),
            mid: Vector3::zeros(),
        };
        let mut sections = [blank; MAX_SECTIONS];
        let (mut org, mut rot) = (Vector3::zeros(), Matrix3::identity());
        for (i, slot) in sections.iter_mut().enumerate().take(n) {
            let local = Vector3::new(
                layout.length(i, q[0]),
                q[SectionLayout::theta_index(i)],
                q[SectionLayout::phi_index(i)],
            );
            let mid = org + rot * kinematics::body_point(&local, 0.5);
            *slot = Placed {
                org,
                rot,
                local,
                mid,
            };
            org += rot * kinematics::forward(&local);
            rot *= section_rotation(local[1], local[2]);
        }
        Self {
            sections,
            n,
            tip: org,
        }
    }

    /// The tip position.
    pub(crate) fn tip(&self) -> Vector3<f64> {
        self.tip
    }

    /// Smallest signed distance to `o` over the body (radius `body`) and the
    /// tip (radius `tip`), m; an exact minimum up to `cap`: sections whose
    /// bounding ball is farther than the best so far (or `cap`) are skipped.
    fn obstacle_clearance(&self, o: &Obstacle, body: f64, tip: f64, cap: f64) -> f64 {
        let c = o.center_vector();
        let mut best = ((self.tip - c).norm() - o.radius - tip).min(cap);
        for p in &self.sections[..self.n] {
            let lower = (p.mid - c).norm() - 0.5 * p.local[0] - o.radius - body;
            if lower >= best {
                continue;
            }
            let local_c = p.rot.transpose() * (c - p.org);
            let d = kinematics::closest_body_point(&p.local, &local_c).distance;
            best = best.min(d - o.radius - body);
        }
        best
    }
}

/// The geometry a clearance is measured against.
#[derive(Debug, Clone, Copy)]
pub(crate) struct World<'a> {
    pub layout: SectionLayout,
    pub obstacles: &'a [Obstacle],
    pub body_radius: f64,
    pub tip_radius: f64,
    pub p_min: [f64; 3],
    pub p_max: [f64; 3],
}

impl World<'_> {
    pub(crate) fn new<'b>(
        layout: SectionLayout,
        bounds: &ShapeBounds,
        obstacles: &'b [Obstacle],
        body_radius: f64,
        tip_radius: f64,
    ) -> World<'b> {
        World {
            layout,
            obstacles,
            body_radius,
            tip_radius,
            p_min: bounds.p_min,
            p_max: bounds.p_max,
        }
    }

    /// Obstacle clearance of `q` and the index of the nearest obstacle
    /// (`(∞, None)` without obstacles).
    pub(crate) fn clearance(&self, q: &Shape) -> (f64, Option<usize>) {
        let body = Body::new(&self.layout, q);
        let mut best = (f64::INFINITY, None);
        for (j, o) in self.obstacles.iter().enumerate() {
            let g = body.obstacle_clearance(o, self.body_radius, self.tip_radius, best.0);
            if g < best.0 {
                best = (g, Some(j));
            }
        }
        best
    }

    /// `min(g(q) − margin, tip workspace slack)`, a lower bound exact
    /// below `cap`: the quantity [`Checker::certify`] keeps ≥ 0.
    fn slack(&self, q: &Shape, margin: f64, cap: f64) -> f64 {
        let body = Body::new(&self.layout, q);
        let p = body.tip();
        let mut best = cap;
        for i in 0..3 {
            best = best.min(p[i] - self.p_min[i]).min(self.p_max[i] - p[i]);
        }
        for o in self.obstacles {
            let g = body.obstacle_clearance(o, self.body_radius, self.tip_radius, best + margin);
            best = best.min(g - margin);
        }
        best
    }
}

/// A straight configuration-space segment `q_a → q_b`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Segment<'a> {
    pub a: &'a Shape,
    pub b: &'a Shape,
}

impl Segment<'_> {
    /// `M`: a bound on `‖∂b(σ; q(λ))/∂λ‖` for every body point (tip
    /// included) and every λ ∈ [0, 1]
    /// ([`sections::segment_speed_bound`], exact: no smoothing).
    pub(crate) fn speed_bound(&self, layout: &SectionLayout) -> f64 {
        sections::segment_speed_bound(layout, self.a, self.b, 0.0).value
    }

    /// `q(λ)`.
    pub(crate) fn at(&self, lambda: f64) -> Shape {
        self.a + (self.b - self.a) * lambda
    }
}

/// How far along a segment the clearance was proven.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Certificate {
    /// The whole segment holds `g ≥ margin` and the tip bounds.
    pub clear: bool,
    /// Largest λ of a visited point whose slack was at least the
    /// checker's `node_slack` (a safe place for a new tree node), with the
    /// segment proven clear from 0 to there; 0 when none.
    pub safe_lambda: f64,
    /// Clearance evaluations spent.
    pub evaluations: usize,
}

/// Dense segment checks at one margin and resolution.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Checker<'a> {
    pub world: World<'a>,
    /// Clearance every certified configuration keeps (m).
    pub margin: f64,
    /// Smallest slack at which the walk still steps on (m): below it the
    /// point counts as blocked, which bounds the steps by `M/resolution`.
    pub resolution: f64,
    /// Slack a point needs to become a tree node (m).
    pub node_slack: f64,
}

impl Checker<'_> {
    /// `g(q) − margin` clamped by the tip bounds slack (≥ 0: clear).
    pub(crate) fn slack(&self, q: &Shape) -> f64 {
        self.world.slack(q, self.margin, f64::INFINITY)
    }

    /// Walk the segment `a → b` (see the module doc). The step from λ_k is
    /// `slack(q(λ_k))/M`, on which the `M`-Lipschitz slack stays ≥ 0; a
    /// visited slack below `resolution` stops the walk as blocked.
    pub(crate) fn certify(&self, a: &Shape, b: &Shape) -> Certificate {
        let seg = Segment { a, b };
        let m = seg.speed_bound(&self.world.layout);
        let mut cert = Certificate {
            clear: false,
            safe_lambda: 0.0,
            evaluations: 0,
        };
        let mut lambda: f64 = 0.0;
        loop {
            // Slack beyond what reaches λ = 1 from here does not change the walk.
            let cap = (1.0 - lambda) * m + self.node_slack + self.resolution;
            let slack = self.world.slack(&seg.at(lambda), self.margin, cap);
            cert.evaluations += 1;
            if slack < self.resolution {
                return cert;
            }
            if slack >= self.node_slack {
                cert.safe_lambda = lambda;
            }
            if m <= 0.0 {
                cert.clear = true;
                cert.safe_lambda = 1.0;
                return cert;
            }
            lambda += slack / m;
            if lambda >= 1.0 {
                cert.clear = true;
                cert.safe_lambda = 1.0;
                return cert;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sprout_common::rng::SplitMix64;

    fn random_shape(rng: &mut SplitMix64, layout: &SectionLayout) -> Shape {
        Shape::from_fn(|i, _| match i {
            0 => rng.uniform(0.0, 1.5),
            i if i < layout.dof() => rng.uniform(-3.0, 3.0),
            _ => 0.0,
        })
    }

    fn layouts() -> [SectionLayout; 4] {
        [
            SectionLayout::SINGLE,
            SectionLayout::new(&[0.4]).unwrap(),
            SectionLayout::new(&[0.3, 0.5]).unwrap(),
            SectionLayout::new(&[0.2, 0.3, 0.25]).unwrap(),
        ]
    }

    #[test]
    fn placed_sections_are_the_kinematics_of_sections_rs() {
        let mut rng = SplitMix64::new(3);
        for layout in layouts() {
            for _ in 0..50 {
                let q = random_shape(&mut rng, &layout);
                let body = Body::new(&layout, &q);
                assert!((body.tip() - sections::shape_tip(&layout, &q)).norm() < 1e-12);
                for i in 0..layout.sections() {
                    let p = &body.sections[i];
                    for sigma in [0.0, 0.3, 1.0] {
                        let mine = p.org + p.rot * kinematics::body_point(&p.local, sigma);
                        let theirs = sections::shape_body_point(&layout, &q, i, sigma);
                        assert!((mine - theirs).norm() < 1e-12);
                    }
                }
            }
        }
    }

    #[test]
    fn clearance_is_the_exact_minimum_below_the_grid_measure() {
        let mut rng = SplitMix64::new(4);
        for layout in layouts() {
            for _ in 0..50 {
                let q = random_shape(&mut rng, &layout);
                let obstacles: Vec<Obstacle> = (0..4)
                    .map(|_| Obstacle {
                        center: (rng.direction() * rng.uniform(0.0, 1.5)).into(),
                        radius: rng.uniform(0.02, 0.2),
                    })
                    .collect();
                let world = World {
                    layout,
                    obstacles: &obstacles,
                    body_radius: 0.03,
                    tip_radius: 0.05,
                    p_min: [f64::NEG_INFINITY; 3],
                    p_max: [f64::INFINITY; 3],
                };
                let (exact, _) = world.clearance(&q);
                let grid =
                    sections::shape_body_clearance(&layout, &q, &obstacles, 0.03, 0.05).unwrap();
                assert!(exact <= grid + 1e-12, "{exact} > {grid}");
                // The grid's spacing is ≤ ℓ/256 per section: it overshoots by less.
                assert!(grid - exact <= 2.0 / 256.0, "{exact} vs {grid}");
                let direct = obstacles
                    .iter()
                    .map(|o| {
                        let c = sections::shape_closest_body_point(&layout, &q, &o.center_vector());
                        (c.distance - o.radius - 0.03)
                            .min(o.clearance(&sections::shape_tip(&layout, &q), 0.05))
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!((exact - direct).abs() < 1e-9, "{exact} vs {direct}");
            }
        }
    }

    #[test]
    fn no_body_point_moves_faster_than_the_speed_bound() {
        let mut rng = SplitMix64::new(5);
        for layout in layouts() {
            for _ in 0..200 {
                let a = random_shape(&mut rng, &layout);
                let mut b = random_shape(&mut rng, &layout);
                b[0] = a[0] + rng.uniform(0.0, 0.5);
                let seg = Segment { a: &a, b: &b };
                let m = seg.speed_bound(&layout);
                let h = 1e-4;
                for k in 0..20 {
                    let l = rng.uniform(0.0, 1.0 - h);
                    let (qa, qb) = (seg.at(l), seg.at(l + h));
                    for i in 0..layout.sections() {
                        for sigma in [0.0, 0.25, 0.5, 0.75, 1.0] {
                            let d = (sections::shape_body_point(&layout, &qb, i, sigma)
                                - sections::shape_body_point(&layout, &qa, i, sigma))
                            .norm();
                            assert!(d <= m * h * (1.0 + 1e-6) + 1e-12, "{k}: {d} > {}", m * h);
                        }
                    }
                }
            }
        }
    }
}
