//! Sprout's shared language: constant-curvature kinematics, the domain types
//! every process speaks, and the scenario schema. Pure: no IPC, no clock.

pub mod builtin;
pub mod kinematics;
pub mod scenario;
pub mod types;

pub use scenario::Scenario;
pub use types::*;
