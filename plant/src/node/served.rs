//! What the plant role serves: a [`Plant`] around any robot (the simulator,
//! a device bridge) publishes the robot's configuration; a [`SensedPlant`]
//! publishes its estimator's. One trait so both clocks' loops serve either.

use nalgebra::Vector3;
use sprout_common::PlantFlags;
use sprout_common::sections::{SectionLayout, Shape};

use crate::{Plant, PlantTick, Robot, SensedPlant};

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
}
