//! `[plant.sensors]`: what a lab measures instead of the exact
//! configuration — a tip tracker (camera or motion capture: late, noisy,
//! with dropouts and the occasional wrong blob) and a spool encoder on the
//! everted length — and the estimator that turns it into the state the
//! controller sees. Absent: the plant publishes its exact configuration, as
//! before.

use serde::{Deserialize, Serialize};

/// The largest measurement age the estimator can take back in time (s):
/// its history of the model's motion covers this span.
pub const MAX_MEASUREMENT_AGE: f64 = 2.0;

/// `[plant.sensors]`: the simulated sensors and the estimator's tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Seed of the noise, dropouts and outliers: the same seed, the same run.
    #[serde(default = "one")]
    pub seed: u64,
    /// The tip tracker; required (the tip is what makes the bending
    /// observable).
    pub tracker: TrackerSpec,
    /// The length encoder; none: the length is estimated from the tip alone.
    #[serde(default)]
    pub encoder: Option<EncoderSpec>,
    /// The estimator's tuning.
    #[serde(default)]
    pub estimator: EstimatorSpec,
}

/// `[plant.sensors.tracker]`: a tip tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerSpec {
    /// Frames per second (Hz).
    pub rate_hz: f64,
    /// Time from capture to arrival (s).
    #[serde(default)]
    pub latency: f64,
    /// Noise σ per axis (m).
    #[serde(default)]
    pub noise: f64,
    /// Chance that a frame is lost.
    #[serde(default)]
    pub dropout_probability: f64,
    /// Spans of capture time `[from, to]` (s) with no frame at all (an
    /// occluded marker).
    #[serde(default)]
    pub dropouts: Vec<[f64; 2]>,
    /// Chance that a frame reports a wrong blob `outlier_size` away.
    #[serde(default)]
    pub outlier_probability: f64,
    /// Distance of a wrong blob from the tip (m).
    #[serde(default = "half")]
    pub outlier_size: f64,
    /// One wrong blob at every multiple of this time (s); 0: none.
    #[serde(default)]
    pub outlier_every: f64,
    /// Each frame also has a marker at every section's distal end but the
    /// last's (the tip), with the same noise: what makes every section's
    /// bending observable on a robot of several sections.
    #[serde(default)]
    pub markers: bool,
}

/// `[plant.sensors.encoder]`: the spool encoder on the everted length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    /// Readings per second (Hz).
    #[serde(default = "hundred")]
    pub rate_hz: f64,
    /// Noise σ on `s` (m).
    #[serde(default)]
    pub noise: f64,
    /// Time from reading to arrival (s).
    #[serde(default)]
    pub latency: f64,
}

/// `[plant.sensors.estimator]`: the extended Kalman filter's tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorSpec {
    /// σ of the unmodelled rate per input `[ṡ, θ̇, φ̇]` (m/s, rad/s per
    /// √s), applied to every section: how far the robot may drift from the
    /// model of the inputs sent.
    pub process_noise: [f64; 3],
    /// σ of the lagging actuators' output rate about the model's, per
    /// input `[ṡ, θ̇, φ̇]` (m/s, rad/s; every section): the filter also
    /// estimates each lagging actuator's state, as a deviation from the
    /// model that decays with the lag's τ. 0 (the default, as the
    /// simulated actuators do): they follow their model exactly. Ignored
    /// without `plant.actuators.lag`.
    pub actuator_noise: [f64; 3],
    /// A measurement (tip frame or length reading) whose squared
    /// Mahalanobis distance from the prediction exceeds this is rejected as
    /// an outlier (χ²₃ at 0.999: 16.27, the tip frame's three axes).
    pub gate: f64,
    /// The estimate is flagged uncertain once the newest accepted tip frame
    /// is older than this (s); default: the tracker's latency + 3 frames.
    pub lost_after: Option<f64>,
    /// … or once the tip's σ (√trace of its covariance) exceeds this (m).
    pub max_tip_sigma: f64,
    /// Measurements up to this old (s) are fused in capture-time order;
    /// older ones are dropped. Default: the slowest sensor's latency + 2 of
    /// its periods.
    pub max_age: Option<f64>,
    /// Predict the estimate from the newest tip frame to the present with
    /// the inputs sent; false: publish the state as of that frame (what a
    /// pipeline that ignores the tracker's latency sees).
    pub predict_to_now: bool,
}

impl Default for EstimatorSpec {
    fn default() -> Self {
        Self {
            process_noise: [0.002, 0.01, 0.02],
            actuator_noise: [0.0; 3],
            gate: 16.27,
            lost_after: None,
            max_tip_sigma: 0.02,
            max_age: None,
            predict_to_now: true,
        }
    }
}

fn one() -> u64 {
    1
}
fn half() -> f64 {
    0.5
}
fn hundred() -> f64 {
    100.0
}

impl SensorSpec {
    /// The age at which the estimate is flagged uncertain (s).
    pub fn lost_after(&self) -> f64 {
        self.estimator
            .lost_after
            .unwrap_or(self.tracker.latency + 3.0 / self.tracker.rate_hz)
    }

    /// The oldest measurement the estimator takes (s).
    pub fn max_age(&self) -> f64 {
        self.estimator.max_age.unwrap_or_else(|| {
            let tracker = self.tracker.latency + 2.0 / self.tracker.rate_hz;
            let encoder = self.encoder.map_or(0.0, |e| e.latency + 2.0 / e.rate_hz);
            tracker.max(encoder).min(MAX_MEASUREMENT_AGE)
        })
    }

    /// Check the values: `Err((key, problem))` names the offending key.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let t = &self.tracker;
        let key = |k: &str| format!("plant.sensors.{k}");
        let bad = |k: &str, p: String| Err((key(k), p));
        let rate = |k: &str, v: f64| -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 && v <= 10_000.0 {
                Ok(())
            } else {
                bad(k, format!("must be a rate in (0, 10000] Hz, got {v}"))
            }
        };
        let nonneg = |k: &str, v: f64| -> Result<(), (String, String)> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                bad(k, format!("must be a finite number ≥ 0, got {v}"))
            }
        };
        let chance = |k: &str, v: f64| -> Result<(), (String, String)> {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                bad(k, format!("must be a probability in [0, 1], got {v}"))
            }
        };
        let latency = |k: &str, v: f64| -> Result<(), (String, String)> {
            if v.is_finite() && (0.0..MAX_MEASUREMENT_AGE).contains(&v) {
                Ok(())
            } else {
                bad(
                    k,
                    format!("must be 0 ≤ latency < {MAX_MEASUREMENT_AGE} s, got {v}"),
                )
            }
        };
        rate("tracker.rate_hz", t.rate_hz)?;
        latency("tracker.latency", t.latency)?;
        nonneg("tracker.noise", t.noise)?;
        chance("tracker.dropout_probability", t.dropout_probability)?;
        for w in &t.dropouts {
            if !(w[0].is_finite() && w[1].is_finite() && w[0] <= w[1]) {
                return bad(
                    "tracker.dropouts",
                    format!("each span must be [from, to] with from ≤ to, got {w:?}"),
                );
            }
        }
        chance("tracker.outlier_probability", t.outlier_probability)?;
        nonneg("tracker.outlier_size", t.outlier_size)?;
        nonneg("tracker.outlier_every", t.outlier_every)?;
        if let Some(e) = &self.encoder {
            rate("encoder.rate_hz", e.rate_hz)?;
            nonneg("encoder.noise", e.noise)?;
            latency("encoder.latency", e.latency)?;
        }
        let est = &self.estimator;
        if est
            .process_noise
            .iter()
            .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return bad(
                "estimator.process_noise",
                format!("must be finite numbers ≥ 0, got {:?}", est.process_noise),
            );
        }
        if est
            .actuator_noise
            .iter()
            .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return bad(
                "estimator.actuator_noise",
                format!("must be finite numbers ≥ 0, got {:?}", est.actuator_noise),
            );
        }
        if !(est.gate.is_finite() && est.gate > 0.0) {
            return bad("estimator.gate", format!("must be > 0, got {}", est.gate));
        }
        if let Some(v) = est.lost_after
            && !(v.is_finite() && v > 0.0)
        {
            return bad("estimator.lost_after", format!("must be > 0 s, got {v}"));
        }
        if !(est.max_tip_sigma.is_finite() && est.max_tip_sigma > 0.0) {
            return bad(
                "estimator.max_tip_sigma",
                format!("must be > 0 m, got {}", est.max_tip_sigma),
            );
        }
        if let Some(v) = est.max_age
            && !(v.is_finite() && v > 0.0 && v <= MAX_MEASUREMENT_AGE)
        {
            return bad(
                "estimator.max_age",
                format!("must be in (0, {MAX_MEASUREMENT_AGE}] s, got {v}"),
            );
        }
        let needed = t.latency.max(self.encoder.map_or(0.0, |e| e.latency));
        if self.max_age() < needed {
            return bad(
                "estimator.max_age",
                format!(
                    "{} s is shorter than a sensor's latency ({needed} s): every measurement would be dropped",
                    self.max_age()
                ),
            );
        }
        Ok(())
    }
}
