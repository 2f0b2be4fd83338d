//! `sprout`: list the built-in scenarios, run one in closed loop.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 bad command line or a
//! scenario that does not load or validate (nothing is started then).

mod bench_obstacles;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use sprout::metrics::Metrics;
use sprout::report::{Summary, human_summary, write_summary_json, write_trajectory_csv};
use sprout::sim::simulate_planned;
use sprout::{build_controller, plots, robustness};
use sprout_common::Scenario;
use sprout_common::builtin;
use sprout_common::scenario::{ControllerKind, ScenarioError, SolveMode};

#[derive(Parser)]
#[command(
    name = "sprout",
    version,
    about = "NMPC growth control for soft growing robots"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the built-in scenarios.
    List,
    /// Run a scenario in closed loop in this process (deterministic).
    Sim(SimArgs),
    /// Run a scenario through the three processes (plant, reference,
    /// controller) over iceoryx2, recording every message.
    Run(RunArgs),
    /// Record a running instance (hand-started processes, a hardware
    /// bridge) to run.mcap and CSV until its final state, --duration or
    /// Ctrl-C; publishes nothing.
    Record(sprout::ops::record::RecordArgs),
    /// Print one topic of a running instance as JSON lines.
    Echo(sprout::ops::echo::EchoArgs),
    /// Live terminal view of a running instance: rates, ages, flags, tip
    /// error, solve time, latencies, safety episodes.
    Monitor(sprout::ops::monitor::MonitorArgs),
    /// Send a running instance's reference a new tip goal (checked against
    /// the scenario's robot first).
    Goal(sprout::ops::goal::GoalArgs),
    /// Benchmarks of this machine.
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// The sending side of `sprout bench latency` (started by it).
    #[command(hide = true)]
    BenchPeer(sprout::bench_latency::PeerArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// One-way latency of every message over iceoryx2 (busy-polling and
    /// event-woken) and over a Unix socket, between separate processes, and
    /// the latencies and jitter of a live realtime run. Prints a table and
    /// writes DIR/latency.json and DIR/latency.png.
    Latency(LatencyArgs),
    /// Goal reaching through random feasible obstacle fields with
    /// whole-body avoidance, each with the growth planner off and on (the
    /// generator: `sprout_planner::fields`), and with `--map-size` the cost
    /// of far obstacle maps. Prints a table and writes DIR/obstacles.json
    /// and the field files DIR/fields/*.toml.
    Obstacles(ObstaclesArgs),
    /// Every built-in scenario in closed loop (SQP and RTI), reduced to the
    /// numbers that define its behaviour (cost, tip RMSE, final error,
    /// steps, bound violation, clearance, capped steps) and compared with a
    /// saved baseline: a refactor moves none.
    Numbers(NumbersArgs),
}

#[derive(clap::Args)]
struct NumbersArgs {
    /// Write the numbers to FILE as a new baseline (JSON).
    #[arg(long, value_name = "FILE")]
    save: Option<PathBuf>,
    /// Compare with the baseline in FILE (each row: same, MOVED or new).
    #[arg(long, value_name = "FILE")]
    baseline: Option<PathBuf>,
    /// Leave out the robustness grid (the slowest built-in).
    #[arg(long)]
    quick: bool,
    /// Only the scenarios whose name contains this.
    #[arg(long)]
    only: Option<String>,
}

#[derive(clap::Args)]
struct ObstaclesArgs {
    /// Number of random fields (at least 1: the map-size runs use the
    /// first).
    #[arg(
        long,
        default_value_t = 20,
        value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..)
    )]
    fields: usize,
    /// Seed of the field generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sections of the robot (1–4).
    #[arg(
        long,
        default_value_t = 1,
        value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=4)
    )]
    sections: usize,
    /// Fields: spheres near the straight path (random) or a wall across it.
    #[arg(long, value_enum, default_value_t = bench_obstacles::FieldKind::Random)]
    kind: bench_obstacles::FieldKind,
    /// Far-sphere counts added to the first field, comma-separated
    /// (e.g. 10,100,1000,10000).
    #[arg(long, value_delimiter = ',')]
    map_size: Vec<usize>,
    /// Output directory.
    #[arg(long, default_value = "out/bench-obstacles")]
    out: PathBuf,
    /// Also write each field as a scenario file DIR/field-NNN.toml with
    /// the planner off: the scene the planner-off run solved, for running
    /// the same fields through another solver.
    #[arg(long, value_name = "DIR")]
    write_fields: Option<PathBuf>,
    /// `controller.swept_rows` of every field: how the body is kept clear
    /// between the samples (points, bound or off).
    #[arg(long, value_name = "RULE", default_value = "points")]
    swept_rows: sprout_common::scenario::SweptRule,
}

#[derive(clap::Args)]
struct LatencyArgs {
    /// Measured messages per raw test (12 tests: 3 messages × iceoryx2 /
    /// Unix socket × busy-poll / event-woken).
    #[arg(long, default_value_t = 20_000)]
    samples: u64,
    /// Output directory.
    #[arg(long, default_value = "out/latency")]
    out: PathBuf,
    /// Gap between two sends in the raw tests (µs).
    #[arg(long, default_value_t = 100)]
    interval_us: u64,
    /// Length of each live realtime run (s; one default, one pinned); 0
    /// skips them.
    #[arg(long, default_value_t = 30.0)]
    live_seconds: f64,
    /// Run this process and all its children under SCHED_FIFO (needs root
    /// or CAP_SYS_NICE; falls back to the default scheduler otherwise).
    #[arg(long)]
    sched_fifo: bool,
    /// The live run's plant busy-polls for inputs and tick deadlines
    /// (`sprout-plant --spin`; one core busy).
    #[arg(long)]
    plant_spin: bool,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Built-in scenario name or path to a .toml file.
    #[arg(default_value = "tracking")]
    scenario: String,
    /// Clock: lockstep (deterministic, as fast as possible) or realtime
    /// (wall clock, plant at its own rate).
    #[arg(long, value_enum, default_value_t = sprout_node::Clock::Lockstep)]
    clock: sprout_node::Clock,
    /// Output directory [default: out/<scenario>-<clock>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Instance name for the services [default: a fresh one per run].
    #[arg(long)]
    instance: Option<String>,
    /// Override the NMPC solve mode (as in `sprout sim`; the clock is
    /// `--clock`).
    #[arg(long, value_parser = solve_mode_arg)]
    mode: Option<ModeArg>,
    /// Renamed to `--mode`; kept only to say so.
    #[arg(long, hide = true)]
    solve: Option<String>,
    /// Override the horizon N.
    #[arg(long)]
    horizon: Option<usize>,
    /// Realtime plant rate (Hz) [default: the scenario's, 1 kHz].
    #[arg(long)]
    plant_rate_hz: Option<f64>,
    /// Realtime reference publishing rate (Hz).
    #[arg(long, default_value_t = 20.0)]
    reference_rate_hz: f64,
    /// A peer silent this long (s) ends the run with an error.
    #[arg(long, default_value_t = 10.0)]
    peer_timeout: f64,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Do not render the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// Realtime: pin the plant and the controller to CPUs of their own
    /// (the last two), so their busy-polls never share a core.
    #[arg(long)]
    pin: bool,
    /// Realtime, with --pin: run the controller at SCHED_FIFO 50 (needs
    /// root or CAP_SYS_NICE), so no ordinary task or kernel thread can
    /// delay it. Needs --pin: unpinned, its busy-poll for the state would
    /// hold a core the plant may need.
    #[arg(long, requires = "pin")]
    rt: bool,
    /// Serve the run live to Foxglove (WebSocket, the channels of
    /// run.mcap) on HOST:PORT [default 127.0.0.1:8765].
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = sprout::recording::live::DEFAULT_ADDR)]
    foxglove: Option<String>,
    /// With --foxglove: wait up to this long (s) for a viewer first.
    #[arg(long, value_name = "SECONDS", requires = "foxglove")]
    foxglove_wait: Option<f64>,
    /// Show the run on ROS 2 (`sprout-ros2` beside the roles, its defaults).
    #[arg(long)]
    ros2: bool,
    /// With --ros2: wait up to this long (s) for a ROS 2 subscriber first.
    #[arg(long, value_name = "SECONDS", requires = "ros2")]
    ros2_wait: Option<f64>,
}

#[derive(clap::Args)]
struct SimArgs {
    /// Built-in scenario name or path to a .toml file.
    scenario: String,
    /// Also print the N slowest steps with their interior-point
    /// iterations, warm-start retries, cold starts, Clarabel QPs and
    /// Hessian repairs (the columns of trajectory.csv).
    #[arg(long, value_name = "N", default_value_t = 0)]
    slowest: usize,
    /// Output directory [default: out/<scenario>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the NMPC solve mode.
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// Override the horizon N.
    #[arg(long)]
    horizon: Option<usize>,
    /// Override the controller.
    #[arg(long, value_enum)]
    controller: Option<ControllerArg>,
    /// Do not draw the PNG figures (tip, configuration, inputs, path).
    #[arg(long)]
    no_plots: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    Sqp,
    Rti,
}

/// `--mode` of `sprout run`: the solve mode, as everywhere else. The clock
/// values it used to take get a message naming their new flag.
fn solve_mode_arg(v: &str) -> Result<ModeArg, String> {
    match v {
        "sqp" => Ok(ModeArg::Sqp),
        "rti" => Ok(ModeArg::Rti),
        "lockstep" | "realtime" => Err(format!(
            "`--mode` is the solve mode (sqp | rti) everywhere; the clock is now `--clock {v}`"
        )),
        other => Err(format!("unknown solve mode `{other}` (sqp | rti)")),
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerArg {
    Nmpc,
    Jacobian,
}

/// Why a command failed; decides the exit code.
enum Failure {
    /// The scenario did not load or validate: exit 2.
    Scenario(ScenarioError),
    /// A command line that cannot be honoured here: exit 2.
    Usage(anyhow::Error),
    /// Anything after that: exit 1.
    Run(anyhow::Error),
}

impl From<sprout_controller::BuildError> for Failure {
    fn from(e: sprout_controller::BuildError) -> Self {
        Failure::Run(e.into())
    }
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Run(e)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    sprout_node::log::init("sprout");
    let result = match cli.command {
        Command::List => list(),
        Command::Sim(args) => sim(&args),
        Command::Run(args) => run(&args),
        Command::Record(args) => sprout::ops::record::record(&args)
            .map(|_| ())
            .map_err(Failure::Run),
        Command::Echo(args) => sprout::ops::echo::echo(&args)
            .map(|_| ())
            .map_err(Failure::Run),
        Command::Monitor(args) => sprout::ops::monitor::monitor(&args).map_err(Failure::Run),
        Command::Goal(args) => match sprout::ops::goal::goal(&args) {
            Ok(end) => {
                println!(
                    "goal sent; the reference's window now ends at [{:.3}, {:.3}, {:.3}] m",
                    end[0], end[1], end[2]
                );
                Ok(())
            }
            Err(sprout::ops::goal::GoalError::Refused(e)) => Err(Failure::Usage(e)),
            Err(sprout::ops::goal::GoalError::Failed(e)) => Err(Failure::Run(e)),
        },
        Command::Bench {
            which: BenchCommand::Latency(args),
        } => bench_latency(&args),
        Command::Bench {
            which: BenchCommand::Obstacles(args),
        } => bench_obstacles(&args),
        Command::Bench {
            which: BenchCommand::Numbers(args),
        } => bench_numbers(&args),
        Command::BenchPeer(args) => sprout::bench_latency::run_peer(&args).map_err(Failure::Run),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Scenario(e)) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(Failure::Usage(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Run(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn list() -> Result<(), Failure> {
    let width = builtin::NAMES.iter().map(|n| n.len()).max().unwrap_or(0);
    for name in builtin::NAMES {
        let scenario = Scenario::load(name).map_err(Failure::Scenario)?;
        println!("{name:<width$}  {}", scenario.description);
    }
    Ok(())
}

/// Load, apply the overrides, re-validate; all before anything runs.
fn load(args: &SimArgs) -> Result<Scenario, ScenarioError> {
    let mut scenario = Scenario::load(&args.scenario)?;
    let c = &mut scenario.controller;
    if let Some(mode) = args.mode {
        c.mode = match mode {
            ModeArg::Sqp => SolveMode::Sqp,
            ModeArg::Rti => SolveMode::Rti,
        };
    }
    if let Some(n) = args.horizon {
        c.horizon = n;
    }
    if let Some(kind) = args.controller {
        c.kind = match kind {
            ControllerArg::Nmpc => ControllerKind::Nmpc,
            ControllerArg::Jacobian => ControllerKind::Jacobian,
        };
    }
    scenario.validate(&format!("{} (with command-line overrides)", args.scenario))?;
    Ok(scenario)
}

fn sim(args: &SimArgs) -> Result<(), Failure> {
    let scenario = load(args).map_err(Failure::Scenario)?;
    let planned = robustness::plan(&scenario, &args.scenario).map_err(Failure::Scenario)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&scenario.name));

    let mut plans = None;
    let mut growth = Vec::new();
    let (run_scenario, run, metrics, rows) = if planned.is_empty() {
        let run = if scenario.controller.kind == ControllerKind::Nmpc {
            // Keep each step's plan for run.mcap (the predicted path).
            let nmpc = sprout_controller::Nmpc::new(sprout_controller::NmpcConfig::from_scenario(
                &scenario,
            ))
            .map_err(|source| sprout_controller::BuildError {
                scenario: scenario.name.clone(),
                source,
            })?;
            let mut keeping = sprout::sim::PlanKeeping {
                nmpc,
                plans: Vec::new(),
            };
            let (run, events) = simulate_planned(&scenario, &mut keeping);
            plans = Some(keeping.plans);
            growth = events.into_iter().map(|e| e.message).collect();
            run
        } else {
            let mut controller = build_controller(&scenario)?;
            let (run, events) = simulate_planned(&scenario, controller.as_mut());
            growth = events.into_iter().map(|e| e.message).collect();
            run
        };
        let metrics = Metrics::compute(&scenario, &run);
        (scenario, run, metrics, None)
    } else {
        let outcome = robustness::run(&scenario, &planned)?;
        (
            outcome.first_scenario,
            outcome.first_run,
            outcome.first_metrics,
            Some(outcome.rows),
        )
    };

    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let summary =
        Summary::new(&run_scenario, &run, &metrics, rows.as_deref()).with_planner(&growth);
    let csv = out.join("trajectory.csv");
    let json = out.join("summary.json");
    write_trajectory_csv(&csv, &run, &run_scenario)?;
    write_summary_json(&json, &summary)?;
    let (mcap, _) = sprout::recording::convert::write_sim(
        &out,
        &run_scenario,
        &run,
        plans.as_deref(),
        &growth,
    )?;
    print!("{}", human_summary(&summary));
    if args.slowest > 0 {
        println!("  slowest steps:");
        print!("{}", sprout::report::slowest_steps(&run, args.slowest));
    }
    if rows.is_some() {
        println!("  (trajectory and metrics above: the first run)");
    }
    println!(
        "  wrote {}, {} and {}",
        csv.display(),
        json.display(),
        mcap.display()
    );
    if !args.no_plots {
        let figures = plots::Figures {
            samples: &run.samples,
            growth_plans: &growth,
        };
        let pngs = plots::render_run(&out, &run_scenario, &figures)?;
        for png in &pngs {
            println!("  wrote {}", png.display());
        }
    }
    Ok(())
}

fn run(args: &RunArgs) -> Result<(), Failure> {
    if let Some(v) = &args.solve {
        return Err(Failure::Usage(anyhow::anyhow!(
            "`--solve` is now `--mode {v}` (the solve mode, as in `sprout sim`); the clock is `--clock`"
        )));
    }
    if let Some(name) = &args.instance {
        sprout_ipc::msg::Instance::new(name)
            .map_err(|e| Failure::Usage(anyhow::anyhow!("--instance: {e}")))?;
    }
    let mut scenario = Scenario::load(&args.scenario).map_err(Failure::Scenario)?;
    let solve = args.mode.map(|m| match m {
        ModeArg::Sqp => "sqp",
        ModeArg::Rti => "rti",
    });
    if let Some(m) = solve {
        scenario.controller.mode = sprout_node::parse_mode(m)?;
    }
    if let Some(n) = args.horizon {
        scenario.controller.horizon = n;
    }
    scenario
        .validate(&format!("{} (with command-line overrides)", args.scenario))
        .map_err(Failure::Scenario)?;
    if scenario.robustness.is_some() {
        return Err(Failure::Run(anyhow::anyhow!(
            "`sprout run` runs one system; the robustness grid runs in-process: `sprout sim {}`",
            args.scenario
        )));
    }
    if args.rt && !sprout_node::sched::fifo_permitted() {
        return Err(Failure::Usage(anyhow::anyhow!(
            "--rt: SCHED_FIFO refused: needs root, CAP_SYS_NICE or an rtprio limit (ulimit -r)"
        )));
    }
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("out").join(format!("{}-{}", scenario.name, args.clock.as_str()))
    });
    let req = sprout::launcher::RunRequest {
        scenario_arg: args.scenario.clone(),
        scenario,
        clock: args.clock,
        out,
        instance: args.instance.clone(),
        horizon: args.horizon,
        solve_mode: solve.map(str::to_string),
        plant_rate_hz: args.plant_rate_hz,
        plant_spin: false,
        pin: args.pin,
        rt: args.rt,
        reference_rate_hz: args.reference_rate_hz,
        peer_timeout: args.peer_timeout,
        progress: !args.quiet,
        plots: !args.no_plots,
        bin_dir: sprout::launcher::default_bin_dir()?,
        foxglove: args.foxglove.clone(),
        foxglove_wait: args.foxglove_wait,
        ros2: args.ros2,
        ros2_wait: args.ros2_wait,
    };
    let (end, text) = sprout::launcher::run(&req)?;
    print!("{text}");
    match end {
        sprout::launcher::RunEnd::Completed | sprout::launcher::RunEnd::GoalReached => Ok(()),
        other => Err(Failure::Run(anyhow::anyhow!(
            "the run did not finish: {other:?}"
        ))),
    }
}

fn bench_obstacles(args: &ObstaclesArgs) -> Result<(), Failure> {
    let req = bench_obstacles::ObstacleBenchRequest {
        fields: args.fields,
        seed: args.seed,
        sections: args.sections,
        kind: args.kind,
        map_sizes: args.map_size.clone(),
        out: args.out.clone(),
        write_fields: args.write_fields.clone(),
        swept_rows: args.swept_rows,
    };
    print!("{}", bench_obstacles::run(&req)?);
    Ok(())
}

fn bench_numbers(args: &NumbersArgs) -> Result<(), Failure> {
    // Read the baseline first: a wrong path fails before minutes of runs.
    let base = args.baseline.as_ref().map(|p| sprout::numbers::load(p));
    let base = base.transpose().map_err(Failure::Usage)?;
    let req = sprout::numbers::NumbersRequest {
        quick: args.quick,
        only: args.only.clone(),
    };
    let now = sprout::numbers::measure(&req)?;
    print!("{}", sprout::numbers::table(&now, base.as_ref()));
    if let Some(path) = &args.save {
        sprout::numbers::save(path, &now)?;
        println!("saved {} rows to {}", now.len(), path.display());
    }
    Ok(())
}

fn bench_latency(args: &LatencyArgs) -> Result<(), Failure> {
    if !(args.live_seconds.is_finite() && args.live_seconds >= 0.0) {
        return Err(Failure::Run(anyhow::anyhow!(
            "--live-seconds must be ≥ 0, got {}",
            args.live_seconds
        )));
    }
    let exe = std::env::current_exe().context("cannot locate the sprout executable")?;
    let req = sprout::bench_latency::LatencyRequest {
        samples: args.samples,
        interval_us: args.interval_us,
        live_seconds: args.live_seconds,
        out: args.out.clone(),
        sched_fifo: args.sched_fifo,
        plant_spin: args.plant_spin,
        exe,
        bin_dir: sprout::launcher::default_bin_dir()?,
        command: std::env::args().collect::<Vec<_>>().join(" "),
    };
    print!("{}", sprout::bench_latency::run(&req)?);
    Ok(())
}
