//! io's loop, the cycle contract's first and last step: read the newest hardware sample,
//! convert and publish raw, wait for the command computed from that sample until the output
//! deadline, and write the amplifiers gated by the supervisor's status of the previous cycle.

use anyhow::Result;
use cycle::{Clock, IDLE_WAIT, InputDeadline, RxPort, Shell, TxPort, gather_until};
use ipc_types::{Command, RawSensors, SafetyStatus};

use crate::IoCore;
use crate::hardware::HardwareBackend;

/// What io reads and writes besides the electronics.
#[derive(Debug, Clone, Copy)]
pub struct IoPorts<'a> {
    pub raw: &'a dyn TxPort<RawSensors>,
    pub command: &'a dyn RxPort<Command>,
    pub status: &'a dyn RxPort<SafetyStatus>,
}

/// A command later than 0.9 period after its sample instant misses the cycle: io writes zero
/// and counts a miss (the cycle contract, ARCHITECTURE.md).
pub fn output_deadline(period_ns: u64) -> InputDeadline {
    InputDeadline::AfterSample {
        budget_ns: period_ns * 9 / 10,
    }
}

/// The supervisor's statuses as io gates with them: the newest from before the current cycle
/// (normally that of cycle n-1), and one that already belongs to this cycle or later, kept for
/// the next one. io always gates with the status of the previous cycle, so lockstep runs are
/// deterministic however the processes are scheduled.
#[derive(Debug, Default, Clone, Copy)]
struct StatusForCycle {
    current: Option<SafetyStatus>,
    early: Option<SafetyStatus>,
}

impl StatusForCycle {
    /// A new cycle sampled at `cycle_t`: a status kept early now counts if it is older.
    fn begin(&mut self, cycle_t: u64) {
        if let Some(s) = self.early.filter(|s| s.header.t_ns < cycle_t) {
            self.current = Some(s);
            self.early = None;
        }
    }

    fn receive(&mut self, status: &SafetyStatus, cycle_t: u64) {
        if status.header.t_ns < cycle_t {
            self.current = Some(*status);
        } else {
            self.early = Some(*status);
        }
    }
}

/// Runs io over `hardware` until `shell.stop()` or an error of a port. The amplifiers are not
/// disabled here: the caller does that on every way out (`HardwareBackend::disable`).
pub fn run(
    core: &mut IoCore,
    hardware: &mut dyn HardwareBackend,
    ports: IoPorts<'_>,
    deadline: InputDeadline,
    clock: &dyn Clock,
    shell: &mut dyn Shell,
) -> Result<()> {
    let mut status = StatusForCycle::default();
    while !shell.stop() {
        shell.tick();
        let Some(hw) = hardware.read(IDLE_WAIT)? else {
            continue;
        };
        let sensors_woke_ns = clock.now_ns();
        shell.fault_requests()?;
        let Some(mut raw) = core.convert(&hw) else {
            continue;
        };
        if shell.hung_at(raw.header.t_ns) {
            break;
        }
        raw.header.stamp(sensors_woke_ns, clock.now_ns());
        ports.raw.send(&raw)?;

        // Wait for the command computed from this sample, until the output deadline.
        let cycle_t = raw.header.t_ns;
        status.begin(cycle_t);
        let mut command: Option<Command> = None;
        gather_until(
            deadline.at(cycle_t, clock),
            clock,
            shell,
            || {
                ports.command.drain(&mut |c| {
                    if c.header.t_ns == cycle_t {
                        command = Some(*c);
                    }
                })?;
                ports.status.drain(&mut |s| status.receive(s, cycle_t))?;
                Ok(command.is_some())
            },
            |left| ports.command.wait(left),
        )?;
        let command_woke_ns = clock.now_ns();
        let mut out = core.output(cycle_t, command.as_ref(), status.current.as_ref());
        out.header.stamp(command_woke_ns, clock.now_ns());
        hardware.write(&out)?;
    }
    Ok(())
}
