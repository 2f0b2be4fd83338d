//! `sprout-plant`: the robot simulator process. Publishes `PlantState` on
//! `sprout/<instance>/state`, holds the newest `ControlInput` from
//! `sprout/<instance>/input`, applies the safe input when inputs stop.

use clap::Parser;
use sprout_node::ProcessArgs;
use sprout_plant::node::{PlantWait, run_plant};

/// Simulate the soft growing robot and publish its state.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// Realtime integration rate (Hz); default: the scenario's plant.rate_hz
    /// (1 kHz). Lockstep advances one controller period per input.
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Realtime: how to wait between ticks (sleep / busy-poll).
    #[command(flatten)]
    wait: PlantWait,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    sprout_node::exit_code("sprout-plant", &cli.process, || {
        run_plant(&cli.process, cli.rate_hz, cli.wait)
    })
}
