//! `sprout-reference`: the reference generator process. Publishes
//! `ReferenceWindow`s on `sprout/<instance>/reference`.

use clap::Parser;
use sprout_node::ProcessArgs;
use sprout_reference::node::run_reference;

/// Publish reference windows for the controller.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// Realtime publishing rate (Hz). Lockstep answers every plant state.
    #[arg(long, default_value_t = 20.0)]
    rate_hz: f64,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    sprout_node::exit_code("sprout-reference", &cli.process, || {
        run_reference(&cli.process, cli.rate_hz)
    })
}
