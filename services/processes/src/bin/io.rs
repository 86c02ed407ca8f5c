//! io process: the only process that touches the robot's electronics (here the sim_plant
//! backend over iceoryx2). Its cycle is `io::cycle`; this file only wires it.

use ipc_topics::StackService;
use std::time::Duration;

use anyhow::Result;
use iceoryx2::node::Node;
use io::IoCore;
use io::cycle::IoPorts;
use io::hardware::{HardwareBackend, SimBackend};
use ipc_topics::tamper::TamperIoService;
use ipc_topics::topics::{
    AmpOutputsTopic, CommandTopic, HwSensorsTopic, RawTopic, SafetyStatusTopic,
};
use ipc_topics::topology::Io;
use ipc_types::{AmpOutputs, HwSensors, RawSensors};
use service_common::shell::ServiceShell;
use service_common::tamper::Tamper;
use service_common::{MonotonicClock, Presence, StagePorts, log};

const NAME: &str = "io";

type Tampers = Tamper<TamperIoService, RawSensors, AmpOutputs>;

fn main() {
    // io drives only what it has a driver for: any other backend is refused before any
    // real-time setup or port (exit 78, which systemd does not restart).
    service_common::run_service_refusing(
        NAME,
        |loaded| io::hardware::unavailable(loaded.config.io.backend),
        run,
    )
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config;
    let period_ns = cfg.cycle.period_ns();
    let ports = StagePorts::<Io>::new(node);
    let sensors = ports.subscriber::<HwSensorsTopic>()?;
    let amplifiers = ports.publisher::<AmpOutputsTopic>()?;
    let mut backend = SimBackend::new(&sensors, &amplifiers, period_ns);
    let result = cycles(loaded, node, &mut backend);
    // On every way out, error or SIGTERM, the amplifiers are left disabled.
    let disabled = backend.disable();
    result.and(disabled)
}

/// io's cycle until SIGTERM/SIGINT or an error.
fn cycles(
    loaded: &exo_config::LoadedConfig,
    node: &Node<StackService>,
    backend: &mut dyn HardwareBackend,
) -> Result<()> {
    let cfg = &loaded.config;
    let stage = StagePorts::<Io>::new(node);
    let raw_tx = stage.publisher::<RawTopic>()?;
    let command_rx = stage.subscriber::<CommandTopic>()?;
    let status_rx = stage.subscriber::<SafetyStatusTopic>()?;
    let tamper = Tampers::open(node, cfg.sim.fault_injection, loaded.robot.dof(), 2)?;
    let period_ns = cfg.cycle.period_ns();
    let deadline = service_common::input_deadline(cfg, io::cycle::output_deadline(period_ns));
    let mut core = IoCore::new(
        &loaded.robot,
        &cfg.io,
        period_ns,
        service_common::instance_id(),
    );
    let mut shell = ServiceShell::new(NAME, Presence::announce(NAME, node)?, &tamper);
    log(
        NAME,
        format!(
            "running with the {} backend ({})",
            cfg.io.backend.name(),
            cfg.timing().name()
        ),
    );
    let raw = tamper.primary(&raw_tx);
    let ports = IoPorts {
        raw: &raw,
        command: &command_rx,
        status: &status_rx,
    };
    let mut hardware = TamperedHardware {
        inner: backend,
        tamper: &tamper,
    };
    io::cycle::run(
        &mut core,
        &mut hardware,
        ports,
        deadline,
        &MonotonicClock,
        &mut shell,
    )
}

/// The amplifier writes of the cycle with the secondary stream's injected faults (the final
/// disable on the way out is never tampered with).
struct TamperedHardware<'a> {
    inner: &'a mut dyn HardwareBackend,
    tamper: &'a Tampers,
}

impl HardwareBackend for TamperedHardware<'_> {
    fn read(&mut self, timeout: Duration) -> Result<Option<HwSensors>> {
        self.inner.read(timeout)
    }

    fn write(&mut self, outputs: &AmpOutputs) -> Result<()> {
        let inner = &mut self.inner;
        self.tamper
            .apply_secondary(*outputs)
            .send_each(|a| inner.write(a))
    }

    fn disable(&mut self) -> Result<()> {
        self.inner.disable()
    }
}
