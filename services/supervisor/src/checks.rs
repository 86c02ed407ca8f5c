//! The supervisor's checks: validation of every sample's values, and its own coarse checks on
//! io's raw data, diverse from the estimator (fault catalogue rows in brackets).
//!
//! The raw checks work from the counts and ADC codes in the raw sample, converted with the
//! robot file by the supervisor itself, so that a fault in io's conversion cannot hide a fault
//! of the robot (io's SI values are cross-checked against the codes instead).

use exo_config::SupervisorConfig;
use exo_config::controller::SoftRom;
use ipc_types::{
    Command, ControlMode, Estimate, FaultCode, MAX_FT_SENSORS, MAX_JOINTS, NO_JOINT, RawSensors,
    input_bits, io_flag_bits, joint_mask,
};
use robot_model::Robot;

use crate::collision::{CollisionObserver, SETTLE_TIME_CONSTANTS};

/// A measured current above this multiple of the joint's limit cannot be real (the amplifier
/// cannot deliver it): the raw sample is invalid rather than an overcurrent.
const PHYSICAL_CURRENT_FACTOR: f64 = 4.0;
/// An estimated speed above this multiple of the joint's robot-file speed cannot be real.
const PHYSICAL_SPEED_FACTOR: f64 = 10.0;
/// An F/T value above this multiple of the sensor's measuring range cannot be real.
const PHYSICAL_FT_FACTOR: f64 = 2.0;
/// The potentiometer confirms an encoder overspeed when it moved the same way over the speed
/// window by more than this many noise deviations (the difference of two noisy readings has
/// sqrt(2) deviations: 4.5 is about 3.2 of those, so noise alone confirms 1 in 1400 samples).
const POT_CONFIRM_SIGMAS: f64 = 4.5;
/// io's SI values must agree with its counts and codes to this (relative) precision.
const CONVERSION_TOLERANCE: f64 = 1e-6;
/// Potentiometer samples averaged on each side of the stuck-encoder comparison [16].
const STUCK_AVERAGE: usize = 4;
/// A count that stopped while the joint moved is judged for this many times
/// `encoder_stuck_ms` [16] (100 ms by default: a stuck encoder on a joint moving at 0.1 rad/s
/// has shown by then; a joint that stopped has a settled potentiometer after 5 lag constants).
const STUCK_JUDGED_FACTOR: u64 = 10;
/// A kinematic point (end point, humerus head) farther than this from the base is not
/// physical, m: ARMin III's reach is under 1 m.
const PHYSICAL_POINT_M: f64 = 10.0;
/// Ring length of the speed window (the configuration allows at most this minus one cycles).
pub(crate) const RING: usize = exo_config::supervisor::MAX_SPEED_WINDOW_CYCLES as usize + 1;

/// One failing check: the joint it concerns and the value that tripped it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Failure {
    pub joint: u32,
    pub value: f64,
}

/// The checks failing in one cycle, by [`FaultCode`], with the first failure of each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FailSet {
    bits: u64,
    info: [Failure; 64],
}

impl FailSet {
    pub(crate) const fn new() -> Self {
        Self {
            bits: 0,
            info: [Failure {
                joint: NO_JOINT,
                value: 0.0,
            }; 64],
        }
    }

    fn bit(code: FaultCode) -> u64 {
        code.check_bit()
    }

    /// Records a failing check (the first failure of a code is kept).
    pub(crate) fn set(&mut self, code: FaultCode, joint: u32, value: f64) {
        let b = Self::bit(code);
        if b != 0 && self.bits & b == 0 {
            self.bits |= b;
            self.info[b.trailing_zeros() as usize] = Failure { joint, value };
        }
    }

    pub(crate) fn has(&self, code: FaultCode) -> bool {
        self.bits & Self::bit(code) != 0
    }

    pub(crate) fn get(&self, code: FaultCode) -> Option<Failure> {
        self.has(code)
            .then(|| self.info[Self::bit(code).trailing_zeros() as usize])
    }

    pub(crate) fn merge(&mut self, other: &FailSet) {
        for &code in FaultCode::ALL {
            if let Some(f) = other.get(code) {
                self.set(code, f.joint, f.value);
            }
        }
    }

    /// Bit per failing check: bit = [`FaultCode`] value - 1 (as in `SafetyStatus`).
    pub(crate) fn bits(&self) -> u64 {
        self.bits
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.bits == 0
    }
}

/// Per-joint values resolved from the robot file and the configuration once at start.
#[derive(Debug, Clone)]
pub(crate) struct JointParams {
    pub rad_per_count: f64,
    pub hard_min: f64,
    pub hard_max: f64,
    /// Positions outside this are physically impossible (one stop-to-stop span beyond a stop).
    pub physical_min: f64,
    pub physical_max: f64,
    /// |encoder motion since power-up| above this is impossible.
    pub physical_rel: f64,
    pub adc_max: u32,
    pub rail_low: f64,
    pub rail_high: f64,
    /// The joint's robot-file speed: the larger of max speed and therapy speed.
    pub speed: f64,
    pub overspeed: f64,
    /// Potentiometer motion over the speed window that confirms an overspeed.
    pub pot_confirm: f64,
    pub current_limit: f64,
    pub enc_pot_tolerance: f64,
    pub pot_lag_s: f64,
    /// Mechanical end stops (rad, m).
    pub stop_min: f64,
    pub stop_max: f64,
    /// Soft overspeed limit [18].
    pub soft_overspeed: f64,
    /// Potentiometer motion (4-sample means) that a still encoder must not see [16], without
    /// the lag allowance.
    pub stuck_pot_motion: f64,
    /// Soft and hard limits on the estimated external torque [28].
    pub collision_soft: f64,
    pub collision_hard: f64,
    /// Largest joint torque the motor can produce (for command validation).
    pub max_torque: f64,
    /// The patient's range: the soft range of motion plus the supervisor's margin [19].
    pub patient_min: f64,
    pub patient_max: f64,
    /// The patient's speed limit: therapy speed times the supervisor's factor [18].
    pub therapy_overspeed: f64,
}

impl JointParams {
    /// `patient_rom`: the patient's soft range of motion, from the same configuration keys and
    /// function as the controller's.
    pub(crate) fn resolve(
        robot: &Robot,
        config: &SupervisorConfig,
        patient_rom: &SoftRom,
    ) -> Vec<JointParams> {
        let margins = config.hard_limit_margin(robot);
        let patient_margins = config.patient_rom_margin(robot);
        let tolerances = config.enc_pot_tolerance(robot);
        let collision_soft = config.collision_soft_nm(robot);
        let collision_hard = config.collision_hard_nm(robot);
        robot
            .joints
            .iter()
            .take(MAX_JOINTS)
            .enumerate()
            .map(|(j, joint)| {
                let l = &joint.limits;
                let span = l.stop_max - l.stop_min;
                let speed = l.max_speed.max(l.therapy_speed);
                let adc = f64::from(joint.pot.adc_max_code);
                let margin = margins.get(j).copied().unwrap_or(0.0);
                let hard_min = l.rom_min - margin;
                let hard_max = l.rom_max + margin;
                let patient_margin = patient_margins.get(j).copied().unwrap_or(0.0);
                // A joint the patient file does not cover keeps the robot's hard range; the
                // patient's range never reaches beyond it (the hard check is the outer one).
                let patient_min = patient_rom
                    .min
                    .get(j)
                    .map_or(hard_min, |m| (m - patient_margin).max(hard_min));
                let patient_max = patient_rom
                    .max
                    .get(j)
                    .map_or(hard_max, |m| (m + patient_margin).min(hard_max));
                JointParams {
                    rad_per_count: joint.rad_per_count(),
                    hard_min,
                    hard_max,
                    physical_min: l.stop_min - span,
                    physical_max: l.stop_max + span,
                    physical_rel: 2.0 * span,
                    adc_max: joint.pot.adc_max_code,
                    rail_low: config.pot_rail_margin * adc,
                    rail_high: adc - config.pot_rail_margin * adc,
                    speed,
                    overspeed: config.overspeed_factor * speed,
                    pot_confirm: POT_CONFIRM_SIGMAS * joint.pot.noise_std_rad
                        + pot_code_width(joint),
                    current_limit: joint.actuator.current_limit_a,
                    enc_pot_tolerance: tolerances.get(j).copied().unwrap_or(0.0),
                    pot_lag_s: joint.pot.lag_time_constant_s.max(0.0),
                    stop_min: l.stop_min,
                    stop_max: l.stop_max,
                    soft_overspeed: config.soft_overspeed_factor * speed,
                    // The difference of two means of STUCK_AVERAGE noisy samples has
                    // sqrt(2 / STUCK_AVERAGE) deviations; quantisation of both sensors on top.
                    stuck_pot_motion: config.encoder_stuck_pot_sigmas
                        * joint.pot.noise_std_rad
                        * (2.0 / STUCK_AVERAGE as f64).sqrt()
                        + 2.0 * pot_code_width(joint)
                        + 2.0 * joint.rad_per_count(),
                    collision_soft: collision_soft.get(j).copied().unwrap_or(f64::MAX),
                    collision_hard: collision_hard.get(j).copied().unwrap_or(f64::MAX),
                    max_torque: joint.actuator.max_joint_torque(),
                    patient_min,
                    patient_max,
                    therapy_overspeed: config.therapy_speed_factor * l.therapy_speed,
                }
            })
            .collect()
    }
}

/// Joint motion per potentiometer ADC code.
fn pot_code_width(joint: &robot_model::Joint) -> f64 {
    (joint.pot_code_to_position(1.0) - joint.pot_code_to_position(0.0)).abs()
}

/// Force and torque measuring ranges per F/T sensor.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FtRange {
    pub force: f64,
    pub torque: f64,
}

/// Validates io's raw sample [9]: joint and sensor counts, finiteness, physical ranges, and
/// agreement of the SI values with the counts and codes. Returns the first offending joint and
/// value, or None if the sample is valid.
pub(crate) fn validate_raw(
    raw: &RawSensors,
    robot: &Robot,
    params: &[JointParams],
    ft: &[FtRange],
) -> Option<Failure> {
    let n = params.len();
    if raw.n_joints as usize != n {
        return Some(Failure {
            joint: NO_JOINT,
            value: f64::from(raw.n_joints),
        });
    }
    if raw.n_ft as usize != ft.len() {
        return Some(Failure {
            joint: NO_JOINT,
            value: f64::from(raw.n_ft),
        });
    }
    for (j, p) in params.iter().enumerate() {
        let bad = |value: f64| {
            Some(Failure {
                joint: j as u32,
                value,
            })
        };
        for v in [
            raw.q_encoder_rel[j],
            raw.q_pot[j],
            raw.current_measured_a[j],
            raw.current_out_a[j],
        ] {
            if !v.is_finite() {
                return bad(v);
            }
        }
        if raw.pot_adc[j] > p.adc_max {
            return bad(f64::from(raw.pot_adc[j]));
        }
        let q_enc = raw.encoder_counts[j] as f64 * p.rad_per_count;
        if q_enc.abs() > p.physical_rel {
            return bad(q_enc);
        }
        if (raw.q_encoder_rel[j] - q_enc).abs() > CONVERSION_TOLERANCE * q_enc.abs().max(1.0) {
            return bad(raw.q_encoder_rel[j]);
        }
        let q_pot = robot.joints[j].pot_code_to_position(f64::from(raw.pot_adc[j]));
        if (raw.q_pot[j] - q_pot).abs() > CONVERSION_TOLERANCE * q_pot.abs().max(1.0) {
            return bad(raw.q_pot[j]);
        }
        if raw.current_measured_a[j].abs() > PHYSICAL_CURRENT_FACTOR * p.current_limit {
            return bad(raw.current_measured_a[j]);
        }
        // io never writes more than the limit: if it says it did, io is broken.
        if raw.current_out_a[j].abs() > p.current_limit {
            return bad(raw.current_out_a[j]);
        }
    }
    for (s, range) in ft.iter().enumerate().take(MAX_FT_SENSORS) {
        for (axis, &v) in raw.ft[s].iter().enumerate() {
            let limit = PHYSICAL_FT_FACTOR * if axis < 3 { range.force } else { range.torque };
            if !v.is_finite() || v.abs() > limit {
                return Some(Failure {
                    joint: NO_JOINT,
                    value: v,
                });
            }
        }
    }
    None
}

/// Validates an estimate [9]. Positions, speeds and the kinematic points are only meaningful
/// once the estimator is referenced (ipc_types: "until then q is invalid"), so they are checked
/// only then; nothing may be enabled before.
pub(crate) fn validate_estimate(est: &Estimate, params: &[JointParams]) -> Option<Failure> {
    if est.n_joints as usize != params.len() {
        return Some(Failure {
            joint: NO_JOINT,
            value: f64::from(est.n_joints),
        });
    }
    if est.referenced > 1 {
        return Some(Failure {
            joint: NO_JOINT,
            value: f64::from(est.referenced),
        });
    }
    if est.referenced == 0 {
        return None;
    }
    for (j, p) in params.iter().enumerate() {
        let bad = |value: f64| {
            Some(Failure {
                joint: j as u32,
                value,
            })
        };
        for v in [est.q[j], est.qd[j], est.residual[j]] {
            if !v.is_finite() {
                return bad(v);
            }
        }
        if est.q[j] < p.physical_min || est.q[j] > p.physical_max {
            return bad(est.q[j]);
        }
        if est.qd[j].abs() > PHYSICAL_SPEED_FACTOR * p.speed {
            return bad(est.qd[j]);
        }
        // A residual larger than the physical range is not a measurement.
        if est.residual[j].abs() > p.physical_max - p.physical_min {
            return bad(est.residual[j]);
        }
    }
    for &v in est.end_point.iter().chain(est.humerus_head.iter()) {
        if !v.is_finite() || v.abs() > PHYSICAL_POINT_M {
            return Some(Failure {
                joint: NO_JOINT,
                value: v,
            });
        }
    }
    None
}

/// Validates a command [20]: joint count, mode, every value finite, currents within limits,
/// the torque within what the motor can produce, the reference position physical (or 0, what
/// a passive controller reports for a value it lacks) and the reference speed physical.
pub(crate) fn validate_command(cmd: &Command, params: &[JointParams]) -> Option<Failure> {
    if cmd.n_joints as usize != params.len() {
        return Some(Failure {
            joint: NO_JOINT,
            value: f64::from(cmd.n_joints),
        });
    }
    if ControlMode::try_from(cmd.mode).is_err() {
        return Some(Failure {
            joint: NO_JOINT,
            value: f64::from(cmd.mode),
        });
    }
    for (j, p) in params.iter().enumerate() {
        let bad = |value: f64| {
            Some(Failure {
                joint: j as u32,
                value,
            })
        };
        for v in [
            cmd.current_a[j],
            cmd.torque_nm[j],
            cmd.q_ref[j],
            cmd.qd_ref[j],
        ] {
            if !v.is_finite() {
                return bad(v);
            }
        }
        if cmd.current_a[j].abs() > p.current_limit {
            return bad(cmd.current_a[j]);
        }
        if cmd.torque_nm[j].abs() > p.max_torque * (1.0 + CONVERSION_TOLERANCE) + 1e-9 {
            return bad(cmd.torque_nm[j]);
        }
        if cmd.q_ref[j] < p.physical_min.min(0.0) || cmd.q_ref[j] > p.physical_max.max(0.0) {
            return bad(cmd.q_ref[j]);
        }
        if cmd.qd_ref[j].abs() > PHYSICAL_SPEED_FACTOR * p.speed {
            return bad(cmd.qd_ref[j]);
        }
    }
    None
}

/// The estimator's verdict as a second channel [14]: a joint whose consistency bit is clear.
pub(crate) fn estimator_verdict(est: &Estimate, n: usize) -> Option<Failure> {
    if est.referenced != 1 {
        return None;
    }
    let bad = !est.joint_ok & joint_mask(n);
    (bad != 0).then(|| {
        let j = bad.trailing_zeros() as usize;
        Failure {
            joint: j as u32,
            value: est.residual[j],
        }
    })
}

/// Time a condition has lasted, for checks that must persist before they fail.
#[derive(Debug, Clone, Copy, Default)]
struct Persist {
    since_ns: Option<u64>,
}

impl Persist {
    /// Updates with this sample's condition at time `t_ns`; true once it has held for
    /// `duration_ns`.
    fn update(&mut self, condition: bool, t_ns: u64, duration_ns: u64) -> bool {
        if condition {
            let since = *self.since_ns.get_or_insert(t_ns);
            t_ns.saturating_sub(since) >= duration_ns
        } else {
            self.since_ns = None;
            false
        }
    }
}

/// Timings and fractions from the configuration, converted once.
#[derive(Debug, Clone)]
pub(crate) struct RawLimits {
    pub overspeed_cycles: u64,
    pub jump_factor: f64,
    pub lag_factor: f64,
    pub enc_pot_ns: u64,
    pub reference_samples: u64,
    pub window: usize,
    pub overcurrent_factor: f64,
    pub overcurrent_ns: u64,
    pub disabled_fraction: f64,
    pub disabled_ns: u64,
    pub tracking_fraction: f64,
    pub tracking_ns: u64,
    pub relay_ns: u64,
    pub miss_consecutive: u64,
    pub miss_window: usize,
    pub miss_max: usize,
    pub stuck_ns: u64,
    pub stuck_persist_ns: u64,
    /// Below this smoothed speed a joint is at rest (the category 1 stop's end speed).
    pub rest_speed: f64,
    /// 0: the F/T stuck check is off.
    pub ft_stuck_ns: u64,
    pub ft_hard_force: f64,
    pub ft_hard_torque: f64,
    pub ft_soft_force: f64,
    pub ft_soft_torque: f64,
    pub over_force_cycles: u64,
    pub collision_time_constant_s: f64,
    pub collision_soft_filter_s: f64,
    pub collision_settle_ns: u64,
    pub collision_cycles: u64,
    pub collision_stop_margin: f64,
}

impl RawLimits {
    pub(crate) fn new(config: &SupervisorConfig, period_ns: u64) -> Self {
        let ms = 1_000_000u64;
        let miss_window =
            (config.deadline_miss_window_ms.saturating_mul(ms) / period_ns.max(1)).max(1) as usize;
        RawLimits {
            overspeed_cycles: config.overspeed_cycles.max(1),
            jump_factor: config.encoder_jump_speed_factor,
            lag_factor: config.enc_pot_lag_factor,
            enc_pot_ns: config.enc_pot_persist_ms * ms,
            reference_samples: config.reference_samples.max(1),
            window: (config.speed_window_cycles(period_ns) as usize).clamp(1, RING - 1),
            overcurrent_factor: config.overcurrent_factor,
            overcurrent_ns: config.overcurrent_ms * ms,
            disabled_fraction: config.current_while_disabled_fraction,
            disabled_ns: config.current_while_disabled_ms * ms,
            tracking_fraction: config.tracking_error_fraction,
            tracking_ns: config.tracking_error_ms * ms,
            relay_ns: config.relay_feedback_ms * ms,
            miss_consecutive: config.deadline_miss_max_consecutive.max(1),
            miss_window,
            // "More than 2 %": the check fails above this many misses in the window.
            miss_max: (config.deadline_miss_max_fraction * miss_window as f64).floor() as usize,
            stuck_ns: config.encoder_stuck_ms * ms,
            rest_speed: config.stop_speed,
            stuck_persist_ns: config.sensor_stuck_persist_ms * ms,
            ft_stuck_ns: config.ft_stuck_ms * ms,
            ft_hard_force: config.ft_hard_force_n,
            ft_hard_torque: config.ft_hard_torque_nm,
            ft_soft_force: config.ft_soft_force_n,
            ft_soft_torque: config.ft_soft_torque_nm,
            over_force_cycles: config.over_force_cycles.max(1),
            collision_time_constant_s: config.collision_observer_ms * 1e-3,
            collision_soft_filter_s: config.collision_soft_filter_ms * 1e-3,
            collision_settle_ns: (SETTLE_TIME_CONSTANTS * config.collision_observer_ms * 1e6)
                as u64,
            collision_cycles: config.collision_cycles.max(1),
            collision_stop_margin: config.collision_stop_margin_rad,
        }
    }
}

/// A run of samples in which a joint's encoder count did not change [16].
#[derive(Debug, Clone, Copy)]
struct Still {
    /// Time of the first sample with this count.
    since_ns: u64,
    /// Mean of the last potentiometer samples when the count stopped.
    pot_ref: f64,
    /// Allowance for the potentiometer still catching up (its lag) after a real stop.
    allowance: f64,
    /// The joint was moving when the count stopped: only then is a potentiometer that moves on
    /// the sign of a stuck encoder. At rest a still count is normal and a moving potentiometer
    /// is the potentiometer's fault (the encoder/pot check's job).
    moving: bool,
    /// Sign of the motion before the count stopped.
    direction: f64,
}

/// What the soft limits saw on the last raw sample [17, 18, 28]: each measure as a multiple of
/// its soft limit (above 1: over it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct SoftSignals {
    /// Largest |F| / soft force or |M| / soft torque over the cuffs.
    pub ft_ratio: f64,
    /// Largest |estimated external torque| / soft limit over the judged joints.
    pub collision_ratio: f64,
    /// A joint over its soft speed limit (confirmed by the potentiometer): joint and speed.
    pub overspeed: Option<Failure>,
}

/// The supervisor's own coarse monitoring of io's raw data: baselines, windows and timers.
#[derive(Debug, Clone)]
pub(crate) struct RawMonitor {
    n: usize,
    /// Time and counts of the previous valid sample of the current raw stream.
    previous: Option<(u64, [i64; MAX_JOINTS])>,
    /// Last `RING` samples: time, encoder position (relative), potentiometer position.
    ring_t: [u64; RING],
    ring_enc: [[f64; MAX_JOINTS]; RING],
    ring_pot: [[f64; MAX_JOINTS]; RING],
    ring_head: usize,
    ring_len: usize,
    /// Bound on the potentiometer's lag error, per joint.
    lag_envelope: [f64; MAX_JOINTS],
    /// Coarse reference: samples and sum of (pot - encoder) so far, and the offset once done.
    reference_count: u64,
    reference_sum: [f64; MAX_JOINTS],
    offset: Option<[f64; MAX_JOINTS]>,
    overspeed_count: [u64; MAX_JOINTS],
    /// Consecutive confirmed samples over the patient's speed limit per joint [18].
    therapy_overspeed_count: [u64; MAX_JOINTS],
    enc_pot: [Persist; MAX_JOINTS],
    overcurrent: [Persist; MAX_JOINTS],
    disabled: [Persist; MAX_JOINTS],
    tracking: [Persist; MAX_JOINTS],
    /// Relay disagreement: since when, and for which command.
    relay_since: Option<(u64, bool)>,
    /// A welded relay stays a fault for the life of this process [23].
    relay_welded: bool,
    misses_in_row: u64,
    miss_ring: Vec<bool>,
    miss_head: usize,
    misses_in_window: usize,
    /// Smoothed encoder speed per joint (over the speed window).
    window_speed: [f64; MAX_JOINTS],
    /// Absolute joint position of the last new raw sample: encoder plus the coarse reference's
    /// offset once that is done, the potentiometer before.
    position: [f64; MAX_JOINTS],
    /// Inputs of the last valid sample.
    inputs: u32,
    /// Result of the checks on the last new raw sample (kept until the next one).
    fails: FailSet,
    /// Soft overspeed: consecutive confirmed samples per joint [18].
    soft_overspeed_count: [u64; MAX_JOINTS],
    /// Stuck encoder [16]: the current run of an unchanged count, and its persistence.
    still: [Option<Still>; MAX_JOINTS],
    enc_stuck: [Persist; MAX_JOINTS],
    /// |encoder speed| of the previous step per joint.
    step_speed: [f64; MAX_JOINTS],
    /// F/T of the previous valid sample, and how long each sensor has repeated it [16].
    ft_prev: Option<[[f64; 6]; MAX_FT_SENSORS]>,
    ft_same: [Persist; MAX_FT_SENSORS],
    /// Consecutive samples over a hard F/T limit [17].
    over_force_count: u64,
    /// External torque estimate [28], consecutive samples over the hard limit per joint, and
    /// since when motor power is on.
    observer: CollisionObserver,
    /// The estimate low-passed for the soft limit, and the time of its last update.
    residual_soft: [f64; MAX_JOINTS],
    residual_soft_t: Option<u64>,
    collision_count: [u64; MAX_JOINTS],
    powered_since: Option<u64>,
    /// Soft-limit measures of the last new raw sample.
    soft: SoftSignals,
}

impl RawMonitor {
    /// `model`: the robot with the patient (for the external torque estimate).
    pub(crate) fn new(n: usize, limits: &RawLimits, model: &Robot) -> Self {
        RawMonitor {
            n,
            previous: None,
            ring_t: [0; RING],
            ring_enc: [[0.0; MAX_JOINTS]; RING],
            ring_pot: [[0.0; MAX_JOINTS]; RING],
            ring_head: 0,
            ring_len: 0,
            lag_envelope: [0.0; MAX_JOINTS],
            reference_count: 0,
            reference_sum: [0.0; MAX_JOINTS],
            offset: None,
            overspeed_count: [0; MAX_JOINTS],
            therapy_overspeed_count: [0; MAX_JOINTS],
            enc_pot: [Persist::default(); MAX_JOINTS],
            overcurrent: [Persist::default(); MAX_JOINTS],
            disabled: [Persist::default(); MAX_JOINTS],
            tracking: [Persist::default(); MAX_JOINTS],
            relay_since: None,
            relay_welded: false,
            misses_in_row: 0,
            miss_ring: vec![false; limits.miss_window],
            miss_head: 0,
            misses_in_window: 0,
            window_speed: [0.0; MAX_JOINTS],
            position: [0.0; MAX_JOINTS],
            inputs: 0,
            fails: FailSet::new(),
            soft_overspeed_count: [0; MAX_JOINTS],
            still: [None; MAX_JOINTS],
            enc_stuck: [Persist::default(); MAX_JOINTS],
            step_speed: [0.0; MAX_JOINTS],
            ft_prev: None,
            ft_same: [Persist::default(); MAX_FT_SENSORS],
            over_force_count: 0,
            observer: CollisionObserver::new(model, limits.collision_time_constant_s),
            residual_soft: [0.0; MAX_JOINTS],
            residual_soft_t: None,
            collision_count: [0; MAX_JOINTS],
            powered_since: None,
            soft: SoftSignals::default(),
        }
    }

    /// The raw stream (re)started: the previous samples say nothing about the new ones (the
    /// encoder counters may have been reset), so baselines, windows and the coarse reference
    /// start again. Latched facts (a welded relay) and the deadline-miss window stay.
    pub(crate) fn restart_stream(&mut self) {
        self.previous = None;
        self.ring_len = 0;
        self.lag_envelope = [0.0; MAX_JOINTS];
        self.reference_count = 0;
        self.reference_sum = [0.0; MAX_JOINTS];
        self.offset = None;
        self.overspeed_count = [0; MAX_JOINTS];
        self.therapy_overspeed_count = [0; MAX_JOINTS];
        self.enc_pot = [Persist::default(); MAX_JOINTS];
        self.overcurrent = [Persist::default(); MAX_JOINTS];
        self.disabled = [Persist::default(); MAX_JOINTS];
        self.tracking = [Persist::default(); MAX_JOINTS];
        self.window_speed = [0.0; MAX_JOINTS];
        self.soft_overspeed_count = [0; MAX_JOINTS];
        self.still = [None; MAX_JOINTS];
        self.enc_stuck = [Persist::default(); MAX_JOINTS];
        self.step_speed = [0.0; MAX_JOINTS];
        self.ft_prev = None;
        self.ft_same = [Persist::default(); MAX_FT_SENSORS];
        self.over_force_count = 0;
        self.observer.reset();
        self.residual_soft = [0.0; MAX_JOINTS];
        self.residual_soft_t = None;
        self.collision_count = [0; MAX_JOINTS];
        self.powered_since = None;
        self.soft = SoftSignals::default();
    }

    /// The sample was invalid: its checks cannot run; it must not become a baseline.
    pub(crate) fn invalid_sample(&mut self, failure: Failure) {
        self.soft = SoftSignals::default();
        self.fails = FailSet::new();
        self.fails
            .set(FaultCode::InvalidSample, failure.joint, failure.value);
    }

    /// Runs every raw check on a new, valid sample. `relay_commanded` is the relay command of
    /// the previous cycle (what the sample's relay feedback and watchdog status reflect);
    /// `model` is the robot with the patient (dynamics of the external torque estimate).
    pub(crate) fn check(
        &mut self,
        raw: &RawSensors,
        robot: &Robot,
        model: &Robot,
        params: &[JointParams],
        limits: &RawLimits,
        relay_commanded: bool,
    ) {
        let mut f = FailSet::new();
        let t = raw.header.t_ns;
        let n = self.n;
        self.inputs = raw.inputs;

        // Digital inputs [1], [3-5], [22], [23].
        if raw.inputs & input_bits::ESTOP_PRESSED != 0 {
            f.set(FaultCode::EstopPressed, NO_JOINT, 1.0);
        }
        if raw.inputs & input_bits::WATCHDOG_TRIPPED != 0 && relay_commanded {
            f.set(FaultCode::WatchdogTripped, NO_JOINT, 1.0);
        }
        let amp_fault = raw.amp_fault & joint_mask(n);
        if amp_fault != 0 {
            f.set(
                FaultCode::AmplifierFault,
                amp_fault.trailing_zeros(),
                f64::from(amp_fault),
            );
        }
        let feedback = raw.inputs & input_bits::RELAY_FEEDBACK_CLOSED != 0;
        if feedback != relay_commanded {
            let since = match self.relay_since {
                Some((s, cmd)) if cmd == relay_commanded => s,
                _ => t,
            };
            self.relay_since = Some((since, relay_commanded));
            let lasted = t.saturating_sub(since);
            if lasted >= limits.relay_ns {
                if relay_commanded {
                    f.set(FaultCode::RelayNotClosing, NO_JOINT, lasted as f64 * 1e-6);
                } else {
                    self.relay_welded = true;
                }
            }
        } else {
            self.relay_since = None;
        }
        if self.relay_welded {
            f.set(FaultCode::RelayWelded, NO_JOINT, 1.0);
        }

        // Positions from the counts and codes.
        let mut enc = [0.0; MAX_JOINTS];
        let mut pot = [0.0; MAX_JOINTS];
        for (j, p) in params.iter().enumerate() {
            enc[j] = raw.encoder_counts[j] as f64 * p.rad_per_count;
            let code = f64::from(raw.pot_adc[j]);
            pot[j] = robot.joints[j].pot_code_to_position(code);
            // Potentiometer at a supply rail [15].
            if code <= p.rail_low || code >= p.rail_high {
                f.set(FaultCode::PotRail, j as u32, code);
            } else if pot[j] < p.hard_min || pot[j] > p.hard_max {
                // Hard range of motion from the potentiometer [19] (not from a railed one).
                f.set(FaultCode::RangeOfMotion, j as u32, pot[j]);
            } else if pot[j] < p.patient_min || pot[j] > p.patient_max {
                // The patient's range from the potentiometer [19]: a controller that drives
                // the arm out of it (faulty, or started with another file) is stopped here.
                f.set(FaultCode::PatientRange, j as u32, pot[j]);
            }
        }

        // Speed window: the oldest sample still inside it.
        let oldest = (self.ring_len >= 1).then(|| {
            let back = self.ring_len.min(limits.window);
            (self.ring_head + RING - back) % RING
        });

        // Hard range of motion from the encoder with the coarse reference [19], so that a
        // potentiometer that fails (at a rail, or drifting inside its range) cannot hide it.
        if let Some(offset) = self.offset {
            for (j, p) in params.iter().enumerate() {
                let q = enc[j] + offset[j];
                if q < p.hard_min || q > p.hard_max {
                    f.set(FaultCode::RangeOfMotion, j as u32, q);
                } else if q < p.patient_min || q > p.patient_max {
                    f.set(FaultCode::PatientRange, j as u32, q);
                }
            }
        }

        // Mean of the last STUCK_AVERAGE potentiometer samples (this one included) [16].
        let mut pot_mean = pot;
        let back = self.ring_len.min(STUCK_AVERAGE - 1);
        for k in 1..=back {
            let idx = (self.ring_head + RING - k) % RING;
            for (m, p) in pot_mean.iter_mut().zip(self.ring_pot[idx].iter()).take(n) {
                *m += p;
            }
        }
        for m in pot_mean.iter_mut().take(n) {
            *m /= (back + 1) as f64;
        }

        // Encoder steps [13], overspeed [18] and a stuck encoder [16]. `still_moving`: joints
        // whose count stopped while moving but whose potentiometer moved on in the same
        // direction beyond the lag allowance (the arm still moves: evidence of a stuck encoder,
        // with the motion so far).
        let mut soft = SoftSignals::default();
        let mut still_moving: [Option<f64>; MAX_JOINTS] = [None; MAX_JOINTS];
        if let Some((t_prev, counts_prev)) = self.previous {
            let dt_ns = t.saturating_sub(t_prev);
            let dt = dt_ns as f64 * 1e-9;
            for (j, p) in params.iter().enumerate() {
                let step = raw.encoder_counts[j].saturating_sub(counts_prev[j]);
                let step_abs = step.unsigned_abs() as f64;
                let allowed = limits.jump_factor * p.speed * dt / p.rad_per_count + 2.0;
                if step_abs > allowed {
                    f.set(FaultCode::EncoderJump, j as u32, step as f64);
                }
                if dt_ns == 0 {
                    continue;
                }
                let v = step as f64 * p.rad_per_count / dt;
                let pot_moved = oldest.map_or(0.0, |o| pot[j] - self.ring_pot[o][j]);
                if v.abs() > p.overspeed && pot_moved * v.signum() > p.pot_confirm {
                    self.overspeed_count[j] += 1;
                } else {
                    self.overspeed_count[j] = 0;
                }
                if self.overspeed_count[j] >= limits.overspeed_cycles {
                    f.set(FaultCode::Overspeed, j as u32, v);
                }
                // The patient's speed limit, confirmed the same way [18].
                if v.abs() > p.therapy_overspeed && pot_moved * v.signum() > p.pot_confirm {
                    self.therapy_overspeed_count[j] += 1;
                } else {
                    self.therapy_overspeed_count[j] = 0;
                }
                if self.therapy_overspeed_count[j] >= limits.overspeed_cycles {
                    f.set(FaultCode::TherapyOverspeed, j as u32, v);
                }
                if v.abs() > p.soft_overspeed && pot_moved * v.signum() > p.pot_confirm {
                    self.soft_overspeed_count[j] += 1;
                } else {
                    self.soft_overspeed_count[j] = 0;
                }
                if self.soft_overspeed_count[j] >= limits.overspeed_cycles
                    && soft.overspeed.is_none()
                {
                    soft.overspeed = Some(Failure {
                        joint: j as u32,
                        value: v,
                    });
                }
                // The count stands still while the potentiometer moves on [16]. The reference
                // is the pot mean when the count stopped; a joint that really stopped lets its
                // lagging pot catch up by at most its lag error (bounded by the envelope), plus
                // the delay of the mean.
                if step == 0 {
                    let still = *self.still[j].get_or_insert(Still {
                        since_ns: t_prev,
                        pot_ref: pot_mean[j],
                        allowance: limits.lag_factor
                            * (self.lag_envelope[j]
                                + 0.5 * (STUCK_AVERAGE - 1) as f64 * dt * self.step_speed[j]),
                        moving: self.window_speed[j].abs() > limits.rest_speed,
                        direction: self.window_speed[j].signum(),
                    });
                    let moved = pot_mean[j] - still.pot_ref;
                    // Judged for a bounded time: a joint that really stopped has a settled
                    // potentiometer long before, and a still count after that is a resting
                    // joint (a potentiometer moving then is the encoder/pot check's case).
                    let still_for = t.saturating_sub(still.since_ns);
                    let judged = still.moving && still_for < STUCK_JUDGED_FACTOR * limits.stuck_ns;
                    if judged && moved * still.direction > still.allowance {
                        still_moving[j] = Some(moved);
                    }
                    let stuck = judged
                        && still_for >= limits.stuck_ns
                        && moved.abs() > p.stuck_pot_motion + still.allowance;
                    if self.enc_stuck[j].update(stuck, t, limits.stuck_persist_ns) {
                        f.set(FaultCode::SensorStuck, j as u32, moved);
                    }
                } else {
                    self.still[j] = None;
                    self.enc_stuck[j] = Persist::default();
                }
                self.step_speed[j] = v.abs();
                // Bound on the potentiometer's lag error e (e' = qd - e / tau): the same
                // first-order filter driven by |qd| bounds |e| from above.
                if p.pot_lag_s > 0.0 {
                    let a = (-dt / p.pot_lag_s).exp();
                    self.lag_envelope[j] =
                        a * self.lag_envelope[j] + (1.0 - a) * p.pot_lag_s * v.abs();
                }
            }
        }

        // Window speed (stop detection), from the oldest ring sample to this one.
        let span = match oldest {
            Some(o) if t > self.ring_t[o] => Some((o, (t - self.ring_t[o]) as f64 * 1e-9)),
            _ => None,
        };
        for (j, w) in self.window_speed.iter_mut().enumerate().take(n) {
            *w = span.map_or(0.0, |(o, dt)| (enc[j] - self.ring_enc[o][j]) / dt);
        }

        // Encoder against potentiometer with the own coarse reference [14].
        match self.offset {
            None => {
                for j in 0..n {
                    self.reference_sum[j] += pot[j] - enc[j];
                }
                self.reference_count += 1;
                if self.reference_count >= limits.reference_samples {
                    let mut offset = [0.0; MAX_JOINTS];
                    let count = self.reference_count as f64;
                    for (o, sum) in offset.iter_mut().zip(self.reference_sum.iter()).take(n) {
                        *o = sum / count;
                    }
                    self.offset = Some(offset);
                }
            }
            Some(offset) => {
                for (j, p) in params.iter().enumerate() {
                    let residual = enc[j] + offset[j] - pot[j];
                    let limit = p.enc_pot_tolerance + limits.lag_factor * self.lag_envelope[j];
                    if self.enc_pot[j].update(residual.abs() > limit, t, limits.enc_pot_ns) {
                        f.set(FaultCode::EncoderPotMismatch, j as u32, residual);
                    }
                }
            }
        }

        // Currents [21].
        let powered = feedback && relay_commanded;
        for (j, p) in params.iter().enumerate() {
            let measured = raw.current_measured_a[j];
            let enabled = raw.amp_enabled_out & (1 << j) != 0;
            let over = measured.abs() > limits.overcurrent_factor * p.current_limit;
            if self.overcurrent[j].update(over, t, limits.overcurrent_ns) {
                f.set(FaultCode::Overcurrent, j as u32, measured);
            }
            let leak = !enabled && measured.abs() > limits.disabled_fraction * p.current_limit;
            if self.disabled[j].update(leak, t, limits.disabled_ns) {
                f.set(FaultCode::CurrentWhileDisabled, j as u32, measured);
            }
            let error = measured - raw.current_out_a[j];
            let off_track =
                enabled && powered && error.abs() > limits.tracking_fraction * p.current_limit;
            if self.tracking[j].update(off_track, t, limits.tracking_ns) {
                f.set(FaultCode::CurrentNotTracking, j as u32, error);
            }
        }

        // Cuff forces: hard limits [17] and a sensor without variance [16].
        let n_ft = raw.n_ft as usize;
        let mut over_force: Option<f64> = None;
        let mut collision: Option<Failure> = None;
        for (s, w) in raw.ft.iter().enumerate().take(n_ft.min(MAX_FT_SENSORS)) {
            let force = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
            let torque = (w[3] * w[3] + w[4] * w[4] + w[5] * w[5]).sqrt();
            if force > limits.ft_hard_force {
                over_force = over_force.or(Some(force));
            } else if torque > limits.ft_hard_torque {
                over_force = over_force.or(Some(torque));
            }
            soft.ft_ratio = soft
                .ft_ratio
                .max(force / limits.ft_soft_force)
                .max(torque / limits.ft_soft_torque);
            if limits.ft_stuck_ns > 0 {
                let same = self.ft_prev.is_some_and(|prev| prev[s] == *w);
                if self.ft_same[s].update(same, t, limits.ft_stuck_ns) {
                    f.set(FaultCode::SensorStuck, NO_JOINT, s as f64);
                }
            }
        }
        self.ft_prev = Some(raw.ft);
        match over_force {
            Some(value) => {
                self.over_force_count += 1;
                if self.over_force_count >= limits.over_force_cycles {
                    f.set(FaultCode::OverForce, NO_JOINT, value);
                }
            }
            None => self.over_force_count = 0,
        }

        for j in 0..n {
            self.position[j] = match self.offset {
                Some(offset) => enc[j] + offset[j],
                None => pot[j],
            };
        }

        // External torque [28], from the absolute position once the coarse reference is done.
        // Judged only with motor power on for the settle time, and not next to an end stop.
        if powered {
            self.powered_since.get_or_insert(t);
        } else {
            self.powered_since = None;
        }
        match self.offset {
            Some(offset) => {
                let mut q = [0.0; MAX_JOINTS];
                for j in 0..n {
                    q[j] = enc[j] + offset[j];
                }
                let residual = *self
                    .observer
                    .update(model, t, &q, &enc, &raw.current_measured_a);
                let alpha = match self.residual_soft_t {
                    Some(last) if t > last && limits.collision_soft_filter_s > 0.0 => {
                        1.0 - (-((t - last) as f64 * 1e-9) / limits.collision_soft_filter_s).exp()
                    }
                    Some(_) if limits.collision_soft_filter_s > 0.0 => 0.0,
                    _ => 1.0,
                };
                self.residual_soft_t = Some(t);
                for (soft, r) in self.residual_soft.iter_mut().zip(residual.iter()).take(n) {
                    *soft += alpha * (r - *soft);
                }
                let armed = self
                    .powered_since
                    .is_some_and(|since| t.saturating_sub(since) >= limits.collision_settle_ns)
                    && self.observer.settled(t, limits.collision_settle_ns);
                // An encoder whose count stopped dead while moving makes the observer see the
                // abrupt stop (and the controller pushing against a joint that seems not to
                // move) as an external torque. Until the stuck-encoder check has had its time
                // to decide, the hard collision limit waits; if it trips while a joint's
                // potentiometer shows the arm moving on, the fault names that encoder instead
                // (the relay opens in the same cycle either way). A real collision that stops a
                // joint dead is still caught within the 20 ms budget.
                let undecided = (0..n).any(|j| {
                    self.still[j].is_some_and(|s| {
                        s.moving
                            && t.saturating_sub(s.since_ns)
                                < limits.stuck_ns + limits.stuck_persist_ns
                    })
                });
                for (j, p) in params.iter().enumerate() {
                    let near_stop = q[j] < p.stop_min + limits.collision_stop_margin
                        || q[j] > p.stop_max - limits.collision_stop_margin;
                    if !armed || near_stop {
                        self.collision_count[j] = 0;
                        continue;
                    }
                    let r = residual[j];
                    soft.collision_ratio = soft
                        .collision_ratio
                        .max(self.residual_soft[j].abs() / p.collision_soft);
                    if undecided {
                        continue;
                    }
                    if r.abs() > p.collision_hard {
                        self.collision_count[j] += 1;
                    } else {
                        self.collision_count[j] = 0;
                    }
                    if self.collision_count[j] >= limits.collision_cycles && collision.is_none() {
                        collision = Some(Failure {
                            joint: j as u32,
                            value: r,
                        });
                    }
                }
            }
            None => {
                self.observer.reset();
                self.residual_soft_t = None;
            }
        }
        if let Some(c) = collision {
            match still_moving.iter().take(n).position(|m| m.is_some()) {
                Some(j) => f.set(
                    FaultCode::SensorStuck,
                    j as u32,
                    still_moving[j].unwrap_or(0.0),
                ),
                None => f.set(FaultCode::Collision, c.joint, c.value),
            }
        }
        self.soft = soft;

        // Deadline misses reported by io for its previous cycle [10].
        let missed =
            raw.io_flags & (io_flag_bits::COMMAND_MISSED | io_flag_bits::COMMAND_REJECTED) != 0;
        self.misses_in_row = if missed { self.misses_in_row + 1 } else { 0 };
        if !self.miss_ring.is_empty() {
            if self.miss_ring[self.miss_head] {
                self.misses_in_window -= 1;
            }
            self.miss_ring[self.miss_head] = missed;
            if missed {
                self.misses_in_window += 1;
            }
            self.miss_head = (self.miss_head + 1) % self.miss_ring.len();
        }
        if self.misses_in_row >= limits.miss_consecutive {
            f.set(
                FaultCode::DeadlineMisses,
                NO_JOINT,
                self.misses_in_row as f64,
            );
        } else if self.misses_in_window > limits.miss_max {
            f.set(
                FaultCode::DeadlineMisses,
                NO_JOINT,
                self.misses_in_window as f64,
            );
        }

        // This sample becomes the baseline of the next.
        self.previous = Some((t, raw.encoder_counts));
        self.ring_t[self.ring_head] = t;
        self.ring_enc[self.ring_head] = enc;
        self.ring_pot[self.ring_head] = pot;
        self.ring_head = (self.ring_head + 1) % RING;
        self.ring_len = (self.ring_len + 1).min(RING);
        self.fails = f;
    }

    /// Checks failing on the last new raw sample.
    pub(crate) fn fails(&self) -> &FailSet {
        &self.fails
    }

    /// True once the coarse encoder reference is complete.
    pub(crate) fn referenced(&self) -> bool {
        self.offset.is_some()
    }

    /// Smoothed encoder speed per joint.
    pub(crate) fn window_speed(&self) -> &[f64; MAX_JOINTS] {
        &self.window_speed
    }

    /// Absolute joint position per joint after the last new raw sample, rad (m).
    pub(crate) fn position(&self) -> &[f64; MAX_JOINTS] {
        &self.position
    }

    /// Digital inputs of the last valid raw sample.
    pub(crate) fn inputs(&self) -> u32 {
        self.inputs
    }

    /// True if the relay was ever seen welded.
    pub(crate) fn relay_welded(&self) -> bool {
        self.relay_welded
    }

    /// Soft-limit measures of the last new raw sample.
    pub(crate) fn soft(&self) -> &SoftSignals {
        &self.soft
    }

    /// The external torque estimate per joint after the last new raw sample, Nm (N).
    #[cfg(test)]
    pub(crate) fn external_torque(&self) -> &[f64; MAX_JOINTS] {
        self.observer.residual()
    }
}
