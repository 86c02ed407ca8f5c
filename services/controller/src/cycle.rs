//! The controller's loop: woken by the estimate, it reads the supervisor's newest status, steps,
//! publishes the command; then the operator's requests, judged against the estimate the step
//! just used and the newest status (which may be the supervisor's verdict on that command).

use anyhow::Result;
use cycle::{Clock, IDLE_WAIT, RxPort, Shell, TxPort};
use ipc_types::{Command, ControlMode, Estimate, SafetyStatus};

use crate::Controller;

/// What the controller receives and publishes.
#[derive(Debug, Clone, Copy)]
pub struct ControllerPorts<'a> {
    pub estimate: &'a dyn RxPort<Estimate>,
    pub status: &'a dyn RxPort<SafetyStatus>,
    pub command: &'a dyn TxPort<Command>,
}

/// The controller's share of its process: where requests come from.
pub trait ControllerShell: Shell {
    /// Serves the pending operator requests with `core`, judged against `last_estimate` (the
    /// estimate the step just used: an operator who saw "enabled" and asks for a move right
    /// away must not be refused as "not enabled") and the newest status, which `core` has
    /// already observed.
    fn serve_requests(
        &mut self,
        core: &mut Controller,
        last_estimate: Option<&Estimate>,
        status: Option<&SafetyStatus>,
    ) -> Result<()>;
    /// The control mode changed (for the log).
    fn mode_changed(&mut self, _mode: ControlMode) {}
}

/// Runs the controller until `shell.stop()` or an error of a port; `clock` stamps the
/// commands' timing (`Header::woke_ns`, `sent_ns`).
pub fn run(
    core: &mut Controller,
    ports: ControllerPorts<'_>,
    clock: &dyn Clock,
    shell: &mut dyn ControllerShell,
) -> Result<()> {
    let mut status: Option<SafetyStatus> = None;
    let mut last_estimate: Option<Estimate> = None;
    let mut mode = core.mode();
    while !shell.stop() {
        shell.tick();
        ports.estimate.wait(IDLE_WAIT)?;
        let woke_ns = clock.now_ns();
        if let Some(s) = ports.status.latest()? {
            status = Some(s);
        }
        if let Some(estimate) = ports.estimate.latest()? {
            let mut command = core.step(&estimate, status.as_ref());
            if shell.hung_at(command.header.t_ns) {
                break;
            }
            command.header.stamp(woke_ns, clock.now_ns());
            ports.command.send(&command)?;
            last_estimate = Some(estimate);
        }
        // The supervisor's verdict on the command just sent may already be in: requests are
        // judged against the newest status (Controller::observe_status).
        if let Some(s) = ports.status.latest()? {
            core.observe_status(&s);
            status = Some(s);
        }
        shell.serve_requests(core, last_estimate.as_ref(), status.as_ref())?;
        shell.fault_requests()?;
        if core.mode() != mode {
            mode = core.mode();
            shell.mode_changed(mode);
        }
    }
    Ok(())
}
