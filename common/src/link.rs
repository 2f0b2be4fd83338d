//! The thin iceoryx2 wrapper every Sprout process shares.
//!
//! ```no_run
//! use std::time::Duration;
//! use sprout_common::link::Link;
//! use sprout_common::msg::{ControlInput, Instance, PlantState};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let link = Link::open("controller", &Instance::new("demo")?)?;
//! let states = link.subscriber::<PlantState>()?;
//! let inputs = link.publisher::<ControlInput>()?;
//! let mut seq = 0;
//! while !link.termination_requested() {
//!     let Some(state) = states.wait(Duration::from_millis(300))? else { continue };
//!     seq += 1;
//!     let u = nalgebra::Vector3::zeros();
//!     inputs.publish(&ControlInput::answering(seq, &state, sprout_common::msg::now_ns(), &u))?;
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
//! * [`cleanup_dead_nodes`] removes what crashed processes left behind, using
//!   iceoryx2's dead-node API; never delete `/dev/shm/iox2_*` or
//!   `/tmp/iceoryx2` by hand while anything may be running.
//!
//! Ports are single-threaded (`ipc::Service`): keep each `Publisher` /
//! `Subscriber` on the thread that created it.

use core::fmt;
use std::thread;
use std::time::Duration;

use iceoryx2::node::{
    NodeCleanupFailure, NodeCreationFailure, NodeListFailure, NodeView, NodeWaitFailure,
};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierNotifyError};
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::msg::{self, Instance, Message, NameError, Topic, now_ns};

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

/// Everything that can go wrong in the link.
///
/// Errors of the hot path (`publish`, `latest`, `wait`) carry only the
/// [`Topic`], so building them does not allocate.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Name(#[from] NameError),

    #[error("cannot create iceoryx2 node {node:?}: {source}")]
    Node {
        node: String,
        source: NodeCreationFailure,
    },

    /// A peer created the service with a different message type (name, size
    /// or alignment), e.g. an older build.
    #[error(
        "message layout mismatch on {service}: this build's type is {type_name} \
         (size {size}, align {align}), the existing service holds a different one \
         (a peer built from other sources, or a stale service of a dead process: \
         run cleanup_dead_nodes, then retry)"
    )]
    LayoutMismatch {
        service: String,
        type_name: &'static str,
        size: usize,
        align: usize,
    },

    #[error("cannot open or create pub/sub service {service}: {source}{hint}")]
    PubSubService {
        service: String,
        source: PublishSubscribeOpenOrCreateError,
        hint: &'static str,
    },

    #[error("cannot open or create event service {service}: {source}{hint}")]
    EventService {
        service: String,
        source: EventOpenOrCreateError,
        hint: &'static str,
    },

    #[error("cannot create the {port} port on {service}: {detail}")]
    Port {
        service: String,
        port: &'static str,
        detail: String,
    },

    #[error("cannot loan a sample on topic {topic}: {source}")]
    Loan { topic: Topic, source: LoanError },

    #[error("cannot send on topic {topic}: {source}")]
    Send { topic: Topic, source: SendError },

    #[error("sent on topic {topic}, but the wake-up notification failed: {source}")]
    Notify {
        topic: Topic,
        source: NotifierNotifyError,
    },

    #[error("cannot receive on topic {topic}: {source}")]
    Receive { topic: Topic, source: ReceiveError },

    #[error("waiting on topic {topic} failed: {source}")]
    Wait {
        topic: Topic,
        source: ListenerWaitError,
    },

    /// A signal (SIGINT, SIGTERM, …) interrupted a wait; check
    /// [`Link::termination_requested`].
    #[error("interrupted by a signal while waiting on topic {topic}")]
    Interrupted { topic: Topic },

    #[error("waiting on topic {topic}: {source}")]
    Poll {
        topic: Topic,
        source: std::io::Error,
    },

    #[error("cannot list iceoryx2 nodes: {0}")]
    ListNodes(NodeListFailure),
}

fn pubsub_hint(e: &PublishSubscribeOpenOrCreateError) -> &'static str {
    use PublishSubscribeOpenError as O;
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::DoesNotSupportRequestedMinBufferSize
            | O::DoesNotSupportRequestedMinHistorySize
            | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | O::DoesNotSupportRequestedAmountOfPublishers
            | O::DoesNotSupportRequestedAmountOfSubscribers
            | O::DoesNotSupportRequestedAmountOfNodes
            | O::IncompatibleOverflowBehavior,
        ) => " (the service was created with other settings, by another build?)",
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::ServiceInCorruptedState | O::HangsInCreation,
        )
        | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
            PublishSubscribeCreateError::ServiceInCorruptedState
            | PublishSubscribeCreateError::HangsInCreation,
        ) => " (stale resources of a crashed process? run cleanup_dead_nodes)",
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::ExceedsMaxNumberOfNodes,
        ) => " (too many processes on this instance)",
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::InsufficientPermissions,
        )
        | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
            PublishSubscribeCreateError::InsufficientPermissions,
        ) => " (only the Unix user that created a service can open it)",
        _ => "",
    }
}

fn pubsub_transient(e: &PublishSubscribeOpenOrCreateError) -> bool {
    matches!(
        e,
        PublishSubscribeOpenOrCreateError::SystemInFlux
            | PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IsMarkedForDestruction
                    | PublishSubscribeOpenError::ServiceInCorruptedState
                    | PublishSubscribeOpenError::DoesNotExist
                    | PublishSubscribeOpenError::HangsInCreation
                    | PublishSubscribeOpenError::InternalFailure
            )
            | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
                PublishSubscribeCreateError::AlreadyExists
                    | PublishSubscribeCreateError::IsBeingCreatedByAnotherInstance
                    | PublishSubscribeCreateError::ServiceInCorruptedState
            )
    )
}

fn event_hint(e: &EventOpenOrCreateError) -> &'static str {
    match e {
        EventOpenOrCreateError::EventOpenError(
            EventOpenError::ServiceInCorruptedState | EventOpenError::HangsInCreation,
        )
        | EventOpenOrCreateError::EventCreateError(EventCreateError::ServiceInCorruptedState) => {
            " (stale resources of a crashed process? run cleanup_dead_nodes)"
        }
        EventOpenOrCreateError::EventOpenError(
            EventOpenError::DoesNotSupportRequestedAmountOfNotifiers
            | EventOpenError::DoesNotSupportRequestedAmountOfListeners
            | EventOpenError::DoesNotSupportRequestedAmountOfNodes
            | EventOpenError::DoesNotSupportRequestedMaxEventId
            | EventOpenError::IncompatibleDeadline
            | EventOpenError::IncompatibleNotifierCreatedEvent
            | EventOpenError::IncompatibleNotifierDroppedEvent
            | EventOpenError::IncompatibleNotifierDeadEvent,
        ) => " (the service was created with other settings, by another build?)",
        _ => "",
    }
}

fn event_transient(e: &EventOpenOrCreateError) -> bool {
    matches!(
        e,
        EventOpenOrCreateError::SystemInFlux
            | EventOpenOrCreateError::EventOpenError(
                EventOpenError::IsMarkedForDestruction
                    | EventOpenError::ServiceInCorruptedState
                    | EventOpenError::DoesNotExist
                    | EventOpenError::HangsInCreation
                    | EventOpenError::InternalFailure
            )
            | EventOpenOrCreateError::EventCreateError(
                EventCreateError::AlreadyExists
                    | EventCreateError::IsBeingCreatedByAnotherInstance
                    | EventCreateError::ServiceInCorruptedState
            )
    )
}

/// Run `f` until it succeeds or fails for a non-transient reason, at most
/// `settings::OPEN_RETRIES` extra times.
fn with_retries<T, E>(
    mut f: impl FnMut() -> Result<T, E>,
    transient: impl Fn(&E) -> bool,
) -> Result<T, E> {
    let mut tries = 0;
    loop {
        match f() {
            Err(e) if transient(&e) && tries < settings::OPEN_RETRIES => {
                tries += 1;
                thread::sleep(settings::OPEN_RETRY_DELAY);
            }
            r => return r,
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, LinkError> {
    ServiceName::new(name).map_err(|e| LinkError::Port {
        service: name.to_string(),
        port: "service name",
        detail: e.to_string(),
    })
}

/// iceoryx2 logs warnings (e.g. "no config file loaded") at Info by default;
/// keep errors only unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_iceoryx2_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    });
}

/// One process's connection to a Sprout instance: its iceoryx2 node.
pub struct Link {
    node: Node<Ipc>,
    instance: Instance,
    node_name: String,
}

impl fmt::Debug for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Link")
            .field("node", &self.node_name)
            .field("instance", &self.instance)
            .finish()
    }
}

impl Link {
    /// Create the node `sprout-<role>-<instance>` (role: ASCII letters,
    /// digits, `_`). iceoryx2 installs SIGINT/SIGTERM handlers; poll
    /// [`Link::termination_requested`] to exit cleanly.
    pub fn open(role: &str, instance: &Instance) -> Result<Self, LinkError> {
        quiet_iceoryx2_logs();
        let node_name = msg::node_name(role, instance)?;
        let name = NodeName::new(&node_name).map_err(|_| LinkError::Node {
            node: node_name.clone(),
            source: NodeCreationFailure::InternalError,
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .create::<Ipc>()
            .map_err(|source| LinkError::Node {
                node: node_name.clone(),
                source,
            })?;
        Ok(Self {
            node,
            instance: instance.clone(),
            node_name,
        })
    }

    pub fn instance(&self) -> &Instance {
        &self.instance
    }

    /// `sprout-<role>-<instance>`.
    pub fn node_name(&self) -> &str {
        &self.node_name
    }

    /// The underlying iceoryx2 node, for anything this wrapper does not cover.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// True once SIGINT or SIGTERM was received.
    pub fn termination_requested(&self) -> bool {
        matches!(
            self.node.wait(Duration::ZERO),
            Err(NodeWaitFailure::TerminationRequest | NodeWaitFailure::Interrupt)
        )
    }

    fn open_pubsub<M: Message>(&self) -> Result<PubSubFactory<Ipc, M, ()>, LinkError> {
        let name = M::TOPIC.service_name(&self.instance);
        let service = service_name(&name)?;
        with_retries(
            || {
                self.node
                    .service_builder(&service)
                    .publish_subscribe::<M>()
                    .enable_safe_overflow(true)
                    .history_size(settings::HISTORY_SIZE)
                    .subscriber_max_buffer_size(settings::SUBSCRIBER_MAX_BUFFER_SIZE)
                    .subscriber_max_borrowed_samples(settings::SUBSCRIBER_MAX_BORROWED_SAMPLES)
                    .max_publishers(settings::MAX_PUBLISHERS)
                    .max_subscribers(settings::MAX_SUBSCRIBERS)
                    .max_nodes(settings::MAX_NODES)
                    .open_or_create()
            },
            pubsub_transient,
        )
        .map_err(|source| match source {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleTypes,
            ) => LinkError::LayoutMismatch {
                service: name,
                // SAFETY: `type_name` is unsafe only because implementors
                // promise layout equality across languages; reading it is fine.
                type_name: unsafe { <M as ZeroCopySend>::type_name() },
                size: size_of::<M>(),
                align: align_of::<M>(),
            },
            source => LinkError::PubSubService {
                service: name,
                hint: pubsub_hint(&source),
                source,
            },
        })
    }

    fn open_event(&self, topic: Topic) -> Result<EventFactory<Ipc>, LinkError> {
        let name = topic.event_service_name(&self.instance);
        let service = service_name(&name)?;
        with_retries(
            || {
                self.node
                    .service_builder(&service)
                    .event()
                    .max_notifiers(settings::EVENT_MAX_NOTIFIERS)
                    .max_listeners(settings::EVENT_MAX_LISTENERS)
                    .max_nodes(settings::EVENT_MAX_NODES)
                    .open_or_create()
            },
            event_transient,
        )
        .map_err(|source| LinkError::EventService {
            service: name,
            hint: event_hint(&source),
            source,
        })
    }

    /// A publisher on `M`'s topic (plus the notifier that wakes subscribers).
    pub fn publisher<M: Message>(&self) -> Result<Publisher<M>, LinkError> {
        let service = self.open_pubsub::<M>()?;
        let event = self.open_event(M::TOPIC)?;
        let port_err = |port: &'static str, detail: String| LinkError::Port {
            service: M::TOPIC.service_name(&self.instance),
            port,
            detail,
        };
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| port_err("publisher", e.to_string()))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_err("notifier", e.to_string()))?;
        Ok(Publisher {
            publisher,
            notifier,
            _service: service,
            _event: event,
        })
    }

    /// A subscriber on `M`'s topic with the default queue
    /// ([`settings::DEFAULT_SUBSCRIBER_BUFFER`]).
    pub fn subscriber<M: Message>(&self) -> Result<Subscriber<M>, LinkError> {
        self.subscriber_with_buffer(settings::DEFAULT_SUBSCRIBER_BUFFER)
    }

    /// A subscriber keeping up to `buffer` unread messages (clamped to
    /// `1..=SUBSCRIBER_MAX_BUFFER_SIZE`); older ones are overwritten.
    pub fn subscriber_with_buffer<M: Message>(
        &self,
        buffer: usize,
    ) -> Result<Subscriber<M>, LinkError> {
        let service = self.open_pubsub::<M>()?;
        let event = self.open_event(M::TOPIC)?;
        let port_err = |port: &'static str, detail: String| LinkError::Port {
            service: M::TOPIC.service_name(&self.instance),
            port,
            detail,
        };
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, settings::SUBSCRIBER_MAX_BUFFER_SIZE))
            .create()
            .map_err(|e| port_err("subscriber", e.to_string()))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(|e| port_err("listener", e.to_string()))?;
        // Connect to existing publishers now, so nothing sent from here on is
        // missed (iceoryx2 otherwise connects lazily on the first receive).
        subscriber
            .update_connections()
            .map_err(|e| port_err("subscriber", e.to_string()))?;
        Ok(Subscriber {
            subscriber,
            listener,
            _service: service,
            _event: event,
        })
    }
}

/// Sends `M` on its topic and wakes the subscribers.
pub struct Publisher<M: Message> {
    // Ports first: fields drop in declaration order, ports before services.
    publisher: IoxPublisher<Ipc, M, ()>,
    notifier: Notifier<Ipc>,
    _service: PubSubFactory<Ipc, M, ()>,
    _event: EventFactory<Ipc>,
}

impl<M: Message> fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Publisher")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Publisher<M> {
    /// Copy `msg` into shared memory, set its `stamp_ns` to `now_ns()` just
    /// before sending, send, then notify the topic's event service. Returns
    /// the stamp. Adds no allocation of its own (iceoryx2 0.10 allocates one
    /// small `Arc` per loaned sample internally).
    ///
    /// A `Notify` error means the message *was* sent but subscribers blocked
    /// in `wait` may only see it at their timeout.
    pub fn publish(&self, msg: &M) -> Result<u64, LinkError> {
        self.loan()?.publish(msg)
    }

    /// Take a shared-memory slot now and fill and send it later: a control
    /// loop loans in its preparation phase, so its feedback phase (state in
    /// → input out) does not pay for the allocation (≈ 8 µs measured
    /// after a 100 ms sleep, with cold caches). Dropping the loan returns
    /// the slot unsent.
    pub fn loan(&self) -> Result<Loan<'_, M>, LinkError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|source| LinkError::Loan {
                topic: M::TOPIC,
                source,
            })?;
        Ok(Loan {
            sample,
            notifier: &self.notifier,
        })
    }

    /// Connect to subscribers that appeared since the last publish and
    /// deliver the history (the newest message) to them. `publish` does this
    /// itself; call it from a publisher that stays quiet for long.
    pub fn update_connections(&self) -> Result<(), LinkError> {
        self.publisher
            .update_connections()
            .map_err(|e| LinkError::Send {
                topic: M::TOPIC,
                source: SendError::ConnectionError(e),
            })
    }
}

/// A loaned, not yet written message slot of a [`Publisher`] (see
/// [`Publisher::loan`]).
pub struct Loan<'p, M: Message> {
    sample: SampleMutUninit<Ipc, core::mem::MaybeUninit<M>, ()>,
    notifier: &'p Notifier<Ipc>,
}

impl<M: Message> fmt::Debug for Loan<'_, M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Loan")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Loan<'_, M> {
    /// Copy `msg` into the slot, set its `stamp_ns` to `now_ns()` just
    /// before sending, send, then notify the topic's event service. Returns
    /// the stamp.
    pub fn publish(self, msg: &M) -> Result<u64, LinkError> {
        let topic = M::TOPIC;
        let mut sample = self.sample.write_payload(*msg);
        let stamp = now_ns();
        sample.payload_mut().set_stamp_ns(stamp);
        sample
            .send()
            .map_err(|source| LinkError::Send { topic, source })?;
        self.notifier
            .notify()
            .map_err(|source| LinkError::Notify { topic, source })?;
        Ok(stamp)
    }
}

/// Receives `M` from its topic; can sleep until a message arrives.
///
/// Implements iceoryx2's `SynchronousMultiplexing` through its event
/// listener, so several subscribers can be attached to one `WaitSet`
/// (`waitset.attach_notification(&sub)`); after the WaitSet wakes, call
/// [`Subscriber::latest`] and [`Subscriber::clear_wakeups`].
pub struct Subscriber<M: Message> {
    subscriber: IoxSubscriber<Ipc, M, ()>,
    listener: Listener<Ipc>,
    _service: PubSubFactory<Ipc, M, ()>,
    _event: EventFactory<Ipc>,
}

impl<M: Message> fmt::Debug for Subscriber<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Subscriber")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Subscriber<M> {
    /// The oldest unread message, if any (FIFO; for recorders that want
    /// every message). Does not allocate.
    pub fn next(&self) -> Result<Option<M>, LinkError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|source| LinkError::Receive {
                topic: M::TOPIC,
                source,
            })?;
        Ok(sample.map(|s| *s.payload()))
    }

    /// Drain the queue and return the newest message (`None` if nothing new
    /// arrived since the last call). Does not allocate.
    pub fn latest(&self) -> Result<Option<M>, LinkError> {
        let mut newest = None;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => newest = Some(sample),
                Ok(None) => break,
                Err(source) => {
                    return Err(LinkError::Receive {
                        topic: M::TOPIC,
                        source,
                    });
                }
            }
        }
        Ok(newest.map(|s| *s.payload()))
    }

    /// The newest message, waiting up to `timeout` for one to arrive if none
    /// is queued; `Ok(None)` when the timeout passes. Sleeps on the paired
    /// event listener (no polling); a wake-up without a new message goes back
    /// to sleep for the remaining time. `Duration::MAX` waits forever. Does
    /// not allocate.
    pub fn wait(&self, timeout: Duration) -> Result<Option<M>, LinkError> {
        self.wait_for(timeout, Self::latest)
    }

    /// Like [`Subscriber::wait`] but returns the oldest unread message.
    pub fn wait_next(&self, timeout: Duration) -> Result<Option<M>, LinkError> {
        self.wait_for(timeout, Self::next)
    }

    fn wait_for(
        &self,
        timeout: Duration,
        take: impl Fn(&Self) -> Result<Option<M>, LinkError>,
    ) -> Result<Option<M>, LinkError> {
        // Far enough for "forever" (a loop iteration re-arms it).
        const FOREVER_NS: u64 = 3600 * 1_000_000_000;
        let timeout_ns = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        let deadline_ns = now_ns().saturating_add(timeout_ns);
        loop {
            let until = if timeout == Duration::MAX {
                now_ns().saturating_add(FOREVER_NS)
            } else {
                deadline_ns
            };
            match self.wait_until(until, u64::MAX, &take)? {
                Some(m) => return Ok(Some(m)),
                None if timeout != Duration::MAX => return Ok(None),
                None => {}
            }
        }
    }

    /// The newest message, waiting until it arrives or until `deadline_ns`
    /// (CLOCK_MONOTONIC) passes: asleep until `spin_from_ns`, busy-polling
    /// from then on (`u64::MAX`: asleep throughout, `0`: busy-polling
    /// throughout). `Ok(None)` at the deadline; SIGINT/SIGTERM give
    /// `Interrupted`. Does not allocate.
    ///
    /// It sleeps in `ppoll` on the listener's descriptor (an hrtimer, ns
    /// resolution), not in iceoryx2 0.10's `Listener::timed_wait`: that
    /// sleeps in a socket receive whose timeout (`SO_RCVTIMEO`) the kernel
    /// rounds up to whole jiffies (a 1 ms wait lasted ≈ 8 ms with
    /// `CONFIG_HZ=250`) and reads a timeout under 1 µs as "forever".
    pub fn latest_until(
        &self,
        deadline_ns: u64,
        spin_from_ns: u64,
    ) -> Result<Option<M>, LinkError> {
        self.wait_until(deadline_ns, spin_from_ns, &Self::latest)
    }

    fn wait_until(
        &self,
        deadline_ns: u64,
        spin_from_ns: u64,
        take: &impl Fn(&Self) -> Result<Option<M>, LinkError>,
    ) -> Result<Option<M>, LinkError> {
        let topic = M::TOPIC;
        // SAFETY: the descriptor stays owned by the listener, which
        // outlives this call; it is only polled here.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let sleep_until = spin_from_ns.min(deadline_ns);
        loop {
            if let Some(m) = take(self)? {
                return Ok(Some(m));
            }
            let now = now_ns();
            if now >= deadline_ns {
                return Ok(None);
            }
            if now >= sleep_until {
                // Busy-poll: no wake-up latency and no timer jitter.
                std::hint::spin_loop();
                continue;
            }
            let left = sleep_until - now;
            let timeout = libc::timespec {
                tv_sec: (left / 1_000_000_000) as libc::time_t,
                tv_nsec: (left % 1_000_000_000) as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, a valid timespec, no signal mask
            // change.
            let rc = unsafe { libc::ppoll(&mut pfd, 1, &timeout, std::ptr::null()) };
            if rc > 0 {
                // Consume the notifications, then look for the sample again
                // (it was sent before the notification, so it is visible).
                self.clear_wakeups()?;
            } else if rc < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() != std::io::ErrorKind::Interrupted {
                    return Err(LinkError::Poll { topic, source: e });
                }
                // Only SIGINT/SIGTERM end a wait; any other signal that
                // interrupted the sleep (e.g. a child exiting) is retried.
                if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
                    return Err(LinkError::Interrupted { topic });
                }
            }
        }
    }

    /// Whether unread messages are queued.
    pub fn has_pending(&self) -> Result<bool, LinkError> {
        self.subscriber
            .has_samples()
            .map_err(|e| LinkError::Receive {
                topic: M::TOPIC,
                source: ReceiveError::ConnectionFailure(e),
            })
    }

    /// Consume pending wake-up notifications without blocking (after a
    /// `WaitSet` woke on this subscriber); returns how many there were.
    pub fn clear_wakeups(&self) -> Result<u64, LinkError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|source| LinkError::Wait {
                topic: M::TOPIC,
                source,
            })
    }

    /// The event listener this subscriber sleeps on.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

impl<M: Message> FileDescriptorBased for Subscriber<M> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<M: Message> SynchronousMultiplexing for Subscriber<M> {}

// ---------------------------------------------------------------------------
// Dead nodes
// ---------------------------------------------------------------------------

/// Which nodes [`list_nodes`] and [`cleanup_dead_nodes`] look at.
#[derive(Debug, Clone, Copy)]
pub enum NodeFilter<'a> {
    /// Every iceoryx2 node of this user, Sprout or not.
    All,
    /// Nodes named `sprout-…`.
    Sprout,
    /// Nodes named `sprout-<role>-<instance>` of this instance.
    Instance(&'a Instance),
}

impl NodeFilter<'_> {
    fn matches(&self, name: Option<&str>) -> bool {
        match self {
            NodeFilter::All => true,
            NodeFilter::Sprout => name.is_some_and(|n| n.starts_with(msg::NODE_PREFIX)),
            NodeFilter::Instance(i) => name
                .and_then(msg::parse_node_name)
                .is_some_and(|(_, inst)| inst == i.as_str()),
        }
    }
}

/// What iceoryx2 knows about a node's process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    Alive,
    /// The process died without cleaning up; [`cleanup_dead_nodes`] removes
    /// its resources.
    Dead,
    /// Not readable by this user.
    Inaccessible,
    /// Missing or inconsistent node files.
    Undefined,
}

/// One node as seen by [`list_nodes`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// iceoryx2's unique node id.
    pub id: String,
    /// Node name (`None` when the details cannot be read).
    pub name: Option<String>,
    /// Process id of the owner.
    pub pid: Option<i32>,
    pub liveness: Liveness,
}

/// Result of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes matching the filter that were found.
    pub dead: usize,
    /// Names (or ids) of the nodes whose resources were removed (by this
    /// call, or concurrently by another process).
    pub cleaned: Vec<String>,
    /// Nodes that could not be cleaned, with the reason.
    pub failed: Vec<(String, String)>,
}

fn node_label(id: &str, name: Option<&str>) -> String {
    match name {
        Some(n) if !n.is_empty() => n.to_string(),
        _ => format!("node {id}"),
    }
}

/// The iceoryx2 nodes of this user (global config) matching `filter`.
pub fn list_nodes(filter: NodeFilter<'_>) -> Result<Vec<NodeInfo>, LinkError> {
    quiet_iceoryx2_logs();
    let mut out = Vec::new();
    Node::<Ipc>::list(Config::global_config(), |state| {
        let (liveness, details) = match &state {
            NodeState::Alive(v) => (Liveness::Alive, v.details().as_ref()),
            NodeState::Dead(v) => (Liveness::Dead, v.details().as_ref()),
            NodeState::Inaccessible(_) => (Liveness::Inaccessible, None),
            NodeState::Undefined(_) => (Liveness::Undefined, None),
        };
        let name = details.map(|d| d.name().as_str().to_string());
        if filter.matches(name.as_deref()) {
            out.push(NodeInfo {
                id: state.node_id().to_string(),
                name,
                pid: details.map(|d| d.process_id().value()),
                liveness,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(LinkError::ListNodes)?;
    Ok(out)
}

/// Remove the stale resources (node files, port slots in services, shared
/// memory) of dead nodes matching `filter`, using iceoryx2's dead-node API
/// (`Node::list` + `DeadNodeView::blocking_remove_stale_resources`). Waits up
/// to `timeout` per node when another process is cleaning the same node.
///
/// Safe while other processes run: only nodes whose process is gone are
/// touched. iceoryx2 also does this by itself when a node is created or a
/// service opened, so a node may already be gone (it then counts as
/// cleaned).
pub fn cleanup_dead_nodes(
    filter: NodeFilter<'_>,
    timeout: Duration,
) -> Result<CleanupReport, LinkError> {
    quiet_iceoryx2_logs();
    let mut dead = Vec::new();
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string());
            if filter.matches(name.as_deref()) {
                let label = node_label(&view.id().to_string(), name.as_deref());
                dead.push((label, view));
            }
        }
        CallbackProgression::Continue
    })
    .map_err(LinkError::ListNodes)?;

    let mut report = CleanupReport {
        dead: dead.len(),
        ..CleanupReport::default()
    };
    for (label, view) in dead {
        match view.blocking_remove_stale_resources(timeout) {
            Ok(()) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                report.cleaned.push(label)
            }
            Err(e) => report.failed.push((label, e.to_string())),
        }
    }
    Ok(report)
}
