//! Lagging and delayed actuators (`[plant.actuators]`): the controller's
//! delay compensation predicts exactly where a delayed (and lagging) robot
//! will be, a delayed robot still reaches its goal, and the OCP's lag model
//! keeps a lagging robot's tip where the plan puts it.

use sprout::{Ended, build_controller, simulate};
use sprout_common::Scenario;
use sprout_common::scenario::ActuatorSpec;
use sprout_common::sections::shape_from3;
use sprout_controller::nmpc::{LagTrack, SentInputs, delay_compensated, delay_compensated_lagged};
use sprout_plant::{PlantConfig, SimulatedPlant};

#[test]
fn the_compensated_start_is_where_a_delayed_robot_is_when_the_command_acts() {
    compensated_start_check(&[]);
}

#[test]
fn the_compensated_start_is_where_a_lagging_delayed_robot_is_when_the_command_acts() {
    compensated_start_check(&[0.3, 0.05, 0.0]);
}

/// For a delay shorter than a period and one longer than two: the start
/// the controller predicts (as it does each step, from the inputs of the
/// periods before) is where the plant is when the command takes effect.
fn compensated_start_check(lag: &[f64]) {
    for delay in [0.04, 0.25] {
        let mut scenario = Scenario::load("point-stabilization").unwrap();
        scenario.plant.actuators = ActuatorSpec {
            lag: lag.to_vec(),
            delay,
        };
        let ts = scenario.ts;
        let config = PlantConfig::from_scenario(&scenario);
        let bounds = scenario.shape_bounds();
        let mut plant = SimulatedPlant::new(&config, shape_from3(&[0.5, 0.2, 0.1].into()));
        // Within the actuator limits (the plant saturates, the prediction
        // trusts the controller's inputs, which the OCP keeps within them).
        let inputs = [
            [0.02, 0.1, -0.1],
            [0.01, -0.05, 0.1],
            [0.03, 0.0, 0.05],
            [0.0, 0.08, 0.0],
            [0.02, -0.02, -0.06],
            [0.01, 0.03, 0.02],
        ];
        let tau = std::array::from_fn(|i| lag.get(i).copied().unwrap_or(0.0));
        let mut sent = SentInputs::new(ts);
        let mut track = LagTrack::new(&shape_from3(&tau.into()), ts);
        let mut u_prev = shape_from3(&[0.0, 0.0, 0.0].into());
        for (k, u) in inputs.iter().enumerate() {
            let t = k as f64 * ts;
            sent.push(u_prev);
            track.push(&u_prev);
            let predicted = if lag.is_empty() {
                delay_compensated(&plant.configuration(), &sent, delay, &bounds)
            } else {
                delay_compensated_lagged(&plant.configuration(), &sent, &track, delay, &bounds)
            };
            let u = shape_from3(&(*u).into());
            plant.set_input(&u, t);
            // Where the plant is when this command takes effect.
            let mut probe = plant.clone();
            let mut at = t;
            while at + ts <= t + delay + 1e-12 {
                probe.advance(ts, at);
                at += ts;
            }
            probe.advance(t + delay - at, at);
            let actual = probe.configuration();
            assert!(
                (predicted - actual).amax() < 1e-12,
                "lag {lag:?}, delay {delay}, step {k}: {predicted} vs {actual}"
            );
            plant.advance(ts, t);
            u_prev = u;
        }
    }
}

#[test]
fn modelling_the_lag_keeps_a_lagging_tip_out_of_the_obstacle() {
    let run = |model_lag: bool| {
        let mut scenario = Scenario::load("obstacle-avoidance").unwrap();
        scenario.plant.actuators = ActuatorSpec {
            lag: vec![0.3],
            delay: 0.0,
        };
        scenario.controller.compensate_lag = model_lag;
        let mut controller = build_controller(&scenario).unwrap();
        let run = simulate(&scenario, controller.as_mut());
        assert_eq!(run.ended, Ended::GoalReached, "lag modelled {model_lag}");
        let m = sprout::metrics::Metrics::compute(&scenario, &run);
        (
            m.min_obstacle_clearance_m.expect("obstacles"),
            m.fallback_steps,
        )
    };
    let ((with, fb_with), (without, fb_without)) = (run(true), run(false));
    eprintln!(
        "lag 0.3 s: tip clearance {with:.6} m ({fb_with} fallbacks) modelled, \
         {without:.6} m ({fb_without}) not"
    );
    // The command the OCP plans is the one that moves the lagging robot
    // along the plan, so the tip keeps the clearance the plan keeps.
    assert!(with >= -1e-4, "{with}");
    assert_eq!(fb_with, 0);
    assert!(without < -0.01, "{without}");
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

#[test]
fn delay_compensation_keeps_a_delayed_tip_out_of_the_obstacle() {
    let clearance = |compensate: bool| {
        let mut scenario = Scenario::load("obstacle-avoidance").unwrap();
        scenario.plant.actuators = ActuatorSpec {
            lag: Vec::new(),
            delay: 0.25,
        };
        scenario.controller.compensate_delay = compensate;
        let mut controller = build_controller(&scenario).unwrap();
        let run = simulate(&scenario, controller.as_mut());
        assert_eq!(run.ended, Ended::GoalReached, "compensation {compensate}");
        sprout::metrics::Metrics::compute(&scenario, &run)
            .min_obstacle_clearance_m
            .expect("a scenario with obstacles")
    };
    let (with, without) = (clearance(true), clearance(false));
    eprintln!("delay 0.25 s: tip clearance {with:.6} m compensated, {without:.6} m not");
    // The OCP keeps the clearance of the state it starts from: the
    // compensated start is where the robot is when the command acts.
    assert!(with >= -1e-4, "{with}");
    assert!(without < -0.01, "{without}");
}
