//! The other processes of an instance, by role.

use std::collections::BTreeMap;

use sprout_ipc::link::{Liveness, NodeFilter, list_nodes};
use sprout_ipc::msg::{Instance, parse_node_name};

/// The live processes of `instance` other than process `own`: role (the
/// `<role>` of `sprout-<role>-<instance>`) → pid. `None` when the nodes
/// cannot be listed right now.
pub fn alive(instance: &Instance, own: u32) -> Option<BTreeMap<String, Option<u32>>> {
    let nodes = list_nodes(NodeFilter::Instance(instance)).ok()?;
    Some(
        nodes
            .into_iter()
            .filter(|n| n.liveness == Liveness::Alive)
            .filter(|n| n.pid.is_none_or(|p| p as u32 != own))
            .filter_map(|n| {
                let name = n.name?;
                let role = parse_node_name(&name).map_or(name.as_str(), |(r, _)| r);
                Some((role.to_string(), n.pid.map(|p| p as u32)))
            })
            .collect(),
    )
}
