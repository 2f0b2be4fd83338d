//! The integration tests of `sprout-common`, one test binary: the
//! kinematics helpers and the single-section kinematics, the multi-section
//! kinematics, and the scenario schema.

mod helpers;
mod kinematics;
mod scenario;
mod sections;
mod sections_body;
