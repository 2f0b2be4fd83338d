//! Escape from poor local minima: a step's SQP solved from more than the
//! shifted warm start, the best converged plan kept.
//!
//! The OCP is nonconvex where obstacles or the φ bound are in play, and
//! the shifted warm start keeps the basin the last plan was in: a plan
//! whose last stages stopped growing in front of an obstacle stays in the
//! "stop growing, keep bending" basin, a plan with φ on its ±π bound keeps
//! it there. So such a step is also solved from
//! - **the bound-pushed start**: the shifted plan with every input and
//!   configuration moved off its bounds by [`BOUND_PUSH`] of the range
//!   (what an interior-point NLP solver does with its initial point);
//! - **the same-body mirror**: every section's `(θ, φ)` → `(−θ, φ ∓ π)`
//!   describes the same body, so the mirrored plan is an equally good start
//!   in the other chart of the parametrisation; it is reached from q̂ within
//!   the input bounds (each stage moves toward the mirrored stage as far as
//!   the rate limits allow);
//! - **straight growth**: the bending held at q̂, s growing at half its
//!   largest rate ("keep growing" when the plan stopped).
//!
//! Every start is solved from scratch (no multipliers); a converged plan
//! replaces the incumbent only when its NLP objective is lower by more than
//! [`SWITCH_MARGIN`] (relative), so the choice is deterministic and does not
//! flip between two equally good plans. The starts run while the step's
//! time budget lasts; the shifted start always runs first.
//!
//! RTI does one QP per sample, so it compares starts by what one QP makes
//! of each: in the preparation phase (before the sampling instant, for the
//! predicted state) each applicable start is linearised and its QP solved,
//! and the start whose full QP step has the least constraint violation,
//! then the lowest NLP objective (by [`SWITCH_MARGIN`]), is the one the
//! feedback phase solves from; its QP is built again for it.

use std::time::Instant;

use sprout_common::ShapeBounds;
use sprout_common::scenario::MultiStart;
use sprout_common::sections::SectionLayout;

use super::NmpcCore;
use super::prediction::Q;
use super::step::SqpRun;
use crate::StepStatus;

/// Share of a bound's range a pushed start keeps from it.
pub const BOUND_PUSH: f64 = 0.01;
/// Relative objective decrease a start needs to replace the incumbent.
pub const SWITCH_MARGIN: f64 = 1e-6;
/// SQP iterations an extra start may take to converge.
pub const EXTRA_START_ITERATIONS: usize = 10;
/// Total constraint violation (m, rad) below which RTI counts a start's
/// QP step as feasible when it compares starts.
const RTI_FEASIBLE: f64 = 1e-6;
/// Distance (in units of the bound's range) within which an entry counts
/// as on its bound.
const ON_BOUND: f64 = 1e-9;

/// The starts tried after the shifted warm start, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartKind {
    /// The shifted plan pushed off its bounds.
    BoundPushed,
    /// The same-body mirror of the shifted plan, reached within the rates.
    Mirrored,
    /// Bending held, s growing at half its largest rate.
    StraightGrowth,
}

impl StartKind {
    /// Every extra start, in the order they are tried.
    pub const EACH: [StartKind; 3] = [
        StartKind::BoundPushed,
        StartKind::Mirrored,
        StartKind::StraightGrowth,
    ];
}

/// The multi-start's workspace, sized once.
pub(super) struct Starts {
    /// The step's shifted warm start (before the first SQP iteration).
    shifted: Vec<f64>,
    /// The best plan so far and its multipliers.
    best_x: Vec<f64>,
    best_z: Vec<f64>,
    /// An obstacle can matter this step (set with the QP shape).
    pub obstacles_near: bool,
    /// An extra start is being solved: it gets [`EXTRA_START_ITERATIONS`]
    /// SQP iterations and no Clarabel fallback (a QP the banded solver
    /// does not solve ends the start, which is only a candidate).
    pub trying: bool,
    /// The NLP objective of the shifted start's plan and of the plan kept,
    /// in the last step that tried other starts (NaN before; infinite
    /// when unconverged).
    pub objectives: (f64, f64),
}

impl Starts {
    pub fn new(n: usize, max_rows: usize) -> Self {
        Self {
            shifted: vec![0.0; n],
            best_x: vec![0.0; n],
            best_z: Vec::with_capacity(max_rows),
            obstacles_near: false,
            trying: false,
            objectives: (f64::NAN, f64::NAN),
        }
    }
}

/// `lo..hi` narrowed by `push` of its width on both sides (unchanged when
/// a side is infinite or the range is empty).
fn pushed(lo: f64, hi: f64, push: f64) -> (f64, f64) {
    let w = hi - lo;
    if w.is_finite() && w > 0.0 {
        (lo + push * w, hi - push * w)
    } else {
        (lo, hi)
    }
}

/// Write into `out` the plan that starts at `q_hat` and moves each stage
/// toward `target(k, i)` (stage k + 1, entry i) as far as the input bounds
/// allow, every entry clamped into the configuration bounds; `push`
/// narrows every bound by that share of its range.
fn rate_limited_path<const NQ: usize>(
    q_hat: &Q<NQ>,
    bounds: &ShapeBounds,
    ts: f64,
    push: f64,
    target: impl Fn(usize, usize) -> f64,
    out: &mut [f64],
) {
    let nh = out.len() / NQ;
    let mut prev = *q_hat;
    for k in 0..nh {
        for i in 0..NQ {
            let (ulo, uhi) = pushed(bounds.u_min[i], bounds.u_max[i], push);
            let (qlo, qhi) = pushed(bounds.q_min[i], bounds.q_max[i], push);
            let step = (target(k, i) - prev[i]).clamp(ulo * ts, uhi * ts);
            let v = (prev[i] + step).clamp(qlo, qhi);
            out[NQ * k + i] = v;
            prev[i] = v;
        }
    }
}

/// The bound-pushed copy of `plan` (stages 1..N after `q_hat`): it follows
/// the plan with every input and configuration [`BOUND_PUSH`] inside its
/// bounds.
pub fn bound_pushed<const NQ: usize>(
    plan: &[f64],
    q_hat: &Q<NQ>,
    bounds: &ShapeBounds,
    ts: f64,
    out: &mut [f64],
) {
    rate_limited_path::<NQ>(q_hat, bounds, ts, BOUND_PUSH, |k, i| plan[NQ * k + i], out);
}

/// Entry `i` of the same-body mirror: s kept, `θ → −θ`, `φ → φ ∓ π` (kept
/// in `[−π, π]`).
fn mirror_entry(i: usize, v: f64) -> f64 {
    use std::f64::consts::PI;
    match i {
        0 => v,
        i if i % 2 == 1 => -v,
        _ if v > 0.0 => v - PI,
        _ => v + PI,
    }
}

/// `q` with every section's `(θ, φ)` replaced by `(−θ, φ ∓ π)`: the same
/// body in the other chart of the constant-curvature parametrisation.
#[cfg(test)]
pub(super) fn mirror(q: &mut [f64]) {
    for (i, v) in q.iter_mut().enumerate() {
        *v = mirror_entry(i, *v);
    }
}

/// The start heading from `q_hat` to the same-body mirror of `plan`.
pub fn mirrored<const NQ: usize>(
    plan: &[f64],
    q_hat: &Q<NQ>,
    bounds: &ShapeBounds,
    ts: f64,
    out: &mut [f64],
) {
    rate_limited_path::<NQ>(
        q_hat,
        bounds,
        ts,
        0.0,
        |k, i| mirror_entry(i, plan[NQ * k + i]),
        out,
    );
}

/// Bending held at `q_hat`, s growing at half its largest rate.
pub fn straight_growth<const NQ: usize>(
    q_hat: &Q<NQ>,
    bounds: &ShapeBounds,
    ts: f64,
    out: &mut [f64],
) {
    let rate = if bounds.u_max[0].is_finite() {
        0.5 * bounds.u_max[0]
    } else {
        0.0
    };
    rate_limited_path::<NQ>(
        q_hat,
        bounds,
        ts,
        0.0,
        |k, i| {
            if i == 0 {
                q_hat[0] + rate * ts * (k + 1) as f64
            } else {
                q_hat[i]
            }
        },
        out,
    );
}

/// Whether entry `i` of some stage of `plan` sits on a bound.
fn on_bound<const NQ: usize>(plan: &[f64], bounds: &ShapeBounds, i: usize) -> bool {
    let tol = ON_BOUND * (1.0 + (bounds.q_max[i] - bounds.q_min[i]).abs().min(1e3));
    plan.chunks_exact(NQ)
        .any(|q| q[i] <= bounds.q_min[i] + tol || q[i] >= bounds.q_max[i] - tol)
}

/// Whether some section's φ sits on a bound at some stage of `plan`.
pub(super) fn phi_on_bound<const NQ: usize>(plan: &[f64], bounds: &ShapeBounds) -> bool {
    (0..(NQ - 1) / 2).any(|sec| on_bound::<NQ>(plan, bounds, SectionLayout::phi_index(sec)))
}

/// Whether some section's θ or φ sits on a bound at some stage of `plan`.
fn angle_on_bound<const NQ: usize>(plan: &[f64], bounds: &ShapeBounds) -> bool {
    phi_on_bound::<NQ>(plan, bounds)
        || (0..(NQ - 1) / 2)
            .any(|sec| on_bound::<NQ>(plan, bounds, SectionLayout::theta_index(sec)))
}

/// Whether `plan` (after `q_hat`) holds ṡ on its lower bound at some stage.
fn stops_growing<const NQ: usize>(
    plan: &[f64],
    q_hat: &Q<NQ>,
    bounds: &ShapeBounds,
    ts: f64,
) -> bool {
    let lo = bounds.u_min[0] * ts;
    let tol = ON_BOUND * (1.0 + lo.abs() + bounds.u_max[0].abs().min(1e3) * ts);
    let mut before = q_hat[0];
    plan.chunks_exact(NQ).any(|q| {
        let stopped = q[0] - before <= lo + tol;
        before = q[0];
        stopped
    })
}

impl<const NQ: usize> NmpcCore<NQ> {
    /// Keep the step's shifted warm start for the other starts.
    pub(super) fn remember_shifted_start(&mut self) {
        self.starts.shifted.copy_from_slice(&self.iterate.x);
    }

    /// The NLP objective at the iterate (tips evaluated here).
    fn objective(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> f64 {
        self.pred.eval(&self.iterate.x, q_hat, false);
        self.cost
            .value(&self.iterate.x, q_hat, u_prev, &self.pred.tip)
    }

    /// Whether `kind` can lead elsewhere than the shifted start, judged on
    /// the shifted start and the plan it converged to (in the iterate);
    /// with `multi_start = true` every start is tried.
    fn applies(&self, kind: StartKind, q_hat: &Q<NQ>) -> bool {
        if self.cfg.multi_start == MultiStart::On {
            return true;
        }
        let b = &self.cfg.bounds;
        let plans = [&self.starts.shifted[..], &self.iterate.x[..]];
        match kind {
            // The "stop growing" basin: in front of an obstacle a plan that
            // stops growing stays stopped from the shifted start.
            StartKind::BoundPushed | StartKind::StraightGrowth => {
                self.starts.obstacles_near
                    && plans
                        .iter()
                        .any(|p| stops_growing::<NQ>(p, q_hat, b, self.cfg.ts))
            }
            // The mirrored chart describes the same bodies; it can hold a
            // better plan only where a bound of this chart (θ or φ) limits
            // the plan. Without obstacles the gain is small (a helix with
            // φ on ±π: 0.04 % of the cost) against several times the
            // iterations, so "auto" asks for an obstacle too.
            StartKind::Mirrored => {
                self.starts.obstacles_near && plans.iter().any(|p| angle_on_bound::<NQ>(p, b))
            }
        }
    }

    /// Load `kind`'s start into the iterate; false when it is the shifted
    /// start itself (nothing new to try).
    fn load_start(&mut self, kind: StartKind, q_hat: &Q<NQ>) -> bool {
        let (b, ts) = (&self.cfg.bounds, self.cfg.ts);
        let plan = &self.starts.shifted;
        let x = &mut self.iterate.x;
        match kind {
            StartKind::BoundPushed => bound_pushed::<NQ>(plan, q_hat, b, ts, x),
            StartKind::Mirrored => mirrored::<NQ>(plan, q_hat, b, ts, x),
            StartKind::StraightGrowth => straight_growth::<NQ>(q_hat, b, ts, x),
        }
        x.iter()
            .zip(plan)
            .any(|(a, b)| (a - b).abs() > 1e-12 * (1.0 + b.abs()))
    }

    /// `solve` run from `kind`'s start, cold (no multipliers, a fresh merit
    /// penalty), linearised at q̂ and marked as a candidate (no Clarabel
    /// fallback); None when the start is the shifted one itself.
    fn solve_from_start<T>(
        &mut self,
        kind: StartKind,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        solve: impl FnOnce(&mut Self) -> T,
    ) -> Option<T> {
        if !self.load_start(kind, q_hat) {
            return None;
        }
        self.qp.z.fill(0.0);
        self.iterate.merit_penalty = 0.0;
        self.linearise(q_hat, u_prev);
        self.starts.trying = true;
        let out = solve(self);
        self.starts.trying = false;
        Some(out)
    }

    /// After the shifted start's SQP (`primary`, multi-start not off): the
    /// other starts while the time budget lasts, the best converged plan
    /// left in the iterate.
    /// The returned run is the kept plan's, with every start's iterations.
    pub(super) fn try_other_starts(
        &mut self,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        primary: SqpRun,
        start: Instant,
    ) -> SqpRun {
        let applies = StartKind::EACH.map(|kind| self.applies(kind, q_hat));
        if primary.failed || !applies.contains(&true) {
            return primary;
        }
        let converged = |r: &SqpRun| r.status == StepStatus::Converged && !r.failed;
        let mut best = primary;
        let mut best_f = if converged(&best) {
            self.objective(q_hat, u_prev)
        } else {
            f64::INFINITY
        };
        let primary_f = best_f;
        let mut best_by = self.qp.solved_by;
        self.starts.best_x.copy_from_slice(&self.iterate.x);
        self.starts.best_z.clear();
        self.starts.best_z.extend_from_slice(&self.qp.z);
        let (mut qp_its, mut sqp_its) = (best.qp_iterations, best.sqp_iterations);
        let mut last_is_best = true;
        let mut switched = false;
        for (kind, applies) in StartKind::EACH.into_iter().zip(applies) {
            let budget = self.cfg.time_budget;
            if budget > 0.0 && start.elapsed().as_secs_f64() > 0.5 * budget {
                break;
            }
            if !applies {
                continue;
            }
            let Some(run) =
                self.solve_from_start(kind, q_hat, u_prev, |c| c.iterate_sqp(q_hat, u_prev, start))
            else {
                continue;
            };
            qp_its += run.qp_iterations;
            sqp_its += run.sqp_iterations;
            let finite = self.iterate.x.iter().all(|v| v.is_finite());
            let f = if converged(&run) && finite {
                self.objective(q_hat, u_prev)
            } else {
                f64::INFINITY
            };
            if self.trace {
                eprintln!(
                    "start {kind:?}: {:?} objective {f:.9e} (best {best_f:.9e})",
                    run.status
                );
            }
            last_is_best = f < best_f - SWITCH_MARGIN * (1.0 + best_f.abs());
            if last_is_best {
                best = run;
                best_f = f;
                best_by = self.qp.solved_by;
                switched = true;
                self.starts.best_x.copy_from_slice(&self.iterate.x);
                self.starts.best_z.clear();
                self.starts.best_z.extend_from_slice(&self.qp.z);
            }
        }
        if !last_is_best {
            self.iterate.x.copy_from_slice(&self.starts.best_x);
            self.qp.z.copy_from_slice(&self.starts.best_z);
            self.pred.eval(&self.iterate.x, q_hat, true);
            // The QP solvers hold the last start's solution, not the plan's.
            best.plan_in_solver = false;
        }
        self.qp.solved_by = best_by;
        self.starts.objectives = (primary_f, best_f);
        best.qp_iterations = qp_its;
        best.sqp_iterations = sqp_its;
        best.switched_basin = switched;
        best
    }
}

/// What one QP makes of an RTI start: the total violation and the NLP
/// objective of its full step.
#[derive(Debug, Clone, Copy)]
struct OneQp {
    violation: f64,
    objective: f64,
}

impl OneQp {
    /// Better than `other`: feasible where it is not, less violation where
    /// neither is, else a lower objective by [`SWITCH_MARGIN`].
    fn beats(&self, other: &OneQp) -> bool {
        let (mine, theirs) = (
            self.violation <= RTI_FEASIBLE,
            other.violation <= RTI_FEASIBLE,
        );
        match (mine, theirs) {
            (true, false) => true,
            (false, true) => false,
            (false, false) => self.violation < other.violation,
            (true, true) => {
                self.objective < other.objective - SWITCH_MARGIN * (1.0 + other.objective.abs())
            }
        }
    }
}

impl<const NQ: usize> NmpcCore<NQ> {
    /// The full step of the QP just solved, judged as [`OneQp`] (the
    /// iterate itself is not moved).
    fn one_qp(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> OneQp {
        self.iterate.x_trial.copy_from_slice(self.qp.sol_x());
        let objective = self.trial_values(q_hat, u_prev);
        let violation: f64 = self.qp.work_m.iter().map(|v| v.max(0.0)).sum();
        let finite = objective.is_finite() && violation.is_finite();
        OneQp {
            violation: if finite { violation } else { f64::INFINITY },
            objective: if finite { objective } else { f64::INFINITY },
        }
    }

    /// The extra starts RTI tries at `q_hat` from the shifted plan in the
    /// iterate (remembered for them), or None when multi-start is off or
    /// none applies.
    pub(super) fn rti_starts(&mut self, q_hat: &Q<NQ>) -> Option<[bool; 3]> {
        if self.cfg.multi_start == MultiStart::Off {
            return None;
        }
        self.remember_shifted_start();
        let applies = StartKind::EACH.map(|kind| self.applies(kind, q_hat));
        applies.contains(&true).then_some(applies)
    }

    /// RTI with multi-start: the shifted start's QP has just been built
    /// and solved successfully for `q_hat`, `u_prev` ([`Self::rti_starts`]
    /// said which starts apply). Tries each with one QP, leaves the winner
    /// in the iterate with its QP built and solved, and returns whether it
    /// is another start than the shifted one and whether the winner's QP
    /// solved.
    pub(super) fn choose_rti_start(
        &mut self,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        applies: [bool; 3],
    ) -> (bool, bool) {
        let shifted = self.one_qp(q_hat, u_prev);
        // The shifted start's multipliers (the last plan's, shifted).
        self.starts.best_z.clear();
        self.starts.best_z.extend_from_slice(&self.qp.z);
        let mut best = (shifted, None);
        for (kind, applies) in StartKind::EACH.into_iter().zip(applies) {
            if !applies {
                continue;
            }
            if !self
                .solve_from_start(kind, q_hat, u_prev, Self::solve_qp)
                .is_some_and(|out| out.ok)
            {
                continue;
            }
            let candidate = self.one_qp(q_hat, u_prev);
            if self.trace {
                eprintln!("rti start {kind:?}: {candidate:?} (best {:?})", best.0);
            }
            if candidate.beats(&best.0) {
                best = (candidate, Some(kind));
            }
        }
        // Objectives compare only between feasible steps; a choice made on
        // the violation records none.
        let feasible = |s: &OneQp| s.violation <= RTI_FEASIBLE;
        self.starts.objectives = if feasible(&shifted) && feasible(&best.0) {
            (shifted.objective, best.0.objective)
        } else {
            (f64::NAN, f64::NAN)
        };
        match best.1 {
            Some(kind) => {
                self.load_start(kind, q_hat);
                self.qp.z.fill(0.0);
            }
            None => {
                self.iterate.x.copy_from_slice(&self.starts.shifted);
                self.qp.z.copy_from_slice(&self.starts.best_z);
            }
        }
        self.iterate.merit_penalty = 0.0;
        self.linearise(q_hat, u_prev);
        let out = self.solve_qp();
        (best.1.is_some(), out.ok)
    }
}
