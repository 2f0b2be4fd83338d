//! The scenario's `[controller]` table: which controller, its OCP and its
//! solver.

use serde::{Deserialize, Serialize};

use super::planner::PlannerEnabled;
use crate::types::Weights;

/// Which controller closes the loop (`controller.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The NMPC of docs/model.md §3.
    #[default]
    Nmpc,
    /// The Jacobian-transpose baseline it is compared against.
    Jacobian,
}

/// How much of the OCP is solved each sample (`controller.mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SolveMode {
    /// Iterate SQP to the KKT tolerance each sample.
    #[default]
    Sqp,
    /// Real-time iteration: one QP per sample.
    Rti,
}

/// The model the OCP predicts with (`controller.model`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum PredictionModel {
    /// `q⁺ = q + Ts u`, `p = fk(q)`: consistent with the plant.
    #[default]
    Exact,
    /// The report's 6-state model with explicit Euler on p.
    Euler6,
}

/// What the input weights `R` penalise (`controller.penalty`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum InputPenalty {
    /// Penalise `u_k − u_{k−1}`.
    #[default]
    DeltaU,
    /// Penalise `u_k`.
    U,
}

/// The `[controller]` table; every key optional (see the defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSpec {
    /// Which controller.
    pub kind: ControllerKind,
    /// Prediction horizon N (samples), at most the reference window's
    /// `MAX_HORIZON`.
    pub horizon: usize,
    /// SQP to convergence or one real-time iteration per sample.
    pub mode: SolveMode,
    /// The prediction model.
    pub model: PredictionModel,
    /// What the input weights penalise.
    pub penalty: InputPenalty,
    /// `false` drops every bound in controller and plant (docs/model.md §3).
    pub constraints: bool,
    /// The OCP's diagonal weights.
    pub weights: Weights,
    /// Diagonal gain K of the Jacobian baseline.
    pub jacobian_gain: [f64; 3],
    /// SQP iterations at most per sample (SQP mode).
    pub max_sqp_iterations: usize,
    /// KKT residual (∞-norm) that counts as converged.
    pub kkt_tolerance: f64,
    /// Per-step time budget for the solver (s); 0 = no limit.
    pub time_budget: f64,
    /// The QP solver of each SQP iteration.
    pub qp_solver: QpSolver,
    /// RTI: interior-point iterations after which a step's QP may stop
    /// unsolved, at the first iterate that keeps every row of q₁ and has
    /// settled on it (the next steps carry on from it; docs/controller.md,
    /// "RTI's iteration cap"); 0 = run every QP to its tolerance.
    pub rti_qp_iterations: u32,
    /// Whether a step is also solved from other starts than the shifted
    /// warm start (SQP; RTI with one QP per start before the sample;
    /// docs/controller.md, "Multi-start").
    pub multi_start: MultiStart,
    /// In body mode, how the body is kept clear along the applied segment
    /// q̂ → q_1 as well as at the stages (docs/controller.md, "Between the
    /// samples"); ignored in tip mode.
    pub swept_rows: SweptRule,
    /// Start the OCP from the state predicted over `plant.actuators.delay`
    /// with the input already sent (it still drives the robot that long).
    pub compensate_delay: bool,
    /// Model the lag of `plant.actuators.lag` in the OCP: the command it
    /// plans is what the lagging actuator needs to move the robot along
    /// the plan (docs/controller.md, "Actuator lag").
    pub compensate_lag: bool,
}

/// `controller.swept_rows`: how the applied motion between two samples is
/// kept clear (docs/model.md §6). `true` is `"bound"`, `false` `"off"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SweptRule {
    /// Rows at interior points of the segment, every row's radius grown
    /// by a margin that certifies the gaps between them.
    #[default]
    Points,
    /// One row per obstacle on the speed bound of the whole segment.
    Bound,
    /// Only the stages are kept clear.
    Off,
}

impl<'de> Deserialize<'de> for SweptRule {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Given {
            Flag(bool),
            Name(String),
        }
        match Given::deserialize(de)? {
            Given::Flag(true) => Ok(SweptRule::Bound),
            Given::Flag(false) => Ok(SweptRule::Off),
            Given::Name(n) => n
                .parse()
                .map_err(|e| serde::de::Error::custom(format!("{e} (or true, false)"))),
        }
    }
}

impl std::str::FromStr for SweptRule {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "points" => Ok(SweptRule::Points),
            "bound" => Ok(SweptRule::Bound),
            "off" => Ok(SweptRule::Off),
            other => Err(format!(
                "expected \"points\", \"bound\" or \"off\", got \"{other}\""
            )),
        }
    }
}

/// `controller.multi_start`: `"auto"`, `true` or `false`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MultiStart {
    /// Where the OCP is nonconvex in a way a start can change: an obstacle
    /// within reach of the horizon, or some φ on its bound in the plan.
    #[default]
    Auto,
    /// Every SQP step.
    On,
    /// Never: the shifted warm start only.
    Off,
}

impl Serialize for MultiStart {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let same = match self {
            MultiStart::Auto => PlannerEnabled::Auto,
            MultiStart::On => PlannerEnabled::On,
            MultiStart::Off => PlannerEnabled::Off,
        };
        same.serialize(ser)
    }
}

impl<'de> Deserialize<'de> for MultiStart {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        // The same "auto" / true / false values as `planner.enabled`.
        Ok(match PlannerEnabled::deserialize(de)? {
            PlannerEnabled::Auto => MultiStart::Auto,
            PlannerEnabled::On => MultiStart::On,
            PlannerEnabled::Off => MultiStart::Off,
        })
    }
}

/// The QP solver of each SQP iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum QpSolver {
    /// A banded interior-point solver (cost per iteration linear in the
    /// horizon: the stage-ordered plan's normal matrix is banded), with
    /// Clarabel for any QP it does not solve.
    #[default]
    Banded,
    /// Clarabel only (general sparse LDLᵀ).
    Clarabel,
}

impl Default for ControllerSpec {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Nmpc,
            horizon: 10,
            mode: SolveMode::Sqp,
            model: PredictionModel::Exact,
            penalty: InputPenalty::DeltaU,
            constraints: true,
            weights: Weights::default(),
            jacobian_gain: [1.0; 3],
            max_sqp_iterations: 20,
            kkt_tolerance: 1e-6,
            time_budget: 0.0,
            qp_solver: QpSolver::Banded,
            rti_qp_iterations: 4,
            multi_start: MultiStart::Auto,
            swept_rows: SweptRule::default(),
            compensate_delay: true,
            compensate_lag: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(value: &str) -> Result<SweptRule, String> {
        #[derive(Deserialize)]
        struct T {
            swept_rows: SweptRule,
        }
        toml::from_str::<T>(&format!("swept_rows = {value}"))
            .map(|t| t.swept_rows)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn swept_rows_takes_the_rule_names_and_the_old_flags() {
        assert_eq!(rule("\"points\""), Ok(SweptRule::Points));
        assert_eq!(rule("\"bound\""), Ok(SweptRule::Bound));
        assert_eq!(rule("\"off\""), Ok(SweptRule::Off));
        assert_eq!(rule("true"), Ok(SweptRule::Bound));
        assert_eq!(rule("false"), Ok(SweptRule::Off));
        assert_eq!(SweptRule::default(), SweptRule::Points);
        let err = rule("\"pointz\"").unwrap_err();
        assert!(
            err.contains("expected \"points\", \"bound\" or \"off\", got \"pointz\""),
            "{err}"
        );
        assert!(rule("3").is_err());
    }
}
