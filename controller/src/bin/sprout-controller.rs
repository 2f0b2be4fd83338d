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
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    sprout_node::exit_code("sprout-controller", &cli.process, || {
        run_controller(&cli.process)
    })
}
