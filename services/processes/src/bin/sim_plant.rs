//! sim_plant process: runs the simulated robot and its electronics on iceoryx2. Its cycle
//! (real time or lockstep, paced or not) is `sim_plant::cycle`; this file only wires it.

use ipc_topics::StackService;
use std::time::Duration;

use anyhow::Result;
use exo_config::Timing;
use iceoryx2::node::Node;
use ipc_topics::events::OperatorEventTopic;
use ipc_topics::requests::{SimService, SimStopService};
use ipc_topics::topics::{
    AmpOutputsTopic, ClockTopic, GroundTruthTopic, HwSensorsTopic, SafetyOutputsTopic,
};
use ipc_topics::topology::SimPlant;
use ipc_types::events::{EventStamp, OperatorEvent};
use service_common::{
    MonotonicClock, Presence, Sender, Server, StagePorts, log, monotonic_ns, termination_requested,
};
use sim_plant::Plant;
use sim_plant::cycle::{Pace, PlantPorts, PlantShell};
use sim_plant::pacing::Pacer;

const NAME: &str = "sim_plant";

fn main() {
    // The plant stands in for the electronics of `io.backend = "sim_plant"` only: beside a
    // hardware backend it would be a second source of sensor data.
    service_common::run_service_refusing(
        NAME,
        |loaded| {
            let backend = loaded.config.io.backend;
            (!backend.is_simulated()).then(|| {
                format!(
                    "key `io.backend` has value {:?}: the simulated plant runs only with \
                     io.backend = \"sim_plant\"",
                    backend.name()
                )
            })
        },
        run,
    )
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config;
    let stage = StagePorts::<SimPlant>::new(node);
    let sensors_tx = stage.publisher::<HwSensorsTopic>()?;
    let clock_tx = stage.publisher::<ClockTopic>()?;
    let truth_tx = stage.publisher::<GroundTruthTopic>()?;
    let amp_rx = stage.subscriber::<AmpOutputsTopic>()?;
    let safety_rx = stage.subscriber::<SafetyOutputsTopic>()?;
    let requests = Server::<SimService>::open(node)?;
    // Dead-man release and e-stop press only, apart from the ordinary service (as the
    // supervisor's stop service).
    let stop_requests = Server::<SimStopService>::open(node)?;
    // Every handled request, for the recorder (request-response is invisible to it).
    let events_tx = stage.publisher::<OperatorEventTopic>()?;
    // Ready before t0 is taken: the first real-time cycle must not start late.
    let presence = Presence::announce(NAME, node)?;

    let period_ns = cfg.cycle.period_ns();
    let timing = cfg.timing();
    let lockstep = !timing.is_real_time();
    let patient = cfg.patient.model();
    let t0 = if lockstep {
        0
    } else {
        monotonic_ns() + period_ns
    };
    let instance = service_common::instance_id();
    let mut plant = Plant::new(
        &loaded.robot,
        &patient,
        &cfg.plant,
        period_ns,
        t0,
        cfg.sim.seed,
        instance,
    );
    let pace_text = match timing.paced() {
        _ if !lockstep => "real time".to_string(),
        Some(factor) => format!("lockstep paced to {factor} x the wall clock"),
        None => "lockstep, as fast as possible".to_string(),
    };
    log(
        NAME,
        format!(
            "running {} at {} Hz ({pace_text}), patient {} m / {} kg",
            loaded.robot.name, cfg.cycle.rate_hz, cfg.patient.height_m, cfg.patient.mass_kg
        ),
    );
    let pace = match timing {
        Timing::RealTime => Pace::RealTime,
        // io and the supervisor give up on a missing input after lockstep_timeout_ms and still
        // answer; the plant waits twice as long for their answers, so that it only advances
        // without one when the process itself is gone (or frozen), never because of their own
        // timeouts.
        Timing::Lockstep { timeout_ms, .. } => Pace::Lockstep {
            timeout: Duration::from_millis(2 * timeout_ms),
            pacer: timing
                .paced()
                .map(|factor| Pacer::new(factor, plant.t_ns(), monotonic_ns())),
        },
    };
    let mut shell = Shell {
        presence,
        requests,
        stop_requests,
        events_tx,
        stamp: EventStamp::new(instance),
    };
    let ports = PlantPorts {
        sensors: &sensors_tx,
        clock: &clock_tx,
        truth: &truth_tx,
        amp: &amp_rx,
        safety: &safety_rx,
    };
    sim_plant::cycle::run(&mut plant, ports, pace, &MonotonicClock, &mut shell)
}

/// The plant's shell: presence, and the simulation requests (the operator's simulated hands)
/// with an audit record of each (request-response is invisible to the recorder).
struct Shell {
    presence: Presence,
    requests: Server<SimService>,
    /// Dead-man release and e-stop press only, apart from the ordinary service (as the
    /// supervisor's stop service).
    stop_requests: Server<SimStopService>,
    events_tx: Sender<OperatorEventTopic>,
    stamp: EventStamp,
}

impl cycle::Shell for Shell {
    fn stop(&self) -> bool {
        termination_requested()
    }

    fn tick(&mut self) {
        self.presence.tick();
    }
}

impl PlantShell for Shell {
    fn serve_requests(&mut self, plant: &mut Plant) -> Result<()> {
        let (events_tx, stamp) = (&self.events_tx, &mut self.stamp);
        self.stop_requests.serve(|req| {
            let resp = plant.apply_stop_request(req);
            let _ = events_tx.send(&stamp.stamp(OperatorEvent::sim_request(req, &resp)));
            resp
        })?;
        self.requests.serve(|req| {
            let resp = plant.apply_request(req);
            // An audit record that cannot be sent is no reason to stop: the recorder sees the
            // missing seq as a gap.
            let _ = events_tx.send(&stamp.stamp(OperatorEvent::sim_request(req, &resp)));
            resp
        })?;
        Ok(())
    }

    fn stalled(&mut self, t_ns: u64, stalls: u64) {
        log(
            NAME,
            format!(
                "the machine stalled at plant time {:.3} s: simulated time slowed down \
                 ({stalls} stall(s) so far); no check is affected",
                t_ns as f64 * 1e-9,
            ),
        );
    }
}
