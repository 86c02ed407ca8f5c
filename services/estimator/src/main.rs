//! estimator process: turns every raw sample into a state estimate.

use std::time::Duration;

use anyhow::Result;
use estimator::Estimator;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::Estimate;
use ipc_types::tamper::TamperEstimatorService;
use ipc_types::topics::{CONTROL_BUFFER, EstimateTopic, RawTopic};
use service_common::tamper::{self, Tamper};
use service_common::{Receiver, Sender, log, termination_requested};

const NAME: &str = "estimator";
const IDLE_WAIT: Duration = Duration::from_millis(100);

fn main() {
    service_common::run_service(NAME, run)
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<ipc::Service>) -> Result<()> {
    let cfg = &loaded.config;
    let raw_rx = Receiver::<RawTopic>::open(node, CONTROL_BUFFER)?;
    let estimate_tx = Sender::<EstimateTopic>::open(node)?;
    let mut tamper = Tamper::<TamperEstimatorService, Estimate, Estimate>::open(
        node,
        cfg.sim.fault_injection,
        loaded.robot.dof(),
        1,
    )?;
    let mut core = Estimator::new(
        &loaded.robot,
        &cfg.estimator,
        cfg.cycle.period_ns(),
        service_common::instance_id(),
    );
    let mut presence = service_common::Presence::announce(NAME, node)?;
    log(NAME, "running");
    // Raw samples queued while this process was descheduled; allocated once.
    let mut estimates: Vec<Estimate> = Vec::with_capacity(CONTROL_BUFFER);
    while !termination_requested() {
        presence.tick();
        raw_rx.wait(IDLE_WAIT)?;
        // Every sample goes through the filters in order, and every estimate is published (in
        // order): consumers take the newest, and a recording of the session has no gaps.
        estimates.clear();
        raw_rx.drain(|raw| estimates.push(core.step(raw)))?;
        if let Some(request) = tamper.serve()? {
            log(NAME, tamper::describe(&request));
        }
        if estimates.iter().any(|e| tamper.hangs_at(e.header.t_ns)) {
            log(NAME, "fault injection: hanging");
            tamper::hang();
            break;
        }
        for estimate in &estimates {
            tamper::send_tampered(&estimate_tx, &mut tamper.primary, *estimate)?;
        }
    }
    Ok(())
}
