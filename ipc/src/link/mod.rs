//! The thin iceoryx2 wrapper every Sprout process shares.
//!
//! ```no_run
//! use std::time::Duration;
//! use sprout_ipc::link::Link;
//! use sprout_ipc::msg::{ControlInput, Instance, PlantState};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let link = Link::open("controller", &Instance::new("demo")?)?;
//! let states = link.subscriber::<PlantState>()?;
//! let inputs = link.publisher::<ControlInput>()?;
//! let mut seq = 0;
//! while !link.termination_requested() {
//!     let Some(state) = states.wait(Duration::from_millis(300))? else { continue };
//!     seq += 1;
//!     let u = sprout_common::sections::Shape::zeros(); // [ṡ, θ̇_1, φ̇_1, …], zero-padded
//!     inputs.publish(&ControlInput::answering(seq, &state, sprout_ipc::msg::now_ns(), &u))?;
//! }
//! # Ok(())
//! # }
//! ```
//!
//! * [`Link::open`] creates the process's iceoryx2 node, named
//!   `sprout-<role>-<instance>`.
//! * [`Link::publisher`] / [`Link::subscriber`] open (or create) a topic's
//!   pub/sub service **and** its paired event service with the fixed
//!   [`settings`], so every process agrees on them. See [`crate::msg`] for why
//!   each topic has an event service.
//! * [`Publisher::publish`] stamps, sends and notifies. [`Subscriber::latest`]
//!   drains and returns the newest message; [`Subscriber::wait`] sleeps on the
//!   event listener until a message arrives or the timeout passes.
//!   `latest` and `wait` never allocate; `publish` adds no allocation of its
//!   own, but iceoryx2 0.10 allocates one 48-byte `Arc` per loaned sample
//!   (`ChunkMutSharedState::new` in `loan_uninit`; no public API avoids it).
//!   A counting-allocator test pins both facts.
//!   To wait on several topics at once, attach the subscribers to an iceoryx2
//!   `WaitSet` (they implement `SynchronousMultiplexing`).
//! * [`Link::tap`] opens a [`Tap`]: a subscriber without an event listener,
//!   for readers that poll (recorders, viewers, bridges to other
//!   middleware). A publish notifies every listener of its topic, one
//!   datagram each on the publisher's path; a tap adds none.
//! * [`cleanup_dead_nodes`] removes what crashed processes left behind, using
//!   iceoryx2's dead-node API; never delete `/dev/shm/iox2_*` or
//!   `/tmp/iceoryx2` by hand while anything may be running.
//!
//! Ports are single-threaded (`ipc::Service`): keep each `Publisher` /
//! `Subscriber` on the thread that created it.

mod error;
mod node;
mod nodes;
mod ports;

pub use error::*;
pub use node::*;
pub use nodes::*;
pub use ports::*;

use iceoryx2::prelude::ipc;
/// The iceoryx2 service variant Sprout uses: inter-process, single-threaded
/// ports.
pub type Ipc = ipc::Service;

/// The service settings every Sprout process uses. iceoryx2 checks them on
/// open: a process asking for more than the creator configured gets an error,
/// so all processes must share these (they do, through this module).
pub mod settings {
    /// Samples a late subscriber receives on connecting (delivered by the
    /// publisher's next send or `update_connections`): the newest one.
    pub const HISTORY_SIZE: usize = 1;
    /// Largest subscriber queue. With safe overflow the oldest sample is
    /// overwritten when a queue is full: a slow reader never blocks the
    /// publisher, it just loses old messages (what a control loop wants).
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 256;
    /// Queue of a subscriber made with [`super::Link::subscriber`]; a
    /// recorder that wants every message asks for up to
    /// [`SUBSCRIBER_MAX_BUFFER_SIZE`].
    pub const DEFAULT_SUBSCRIBER_BUFFER: usize = 4;
    /// Samples a subscriber may hold at once ([`super::Subscriber::latest`]
    /// holds two for an instant while draining).
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
    /// One publisher per topic runs normally; the second slot lets a
    /// restarted process (or a bridge) come up before the old port is gone.
    pub const MAX_PUBLISHERS: usize = 2;
    /// Controller, recorder, monitors and tests.
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Processes (iceoryx2 nodes) that may open one service at once.
    pub const MAX_NODES: usize = 16;
    /// Notifiers on a topic's event service (one per publisher, plus spares).
    pub const EVENT_MAX_NOTIFIERS: usize = 4;
    /// Listeners on a topic's event service (one per subscriber).
    pub const EVENT_MAX_LISTENERS: usize = MAX_SUBSCRIBERS;
    /// Nodes on a topic's event service.
    pub const EVENT_MAX_NODES: usize = MAX_NODES;
    /// Transient open failures (service being created or torn down by
    /// another process at the same moment) are retried this many times…
    pub const OPEN_RETRIES: u32 = 20;
    /// …this far apart.
    pub const OPEN_RETRY_DELAY: std::time::Duration = std::time::Duration::from_millis(25);
}
