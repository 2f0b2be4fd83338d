//! The QP of one SQP iteration, `min ½xᵀPx + cᵀx  s.t.  A x ≤ b`: its
//! Clarabel workspaces (one per row-group shape, built once), the objective
//! data P and c, and their assembly at the current iterate.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultInfo, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};
use nalgebra::Vector3;
use sprout_common::scenario::PredictionModel;

use super::config::qp_settings;
use super::constraints::Constraints;
use super::cost::TrackingCost;
use super::hessian::Regularised;
use super::prediction::{Block, Q};
use super::reach::RowGroups;
use super::{HessianApprox, NmpcConfig, NmpcCore, NmpcError, QpSolver};
use crate::banded_qp::{BandedQp, BandedStatus, FailReason, IterationCap};
use crate::num::inf_norm;
use crate::sparse::{Pattern, PatternBuilder};

/// One QP shape: the rows of a set of row groups, with its own Clarabel
/// workspace (fixed pattern, built once).
pub(super) struct QpShape<const NQ: usize> {
    pub con: Constraints<NQ>,
    pub b: Vec<f64>,
    /// Multipliers of the rows (the last accepted QP's, shifted by the warm
    /// start).
    pub z: Vec<f64>,
    /// g(x) at the linearisation point, and scratch of the same length.
    pub g: Vec<f64>,
    pub work_m: Vec<f64>,
    /// Multipliers saved while a full step's KKT residual is tried.
    pub z_save: Vec<f64>,
    /// The banded interior-point solver (the default) and Clarabel (the
    /// fallback when it fails, or the only solver by configuration).
    pub banded: BandedQp,
    pub solver: DefaultSolver<f64>,
    /// Which of the two holds the last solution.
    pub solved_by: QpSolver,
    /// Scratch of [`Constraints::reachable_rows`] (the rows held are the
    /// banded solver's, `BandedQp::held_rows`).
    pub needed: Vec<bool>,
}

impl<const NQ: usize> QpShape<NQ> {
    /// Start the next banded solve from this shape's last banded solution
    /// (slacks and multipliers) shifted by one stage, with the step d = 0:
    /// the first QP of an SQP step, linearised at the shifted plan.
    /// Only valid when the banded solver solved this shape's last QP.
    pub fn warm_start_banded_shifted(&mut self, horizon: usize) {
        self.con.shift_stage_rows(horizon, &mut self.banded.s);
        self.con.shift_stage_rows(horizon, &mut self.banded.z);
        self.banded.keep_warm_duals();
    }

    pub fn new<F: FnMut(&DefaultInfo<f64>) -> bool + Send + Sync + 'static>(
        cfg: &NmpcConfig,
        mask: RowGroups,
        n_slots: usize,
        p_init: &CscMatrix<f64>,
        stop: F,
    ) -> Result<Self, NmpcError> {
        let n = NQ * cfg.horizon;
        let (con, b) = Constraints::new(cfg, mask, n_slots);
        let m = con.len();
        let cones: Vec<SupportedConeT<f64>> = if m > 0 {
            vec![NonnegativeConeT(m)]
        } else {
            Vec::new()
        };
        let c = vec![0.0; n];
        let mut solver =
            DefaultSolver::new(p_init, &c, &con.a.matrix, &b, &cones, qp_settings(cfg))?;
        // Solve the set-up QP once so Clarabel's first-solve allocations
        // (its timer tree gains the "solve" subtree) happen here, not in
        // the first control step that switches to this shape. Clarabel
        // starts every solve from scratch (`default_start`; presolve and
        // equilibration off), so this does not change any later solution.
        solver.solve();
        solver.set_termination_callback(stop);
        let banded = BandedQp::new(p_init, &con.a);
        Ok(Self {
            con,
            b,
            z: vec![0.0; m],
            g: vec![0.0; m],
            work_m: vec![0.0; m],
            z_save: vec![0.0; m],
            banded,
            solver,
            solved_by: QpSolver::Clarabel,
            needed: vec![true; m],
        })
    }

    /// Let the banded solver hold only the rows that can be active in a QP
    /// from q̂ (Clarabel, the fallback, keeps every row: the others cannot
    /// bind, so both solve the same QP).
    pub fn hold_reachable_rows(&mut self, cfg: &NmpcConfig, q_hat: &Q<NQ>) {
        self.con
            .reachable_rows(cfg, q_hat, &self.b, &mut self.needed);
        self.banded.set_rows(&self.needed);
    }

    /// Whether every row q̂ needs is held (an RTI preparation made for
    /// another state may be kept).
    pub fn holds_rows_for(&mut self, cfg: &NmpcConfig, q_hat: &Q<NQ>) -> bool {
        self.con
            .reachable_rows(cfg, q_hat, &self.b, &mut self.needed);
        let held = self.banded.held_rows();
        self.needed.iter().zip(held).all(|(&n, &h)| h || !n)
    }

    /// The last QP solution's x.
    pub fn sol_x(&self) -> &[f64] {
        match self.solved_by {
            QpSolver::Banded => &self.banded.x,
            QpSolver::Clarabel => &self.solver.solution.x,
        }
    }

    /// Take the last QP solution's multipliers as the iterate's.
    pub fn accept_z(&mut self) {
        match self.solved_by {
            QpSolver::Banded => self.z.copy_from_slice(&self.banded.z),
            QpSolver::Clarabel => self.z.copy_from_slice(&self.solver.solution.z),
        }
    }

    /// The last QP solution's multipliers z ≥ 0 of `A x ≤ b`.
    pub fn sol_z(&self) -> &[f64] {
        match self.solved_by {
            QpSolver::Banded => &self.banded.z,
            QpSolver::Clarabel => &self.solver.solution.z,
        }
    }

    /// The proximal term `½ρ(âᵀd)²` of an augmented row adds `ρ â âᵀ d`
    /// to the QP's stationarity, which its multiplier absorbs: the exact
    /// Hessian's multiplier of a QP-active row is `z + ρ aᵀd / ‖a‖²`
    /// (d the step from `origin`, a the row at the linearisation point).
    /// Without it the next Hessian and the KKT residual see multipliers
    /// off by `O(ρ‖d‖)`, large when ρ is and the step is long.
    pub fn correct_augmented_z(&mut self, rows: &[usize], rho: f64, origin: &[f64]) {
        if rho == 0.0 || rows.is_empty() {
            return;
        }
        let (x, z) = match self.solved_by {
            QpSolver::Banded => (&self.banded.x, &mut self.banded.z),
            QpSolver::Clarabel => (&self.solver.solution.x, &mut self.solver.solution.z),
        };
        let zmax = inf_norm(z);
        for &r in rows {
            if z[r] <= QP_ACTIVE_Z * (1.0 + zmax) {
                continue;
            }
            let mut ad = 0.0;
            let mut norm2 = 0.0;
            for (col, val) in self.con.row_entries(r).into_iter().flatten() {
                ad += val * (x[col] - origin[col]);
                norm2 += val * val;
            }
            if norm2 > 0.0 {
                z[r] = (z[r] + rho * ad / norm2).max(0.0);
            }
        }
    }
}

/// A QP multiplier above this (relative to `1 + max z`) marks its row
/// active in the QP's solution (an interior-point method leaves the
/// inactive ones near its tolerance).
const QP_ACTIVE_Z: f64 = 1e-6;

/// P and c of the QP with the workspace that fills them (fixed patterns).
pub(super) struct QpObjective<const NQ: usize> {
    pub p: Pattern,
    pub c: Vec<f64>,
    /// The cost's constant input Hessian `2DᵀRD` in P's pattern.
    pub p_input: Pattern,
    /// P positions of each stage-pair block: block `(a,b)` at
    /// `block_pos[((a−1)·N + (b−1))·NQ²..]`, NQ² entries row-major
    /// (usize::MAX where below the diagonal).
    pub block_pos: Vec<usize>,
    /// P positions of the diagonal.
    pub diag_pos: Vec<usize>,
    /// The stage pairs (a ≤ b) with a block in P.
    pub block_pairs: Vec<(usize, usize)>,
    /// Stage-pair blocks of the Hessian of the stage terms (Lagrangian for
    /// the exact Hessian), `blocks[(a−1)·N + (b−1)]`, a ≤ b.
    pub blocks: Vec<Block<NQ>>,
    /// Per-stage fk-curvature weights (exact Hessian).
    pub stage_weight: Vec<Vector3<f64>>,
    /// Gradient of the stage terms at the linearisation point.
    pub grad: Vec<f64>,
    /// Half-bandwidth of P's pattern and the band buffer of its Cholesky
    /// test (n × (w + 1)).
    pub band_w: usize,
    pub band: Vec<f64>,
    /// The exact P while it is being augmented, and the augmentation
    /// `Σ ââᵀ` of the active rows, in P's pattern.
    pub p_exact: Vec<f64>,
    pub aug: Vec<f64>,
    /// ρ of the augmentation (0: none this build) and the rows it added.
    pub aug_rho: f64,
    pub aug_rows: Vec<usize>,
}

impl<const NQ: usize> QpObjective<NQ> {
    /// The P positions of stage-pair block `idx = (a−1)·N + (b−1)`.
    pub fn block_pos(&self, idx: usize) -> &[usize] {
        &self.block_pos[idx * NQ * NQ..(idx + 1) * NQ * NQ]
    }

    pub fn new(cfg: &NmpcConfig, cost: &TrackingCost<NQ>) -> Self {
        let nh = cfg.horizon;
        let n = NQ * nh;
        // P pattern: stage blocks + input part (per axis).
        let mut pb = PatternBuilder::default();
        let mut block_pairs = Vec::new();
        for ka in 1..=nh {
            for kb in ka..=nh {
                let coupled = match cfg.model {
                    PredictionModel::Exact => ka == kb,
                    PredictionModel::Euler6 => true,
                };
                if coupled {
                    block_pairs.push((ka, kb));
                    for i in 0..NQ {
                        for j in 0..NQ {
                            let (r, c) = (NQ * (ka - 1) + i, NQ * (kb - 1) + j);
                            if r <= c {
                                pb.add(r, c);
                            }
                        }
                    }
                }
            }
        }
        cost.add_input_pattern(&mut pb);
        let p = pb.build(n, n);
        let mut p_input = p.clone();
        p_input
            .values_mut()
            .copy_from_slice(&cost.input_hessian(&p));
        let mut block_pos = vec![usize::MAX; nh * nh * NQ * NQ];
        for &(ka, kb) in &block_pairs {
            let idx = (ka - 1) * nh + (kb - 1);
            let posv = &mut block_pos[idx * NQ * NQ..(idx + 1) * NQ * NQ];
            for i in 0..NQ {
                for j in 0..NQ {
                    let (r, c) = (NQ * (ka - 1) + i, NQ * (kb - 1) + j);
                    if r <= c {
                        posv[NQ * i + j] = p.pos(r, c);
                    }
                }
            }
        }
        let diag_pos: Vec<usize> = (0..n).map(|i| p.pos(i, i)).collect();
        let band_w = p
            .matrix
            .rowval
            .iter()
            .zip(&p.cols)
            .map(|(&r, &c)| c - r)
            .max()
            .unwrap_or(0);
        let nnz = p.matrix.nzval.len();
        Self {
            p,
            c: vec![0.0; n],
            p_input,
            block_pos,
            diag_pos,
            block_pairs,
            blocks: vec![Block::<NQ>::zeros(); nh * nh],
            stage_weight: vec![Vector3::zeros(); nh],
            grad: vec![0.0; n],
            band_w,
            band: vec![0.0; n * (band_w + 1)],
            p_exact: vec![0.0; nnz],
            aug: vec![0.0; nnz],
            aug_rho: 0.0,
            aug_rows: Vec::new(),
        }
    }

    /// A numerically sane P to set Clarabel up with: the input part plus
    /// identity stage blocks.
    pub fn initial_p(&self, nh: usize) -> CscMatrix<f64> {
        let mut p_init = self.p.matrix.clone();
        p_init.nzval.copy_from_slice(&self.p_input.matrix.nzval);
        for k in 1..=nh {
            let posv = self.block_pos((k - 1) * nh + (k - 1));
            for i in 0..NQ {
                p_init.nzval[posv[(NQ + 1) * i]] += 1.0;
            }
        }
        p_init
    }

    /// `P = P_input + blocks`.
    pub fn write_p(&mut self, nh: usize) {
        self.p
            .values_mut()
            .copy_from_slice(&self.p_input.matrix.nzval);
        for &(ka, kb) in &self.block_pairs {
            let idx = (ka - 1) * nh + (kb - 1);
            let posv = &self.block_pos[idx * NQ * NQ..(idx + 1) * NQ * NQ];
            let blk = &self.blocks[idx];
            let vals = &mut self.p.matrix.nzval;
            for i in 0..NQ {
                for j in 0..NQ {
                    let pos = posv[NQ * i + j];
                    if pos != usize::MAX {
                        vals[pos] += blk[(i, j)];
                    }
                }
            }
        }
    }
}

/// Result of one QP solve.
pub(super) struct QpOutcome {
    pub ok: bool,
    pub iterations: u32,
    /// Clarabel stopped at the step's deadline.
    pub timed_out: bool,
}

/// A capped RTI QP stops only once its last iteration moved q₁ by at most
/// this fraction of one sample's input range, `(u_max − u_min)·Ts` per
/// coordinate: an iterate still travelling (a new goal, an input leaving
/// its bound) would apply a step the QP has not settled on yet.
const RTI_SETTLE: f64 = 0.1;

impl<const NQ: usize> NmpcCore<NQ> {
    /// Linearise at the iterate and write the QP's P, A, c, b (for the given
    /// q̂ and u₋₁). Tips and Jacobians must be evaluated already.
    pub(super) fn build_qp(&mut self, q_hat: &Q<NQ>, u_prev: &Q<NQ>) {
        let nh = self.cfg.horizon;
        let x = &self.iterate.x;
        let obj = &mut self.obj;
        self.qp.banded.clear_warm_start();

        // Constraint values at the linearisation point.
        self.qp.con.values(
            &self.cfg,
            self.obstacles.slots(),
            x,
            q_hat,
            &self.lag,
            &self.pred.tip,
            &mut self.qp.g,
        );

        // Stage gradient and Hessian blocks, then P.
        self.cost
            .tracking_gradient(x, q_hat, &self.pred, &mut obj.grad);
        self.cost.gauss_newton_blocks(&self.pred, &mut obj.blocks);
        if self.cfg.hessian == HessianApprox::Exact {
            // Curvature of the fk terms: residual- and multiplier-weighted
            // fk Hessians (the obstacle rows' own curvature included).
            self.cost.tip_weights(&self.pred.tip, &mut obj.stage_weight);
            self.qp.con.add_multiplier_curvature(
                &self.cfg,
                &self.qp.z,
                self.obstacles.slots(),
                &self.pred,
                &mut obj.stage_weight,
                &mut obj.blocks,
            );
            self.cost
                .add_tip_curvature(&obj.stage_weight, x, q_hat, &mut obj.blocks);
        }
        obj.write_p(nh);
        obj.aug_rho = 0.0;
        obj.aug_rows.clear();
        if self.cfg.hessian == HessianApprox::Exact {
            // A's nonlinear rows at x̄ first: the augmentation uses them.
            self.qp
                .con
                .refresh_nonlinear_rows(&self.cfg, self.obstacles.slots(), &self.pred);
            if obj.regularise_p(nh, &self.qp.con, &self.qp.z, self.trace) != Regularised::AsIs {
                self.tally.hessian_repairs += 1;
            }
        }

        // A values of nonlinear rows, then b.
        self.qp
            .con
            .refresh_nonlinear_rows(&self.cfg, self.obstacles.slots(), &self.pred);
        self.qp
            .con
            .linearised_b(self.cfg.ts, x, q_hat, &self.lag, &self.qp.g, &mut self.qp.b);
        self.qp.hold_reachable_rows(&self.cfg, q_hat);

        // c = ∇f(x̄) − P x̄. The input penalty's gradient is P_input x̄ + 2DᵀR e,
        // so c = grad_fk − (P − P_input) x̄ + 2DᵀR e.
        obj.p.mul_symmetric_upper(x, &mut self.work_n);
        obj.p_input.mul_symmetric_upper(x, &mut self.work_n2);
        for i in 0..self.n {
            obj.c[i] = obj.grad[i] - self.work_n[i] + self.work_n2[i];
        }
        self.cost
            .add_input_gradient_affine(q_hat, u_prev, &self.lag, 1.0, &mut obj.c);
        self.built_for = (*q_hat, *u_prev, self.lag);
    }

    /// Solve the current QP: the banded solver first (unless configured
    /// off), Clarabel when it does not solve it (Clarabel also certifies
    /// infeasibility).
    pub(super) fn solve_qp(&mut self) -> QpOutcome {
        let mut banded_iterations = 0;
        if self.cfg.qp_solver == QpSolver::Banded {
            let st;
            (st, banded_iterations) = self.solve_banded();
            match st {
                BandedStatus::Solved | BandedStatus::AlmostSolved | BandedStatus::Capped => {
                    if st == BandedStatus::Capped {
                        self.tally.capped_qps += 1;
                    }
                    let qp = &mut self.qp;
                    qp.solved_by = QpSolver::Banded;
                    qp.correct_augmented_z(&self.obj.aug_rows, self.obj.aug_rho, &self.iterate.x);
                    return QpOutcome {
                        ok: true,
                        iterations: banded_iterations,
                        timed_out: false,
                    };
                }
                BandedStatus::TimedOut => {
                    return QpOutcome {
                        ok: false,
                        iterations: banded_iterations,
                        timed_out: true,
                    };
                }
                BandedStatus::Failed(_) if self.starts.trying => {
                    return QpOutcome {
                        ok: false,
                        iterations: banded_iterations,
                        timed_out: false,
                    };
                }
                BandedStatus::Failed(why) => {
                    if self.trace {
                        eprintln!(
                            "   banded QP failed ({why:?}) after {banded_iterations} iterations: Clarabel"
                        );
                    }
                }
            }
        }
        self.solve_clarabel(banded_iterations)
    }

    /// The cap of this solve, if it is an RTI step's (one QP, a plan to
    /// start from; not the preparation before the instant): that step
    /// applies the plan's first input at once and solves again from the
    /// rest next sample, so a capped plan must keep the rows of q₁ (its
    /// input's bounds, q₁'s bounds and clearance, the motion up to it)
    /// and have settled on q₁; the later stages are left to the coming
    /// samples.
    fn rti_cap(&self) -> Option<IterationCap> {
        let k = self.cfg.rti_qp_iterations;
        if k == 0 || !self.is_rti_step() || self.rti.preparing {
            return None;
        }
        let (b, ts) = (&self.cfg.bounds, self.cfg.ts);
        Some(IterationCap {
            after: k,
            columns: NQ,
            settle: std::array::from_fn(|i| RTI_SETTLE * (b.u_max[i] - b.u_min[i]) * ts),
        })
    }

    /// The banded solver on the current QP, a warm start that fails
    /// retried better centred, then cold: how it ended and its iterations
    /// (retries included).
    fn solve_banded(&mut self) -> (BandedStatus, u32) {
        let expired = self.deadline.expiry();
        let cap = self.rti_cap();
        let qp = &mut self.qp;
        let mut iterations = 0;
        let mut st = BandedStatus::Failed(FailReason::IterationLimit);
        for _ in 0..3 {
            let warm = qp.banded.has_warm_start();
            // The cap counts every attempt of the step.
            qp.banded.cap = match cap {
                Some(c) => IterationCap {
                    after: c.after.saturating_sub(iterations),
                    ..c
                },
                None => IterationCap::NONE,
            };
            st = qp.banded.solve(
                &self.obj.p,
                &self.obj.c,
                &qp.con.a.matrix.nzval,
                &qp.b,
                &self.iterate.x,
                self.cfg.qp_tolerance,
                self.cfg.qp_max_iterations,
                &expired,
            );
            iterations += qp.banded.iterations;
            if !(warm && matches!(st, BandedStatus::Failed(_))) {
                break;
            }
            if qp.banded.widen_warm_start() {
                self.tally.warm_retries += 1;
                if self.trace {
                    eprintln!("   warm-started banded QP failed ({st:?}): wider warm start");
                }
                continue;
            }
            self.tally.cold_starts += 1;
            if self.trace {
                eprintln!("   warm-started banded QP failed ({st:?}): cold start");
            }
        }
        (st, iterations)
    }

    /// Clarabel on the current QP (after `banded_iterations` of the banded
    /// solver that did not solve it, or alone).
    fn solve_clarabel(&mut self, banded_iterations: u32) -> QpOutcome {
        self.tally.clarabel_qps += 1;
        let qp = &mut self.qp;
        qp.solved_by = QpSolver::Clarabel;
        let upd = qp
            .solver
            .update_P(&self.obj.p.matrix.nzval)
            .and_then(|_| qp.solver.update_A(&qp.con.a.matrix.nzval))
            .and_then(|_| qp.solver.update_q(&self.obj.c))
            .and_then(|_| qp.solver.update_b(&qp.b));
        if upd.is_err() {
            return QpOutcome {
                ok: false,
                iterations: 0,
                timed_out: false,
            };
        }
        qp.solver.solve();
        let sol = &qp.solver.solution;
        let ok = matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) && sol.x.iter().all(|v| v.is_finite());
        let timed_out = sol.status == SolverStatus::CallbackTerminated;
        let iterations = banded_iterations + sol.iterations;
        if ok {
            qp.correct_augmented_z(&self.obj.aug_rows, self.obj.aug_rho, &self.iterate.x);
        }
        QpOutcome {
            ok,
            iterations,
            timed_out,
        }
    }
}
