//! What the NMPC is asked to solve: its configuration, the Hessian choice,
//! construction errors and the Clarabel settings every QP uses.

use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder};
pub use sprout_common::scenario::QpSolver;
use sprout_common::scenario::{AvoidMode, InputPenalty, PredictionModel, SolveMode};
use sprout_common::sections::{MAX_SECTIONS, SectionLayout};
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
    pub horizon: usize,
    /// The robot's sections (SPEC §7): the configuration has
    /// `layout.dof() = 2n + 1` entries.
    pub layout: SectionLayout,
    /// Sample time (s).
    pub ts: f64,
    pub model: PredictionModel,
    pub penalty: InputPenalty,
    pub weights: Weights,
    /// Bounds the OCP enforces, per configuration entry, for `layout`
    /// (e.g. `Bounds::for_layout(&layout)`, [`Scenario::shape_bounds`];
    /// [`ShapeBounds::unbounded`] for none). Entries past `layout.dof()`
    /// are ignored.
    pub bounds: ShapeBounds,
    pub obstacles: Vec<Obstacle>,
    pub tip_radius: f64,
    /// What the obstacle rows keep out: the whole body (SPEC §6) or the tip.
    pub avoid: AvoidMode,
    /// Radius of the body tube (m), for `avoid = body`.
    pub body_radius: f64,
    pub mode: SolveMode,
    pub hessian: HessianApprox,
    pub max_sqp_iterations: usize,
    pub kkt_tolerance: f64,
    /// Wall-time budget per step (s); 0 = none.
    pub time_budget: f64,
    /// Gap / feasibility tolerance of the QP solvers.
    pub qp_tolerance: f64,
    pub qp_max_iterations: u32,
    /// Which QP solver runs first.
    pub qp_solver: QpSolver,
}

impl NmpcConfig {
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
    /// base (σ = 0): no plan is feasible (SPEC §6).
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
    #[error("horizon must be ≥ 1")]
    ZeroHorizon,
    #[error("sample time must be > 0, got {0}")]
    BadSampleTime(f64),
    #[error(
        "the exact Hessian needs third derivatives of fk with the euler6 model; use Gauss-Newton"
    )]
    ExactHessianEuler6,
    #[error("{0} sections: the NMPC supports 1 to {MAX_SECTIONS}")]
    Sections(usize),
    #[error(
        "model = \"euler6\" is the report's one-section model; a robot of {0} sections needs model = \"exact\""
    )]
    Euler6MultiSection(usize),
    #[error(
        "weights.q[{index}] must be 0 for a robot of {sections} sections (a configuration reference exists for one section only)"
    )]
    ConfigurationWeight { index: usize, sections: usize },
    #[error("Clarabel rejected the QP set-up: {0}")]
    Solver(String),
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
