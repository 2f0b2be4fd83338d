//! `sprout-bridge`: the plant role served by a real robot. Talks to the
//! robot's microcontroller over TCP or a serial port (protocol v1 of
//! `docs/bridge.md`), publishes its measured state as `PlantState` on
//! `sprout/<instance>/state` and forwards the newest `ControlInput` from
//! `sprout/<instance>/input` — with the plant's watchdog, timing and
//! shutdown (`sprout_plant::node::serve_robot`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use clap::Parser;
use sprout_node::{Clock, ProcessArgs};
use sprout_plant::bridge::{DeviceRobot, Endpoint, LinkTiming, check_baud};
use sprout_plant::node::{PlantWait, serve_robot};

/// Serve a real robot in the plant role (realtime only).
///
/// Exactly one of --tcp or --serial. The device must speak protocol v1
/// (docs/bridge.md): `$U` command frames in, `$Q` measurement frames out,
/// and stop by itself when no `$U` arrives for 100 ms.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// The device's TCP address, HOST:PORT.
    #[arg(
        long,
        value_name = "HOST:PORT",
        conflicts_with = "serial",
        required_unless_present = "serial"
    )]
    tcp: Option<String>,
    /// The device's serial port (e.g. /dev/ttyUSB0), raw 8N1.
    #[arg(long, value_name = "PATH")]
    serial: Option<PathBuf>,
    /// Serial baud rate (≥ 115200 recommended: ≈ 9 kB/s of frames).
    #[arg(long, default_value_t = 115200)]
    baud: u32,
    /// Rate of the PlantState publications (Hz).
    #[arg(long, default_value_t = 200.0)]
    rate_hz: f64,
    /// A measurement older than this (ms) is stale: states are flagged
    /// DEVICE_STALE and u = 0 is commanded.
    #[arg(long, default_value_t = 200)]
    stale_ms: u64,
    /// Reopen a connection that stayed silent this long (s).
    #[arg(long, default_value_t = 5.0)]
    silence_reconnect: f64,
    /// Wait this long (s) for the first measurement before giving up
    /// (default: --peer-timeout).
    #[arg(long)]
    connect_timeout: Option<f64>,
    /// How to wait between publications (sleep / busy-poll).
    #[command(flatten)]
    wait: PlantWait,
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    if cli.process.clock != Clock::Realtime {
        bail!("a hardware bridge runs on the wall clock: pass --clock realtime");
    }
    let endpoint = match (&cli.tcp, &cli.serial) {
        (Some(a), None) => Endpoint::Tcp(a.clone()),
        (None, Some(p)) => {
            check_baud(cli.baud).map_err(anyhow::Error::msg)?;
            Endpoint::Serial {
                path: p.clone(),
                baud: cli.baud,
            }
        }
        _ => bail!("give exactly one of --tcp HOST:PORT or --serial PATH"),
    };
    if !(cli.silence_reconnect.is_finite() && cli.silence_reconnect > 0.0) {
        bail!("--silence-reconnect must be > 0 s");
    }
    let scenario = cli.process.load_scenario()?;
    let timing = LinkTiming {
        stale: Duration::from_millis(cli.stale_ms.max(1)),
        silence_reconnect: Duration::from_secs_f64(cli.silence_reconnect),
        // The plant watchdog's rule, also applied to every frame written.
        max_input_age: Duration::from_secs_f64(scenario.plant.watchdog_periods * scenario.ts),
        ..LinkTiming::default()
    };
    let robot = DeviceRobot::start(endpoint.clone(), timing)?;
    let wait = cli
        .connect_timeout
        .unwrap_or(cli.process.peer_timeout)
        .max(0.0);
    if !robot.wait_for_measurement(Duration::from_secs_f64(wait)) {
        bail!("no valid measurement from the device at {endpoint} within {wait} s");
    }
    let mut on_input = robot.input_observer();
    serve_robot(
        &cli.process,
        "bridge",
        robot,
        cli.rate_hz,
        cli.wait,
        &mut on_input,
    )
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    sprout_node::exit_code("sprout-bridge", &cli.process, || run(&cli))
}
