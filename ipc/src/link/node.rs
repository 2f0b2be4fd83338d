//! [`Link`]: one process's iceoryx2 node and the ports it opens.

use core::fmt;
use std::time::Duration;

use iceoryx2::node::{NodeCreationFailure, NodeWaitFailure};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::msg::{self, Instance, Message, Topic};

use super::*;

/// iceoryx2 logs warnings (e.g. "no config file loaded") at Info by default;
/// keep errors only unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_iceoryx2_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    });
}

/// Environment variable naming the iceoryx2 *domain* a process lives in.
/// Unset or empty: iceoryx2's own configuration (its global config). Set to `NAME`: the same configuration with the file prefix
/// `iox2_NAME_` instead of `iox2_`, so every service, node and shared-memory
/// file of the process is separate from those of other domains — two
/// domains on one host behave like two machines (a gateway pair joins them,
/// `docs/gateway.md`). Every process of one domain must see the same value.
pub const DOMAIN_ENV: &str = "SPROUT_IOX2_DOMAIN";

/// The domain named by [`DOMAIN_ENV`] (`None` when unset or empty).
pub fn domain() -> Result<Option<String>, LinkError> {
    match std::env::var(DOMAIN_ENV) {
        Ok(d) if !d.is_empty() => {
            msg::validate_domain(&d)?;
            Ok(Some(d))
        }
        _ => Ok(None),
    }
}

/// The iceoryx2 configuration of this process's domain (see
/// [`DOMAIN_ENV`]): every node, service and node listing of the link uses
/// it. Read once per process.
pub fn iceoryx2_config() -> Result<&'static Config, LinkError> {
    static CONFIG: std::sync::OnceLock<Result<Config, msg::NameError>> = std::sync::OnceLock::new();
    let config = CONFIG.get_or_init(|| {
        let base = Config::global_config();
        let Some(domain) = domain().map_err(|e| match e {
            LinkError::Name(n) => n,
            _ => unreachable!("domain() fails only on the name"),
        })?
        else {
            return Ok(base.clone());
        };
        let mut config = base.clone();
        let prefix = format!("iox2_{domain}_");
        // A validated domain (ASCII letters, digits, '-', '_', ≤ 32 bytes)
        // always makes a valid file name.
        config.global.prefix = FileName::new(prefix.as_bytes()).expect("valid file-name prefix");
        Ok(config)
    });
    config.as_ref().map_err(|e| LinkError::Name(e.clone()))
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
            .config(iceoryx2_config()?)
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

    /// The instance this process serves.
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
                found: describe_existing_type(&service, self.node.config()),
                version: msg::WIRE_VERSION,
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

    /// A port of `M`'s topic that could not be created.
    fn port_error<M: Message>(&self, port: &'static str, detail: String) -> LinkError {
        LinkError::Port {
            service: M::TOPIC.service_name(&self.instance),
            port,
            detail,
        }
    }

    /// A publisher on `M`'s topic (plus the notifier that wakes subscribers).
    pub fn publisher<M: Message>(&self) -> Result<Publisher<M>, LinkError> {
        let service = self.open_pubsub::<M>()?;
        let event = self.open_event(M::TOPIC)?;
        let port_err = |port, detail| self.port_error::<M>(port, detail);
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

    /// A [`Tap`] on `M`'s topic keeping up to `buffer` unread messages
    /// (clamped like [`Link::subscriber_with_buffer`]): for readers that
    /// poll and never wait.
    pub fn tap<M: Message>(&self, buffer: usize) -> Result<Tap<M>, LinkError> {
        let service = self.open_pubsub::<M>()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, settings::SUBSCRIBER_MAX_BUFFER_SIZE))
            .create()
            .map_err(|e| self.port_error::<M>("subscriber", e.to_string()))?;
        subscriber
            .update_connections()
            .map_err(|e| self.port_error::<M>("subscriber", e.to_string()))?;
        Ok(Tap {
            subscriber,
            _service: service,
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
        let port_err = |port, detail| self.port_error::<M>(port, detail);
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
