//! The direct moves from the start to a goal candidate besides the
//! straight segment, and the tip cost that chooses between them.

use sprout_common::sections::{self, Shape};

use super::{Query, Workspace};
use crate::PlanStats;
use crate::plan::segment_duration;

/// The path from `a` to `c` on which every coordinate moves at its own
/// rate bound until it arrives (corners where each one stops), into
/// `work.path` when every piece is clear. It takes as long as the straight
/// segment (the slowest coordinate's time) but bends first: the tip heads
/// for the goal from the start, as the NMPC alone would, instead of
/// sharing the slowest coordinate's pace.
pub(super) fn each_at_its_rate(
    q: &Query,
    a: &Shape,
    c: &Shape,
    work: &mut Workspace,
    stats: &mut PlanStats,
) -> bool {
    let d = c - a;
    let time = |i: usize| {
        let per = if d[i] > 0.0 {
            q.per_up[i]
        } else {
            q.per_down[i]
        };
        d[i].abs() * per
    };
    let mut stops = [0.0; sections::MAX_DOF];
    let mut n = 0;
    for i in 0..q.dof {
        let t = time(i);
        if t > 0.0 && !stops[..n].contains(&t) {
            stops[n] = t;
            n += 1;
        }
    }
    if n < 2 {
        return false; // one piece: the straight segment itself
    }
    stops[..n].sort_by(f64::total_cmp);
    work.path.clear();
    work.path.push(*a);
    for &t in &stops[..n] {
        let corner = Shape::from_fn(|i, _| {
            let ti = time(i);
            if ti <= t {
                c[i]
            } else {
                a[i] + d[i] * (t / ti)
            }
        });
        let from = *work.path.last().unwrap_or(a);
        let cert = q.checker.certify(&from, &corner);
        stats.evaluations += cert.evaluations;
        if !cert.clear {
            return false;
        }
        work.path.push(corner);
    }
    true
}

/// `∫ ‖tip − goal‖² dt` along `path` timed by the rate bounds (sampled
/// every [`TIP_COST_STEP`]): what the closed loop's cost charges a robot
/// that follows it.
pub(super) fn tip_cost(q: &Query, path: &[Shape]) -> f64 {
    let p = q.problem;
    let mut j = 0.0;
    for w in path.windows(2) {
        let t = segment_duration(&p.layout, &p.bounds, &w[0], &w[1]);
        let n = (t / TIP_COST_STEP).ceil().max(1.0) as usize;
        for k in 0..n {
            let l = (k as f64 + 0.5) / n as f64;
            let tip = sections::shape_tip(&p.layout, &(w[0] + (w[1] - w[0]) * l));
            j += (tip - p.goal).norm_squared() * t / n as f64;
        }
    }
    j
}

/// Sampling interval of [`tip_cost`] (s).
const TIP_COST_STEP: f64 = 0.05;
