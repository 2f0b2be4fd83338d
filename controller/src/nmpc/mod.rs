//! Nonlinear MPC of SPEC §3 as sequential quadratic programming; each QP on
//! the banded interior-point solver of `banded_qp.rs`, Clarabel when it
//! does not solve one.
//!
//! # Formulation
//! The configuration dynamics are pure integrators, so the inputs are
//! eliminated instead of the states: the decision vector is
//! `x = [q_1, …, q_N]` (NQ·N, NQ = 2n + 1 for n sections, SPEC §7) and `u_k = (q_{k+1} − q_k)/Ts` with `q_0 = q̂`.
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
//! obstacles and bounds lies along their normals; the share of the
//! proximal term in those rows' QP multipliers is taken back out before
//! they weight the next Hessian), else with each stage block's negative
//! eigenvalues clipped, else a diagonal shift.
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
//! body — over every section's arc for n > 1
//! (`sections::closest_body_point`) — linearised at it (Danskin);
//! `avoid = "tip"`: the tip row of SPEC §3. Per step, obstacles no plan
//! within the input bounds can reach over the horizon leave the QP (QP
//! shapes per obstacle-slot level, see `qp::slot_levels`).
//!
//! # QP solver
//! The plan is stage-ordered and every row of A touches one stage or two
//! neighbouring ones, so an interior-point step's normal matrix
//! `P + AᵀWA` is banded (half-bandwidth 2·NQ): `controller.qp_solver =
//! "banded"` (the default) factors it by a band Cholesky, `O(N·NQ²)` per
//! iteration where Clarabel's general LDLᵀ of the whole KKT system costs
//! 1.7–2.5× more per step at N = 20. A QP it does not solve (no
//! infeasibility certificate, iteration cap) goes to Clarabel with the same
//! data, which also certifies infeasibility; `"clarabel"` uses Clarabel
//! only. Both solve to `qp_tolerance` (1e-11); the banded solver may stop
//! "almost solved" within 10⁴× of it, where the normal equations'
//! conditioning ends progress. The banded solver starts warm where a
//! neighbouring QP's solution is at hand: the next SQP iteration from the
//! previous QP's slacks and multipliers, a step's first QP from the
//! previous step's last one shifted by a stage (as the plan is; only in the
//! same QP shape and for the same obstacles), RTI's feedback phase from
//! the preparation's solve on the predicted state. A warm start that
//! stalls is retried from the same start lifted further off the
//! boundary, then cold (`banded_qp::WARM_FLOOR`).
//!
//! # Real time
//! `NmpcCore::prepare` linearises and builds the QP around the shifted previous
//! plan; `Nmpc::feedback` inserts the measured q̂ and u₋₁ (they enter the
//! exact-model QP linearly: only `q` and `b` change) and solves. RTI does one
//! prepare + feedback per sample; with [`Nmpc::prepare_rti`] (the live
//! controller calls it before the sampling instant, on the predicted state)
//! the step after the state arrives is the feedback phase only. A time
//! budget reaches both QP solvers as a deadline checked at every
//! interior-point iteration (no allocation); SQP iterates until the KKT
//! residual of the NLP (stationarity, primal feasibility, complementarity;
//! ∞-norm) is below the tolerance.
//!
//! # Allocation
//! Everything is sized at construction, where every QP shape is also solved
//! once by Clarabel. After that a step allocates nothing itself, nor does
//! the banded solver; Clarabel 0.11.1 (the fallback) makes exactly one
//! allocation per QP solve as published (its timer tree), which the
//! workspace's patched copy removes. The root-package test
//! `tests/no_alloc.rs` checks it.
//!
//! # Sections
//! The internals are generic over the configuration dimension
//! `const NQ: usize` (`NmpcCore<NQ>`: stage blocks NQ×NQ, task Jacobians
//! 3×NQ, kinematics from `sprout_common::sections`), sized once at
//! construction. [`Nmpc`] is one type over NQ = 3, 5, 7, 9 (an enum of
//! boxed cores, chosen from the layout in [`Nmpc::new`]); for one section
//! it is exactly the 3×3 code it was (the n = 1 kinematics are the
//! one-section functions bit for bit). Every bound is per entry
//! (`ShapeBounds`); the body rows take the nearest point over every
//! section. `euler6` is the report's one-section model and is refused
//! for n > 1.
//!
//! # Layout
//! `config`: what to solve. `cost`: the objective and every derivative of
//! it. `prediction`: the predicted tips and their Jacobians.
//! `constraints`: the inequality rows and their linearisation. `qp`: the
//! QP data, its assembly and the two solvers (`crate::banded_qp` is the
//! banded one). `hessian`: making P positive
//! definite. `sqp`: warm start, feedback, line search, KKT residual and
//! the step driver. `tests`: finite-difference checks of the cost;
//! `warm_start_tests`: the shifted first QP against a cold one.

mod config;
mod constraints;
mod cost;
mod hessian;
mod prediction;
mod qp;
mod sqp;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod warm_start_tests;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use nalgebra::Vector3;
use sprout_common::sections::{self, SectionLayout, Shape};

pub use config::{HessianApprox, NmpcConfig, NmpcError, QpSolver};

use constraints::{build_rows, groups};
use cost::TrackingCost;
use prediction::{Prediction, Q};
use qp::{QpObjective, QpShape, SpareShapes};
use sqp::Iterate;

use crate::{GrowthController, StepInput, StepReport};

/// The NMPC of a robot with `NQ = 2n + 1` configuration entries and its
/// Clarabel workspace, built once.
pub(crate) struct NmpcCore<const NQ: usize> {
    cfg: NmpcConfig,
    /// Number of decision variables, NQ·N.
    n: usize,
    /// The objective of the OCP and the current reference window.
    cost: TrackingCost<NQ>,
    /// Predicted tips and their Jacobians at the last evaluated plan.
    pred: Prediction<NQ>,
    /// The plan being improved.
    iterate: Iterate,
    /// Obstacles of this step's slots (the active shape's obstacle rows),
    /// their indices, the obstacles by ascending `‖c‖ − r` and those keys.
    slots: Vec<sprout_common::Obstacle>,
    slot_ids: Vec<usize>,
    obstacle_order: Vec<usize>,
    obstacle_keys: Vec<f64>,
    /// The QP shape in use this step, and the others.
    qp: QpShape<NQ>,
    spare: SpareShapes<NQ>,
    /// P, c and the workspace that fills them.
    obj: QpObjective<NQ>,
    /// n-vectors of scratch.
    work_n: Vec<f64>,
    work_n2: Vec<f64>,
    /// (q̂, u₋₁) the current c and b were built with.
    built_for: (Q<NQ>, Q<NQ>),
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
    prepared: Option<sqp::Prepared<NQ>>,
    /// The window the preparation was built with.
    prepared_window: Vec<sprout_common::ReferencePoint>,
    /// The shape (key) whose banded solver solved the last step's last QP:
    /// the next step's first QP in that shape starts from it, shifted.
    banded_key: Option<(usize, u8)>,
}

impl<const NQ: usize> NmpcCore<NQ> {
    fn new(cfg: NmpcConfig) -> Result<Self, NmpcError> {
        debug_assert_eq!(NQ, cfg.layout.dof());
        let nh = cfg.horizon;
        let n = NQ * nh;
        let cost = TrackingCost::new(cfg.layout, cfg.weights, cfg.ts, nh, cfg.penalty);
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
        // The full shape has the most rows: the augmented-row list never
        // grows in a step.
        let mut obj = obj;
        obj.aug_rows.reserve_exact(qp.z.len());
        Ok(Self {
            n,
            cost,
            pred: Prediction::new(cfg.layout, cfg.model, nh),
            iterate: Iterate::new(n),
            qp,
            spare,
            obj,
            work_n: vec![0.0; n],
            work_n2: vec![0.0; n],
            built_for: (Q::<NQ>::zeros(), Q::<NQ>::zeros()),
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
            banded_key: None,
            cfg,
        })
    }

    /// The plan's q_k (k = 1..N) as a [`Shape`].
    fn planned(&self, k: usize) -> Shape {
        sqp::to_shape(&prediction::q_at(&self.iterate.x, &Q::<NQ>::zeros(), k))
    }

    /// fk of the plan's q_k (k = 1..N).
    fn planned_tip(&self, k: usize) -> Vector3<f64> {
        let q = prediction::q_at(&self.iterate.x, &Q::<NQ>::zeros(), k);
        sections::tip(&self.cfg.layout, &q)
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
    fn reset(&mut self) {
        self.prepared = None;
        self.iterate.has_plan = false;
        self.qp.z.fill(0.0);
        // The banded solver's last solution belongs to the forgotten plan.
        self.banded_key = None;
    }

    /// The first NQ entries of a [`Shape`]; a non-finite entry past them
    /// (the padding must be zero) poisons the result, so a bad measurement
    /// is rejected like any other.
    fn from_shape(v: &Shape) -> Q<NQ> {
        let mut q = Q::<NQ>::from_fn(|i, _| v[i]);
        if v.iter().skip(NQ).any(|x| !x.is_finite()) {
            q[0] = f64::NAN;
        }
        q
    }
}

/// The cores by configuration dimension.
enum Core {
    N3(Box<NmpcCore<3>>),
    N5(Box<NmpcCore<5>>),
    N7(Box<NmpcCore<7>>),
    N9(Box<NmpcCore<9>>),
}

/// `$body` with `$c` bound to the core, whatever its dimension.
macro_rules! with_core {
    ($self:expr, |$c:ident| $body:expr) => {
        match $self {
            Core::N3($c) => $body,
            Core::N5($c) => $body,
            Core::N7($c) => $body,
            Core::N9($c) => $body,
        }
    };
}

/// The NMPC controller of SPEC §3 for a robot of any number of sections
/// (SPEC §7), with its Clarabel workspace, built once.
pub struct Nmpc {
    core: Core,
}

impl Nmpc {
    pub fn new(cfg: NmpcConfig) -> Result<Self, NmpcError> {
        cfg.validate()?;
        let core = match cfg.layout.sections() {
            1 => Core::N3(Box::new(NmpcCore::new(cfg)?)),
            2 => Core::N5(Box::new(NmpcCore::new(cfg)?)),
            3 => Core::N7(Box::new(NmpcCore::new(cfg)?)),
            4 => Core::N9(Box::new(NmpcCore::new(cfg)?)),
            n => return Err(NmpcError::Sections(n)),
        };
        Ok(Self { core })
    }

    pub fn config(&self) -> &NmpcConfig {
        with_core!(&self.core, |c| &c.cfg)
    }

    /// The robot's section layout.
    pub fn layout(&self) -> SectionLayout {
        self.config().layout
    }

    /// Predicted plan: q_k for k = 1..N (after the last step), as
    /// [`Shape`]s (zero past `2n + 1`).
    pub fn planned_configurations(&self) -> impl Iterator<Item = Shape> + '_ {
        (1..=self.config().horizon).map(move |k| with_core!(&self.core, |c| c.planned(k)))
    }

    /// Predicted tip positions p_1..p_N of the current plan (fk of
    /// [`Self::planned_configurations`]; computed on each call, N forward
    /// kinematics, no allocation).
    pub fn planned_tips(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        (1..=self.config().horizon).map(move |k| with_core!(&self.core, |c| c.planned_tip(k)))
    }

    /// Whether there is a plan (false before the first step, after a
    /// reset, and after a step that fell back to u = 0).
    pub fn has_plan(&self) -> bool {
        with_core!(&self.core, |c| c.iterate.has_plan)
    }

    /// Rows of the QP in use (they change with the row groups needed).
    pub fn active_constraint_rows(&self) -> usize {
        with_core!(&self.core, |c| c.qp.con.len())
    }

    /// Forget the previous plan (next step starts cold).
    pub fn reset(&mut self) {
        with_core!(&mut self.core, |c| c.reset())
    }

    /// One controller sample (see [`GrowthController::step`]): q̂ and u₋₁
    /// as [`Shape`]s of the robot's layout.
    pub fn solve_step(
        &mut self,
        q_hat: &Shape,
        u_prev: &Shape,
        window: &[sprout_common::ReferencePoint],
    ) -> StepReport {
        with_core!(&mut self.core, |c| {
            let (q, u) = (from_shape(&**c, q_hat), from_shape(&**c, u_prev));
            c.solve_step(&q, &u, window)
        })
    }

    /// RTI preparation on the predicted state (see
    /// [`GrowthController::prepare`]).
    pub fn prepare_rti(
        &mut self,
        q_pred: &Shape,
        u_pred: &Shape,
        window: &[sprout_common::ReferencePoint],
    ) {
        with_core!(&mut self.core, |c| {
            let (q, u) = (from_shape(&**c, q_pred), from_shape(&**c, u_pred));
            c.prepare_rti(&q, &u, window)
        })
    }
}

/// [`NmpcCore::from_shape`] with NQ taken from the core.
fn from_shape<const NQ: usize>(_: &NmpcCore<NQ>, v: &Shape) -> Q<NQ> {
    NmpcCore::<NQ>::from_shape(v)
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
        if !self.has_plan() {
            return 0;
        }
        let mut n = 0;
        for (slot, p) in out.iter_mut().zip(self.planned_tips()) {
            *slot = p;
            n += 1;
        }
        n
    }
}
