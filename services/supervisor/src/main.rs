//! supervisor process: the one safety process. Owns the relay command and the watchdog pulse
//! line; evaluates every check once per cycle of the time base.

use std::time::Duration;

use anyhow::Result;
use exo_config::SimMode;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::requests::OperatorService;
use ipc_types::topics::{
    CONTROL_BUFFER, ClockTopic, CommandTopic, EstimateTopic, RawTopic, SafetyOutputsTopic,
    SafetyStatusTopic,
};
use ipc_types::{Command, Estimate, RawSensors};
use service_common::{Receiver, Sender, Server, log, monotonic_ns, termination_requested};
use supervisor::{Supervisor, SupervisorInputs};

const NAME: &str = "supervisor";
const IDLE_WAIT: Duration = Duration::from_millis(100);

fn main() {
    service_common::run_service(NAME, run)
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<ipc::Service>) -> Result<()> {
    let cfg = &loaded.config;
    // In simulation the plant's clock is the time base (plant time in lockstep); a production
    // supervisor runs on its own absolute-deadline timer instead.
    let clock_rx = Receiver::<ClockTopic>::open(node, CONTROL_BUFFER)?;
    let raw_rx = Receiver::<RawTopic>::open(node, CONTROL_BUFFER)?;
    let estimate_rx = Receiver::<EstimateTopic>::open(node, CONTROL_BUFFER)?;
    let command_rx = Receiver::<CommandTopic>::open(node, CONTROL_BUFFER)?;
    let status_tx = Sender::<SafetyStatusTopic>::open(node)?;
    let outputs_tx = Sender::<SafetyOutputsTopic>::open(node)?;
    let requests = Server::<OperatorService>::open(node)?;

    let period_ns = cfg.cycle.period_ns();
    let lockstep = cfg.sim.mode == SimMode::Lockstep;
    let lockstep_timeout_ns = cfg.sim.lockstep_timeout_ms * 1_000_000;
    // The safety output must reach the plant before its next sample instant.
    let input_deadline_ns = period_ns * 7 / 10;
    let mut core = Supervisor::new(
        &loaded.robot,
        &cfg.supervisor,
        period_ns,
        service_common::instance_id(),
    );
    let mut raw: Option<RawSensors> = None;
    let mut estimate: Option<Estimate> = None;
    let mut command: Option<Command> = None;
    let mut last_cycle_t: u64 = 0;
    log(NAME, format!("running, state {}", core.state()));

    while !termination_requested() {
        requests.serve(|req| core.handle_request(req, last_cycle_t))?;
        if !clock_rx.wait(IDLE_WAIT)? {
            continue;
        }
        let Some(tick) = clock_rx.latest()? else {
            continue;
        };
        let mut now = tick.header.t_ns;
        let deadline = if lockstep {
            monotonic_ns() + lockstep_timeout_ns
        } else {
            now + input_deadline_ns
        };
        // Gather this cycle's inputs; a producer that is gone shows up as an old sample.
        loop {
            if let Some(r) = raw_rx.latest()? {
                raw = Some(r);
            }
            if let Some(e) = estimate_rx.latest()? {
                estimate = Some(e);
            }
            if let Some(c) = command_rx.latest()? {
                command = Some(c);
            }
            let complete = [
                raw.map(|r| r.header.t_ns),
                estimate.map(|e| e.header.t_ns),
                command.map(|c| c.header.t_ns),
            ]
            .iter()
            .all(|t| *t == Some(now));
            let wall = monotonic_ns();
            if complete || wall >= deadline || termination_requested() {
                break;
            }
            command_rx.wait(Duration::from_nanos(deadline - wall))?;
        }
        // If this process fell behind while gathering, the plant's clock has moved on: judge the
        // inputs at the newest time, so that a sample is never "from the future" only because
        // the supervisor itself was late (and the gap in its own cycles shows instead).
        if let Some(newer) = clock_rx.latest()? {
            now = now.max(newer.header.t_ns);
        }
        requests.serve(|req| core.handle_request(req, now))?;
        let inputs = SupervisorInputs {
            raw: raw.as_ref(),
            estimate: estimate.as_ref(),
            command: command.as_ref(),
        };
        let out = core.step(&inputs, now);
        // Status first: io must see it before the plant starts the next cycle.
        status_tx.send(&out.status)?;
        outputs_tx.send(&out.outputs)?;
        if let Some(t) = &out.transition {
            log(NAME, t);
        }
        last_cycle_t = now;
    }
    Ok(())
}
