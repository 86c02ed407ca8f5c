//! controller process: its cycle (`controller::cycle`) over iceoryx2, with the operator's
//! requests served from the controller service and recorded on `exo/events`.

use anyhow::Result;
use controller::Controller;
use controller::cycle::{ControllerPorts, ControllerShell};
use iceoryx2::node::Node;
use ipc_topics::StackService;
use ipc_topics::events::OperatorEventTopic;
use ipc_topics::requests::ControllerService;
use ipc_topics::tamper::TamperControllerService;
use ipc_topics::topics::{CommandTopic, EstimateTopic, SafetyStatusTopic};
use ipc_topics::topology::Controller as ControllerStage;
use ipc_types::events::{EventStamp, OperatorEvent};
use ipc_types::{Command, ControlMode, Estimate, SafetyStatus};
use service_common::shell::ServiceShell;
use service_common::tamper::Tamper;
use service_common::{MonotonicClock, Presence, Sender, Server, StagePorts, log};

const NAME: &str = "controller";

fn main() {
    service_common::run_service(NAME, run)
}

type Tampers = Tamper<TamperControllerService, Command, Command>;

/// The controller's shell: the common one, plus its request server and the audit record of
/// every handled request (request-response is invisible to the recorder).
struct Shell<'a> {
    common: ServiceShell<'a, TamperControllerService, Command, Command>,
    requests: Server<ControllerService>,
    events_tx: Sender<OperatorEventTopic>,
    stamp: EventStamp,
}

service_common::delegate_shell!(Shell<'_>, common);

impl ControllerShell for Shell<'_> {
    fn serve_requests(
        &mut self,
        core: &mut Controller,
        last_estimate: Option<&Estimate>,
        _status: Option<&SafetyStatus>,
    ) -> Result<()> {
        let (events_tx, stamp) = (&self.events_tx, &mut self.stamp);
        self.requests.serve(|req| {
            let resp = core.handle_request(req, last_estimate);
            let judged_against = last_estimate.map(|e| &e.header);
            let event = OperatorEvent::controller_request(req, &resp, judged_against);
            // An audit record that cannot be sent is no reason to stop: the recorder sees the
            // missing seq as a gap.
            let _ = events_tx.send(&stamp.stamp(event));
            resp
        })?;
        Ok(())
    }

    fn mode_changed(&mut self, mode: ControlMode) {
        log(NAME, format!("mode {mode}"));
    }
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config;
    let stage = StagePorts::<ControllerStage>::new(node);
    let estimate_rx = stage.subscriber::<EstimateTopic>()?;
    let status_rx = stage.subscriber::<SafetyStatusTopic>()?;
    let command_tx = stage.publisher::<CommandTopic>()?;
    let requests = Server::<ControllerService>::open(node)?;
    let events_tx = stage.publisher::<OperatorEventTopic>()?;
    let tamper = Tampers::open(node, cfg.sim.fault_injection, loaded.robot.dof(), 1)?;
    let instance = service_common::instance_id();
    let mut core = Controller::for_deployment(cfg, &loaded.robot, instance);
    let mut shell = Shell {
        common: ServiceShell::new(NAME, Presence::announce(NAME, node)?, &tamper),
        requests,
        events_tx,
        stamp: EventStamp::new(instance),
    };
    log(NAME, format!("running, mode {}", core.mode()));
    let command = tamper.primary(&command_tx);
    let ports = ControllerPorts {
        estimate: &estimate_rx,
        status: &status_rx,
        command: &command,
    };
    controller::cycle::run(&mut core, ports, &MonotonicClock, &mut shell)
}
