//! The publish-subscribe topics: name, payload, publisher limit and buffer sizes, defined once.
//!
//! Every topic has an event service of the same name beside it: the publisher notifies after
//! each send, consumers wait on it and drain their subscriber (notifications coalesce). A topic
//! may have a second, follower event ([`Topic::FOLLOWER_EVENT`]), notified after the first, for
//! consumers that must not run ahead of the one on the critical path.

use crate::{StackService, Wire};

use iceoryx2::node::Node;
use iceoryx2::prelude::{EventId, ServiceName};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::{PortFactory, event, publish_subscribe};

use crate::contract::{ContractMismatch, EventContract, PubSubContract, check};
use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, GroundTruth, HwSensors, RawSensors, SafetyOutputs,
    SafetyStatus, WireType,
};

/// Buffer of a subscriber on the control path (defined with the wire types: a core sizes what
/// one drain can hand it by it).
pub use ipc_types::CONTROL_BUFFER;

/// Nodes one service may have: every process of the stack, several exoctl instances and
/// restarted processes whose dead node has not been cleaned up yet.
pub const MAX_NODES: usize = 48;
/// The most services of the stack that subscribe to one topic (io, supervisor and recorder to
/// `exo/command`; three to `exo/raw`, `exo/estimate` and `exo/safety` as well).
pub const STACK_SUBSCRIBERS: usize = 3;
/// Subscriber slots an observer always leaves free (`service_common::Observer` refuses to be
/// the one that takes them): room for every service of the stack that subscribes to the topic
/// (they may start after the observers), for a restarted instance whose dead predecessor is
/// not cleaned up yet and for a second instance that is being refused.
pub const SERVICE_SUBSCRIBER_RESERVE: usize = 8;
/// Observers (`exoctl status`, tests, campaign, demo; stalled ones too) that fit on every topic
/// while the stack runs; one more is refused, never a service.
pub const MAX_OBSERVERS: usize = 16;
/// Subscribers one topic may have.
pub const MAX_SUBSCRIBERS: usize = STACK_SUBSCRIBERS + SERVICE_SUBSCRIBER_RESERVE + MAX_OBSERVERS;
/// Buffer of the recorder and other observers that must not lose samples.
pub const RECORDER_BUFFER: usize = 512;

/// One publish-subscribe topic of the stack.
pub trait Topic {
    /// What it carries (as [`Wire`]`<Payload>` on iceoryx2's side).
    type Payload: WireType;
    /// iceoryx2 service name (the deployment's prefix keeps deployments apart).
    const NAME: &'static str;
    /// 1 on the control path: a second publisher is refused.
    const MAX_PUBLISHERS: usize = 1;
    /// Samples a late subscriber receives at once (status topics keep the latest one).
    const HISTORY: usize = 0;
    /// The name of a second event service, notified after the topic's own, or none. The
    /// consumer on the critical path waits on the first and runs at once; a consumer of higher
    /// priority that is not on it (the supervisor, for the command: io must take the command
    /// before the supervisor's step preempts everything else) waits on this one, so that it is
    /// woken only after the critical consumer has been.
    const FOLLOWER_EVENT: Option<&'static str> = None;
}

/// Declares a [`Topic`] marker type (used by the other modules of this crate too).
macro_rules! topic {
    ($(#[$meta:meta])* $marker:ident, $payload:ty, $name:literal $(, history = $h:literal)? $(, follower_event = $f:literal)?) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy)]
        pub struct $marker;
        impl $crate::topics::Topic for $marker {
            type Payload = $payload;
            const NAME: &'static str = $name;
            $(const HISTORY: usize = $h;)?
            $(const FOLLOWER_EVENT: Option<&'static str> = Some($f);)?
        }
    };
}
pub(crate) use topic as topic_marker;

topic!(
    /// sim_plant (or hardware) -> io: encoder counts, ADC codes, digital inputs.
    HwSensorsTopic, HwSensors, "exo/hw/sensors"
);
topic!(
    /// io -> sim_plant (or hardware): amplifier enables and current setpoints.
    AmpOutputsTopic, AmpOutputs, "exo/hw/amp"
);
topic!(
    /// supervisor -> relay circuit and hardware watchdog.
    SafetyOutputsTopic, SafetyOutputs, "exo/hw/safety_out"
);
topic!(
    /// io -> estimator, supervisor: sensor data in SI units.
    RawTopic, RawSensors, "exo/raw", history = 1
);
topic!(
    /// estimator -> controller, supervisor.
    EstimateTopic, Estimate, "exo/estimate", history = 1
);
topic!(
    /// controller -> io, supervisor (woken after io: `FOLLOWER_EVENT`).
    CommandTopic, Command, "exo/command", history = 1,
    follower_event = "exo/command/follower"
);
topic!(
    /// supervisor -> io, controller, everyone.
    SafetyStatusTopic, SafetyStatus, "exo/safety", history = 1
);
topic!(
    /// sim_plant -> supervisor (simulation only): the plant's cycle clock.
    ClockTopic, ClockTick, "exo/sim/clock"
);
topic!(
    /// sim_plant -> tests, exoctl, recorder: ground truth.
    GroundTruthTopic, GroundTruth, "exo/sim/truth", history = 1
);

/// Opening a topic's services failed.
#[derive(Debug)]
pub enum TopicOpenError {
    /// The name is not a valid iceoryx2 service name.
    InvalidName(&'static str),
    /// The publish-subscribe service could not be opened or created (e.g. QoS mismatch).
    PublishSubscribe(&'static str, PublishSubscribeOpenOrCreateError),
    /// The event service could not be opened or created.
    Event(&'static str, EventOpenOrCreateError),
    /// The service exists with another static configuration than exo's contract for it.
    Contract(ContractMismatch),
}

impl core::fmt::Display for TopicOpenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::InvalidName(n) => write!(f, "invalid service name {n:?}"),
            Self::PublishSubscribe(n, e) => write!(f, "publish-subscribe service {n}: {e:?}"),
            Self::Event(n, e) => write!(f, "event service {n}: {e:?}"),
            // The mismatch itself is the source, printed after this.
            Self::Contract(_) => write!(f, "refused to use a service"),
        }
    }
}

impl std::error::Error for TopicOpenError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Contract(mismatch) => Some(mismatch),
            _ => None,
        }
    }
}

/// The publish-subscribe service of topic `T`, its payload as iceoryx2 carries it.
pub type DataFactory<T> =
    publish_subscribe::PortFactory<StackService, Wire<<T as Topic>::Payload>, ()>;

/// The services of one topic, opened (or created) with the one QoS the stack uses.
#[derive(Debug)]
pub struct TopicServices<T: Topic> {
    pub data: DataFactory<T>,
    pub event: event::PortFactory<StackService>,
    /// The event service [`Topic::FOLLOWER_EVENT`] names, if the topic has one.
    pub follower_event: Option<event::PortFactory<StackService>>,
}

pub(crate) fn service_name(name: &'static str) -> Result<ServiceName, TopicOpenError> {
    ServiceName::new(name).map_err(|_| TopicOpenError::InvalidName(name))
}

/// The publish-subscribe service of topic `T` built with `contract` (exo's own is
/// [`PubSubContract::of`]), opened if one exists with limits at least the contract's, created
/// otherwise; not checked ([`open_topic`] checks). With another contract it is what a foreign
/// process could do, for the tests that show the stack refusing it.
pub fn open_or_create_data<T: Topic>(
    node: &Node<StackService>,
    contract: &PubSubContract,
) -> Result<DataFactory<T>, TopicOpenError> {
    node.service_builder(&service_name(T::NAME)?)
        .publish_subscribe::<Wire<T::Payload>>()
        .max_publishers(contract.max_publishers)
        .max_subscribers(contract.max_subscribers)
        .max_nodes(contract.max_nodes)
        .subscriber_max_buffer_size(contract.subscriber_max_buffer_size)
        .history_size(contract.history_size)
        .enable_safe_overflow(contract.safe_overflow)
        .subscriber_max_borrowed_samples(contract.subscriber_max_borrowed_samples)
        .open_or_create()
        .map_err(|e| TopicOpenError::PublishSubscribe(T::NAME, e))
}

/// Opens or creates the publish-subscribe and event services of topic `T`, built from their
/// contracts ([`PubSubContract::of`], [`EventContract::of`]), and refuses them
/// ([`TopicOpenError::Contract`]) if what it opened differs from those contracts in any key:
/// iceoryx2 itself would accept a service created with larger limits, e.g. more publishers.
pub fn open_topic<T: Topic>(node: &Node<StackService>) -> Result<TopicServices<T>, TopicOpenError> {
    let name = service_name(T::NAME)?;
    let data_contract = PubSubContract::of::<T>();
    let data = open_or_create_data::<T>(node, &data_contract)?;
    check(
        T::NAME,
        &data_contract,
        &PubSubContract::found(
            data.static_config(),
            data.attributes().number_of_attributes(),
        ),
    )
    .map_err(TopicOpenError::Contract)?;
    let event = open_event::<T>(node, name, T::NAME)?;
    let follower_event = match T::FOLLOWER_EVENT {
        Some(follower) => Some(open_event::<T>(node, service_name(follower)?, follower)?),
        None => None,
    };
    Ok(TopicServices {
        data,
        event,
        follower_event,
    })
}

/// Opens or creates one event service of topic `T` (named `label`) from
/// [`EventContract::of`] and checks what it opened against that contract.
fn open_event<T: Topic>(
    node: &Node<StackService>,
    name: ServiceName,
    label: &'static str,
) -> Result<event::PortFactory<StackService>, TopicOpenError> {
    let event_contract = EventContract::of::<T>();
    let builder = node
        .service_builder(&name)
        .event()
        .max_notifiers(event_contract.max_notifiers)
        .max_listeners(event_contract.max_listeners)
        .max_nodes(event_contract.max_nodes)
        .event_id_max_value(event_contract.event_id_max_value);
    let builder = match event_contract.deadline {
        Some(d) => builder.deadline(d),
        None => builder.disable_deadline(),
    };
    let builder = match event_contract.notifier_created_event {
        Some(id) => builder.notifier_created_event(EventId::new(id)),
        None => builder.disable_notifier_created_event(),
    };
    let builder = match event_contract.notifier_dropped_event {
        Some(id) => builder.notifier_dropped_event(EventId::new(id)),
        None => builder.disable_notifier_dropped_event(),
    };
    let builder = match event_contract.notifier_dead_event {
        Some(id) => builder.notifier_dead_event(EventId::new(id)),
        None => builder.disable_notifier_dead_event(),
    };
    let event = builder
        .open_or_create()
        .map_err(|e| TopicOpenError::Event(label, e))?;
    check(
        label,
        &event_contract,
        &EventContract::found(
            event.static_config(),
            event.attributes().number_of_attributes(),
        ),
    )
    .map_err(TopicOpenError::Contract)?;
    Ok(event)
}
