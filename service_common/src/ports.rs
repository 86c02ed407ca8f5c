//! Typed ports over the services defined in `ipc_topics`: a [`Sender`] publishes and notifies, a
//! [`Receiver`] waits and drains, an [`Observer`] drains without ever taking a service's slot,
//! [`Server`] and [`Client`] carry operator requests, [`stop_request`] a stop.
//!
//! iceoryx2 carries each payload `P` as `ipc_topics::Wire<P>` (its layout, its wire name);
//! the ports take and hand out the payloads themselves, so their users never see the wrapper.

use ipc_topics::{StackService, Wire};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::Node;
use iceoryx2::port::client::Client as IoxClient;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::server::Server as IoxServer;
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::{BackpressureStrategy, CallbackProgression};
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::server::ServerCreateError;
use ipc_topics::requests::{RequestPortFactory, RequestService, open_request_service};
use ipc_topics::topics::{
    MAX_OBSERVERS, MAX_SUBSCRIBERS, SERVICE_SUBSCRIBER_RESERVE, Topic, open_topic,
};
use ipc_topics::topology::{self, Publishes, StageMarker, Subscribes};

use crate::identity::{self, ForeignProcess, ProcFs, StackIdentity};
use crate::{cleanup_dead_nodes, termination_requested};

/// A port was refused because the service already has its one allowed publisher or server:
/// another process publishes on a control topic (safety catalogue row 26), or a previous
/// instance is still alive.
#[derive(Debug)]
pub struct PortRefused {
    pub service: &'static str,
}

impl std::fmt::Display for PortRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "refused: {} already has its one allowed publisher/server (another process of this \
             deployment is running it)",
            self.service
        )
    }
}

impl std::error::Error for PortRefused {}

/// How long a port creation keeps cleaning up dead nodes and retrying before it concludes that
/// the slot is held by a live process. A restarted service whose predecessor was SIGKILLed
/// finds the slot taken until the dead node is cleaned.
const PORT_RETRY: Duration = Duration::from_millis(1500);

/// Publisher of topic `T` with the notifier of its event service.
#[derive(Debug)]
pub struct Sender<T: Topic> {
    publisher: Publisher<StackService, Wire<T::Payload>, ()>,
    notifier: Notifier<StackService>,
    /// On the topic's follower event ([`Topic::FOLLOWER_EVENT`]), notified second.
    follower: Option<Notifier<StackService>>,
}

impl<T: Topic> Sender<T> {
    /// Opens the topic and creates its publisher. Fails with [`PortRefused`] if another live
    /// process already publishes on it.
    pub fn open(node: &Node<StackService>) -> Result<Self> {
        let services = open_topic::<T>(node)?;
        let mut slot = SlotWait::new(T::NAME);
        let publisher = loop {
            match services
                .data
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
            {
                Ok(p) => break p,
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                    slot.taken(node, || publisher_pids_of(&services.data))?;
                }
                Err(e) => {
                    return Err(
                        anyhow::Error::new(e).context(format!("creating publisher of {}", T::NAME))
                    );
                }
            }
        };
        let notifier = services
            .event
            .notifier_builder()
            .create()
            .with_context(|| format!("creating notifier of {}", T::NAME))?;
        let follower = match &services.follower_event {
            Some(event) => Some(
                event
                    .notifier_builder()
                    .create()
                    .with_context(|| format!("creating follower notifier of {}", T::NAME))?,
            ),
            None => None,
        };
        Ok(Self {
            publisher,
            notifier,
            follower,
        })
    }

    /// Writes `value` into shared memory (zero-copy loan), sends it and wakes the listeners.
    pub fn send(&self, value: &T::Payload) -> Result<()> {
        let sample = self
            .publisher
            .loan_uninit()
            .with_context(|| format!("loan on {}", T::NAME))?;
        sample
            .write_payload(Wire(*value))
            .send()
            .with_context(|| format!("send on {}", T::NAME))?;
        self.notifier
            .notify()
            .with_context(|| format!("notify on {}", T::NAME))?;
        if let Some(follower) = &self.follower {
            follower
                .notify()
                .with_context(|| format!("follower notify on {}", T::NAME))?;
        }
        Ok(())
    }
}

/// Subscriber of topic `T` with a listener on its event service. On a topic with publishing
/// roles ([`identity::publisher_roles`]) it passes on only samples of publishers attested as
/// the stack's own process of one of them ([`PublisherGate`]).
#[derive(Debug)]
pub struct Receiver<T: Topic> {
    subscriber: Subscriber<StackService, Wire<T::Payload>, ()>,
    listener: Listener<StackService>,
    data: PubSubFactory<StackService, Wire<T::Payload>, ()>,
    /// In a cell so that draining stays `&self` like every other port (one thread uses it).
    gate: Option<std::cell::RefCell<PublisherGate>>,
}

/// Which of a topic's event services a [`Receiver`] waits on.
#[derive(Debug, Clone, Copy)]
enum Wake {
    /// The topic's own: notified first.
    First,
    /// The follower event, notified after the first.
    Follower,
}

/// The verdict on every publisher a receiver has seen, by port id: /proc is read once per
/// new publisher, never per sample.
#[derive(Debug)]
pub struct PublisherGate {
    roles: &'static [&'static str],
    stack: Option<StackIdentity>,
    attested: Vec<UniquePublisherId>,
    foreign: Vec<(UniquePublisherId, ForeignProcess)>,
}

impl PublisherGate {
    fn new(roles: &'static [&'static str]) -> Self {
        Self {
            roles,
            stack: StackIdentity::own(),
            attested: Vec::new(),
            foreign: Vec::new(),
        }
    }

    /// True if samples of `id` are inputs; an unknown id makes the gate list the publishers
    /// again first (a publisher that is already gone stays unknown: its samples are dropped).
    fn admits<P: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
        &mut self,
        id: UniquePublisherId,
        data: &PubSubFactory<StackService, P, ()>,
    ) -> bool {
        if self.attested.contains(&id) {
            return true;
        }
        if self.foreign.iter().any(|(f, _)| *f == id) {
            return false;
        }
        self.refresh(data);
        self.attested.contains(&id)
    }

    /// Lists the service's publishers: new ones are judged, departed ones forgotten.
    fn refresh<P: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
        &mut self,
        data: &PubSubFactory<StackService, P, ()>,
    ) {
        let mut listed = Vec::new();
        data.dynamic_config().list_publishers(|details| {
            let pid = details
                .node_id
                .pid::<StackService>()
                .ok()
                .and_then(|p| u32::try_from(p.value()).ok());
            listed.push((details.publisher_id, pid));
            CallbackProgression::Continue
        });
        self.attested
            .retain(|a| listed.iter().any(|(id, _)| id == a));
        self.foreign
            .retain(|(f, _)| listed.iter().any(|(id, _)| id == f));
        for (id, pid) in listed {
            if self.attested.contains(&id) || self.foreign.iter().any(|(f, _)| *f == id) {
                continue;
            }
            let verdict = match pid {
                Some(pid) => identity::attest_roles(&ProcFs, self.stack.as_ref(), self.roles, pid),
                None => Err(ForeignProcess {
                    pid: 0,
                    exe: None,
                    reason: "iceoryx2 records no pid for it".into(),
                }),
            };
            match verdict {
                Ok(()) => self.attested.push(id),
                Err(foreign) => self.foreign.push((id, foreign)),
            }
        }
    }
}

impl<T: Topic> Receiver<T> {
    /// Opens the topic with a subscriber buffer of `buffer` samples
    /// (`ipc_topics::topics::CONTROL_BUFFER` on the control path, `RECORDER_BUFFER` for
    /// observers that must not lose samples).
    pub fn open(node: &Node<StackService>, buffer: usize) -> Result<Self> {
        Self::open_gated(node, buffer, true, Wake::First)
    }

    /// As [`Self::open`], but woken by the topic's follower event ([`Topic::FOLLOWER_EVENT`];
    /// the topic's own where it has none): after the consumers that opened with
    /// [`Self::open`] were woken. For a consumer of higher priority that is not on the critical
    /// path (the supervisor, for the command), so that it does not run ahead of the one that is.
    pub fn open_follower(node: &Node<StackService>, buffer: usize) -> Result<Self> {
        Self::open_gated(node, buffer, true, Wake::Follower)
    }

    /// As [`Self::open`] but without the publisher gate: for instruments that measure the
    /// stack from outside (the benchmark's timing taps) and never feed anything back into it.
    /// A service never opens its inputs this way.
    pub fn open_instrument(node: &Node<StackService>, buffer: usize) -> Result<Self> {
        Self::open_gated(node, buffer, false, Wake::First)
    }

    fn open_gated(
        node: &Node<StackService>,
        buffer: usize,
        gated: bool,
        wake: Wake,
    ) -> Result<Self> {
        let services = open_topic::<T>(node)?;
        let started = Instant::now();
        // Subscriber slots are shared with observers (exoctl, tests): slots of dead ones are
        // reclaimed and the creation retried, so a restarting service is not locked out.
        let subscriber = loop {
            match services
                .data
                .subscriber_builder()
                .buffer_size(buffer)
                .create()
            {
                Ok(s) => break s,
                Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers)
                    if started.elapsed() <= PORT_RETRY =>
                {
                    cleanup_dead_nodes(node.config());
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => {
                    return Err(anyhow::Error::new(e)
                        .context(format!("creating subscriber of {}", T::NAME)));
                }
            }
        };
        let event = match wake {
            Wake::Follower => services.follower_event.as_ref().unwrap_or(&services.event),
            Wake::First => &services.event,
        };
        let listener = event
            .listener_builder()
            .create()
            .with_context(|| format!("creating listener of {}", T::NAME))?;
        Ok(Self {
            subscriber,
            listener,
            gate: Some(identity::publisher_roles(T::NAME))
                .filter(|roles| gated && !roles.is_empty())
                .map(|roles| std::cell::RefCell::new(PublisherGate::new(roles))),
            data: services.data,
        })
    }

    /// Calls `f` with every sample received since the last call, oldest first; on a control
    /// topic only samples of attested publishers (those of a foreign one are dropped as if
    /// they had never arrived: the staleness rules treat them as missing).
    pub fn drain(&self, mut f: impl FnMut(&T::Payload)) -> Result<usize> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .with_context(|| format!("receive on {}", T::NAME))?
        {
            if let Some(gate) = &self.gate
                && !gate
                    .borrow_mut()
                    .admits(sample.header().publisher_id(), &self.data)
            {
                continue;
            }
            f(&sample.payload().0);
            n += 1;
        }
        Ok(n)
    }

    /// A foreign publisher of this topic, as the last look at its publishers found it: after
    /// [`Self::recheck_publishers`], one that is there now (whether or not it sends).
    pub fn foreign_publisher(&self) -> Option<ForeignProcess> {
        self.gate
            .as_ref()
            .and_then(|g| g.borrow().foreign.first().map(|(_, f)| f.clone()))
    }

    /// Lists the topic's publishers again (shared memory only; /proc only for new ones), so
    /// that a foreign publisher that sends nothing is seen and one that left is forgotten.
    pub fn recheck_publishers(&self) {
        if let Some(gate) = &self.gate {
            gate.borrow_mut().refresh(&self.data);
        }
    }

    /// Drains the subscriber and returns the newest sample, if any arrived.
    pub fn latest(&self) -> Result<Option<T::Payload>> {
        let mut latest = None;
        self.drain(|p| latest = Some(*p))?;
        Ok(latest)
    }

    /// Waits up to `timeout` for a notification. True if one arrived. Notifications coalesce:
    /// drain afterwards. A signal (SIGCONT after SIGSTOP, SIGTERM) ends the wait early with
    /// false; callers look at [`crate::termination_requested`] and at their inputs anyway.
    pub fn wait(&self, timeout: Duration) -> Result<bool> {
        // The stack's futex event (ipc_service) keeps a sub-millisecond timeout with a
        // high-resolution timer, and a zero timeout polls: an output deadline a few hundred ns
        // away is a poll, never a wait for the next notification.
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(n) => Ok(n > 0),
            Err(ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(anyhow::Error::new(e).context(format!("waiting on {}", T::NAME))),
        }
    }

    /// Consumes pending notifications without waiting.
    pub fn clear_notifications(&self) -> Result<()> {
        self.listener
            .try_wait(|_| {})
            .with_context(|| format!("waiting on {}", T::NAME))?;
        Ok(())
    }
}

impl<T: Topic> cycle::TxPort<T::Payload> for Sender<T> {
    fn send(&self, value: &T::Payload) -> Result<()> {
        Sender::send(self, value)
    }
}

impl<T: Topic> cycle::RxPort<T::Payload> for Receiver<T> {
    fn wait(&self, timeout: Duration) -> Result<bool> {
        Receiver::wait(self, timeout)
    }

    fn drain(&self, f: &mut dyn FnMut(&T::Payload)) -> Result<usize> {
        Receiver::drain(self, f)
    }
}

/// An observer's subscriber of topic `T` (exoctl, tests): no listener, and never one of the
/// [`SERVICE_SUBSCRIBER_RESERVE`] slots the services need, so that observers — stalled ones
/// included — can never lock a service out of its inputs. Polled with [`Observer::drain`].
#[derive(Debug)]
pub struct Observer<T: Topic> {
    subscriber: Subscriber<StackService, Wire<T::Payload>, ()>,
}

/// An observer was refused: the topic's observer slots are taken.
#[derive(Debug)]
pub struct ObserverRefused {
    pub topic: &'static str,
    pub subscribers: usize,
}

impl std::fmt::Display for ObserverRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "refused: {} has {} subscribers; observers (exoctl status, tests) may not take the \
             last {SERVICE_SUBSCRIBER_RESERVE} of its {MAX_SUBSCRIBERS} slots, kept for the \
             services (about {MAX_OBSERVERS} observers fit while the stack runs): are exoctl \
             processes stalled or left running?",
            self.topic, self.subscribers
        )
    }
}

impl std::error::Error for ObserverRefused {}

/// True if an observer that made the topic's subscriber count `subscribers` leaves the
/// services their reserve.
pub fn observer_fits(subscribers: usize) -> bool {
    subscribers + SERVICE_SUBSCRIBER_RESERVE <= MAX_SUBSCRIBERS
}

impl<T: Topic> Observer<T> {
    /// Subscribes with a buffer of `buffer` samples. Fails with [`ObserverRefused`] if that
    /// would leave fewer than [`SERVICE_SUBSCRIBER_RESERVE`] slots free (slots of dead
    /// processes are reclaimed first).
    pub fn open(node: &Node<StackService>, buffer: usize) -> Result<Self> {
        let services = open_topic::<T>(node)?;
        let mut cleaned = false;
        loop {
            // Counted after creating, so that observers racing each other each see the others
            // (two racing ones may both give up; never both stay).
            let subscriber = match services
                .data
                .subscriber_builder()
                .buffer_size(buffer)
                .create()
            {
                Ok(s) => Some(s),
                Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => None,
                Err(e) => {
                    return Err(anyhow::Error::new(e)
                        .context(format!("creating subscriber of {}", T::NAME)));
                }
            };
            let subscribers = services.data.dynamic_config().number_of_subscribers();
            if let Some(subscriber) = subscriber.filter(|_| observer_fits(subscribers)) {
                return Ok(Self { subscriber });
            }
            if cleaned {
                return Err(ObserverRefused {
                    topic: T::NAME,
                    subscribers,
                }
                .into());
            }
            cleanup_dead_nodes(node.config());
            cleaned = true;
        }
    }

    /// Calls `f` with every sample received since the last call, oldest first.
    pub fn drain(&self, f: impl FnMut(&T::Payload)) -> Result<usize> {
        drain_subscriber::<T>(&self.subscriber, f)
    }

    /// Drains the subscriber and returns the newest sample, if any arrived.
    pub fn latest(&self) -> Result<Option<T::Payload>> {
        let mut latest = None;
        self.drain(|p| latest = Some(*p))?;
        Ok(latest)
    }
}

/// The one server of request service `S`.
#[derive(Debug)]
pub struct Server<S: RequestService> {
    server: IoxServer<StackService, Wire<S::Request>, (), Wire<S::Response>, ()>,
    /// The service, for how many clients it has.
    factory: RequestPortFactory<S>,
}

impl<S: RequestService> Server<S> {
    pub fn open(node: &Node<StackService>) -> Result<Self> {
        let factory = open_request_service::<S>(node)?;
        let mut slot = SlotWait::new(S::NAME);
        let server = loop {
            match factory.server_builder().create() {
                Ok(s) => break s,
                Err(ServerCreateError::ExceedsMaxSupportedServers) => {
                    slot.taken(node, || server_pids_of::<S>(&factory))?;
                }
                Err(e) => {
                    return Err(
                        anyhow::Error::new(e).context(format!("creating server of {}", S::NAME))
                    );
                }
            }
        };
        Ok(Self { server, factory })
    }

    /// How many clients the service has now (iceoryx2's dynamic configuration): at
    /// `S::MAX_CLIENTS` no further client can be created.
    pub fn clients(&self) -> usize {
        self.factory.dynamic_config().number_of_clients()
    }

    /// Answers every pending request with `f`. Returns how many were handled. A request whose
    /// client has already given up (it was told "no answer") is dropped unapplied: an operator
    /// who saw a request fail must not have it take effect later.
    pub fn serve(&self, mut f: impl FnMut(&S::Request) -> S::Response) -> Result<usize> {
        let mut n = 0;
        while let Some(active) = self
            .server
            .receive()
            .with_context(|| format!("receive on {}", S::NAME))?
        {
            if !active.is_connected() {
                continue;
            }
            let response = f(&active.payload().0);
            // A client that gave up has no one to answer; that is not our failure.
            let _ = active.send_copy(Wire(response));
            n += 1;
        }
        Ok(n)
    }
}

/// A client of request service `S` (exoctl, tests).
#[derive(Debug)]
pub struct Client<S: RequestService> {
    client: IoxClient<StackService, Wire<S::Request>, (), Wire<S::Response>, ()>,
}

impl<S: RequestService> Client<S> {
    /// Creates a client; while the service's client slots are exhausted, reclaims those of dead
    /// processes and retries for up to [`PORT_RETRY`].
    pub fn open(node: &Node<StackService>) -> Result<Self> {
        Self::open_within(node, PORT_RETRY)
    }

    /// As [`Client::open`], retrying for up to `patience`.
    pub fn open_within(node: &Node<StackService>, patience: Duration) -> Result<Self> {
        let factory = open_request_service::<S>(node)?;
        let started = Instant::now();
        loop {
            match factory.client_builder().create() {
                Ok(client) => return Ok(Self { client }),
                Err(ClientCreateError::ExceedsMaxSupportedClients)
                    if started.elapsed() <= patience =>
                {
                    cleanup_dead_nodes(node.config());
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => {
                    return Err(anyhow::Error::new(e).context(format!(
                        "creating client of {} ({} clients allowed)",
                        S::NAME,
                        S::MAX_CLIENTS
                    )));
                }
            }
        }
    }

    /// Sends `request` and waits up to `timeout` for the answer.
    pub fn call(&self, request: S::Request, timeout: Duration) -> Result<S::Response> {
        let pending = self
            .client
            .send_copy(Wire(request))
            .with_context(|| format!("sending request to {}", S::NAME))?;
        let started = Instant::now();
        loop {
            if let Some(response) = pending
                .receive()
                .with_context(|| format!("receiving answer from {}", S::NAME))?
            {
                return Ok(response.payload().0);
            }
            if started.elapsed() > timeout {
                return Err(anyhow!(
                    "no answer from {} within {timeout:?}: is the service running?",
                    S::NAME
                ))
                .context("request timed out");
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// Subscribers topic `T` has now (services and observers of every process).
pub fn subscriber_count<T: Topic>(node: &Node<StackService>) -> Result<usize> {
    Ok(open_topic::<T>(node)?
        .data
        .dynamic_config()
        .number_of_subscribers())
}

/// The pids of topic `T`'s publishers, as iceoryx2 recorded them for their nodes.
pub fn publisher_pids<T: Topic>(node: &Node<StackService>) -> Result<Vec<u32>> {
    Ok(publisher_pids_of(&open_topic::<T>(node)?.data))
}

/// The pids of request service `S`'s servers, as iceoryx2 recorded them for their nodes.
pub fn server_pids<S: RequestService>(node: &Node<StackService>) -> Result<Vec<u32>> {
    Ok(server_pids_of::<S>(&open_request_service::<S>(node)?))
}

/// The pid iceoryx2 recorded for a node, if it has one that fits a kernel pid.
fn node_pid(node_id: &iceoryx2::identifiers::UniqueNodeId) -> Option<u32> {
    let pid = node_id.pid::<StackService>().ok()?;
    u32::try_from(pid.value()).ok()
}

fn publisher_pids_of<P: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    data: &PubSubFactory<StackService, P, ()>,
) -> Vec<u32> {
    let mut pids = Vec::new();
    data.dynamic_config().list_publishers(|details| {
        pids.extend(node_pid(&details.node_id));
        CallbackProgression::Continue
    });
    pids
}

fn server_pids_of<S: RequestService>(factory: &RequestPortFactory<S>) -> Vec<u32> {
    let mut pids = Vec::new();
    factory.dynamic_config().list_servers(|details| {
        pids.extend(node_pid(&details.node_id));
        CallbackProgression::Continue
    });
    pids
}

/// The pids of topic `T`'s subscribers, as iceoryx2 recorded them for their nodes.
pub fn subscriber_pids<T: Topic>(node: &Node<StackService>) -> Result<Vec<u32>> {
    let mut pids = Vec::new();
    open_topic::<T>(node)?
        .data
        .dynamic_config()
        .list_subscribers(|details| {
            pids.extend(node_pid(&details.node_id));
            CallbackProgression::Continue
        });
    Ok(pids)
}

/// The opener of one stage's topic ports: only what the stack's topology declares for stage
/// `S` (`ipc_topics::topology`) compiles, and each subscription gets the buffer and wake-up
/// the topology gives it. The service binaries open their topics through it.
#[derive(Debug)]
pub struct StagePorts<'n, S> {
    node: &'n Node<StackService>,
    stage: std::marker::PhantomData<S>,
}

impl<'n, S: StageMarker> StagePorts<'n, S> {
    pub fn new(node: &'n Node<StackService>) -> Self {
        StagePorts {
            node,
            stage: std::marker::PhantomData,
        }
    }

    /// The stage's publisher of topic `T` ([`Sender::open`]).
    pub fn publisher<T: Topic>(&self) -> Result<Sender<T>>
    where
        S: Publishes<T>,
    {
        Sender::open(self.node)
    }

    /// The stage's subscriber of topic `T`, with the topology's buffer, woken by the event it
    /// names ([`Receiver::open`], [`Receiver::open_follower`]).
    pub fn subscriber<T: Topic>(&self) -> Result<Receiver<T>>
    where
        S: Subscribes<T>,
    {
        let buffer = <S as Subscribes<T>>::BUFFER;
        match <S as Subscribes<T>>::WAKE {
            topology::Wake::First => Receiver::open(self.node, buffer),
            topology::Wake::Follower => Receiver::open_follower(self.node, buffer),
        }
    }
}

/// Clients request service `S` has now (of every process).
pub fn client_count<S: RequestService>(node: &Node<StackService>) -> Result<usize> {
    Ok(open_request_service::<S>(node)?
        .dynamic_config()
        .number_of_clients())
}

/// Sends one stop request on stop service `S` with a client that exists only for this call:
/// a stalled or killed process can hold a stop client only for the moment of its own stop, and
/// exhausted slots are retried (reclaiming dead processes' slots) within `timeout`, which
/// bounds the whole call.
pub fn stop_request<S: RequestService>(
    node: &Node<StackService>,
    request: S::Request,
    timeout: Duration,
) -> Result<S::Response> {
    let started = Instant::now();
    let client = Client::<S>::open_within(node, timeout)?;
    client.call(request, timeout.saturating_sub(started.elapsed()))
}

/// How a service waits for the one publisher or server slot of a service: the slots of dead
/// processes are reclaimed and the creation retried for [`PORT_RETRY`]. After that a foreign
/// holder (not a copy of this very binary of this stack) is waited out rather than refused:
/// exiting would only restart this service until the restart policy gives up, and the real
/// service must get the slot the moment the foreign one is gone. A second instance of the
/// stack's own service, and any process started by hand, is refused: only a managed service
/// waits.
struct SlotWait {
    service: &'static str,
    started: Instant,
    last_warning: Option<Instant>,
    /// This process's stack identity and binary name if it belongs to a managed stack, read
    /// from /proc the first time a holder is judged (it does not change while it runs).
    managed: Option<Option<(StackIdentity, String)>>,
}

impl SlotWait {
    fn new(service: &'static str) -> Self {
        Self {
            service,
            started: Instant::now(),
            last_warning: None,
            managed: None,
        }
    }

    /// The slot is taken (its holders' pids from `holders`): Ok to try again, after a pause
    /// and reclaiming dead processes' slots, or the refusal.
    fn taken(
        &mut self,
        node: &Node<StackService>,
        holders: impl FnOnce() -> Vec<u32>,
    ) -> Result<()> {
        if self.started.elapsed() > PORT_RETRY {
            let managed = self.managed.get_or_insert_with(managed_identity);
            let holder = managed.as_ref().and_then(|(stack, binary)| {
                identity::first_foreign(&ProcFs, Some(stack), binary, holders())
            });
            match holder {
                Some(holder) if !termination_requested() => {
                    warn_foreign_holder(self.service, &holder, &mut self.last_warning);
                }
                _ => {
                    return Err(PortRefused {
                        service: self.service,
                    }
                    .into());
                }
            }
        }
        cleanup_dead_nodes(node.config());
        std::thread::sleep(Duration::from_millis(50));
        Ok(())
    }
}

/// This process's stack identity and binary name if it belongs to a managed stack (started
/// by exoctl with its marker, or in an exo systemd unit).
fn managed_identity() -> Option<(StackIdentity, String)> {
    let stack = StackIdentity::own()?;
    if stack.marker.is_none() && !stack.under_systemd {
        return None;
    }
    let own_binary = std::env::current_exe().ok()?;
    let own_binary = own_binary.file_name()?.to_str()?.to_owned();
    Some((stack, own_binary))
}

/// Logs (at most every 5 s) that a foreign process holds the publisher slot this service
/// waits for; the systemd status line says the same.
/// Under systemd the wait also keeps the unit's watchdog and start timeout from killing the
/// service while it waits (it would be restarted into the same wait, until the start limit).
fn warn_foreign_holder(topic: &str, holder: &ForeignProcess, last: &mut Option<Instant>) {
    if let Ok(notify) = crate::notify::SystemdNotifier::from_env()
        && notify.is_enabled()
    {
        let _ = notify.notify("WATCHDOG=1\nEXTEND_TIMEOUT_USEC=5000000");
    }
    if last.is_some_and(|t| t.elapsed() < Duration::from_secs(5)) {
        return;
    }
    *last = Some(Instant::now());
    let text = format!(
        "waiting: the one slot of {topic} is held by a foreign process, {holder}; \
         this service starts once it is gone"
    );
    tracing::warn!("{text}");
    if let Ok(notify) = crate::notify::SystemdNotifier::from_env() {
        let _ = notify.status(&text);
    }
}

/// Calls `f` with every sample `subscriber` received since the last call, oldest first (the
/// drain of [`Receiver`] and [`Observer`] alike).
fn drain_subscriber<T: Topic>(
    subscriber: &Subscriber<StackService, Wire<T::Payload>, ()>,
    mut f: impl FnMut(&T::Payload),
) -> Result<usize> {
    let mut n = 0;
    while let Some(sample) = subscriber
        .receive()
        .with_context(|| format!("receive on {}", T::NAME))?
    {
        f(&sample.payload().0);
        n += 1;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use ipc_topics::requests::OperatorService;
    use ipc_types::requests::{OperatorRequest, OperatorResponse, operator_kind};

    use ipc_topics::requests::{REQUEST_CLIENTS, STOP_CLIENTS, SupervisorStopService};
    use ipc_topics::topics::{
        CONTROL_BUFFER, MAX_SUBSCRIBERS, RECORDER_BUFFER, SERVICE_SUBSCRIBER_RESERVE,
        SafetyStatusTopic,
    };
    use ipc_types::SafetyStatus;

    use super::{Client, Observer, Receiver, Sender, Server, stop_request};
    use crate::{create_node, iceoryx_config};

    /// A node in a deployment of its own; the folder to remove afterwards.
    fn test_node(
        tag: &str,
    ) -> (
        iceoryx2::node::Node<ipc_topics::StackService>,
        std::path::PathBuf,
    ) {
        let settings = exo_config::IpcConfig {
            prefix: format!("sc{}{tag}_", std::process::id()),
            root_path: std::env::temp_dir().join(format!("exo-sc-{tag}-{}", std::process::id())),
        };
        let iox = iceoryx_config(&settings).expect("config");
        (
            create_node("sc_test", &iox).expect("node"),
            settings.root_path,
        )
    }

    /// Removes what [`test_node`]'s deployment left: its root and its segments in /dev/shm.
    fn remove_test_deployment(tag: &str, root: std::path::PathBuf) {
        let _ = std::fs::remove_dir_all(root);
        crate::remove_shared_memory_of(&format!("sc{}{tag}_", std::process::id()));
    }

    fn disable() -> OperatorRequest {
        OperatorRequest {
            kind: operator_kind::DISABLE,
            _reserved: 0,
        }
    }

    #[test]
    fn observers_never_take_the_slots_kept_for_the_services() {
        let (node, root) = test_node("obs");
        let publisher = Sender::<SafetyStatusTopic>::open(&node).expect("publisher");
        let mut observers = Vec::new();
        let refusal = loop {
            match Observer::<SafetyStatusTopic>::open(&node, RECORDER_BUFFER) {
                Ok(o) => observers.push(o),
                Err(e) => break e.to_string(),
            }
            assert!(
                observers.len() <= MAX_SUBSCRIBERS,
                "observers never refused"
            );
        };
        assert_eq!(
            observers.len(),
            MAX_SUBSCRIBERS - SERVICE_SUBSCRIBER_RESERVE
        );
        assert!(
            refusal.contains("refused") && refusal.contains("exo/safety"),
            "{refusal}"
        );
        // Every reserved slot is still there for a service.
        let services: Vec<Receiver<SafetyStatusTopic>> = (0..SERVICE_SUBSCRIBER_RESERVE)
            .map(|_| Receiver::open(&node, CONTROL_BUFFER).expect("a service's subscriber"))
            .collect();
        // The observers that were admitted see what is published.
        publisher.send(&SafetyStatus::default()).expect("send");
        assert!(observers[0].latest().expect("receive").is_some());
        drop((services, observers, publisher, node));
        remove_test_deployment("obs", root);
    }

    #[test]
    fn a_stop_gets_through_while_other_clients_hold_every_ordinary_slot() {
        let (node, root) = test_node("stop");
        let hogs: Vec<Client<OperatorService>> = (0..REQUEST_CLIENTS)
            .map(|_| Client::open(&node).expect("client"))
            .collect();
        assert!(
            Client::<OperatorService>::open_within(&node, Duration::ZERO).is_err(),
            "the ordinary service admitted more clients than it allows"
        );
        // Stop clients held by processes frozen in the middle of a stop: every slot but none.
        let frozen: Vec<Client<SupervisorStopService>> = (0..STOP_CLIENTS)
            .map(|_| Client::open(&node).expect("stop client"))
            .collect();
        let server = Server::<SupervisorStopService>::open(&node).expect("server");
        let mut served = Vec::new();
        std::thread::scope(|scope| {
            let stopping = scope.spawn(|| {
                stop_request::<SupervisorStopService>(&node, disable(), Duration::from_secs(20))
            });
            // The stopper retries until a frozen one goes away (here: ends).
            std::thread::sleep(Duration::from_millis(50));
            drop(frozen);
            let started = std::time::Instant::now();
            while served.is_empty() && started.elapsed() < Duration::from_secs(20) {
                server
                    .serve(|req| {
                        served.push(*req);
                        OperatorResponse {
                            accepted: 1,
                            ..Default::default()
                        }
                    })
                    .expect("serve");
                std::thread::sleep(Duration::from_millis(1));
            }
            let answer = stopping
                .join()
                .expect("stopper")
                .expect("the stop was answered");
            assert_eq!(answer.accepted, 1);
        });
        assert_eq!(served, vec![disable()]);
        drop((hogs, server, node));
        remove_test_deployment("stop", root);
    }

    /// Creates `exo/command` as exo's contract says, but with `max_publishers` publishers.
    fn precreate_command_topic(
        node: &iceoryx2::node::Node<ipc_topics::StackService>,
        max_publishers: usize,
    ) -> ipc_topics::topics::DataFactory<ipc_topics::topics::CommandTopic> {
        use ipc_topics::contract::PubSubContract;
        use ipc_topics::topics::CommandTopic;
        let contract = PubSubContract {
            max_publishers,
            ..PubSubContract::of::<CommandTopic>()
        };
        ipc_topics::topics::open_or_create_data::<CommandTopic>(node, &contract)
            .expect("pre-creating exo/command")
    }

    #[test]
    fn a_topic_created_with_room_for_more_publishers_is_refused_by_every_port() {
        use ipc_topics::topics::CommandTopic;
        let (node, root) = test_node("contract");
        let foreign = precreate_command_topic(&node, 4);
        let refusals = [
            Sender::<CommandTopic>::open(&node).map(|_| ()),
            Receiver::<CommandTopic>::open(&node, CONTROL_BUFFER).map(|_| ()),
            Observer::<CommandTopic>::open(&node, RECORDER_BUFFER).map(|_| ()),
            crate::subscriber_count::<CommandTopic>(&node).map(|_| ()),
        ];
        for refusal in refusals {
            let e = refusal.expect_err("a service with 4 publisher slots was used");
            assert!(crate::is_ipc_refusal(&e), "{e:#}");
            let text = format!("{e:#}");
            assert!(
                text.contains("exo/command (publish-subscribe)")
                    && text.contains("max_publishers is 4, exo's contract says 1"),
                "{text}"
            );
        }
        drop((foreign, node));
        remove_test_deployment("contract", root);
    }

    #[test]
    fn a_topic_created_as_contracted_is_used() {
        use ipc_topics::topics::CommandTopic;
        let (node, root) = test_node("contract_ok");
        let created = precreate_command_topic(&node, 1);
        let sender = Sender::<CommandTopic>::open(&node).expect("the contracted service");
        // An observer: a service's receiver would drop this test's samples (not a controller).
        let receiver = Observer::<CommandTopic>::open(&node, RECORDER_BUFFER).expect("observer");
        sender.send(&ipc_types::Command::zeroed()).expect("send");
        assert!(receiver.latest().expect("receive").is_some());
        drop((sender, receiver, created, node));
        remove_test_deployment("contract_ok", root);
    }

    #[test]
    fn a_control_topics_receiver_drops_a_foreign_publishers_samples_and_names_it() {
        use ipc_topics::topics::CommandTopic;
        let (node, root) = test_node("foreign");
        // This test process is not the stack's controller binary: a foreign publisher.
        let foreign = Sender::<CommandTopic>::open(&node).expect("publisher");
        let receiver = Receiver::<CommandTopic>::open(&node, CONTROL_BUFFER).expect("receiver");
        let observer = Observer::<CommandTopic>::open(&node, RECORDER_BUFFER).expect("observer");
        assert!(
            receiver.foreign_publisher().is_none(),
            "judged before it sent"
        );
        foreign.send(&ipc_types::Command::zeroed()).expect("send");
        assert_eq!(
            receiver.latest().expect("receive"),
            None,
            "a foreign sample passed"
        );
        assert!(
            observer.latest().expect("receive").is_some(),
            "nothing was sent"
        );
        let named = receiver
            .foreign_publisher()
            .expect("the foreign publisher named");
        assert_eq!(named.pid, std::process::id());
        assert_eq!(named.exe, std::env::current_exe().ok());
        // Gone: forgotten at the next look.
        drop(foreign);
        receiver.recheck_publishers();
        assert!(receiver.foreign_publisher().is_none());
        drop((receiver, observer, node));
        remove_test_deployment("foreign", root);
    }

    #[test]
    fn a_wait_shorter_than_a_microsecond_ends_without_a_notification() {
        use ipc_topics::topics::CommandTopic;
        // Nobody publishes: a wait that turned into "until the next notification" never ends,
        // so the waits run on a thread and this one gives them 10 s.
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let waiter = std::thread::spawn(move || {
            let (node, root) = test_node("short_wait");
            let receiver = Receiver::<CommandTopic>::open(&node, CONTROL_BUFFER).expect("receiver");
            let woke: Vec<bool> = [0, 1, 300, 999]
                .into_iter()
                .map(|nanos| receiver.wait(Duration::from_nanos(nanos)).expect("wait"))
                .collect();
            drop((receiver, node));
            remove_test_deployment("short_wait", root);
            let _ = done_tx.send(woke);
        });
        let woke = done_rx
            .recv_timeout(Duration::from_secs(10))
            .expect("a sub-microsecond wait blocked (it would until the next notification)");
        assert_eq!(woke, [false; 4], "a notification out of nowhere");
        waiter.join().expect("waiter");
    }

    #[test]
    fn the_commands_follower_is_woken_by_every_send_on_its_own_event() {
        use iceoryx2::service::port_factory::PortFactory as _;
        use ipc_topics::topics::{CommandTopic, Topic};
        let (node, root) = test_node("follower");
        let sender = Sender::<CommandTopic>::open(&node).expect("publisher");
        let first = Receiver::<CommandTopic>::open_instrument(&node, CONTROL_BUFFER).expect("rx");
        let follower =
            Receiver::<CommandTopic>::open_follower(&node, CONTROL_BUFFER).expect("follower");
        let services = ipc_topics::topics::open_topic::<CommandTopic>(&node).expect("services");
        let follower_event = services.follower_event.as_ref().expect("a follower event");
        assert_eq!(
            follower_event.name().as_str(),
            CommandTopic::FOLLOWER_EVENT.expect("named")
        );
        // One listener on each event: the follower does not wait on the topic's own.
        assert_eq!(services.event.dynamic_config().number_of_listeners(), 1);
        assert_eq!(follower_event.dynamic_config().number_of_listeners(), 1);
        for _ in 0..3 {
            sender.send(&ipc_types::Command::zeroed()).expect("send");
            assert!(first.wait(Duration::from_secs(5)).expect("wait"));
            assert!(
                follower
                    .wait(Duration::from_secs(5))
                    .expect("follower wait")
            );
            assert!(first.latest().expect("receive").is_some());
        }
        drop((sender, first, follower, services, node));
        remove_test_deployment("follower", root);
    }

    #[test]
    fn a_receiver_off_the_control_path_takes_every_publisher() {
        use ipc_topics::topics::Topic;
        let (node, root) = test_node("offpath");
        assert_eq!(
            crate::identity::publisher_roles(ipc_topics::service_info::ServiceInfoTopic::NAME),
            [] as [&str; 0]
        );
        let sender =
            Sender::<ipc_topics::service_info::ServiceInfoTopic>::open(&node).expect("publisher");
        let receiver =
            Receiver::<ipc_topics::service_info::ServiceInfoTopic>::open(&node, RECORDER_BUFFER)
                .expect("receiver");
        sender
            .send(&ipc_types::service_info::ServiceInfo::zeroed())
            .expect("send");
        assert!(receiver.latest().expect("receive").is_some());
        drop((sender, receiver, node));
        remove_test_deployment("offpath", root);
    }

    #[test]
    fn a_request_service_created_with_room_for_two_servers_is_refused() {
        use ipc_topics::contract::RequestResponseContract;
        use ipc_topics::requests::ControllerService;
        let (node, root) = test_node("contract_rr");
        let contract = RequestResponseContract {
            max_servers: 2,
            ..RequestResponseContract::of::<ControllerService>()
        };
        let foreign = ipc_topics::requests::open_or_create_request_service::<ControllerService>(
            &node, &contract,
        )
        .expect("pre-creating exo/controller/request");
        let refusals = [
            Server::<ControllerService>::open(&node).map(|_| ()),
            Client::<ControllerService>::open(&node).map(|_| ()),
        ];
        for refusal in refusals {
            let e = refusal.expect_err("a service with 2 server slots was used");
            assert!(crate::is_ipc_refusal(&e), "{e:#}");
            let text = format!("{e:#}");
            assert!(
                text.contains("exo/controller/request (request-response)")
                    && text.contains("max_servers is 2, exo's contract says 1"),
                "{text}"
            );
        }
        drop((foreign, node));
        remove_test_deployment("contract_rr", root);
    }

    #[test]
    fn a_request_whose_client_gave_up_is_never_applied() {
        let name = format!("sc{}_", std::process::id());
        let root = std::env::temp_dir().join(format!("exo-sc-test-{}", std::process::id()));
        let settings = exo_config::IpcConfig {
            prefix: name,
            root_path: root.clone(),
        };
        let iox = iceoryx_config(&settings).expect("config");
        let node = create_node("sc_test", &iox).expect("node");
        let server = Server::<OperatorService>::open(&node).expect("server");
        let client = Client::<OperatorService>::open(&node).expect("client");
        let enable = OperatorRequest {
            kind: operator_kind::ENABLE,
            _reserved: 0,
        };

        // Nobody serves in time: the client is told there was no answer.
        assert!(client.call(enable, Duration::from_millis(5)).is_err());
        let mut applied = 0;
        server
            .serve(|_| {
                applied += 1;
                OperatorResponse::default()
            })
            .expect("serve");
        assert_eq!(applied, 0, "a request the operator saw fail was applied");

        // A client that waits is answered.
        std::thread::scope(|scope| {
            let waiting = scope.spawn(|| {
                let c = Client::<OperatorService>::open(&node).expect("client");
                c.call(enable, Duration::from_secs(5))
            });
            let started = std::time::Instant::now();
            while applied == 0 && started.elapsed() < Duration::from_secs(5) {
                server
                    .serve(|_| {
                        applied += 1;
                        OperatorResponse {
                            accepted: 1,
                            ..Default::default()
                        }
                    })
                    .expect("serve");
                std::thread::sleep(Duration::from_millis(1));
            }
            let answer = waiting.join().expect("client thread").expect("answered");
            assert_eq!(answer.accepted, 1);
        });
        assert_eq!(applied, 1);
        drop((server, client, node));
        remove_test_deployment("", root);
    }
}
