//! `sprout-ros2`: show a Sprout instance on ROS 2 and take goals from it
//! (see `docs/ros2.md`).

use std::net::IpAddr;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use sprout_common::Scenario;
use sprout_ipc::msg::Instance;
use sprout_node::log::error;
use sprout_ros2::convert::Scene;
use sprout_ros2::{Options, run};

/// Publish a Sprout instance's states, tip, paths, RViz markers and
/// diagnostics on ROS 2 (DDS, no ROS installation needed), and forward
/// `geometry_msgs/PointStamped` goals to its reference.
///
/// DDS stays on 127.0.0.1 unless `--network` names the lab's interface
/// (or `all`).
#[derive(Parser, Debug)]
#[command(version)]
struct Cli {
    /// The instance to show (`--instance` of its processes).
    #[arg(long)]
    instance: String,
    /// ROS 2 domain id (default: ROS_DOMAIN_ID, else 0).
    #[arg(long, value_name = "N")]
    domain_id: Option<u16>,
    /// Namespace of the topics.
    #[arg(long, default_value = "/sprout")]
    namespace: String,
    /// `frame_id` of every message: the robot's base.
    #[arg(long, default_value = "sprout_base")]
    frame_id: String,
    /// The goal topic (geometry_msgs/PointStamped): under the namespace,
    /// or absolute (`/clicked_point`: RViz's Publish Point tool).
    #[arg(long, default_value = "goal")]
    goal_topic: String,
    /// Address of the interface DDS may use (discovery and data),
    /// repeatable; `all`: every interface with multicast discovery (what
    /// a lab's RViz on another machine needs).
    #[arg(long, value_name = "ADDRESS|all", default_value = "127.0.0.1")]
    network: Vec<String>,
    /// The scenario the instance runs (built-in name or file): the
    /// obstacles and, for several sections, the body the markers draw.
    #[arg(long)]
    scenario: Option<String>,
    /// Most joint states, tips and marker arrays per second of run time
    /// (0: every state).
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    state_rate: f64,
    /// Wait up to this long (s) for a ROS 2 subscriber of joint_states
    /// before taking messages.
    #[arg(long, value_name = "SECONDS")]
    wait_subscribers: Option<f64>,
    /// Stop after this many seconds (default: at the plant's final state
    /// or Ctrl-C).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Lower this process's priority (nice 0–19): on the robot's machine
    /// the bridge never preempts the loop.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(0..=19))]
    nice: Option<i32>,
    /// Run at SCHED_IDLE: only when a core has nothing else to do (the
    /// loop's processes preempt it at once; it may fall behind and lose
    /// old messages under load).
    #[arg(long, conflicts_with = "nice")]
    background: bool,
}

fn networks(given: &[String]) -> Result<Vec<IpAddr>> {
    if given.iter().any(|n| n == "all") {
        if given.len() > 1 {
            bail!("--network all stands alone");
        }
        return Ok(Vec::new());
    }
    given
        .iter()
        .map(|n| {
            n.parse::<IpAddr>()
                .with_context(|| format!("--network {n:?}: not an IP address (or `all`)"))
        })
        .collect()
}

fn seconds(flag: &str, v: Option<f64>) -> Result<Option<Duration>> {
    v.map(|s| {
        if s.is_finite() && s >= 0.0 {
            Ok(Duration::from_secs_f64(s))
        } else {
            bail!("{flag} must be ≥ 0 s, got {s}")
        }
    })
    .transpose()
}

fn options(cli: &Cli) -> Result<Options> {
    let instance = Instance::new(&cli.instance).context("--instance")?;
    let domain_id = match cli.domain_id {
        Some(d) => d,
        None => match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.trim().is_empty() => v
                .trim()
                .parse()
                .with_context(|| format!("ROS_DOMAIN_ID {v:?} is not a domain id"))?,
            _ => 0,
        },
    };
    let scene = match &cli.scenario {
        Some(s) => {
            let sc = Scenario::load(s)?;
            sc.validate("--scenario")?;
            Scene {
                layout: sc.layout(),
                obstacles: sc.obstacles.clone(),
            }
        }
        None => Scene::default(),
    };
    let opts = Options {
        instance,
        domain_id,
        namespace: cli.namespace.clone(),
        frame_id: cli.frame_id.clone(),
        goal_topic: cli.goal_topic.clone(),
        networks: networks(&cli.network)?,
        scene,
        state_rate: cli.state_rate,
        wait_subscribers: seconds("--wait-subscribers", cli.wait_subscribers)?,
        duration: seconds("--duration", cli.duration)?,
    };
    sprout_ros2::bridge::validate(&opts)?;
    Ok(opts)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // RustDDS and ros2-client log their discovery at info and warn.
    sprout_node::log::init_with_default("sprout-ros2", "info,rustdds=error,ros2_client=error");
    sprout_node::log::set_instance(&cli.instance);
    // Before any thread starts (DDS's, the spinner's): they inherit it.
    if let Some(n) = cli.nice {
        sprout_node::sched::lower_priority(n);
    }
    if cli.background
        && let Err(e) = sprout_node::sched::idle_policy()
    {
        error!("--background: {e:#}");
        return ExitCode::from(2);
    }
    let opts = match options(&cli) {
        Ok(o) => o,
        Err(e) => {
            error!("{e:#}");
            return ExitCode::from(2);
        }
    };
    match run(&opts) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{e:#}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::Ipv4Addr;

    #[test]
    fn networks_are_addresses_or_all() {
        assert_eq!(
            networks(&["127.0.0.1".into()]).unwrap(),
            vec![IpAddr::V4(Ipv4Addr::LOCALHOST)]
        );
        assert!(networks(&["all".into()]).unwrap().is_empty());
        assert!(networks(&["all".into(), "127.0.0.1".into()]).is_err());
        let e = networks(&["eth0".into()]).unwrap_err().to_string();
        assert!(e.contains("eth0"), "{e}");
    }
}
