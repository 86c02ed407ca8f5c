//! The controller's loop: woken by the estimate, it reads the supervisor's newest status, steps,
//! publishes the command; then the operator's requests, judged against the estimate the step
//! just used and the newest status (which may be the supervisor's verdict on that command).
//! [`ControllerCycle`] is that order's state, shared by this loop and the in-process harness
//! (`inproc::Cores`), so that both judge steps and requests against the same statuses.

use anyhow::Result;
use cycle::{Clock, IDLE_WAIT, RxPort, Shell, TxPort};
use ipc_types::requests::{ControllerRequest, ControllerResponse};
use ipc_types::{Command, ControlMode, Estimate, SafetyStatus};

use crate::Controller;

/// Which status the controller's step uses and what the requests after it are judged against:
/// the one definition of the controller's part of the cycle order, for its loop ([`run`]) and
/// for `inproc::Cores`. Per cycle: [`Self::status_arrived`] (the newest status before the
/// step), [`Self::step`], [`Self::verdict_arrived`] (a status that arrived after the step: the
/// supervisor's verdict on that cycle, which the requests are judged against), then requests.
#[derive(Debug, Default, Clone, Copy)]
pub struct ControllerCycle {
    status: Option<SafetyStatus>,
    last_estimate: Option<Estimate>,
}

impl ControllerCycle {
    /// The newest status that arrived before the step, if one did: the step uses it.
    pub fn status_arrived(&mut self, newest: Option<SafetyStatus>) {
        if let Some(s) = newest {
            self.status = Some(s);
        }
    }

    /// Steps `core` on `estimate` with the newest status seen.
    pub fn step(&mut self, core: &mut Controller, estimate: &Estimate) -> Command {
        let command = core.step(estimate, self.status.as_ref());
        self.last_estimate = Some(*estimate);
        command
    }

    /// The newest status that arrived after the step, if one did (the supervisor's verdict on
    /// the command just sent may already be in): requests until the next step are judged
    /// against it ([`Controller::observe_status`]), and the next step uses it.
    pub fn verdict_arrived(&mut self, core: &mut Controller, newest: Option<SafetyStatus>) {
        if let Some(s) = newest {
            core.observe_status(&s);
            self.status = Some(s);
        }
    }

    /// The estimate the last step used: what requests are judged against (an operator who saw
    /// "enabled" and asks for a move right away must not be refused as "not enabled").
    pub fn last_estimate(&self) -> Option<&Estimate> {
        self.last_estimate.as_ref()
    }

    /// The newest status seen.
    pub fn status(&self) -> Option<&SafetyStatus> {
        self.status.as_ref()
    }

    /// `request` served by `core` now, judged against the last step's estimate and the newest
    /// status seen.
    pub fn request(
        &self,
        core: &mut Controller,
        request: &ControllerRequest,
    ) -> ControllerResponse {
        core.handle_request(request, self.last_estimate.as_ref())
    }
}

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
    let mut order = ControllerCycle::default();
    let mut mode = core.mode();
    while !shell.stop() {
        shell.tick();
        ports.estimate.wait(IDLE_WAIT)?;
        let woke_ns = clock.now_ns();
        order.status_arrived(ports.status.latest()?);
        if let Some(estimate) = ports.estimate.latest()? {
            let mut command = order.step(core, &estimate);
            if shell.hung_at(command.header.t_ns) {
                break;
            }
            command.header.stamp(woke_ns, clock.now_ns());
            ports.command.send(&command)?;
        }
        order.verdict_arrived(core, ports.status.latest()?);
        shell.serve_requests(core, order.last_estimate(), order.status())?;
        shell.fault_requests()?;
        if core.mode() != mode {
            mode = core.mode();
            shell.mode_changed(mode);
        }
    }
    Ok(())
}
