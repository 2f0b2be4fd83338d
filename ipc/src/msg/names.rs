//! Instance, role, node and service names.

use core::fmt;
use std::str::FromStr;

/// Longest instance name.
pub const MAX_INSTANCE_LEN: usize = 64;
/// Longest role name (the middle of a node name).
pub const MAX_ROLE_LEN: usize = 32;
/// Prefix of every Sprout service name.
pub const SERVICE_PREFIX: &str = "sprout";
/// Prefix of every Sprout node name.
pub const NODE_PREFIX: &str = "sprout-";

/// A bad instance or role name. `what` says which kind of name, `name` is
/// the name as given; the message says the rest.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[allow(missing_docs)] // the fields: see each variant's message
pub enum NameError {
    /// Nothing to name a service with.
    #[error("invalid {what} name {name:?}: it is empty")]
    Empty { what: &'static str, name: String },
    /// Longer than the service and node names leave room for.
    #[error("invalid {what} name {name:?}: longer than {max} bytes")]
    TooLong {
        what: &'static str,
        name: String,
        max: usize,
    },
    /// A character iceoryx2 names (or file names) cannot carry.
    #[error(
        "invalid {what} name {name:?}: character {found:?} is not allowed (use ASCII letters, digits{extra})"
    )]
    BadChar {
        what: &'static str,
        name: String,
        found: char,
        extra: &'static str,
    },
    /// Starts with a separator, which would blur the name's parts.
    #[error("invalid {what} name {name:?}: it must start with an ASCII letter or digit")]
    BadStart { what: &'static str, name: String },
}

/// The name of one running Sprout system; every service and node name
/// contains it, so several systems (or tests) run side by side.
///
/// 1..=64 bytes of ASCII letters, digits, `-` and `_`, starting with a letter
/// or digit (no `/`: it would change the service hierarchy).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Instance(String);

fn validate(what: &'static str, name: &str, max: usize, allow_dash: bool) -> Result<(), NameError> {
    let owned = || name.to_string();
    if name.is_empty() {
        return Err(NameError::Empty {
            what,
            name: owned(),
        });
    }
    if name.len() > max {
        return Err(NameError::TooLong {
            what,
            name: owned(),
            max,
        });
    }
    let ok = |c: char| c.is_ascii_alphanumeric() || c == '_' || (allow_dash && c == '-');
    if let Some(found) = name.chars().find(|&c| !ok(c)) {
        return Err(NameError::BadChar {
            what,
            name: owned(),
            found,
            extra: if allow_dash {
                ", '-' and '_'"
            } else {
                " and '_'"
            },
        });
    }
    if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        return Err(NameError::BadStart {
            what,
            name: owned(),
        });
    }
    Ok(())
}

impl Instance {
    /// A checked name: it becomes part of every service and node name.
    pub fn new(name: &str) -> Result<Self, NameError> {
        validate("instance", name, MAX_INSTANCE_LEN, true)?;
        Ok(Self(name.to_string()))
    }

    /// The name as given.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl FromStr for Instance {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl fmt::Display for Instance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Check a role name: 1..=32 bytes of ASCII letters, digits and `_` (no `-`,
/// so a node name `sprout-<role>-<instance>` splits unambiguously).
pub fn validate_role(role: &str) -> Result<(), NameError> {
    validate("role", role, MAX_ROLE_LEN, false)
}

/// Longest iceoryx2 domain name (see [`crate::link::DOMAIN_ENV`]).
pub const MAX_DOMAIN_LEN: usize = 32;

/// Check an iceoryx2 domain name: 1..=32 bytes of ASCII letters, digits,
/// `-` and `_`, starting with a letter or digit.
pub fn validate_domain(domain: &str) -> Result<(), NameError> {
    validate("domain", domain, MAX_DOMAIN_LEN, true)
}

/// `sprout-<role>-<instance>`, e.g. `sprout-plant-demo`.
pub fn node_name(role: &str, instance: &Instance) -> Result<String, NameError> {
    validate_role(role)?;
    Ok(format!("{NODE_PREFIX}{role}-{instance}"))
}

/// Split a node name made by [`node_name`] into `(role, instance)`.
pub fn parse_node_name(name: &str) -> Option<(&str, &str)> {
    name.strip_prefix(NODE_PREFIX)?.split_once('-')
}

/// One pub/sub topic of a Sprout system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// [`PlantState`](super::PlantState), plant → controller, recorder.
    State,
    /// [`ControlInput`](super::ControlInput), controller → plant, recorder.
    Input,
    /// [`ReferenceWindow`](super::ReferenceWindow), reference → controller, recorder.
    Reference,
    /// [`PredictedPath`](super::PredictedPath), controller → recorder,
    /// viewers (nobody in the loop reads it).
    Plan,
    /// [`GrowthPlan`](super::GrowthPlan), reference → recorder, viewers: each
    /// growth-planning attempt (nobody in the loop reads it).
    GrowthPlan,
    /// [`Goal`](super::Goal), any sender (`sprout goal`) → reference: a new
    /// tip goal at run time.
    Goal,
    /// [`StateEstimate`](super::StateEstimate), plant (with
    /// `[plant.sensors]`) → recorder, viewers: the estimator's covariance
    /// beside each state (nobody in the loop reads it).
    Estimate,
}

impl Topic {
    /// Every topic, in the order of `--export all`.
    pub const ALL: [Topic; 7] = [
        Topic::State,
        Topic::Input,
        Topic::Reference,
        Topic::Plan,
        Topic::GrowthPlan,
        Topic::Goal,
        Topic::Estimate,
    ];

    /// Last path segment of the service name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Input => "input",
            Topic::Reference => "reference",
            Topic::Plan => "plan",
            Topic::GrowthPlan => "growth_plan",
            Topic::Goal => "goal",
            Topic::Estimate => "estimate",
        }
    }

    /// The pub/sub service, `sprout/<instance>/<topic>`.
    pub fn service_name(self, instance: &Instance) -> String {
        format!("{SERVICE_PREFIX}/{instance}/{}", self.as_str())
    }

    /// The paired event service, `sprout/<instance>/<topic>/event` (see the
    /// module docs for why it exists).
    pub fn event_service_name(self, instance: &Instance) -> String {
        format!("{SERVICE_PREFIX}/{instance}/{}/event", self.as_str())
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
