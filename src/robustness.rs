//! The robustness study (docs/model.md §4): each grid point of weights × each
//! disturbance seed × with and (optionally) without constraints.

use std::collections::BTreeMap;

use serde::Serialize;
use sprout_common::Scenario;
use sprout_common::scenario::ScenarioError;

use crate::build_controller;
use crate::metrics::{Metrics, mean_std};
use crate::sim::{SimResult, simulate};

/// One run of the study: a fully specified scenario.
#[derive(Debug, Clone)]
pub struct PlannedRun {
    /// Index into the scenario's `robustness.grid`.
    pub grid_index: usize,
    /// Whether this run imposes the bounds.
    pub constraints: bool,
    /// The seed of its noise and disturbance.
    pub seed: u64,
    /// The scenario with this grid point's weights and seed.
    pub scenario: Scenario,
}

/// Mean and spread of the tip RMSE at one grid point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobustnessRow {
    /// Position weights `[x, y, z]` of Q.
    pub q: [f64; 3],
    /// Input weights R.
    pub r: [f64; 3],
    /// Whether the bounds were imposed.
    pub constraints: bool,
    /// Mean tip RMSE over the seeds (m).
    pub rmse_mean: f64,
    /// Sample standard deviation (n − 1) of the tip RMSE over the seeds (m).
    pub rmse_std: f64,
    /// Runs averaged (one per seed).
    pub runs: usize,
    /// The seeds, in run order.
    pub seeds: Vec<u64>,
    /// Tip RMSE of each seed, in `seeds` order (m).
    pub rmse: Vec<f64>,
    /// Controller step statuses summed over the seeds' runs (the first
    /// run's own are the summary's `status_counts`).
    pub status_counts: BTreeMap<&'static str, usize>,
}

/// The study's result: one row per (grid point, constraints), and the first
/// run in full (its trajectory is what gets written).
#[derive(Debug, Clone)]
pub struct RobustnessOutcome {
    /// One row per (grid point, constraints).
    pub rows: Vec<RobustnessRow>,
    /// The first run's scenario.
    pub first_scenario: Scenario,
    /// The first run, in full.
    pub first_run: SimResult,
    /// The first run's metrics.
    pub first_metrics: Metrics,
}

/// Expand `base.robustness` into validated scenarios, grid point by grid
/// point, constrained before unconstrained, seeds in order. Validating all
/// of them up front means a bad grid fails before anything runs.
pub fn plan(base: &Scenario, source_name: &str) -> Result<Vec<PlannedRun>, ScenarioError> {
    let Some(study) = &base.robustness else {
        return Ok(Vec::new());
    };
    let modes: &[bool] = if study.with_unconstrained {
        &[true, false]
    } else {
        &[true]
    };
    let mut runs = Vec::new();
    for (grid_index, point) in study.grid.iter().enumerate() {
        for &constraints in modes {
            for &seed in &study.seeds {
                let mut scenario = base.clone();
                scenario.robustness = None;
                scenario.controller.weights.q[..3].copy_from_slice(&point.q);
                scenario.controller.weights.r = point.r;
                scenario.controller.constraints = constraints;
                if let Some(d) = &mut scenario.plant.disturbance {
                    d.seed = seed;
                }
                scenario.validate(&format!("{source_name} robustness.grid[{grid_index}]"))?;
                runs.push(PlannedRun {
                    grid_index,
                    constraints,
                    seed,
                    scenario,
                });
            }
        }
    }
    Ok(runs)
}

/// Run every planned run (sequentially: results are deterministic).
pub fn run(base: &Scenario, planned: &[PlannedRun]) -> anyhow::Result<RobustnessOutcome> {
    let grid = base
        .robustness
        .as_ref()
        .map(|r| r.grid.as_slice())
        .unwrap_or_default();
    let mut rows = Vec::new();
    let mut first = None;
    for group in
        planned.chunk_by(|a, b| a.grid_index == b.grid_index && a.constraints == b.constraints)
    {
        let mut seeds = Vec::with_capacity(group.len());
        let mut rmse = Vec::with_capacity(group.len());
        let mut status_counts = BTreeMap::new();
        for run in group {
            let mut controller = build_controller(&run.scenario)?;
            let result = simulate(&run.scenario, controller.as_mut());
            let metrics = Metrics::compute(&run.scenario, &result);
            seeds.push(run.seed);
            rmse.push(metrics.tip_rmse_m);
            for (&k, &v) in &metrics.status_counts {
                *status_counts.entry(k).or_insert(0) += v;
            }
            if first.is_none() {
                first = Some((run.scenario.clone(), result, metrics));
            }
        }
        let point = grid[group[0].grid_index];
        let (rmse_mean, rmse_std) = mean_std(&rmse);
        rows.push(RobustnessRow {
            q: point.q,
            r: point.r,
            constraints: group[0].constraints,
            rmse_mean,
            rmse_std,
            runs: rmse.len(),
            seeds,
            rmse,
            status_counts,
        });
    }
    let (first_scenario, first_run, first_metrics) =
        first.ok_or_else(|| anyhow::anyhow!("the robustness study has no runs"))?;
    Ok(RobustnessOutcome {
        rows,
        first_scenario,
        first_run,
        first_metrics,
    })
}
