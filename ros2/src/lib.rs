//! `sprout-ros2`: a Sprout instance on ROS 2. It reads the instance's
//! iceoryx2 topics like a recorder (it claims no role and publishes
//! neither states nor inputs) and publishes standard ROS 2 messages over
//! DDS (RustDDS through ros2-client: no ROS installation needed); goals a
//! ROS 2 node publishes go to the reference's `goal` topic.
//!
//! | ROS 2 topic (under the namespace) | type | one message per |
//! |---|---|---|
//! | `joint_states` | `sensor_msgs/JointState` | state (thinned to `--state-rate`) |
//! | `tip` | `geometry_msgs/PointStamped` | state (thinned) |
//! | `markers` | `visualization_msgs/MarkerArray` | state (thinned): body, obstacles, goal |
//! | `reference_tip` | `geometry_msgs/PointStamped` | reference window (its first sample) |
//! | `predicted_path` | `nav_msgs/Path` | controller step |
//! | `growth_plan` | `nav_msgs/Path` | growth-planning attempt (empty: no plan) |
//! | `/diagnostics` | `diagnostic_msgs/DiagnosticArray` | second (wall clock) |
//! | `goal` (subscribed) | `geometry_msgs/PointStamped` | a new tip goal |
//!
//! Stamps are the run's clock (the states' `sim_time`, s since t = 0 of
//! the run), not the wall clock: a lockstep run and a realtime run give
//! the same stamps. See `docs/ros2.md`.

#![warn(missing_docs)]

pub mod bridge;
pub mod convert;
pub mod msgs;

pub use bridge::{Options, run};
