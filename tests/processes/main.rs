//! The root package's tests of the three real processes over iceoryx2
//! (`sprout run`, hand-started `sprout-plant`/`-reference`/`-controller`,
//! `sprout record`/`echo`/`monitor`/`bench latency`), and the commands the
//! docs mark as runnable.
//!
//! Tests run in parallel: each takes its own iceoryx2 instance
//! (`support::instance`) and temp dir, bounds every wait, and its children
//! are killed and reaped when their guards drop, also when it fails.

#[path = "../support/mod.rs"]
mod support;

mod bad_input;
mod doc_commands;
mod faults;
mod foxglove;
mod goal;
mod latency;
mod live;
mod logs;
mod mcap;
mod ops;
mod ros2;
mod takeover;
