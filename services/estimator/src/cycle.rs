//! The estimator's loop: woken by raw samples, every sample through the filters in order, and
//! every estimate published in order (consumers take the newest; a recording has no gaps).

use anyhow::Result;
use cycle::{Clock, IDLE_WAIT, RxPort, Shell, TxPort};
use ipc_types::CONTROL_BUFFER;
use ipc_types::{Estimate, RawSensors};

use crate::Estimator;

/// What the estimator receives and publishes.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorPorts<'a> {
    pub raw: &'a dyn RxPort<RawSensors>,
    pub estimate: &'a dyn TxPort<Estimate>,
}

/// Runs the estimator until `shell.stop()` or an error of a port; `clock` stamps the
/// estimates' timing (`Header::woke_ns`, `sent_ns`).
pub fn run(
    core: &mut Estimator,
    ports: EstimatorPorts<'_>,
    clock: &dyn Clock,
    shell: &mut dyn Shell,
) -> Result<()> {
    // Raw samples queued while this process was descheduled; allocated once.
    let mut estimates: Vec<Estimate> = Vec::with_capacity(CONTROL_BUFFER);
    while !shell.stop() {
        shell.tick();
        ports.raw.wait(IDLE_WAIT)?;
        let woke_ns = clock.now_ns();
        estimates.clear();
        ports.raw.drain(&mut |raw| estimates.push(core.step(raw)))?;
        shell.fault_requests()?;
        if estimates.iter().any(|e| shell.hung_at(e.header.t_ns)) {
            break;
        }
        for estimate in &mut estimates {
            estimate.header.stamp(woke_ns, clock.now_ns());
            ports.estimate.send(estimate)?;
        }
    }
    Ok(())
}
