//! What the NMPC is asked to solve: its configuration, the Hessian choice,
//! construction errors and the Clarabel settings every QP uses.

use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder};
pub use sprout_common::scenario::QpSolver;
use sprout_common::scenario::{
    AvoidMode, InputPenalty, MultiStart, PredictionModel, SolveMode, SweptRule,
};
use sprout_common::sections::{MAX_SECTIONS, SectionLayout, Shape};
use sprout_common::{Obstacle, Scenario, ShapeBounds, Weights};

/// Hessian used in the QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HessianApprox {
    /// Exact Lagrangian Hessian (exact model only), made positive definite
    /// only as far as needed: a proximal term along the active rows, then
    /// per-stage eigenvalue clipping, then a diagonal shift (see
    /// [`crate::nmpc`]).
    Exact,
    /// Gauss-Newton `2JᵀQJ`.
    GaussNewton,
}

/// Everything the NMPC needs, decoupled from the scenario file.
#[derive(Debug, Clone)]
pub struct NmpcConfig {
    /// Stages N of the OCP (inputs planned ahead).
    pub horizon: usize,
    /// The robot's sections (docs/model.md §7): the configuration has
    /// `layout.dof() = 2n + 1` entries.
    pub layout: SectionLayout,
    /// Sample time (s).
    pub ts: f64,
    /// How the tip is predicted (`exact` kinematics, or the report's
    /// `euler6`).
    pub model: PredictionModel,
    /// Whether the cost penalises u or Δu.
    pub penalty: InputPenalty,
    /// The tracking and input weights of the cost.
    pub weights: Weights,
    /// Bounds the OCP enforces, per configuration entry, for `layout`
    /// (e.g. `Bounds::for_layout(&layout)`, [`Scenario::shape_bounds`];
    /// [`ShapeBounds::unbounded`] for none). Entries past `layout.dof()`
    /// are ignored.
    pub bounds: ShapeBounds,
    /// Spheres the robot keeps out of (none when constraints are off).
    pub obstacles: Vec<Obstacle>,
    /// Radius around the tip kept clear of obstacles (m).
    pub tip_radius: f64,
    /// What the obstacle rows keep out: the whole body (docs/model.md §6) or the tip.
    pub avoid: AvoidMode,
    /// Radius of the body tube (m), for `avoid = body`.
    pub body_radius: f64,
    /// In body mode, how the applied segment q̂ → q_1 is kept clear
    /// (docs/model.md §6, `swept`): rows at its interior points with a
    /// certifying margin (the default), the swept row of its speed bound,
    /// or not at all.
    pub swept_rows: SweptRule,
    /// Converged SQP or real-time iteration.
    pub mode: SolveMode,
    /// The QP's Hessian (exact only with the exact model).
    pub hessian: HessianApprox,
    /// SQP iterations a step may take before it stops unconverged.
    pub max_sqp_iterations: usize,
    /// KKT residual (∞-norm) at which a plan counts as converged.
    pub kkt_tolerance: f64,
    /// Wall-time budget per step (s); 0 = none.
    pub time_budget: f64,
    /// Gap / feasibility tolerance of the QP solvers.
    pub qp_tolerance: f64,
    /// Interior-point iterations of each QP solver per QP.
    pub qp_max_iterations: u32,
    /// Which QP solver runs first.
    pub qp_solver: QpSolver,
    /// RTI: the banded solver's iteration cap per step (all its attempts
    /// together) past which it stops at the first feasible iterate; 0 =
    /// none.
    pub rti_qp_iterations: u32,
    /// Whether SQP steps also try other starts than the shifted warm start
    /// ([`crate::nmpc`], "Multi-start").
    pub multi_start: MultiStart,
    /// The actuators' known delay (s) the OCP's start is predicted over
    /// (0: none).
    pub actuation_delay: f64,
    /// The actuators' first-order lag τ (s) per input the OCP models
    /// (`lag`; entries past `layout.dof()` ignored; 0: an ideal input).
    pub actuator_lag: Shape,
}

impl NmpcConfig {
    /// The scenario's controller settings and effective bounds (obstacles
    /// only with `constraints = true`), the Hessian chosen by the model.
    pub fn from_scenario(s: &Scenario) -> Self {
        let c = &s.controller;
        Self {
            horizon: c.horizon,
            layout: s.layout(),
            ts: s.ts,
            model: c.model,
            penalty: c.penalty,
            weights: c.weights,
            bounds: s.shape_bounds(),
            obstacles: if c.constraints {
                s.obstacles.clone()
            } else {
                Vec::new()
            },
            tip_radius: s.tip_radius,
            avoid: s.avoid,
            body_radius: s.body_radius(),
            swept_rows: c.swept_rows,
            mode: c.mode,
            hessian: match c.model {
                PredictionModel::Exact => HessianApprox::Exact,
                PredictionModel::Euler6 => HessianApprox::GaussNewton,
            },
            max_sqp_iterations: c.max_sqp_iterations,
            kkt_tolerance: c.kkt_tolerance,
            time_budget: c.time_budget,
            qp_tolerance: 1e-11,
            qp_max_iterations: 100,
            qp_solver: c.qp_solver,
            rti_qp_iterations: c.rti_qp_iterations,
            multi_start: c.multi_start,
            actuation_delay: if c.compensate_delay {
                s.plant.actuators.delay
            } else {
                0.0
            },
            actuator_lag: Shape::from_fn(|i, _| {
                if c.compensate_lag && i < s.layout().dof() {
                    s.plant.actuators.lag_of(i)
                } else {
                    0.0
                }
            }),
        }
    }

    /// Check what the NMPC cannot be built with.
    pub(super) fn validate(&self) -> Result<(), NmpcError> {
        if self.horizon == 0 {
            return Err(NmpcError::ZeroHorizon);
        }
        if !(self.ts.is_finite() && self.ts > 0.0) {
            return Err(NmpcError::BadSampleTime(self.ts));
        }
        if self.model == PredictionModel::Euler6 && self.hessian == HessianApprox::Exact {
            return Err(NmpcError::ExactHessianEuler6);
        }
        let n = self.layout.sections();
        if !(1..=MAX_SECTIONS).contains(&n) {
            return Err(NmpcError::Sections(n));
        }
        if let Some(&tau) = self
            .actuator_lag
            .iter()
            .find(|t| !(t.is_finite() && **t >= 0.0))
        {
            return Err(NmpcError::BadLag(tau));
        }
        let dof = self.layout.dof();
        if self.swept_rows == SweptRule::Points
            && self.avoid == AvoidMode::Body
            && !self.obstacles.is_empty()
            && let Some(axis) = (0..dof)
                .find(|&i| !(self.bounds.u_min[i].is_finite() && self.bounds.u_max[i].is_finite()))
        {
            return Err(NmpcError::UnboundedBetweenSamples(axis));
        }
        if n > 1 {
            if self.model == PredictionModel::Euler6 {
                return Err(NmpcError::Euler6MultiSection(n));
            }
            if let Some(i) = (3..6).find(|&i| self.weights.q[i] != 0.0) {
                return Err(NmpcError::ConfigurationWeight {
                    index: i,
                    sections: n,
                });
            }
        }
        Ok(())
    }

    /// Whole-body avoidance is asked for and an obstacle contains the fixed
    /// base (σ = 0): no plan is feasible (docs/model.md §6).
    pub fn base_blocked(&self) -> bool {
        self.avoid == AvoidMode::Body
            && self
                .obstacles
                .iter()
                .any(|o| o.center_vector().norm() < o.radius + self.body_radius)
    }
}

/// Why the NMPC could not be built.
#[derive(Debug, thiserror::Error)]
pub enum NmpcError {
    /// There is no plan without a stage.
    #[error("horizon must be ≥ 1")]
    ZeroHorizon,
    /// The inputs are rates over `Ts`: it must be positive and finite.
    #[error("sample time must be > 0, got {0}")]
    BadSampleTime(f64),
    /// A lag is a time constant: finite and ≥ 0.
    #[error("actuator lag must be finite and ≥ 0 s, got {0}")]
    BadLag(f64),
    /// The interior points' margin bounds the motion of a step by the
    /// input bounds.
    #[error(
        "controller.swept_rows = \"points\" needs finite input bounds; input {0} is unbounded (bound it, or set swept_rows = \"off\")"
    )]
    UnboundedBetweenSamples(usize),
    /// `euler6`'s exact Hessian needs third derivatives of fk.
    #[error(
        "the exact Hessian needs third derivatives of fk with the euler6 model; use Gauss-Newton"
    )]
    ExactHessianEuler6,
    /// The cores exist for 1 to `MAX_SECTIONS` sections.
    #[error("{0} sections: the NMPC supports 1 to {MAX_SECTIONS}")]
    Sections(usize),
    /// `euler6` is the report's one-section model.
    #[error(
        "model = \"euler6\" is the report's one-section model; a robot of {0} sections needs model = \"exact\""
    )]
    Euler6MultiSection(usize),
    /// A configuration reference exists for one section only.
    #[error(
        "weights.q[{index}] must be 0 for a robot of {sections} sections (a configuration reference exists for one section only)"
    )]
    ConfigurationWeight {
        /// The entry of `weights.q` that is not 0.
        index: usize,
        /// The robot's sections.
        sections: usize,
    },
    /// Clarabel refused a QP shape's set-up (its dimensions or settings).
    #[error("Clarabel rejected the QP set-up: {0}")]
    Solver(#[from] clarabel::solver::SolverError),
}

/// Clarabel settings of every QP: no presolve, equilibration or refinement
/// (fixed patterns, solves start from scratch), the configured tolerances.
pub(super) fn qp_settings(cfg: &NmpcConfig) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .equilibrate_enable(false)
        .iterative_refinement_enable(false)
        .max_iter(cfg.qp_max_iterations)
        .tol_gap_abs(cfg.qp_tolerance)
        .tol_gap_rel(cfg.qp_tolerance)
        .tol_feas(cfg.qp_tolerance)
        .build()
        .expect("valid Clarabel settings")
}
