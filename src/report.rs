//! What a run leaves behind: `trajectory.csv`, `summary.json` and a short
//! human summary on stdout.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::Context;
use serde::Serialize;
use sprout_common::Scenario;
use sprout_common::scenario::{ControllerKind, SolveMode};
use sprout_common::sections::{self, SectionLayout};
use sprout_ipc::msg::{GrowthPlan, PlannerStatus};

use crate::metrics::Metrics;
use crate::robustness::RobustnessRow;
use crate::sim::Ended;
use crate::sim::SimResult;

/// Column names of `trajectory.csv` of a one-section robot, in order (see
/// [`trajectory_columns`] for n sections).
pub const TRAJECTORY_COLUMNS: [&str; 24] = [
    "t",
    "s",
    "theta",
    "phi",
    "x",
    "y",
    "z",
    "x_ref",
    "y_ref",
    "z_ref",
    "u_s",
    "u_theta",
    "u_phi",
    "solve_us",
    "qp_iterations",
    "sqp_iterations",
    "kkt_residual",
    "status",
    "body_clearance",
    "warm_retries",
    "cold_starts",
    "clarabel_qps",
    "hessian_repairs",
    "capped_qps",
];

/// The names of the entries of q of a robot of `sections` sections:
/// `s, theta, phi` and, for more sections, `theta_2, phi_2, …, theta_n,
/// phi_n`.
pub fn dof_names(sections: usize) -> Vec<String> {
    let mut names = vec!["s".to_string(), "theta".into(), "phi".into()];
    for i in 2..=sections {
        names.push(format!("theta_{i}"));
        names.push(format!("phi_{i}"));
    }
    names
}

/// `{prefix}{name}{suffix}` for every entry of q (see [`dof_names`]).
pub fn dof_columns(sections: usize, prefix: &str, suffix: &str) -> Vec<String> {
    dof_names(sections)
        .iter()
        .map(|n| format!("{prefix}{n}{suffix}"))
        .collect()
}

/// Column names of `trajectory.csv` for `layout`: [`TRAJECTORY_COLUMNS`]
/// for one section; for n sections `theta_2, phi_2, …` follow `phi` and
/// `u_theta_2, u_phi_2, …` follow `u_phi`.
pub fn trajectory_columns(layout: &SectionLayout) -> Vec<String> {
    let mut cols = vec!["t".to_string()];
    cols.extend(dof_columns(layout.sections(), "", ""));
    cols.extend(TRAJECTORY_COLUMNS[4..10].iter().map(|c| c.to_string()));
    cols.extend(dof_columns(layout.sections(), "u_", ""));
    cols.extend(TRAJECTORY_COLUMNS[13..].iter().map(|c| c.to_string()));
    cols
}

/// Write one row per sample; the final sample's step columns are empty.
/// Floats use Rust's shortest round-trip form, so the file is exact.
/// `body_clearance` is the dense body clearance of docs/model.md §6 over every
/// section (smallest over the scenario's obstacles, m); empty without
/// obstacles.
pub fn write_trajectory_csv(
    path: &Path,
    run: &SimResult,
    scenario: &Scenario,
) -> anyhow::Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = BufWriter::new(file);
    let layout = run.layout;
    let dof = layout.dof();
    let mut columns = trajectory_columns(&layout);
    // A sensed run: the estimate the controller was given, after the rest.
    let sensed = run.sensing.is_some();
    if sensed {
        columns.extend(dof_columns(layout.sections(), "est_", ""));
    }
    writeln!(out, "{}", columns.join(","))?;
    for s in &run.samples {
        write!(out, "{}", s.t)?;
        for v in &s.q.as_slice()[..dof] {
            write!(out, ",{v}")?;
        }
        write!(
            out,
            ",{},{},{},{},{},{}",
            s.p[0], s.p[1], s.p[2], s.p_ref[0], s.p_ref[1], s.p_ref[2]
        )?;
        match &s.step {
            Some(r) => {
                for v in &r.u.as_slice()[..dof] {
                    write!(out, ",{v}")?;
                }
                write!(
                    out,
                    ",{},{},{},{},{}",
                    r.solve_time * 1e6,
                    r.qp_iterations,
                    r.sqp_iterations,
                    r.kkt_residual,
                    r.status.name()
                )?
            }
            None => write!(out, "{}", ",".repeat(dof + 5))?,
        }
        let clearance = sections::shape_body_clearance(
            &layout,
            &s.q,
            &scenario.obstacles,
            scenario.body_radius(),
            scenario.tip_radius,
        );
        match clearance {
            Some(c) => write!(out, ",{c}")?,
            None => write!(out, ",")?,
        }
        match s.step.and_then(|r| r.tally) {
            Some(t) => write!(
                out,
                ",{},{},{},{},{}",
                t.warm_retries, t.cold_starts, t.clarabel_qps, t.hessian_repairs, t.capped_qps
            )?,
            None => write!(out, ",,,,,")?,
        }
        if sensed {
            let q_hat = s.estimate.unwrap_or(s.q);
            for v in &q_hat.as_slice()[..dof] {
                write!(out, ",{v}")?;
            }
        }
        writeln!(out)?;
    }
    out.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The content of `summary.json`.
#[derive(Debug, Serialize)]
pub struct Summary<'a> {
    /// Scenario name.
    pub scenario: &'a str,
    /// Controller name ("nmpc" or "jacobian").
    pub controller: &'a str,
    /// NMPC solve mode; `null` for the Jacobian baseline, which has none.
    pub mode: Option<&'static str>,
    /// Reference window length N given to the controller.
    pub horizon: usize,
    /// Whether the controller imposed the bounds and obstacles.
    pub constraints: bool,
    /// Sample time Ts (s).
    pub ts: f64,
    /// Scheduled run length (s).
    pub duration: f64,
    /// "completed", "goal_reached" or "stalled" (`Ended::Stalled`).
    pub ended: &'static str,
    #[serde(flatten)]
    /// Every metric of docs/model.md §5, flattened into the summary.
    pub metrics: &'a Metrics,
    #[serde(skip_serializing_if = "Option::is_none")]
    /// The robustness study's rows, when the scenario asks for one.
    pub robustness: Option<&'a [RobustnessRow]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    /// The growth planner's attempts, when the planner ran.
    pub planner: Option<PlannerFigures>,
}

/// `summary.json`'s `planner`: what the growth planner did over a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannerFigures {
    /// Attempts (plans made and failures).
    pub attempts: usize,
    /// Plans made (status `found`).
    pub plans_made: usize,
    /// Failed attempts by status name (`no_path_within_budget`, …).
    pub failures: std::collections::BTreeMap<&'static str, usize>,
    /// Wall-clock time of one attempt (ms), median and largest.
    pub planning_ms_p50: f64,
    /// See `planning_ms_p50`.
    pub planning_ms_max: f64,
}

impl PlannerFigures {
    /// The figures of the attempts `messages`; `None` when there were none
    /// (the planner was off).
    pub fn of(messages: &[GrowthPlan]) -> Option<Self> {
        if messages.is_empty() {
            return None;
        }
        let mut failures = std::collections::BTreeMap::new();
        let mut plans_made = 0;
        for m in messages {
            match m.status() {
                PlannerStatus::Found => plans_made += 1,
                other => *failures.entry(other.name()).or_insert(0) += 1,
            }
        }
        let mut ms: Vec<f64> = messages.iter().map(|m| m.planning_time * 1e3).collect();
        let p = crate::metrics::percentiles(&mut ms);
        Some(Self {
            attempts: messages.len(),
            plans_made,
            failures,
            planning_ms_p50: p.p50,
            planning_ms_max: p.max,
        })
    }
}

impl<'a> Summary<'a> {
    /// The summary of one run of `scenario`.
    pub fn new(
        scenario: &'a Scenario,
        run: &'a SimResult,
        metrics: &'a Metrics,
        robustness: Option<&'a [RobustnessRow]>,
    ) -> Self {
        let c = &scenario.controller;
        let mode = match (c.kind, c.mode) {
            (ControllerKind::Jacobian, _) => None,
            (ControllerKind::Nmpc, SolveMode::Sqp) => Some("sqp"),
            (ControllerKind::Nmpc, SolveMode::Rti) => Some("rti"),
        };
        Self {
            scenario: &scenario.name,
            controller: run.controller,
            mode,
            horizon: c.horizon,
            constraints: c.constraints,
            ts: scenario.ts,
            duration: scenario.duration,
            ended: run.ended.name(),
            metrics,
            robustness,
            planner: None,
        }
    }

    /// The same with the planner's figures of the attempts `messages`.
    pub fn with_planner(mut self, messages: &[GrowthPlan]) -> Self {
        self.planner = PlannerFigures::of(messages);
        self
    }
}

/// Write `summary` as pretty JSON (what scripts and the tests read).
pub fn write_summary_json(path: &Path, summary: &Summary<'_>) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

/// The `n` slowest steps of `run`, slowest first: where a solve-time tail
/// comes from (interior-point iterations, warm-start retries, cold starts,
/// Clarabel, Hessian repairs), one line each.
pub fn slowest_steps(run: &SimResult, n: usize) -> String {
    let mut steps: Vec<_> = run
        .samples
        .iter()
        .filter_map(|s| s.step.map(|r| (s.t, r)))
        .collect();
    steps.sort_by(|a, b| b.1.solve_time.total_cmp(&a.1.solve_time));
    let mut out = String::new();
    for (t, r) in steps.iter().take(n) {
        let tally = r
            .tally
            .map(|c| {
                format!(
                    ", {} warm retries, {} cold, {} Clarabel, {} Hessian repairs, {} capped",
                    c.warm_retries, c.cold_starts, c.clarabel_qps, c.hessian_repairs, c.capped_qps
                )
            })
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "    t = {t:7.2} s  {:7.1} µs  {} QP iterations, {} SQP{tally}",
            r.solve_time * 1e6,
            r.qp_iterations,
            r.sqp_iterations
        );
    }
    out
}

/// A few lines for a human.
pub fn human_summary(summary: &Summary<'_>) -> String {
    let m = summary.metrics;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: {} controller{}, N = {}, {} steps, {}",
        summary.scenario,
        summary.controller,
        summary.mode.map(|m| format!(" ({m})")).unwrap_or_default(),
        summary.horizon,
        m.steps,
        summary.ended.replace('_', " ")
    );
    if summary.ended == Ended::Stalled.name() {
        let _ = writeln!(
            out,
            "  stalled             u = 0 for {} steps ({:.1} s), the goal {:.3} m away: the closed \
             loop is at a fixed point, a stationary point of the OCP away from the goal (e.g. \
             the body against obstacles it cannot pass without retracting; the step statuses \
             in trajectory.csv say how the controller got there)",
            Scenario::STALL_STEPS,
            Scenario::STALL_STEPS as f64 * summary.ts,
            m.final_tip_error_m
        );
    }
    let _ = writeln!(out, "  tip RMSE            {:.6} m", m.tip_rmse_m);
    let _ = writeln!(out, "  final tip error     {:.6} m", m.final_tip_error_m);
    let _ = writeln!(out, "  closed-loop cost    {:.6}", m.closed_loop_cost);
    let _ = writeln!(
        out,
        "  max bound violation {:.3e} (input {:.3e}, configuration {:.3e}, tip {:.3e})",
        m.max_bound_violation,
        m.bound_violation.input,
        m.bound_violation.configuration,
        m.bound_violation.tip
    );
    if let Some(c) = m.min_obstacle_clearance_m {
        let _ = writeln!(out, "  min clearance       {c:.6} m (tip)");
    }
    if let Some(c) = m.min_body_clearance_m {
        let _ = writeln!(
            out,
            "  min body clearance  {c:.6} m (dense; avoid = {})",
            m.avoid
        );
    }
    if let Some(c) = m.min_swept_body_clearance_m {
        let _ = writeln!(
            out,
            "  between samples     {c:.6} m (the same, {} points per period)",
            crate::metrics::SWEPT_POINTS
        );
    }
    if let Some(n) = m.status_counts.get("infeasible") {
        let _ = writeln!(
            out,
            "  INFEASIBLE          {n} steps: an obstacle contains the robot's base (u = 0 applied)"
        );
    }
    let _ = writeln!(
        out,
        "  solve time          p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        m.solve_us.p50, m.solve_us.p99, m.solve_us.max
    );
    let _ = writeln!(
        out,
        "  iterations          QP {:.2}, SQP {:.2} per step; {} fallback steps, {} missed deadlines{}",
        m.qp_iterations_mean,
        m.sqp_iterations_mean,
        m.fallback_steps,
        m.missed_deadlines,
        m.basin_switches
            .map(|n| format!(", {n} basin switches"))
            .unwrap_or_default()
    );
    if let Some(e) = &m.estimation {
        let _ = writeln!(
            out,
            "  estimator           tip error p50 {:.2} mm, p99 {:.2} mm, max {:.2} mm; {} frames fused, {} rejected, {} dropped{}",
            e.tip_error_m.p50 * 1e3,
            e.tip_error_m.p99 * 1e3,
            e.tip_error_m.max * 1e3,
            e.tips_fused,
            e.rejected,
            e.dropped,
            e.tip_frames_lost
                .map(|n| format!(", {n} lost"))
                .unwrap_or_default()
        );
        if e.hold_episodes > 0 {
            let _ = writeln!(
                out,
                "  SAFETY HOLDS        {} (tracker lost: u = 0 held for {} steps)",
                e.hold_episodes, e.held_steps
            );
        }
    }
    if let Some(p) = &summary.planner {
        let failed: Vec<String> = p.failures.iter().map(|(k, n)| format!("{n} {k}")).collect();
        let _ = writeln!(
            out,
            "  growth planner      {} plans made, {} failed attempts{}; planning p50 {:.1} ms, max {:.1} ms",
            p.plans_made,
            p.attempts - p.plans_made,
            if failed.is_empty() {
                String::new()
            } else {
                format!(" ({})", failed.join(", "))
            },
            p.planning_ms_p50,
            p.planning_ms_max
        );
    }
    if let Some(rows) = summary.robustness {
        let _ = writeln!(out, "  robustness (tip RMSE over seeds, mean ± std):");
        for r in rows {
            let _ = writeln!(
                out,
                "    Q_p {:?} R {:?} {:<13} {:.6} ± {:.6} m ({} runs{})",
                r.q,
                r.r,
                if r.constraints {
                    "constrained"
                } else {
                    "unconstrained"
                },
                r.rmse_mean,
                r.rmse_std,
                r.runs,
                unconverged(&r.status_counts)
            );
        }
    }
    out
}

/// ", N steps <status>, …" for the steps of a grid point that did not
/// converge (empty when all did, or the controller reports no status).
fn unconverged(counts: &std::collections::BTreeMap<&'static str, usize>) -> String {
    let mut out = String::new();
    for (k, v) in counts {
        if *k != "converged" && *k != "rti_step" {
            let _ = write!(out, ", {v} steps {k}");
        }
    }
    out
}
