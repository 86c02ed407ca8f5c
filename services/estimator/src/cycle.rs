//! The estimator's loop: woken by raw samples, every sample through the filters in order, and
//! every estimate published in order (consumers take the newest; a recording has no gaps).

use anyhow::Result;
use cycle::{IDLE_WAIT, RxPort, Shell, TxPort};
use ipc_types::topics::CONTROL_BUFFER;
use ipc_types::{Estimate, RawSensors};

use crate::Estimator;

/// What the estimator receives and publishes.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorPorts<'a> {
    pub raw: &'a dyn RxPort<RawSensors>,
    pub estimate: &'a dyn TxPort<Estimate>,
}

/// Runs the estimator until `shell.stop()` or an error of a port.
pub fn run(core: &mut Estimator, ports: EstimatorPorts<'_>, shell: &mut dyn Shell) -> Result<()> {
    // Raw samples queued while this process was descheduled; allocated once.
    let mut estimates: Vec<Estimate> = Vec::with_capacity(CONTROL_BUFFER);
    while !shell.stop() {
        shell.tick();
        ports.raw.wait(IDLE_WAIT)?;
        estimates.clear();
        ports.raw.drain(&mut |raw| estimates.push(core.step(raw)))?;
        shell.fault_requests()?;
        if estimates.iter().any(|e| shell.hung_at(e.header.t_ns)) {
            break;
        }
        for estimate in &estimates {
            ports.estimate.send(estimate)?;
        }
    }
    Ok(())
}
