//! estimator process: its cycle (`estimator::cycle`) over iceoryx2.

use anyhow::Result;
use estimator::Estimator as Core;
use estimator::cycle::EstimatorPorts;
use iceoryx2::node::Node;
use ipc_topics::StackService;
use ipc_topics::tamper::TamperEstimatorService;
use ipc_topics::topics::{EstimateTopic, RawTopic};
use ipc_topics::topology::Estimator;
use ipc_types::Estimate;
use service_common::shell::ServiceShell;
use service_common::tamper::Tamper;
use service_common::{MonotonicClock, Presence, StagePorts, log};

const NAME: &str = "estimator";

fn main() {
    service_common::run_service(NAME, run)
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config;
    let stage = StagePorts::<Estimator>::new(node);
    let raw_rx = stage.subscriber::<RawTopic>()?;
    let estimate_tx = stage.publisher::<EstimateTopic>()?;
    let tamper = Tamper::<TamperEstimatorService, Estimate, Estimate>::open(
        node,
        cfg.sim.fault_injection,
        loaded.robot.dof(),
        1,
    )?;
    let mut core = Core::new(
        &loaded.robot,
        &cfg.estimator,
        cfg.cycle.period_ns(),
        service_common::instance_id(),
    );
    let mut shell = ServiceShell::new(NAME, Presence::announce(NAME, node)?, &tamper);
    log(NAME, "running");
    let estimate = tamper.primary(&estimate_tx);
    let ports = EstimatorPorts {
        raw: &raw_rx,
        estimate: &estimate,
    };
    estimator::cycle::run(&mut core, ports, &MonotonicClock, &mut shell)
}
