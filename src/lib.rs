//! The `sprout` runner: closes the loop between a controller, the plant and
//! a reference, records the run and computes the metrics of SPEC §5.
//!
//! The library part exists so tests, the three process binaries and the
//! launcher call the same loops, recorder and metrics as the CLI.

pub mod bench_latency;
pub mod bridge;
pub mod controllers;
pub use plots::latency as latency_plot;
pub mod launcher;
pub mod live;
pub mod metrics;
pub mod plots;
pub mod report;
pub mod robustness;
pub mod sim;

pub use controllers::build_controller;
pub use metrics::Metrics;
pub use sim::{Ended, Sample, SimResult, simulate};
