//! A connection to a running stack over iceoryx2: operator requests, simulated inputs, and
//! observers of every topic.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use exo_config::IpcConfig;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::requests::{
    ControllerRequest, ControllerResponse, ControllerService, OperatorRequest, OperatorResponse,
    OperatorService, SimRequest, SimResponse, SimService, controller_kind, operator_kind, sim_kind,
};
use ipc_types::tamper::{
    TamperControllerService, TamperEstimatorService, TamperIoService, TamperRequest,
    TamperResponse, TamperSupervisorService,
};
use ipc_types::topics::{
    CommandTopic, EstimateTopic, GroundTruthTopic, RECORDER_BUFFER, RawTopic, SafetyStatusTopic,
};
use ipc_types::{
    Command, ControlMode, Estimate, GroundTruth, MAX_JOINTS, PlantFault, RawSensors, SafetyStatus,
    ServiceId,
};
use service_common::{Client, Receiver, create_node, iceoryx_config};

/// How long exoctl waits for a service to answer a request.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);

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

/// A connection to the stack of one deployment (its iceoryx2 prefix and root).
#[derive(Debug)]
pub struct Link {
    pub iox: iceoryx2::config::Config,
    node: Node<ipc::Service>,
    operator: Client<OperatorService>,
    controller: Client<ControllerService>,
    sim: Client<SimService>,
    tamper_io: Client<TamperIoService>,
    tamper_estimator: Client<TamperEstimatorService>,
    tamper_controller: Client<TamperControllerService>,
    tamper_supervisor: Client<TamperSupervisorService>,
    status: Receiver<SafetyStatusTopic>,
    estimate: Receiver<EstimateTopic>,
    raw: Receiver<RawTopic>,
    command: Receiver<CommandTopic>,
    truth: Receiver<GroundTruthTopic>,
}

impl Link {
    pub fn open(ipc_settings: &IpcConfig) -> Result<Link> {
        let iox = iceoryx_config(ipc_settings)?;
        let node = create_node("exoctl", &iox)?;
        Ok(Link {
            operator: Client::open(&node)?,
            controller: Client::open(&node)?,
            sim: Client::open(&node)?,
            tamper_io: Client::open(&node)?,
            tamper_estimator: Client::open(&node)?,
            tamper_controller: Client::open(&node)?,
            tamper_supervisor: Client::open(&node)?,
            status: Receiver::open(&node, RECORDER_BUFFER)?,
            estimate: Receiver::open(&node, RECORDER_BUFFER)?,
            raw: Receiver::open(&node, RECORDER_BUFFER)?,
            command: Receiver::open(&node, RECORDER_BUFFER)?,
            truth: Receiver::open(&node, RECORDER_BUFFER)?,
            iox,
            node,
        })
    }

    pub fn node(&self) -> &Node<ipc::Service> {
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

    fn operator(&self, kind: u32) -> Result<OperatorResponse> {
        self.operator
            .call(OperatorRequest { kind, _reserved: 0 }, REQUEST_TIMEOUT)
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

    pub fn sim(&self, request: SimRequest) -> Result<SimResponse> {
        self.sim.call(request, REQUEST_TIMEOUT)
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
            ServiceId::Io => self.tamper_io.call(request, REQUEST_TIMEOUT),
            ServiceId::Estimator => self.tamper_estimator.call(request, REQUEST_TIMEOUT),
            ServiceId::Controller => self.tamper_controller.call(request, REQUEST_TIMEOUT),
            ServiceId::Supervisor => self.tamper_supervisor.call(request, REQUEST_TIMEOUT),
            other => Err(anyhow!("{other} takes no message faults")),
        }
    }

    pub fn set_mode(&self, mode: ControlMode) -> Result<ControllerResponse> {
        self.controller.call(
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
        self.controller.call(request, REQUEST_TIMEOUT)
    }

    pub fn stop_motion(&self) -> Result<ControllerResponse> {
        self.controller.call(
            ControllerRequest {
                kind: controller_kind::STOP,
                ..Default::default()
            },
            REQUEST_TIMEOUT,
        )
    }
}
