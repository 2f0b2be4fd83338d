//! One controller step: the QP shape for the measured state, the real-time
//! split into a preparation before the sampling instant and a feedback
//! phase after it, the SQP iterations and the input they give.

use std::time::Instant;

use sprout_common::ReferencePoint;
use sprout_common::scenario::{MultiStart, PredictionModel, SolveMode};
use sprout_common::sections;

use super::NmpcCore;
use super::QpSolver;
use super::prediction::{Q, q_at};
use super::qp::QpOutcome;
use super::reach::{reach_threshold, required_groups};
use super::shapes::ShapeKey;
use super::sqp::saturate;
use crate::{StepReport, StepStatus};

/// An RTI preparation waiting for its feedback phase.
#[derive(Debug, Clone, Copy)]
struct Prepared<const NQ: usize> {
    /// The QP shape chosen for the predicted state.
    key: ShapeKey,
    /// The previous plan's next input, computed before the plan's shift.
    fallback: Option<Q<NQ>>,
    /// The plan starts from another start than the shifted one.
    switched: bool,
}

/// The RTI preparation done for the next step, if any, and the window it
/// was built with.
pub(super) struct RtiPreparation<const NQ: usize> {
    prepared: Option<Prepared<NQ>>,
    window: Vec<ReferencePoint>,
    /// The preparation's own solves are running (before the sampling
    /// instant: they are not capped).
    pub preparing: bool,
}

impl<const NQ: usize> RtiPreparation<NQ> {
    pub fn new(horizon: usize) -> Self {
        Self {
            prepared: None,
            window: vec![ReferencePoint::default(); horizon],
            preparing: false,
        }
    }

    /// Forget the preparation (the next step prepares itself).
    pub fn discard(&mut self) {
        self.prepared = None;
    }
}

/// What the SQP iterations of one step did.
pub(super) struct SqpRun {
    pub qp_iterations: u32,
    pub sqp_iterations: u32,
    pub status: StepStatus,
    pub kkt: f64,
    /// The first QP failed (or the plan is not finite): the step falls back.
    pub failed: bool,
    /// The QP solvers hold the last QP solution of this plan (the next
    /// step's first QP may start from it).
    pub plan_in_solver: bool,
    /// The plan kept came from another start than the shifted one.
    pub switched_basin: bool,
}

impl<const NQ: usize> NmpcCore<NQ> {
    /// RTI preparation before the sampling instant (see
    /// [`crate::GrowthController::prepare`]): row groups and obstacle slots
    /// for `q_pred`, warm start, linearisation and QP build. Only in RTI
    /// mode with a plan. The step keeps it when the measured q̂ selects the
    /// same QP shape (the selection is exact, not widened) and the window
    /// is the same; q̂ and u₋₁ then enter by the exact feedback update.
    pub fn prepare_rti(&mut self, q_pred: &Q<NQ>, u_pred: &Q<NQ>, window: &[ReferencePoint]) {
        self.rti.prepared = None;
        let finite = q_pred.iter().chain(u_pred.iter()).all(|v| v.is_finite());
        if self.cfg.mode != SolveMode::Rti
            || !self.iterate.has_plan
            || self.base_blocked
            || !finite
            || window.len() != self.rti.window.len()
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
        self.rti.window.copy_from_slice(window);
        // Solve the prepared QP once for the predicted state: the feedback
        // QP differs from it only in b and c (q̂ and u₋₁ enter linearly), so
        // its solution is the feedback solve's warm start (kept in the
        // banded solver), and the QP's data, the band and the code are in
        // cache. The iterate is untouched, unless multi-start picks
        // another start (with its QP built and solved instead).
        self.deadline.disarm();
        let starts = self.rti_starts(q_pred);
        self.rti.preparing = true;
        let switched = self.solve_prepared(q_pred, u_pred, starts);
        self.rti.preparing = false;
        self.rti.prepared = Some(Prepared {
            key,
            fallback,
            switched,
        });
    }

    /// Solve the QP just built for `q_hat`, `u_prev` once, the extra
    /// `starts` (`Self::rti_starts`) choosing the start; the banded solver
    /// keeps the solution as the next solve's warm start. Whether another
    /// start than the shifted plan won.
    fn solve_prepared(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>, starts: Option<[bool; 3]>) -> bool {
        let out = self.solve_qp();
        let (switched, solved) = match starts {
            Some(applies) if out.ok => self.choose_rti_start(q_hat, u_prev, applies),
            _ => (false, out.ok),
        };
        if solved && self.qp.solved_by == QpSolver::Banded {
            self.qp.banded.keep_warm_start(&self.iterate.x);
        }
        switched
    }

    /// This step does one QP from the plan it has (RTI after its first,
    /// converged sample).
    pub(super) fn is_rti_step(&self) -> bool {
        self.cfg.mode == SolveMode::Rti && self.iterate.has_plan
    }

    /// The QP shape for q̂: the row groups and obstacles that can matter.
    fn shape_for(&mut self, q_hat: &Q<NQ>) -> ShapeKey {
        let groups = required_groups(&self.cfg, self.spare.nonempty, q_hat);
        let relevant = self.obstacles.relevant(reach_threshold(&self.cfg, q_hat));
        self.starts.obstacles_near = relevant > 0;
        self.spare.pick(relevant, groups)
    }

    /// Map the active shape's obstacle slots to the obstacles that can
    /// matter; whether the mapping changed (the slots' multipliers are then
    /// stale).
    fn fill_slots(&mut self) -> bool {
        let n_slots = self.spare.active_slots();
        self.obstacles.fill(n_slots, &self.cfg.obstacles)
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
        self.linearise(q_pred, u_pred);
    }

    /// Linearise the plan as it stands at q̂ and build the QP.
    pub(super) fn linearise(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) {
        self.pred.p_hat = sections::tip(&self.cfg.layout, q_hat);
        self.pred.eval(&self.iterate.x, q_hat, true);
        self.build_qp(q_hat, u_prev);
    }

    /// Feedback phase: plug in the measured q̂ and u₋₁ (exactly, since they
    /// enter the exact-model QP linearly) and solve one QP.
    fn feedback(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> QpOutcome {
        let (q_old, u_old, lag_old) = self.built_for;
        if self.cfg.model == PredictionModel::Euler6 && q_old != *q_hat {
            // q̂ enters the Euler tip propagation nonlinearly: relinearise.
            self.linearise(q_hat, u_prev);
        } else if q_old != *q_hat || u_old != *u_prev || lag_old != self.lag {
            let c = &mut self.obj.c;
            self.cost
                .add_input_gradient_affine(&q_old, &u_old, &lag_old, -1.0, c);
            self.cost
                .add_input_gradient_affine(q_hat, u_prev, &self.lag, 1.0, c);
            self.qp
                .con
                .measured_b(self.cfg.ts, q_hat, &self.lag, &mut self.qp.b);
            self.built_for = (*q_hat, *u_prev, self.lag);
        } else {
            // Nothing moved since the QP was built: a start kept by the RTI
            // preparation solved this very QP and needs no margin (a
            // shifted start is tight already; no start, nothing to do).
            self.qp.banded.tighten_warm_start();
        }
        self.solve_qp()
    }

    /// One controller sample: returns the input to apply over [t, t + Ts).
    pub fn solve_step(
        &mut self,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        window: &[ReferencePoint],
    ) -> StepReport {
        let start = Instant::now();
        let finite = q_hat.iter().chain(u_prev.iter()).all(|v| v.is_finite())
            && !window.is_empty()
            && window
                .iter()
                .all(|r| r.p.iter().chain(r.q.iter()).all(|v| v.is_finite()));
        if !finite {
            return self.unsolved(start, StepStatus::RejectedInput);
        }
        if self.base_blocked {
            // docs/model.md §6: an obstacle contains the base; nothing can
            // be solved.
            return self.unsolved(start, StepStatus::Infeasible);
        }
        self.deadline.arm(start, self.cfg.time_budget);
        let (key, fallback, prepared_switch) = self.set_up(q_hat, u_prev, window);
        let multi_start =
            self.cfg.mode == SolveMode::Sqp && self.cfg.multi_start != MultiStart::Off;
        if multi_start {
            self.remember_shifted_start();
        }
        let run = self.iterate_sqp(q_hat, u_prev, start);
        let mut run = if multi_start {
            self.try_other_starts(q_hat, u_prev, run, start)
        } else {
            run
        };
        run.switched_basin |= prepared_switch;
        self.finish(q_hat, key, fallback, run, start)
    }

    /// The report of a step that solved nothing: u = 0, clamped.
    fn unsolved(&self, start: Instant, status: StepStatus) -> StepReport {
        StepReport {
            u: saturate::<NQ>(&self.cfg.bounds, &Q::<NQ>::zeros()),
            status,
            solve_time: start.elapsed().as_secs_f64(),
            qp_iterations: 0,
            sqp_iterations: 0,
            kkt_residual: f64::NAN,
            switched_basin: false,
            tally: None,
        }
    }

    /// The QP shape and the first QP of the step: an RTI preparation for
    /// this state and window is kept (feedback only), else the plan is
    /// shifted, linearised and the QP built here. Returns the shape, the
    /// fallback input and whether the preparation took another start than
    /// the shifted plan (it stays in the iterate when the preparation is
    /// discarded).
    fn set_up(
        &mut self,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        window: &[ReferencePoint],
    ) -> (ShapeKey, Option<Q<NQ>>, bool) {
        let taken = self.rti.prepared.take();
        let key = self.shape_for(q_hat);
        let matches = taken.is_some_and(|p| p.key == key && self.rti.window[..] == window[..])
            && self.qp.holds_rows_for(&self.cfg, q_hat);
        if self.trace && taken.is_some() {
            eprintln!(
                "rti preparation {}",
                if matches { "used" } else { "discarded" }
            );
        }
        let mut switched = taken.is_some_and(|p| p.switched);
        if let Some(p) = taken.filter(|_| matches) {
            return (key, p.fallback, switched);
        }
        // Fallback candidate: the previous plan's next input (a discarded
        // preparation computed it before its shift).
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
            self.linearise(q_hat, u_prev);
        } else {
            self.prepare(window, q_hat, u_prev);
            if warm_rows {
                // The previous step's last slacks and multipliers, shifted
                // with the plan, start its first QP (`banded_key` is set
                // only after a banded solve).
                self.qp.warm_start_banded_shifted(self.cfg.horizon);
            }
            // RTI without a preparation (lockstep runs) chooses its start
            // here, as the preparation would have.
            if self.cfg.mode == SolveMode::Rti
                && self.iterate.has_plan
                && let Some(starts) = self.rti_starts(q_hat)
            {
                switched = self.solve_prepared(q_hat, u_prev, Some(starts));
            }
        }
        (key, fallback, switched)
    }

    /// The SQP iterations: the first QP is the feedback phase's, each
    /// further one linearised at the last step. RTI does one QP per sample
    /// once it has a plan to track; its very first sample (cold start, no
    /// plan) is solved to convergence, as RTI schemes are initialised.
    pub(super) fn iterate_sqp(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>, start: Instant) -> SqpRun {
        let mut run = SqpRun {
            qp_iterations: 0,
            sqp_iterations: 0,
            status: StepStatus::MaxIterations,
            kkt: f64::NAN,
            failed: false,
            plan_in_solver: true,
            switched_basin: false,
        };
        let rti = self.is_rti_step();
        let max_it = if rti {
            1
        } else if self.starts.trying {
            self.cfg
                .max_sqp_iterations
                .min(super::starts::EXTRA_START_ITERATIONS)
        } else {
            self.cfg.max_sqp_iterations
        };
        for it in 0..max_it {
            if it > 0 {
                if self.cfg.time_budget > 0.0
                    && start.elapsed().as_secs_f64() > self.cfg.time_budget
                {
                    run.status = StepStatus::OutOfTime;
                    break;
                }
                self.build_qp(q_hat, u_prev);
                // The previous QP's slacks and multipliers start this one:
                // the step from the new point is small, the active set
                // mostly the same.
                if self.qp.solved_by == QpSolver::Banded {
                    self.qp.banded.keep_warm_duals();
                }
            }
            let out = if it == 0 {
                self.feedback(q_hat, u_prev)
            } else {
                self.solve_qp()
            };
            run.qp_iterations += out.iterations;
            run.sqp_iterations += 1;
            if !out.ok {
                run.failed = it == 0;
                if out.timed_out {
                    run.status = StepStatus::OutOfTime;
                }
                break;
            }
            self.take_step(q_hat, u_prev, run.kkt);
            self.pred.eval(&self.iterate.x, q_hat, true);
            run.kkt = self.kkt_residual(q_hat, u_prev);
            if self.trace {
                eprintln!(
                    "it {it} qp_its {} kkt {:.3e} by {:?}",
                    out.iterations, run.kkt, self.qp.solved_by
                );
            }
            if run.kkt <= self.cfg.kkt_tolerance {
                run.status = StepStatus::Converged;
                break;
            }
            if rti {
                run.status = StepStatus::RtiStep;
                break;
            }
        }
        run
    }

    /// The input of the step: the plan's first, or the fallback when the
    /// step failed; what the next step may start from.
    fn finish(
        &mut self,
        q_hat: &Q<NQ>,
        key: ShapeKey,
        fallback: Option<Q<NQ>>,
        mut run: SqpRun,
        start: Instant,
    ) -> StepReport {
        // A plan that is not finite (the model or a solver broke down) is
        // never applied nor kept: the step falls back as on a failed QP.
        if !run.failed && !self.iterate.x.iter().all(|v| v.is_finite()) {
            run.failed = true;
            run.status = StepStatus::MaxIterations;
        }
        // This shape's banded solver holds the step's last QP solution.
        self.banded_key = (run.status != StepStatus::OutOfTime
            && !run.failed
            && run.plan_in_solver
            && self.qp.solved_by == QpSolver::Banded)
            .then_some(key);
        let u = if run.failed {
            let (u, st) = match fallback {
                Some(u) if u.iter().all(|v| v.is_finite()) => (u, StepStatus::FallbackShifted),
                _ => (Q::<NQ>::zeros(), StepStatus::FallbackZero),
            };
            // Out of time in the first QP: the fallback input, reported as
            // what happened.
            if run.status != StepStatus::OutOfTime {
                run.status = st;
            }
            // Keep the shifted plan as the next warm start only if it exists.
            self.iterate.has_plan = matches!(st, StepStatus::FallbackShifted);
            u
        } else {
            self.iterate.has_plan = true;
            // An ideal input is the plan's rate, computed as (q_1 − q̂)/Ts
            // (the input map's ±1/Ts coefficients would round otherwise);
            // a lagging one is the command its lag needs (`lag`).
            let mut u = (q_at(&self.iterate.x, q_hat, 1) - q_hat) / self.cfg.ts;
            for axis in (0..NQ).filter(|&a| self.input_map.lags(a)) {
                u[axis] = self
                    .input_map
                    .input(0, axis, &self.iterate.x, q_hat, &self.lag);
            }
            u
        };
        StepReport {
            u: saturate::<NQ>(&self.cfg.bounds, &u),
            status: run.status,
            solve_time: start.elapsed().as_secs_f64(),
            qp_iterations: run.qp_iterations,
            sqp_iterations: run.sqp_iterations,
            kkt_residual: run.kkt,
            switched_basin: run.switched_basin,
            tally: None,
        }
    }
}
