//! Typed publishers and subscribers. Each topic is an iceoryx2 publish-subscribe service plus an
//! event service of the same name: a publisher sends, then notifies; a subscriber sleeps on the
//! event (directly or through a WaitSet) and drains its queue. Nothing sleeps or spins.

use std::cell::{Cell, RefCell};
use std::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher as IoxPublisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use ms3l_schemas::{Header, ImageHeader};

use crate::IpcError;
use crate::clock::monotonic_ns;
use crate::config::IpcConfig;
use crate::image::{CacheLine, ImagePublisher, ImageSubscriber, cache_lines};
use crate::port::{SeqGaps, Svc, drain_listener, port_err, wait_on};
use crate::topics::{Delivery, Message, TopicSpec};

/// Attempts to open a service while another process may be creating or cleaning it up
/// (iceoryx2 pitfall: `ServiceInCorruptedState` / `IsMarkedForDestruction` are transient).
const OPEN_ATTEMPTS: u32 = 20;

/// One ms3l node: an iceoryx2 node in this process's domain (prefix).
pub struct Ipc {
    node: Node<Svc>,
    config: IpcConfig,
}

/// What dead-node cleanup found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Nodes whose process is gone.
    pub dead: u64,
    /// Of those, nodes whose resources were removed.
    pub cleaned: u64,
    /// Of those, nodes that could not be cleaned (permissions, or another process is at it).
    pub failed: u64,
}

impl Ipc {
    /// A node named `name` in the domain given by `MS3L_IPC_PREFIX`.
    pub fn new(name: &str) -> Result<Self, IpcError> {
        Self::with_config(name, IpcConfig::from_env()?)
    }

    /// A node named `name` in the domain of `config` (tests and tools pick their own domain).
    pub fn with_config(name: &str, config: IpcConfig) -> Result<Self, IpcError> {
        let iox_config = config.iceoryx2()?;
        let node_err = |op, e| IpcError::Node { name: name.into(), op, source: e };
        let node_name = NodeName::new(name).map_err(|e| node_err("name", Box::new(e)))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&iox_config)
            // The process owns SIGINT/SIGTERM (launcher, ctrl-c handler); iceoryx2 must not.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| node_err("create", Box::new(e)))?;
        Ok(Self { node, config })
    }

    /// The domain this node lives in.
    pub fn config(&self) -> &IpcConfig {
        &self.config
    }

    /// The iceoryx2 node, for what this crate does not wrap.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// A publisher on `M`'s topic.
    pub fn publisher<M: Message>(&self) -> Result<Publisher<M>, IpcError> {
        self.publisher_on(M::TOPIC)
    }

    /// A publisher of `M` on another service (same QoS rules).
    pub fn publisher_on<M: Message>(&self, spec: TopicSpec) -> Result<Publisher<M>, IpcError> {
        let service = self.pubsub::<M>(&spec)?;
        let inner = self.create_publisher(&spec, || {
            service.publisher_builder().max_loaned_samples(spec.max_loaned).create()
        })?;
        let notifier = self.notifier(&spec)?;
        Ok(Publisher { inner, notifier, spec, seq: Cell::new(0) })
    }

    /// A subscriber on `M`'s topic.
    pub fn subscriber<M: Message>(&self, delivery: Delivery) -> Result<Subscriber<M>, IpcError> {
        self.subscriber_on(M::TOPIC, delivery)
    }

    /// A subscriber of `M` on another service (same QoS rules).
    pub fn subscriber_on<M: Message>(
        &self,
        spec: TopicSpec,
        delivery: Delivery,
    ) -> Result<Subscriber<M>, IpcError> {
        let service = self.pubsub::<M>(&spec)?;
        let inner = service
            .subscriber_builder()
            .buffer_size(buffer_size(&spec, delivery)?)
            .create()
            .map_err(|e| port_err(&spec, "create subscriber", e))?;
        let listener = self.listener(&spec)?;
        Ok(Subscriber { inner, listener, spec, delivery, gaps: RefCell::default() })
    }

    /// An image publisher whose frames can be up to `max_bytes` (chosen at run time from the
    /// camera mode).
    pub fn image_publisher(
        &self,
        spec: TopicSpec,
        max_bytes: usize,
    ) -> Result<ImagePublisher, IpcError> {
        let service = self.image_pubsub(&spec)?;
        let inner = self.create_publisher(&spec, || {
            service
                .publisher_builder()
                .initial_max_slice_len(cache_lines(max_bytes))
                // Static: a re-allocating publisher can lose a sample when it exits right after
                // growing (iceoryx2 FAQ); frames have a known maximum anyway.
                .allocation_strategy(AllocationStrategy::Static)
                .max_loaned_samples(spec.max_loaned)
                .create()
        })?;
        let notifier = self.notifier(&spec)?;
        Ok(ImagePublisher { inner, notifier, spec, seq: Cell::new(0), max_bytes })
    }

    /// An image subscriber on the image topic `spec`.
    pub fn image_subscriber(
        &self,
        spec: TopicSpec,
        delivery: Delivery,
    ) -> Result<ImageSubscriber, IpcError> {
        let service = self.image_pubsub(&spec)?;
        let inner = service
            .subscriber_builder()
            .buffer_size(buffer_size(&spec, delivery)?)
            .create()
            .map_err(|e| port_err(&spec, "create subscriber", e))?;
        let listener = self.listener(&spec)?;
        Ok(ImageSubscriber { inner, listener, spec, delivery, gaps: RefCell::default() })
    }

    /// A WaitSet for multiplexing several subscribers (attach `subscriber.listener()`).
    pub fn waitset(&self) -> Result<WaitSet<Svc>, IpcError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| IpcError::waitset("create", e))
    }

    /// Removes the resources of every dead node in this domain: samples a killed process held go
    /// back to their publishers, its ports leave the services. The launcher calls this whenever a
    /// child exits.
    pub fn cleanup_dead_nodes(&self) -> Result<CleanupReport, IpcError> {
        let mut report = CleanupReport::default();
        let mut dead = Vec::new();
        Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| self.node_err("list nodes", e))?;
        for view in dead {
            report.dead += 1;
            let id = *view.id();
            match view.blocking_remove_stale_resources(Duration::from_millis(100)) {
                Ok(_) => report.cleaned += 1,
                Err(e) => {
                    report.failed += 1;
                    tracing::warn!(node = ?id, "dead node not cleaned: {e:?}");
                }
            }
        }
        if report.dead > 0 {
            tracing::info!(dead = report.dead, cleaned = report.cleaned, "dead-node cleanup");
        }
        Ok(report)
    }

    /// Names of the live nodes in this domain.
    pub fn live_nodes(&self) -> Result<Vec<String>, IpcError> {
        let mut names = Vec::new();
        Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().to_string())
                    .unwrap_or_else(|| "<unnamed>".into());
                names.push(name);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| self.node_err("list nodes", e))?;
        Ok(names)
    }

    fn node_err(
        &self,
        op: &'static str,
        e: impl std::error::Error + Send + Sync + 'static,
    ) -> IpcError {
        IpcError::Node { name: self.node.name().to_string(), op, source: Box::new(e) }
    }

    fn create_publisher<P>(
        &self,
        spec: &TopicSpec,
        create: impl Fn() -> Result<P, PublisherCreateError>,
    ) -> Result<P, IpcError> {
        match create() {
            Ok(p) => Ok(p),
            // A crashed predecessor may still hold the only publisher slot: reclaim and retry once.
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                self.cleanup_dead_nodes()?;
                create().map_err(|e| port_err(spec, "create publisher", e))
            }
            Err(e) => Err(port_err(spec, "create publisher", e)),
        }
    }

    fn pubsub<M: Message>(
        &self,
        spec: &TopicSpec,
    ) -> Result<PubSubFactory<Svc, M, Header>, IpcError> {
        let name = service_name(spec)?;
        retry_open(spec, || {
            self.node
                .service_builder(&name)
                .publish_subscribe::<M>()
                .user_header::<Header>()
                .max_publishers(spec.max_publishers)
                .max_subscribers(spec.max_subscribers)
                .subscriber_max_buffer_size(spec.max_buffer)
                .subscriber_max_borrowed_samples(spec.max_borrowed)
                .history_size(spec.history)
                .enable_safe_overflow(true)
                .open_or_create()
        })
    }

    fn image_pubsub(
        &self,
        spec: &TopicSpec,
    ) -> Result<PubSubFactory<Svc, [CacheLine], ImageHeader>, IpcError> {
        let name = service_name(spec)?;
        retry_open(spec, || {
            self.node
                .service_builder(&name)
                .publish_subscribe::<[CacheLine]>()
                .user_header::<ImageHeader>()
                .max_publishers(spec.max_publishers)
                .max_subscribers(spec.max_subscribers)
                .subscriber_max_buffer_size(spec.max_buffer)
                .subscriber_max_borrowed_samples(spec.max_borrowed)
                .history_size(spec.history)
                .enable_safe_overflow(true)
                .open_or_create()
        })
    }

    fn event(
        &self,
        spec: &TopicSpec,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
        let name = service_name(spec)?;
        retry_open(spec, || {
            self.node
                .service_builder(&name)
                .event()
                // Room for restarts that overlap with cleanup of the dead predecessor.
                .max_notifiers(spec.max_publishers + 2)
                .max_listeners(spec.max_subscribers + 2)
                .open_or_create()
        })
    }

    fn notifier(&self, spec: &TopicSpec) -> Result<Notifier<Svc>, IpcError> {
        self.event(spec)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(spec, "create notifier", e))
    }

    fn listener(&self, spec: &TopicSpec) -> Result<Listener<Svc>, IpcError> {
        self.event(spec)?
            .listener_builder()
            .create()
            .map_err(|e| port_err(spec, "create listener", e))
    }
}

fn service_name(spec: &TopicSpec) -> Result<ServiceName, IpcError> {
    ServiceName::new(spec.name).map_err(|e| port_err(spec, "service name", e))
}

/// Failures to open or create a service that heal by themselves: another process is creating
/// or removing the same service right now (iceoryx2 pitfall). Incompatible QoS or types never heal.
trait OpenRace {
    fn is_transient(&self) -> bool;
}

impl OpenRace for PublishSubscribeOpenOrCreateError {
    fn is_transient(&self) -> bool {
        use PublishSubscribeCreateError as C;
        use PublishSubscribeOpenError as O;
        match self {
            Self::PublishSubscribeOpenError(e) => matches!(
                e,
                O::DoesNotExist
                    | O::ServiceInCorruptedState
                    | O::HangsInCreation
                    | O::IsMarkedForDestruction
            ),
            Self::PublishSubscribeCreateError(e) => matches!(
                e,
                C::ServiceInCorruptedState
                    | C::HangsInCreation
                    | C::IsBeingCreatedByAnotherInstance
            ),
            Self::SystemInFlux => true,
        }
    }
}

impl OpenRace for EventOpenOrCreateError {
    fn is_transient(&self) -> bool {
        use EventCreateError as C;
        use EventOpenError as O;
        match self {
            Self::EventOpenError(e) => matches!(
                e,
                O::DoesNotExist
                    | O::ServiceInCorruptedState
                    | O::HangsInCreation
                    | O::IsMarkedForDestruction
            ),
            Self::EventCreateError(e) => {
                matches!(e, C::ServiceInCorruptedState | C::IsBeingCreatedByAnotherInstance)
            }
            Self::SystemInFlux => true,
        }
    }
}

/// Runs `open` until it succeeds, fails for good, or [`OPEN_ATTEMPTS`] transient failures passed.
fn retry_open<T, E: OpenRace + std::error::Error + Send + Sync + 'static>(
    spec: &TopicSpec,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T, IpcError> {
    let mut attempt = 0;
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) => {
                attempt += 1;
                if !e.is_transient() || attempt >= OPEN_ATTEMPTS {
                    return Err(port_err(spec, "open service", e));
                }
                std::thread::sleep(Duration::from_millis(5 * attempt as u64));
            }
        }
    }
}

fn buffer_size(spec: &TopicSpec, delivery: Delivery) -> Result<usize, IpcError> {
    match delivery {
        Delivery::LatestWins => Ok(1),
        Delivery::Buffered(n) if n >= 1 && n <= spec.max_buffer => Ok(n),
        Delivery::Buffered(n) => Err(IpcError::Refused {
            topic: spec.name.into(),
            op: "create subscriber",
            reason: format!("buffer {n} outside 1..={}", spec.max_buffer),
        }),
    }
}

/// Typed publisher of a fixed-size message.
pub struct Publisher<M: Message> {
    inner: IoxPublisher<Svc, M, Header>,
    notifier: Notifier<Svc>,
    spec: TopicSpec,
    seq: Cell<u64>,
}

impl<M: Message> Publisher<M> {
    /// Sends `msg` with `header` (its `seq` is assigned here) and wakes the subscribers. Returns
    /// the header as sent.
    pub fn publish(&self, mut header: Header, msg: &M) -> Result<Header, IpcError> {
        header.seq = self.seq.get();
        let mut sample = self.inner.loan_uninit().map_err(|e| port_err(&self.spec, "loan", e))?;
        *sample.user_header_mut() = header;
        sample.write_payload(*msg).send().map_err(|e| port_err(&self.spec, "send", e))?;
        self.seq.set(header.seq + 1);
        self.notifier.notify().map_err(|e| port_err(&self.spec, "notify", e))?;
        Ok(header)
    }

    /// Publishes with a header stamped now (for data born at the moment of publishing).
    pub fn publish_now(&self, msg: &M) -> Result<Header, IpcError> {
        self.publish(Header { stamp_ns: monotonic_ns(), ..Header::default() }, msg)
    }

    /// Connects to subscribers that appeared since the last send, delivers the topic's history to
    /// them and wakes them (see `ImagePublisher::update_connections`).
    pub fn update_connections(&self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.inner
            .update_connections()
            .map_err(|e| port_err(&self.spec, "update connections", e))?;
        self.notifier.notify().map(|_| ()).map_err(|e| port_err(&self.spec, "notify", e))
    }

    /// The topic this port is on.
    pub fn topic(&self) -> &TopicSpec {
        &self.spec
    }
}

/// Typed subscriber of a fixed-size message. Messages are small, so they are copied out.
pub struct Subscriber<M: Message> {
    inner: IoxSubscriber<Svc, M, Header>,
    listener: Listener<Svc>,
    spec: TopicSpec,
    delivery: Delivery,
    // Interior mutability so a subscriber can be drained while a WaitSet guard borrows its listener.
    gaps: RefCell<SeqGaps>,
}

impl<M: Message> Subscriber<M> {
    /// The next sample (`Buffered`) or the newest one (`LatestWins`), without waiting.
    pub fn receive(&self) -> Result<Option<(Header, M)>, IpcError> {
        let mut newest = None;
        while let Some(sample) =
            self.inner.receive().map_err(|e| port_err(&self.spec, "receive", e))?
        {
            self.gaps
                .borrow_mut()
                .observe(sample.header().publisher_id(), sample.user_header().seq);
            newest = Some((*sample.user_header(), *sample.payload()));
            if self.delivery != Delivery::LatestWins {
                break;
            }
        }
        Ok(newest)
    }

    /// Waits up to `timeout` for a sample, sleeping on the topic's event.
    pub fn wait(&self, timeout: Duration) -> Result<Option<(Header, M)>, IpcError> {
        wait_on(&self.listener, &self.spec, timeout, || self.receive())
    }

    /// Clears pending wake-ups; call from a WaitSet callback before draining with `receive`.
    pub fn drain_events(&self) -> Result<(), IpcError> {
        drain_listener(&self.listener, &self.spec)
    }

    /// The event port to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// The file descriptor that becomes readable when a sample is published, for a `poll(2)` that
    /// also waits on other descriptors (a serial port). Valid while the subscriber lives; call
    /// `drain_events` after it fires.
    pub fn wake_fd(&self) -> std::os::fd::RawFd {
        use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
        // SAFETY: the descriptor is only read by poll(2); the listener owns and closes it.
        unsafe { self.listener.file_descriptor().native_handle() }
    }

    /// Samples published while this subscriber was connected that it never received.
    pub fn dropped(&self) -> u64 {
        self.gaps.borrow().dropped
    }

    /// The topic this port is on.
    pub fn topic(&self) -> &TopicSpec {
        &self.spec
    }
}
