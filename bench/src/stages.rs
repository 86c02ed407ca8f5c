//! The five stages of the cycle for the in-house variants (b) and (c): the real step functions
//! (`IoCore`, `Estimator`, `Controller`, `Supervisor`, `Plant`) in loops that follow each
//! service's `main.rs` in real-time mode line for line — the same waits, deadlines, drains and
//! order within the cycle (ARCHITECTURE.md "Order within cycle n") — over any [`Transport`].
//!
//! Where a service serves operator requests, the stage asks [`crate::exercise`] instead: the
//! same requests the driver of variant (a) sends over iceoryx2, a few per second.

use std::time::Duration;

use anyhow::Result;
use controller::Controller;
use estimator::Estimator;
use exo_config::LoadedConfig;
use io::IoCore;
use ipc_types::requests::{SimRequest, sim_kind};
use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, HwSensors, RawSensors, SafetyOutputs, SafetyState,
    SafetyStatus,
};
use robot_model::Patient;
use service_common::{monotonic_ns, sleep_until_ns};
use sim_plant::Plant;
use supervisor::{Supervisor, SupervisorInputs};

use crate::exercise::{Exercise, SafetyOperator};
use crate::ports::{Net, Role, RxPort, TopicId, Transport, TxPort};

/// How long a stage waits for its input before it looks at `stop` again (as the services).
pub const IDLE_WAIT: Duration = Duration::from_millis(100);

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
            sensors: net.tx(TopicId::Hw)?,
            clock: net.tx(TopicId::Clock)?,
        })
    }
}

impl<X: Transport> IoPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(IoPorts {
            hw: net.rx(TopicId::Hw, Role::Io)?,
            command: net.rx(TopicId::Command, Role::Io)?,
            status: net.rx(TopicId::Status, Role::Io)?,
            raw: net.tx(TopicId::Raw)?,
            amp: net.tx(TopicId::Amp)?,
        })
    }
}

impl<X: Transport> EstimatorPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(EstimatorPorts {
            raw: net.rx(TopicId::Raw, Role::Estimator)?,
            estimate: net.tx(TopicId::Estimate)?,
        })
    }
}

impl<X: Transport> ControllerPorts<X> {
    pub fn open<N: Net<X = X>>(net: &mut N) -> Result<Self> {
        Ok(ControllerPorts {
            estimate: net.rx(TopicId::Estimate, Role::Controller)?,
            status: net.rx(TopicId::Status, Role::Controller)?,
            command: net.tx(TopicId::Command)?,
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
            status: net.tx(TopicId::Status)?,
            outputs: net.tx(TopicId::SafetyOut)?,
        })
    }
}

/// sim_plant in real time (services/sim_plant/src/main.rs): absolute-deadline pacing on
/// CLOCK_MONOTONIC, sensors and clock at t_n, outputs collected at t_n + period. The
/// dead-man is held from the start (the operator's hand).
pub fn plant_stage<X: Transport>(
    ports: &PlantPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let patient = Patient {
        height_m: cfg.patient.height_m,
        mass_kg: cfg.patient.mass_kg,
    };
    let mut plant = Plant::new(
        &loaded.robot,
        &patient,
        &cfg.plant,
        period_ns,
        monotonic_ns() + period_ns,
        cfg.sim.seed,
        service_common::instance_id(),
    );
    plant.apply_request(&SimRequest {
        kind: sim_kind::DEADMAN,
        magnitude: 1.0,
        ..Default::default()
    });
    while !stop() {
        let cycle_t = plant.t_ns();
        sleep_until_ns(cycle_t);
        ports.sensors.send(&plant.sensors())?;
        ports.clock.send(&plant.tick())?;
        // Outputs for this cycle must be there before the next sample instant.
        sleep_until_ns(cycle_t + period_ns);
        let mut amp: Option<AmpOutputs> = None;
        let mut safety: Option<SafetyOutputs> = None;
        ports.amp.drain(|a| {
            if a.header.t_ns == cycle_t {
                amp = Some(*a);
            }
        })?;
        ports.safety.drain(|s| {
            if s.header.t_ns == cycle_t {
                safety = Some(*s);
            }
        })?;
        plant.step(amp.as_ref(), safety.as_ref());
        // The real plant publishes its ground truth every cycle; the work stays, the
        // benchmark has no consumer for it.
        std::hint::black_box(plant.truth());
    }
    Ok(())
}

/// io in real time (services/io/src/main.rs with the sim backend inlined): read the newest
/// hardware sample, convert and publish raw, wait for the command of this cycle until 0.9
/// period, write the amplifiers gated by the supervisor's status of the previous cycle.
pub fn io_stage<X: Transport>(
    ports: &IoPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let output_deadline_ns = period_ns * 9 / 10;
    let mut core = IoCore::new(
        &loaded.robot,
        &cfg.io,
        period_ns,
        service_common::instance_id(),
    );
    let mut status: Option<SafetyStatus> = None;
    let mut early_status: Option<SafetyStatus> = None;
    let mut last_t_ns = 0;
    while !stop() {
        let mut hw = ports.hw.latest()?;
        if hw.is_none() {
            ports.hw.wait(IDLE_WAIT)?;
            hw = ports.hw.latest()?;
        }
        let Some(hw) = hw else {
            continue;
        };
        last_t_ns = hw.header.t_ns;
        let Some(raw) = core.convert(&hw) else {
            continue;
        };
        ports.raw.send(&raw)?;

        let cycle_t = raw.header.t_ns;
        if let Some(s) = early_status.filter(|s| s.header.t_ns < cycle_t) {
            status = Some(s);
            early_status = None;
        }
        let deadline = cycle_t + output_deadline_ns;
        let mut command: Option<Command> = None;
        loop {
            ports.command.drain(|c| {
                if c.header.t_ns == cycle_t {
                    command = Some(*c);
                }
            })?;
            ports.status.drain(|s| {
                if s.header.t_ns < cycle_t {
                    status = Some(*s);
                } else {
                    early_status = Some(*s);
                }
            })?;
            let now = monotonic_ns();
            if command.is_some() || now >= deadline || stop() {
                break;
            }
            ports.command.wait(Duration::from_nanos(deadline - now))?;
        }
        let out = core.output(cycle_t, command.as_ref(), status.as_ref());
        ports.amp.send(&out)?;
    }
    let mut off = AmpOutputs::zeroed();
    off.header.t_ns = last_t_ns.saturating_add(period_ns);
    ports.amp.send(&off)
}

/// The estimator (services/estimator/src/main.rs): every raw sample through the filters,
/// the newest estimate published.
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
    while !stop() {
        ports.raw.wait(IDLE_WAIT)?;
        let mut newest: Option<Estimate> = None;
        ports.raw.drain(|raw| newest = Some(core.step(raw)))?;
        if let Some(estimate) = newest {
            ports.estimate.send(&estimate)?;
        }
    }
    Ok(())
}

/// The controller (services/controller/src/main.rs): woken by the estimate, reads the newest
/// status, steps, publishes; then the operator's requests (here: the exercise's moves).
pub fn controller_stage<X: Transport>(
    ports: &ControllerPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let patient = Patient {
        height_m: cfg.patient.height_m,
        mass_kg: cfg.patient.mass_kg,
    };
    let model = loaded.robot.with_patient(&patient);
    let mut core = Controller::new(
        &model,
        &cfg.controller,
        cfg.cycle.period_ns(),
        service_common::instance_id(),
    );
    let mut exercise = Exercise::new(loaded.robot.dof());
    let mut status: Option<SafetyStatus> = None;
    let mut last_estimate: Option<Estimate> = None;
    while !stop() {
        ports.estimate.wait(IDLE_WAIT)?;
        if let Some(s) = ports.status.latest()? {
            status = Some(s);
        }
        if let Some(estimate) = ports.estimate.latest()? {
            let command = core.step(&estimate, status.as_ref());
            ports.command.send(&command)?;
            last_estimate = Some(estimate);
        }
        if let Some(est) = &last_estimate {
            let t = est.header.t_ns;
            let enabled = status.is_some_and(|s| s.safety_state() == Some(SafetyState::Enabled));
            if let Some(request) = exercise.request(enabled, t) {
                let response = core.handle_request(&request, last_estimate.as_ref());
                exercise.answered(t, &response);
            }
        }
    }
    Ok(())
}

/// The supervisor (services/supervisor/src/main.rs): woken by the plant's clock, gathers raw,
/// estimate and command of the cycle until 0.7 period, steps, publishes status first and then
/// the relay/watchdog outputs. The operator's requests (enable, reset) come where the service
/// serves requests.
pub fn supervisor_stage<X: Transport>(
    ports: &SupervisorPorts<X>,
    loaded: &LoadedConfig,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let input_deadline_ns = period_ns * 7 / 10;
    let patient = Patient {
        height_m: cfg.patient.height_m,
        mass_kg: cfg.patient.mass_kg,
    };
    let mut core = Supervisor::new(
        &loaded.robot,
        &patient,
        &cfg.supervisor,
        &cfg.controller.patient_soft_rom(&loaded.robot),
        period_ns,
        service_common::instance_id(),
        &supervisor::RestoredState::FirstStart,
    );
    let mut operator = SafetyOperator::default();
    let mut raw: Option<RawSensors> = None;
    let mut estimate: Option<Estimate> = None;
    let mut command: Option<Command> = None;
    while !stop() {
        if !ports.clock.wait(IDLE_WAIT)? {
            continue;
        }
        let Some(tick) = ports.clock.latest()? else {
            continue;
        };
        let mut now = tick.header.t_ns;
        let deadline = now + input_deadline_ns;
        loop {
            if let Some(r) = ports.raw.latest()? {
                raw = Some(r);
            }
            if let Some(e) = ports.estimate.latest()? {
                estimate = Some(e);
            }
            if let Some(c) = ports.command.latest()? {
                command = Some(c);
            }
            let complete = [
                raw.map(|r| r.header.t_ns),
                estimate.map(|e| e.header.t_ns),
                command.map(|c| c.header.t_ns),
            ]
            .iter()
            .all(|t| *t == Some(now));
            let wall = monotonic_ns();
            if complete || wall >= deadline || stop() {
                break;
            }
            ports.command.wait(Duration::from_nanos(deadline - wall))?;
        }
        if let Some(newer) = ports.clock.latest()? {
            now = now.max(newer.header.t_ns);
        }
        if let Some(request) = operator.request(Some(core.state()), now) {
            core.handle_request(&request, now);
        }
        let inputs = SupervisorInputs {
            raw: raw.as_ref(),
            estimate: estimate.as_ref(),
            command: command.as_ref(),
            recorder: None,
        };
        let out = core.step(&inputs, now);
        ports.status.send(&out.status)?;
        ports.outputs.send(&out.outputs)?;
    }
    Ok(())
}
