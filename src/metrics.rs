//! The metrics of docs/model.md §5, as plain functions of a recorded run so every
//! tool computes them the same way.
//!
//! "Applied input" `u_k` is the input the controller sent for
//! `[t_k, t_k + Ts)` (the one passed back to it as `u₋₁` next step); the
//! input-bound check runs on it, so a controller that emits out-of-bound
//! inputs shows up even though the plant's actuators would saturate them.

use std::collections::BTreeMap;

use serde::Serialize;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{Obstacle, Scenario, ShapeBounds};

use crate::sim::{Sample, SimResult};

/// Everything a run reports (serialised into `summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    /// Controller steps K (samples k = 0..K).
    pub steps: usize,
    /// √(mean over k = 0..K of ‖p(t_k) − p_ref(t_k)‖²) (m).
    pub tip_rmse_m: f64,
    /// ‖p(t_K) − p_ref(t_K)‖ (m).
    pub final_tip_error_m: f64,
    /// Σ_{k<K} e(t_{k+1})ᵀ Q_p e(t_{k+1}) + Δu_kᵀ R Δu_k, u₋₁ = 0.
    pub closed_loop_cost: f64,
    /// Largest violation of any of the scenario's bounds (absolute).
    pub max_bound_violation: f64,
    /// The same, per group of bounds.
    pub bound_violation: BoundViolation,
    /// Smallest signed clearance to any obstacle over all samples (m);
    /// `None` without obstacles.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Smallest dense body clearance (docs/model.md §6: 257 arc points of every
    /// section with the body radius, plus the tip with the tip radius) over
    /// all samples (m);
    /// `None` without obstacles. Reported in both `avoid` modes.
    pub min_body_clearance_m: Option<f64>,
    /// The same measure between the samples, where the constraints are
    /// not imposed ([`min_swept_body_clearance`]); `None` without obstacles.
    pub min_swept_body_clearance_m: Option<f64>,
    /// `avoid` mode of the scenario ("body" or "tip").
    pub avoid: &'static str,
    /// Controller wall time per step (µs).
    pub solve_us: Percentiles,
    /// Clarabel iterations per step, mean.
    pub qp_iterations_mean: f64,
    /// QPs per step (SQP iterations), mean.
    pub sqp_iterations_mean: f64,
    /// Steps whose status is a fallback (shifted plan, zero, rejected).
    pub fallback_steps: usize,
    /// Steps whose solve took longer than Ts.
    pub missed_deadlines: usize,
    /// Steps whose plan came from another start than the shifted warm
    /// start (`controller.multi_start`); `None` where the steps came over
    /// IPC, whose input message does not carry it.
    pub basin_switches: Option<usize>,
    /// Steps per status name.
    pub status_counts: BTreeMap<&'static str, usize>,
    /// With `[plant.sensors]`: the estimator's accuracy and counts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimation: Option<crate::estimation::EstimationMetrics>,
}

/// Largest violation of each group of bounds (absolute; 0 when inside),
/// over every entry of the robot's `q` / `u` (2n + 1 of them).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BoundViolation {
    /// `u_min ≤ u_k ≤ u_max` over the applied inputs.
    pub input: f64,
    /// `q_min ≤ q ≤ q_max` over all samples.
    pub configuration: f64,
    /// `p_min ≤ p ≤ p_max` over all samples.
    pub tip: f64,
}

impl BoundViolation {
    /// The largest of the three groups.
    pub fn max(&self) -> f64 {
        self.input.max(self.configuration).max(self.tip)
    }
}

/// Nearest-rank percentiles; NaN when there are no values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
}

impl Metrics {
    /// All metrics of a run of `scenario` (bounds, weights and obstacles
    /// are the scenario's own, whatever the controller was told).
    pub fn compute(scenario: &Scenario, run: &SimResult) -> Self {
        let samples = &run.samples;
        let weights = &scenario.controller.weights;
        let q_p = [weights.q[0], weights.q[1], weights.q[2]];
        let steps: Vec<_> = samples.iter().filter_map(|s| s.step).collect();
        let mut solve_us: Vec<f64> = steps.iter().map(|r| r.solve_time * 1e6).collect();
        let mean = |f: &dyn Fn(&sprout_controller::StepReport) -> f64| {
            if steps.is_empty() {
                0.0
            } else {
                steps.iter().map(f).sum::<f64>() / steps.len() as f64
            }
        };
        let mut status_counts = BTreeMap::new();
        for r in &steps {
            *status_counts.entry(r.status.name()).or_insert(0) += 1;
        }
        let layout = scenario.layout();
        let bound_violation = bound_violation(samples, &layout, &configured_bounds(scenario));
        Self {
            steps: steps.len(),
            tip_rmse_m: tip_rmse(samples),
            final_tip_error_m: samples.last().map_or(f64::NAN, tip_error),
            closed_loop_cost: closed_loop_cost(samples, &layout, q_p, weights.r),
            max_bound_violation: bound_violation.max(),
            bound_violation,
            min_obstacle_clearance_m: min_obstacle_clearance(
                samples,
                &scenario.obstacles,
                scenario.tip_radius,
            ),
            min_body_clearance_m: min_body_clearance(
                samples,
                &layout,
                &scenario.obstacles,
                scenario.body_radius(),
                scenario.tip_radius,
            ),
            min_swept_body_clearance_m: min_swept_body_clearance(
                samples,
                &layout,
                &scenario.obstacles,
                scenario.body_radius(),
                scenario.tip_radius,
            ),
            avoid: scenario.avoid.name(),
            solve_us: percentiles(&mut solve_us),
            qp_iterations_mean: mean(&|r| f64::from(r.qp_iterations)),
            sqp_iterations_mean: mean(&|r| f64::from(r.sqp_iterations)),
            fallback_steps: steps.iter().filter(|r| r.status.is_fallback()).count(),
            missed_deadlines: steps.iter().filter(|r| r.solve_time > scenario.ts).count(),
            basin_switches: Some(steps.iter().filter(|r| r.switched_basin).count()),
            status_counts,
            estimation: crate::estimation::EstimationMetrics::compute(run),
        }
    }
}

/// ‖p − p_ref‖ at one sample (m).
pub fn tip_error(sample: &Sample) -> f64 {
    (sample.p - sample.p_ref).norm()
}

/// Tip RMSE over every sample, initial and final included (m).
pub fn tip_rmse(samples: &[Sample]) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = samples.iter().map(|s| (s.p - s.p_ref).norm_squared()).sum();
    (sum / samples.len() as f64).sqrt()
}

/// The scenario's own bounds for its layout (per section, overrides
/// applied), whether or not the controller was told them
/// (`constraints = false` still measures against them).
pub fn configured_bounds(scenario: &Scenario) -> ShapeBounds {
    if scenario.controller.constraints {
        scenario.shape_bounds()
    } else {
        let mut s = scenario.clone();
        s.controller.constraints = true;
        s.shape_bounds()
    }
}

/// The `[s, θ, φ]` value of `v` that applies to entry `i` of q or u
/// (every `θ_i` takes `v[1]`, every `φ_i` `v[2]`).
pub fn per_dof(v: &[f64; 3], i: usize) -> f64 {
    if i == 0 { v[0] } else { v[2 - i % 2] }
}

/// Closed-loop cost Σ_{k=0..K−1} e(t_{k+1})ᵀ Q_p e(t_{k+1}) + Δu_kᵀ R Δu_k
/// with Δu_k = u_k − u_{k−1}, u₋₁ = 0 (docs/model.md §5); R's `[ṡ, θ̇, φ̇]` weights
/// apply to every section.
pub fn closed_loop_cost(
    samples: &[Sample],
    layout: &SectionLayout,
    q_p: [f64; 3],
    r: [f64; 3],
) -> f64 {
    let mut cost = 0.0;
    let mut u_prev = Shape::zeros();
    for pair in samples.windows(2) {
        let Some(step) = pair[0].step else { break };
        let e = pair[1].p - pair[1].p_ref;
        let du = step.u - u_prev;
        for i in 0..3 {
            cost += q_p[i] * e[i] * e[i] + r[i] * du[i] * du[i];
        }
        for i in 3..layout.dof() {
            cost += per_dof(&r, i) * du[i] * du[i];
        }
        u_prev = step.u;
    }
    cost
}

/// Largest violation of the state bounds over all samples and of the input
/// bounds over the applied inputs, every entry of q and u.
pub fn bound_violation(
    samples: &[Sample],
    layout: &SectionLayout,
    bounds: &ShapeBounds,
) -> BoundViolation {
    let dof = layout.dof();
    let over = |lo: &Shape, hi: &Shape, v: &Shape| {
        (0..dof).fold(0.0_f64, |w, i| w.max(lo[i] - v[i]).max(v[i] - hi[i]))
    };
    let mut worst = BoundViolation::default();
    for s in samples {
        worst.configuration = worst
            .configuration
            .max(over(&bounds.q_min, &bounds.q_max, &s.q));
        let tip = (0..3).fold(0.0_f64, |w, i| {
            w.max(bounds.p_min[i] - s.p[i])
                .max(s.p[i] - bounds.p_max[i])
        });
        worst.tip = worst.tip.max(tip);
        if let Some(step) = &s.step {
            worst.input = worst.input.max(bounds.input_violation(layout, &step.u));
        }
    }
    worst
}

/// Smallest clearance of the tip (radius `tip_radius`) to any obstacle over
/// all samples (m, < 0 inside); `None` without obstacles.
pub fn min_obstacle_clearance(
    samples: &[Sample],
    obstacles: &[Obstacle],
    tip_radius: f64,
) -> Option<f64> {
    obstacles
        .iter()
        .flat_map(|o| samples.iter().map(move |s| o.clearance(&s.p, tip_radius)))
        .reduce(f64::min)
}

/// Smallest dense body clearance of every section
/// ([`sections::shape_body_clearance`]) over all samples (m, < 0 inside);
/// `None` without obstacles.
pub fn min_body_clearance(
    samples: &[Sample],
    layout: &SectionLayout,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    min_clearance_of(
        samples.iter().map(|s| s.q),
        layout,
        obstacles,
        body_radius,
        tip_radius,
    )
}

/// Smallest [`sections::shape_body_clearance`] over `shapes`; `None`
/// without obstacles.
fn min_clearance_of(
    shapes: impl Iterator<Item = Shape>,
    layout: &SectionLayout,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    shapes
        .filter_map(|q| {
            sections::shape_body_clearance(layout, &q, obstacles, body_radius, tip_radius)
        })
        .reduce(f64::min)
}

/// Points per sampling period at which [`min_swept_body_clearance`]
/// evaluates the motion between two samples (the samples excluded).
pub const SWEPT_POINTS: usize = 7;

/// Smallest dense body clearance along the motion between consecutive
/// samples (m, < 0 inside; `None` without obstacles): at
/// `q_k + j/8·(q_{k+1} − q_k)`, j = 1..=7. The plant holds the input over
/// the period, so q moves on that segment (exactly, unless `s` reaches
/// its clamp). The OCP bounds the body only at the samples: sliding along
/// a sphere, the body's points move on chords that cut into it between
/// two samples by about (v·Ts)²/(8R), v the contact point's speed, R the
/// sphere's radius plus the body radius — the margin to add to
/// `body_radius` where that matters.
pub fn min_swept_body_clearance(
    samples: &[Sample],
    layout: &SectionLayout,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    let parts = (SWEPT_POINTS + 1) as f64;
    let between = samples.windows(2).flat_map(|w| {
        (1..=SWEPT_POINTS).map(move |j| w[0].q + (w[1].q - w[0].q) * (j as f64 / parts))
    });
    min_clearance_of(between, layout, obstacles, body_radius, tip_radius)
}

/// Nearest-rank p50 / p99 / max (sorts `values` in place).
pub fn percentiles(values: &mut [f64]) -> Percentiles {
    if values.is_empty() {
        return Percentiles {
            p50: f64::NAN,
            p99: f64::NAN,
            max: f64::NAN,
        };
    }
    values.sort_by(f64::total_cmp);
    let rank = |q: f64| {
        let n = values.len();
        let i = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
        values[i]
    };
    Percentiles {
        p50: rank(0.50),
        p99: rank(0.99),
        max: values[values.len() - 1],
    }
}

/// Mean and sample standard deviation (n − 1; 0 for a single value).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, var.sqrt())
}
