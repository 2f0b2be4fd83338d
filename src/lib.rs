//! The `sprout` runner: closes the loop between a controller, the plant and
//! a reference, records the run and computes the metrics of docs/model.md §5.
//!
//! The library part exists so the tests and the benches call the same
//! closed loop, launcher, recorder, metrics and plots as the CLI. The
//! process loops live with their roles (`sprout-plant`, `sprout-reference`,
//! `sprout-controller`, each behind its `node` feature).

#![warn(missing_docs)]

pub mod bench_latency;
pub mod estimation;
pub use plots::latency as latency_plot;
pub mod launcher;
pub mod metrics;
pub mod numbers;
pub mod ops;
pub mod plots;
pub mod recording;
pub mod report;
pub mod robustness;
pub mod sim;

pub use metrics::Metrics;
pub use sim::{Ended, Sample, SimResult, simulate};
pub use sprout_controller::build as build_controller;
