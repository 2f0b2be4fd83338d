//! A simulated plant seen through its sensors (`[plant.sensors]`): the
//! exact plant moves, the [`Sensors`] capture it late and noisily, the
//! [`Estimator`] turns what arrives into the state the controller is given.
//! One object so the in-process simulation and the plant process run the
//! same sequence: input → motion → capture → delivery → estimate.

use sprout_common::Scenario;
use sprout_common::scenario::SensorSpec;
use sprout_common::sections::Shape;

use crate::estimator::{Estimate, Estimator, EstimatorCounts};
use crate::sensors::{SensorCounts, Sensors};
use crate::{PlantConfig, PlantFlags, PlantTick, SimulatedPlant};

/// The exact plant, its sensors and the estimator fed by them.
#[derive(Debug, Clone)]
pub struct SensedPlant {
    plant: SimulatedPlant,
    sensors: Sensors,
    estimator: Estimator,
    /// Longest integration step (s): the plant's tick, so frames are
    /// captured within one tick of their time.
    tick: f64,
    last: Estimate,
}

impl SensedPlant {
    /// The scenario's plant seen through `spec`, starting at its initial
    /// configuration at t = 0.
    pub fn new(scenario: &Scenario, spec: &SensorSpec) -> Self {
        let config = PlantConfig::from_scenario(scenario);
        let q0 = scenario.initial_shape();
        let plant = SimulatedPlant::new(&config, q0);
        // The estimate is kept inside the range the plant enforces: the arc
        // length's. Angles are not clamped: a lagging actuator can carry the
        // robot past a bound the controller stops at, and the estimate must
        // follow it there.
        let mut q_min = Shape::repeat(f64::NEG_INFINITY);
        let mut q_max = Shape::repeat(f64::INFINITY);
        q_min[0] = config.limits.s_range[0];
        q_max[0] = config.limits.s_range[1];
        let q0 = plant.configuration();
        let mut estimator = Estimator::new(spec, &config, q_min, q_max, q0, 0.0);
        let mut sensors = Sensors::new(spec, config.layout);
        sensors.capture(0.0, &q0);
        while let Some(m) = sensors.deliver(0.0) {
            estimator.observe(&m, 0.0);
        }
        let last = estimator.estimate(0.0);
        Self {
            plant,
            sensors,
            estimator,
            tick: 1.0 / config.rate_hz,
            last,
        }
    }

    /// The scenario's sensed plant, if it has `[plant.sensors]`.
    pub fn from_scenario(scenario: &Scenario) -> Option<Self> {
        scenario
            .plant
            .sensors
            .as_ref()
            .map(|spec| Self::new(scenario, spec))
    }

    /// Input `u` arrived at `now` (s): to the plant and to the estimator's
    /// motion model.
    pub fn set_input(&mut self, u: &Shape, now: f64) {
        self.plant.set_input(u, now);
        self.estimator.set_input(u, now);
    }

    /// Integrate over `[now, now + dt)` in steps of at most one plant tick,
    /// capturing and delivering every measurement due; the tick returned
    /// is the exact plant's (the estimate's flags are
    /// [`SensedPlant::estimate_flags`]).
    pub fn advance(&mut self, dt: f64, now: f64) -> PlantTick {
        let end = now + dt.max(0.0);
        let mut t = now;
        let mut flags = PlantFlags::NONE;
        let mut moved = Shape::zeros();
        loop {
            let h = (end - t).min(self.tick);
            let tick = self.plant.advance(h, t);
            self.estimator.advance(h, t);
            flags |= tick.flags;
            moved += tick.u_applied * h;
            t = tick.t;
            self.sensors.capture(t, &tick.q);
            while let Some(m) = self.sensors.deliver(t) {
                self.estimator.observe(&m, t);
            }
            if end - t <= 1e-12 {
                break;
            }
        }
        self.last = self.estimator.estimate(end);
        PlantTick {
            t: end,
            q: self.plant.configuration(),
            p: self.plant.tip_position(),
            u_applied: if dt > 0.0 { moved / dt } else { Shape::zeros() },
            flags,
        }
    }

    /// The newest estimate (what the controller is given).
    pub fn estimate(&self) -> &Estimate {
        &self.last
    }

    /// `ESTIMATED`, and `ESTIMATE_UNCERTAIN` while the newest estimate is.
    pub fn estimate_flags(&self) -> PlantFlags {
        if self.last.uncertain {
            PlantFlags::ESTIMATED | PlantFlags::ESTIMATE_UNCERTAIN
        } else {
            PlantFlags::ESTIMATED
        }
    }

    /// The exact plant (what the robot really does).
    pub fn plant(&self) -> &SimulatedPlant {
        &self.plant
    }

    /// What the sensors delivered and lost.
    pub fn sensor_counts(&self) -> SensorCounts {
        self.sensors.counts()
    }

    /// What the estimator fused, rejected and dropped.
    pub fn estimator_counts(&self) -> EstimatorCounts {
        self.estimator.counts()
    }

    /// The estimator, to offer it measurements of your own (tests of bad
    /// input).
    pub fn estimator_mut(&mut self) -> &mut Estimator {
        &mut self.estimator
    }
}
