//! The SQP driver: warm start, the real-time split into preparation and
//! feedback, the line search on the ℓ1 merit function, the NLP's KKT
//! residual and one controller step.

use std::time::Instant;

use sprout_common::ReferencePoint;
use sprout_common::scenario::{PredictionModel, SolveMode};
use sprout_common::sections::{self, Shape};

use super::NmpcCore;
use super::QpSolver;
use super::constraints::{reach_threshold, required_groups};
use super::prediction::{Q, q_at};
use super::qp::QpOutcome;
use crate::num::nan_max;
use crate::{StepReport, StepStatus};

/// The SQP iterate: the plan `x = [q_1, …, q_N]` and its line-search trial.
pub(super) struct Iterate {
    pub x: Vec<f64>,
    pub x_trial: Vec<f64>,
    /// `x` is a plan from an earlier step (else the next step starts cold).
    pub has_plan: bool,
    /// ℓ1 merit penalty of the current step (non-decreasing within it).
    pub merit_penalty: f64,
}

impl Iterate {
    pub fn new(n: usize) -> Self {
        Self {
            x: vec![0.0; n],
            x_trial: vec![0.0; n],
            has_plan: false,
            merit_penalty: 0.0,
        }
    }
}

/// An RTI preparation waiting for its feedback phase.
#[derive(Debug, Clone, Copy)]
pub(super) struct Prepared<const NQ: usize> {
    /// The QP shape (obstacle-slot level, row groups) chosen for `q_pred`.
    key: (usize, u8),
    fallback: Option<Q<NQ>>,
}

/// `v`'s NQ entries as a [`Shape`] (zero past them).
pub(super) fn to_shape<const NQ: usize>(v: &Q<NQ>) -> Shape {
    let mut out = Shape::zeros();
    out.fixed_rows_mut::<NQ>(0).copy_from(v);
    out
}

/// `u` saturated to the input bounds as a [`Shape`], zero past NQ
/// whatever the bounds say there.
fn saturate<const NQ: usize>(bounds: &sprout_common::ShapeBounds, u: &Q<NQ>) -> Shape {
    let mut out = bounds.saturate_input(&to_shape(u));
    out.as_mut_slice()[NQ..].fill(0.0);
    out
}

impl<const NQ: usize> NmpcCore<NQ> {
    /// RTI preparation before the sampling instant (see
    /// [`crate::GrowthController::prepare`]): row groups and obstacle slots
    /// for `q_pred`, warm start, linearisation and QP build. Only in RTI
    /// mode with a plan. The step keeps it when the measured q̂ selects the
    /// same QP shape (the selection is exact, not widened) and the window
    /// is the same; q̂ and u₋₁ then enter by the exact feedback update.
    pub fn prepare_rti(&mut self, q_pred: &Q<NQ>, u_pred: &Q<NQ>, window: &[ReferencePoint]) {
        self.prepared = None;
        let finite = q_pred.iter().chain(u_pred.iter()).all(|v| v.is_finite());
        if self.cfg.mode != SolveMode::Rti
            || !self.iterate.has_plan
            || self.base_blocked
            || !finite
            || window.len() != self.prepared_window.len()
        {
            return;
        }
        let fallback = self.fallback_input(q_pred);
        self.iterate.merit_penalty = 0.0;
        let key = self.shape_for(q_pred);
        self.spare.swap_in(&mut self.qp, key);
        if self.fill_slots() {
            self.qp.z.fill(0.0);
        }
        self.prepare(window, q_pred, u_pred);
        self.prepared_window.copy_from_slice(window);
        self.prepared = Some(Prepared { key, fallback });
        // Solve the prepared QP once for the predicted state: the feedback
        // QP differs from it only in b and c (q̂ and u₋₁ enter linearly), so
        // its solution is the feedback solve's warm start (kept in the
        // banded solver; a warm start that stalls is retried wider, then cold), and the
        // QP's data, the band and the code are in cache. The iterate is
        // untouched.
        self.deadline.store(0, std::sync::atomic::Ordering::Relaxed);
        let out = self.solve_qp();
        if out.ok && self.qp.solved_by == QpSolver::Banded {
            self.qp.banded.keep_warm_start(&self.iterate.x);
        }
    }

    /// The QP shape for q̂: the row groups and obstacles that can matter.
    fn shape_for(&mut self, q_hat: &Q<NQ>) -> (usize, u8) {
        let mask = required_groups(&self.cfg, self.spare.nonempty, q_hat);
        let relevant = self.select_obstacles(q_hat);
        self.spare.pick(relevant, mask)
    }

    /// The previous plan's next input (the fallback candidate), if any.
    fn fallback_input(&self, q_hat: &Q<NQ>) -> Option<Q<NQ>> {
        if self.iterate.has_plan && self.cfg.horizon >= 2 {
            let q1 = q_at(&self.iterate.x, q_hat, 1);
            let q2 = q_at(&self.iterate.x, q_hat, 2);
            Some((q2 - q1) / self.cfg.ts)
        } else {
            None
        }
    }

    /// Preparation phase: warm start, linearise and build the QP, using the
    /// predicted q̂ and u₋₁ (the feedback phase corrects both).
    pub fn prepare(&mut self, window: &[ReferencePoint], q_pred: &Q<NQ>, u_pred: &Q<NQ>) {
        self.cost.load_window(window);
        self.warm_start(q_pred);
        self.pred.p_hat = sections::tip(&self.cfg.layout, q_pred);
        self.pred.eval(&self.iterate.x, q_pred, true);
        self.build_qp(q_pred, u_pred);
    }

    /// Warm start: the previous plan shifted by one stage, its last input
    /// held for the new last stage, or q̂ held over the horizon.
    pub(super) fn warm_start(&mut self, q_hat: &Q<NQ>) {
        let n = self.n;
        let nh = self.cfg.horizon;
        let x = &mut self.iterate.x;
        if self.iterate.has_plan {
            x.copy_within(NQ..n, 0);
            if nh >= 3 {
                // The new last stage holds the plan's last input instead
                // of stopping: closer to the solution where the reference
                // moves, so the first SQP step is shorter and its quadratic
                // error smaller. Only where every entry stays inside its
                // bounds (1e-9 of rounding put back on the bound); a plan
                // running into a bound stops there as before. (Holding
                // each entry on its own saves more on three-section-tracking,
                // 1.46 against 2.03 SQP iterations per step, but the
                // robustness grid's R = 0.05, seed 2 run then needs 21 at
                // t = 16.9 s, where this rule and the stopping start need
                // exactly the cap of 20: `tests/scenarios.rs`.)
                let b = &self.cfg.bounds;
                let held = Q::<NQ>::from_fn(|i, _| 2.0 * x[n - 2 * NQ + i] - x[n - 3 * NQ + i]);
                let inside =
                    (0..NQ).all(|i| held[i] >= b.q_min[i] - 1e-9 && held[i] <= b.q_max[i] + 1e-9);
                if inside {
                    for i in 0..NQ {
                        x[n - NQ + i] = held[i].clamp(b.q_min[i], b.q_max[i]);
                    }
                }
            }
            // Multipliers move with their stage (last stage keeps its own).
            self.qp.con.shift_stage_rows(nh, &mut self.qp.z);
        } else {
            for k in 0..nh {
                x[NQ * k..NQ * k + NQ].copy_from_slice(q_hat.as_slice());
            }
            self.qp.z.fill(0.0);
        }
    }

    /// Feedback phase: plug in the measured q̂ and u₋₁ (exactly, since they
    /// enter the exact-model QP linearly) and solve one QP. Returns whether
    /// the QP solved and its iteration count.
    fn feedback(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> QpOutcome {
        let (q_old, u_old) = self.built_for;
        if self.cfg.model == PredictionModel::Euler6 && q_old != *q_hat {
            // q̂ enters the Euler tip propagation nonlinearly: relinearise.
            self.pred.p_hat = sections::tip(&self.cfg.layout, q_hat);
            self.pred.eval(&self.iterate.x, q_hat, true);
            self.build_qp(q_hat, u_prev);
        } else if q_old != *q_hat || u_old != *u_prev {
            let c = &mut self.obj.c;
            self.cost.add_input_gradient_affine(&q_old, &u_old, -1.0, c);
            self.cost.add_input_gradient_affine(q_hat, u_prev, 1.0, c);
            self.qp.con.measured_b(self.cfg.ts, q_hat, &mut self.qp.b);
            self.built_for = (*q_hat, *u_prev);
        } else {
            // Nothing moved since the QP was built: a start kept by the RTI
            // preparation solved this very QP and needs no margin (a
            // shifted start is tight already; no start, nothing to do).
            self.qp.banded.tighten_warm_start();
        }
        self.solve_qp()
    }

    /// How many obstacles can matter this step: they are the first ones of
    /// `obstacle_order` (sorted once by `obstacle_key`), found by binary
    /// search — O(log n) per step, no allocation.
    fn select_obstacles(&mut self, q_hat: &Q<NQ>) -> usize {
        let thr = reach_threshold(&self.cfg, q_hat);
        // NaN-safe: `!(k > thr)` keeps everything when thr is NaN.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        self.obstacle_keys.partition_point(|&k| !(k > thr))
    }

    /// Map the active shape's slots to the first obstacles of
    /// `obstacle_order` (the relevant ones, padded with the nearest
    /// obstacles out of reach, whose rows cannot be active). Returns whether the mapping
    /// changed.
    fn fill_slots(&mut self) -> bool {
        let n_slots = self.spare.active_slots();
        let changed =
            self.slot_ids.len() != n_slots || self.slot_ids[..] != self.obstacle_order[..n_slots];
        if changed {
            self.slot_ids.clear();
            self.slot_ids
                .extend_from_slice(&self.obstacle_order[..n_slots]);
            self.slots.clear();
            for &j in &self.slot_ids {
                self.slots.push(self.cfg.obstacles[j]);
            }
        }
        changed
    }

    /// ℓ1 merit `f + μ Σ max(g, 0)`.
    fn merit(&self, f: f64, g: &[f64]) -> f64 {
        f + self.iterate.merit_penalty * g.iter().map(|v| v.max(0.0)).sum::<f64>()
    }

    /// The full step's KKT residual (QP multipliers), with the iterate
    /// left at the full step when it is at most half of `last_kkt`
    /// (returns true), else restored.
    fn full_step_contracts(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>, last_kkt: f64) -> bool {
        let it = &mut self.iterate;
        let sol_x = self.qp.sol_x();
        it.x_trial.copy_from_slice(sol_x);
        std::mem::swap(&mut it.x, &mut it.x_trial);
        self.qp.z_save.copy_from_slice(&self.qp.z);
        self.qp.accept_z();
        self.pred.eval(&self.iterate.x, q_hat, true);
        let kkt = self.kkt_residual(q_hat, u_prev);
        if self.trace {
            eprintln!("   full step kkt {kkt:.3e} vs last {last_kkt:.3e}");
        }
        if kkt <= 0.5 * last_kkt {
            return true;
        }
        let it = &mut self.iterate;
        std::mem::swap(&mut it.x, &mut it.x_trial);
        self.qp.z.copy_from_slice(&self.qp.z_save);
        self.pred.eval(&self.iterate.x, q_hat, true);
        false
    }

    /// Take the QP solution as a step from the current iterate with a
    /// backtracking line search on the ℓ1 merit function.
    ///
    /// Near a solution with active nonlinear rows the ℓ1 merit rejects
    /// full Newton steps (the Maratos effect: the constraints' curvature
    /// adds an O(‖d‖²) violation that outweighs the O(‖d‖²) predicted
    /// decrease), and halving to α ≈ 2⁻¹¹ stalls the SQP at a linear rate
    /// ≈ 1. So a full step the merit rejects is still taken when it halves
    /// the NLP's KKT residual (`last_kkt`, the residual of the previous
    /// iteration; infinite on the first): the local quadratic-convergence
    /// test. Otherwise backtracking continues.
    fn take_step(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>, last_kkt: f64) {
        let n = self.n;
        let zmax = self.qp.sol_z().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let it = &mut self.iterate;
        it.merit_penalty = it.merit_penalty.max(1.5 * zmax + 1e-3);
        // Merit at the current iterate (tips in workspace are at x).
        let x = &self.iterate.x;
        let f0 = self.cost.value(x, q_hat, u_prev, &self.pred.tip);
        let mut g0 = std::mem::take(&mut self.qp.work_m);
        self.qp
            .con
            .values(&self.cfg, &self.slots, x, q_hat, &self.pred.tip, &mut g0);
        let phi0 = self.merit(f0, &g0);
        let viol0: f64 = g0.iter().map(|v| v.max(0.0)).sum();
        self.qp.work_m = g0;
        self.cost
            .gradient(x, q_hat, u_prev, &self.pred, &mut self.work_n);
        let sol_x = self.qp.sol_x();
        let mut dir_deriv = 0.0;
        for i in 0..n {
            dir_deriv += self.work_n[i] * (sol_x[i] - x[i]);
        }
        dir_deriv -= self.iterate.merit_penalty * viol0;
        let mut alpha = 1.0;
        for _ in 0..12 {
            let it = &mut self.iterate;
            let sol_x = self.qp.sol_x();
            for ((xt, &xi), &si) in it.x_trial.iter_mut().zip(&it.x).zip(sol_x) {
                *xt = xi + alpha * (si - xi);
            }
            self.pred.eval(&it.x_trial, q_hat, false);
            let f = self.cost.value(&it.x_trial, q_hat, u_prev, &self.pred.tip);
            let mut g = std::mem::take(&mut self.qp.work_m);
            self.qp.con.values(
                &self.cfg,
                &self.slots,
                &it.x_trial,
                q_hat,
                &self.pred.tip,
                &mut g,
            );
            let phi = self.merit(f, &g);
            self.qp.work_m = g;
            if self.trace {
                eprintln!("   ls alpha {alpha} phi {phi:.9e} phi0 {phi0:.9e} dd {dir_deriv:.3e}");
            }
            // Armijo, relaxed by a few ulps of φ so roundoff cannot stall a
            // step whose predicted decrease is below machine precision.
            let slack = 10.0 * f64::EPSILON * phi0.abs();
            if phi <= phi0 + 1e-4 * alpha * dir_deriv.min(0.0) + slack
                || dir_deriv >= 0.0 && alpha == 1.0
            {
                break;
            }
            if alpha == 1.0
                && last_kkt.is_finite()
                && self.full_step_contracts(q_hat, u_prev, last_kkt)
            {
                return;
            }
            alpha *= 0.5;
        }
        let it = &mut self.iterate;
        it.x.copy_from_slice(&it.x_trial);
        self.qp.accept_z();
    }

    /// KKT residual of the NLP at the iterate with multipliers `qp.z`.
    /// Requires tips and Jacobians at the iterate; refreshes A's nonlinear
    /// rows there.
    fn kkt_residual(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> f64 {
        let x = &self.iterate.x;
        self.cost
            .gradient(x, q_hat, u_prev, &self.pred, &mut self.work_n);
        // Gradients of nonlinear rows at x: refresh A values.
        self.qp.con.refresh_nonlinear_rows(&self.slots, &self.pred);
        self.qp.con.a.mul_transpose(&self.qp.z, &mut self.work_n2);
        let mut stat: f64 = 0.0;
        for (gi, ai) in self.work_n.iter().zip(&self.work_n2) {
            stat = nan_max(stat, (gi + ai).abs());
        }
        let g = &mut self.qp.work_m;
        self.qp
            .con
            .values(&self.cfg, &self.slots, x, q_hat, &self.pred.tip, g);
        let mut prim: f64 = 0.0;
        let mut comp: f64 = 0.0;
        for (gi, zi) in g.iter().zip(&self.qp.z) {
            prim = nan_max(prim, nan_max(*gi, 0.0));
            comp = nan_max(comp, (gi * zi).abs());
        }
        if self.trace {
            eprintln!("   kkt stat {stat:.3e} prim {prim:.3e} comp {comp:.3e}");
        }
        nan_max(nan_max(stat, prim), comp)
    }

    /// One controller sample: returns the input to apply over [t, t + Ts).
    pub fn solve_step(
        &mut self,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        window: &[ReferencePoint],
    ) -> StepReport {
        let start = Instant::now();
        let bounds = self.cfg.bounds;
        let ts = self.cfg.ts;
        let finite = q_hat.iter().chain(u_prev.iter()).all(|v| v.is_finite())
            && !window.is_empty()
            && window
                .iter()
                .all(|r| r.p.iter().chain(r.q.iter()).all(|v| v.is_finite()));
        if !finite {
            return StepReport {
                u: saturate::<NQ>(&bounds, &Q::<NQ>::zeros()),
                status: StepStatus::RejectedInput,
                solve_time: start.elapsed().as_secs_f64(),
                qp_iterations: 0,
                sqp_iterations: 0,
                kkt_residual: f64::NAN,
            };
        }
        if self.base_blocked {
            // SPEC §6: an obstacle contains the base; nothing can be solved.
            return StepReport {
                u: saturate::<NQ>(&bounds, &Q::<NQ>::zeros()),
                status: StepStatus::Infeasible,
                solve_time: start.elapsed().as_secs_f64(),
                qp_iterations: 0,
                sqp_iterations: 0,
                kkt_residual: f64::NAN,
            };
        }
        self.arm_deadline(start);
        // An RTI preparation for this state and window: feedback only.
        let taken = self.prepared.take();
        let key = self.shape_for(q_hat);
        let matches = taken.is_some_and(|p| p.key == key && self.prepared_window[..] == window[..])
            && self.qp.holds_rows_for(&self.cfg, q_hat);
        if self.trace && taken.is_some() {
            eprintln!(
                "rti preparation {}",
                if matches { "used" } else { "discarded" }
            );
        }
        let fallback = match taken {
            Some(p) if matches => p.fallback,
            _ => {
                // Fallback candidate: the previous plan's next input (a
                // discarded preparation computed it before its shift).
                let fallback = match taken {
                    Some(p) => p.fallback,
                    None => self.fallback_input(q_hat),
                };
                self.iterate.merit_penalty = 0.0;
                self.spare.swap_in(&mut self.qp, key);
                // The banded solver's last solution is this shape's, of the
                // previous step, for the same obstacles.
                let mut warm_rows = self.banded_key == Some(key);
                if self.fill_slots() {
                    // Another obstacle behind a slot: its multipliers are stale.
                    self.qp.z.fill(0.0);
                    warm_rows = false;
                }
                if taken.is_some() {
                    // The plan is already shifted: linearise it again here.
                    self.cost.load_window(window);
                    self.pred.p_hat = sections::tip(&self.cfg.layout, q_hat);
                    self.pred.eval(&self.iterate.x, q_hat, true);
                    self.build_qp(q_hat, u_prev);
                } else {
                    self.prepare(window, q_hat, u_prev);
                    if warm_rows {
                        // The previous step's last slacks and multipliers,
                        // shifted with the plan, start its first QP (a
                        // stalling warm start is retried wider, then cold; `banded_key`
                        // is set only after a banded solve).
                        self.qp.warm_start_banded_shifted(self.cfg.horizon);
                    }
                }
                fallback
            }
        };
        let mut qp_iterations = 0;
        let mut sqp_iterations = 0;
        let mut status = StepStatus::MaxIterations;
        let mut kkt = f64::NAN;
        // RTI does one QP per sample once it has a plan to track; its very
        // first sample (cold start, no plan) is solved to convergence, as
        // RTI schemes are initialised.
        let rti = self.cfg.mode == SolveMode::Rti && self.iterate.has_plan;
        let max_it = if rti { 1 } else { self.cfg.max_sqp_iterations };
        let mut failed = false;
        for it in 0..max_it {
            if it > 0 {
                if self.cfg.time_budget > 0.0
                    && start.elapsed().as_secs_f64() > self.cfg.time_budget
                {
                    status = StepStatus::OutOfTime;
                    break;
                }
                self.build_qp(q_hat, u_prev);
                // The previous QP's slacks and multipliers start this one
                // (the step from the new point is small, the active set
                // mostly the same): 20 % fewer QP iterations on tracking.
                if self.qp.solved_by == QpSolver::Banded {
                    self.qp.banded.keep_warm_duals();
                }
            }
            let out = if it == 0 {
                self.feedback(q_hat, u_prev)
            } else {
                self.solve_qp()
            };
            qp_iterations += out.iterations;
            sqp_iterations += 1;
            if !out.ok {
                failed = it == 0;
                if out.timed_out {
                    status = StepStatus::OutOfTime;
                }
                break;
            }
            self.take_step(q_hat, u_prev, kkt);
            self.pred.eval(&self.iterate.x, q_hat, true);
            kkt = self.kkt_residual(q_hat, u_prev);
            if self.trace {
                eprintln!(
                    "it {it} qp_its {} kkt {kkt:.3e} by {:?}",
                    out.iterations, self.qp.solved_by
                );
            }
            if kkt <= self.cfg.kkt_tolerance {
                status = StepStatus::Converged;
                break;
            }
            if rti {
                status = StepStatus::RtiStep;
                break;
            }
        }
        // A plan that is not finite (the model or a solver broke down) is
        // never applied nor kept: the step falls back as on a failed QP.
        if !failed && !self.iterate.x.iter().all(|v| v.is_finite()) {
            failed = true;
            status = StepStatus::MaxIterations;
        }
        // This shape's banded solver holds the step's last QP solution.
        self.banded_key =
            (status != StepStatus::OutOfTime && !failed && self.qp.solved_by == QpSolver::Banded)
                .then_some(key);
        let u = if failed {
            let (u, st) = match fallback {
                Some(u) if u.iter().all(|v| v.is_finite()) => (u, StepStatus::FallbackShifted),
                _ => (Q::<NQ>::zeros(), StepStatus::FallbackZero),
            };
            // Out of time in the first QP: the fallback input, reported as
            // what happened.
            if status != StepStatus::OutOfTime {
                status = st;
            }
            // Keep the shifted plan as the next warm start only if it exists.
            self.iterate.has_plan = matches!(st, StepStatus::FallbackShifted);
            u
        } else {
            self.iterate.has_plan = true;
            (q_at(&self.iterate.x, q_hat, 1) - q_hat) / ts
        };
        StepReport {
            u: saturate::<NQ>(&bounds, &u),
            status,
            solve_time: start.elapsed().as_secs_f64(),
            qp_iterations,
            sqp_iterations,
            kkt_residual: kkt,
        }
    }
}
