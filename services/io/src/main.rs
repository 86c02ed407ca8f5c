//! io process: the only process that touches the robot's electronics (here through the
//! sim_plant backend over iceoryx2). Converts sensor readings to SI units and writes the
//! amplifiers only as `IoCore::output` allows.

use std::time::Duration;

use anyhow::Result;
use exo_config::SimMode;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use io::IoCore;
use ipc_types::tamper::TamperIoService;
use ipc_types::topics::{
    AmpOutputsTopic, CONTROL_BUFFER, CommandTopic, HwSensorsTopic, RawTopic, SafetyStatusTopic,
};
use ipc_types::{AmpOutputs, Command, HwSensors, RawSensors, SafetyStatus};
use service_common::tamper::{self, Tamper, TamperOutput};
use service_common::{Receiver, Sender, log, monotonic_ns, termination_requested};

const NAME: &str = "io";

/// How long io waits for a hardware sample before it looks at signals again.
const IDLE_WAIT: Duration = Duration::from_millis(100);

fn main() {
    service_common::run_service(NAME, run)
}

/// The robot's electronics as io sees them: encoder counters, ADCs and digital inputs to read,
/// amplifier enables and analogue setpoints to write. Nothing else in the stack touches them.
trait HardwareBackend {
    /// The newest sample of the electronics, waiting up to `timeout` for one.
    fn read(&mut self, timeout: Duration) -> Result<Option<HwSensors>>;
    /// Writes the amplifier enables and setpoints.
    fn write(&mut self, outputs: &AmpOutputs) -> Result<()>;
    /// Drops every enable line and zeroes every setpoint, whatever the cycle (on the way out).
    fn disable(&mut self) -> Result<()>;
}

/// The sim_plant backend: the electronics are the plant's iceoryx2 topics, and the plant's
/// samples set the pace. A backend for I/O cards would be the cycle's clock master instead
/// (absolute-deadline timer) behind the same two calls.
struct SimBackend {
    sensors: Receiver<HwSensorsTopic>,
    amplifiers: Sender<AmpOutputsTopic>,
    /// Time of the newest sample read, and the cycle period: the plant applies an output only
    /// in the cycle it is stamped for.
    last_t_ns: u64,
    period_ns: u64,
}

impl HardwareBackend for SimBackend {
    fn read(&mut self, timeout: Duration) -> Result<Option<HwSensors>> {
        let mut sample = self.sensors.latest()?;
        if sample.is_none() {
            self.sensors.wait(timeout)?;
            sample = self.sensors.latest()?;
        }
        if let Some(s) = &sample {
            self.last_t_ns = s.header.t_ns;
        }
        Ok(sample)
    }

    fn write(&mut self, outputs: &AmpOutputs) -> Result<()> {
        self.amplifiers.send(outputs)
    }

    fn disable(&mut self) -> Result<()> {
        // No joints, no enables: the plant's amplifiers drive nothing from the next cycle on
        // (and drop out by themselves once io's outputs stop).
        let mut off = AmpOutputs::zeroed();
        off.header.t_ns = self.last_t_ns.saturating_add(self.period_ns);
        self.amplifiers.send(&off)
    }
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<ipc::Service>) -> Result<()> {
    let cfg = &loaded.config;
    let mut backend = SimBackend {
        sensors: Receiver::open(node, CONTROL_BUFFER)?,
        amplifiers: Sender::open(node)?,
        last_t_ns: 0,
        period_ns: cfg.cycle.period_ns(),
    };
    let result = cycles(loaded, node, &mut backend);
    // On every way out, error or SIGTERM, the amplifiers are left disabled.
    let disabled = backend.disable();
    result.and(disabled)
}

/// io's cycle until SIGTERM/SIGINT or an error.
fn cycles(
    loaded: &exo_config::LoadedConfig,
    node: &Node<ipc::Service>,
    backend: &mut impl HardwareBackend,
) -> Result<()> {
    let cfg = &loaded.config;
    let raw_tx = Sender::<RawTopic>::open(node)?;
    let command_rx = Receiver::<CommandTopic>::open(node, CONTROL_BUFFER)?;
    let status_rx = Receiver::<SafetyStatusTopic>::open(node, CONTROL_BUFFER)?;
    let mut tamper = Tamper::<TamperIoService, RawSensors, AmpOutputs>::open(
        node,
        cfg.sim.fault_injection,
        loaded.robot.dof(),
        2,
    )?;

    let period_ns = cfg.cycle.period_ns();
    let lockstep = cfg.sim.mode == SimMode::Lockstep;
    let lockstep_timeout_ns = cfg.sim.lockstep_timeout_ms * 1_000_000;
    // A command later than this misses the cycle: io writes zero and counts a miss (the cycle contract, ARCHITECTURE.md).
    let output_deadline_ns = period_ns * 9 / 10;
    let mut core = IoCore::new(
        &loaded.robot,
        &cfg.io,
        period_ns,
        service_common::instance_id(),
    );
    // The supervisor's newest status from before the current cycle (normally that of cycle
    // n-1), and one that already belongs to this cycle or later, kept for the next one: io
    // always gates with the status of the previous cycle, so lockstep runs are deterministic.
    let mut status: Option<SafetyStatus> = None;
    let mut early_status: Option<SafetyStatus> = None;
    let mut presence = service_common::Presence::announce(NAME, node)?;
    log(NAME, "running with the sim_plant backend");

    while !termination_requested() {
        presence.tick();
        let Some(hw) = backend.read(IDLE_WAIT)? else {
            continue;
        };
        if let Some(request) = tamper.serve()? {
            log(NAME, tamper::describe(&request));
        }
        let Some(raw) = core.convert(&hw) else {
            continue;
        };
        if tamper.hangs_at(raw.header.t_ns) {
            log(NAME, "fault injection: hanging");
            tamper::hang();
            break;
        }
        tamper::send_tampered(&raw_tx, &mut tamper.primary, raw)?;

        // Wait for the command computed from this sample, until the output deadline.
        let cycle_t = raw.header.t_ns;
        if let Some(s) = early_status.filter(|s| s.header.t_ns < cycle_t) {
            status = Some(s);
            early_status = None;
        }
        let deadline = if lockstep {
            monotonic_ns() + lockstep_timeout_ns
        } else {
            cycle_t + output_deadline_ns
        };
        let mut command: Option<Command> = None;
        loop {
            command_rx.drain(|c| {
                if c.header.t_ns == cycle_t {
                    command = Some(*c);
                }
            })?;
            status_rx.drain(|s| {
                if s.header.t_ns < cycle_t {
                    status = Some(*s);
                } else {
                    early_status = Some(*s);
                }
            })?;
            let now = monotonic_ns();
            if command.is_some() || now >= deadline || termination_requested() {
                break;
            }
            command_rx.wait(Duration::from_nanos(deadline - now))?;
        }
        let out = core.output(cycle_t, command.as_ref(), status.as_ref());
        match tamper.secondary.apply(out) {
            TamperOutput::One(a) => backend.write(&a)?,
            TamperOutput::Two(a, b) => {
                backend.write(&a)?;
                backend.write(&b)?;
            }
            TamperOutput::Nothing => {}
        }
    }
    Ok(())
}
