//! The body's nearest point to a point and its dense clearance to
//! obstacles (docs/model.md §6 for every section).

use nalgebra::{SVector, Vector3};

use super::frames::{Frames, section_q};
use super::{MAX_SECTIONS, SectionLayout, Shape, shape_head3};
use crate::kinematics;
use crate::types::Obstacle;

/// The point of the whole body centreline (every section) nearest to a
/// point `c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionClosest {
    /// Section (0-based) of the nearest point.
    pub section: usize,
    /// Arc parameter within that section, σ* ∈ [0, 1].
    pub sigma: f64,
    /// The nearest point (world frame).
    pub point: Vector3<f64>,
    /// `‖point − c‖`.
    pub distance: f64,
    /// `∂²/∂σ² ‖b(σ) − c‖` at σ* when σ* is interior to its section (as in
    /// [`kinematics::BodyClosest`]), else 0.
    pub d2_sigma: f64,
}

/// Exact nearest point of the body centreline to `c`: each section's own
/// [`kinematics::closest_body_point`] in that section's base frame, the
/// smallest distance wins (ties: the more proximal section).
pub fn closest_body_point<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    c: &Vector3<f64>,
) -> SectionClosest {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let b = kinematics::closest_body_point(&Vector3::new(q[0], q[1], q[2]), c);
        return SectionClosest {
            section: 0,
            sigma: b.sigma,
            point: b.point,
            distance: b.distance,
            d2_sigma: b.d2_sigma,
        };
    }
    let n = layout.sections();
    let fr = Frames::new(layout, q, n - 1);
    let mut best: Option<SectionClosest> = None;
    for i in 0..n {
        let c_local = fr.rot[i].transpose() * (c - fr.org[i]);
        let b = kinematics::closest_body_point(&section_q(layout, q, i), &c_local);
        let point = fr.org[i] + fr.rot[i] * b.point;
        let cand = SectionClosest {
            section: i,
            sigma: b.sigma,
            point,
            distance: (point - c).norm(),
            // invariant under the section's rigid placement
            d2_sigma: b.d2_sigma,
        };
        if best.is_none_or(|bst| cand.distance < bst.distance) {
            best = Some(cand);
        }
    }
    best.expect("at least one section")
}

/// [`closest_body_point`] of a [`Shape`].
pub fn shape_closest_body_point(
    layout: &SectionLayout,
    q: &Shape,
    c: &Vector3<f64>,
) -> SectionClosest {
    dispatch!(layout, q, |v| closest_body_point(layout, v, c))
}

/// Smallest dense body clearance (docs/model.md §6, the measure of
/// [`crate::types::body_clearance`]) of every section over `obstacles`
/// (m; < 0 inside): for each obstacle, `‖b(σ) − c‖ − (r + r_body)` at
/// σ = i/[`crate::types::BODY_CLEARANCE_INTERVALS`] (i = 0..=256) of every
/// section, and the tip's `‖p − c‖ − (r + r_tip)`. `None` without
/// obstacles. For one section exactly [`crate::types::body_clearance`].
pub fn shape_body_clearance(
    layout: &SectionLayout,
    q: &Shape,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    if layout.sections() == 1 {
        return crate::types::body_clearance(&shape_head3(q), obstacles, body_radius, tip_radius);
    }
    if obstacles.is_empty() {
        return None;
    }
    dispatch!(layout, q, |v| {
        let n = layout.sections();
        let fr = Frames::new(layout, v, n - 1);
        let sections: [Vector3<f64>; MAX_SECTIONS] = std::array::from_fn(|i| {
            if i < n {
                section_q(layout, v, i)
            } else {
                Vector3::zeros()
            }
        });
        let tip = fr.org[n - 1] + fr.rot[n - 1] * kinematics::forward(&sections[n - 1]);
        let steps = crate::types::BODY_CLEARANCE_INTERVALS;
        obstacles
            .iter()
            .map(|o| {
                let c = o.center_vector();
                let mut worst = o.clearance(&tip, tip_radius);
                for (i, qi) in sections.iter().enumerate().take(n) {
                    for m in 0..=steps {
                        let sigma = m as f64 / steps as f64;
                        let b = fr.org[i] + fr.rot[i] * kinematics::body_point(qi, sigma);
                        worst = worst.min((b - c).norm() - o.radius - body_radius);
                    }
                }
                worst
            })
            .reduce(f64::min)
    })
}
