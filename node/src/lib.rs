//! What every Sprout process shares around its loop: the command-line flags
//! ([`ProcessArgs`], [`Clock`]), simulated time on the shared epoch, CPU
//! placement and scheduling, bounded waits for peers, safety-episode logging,
//! claiming a role on an instance, and exit codes. The loops themselves live
//! with their roles (`sprout-plant`, `sprout-reference`, `sprout-controller`,
//! each behind its `node` feature).

#![warn(missing_docs)]

pub mod args;
pub mod log;
pub mod peers;
pub mod role;
pub mod sched;
pub mod time;
pub mod wait;

pub use args::{Clock, ProcessArgs, parse_mode};
pub use role::{RoleInUse, check, exit_code, open_role};
