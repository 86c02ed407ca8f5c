//! Typed ports over the services defined in `ipc_types`: a [`Sender`] publishes and notifies, a
//! [`Receiver`] waits and drains, [`Server`] and [`Client`] carry operator requests.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use iceoryx2::node::Node;
use iceoryx2::port::client::Client as IoxClient;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::server::Server as IoxServer;
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::{BackpressureStrategy, ipc};
use iceoryx2::service::port_factory::server::ServerCreateError;
use ipc_types::requests::{RequestService, open_request_service};
use ipc_types::topics::{Topic, open_topic};

use crate::cleanup_dead_nodes;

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
    publisher: Publisher<ipc::Service, T::Payload, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<T: Topic> Sender<T> {
    /// Opens the topic and creates its publisher. Fails with [`PortRefused`] if another live
    /// process already publishes on it.
    pub fn open(node: &Node<ipc::Service>) -> Result<Self> {
        let services = open_topic::<T>(node)?;
        let started = Instant::now();
        let publisher = loop {
            match services
                .data
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
            {
                Ok(p) => break p,
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                    if started.elapsed() > PORT_RETRY {
                        return Err(PortRefused { service: T::NAME }.into());
                    }
                    cleanup_dead_nodes(node.config());
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => return Err(anyhow!("creating publisher of {}: {e:?}", T::NAME)),
            }
        };
        let notifier = services
            .event
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("creating notifier of {}: {e:?}", T::NAME))?;
        Ok(Self {
            publisher,
            notifier,
        })
    }

    /// Writes `value` into shared memory (zero-copy loan), sends it and wakes the listeners.
    pub fn send(&self, value: &T::Payload) -> Result<()> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow!("loan on {}: {e:?}", T::NAME))?;
        sample
            .write_payload(*value)
            .send()
            .map_err(|e| anyhow!("send on {}: {e:?}", T::NAME))?;
        self.notifier
            .notify()
            .map_err(|e| anyhow!("notify on {}: {e:?}", T::NAME))?;
        Ok(())
    }
}

/// Subscriber of topic `T` with a listener on its event service.
#[derive(Debug)]
pub struct Receiver<T: Topic> {
    subscriber: Subscriber<ipc::Service, T::Payload, ()>,
    listener: Listener<ipc::Service>,
}

impl<T: Topic> Receiver<T> {
    /// Opens the topic with a subscriber buffer of `buffer` samples
    /// (`ipc_types::topics::CONTROL_BUFFER` on the control path, `RECORDER_BUFFER` for
    /// observers that must not lose samples).
    pub fn open(node: &Node<ipc::Service>, buffer: usize) -> Result<Self> {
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
                Err(e) => return Err(anyhow!("creating subscriber of {}: {e:?}", T::NAME)),
            }
        };
        let listener = services
            .event
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("creating listener of {}: {e:?}", T::NAME))?;
        Ok(Self {
            subscriber,
            listener,
        })
    }

    /// Calls `f` with every sample received since the last call, oldest first.
    pub fn drain(&self, mut f: impl FnMut(&T::Payload)) -> Result<usize> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| anyhow!("receive on {}: {e:?}", T::NAME))?
        {
            f(sample.payload());
            n += 1;
        }
        Ok(n)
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
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(n) => Ok(n > 0),
            Err(ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(anyhow!("waiting on {}: {e:?}", T::NAME)),
        }
    }

    /// Consumes pending notifications without waiting.
    pub fn clear_notifications(&self) -> Result<()> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| anyhow!("waiting on {}: {e:?}", T::NAME))?;
        Ok(())
    }
}

/// The one server of request service `S`.
#[derive(Debug)]
pub struct Server<S: RequestService> {
    server: IoxServer<ipc::Service, S::Request, (), S::Response, ()>,
}

impl<S: RequestService> Server<S> {
    pub fn open(node: &Node<ipc::Service>) -> Result<Self> {
        let factory = open_request_service::<S>(node)?;
        let started = Instant::now();
        let server = loop {
            match factory.server_builder().create() {
                Ok(s) => break s,
                Err(ServerCreateError::ExceedsMaxSupportedServers) => {
                    if started.elapsed() > PORT_RETRY {
                        return Err(PortRefused { service: S::NAME }.into());
                    }
                    cleanup_dead_nodes(node.config());
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => return Err(anyhow!("creating server of {}: {e:?}", S::NAME)),
            }
        };
        Ok(Self { server })
    }

    /// Answers every pending request with `f`. Returns how many were handled. A request whose
    /// client has already given up (it was told "no answer") is dropped unapplied: an operator
    /// who saw a request fail must not have it take effect later.
    pub fn serve(&self, mut f: impl FnMut(&S::Request) -> S::Response) -> Result<usize> {
        let mut n = 0;
        while let Some(active) = self
            .server
            .receive()
            .map_err(|e| anyhow!("receive on {}: {e:?}", S::NAME))?
        {
            if !active.is_connected() {
                continue;
            }
            let response = f(active.payload());
            // A client that gave up has no one to answer; that is not our failure.
            let _ = active.send_copy(response);
            n += 1;
        }
        Ok(n)
    }
}

/// A client of request service `S` (exoctl, tests).
#[derive(Debug)]
pub struct Client<S: RequestService> {
    client: IoxClient<ipc::Service, S::Request, (), S::Response, ()>,
}

impl<S: RequestService> Client<S> {
    pub fn open(node: &Node<ipc::Service>) -> Result<Self> {
        let factory = open_request_service::<S>(node)?;
        let client = factory
            .client_builder()
            .create()
            .map_err(|e| anyhow!("creating client of {}: {e:?}", S::NAME))?;
        Ok(Self { client })
    }

    /// Sends `request` and waits up to `timeout` for the answer.
    pub fn call(&self, request: S::Request, timeout: Duration) -> Result<S::Response> {
        let pending = self
            .client
            .send_copy(request)
            .map_err(|e| anyhow!("sending request to {}: {e:?}", S::NAME))?;
        let started = Instant::now();
        loop {
            if let Some(response) = pending
                .receive()
                .map_err(|e| anyhow!("receiving answer from {}: {e:?}", S::NAME))?
            {
                return Ok(*response.payload());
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

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use ipc_types::requests::{OperatorRequest, OperatorResponse, OperatorService, operator_kind};

    use super::{Client, Server};
    use crate::{create_node, iceoryx_config};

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
        let _ = std::fs::remove_dir_all(root);
    }
}
