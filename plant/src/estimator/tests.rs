use nalgebra::Vector3;
use sprout_common::Scenario;
use sprout_common::sections::{Shape, shape_from3, shape_tip};

use super::*;
use crate::sensors::Measurement;

fn scenario() -> Scenario {
    Scenario::load("tracking-camera").unwrap()
}

fn q3(s: f64, theta: f64, phi: f64) -> Shape {
    shape_from3(&Vector3::new(s, theta, phi))
}

/// A filter at `q0` whose model is the scenario's plant, driven at `u`
/// for `secs` in 1 ms ticks; the true robot moves on the same model.
fn driven(q0: Shape, u: Shape, secs: f64) -> (Estimator, crate::SimulatedPlant) {
    driven_with(q0, u, secs, [0.0; 3])
}

/// [`driven`] with the lagging actuators' states in the filter too.
fn driven_with(
    q0: Shape,
    u: Shape,
    secs: f64,
    actuator_noise: [f64; 3],
) -> (Estimator, crate::SimulatedPlant) {
    let s = scenario();
    let config = PlantConfig::from_scenario(&s);
    let mut spec = s.plant.sensors.clone().unwrap();
    spec.estimator.actuator_noise = actuator_noise;
    let inf = Shape::repeat(f64::INFINITY);
    let mut est = Estimator::new(&spec, &config, -inf, inf, q0, 0.0);
    let mut truth = crate::SimulatedPlant::new(&config, q0);
    est.set_input(&u, 0.0);
    truth.set_input(&u, 0.0);
    let dt = 1e-3;
    for k in 0..(secs / dt).round() as usize {
        let t = k as f64 * dt;
        est.advance(dt, t);
        truth.advance(dt, t);
    }
    (est, truth)
}

fn tip_at(q: &Shape) -> Vector3<f64> {
    shape_tip(&sprout_common::sections::SectionLayout::SINGLE, q)
}

#[test]
fn late_frames_fused_out_of_order_give_the_in_order_estimate() {
    late_frames_check([0.0; 3]);
    late_frames_check([0.02, 0.03, 0.03]);
}

fn late_frames_check(actuator_noise: [f64; 3]) {
    let q0 = q3(1.0, 0.4, 0.3);
    let u = q3(0.05, 0.1, -0.2);
    let (mut a, truth) = driven_with(q0, u, 0.2, actuator_noise);
    let mut b = a.clone();
    let mut c = a.clone();
    let now = 0.2;
    // Frames off the truth by a few mm, captured 50–110 ms ago, and
    // lengths captured 10–90 ms ago.
    let frames = [
        Measurement::Tip {
            captured: 0.09,
            p: tip_at(&q0) + Vector3::new(0.003, -0.002, 0.001),
        },
        Measurement::Length {
            captured: 0.11,
            s: 1.0 + 0.05 * 0.11 + 0.001,
        },
        Measurement::Tip {
            captured: 0.15,
            p: truth.tip_position() + Vector3::new(-0.002, 0.001, 0.002),
        },
        Measurement::Length {
            captured: 0.19,
            s: truth.configuration()[0] - 0.0005,
        },
    ];
    for m in &frames {
        assert_eq!(a.observe(m, now), Verdict::Taken);
    }
    // The same frames as they arrive from two sensors of different
    // latency: the lengths first.
    for i in [1, 3, 0, 2] {
        assert_eq!(b.observe(&frames[i], now), Verdict::Taken);
    }
    // … and the tip frames only after an estimate was published without
    // them.
    c.observe(&frames[1], now);
    c.observe(&frames[3], now);
    let early = c.estimate(now);
    c.observe(&frames[0], now);
    c.observe(&frames[2], now);
    let (ea, eb, ec) = (a.estimate(now), b.estimate(now), c.estimate(now));
    assert!((ea.q - eb.q).amax() < 1e-12, "{} vs {}", ea.q, eb.q);
    assert!((ea.q - ec.q).amax() < 1e-12, "{} vs {}", ea.q, ec.q);
    assert!((ea.covariance - eb.covariance).amax() < 1e-15);
    assert!((ea.covariance - ec.covariance).amax() < 1e-15);
    assert!(
        (early.q - ea.q).amax() > 1e-6,
        "the late frames moved the estimate"
    );
    let (da, db, dc) = (
        ea.actuator_deviation,
        eb.actuator_deviation,
        ec.actuator_deviation,
    );
    assert!(
        (da - db).amax() < 1e-12 && (da - dc).amax() < 1e-12,
        "{da} {db} {dc}"
    );
    // Only a filter with actuator states learns a rate deviation.
    assert_eq!(da.amax() > 1e-6, actuator_noise[0] > 0.0, "{da}");
    assert_eq!(ea.fix_age, now - 0.15);
    assert_eq!(a.counts().dropped(), 0);
}

#[test]
fn bad_measurements_are_dropped_counted_and_never_applied() {
    let q0 = q3(1.0, 0.4, 0.3);
    let (mut est, truth) = driven(q0, q3(0.05, 0.1, -0.2), 0.3);
    let now = 0.3;
    let good = Measurement::Tip {
        captured: 0.25,
        p: truth.tip_position(),
    };
    assert_eq!(est.observe(&good, now), Verdict::Taken);
    let reference = {
        let mut e = est.clone();
        e.estimate(now)
    };
    let bad = [
        (
            Measurement::Tip {
                captured: 0.31,
                p: truth.tip_position(),
            },
            Verdict::Future,
        ),
        (
            Measurement::Tip {
                captured: 0.27,
                p: Vector3::new(f64::NAN, 0.0, 0.0),
            },
            Verdict::NotFinite,
        ),
        (
            Measurement::Length {
                captured: f64::NAN,
                s: 1.0,
            },
            Verdict::NotFinite,
        ),
        (
            Measurement::Tip {
                captured: 0.24,
                p: truth.tip_position() + Vector3::new(0.01, 0.0, 0.0),
            },
            Verdict::OutOfOrder,
        ),
        (
            Measurement::Length {
                captured: 0.05,
                s: 1.2,
            },
            Verdict::TooOld,
        ),
    ];
    for (m, verdict) in &bad {
        assert_eq!(est.observe(m, now), *verdict, "{m:?}");
    }
    let c = est.counts();
    assert_eq!(
        (c.future, c.not_finite, c.out_of_order, c.too_old),
        (1, 2, 1, 1)
    );
    assert_eq!(c.dropped(), 5);
    let after = est.estimate(now);
    assert_eq!(after.q, reference.q);
    assert_eq!(after.covariance, reference.covariance);
}

#[test]
fn the_gate_rejects_a_wrong_blob_and_keeps_a_good_frame() {
    let q0 = q3(1.0, 0.4, 0.3);
    let (mut est, truth) = driven(q0, q3(0.05, 0.1, -0.2), 0.5);
    let now = 0.5;
    let blob = Measurement::Tip {
        captured: 0.42,
        p: truth.tip_position() + Vector3::new(0.0, 0.5, 0.0),
    };
    est.observe(&blob, now);
    let before = est.estimate(now);
    assert!(
        (before.p - truth.tip_position()).norm() < 1e-9,
        "blob not applied"
    );
    let good = Measurement::Tip {
        captured: 0.45,
        p: truth.tip_position() + Vector3::new(0.002, 0.0, 0.0),
    };
    est.observe(&good, now);
    // Both leave the span a late frame may revise.
    let later = 1.0;
    let (mut est, _) = {
        let mut e = est;
        let dt = 1e-3;
        for k in 500..1000 {
            e.advance(dt, k as f64 * dt);
        }
        (e, ())
    };
    est.estimate(later);
    let c = est.counts();
    assert_eq!((c.rejected, c.tips_fused), (1, 1), "{c:?}");
}

#[test]
fn without_frames_the_estimate_coasts_and_turns_uncertain() {
    let q0 = q3(1.0, 0.4, 0.3);
    let u = q3(0.05, 0.1, -0.2);
    let (mut est, truth) = driven(q0, u, 0.1);
    let frame = Measurement::Tip {
        captured: 0.1,
        p: truth.tip_position(),
    };
    est.observe(&frame, 0.1);
    let fresh = est.estimate(0.1);
    assert!(!fresh.uncertain);
    let spec = scenario().plant.sensors.unwrap();
    let lost_after = spec.lost_after();
    let (mut est, truth) = {
        let (mut e, mut p) = (est, truth);
        let dt = 1e-3;
        for k in 100..1000 {
            let t = k as f64 * dt;
            e.advance(dt, t);
            p.advance(dt, t);
            let x = e.estimate(t + dt);
            // On the model: the noise-free robot is followed exactly.
            assert!((x.q - p.configuration()).amax() < 1e-9);
            assert_eq!(
                x.uncertain,
                t + dt - 0.1 > lost_after,
                "t = {} s, lost after {lost_after} s",
                t + dt
            );
        }
        (e, p)
    };
    let coasted = est.estimate(1.0);
    assert!(coasted.tip_sigma > fresh.tip_sigma * 3.0);
    assert!((coasted.p - truth.tip_position()).norm() < 1e-9);
}
