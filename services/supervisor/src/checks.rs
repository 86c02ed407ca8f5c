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

use crate::collision::{CollisionObserver, ObserverRun, SETTLE_TIME_CONSTANTS};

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
#[derive(Debug, Clone, Copy, Default, PartialEq)]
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
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// The supervisor's own coarse monitoring of io's raw data: the state its checks keep between
/// samples of one raw stream (reset as a whole when the stream restarts), what survives a
/// restart, and the results of the last new raw sample.
#[derive(Debug, Clone)]
pub(crate) struct RawMonitor {
    n: usize,
    /// The external torque observer's parameters from the model (its run is per stream).
    observer: CollisionObserver,
    /// Baselines, windows, timers and the coarse reference of the current raw stream.
    stream: StreamState,
    /// Not per stream: the relay is judged against its command whether or not io restarted,
    /// and a welded relay stays a fault for the life of this process [23].
    relay: RelayCheck,
    /// Not per stream: the deadline-miss window spans restarts of io, so that an io that keeps
    /// restarting cannot clear its record of misses [10].
    misses: MissWindow,
    /// Results of the last new raw sample, kept until the next one. Not reset by a restart:
    /// the supervisor reads them every cycle, also in one that restarts the stream (a clock
    /// that went back) without a new sample to judge.
    fails: FailSet,
    /// Absolute joint position: encoder plus the coarse reference's offset once that is done,
    /// the potentiometer before.
    position: [f64; MAX_JOINTS],
    /// Inputs of the last valid sample.
    inputs: u32,
}

/// What the checks keep between samples of one raw stream. A restarted stream starts from the
/// default: nothing of the previous stream's baselines, windows, timers or reference stays.
#[derive(Debug, Clone, Default, PartialEq)]
struct StreamState {
    /// Time and counts of the previous valid sample.
    previous: Option<(u64, [i64; MAX_JOINTS])>,
    ring: SpeedRing,
    encoder_pot: EncoderPot,
    speed: SpeedLimits,
    stuck: StuckEncoder,
    currents: CurrentChecks,
    force: ForceChecks,
    collision: CollisionCheck,
    /// Soft-limit measures of the last new raw sample.
    soft: SoftSignals,
}

/// A new valid raw sample, with what it is judged against.
struct Sample<'a> {
    raw: &'a RawSensors,
    t: u64,
    n: usize,
    params: &'a [JointParams],
    limits: &'a RawLimits,
    /// Relative encoder position and potentiometer position per joint.
    enc: [f64; MAX_JOINTS],
    pot: [f64; MAX_JOINTS],
    /// Relay feedback closed and commanded: motor power on.
    powered: bool,
}

/// How a sample moved since the previous one of its stream (with time between them).
struct Motion {
    t_prev: u64,
    dt: f64,
    /// Count change and encoder speed per joint.
    step: [i64; MAX_JOINTS],
    speed: [f64; MAX_JOINTS],
    /// Potentiometer motion since the oldest sample of the speed window (0 without one).
    pot_moved: [f64; MAX_JOINTS],
    /// Mean of the last `STUCK_AVERAGE` potentiometer samples, this one included [16].
    pot_mean: [f64; MAX_JOINTS],
}

/// The last `RING` samples of the stream and the encoder speed over the speed window.
#[derive(Debug, Clone, PartialEq)]
struct SpeedRing {
    /// Time, encoder position (relative) and potentiometer position per sample.
    t: [u64; RING],
    enc: [[f64; MAX_JOINTS]; RING],
    pot: [[f64; MAX_JOINTS]; RING],
    head: usize,
    len: usize,
    /// Smoothed encoder speed per joint (over the speed window).
    window_speed: [f64; MAX_JOINTS],
}

impl Default for SpeedRing {
    fn default() -> Self {
        Self {
            t: [0; RING],
            enc: [[0.0; MAX_JOINTS]; RING],
            pot: [[0.0; MAX_JOINTS]; RING],
            head: 0,
            len: 0,
            window_speed: [0.0; MAX_JOINTS],
        }
    }
}

impl SpeedRing {
    /// The oldest sample still inside a window of `window` samples.
    fn oldest(&self, window: usize) -> Option<usize> {
        (self.len >= 1).then(|| {
            let back = self.len.min(window);
            (self.head + RING - back) % RING
        })
    }

    /// Mean of the last `STUCK_AVERAGE` potentiometer samples, `pot` (this one) included.
    fn pot_mean(&self, pot: &[f64; MAX_JOINTS], n: usize) -> [f64; MAX_JOINTS] {
        let mut mean = *pot;
        let back = self.len.min(STUCK_AVERAGE - 1);
        for k in 1..=back {
            let idx = (self.head + RING - k) % RING;
            for (m, p) in mean.iter_mut().zip(self.pot[idx].iter()).take(n) {
                *m += p;
            }
        }
        for m in mean.iter_mut().take(n) {
            *m /= (back + 1) as f64;
        }
        mean
    }

    /// Window speed (stop detection), from the oldest ring sample to this one.
    fn update_window_speed(&mut self, oldest: Option<usize>, sample: &Sample) {
        let t = sample.t;
        let span = match oldest {
            Some(o) if t > self.t[o] => Some((o, (t - self.t[o]) as f64 * 1e-9)),
            _ => None,
        };
        for (j, w) in self.window_speed.iter_mut().enumerate().take(sample.n) {
            *w = span.map_or(0.0, |(o, dt)| (sample.enc[j] - self.enc[o][j]) / dt);
        }
    }

    fn push(&mut self, sample: &Sample) {
        self.t[self.head] = sample.t;
        self.enc[self.head] = sample.enc;
        self.pot[self.head] = sample.pot;
        self.head = (self.head + 1) % RING;
        self.len = (self.len + 1).min(RING);
    }
}

/// Encoder against potentiometer with the own coarse reference [14]: the bound on the
/// potentiometer's lag error, the reference and the mismatch timers.
#[derive(Debug, Clone, Default, PartialEq)]
struct EncoderPot {
    /// Bound on the potentiometer's lag error, per joint.
    lag_envelope: [f64; MAX_JOINTS],
    /// Samples and sum of (pot - encoder) so far, and the offset once done.
    reference_count: u64,
    reference_sum: [f64; MAX_JOINTS],
    offset: Option<[f64; MAX_JOINTS]>,
    mismatch: [Persist; MAX_JOINTS],
}

impl EncoderPot {
    /// Absolute joint position from the encoder, once the coarse reference is done.
    fn absolute(&self, sample: &Sample) -> Option<[f64; MAX_JOINTS]> {
        self.offset.map(|offset| {
            let mut q = [0.0; MAX_JOINTS];
            for j in 0..sample.n {
                q[j] = sample.enc[j] + offset[j];
            }
            q
        })
    }

    /// Hard range of motion from the encoder with the coarse reference [19], so that a
    /// potentiometer that fails (at a rail, or drifting inside its range) cannot hide it.
    fn check_range(&self, sample: &Sample, f: &mut FailSet) {
        if let Some(offset) = self.offset {
            for (j, p) in sample.params.iter().enumerate() {
                let q = sample.enc[j] + offset[j];
                if q < p.hard_min || q > p.hard_max {
                    f.set(FaultCode::RangeOfMotion, j as u32, q);
                } else if q < p.patient_min || q > p.patient_max {
                    f.set(FaultCode::PatientRange, j as u32, q);
                }
            }
        }
    }

    /// Bound on the potentiometer's lag error e (e' = qd - e / tau): the same first-order
    /// filter driven by |qd| bounds |e| from above.
    fn update_lag(&mut self, motion: &Motion, params: &[JointParams]) {
        for (j, p) in params.iter().enumerate() {
            if p.pot_lag_s > 0.0 {
                let a = (-motion.dt / p.pot_lag_s).exp();
                self.lag_envelope[j] =
                    a * self.lag_envelope[j] + (1.0 - a) * p.pot_lag_s * motion.speed[j].abs();
            }
        }
    }

    /// Builds the reference from the first samples, then compares.
    fn check(&mut self, sample: &Sample, f: &mut FailSet) {
        let (n, limits) = (sample.n, sample.limits);
        let (enc, pot) = (&sample.enc, &sample.pot);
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
                for (j, p) in sample.params.iter().enumerate() {
                    let residual = enc[j] + offset[j] - pot[j];
                    let limit = p.enc_pot_tolerance + limits.lag_factor * self.lag_envelope[j];
                    if self.mismatch[j].update(residual.abs() > limit, sample.t, limits.enc_pot_ns)
                    {
                        f.set(FaultCode::EncoderPotMismatch, j as u32, residual);
                    }
                }
            }
        }
    }
}

/// Overspeed against the robot's [18], the patient's [18] and the soft [18] speed limits, each
/// confirmed by the potentiometer: consecutive confirmed samples per joint.
#[derive(Debug, Clone, Default, PartialEq)]
struct SpeedLimits {
    overspeed: [u64; MAX_JOINTS],
    therapy: [u64; MAX_JOINTS],
    soft: [u64; MAX_JOINTS],
}

/// Counts a run of consecutive samples with `over` set; returns its length.
fn count_run(count: &mut u64, over: bool) -> u64 {
    *count = if over { *count + 1 } else { 0 };
    *count
}

impl SpeedLimits {
    fn check(&mut self, motion: &Motion, sample: &Sample, f: &mut FailSet, soft: &mut SoftSignals) {
        let cycles = sample.limits.overspeed_cycles;
        for (j, p) in sample.params.iter().enumerate() {
            let v = motion.speed[j];
            let confirmed = motion.pot_moved[j] * v.signum() > p.pot_confirm;
            if count_run(&mut self.overspeed[j], v.abs() > p.overspeed && confirmed) >= cycles {
                f.set(FaultCode::Overspeed, j as u32, v);
            }
            let therapy = v.abs() > p.therapy_overspeed && confirmed;
            if count_run(&mut self.therapy[j], therapy) >= cycles {
                f.set(FaultCode::TherapyOverspeed, j as u32, v);
            }
            let over_soft = v.abs() > p.soft_overspeed && confirmed;
            if count_run(&mut self.soft[j], over_soft) >= cycles && soft.overspeed.is_none() {
                soft.overspeed = Some(Failure {
                    joint: j as u32,
                    value: v,
                });
            }
        }
    }
}

/// A stuck encoder [16]: the current run of an unchanged count per joint, and its persistence.
#[derive(Debug, Clone, Default, PartialEq)]
struct StuckEncoder {
    still: [Option<Still>; MAX_JOINTS],
    persist: [Persist; MAX_JOINTS],
    /// |encoder speed| of the previous step per joint.
    step_speed: [f64; MAX_JOINTS],
}

impl StuckEncoder {
    /// The count stands still while the potentiometer moves on [16]. The reference is the pot
    /// mean when the count stopped; a joint that really stopped lets its lagging pot catch up
    /// by at most its lag error (bounded by `lag_envelope`), plus the delay of the mean.
    /// `window_speed`: the speed before this sample. Returns the joints whose count stopped
    /// while moving but whose potentiometer moved on in the same direction beyond the lag
    /// allowance (the arm still moves: evidence of a stuck encoder, with the motion so far).
    fn check(
        &mut self,
        motion: &Motion,
        sample: &Sample,
        lag_envelope: &[f64; MAX_JOINTS],
        window_speed: &[f64; MAX_JOINTS],
        f: &mut FailSet,
    ) -> [Option<f64>; MAX_JOINTS] {
        let (t, limits) = (sample.t, sample.limits);
        let mut still_moving = [None; MAX_JOINTS];
        for (j, p) in sample.params.iter().enumerate() {
            if motion.step[j] == 0 {
                let still = *self.still[j].get_or_insert(Still {
                    since_ns: motion.t_prev,
                    pot_ref: motion.pot_mean[j],
                    allowance: limits.lag_factor
                        * (lag_envelope[j]
                            + 0.5 * (STUCK_AVERAGE - 1) as f64 * motion.dt * self.step_speed[j]),
                    moving: window_speed[j].abs() > limits.rest_speed,
                    direction: window_speed[j].signum(),
                });
                let moved = motion.pot_mean[j] - still.pot_ref;
                // Judged for a bounded time: a joint that really stopped has a settled
                // potentiometer long before, and a still count after that is a resting joint
                // (a potentiometer moving then is the encoder/pot check's case).
                let still_for = t.saturating_sub(still.since_ns);
                let judged = still.moving && still_for < STUCK_JUDGED_FACTOR * limits.stuck_ns;
                if judged && moved * still.direction > still.allowance {
                    still_moving[j] = Some(moved);
                }
                let stuck = judged
                    && still_for >= limits.stuck_ns
                    && moved.abs() > p.stuck_pot_motion + still.allowance;
                if self.persist[j].update(stuck, t, limits.stuck_persist_ns) {
                    f.set(FaultCode::SensorStuck, j as u32, moved);
                }
            } else {
                self.still[j] = None;
                self.persist[j] = Persist::default();
            }
            self.step_speed[j] = motion.speed[j].abs();
        }
        still_moving
    }

    /// True while a joint's count that stopped while moving has not had its time to be judged.
    fn undecided(&self, sample: &Sample) -> bool {
        let limits = sample.limits;
        (0..sample.n).any(|j| {
            self.still[j].is_some_and(|s| {
                s.moving
                    && sample.t.saturating_sub(s.since_ns)
                        < limits.stuck_ns + limits.stuck_persist_ns
            })
        })
    }
}

/// Currents [21]: over the limit, flowing while disabled, not tracking the command.
#[derive(Debug, Clone, Default, PartialEq)]
struct CurrentChecks {
    overcurrent: [Persist; MAX_JOINTS],
    disabled: [Persist; MAX_JOINTS],
    tracking: [Persist; MAX_JOINTS],
}

impl CurrentChecks {
    fn check(&mut self, sample: &Sample, f: &mut FailSet) {
        let (raw, t, limits) = (sample.raw, sample.t, sample.limits);
        for (j, p) in sample.params.iter().enumerate() {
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
            let off_track = enabled
                && sample.powered
                && error.abs() > limits.tracking_fraction * p.current_limit;
            if self.tracking[j].update(off_track, t, limits.tracking_ns) {
                f.set(FaultCode::CurrentNotTracking, j as u32, error);
            }
        }
    }
}

/// Cuff forces: hard limits [17] and a sensor without variance [16].
#[derive(Debug, Clone, Default, PartialEq)]
struct ForceChecks {
    /// F/T of the previous valid sample, and how long each sensor has repeated it [16].
    previous: Option<[[f64; 6]; MAX_FT_SENSORS]>,
    same: [Persist; MAX_FT_SENSORS],
    /// Consecutive samples over a hard F/T limit [17].
    over_count: u64,
}

impl ForceChecks {
    /// Returns the first F/T sensor repeating its reading, if any: the caller records it
    /// after the encoder checks, so that a stuck encoder is never reported as a stuck F/T
    /// sensor (their stop categories differ; the first failure of a code is the one kept).
    fn check(&mut self, sample: &Sample, f: &mut FailSet, soft: &mut SoftSignals) -> Option<usize> {
        let (raw, t, limits) = (sample.raw, sample.t, sample.limits);
        let n_ft = raw.n_ft as usize;
        let mut stuck = None;
        let mut over_force: Option<f64> = None;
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
                let same = self.previous.is_some_and(|prev| prev[s] == *w);
                if self.same[s].update(same, t, limits.ft_stuck_ns) {
                    stuck = stuck.or(Some(s));
                }
            }
        }
        self.previous = Some(raw.ft);
        if count_run(&mut self.over_count, over_force.is_some()) >= limits.over_force_cycles
            && let Some(value) = over_force
        {
            f.set(FaultCode::OverForce, NO_JOINT, value);
        }
        stuck
    }
}

/// External torque [28]: the observer's run, the estimate low-passed for the soft limit,
/// consecutive samples over the hard limit per joint, and since when motor power is on.
#[derive(Debug, Clone, Default, PartialEq)]
struct CollisionCheck {
    run: ObserverRun,
    /// The estimate low-passed for the soft limit, and the time of its last update.
    residual_soft: [f64; MAX_JOINTS],
    residual_soft_t: Option<u64>,
    count: [u64; MAX_JOINTS],
    powered_since: Option<u64>,
}

impl CollisionCheck {
    /// From the absolute position `q` once the coarse reference is done (`None` before).
    /// Judged only with motor power on for the settle time, and not next to an end stop.
    /// `undecided`: the stuck-encoder check has not decided yet (see below). Returns the first
    /// joint over the hard limit for long enough, and the largest soft-limit ratio.
    fn check(
        &mut self,
        observer: &CollisionObserver,
        model: &Robot,
        sample: &Sample,
        q: Option<&[f64; MAX_JOINTS]>,
        undecided: bool,
    ) -> (Option<Failure>, f64) {
        let (t, n, limits) = (sample.t, sample.n, sample.limits);
        if sample.powered {
            self.powered_since.get_or_insert(t);
        } else {
            self.powered_since = None;
        }
        let mut collision = None;
        let mut soft_ratio = 0.0_f64;
        match q {
            Some(q) => {
                let residual = observer.update(
                    &mut self.run,
                    model,
                    t,
                    q,
                    &sample.enc,
                    &sample.raw.current_measured_a,
                );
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
                    && self.run.settled(t, limits.collision_settle_ns);
                // An encoder whose count stopped dead while moving makes the observer see the
                // abrupt stop (and the controller pushing against a joint that seems not to
                // move) as an external torque. Until the stuck-encoder check has had its time
                // to decide, the hard collision limit waits; if it trips while a joint's
                // potentiometer shows the arm moving on, the fault names that encoder instead
                // (the relay opens in the same cycle either way). A real collision that stops a
                // joint dead is still caught within the 20 ms budget.
                for (j, p) in sample.params.iter().enumerate() {
                    let near_stop = q[j] < p.stop_min + limits.collision_stop_margin
                        || q[j] > p.stop_max - limits.collision_stop_margin;
                    if !armed || near_stop {
                        self.count[j] = 0;
                        continue;
                    }
                    let r = residual[j];
                    soft_ratio = soft_ratio.max(self.residual_soft[j].abs() / p.collision_soft);
                    if undecided {
                        continue;
                    }
                    if count_run(&mut self.count[j], r.abs() > p.collision_hard)
                        >= limits.collision_cycles
                        && collision.is_none()
                    {
                        collision = Some(Failure {
                            joint: j as u32,
                            value: r,
                        });
                    }
                }
            }
            None => {
                self.run = ObserverRun::default();
                self.residual_soft_t = None;
            }
        }
        (collision, soft_ratio)
    }
}

/// Relay feedback against its command [22, 23]: since when they disagree, and for which
/// command.
#[derive(Debug, Clone, Default, PartialEq)]
struct RelayCheck {
    since: Option<(u64, bool)>,
    /// A welded relay stays a fault for the life of this process [23].
    welded: bool,
}

impl RelayCheck {
    fn check(
        &mut self,
        feedback: bool,
        relay_commanded: bool,
        t: u64,
        limits: &RawLimits,
        f: &mut FailSet,
    ) {
        if feedback != relay_commanded {
            let since = match self.since {
                Some((s, cmd)) if cmd == relay_commanded => s,
                _ => t,
            };
            self.since = Some((since, relay_commanded));
            let lasted = t.saturating_sub(since);
            if lasted >= limits.relay_ns {
                if relay_commanded {
                    f.set(FaultCode::RelayNotClosing, NO_JOINT, lasted as f64 * 1e-6);
                } else {
                    self.welded = true;
                }
            }
        } else {
            self.since = None;
        }
        if self.welded {
            f.set(FaultCode::RelayWelded, NO_JOINT, 1.0);
        }
    }
}

/// Deadline misses reported by io for its previous cycle [10]: misses in a row, and over the
/// window.
#[derive(Debug, Clone, PartialEq)]
struct MissWindow {
    in_row: u64,
    ring: Vec<bool>,
    head: usize,
    in_window: usize,
}

impl MissWindow {
    fn new(window: usize) -> Self {
        Self {
            in_row: 0,
            ring: vec![false; window],
            head: 0,
            in_window: 0,
        }
    }

    fn check(&mut self, raw: &RawSensors, limits: &RawLimits, f: &mut FailSet) {
        let missed =
            raw.io_flags & (io_flag_bits::COMMAND_MISSED | io_flag_bits::COMMAND_REJECTED) != 0;
        self.in_row = if missed { self.in_row + 1 } else { 0 };
        if !self.ring.is_empty() {
            if self.ring[self.head] {
                self.in_window -= 1;
            }
            self.ring[self.head] = missed;
            if missed {
                self.in_window += 1;
            }
            self.head = (self.head + 1) % self.ring.len();
        }
        if self.in_row >= limits.miss_consecutive {
            f.set(FaultCode::DeadlineMisses, NO_JOINT, self.in_row as f64);
        } else if self.in_window > limits.miss_max {
            f.set(FaultCode::DeadlineMisses, NO_JOINT, self.in_window as f64);
        }
    }
}

/// Digital inputs [1], [3-5]: the emergency stop, the watchdog (with the relay commanded
/// closed) and the amplifiers' fault outputs.
fn check_inputs(raw: &RawSensors, n: usize, relay_commanded: bool, f: &mut FailSet) {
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
}

/// Positions from the counts and codes: relative encoder and potentiometer position per joint,
/// with the potentiometer's rail [15] and range [19] checks.
fn positions(
    raw: &RawSensors,
    robot: &Robot,
    params: &[JointParams],
    f: &mut FailSet,
) -> ([f64; MAX_JOINTS], [f64; MAX_JOINTS]) {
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
            // The patient's range from the potentiometer [19]: a controller that drives the
            // arm out of it (faulty, or started with another file) is stopped here.
            f.set(FaultCode::PatientRange, j as u32, pot[j]);
        }
    }
    (enc, pot)
}

/// Encoder steps since the previous sample [13]; `dt`: time between them, s.
fn check_jumps(
    sample: &Sample,
    counts_prev: &[i64; MAX_JOINTS],
    dt: f64,
    f: &mut FailSet,
) -> [i64; MAX_JOINTS] {
    let mut steps = [0; MAX_JOINTS];
    for (j, p) in sample.params.iter().enumerate() {
        let step = sample.raw.encoder_counts[j].saturating_sub(counts_prev[j]);
        let allowed = sample.limits.jump_factor * p.speed * dt / p.rad_per_count + 2.0;
        if step.unsigned_abs() as f64 > allowed {
            f.set(FaultCode::EncoderJump, j as u32, step as f64);
        }
        steps[j] = step;
    }
    steps
}

impl RawMonitor {
    /// `model`: the robot with the patient (for the external torque estimate).
    pub(crate) fn new(n: usize, limits: &RawLimits, model: &Robot) -> Self {
        RawMonitor {
            n,
            observer: CollisionObserver::new(model, limits.collision_time_constant_s),
            stream: StreamState::default(),
            relay: RelayCheck::default(),
            misses: MissWindow::new(limits.miss_window),
            fails: FailSet::new(),
            position: [0.0; MAX_JOINTS],
            inputs: 0,
        }
    }

    /// The raw stream (re)started: the previous samples say nothing about the new ones (the
    /// encoder counters may have been reset), so baselines, windows and the coarse reference
    /// start again. The relay check (a welded relay is latched) and the deadline-miss window
    /// stay, as do the last sample's results until the next sample.
    pub(crate) fn restart_stream(&mut self) {
        self.stream = StreamState::default();
    }

    /// The sample was invalid: its checks cannot run; it must not become a baseline.
    pub(crate) fn invalid_sample(&mut self, failure: Failure) {
        self.stream.soft = SoftSignals::default();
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

        check_inputs(raw, n, relay_commanded, &mut f);
        let feedback = raw.inputs & input_bits::RELAY_FEEDBACK_CLOSED != 0;
        self.relay
            .check(feedback, relay_commanded, t, limits, &mut f);

        let (enc, pot) = positions(raw, robot, params, &mut f);
        let sample = Sample {
            raw,
            t,
            n,
            params,
            limits,
            enc,
            pot,
            powered: feedback && relay_commanded,
        };
        let s = &mut self.stream;
        // The speed window: the oldest sample still inside it.
        let oldest = s.ring.oldest(limits.window);
        s.encoder_pot.check_range(&sample, &mut f);

        // Steps [13], overspeed [18] and a stuck encoder [16] against the previous sample.
        let mut soft = SoftSignals::default();
        let mut still_moving = [None; MAX_JOINTS];
        if let Some((t_prev, counts_prev)) = s.previous {
            let dt_ns = t.saturating_sub(t_prev);
            let dt = dt_ns as f64 * 1e-9;
            let step = check_jumps(&sample, &counts_prev, dt, &mut f);
            if dt_ns != 0 {
                let mut motion = Motion {
                    t_prev,
                    dt,
                    step,
                    speed: [0.0; MAX_JOINTS],
                    pot_moved: [0.0; MAX_JOINTS],
                    pot_mean: s.ring.pot_mean(&pot, n),
                };
                for (j, p) in params.iter().enumerate() {
                    motion.speed[j] = step[j] as f64 * p.rad_per_count / dt;
                    motion.pot_moved[j] = oldest.map_or(0.0, |o| pot[j] - s.ring.pot[o][j]);
                }
                s.speed.check(&motion, &sample, &mut f, &mut soft);
                still_moving = s.stuck.check(
                    &motion,
                    &sample,
                    &s.encoder_pot.lag_envelope,
                    &s.ring.window_speed,
                    &mut f,
                );
                s.encoder_pot.update_lag(&motion, params);
            }
        }
        s.ring.update_window_speed(oldest, &sample);
        s.encoder_pot.check(&sample, &mut f);
        s.currents.check(&sample, &mut f);
        let ft_stuck = s.force.check(&sample, &mut f, &mut soft);

        let q = s.encoder_pot.absolute(&sample);
        for j in 0..n {
            self.position[j] = q.map_or(pot[j], |q| q[j]);
        }
        let undecided = s.stuck.undecided(&sample);
        let (collision, collision_ratio) =
            s.collision
                .check(&self.observer, model, &sample, q.as_ref(), undecided);
        soft.collision_ratio = collision_ratio;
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
        if let Some(sensor) = ft_stuck {
            f.set(FaultCode::SensorStuck, NO_JOINT, sensor as f64);
        }
        s.soft = soft;

        self.misses.check(raw, limits, &mut f);

        // This sample becomes the baseline of the next.
        s.previous = Some((t, raw.encoder_counts));
        s.ring.push(&sample);
        self.fails = f;
    }

    /// Checks failing on the last new raw sample.
    pub(crate) fn fails(&self) -> &FailSet {
        &self.fails
    }

    /// True once the coarse encoder reference is complete.
    pub(crate) fn referenced(&self) -> bool {
        self.stream.encoder_pot.offset.is_some()
    }

    /// Smoothed encoder speed per joint.
    pub(crate) fn window_speed(&self) -> &[f64; MAX_JOINTS] {
        &self.stream.ring.window_speed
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
        self.relay.welded
    }

    /// Soft-limit measures of the last new raw sample.
    pub(crate) fn soft(&self) -> &SoftSignals {
        &self.stream.soft
    }

    /// The external torque estimate per joint after the last new raw sample, Nm (N).
    pub(crate) fn external_torque(&self) -> &[f64; MAX_JOINTS] {
        self.stream.collision.run.residual()
    }
}

#[cfg(test)]
impl RawMonitor {
    /// The parts of the per-stream state that differ from a fresh stream's (empty right after
    /// a restart). The destructuring names every part, so a new one must be listed here.
    pub(crate) fn stream_parts_in_use(&self) -> Vec<&'static str> {
        let fresh = StreamState::default();
        let StreamState {
            previous,
            ring,
            encoder_pot,
            speed,
            stuck,
            currents,
            force,
            collision,
            soft,
        } = &self.stream;
        [
            ("previous", *previous != fresh.previous),
            ("ring", *ring != fresh.ring),
            ("encoder_pot", *encoder_pot != fresh.encoder_pot),
            ("speed", *speed != fresh.speed),
            ("stuck", *stuck != fresh.stuck),
            ("currents", *currents != fresh.currents),
            ("force", *force != fresh.force),
            ("collision", *collision != fresh.collision),
            ("soft", *soft != fresh.soft),
        ]
        .into_iter()
        .filter_map(|(name, in_use)| in_use.then_some(name))
        .collect()
    }
}
