//! estimator process: turns every raw sample into a state estimate.

use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use estimator::Estimator;
use ipc_types::Estimate;
use ipc_types::topics::{CONTROL_BUFFER, EstimateTopic, RawTopic};
use service_common::{
    Receiver, Sender, ServiceArgs, create_node, exit_with, iceoryx_config, load_config_or_exit,
    log, termination_requested,
};

const NAME: &str = "estimator";
const IDLE_WAIT: Duration = Duration::from_millis(100);

fn main() {
    let args = ServiceArgs::parse();
    let loaded = load_config_or_exit(NAME, &args);
    exit_with(NAME, run(&loaded));
}

fn run(loaded: &exo_config::LoadedConfig) -> Result<()> {
    let cfg = &loaded.config;
    let iox = iceoryx_config(&cfg.ipc)?;
    let node = create_node(NAME, &iox)?;
    let raw_rx = Receiver::<RawTopic>::open(&node, CONTROL_BUFFER)?;
    let estimate_tx = Sender::<EstimateTopic>::open(&node)?;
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
