//! Nonlinear MPC of docs/model.md §3 as sequential quadratic programming; each QP on
//! the banded interior-point solver of `banded_qp.rs`, Clarabel when it
//! does not solve one.
//!
//! # Formulation
//! The configuration dynamics are pure integrators, so the inputs are
//! eliminated instead of the states: the decision vector is
//! `x = [q_1, …, q_N]` (NQ·N, NQ = 2n + 1 for n sections, docs/model.md §7) and `u_k = (q_{k+1} − q_k)/Ts` with `q_0 = q̂`.
//! There are no equality constraints; input bounds become two-entry rows,
//! the Δu penalty a banded quadratic. A lagging actuator's command is the
//! exact inverse of its lag along the plan (`lag`): linear in the plan and
//! the lag state, its rows reaching back to stage 1. Only `fk` (cost, tip bounds, obstacle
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
//! `avoid = "body"` (docs/model.md §6): per stage and obstacle one row
//! `min_σ ‖b(σ; q_k) − c‖ ≥ r + r_body` with the exact nearest point of the
//! body — over every section's arc for n > 1
//! (`sections::closest_body_point`) — linearised at it (Danskin);
//! with `NmpcConfig::swept_rows`, at stage 1 the swept row of `swept`
//! instead, which keeps the body clear over the applied segment q̂ → q_1;
//! `avoid = "tip"`: the tip row of docs/model.md §3. Per step, obstacles no plan
//! within the input bounds can reach over the horizon leave the QP (QP
//! shapes per obstacle-slot level, see `shapes::slot_levels`).
//!
//! # QP solver
//! The plan is stage-ordered and every row of A touches one stage or two
//! neighbouring ones, so an interior-point step's normal matrix
//! `P + AᵀWA` is banded: its half-bandwidth is 2·NQ (the Δu penalty
//! couples stages two apart; with the exact model nothing couples more).
//! `controller.qp_solver = "banded"` (the default) factors it by a band
//! Cholesky, `O(N·NQ²)` per iteration, where Clarabel's general LDLᵀ of
//! the whole KKT system costs more per step. A QP it does not solve (no
//! infeasibility certificate, iteration cap) goes to Clarabel with the same
//! data, which also certifies infeasibility; `"clarabel"` uses Clarabel
//! only. Both solve to `qp_tolerance` (1e-11); the banded solver may stop
//! "almost solved" with its residuals within 10⁴× of it and the gap within
//! 10×, where the normal equations' conditioning ends progress. The banded
//! solver starts warm where a neighbouring QP's solution is at hand: the
//! next SQP iteration from the previous QP's slacks and multipliers, a
//! step's first QP from the previous step's last one shifted by a stage (as
//! the plan is; only in the same QP shape and for the same obstacles), RTI's
//! feedback phase from the preparation's solve on the predicted state. A
//! warm start that stalls is retried from the same start lifted further
//! off the boundary, then cold (`banded_qp::warm`).
//!
//! # Real time
//! `NmpcCore::prepare` linearises and builds the QP around the shifted
//! previous plan; `NmpcCore::feedback` inserts the measured q̂ and u₋₁ (they
//! enter the exact-model QP linearly: only `c` and `b` change) and solves. RTI does one
//! prepare + feedback per sample; with [`Nmpc::prepare_rti`] (the live
//! controller calls it before the sampling instant, on the predicted state)
//! the step after the state arrives is the feedback phase only. Multi-start
//! in RTI (`starts`) happens in the preparation: one QP per start, the
//! feedback phase solving from the winner. A time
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
//! it is the 3×3 code (the n = 1 kinematics are the one-section functions
//! bit for bit). Every bound is per entry
//! (`ShapeBounds`); the body rows take the nearest point over every
//! section. `euler6` is the report's one-section model and is refused
//! for n > 1.
//!
//! # Layout
//! `config`: what to solve. `cost`: the objective and every derivative of
//! it. `lag`: each stage's command as a function of the plan. `actuation`:
//! the inputs sent (delay compensation, the lag state). `prediction`: the predicted tips and their Jacobians.
//! `rows`: the inequality rows and their order. `constraints`: their
//! values, linearisation and curvature. `swept`: the row of the applied
//! segment. `starts`: the multi-start. `reach`:
//! the row groups and obstacles a step's QP can leave out. `shapes`: the
//! QP shapes built at construction. `qp`: the QP data, its assembly and
//! the two solvers (`crate::banded_qp` is the banded one). `hessian`:
//! making P positive definite. `sqp`: warm start, line search and KKT
//! residual. `step`: one controller step, RTI's preparation and feedback
//! phases. `tests`: finite-difference checks of the cost;
//! `warm_start_tests`: the shifted first QP against a cold one.

mod actuation;
mod config;
mod constraints;
mod cost;
mod distance;
mod hessian;
mod lag;
mod prediction;
mod qp;
mod reach;
mod rows;
mod shapes;
mod sqp;
mod starts;
mod step;
mod swept;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_between;
#[cfg(test)]
mod tests_starts;
#[cfg(test)]
mod tests_swept;
#[cfg(test)]
mod warm_start_tests;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clarabel::solver::DefaultInfo;
use nalgebra::Vector3;
use sprout_common::sections::{self, SectionLayout, Shape};

pub use actuation::{
    LagTrack, SENT_INPUTS, SentInputs, delay_compensated, delay_compensated_lagged,
};
pub use config::{HessianApprox, NmpcConfig, NmpcError, QpSolver};

use constraints::build_rows;
use cost::TrackingCost;
use lag::InputMap;
use prediction::{Prediction, Q};
use qp::{QpObjective, QpShape};
use reach::{ObstacleSlots, RowGroups};
use shapes::{ShapeKey, SpareShapes};
use sqp::Iterate;
use starts::Starts;
use step::RtiPreparation;

use crate::{GrowthController, StepInput, StepReport};

/// The time budget of a step as a deadline every QP solver checks at each
/// interior-point iteration, so a QP stops within one iteration of it: in
/// ns after `epoch` (0: none), shared with every Clarabel solver's
/// termination callback.
struct Deadline {
    at_ns: Arc<AtomicU64>,
    epoch: Instant,
}

impl Deadline {
    fn new() -> Self {
        Self {
            at_ns: Arc::new(AtomicU64::new(0)),
            epoch: Instant::now(),
        }
    }

    /// Arm it `budget` seconds after `start` (disarmed when `budget` is 0).
    fn arm(&self, start: Instant, budget: f64) {
        let ns = if budget > 0.0 {
            let at = start.duration_since(self.epoch).as_secs_f64() + budget;
            ((at * 1e9) as u64).max(1)
        } else {
            0
        };
        self.at_ns.store(ns, Ordering::Relaxed);
    }

    /// No deadline until the next [`Self::arm`].
    fn disarm(&self) {
        self.at_ns.store(0, Ordering::Relaxed);
    }

    /// Whether the deadline as armed now has passed, for the banded solver.
    fn expiry(&self) -> impl Fn() -> bool + use<> {
        let d = self.at_ns.load(Ordering::Relaxed);
        let epoch = self.epoch;
        move || d != 0 && epoch.elapsed().as_nanos() as u64 > d
    }

    /// Clarabel's termination callback: reads the deadline at every call.
    fn callback(&self) -> impl FnMut(&DefaultInfo<f64>) -> bool + Send + Sync + 'static {
        let at_ns = Arc::clone(&self.at_ns);
        let epoch = self.epoch;
        move |_: &_| {
            let d = at_ns.load(Ordering::Relaxed);
            d != 0 && epoch.elapsed().as_nanos() as u64 > d
        }
    }
}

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
    /// The obstacles behind this step's obstacle rows.
    obstacles: ObstacleSlots,
    /// The QP shape in use this step, and the others.
    qp: QpShape<NQ>,
    spare: SpareShapes<NQ>,
    /// P, c and the workspace that fills them.
    obj: QpObjective<NQ>,
    /// n-vectors of scratch.
    work_n: Vec<f64>,
    work_n2: Vec<f64>,
    /// (q̂, u₋₁, â) the current c and b were built with.
    built_for: (Q<NQ>, Q<NQ>, Q<NQ>),
    /// The commands as functions of the plan (`lag`), and the lag state â
    /// of this step ([`NmpcCore::set_lag_state`]; zero for ideal inputs).
    input_map: InputMap<NQ>,
    lag: Q<NQ>,
    /// Print SQP iteration traces to stderr (env `SPROUT_TRACE`, read once).
    trace: bool,
    /// Retries and repairs since the last report.
    tally: crate::StepTally,
    /// [`NmpcConfig::base_blocked`]: every step reports `Infeasible`.
    base_blocked: bool,
    deadline: Deadline,
    /// RTI preparation done for the next step ([`GrowthController::prepare`]).
    rti: RtiPreparation<NQ>,
    /// The shape whose banded solver solved the last step's last QP: the
    /// next step's first QP in that shape starts from it, shifted.
    banded_key: Option<ShapeKey>,
    /// The other starts of a step and the best plan among them.
    starts: Starts,
}

impl<const NQ: usize> NmpcCore<NQ> {
    fn new(cfg: NmpcConfig) -> Result<Self, NmpcError> {
        debug_assert_eq!(NQ, cfg.layout.dof());
        let nh = cfg.horizon;
        let n = NQ * nh;
        let input_map = InputMap::<NQ>::for_config(&cfg);
        let cost = TrackingCost::new(cfg.layout, cfg.weights, &input_map, nh, cfg.penalty);
        let mut obj = QpObjective::new(&cfg, &cost);
        let p_init = obj.initial_p(nh);
        let nonempty = nonempty_groups(&cfg);
        let deadline = Deadline::new();
        let (qp, spare) = SpareShapes::build(&cfg, nonempty, &p_init, &|| deadline.callback())?;
        // The full shape has the most rows: the augmented-row list never
        // grows in a step.
        obj.aug_rows.reserve_exact(qp.z.len());
        let starts = Starts::new(n, qp.z.len());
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
            built_for: (Q::<NQ>::zeros(), Q::<NQ>::zeros(), Q::<NQ>::zeros()),
            input_map,
            lag: Q::<NQ>::zeros(),
            trace: std::env::var_os("SPROUT_TRACE").is_some(),
            tally: crate::StepTally::default(),
            base_blocked: cfg.base_blocked(),
            obstacles: ObstacleSlots::new(&cfg.obstacles),
            deadline,
            rti: RtiPreparation::new(nh),
            banded_key: None,
            starts,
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

    /// Forget the previous plan (next step starts cold).
    fn reset(&mut self) {
        self.rti.discard();
        self.iterate.has_plan = false;
        self.qp.z.fill(0.0);
        // The banded solver's last solution belongs to the forgotten plan.
        self.banded_key = None;
    }

    /// The actuators' lag state â where the next step or preparation starts.
    fn set_lag_state(&mut self, lag: &Q<NQ>) {
        self.lag = *lag;
        self.cost.set_lag_state(lag);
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

/// The row groups that have rows at all: leaving one out removes rows.
fn nonempty_groups(cfg: &NmpcConfig) -> RowGroups {
    let n_obs = cfg.obstacles.len();
    let full = build_rows(cfg, RowGroups::ALL, n_obs).len();
    let mut nonempty = RowGroups::NONE;
    for g in RowGroups::EACH {
        if build_rows(cfg, RowGroups::ALL.without(g), n_obs).len() < full {
            nonempty = nonempty | g;
        }
    }
    nonempty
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

/// The NMPC controller of docs/model.md §3 for a robot of any number of sections
/// (docs/model.md §7), with its Clarabel workspace, built once.
pub struct Nmpc {
    core: Core,
    /// `NmpcConfig::actuation_delay`, and the bounds its prediction stays in.
    delay: f64,
    bounds: sprout_common::ShapeBounds,
    /// The inputs sent before this step, newest first (`u_prev` of the
    /// steps so far): a delay longer than Ts still has older ones acting.
    sent: SentInputs,
    /// The lag state of `NmpcConfig::actuator_lag` where each step starts.
    lag: LagTrack,
}

impl Nmpc {
    /// Sizes everything and sets up every QP shape now, so that a step
    /// allocates nothing; fails on a configuration it cannot solve.
    pub fn new(cfg: NmpcConfig) -> Result<Self, NmpcError> {
        cfg.validate()?;
        let (delay, bounds, ts) = (cfg.actuation_delay, cfg.bounds, cfg.ts);
        let lag = LagTrack::new(&cfg.actuator_lag, ts);
        let core = match cfg.layout.sections() {
            1 => Core::N3(Box::new(NmpcCore::new(cfg)?)),
            2 => Core::N5(Box::new(NmpcCore::new(cfg)?)),
            3 => Core::N7(Box::new(NmpcCore::new(cfg)?)),
            4 => Core::N9(Box::new(NmpcCore::new(cfg)?)),
            n => return Err(NmpcError::Sections(n)),
        };
        Ok(Self {
            core,
            delay,
            bounds,
            sent: SentInputs::new(ts),
            lag,
        })
    }

    /// What it was built with (horizon, bounds, obstacles: for callers that
    /// size buffers or draw the plan).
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

    /// Forget the previous plan (next step starts cold) and the inputs
    /// sent: the actuators are taken to be at rest (a new run, or the end
    /// of a hold at u = 0).
    pub fn reset(&mut self) {
        self.sent.clear();
        self.lag.clear();
        with_core!(&mut self.core, |c| c.reset())
    }

    /// One controller sample (see [`GrowthController::step`]): q̂ and u₋₁
    /// as [`Shape`]s of the robot's layout; the actuators' lag state as the
    /// inputs given to [`GrowthController::step`] left it.
    pub fn solve_step(
        &mut self,
        q_hat: &Shape,
        u_prev: &Shape,
        window: &[sprout_common::ReferencePoint],
    ) -> StepReport {
        let lag = self.lag.state();
        with_core!(&mut self.core, |c| {
            let (q, u) = (from_shape(&**c, q_hat), from_shape(&**c, u_prev));
            c.set_lag_state(&from_shape(&**c, &lag));
            let mut report = c.solve_step(&q, &u, window);
            report.tally = Some(std::mem::take(&mut c.tally));
            report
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
        let lag = self.lag.after(u_pred);
        with_core!(&mut self.core, |c| {
            let (q, u) = (from_shape(&**c, q_pred), from_shape(&**c, u_pred));
            c.set_lag_state(&from_shape(&**c, &lag));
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
        if self.lag.lags() {
            self.lag.push(&input.u_prev);
        }
        let q0 = if self.delay > 0.0 {
            self.sent.push(input.u_prev);
            if self.lag.lags() {
                delay_compensated_lagged(&input.q, &self.sent, &self.lag, self.delay, &self.bounds)
            } else {
                delay_compensated(&input.q, &self.sent, self.delay, &self.bounds)
            }
        } else {
            input.q
        };
        self.solve_step(&q0, &input.u_prev, input.window)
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
