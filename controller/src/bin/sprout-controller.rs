//! `sprout-controller`: the NMPC (or Jacobian baseline) process. Reads
//! `PlantState` and `ReferenceWindow`, publishes `ControlInput` every `Ts`.

use clap::Parser;
use sprout_controller::node::run_controller;
use sprout_node::ProcessArgs;

/// Compute growth inputs from plant states and reference windows.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// Realtime: write where each period's time went (wake-up lateness,
    /// preparation, wait for the state, feedback, publish; µs, one CSV row
    /// per period) to FILE when the run ends.
    #[arg(long, value_name = "FILE")]
    phases: Option<std::path::PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    sprout_node::exit_code("sprout-controller", &cli.process, || {
        run_controller(&cli.process, cli.phases.as_deref())
    })
}
