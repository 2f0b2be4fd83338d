//! Lagging and delayed actuators (`[plant.actuators]`): the controller's
//! delay compensation predicts exactly where a delayed robot will be, and
//! a delayed robot still reaches its goal.

use sprout::{Ended, build_controller, simulate};
use sprout_common::Scenario;
use sprout_common::scenario::ActuatorSpec;
use sprout_common::sections::shape_from3;
use sprout_controller::nmpc::delay_compensated;
use sprout_plant::{PlantConfig, SimulatedPlant};

#[test]
fn the_compensated_start_is_where_a_delayed_robot_is_when_the_command_acts() {
    let mut scenario = Scenario::load("point-stabilization").unwrap();
    let delay = 0.04;
    scenario.plant.actuators = ActuatorSpec {
        lag: Vec::new(),
        delay,
    };
    let config = PlantConfig::from_scenario(&scenario);
    let bounds = scenario.shape_bounds();
    let mut plant = SimulatedPlant::new(&config, shape_from3(&[0.5, 0.2, 0.1].into()));
    // Within the actuator limits (the plant saturates, the prediction
    // trusts the controller's inputs, which the OCP keeps within them).
    let inputs = [[0.02, 0.1, -0.1], [0.01, -0.05, 0.1], [0.03, 0.0, 0.05]];
    let mut u_prev = shape_from3(&[0.0, 0.0, 0.0].into());
    for (k, u) in inputs.iter().enumerate() {
        let t = k as f64 * scenario.ts;
        let predicted = delay_compensated(&plant.configuration(), &u_prev, delay, &bounds);
        let u = shape_from3(&(*u).into());
        plant.set_input(&u, t);
        plant.advance(delay, t);
        let actual = plant.configuration();
        assert!(
            (predicted - actual).amax() < 1e-12,
            "step {k}: {predicted} vs {actual}"
        );
        plant.advance(scenario.ts - delay, t + delay);
        u_prev = u;
    }
}

#[test]
fn a_robot_with_lag_and_delay_reaches_its_goal_with_and_without_compensation() {
    for compensate in [true, false] {
        let mut scenario = Scenario::load("obstacle-avoidance").unwrap();
        scenario.plant.actuators = ActuatorSpec {
            lag: vec![0.1],
            delay: 0.05,
        };
        scenario.controller.compensate_delay = compensate;
        scenario.validate("test").unwrap();
        let mut controller = build_controller(&scenario).unwrap();
        let run = simulate(&scenario, controller.as_mut());
        let last = run.samples.last().unwrap();
        let goal = scenario.stop_goal().unwrap();
        let err = (last.p - goal).norm();
        eprintln!(
            "compensation {compensate}: {:?} after {} steps, tip error {err:.4} m",
            run.ended,
            run.steps()
        );
        assert!(
            run.ended == Ended::GoalReached,
            "compensation {compensate}: {:?}, tip error {err}",
            run.ended
        );
    }
}
