//! Claiming a role on an instance, and the exit codes of every process.

use std::time::Duration;

use anyhow::{Context, Result};
use sprout_common::Scenario;
use sprout_ipc::link::Link;
use sprout_ipc::msg::{self, Instance};

use crate::ProcessArgs;
use crate::sched::{lower_priority, pin_to_cpu, run_fifo};

/// Refused: another live process holds this role on the instance.
#[derive(Debug, thiserror::Error)]
#[error("instance `{instance}` already has a running {role} ({node}); use another --instance")]
pub struct RoleInUse {
    /// The instance asked for.
    pub instance: String,
    /// The role already taken.
    pub role: String,
    /// The live node that holds it.
    pub node: String,
}

/// Open this process's node after removing what dead processes of the
/// instance left behind (shared memory under /dev/shm, files under
/// /tmp/iceoryx2, via iceoryx2's dead-node API), and refuse to start when a
/// live process already plays the role.
pub fn open_role(role: &str, instance: &Instance) -> Result<Link> {
    use sprout_ipc::link::{Liveness, NodeFilter, cleanup_dead_nodes, list_nodes};
    let report = cleanup_dead_nodes(NodeFilter::Instance(instance), Duration::from_secs(2))?;
    let _ = report;
    let wanted = msg::node_name(role, instance)?;
    for node in list_nodes(NodeFilter::Instance(instance))? {
        if node.liveness == Liveness::Alive && node.name.as_deref() == Some(wanted.as_str()) {
            return Err(RoleInUse {
                instance: instance.as_str().to_string(),
                role: role.to_string(),
                node: format!(
                    "{wanted}, pid {}",
                    node.pid.map_or("?".into(), |p| p.to_string())
                ),
            }
            .into());
        }
    }
    Ok(Link::open(role, instance)?)
}

/// What a process checks before anything starts: the scenario with its
/// overrides, and the instance name.
pub fn check(args: &ProcessArgs) -> Result<Scenario> {
    args.instance().context("invalid --instance")?;
    args.load_scenario().context("invalid configuration")
}

/// Run a process body: configuration errors exit 2 before anything starts,
/// runtime errors exit 1, both with a message naming the process.
///
/// Installs the log subscriber ([`crate::log::init`]) and, once the
/// configuration is valid, the peer watch of the instance; ends with one
/// line saying why the process stopped and what it published.
pub fn exit_code(
    name: &str,
    args: &ProcessArgs,
    body: impl FnOnce() -> Result<()>,
) -> std::process::ExitCode {
    crate::log::init(name);
    if let Err(e) = check(args) {
        eprintln!("{name}: {e:#}");
        return std::process::ExitCode::from(2);
    }
    crate::log::set_instance(&args.instance);
    // Before pinning and SCHED_FIFO: the watch thread keeps the default
    // placement and priority.
    if let Ok(instance) = args.instance() {
        crate::log::watch_peers(&instance, Duration::from_millis(500));
    }
    if let Some(cpu) = args.cpu
        && let Err(e) = pin_to_cpu(cpu)
    {
        eprintln!("{name}: --cpu {cpu}: {e:#}");
        return std::process::ExitCode::from(2);
    }
    if let Some(nice) = args.nice {
        lower_priority(nice);
    }
    if let Some(prio) = args.fifo
        && let Err(e) = run_fifo(prio)
    {
        eprintln!("{name}: --fifo {prio}: {e:#}");
        return std::process::ExitCode::from(2);
    }
    let result = body();
    let sent = published_summary();
    match result {
        Ok(()) => {
            crate::log::info!("stopped: run complete; {sent}");
            std::process::ExitCode::SUCCESS
        }
        Err(e) if e.downcast_ref::<RoleInUse>().is_some() => {
            eprintln!("{name}: {e:#}");
            std::process::ExitCode::from(2)
        }
        Err(e) if format!("{e}").ends_with(": terminated") => {
            crate::log::info!("stopped: by a signal (SIGINT/SIGTERM); {sent}");
            std::process::ExitCode::FAILURE
        }
        Err(e) => {
            crate::log::error!("stopped: {e:#}; {sent}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// `published 1234 states, 0 inputs, 0 windows, 0 plans`: this process's
/// messages (`, 2 growth plans` added by a reference that planned).
fn published_summary() -> String {
    use sprout_ipc::link::published;
    use sprout_ipc::msg::Topic;
    let mut text = format!(
        "published {} states, {} inputs, {} windows, {} plans",
        published(Topic::State),
        published(Topic::Input),
        published(Topic::Reference),
        published(Topic::Plan)
    );
    let growth = published(Topic::GrowthPlan);
    if growth > 0 {
        text.push_str(&format!(", {growth} growth plans"));
    }
    text
}
