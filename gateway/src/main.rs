//! `sprout-gateway`: forward a Sprout instance's topics between this
//! machine's iceoryx2 and a zenoh network (see `docs/gateway.md`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use clap::{Args, Parser, Subcommand};
use sprout_common::Scenario;
use sprout_gateway::certs::{CertsRequest, write_certs};
use sprout_gateway::tls::Tls;
use sprout_gateway::{Options, RateLimits, exit_code, parse_topics, run};
use sprout_ipc::msg::Instance;

/// Forward `sprout/<instance>/<topic>` between iceoryx2 and zenoh.
///
/// Robot side: `--listen tls/ROBOT-HOST:7447 --export state,reference
/// --import input --tls-peer gateway-b`; controller side: `--connect
/// tls/ROBOT-HOST:7447 --export input --import state,reference
/// --tls-peer gateway-a`, each with its own `--tls-cert`, `--tls-key`
/// and the shared `--tls-ca` (`sprout-gateway certs DIR` writes them).
/// Set SPROUT_IOX2_DOMAIN to choose the iceoryx2 domain on this host.
#[derive(Parser, Debug)]
#[command(
    version,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Instance name: the services `sprout/<instance>/…` to forward.
    #[arg(long, required = true)]
    instance: Option<String>,
    /// zenoh endpoint of a peer gateway (`tls/HOST:PORT`, or
    /// `tcp/HOST:PORT` on loopback); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// zenoh endpoint to listen on (`tls/HOST:PORT`, or `tcp/HOST:PORT` on
    /// loopback); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// This gateway's certificate (PEM): mutually authenticated TLS links.
    #[arg(long, value_name = "FILE", requires_all = ["tls_key", "tls_ca"])]
    tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM).
    #[arg(long, value_name = "FILE", requires_all = ["tls_cert", "tls_ca"])]
    tls_key: Option<PathBuf>,
    /// The CA whose certificates are accepted (PEM).
    #[arg(long, value_name = "FILE", requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// Common name of the certificate that may publish the imported topics
    /// (the peer gateway's); repeatable. Other certificates of the CA may
    /// only subscribe.
    #[arg(long, value_name = "COMMON_NAME", requires = "tls_cert")]
    tls_peer: Vec<String>,
    /// A zenoh JSON5 configuration (a lab's access rules, user/password
    /// authentication, …); the flags go on top of it.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Allow plain TCP beyond loopback: nobody is authenticated, anyone
    /// who reaches the port can publish inputs.
    #[arg(long)]
    insecure: bool,
    /// Most samples per second forwarded per imported topic (default: 4×
    /// the scenario's rates with `--scenario`, else 4000).
    #[arg(long, value_name = "HZ")]
    rate_limit: Option<f64>,
    /// Topics forwarded from iceoryx2 to zenoh: state, input, reference,
    /// plan, growth_plan, goal (comma-separated) or all.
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

#[derive(Subcommand, Debug)]
enum Command {
    /// Write a private CA and certificates for two gateways and a
    /// read-only viewer into DIR (never overwrites).
    Certs(CertsArgs),
}

#[derive(Args, Debug)]
struct CertsArgs {
    /// Directory for ca.pem, ca-key.pem and NAME.pem / NAME-key.pem.
    dir: PathBuf,
    /// A name or address the gateways are reached at (the certificates'
    /// subject alternative names); repeatable.
    #[arg(long, value_name = "HOST", default_values_t = ["localhost".to_string(), "127.0.0.1".to_string()])]
    host: Vec<String>,
    /// Common names of the gateway certificates.
    #[arg(
        long,
        value_name = "NAME",
        value_delimiter = ',',
        default_value = "gateway-a,gateway-b"
    )]
    gateways: Vec<String>,
    /// Common name of the viewer's certificate.
    #[arg(long, value_name = "NAME", default_value = "viewer")]
    viewer: String,
    /// Validity in days.
    #[arg(long, default_value_t = 365)]
    days: u32,
}

fn certs(a: &CertsArgs) -> Result<()> {
    let files = write_certs(&CertsRequest {
        dir: a.dir.clone(),
        hosts: a.host.clone(),
        gateways: a.gateways.clone(),
        viewer: a.viewer.clone(),
        days: a.days,
    })?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}

fn options(cli: &Cli) -> Result<Options> {
    let instance = Instance::new(cli.instance.as_deref().unwrap_or_default())?;
    sprout_ipc::link::domain()?;
    if cli.connect.is_empty() && cli.listen.is_empty() && cli.zenoh_config.is_none() {
        bail!("give --connect ENDPOINT or --listen ENDPOINT");
    }
    let mut rate_limit = RateLimits::uniform(RateLimits::DEFAULT_HZ);
    let max_input_age = match (&cli.scenario, cli.max_input_age) {
        (Some(s), _) => {
            let s = Scenario::load(s)?;
            s.validate("--scenario")?;
            rate_limit = RateLimits::for_rates(s.plant.rate_hz, 1.0 / s.ts);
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
    if let Some(hz) = cli.rate_limit {
        rate_limit = RateLimits::uniform(hz);
    }
    let tls = match (&cli.tls_cert, &cli.tls_key, &cli.tls_ca) {
        (Some(cert), Some(key), Some(ca)) => Some(Tls {
            cert: cert.clone(),
            key: key.clone(),
            ca: ca.clone(),
            peers: cli.tls_peer.clone(),
        }),
        _ => None,
    };
    let opts = Options {
        instance,
        connect: cli.connect.clone(),
        listen: cli.listen.clone(),
        export: parse_topics(&cli.export)?,
        import: parse_topics(&cli.import)?,
        json: cli.json,
        max_input_age: Duration::from_secs_f64(max_input_age),
        lease: Duration::from_secs_f64(cli.lease),
        tls,
        zenoh_config: cli.zenoh_config.clone(),
        insecure: cli.insecure,
        rate_limit,
    };
    opts.validate()?;
    Ok(opts)
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    if let Some(Command::Certs(a)) = &cli.command {
        return exit_code(certs(a), true);
    }
    let opts = match options(&cli) {
        Ok(o) => o,
        Err(e) => return exit_code(Err(e), true),
    };
    exit_code(run(&opts), false)
}
