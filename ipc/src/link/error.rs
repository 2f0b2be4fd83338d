//! What can go wrong in the link, with hints that name the fix.

use std::thread;

use iceoryx2::node::{NodeCreationFailure, NodeListFailure};
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::notifier::NotifierNotifyError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

use crate::msg::{NameError, Topic};

use super::*;

/// Everything that can go wrong in the link.
///
/// Errors of the hot path (`publish`, `latest`, `wait`) carry only the
/// [`Topic`], so building them does not allocate. Each variant's message
/// says what its fields are.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // the fields: see each variant's message
pub enum LinkError {
    /// An instance, role or domain name that would not make a valid
    /// service or node name.
    #[error(transparent)]
    Name(#[from] NameError),

    /// iceoryx2 refused to create this process's node.
    #[error("cannot create iceoryx2 node {node:?}: {source}")]
    Node {
        node: String,
        source: NodeCreationFailure,
    },

    /// A peer created the service with a different message type (name, size
    /// or alignment), e.g. an older build. `found` describes the existing
    /// service's type and, for a Sprout type, its wire version.
    #[error(
        "message layout mismatch on {service}: this build speaks wire v{version} \
         ({type_name}, size {size}, align {align}), the existing service holds {found} \
         (a peer built from other sources, or a stale service of a dead process: \
         run cleanup_dead_nodes, then retry)"
    )]
    LayoutMismatch {
        service: String,
        type_name: &'static str,
        size: usize,
        align: usize,
        version: u32,
        found: String,
    },

    /// A topic's pub/sub service could not be opened or created; `hint`
    /// names the likely fix.
    #[error("cannot open or create pub/sub service {service}: {source}{hint}")]
    PubSubService {
        service: String,
        source: PublishSubscribeOpenOrCreateError,
        hint: &'static str,
    },

    /// A topic's event service could not be opened or created.
    #[error("cannot open or create event service {service}: {source}{hint}")]
    EventService {
        service: String,
        source: EventOpenOrCreateError,
        hint: &'static str,
    },

    /// A publisher, subscriber, notifier or listener could not be created
    /// (e.g. the service's port limit is reached).
    #[error("cannot create the {port} port on {service}: {detail}")]
    Port {
        service: String,
        port: &'static str,
        detail: String,
    },

    /// No shared-memory slot to publish into.
    #[error("cannot loan a sample on topic {topic}: {source}")]
    Loan { topic: Topic, source: LoanError },

    /// The message was not sent.
    #[error("cannot send on topic {topic}: {source}")]
    Send { topic: Topic, source: SendError },

    /// The message was sent; readers asleep in a wait may see it only at
    /// their timeout.
    #[error("sent on topic {topic}, but the wake-up notification failed: {source}")]
    Notify {
        topic: Topic,
        source: NotifierNotifyError,
    },

    /// Reading the queue failed.
    #[error("cannot receive on topic {topic}: {source}")]
    Receive { topic: Topic, source: ReceiveError },

    /// Consuming the wake-up notifications failed.
    #[error("waiting on topic {topic} failed: {source}")]
    Wait {
        topic: Topic,
        source: ListenerWaitError,
    },

    /// A signal (SIGINT, SIGTERM, …) interrupted a wait; check
    /// [`Link::termination_requested`].
    #[error("interrupted by a signal while waiting on topic {topic}")]
    Interrupted { topic: Topic },

    /// The sleep on the listener's descriptor failed.
    #[error("waiting on topic {topic}: {source}")]
    Poll {
        topic: Topic,
        source: std::io::Error,
    },

    /// The node listing (dead-node cleanup, peer watch) failed.
    #[error("cannot list iceoryx2 nodes: {0}")]
    ListNodes(NodeListFailure),
}

pub(super) fn pubsub_hint(e: &PublishSubscribeOpenOrCreateError) -> &'static str {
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

pub(super) fn pubsub_transient(e: &PublishSubscribeOpenOrCreateError) -> bool {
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

pub(super) fn event_hint(e: &EventOpenOrCreateError) -> &'static str {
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

pub(super) fn event_transient(e: &EventOpenOrCreateError) -> bool {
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
pub(super) fn with_retries<T, E>(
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

/// What the existing pub/sub service `service` carries, for
/// [`LinkError::LayoutMismatch`]: e.g. `sprout::PlantState (size 120, align
/// 8) of wire v1`.
pub(super) fn describe_existing_type(
    service: &ServiceName,
    config: &iceoryx2::config::Config,
) -> String {
    match ipc::Service::details(service, config, MessagingPattern::PublishSubscribe) {
        Ok(Some(details)) => {
            let payload = &details
                .static_details
                .publish_subscribe()
                .message_type_details()
                .payload;
            let name = payload.type_name().to_string();
            let version = match crate::msg::wire_version(&name) {
                Some(v) => format!(" of wire v{v}"),
                None => " (not a Sprout message)".to_string(),
            };
            format!(
                "{name} (size {}, align {}){version}",
                payload.size(),
                payload.alignment()
            )
        }
        _ => "a different type".to_string(),
    }
}

pub(super) fn service_name(name: &str) -> Result<ServiceName, LinkError> {
    ServiceName::new(name).map_err(|e| LinkError::Port {
        service: name.to_string(),
        port: "service name",
        detail: e.to_string(),
    })
}
