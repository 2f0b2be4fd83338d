//! The plant of docs/model.md §2: an exact zero-order-hold kinematic robot
//! `q(t+dt) = q(t) + dt·sat(u + w)`, `p = fk(q)`, with actuator limits, an
//! optional seeded input disturbance `w` and a watchdog that stops the robot
//! when inputs stop arriving.
//!
//! [`Plant`] holds the input, draws the disturbance and runs the watchdog;
//! it drives any [`Robot`], so a hardware bridge reuses the same logic.
//! [`SimulatedPlant`] is a `Plant` around the exact [`KinematicRobot`].
//!
//! Time is passed in (`now`, s) rather than read from a clock, so the same
//! code runs in a deterministic in-process simulation and in real time.
//! [`Plant::set_input`] and [`Plant::advance`] do not allocate.
//!
//! With `[plant.sensors]`, [`SensedPlant`] adds what a lab measures (a
//! late, noisy tip tracker and a length encoder, [`sensors`]) and the
//! [`estimator`] that turns it into the state the controller is given.
//!
//! Behind the `node` feature: the plant's process (`node`, `sprout-plant`)
//! and the hardware bridge (`bridge`, `sprout-bridge`), which serves a real
//! robot in the same role.

#![warn(missing_docs)]

use nalgebra::Vector3;
pub use sprout_common::PlantFlags;
use sprout_common::Scenario;
use sprout_common::scenario::{ActuatorSpec, DisturbanceSpec};
use sprout_common::sections::{SectionLayout, Shape};

pub mod actuators;
#[cfg(feature = "node")]
pub mod bridge;
pub mod disturbance;
pub mod estimator;
#[cfg(feature = "node")]
pub mod node;
pub mod robot;
pub mod sensed;
pub mod sensors;
pub mod watchdog;

pub use actuators::Actuators;
pub use disturbance::Disturbance;
pub use estimator::{Estimate, Estimator, EstimatorCounts};
pub use robot::{ActuatorLimits, KinematicRobot, Reading, Robot};
pub use sensed::SensedPlant;
pub use sensors::{Measurement, Sensors};
pub use watchdog::Watchdog;

/// What the plant needs from a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    /// The robot's sections (docs/model.md §7).
    pub layout: SectionLayout,
    /// Actuator limits; unlimited when the scenario has `constraints = false`.
    pub limits: ActuatorLimits,
    /// No fresh input for this long (s) → safe input `u = 0`.
    pub watchdog: f64,
    /// Integration rate of a free-running plant process (Hz).
    pub rate_hz: f64,
    /// The scenario's input disturbance, if any.
    pub disturbance: Option<DisturbanceSpec>,
    /// How the actuators follow a command (ideal by default).
    pub actuators: ActuatorSpec,
}

impl PlantConfig {
    /// The scenario's layout, limits from its effective bounds for that
    /// layout (`ṡ ≥ 0` always when constraints are on), watchdog =
    /// `plant.watchdog_periods · ts`.
    pub fn from_scenario(scenario: &Scenario) -> Self {
        let layout = scenario.layout();
        let limits = if scenario.controller.constraints {
            ActuatorLimits::from_bounds(&scenario.shape_bounds(), true)
        } else {
            ActuatorLimits::unlimited(&layout)
        };
        Self {
            layout,
            limits,
            watchdog: scenario.plant.watchdog_periods * scenario.ts,
            rate_hz: scenario.plant.rate_hz,
            disturbance: scenario.plant.disturbance,
            actuators: scenario.plant.actuators.clone(),
        }
    }
}

/// The plant's state after one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantTick {
    /// Time at the end of the tick (s).
    pub t: f64,
    /// Configuration `[s, θ_1, φ_1, …]` (m, rad, …; zero past `2n + 1`).
    pub q: Shape,
    /// Tip position `fk(q)` (m).
    pub p: Vector3<f64>,
    /// Mean input actually realised over the tick, `Δq / dt` (after the
    /// disturbance, the actuator limits, the arc-length clamp and the
    /// watchdog).
    pub u_applied: Shape,
    /// What happened over the tick (saturation, safe input, …).
    pub flags: PlantFlags,
}

/// Input hold + disturbance + watchdog around a [`Robot`].
#[derive(Debug, Clone)]
pub struct Plant<R: Robot> {
    robot: R,
    watchdog: Watchdog,
    disturbance: Option<Disturbance>,
    /// The input being held, disturbance included.
    held: Shape,
    /// The last command was not finite; the safe input is held instead.
    invalid: bool,
    /// Lag and delay between the command and the robot's rates; None:
    /// ideal (the command drives the robot at once).
    actuators: Option<Actuators>,
}

/// The simulated plant of docs/model.md §2.
pub type SimulatedPlant = Plant<KinematicRobot>;

impl Plant<KinematicRobot> {
    /// An exact kinematic plant of `config.layout` starting at `q0` (its
    /// `s` is clamped into range). Panics only if the disturbance σ is
    /// invalid, which scenario validation rules out.
    pub fn new(config: &PlantConfig, q0: Shape) -> Self {
        let robot = KinematicRobot::new(config.layout, config.limits, q0);
        let disturbance = config.disturbance.as_ref().map(|d| {
            Disturbance::new(d).expect("disturbance σ must be finite and ≥ 0 (validated)")
        });
        let mut plant = Self::with_robot(robot, Watchdog::new(config.watchdog), disturbance);
        plant.actuators = Actuators::new(&config.actuators, config.layout.dof());
        plant
    }
}

impl<R: Robot> Plant<R> {
    /// The same input hold, disturbance and watchdog around any robot (a
    /// device bridge), so it behaves as the simulated plant does.
    pub fn with_robot(robot: R, watchdog: Watchdog, disturbance: Option<Disturbance>) -> Self {
        Self {
            robot,
            watchdog,
            disturbance,
            held: Shape::zeros(),
            invalid: false,
            actuators: None,
        }
    }

    /// A fresh input `u = [ṡ, θ̇_1, φ̇_1, …]` arrived at `now` (s). The
    /// disturbance is drawn here, once per input, and held with it — so the
    /// result does not depend on how finely the period is integrated. An
    /// input with a non-finite entry is rejected (`u = 0`, `SAFE_INPUT`).
    pub fn set_input(&mut self, u: &Shape, now: f64) {
        // Always draw, so a rejected input does not shift the random stream.
        let layout = *self.robot.layout();
        let w = self
            .disturbance
            .as_mut()
            .map_or_else(Shape::zeros, |d| d.draw(&layout));
        self.invalid = !sprout_common::valid_shape_input(u);
        self.held = if self.invalid { Shape::zeros() } else { u + w };
        self.watchdog.feed(now);
        if let Some(a) = self.actuators.as_mut() {
            a.command(self.held, now);
        }
    }

    /// Integrate over `[now, now + dt)` (s). The held input drives the robot
    /// until the watchdog deadline; after it (or before any input) the safe
    /// input `u = 0` does.
    pub fn advance(&mut self, dt: f64, now: f64) -> PlantTick {
        let dt = dt.max(0.0);
        if self.actuators.is_some() {
            return self.advance_actuated(dt, now);
        }
        let mut flags = PlantFlags::NONE;
        let mut moved = Shape::zeros();
        let fresh = self.watchdog.fresh_span(now, dt);
        if fresh > 0.0 {
            let realised = self.robot.apply(&self.held, fresh);
            if realised != self.held {
                flags |= PlantFlags::INPUT_SATURATED;
            }
            if self.invalid {
                flags |= PlantFlags::SAFE_INPUT;
            }
            moved += realised * fresh;
        }
        let safe = dt - fresh;
        if safe > 0.0 {
            moved += self.robot.apply(&Shape::zeros(), safe) * safe;
            flags |= PlantFlags::SAFE_INPUT;
            flags |= if self.watchdog.has_input() {
                PlantFlags::STALE_INPUT
            } else {
                PlantFlags::NO_INPUT_YET
            };
        }
        let u_applied = if dt > 0.0 { moved / dt } else { Shape::zeros() };
        PlantTick {
            t: now + dt,
            q: self.robot.configuration(),
            p: self.robot.tip_position(),
            u_applied,
            flags,
        }
    }

    /// [`Plant::advance`] through the actuators' delay and lag: the robot
    /// moves at their output, which follows the held input (and, past the
    /// watchdog deadline, the safe input) as slowly as they do.
    fn advance_actuated(&mut self, dt: f64, now: f64) -> PlantTick {
        let mut flags = PlantFlags::NONE;
        let mut moved = Shape::zeros();
        let fresh = self.watchdog.fresh_span(now, dt);
        if fresh < dt {
            flags |= PlantFlags::SAFE_INPUT;
            flags |= if self.watchdog.has_input() {
                PlantFlags::STALE_INPUT
            } else {
                PlantFlags::NO_INPUT_YET
            };
        }
        if self.invalid && fresh > 0.0 {
            flags |= PlantFlags::SAFE_INPUT;
        }
        let robot = &mut self.robot;
        if let Some(a) = self.actuators.as_mut() {
            a.advance(dt, now, now + fresh, |rate, h| {
                let realised = robot.apply(rate, h);
                if realised != *rate {
                    flags |= PlantFlags::INPUT_SATURATED;
                }
                moved += realised * h;
            });
        }
        let u_applied = if dt > 0.0 { moved / dt } else { Shape::zeros() };
        PlantTick {
            t: now + dt,
            q: self.robot.configuration(),
            p: self.robot.tip_position(),
            u_applied,
            flags,
        }
    }

    /// The actuators' model, if not ideal.
    pub fn actuators(&self) -> Option<&Actuators> {
        self.actuators.as_ref()
    }

    /// Current configuration `[s, θ_1, φ_1, …]`.
    pub fn configuration(&self) -> Shape {
        self.robot.configuration()
    }

    /// The robot's sections.
    pub fn layout(&self) -> &SectionLayout {
        self.robot.layout()
    }

    /// Current tip position (m).
    pub fn tip_position(&self) -> Vector3<f64> {
        self.robot.tip_position()
    }

    /// The robot driven.
    pub fn robot(&self) -> &R {
        &self.robot
    }

    /// The robot driven, to take its sensor readings.
    pub fn robot_mut(&mut self) -> &mut R {
        &mut self.robot
    }

    /// The input watchdog.
    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }
}

#[cfg(test)]
mod tests;
