//! sim_plant process: runs the simulated robot and its electronics on iceoryx2.
//!
//! Real time: the plant paces the cycle on CLOCK_MONOTONIC. Lockstep: it advances one period
//! only when io's amplifier output and the supervisor's safety output for the current cycle have
//! arrived, or a wall-clock timeout says a process is gone (plant time keeps advancing then, so
//! the hardware watchdog and every budget still run in plant time); with a real-time factor
//! above 0 it then waits for the wall clock to catch up with plant time (paced lockstep, the
//! default: see `sim_plant::pacing`).

use std::time::Duration;

use anyhow::Result;
use exo_config::SimMode;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use ipc_types::events::{EventStamp, OperatorEvent, OperatorEventTopic};
use ipc_types::requests::{SimService, SimStopService};
use ipc_types::topics::{
    AmpOutputsTopic, CONTROL_BUFFER, ClockTopic, GroundTruthTopic, HwSensorsTopic,
    SafetyOutputsTopic,
};
use ipc_types::{AmpOutputs, SafetyOutputs, truth_bits};
use robot_model::Patient;
use service_common::{
    Receiver, Sender, Server, log, monotonic_ns, sleep_until_ns, termination_requested,
};
use sim_plant::Plant;
use sim_plant::pacing::{Pacer, RateMeter};

const NAME: &str = "sim_plant";

fn main() {
    service_common::run_service(NAME, run)
}

fn run(loaded: &exo_config::LoadedConfig, node: &Node<ipc::Service>) -> Result<()> {
    let cfg = &loaded.config;
    let sensors_tx = Sender::<HwSensorsTopic>::open(node)?;
    let clock_tx = Sender::<ClockTopic>::open(node)?;
    let truth_tx = Sender::<GroundTruthTopic>::open(node)?;
    let amp_rx = Receiver::<AmpOutputsTopic>::open(node, CONTROL_BUFFER)?;
    let safety_rx = Receiver::<SafetyOutputsTopic>::open(node, CONTROL_BUFFER)?;
    let requests = Server::<SimService>::open(node)?;
    // Dead-man release and e-stop press only, apart from the ordinary service (as the
    // supervisor's stop service).
    let stop_requests = Server::<SimStopService>::open(node)?;
    // Every handled request, for the recorder (request-response is invisible to it).
    let events_tx = Sender::<OperatorEventTopic>::open(node)?;
    // Ready before t0 is taken: the first real-time cycle must not start late.
    let mut presence = service_common::Presence::announce(NAME, node)?;

    let period_ns = cfg.cycle.period_ns();
    let lockstep = cfg.sim.mode == SimMode::Lockstep;
    // io and the supervisor give up on a missing input after lockstep_timeout_ms and still
    // answer; the plant waits twice as long for their answers, so that it only advances without
    // one when the process itself is gone (or frozen), never because of their own timeouts.
    let timeout = Duration::from_millis(2 * cfg.sim.lockstep_timeout_ms);
    let patient = Patient {
        height_m: cfg.patient.height_m,
        mass_kg: cfg.patient.mass_kg,
    };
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
    let mut stamp = EventStamp::new(instance);
    let lockstep_flag = if lockstep { truth_bits::LOCKSTEP } else { 0 };
    let pace = if !lockstep {
        "real time".to_string()
    } else if cfg.sim.paced() {
        format!(
            "lockstep paced to {} x the wall clock",
            cfg.sim.real_time_factor
        )
    } else {
        "lockstep, as fast as possible".to_string()
    };
    log(
        NAME,
        format!(
            "running {} at {} Hz ({pace}), patient {} m / {} kg",
            loaded.robot.name, cfg.cycle.rate_hz, cfg.patient.height_m, cfg.patient.mass_kg
        ),
    );
    let mut pacer = cfg
        .sim
        .paced()
        .then(|| Pacer::new(cfg.sim.real_time_factor, plant.t_ns(), monotonic_ns()));
    let mut rate = RateMeter::default();
    let mut stalls_logged = 0;

    let publish_truth = |plant: &Plant, factor: f64| -> Result<()> {
        let mut truth = plant.truth();
        truth.flags |= lockstep_flag;
        truth.wall_ns = monotonic_ns();
        truth.real_time_factor = factor;
        truth_tx.send(&truth)
    };
    publish_truth(&plant, 0.0)?;

    while !termination_requested() {
        presence.tick();
        stop_requests.serve(|req| {
            let resp = plant.apply_stop_request(req);
            let _ = events_tx.send(&stamp.stamp(OperatorEvent::sim_request(req, &resp)));
            resp
        })?;
        requests.serve(|req| {
            let resp = plant.apply_request(req);
            // An audit record that cannot be sent is no reason to stop: the recorder sees the
            // missing seq as a gap.
            let _ = events_tx.send(&stamp.stamp(OperatorEvent::sim_request(req, &resp)));
            resp
        })?;
        let cycle_t = plant.t_ns();
        if !lockstep {
            sleep_until_ns(cycle_t);
        } else if let Some(pacer) = &mut pacer {
            if let Some(at) = pacer.wake_at(cycle_t, monotonic_ns()) {
                sleep_until_ns(at);
            }
            if pacer.stalls > stalls_logged {
                stalls_logged = pacer.stalls;
                log(
                    NAME,
                    format!(
                        "the machine stalled at plant time {:.3} s: simulated time slowed down \
                         ({} stall(s) so far); no check is affected",
                        cycle_t as f64 * 1e-9,
                        pacer.stalls
                    ),
                );
            }
        }
        sensors_tx.send(&plant.sensors())?;
        clock_tx.send(&plant.tick())?;

        let mut amp: Option<AmpOutputs> = None;
        let mut safety: Option<SafetyOutputs> = None;
        let collect =
            |amp: &mut Option<AmpOutputs>, safety: &mut Option<SafetyOutputs>| -> Result<()> {
                amp_rx.drain(|a| {
                    if a.header.t_ns == cycle_t {
                        *amp = Some(*a);
                    }
                })?;
                safety_rx.drain(|s| {
                    if s.header.t_ns == cycle_t {
                        *safety = Some(*s);
                    }
                })?;
                Ok(())
            };
        if lockstep {
            let deadline = monotonic_ns() + timeout.as_nanos() as u64;
            loop {
                collect(&mut amp, &mut safety)?;
                let now = monotonic_ns();
                if (amp.is_some() && safety.is_some()) || now >= deadline || termination_requested()
                {
                    break;
                }
                let remaining = Duration::from_nanos(deadline - now);
                if safety.is_none() {
                    safety_rx.wait(remaining)?;
                } else {
                    amp_rx.wait(remaining)?;
                }
            }
        } else {
            // Outputs for this cycle must be there before the next sample instant.
            sleep_until_ns(cycle_t + period_ns);
            collect(&mut amp, &mut safety)?;
        }
        plant.step(amp.as_ref(), safety.as_ref());
        let factor = rate.observe(plant.t_ns(), monotonic_ns());
        publish_truth(&plant, factor)?;
    }
    Ok(())
}
