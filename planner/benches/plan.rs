//! `cargo bench -p sprout-planner --bench plan`: plans on seeded fields
//! (`sprout_planner::fields`) and prints the success rate and the planning
//! time per plan (p50 / p99 / max) at the default settings (20 ms budget).
//! Figures only; nothing here asserts a time.

use std::time::{Duration, Instant};

use sprout_common::Bounds;
use sprout_common::rng::SplitMix64;
use sprout_planner::fields;
use sprout_planner::{GrowthPlanner, PlanOutcome, PlannerSettings};

const FIELDS: usize = 100;

/// CPU time of this thread (s): unlike the wall clock, not stretched
/// when other processes share the cores.
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec for the call.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Which fields a row plans on.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Random,
    Wall,
    /// Wall fields where no straight segment to a goal candidate is clear
    /// (a planner allowed no tree samples finds nothing).
    Hard,
}

/// Most wall fields drawn to find [`FIELDS`] hard ones.
const HARD_DRAWS: usize = 200;

fn run(label: &str, sections: usize, kind: Kind, seed: u64) {
    let layout = fields::layout(sections);
    let bounds = Bounds::default().for_layout(&layout);
    let mut rng = SplitMix64::new(seed);
    let made = Instant::now();
    let mut list = Vec::new();
    let mut probe = GrowthPlanner::new(
        PlannerSettings::default()
            .time_budget(Duration::from_secs(10))
            .max_samples(0),
    );
    for _ in 0..if kind == Kind::Hard {
        HARD_DRAWS
    } else {
        FIELDS
    } {
        let field = match kind {
            Kind::Random => fields::random_field(&mut rng, &layout),
            Kind::Wall | Kind::Hard => fields::wall_field(&mut rng, &layout),
        };
        if kind != Kind::Hard
            || probe.plan(&field.problem(&bounds)) == PlanOutcome::NoPathWithinBudget
        {
            list.push(field);
        }
        if list.len() == FIELDS {
            break;
        }
    }
    eprintln!(
        "{label}: fields drawn in {:.1} s",
        made.elapsed().as_secs_f64()
    );
    let n = list.len();
    if n == 0 {
        println!("{label:<28} no such field drawn");
        return;
    }
    let mut planner = GrowthPlanner::new(PlannerSettings::default());
    let mut cpu_ms = Vec::new();
    let (mut ms, mut found, mut knots, mut budget) = (Vec::new(), 0, 0, 0);
    let (mut evals, mut samples) = (0usize, 0usize);
    let mut other = std::collections::BTreeMap::new();
    for field in &list {
        let problem = field.problem(&bounds);
        let (start, cpu) = (Instant::now(), thread_cpu());
        let outcome = planner.plan(&problem);
        ms.push(start.elapsed().as_secs_f64() * 1e3);
        cpu_ms.push((thread_cpu() - cpu) * 1e3);
        evals += planner.stats().evaluations;
        samples += planner.stats().samples;
        match outcome {
            PlanOutcome::Found(plan) => {
                found += 1;
                knots += plan.knots().len();
            }
            PlanOutcome::NoPathWithinBudget => budget += 1,
            o => *other.entry(format!("{o:?}")).or_insert(0) += 1,
        }
    }
    ms.sort_by(f64::total_cmp);
    cpu_ms.sort_by(f64::total_cmp);
    println!(
        "{label:<28} {found:>3}/{n} found ({:.1} %), out of budget {budget}, \
         time p50 {:.2} ms p99 {:.2} ms max {:.2} ms (CPU p50 {:.2} p99 {:.2} max {:.2}); knots {:.1}, samples {:.0}, evaluations {:.0} per plan {}",
        100.0 * found as f64 / n as f64,
        percentile(&ms, 0.5),
        percentile(&ms, 0.99),
        ms[ms.len() - 1],
        percentile(&cpu_ms, 0.5),
        percentile(&cpu_ms, 0.99),
        cpu_ms[cpu_ms.len() - 1],
        knots as f64 / found.max(1) as f64,
        samples as f64 / n as f64,
        evals as f64 / n as f64,
        if other.is_empty() {
            String::new()
        } else {
            format!("{other:?}")
        },
    );
}

fn main() {
    println!("growth planner, default settings ({FIELDS} fields each, ≤ 6 spheres)");
    run("random, 1 section", 1, Kind::Random, 101);
    run("random, 3 sections", 3, Kind::Random, 103);
    run("wall, 1 section", 1, Kind::Wall, 201);
    run("wall, 3 sections", 3, Kind::Wall, 203);
    run("wall needing search, 1 sec.", 1, Kind::Hard, 301);
    run("wall needing search, 3 sec.", 3, Kind::Hard, 303);
}
