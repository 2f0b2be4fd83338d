//! One controller step, per scenario, mode and horizon (N = 10, 20, 40, 60).
//!
//! Each benchmark replays the closed loop of `sprout sim` (measured state,
//! previous input, reference window of every sample, in order) through one
//! controller, so warm starts are as in a real run; the figure is the time
//! of one `step()`, averaged over the run's samples.

use criterion::{BenchmarkId, Criterion, criterion_group};
use sprout::{build_controller, simulate};
use sprout_common::scenario::SolveMode;
use sprout_common::{ReferencePoint, Scenario, Shape};
use sprout_controller::StepInput;
use sprout_reference::Reference;

struct Recorded {
    t: f64,
    q: Shape,
    u_prev: Shape,
    window: Vec<ReferencePoint>,
}

impl Recorded {
    /// The controller's input at this recorded sample.
    fn input(&self) -> StepInput<'_> {
        StepInput {
            t: self.t,
            q: self.q,
            u_prev: self.u_prev,
            window: &self.window,
        }
    }
}

fn record(scenario: &Scenario) -> Vec<Recorded> {
    let mut controller = build_controller(scenario).unwrap();
    let result = simulate(scenario, controller.as_mut());
    let reference = Reference::from_spec(&scenario.reference);
    let mut u_prev = Shape::zeros();
    let mut out = Vec::new();
    for s in &result.samples {
        let Some(step) = &s.step else { break };
        let mut window = vec![ReferencePoint::default(); scenario.controller.horizon];
        reference.window_into(s.t, scenario.ts, &mut window);
        out.push(Recorded {
            t: s.t,
            q: s.q,
            u_prev,
            window,
        });
        u_prev = step.u;
    }
    out
}

/// Every benchmarked case: scenario × solve mode × horizon N.
fn cases() -> impl Iterator<Item = (&'static str, SolveMode, usize, Scenario)> {
    let names = [
        "tracking",
        "point-stabilization",
        "obstacle-avoidance",
        "tracking-unconstrained",
    ];
    names.into_iter().flat_map(|name| {
        [SolveMode::Sqp, SolveMode::Rti]
            .into_iter()
            .flat_map(move |mode| {
                [10, 20, 40, 60].into_iter().map(move |n| {
                    let mut scenario = Scenario::load(name).unwrap();
                    scenario.controller.mode = mode;
                    scenario.controller.horizon = n;
                    (name, mode, n, scenario)
                })
            })
    })
}

fn controller_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("controller_step");
    group.sample_size(20);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(2));
    for (name, mode, n, scenario) in cases() {
        let samples = record(&scenario);
        let mut controller = build_controller(&scenario).unwrap();
        let label = format!(
            "{name}/{}",
            if mode == SolveMode::Sqp { "sqp" } else { "rti" }
        );
        group.bench_with_input(BenchmarkId::new(label, n), &samples, |b, samples| {
            let mut k = 0;
            b.iter(|| {
                if k == samples.len() {
                    // New run: the controller starts cold, as at t = 0.
                    controller.reset();
                    k = 0;
                }
                let s = &samples[k];
                k += 1;
                controller.step(&s.input())
            });
        });
    }
    group.finish();
}

/// Per-step distribution (criterion reports means over batches of steps):
/// replays each run `REPEATS` times, timing every `step()` on its own.
fn per_step_table() {
    const REPEATS: usize = 5;
    println!("per-step solve time (µs), {REPEATS} replays of each closed loop");
    println!(
        "{:<34} {:>4} {:>9} {:>9} {:>9} {:>9}",
        "scenario/mode", "N", "p50", "p90", "p99", "max"
    );
    for (name, mode, n, scenario) in cases() {
        let samples = record(&scenario);
        let mut controller = build_controller(&scenario).unwrap();
        let mut times = Vec::with_capacity(samples.len() * REPEATS);
        for _ in 0..REPEATS {
            controller.reset();
            for s in &samples {
                let input = s.input();
                let start = std::time::Instant::now();
                std::hint::black_box(controller.step(&input));
                times.push(start.elapsed().as_secs_f64() * 1e6);
            }
        }
        let mode_name = if mode == SolveMode::Sqp { "sqp" } else { "rti" };
        print_row(&format!("{name}/{mode_name}"), n, &mut times);
        if mode == SolveMode::Rti {
            // The feedback phase alone: the preparation (untimed) runs
            // before each sample, as the live controller does.
            let mut feedback = Vec::with_capacity(samples.len() * REPEATS);
            for _ in 0..REPEATS {
                controller.reset();
                for s in &samples {
                    let input = s.input();
                    controller.prepare(&input);
                    let start = std::time::Instant::now();
                    std::hint::black_box(controller.step(&input));
                    feedback.push(start.elapsed().as_secs_f64() * 1e6);
                }
            }
            print_row(&format!("{name}/rti feedback"), n, &mut feedback);
        }
    }
}

fn print_row(label: &str, n: usize, times: &mut [f64]) {
    times.sort_by(f64::total_cmp);
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    println!(
        "{:<34} {:>4} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
        label,
        n,
        pct(0.5),
        pct(0.9),
        pct(0.99),
        pct(1.0)
    );
}

criterion_group!(benches, controller_step);

fn main() {
    // `cargo bench -- --list` and filters go to criterion; the table runs
    // only for a full `cargo bench` or with `-- table`.
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "table") || args.len() <= 2 {
        per_step_table();
    }
    if !args.iter().any(|a| a == "table") {
        benches();
        Criterion::default().configure_from_args().final_summary();
    }
}
