//! `sprout bench obstacles`: goal reaching through random obstacle fields
//! with whole-body avoidance (docs/model.md §6), and the cost of large obstacle maps.
//!
//! # Fields (seeded, deterministic: `sprout_planner::fields`)
//! Every field starts from the straight robot (`s = 0.4`, every angle 0)
//! and its goal is the tip of a random configuration. `--kind random`:
//! 1–6 spheres (radius 0.05–0.12 m) near the straight start → goal tip
//! line, kept only when the straight configuration-space path to the goal
//! configuration keeps ≥ 2 cm dense body clearance (s grows monotonically
//! along it: a path the robot can follow). `--kind wall`: 3–6 spheres
//! across the middle of that path, which they block, kept only when a
//! detour through one intermediate configuration is clear by 2 cm. Either
//! way a growth path exists; the controller need not follow it.
//!
//! Each field runs with the planner off (the NMPC alone, straight at the
//! goal) and on (the NMPC tracking the plan's tip path), on the same field.
//! Every field is written to OUT/fields/field-NNN.toml (planner "auto");
//! `--write-fields DIR` also writes DIR/field-NNN.toml with the planner
//! off, the exact scene of the planner-off run (checked on writing), so
//! another solver can be run on the same fields.
//!
//! # Map size
//! `--map-size M1,M2,…` adds, to the first field (the fixed near set), M
//! small spheres (r = 0.02 m) at 4.5–6 m from the base: beyond the tip
//! bounds, more than 1.6 m from anything the robot can reach in these runs.
//! They show what the obstacles that cannot matter cost per step.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;
use sprout::metrics::{Metrics, percentiles};
use sprout::sim::{PlanningEvent, simulate_planned};
use sprout::{Ended, build_controller, simulate};
use sprout_common::Obstacle;
use sprout_common::Scenario;
use sprout_common::rng::SplitMix64;
use sprout_common::scenario::planner::PlannerEnabled;
use sprout_common::sections::SectionLayout;
use sprout_planner::fields::{self, TIP_RADIUS};
use sprout_reference::plan::FollowEvent;

/// Which fields `sprout bench obstacles` draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FieldKind {
    /// Spheres near the straight path, which stays clear.
    Random,
    /// A wall across the straight path; a detour is clear.
    Wall,
}

/// What `sprout bench obstacles` was asked for.
pub struct ObstacleBenchRequest {
    pub fields: usize,
    pub seed: u64,
    pub sections: usize,
    pub kind: FieldKind,
    pub map_sizes: Vec<usize>,
    pub out: PathBuf,
    /// Also write each field, planner off, as a scenario file here.
    pub write_fields: Option<PathBuf>,
    /// `controller.swept_rows` of every run.
    pub swept_rows: sprout_common::scenario::SweptRule,
}

/// Success: the goal within 1 cm and the body no deeper than this in any
/// sphere at the samples (m).
const SUCCESS_CLEARANCE: f64 = -1e-4;

/// The scenario file of a field (body avoidance, goal within 1 cm; the
/// planner on, "auto" with obstacles).
fn field_toml(name: &str, field: &fields::Field) -> String {
    field_toml_with(name, field, "")
}

/// The scenario file of a field with the planner off: the scene the
/// "planner off" run of the bench solves (every number written in full
/// precision), for running the same fields through another solver.
fn field_toml_planner_off(name: &str, field: &fields::Field) -> String {
    field_toml_with(name, field, "\n[planner]\nenabled = false\n")
}

/// [`field_toml`] with `tail` (more tables) appended.
fn field_toml_with(name: &str, field: &fields::Field, tail: &str) -> String {
    let mut obstacles = String::new();
    for o in &field.obstacles {
        let _ = writeln!(
            obstacles,
            "  {{ center = [{}, {}, {}], radius = {} }},",
            o.center[0], o.center[1], o.center[2], o.radius
        );
    }
    let layout = &field.layout;
    let n = layout.sections();
    let list = |f: &dyn Fn(usize) -> f64| {
        let v: Vec<String> = (0..n).map(|i| format!("{}", f(i))).collect();
        v.join(", ")
    };
    let q = &field.start;
    let shape = if n == 1 {
        format!(
            "initial = {{ s = {}, theta = {}, phi = {} }}\n",
            q[0], q[1], q[2]
        )
    } else {
        let proximal: Vec<String> = layout.proximal().iter().map(|l| format!("{l}")).collect();
        format!(
            "proximal_lengths = [{}]\ninitial = {{ s = {}, theta = [{}], phi = [{}] }}\n",
            proximal.join(", "),
            q[0],
            list(&|i| q[SectionLayout::theta_index(i)]),
            list(&|i| q[SectionLayout::phi_index(i)]),
        )
    };
    let g = field.goal;
    format!(
        "name = \"{name}\"\n\
         description = \"sprout bench obstacles field\"\n\
         ts = 0.1\n\
         duration = 60.0\n\
         stop_at_goal = true\n\
         goal_tolerance = 0.01\n\
         {shape}\
         tip_radius = {TIP_RADIUS}\n\
         avoid = \"body\"\n\
         obstacles = [\n{obstacles}]\n\n\
         [reference]\n\
         kind = \"goal\"\n\
         position = [{}, {}, {}]\n\n\
         [controller]\n\
         horizon = 10\n\
         weights = {{ q = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0], r = [0.5, 0.5, 0.5] }}\n\
         {tail}",
        g.x, g.y, g.z
    )
}

/// One field's closed loop, planner off or on.
#[derive(Debug, Clone, Serialize)]
pub struct FieldRun {
    pub success: bool,
    /// `success` and the body also clear between the samples.
    pub success_swept: bool,
    pub ended: &'static str,
    pub final_tip_error_m: f64,
    pub min_body_clearance_m: f64,
    /// Between the samples (`metrics::min_swept_body_clearance`).
    pub min_swept_body_clearance_m: f64,
    pub closed_loop_cost: f64,
    pub steps: usize,
    pub capped_steps: usize,
    pub fallback_steps: usize,
    pub sqp_iterations_mean: f64,
    /// Planning attempts that found a plan / failed (planner on).
    pub plans: usize,
    pub plan_failures: usize,
}

/// One field: its file and its two closed loops.
#[derive(Debug, Clone, Serialize)]
pub struct FieldResult {
    pub name: String,
    pub file: String,
    pub spheres: usize,
    pub planner_off: FieldRun,
    pub planner_on: FieldRun,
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

/// Totals over the fields of one planner setting.
#[derive(Debug, Serialize)]
pub struct Totals {
    pub success_rate: f64,
    pub success_swept_rate: f64,
    pub steps: usize,
    pub capped_steps: usize,
    pub fallback_steps: usize,
    pub solve_us: sprout::metrics::Percentiles,
    pub sqp_iterations_mean: f64,
    pub min_body_clearance_m: f64,
    pub min_swept_body_clearance_m: f64,
}

#[derive(Debug, Serialize)]
pub struct ObstacleBench {
    pub seed: u64,
    pub sections: usize,
    pub kind: FieldKind,
    pub fields: usize,
    pub planner_off: Totals,
    pub planner_on: Totals,
    /// Wall-clock time of every planning attempt (ms).
    pub planning_ms: sprout::metrics::Percentiles,
    pub planning_attempts: usize,
    pub runs: Vec<FieldResult>,
    pub map_size: Vec<MapRun>,
}

/// Solve times (µs) and SQP iterations of a run's steps, appended.
#[derive(Default)]
struct StepPool {
    solve_us: Vec<f64>,
    sqp_iterations: f64,
}

fn run_field(
    s: &Scenario,
    pool: &mut StepPool,
    planning: &mut Vec<PlanningEvent>,
) -> anyhow::Result<FieldRun> {
    let mut controller = build_controller(s)?;
    let (run, events) = simulate_planned(s, controller.as_mut());
    let m = Metrics::compute(s, &run);
    for step in run.samples.iter().filter_map(|x| x.step) {
        pool.solve_us.push(step.solve_time * 1e6);
        pool.sqp_iterations += f64::from(step.sqp_iterations);
    }
    let body = m.min_body_clearance_m.unwrap_or(f64::INFINITY);
    let swept = m.min_swept_body_clearance_m.unwrap_or(f64::INFINITY);
    let success = run.ended == Ended::GoalReached && body >= SUCCESS_CLEARANCE;
    let plans = events
        .iter()
        .filter(|e| e.event == FollowEvent::Planned)
        .count();
    let failures = events.len() - plans;
    planning.extend(events);
    Ok(FieldRun {
        success,
        success_swept: success && swept >= SUCCESS_CLEARANCE,
        ended: run.ended.name(),
        final_tip_error_m: m.final_tip_error_m,
        min_body_clearance_m: body,
        min_swept_body_clearance_m: swept,
        closed_loop_cost: m.closed_loop_cost,
        steps: m.steps,
        capped_steps: m.status_counts.get("max_iterations").copied().unwrap_or(0),
        fallback_steps: m.fallback_steps,
        sqp_iterations_mean: m.sqp_iterations_mean,
        plans,
        plan_failures: failures,
    })
}

fn totals<'a>(runs: impl Iterator<Item = &'a FieldRun>, pool: &mut StepPool) -> Totals {
    let runs: Vec<&FieldRun> = runs.collect();
    let n = runs.len().max(1) as f64;
    let steps: usize = runs.iter().map(|r| r.steps).sum();
    Totals {
        success_rate: runs.iter().filter(|r| r.success).count() as f64 / n,
        success_swept_rate: runs.iter().filter(|r| r.success_swept).count() as f64 / n,
        steps,
        capped_steps: runs.iter().map(|r| r.capped_steps).sum(),
        fallback_steps: runs.iter().map(|r| r.fallback_steps).sum(),
        solve_us: percentiles(&mut pool.solve_us),
        sqp_iterations_mean: pool.sqp_iterations / steps.max(1) as f64,
        min_body_clearance_m: runs
            .iter()
            .map(|r| r.min_body_clearance_m)
            .fold(f64::INFINITY, f64::min),
        min_swept_body_clearance_m: runs
            .iter()
            .map(|r| r.min_swept_body_clearance_m)
            .fold(f64::INFINITY, f64::min),
    }
}

fn write_field(dir: &Path, name: &str, text: &str) -> anyhow::Result<(PathBuf, Scenario)> {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    let scenario = Scenario::from_toml(text, name)?;
    Ok((path, scenario))
}

fn draw(rng: &mut SplitMix64, req: &ObstacleBenchRequest) -> fields::Field {
    let layout = fields::layout(req.sections);
    match req.kind {
        FieldKind::Random => fields::random_field(rng, &layout),
        FieldKind::Wall => fields::wall_field(rng, &layout),
    }
}

/// Run the benchmark; returns the text table (also written as JSON).
pub fn run(req: &ObstacleBenchRequest) -> anyhow::Result<String> {
    let dir = req.out.join("fields");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    if let Some(d) = &req.write_fields {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let mut rng = SplitMix64::new(req.seed);
    let mut runs = Vec::new();
    let (mut off_pool, mut on_pool) = (StepPool::default(), StepPool::default());
    let mut planning = Vec::new();
    let mut first: Option<fields::Field> = None;
    // Each field with the planner off, then on: the same field both ways.
    for i in 0..req.fields {
        let field = draw(&mut rng, req);
        let name = format!("field-{i:03}");
        let (path, mut scenario) = write_field(&dir, &name, &field_toml(&name, &field))?;
        scenario.planner.enabled = PlannerEnabled::Off;
        if let Some(d) = &req.write_fields {
            let off = write_field(d, &name, &field_toml_planner_off(&name, &field))?.1;
            anyhow::ensure!(
                off == scenario,
                "{name}: the written field differs from the run"
            );
        }
        scenario.controller.swept_rows = req.swept_rows;
        let planner_off = run_field(&scenario, &mut off_pool, &mut Vec::new())?;
        scenario.planner.enabled = PlannerEnabled::On;
        let planner_on = run_field(&scenario, &mut on_pool, &mut planning)?;
        runs.push(FieldResult {
            name,
            file: path.display().to_string(),
            spheres: field.obstacles.len(),
            planner_off,
            planner_on,
        });
        first.get_or_insert(field);
    }
    let map_size = match &first {
        Some(near) => map_runs(req, &dir, near)?,
        None => Vec::new(),
    };
    let mut planning_ms: Vec<f64> = planning.iter().map(|e| e.elapsed * 1e3).collect();
    let bench = ObstacleBench {
        seed: req.seed,
        sections: req.sections,
        kind: req.kind,
        fields: runs.len(),
        planner_off: totals(runs.iter().map(|r| &r.planner_off), &mut off_pool),
        planner_on: totals(runs.iter().map(|r| &r.planner_on), &mut on_pool),
        planning_attempts: planning_ms.len(),
        planning_ms: percentiles(&mut planning_ms),
        runs,
        map_size,
    };
    let json = req.out.join("obstacles.json");
    std::fs::write(&json, serde_json::to_string_pretty(&bench)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    let mut text = table(&bench, &json);
    if let Some(d) = &req.write_fields {
        let _ = writeln!(
            text,
            "  wrote {} field files (planner off) to {}",
            bench.fields,
            d.display()
        );
    }
    Ok(text)
}

/// The map-size runs on the first field, planner off (the per-step cost of
/// obstacles that cannot matter).
fn map_runs(
    req: &ObstacleBenchRequest,
    dir: &Path,
    near: &fields::Field,
) -> anyhow::Result<Vec<MapRun>> {
    let mut out = Vec::new();
    if req.map_sizes.is_empty() {
        return Ok(out);
    }
    let mut near_scenario = write_field(dir, "map-0", &field_toml("map-0", near))?.1;
    near_scenario.planner.enabled = PlannerEnabled::Off;
    let near_run = simulate(&near_scenario, build_controller(&near_scenario)?.as_mut());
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
        let mut scenario = write_field(dir, &name, &field_toml(&name, &field))?.1;
        scenario.planner.enabled = PlannerEnabled::Off;
        // The near set's recorded closed loop replayed through the near-set
        // controller and through the map's (far spheres never become
        // relevant, so both see the same states), alternately: one run of
        // each drifts by ±20 % on a shared machine.
        let run = simulate(&scenario, build_controller(&scenario)?.as_mut());
        let m = Metrics::compute(&scenario, &run);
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
        out.push(MapRun {
            far_spheres: extra,
            solve_us: m.solve_us,
            closed_loop_cost: m.closed_loop_cost,
            near_p50_us: near_p50,
            map_p50_us: map_p50,
            p50_ratio: map_p50 / near_p50,
        });
    }
    Ok(out)
}

fn totals_lines(out: &mut String, label: &str, t: &Totals) {
    let _ = writeln!(
        out,
        "  {label}: success {:.1} % (also clear between samples {:.1} %); body clearance ≥ {:.2e} m at the samples, ≥ {:.2e} m between them",
        100.0 * t.success_rate,
        100.0 * t.success_swept_rate,
        t.min_body_clearance_m,
        t.min_swept_body_clearance_m
    );
    let _ = writeln!(
        out,
        "    {} steps, capped {}, fallback {}; solve p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; SQP iterations {:.2} per step",
        t.steps,
        t.capped_steps,
        t.fallback_steps,
        t.solve_us.p50,
        t.solve_us.p99,
        t.solve_us.max,
        t.sqp_iterations_mean
    );
}

fn table(b: &ObstacleBench, json: &Path) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "obstacle fields (seed {}, {:?}, {} section{}): {} fields, whole-body avoidance, SQP, N = 10",
        b.seed,
        b.kind,
        b.sections,
        if b.sections == 1 { "" } else { "s" },
        b.fields
    );
    let _ = writeln!(
        out,
        "  success: goal within 1 cm, body clearance ≥ {SUCCESS_CLEARANCE:e} m at the samples"
    );
    totals_lines(&mut out, "planner off", &b.planner_off);
    totals_lines(&mut out, "planner on ", &b.planner_on);
    let _ = writeln!(
        out,
        "  planning: {} attempts, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        b.planning_attempts, b.planning_ms.p50, b.planning_ms.p99, b.planning_ms.max
    );
    for r in &b.runs {
        let _ = writeln!(
            out,
            "    {} {} spheres: off {:<12} cost {:>10.4} swept {:>9.2e} m | on {:<12} cost {:>10.4} swept {:>9.2e} m, {} plans, {} failed",
            r.name,
            r.spheres,
            r.planner_off.ended,
            r.planner_off.closed_loop_cost,
            r.planner_off.min_swept_body_clearance_m,
            r.planner_on.ended,
            r.planner_on.closed_loop_cost,
            r.planner_on.min_swept_body_clearance_m,
            r.planner_on.plans,
            r.planner_on.plan_failures,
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
