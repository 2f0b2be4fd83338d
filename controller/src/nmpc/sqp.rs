//! The SQP iteration's parts: the warm start of a step's plan, the line
//! search on the ℓ1 merit function and the NLP's KKT residual.

use sprout_common::sections::Shape;

use super::NmpcCore;
use super::prediction::Q;
use crate::num::{inf_norm, nan_max};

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

/// `v`'s NQ entries as a [`Shape`] (zero past them).
pub(super) fn to_shape<const NQ: usize>(v: &Q<NQ>) -> Shape {
    let mut out = Shape::zeros();
    out.fixed_rows_mut::<NQ>(0).copy_from(v);
    out
}

/// `u` saturated to the input bounds as a [`Shape`], zero past NQ
/// whatever the bounds say there.
pub(super) fn saturate<const NQ: usize>(bounds: &sprout_common::ShapeBounds, u: &Q<NQ>) -> Shape {
    let mut out = bounds.saturate_input(&to_shape(u));
    out.as_mut_slice()[NQ..].fill(0.0);
    out
}

impl<const NQ: usize> NmpcCore<NQ> {
    /// A cold plan heading for the reference: each stage one damped
    /// least-squares step from the one before toward its reference tip,
    /// limited to the input bounds and kept in the configuration bounds.
    /// Nearer the first step's solution than q̂ held, so a straight
    /// multi-section robot's cold step needs fewer SQP iterations. Only for
    /// several sections and without obstacles: a plan heading straight for
    /// the goal through spheres starts the SQP in another basin, and one
    /// section's cold step is short from q̂ held already
    /// (docs/controller.md, SQP step 1).
    pub(super) fn heading_start(&mut self, q_hat: &Q<NQ>) {
        const DAMPING: f64 = 0.05;
        let (b, ts) = (&self.cfg.bounds, self.cfg.ts);
        let mut q = *q_hat;
        for k in 0..self.cfg.horizon {
            let (p, j) = sprout_common::sections::tip_jacobian(&self.cfg.layout, &q);
            let e = self.cost.reference_tip(k + 1) - p;
            if let Some(dq) = crate::jacobian::dls(&j, &e, DAMPING) {
                for i in 0..NQ {
                    let step = dq[i].clamp(b.u_min[i] * ts, b.u_max[i] * ts);
                    q[i] = (q[i] + step).clamp(b.q_min[i], b.q_max[i]);
                }
            }
            self.iterate.x[NQ * k..NQ * k + NQ].copy_from_slice(q.as_slice());
        }
    }

    /// Warm start: the previous plan shifted by one stage, its last input
    /// held for the new last stage; without a plan [`Self::heading_start`]
    /// for several sections without obstacles, else q̂ held over the
    /// horizon.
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
                // running into a bound stops there. All entries or none:
                // holding each entry on its own saves iterations on
                // average but drives a robustness-grid run past the SQP
                // iteration cap (`tests/scenarios.rs`).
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
        } else if NQ > 3 && self.cfg.obstacles.is_empty() {
            self.heading_start(q_hat);
        } else {
            for k in 0..nh {
                x[NQ * k..NQ * k + NQ].copy_from_slice(q_hat.as_slice());
            }
            self.qp.z.fill(0.0);
        }
    }

    /// The NLP objective at `iterate.x_trial` (tips evaluated there), with
    /// the constraint values there left in `qp.work_m`.
    pub(super) fn trial_values(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> f64 {
        let x = &self.iterate.x_trial;
        self.pred.eval(x, q_hat, false);
        let f = self.cost.value(x, q_hat, u_prev, &self.pred.tip);
        self.qp.con.values(
            &self.cfg,
            self.obstacles.slots(),
            x,
            q_hat,
            &self.lag,
            &self.pred.tip,
            &mut self.qp.work_m,
        );
        f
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
    pub(super) fn take_step(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>, last_kkt: f64) {
        let n = self.n;
        let zmax = inf_norm(self.qp.sol_z());
        let it = &mut self.iterate;
        it.merit_penalty = it.merit_penalty.max(1.5 * zmax + 1e-3);
        // Merit at the current iterate (tips in workspace are at x).
        let x = &self.iterate.x;
        let f0 = self.cost.value(x, q_hat, u_prev, &self.pred.tip);
        let mut g0 = std::mem::take(&mut self.qp.work_m);
        self.qp.con.values(
            &self.cfg,
            self.obstacles.slots(),
            x,
            q_hat,
            &self.lag,
            &self.pred.tip,
            &mut g0,
        );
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
            let f = self.trial_values(q_hat, u_prev);
            let phi = self.merit(f, &self.qp.work_m);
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
    pub(super) fn kkt_residual(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) -> f64 {
        let x = &self.iterate.x;
        self.cost
            .gradient(x, q_hat, u_prev, &self.pred, &mut self.work_n);
        // Gradients of nonlinear rows at x: refresh A values.
        self.qp
            .con
            .refresh_nonlinear_rows(&self.cfg, self.obstacles.slots(), &self.pred);
        self.qp.con.a.mul_transpose(&self.qp.z, &mut self.work_n2);
        let mut stat: f64 = 0.0;
        for (gi, ai) in self.work_n.iter().zip(&self.work_n2) {
            stat = nan_max(stat, (gi + ai).abs());
        }
        let g = &mut self.qp.work_m;
        self.qp.con.values(
            &self.cfg,
            self.obstacles.slots(),
            x,
            q_hat,
            &self.lag,
            &self.pred.tip,
            g,
        );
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
}
