//! Nonlinear MPC of SPEC §3 as sequential quadratic programming on Clarabel.
//!
//! # Formulation
//! The configuration dynamics are pure integrators, so the inputs are
//! eliminated instead of the states: the decision vector is
//! `x = [q_1, …, q_N]` (3N) and `u_k = (q_{k+1} − q_k)/Ts` with `q_0 = q̂`.
//! There are no equality constraints; input bounds become two-entry rows,
//! the Δu penalty a banded quadratic. Only `fk` (cost, tip bounds, obstacle
//! distance) is nonlinear; it is linearised at the current iterate each SQP
//! iteration. This halves the QP size of the usual multiple-shooting form
//! and keeps its sparsity (no dense condensing).
//!
//! # Hessian
//! `exact` model: P is the Lagrangian Hessian — per stage the Gauss-Newton
//! part `2JᵀQJ + 2Q_q` plus the fk curvature weighted by the residuals and
//! the tip-bound, obstacle and body multipliers (and the distances' own
//! curvature, with the envelope term of the body's nearest point) — plus
//! the constant Δu/u part `2DᵀRD`. `hessian` makes it positive definite
//! only as far as needed, tested by a banded Cholesky (`O(n·w²)`): as it
//! is (Newton steps), else plus a proximal `ρ·ââᵀ` along the active rows
//! (Newton steps on the active manifold: the negative curvature of active
//! obstacles and bounds lies along their normals), else with each stage
//! block's negative eigenvalues clipped, else a diagonal shift.
//! Plain Gauss-Newton 2-cycles when the reference is out of reach; this
//! does not. `euler6` (the report's model, tip propagated by explicit
//! Euler) uses Gauss-Newton, unregularised: its exact Hessian needs third
//! derivatives of fk. A backtracking line search on an ℓ1 merit function
//! globalises both; a full step the merit rejects (the Maratos effect at
//! active nonlinear rows) is still taken when it halves the KKT residual.
//!
//! # Obstacles
//! `avoid = "body"` (SPEC §6): per stage and obstacle one row
//! `min_σ ‖b(σ; q_k) − c‖ ≥ r + r_body` with the exact nearest point of the
//! arc (`kinematics::closest_body_point`), linearised at it (Danskin);
//! `avoid = "tip"`: the tip row of SPEC §3. Per step, obstacles no plan
//! within the input bounds can reach over the horizon leave the QP (QP
//! shapes per obstacle-slot level, see `qp::slot_levels`).
//!
//! # Real time
//! [`Nmpc::prepare`] linearises and builds the QP around the shifted previous
//! plan; `Nmpc::feedback` inserts the measured q̂ and u₋₁ (they enter the
//! exact-model QP linearly: only `q` and `b` change) and solves. RTI does one
//! prepare + feedback per sample; with [`Nmpc::prepare_rti`] (the live
//! controller calls it before the sampling instant, on the predicted state)
//! the step after the state arrives is the feedback phase only. A time
//! budget reaches Clarabel as a deadline checked at every interior-point
//! iteration (termination callback, no allocation); SQP iterates until the KKT residual of the
//! NLP (stationarity, primal feasibility, complementarity; ∞-norm) is below
//! the tolerance.
//!
//! # Allocation
//! Everything is sized at construction, where every QP shape is also solved
//! once. After that a step allocates nothing itself; Clarabel 0.11.1 makes
//! exactly one allocation per QP solve (its timer tree re-creates the
//! "IP iteration" subtimer map, with no setting to avoid it). The
//! root-package test `tests/no_alloc.rs` checks both and documents where.
//!
//! # Layout
//! `config`: what to solve. `cost`: the objective and every derivative of
//! it. `prediction`: the predicted tips and their Jacobians.
//! `constraints`: the inequality rows and their linearisation. `qp`: the
//! QP data, its assembly and Clarabel. `hessian`: making P positive
//! definite. `sqp`: warm start, feedback, line search, KKT residual and
//! the step driver. `tests`: finite-difference checks of the cost.

mod config;
mod constraints;
mod cost;
mod hessian;
mod prediction;
mod qp;
mod sqp;
#[cfg(test)]
mod tests;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use nalgebra::Vector3;

pub use config::{HessianApprox, NmpcConfig, NmpcError};

use constraints::{build_rows, groups};
use cost::TrackingCost;
use prediction::Prediction;
use qp::{QpObjective, QpShape, SpareShapes};
use sqp::Iterate;

use crate::{GrowthController, StepInput, StepReport};

/// The NMPC controller with its Clarabel workspace, built once.
pub struct Nmpc {
    cfg: NmpcConfig,
    /// Number of decision variables, 3N.
    n: usize,
    /// The objective of the OCP and the current reference window.
    cost: TrackingCost,
    /// Predicted tips and their Jacobians at the last evaluated plan.
    pred: Prediction,
    /// The plan being improved.
    iterate: Iterate,
    /// Obstacles of this step's slots (the active shape's obstacle rows),
    /// their indices, the obstacles by ascending `‖c‖ − r` and those keys.
    slots: Vec<sprout_common::Obstacle>,
    slot_ids: Vec<usize>,
    obstacle_order: Vec<usize>,
    obstacle_keys: Vec<f64>,
    /// The QP shape in use this step, and the others.
    qp: QpShape,
    spare: SpareShapes,
    /// P, c and the workspace that fills them.
    obj: QpObjective,
    /// n-vectors of scratch.
    work_n: Vec<f64>,
    work_n2: Vec<f64>,
    /// (q̂, u₋₁) the current c and b were built with.
    built_for: (Vector3<f64>, Vector3<f64>),
    /// Print SQP iteration traces to stderr (env `SPROUT_TRACE`, read once).
    trace: bool,
    /// [`NmpcConfig::base_blocked`]: every step reports `Infeasible`.
    base_blocked: bool,
    /// The step's deadline in ns after `epoch` (0: none), read by every
    /// Clarabel solver's termination callback at each interior-point
    /// iteration: a QP stops within one iteration of the time budget.
    deadline: Arc<AtomicU64>,
    epoch: Instant,
    /// RTI preparation done for the next step ([`GrowthController::prepare`]).
    prepared: Option<sqp::Prepared>,
    /// The window the preparation was built with.
    prepared_window: Vec<sprout_common::ReferencePoint>,
}

impl Nmpc {
    pub fn new(cfg: NmpcConfig) -> Result<Self, NmpcError> {
        cfg.validate()?;
        let nh = cfg.horizon;
        let n = 3 * nh;
        let cost = TrackingCost::new(cfg.weights, cfg.ts, nh, cfg.penalty);
        let obj = QpObjective::new(&cfg, &cost);
        let p_init = obj.initial_p(nh);
        // Every combination of row groups, built once.
        let n_obs = cfg.obstacles.len();
        let full = build_rows(&cfg, groups::ALL, n_obs);
        let mut nonempty_groups = 0u8;
        for g in [groups::TIP, groups::THETA, groups::PHI, groups::S_UPPER] {
            if build_rows(&cfg, groups::ALL & !g, n_obs).len() < full.len() {
                nonempty_groups |= g;
            }
        }
        let mut obstacle_order: Vec<usize> = (0..n_obs).collect();
        obstacle_order.sort_by(|&a, &b| {
            constraints::obstacle_key(&cfg.obstacles[a])
                .total_cmp(&constraints::obstacle_key(&cfg.obstacles[b]))
        });
        let obstacle_keys: Vec<f64> = obstacle_order
            .iter()
            .map(|&j| constraints::obstacle_key(&cfg.obstacles[j]))
            .collect();
        let deadline = Arc::new(AtomicU64::new(0));
        let epoch = Instant::now();
        let (qp, spare) = SpareShapes::build(&cfg, nonempty_groups, &p_init, &|| {
            let deadline = Arc::clone(&deadline);
            move |_: &_| {
                let d = deadline.load(Ordering::Relaxed);
                d != 0 && epoch.elapsed().as_nanos() as u64 > d
            }
        })?;
        Ok(Self {
            n,
            cost,
            pred: Prediction::new(cfg.model, nh),
            iterate: Iterate::new(n),
            qp,
            spare,
            obj,
            work_n: vec![0.0; n],
            work_n2: vec![0.0; n],
            built_for: (Vector3::zeros(), Vector3::zeros()),
            trace: std::env::var_os("SPROUT_TRACE").is_some(),
            base_blocked: cfg.base_blocked(),
            slots: cfg.obstacles.clone(),
            slot_ids: (0..n_obs).collect(),
            obstacle_order,
            obstacle_keys,
            deadline,
            epoch,
            prepared: None,
            prepared_window: vec![sprout_common::ReferencePoint::default(); nh],
            cfg,
        })
    }

    pub fn config(&self) -> &NmpcConfig {
        &self.cfg
    }

    /// Predicted plan: q_k for k = 1..N (after the last step).
    pub fn planned_configurations(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        self.iterate
            .x
            .chunks_exact(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
    }

    /// Rows of the QP in use (they change with the row groups needed).
    pub fn active_constraint_rows(&self) -> usize {
        self.qp.con.len()
    }

    /// Arm the QP deadline for a step that started at `start` (none
    /// without a time budget).
    fn arm_deadline(&self, start: Instant) {
        let ns = if self.cfg.time_budget > 0.0 {
            let at = start.duration_since(self.epoch).as_secs_f64() + self.cfg.time_budget;
            ((at * 1e9) as u64).max(1)
        } else {
            0
        };
        self.deadline.store(ns, Ordering::Relaxed);
    }

    /// Forget the previous plan (next step starts cold).
    pub fn reset(&mut self) {
        self.prepared = None;
        self.iterate.has_plan = false;
        self.qp.z.fill(0.0);
    }
}

impl GrowthController for Nmpc {
    fn step(&mut self, input: &StepInput<'_>) -> StepReport {
        self.solve_step(&input.q, &input.u_prev, input.window)
    }
    fn name(&self) -> &'static str {
        "nmpc"
    }
    fn reset(&mut self) {
        Nmpc::reset(self);
    }
    fn prepare(&mut self, input: &StepInput<'_>) {
        self.prepare_rti(&input.q, &input.u_prev, input.window);
    }
    fn predicted_tips(&self, out: &mut [Vector3<f64>]) -> usize {
        if !self.iterate.has_plan {
            return 0;
        }
        let mut n = 0;
        for (slot, q) in out.iter_mut().zip(self.planned_configurations()) {
            *slot = sprout_common::kinematics::forward(&q);
            n += 1;
        }
        n
    }
}
