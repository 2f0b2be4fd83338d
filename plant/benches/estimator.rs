//! The estimator's cost per plant tick (`cargo bench -p sprout-plant
//! --bench estimator`): a `tracking-camera` robot seen through its sensors,
//! driven at 1 kHz as the plant process ticks, each tick timed — the
//! plant's motion, the sensors, the motion model and the estimate; ticks
//! where a measurement arrives (the filter re-fuses the span a late frame
//! may revise) reported apart. Prints p50 / p99 / max in µs.

use std::time::Instant;

use nalgebra::Vector3;
use sprout_common::Scenario;
use sprout_common::sections::shape_from3;
use sprout_plant::SensedPlant;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn report(name: &str, mut v: Vec<f64>) {
    v.sort_by(f64::total_cmp);
    println!(
        "{name:<34} n = {:>6}  p50 {:>6.2} µs  p99 {:>6.2} µs  max {:>7.2} µs",
        v.len(),
        percentile(&v, 0.5),
        percentile(&v, 0.99),
        v[v.len() - 1]
    );
}

fn main() {
    for (sections, actuated) in [(1usize, false), (1, true), (3, false), (3, true)] {
        let mut scenario = Scenario::load(if sections == 1 {
            "tracking-camera"
        } else {
            "three-section-tracking"
        })
        .unwrap();
        if sections > 1 {
            let camera = Scenario::load("tracking-camera").unwrap();
            scenario.plant.sensors = camera.plant.sensors.clone();
            scenario.plant.actuators = camera.plant.actuators.clone();
        }
        let mut spec = scenario.plant.sensors.clone().unwrap();
        if actuated {
            // The lagging actuators' states in the filter too.
            spec.estimator.actuator_noise = [0.02, 0.03, 0.03];
        }
        let mut plant = SensedPlant::new(&scenario, &spec);
        let dt = 1.0 / scenario.plant.rate_hz;
        let mut u = sprout_common::sections::Shape::zeros();
        u.fixed_rows_mut::<3>(0)
            .copy_from(&Vector3::new(0.02, 0.02, -0.03));
        if sections > 1 {
            u[3] = 0.01;
            u[4] = 0.02;
        }
        let _ = shape_from3;
        let (mut quiet, mut arriving) = (Vec::new(), Vec::new());
        let ticks = 60_000;
        for k in 0..ticks {
            let t = k as f64 * dt;
            if k % 100 == 0 {
                plant.set_input(&u, t);
            }
            let before = plant.estimator_counts();
            let sensed_before = plant.sensor_counts();
            let start = Instant::now();
            plant.advance(dt, t);
            let us = start.elapsed().as_secs_f64() * 1e6;
            let arrived =
                plant.sensor_counts() != sensed_before || plant.estimator_counts() != before;
            if k > 1000 {
                if arrived {
                    arriving.push(us)
                } else {
                    quiet.push(us)
                }
            }
        }
        let states = if actuated {
            "q and the actuator states"
        } else {
            "q"
        };
        println!(
            "{sections} section(s), lag 0.1 s, filter over {states}, 1 kHz ticks, tracker 30 Hz 50 ms late, encoder 100 Hz:"
        );
        report("  tick, no measurement", quiet);
        report("  tick, a measurement captured", arriving);
    }
}
