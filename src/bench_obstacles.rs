//! `sprout bench obstacles`: goal reaching through random obstacle fields
//! with whole-body avoidance (docs/model.md §6), and the cost of large obstacle maps.
//!
//! # The field generator (seeded, deterministic)
//! Every field starts from the straight robot `q₀ = [0.4, 0, 0]` (tip
//! `[0, 0, 0.4]`). Its goal is the tip of a random configuration
//! `q_g = [s, θ, φ]`, `s ∈ [1.0, 2.2]`, `θ ∈ [0.4, 2.0]`, `φ ∈ [−π, π)`.
//! Then 1–6 spheres (count uniform, drawn once per field), radius `∈ [0.05, 0.12]` m, each centred
//! at a uniform point of the segment from the start tip to the goal
//! (parameter `∈ [0.15, 0.85]`) moved by a random offset of length
//! `∈ [0, 0.25]` m: they sit between start and goal, where the body sweeps.
//! A field is kept only if it is **feasible** with a margin: along the
//! straight configuration-space path `q(λ) = q₀ + λ(q_g − q₀)`, λ on 101
//! points (s grows monotonically: a path the robot can follow), the dense
//! body clearance of docs/model.md §6 is ≥ 0.02 m for every sphere; otherwise goal
//! and spheres are drawn again (the count stays). The path's existence proves feasibility; the controller
//! need not follow it.
//!
//! # Map size
//! `--map-size M1,M2,…` adds, to the first field (the fixed near set), M
//! small spheres (r = 0.02 m) at 4.5–6 m from the base: beyond the tip
//! bounds, more than 1.6 m from anything the robot can reach in these runs.
//! They show what the obstacles that cannot matter cost per step.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use nalgebra::Vector3;
use serde::Serialize;
use sprout::metrics::{Metrics, percentiles};
use sprout::{Ended, build_controller, simulate};
use sprout_common::rng::SplitMix64;
use sprout_common::{Obstacle, Scenario, kinematics};

/// What `sprout bench obstacles` was asked for.
pub struct ObstacleBenchRequest {
    pub fields: usize,
    pub seed: u64,
    pub map_sizes: Vec<usize>,
    pub out: PathBuf,
}

const Q0: [f64; 3] = [0.4, 0.0, 0.0];
const TIP_RADIUS: f64 = 0.05;

/// One generated field: its goal and spheres.
#[derive(Debug, Clone, Serialize)]
pub struct Field {
    pub goal: [f64; 3],
    pub obstacles: Vec<Obstacle>,
}

/// Draw one feasible field (see the module doc).
fn draw_field(rng: &mut SplitMix64) -> Field {
    let q0 = Vector3::from(Q0);
    let start_tip = kinematics::forward(&q0);
    let count = 1 + (rng.next_u64() % 6) as usize;
    loop {
        let qg = Vector3::new(
            rng.uniform(1.0, 2.2),
            rng.uniform(0.4, 2.0),
            rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
        );
        let goal = kinematics::forward(&qg);
        let obstacles: Vec<Obstacle> = (0..count)
            .map(|_| {
                let radius = rng.uniform(0.05, 0.12);
                let lambda = rng.uniform(0.15, 0.85);
                let offset = rng.direction() * rng.uniform(0.0, 0.25);
                let c = start_tip + lambda * (goal - start_tip) + offset;
                Obstacle {
                    center: [c.x, c.y, c.z],
                    radius,
                }
            })
            .collect();
        let feasible = (0..=100).all(|i| {
            let q = q0 + (i as f64 / 100.0) * (qg - q0);
            sprout_common::body_clearance(&q, &obstacles, TIP_RADIUS, TIP_RADIUS)
                .is_some_and(|c| c >= 0.02)
        });
        if feasible {
            return Field {
                goal: [goal.x, goal.y, goal.z],
                obstacles,
            };
        }
    }
}

/// The scenario file of a field (body avoidance, goal within 1 cm).
fn field_toml(name: &str, field: &Field) -> String {
    let mut obstacles = String::new();
    for o in &field.obstacles {
        let _ = writeln!(
            obstacles,
            "  {{ center = [{}, {}, {}], radius = {} }},",
            o.center[0], o.center[1], o.center[2], o.radius
        );
    }
    format!(
        "name = \"{name}\"\n\
         description = \"sprout bench obstacles field\"\n\
         ts = 0.1\n\
         duration = 60.0\n\
         stop_at_goal = true\n\
         goal_tolerance = 0.01\n\
         initial = {{ s = {}, theta = {}, phi = {} }}\n\
         tip_radius = {TIP_RADIUS}\n\
         avoid = \"body\"\n\
         obstacles = [\n{obstacles}]\n\n\
         [reference]\n\
         kind = \"goal\"\n\
         position = [{}, {}, {}]\n\n\
         [controller]\n\
         horizon = 10\n\
         weights = {{ q = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0], r = [0.5, 0.5, 0.5] }}\n",
        Q0[0], Q0[1], Q0[2], field.goal[0], field.goal[1], field.goal[2]
    )
}

/// One field's run.
#[derive(Debug, Clone, Serialize)]
pub struct FieldRun {
    pub name: String,
    pub file: String,
    pub spheres: usize,
    pub success: bool,
    pub ended: &'static str,
    pub final_tip_error_m: f64,
    pub min_body_clearance_m: f64,
    /// Between the samples, where no constraint holds the body
    /// (`metrics::min_swept_body_clearance`); not part of `success`.
    pub min_swept_body_clearance_m: f64,
    pub closed_loop_cost: f64,
    pub steps: usize,
    pub capped_steps: usize,
    pub fallback_steps: usize,
    pub sqp_iterations_mean: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MapRun {
    pub far_spheres: usize,
    pub solve_us: sprout::metrics::Percentiles,
    pub closed_loop_cost: f64,
    /// Median per-step solve time of the near set's closed loop replayed
    /// `MAP_REPEATS` times, alternately, through the near set's controller
    /// and this map's, and their ratio.
    pub near_p50_us: f64,
    pub map_p50_us: f64,
    pub p50_ratio: f64,
}

/// Alternating replays through the near set's and each map's controller.
const MAP_REPEATS: usize = 5;

/// Time every step of `run`'s closed loop through `c` (reset first),
/// appending µs to `out`.
fn replay(
    s: &Scenario,
    run: &sprout::SimResult,
    c: &mut dyn sprout_controller::GrowthController,
    out: &mut Vec<f64>,
) {
    let reference = sprout_reference::Reference::from_spec(&s.reference);
    let mut window = vec![sprout_common::ReferencePoint::default(); s.controller.horizon];
    let mut u_prev = sprout_common::sections::Shape::zeros();
    c.reset();
    for sample in &run.samples {
        let Some(step) = sample.step else { break };
        reference.window_into(sample.t, s.ts, &mut window);
        let input = sprout_controller::StepInput {
            t: sample.t,
            q: sample.q,
            u_prev,
            window: &window,
        };
        let start = std::time::Instant::now();
        std::hint::black_box(c.step(&input));
        out.push(start.elapsed().as_secs_f64() * 1e6);
        u_prev = step.u;
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[derive(Debug, Serialize)]
pub struct ObstacleBench {
    pub seed: u64,
    pub fields: usize,
    pub success_rate: f64,
    pub steps: usize,
    pub capped_steps: usize,
    pub fallback_steps: usize,
    pub solve_us: sprout::metrics::Percentiles,
    pub sqp_iterations_mean: f64,
    pub runs: Vec<FieldRun>,
    pub map_size: Vec<MapRun>,
}

fn run_scenario(s: &Scenario) -> anyhow::Result<(sprout::SimResult, Metrics)> {
    let mut controller = build_controller(s)?;
    let run = simulate(s, controller.as_mut());
    let m = Metrics::compute(s, &run);
    Ok((run, m))
}

fn write_field(dir: &Path, name: &str, field: &Field) -> anyhow::Result<(PathBuf, Scenario)> {
    let text = field_toml(name, field);
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, &text).with_context(|| format!("cannot write {}", path.display()))?;
    let scenario = Scenario::from_toml(&text, name)?;
    Ok((path, scenario))
}

/// Run the benchmark; returns the text table (also written as JSON).
pub fn run(req: &ObstacleBenchRequest) -> anyhow::Result<String> {
    let dir = req.out.join("fields");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut rng = SplitMix64::new(req.seed);
    let mut runs = Vec::new();
    let mut all_us = Vec::new();
    let mut first: Option<Field> = None;
    let (mut sqp_sum, mut steps) = (0.0, 0usize);
    for i in 0..req.fields {
        let field = draw_field(&mut rng);
        let name = format!("field-{:03}", i);
        let (path, scenario) = write_field(&dir, &name, &field)?;
        let (run, m) = run_scenario(&scenario)?;
        for s in run.samples.iter().filter_map(|s| s.step) {
            all_us.push(s.solve_time * 1e6);
            sqp_sum += f64::from(s.sqp_iterations);
        }
        steps += m.steps;
        let body = m.min_body_clearance_m.unwrap_or(f64::INFINITY);
        let success = run.ended == Ended::GoalReached && body >= -1e-4;
        if first.is_none() {
            first = Some(field.clone());
        }
        runs.push(FieldRun {
            name,
            file: path.display().to_string(),
            spheres: field.obstacles.len(),
            success,
            ended: run.ended.name(),
            final_tip_error_m: m.final_tip_error_m,
            min_body_clearance_m: body,
            min_swept_body_clearance_m: m.min_swept_body_clearance_m.unwrap_or(f64::INFINITY),
            closed_loop_cost: m.closed_loop_cost,
            steps: m.steps,
            capped_steps: m.status_counts.get("max_iterations").copied().unwrap_or(0),
            fallback_steps: m.fallback_steps,
            sqp_iterations_mean: m.sqp_iterations_mean,
        });
    }
    let mut map_size = Vec::new();
    if let Some(near) = &first {
        let near_scenario = write_field(&dir, "map-0", near)?.1;
        let (near_run, _) = run_scenario(&near_scenario)?;
        for &extra in &req.map_sizes {
            let mut field = near.clone();
            let mut far = SplitMix64::new(req.seed ^ 0x5eed_fa12);
            for _ in 0..extra {
                let c = far.direction() * far.uniform(4.5, 6.0);
                field.obstacles.push(Obstacle {
                    center: [c.x, c.y, c.z],
                    radius: 0.02,
                });
            }
            let name = format!("map-{extra}");
            let (_, scenario) = write_field(&dir, &name, &field)?;
            // Per-step solve time of the near set's recorded closed loop
            // replayed through the near-set controller and through the
            // map's (each built once; far spheres never become relevant,
            // so both see the same states), alternately MAP_REPEATS times:
            // the ratio of the pooled medians. One run of each drifts by
            // ±20 % on a shared machine.
            let (_, m) = run_scenario(&scenario)?;
            let mut near_c = build_controller(&near_scenario)?;
            let mut map_c = build_controller(&scenario)?;
            let (mut near_us, mut map_us) = (Vec::new(), Vec::new());
            // One untimed replay each first (caches, branch predictors).
            replay(&near_scenario, &near_run, near_c.as_mut(), &mut Vec::new());
            replay(&scenario, &near_run, map_c.as_mut(), &mut Vec::new());
            for _ in 0..MAP_REPEATS {
                replay(&near_scenario, &near_run, near_c.as_mut(), &mut near_us);
                replay(&scenario, &near_run, map_c.as_mut(), &mut map_us);
            }
            let (near_p50, map_p50) = (median(&mut near_us), median(&mut map_us));
            map_size.push(MapRun {
                far_spheres: extra,
                solve_us: m.solve_us,
                closed_loop_cost: m.closed_loop_cost,
                near_p50_us: near_p50,
                map_p50_us: map_p50,
                p50_ratio: map_p50 / near_p50,
            });
        }
    }
    let n = runs.len().max(1) as f64;
    let bench = ObstacleBench {
        seed: req.seed,
        fields: runs.len(),
        success_rate: runs.iter().filter(|r| r.success).count() as f64 / n,
        steps,
        capped_steps: runs.iter().map(|r| r.capped_steps).sum(),
        fallback_steps: runs.iter().map(|r| r.fallback_steps).sum(),
        solve_us: percentiles(&mut all_us),
        sqp_iterations_mean: sqp_sum / steps.max(1) as f64,
        runs,
        map_size,
    };
    let json = req.out.join("obstacles.json");
    std::fs::write(&json, serde_json::to_string_pretty(&bench)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    Ok(table(&bench, &json))
}

fn table(b: &ObstacleBench, json: &Path) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "obstacle fields (seed {}): {} fields, {} steps, whole-body avoidance, SQP, N = 10",
        b.seed, b.fields, b.steps
    );
    let _ = writeln!(
        out,
        "  success (goal within 1 cm, body clearance ≥ −1e-4 m)  {:.1} %",
        100.0 * b.success_rate
    );
    let _ = writeln!(
        out,
        "  capped steps {} ({:.2} %), fallback steps {}",
        b.capped_steps,
        100.0 * b.capped_steps as f64 / b.steps.max(1) as f64,
        b.fallback_steps
    );
    let _ = writeln!(
        out,
        "  solve p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; SQP iterations {:.2} per step",
        b.solve_us.p50, b.solve_us.p99, b.solve_us.max, b.sqp_iterations_mean
    );
    for r in &b.runs {
        let _ = writeln!(
            out,
            "    {} {} spheres: {:<12} cost {:>10.6} body clearance {:>10.2e} m (between samples {:>10.2e} m), capped {}",
            r.name,
            r.spheres,
            r.ended,
            r.closed_loop_cost,
            r.min_body_clearance_m,
            r.min_swept_body_clearance_m,
            r.capped_steps
        );
    }
    for m in &b.map_size {
        let _ = writeln!(
            out,
            "  map +{:>6} far spheres: solve p50 {:>8.0} µs vs {:>6.0} µs near set alone ({:.2}×; replayed, medians over {MAP_REPEATS} alternating replays), p99 {:>8.0} µs",
            m.far_spheres, m.map_p50_us, m.near_p50_us, m.p50_ratio, m.solve_us.p99
        );
    }
    let _ = writeln!(out, "  wrote {}", json.display());
    out
}
