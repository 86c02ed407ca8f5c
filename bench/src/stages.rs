//! The five stages of the cycle for the in-house variants (b) and (c): each service's own loop
//! (`sim_plant::cycle`, `io::cycle`, `estimator::cycle`, `controller::cycle`,
//! `supervisor::cycle`) in real-time mode, over any [`Transport`] — the loops the services run,
//! not copies of them.
//!
//! Where a service serves operator requests, the stage's shell asks [`crate::exercise`]
//! instead: the same requests the driver of variant (a) sends over iceoryx2, a few per second.
//! What only a service process has (presence, fault injection, audit records, the state file)
//! is not in the stages: none of it is on the critical chain.

use anyhow::Result;
use controller::Controller;
use controller::cycle::{ControllerPorts as ControllerCyclePorts, ControllerShell};
use cycle::{Shell, TxPort};
use estimator::Estimator;
use estimator::cycle::EstimatorPorts as EstimatorCyclePorts;
use exo_config::LoadedConfig;
use io::IoCore;
use io::cycle::IoPorts as IoCyclePorts;
use io::hardware::{HardwareBackend, SimBackend};
use ipc_types::requests::{SimRequest, sim_kind};
use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, HwSensors, RawSensors, SafetyOutputs, SafetyState,
    SafetyStatus,
};
use service_common::MonotonicClock;
use sim_plant::Plant;
use sim_plant::cycle::{Pace, PlantPorts as PlantCyclePorts, PlantShell};
use supervisor::Supervisor;
use supervisor::cycle::{SupervisorPorts as SupervisorCyclePorts, SupervisorShell};

use crate::exercise::{Exercise, SafetyOperator};
use crate::ports::{Net, Role, TopicId, Transport};

/// sim_plant's ports.
#[derive(Debug)]
pub struct PlantPorts<X: Transport> {
    pub sensors: X::Tx<HwSensors>,
    pub clock: X::Tx<ClockTick>,
    pub amp: X::Rx<AmpOutputs>,
    pub safety: X::Rx<SafetyOutputs>,
}

/// io's ports.
#[derive(Debug)]
pub struct IoPorts<X: Transport> {
    pub hw: X::Rx<HwSensors>,
    pub raw: X::Tx<RawSensors>,
    pub command: X::Rx<Command>,
    pub status: X::Rx<SafetyStatus>,
    pub amp: X::Tx<AmpOutputs>,
}

/// The estimator's ports.
#[derive(Debug)]
pub struct EstimatorPorts<X: Transport> {
    pub raw: X::Rx<RawSensors>,
    pub estimate: X::Tx<Estimate>,
}

/// The controller's ports.
#[derive(Debug)]
pub struct ControllerPorts<X: Transport> {
    pub estimate: X::Rx<Estimate>,
    pub status: X::Rx<SafetyStatus>,
    pub command: X::Tx<Command>,
}

/// The supervisor's ports.
#[derive(Debug)]
pub struct SupervisorPorts<X: Transport> {
    pub clock: X::Rx<ClockTick>,
    pub raw: X::Rx<RawSensors>,
    pub estimate: X::Rx<Estimate>,
    pub command: X::Rx<Command>,
    pub status: X::Tx<SafetyStatus>,
    pub outputs: X::Tx<SafetyOutputs>,
}

impl<X: Transport> PlantPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(PlantPorts {
            amp: net.rx(TopicId::Amp, Role::SimPlant)?,
            safety: net.rx(TopicId::SafetyOut, Role::SimPlant)?,
            sensors: net.tx(TopicId::Hw, Role::SimPlant)?,
            clock: net.tx(TopicId::Clock, Role::SimPlant)?,
        })
    }
}

impl<X: Transport> IoPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(IoPorts {
            hw: net.rx(TopicId::Hw, Role::Io)?,
            command: net.rx(TopicId::Command, Role::Io)?,
            status: net.rx(TopicId::Status, Role::Io)?,
            raw: net.tx(TopicId::Raw, Role::Io)?,
            amp: net.tx(TopicId::Amp, Role::Io)?,
        })
    }
}

impl<X: Transport> EstimatorPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(EstimatorPorts {
            raw: net.rx(TopicId::Raw, Role::Estimator)?,
            estimate: net.tx(TopicId::Estimate, Role::Estimator)?,
        })
    }
}

impl<X: Transport> ControllerPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(ControllerPorts {
            estimate: net.rx(TopicId::Estimate, Role::Controller)?,
            status: net.rx(TopicId::Status, Role::Controller)?,
            command: net.tx(TopicId::Command, Role::Controller)?,
        })
    }
}

impl<X: Transport> SupervisorPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(SupervisorPorts {
            clock: net.rx(TopicId::Clock, Role::Supervisor)?,
            raw: net.rx(TopicId::Raw, Role::Supervisor)?,
            estimate: net.rx(TopicId::Estimate, Role::Supervisor)?,
            command: net.rx(TopicId::Command, Role::Supervisor)?,
            status: net.tx(TopicId::Status, Role::Supervisor)?,
            outputs: net.tx(TopicId::SafetyOut, Role::Supervisor)?,
        })
    }
}

/// A stage's shell: it stops when the benchmark says so and does nothing else.
struct Stops<'a>(&'a dyn Fn() -> bool);

impl Shell for Stops<'_> {
    fn stop(&self) -> bool {
        (self.0)()
    }
}

/// A topic nobody subscribes to: the plant's ground truth, which the benchmark does not read
/// (the plant still computes it every cycle).
struct Unsubscribed;

impl<T> TxPort<T> for Unsubscribed {
    fn send(&self, _value: &T) -> Result<()> {
        Ok(())
    }
}

/// The plant's shell: no requests; the dead-man is held from the start (the operator's hand).
impl PlantShell for Stops<'_> {
    fn serve_requests(&mut self, _plant: &mut Plant) -> Result<()> {
        Ok(())
    }
}

/// sim_plant in real time: absolute-deadline pacing on CLOCK_MONOTONIC, sensors and clock at
/// t_n, outputs collected at t_n + period.
pub fn plant_stage<X: Transport>(
    ports: &PlantPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let patient = cfg.patient.model();
    let mut plant = Plant::new(
        &loaded.robot,
        &patient,
        &cfg.plant,
        period_ns,
        service_common::monotonic_ns() + period_ns,
        cfg.sim.seed,
        service_common::instance_id(),
    );
    plant.apply_request(&SimRequest {
        kind: sim_kind::DEADMAN,
        magnitude: 1.0,
        ..Default::default()
    });
    let cycle_ports = PlantCyclePorts {
        sensors: &ports.sensors,
        clock: &ports.clock,
        truth: &Unsubscribed,
        amp: &ports.amp,
        safety: &ports.safety,
    };
    sim_plant::cycle::run(
        &mut plant,
        cycle_ports,
        Pace::RealTime,
        &MonotonicClock,
        &mut Stops(stop),
    )
}

/// io with the simulated robot's backend, as the service runs it.
pub fn io_stage<X: Transport>(
    ports: &IoPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let mut core = IoCore::new(
        &loaded.robot,
        &cfg.io,
        period_ns,
        service_common::instance_id(),
    );
    let mut backend = SimBackend::new(&ports.hw, &ports.amp, period_ns);
    let cycle_ports = IoCyclePorts {
        raw: &ports.raw,
        command: &ports.command,
        status: &ports.status,
    };
    let result = io::cycle::run(
        &mut core,
        &mut backend,
        cycle_ports,
        io::cycle::output_deadline(period_ns),
        &MonotonicClock,
        &mut Stops(stop),
    );
    let disabled = backend.disable();
    result.and(disabled)
}

/// The estimator, as the service runs it.
pub fn estimator_stage<X: Transport>(
    ports: &EstimatorPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let mut core = Estimator::new(
        &loaded.robot,
        &cfg.estimator,
        cfg.cycle.period_ns(),
        service_common::instance_id(),
    );
    let cycle_ports = EstimatorCyclePorts {
        raw: &ports.raw,
        estimate: &ports.estimate,
    };
    estimator::cycle::run(&mut core, cycle_ports, &MonotonicClock, &mut Stops(stop))
}

/// The controller's shell in the benchmark: the exercise's moves as the operator's requests.
struct ExerciseShell<'a> {
    stop: Stops<'a>,
    exercise: Exercise,
}

impl Shell for ExerciseShell<'_> {
    fn stop(&self) -> bool {
        self.stop.stop()
    }
}

impl ControllerShell for ExerciseShell<'_> {
    fn serve_requests(
        &mut self,
        core: &mut Controller,
        last_estimate: Option<&Estimate>,
        status: Option<&SafetyStatus>,
    ) -> Result<()> {
        if let Some(est) = last_estimate {
            let t = est.header.t_ns;
            let enabled = status.is_some_and(|s| s.safety_state() == Some(SafetyState::Enabled));
            if let Some(request) = self.exercise.request(enabled, t) {
                let response = core.handle_request(&request, last_estimate);
                self.exercise.answered(t, &response);
            }
        }
        Ok(())
    }
}

/// The controller, as the service runs it; the exercise's moves are its requests.
pub fn controller_stage<X: Transport>(
    ports: &ControllerPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let mut core = Controller::for_deployment(cfg, &loaded.robot, service_common::instance_id());
    let mut shell = ExerciseShell {
        stop: Stops(stop),
        exercise: Exercise::new(loaded.robot.dof()),
    };
    let cycle_ports = ControllerCyclePorts {
        estimate: &ports.estimate,
        status: &ports.status,
        command: &ports.command,
    };
    controller::cycle::run(&mut core, cycle_ports, &MonotonicClock, &mut shell)
}

/// The supervisor's shell in the benchmark: the operator enables (and resets after a fault).
struct OperatorShell<'a> {
    stop: Stops<'a>,
    operator: SafetyOperator,
}

impl Shell for OperatorShell<'_> {
    fn stop(&self) -> bool {
        self.stop.stop()
    }
}

impl SupervisorShell for OperatorShell<'_> {
    fn serve_requests(&mut self, core: &mut Supervisor, t_ns: u64) -> Result<()> {
        if let Some(request) = self.operator.request(Some(core.state()), t_ns) {
            core.handle_request(&request, t_ns);
        }
        Ok(())
    }
}

/// No recorder in the in-house variants: nothing is ever published on its heartbeat.
struct Silent;

impl<T: Copy> cycle::RxPort<T> for Silent {
    fn wait(&self, _timeout: std::time::Duration) -> Result<bool> {
        Ok(false)
    }

    fn drain(&self, _f: &mut dyn FnMut(&T)) -> Result<usize> {
        Ok(0)
    }
}

/// The supervisor, as the service runs it, woken by the plant's clock.
pub fn supervisor_stage<X: Transport>(
    ports: &SupervisorPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let mut core = Supervisor::for_deployment(
        cfg,
        &loaded.robot,
        service_common::instance_id(),
        &supervisor::RestoredState::FirstStart,
    );
    let mut shell = OperatorShell {
        stop: Stops(stop),
        operator: SafetyOperator::default(),
    };
    let cycle_ports = SupervisorCyclePorts {
        clock: &ports.clock,
        raw: &ports.raw,
        estimate: &ports.estimate,
        command: &ports.command,
        recorder: &Silent,
        status: &ports.status,
        outputs: &ports.outputs,
    };
    supervisor::cycle::run(
        &mut core,
        cycle_ports,
        supervisor::cycle::input_deadline(period_ns),
        period_ns,
        &MonotonicClock,
        &mut shell,
    )
}
