//! A connection to a running stack over iceoryx2, in two parts that are opened apart:
//! [`Observers`] (subscribers of the main topics, which never take a service's slot) and
//! [`Requests`] (operator requests, simulated inputs and fault injection, each client opened
//! only when a request of its kind is first sent; stops go over the stop services with a client
//! of their own for each request). [`Link`] holds both.
//!
//! Why: every client takes one of a request service's few slots. An observer such as
//! `exoctl status` therefore holds none, and a stop never needs one that others could hold.

use ipc_topics::StackService;
use std::cell::OnceCell;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use exo_config::IpcConfig;
use iceoryx2::node::Node;
use ipc_topics::requests::{
    ControllerService, OperatorService, SimService, SimStopService, SupervisorStopService,
};
use ipc_topics::tamper::{
    TamperControllerService, TamperEstimatorService, TamperIoService, TamperSupervisorService,
};
use ipc_topics::topics::{
    CommandTopic, EstimateTopic, GroundTruthTopic, RECORDER_BUFFER, RawTopic, SafetyStatusTopic,
};
use ipc_types::requests::{
    ControllerRequest, ControllerResponse, OperatorRequest, OperatorResponse, SimRequest,
    SimResponse, controller_kind, operator_kind, sim_kind,
};
use ipc_types::tamper::{TamperRequest, TamperResponse};
use ipc_types::{
    Command, ControlMode, Estimate, GroundTruth, MAX_JOINTS, PlantFault, RawSensors, SafetyStatus,
    ServiceId,
};
use service_common::{Client, Observer, create_node, iceoryx_config, stop_request};

/// How long exoctl waits for a service to answer a request.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);

/// Why a stop over the supervisor's stop socket failed.
#[derive(Debug)]
enum StopSocketError {
    /// Nothing was sent (no socket, no permission, no own address).
    NotSent(std::io::Error),
    /// Sent, but no answer came in time.
    NoAnswer(std::io::Error),
}

/// Sends `request` (a stop) as one datagram to the supervisor's stop socket at `socket` and
/// waits up to `timeout` for its answer, on a socket of its own bound beside it (the answer's
/// address; removed afterwards).
fn stop_over_socket(
    socket: &Path,
    request: &OperatorRequest,
    timeout: Duration,
) -> std::result::Result<OperatorResponse, StopSocketError> {
    use ipc_types::requests::stop_datagram;
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let dir = socket.parent().unwrap_or(Path::new("."));
    let own = dir.join(format!(
        "exoctl-stop-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_file(&own);
    let client = UnixDatagram::bind(&own).map_err(StopSocketError::NotSent)?;
    struct Remove<'a>(&'a Path);
    impl Drop for Remove<'_> {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(self.0);
        }
    }
    let _remove = Remove(&own);
    client
        .send_to(&stop_datagram::encode_request(request), socket)
        .map_err(StopSocketError::NotSent)?;
    let started = Instant::now();
    let mut buf = [0u8; 64];
    loop {
        let left = timeout.saturating_sub(started.elapsed());
        if left.is_zero() {
            return Err(StopSocketError::NoAnswer(
                std::io::ErrorKind::TimedOut.into(),
            ));
        }
        client
            .set_read_timeout(Some(left))
            .map_err(StopSocketError::NoAnswer)?;
        let n = client.recv(&mut buf).map_err(StopSocketError::NoAnswer)?;
        // Anything but an answer is not this one's.
        if let Some(resp) = buf.get(..n).and_then(stop_datagram::decode_response) {
            return Ok(resp);
        }
    }
}

/// One received sample of any observed topic.
#[derive(Debug, Clone, Copy)]
pub enum Observed<'a> {
    Status(&'a SafetyStatus),
    Estimate(&'a Estimate),
    Raw(&'a RawSensors),
    Command(&'a Command),
    Truth(&'a GroundTruth),
}

/// The newest sample of every observed topic.
#[derive(Debug, Clone, Default)]
pub struct Latest {
    pub status: Option<SafetyStatus>,
    pub estimate: Option<Estimate>,
    pub raw: Option<RawSensors>,
    pub command: Option<Command>,
    pub truth: Option<GroundTruth>,
}

/// Subscribers of the main topics of one deployment (its iceoryx2 prefix and root): what
/// `exoctl status`, the campaign, the demo and the tests watch. Opens no request client.
#[derive(Debug)]
pub struct Observers {
    pub iox: iceoryx2::config::Config,
    node: Node<StackService>,
    status: Observer<SafetyStatusTopic>,
    estimate: Observer<EstimateTopic>,
    raw: Observer<RawTopic>,
    command: Observer<CommandTopic>,
    truth: Observer<GroundTruthTopic>,
}

impl Observers {
    /// Fails (with `service_common::ObserverRefused`) if a topic has no observer slot left.
    pub fn open(ipc_settings: &IpcConfig) -> Result<Observers> {
        let iox = iceoryx_config(ipc_settings)?;
        let node = create_node("exoctl", &iox)?;
        Ok(Observers {
            status: Observer::open(&node, RECORDER_BUFFER)?,
            estimate: Observer::open(&node, RECORDER_BUFFER)?,
            raw: Observer::open(&node, RECORDER_BUFFER)?,
            command: Observer::open(&node, RECORDER_BUFFER)?,
            truth: Observer::open(&node, RECORDER_BUFFER)?,
            iox,
            node,
        })
    }

    /// The observers' node, for further observers.
    pub fn node(&self) -> &Node<StackService> {
        &self.node
    }

    /// Drains every observed topic into `latest`, calling `each` for every sample in arrival
    /// order per topic.
    pub fn poll(&self, latest: &mut Latest, mut each: impl FnMut(Observed<'_>)) -> Result<()> {
        self.truth.drain(|s| {
            each(Observed::Truth(s));
            latest.truth = Some(*s);
        })?;
        self.raw.drain(|s| {
            each(Observed::Raw(s));
            latest.raw = Some(*s);
        })?;
        self.estimate.drain(|s| {
            each(Observed::Estimate(s));
            latest.estimate = Some(*s);
        })?;
        self.command.drain(|s| {
            each(Observed::Command(s));
            latest.command = Some(*s);
        })?;
        self.status.drain(|s| {
            each(Observed::Status(s));
            latest.status = Some(*s);
        })?;
        Ok(())
    }

    /// Polls until `done(latest)` holds or `timeout` passes; true if it held.
    pub fn wait_until(
        &self,
        latest: &mut Latest,
        timeout: Duration,
        mut each: impl FnMut(Observed<'_>),
        mut done: impl FnMut(&Latest) -> bool,
    ) -> Result<bool> {
        let started = Instant::now();
        loop {
            self.poll(latest, &mut each)?;
            if done(latest) {
                return Ok(true);
            }
            if started.elapsed() > timeout {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// The value in `cell`, opened by `open` on first use.
fn lazy<T>(cell: &OnceCell<T>, open: impl FnOnce() -> Result<T>) -> Result<&T> {
    if let Some(value) = cell.get() {
        return Ok(value);
    }
    let value = open()?;
    Ok(cell.get_or_init(|| value))
}

/// Requests to the services of one deployment. Opening it touches no shared memory: the node
/// and each client are created when the first request that needs them is sent, and kept for
/// later requests of the same kind. A stop (disable, dead-man release, e-stop press) goes over
/// the stop service of the supervisor or the plant instead, with a client that exists only for
/// that one request, so that no other client, stalled or not, can lock it out.
#[derive(Debug)]
pub struct Requests {
    iox: iceoryx2::config::Config,
    /// The supervisor's stop socket (`supervisor::process::stop_socket_of_deployment`).
    stop_socket: PathBuf,
    node: OnceCell<Node<StackService>>,
    operator: OnceCell<Client<OperatorService>>,
    controller: OnceCell<Client<ControllerService>>,
    sim: OnceCell<Client<SimService>>,
    tamper_io: OnceCell<Client<TamperIoService>>,
    tamper_estimator: OnceCell<Client<TamperEstimatorService>>,
    tamper_controller: OnceCell<Client<TamperControllerService>>,
    tamper_supervisor: OnceCell<Client<TamperSupervisorService>>,
}

impl Requests {
    pub fn open(ipc_settings: &IpcConfig) -> Result<Requests> {
        Ok(Requests {
            iox: iceoryx_config(ipc_settings)?,
            stop_socket: supervisor::process::stop_socket_of_deployment(ipc_settings),
            node: OnceCell::new(),
            operator: OnceCell::new(),
            controller: OnceCell::new(),
            sim: OnceCell::new(),
            tamper_io: OnceCell::new(),
            tamper_estimator: OnceCell::new(),
            tamper_controller: OnceCell::new(),
            tamper_supervisor: OnceCell::new(),
        })
    }

    fn node(&self) -> Result<&Node<StackService>> {
        lazy(&self.node, || create_node("exoctl", &self.iox))
    }

    /// `cell`'s client, opened on first use.
    fn client<'a, S: ipc_topics::requests::RequestService>(
        &'a self,
        cell: &'a OnceCell<Client<S>>,
    ) -> Result<&'a Client<S>> {
        let node = self.node()?;
        lazy(cell, || Client::open(node))
    }

    /// Request kinds whose client is open (for tests: what a command took).
    pub fn open_clients(&self) -> Vec<&'static str> {
        use ipc_topics::requests::RequestService;
        fn name<S: RequestService>(cell: &OnceCell<Client<S>>) -> Option<&'static str> {
            cell.get().map(|_| S::NAME)
        }
        [
            name(&self.operator),
            name(&self.controller),
            name(&self.sim),
            name(&self.tamper_io),
            name(&self.tamper_estimator),
            name(&self.tamper_controller),
            name(&self.tamper_supervisor),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    fn operator(&self, kind: u32) -> Result<OperatorResponse> {
        let request = OperatorRequest { kind, _reserved: 0 };
        if request.is_stop() {
            // The stop socket first: it has no client slots anyone could hold, and needs no
            // shared memory. Only if the datagram cannot be sent at all (no socket there: an
            // older supervisor, or one that is not running; not this user's folder) does the
            // stop go over the stop service. A stop sent but not answered is not sent again:
            // it may have been applied.
            return match stop_over_socket(&self.stop_socket, &request, REQUEST_TIMEOUT) {
                Ok(resp) => Ok(resp),
                Err(StopSocketError::NotSent(why)) => {
                    stop_request::<SupervisorStopService>(self.node()?, request, REQUEST_TIMEOUT)
                        .with_context(|| {
                            format!(
                                "(the stop socket {} was not usable either: {why})",
                                self.stop_socket.display()
                            )
                        })
                }
                Err(StopSocketError::NoAnswer(e)) => Err(anyhow!(
                    "stop sent over {} but not answered within {:?}: {e}",
                    self.stop_socket.display(),
                    REQUEST_TIMEOUT
                )),
            };
        }
        self.client(&self.operator)?.call(request, REQUEST_TIMEOUT)
    }
    pub fn enable(&self) -> Result<OperatorResponse> {
        self.operator(operator_kind::ENABLE)
    }
    pub fn disable(&self) -> Result<OperatorResponse> {
        self.operator(operator_kind::DISABLE)
    }
    pub fn reset(&self) -> Result<OperatorResponse> {
        self.operator(operator_kind::RESET)
    }
    /// End the session: controlled stop, the arm lowered to its rest posture, relay open.
    pub fn rest(&self) -> Result<OperatorResponse> {
        self.operator(operator_kind::REST)
    }

    /// A request to the simulated plant; a stop (dead-man release, e-stop press) goes over
    /// its stop service.
    pub fn sim(&self, request: SimRequest) -> Result<SimResponse> {
        if request.is_stop() {
            return stop_request::<SimStopService>(self.node()?, request, REQUEST_TIMEOUT);
        }
        self.client(&self.sim)?.call(request, REQUEST_TIMEOUT)
    }
    pub fn deadman(&self, held: bool) -> Result<SimResponse> {
        self.sim(SimRequest {
            kind: sim_kind::DEADMAN,
            magnitude: f64::from(u8::from(held)),
            ..Default::default()
        })
    }
    pub fn estop(&self, pressed: bool) -> Result<SimResponse> {
        self.sim(SimRequest {
            kind: sim_kind::ESTOP,
            magnitude: f64::from(u8::from(pressed)),
            ..Default::default()
        })
    }
    pub fn inject(
        &self,
        fault: PlantFault,
        joint: u32,
        magnitude: f64,
        at_ns: u64,
        duration_ns: u64,
    ) -> Result<SimResponse> {
        self.sim(SimRequest {
            kind: sim_kind::INJECT,
            fault: fault.as_u32(),
            joint,
            magnitude,
            at_ns,
            duration_ns,
            ..Default::default()
        })
    }

    /// Sends a message fault to `service`'s shell (needs `sim.fault_injection` in the
    /// deployment; otherwise nobody answers).
    pub fn tamper(&self, service: ServiceId, request: TamperRequest) -> Result<TamperResponse> {
        match service {
            ServiceId::Io => self.client(&self.tamper_io)?.call(request, REQUEST_TIMEOUT),
            ServiceId::Estimator => self
                .client(&self.tamper_estimator)?
                .call(request, REQUEST_TIMEOUT),
            ServiceId::Controller => self
                .client(&self.tamper_controller)?
                .call(request, REQUEST_TIMEOUT),
            ServiceId::Supervisor => self
                .client(&self.tamper_supervisor)?
                .call(request, REQUEST_TIMEOUT),
            other => Err(anyhow!("{other} takes no message faults")),
        }
    }

    pub fn set_mode(&self, mode: ControlMode) -> Result<ControllerResponse> {
        self.client(&self.controller)?.call(
            ControllerRequest {
                kind: controller_kind::SET_MODE,
                mode: mode.as_u32(),
                ..Default::default()
            },
            REQUEST_TIMEOUT,
        )
    }

    /// Minimum-jerk move to `target` (rad, robot joint order); `duration_s` 0 lets the
    /// controller choose from the speed limits.
    pub fn move_to(
        &self,
        target: &[f64],
        duration_s: f64,
        mode: ControlMode,
    ) -> Result<ControllerResponse> {
        if target.len() > MAX_JOINTS {
            return Err(anyhow!(
                "{} joint values given; at most {MAX_JOINTS}",
                target.len()
            ));
        }
        let mut request = ControllerRequest {
            kind: controller_kind::MOVE_TO,
            mode: mode.as_u32(),
            n_joints: target.len() as u32,
            duration_s,
            ..Default::default()
        };
        request.target[..target.len()].copy_from_slice(target);
        self.client(&self.controller)?
            .call(request, REQUEST_TIMEOUT)
    }

    pub fn stop_motion(&self) -> Result<ControllerResponse> {
        self.client(&self.controller)?.call(
            ControllerRequest {
                kind: controller_kind::STOP,
                ..Default::default()
            },
            REQUEST_TIMEOUT,
        )
    }
}

/// Observers and requests of one deployment together (campaign, demo, tests).
#[derive(Debug)]
pub struct Link {
    pub iox: iceoryx2::config::Config,
    pub observers: Observers,
    pub requests: Requests,
}

impl Link {
    pub fn open(ipc_settings: &IpcConfig) -> Result<Link> {
        let observers = Observers::open(ipc_settings)?;
        Ok(Link {
            iox: observers.iox.clone(),
            requests: Requests::open(ipc_settings)?,
            observers,
        })
    }

    pub fn node(&self) -> &Node<StackService> {
        self.observers.node()
    }
    pub fn poll(&self, latest: &mut Latest, each: impl FnMut(Observed<'_>)) -> Result<()> {
        self.observers.poll(latest, each)
    }
    pub fn wait_until(
        &self,
        latest: &mut Latest,
        timeout: Duration,
        each: impl FnMut(Observed<'_>),
        done: impl FnMut(&Latest) -> bool,
    ) -> Result<bool> {
        self.observers.wait_until(latest, timeout, each, done)
    }
    pub fn enable(&self) -> Result<OperatorResponse> {
        self.requests.enable()
    }
    pub fn disable(&self) -> Result<OperatorResponse> {
        self.requests.disable()
    }
    /// End the session: controlled stop, the arm lowered to its rest posture, relay open.
    pub fn rest(&self) -> Result<OperatorResponse> {
        self.requests.rest()
    }
    pub fn reset(&self) -> Result<OperatorResponse> {
        self.requests.reset()
    }
    pub fn sim(&self, request: SimRequest) -> Result<SimResponse> {
        self.requests.sim(request)
    }
    pub fn deadman(&self, held: bool) -> Result<SimResponse> {
        self.requests.deadman(held)
    }
    pub fn estop(&self, pressed: bool) -> Result<SimResponse> {
        self.requests.estop(pressed)
    }
    pub fn inject(
        &self,
        fault: PlantFault,
        joint: u32,
        magnitude: f64,
        at_ns: u64,
        duration_ns: u64,
    ) -> Result<SimResponse> {
        self.requests
            .inject(fault, joint, magnitude, at_ns, duration_ns)
    }
    pub fn tamper(&self, service: ServiceId, request: TamperRequest) -> Result<TamperResponse> {
        self.requests.tamper(service, request)
    }
    pub fn set_mode(&self, mode: ControlMode) -> Result<ControllerResponse> {
        self.requests.set_mode(mode)
    }
    pub fn move_to(
        &self,
        target: &[f64],
        duration_s: f64,
        mode: ControlMode,
    ) -> Result<ControllerResponse> {
        self.requests.move_to(target, duration_s, mode)
    }
    pub fn stop_motion(&self) -> Result<ControllerResponse> {
        self.requests.stop_motion()
    }
}

#[cfg(test)]
mod tests {
    use ipc_topics::requests::RequestService;
    use service_common::{Server, client_count};

    use super::*;

    fn clients<S: RequestService>(node: &Node<StackService>) -> usize {
        client_count::<S>(node).unwrap_or(usize::MAX)
    }

    fn all_clients(node: &Node<StackService>) -> [usize; 5] {
        [
            clients::<OperatorService>(node),
            clients::<SupervisorStopService>(node),
            clients::<ControllerService>(node),
            clients::<SimService>(node),
            clients::<SimStopService>(node),
        ]
    }

    #[test]
    fn observing_opens_no_client_and_a_stop_keeps_none() {
        let settings = IpcConfig {
            prefix: format!("link{}_", std::process::id()),
            root_path: std::env::temp_dir().join(format!("exo-link-test-{}", std::process::id())),
        };
        let iox = iceoryx_config(&settings).expect("config");
        let probe = create_node("probe", &iox).expect("node");
        let link = Link::open(&settings).expect("link");
        assert_eq!(all_clients(&probe), [0; 5], "observing took a client");
        assert!(link.requests.open_clients().is_empty());

        // A disable answered by a supervisor's stop service leaves no client behind.
        let answered = std::sync::atomic::AtomicBool::new(false);
        let serving = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|scope| {
            scope.spawn(|| {
                let node = create_node("stop_server", &iox).expect("node");
                let server = Server::<SupervisorStopService>::open(&node).expect("server");
                serving.store(true, std::sync::atomic::Ordering::Relaxed);
                let started = Instant::now();
                while !answered.load(std::sync::atomic::Ordering::Relaxed)
                    && started.elapsed() < Duration::from_secs(20)
                {
                    server
                        .serve(|req| OperatorResponse {
                            accepted: u32::from(req.is_stop()),
                            ..Default::default()
                        })
                        .expect("serve");
                    std::thread::sleep(Duration::from_millis(1));
                }
            });
            // The stop goes to a server that exists (on a loaded machine creating it can take
            // longer than a request's timeout); bounded like the server's loop.
            let started = Instant::now();
            while !serving.load(std::sync::atomic::Ordering::Relaxed)
                && started.elapsed() < Duration::from_secs(20)
            {
                std::thread::sleep(Duration::from_millis(1));
            }
            let r = link.disable();
            answered.store(true, std::sync::atomic::Ordering::Relaxed);
            assert_eq!(r.expect("disable answered").accepted, 1);
        });
        assert_eq!(all_clients(&probe), [0; 5], "the stop kept its client");
        assert!(link.requests.open_clients().is_empty());
        drop((link, probe));
        let _ = std::fs::remove_dir_all(&settings.root_path);
        service_common::remove_shared_memory_of(&settings.prefix);
    }
}
