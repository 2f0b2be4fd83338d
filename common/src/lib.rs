//! Sprout's shared language: constant-curvature kinematics, the domain types
//! every process speaks, and the scenario schema — pure, no IPC, no clock —
//! plus the wire format ([`msg`]: messages, service names, the shared
//! monotonic clock) and the thin iceoryx2 wrapper every binary uses
//! ([`link`]). Libraries use only the pure part; binaries use `link`.

pub mod builtin;
pub mod kinematics;
pub mod link;
pub mod msg;
pub mod scenario;
pub mod types;

pub use scenario::Scenario;
pub use types::*;
