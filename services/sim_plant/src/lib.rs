//! The simulated plant's pure core: the robot with a passive patient arm, its electronics
//! (encoders, potentiometers, F/T sensors, current amplifiers, power relay, windowed hardware
//! watchdog, e-stop and dead-man inputs) and fault injection, advanced one control period per
//! [`Plant::step`]. No IPC, no clock, no allocation after [`Plant::new`]; all noise comes from a
//! seeded generator, so the same seed and inputs give the same samples.
//!
//! # Timing within a step
//!
//! `step` models the period from `t_n` to `t_n+1`. At `t_n` the plant takes the supervisor's
//! outputs (relay command, watchdog line) and io's amplifier outputs for cycle n; the watchdog
//! sees the line's edge at `t_n`; the relay takes its state for the whole period; then the
//! amplifiers and the arm are integrated over the period in `substeps` steps. After the step the
//! sensors, the tick and the ground truth describe `t_n+1` (the truth's "received" flags and
//! `amp_enabled` describe the step just done).
//!
//! # Modelling choices (see also the modules)
//!
//! - Dynamics: `M(q) qdd + C(q,qd) qd + G(q) = tau_motor + tau_spring(q) - tau_friction(qd) +
//!   tau_end_stop(q, qd) + tau_patient + tau_external` on the robot with the patient's arm
//!   (`Robot::with_patient`). Semi-implicit Euler in which friction and end stops, the stiff
//!   terms, are linearised and taken implicitly (`(M + h D) dqd = h tau`), so the stiction-like
//!   smoothed friction is stable for any smoothing speed: the arm stands still without power where
//!   the residual torque is below the breakaway torque, as on the real robot. M, C qd and G are
//!   evaluated once per cycle (they change by well under a percent within a millisecond), the
//!   other terms every substep.
//! - With the paper's spring and a passive patient arm the residual torque on the arm-elevation
//!   axis is above its breakaway torque in most postures (the spring of the ARMin III paper (Nef, Guidali, Riener 2009), eq. (20), is
//!   sized for the robot's own masses): without power the arm then sinks onto the lower end stop
//!   and rests there. The plant reproduces this; it does not hide it.
//! - Without power each joint is held as its robot file declares (`Actuator::unpowered_hold`):
//!   by friction and the spring alone, by a spring-applied holding brake, or by dynamic braking
//!   (windings shorted by the relay's rest contact while the relay is open: viscous
//!   `k_t^2 / R * N^2 * qd`). A brake is released only while its coil has power: the relay
//!   closed and io's `AmpOutputs::brake_release` bit for the joint set in a fresh output (it
//!   drops like an enable line after one missed io output). Once its coil loses power it engages
//!   after the robot file's `brake_engagement_time_s` (counted in whole cycles; without one, in
//!   the same cycle: the delay is then not modelled), and from then on its torque adds to the
//!   breakaway torque: it holds below it and slips beyond it with that torque. Releasing is
//!   immediate (a real brake's release delay is not modelled). Both holds are taken implicitly
//!   like friction.
//! - Amplifiers: an amplifier drives only while its enable bit is high, motor power is on, and an
//!   io output arrived in this cycle or the previous one (the analogue outputs hold their value
//!   for one missed cycle; from the second missed cycle on the amplifiers are off). A disabled
//!   amplifier carries no current (its bridge is off). The current follows the setpoint with a
//!   first-order lag, exactly discretised, and never exceeds the joint's current limit. A
//!   non-finite setpoint drives zero current. An output with the wrong joint count drives nothing.
//! - Relay: closed while commanded closed, the watchdog is armed and not latched, the e-stop is
//!   released, and no restart interlock is set. The watchdog latches a trip that happens while
//!   the relay is commanded closed (never the power-up state) and keeps power off until a
//!   rising edge of `SafetyOutputs::watchdog_reset` with the relay commanded open: the
//!   supervisor sends it only after an operator reset (`input_bits::WATCHDOG_LATCHED` shows the
//!   latch). The same latch is set while the supervisor's fault-latch line
//!   (`SafetyOutputs::fault_latch`, high in Fault) is high, and the reset edge clears it only
//!   with that line low. A new plant (a power cycle) starts unlatched. The interlock (as in a safety relay with monitored restart) is set
//!   whenever the e-stop or the watchdog holds the relay open and is cleared only once the
//!   command has been seen open: releasing the e-stop never re-closes the relay by itself.
//!   A welded relay stays closed once closed, whatever the command, watchdog or e-stop.
//! - Injected faults act exactly while active (from their start to their end or CLEAR_FAULTS);
//!   once a fault ends, its sensor returns to the true reading (the lost counts of a drifting or
//!   stuck encoder are restored: simulated hardware is repaired, not re-referenced). CLEAR_FAULTS
//!   also removes a welded relay: this is a simulation, and a test campaign must be able to
//!   continue. [`ipc_types::GroundTruth`] reports the active fault that started last.
//! - External torque (`external_torque`) acts on the joint like the patient's active torque,
//!   through the cuffs (a spasm, or a collision transmitted through the arm): the F/T sensors see
//!   it. `GroundTruth::patient_torque_nm` is the sum of both.

//!
//! # Fault injection (SimRequest INJECT)
//!
//! `joint` is a joint index, for `ft_*` an F/T sensor index, and is ignored for the plant-wide
//! faults (reported as [`NO_JOINT`]). `at_ns` = 0 or a time already past starts the fault now;
//! `duration_ns` = 0 lasts until CLEAR_FAULTS. Up to 16 faults at once (several on one joint
//! add up); a full table refuses with `Busy`.
//!
//! | fault | magnitude | signature |
//! |---|---|---|
//! | `encoder_jump` | counts (+-1e12) | count offset by `magnitude` from the start sample |
//! | `encoder_drift` | counts/s (+-1e9) | count offset grows by `magnitude` per second |
//! | `encoder_stuck` | - | count frozen at its value at the start |
//! | `pot_drift` | rad/s (+-100) | potentiometer angle offset grows by `magnitude` per second |
//! | `pot_open` / `pot_short` | - | ADC code 0 / `adc_max_code` (the supply rails) |
//! | `sensor_noise` | factor (0..1000) | the joint's potentiometer and current-monitor noise x `magnitude` |
//! | `ft_offset` | N (+-1e5) | force offset along the sensor's z axis |
//! | `ft_stuck` | - | all six channels frozen at their values at the start |
//! | `amp_fault` | - | amplifier fault input bit set; that amplifier stops driving |
//! | `amp_runaway` | fraction of the current limit (+-1) | the amplifier drives `magnitude` x limit whenever powered, ignoring enable and setpoint |
//! | `relay_welded` | - | once closed the relay stays closed (command, watchdog, e-stop ignored) |
//! | `external_torque` | Nm (+-1000) | torque on the joint through the cuffs (moves the arm, seen by the F/T sensors) |
//! | `watchdog_line_stuck` | - | the watchdog line keeps its level whatever the supervisor writes |
//!
//! Besides injected faults, an enabled amplifier that receives a setpoint that is not finite or
//! beyond its current limit refuses it: it stops driving and raises its fault input until its
//! enable line goes low (a digitally commanded amplifier validating its input). No such value
//! ever becomes motor current.

// Per-joint arrays are indexed in parallel (state, constants, outputs): index loops read best.
#![allow(clippy::needless_range_loop)]

pub mod category0;
pub mod cycle;
mod faults;
mod ft;
pub mod pacing;
mod rng;
mod solve;
mod watchdog;

use exo_config::PlantConfig;
use ipc_types::requests::{SimRequest, SimResponse, sim_kind};
use ipc_types::{
    AmpOutputs, ClockTick, GroundTruth, Header, HwSensors, MAX_FT_SENSORS, NO_JOINT, PlantFault,
    RejectReason, SafetyOutputs, input_bits, truth_bits,
};
use robot_model::{JointVector, MAX_JOINTS, MassMatrix, Patient, Robot};

use faults::FaultTable;
use rng::NoiseRng;
use watchdog::Watchdog;

/// Largest active patient torque a PATIENT_TORQUE request may set, Nm (N): well above what a
/// patient's shoulder or elbow produces, so that any realistic test value is accepted.
const MAX_PATIENT_TORQUE_NM: f64 = 200.0;

/// Per-joint constants taken from the robot file and the configuration at start.
#[derive(Debug, Clone, Copy, Default)]
struct JointConstants {
    rad_per_count: f64,
    torque_per_amp: f64,
    current_limit_a: f64,
    amps_per_code: f64,
    pot_noise_std: f64,
    pot_adc_max: u32,
    /// Fraction of the distance to the true angle the lagging pot wiper covers per substep.
    pot_lag_alpha: f64,
    stop_min: f64,
    stop_max: f64,
    friction_static: f64,
    friction_viscous: f64,
    /// Viscous coefficient added while the relay is open (dynamic braking of shorted windings).
    unpowered_damping: f64,
    /// Breakaway torque added while the holding brake is engaged.
    brake_torque: f64,
    /// Time from the release line's drop to the brake's full torque, s.
    brake_engagement_s: f64,
}

/// Standard normal samples drawn for one sample instant (drawn in a fixed order every cycle).
#[derive(Debug, Clone, Copy)]
struct NoiseDraws {
    pot: JointVector,
    current: JointVector,
    ft: [[f64; 6]; MAX_FT_SENSORS],
}

impl NoiseDraws {
    fn draw(rng: &mut NoiseRng, n_joints: usize, n_ft: usize) -> Self {
        let mut d = Self {
            pot: [0.0; MAX_JOINTS],
            current: [0.0; MAX_JOINTS],
            ft: [[0.0; 6]; MAX_FT_SENSORS],
        };
        for j in 0..n_joints {
            d.pot[j] = rng.normal();
            d.current[j] = rng.normal();
        }
        for s in d.ft.iter_mut().take(n_ft) {
            for v in s.iter_mut() {
                *v = rng.normal();
            }
        }
        d
    }
}

/// Dead-man and e-stop changes that can wait for their plant time at once.
const MAX_SCHEDULED_SWITCHES: usize = 4;

/// The simulated robot, its electronics and its patient.
#[derive(Debug, Clone)]
pub struct Plant {
    /// The robot with the patient's passive arm.
    robot: Robot,
    n_joints: usize,
    n_ft: usize,
    joints: [JointConstants; MAX_JOINTS],
    ft_routes: [Option<usize>; MAX_JOINTS],
    period_ns: u64,
    t0_ns: u64,
    cycle: u64,
    instance: u64,
    substeps: u32,
    /// Substep length, s.
    h: f64,
    /// Per-substep decay of the amplifier current towards its target.
    amp_decay: f64,
    end_stop_stiffness: f64,
    end_stop_damping: f64,
    friction_smoothing: f64,
    current_noise_std_a: f64,
    ft_force_noise_std_n: f64,
    ft_torque_noise_std_nm: f64,

    q: JointVector,
    qd: JointVector,
    q_powerup: JointVector,
    /// Angle the potentiometer reading follows with its lag.
    q_pot_lagged: JointVector,
    current_a: JointVector,

    estop_pressed: bool,
    deadman_held: bool,
    /// Dead-man and e-stop changes requested for a later plant time (kind, on, at_ns), so a
    /// test bench can place them on an exact cycle.
    scheduled_switches: [Option<(u32, bool, u64)>; MAX_SCHEDULED_SWITCHES],
    patient_torque: JointVector,

    last_amp: AmpOutputs,
    /// Amplifiers that refused a setpoint (not finite, or beyond their current limit) and
    /// show it on their fault output until their enable line goes low — as a digitally
    /// commanded amplifier validates its input; such a value never becomes current.
    amp_setpoint_fault: u32,
    io_received_prev: bool,
    relay_commanded_closed: bool,
    line_level: bool,
    /// Level of the watchdog's manual reset line (kept while the supervisor is silent).
    reset_level: bool,
    /// Level of the supervisor's fault-latch line (kept while the supervisor is silent).
    fault_latch_level: bool,
    relay_closed: bool,
    restart_interlock: bool,
    watchdog: Watchdog,

    io_received: bool,
    supervisor_received: bool,
    amp_driving: u32,
    /// Time each brake's release line has been without power, s (0 while released; starts
    /// engaged, as at power-up).
    brake_unreleased_s: JointVector,
    /// Brakes holding (bit per joint): unreleased for their engagement time.
    brake_engaged: u32,
    io_missing_cycles: u64,
    supervisor_missing_cycles: u64,

    rng: NoiseRng,
    noise: NoiseDraws,
    faults: FaultTable,
}

/// `x` if finite, else 0.
fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

/// Rounds to an i32 ADC/gauge code, saturating (NaN reads 0).
fn to_i32_code(x: f64) -> i32 {
    if x.is_nan() {
        0
    } else {
        x.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

/// Floor to an i64 count, saturating (NaN reads 0).
fn to_i64_count(x: f64) -> i64 {
    if x.is_nan() {
        0
    } else {
        x.floor().clamp(i64::MIN as f64, i64::MAX as f64) as i64
    }
}

impl Plant {
    /// A plant at cycle 0 (plant time `t0_ns`), arm at the configured posture and at rest, relay
    /// open, watchdog tripped (as at power-up), e-stop released, dead-man not held.
    ///
    /// `robot` is the robot without patient; the patient's passive arm is added here.
    pub fn new(
        robot: &Robot,
        patient: &Patient,
        config: &PlantConfig,
        period_ns: u64,
        t0_ns: u64,
        seed: u64,
        instance: u64,
    ) -> Plant {
        let robot = robot.with_patient(patient);
        let n_joints = robot.dof().min(MAX_JOINTS);
        let n_ft = robot.ft_sensors.len().min(MAX_FT_SENSORS);
        let period_ns = period_ns.max(1);
        let substeps = config.substeps.max(1);
        let h = period_ns as f64 * 1.0e-9 / f64::from(substeps);
        let lag_alpha = |tau: f64| {
            if tau > 0.0 {
                1.0 - (-h / tau).exp()
            } else {
                1.0
            }
        };
        let mut joints = [JointConstants::default(); MAX_JOINTS];
        for (c, joint) in joints.iter_mut().zip(&robot.joints) {
            *c = JointConstants {
                rad_per_count: joint.rad_per_count(),
                torque_per_amp: joint.actuator.torque_per_amp(),
                current_limit_a: joint.actuator.current_limit_a.max(0.0),
                amps_per_code: joint.current_monitor.amps_per_code,
                pot_noise_std: joint.pot.noise_std_rad * config.pot_noise_scale,
                pot_adc_max: joint.pot.adc_max_code,
                pot_lag_alpha: lag_alpha(joint.pot.lag_time_constant_s),
                stop_min: joint.limits.stop_min,
                stop_max: joint.limits.stop_max,
                friction_static: joint.friction.static_nm,
                friction_viscous: joint.friction.viscous_nm_s_per_rad,
                unpowered_damping: joint.actuator.unpowered_damping(),
                brake_torque: joint.actuator.unpowered_holding_torque(),
                brake_engagement_s: joint.actuator.brake_engagement_time_s(),
            };
        }
        let amp_tau = 1.0 / (2.0 * core::f64::consts::PI * config.amp_bandwidth_hz.max(1.0));
        let mut rng = NoiseRng::new(seed);
        let noise = NoiseDraws::draw(&mut rng, n_joints, n_ft);
        let ft_routes = ft::torque_routes(&robot);
        let mut plant = Plant {
            n_joints,
            n_ft,
            joints,
            ft_routes,
            period_ns,
            t0_ns,
            cycle: 0,
            instance,
            substeps,
            h,
            amp_decay: (-h / amp_tau).exp(),
            end_stop_stiffness: config.end_stop_stiffness,
            end_stop_damping: config.end_stop_damping,
            friction_smoothing: config.friction_smoothing_speed.max(1.0e-9),
            current_noise_std_a: config.current_noise_std_a,
            ft_force_noise_std_n: config.ft_force_noise_std_n,
            ft_torque_noise_std_nm: config.ft_torque_noise_std_nm,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            q_powerup: [0.0; MAX_JOINTS],
            q_pot_lagged: [0.0; MAX_JOINTS],
            current_a: [0.0; MAX_JOINTS],
            estop_pressed: false,
            deadman_held: false,
            scheduled_switches: [None; MAX_SCHEDULED_SWITCHES],
            patient_torque: [0.0; MAX_JOINTS],
            brake_unreleased_s: [f64::INFINITY; MAX_JOINTS],
            brake_engaged: 0,
            last_amp: AmpOutputs::zeroed(),
            amp_setpoint_fault: 0,
            io_received_prev: false,
            relay_commanded_closed: false,
            line_level: false,
            reset_level: false,
            fault_latch_level: false,
            relay_closed: false,
            restart_interlock: true,
            watchdog: Watchdog::new(
                config.watchdog_min_interval_ns(),
                config.watchdog_max_interval_ns(),
                config.watchdog_rearm_edges,
            ),
            io_received: false,
            supervisor_received: false,
            amp_driving: 0,
            io_missing_cycles: 0,
            supervisor_missing_cycles: 0,
            rng,
            noise,
            faults: FaultTable::new(),
            robot,
        };
        let posture = config.initial_posture(&plant.robot);
        plant.set_joint_positions(&posture);
        plant
    }

    /// Plant time of the current cycle, ns.
    pub fn t_ns(&self) -> u64 {
        self.t0_ns
            .saturating_add(self.cycle.saturating_mul(self.period_ns))
    }

    /// The cycle period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Cycles completed since start (the current cycle's number).
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    fn header(&self) -> Header {
        Header {
            seq: self.cycle,
            source_seq: 0,
            t_ns: self.t_ns(),
            instance: self.instance,
            woke_ns: 0,
            sent_ns: 0,
        }
    }

    /// Places the arm at `q` (rad, m), at rest. Before the first step this is the power-up
    /// posture: encoders count from it and the potentiometers read it. Later it moves the arm
    /// instantly: the encoders see the jump, the potentiometers follow with their lag.
    /// Non-finite entries are ignored; positions are kept within the end stops.
    pub fn set_joint_positions(&mut self, q: &JointVector) {
        for j in 0..self.n_joints {
            let c = &self.joints[j];
            if !q[j].is_finite() {
                continue;
            }
            self.q[j] = q[j].max(c.stop_min).min(c.stop_max);
            self.qd[j] = 0.0;
            if self.cycle == 0 {
                self.q_powerup[j] = self.q[j];
                self.q_pot_lagged[j] = self.q[j];
            }
        }
        let t = self.t_ns();
        self.freeze_stuck_sensors(t);
    }

    /// The clock tick of the current cycle.
    pub fn tick(&self) -> ClockTick {
        ClockTick {
            header: self.header(),
            period_ns: self.period_ns,
        }
    }

    /// The digital inputs as the electronics read them now.
    fn inputs(&self) -> u32 {
        let mut bits = 0;
        if self.estop_pressed {
            bits |= input_bits::ESTOP_PRESSED;
        }
        if self.deadman_held {
            bits |= input_bits::DEADMAN_HELD;
        }
        if self.relay_closed {
            bits |= input_bits::RELAY_FEEDBACK_CLOSED;
        }
        if self.watchdog.tripped() {
            bits |= input_bits::WATCHDOG_TRIPPED;
        }
        if self.watchdog.latched() {
            bits |= input_bits::WATCHDOG_LATCHED;
        }
        bits
    }

    /// Product of the active `sensor_noise` factors on joint `j`.
    fn noise_factor(&self, j: usize, t: u64) -> f64 {
        self.faults
            .iter()
            .filter(|f| f.is(PlantFault::SensorNoise, j, t))
            .map(|f| f.magnitude)
            .product()
    }

    /// Encoder reading of joint `j` at `t`; `with_stuck` = false ignores `encoder_stuck`.
    fn encoder_count(&self, j: usize, t: u64, with_stuck: bool) -> i64 {
        let mut counts = (self.q[j] - self.q_powerup[j]) / self.joints[j].rad_per_count;
        let mut jump: i64 = 0;
        for f in self.faults.active(t).filter(|f| f.joint as usize == j) {
            match f.kind {
                PlantFault::EncoderDrift => counts += f.magnitude * f.elapsed_s(t),
                PlantFault::EncoderJump => {
                    jump = jump.saturating_add(to_i64_count(f.magnitude.round()))
                }
                PlantFault::EncoderStuck if with_stuck => {
                    if let Some(frozen) = f.frozen_counts {
                        return frozen;
                    }
                }
                _ => {}
            }
        }
        to_i64_count(counts).saturating_add(jump)
    }

    /// Potentiometer ADC code of joint `j` at `t`.
    fn pot_code(&self, j: usize, t: u64) -> u32 {
        let c = &self.joints[j];
        let mut angle = self.q_pot_lagged[j];
        for f in self.faults.active(t).filter(|f| f.joint as usize == j) {
            match f.kind {
                PlantFault::PotOpen => return 0,
                PlantFault::PotShort => return c.pot_adc_max,
                PlantFault::PotDrift => angle += f.magnitude * f.elapsed_s(t),
                _ => {}
            }
        }
        angle += self.noise.pot[j] * c.pot_noise_std * self.noise_factor(j, t);
        let code = self.robot.joints[j].position_to_pot_code(angle);
        if code.is_nan() {
            0
        } else {
            code.round().clamp(0.0, f64::from(c.pot_adc_max)) as u32
        }
    }

    /// Current monitor ADC code of joint `j` at `t`.
    fn current_code(&self, j: usize, t: u64) -> i32 {
        let c = &self.joints[j];
        let noisy = self.current_a[j]
            + self.noise.current[j] * self.current_noise_std_a * self.noise_factor(j, t);
        if c.amps_per_code > 0.0 {
            to_i32_code(noisy / c.amps_per_code)
        } else {
            0
        }
    }

    /// Torque applied through the cuffs at `t`: the patient's active torque plus injected
    /// external torques.
    fn cuff_torque(&self, t: u64) -> JointVector {
        let mut tau = self.patient_torque;
        for f in self
            .faults
            .active(t)
            .filter(|f| f.kind == PlantFault::ExternalTorque)
        {
            if let Some(x) = tau.get_mut(f.joint as usize) {
                *x += f.magnitude;
            }
        }
        tau
    }

    /// F/T gauge counts at `t`; `with_stuck` = false ignores `ft_stuck`.
    fn ft_counts(&self, t: u64, with_stuck: bool) -> [[i32; 6]; MAX_FT_SENSORS] {
        let wrenches =
            ft::interaction_wrenches(&self.robot, &self.ft_routes, &self.q, &self.cuff_torque(t));
        let mut out = [[0; 6]; MAX_FT_SENSORS];
        for s in 0..self.n_ft {
            let sensor = &self.robot.ft_sensors[s];
            let mut w = wrenches[s];
            let mut frozen = None;
            for f in self.faults.active(t).filter(|f| f.joint as usize == s) {
                match f.kind {
                    // Along the sensor's z axis: |F| grows by exactly the magnitude at rest.
                    PlantFault::FtOffset => w[2] += f.magnitude,
                    PlantFault::FtStuck if with_stuck => frozen = frozen.or(f.frozen_ft),
                    _ => {}
                }
            }
            if let Some(counts) = frozen {
                out[s] = counts;
                continue;
            }
            for (k, value) in w.iter().enumerate() {
                let (std, per_count, range) = if k < 3 {
                    (
                        self.ft_force_noise_std_n,
                        sensor.n_per_count,
                        sensor.max_force_n,
                    )
                } else {
                    (
                        self.ft_torque_noise_std_nm,
                        sensor.nm_per_count,
                        sensor.max_torque_nm,
                    )
                };
                // The gauge saturates at its measuring range.
                let range = range.abs();
                let reading = (value + self.noise.ft[s][k] * std).max(-range).min(range);
                out[s][k] = if per_count > 0.0 {
                    to_i32_code(reading / per_count)
                } else {
                    0
                };
            }
        }
        out
    }

    /// Takes the frozen readings of `encoder_stuck` and `ft_stuck` faults that became active.
    fn freeze_stuck_sensors(&mut self, t: u64) {
        let mut pending_enc = [None; faults::MAX_FAULTS];
        let mut pending_ft = [None; faults::MAX_FAULTS];
        let mut ft_now = None;
        for (i, f) in self.faults.iter().enumerate() {
            if !f.active_at(t) {
                continue;
            }
            let j = f.joint as usize;
            match f.kind {
                PlantFault::EncoderStuck if f.frozen_counts.is_none() && j < self.n_joints => {
                    pending_enc[i] = Some(self.encoder_count(j, t, false));
                }
                PlantFault::FtStuck if f.frozen_ft.is_none() && j < self.n_ft => {
                    let counts = *ft_now.get_or_insert_with(|| self.ft_counts(t, false));
                    pending_ft[i] = Some(counts[j]);
                }
                _ => {}
            }
        }
        for (i, f) in self.faults.iter_mut().enumerate() {
            if let Some(c) = pending_enc[i] {
                f.frozen_counts = Some(c);
            }
            if let Some(c) = pending_ft[i] {
                f.frozen_ft = Some(c);
            }
        }
    }

    /// What the electronics read at the current time.
    pub fn sensors(&self) -> HwSensors {
        let t = self.t_ns();
        let mut s = HwSensors::zeroed();
        s.header = self.header();
        s.n_joints = self.n_joints as u32;
        s.n_ft = self.n_ft as u32;
        s.inputs = self.inputs();
        for j in 0..self.n_joints {
            s.encoder_counts[j] = self.encoder_count(j, t, true);
            s.pot_adc[j] = self.pot_code(j, t);
            s.current_adc[j] = self.current_code(j, t);
            if self.faults.has(PlantFault::AmpFault, j, t)
                || self.amp_setpoint_fault & (1 << j) != 0
            {
                s.amp_fault |= 1 << j;
            }
        }
        s.ft_counts = self.ft_counts(t, true);
        s
    }

    /// The ground truth at the current time (received flags and `amp_enabled` for the last step).
    ///
    /// `POWERED` and `RELAY_CLOSED` both mean the relay's contacts are closed: with a welded
    /// relay the motors have power even while the watchdog is tripped. `patient_torque_nm` is the
    /// patient's active torque plus injected external torque. The fault fields describe the
    /// active injected fault that started last (kind 0 and [`NO_JOINT`] when none is active).
    pub fn truth(&self) -> GroundTruth {
        let t = self.t_ns();
        let mut g = GroundTruth::zeroed();
        g.header = self.header();
        g.n_joints = self.n_joints as u32;
        let flag = |on: bool, bit: u32| if on { bit } else { 0 };
        g.flags = flag(self.relay_closed, truth_bits::POWERED)
            | flag(self.relay_closed, truth_bits::RELAY_CLOSED)
            | flag(self.watchdog.tripped(), truth_bits::WATCHDOG_TRIPPED)
            | flag(self.estop_pressed, truth_bits::ESTOP_PRESSED)
            | flag(self.deadman_held, truth_bits::DEADMAN_HELD)
            | flag(self.io_received, truth_bits::IO_OUTPUT_RECEIVED)
            | flag(
                self.supervisor_received,
                truth_bits::SUPERVISOR_OUTPUT_RECEIVED,
            );
        g.amp_enabled = self.amp_driving;
        if let Some(f) = self.faults.most_recent(t) {
            g.fault_kind = f.kind.as_u32();
            g.fault_joint = f.joint;
            g.fault_magnitude = f.magnitude;
            g.fault_start_ns = f.start_ns;
        } else {
            g.fault_joint = NO_JOINT;
        }
        g.io_missing_cycles = self.io_missing_cycles;
        g.supervisor_missing_cycles = self.supervisor_missing_cycles;
        let cuff = self.cuff_torque(t);
        for j in 0..self.n_joints {
            g.q[j] = self.q[j];
            g.qd[j] = self.qd[j];
            g.motor_current_a[j] = self.current_a[j];
            g.motor_torque_nm[j] = self.current_a[j] * self.joints[j].torque_per_amp;
            g.patient_torque_nm[j] = cuff[j];
        }
        g
    }

    /// Takes the supervisor's outputs at time `t` and sets the relay for the coming period.
    fn update_relay(&mut self, safety: Option<&SafetyOutputs>, t: u64) {
        self.supervisor_received = safety.is_some();
        match safety {
            Some(out) => {
                // Only an explicit 1 energises the relay coil; anything else is "open".
                self.relay_commanded_closed = out.relay_close == 1;
                if !self.faults.has_global(PlantFault::WatchdogLineStuck, t) {
                    self.line_level = out.watchdog_level != 0;
                }
                self.reset_level = out.watchdog_reset == 1;
                // Anything but an explicit 0 is a latched fault.
                self.fault_latch_level = out.fault_latch != 0;
            }
            // Digital outputs keep their level while the supervisor is silent.
            None => self.supervisor_missing_cycles += 1,
        }
        self.watchdog
            .observe(self.line_level, t, self.relay_commanded_closed);
        self.watchdog.observe_fault_latch(self.fault_latch_level);
        self.watchdog
            .observe_reset(self.reset_level, self.relay_commanded_closed);
        let chain_ok = !self.watchdog.holds_relay_open() && !self.estop_pressed;
        if !chain_ok {
            self.restart_interlock = true;
        } else if !self.relay_commanded_closed {
            self.restart_interlock = false;
        }
        let energised = self.relay_commanded_closed && chain_ok && !self.restart_interlock;
        let welded = self.relay_closed && self.faults.has_global(PlantFault::RelayWelded, t);
        self.relay_closed = energised || welded;
    }

    /// Sets each amplifier's target current for the coming period; returns the targets.
    fn update_amplifiers(&mut self, amp: Option<&AmpOutputs>, t: u64) -> JointVector {
        self.io_received = amp.is_some();
        match amp {
            Some(out) => self.last_amp = *out,
            None => self.io_missing_cycles += 1,
        }
        let outputs_fresh = self.io_received || self.io_received_prev;
        self.io_received_prev = self.io_received;
        let layout_ok = self.last_amp.n_joints as usize == self.n_joints;
        let powered = self.relay_closed;
        let mut target = [0.0; MAX_JOINTS];
        self.amp_driving = 0;
        for j in 0..self.n_joints {
            let limit = self.joints[j].current_limit_a;
            let enabled = self.last_amp.enable & (1 << j) != 0;
            let setpoint = self.last_amp.current_a[j];
            if !enabled {
                self.amp_setpoint_fault &= !(1 << j);
            } else if self.io_received && (!setpoint.is_finite() || setpoint.abs() > limit) {
                self.amp_setpoint_fault |= 1 << j;
            }
            let faulted = self.faults.has(PlantFault::AmpFault, j, t)
                || self.amp_setpoint_fault & (1 << j) != 0;
            let mut drive = powered && outputs_fresh && layout_ok && enabled && !faulted;
            if drive {
                target[j] = finite_or_zero(self.last_amp.current_a[j]).clamp(-limit, limit);
            }
            // A runaway amplifier drives whenever it has power, whatever io writes.
            let runaway = self
                .faults
                .active(t)
                .find(|f| f.kind == PlantFault::AmpRunaway && f.joint as usize == j);
            if let Some(f) = runaway
                && powered
                && !faulted
            {
                drive = true;
                target[j] = (f.magnitude * limit).clamp(-limit, limit);
            }
            if drive {
                self.amp_driving |= 1 << j;
            } else {
                self.current_a[j] = 0.0;
            }
            // A brake's coil is fed through the power relay like the amplifiers, and its
            // digital output drops with io's outputs like an enable line.
            let released = powered
                && outputs_fresh
                && layout_ok
                && self.last_amp.brake_release & (1 << j) != 0;
            if released {
                self.brake_unreleased_s[j] = 0.0;
            } else {
                self.brake_unreleased_s[j] += self.period_ns as f64 * 1.0e-9;
            }
            let engaged = !released
                && self.joints[j].brake_torque > 0.0
                && self.brake_unreleased_s[j] >= self.joints[j].brake_engagement_s;
            if engaged {
                self.brake_engaged |= 1 << j;
            } else {
                self.brake_engaged &= !(1 << j);
            }
        }
        target
    }

    /// Joint torque of the smoothed friction model and its slope d(torque)/d(speed), with what
    /// holds the joint without power: an engaged brake adds to the breakaway torque (it holds
    /// below its torque and slips with it beyond), shorted windings add viscous damping. The
    /// brake engages its engagement time after its release line lost power (relay open, or io's
    /// `brake_release` bit clear); the windings are shorted exactly while the relay's contacts
    /// are open (its rest contact; a welded relay keeps them driven).
    fn friction(&self, j: usize, w: f64) -> (f64, f64) {
        let c = &self.joints[j];
        let mut coulomb = c.friction_static;
        let mut viscous = c.friction_viscous;
        if self.brake_engaged & (1 << j) != 0 {
            coulomb += c.brake_torque;
        }
        if !self.relay_closed {
            viscous += c.unpowered_damping;
        }
        let th = (w / self.friction_smoothing).tanh();
        (
            coulomb * th + viscous * w,
            coulomb * (1.0 - th * th) / self.friction_smoothing + viscous,
        )
    }

    /// End-stop torque (push only) and its slope with respect to the new speed (stiffness
    /// through the position update, plus damping).
    fn end_stop(&self, j: usize, q: f64, w: f64) -> (f64, f64) {
        let c = &self.joints[j];
        let (k, d) = (self.end_stop_stiffness, self.end_stop_damping);
        let slope = k * self.h + d;
        if q > c.stop_max {
            let tau = -k * (q - c.stop_max) - d * w;
            if tau < 0.0 { (tau, slope) } else { (0.0, 0.0) }
        } else if q < c.stop_min {
            let tau = k * (c.stop_min - q) - d * w;
            if tau > 0.0 { (tau, slope) } else { (0.0, 0.0) }
        } else {
            (0.0, 0.0)
        }
    }

    /// One integration substep. `rigid` holds the cycle's rigid-body terms: the mass matrix and
    /// the torque `tau_ext - C qd - G` (cuff torques, Coriolis and gravity).
    fn substep(&mut self, mass: &MassMatrix, rigid: &JointVector, tau_motor: &JointVector) {
        let n = self.n_joints;
        let h = self.h;
        let spring = self.robot.spring_torque(&self.q);
        let mut a: solve::Square = [[0.0; MAX_JOINTS]; MAX_JOINTS];
        let mut dqd = [0.0; MAX_JOINTS];
        for j in 0..n {
            let (f, df) = self.friction(j, self.qd[j]);
            let (stop, dstop) = self.end_stop(j, self.q[j], self.qd[j]);
            dqd[j] = h * (tau_motor[j] + spring[j] - f + stop + rigid[j]);
            for (k, a_jk) in a[j].iter_mut().enumerate().take(n) {
                *a_jk = mass[(j, k)];
            }
            a[j][j] += h * (df + dstop);
        }
        if solve::cholesky_solve(&mut a, &mut dqd, n) {
            for j in 0..n {
                self.qd[j] += dqd[j];
                self.q[j] += h * self.qd[j];
            }
        } else {
            // Only a broken model gets here: stop the arm rather than let NaN into the state.
            self.qd = [0.0; MAX_JOINTS];
        }
        for j in 0..n {
            let alpha = self.joints[j].pot_lag_alpha;
            self.q_pot_lagged[j] += alpha * (self.q[j] - self.q_pot_lagged[j]);
        }
    }

    /// Advances one period. `amp` / `safety` are the outputs that arrived for this cycle, None if
    /// they did not.
    pub fn step(&mut self, amp: Option<&AmpOutputs>, safety: Option<&SafetyOutputs>) {
        let t = self.t_ns();
        self.update_relay(safety, t);
        let target = self.update_amplifiers(amp, t);
        // The rigid-body terms change by well under a percent within a cycle (joint speeds of a
        // few rad/s), so they are evaluated once per cycle; the fast and stiff terms (current,
        // friction, end stops, spring) are evaluated every substep.
        let tau_cuff = self.cuff_torque(t);
        let mass = self.robot.mass_matrix(&self.q);
        // C qd + G in one Newton-Euler pass.
        let bias = self
            .robot
            .inverse_dynamics(&self.q, &self.qd, &[0.0; MAX_JOINTS]);
        let mut rigid = [0.0; MAX_JOINTS];
        for j in 0..self.n_joints {
            rigid[j] = tau_cuff[j] - bias[j];
        }
        for _ in 0..self.substeps {
            let mut tau_motor = [0.0; MAX_JOINTS];
            for j in 0..self.n_joints {
                if self.amp_driving & (1 << j) != 0 {
                    self.current_a[j] =
                        target[j] + (self.current_a[j] - target[j]) * self.amp_decay;
                }
                tau_motor[j] = self.current_a[j] * self.joints[j].torque_per_amp;
            }
            self.substep(&mass, &rigid, &tau_motor);
        }
        self.cycle += 1;
        self.noise = NoiseDraws::draw(&mut self.rng, self.n_joints, self.n_ft);
        let t_next = self.t_ns();
        for i in 0..MAX_SCHEDULED_SWITCHES {
            if let Some((kind, on, at_ns)) = self.scheduled_switches[i]
                && at_ns <= t_next
            {
                self.scheduled_switches[i] = None;
                match kind {
                    sim_kind::DEADMAN => self.deadman_held = on,
                    _ => self.set_estop(on),
                }
            }
        }
        self.freeze_stuck_sensors(t_next);
    }

    /// Presses or releases the e-stop now.
    fn set_estop(&mut self, pressed: bool) {
        self.estop_pressed = pressed;
        if pressed {
            // The e-stop is in the relay chain: power goes now, not at the next step.
            self.restart_interlock = true;
            let t = self.t_ns();
            self.relay_closed =
                self.relay_closed && self.faults.has_global(PlantFault::RelayWelded, t);
        }
    }

    /// A request that came over the stop service: applied as [`Plant::apply_request`] if it is
    /// a stop (dead-man release, e-stop press), else refused with InvalidRequest without any
    /// effect, so that the path kept free for stops can never press the dead-man or inject.
    pub fn apply_stop_request(&mut self, req: &SimRequest) -> SimResponse {
        if req.is_stop() {
            return self.apply_request(req);
        }
        SimResponse {
            accepted: 0,
            reason: RejectReason::InvalidRequest.as_u32(),
            t_ns: self.t_ns(),
        }
    }

    /// Applies an operator's simulated input or fault injection (between cycles). Requests come
    /// from another process: anything invalid is refused, never panics.
    pub fn apply_request(&mut self, req: &SimRequest) -> SimResponse {
        let t = self.t_ns();
        let result = self.apply(req, t);
        self.freeze_stuck_sensors(t);
        match result {
            Ok(()) => SimResponse {
                accepted: 1,
                reason: RejectReason::None.as_u32(),
                t_ns: t,
            },
            Err(reason) => SimResponse {
                accepted: 0,
                reason: reason.as_u32(),
                t_ns: t,
            },
        }
    }

    fn apply(&mut self, req: &SimRequest, t: u64) -> Result<(), RejectReason> {
        let switch = |m: f64| {
            if !m.is_finite() {
                Err(RejectReason::InvalidRequest)
            } else if m == 0.0 || m == 1.0 {
                Ok(m == 1.0)
            } else {
                Err(RejectReason::OutOfRange)
            }
        };
        match req.kind {
            sim_kind::DEADMAN | sim_kind::ESTOP if req.at_ns > t => {
                let on = switch(req.magnitude)?;
                let slot = self
                    .scheduled_switches
                    .iter_mut()
                    .find(|s| s.is_none())
                    .ok_or(RejectReason::Busy)?;
                *slot = Some((req.kind, on, req.at_ns));
            }
            sim_kind::DEADMAN => self.deadman_held = switch(req.magnitude)?,
            sim_kind::ESTOP => self.set_estop(switch(req.magnitude)?),
            sim_kind::INJECT => {
                let fault = FaultTable::build(req, t, self.n_joints, self.n_ft)?;
                if !self.faults.insert(fault, t) {
                    return Err(RejectReason::Busy);
                }
            }
            sim_kind::CLEAR_FAULTS => self.faults.clear(),
            sim_kind::PATIENT_TORQUE => {
                let j = ipc_types::requests::joint_index(req.joint, self.n_joints)
                    .ok_or(RejectReason::OutOfRange)?;
                if !req.magnitude.is_finite() {
                    return Err(RejectReason::InvalidRequest);
                }
                if req.magnitude.abs() > MAX_PATIENT_TORQUE_NM {
                    return Err(RejectReason::OutOfRange);
                }
                self.patient_torque[j] = req.magnitude;
            }
            _ => return Err(RejectReason::InvalidRequest),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
