use sprout_common::Scenario;
use sprout_common::scenario::{ActuatorSpec, DisturbanceSpec};
use sprout_common::sections::{self, SectionLayout, Shape, shape_from3, shape_head3};

/// A one-section `[s, θ, φ]` as a [`Shape`].
fn v(s: f64, theta: f64, phi: f64) -> Shape {
    shape_from3(&nalgebra::Vector3::new(s, theta, phi))
}

use crate::*;

fn tracking() -> Scenario {
    Scenario::load("jacobian").unwrap()
}

fn config_with(disturbance: Option<DisturbanceSpec>) -> PlantConfig {
    let mut scenario = tracking();
    scenario.plant.disturbance = disturbance;
    PlantConfig::from_scenario(&scenario)
}

fn noisy(seed: u64) -> Option<DisturbanceSpec> {
    Some(DisturbanceSpec {
        sigma: [0.05, 0.03, 0.03],
        bias: [0.0, 0.01, -0.01],
        seed,
    })
}

#[test]
fn config_takes_watchdog_and_limits_from_scenario() {
    let c = config_with(None);
    assert!((c.watchdog - 0.3).abs() < 1e-15);
    assert_eq!(c.limits.u_min[0], 0.0);
    assert_eq!(c.limits.u_max[0], 0.1);
    assert_eq!(c.limits.s_range, [0.0, 10.0]);
    let mut free = tracking();
    free.controller.constraints = false;
    assert_eq!(
        PlantConfig::from_scenario(&free).limits,
        ActuatorLimits::unlimited(&SectionLayout::SINGLE)
    );
}

#[test]
fn growth_rate_never_negative_when_constrained() {
    // Strong negative commands plus a noisy disturbance: the robot still
    // never retracts.
    let mut plant = SimulatedPlant::new(&config_with(noisy(7)), v(1.0, 0.0, 0.0));
    let mut s_prev = plant.configuration()[0];
    for k in 0..500 {
        let t = k as f64 * 0.1;
        let u = v(-0.5 * (k % 3) as f64, 0.2, -0.2);
        plant.set_input(&u, t);
        let tick = plant.advance(0.1, t);
        assert!(
            tick.u_applied[0] >= 0.0,
            "ṡ = {} at k = {k}",
            tick.u_applied[0]
        );
        assert!(tick.q[0] >= s_prev);
        s_prev = tick.q[0];
    }
}

#[test]
fn arc_length_stays_in_range_and_reports_effective_rate() {
    // A long watchdog so one 1-s tick is all fresh input.
    let mut config = config_with(None);
    config.watchdog = 10.0;
    let mut plant = SimulatedPlant::new(&config, v(9.95, 0.1, 0.0));
    plant.set_input(&v(0.1, 0.0, 0.0), 0.0);
    // 0.05 m of room, 0.1 m/s for 1 s: stops at s_max after 0.5 s.
    let tick = plant.advance(1.0, 0.0);
    assert_eq!(tick.q[0], 10.0);
    assert!((tick.u_applied[0] - 0.05).abs() < 1e-12);
    assert!(tick.flags.contains(PlantFlags::INPUT_SATURATED));
    let tick = plant.advance(0.1, 1.0);
    assert_eq!(tick.q[0], 10.0);
    assert_eq!(tick.u_applied[0], 0.0);

    // A start outside the range is clamped into it.
    let plant = SimulatedPlant::new(&config_with(None), v(12.0, 0.0, 0.0));
    assert_eq!(plant.configuration()[0], 10.0);
}

#[test]
fn actuator_limits_saturate_the_input() {
    let mut plant = SimulatedPlant::new(&config_with(None), v(1.0, 0.0, 0.0));
    plant.set_input(&v(1.0, 5.0, -5.0), 0.0);
    let tick = plant.advance(0.1, 0.0);
    let lim = std::f64::consts::PI / 10.0;
    assert!((tick.u_applied - v(0.1, lim, -lim)).norm() < 1e-12);
    assert!(tick.flags.contains(PlantFlags::INPUT_SATURATED));
}

/// Binary-exact times (ts = 1/8 s, ticks of 1/64 s) so the deadline falls
/// exactly on a tick boundary.
fn binary_config() -> PlantConfig {
    let mut scenario = tracking();
    scenario.ts = 0.125;
    PlantConfig::from_scenario(&scenario)
}

#[test]
fn watchdog_fires_exactly_after_three_periods() {
    let config = binary_config();
    assert_eq!(config.watchdog, 0.375);
    let dt = 1.0 / 64.0;
    let mut plant = SimulatedPlant::new(&config, v(1.0, 0.0, 0.0));
    let u = v(0.05, 0.1, 0.0);
    plant.set_input(&u, 0.0);
    let mut first_stale = None;
    for k in 0..40 {
        let tick = plant.advance(dt, k as f64 * dt);
        if tick.flags.contains(PlantFlags::SAFE_INPUT) {
            assert!(tick.flags.contains(PlantFlags::STALE_INPUT));
            assert_eq!(tick.u_applied, Shape::zeros());
            first_stale.get_or_insert(k);
        } else {
            assert!(tick.flags.is_empty(), "flags {:?} at tick {k}", tick.flags);
            assert_eq!(tick.u_applied, u);
        }
    }
    // 0.375 s / (1/64 s) = 24 ticks of fresh input.
    assert_eq!(first_stale, Some(24));
    // The robot moved for exactly 0.375 s.
    assert!((plant.configuration() - (v(1.0, 0.0, 0.0) + 0.375 * u)).norm() < 1e-14);
}

#[test]
fn watchdog_splits_a_tick_that_straddles_the_deadline() {
    let mut plant = SimulatedPlant::new(&binary_config(), v(1.0, 0.0, 0.0));
    plant.set_input(&v(0.1, 0.0, 0.0), 0.0);
    let tick = plant.advance(0.75, 0.0);
    assert!(
        tick.flags
            .contains(PlantFlags::SAFE_INPUT | PlantFlags::STALE_INPUT)
    );
    assert!((tick.q[0] - (1.0 + 0.375 * 0.1)).abs() < 1e-15);
    assert!((tick.u_applied[0] - 0.05).abs() < 1e-15);
}

#[test]
fn watchdog_releases_on_fresh_input() {
    let dt = 1.0 / 64.0;
    let mut plant = SimulatedPlant::new(&binary_config(), v(1.0, 0.0, 0.0));
    let u = v(0.05, 0.0, 0.1);
    plant.set_input(&u, 0.0);
    let tick = plant.advance(dt, 0.5);
    assert!(tick.flags.contains(PlantFlags::STALE_INPUT));
    plant.set_input(&u, 0.5 + dt);
    let tick = plant.advance(dt, 0.5 + dt);
    assert!(tick.flags.is_empty());
    assert_eq!(tick.u_applied, u);
}

#[test]
fn no_input_yet_means_safe_input() {
    let mut plant = SimulatedPlant::new(&config_with(noisy(1)), v(1.0, 0.2, 0.3));
    let tick = plant.advance(0.1, 0.0);
    assert!(
        tick.flags
            .contains(PlantFlags::SAFE_INPUT | PlantFlags::NO_INPUT_YET)
    );
    assert_eq!(tick.q, v(1.0, 0.2, 0.3));
}

#[test]
fn non_finite_input_is_replaced_by_safe_input() {
    let mut plant = SimulatedPlant::new(&config_with(None), v(1.0, 0.2, 0.3));
    plant.set_input(&v(f64::NAN, 0.1, 0.1), 0.0);
    let tick = plant.advance(0.1, 0.0);
    assert!(tick.flags.contains(PlantFlags::SAFE_INPUT));
    assert!(!tick.flags.contains(PlantFlags::STALE_INPUT));
    assert_eq!(tick.q, v(1.0, 0.2, 0.3));
}

fn run_noisy(seed: u64) -> Vec<Shape> {
    let mut plant = SimulatedPlant::new(&config_with(noisy(seed)), v(1.0, 0.0, 0.0));
    (0..50)
        .map(|k| {
            let t = k as f64 * 0.1;
            plant.set_input(&v(0.05, 0.0, 0.0), t);
            plant.advance(0.1, t).q
        })
        .collect()
}

#[test]
fn disturbance_is_reproducible_per_seed() {
    assert_eq!(run_noisy(3), run_noisy(3));
    assert_ne!(run_noisy(3), run_noisy(4));
    // And it does disturb.
    let clean = {
        let mut plant = SimulatedPlant::new(&config_with(None), v(1.0, 0.0, 0.0));
        plant.set_input(&v(0.05, 0.0, 0.0), 0.0);
        plant.advance(0.1, 0.0).q
    };
    assert_ne!(run_noisy(3)[0], clean);
}

#[test]
fn disturbance_statistics_match_the_spec() {
    let spec = DisturbanceSpec {
        sigma: [0.02, 0.03, 0.0],
        bias: [0.0, 0.0, 0.5],
        seed: 11,
    };
    let mut d = Disturbance::new(&spec).unwrap();
    let n = 20_000;
    let (mut sum, mut sq) = (Shape::zeros(), Shape::zeros());
    for _ in 0..n {
        let w = d.draw(&SectionLayout::SINGLE);
        sum += w;
        sq += w.component_mul(&w);
    }
    let mean = sum / n as f64;
    let std = (sq / n as f64 - mean.component_mul(&mean)).map(f64::sqrt);
    assert!(mean[0].abs() < 1e-3 && mean[1].abs() < 1e-3);
    assert!((mean[2] - 0.5).abs() < 1e-12);
    assert!((std[0] - 0.02).abs() < 1e-3 && (std[1] - 0.03).abs() < 1e-3);
}

/// One period as 1 step or 100 substeps: same state to rounding, also when
/// the arc length hits its limit mid-period and with a disturbance.
#[test]
fn one_step_equals_hundred_substeps() {
    for (q0, u) in [
        (v(1.0, 0.1, -0.2), v(0.07, 0.2, -0.3)),
        (v(9.995, 0.0, 0.0), v(0.1, -0.1, 0.05)),
    ] {
        let config = config_with(noisy(5));
        let mut coarse = SimulatedPlant::new(&config, q0);
        let mut fine = SimulatedPlant::new(&config, q0);
        for period in 0..20 {
            let t = period as f64 * 0.1;
            coarse.set_input(&u, t);
            let a = coarse.advance(0.1, t);
            fine.set_input(&u, t);
            let mut b = None;
            for i in 0..100 {
                b = Some(fine.advance(0.001, t + i as f64 * 0.001));
            }
            let b = b.unwrap();
            assert!((a.q - b.q).norm() < 1e-12, "{:?} vs {:?}", a.q, b.q);
            assert!((a.p - b.p).norm() < 1e-12);
        }
    }
}

#[test]
fn unconstrained_plant_lets_the_robot_retract() {
    let mut scenario = tracking();
    scenario.controller.constraints = false;
    let mut config = PlantConfig::from_scenario(&scenario);
    config.watchdog = 10.0;
    let mut plant = SimulatedPlant::new(&config, v(1.0, 0.0, 0.0));
    plant.set_input(&v(-2.0, 3.0, -3.0), 0.0);
    let tick = plant.advance(1.0, 0.0);
    assert_eq!(tick.u_applied, v(-2.0, 3.0, -3.0));
    assert_eq!(tick.q, v(-1.0, 3.0, -3.0));
    assert!(tick.flags.is_empty());
}

#[test]
fn tip_is_exact_forward_kinematics() {
    let mut plant = SimulatedPlant::new(&config_with(None), v(1.0, 0.0, 0.0));
    for k in 0..30 {
        let t = k as f64 * 0.1;
        plant.set_input(&v(0.1, 0.3, 0.2), t);
        let tick = plant.advance(0.1, t);
        assert_eq!(
            tick.p,
            sprout_common::kinematics::forward(&shape_head3(&tick.q))
        );
    }
}

#[test]
fn watchdog_of_one_period_does_not_clip_periods_by_rounding() {
    let mut scenario = tracking();
    scenario.plant.watchdog_periods = 1.0;
    let config = PlantConfig::from_scenario(&scenario);
    let mut plant = SimulatedPlant::new(&config, v(1.0, 0.0, 0.0));
    for k in 0..1000 {
        let t = k as f64 * 0.1 + 1234.5;
        plant.set_input(&v(0.01, 0.0, 0.0), t);
        let tick = plant.advance(0.1, t);
        assert!(tick.flags.is_empty(), "k = {k}: {:?}", tick.flags);
    }
    assert!((plant.configuration()[0] - 2.0).abs() < 1e-9);
    // One full period later the input is stale.
    let tick = plant.advance(0.1, 1234.5 + 1000.0 * 0.1);
    assert!(tick.flags.contains(PlantFlags::STALE_INPUT));
}

/// Two sections (docs/model.md §7): every θ_i, φ_i integrates, the proximal length
/// is fixed, the padding stays zero, and the tip is the chained `fk`.
#[test]
fn two_sections_integrate_every_section() {
    let mut scenario = tracking();
    scenario.proximal_lengths = vec![0.5];
    scenario.initial.theta = sprout_common::scenario::PerSection::Each(vec![0.0, 0.1]);
    scenario.initial.phi = sprout_common::scenario::PerSection::Each(vec![0.0, 0.2]);
    let mut config = PlantConfig::from_scenario(&scenario);
    config.watchdog = 10.0;
    assert_eq!(config.layout.sections(), 2);
    let q0 = scenario.initial_shape();
    let mut plant = SimulatedPlant::new(&config, q0);
    let mut u = Shape::zeros();
    u[0] = 0.05;
    u[1] = 0.1;
    u[2] = -0.1;
    u[3] = 0.2;
    u[4] = 0.3;
    u[7] = 9.0; // past 2n + 1: ignored
    plant.set_input(&u, 0.0);
    let tick = plant.advance(0.5, 0.0);
    for i in 0..5 {
        assert!(
            (tick.q[i] - (q0[i] + 0.5 * u[i])).abs() < 1e-15,
            "entry {i}"
        );
    }
    assert_eq!(tick.q[7], 0.0);
    assert_eq!(tick.u_applied[7], 0.0);
    assert!(tick.flags.contains(PlantFlags::INPUT_SATURATED));
    assert_eq!(tick.p, sections::shape_tip(&config.layout, &tick.q));
    // θ̇_2 is limited like θ̇_1 (π/10 rad/s by default).
    u[7] = 0.0;
    u[3] = 5.0;
    plant.set_input(&u, 0.5);
    let tick = plant.advance(0.1, 0.5);
    assert!((tick.u_applied[3] - std::f64::consts::PI / 10.0).abs() < 1e-15);
}

fn lagged(delay: f64) -> PlantConfig {
    let mut scenario = tracking();
    scenario.plant.actuators = ActuatorSpec {
        lag: vec![0.1],
        delay,
    };
    PlantConfig::from_scenario(&scenario)
}

#[test]
fn lagged_actuators_move_the_same_however_finely_a_period_is_integrated() {
    let config = lagged(0.03);
    let mut coarse = SimulatedPlant::new(&config, v(1.0, 0.2, 0.1));
    let mut fine = coarse.clone();
    for k in 0..20 {
        let t = k as f64 * 0.1;
        let u = v(0.05, 0.3 * (t).sin(), -0.2);
        coarse.set_input(&u, t);
        coarse.advance(0.1, t);
        fine.set_input(&u, t);
        for j in 0..100 {
            fine.advance(0.001, t + j as f64 * 0.001);
        }
    }
    let (a, b) = (coarse.configuration(), fine.configuration());
    assert!((a - b).amax() < 1e-9, "{a} vs {b}");
}

#[test]
fn a_lagged_robot_starts_late_and_slowly_and_an_ideal_one_at_once() {
    let ideal = PlantConfig::from_scenario(&tracking());
    let mut plant = SimulatedPlant::new(&lagged(0.05), v(1.0, 0.0, 0.0));
    let mut at_once = SimulatedPlant::new(&ideal, v(1.0, 0.0, 0.0));
    let u = v(0.1, 0.0, 0.0);
    plant.set_input(&u, 0.0);
    at_once.set_input(&u, 0.0);
    let a = plant.advance(0.05, 0.0);
    let b = at_once.advance(0.05, 0.0);
    assert_eq!(a.u_applied[0], 0.0, "within the delay nothing moves");
    assert!((b.u_applied[0] - 0.1).abs() < 1e-15);
    // After the delay: 1 − e^{−t/τ} of the command, exactly.
    let c = plant.advance(0.1, 0.05);
    let exact = 0.1 * (1.0 - 0.1 / 0.1 * (1.0 - (-1.0f64).exp()));
    assert!((c.u_applied[0] - exact).abs() < 1e-12, "{}", c.u_applied[0]);
}

#[test]
fn past_the_watchdog_a_lagged_robot_slows_to_a_stop() {
    let config = lagged(0.0);
    let mut plant = SimulatedPlant::new(&config, v(1.0, 0.0, 0.0));
    plant.set_input(&v(0.1, 0.0, 0.0), 0.0);
    let mut t = 0.0;
    let mut last = None;
    while t < config.watchdog + 1.0 {
        last = Some(plant.advance(0.01, t));
        t += 0.01;
    }
    let last = last.unwrap();
    assert!(
        last.flags
            .contains(PlantFlags::SAFE_INPUT | PlantFlags::STALE_INPUT)
    );
    assert!(
        last.u_applied[0] >= 0.0 && last.u_applied[0] < 1e-5,
        "{}",
        last.u_applied[0]
    );
}
