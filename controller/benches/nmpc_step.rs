//! One NMPC step through the pure API (no root crate, no IPC): each case
//! replays a recorded closed loop (exact-integrator plant) so warm starts
//! are as in a run; the figure is the time of one `step()`. A per-step
//! median table (`REPEATS` replays, every step timed on its own) comes
//! first, then criterion's means.

use criterion::{BenchmarkId, Criterion};
use sprout_common::scenario::{AvoidMode, QpSolver, SolveMode};
use sprout_common::sections::{self, Shape};
use sprout_common::{ReferencePoint, Scenario};
use sprout_controller::{GrowthController, StepInput, from_scenario};
use sprout_reference::Reference;

struct Recorded {
    t: f64,
    q: Shape,
    u_prev: Shape,
    window: Vec<ReferencePoint>,
}

fn input<'a>(s: &'a Recorded) -> StepInput<'a> {
    StepInput {
        t: s.t,
        q: s.q,
        u_prev: s.u_prev,
        window: &s.window,
    }
}

fn record(s: &Scenario) -> Vec<Recorded> {
    let mut c = from_scenario(s).unwrap();
    let reference = Reference::from_spec(&s.reference);
    let layout = s.layout();
    let bounds = s.shape_bounds();
    let mut q = s.initial_shape();
    let mut u_prev = Shape::zeros();
    let goal = s.stop_goal();
    let mut out = Vec::new();
    for k in 0..s.steps() {
        if s.stop_at_goal
            && goal
                .is_some_and(|g| (sections::shape_tip(&layout, &q) - g).norm() < s.goal_tolerance)
        {
            break;
        }
        let t = k as f64 * s.ts;
        let mut window = vec![ReferencePoint::default(); s.controller.horizon];
        reference.window_into(t, s.ts, &mut window);
        let rec = Recorded {
            t,
            q,
            u_prev,
            window,
        };
        let u = c.step(&input(&rec)).u;
        out.push(rec);
        q += s.ts * u;
        for i in 0..layout.dof() {
            q[i] = q[i].clamp(bounds.q_min[i], bounds.q_max[i]);
        }
        u_prev = u;
    }
    out
}

/// A multi-section variant of the obstacle-avoidance scenario (whole-body
/// avoidance, the goal moved within the robot's reach).
fn sections_scenario(proximal: &str, n: usize) -> Scenario {
    let zeros = vec!["0.0"; n].join(", ");
    let text = format!(
        r#"
name = "sections-{n}"
ts = 0.1
duration = 30.0
proximal_lengths = [{proximal}]
initial = {{ s = 0.4, theta = [{zeros}], phi = [{zeros}] }}
avoid = "body"
tip_radius = 0.05
obstacles = [{{ center = [0.25, 0.25, 0.75], radius = 0.12 }}]
[reference]
kind = "goal"
position = [0.6, 0.4, 1.0]
[controller]
horizon = 10
"#
    );
    Scenario::from_toml(&text, "bench").unwrap()
}

/// A case label's mode part.
fn mode_name(mode: SolveMode) -> &'static str {
    if mode == SolveMode::Sqp { "sqp" } else { "rti" }
}

/// The built-in constrained tracking in `mode` at horizon `n` (the
/// horizon-scaling cases).
fn tracking_at(mode: SolveMode, n: usize) -> Scenario {
    let mut s = Scenario::load("tracking").unwrap();
    s.controller.mode = mode;
    s.controller.horizon = n;
    s
}

fn cases() -> Vec<(String, Scenario)> {
    let mut out = Vec::new();
    for (name, body) in [
        ("tracking", false),
        ("point-stabilization", false),
        ("obstacle-avoidance", false),
        ("obstacle-avoidance-high", true),
    ] {
        for mode in [SolveMode::Sqp, SolveMode::Rti] {
            let mut s = Scenario::load(name).unwrap();
            s.controller.mode = mode;
            if body {
                s.avoid = AvoidMode::Body;
            }
            let m = mode_name(mode);
            let b = if body { "-body" } else { "" };
            out.push((format!("{name}{b}/{m}"), s));
        }
    }
    for (proximal, n) in [("0.5", 2), ("0.4, 0.4", 3)] {
        for mode in [SolveMode::Sqp, SolveMode::Rti] {
            let mut s = sections_scenario(proximal, n);
            s.controller.mode = mode;
            let m = mode_name(mode);
            out.push((format!("{n}-sections-body/{m}"), s));
        }
    }
    // The multi-section built-ins; three-section-tracking (n = 3, N = 20)
    // is the multi-section speed target.
    for name in ["two-section-around", "three-section-tracking"] {
        for mode in [SolveMode::Sqp, SolveMode::Rti] {
            let mut s = Scenario::load(name).unwrap();
            s.controller.mode = mode;
            let m = mode_name(mode);
            out.push((format!("{name}/{m}"), s));
        }
    }
    // RTI with every QP run to its tolerance, beside the capped default
    // (`controller.rti_qp_iterations`).
    for name in ["tracking", "three-section-tracking"] {
        let mut s = Scenario::load(name).unwrap();
        s.controller.mode = SolveMode::Rti;
        s.controller.rti_qp_iterations = 0;
        out.push((format!("{name}/rti-uncapped"), s));
    }
    out
}

const REPEATS: usize = 5;

/// Percentiles of a sample (sorted in place).
fn percentiles(times: &mut [f64]) -> [f64; 3] {
    times.sort_by(f64::total_cmp);
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    [pct(0.5), pct(0.9), pct(0.99)]
}

/// `-- ratio [rounds]`: the horizon target (N = 60 within 3.3× of N = 20)
/// measured with the replays interleaved (SQP and RTI, N = 20 and 60), one
/// replay each in turn, so a slow spell of a shared machine lands on both
/// (a table runs each case's replays in a block, and a virtual machine's
/// speed can swing within minutes). Per round, the p50 of each horizon's
/// steps and their ratio; then the median ratio.
fn horizon_ratio(rounds: usize) {
    println!(
        "tracking, banded QP: per-step p50 (µs) at N = 20 and N = 60, SQP and RTI replays interleaved"
    );
    let modes = [SolveMode::Sqp, SolveMode::Rti];
    // Replays in the order sqp N = 20, sqp N = 60, rti N = 20, rti N = 60.
    let mut runs: Vec<_> = modes
        .iter()
        .flat_map(|&mode| {
            [20, 60].into_iter().map(move |n| {
                let s = tracking_at(mode, n);
                let rec = record(&s);
                (from_scenario(&s).unwrap(), rec)
            })
        })
        .collect();
    let mut ratios = [Vec::new(), Vec::new()];
    let mut same_work = [Vec::new(), Vec::new()];
    for round in 0..rounds {
        let mut times: [Vec<f64>; 4] = Default::default();
        // The steps of the most common kind (one QP of two interior-point
        // iterations): the same work at both horizons,
        // so their p50 ratio is the per-stage cost's, without the shift of
        // the overall p50 between step kinds (their shares differ by mode
        // and horizon).
        let mut two: [Vec<f64>; 4] = Default::default();
        for _ in 0..REPEATS {
            for (i, (c, rec)) in runs.iter_mut().enumerate() {
                c.reset();
                for r in rec.iter() {
                    let start = std::time::Instant::now();
                    let report = std::hint::black_box(c.step(&input(r)));
                    let us = start.elapsed().as_secs_f64() * 1e6;
                    times[i].push(us);
                    if report.sqp_iterations == 1 && report.qp_iterations == 2 {
                        two[i].push(us);
                    }
                }
            }
        }
        let p50 = times.each_mut().map(|t| percentiles(t)[0]);
        let p50_two = two.each_mut().map(|t| percentiles(t)[0]);
        for (j, m) in modes.map(mode_name).into_iter().enumerate() {
            let ratio = p50[2 * j + 1] / p50[2 * j];
            let ratio_two = p50_two[2 * j + 1] / p50_two[2 * j];
            ratios[j].push(ratio);
            same_work[j].push(ratio_two);
            println!(
                "{m} round {round}: N = 20 p50 {:.1}, N = 60 p50 {:.1}, ratio {ratio:.2}; two-iteration steps ({:.0} %, {:.0} %) {:.1}, {:.1}, ratio {ratio_two:.2}",
                p50[2 * j],
                p50[2 * j + 1],
                100.0 * two[2 * j].len() as f64 / times[2 * j].len() as f64,
                100.0 * two[2 * j + 1].len() as f64 / times[2 * j + 1].len() as f64,
                p50_two[2 * j],
                p50_two[2 * j + 1]
            );
        }
    }
    for (j, m) in modes.map(mode_name).into_iter().enumerate() {
        ratios[j].sort_by(f64::total_cmp);
        same_work[j].sort_by(f64::total_cmp);
        println!(
            "{m}: median ratio {:.2} over {rounds} rounds; two-iteration steps {:.2}",
            ratios[j][rounds / 2],
            same_work[j][rounds / 2]
        );
    }
}

/// The QP solvers named among the words (`banded`, `clarabel`: a profile
/// of one solver), both when none is.
fn solvers(args: &[String]) -> Vec<QpSolver> {
    let named: Vec<QpSolver> = [
        ("banded", QpSolver::Banded),
        ("clarabel", QpSolver::Clarabel),
    ]
    .into_iter()
    .filter(|(w, _)| args.iter().any(|a| a == w))
    .map(|(_, s)| s)
    .collect();
    if named.is_empty() {
        vec![QpSolver::Banded, QpSolver::Clarabel]
    } else {
        named
    }
}

/// The cases whose label contains one of `words` (`=<label>`: is it),
/// every case without words, each with its recorded closed loop.
fn selected_cases(words: &[&String]) -> Vec<(String, Scenario, Vec<Recorded>)> {
    let mut all: Vec<_> = cases();
    // Horizon scaling of the constrained tracking: the step time should grow
    // about linearly with N (the banded solver's O(N·NQ²) per iteration).
    for n in [10, 40, 60] {
        for mode in [SolveMode::Sqp, SolveMode::Rti] {
            let m = mode_name(mode);
            all.push((format!("tracking-N{n}/{m}"), tracking_at(mode, n)));
        }
    }
    all.retain(|(l, _)| {
        words.is_empty()
            || words.iter().any(|w| match w.strip_prefix('=') {
                Some(exact) => l == exact,
                None => l.contains(w.as_str()),
            })
    });
    all.into_iter()
        .map(|(l, s)| {
            let rec = record(&s);
            (l, s, rec)
        })
        .collect()
}

type Controller = Box<dyn GrowthController + Send>;

/// Every step of `REPEATS` replays of `rec` (µs), each replay from a cold
/// start; `measured` turns a recorded step into the one the controller is
/// given, after `prepare` on the recorded one when `prepare` is set.
fn replay_times(
    c: &mut Controller,
    rec: &[Recorded],
    prepare: bool,
    measured: &mut dyn FnMut(StepInput<'_>) -> StepInput<'_>,
) -> Vec<f64> {
    let mut times = Vec::new();
    for _ in 0..REPEATS {
        c.reset();
        for r in rec {
            if prepare {
                c.prepare(&input(r));
            }
            let step = measured(input(r));
            let start = std::time::Instant::now();
            std::hint::black_box(c.step(&step));
            times.push(start.elapsed().as_secs_f64() * 1e6);
        }
    }
    times
}

/// One row of the table: the case's per-step percentiles with `solver`,
/// and for RTI those of the feedback steps.
fn table_row(label: &str, s: &Scenario, rec: &[Recorded], solver: QpSolver) {
    let mut s = s.clone();
    s.controller.qp_solver = solver;
    let mut c = from_scenario(&s).unwrap();
    let mut times = replay_times(&mut c, rec, false, &mut |i| i);
    let fb = if s.controller.mode == SolveMode::Rti {
        let mut feedback = replay_times(&mut c, rec, true, &mut |i| i);
        // The measured state off the prediction, as on hardware: by one
        // sample of the robustness scenario's input disturbance
        // (σ = 0.02 m/s, 0.03 rad/s over Ts), signs from a fixed sequence.
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let (dof, ts) = (s.layout().dof(), s.ts);
        let mut disturbed = replay_times(&mut c, rec, true, &mut |mut measured| {
            for i in 0..dof {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                let sign = if seed & 1 == 0 { 1.0 } else { -1.0 };
                let sigma = if i == 0 { 0.02 } else { 0.03 };
                measured.q[i] += sign * sigma * ts;
            }
            measured
        });
        let [f50, _, f99] = percentiles(&mut feedback);
        let [d50, _, d99] = percentiles(&mut disturbed);
        format!("{f50:>10.1} {f99:>10.1} {d50:>10.1} {d99:>10.1}")
    } else {
        format!("{:>10} {:>10} {:>10} {:>10}", "–", "–", "–", "–")
    };
    let [p50, p90, p99] = percentiles(&mut times);
    let name = match solver {
        QpSolver::Banded => "banded",
        QpSolver::Clarabel => "clarabel",
    };
    println!("{label:<34} {name:>8} {p50:>9.1} {p90:>9.1} {p99:>9.1} {fb}");
}

/// Criterion's means of every case, the controller stepping through its
/// recorded loop and starting over at its end.
fn criterion_means(all: &[(String, Scenario, Vec<Recorded>)]) {
    let mut crit = Criterion::default()
        .sample_size(20)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2))
        .configure_from_args();
    let mut group = crit.benchmark_group("nmpc_step");
    for (label, s, rec) in all {
        let mut c = from_scenario(s).unwrap();
        group.bench_with_input(BenchmarkId::from_parameter(label), rec, |b, rec| {
            let mut k = 0;
            b.iter(|| {
                if k == rec.len() {
                    c.reset();
                    k = 0;
                }
                let r = &rec[k];
                k += 1;
                c.step(&input(r))
            });
        });
    }
    group.finish();
    crit.final_summary();
}

/// `-- ratio [rounds]`: the horizon ratio. `-- table [word…]`: the table
/// only, of the cases whose label contains a word (`=<label>`: that case),
/// with the QP solver named (`banded`, `clarabel`) or both. Without
/// `table`, criterion's means follow the table.
fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "ratio") {
        let rounds = args.get(i + 1).and_then(|v| v.parse().ok()).unwrap_or(5);
        horizon_ratio(rounds);
        return;
    }
    let table_only = args.iter().any(|a| a == "table");
    let solvers = solvers(&args);
    let words: Vec<&String> = args
        .iter()
        .skip(1)
        .filter(|a| !a.starts_with('-') && !matches!(a.as_str(), "table" | "banded" | "clarabel"))
        .collect();
    println!("per-step solve time (µs), {REPEATS} replays of each closed loop;");
    println!(
        "RTI feedback: the step after `prepare` on the same state (the live controller's split)"
    );
    println!(
        "RTI feedback ±σ: the same with the measured state off the prepared one by one disturbance sample"
    );
    println!(
        "{:<34} {:>8} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>10}",
        "case", "solver", "p50", "p90", "p99", "fb p50", "fb p99", "fb±σ p50", "fb±σ p99"
    );
    let all = selected_cases(&words);
    for (label, s, rec) in &all {
        for &solver in &solvers {
            table_row(label, s, rec, solver);
        }
    }
    if !table_only {
        criterion_means(&all);
    }
}
