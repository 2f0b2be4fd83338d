//! Which controller a scenario asks for.
//!
//! Stand-in until `sprout_controller::from_scenario` exists: it builds the
//! Jacobian baseline and refuses NMPC with a clear message.

use anyhow::bail;
use sprout_common::Scenario;
use sprout_common::scenario::ControllerKind;
use sprout_controller::{GrowthController, JacobianController};

/// The controller of `scenario.controller.kind`, with the scenario's
/// effective bounds (none when `constraints = false`).
pub fn build_controller(scenario: &Scenario) -> anyhow::Result<Box<dyn GrowthController + Send>> {
    match scenario.controller.kind {
        ControllerKind::Jacobian => Ok(Box::new(JacobianController::new(
            scenario.controller.jacobian_gain,
            scenario.effective_bounds(),
        ))),
        ControllerKind::Nmpc => bail!(
            "NMPC not available in this build (scenario `{}`); try `--controller jacobian`",
            scenario.name
        ),
    }
}
