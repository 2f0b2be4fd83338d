//! Which controller a scenario asks for.

use sprout_common::Scenario;
use sprout_controller::GrowthController;

/// The controller of `scenario.controller.kind`, with the scenario's
/// effective bounds (none when `constraints = false`).
pub fn build_controller(scenario: &Scenario) -> anyhow::Result<Box<dyn GrowthController + Send>> {
    sprout_controller::from_scenario(scenario).map_err(|e| {
        anyhow::anyhow!(
            "scenario `{}`: cannot build the controller: {e}",
            scenario.name
        )
    })
}
