//! The plant's loop, the cycle's clock in simulation. Real time: it paces the cycle on the
//! clock (absolute deadlines), publishes sensors and the time base at t_n, and takes the
//! outputs stamped for cycle n at t_n + period. Lockstep: it advances one period only when
//! io's amplifier output and the supervisor's safety output for the current cycle have arrived,
//! or a wall-clock timeout says a process is gone (plant time keeps advancing then, so the
//! hardware watchdog and every budget still run in plant time); paced lockstep then waits for
//! the wall clock to catch up with plant time (`crate::pacing`).

use std::cell::Cell;
use std::time::Duration;

use anyhow::Result;
use cycle::{Clock, RxPort, Shell, TxPort, gather_until};
use ipc_types::{AmpOutputs, ClockTick, GroundTruth, HwSensors, SafetyOutputs, truth_bits};

use crate::Plant;
use crate::pacing::{Pacer, RateMeter};

/// What the plant publishes and receives.
#[derive(Debug, Clone, Copy)]
pub struct PlantPorts<'a> {
    pub sensors: &'a dyn TxPort<HwSensors>,
    pub clock: &'a dyn TxPort<ClockTick>,
    /// Ground truth for tests and recordings, after every step (off the critical path).
    pub truth: &'a dyn TxPort<GroundTruth>,
    pub amp: &'a dyn RxPort<AmpOutputs>,
    pub safety: &'a dyn RxPort<SafetyOutputs>,
}

/// How the plant's time advances.
#[derive(Debug)]
pub enum Pace {
    /// One period per period of the clock.
    RealTime,
    /// When both outputs of the cycle are in, or after `timeout` without them; `pacer` holds
    /// plant time to a multiple of the wall clock (None: as fast as possible).
    Lockstep {
        timeout: Duration,
        pacer: Option<Pacer>,
    },
}

/// The plant's share of its process: the operator's simulated hands (dead-man, e-stop,
/// patient forces) arrive as requests.
pub trait PlantShell: Shell {
    /// Serves the pending simulation requests with `plant`.
    fn serve_requests(&mut self, plant: &mut Plant) -> Result<()>;
    /// The machine stalled in paced lockstep (for the log): plant time slowed at `t_ns`.
    fn stalled(&mut self, _t_ns: u64, _stalls: u64) {}
}

/// Runs the plant until `shell.stop()` or an error of a port.
pub fn run(
    plant: &mut Plant,
    ports: PlantPorts<'_>,
    mut pace: Pace,
    clock: &dyn Clock,
    shell: &mut dyn PlantShell,
) -> Result<()> {
    let lockstep_flag = match pace {
        Pace::Lockstep { .. } => truth_bits::LOCKSTEP,
        Pace::RealTime => 0,
    };
    let period_ns = plant.period_ns();
    let mut rate = RateMeter::default();
    let mut stalls_logged = 0;
    let publish_truth = |plant: &Plant, factor: f64| -> Result<()> {
        let mut truth = plant.truth();
        truth.flags |= lockstep_flag;
        truth.wall_ns = clock.now_ns();
        truth.real_time_factor = factor;
        ports.truth.send(&truth)
    };
    publish_truth(plant, 0.0)?;
    // When the plant woke for the coming sample instant (real time: the sleep at the end of the
    // previous cycle), for the sensors' timing stamp.
    let mut sample_woke_ns: Option<u64> = None;

    while !shell.stop() {
        shell.tick();
        shell.serve_requests(plant)?;
        let cycle_t = plant.t_ns();
        match &mut pace {
            Pace::RealTime => clock.sleep_until_ns(cycle_t),
            Pace::Lockstep {
                pacer: Some(pacer), ..
            } => {
                if let Some(at) = pacer.wake_at(cycle_t, clock.now_ns()) {
                    clock.sleep_until_ns(at);
                }
                if pacer.stalls > stalls_logged {
                    stalls_logged = pacer.stalls;
                    shell.stalled(cycle_t, pacer.stalls);
                }
            }
            Pace::Lockstep { pacer: None, .. } => {}
        }
        let mut sensors = plant.sensors();
        let woke_ns = sample_woke_ns.take().unwrap_or_else(|| clock.now_ns());
        sensors.header.stamp(woke_ns, clock.now_ns());
        ports.sensors.send(&sensors)?;
        ports.clock.send(&plant.tick())?;

        let mut amp: Option<AmpOutputs> = None;
        let mut safety: Option<SafetyOutputs> = None;
        // Whether the safety output is in, for the wait (which port to wait on).
        let safety_in = Cell::new(false);
        let mut collect = || -> Result<bool> {
            ports.amp.drain(&mut |a| {
                if a.header.t_ns == cycle_t {
                    amp = Some(*a);
                }
            })?;
            ports.safety.drain(&mut |s| {
                if s.header.t_ns == cycle_t {
                    safety = Some(*s);
                }
            })?;
            safety_in.set(safety.is_some());
            Ok(amp.is_some() && safety.is_some())
        };
        match &pace {
            Pace::Lockstep { timeout, .. } => gather_until(
                clock.now_ns().saturating_add(timeout.as_nanos() as u64),
                clock,
                shell,
                collect,
                |left| {
                    if safety_in.get() {
                        ports.amp.wait(left)
                    } else {
                        ports.safety.wait(left)
                    }
                },
            )?,
            Pace::RealTime => {
                // Outputs for this cycle must be there before the next sample instant.
                clock.sleep_until_ns(cycle_t + period_ns);
                sample_woke_ns = Some(clock.now_ns());
                collect()?;
            }
        }
        plant.step(amp.as_ref(), safety.as_ref());
        let factor = rate.observe(plant.t_ns(), clock.now_ns());
        publish_truth(plant, factor)?;
    }
    Ok(())
}
