//! controller process: computes the motor current command from every estimate.

use std::time::Duration;

use anyhow::Result;
use controller::Controller;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::Command;
use ipc_types::events::{EventStamp, OperatorEvent, OperatorEventTopic};
use ipc_types::requests::ControllerService;
use ipc_types::tamper::TamperControllerService;
use ipc_types::topics::{CONTROL_BUFFER, CommandTopic, EstimateTopic, SafetyStatusTopic};
use ipc_types::{Estimate, SafetyStatus};
use robot_model::Patient;
use service_common::tamper::{self, Tamper};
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
    // Every handled request, for the recorder (request-response is invisible to it).
    let events_tx = Sender::<OperatorEventTopic>::open(node)?;
    let mut tamper = Tamper::<TamperControllerService, Command, Command>::open(
        node,
        cfg.sim.fault_injection,
        loaded.robot.dof(),
        1,
    )?;
    let patient = Patient {
        height_m: cfg.patient.height_m,
        mass_kg: cfg.patient.mass_kg,
    };
    let model = loaded.robot.with_patient(&patient);
    let instance = service_common::instance_id();
    let mut core = Controller::new(&model, &cfg.controller, cfg.cycle.period_ns(), instance);
    let mut stamp = EventStamp::new(instance);
    let mut status: Option<SafetyStatus> = None;
    let mut last_estimate: Option<Estimate> = None;
    let mut mode = core.mode();
    let mut presence = service_common::Presence::announce(NAME, node)?;
    log(NAME, format!("running, mode {mode}"));
    while !termination_requested() {
        presence.tick();
        estimate_rx.wait(IDLE_WAIT)?;
        if let Some(s) = status_rx.latest()? {
            status = Some(s);
        }
        if let Some(estimate) = estimate_rx.latest()? {
            let command = core.step(&estimate, status.as_ref());
            if tamper.hangs_at(command.header.t_ns) {
                log(NAME, "fault injection: hanging");
                tamper::hang();
                break;
            }
            tamper::send_tampered(&command_tx, &mut tamper.primary, command)?;
            last_estimate = Some(estimate);
        }
        // Requests are judged against the status the step just used: an operator who saw
        // "enabled" and asks for a move right away must not be refused as "not enabled".
        requests.serve(|req| {
            let resp = core.handle_request(req, last_estimate.as_ref());
            let judged_against = last_estimate.as_ref().map(|e| &e.header);
            let event = OperatorEvent::controller_request(req, &resp, judged_against);
            // An audit record that cannot be sent is no reason to stop: the recorder sees the
            // missing seq as a gap.
            let _ = events_tx.send(&stamp.stamp(event));
            resp
        })?;
        if let Some(request) = tamper.serve()? {
            log(NAME, tamper::describe(&request));
        }
        if core.mode() != mode {
            mode = core.mode();
            log(NAME, format!("mode {mode}"));
        }
    }
    Ok(())
}
