//! `sprout bench numbers`: every built-in scenario in closed loop (SQP and
//! RTI; the Jacobian baseline once), reduced to the numbers that define its
//! behaviour, and compared with a saved baseline.
//!
//! A refactor must move none of them; a solver change names each one it
//! moves. Solve times are printed for orientation but never compared: they
//! depend on the machine.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sprout_common::Scenario;
use sprout_common::builtin;
use sprout_common::scenario::SolveMode;

use crate::metrics::Metrics;
use crate::{build_controller, robustness, simulate};

/// Two numbers are "the same" within this relative tolerance (of
/// max(1, |baseline|)): a refactor that reorders no floating-point
/// operation moves nothing, and one that does moves the last digits only.
pub const SAME_REL_TOL: f64 = 1e-9;

/// One scenario and mode: the compared numbers and, for orientation, the
/// solve-time percentiles.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NumbersRow {
    /// Closed-loop cost (docs/model.md §5).
    pub closed_loop_cost: Option<f64>,
    /// Tip RMSE against the reference (m).
    pub tip_rmse_m: Option<f64>,
    /// Tip error at the last sample (m).
    pub final_tip_error_m: Option<f64>,
    /// Controller steps taken.
    pub steps: Option<f64>,
    /// Largest bound violation over the run.
    pub max_bound_violation: Option<f64>,
    /// Smallest obstacle clearance (m); `None` without obstacles.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Steps that ended at the SQP iteration cap.
    pub capped: Option<f64>,
    /// Median solve time (µs); printed, never compared.
    pub solve_p50_us: Option<f64>,
    /// 99th-percentile solve time (µs); printed, never compared.
    pub solve_p99_us: Option<f64>,
}

impl NumbersRow {
    fn from_metrics(m: &Metrics) -> Self {
        Self {
            closed_loop_cost: Some(m.closed_loop_cost),
            tip_rmse_m: Some(m.tip_rmse_m),
            final_tip_error_m: Some(m.final_tip_error_m),
            steps: Some(m.steps as f64),
            max_bound_violation: Some(m.max_bound_violation),
            min_obstacle_clearance_m: m.min_obstacle_clearance_m,
            capped: Some(m.status_counts.get("max_iterations").copied().unwrap_or(0) as f64),
            solve_p50_us: Some(m.solve_us.p50),
            solve_p99_us: Some(m.solve_us.p99),
        }
    }

    /// The compared fields, by the names the baseline file uses.
    fn compared(&self) -> [(&'static str, Option<f64>); 7] {
        [
            ("closed_loop_cost", self.closed_loop_cost),
            ("tip_rmse_m", self.tip_rmse_m),
            ("final_tip_error_m", self.final_tip_error_m),
            ("steps", self.steps),
            ("max_bound_violation", self.max_bound_violation),
            ("min_obstacle_clearance_m", self.min_obstacle_clearance_m),
            ("capped", self.capped),
        ]
    }
}

/// Rows keyed `scenario/mode`, in a stable order.
pub type Numbers = BTreeMap<String, NumbersRow>;

/// What `sprout bench numbers` was asked for.
pub struct NumbersRequest {
    /// Leave out the robustness grid (the slowest built-in).
    pub quick: bool,
    /// Only scenarios whose name contains this.
    pub only: Option<String>,
}

/// The runs `sprout bench numbers` makes: (scenario, mode) pairs; the
/// Jacobian baseline has no solve mode and runs once.
pub fn cases(req: &NumbersRequest) -> Vec<(&'static str, SolveMode)> {
    let mut out = Vec::new();
    for &name in builtin::NAMES {
        if req.quick && name == "robustness" {
            continue;
        }
        if req.only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        out.push((name, SolveMode::Sqp));
        if !name.starts_with("jacobian") {
            out.push((name, SolveMode::Rti));
        }
    }
    out
}

fn mode_name(mode: SolveMode) -> &'static str {
    match mode {
        SolveMode::Sqp => "sqp",
        SolveMode::Rti => "rti",
    }
}

/// One closed loop as `sprout sim NAME --mode MODE` runs it (for the
/// robustness grid: its first run, as `sprout sim` reports).
pub fn run_case(name: &str, mode: SolveMode) -> anyhow::Result<NumbersRow> {
    let mut scenario = Scenario::load(name)?;
    scenario.controller.mode = mode;
    scenario.validate(&format!("{name} (with --mode {})", mode_name(mode)))?;
    let planned = robustness::plan(&scenario, name)?;
    let metrics = if planned.is_empty() {
        let mut controller = build_controller(&scenario)?;
        let run = simulate(&scenario, controller.as_mut());
        Metrics::compute(&scenario, &run)
    } else {
        robustness::run(&scenario, &planned)?.first_metrics
    };
    Ok(NumbersRow::from_metrics(&metrics))
}

/// Every case of `req`, in order.
pub fn measure(req: &NumbersRequest) -> anyhow::Result<Numbers> {
    let mut out = Numbers::new();
    for (name, mode) in cases(req) {
        let row = run_case(name, mode).with_context(|| format!("{name}/{}", mode_name(mode)))?;
        out.insert(format!("{name}/{}", mode_name(mode)), row);
    }
    Ok(out)
}

/// The fields of `now` that moved beyond [`SAME_REL_TOL`] against `base`,
/// as `name before->after`.
pub fn moved(base: &NumbersRow, now: &NumbersRow) -> Vec<String> {
    base.compared()
        .into_iter()
        .zip(now.compared())
        .filter_map(|((name, b), (_, n))| match (b, n) {
            (Some(b), Some(n)) if (n - b).abs() <= SAME_REL_TOL * b.abs().max(1.0) => None,
            (None, None) => None,
            (b, n) => Some(format!("{name} {}->{}", show(b), show(n))),
        })
        .collect()
}

fn show(v: Option<f64>) -> String {
    v.map_or_else(|| "none".to_string(), |v| format!("{v:.6e}"))
}

/// The table: one row per case, its verdict against `base` ("same",
/// "MOVED …", "new") and a last line counting them.
pub fn table(now: &Numbers, base: Option<&Numbers>) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:34} {:>14} {:>10} {:>6} {:>7} {:>7}  vs baseline",
        "scenario/mode", "cost", "rmse", "capped", "p50us", "p99us"
    );
    let (mut same, mut moved_n, mut new) = (0, 0, 0);
    for (key, row) in now {
        let verdict = match base.and_then(|b| b.get(key)) {
            None => {
                new += 1;
                "new".to_string()
            }
            Some(b) => {
                let m = moved(b, row);
                if m.is_empty() {
                    same += 1;
                    "same".to_string()
                } else {
                    moved_n += 1;
                    format!("MOVED {}", m.join(", "))
                }
            }
        };
        let _ = writeln!(
            out,
            "{key:34} {:>14.6} {:>10.5} {:>6} {:>7.0} {:>7.0}  {verdict}",
            row.closed_loop_cost.unwrap_or(f64::NAN),
            row.tip_rmse_m.unwrap_or(f64::NAN),
            row.capped.unwrap_or(0.0),
            row.solve_p50_us.unwrap_or(f64::NAN),
            row.solve_p99_us.unwrap_or(f64::NAN),
        );
    }
    if base.is_some() {
        let _ = writeln!(out, "{same} same, {moved_n} moved, {new} new");
    }
    out
}

/// Reads a baseline written by [`save`].
pub fn load(path: &Path) -> anyhow::Result<Numbers> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a numbers file", path.display()))
}

/// Writes `numbers` as a baseline (JSON, one object per case).
pub fn save(path: &Path, numbers: &Numbers) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(numbers)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(cost: f64) -> NumbersRow {
        NumbersRow {
            closed_loop_cost: Some(cost),
            steps: Some(10.0),
            ..NumbersRow::default()
        }
    }

    #[test]
    fn a_last_digit_is_the_same_and_a_real_change_is_named() {
        assert!(moved(&row(5033.53), &row(5033.53 * (1.0 + 1e-12))).is_empty());
        let m = moved(&row(5033.53), &row(5033.6));
        assert_eq!(m.len(), 1);
        assert!(m[0].starts_with("closed_loop_cost"), "{m:?}");
    }

    #[test]
    fn a_clearance_that_appears_or_vanishes_counts_as_moved() {
        let mut b = row(1.0);
        b.min_obstacle_clearance_m = Some(0.1);
        assert_eq!(moved(&b, &row(1.0)).len(), 1);
    }

    #[test]
    fn the_cases_skip_rti_for_the_jacobian_baseline() {
        let all = cases(&NumbersRequest {
            quick: false,
            only: None,
        });
        assert!(all.iter().any(|(n, _)| *n == "robustness"));
        assert!(
            all.iter()
                .all(|(n, m)| !(n.starts_with("jacobian") && *m == SolveMode::Rti))
        );
        let quick = cases(&NumbersRequest {
            quick: true,
            only: Some("tracking".into()),
        });
        assert!(quick.iter().all(|(n, _)| n.contains("tracking")));
    }
}
