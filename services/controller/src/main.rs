//! controller process: computes the motor current command from every estimate.

use std::time::Duration;

use anyhow::Result;
use controller::Controller;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::requests::ControllerService;
use ipc_types::topics::{CONTROL_BUFFER, CommandTopic, EstimateTopic, SafetyStatusTopic};
use ipc_types::{Estimate, SafetyStatus};
use robot_model::Patient;
use service_common::{Receiver, Sender, Server, log, termination_requested};

const NAME: &str = "controller";
const IDLE_WAIT: Duration = Duration::from_millis(100);

fn main() {
    service_common::run_service(NAME, run)
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<ipc::Service>) -> Result<()> {
    let cfg = &loaded.config;
    let estimate_rx = Receiver::<EstimateTopic>::open(node, CONTROL_BUFFER)?;
    let status_rx = Receiver::<SafetyStatusTopic>::open(node, CONTROL_BUFFER)?;
    let command_tx = Sender::<CommandTopic>::open(node)?;
    let requests = Server::<ControllerService>::open(node)?;
    let patient = Patient {
        height_m: cfg.patient.height_m,
        mass_kg: cfg.patient.mass_kg,
    };
    let model = loaded.robot.with_patient(&patient);
    let mut core = Controller::new(
        &model,
        &cfg.controller,
        cfg.cycle.period_ns(),
        service_common::instance_id(),
    );
    let mut status: Option<SafetyStatus> = None;
    let mut last_estimate: Option<Estimate> = None;
    let mut mode = core.mode();
    log(NAME, format!("running, mode {mode}"));
    while !termination_requested() {
        estimate_rx.wait(IDLE_WAIT)?;
        if let Some(s) = status_rx.latest()? {
            status = Some(s);
        }
        if let Some(estimate) = estimate_rx.latest()? {
            let command = core.step(&estimate, status.as_ref());
            command_tx.send(&command)?;
            last_estimate = Some(estimate);
        }
        // Requests are judged against the status the step just used: an operator who saw
        // "enabled" and asks for a move right away must not be refused as "not enabled".
        requests.serve(|req| core.handle_request(req, last_estimate.as_ref()))?;
        if core.mode() != mode {
            mode = core.mode();
            log(NAME, format!("mode {mode}"));
        }
    }
    Ok(())
}
