//! What the plant role serves: a [`Plant`] around any robot (the simulator,
//! a device bridge) publishes the robot's configuration; a [`SensedPlant`]
//! publishes its estimator's. One trait so both clocks' loops serve either.

use nalgebra::Vector3;
use sprout_common::scenario::SensorSpec;
use sprout_common::sections::{SectionLayout, Shape};
use sprout_common::{PlantFlags, Scenario};
use sprout_ipc::msg::StateEstimate;
use sprout_node::time::sim_time_at;

use crate::estimator::{Estimate, Estimator};
use crate::sensors::Measurement;
use crate::{Plant, PlantConfig, PlantTick, Reading, Robot, SensedPlant};

/// The plant role's view of what it drives.
pub(crate) trait Served {
    fn layout(&self) -> &SectionLayout;
    /// What a state publishes: `q`, `p` and the flags they add.
    fn published(&self) -> (Shape, Vector3<f64>, PlantFlags);
    /// The robot's own tip, for the goal check (the run ends when the
    /// robot is there, whatever its estimate says).
    fn true_tip(&self) -> Vector3<f64>;
    /// No current measurement (a bridge without its device).
    fn stale(&self) -> bool;
    fn watchdog_timeout(&self) -> f64;
    fn set_input(&mut self, u: &Shape, now: f64);
    fn advance(&mut self, dt: f64, now: f64) -> PlantTick;
    /// The estimator's side of the state (`seq` and time set by the
    /// caller); None without an estimator.
    fn estimate_message(&self) -> Option<StateEstimate> {
        None
    }
}

/// The message of `e` with the estimator's counts (`truth`: the exact
/// configuration, if known).
fn message(
    e: &Estimate,
    counts: crate::EstimatorCounts,
    sections: usize,
    truth: Option<&Shape>,
) -> StateEstimate {
    let mut m = StateEstimate {
        sections: sections as u32,
        tip_sigma: e.tip_sigma,
        fix_age: e.fix_age,
        tips_fused: counts.tips_fused,
        lengths_fused: counts.lengths_fused,
        rejected: counts.rejected,
        dropped: counts.dropped(),
        ..StateEstimate::ZERO
    };
    m.set_covariance(&e.covariance);
    match truth {
        Some(q) => m.set_truth(q),
        None => m.q_true = [f64::NAN; sprout_common::sections::MAX_DOF],
    }
    m
}

impl<R: Robot> Served for Plant<R> {
    fn layout(&self) -> &SectionLayout {
        Plant::layout(self)
    }
    fn published(&self) -> (Shape, Vector3<f64>, PlantFlags) {
        (self.configuration(), self.tip_position(), PlantFlags::NONE)
    }
    fn true_tip(&self) -> Vector3<f64> {
        self.tip_position()
    }
    fn stale(&self) -> bool {
        self.robot().measurement_stale()
    }
    fn watchdog_timeout(&self) -> f64 {
        self.watchdog().timeout()
    }
    fn set_input(&mut self, u: &Shape, now: f64) {
        Plant::set_input(self, u, now);
    }
    fn advance(&mut self, dt: f64, now: f64) -> PlantTick {
        Plant::advance(self, dt, now)
    }
}

impl Served for SensedPlant {
    fn layout(&self) -> &SectionLayout {
        self.plant().layout()
    }
    fn published(&self) -> (Shape, Vector3<f64>, PlantFlags) {
        let e = self.estimate();
        (e.q, e.p, self.estimate_flags())
    }
    fn true_tip(&self) -> Vector3<f64> {
        self.plant().tip_position()
    }
    fn stale(&self) -> bool {
        false
    }
    fn watchdog_timeout(&self) -> f64 {
        self.plant().watchdog().timeout()
    }
    fn set_input(&mut self, u: &Shape, now: f64) {
        SensedPlant::set_input(self, u, now);
    }
    fn advance(&mut self, dt: f64, now: f64) -> PlantTick {
        SensedPlant::advance(self, dt, now)
    }
    fn estimate_message(&self) -> Option<StateEstimate> {
        let truth = self.plant().configuration();
        let sections = self.plant().layout().sections();
        Some(message(
            self.estimate(),
            self.estimator_counts(),
            sections,
            Some(&truth),
        ))
    }
}

/// A robot that sends raw sensor readings (a tracker's tip, an encoder's
/// length) instead of q, seen through the estimator: the plant role of a
/// bridge whose scenario has `[plant.sensors]`.
pub(crate) struct EstimatedRobot<R: Robot> {
    plant: Plant<R>,
    estimator: Estimator,
    /// `CLOCK_MONOTONIC` (ns) of simulated time 0.
    epoch: u64,
    last: Estimate,
}

impl<R: Robot> EstimatedRobot<R> {
    /// `plant` estimated with `spec`'s tuning; the robot is assumed near the
    /// scenario's initial configuration at t = 0, within `initial_sigma`.
    pub(crate) fn new(
        plant: Plant<R>,
        spec: &SensorSpec,
        scenario: &Scenario,
        epoch: u64,
        initial_sigma: &Shape,
    ) -> Self {
        let config = PlantConfig::from_scenario(scenario);
        let mut q_min = Shape::repeat(f64::NEG_INFINITY);
        let mut q_max = Shape::repeat(f64::INFINITY);
        q_min[0] = config.limits.s_range[0];
        q_max[0] = config.limits.s_range[1];
        let q0 = scenario.initial_shape();
        let mut estimator = Estimator::new(spec, &config, q_min, q_max, q0, 0.0);
        estimator.set_initial_sigma(initial_sigma);
        let last = estimator.estimate(0.0);
        Self {
            plant,
            estimator,
            epoch,
            last,
        }
    }
}

impl<R: Robot> Served for EstimatedRobot<R> {
    fn layout(&self) -> &SectionLayout {
        self.plant.layout()
    }
    fn published(&self) -> (Shape, Vector3<f64>, PlantFlags) {
        let flags = if self.last.uncertain {
            PlantFlags::ESTIMATED | PlantFlags::ESTIMATE_UNCERTAIN
        } else {
            PlantFlags::ESTIMATED
        };
        (self.last.q, self.last.p, flags)
    }
    fn true_tip(&self) -> Vector3<f64> {
        // A real robot's tip is what its estimate says.
        self.last.p
    }
    fn stale(&self) -> bool {
        self.plant.robot().measurement_stale()
    }
    fn watchdog_timeout(&self) -> f64 {
        self.plant.watchdog().timeout()
    }
    fn set_input(&mut self, u: &Shape, now: f64) {
        self.plant.set_input(u, now);
        self.estimator.set_input(u, now);
    }
    fn advance(&mut self, dt: f64, now: f64) -> PlantTick {
        let tick = self.plant.advance(dt, now);
        self.estimator.advance(dt, now);
        let end = now + dt.max(0.0);
        let (epoch, estimator) = (self.epoch, &mut self.estimator);
        self.plant.robot_mut().take_readings(&mut |r| {
            let m = match r {
                Reading::Tip { captured_ns, p } => Measurement::Tip {
                    captured: sim_time_at(captured_ns, epoch),
                    p,
                },
                Reading::Marker {
                    captured_ns,
                    section,
                    p,
                } => Measurement::Marker {
                    captured: sim_time_at(captured_ns, epoch),
                    section,
                    p,
                },
                Reading::Length { captured_ns, s } => Measurement::Length {
                    captured: sim_time_at(captured_ns, epoch),
                    s,
                },
            };
            estimator.observe(&m, end);
        });
        self.last = self.estimator.estimate(end);
        tick
    }
    fn estimate_message(&self) -> Option<StateEstimate> {
        let sections = self.plant.layout().sections();
        Some(message(&self.last, self.estimator.counts(), sections, None))
    }
}
