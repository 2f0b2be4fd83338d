//! Sprout's shared language, pure (no IPC, no clock): constant-curvature
//! kinematics, the domain types every process speaks, the plant's status
//! bits and the scenario schema. The wire format lives in `sprout-ipc`.

#![warn(missing_docs)]

pub mod builtin;
pub mod flags;
pub mod kinematics;
pub mod rate;
pub mod rng;
pub mod scenario;
pub mod sections;
pub mod takeover;
pub mod types;

pub use flags::PlantFlags;
pub use scenario::{Scenario, StallWatch};
pub use sections::{MAX_DOF, MAX_SECTIONS, SectionLayout, Shape};
pub use types::*;
