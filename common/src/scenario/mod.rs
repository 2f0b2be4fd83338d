//! The scenario file: one TOML document describes a whole experiment.
//!
//! Every table rejects unknown keys; [`Scenario::validate`] checks the values
//! and names the offending key.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::sections::{MAX_SECTIONS, SectionLayout, Shape};
use crate::types::{Bounds, Obstacle, ShapeBounds};

mod controller;
mod initial;
pub mod planner;
mod sensors;
mod validate;

pub use controller::{
    ControllerKind, ControllerSpec, InputPenalty, MultiStart, PredictionModel, QpSolver, SolveMode,
    SweptRule,
};
pub use initial::{InitialShape, PerSection};
pub use sensors::{EncoderSpec, EstimatorSpec, MAX_MEASUREMENT_AGE, SensorSpec, TrackerSpec};

/// Largest horizon a [`ReferenceWindow`](crate) can carry over IPC.
pub const MAX_HORIZON: usize = 64;

/// One experiment: robot, obstacles, reference, controller and plant, as
/// read from a scenario file and checked by [`Scenario::validate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short identifier (used in output and service names).
    pub name: String,
    /// One line for `sprout list` and reports.
    #[serde(default)]
    pub description: String,
    /// Controller sample time `Ts` (s).
    #[serde(default = "default_ts")]
    pub ts: f64,
    /// Run length (s). Goal-reaching runs may stop earlier.
    pub duration: f64,
    /// Stop at the first sample where ‖p − goal‖ < tolerance (docs/model.md §5).
    #[serde(default)]
    pub stop_at_goal: bool,
    /// The goal distance (m) that counts as reached (stop rule, metrics).
    #[serde(default = "default_goal_tolerance")]
    pub goal_tolerance: f64,
    /// Lengths `ℓ_1 … ℓ_{n−1}` of the fixed proximal sections of a
    /// multi-section robot (m, each finite and positive; docs/model.md §7); absent
    /// or empty = one section. At most `MAX_SECTIONS − 1` = 3 entries.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub proximal_lengths: Vec<f64>,
    /// Initial configuration `{ s, theta, phi }`; for n sections `theta`
    /// and `phi` are arrays of n values (base to tip).
    pub initial: InitialShape,
    /// Radius of the tip for obstacle clearance (m).
    #[serde(default)]
    pub tip_radius: f64,
    /// Spherical keep-out zones.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// What the OCP keeps out of the obstacles (docs/model.md §6): the whole body
    /// (default) or only the tip (docs/model.md §3, the report's formulation).
    #[serde(default)]
    pub avoid: AvoidMode,
    /// Radius of the body tube around the centreline (m); default
    /// [`Scenario::tip_radius`] (see [`Scenario::body_radius`]).
    #[serde(default)]
    pub body_radius: Option<f64>,
    /// Limits used by the controller and (unless `constraints = false`) the
    /// plant's actuators. Entry `[0]` is `s`/`ṡ`; `[1]`, `[2]` are every
    /// section's `θ_i`, `φ_i` (and rates) unless `section_bounds` says
    /// otherwise.
    #[serde(default)]
    pub bounds: Bounds,
    /// Per-section overrides of the angle and angle-rate bounds of a
    /// multi-section robot: empty (absent), or exactly one entry per
    /// section, base to tip, each an `[[section_bounds]]` table whose keys
    /// `theta`, `phi`, `theta_rate`, `phi_rate` (each `[min, max]`) are all
    /// optional and default to `bounds`' `[1]`/`[2]` entries. Only with
    /// `proximal_lengths` (one section: use `bounds`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub section_bounds: Vec<SectionBounds>,
    /// What the tip follows.
    pub reference: ReferenceSpec,
    /// The controller and its solver.
    #[serde(default)]
    pub controller: ControllerSpec,
    /// The plant process: rate, watchdog, disturbance.
    #[serde(default)]
    pub plant: PlantSpec,
    /// The growth planner ahead of the NMPC (`[planner]`).
    #[serde(default, skip_serializing_if = "planner::PlannerConfig::is_default")]
    pub planner: planner::PlannerConfig,
    /// Optional weight/seed grid (robustness study).
    #[serde(default)]
    pub robustness: Option<RobustnessSpec>,
}

/// Per-section angle bounds (`[[section_bounds]]`); every key optional,
/// default from `bounds` (see [`Scenario::bounds_of_section`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SectionBounds {
    /// `[min, max]` of `θ_i` (rad); default `[bounds.q_min[1], bounds.q_max[1]]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta: Option<[f64; 2]>,
    /// `[min, max]` of `φ_i` (rad); default `[bounds.q_min[2], bounds.q_max[2]]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phi: Option<[f64; 2]>,
    /// `[min, max]` of `θ̇_i` (rad/s); default `[bounds.u_min[1], bounds.u_max[1]]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_rate: Option<[f64; 2]>,
    /// `[min, max]` of `φ̇_i` (rad/s); default `[bounds.u_min[2], bounds.u_max[2]]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phi_rate: Option<[f64; 2]>,
}

/// What the OCP keeps out of the obstacles (scenario key `avoid`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AvoidMode {
    /// The whole body: `min_σ ‖b(σ; q_k) − c_j‖ ≥ r_j + r_body` (docs/model.md §6),
    /// and the tip with `r_tip` where that is larger.
    #[default]
    Body,
    /// Only the tip: `‖fk(q_k) − c_j‖ ≥ r_j + r_tip` (docs/model.md §3).
    Tip,
}

impl AvoidMode {
    /// The scenario file's spelling, for output.
    pub fn name(self) -> &'static str {
        match self {
            AvoidMode::Body => "body",
            AvoidMode::Tip => "tip",
        }
    }
}

fn default_ts() -> f64 {
    0.1
}
fn default_goal_tolerance() -> f64 {
    0.01
}

/// What the tip should follow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ReferenceSpec {
    /// One goal for the whole run (m).
    Goal {
        /// The goal (m).
        position: [f64; 3],
    },
    /// Piecewise-constant goals: each holds from its `t` until the next one.
    Setpoints {
        /// The goals, in increasing time.
        points: Vec<TimedPoint>,
    },
    /// `x = cx + a cos(ωt)`, `y = cy + a sin(ωt)`, `z = z0 + vz t`.
    Helix {
        /// `a` (m).
        #[serde(default = "one")]
        radius: f64,
        /// `ω` (rad/s).
        #[serde(default = "quarter")]
        omega: f64,
        /// `[cx, cy]` (m).
        #[serde(default)]
        center: [f64; 2],
        /// Height at t = 0 (m).
        #[serde(default = "two")]
        z0: f64,
        /// Climb rate (m/s).
        #[serde(default = "fifth")]
        vz: f64,
    },
    /// A user path: tip positions at times, linearly interpolated, held at
    /// both ends.
    Path {
        /// The path's points, in increasing time.
        points: Vec<TimedPoint>,
    },
}

fn one() -> f64 {
    1.0
}
fn quarter() -> f64 {
    0.25
}
fn two() -> f64 {
    2.0
}
fn fifth() -> f64 {
    0.2
}

/// A tip position at a time: one set point or one path point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimedPoint {
    /// Time (s).
    pub t: f64,
    /// Tip position (m).
    pub position: [f64; 3],
}

/// The `[plant]` table; every key optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSpec {
    /// Integration rate of the plant process (Hz).
    pub rate_hz: f64,
    /// No fresh input for this many controller periods → safe input.
    pub watchdog_periods: f64,
    /// An input disturbance (robustness runs); none by default.
    pub disturbance: Option<DisturbanceSpec>,
    /// How the actuators follow a command (lag, delay); ideal by default.
    pub actuators: ActuatorSpec,
    /// What the plant measures and how it is estimated; none: the exact
    /// configuration is published.
    pub sensors: Option<SensorSpec>,
}

impl Default for PlantSpec {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            watchdog_periods: 3.0,
            disturbance: None,
            actuators: ActuatorSpec::default(),
            sensors: None,
        }
    }
}

/// `[plant.actuators]`: a pneumatic chamber or a tendon follows its command
/// late and slowly. Every key optional; the default is the ideal actuator
/// (the command is the rate, at once).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorSpec {
    /// First-order lag time constant τ (s) per input `[ṡ, θ̇_1, φ̇_1, …]`:
    /// one value for every input, or one per input; 0: no lag.
    pub lag: Vec<f64>,
    /// Pure delay (s) between a command's arrival and its effect.
    pub delay: f64,
}

impl ActuatorSpec {
    /// Whether the actuators are ideal (no lag, no delay).
    pub fn is_ideal(&self) -> bool {
        self.delay == 0.0 && self.lag.iter().all(|&t| t == 0.0)
    }

    /// The lag τ of input `i` (0 when none is given).
    pub fn lag_of(&self, i: usize) -> f64 {
        match self.lag.as_slice() {
            [] => 0.0,
            [all] => *all,
            each => each.get(i).copied().unwrap_or(0.0),
        }
    }
}

/// The longest actuator delay a scenario may set (s).
pub const MAX_ACTUATOR_DELAY: f64 = 1.0;

/// Additive input disturbance `w ~ N(bias, diag(σ²))`, resampled each
/// controller period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceSpec {
    /// Standard deviation per input `[ṡ, θ̇, φ̇]` (≥ 0).
    pub sigma: [f64; 3],
    /// Mean per input.
    #[serde(default)]
    pub bias: [f64; 3],
    /// Seed of the draws: the same seed, the same run.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_seed() -> u64 {
    1
}

/// A grid of weights, each run over several disturbance seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustnessSpec {
    /// Disturbance seeds every grid point runs with.
    pub seeds: Vec<u64>,
    /// The weights to compare.
    pub grid: Vec<GridPoint>,
    /// Also run each point without constraints.
    #[serde(default)]
    pub with_unconstrained: bool,
}

/// One weight setting of a robustness study.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridPoint {
    /// Position weights `[x, y, z]`.
    pub q: [f64; 3],
    /// Input weights `[ṡ, θ̇, φ̇]`.
    pub r: [f64; 3],
}

/// A scenario that failed to load or validate.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Not TOML, or not the schema (an unknown key, a wrong type).
    #[error("{source_name}: {message}")]
    Parse {
        /// The file or built-in the text came from.
        source_name: String,
        /// The parser's message (names the key).
        message: String,
    },
    /// A value out of its range; `key` is the scenario key as written.
    #[error("{source_name}: `{key}`: {problem}")]
    Invalid {
        /// The file or built-in the scenario came from.
        source_name: String,
        /// The offending key, e.g. `controller.weights.r[1]`.
        key: String,
        /// What is wrong with its value.
        problem: String,
    },
    /// The file (named first) could not be read.
    #[error("{0}: cannot read: {1}")]
    Io(String, std::io::Error),
    /// Neither a built-in name nor a path.
    #[error(
        "unknown scenario `{0}` (built-in: {builtins}); give a name or a path to a .toml file",
        builtins = crate::builtin::NAMES.join(", ")
    )]
    Unknown(String),
}

/// Most controller steps (`duration / ts`) a scenario may ask for: every
/// sample of a run is kept (trajectory, metrics), and 10⁶ steps is 28 h at
/// the default Ts = 0.1 s.
pub const MAX_STEPS: usize = 1_000_000;

impl Scenario {
    /// Parse and validate a TOML document; `source_name` labels errors.
    pub fn from_toml(text: &str, source_name: &str) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        scenario.validate(source_name)?;
        Ok(scenario)
    }

    /// A built-in name or a path to a TOML file.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some(text) = crate::builtin::get(name_or_path) {
            return Self::from_toml(text, &format!("built-in `{name_or_path}`"));
        }
        let path = std::path::Path::new(name_or_path);
        if path.exists() || name_or_path.ends_with(".toml") {
            let text = std::fs::read_to_string(path)
                .map_err(|e| ScenarioError::Io(name_or_path.to_string(), e))?;
            return Self::from_toml(&text, name_or_path);
        }
        Err(ScenarioError::Unknown(name_or_path.to_string()))
    }

    /// Number of controller steps `K` in the run (samples k = 0..K).
    pub fn steps(&self) -> usize {
        (self.duration / self.ts).round() as usize
    }

    /// A goal run ([`Self::stop_goal`]) whose controller holds u = 0
    /// (‖u‖∞ ≤ [`Self::STALL_INPUT`]) this many steps in a row away from
    /// the goal is stalled: plant, goal and controller are deterministic,
    /// so the closed loop is at a fixed point (`sprout sim` ends it, the
    /// live controller logs it).
    pub const STALL_STEPS: usize = 20;
    /// ‖u‖∞ at or below which a step holds the robot still.
    pub const STALL_INPUT: f64 = 1e-9;

    /// The goal of a goal-reaching scenario (docs/model.md §5 stop rule), if any.
    pub fn stop_goal(&self) -> Option<Vector3<f64>> {
        match (&self.reference, self.stop_at_goal) {
            (ReferenceSpec::Goal { position }, true) => Some(Vector3::from(*position)),
            _ => None,
        }
    }

    /// Whether the reference follows a growth plan (docs/planner.md):
    /// `planner.enabled` ("auto": obstacles and `avoid = "body"`) and a
    /// goal reference, the only kind the planner plans for.
    pub fn plans(&self) -> bool {
        matches!(self.reference, ReferenceSpec::Goal { .. })
            && self
                .planner
                .active(!self.obstacles.is_empty() && self.avoid == AvoidMode::Body)
    }

    /// Radius of the body tube (m): `body_radius`, else the tip radius.
    pub fn body_radius(&self) -> f64 {
        self.body_radius.unwrap_or(self.tip_radius)
    }

    /// The robot's geometry (docs/model.md §7) from `proximal_lengths`.
    ///
    /// # Panics
    /// If `proximal_lengths` is invalid; [`Scenario::validate`] (run by every
    /// loader) rejects those.
    pub fn layout(&self) -> SectionLayout {
        SectionLayout::new(&self.proximal_lengths)
            .unwrap_or_else(|e| panic!("invalid scenario `proximal_lengths`: {e}"))
    }

    /// The initial configuration `q_0 = [s, θ_1, φ_1, …, θ_n, φ_n]` (zero
    /// past `2n + 1`). For one section exactly `initial.to_vector()`.
    ///
    /// # Panics
    /// If `initial.theta`/`initial.phi` do not have one value per section
    /// (rejected by [`Scenario::validate`]).
    pub fn initial_shape(&self) -> Shape {
        let layout = self.layout();
        let (theta, phi) = (self.initial.theta.values(), self.initial.phi.values());
        assert!(
            theta.len() == layout.sections() && phi.len() == layout.sections(),
            "invalid scenario `initial`: needs one theta and phi per section"
        );
        let mut q = Shape::zeros();
        q[0] = self.initial.s;
        for i in 0..layout.sections() {
            q[SectionLayout::theta_index(i)] = theta[i];
            q[SectionLayout::phi_index(i)] = phi[i];
        }
        q
    }

    /// The configured bounds of section `i` (0-based): `[θ, φ, θ̇, φ̇]` as
    /// `[min, max]` pairs, `section_bounds[i]` where given, else `bounds`.
    pub fn bounds_of_section(&self, i: usize) -> [[f64; 2]; 4] {
        let b = &self.bounds;
        let o = self.section_bounds.get(i).copied().unwrap_or_default();
        [
            o.theta.unwrap_or([b.q_min[1], b.q_max[1]]),
            o.phi.unwrap_or([b.q_min[2], b.q_max[2]]),
            o.theta_rate.unwrap_or([b.u_min[1], b.u_max[1]]),
            o.phi_rate.unwrap_or([b.u_min[2], b.u_max[2]]),
        ]
    }

    /// The bounds the controller and plant actually use for the robot of
    /// [`Scenario::layout`] (none when `controller.constraints = false`):
    /// `bounds` spread over every section ([`Bounds::for_layout`]) with the
    /// `section_bounds` overrides applied. For one section exactly
    /// `effective_bounds().for_layout(&SectionLayout::SINGLE)`.
    pub fn shape_bounds(&self) -> ShapeBounds {
        let layout = self.layout();
        if !self.controller.constraints {
            return ShapeBounds::unbounded(&layout);
        }
        let mut out = self.bounds.for_layout(&layout);
        for i in 0..layout.sections() {
            let [th, ph, dth, dph] = self.bounds_of_section(i);
            let (it, ip) = (SectionLayout::theta_index(i), SectionLayout::phi_index(i));
            (out.q_min[it], out.q_max[it]) = (th[0], th[1]);
            (out.q_min[ip], out.q_max[ip]) = (ph[0], ph[1]);
            (out.u_min[it], out.u_max[it]) = (dth[0], dth[1]);
            (out.u_min[ip], out.u_max[ip]) = (dph[0], dph[1]);
        }
        out
    }

    /// Bounds the controller and plant actually use (none when
    /// `constraints = false`) — the one-section view; see
    /// [`Scenario::shape_bounds`].
    pub fn effective_bounds(&self) -> Bounds {
        if self.controller.constraints {
            self.bounds
        } else {
            Bounds::unbounded()
        }
    }
}

/// Consecutive steps of held-still input in a goal run (see
/// [`Scenario::STALL_STEPS`]); shared by the sim loop and the live
/// controller, so both call the same run stalled.
#[derive(Debug, Default, Clone, Copy)]
pub struct StallWatch {
    still: usize,
}

impl StallWatch {
    /// Record the input of one step.
    pub fn record(&mut self, u: &Shape) {
        self.still = if u.amax() <= Scenario::STALL_INPUT {
            self.still + 1
        } else {
            0
        };
    }

    /// A step that gave no input of its own (rejected, no window): the count
    /// starts again.
    pub fn clear(&mut self) {
        self.still = 0;
    }

    /// Held-still steps in a row.
    pub fn steps(&self) -> usize {
        self.still
    }

    /// At least [`Scenario::STALL_STEPS`] held-still steps in a row.
    pub fn stalled(&self) -> bool {
        self.still >= Scenario::STALL_STEPS
    }
}
