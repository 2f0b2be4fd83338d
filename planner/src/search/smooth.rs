//! Shortcut smoothing of a found path: fewer knots, less time.

use sprout_common::rng::SplitMix64;
use sprout_common::sections::Shape;

use super::{Query, Workspace};
use crate::PlanStats;

/// Shorten `work.path`: drop each knot whose neighbours see each other,
/// join random points of two different segments where clear and faster by
/// [`MIN_SAVING`], then drop knots once more.
pub(super) fn shortcut(
    q: &Query,
    rng: &mut SplitMix64,
    work: &mut Workspace,
    stats: &mut PlanStats,
) {
    let path = &mut work.path;
    drop_knots(q, path, stats);
    for _ in 0..q.settings.shortcuts {
        if path.len() < 3 || q.out_of_time() {
            break;
        }
        let edges = path.len() - 1;
        let a = (rng.next_u64() % edges as u64) as usize;
        let c = (rng.next_u64() % edges as u64) as usize;
        let (a, c) = (a.min(c), a.max(c));
        let (fa, fc) = (rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0));
        if a == c {
            continue;
        }
        let on = |k: usize, f: f64| {
            let mut x = path[k] + (path[k + 1] - path[k]) * f;
            x[0] = x[0].clamp(path[k][0], path[k + 1][0]);
            x
        };
        let (pa, pc) = (on(a, fa), on(c, fc));
        let time = |x: &Shape, y: &Shape| {
            crate::segment_duration(&q.problem.layout, &q.problem.bounds, x, y)
        };
        let along = time(&pa, &path[a + 1])
            + (a + 1..c)
                .map(|k| time(&path[k], &path[k + 1]))
                .sum::<f64>()
            + time(&path[c], &pc);
        if time(&pa, &pc) > along - MIN_SAVING {
            continue;
        }
        let cert = q.checker.certify(&pa, &pc);
        stats.evaluations += cert.evaluations;
        if cert.clear {
            path.splice(a + 1..=c, [pa, pc]);
        }
    }
    drop_knots(q, path, stats);
}

/// Least time (s) a shortcut must save to be taken: smaller ones only
/// add knots.
const MIN_SAVING: f64 = 0.05;

/// Remove every knot whose neighbours are joined by a clear segment.
fn drop_knots(q: &Query, path: &mut Vec<Shape>, stats: &mut PlanStats) {
    let mut i = 1;
    while i + 1 < path.len() {
        if q.out_of_time() {
            return;
        }
        let cert = q.checker.certify(&path[i - 1], &path[i + 1]);
        stats.evaluations += cert.evaluations;
        if cert.clear {
            path.remove(i);
        } else {
            i += 1;
        }
    }
}
