//! `sprout-gateway`: forward a Sprout instance's topics between this
//! machine's iceoryx2 and a zenoh network (see `docs/gateway.md`).

use std::time::Duration;

use anyhow::{Result, bail};
use clap::{ArgGroup, Parser};
use sprout_common::Scenario;
use sprout_gateway::{Options, exit_code, parse_topics, run};
use sprout_ipc::msg::Instance;

/// Forward `sprout/<instance>/<topic>` between iceoryx2 and zenoh.
///
/// Plant side: `--listen tcp/0.0.0.0:7447 --export state,reference
/// --import input`; controller side: `--connect tcp/PLANT-HOST:7447
/// --export input --import state,reference`. Set SPROUT_IOX2_DOMAIN to
/// choose the iceoryx2 domain on this host.
#[derive(Parser, Debug)]
#[command(version, group(ArgGroup::new("endpoint").required(true).multiple(true).args(["connect", "listen"])))]
struct Cli {
    /// Instance name: the services `sprout/<instance>/…` to forward.
    #[arg(long)]
    instance: String,
    /// zenoh endpoint of a peer gateway (`tcp/HOST:PORT`); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// zenoh endpoint to listen on (`tcp/HOST:PORT`); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Topics forwarded from iceoryx2 to zenoh: state, input, reference,
    /// plan, growth_plan (comma-separated) or all.
    #[arg(long, value_name = "TOPICS", default_value = "")]
    export: String,
    /// Topics forwarded from zenoh into iceoryx2.
    #[arg(long, value_name = "TOPICS", default_value = "")]
    import: String,
    /// Also publish every exported message as JSON on
    /// `sprout/<instance>/json/<topic>`.
    #[arg(long)]
    json: bool,
    /// The scenario whose watchdog rule (`plant.watchdog_periods · ts`)
    /// bounds the age of a forwarded input.
    #[arg(long, conflicts_with = "max_input_age")]
    scenario: Option<String>,
    /// Inputs older than this (s) are never forwarded (instead of
    /// `--scenario`).
    #[arg(long, value_name = "SECONDS")]
    max_input_age: Option<f64>,
    /// A peer silent this long (s) counts as lost (zenoh lease).
    #[arg(long, value_name = "SECONDS", default_value_t = 1.0)]
    lease: f64,
}

fn options(cli: &Cli) -> Result<Options> {
    let instance = Instance::new(&cli.instance)?;
    sprout_ipc::link::domain()?;
    let max_input_age = match (&cli.scenario, cli.max_input_age) {
        (Some(s), _) => {
            let s = Scenario::load(s)?;
            s.validate("--scenario")?;
            s.plant.watchdog_periods * s.ts
        }
        (None, Some(a)) => a,
        (None, None) => bail!(
            "give --scenario (the watchdog rule bounds the age of forwarded inputs) or --max-input-age SECONDS"
        ),
    };
    if !(max_input_age.is_finite() && max_input_age > 0.0) {
        bail!("the input age limit must be > 0 s, got {max_input_age}");
    }
    if !(cli.lease.is_finite() && cli.lease >= 0.1) {
        bail!("--lease must be ≥ 0.1 s, got {}", cli.lease);
    }
    let opts = Options {
        instance,
        connect: cli.connect.clone(),
        listen: cli.listen.clone(),
        export: parse_topics(&cli.export)?,
        import: parse_topics(&cli.import)?,
        json: cli.json,
        max_input_age: Duration::from_secs_f64(max_input_age),
        lease: Duration::from_secs_f64(cli.lease),
    };
    opts.validate()?;
    Ok(opts)
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let opts = match options(&cli) {
        Ok(o) => o,
        Err(e) => return exit_code(Err(e), true),
    };
    exit_code(run(&opts), false)
}
