//! `sprout-bridge`: the plant role served by a real robot. Talks to the
//! robot's microcontroller over TCP or a serial port (protocol v2 of
//! `docs/bridge.md`; v1 for one section), publishes its measured state as `PlantState` on
//! `sprout/<instance>/state` and forwards the newest `ControlInput` from
//! `sprout/<instance>/input` — with the plant's watchdog, timing and
//! shutdown (`sprout_plant::node::serve_robot`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use clap::Parser;
use sprout_common::scenario::ReferenceSpec;
use sprout_node::{Clock, ProcessArgs};
use sprout_plant::bridge::{DeviceRobot, Endpoint, LinkTiming, check_baud};
use sprout_plant::node::{PlantWait, serve_robot};

/// Serve a real robot in the plant role (realtime only).
///
/// Exactly one of --tcp or --serial. The device must speak protocol v2
/// (v1 for a one-section robot; docs/bridge.md): `$U` command frames in,
/// `$Q` measurement frames out, and stop by itself when no `$U` arrives for
/// 100 ms.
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
    /// Serial baud rate (default 115200; see the rate/baud table of
    /// docs/bridge.md). With --tcp: the baud rate of a serial link behind a
    /// network adapter, only to check the traffic fits.
    #[arg(long)]
    baud: Option<u32>,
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
            let baud = cli.baud.unwrap_or(115200);
            check_baud(baud).map_err(anyhow::Error::msg)?;
            Endpoint::Serial {
                path: p.clone(),
                baud,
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
        baud: match &endpoint {
            Endpoint::Serial { baud, .. } => Some(*baud),
            Endpoint::Tcp(_) => cli.baud,
        },
        ..LinkTiming::default()
    };
    let robot = DeviceRobot::start(endpoint.clone(), timing, scenario.layout())?;
    let wait = cli
        .connect_timeout
        .unwrap_or(cli.process.peer_timeout)
        .max(0.0);
    if !robot.wait_for_measurement(Duration::from_secs_f64(wait)) {
        let why = robot.problem().map_or(String::new(), |p| format!(": {p}"));
        bail!("no valid measurement from the device at {endpoint} within {wait} s{why}");
    }
    let monitor = robot.monitor();
    let mut on_input = robot.input_observer();
    let result = serve_robot(
        &cli.process,
        "bridge",
        robot,
        cli.rate_hz,
        cli.wait,
        &mut on_input,
    );
    // Why the run ended, and how far the tip of the last state (measured,
    // or estimated from raw sensors) was from the goal.
    let goal = match &scenario.reference {
        ReferenceSpec::Goal { position } => Some(*position),
        _ => None,
    };
    let last_tip = match &result {
        Ok(end) => Some([end.tip[0], end.tip[1], end.tip[2]]),
        Err(_) => monitor.tip(),
    };
    let error = goal
        .zip(last_tip)
        .map(|(g, p)| (0..3).map(|i| (p[i] - g[i]).powi(2)).sum::<f64>().sqrt());
    let reason = match &result {
        Ok(end) if end.at_goal => "goal reached".to_string(),
        Ok(_) => format!(
            "time limit: the scenario's {} s are over",
            scenario.duration
        ),
        Err(e) if format!("{e}").contains("terminated") => {
            "stopped by a signal (SIGINT/SIGTERM)".into()
        }
        Err(e) => format!("error: {e:#}"),
    };
    let tip = match error {
        Some(e) => format!(
            "; final tip error {:.1} mm (goal tolerance {:.1} mm)",
            e * 1e3,
            scenario.goal_tolerance * 1e3
        ),
        None if goal.is_some() => "; final tip error unknown (no measurement)".into(),
        None => String::new(),
    };
    sprout_node::log::info!("run ended: {reason}{tip}; the device was sent u = 0");
    result.map(|_| ())
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    sprout_node::exit_code("sprout-bridge", &cli.process, || run(&cli))
}
