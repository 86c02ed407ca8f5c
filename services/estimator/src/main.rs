//! estimator process: turns every raw sample into a state estimate.

use std::time::Duration;

use anyhow::Result;
use estimator::Estimator;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::Estimate;
use ipc_types::topics::{CONTROL_BUFFER, EstimateTopic, RawTopic};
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
    let mut core = Estimator::new(
        &loaded.robot,
        &cfg.estimator,
        cfg.cycle.period_ns(),
        service_common::instance_id(),
    );
    log(NAME, "running");
    while !termination_requested() {
        raw_rx.wait(IDLE_WAIT)?;
        // Every sample goes through the filters in order; only the newest estimate is worth
        // publishing if several queued up.
        let mut newest: Option<Estimate> = None;
        raw_rx.drain(|raw| newest = Some(core.step(raw)))?;
        if let Some(estimate) = newest {
            estimate_tx.send(&estimate)?;
        }
    }
    Ok(())
}
