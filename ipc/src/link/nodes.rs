//! The nodes of an instance: listing them and cleaning up after dead ones.

use std::time::Duration;

use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::prelude::*;

use crate::msg::{self, Instance};

use super::*;

/// Which nodes [`list_nodes`] and [`cleanup_dead_nodes`] look at.
#[derive(Debug, Clone, Copy)]
pub enum NodeFilter<'a> {
    /// Every iceoryx2 node of this user, Sprout or not.
    All,
    /// Nodes named `sprout-…`.
    Sprout,
    /// Nodes named `sprout-<role>-<instance>` of this instance.
    Instance(&'a Instance),
}

impl NodeFilter<'_> {
    fn matches(&self, name: Option<&str>) -> bool {
        match self {
            NodeFilter::All => true,
            NodeFilter::Sprout => name.is_some_and(|n| n.starts_with(msg::NODE_PREFIX)),
            NodeFilter::Instance(i) => name
                .and_then(msg::parse_node_name)
                .is_some_and(|(_, inst)| inst == i.as_str()),
        }
    }
}

/// What iceoryx2 knows about a node's process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// Its process runs.
    Alive,
    /// The process died without cleaning up; [`cleanup_dead_nodes`] removes
    /// its resources.
    Dead,
    /// Not readable by this user.
    Inaccessible,
    /// Missing or inconsistent node files.
    Undefined,
}

/// One node as seen by [`list_nodes`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// iceoryx2's unique node id.
    pub id: String,
    /// Node name (`None` when the details cannot be read).
    pub name: Option<String>,
    /// Process id of the owner.
    pub pid: Option<i32>,
    /// Whether its process is alive.
    pub liveness: Liveness,
}

/// Result of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes matching the filter that were found.
    pub dead: usize,
    /// Names (or ids) of the nodes whose resources were removed (by this
    /// call, or concurrently by another process).
    pub cleaned: Vec<String>,
    /// Nodes that could not be cleaned, with the reason.
    pub failed: Vec<(String, String)>,
}

pub(super) fn node_label(id: &str, name: Option<&str>) -> String {
    match name {
        Some(n) if !n.is_empty() => n.to_string(),
        _ => format!("node {id}"),
    }
}

/// The iceoryx2 nodes of this user in this process's domain
/// ([`iceoryx2_config`]) matching `filter`.
pub fn list_nodes(filter: NodeFilter<'_>) -> Result<Vec<NodeInfo>, LinkError> {
    quiet_iceoryx2_logs();
    let mut out = Vec::new();
    Node::<Ipc>::list(iceoryx2_config()?, |state| {
        let (liveness, details) = match &state {
            NodeState::Alive(v) => (Liveness::Alive, v.details().as_ref()),
            NodeState::Dead(v) => (Liveness::Dead, v.details().as_ref()),
            NodeState::Inaccessible(_) => (Liveness::Inaccessible, None),
            NodeState::Undefined(_) => (Liveness::Undefined, None),
        };
        let name = details.map(|d| d.name().as_str().to_string());
        if filter.matches(name.as_deref()) {
            out.push(NodeInfo {
                id: state.node_id().to_string(),
                name,
                pid: details.map(|d| d.process_id().value()),
                liveness,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(LinkError::ListNodes)?;
    Ok(out)
}

/// Remove the stale resources (node files, port slots in services, shared
/// memory) of dead nodes matching `filter`, using iceoryx2's dead-node API
/// (`Node::list` + `DeadNodeView::blocking_remove_stale_resources`). Waits up
/// to `timeout` per node when another process is cleaning the same node.
///
/// Safe while other processes run: only nodes whose process is gone are
/// touched. iceoryx2 also does this by itself when a node is created or a
/// service opened, so a node may already be gone (it then counts as
/// cleaned).
pub fn cleanup_dead_nodes(
    filter: NodeFilter<'_>,
    timeout: Duration,
) -> Result<CleanupReport, LinkError> {
    quiet_iceoryx2_logs();
    let mut dead = Vec::new();
    Node::<Ipc>::list(iceoryx2_config()?, |state| {
        if let NodeState::Dead(view) = state {
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string());
            if filter.matches(name.as_deref()) {
                let label = node_label(&view.id().to_string(), name.as_deref());
                dead.push((label, view));
            }
        }
        CallbackProgression::Continue
    })
    .map_err(LinkError::ListNodes)?;

    let mut report = CleanupReport {
        dead: dead.len(),
        ..CleanupReport::default()
    };
    for (label, view) in dead {
        match view.blocking_remove_stale_resources(timeout) {
            Ok(()) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                report.cleaned.push(label)
            }
            Err(e) => report.failed.push((label, e.to_string())),
        }
    }
    Ok(report)
}
