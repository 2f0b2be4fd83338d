//! The in-process closed loop (plant step = Ts): deterministic, as the
//! three-process lockstep run, unless a growth plan runs out of its
//! wall-clock budget.

use nalgebra::Vector3;
use sprout_common::sections::{SectionLayout, Shape};
use sprout_common::{ReferencePoint, Scenario, StallWatch};
use sprout_controller::{GrowthController, StepInput, StepReport, UncertaintyHold};
use sprout_ipc::msg::GrowthPlan;
use sprout_plant::sensors::SensorCounts;
use sprout_plant::{EstimatorCounts, PlantConfig, SensedPlant, SimulatedPlant};
use sprout_reference::Reference;
use sprout_reference::plan::{FollowEvent, PlanFollower};
use sprout_reference::wire::growth_plan;

/// One recorded sample `t_k = k·Ts`.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Time (s).
    pub t: f64,
    /// The robot's configuration `[s, θ_1, φ_1, …, θ_n, φ_n]` (zero past
    /// `2n + 1`): exact, also when the controller is given an estimate.
    pub q: Shape,
    /// Tip position `fk(q)` (m).
    pub p: Vector3<f64>,
    /// With `[plant.sensors]`: the estimate the controller was given.
    pub estimate: Option<Shape>,
    /// Tip reference at `t` (m).
    pub p_ref: Vector3<f64>,
    /// The controller step taken at this sample (its `u` is applied over
    /// `[t, t + Ts)`); `None` for the final sample.
    pub step: Option<StepReport>,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// Ran all `K = duration / Ts` steps.
    Completed,
    /// `stop_at_goal`: the tip came within `goal_tolerance` of the goal.
    GoalReached,
    /// `stop_at_goal`: the goal not reached, the controller held u = 0
    /// for [`Scenario::STALL_STEPS`] steps in a row ([`StallWatch`]). The plant, the
    /// goal and the controller are deterministic, so the closed loop is at
    /// a fixed point: a stationary point of the OCP away from the goal
    /// (e.g. a body jammed against obstacles it cannot pass without
    /// retracting, or held on a symmetric saddle).
    Stalled,
}

impl Ended {
    /// The name `summary.json` and the logs use.
    pub fn name(self) -> &'static str {
        match self {
            Ended::Completed => "completed",
            Ended::GoalReached => "goal_reached",
            Ended::Stalled => "stalled",
        }
    }
}

/// A recorded run: samples k = 0..K, the last one without a step.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// `GrowthController::name()` of the controller that ran.
    pub controller: &'static str,
    /// The robot's sections (how many entries of each `q`, `u` are used).
    pub layout: SectionLayout,
    /// Samples k = 0..K, the last one without a step.
    pub samples: Vec<Sample>,
    /// Why the run stopped.
    pub ended: Ended,
    /// With `[plant.sensors]`: what the sensors and the estimator did.
    pub sensing: Option<Sensing>,
}

/// What the sensors delivered and the estimator made of it over a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensing {
    /// Delivered, lost and wrong frames (a simulation in this process;
    /// a recorded run does not carry them).
    pub sensors: Option<SensorCounts>,
    /// Tip frames fused.
    pub tips_fused: u64,
    /// Length readings fused.
    pub lengths_fused: u64,
    /// Measurements the gate rejected.
    pub rejected: u64,
    /// Measurements dropped as bad input.
    pub dropped: u64,
}

impl Sensing {
    /// The estimator's counts, with the sensors' if known.
    pub fn new(sensors: Option<SensorCounts>, e: &EstimatorCounts) -> Self {
        Self {
            sensors,
            tips_fused: e.tips_fused,
            lengths_fused: e.lengths_fused,
            rejected: e.rejected,
            dropped: e.dropped(),
        }
    }
}

/// The plant of a run: exact, or seen through its sensors.
enum RunPlant {
    Exact(Box<SimulatedPlant>),
    Sensed(Box<SensedPlant>),
}

impl RunPlant {
    fn new(scenario: &Scenario) -> Self {
        match SensedPlant::from_scenario(scenario) {
            Some(p) => RunPlant::Sensed(Box::new(p)),
            None => RunPlant::Exact(Box::new(SimulatedPlant::new(
                &PlantConfig::from_scenario(scenario),
                scenario.initial_shape(),
            ))),
        }
    }
    fn exact(&self) -> &SimulatedPlant {
        match self {
            RunPlant::Exact(p) => p,
            RunPlant::Sensed(p) => p.plant(),
        }
    }
    /// What the controller is given, and whether it is too uncertain.
    fn measured(&self) -> (Shape, bool) {
        match self {
            RunPlant::Exact(p) => (p.configuration(), false),
            RunPlant::Sensed(p) => (p.estimate().q, p.estimate().uncertain),
        }
    }
    fn set_input(&mut self, u: &Shape, now: f64) {
        match self {
            RunPlant::Exact(p) => p.set_input(u, now),
            RunPlant::Sensed(p) => p.set_input(u, now),
        }
    }
    fn advance(&mut self, dt: f64, now: f64) {
        match self {
            RunPlant::Exact(p) => {
                p.advance(dt, now);
            }
            RunPlant::Sensed(p) => {
                p.advance(dt, now);
            }
        }
    }
}

impl SimResult {
    /// Number of controller steps taken (K).
    pub fn steps(&self) -> usize {
        self.samples.iter().filter(|s| s.step.is_some()).count()
    }
}

/// Run `scenario` with `controller` against the exact plant, deterministic
/// (no clock in the loop; solve times are only recorded).
///
/// Per sample k: measure, record, stop if the goal is reached (checked
/// before the controller acts, docs/model.md §5), read the reference window at
/// `t_k`, step the controller, hold its input for one period. A goal run
/// that holds still away from the goal ends [`Ended::Stalled`].
pub fn simulate(scenario: &Scenario, controller: &mut dyn GrowthController) -> SimResult {
    simulate_planned(scenario, controller).0
}

/// One planning attempt of a run whose `[planner]` is on.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanningEvent {
    /// Sample time (s).
    pub t: f64,
    /// What the follower did.
    pub event: FollowEvent,
    /// Wall-clock time of the attempt (s).
    pub elapsed: f64,
    /// The attempt as the reference process publishes it (seq = the
    /// attempt's number from 1, `window_seq` = the sample's k + 1), so
    /// recordings and figures of `sprout sim` and `sprout run` agree.
    pub message: GrowthPlan,
}

/// [`simulate`], also returning every planning attempt (none when the
/// scenario's planner is off). A failed attempt leaves that step's
/// reference at the goal, as without a planner.
pub fn simulate_planned(
    scenario: &Scenario,
    controller: &mut dyn GrowthController,
) -> (SimResult, Vec<PlanningEvent>) {
    let ts = scenario.ts;
    let steps = scenario.steps();
    let reference = Reference::from_spec(&scenario.reference);
    let goal = if scenario.stop_at_goal {
        reference.goal()
    } else {
        None
    };
    let mut plant = RunPlant::new(scenario);
    let mut hold = UncertaintyHold::default();
    let mut window = vec![ReferencePoint::default(); scenario.controller.horizon];
    let mut samples = Vec::with_capacity(steps + 1);
    let mut u_prev = Shape::zeros();
    let mut ended = Ended::Completed;
    let mut stall = StallWatch::default();
    let mut follower = PlanFollower::from_scenario(scenario);
    let mut planning = Vec::new();

    for k in 0..=steps {
        // k·Ts, not a running sum, so sample times do not drift.
        let t = k as f64 * ts;
        let q_true = plant.exact().configuration();
        let p = plant.exact().tip_position();
        let (q, uncertain) = plant.measured();
        let mut sample = Sample {
            t,
            q: q_true,
            p,
            estimate: matches!(plant, RunPlant::Sensed(_)).then_some(q),
            p_ref: reference.position(t),
            step: None,
        };
        if goal.is_some_and(|g| (p - g).norm() < scenario.goal_tolerance) {
            ended = Ended::GoalReached;
            samples.push(sample);
            break;
        }
        if k == steps {
            samples.push(sample);
            break;
        }
        if goal.is_some() && stall.stalled() {
            ended = Ended::Stalled;
            samples.push(sample);
            break;
        }
        match follower.as_mut() {
            Some(f) => {
                let start = std::time::Instant::now();
                let event = f.update(t, &q);
                let elapsed = start.elapsed().as_secs_f64();
                if let Some(mut message) = growth_plan(&event, f.plan(), t, elapsed) {
                    message.seq = planning.len() as u64 + 1;
                    message.window_seq = k as u64 + 1;
                    planning.push(PlanningEvent {
                        t,
                        event,
                        elapsed,
                        message,
                    });
                }
                f.window_into(t, ts, &mut window);
            }
            None => reference.window_into(t, ts, &mut window),
        }
        let report = hold.step(
            controller,
            uncertain,
            &StepInput {
                t,
                q,
                u_prev,
                window: &window,
            },
        );
        sample.step = Some(report);
        samples.push(sample);
        plant.set_input(&report.u, t);
        plant.advance(ts, t);
        u_prev = report.u;
        // Holding still on a lost tracker is not a stall of the OCP.
        if report.status != sprout_controller::StepStatus::HeldUncertain {
            stall.record(&report.u);
        }
    }

    let sensing = match &plant {
        RunPlant::Exact(_) => None,
        RunPlant::Sensed(p) => Some(Sensing::new(Some(p.sensor_counts()), &p.estimator_counts())),
    };
    let run = SimResult {
        controller: controller.name(),
        layout: *plant.exact().layout(),
        samples,
        ended,
        sensing,
    };
    (run, planning)
}

/// An NMPC that keeps the plan (q_1..q_N) of every step, for recordings
/// (`run.mcap`'s `/controller/plan`); steps exactly as the NMPC alone.
pub struct PlanKeeping {
    /// The controller that steps.
    pub nmpc: sprout_controller::Nmpc,
    /// One plan per step, in order.
    pub plans: Vec<Vec<Shape>>,
}

impl GrowthController for PlanKeeping {
    fn step(&mut self, input: &StepInput<'_>) -> StepReport {
        let report = self.nmpc.step(input);
        self.plans
            .push(self.nmpc.planned_configurations().collect());
        report
    }
    fn name(&self) -> &'static str {
        self.nmpc.name()
    }
    fn reset(&mut self) {
        GrowthController::reset(&mut self.nmpc);
    }
}
