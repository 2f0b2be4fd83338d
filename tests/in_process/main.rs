//! The root package's tests that start no process of the three-process
//! system: the closed loop in this process (`sprout::simulate`), the
//! metrics, the figures, the monitor's frame, and `sprout` commands that
//! simulate in-process (`sprout sim`, `sprout list`, …).

#[path = "../support/mod.rs"]
mod support;

mod actuators;
mod monitor_frame;
mod obstacles;
mod plots;
mod scenarios;
mod sensing;
mod sim;
