//! The estimator's pure core: fuses the relative encoders with the absolute potentiometers
//! (absolute referencing at start, position, velocity, encoder-vs-pot residual and a per-joint
//! consistency verdict) and computes the end point and humerus head by forward kinematics.
//!
//! [`Estimator::step`] takes one [`RawSensors`] sample and returns one [`Estimate`]. It reads no
//! clock (all time comes from `header.t_ns`), does no I/O and allocates nothing.
//!
//! Guarantees a consumer relies on:
//! - `q`, `qd`, `residual`, `end_point`, `humerus_head` are always finite: a non-finite or
//!   implausible input keeps the last good value and clears that joint's `joint_ok` bit.
//! - `referenced` turns 1 once, after every joint was still for the referencing window, and
//!   never turns back or re-references during the life of the instance, except when io
//!   announces that the electronics restarted (`io_flag_bits::HW_RESTARTED`: the encoder
//!   counters start from a new zero); before that `q` is the raw potentiometer angle and
//!   `joint_ok` is 0.
//! - `joint_ok` of a referenced joint turns 0 after its residual exceeded the speed-dependent
//!   threshold (base + factor x |qd|, |qd| capped at the joint's maximum speed) for longer than
//!   the persistence time, and at once for a non-finite or implausible input (a position more
//!   than 0.2 rad beyond the end stops); it turns 1 again as soon as the residual is back within
//!   the threshold (latching is the supervisor's job).
//! - The residual compares the potentiometer with the encoder position passed through a model
//!   of the potentiometer's first-order lag, so that it stays small at therapy speeds.
//! - `qd` is the encoder's finite difference over the actual sample interval through two
//!   critically damped first-order stages at `velocity_cutoff_hz` (40 Hz: -3 dB at ~26 Hz,
//!   about 8 ms of delay at low frequency), so that a count change is spread over several
//!   cycles instead of stepping the controller's damping torque; see `velocity.rs`.
//! - A raw sample that does not move the stream forward is dropped, not acted on (fault
//!   catalogue row 11): from the same io instance, a sequence number that does not increase
//!   (replayed, reordered) or a time that goes back (stale). [`Estimator::step`] then returns
//!   its previous estimate unchanged (same header), which every consumer treats as "nothing
//!   new". Time going back is accepted when io announces restarted electronics
//!   (`HW_RESTARTED`, a restarted plant) and on the third stale sample in a row (a new time
//!   base; the supervisor has latched a sequence fault by then).

// Per-joint loops index several parallel arrays by joint; the index reads better than zips.
#![allow(clippy::needless_range_loop)]

pub mod cycle;
mod referencing;
mod velocity;

use exo_config::EstimatorConfig;
use ipc_types::{Estimate, Header, JointArray, MAX_JOINTS, RawSensors};
use robot_model::Robot;

use referencing::{Referencing, ReferencingLimits};
use velocity::VelocityFilter;

/// State of one joint after referencing.
#[derive(Debug, Clone, Copy, Default)]
struct JointTrack {
    /// Encoder position passed through the potentiometer's lag model (rad), and the sample
    /// time it belongs to.
    lagged: f64,
    lagged_t_ns: u64,
    /// Sample time at which the current run of residual violations began.
    violation_since_ns: Option<u64>,
}

/// The estimator of one robot. Create it with [`Estimator::new`], feed it every raw sample.
#[derive(Debug, Clone)]
pub struct Estimator {
    robot: Robot,
    dof: usize,
    instance: u64,
    seq: u64,
    referencing: Referencing,
    /// `Some(offset)` once referenced: absolute angle = encoder_rel + offset.
    offset: Option<JointArray>,
    velocity: [VelocityFilter; MAX_JOINTS],
    track: [JointTrack; MAX_JOINTS],
    /// Potentiometer lag time constant per joint, s.
    pot_lag_s: JointArray,
    /// Positions a joint can physically have (end stops widened by [`PLAUSIBLE_MARGIN_RAD`]);
    /// a sensor reading outside is a sensor fault, not a position.
    plausible_min: JointArray,
    plausible_max: JointArray,
    /// Maximum joint speed (robot file), rad/s.
    max_speed: JointArray,
    threshold_base_rad: JointArray,
    threshold_speed_factor_s: JointArray,
    persistence_ns: u64,
    /// Last good outputs, held when an input is bad.
    q: JointArray,
    qd: JointArray,
    residual: JointArray,
    end_point: [f64; 3],
    humerus_head: [f64; 3],
    /// Header of the last raw sample acted on, the estimate returned for it, and stale samples
    /// dropped in a row.
    last_input: Option<Header>,
    last_output: Option<Estimate>,
    stale_in_row: u32,
}

/// Stale raw samples (same instance, sequence advancing, time going back) dropped in a row
/// after which the next one is taken as a new time base.
const STALE_REBASE: u32 = 3;

/// How far beyond its mechanical end stops a reading may lie before it is taken for a sensor
/// fault: 0.2 rad (11 deg) covers end-stop compliance and pot calibration error many times over.
const PLAUSIBLE_MARGIN_RAD: f64 = 0.2;

fn to_array(values: &[f64]) -> JointArray {
    let mut out = [0.0; MAX_JOINTS];
    for (o, v) in out.iter_mut().zip(values) {
        *o = *v;
    }
    out
}

fn ms_to_ns(ms: f64) -> u64 {
    // Validated configuration keeps this positive and small; the cast saturates anyway.
    (ms * 1e6).round().max(0.0) as u64
}

impl Estimator {
    /// An estimator for `robot` (the robot file's description; the patient does not change its
    /// kinematics) with validated `config`, at cycle period `period_ns`. `instance` goes into
    /// every header.
    pub fn new(
        robot: &Robot,
        config: &EstimatorConfig,
        period_ns: u64,
        instance: u64,
    ) -> Estimator {
        let dof = robot.dof().min(MAX_JOINTS);
        let window_ns = ms_to_ns(config.reference_window_ms);
        // Accept a window with at least half the samples the period promises, so that a few
        // dropped samples do not block referencing but a trickle does not count as an average.
        let min_samples = (window_ns / period_ns.max(1) / 2).max(2);
        let limits = ReferencingLimits {
            window_ns,
            min_samples,
            max_encoder_spread_rad: config.reference_max_encoder_spread_rad,
            max_pot_spread_rad: to_array(&config.resolved_reference_max_pot_spread_rad(robot)),
        };
        let cutoff_rad_s = 2.0 * core::f64::consts::PI * config.velocity_cutoff_hz;
        let reset_gap_ns = ms_to_ns(config.velocity_reset_gap_ms);
        let mut pot_lag_s = [0.0; MAX_JOINTS];
        let mut plausible_min = [0.0; MAX_JOINTS];
        let mut plausible_max = [0.0; MAX_JOINTS];
        let mut max_speed = [0.0; MAX_JOINTS];
        for j in 0..dof {
            let joint = &robot.joints[j];
            pot_lag_s[j] = joint.pot.lag_time_constant_s.max(0.0);
            max_speed[j] = joint.limits.max_speed.max(0.0);
            plausible_min[j] =
                joint.limits.stop_min.min(joint.limits.rom_min) - PLAUSIBLE_MARGIN_RAD;
            plausible_max[j] =
                joint.limits.stop_max.max(joint.limits.rom_max) + PLAUSIBLE_MARGIN_RAD;
        }
        Estimator {
            robot: robot.clone(),
            dof,
            instance,
            seq: 0,
            referencing: Referencing::new(dof, limits),
            offset: None,
            velocity: [VelocityFilter::new(cutoff_rad_s, reset_gap_ns); MAX_JOINTS],
            track: [JointTrack::default(); MAX_JOINTS],
            pot_lag_s,
            plausible_min,
            plausible_max,
            max_speed,
            threshold_base_rad: to_array(&config.resolved_residual_threshold_rad(robot)),
            threshold_speed_factor_s: to_array(&config.resolved_residual_speed_factor_s(robot)),
            persistence_ns: ms_to_ns(config.residual_persistence_ms),
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            residual: [0.0; MAX_JOINTS],
            end_point: [0.0; 3],
            humerus_head: [0.0; 3],
            last_input: None,
            last_output: None,
            stale_in_row: 0,
        }
    }

    /// True once absolute referencing is complete.
    pub fn referenced(&self) -> bool {
        self.offset.is_some()
    }

    /// One raw sample in, one estimate out (header: own seq counting from 0,
    /// `source_seq = raw.header.seq`, `t_ns = raw.header.t_ns`, `instance`). A sample that does
    /// not move the raw stream forward is dropped: the previous estimate comes back unchanged.
    pub fn step(&mut self, raw: &RawSensors) -> Estimate {
        if let (Some(last), Some(previous)) = (self.last_input, self.last_output)
            && last.instance == raw.header.instance
        {
            let replayed = raw.header.seq <= last.seq;
            let restarted = raw.io_flags & ipc_types::io_flag_bits::HW_RESTARTED != 0;
            let stale = raw.header.t_ns < last.t_ns && !restarted;
            if replayed || (stale && self.stale_in_row + 1 < STALE_REBASE) {
                if !replayed {
                    self.stale_in_row += 1;
                }
                return previous;
            }
        }
        self.stale_in_row = 0;
        self.last_input = Some(raw.header);
        let estimate = self.step_accepted(raw);
        self.last_output = Some(estimate);
        estimate
    }

    /// [`Self::step`] for a sample that moves the stream forward.
    fn step_accepted(&mut self, raw: &RawSensors) -> Estimate {
        let t_ns = raw.header.t_ns;
        // A sample with the wrong joint count cannot be trusted joint by joint: treat every
        // input as bad (hold the outputs, clear every verdict).
        let sample_ok = raw.n_joints as usize == self.dof;
        let mut joint_ok = 0u32;
        // Pot readings outside the physically possible range count as missing (NaN).
        let mut pot = [f64::NAN; MAX_JOINTS];
        if sample_ok {
            for (j, p) in pot.iter_mut().enumerate().take(self.dof) {
                if self.plausible(j, raw.q_pot[j]) {
                    *p = raw.q_pot[j];
                }
            }
        }

        if raw.io_flags & ipc_types::io_flag_bits::HW_RESTARTED != 0 {
            // The encoders count from a new zero: the old offset means nothing now. This is the
            // one announced re-referencing; until it completes, referenced = 0.
            self.offset = None;
            self.referencing.restart();
        }
        if self.offset.is_none() && sample_ok {
            self.offset = self.referencing.add(t_ns, &raw.q_encoder_rel, &pot);
            if let Some(offset) = &self.offset {
                for j in 0..self.dof {
                    self.track[j] = JointTrack {
                        lagged: raw.q_encoder_rel[j] + offset[j],
                        lagged_t_ns: t_ns,
                        violation_since_ns: None,
                    };
                }
            }
        } else if !sample_ok {
            self.referencing.restart();
        }

        for j in 0..self.dof {
            let enc = if sample_ok {
                raw.q_encoder_rel[j]
            } else {
                f64::NAN
            };
            let pot = pot[j];
            // Before referencing the encoder's absolute position is unknown, but its travel
            // since power-up cannot exceed the joint's physical range.
            let enc_good = match self.offset {
                Some(offset) => self.plausible(j, enc + offset[j]),
                None => enc.abs() <= self.plausible_max[j] - self.plausible_min[j],
            };
            // The velocity comes from the relative encoder, so it is valid before referencing.
            if enc_good && let Some(qd) = self.velocity[j].update(t_ns, enc) {
                self.qd[j] = qd;
            }
            match self.offset {
                None => {
                    // Not referenced: show the raw pot angle so that a display is roughly
                    // right, but nothing may rely on it (referenced = 0, joint_ok = 0).
                    if pot.is_finite() {
                        self.q[j] = pot;
                    }
                }
                Some(offset) => {
                    if enc_good {
                        let q_abs = enc + offset[j];
                        self.q[j] = q_abs;
                        self.update_lag(j, t_ns, q_abs);
                    }
                    if enc_good && pot.is_finite() && self.check_residual(j, t_ns, pot) {
                        joint_ok |= 1 << j;
                    }
                }
            }
        }

        let mut q_model = [0.0; MAX_JOINTS];
        q_model[..self.dof].copy_from_slice(&self.q[..self.dof]);
        let end_point = self.robot.end_point(&q_model).to_array();
        if end_point.iter().all(|v| v.is_finite()) {
            self.end_point = end_point;
        }
        let humerus_head = self.robot.humerus_head(&q_model).to_array();
        if humerus_head.iter().all(|v| v.is_finite()) {
            self.humerus_head = humerus_head;
        }

        let header = Header {
            seq: self.seq,
            source_seq: raw.header.seq,
            t_ns,
            instance: self.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.seq = self.seq.wrapping_add(1);
        Estimate {
            header,
            n_joints: self.dof as u32,
            referenced: u32::from(self.offset.is_some()),
            joint_ok,
            _reserved: 0,
            q: self.q,
            qd: self.qd,
            residual: self.residual,
            end_point: self.end_point,
            humerus_head: self.humerus_head,
        }
    }

    /// True if `q` is a position joint `j` can physically be at (which implies finite).
    fn plausible(&self, j: usize, q: f64) -> bool {
        q >= self.plausible_min[j] && q <= self.plausible_max[j]
    }

    /// Advances joint `j`'s model of the potentiometer lag (first order, exact discretisation
    /// with the actual time step) with the encoder's absolute position.
    fn update_lag(&mut self, j: usize, t_ns: u64, q_abs: f64) {
        let track = &mut self.track[j];
        let tau = self.pot_lag_s[j];
        if t_ns <= track.lagged_t_ns {
            // No time passed (or time went backwards): nothing to advance.
            if t_ns < track.lagged_t_ns {
                track.lagged_t_ns = t_ns;
            }
            return;
        }
        let dt = (t_ns - track.lagged_t_ns) as f64 * 1e-9;
        let next = if tau <= 0.0 {
            q_abs
        } else {
            track.lagged + (1.0 - (-dt / tau).exp()) * (q_abs - track.lagged)
        };
        track.lagged = if next.is_finite() { next } else { q_abs };
        track.lagged_t_ns = t_ns;
    }

    /// Updates joint `j`'s residual against `pot` and returns its verdict for this sample.
    fn check_residual(&mut self, j: usize, t_ns: u64, pot: f64) -> bool {
        let residual = self.track[j].lagged - pot;
        if !residual.is_finite() {
            return false;
        }
        self.residual[j] = residual;
        // Speeds beyond the joint's maximum are not physical (an encoder jump makes the velocity
        // spike): they must not widen the tolerance that is meant to catch exactly that.
        let speed = self.qd[j].abs().min(self.max_speed[j]);
        let threshold = self.threshold_base_rad[j] + self.threshold_speed_factor_s[j] * speed;
        let track = &mut self.track[j];
        if residual.abs() <= threshold {
            track.violation_since_ns = None;
            return true;
        }
        let since = *track.violation_since_ns.get_or_insert(t_ns);
        if t_ns < since {
            // Time went backwards: restart the count from here, and do not call a joint that
            // is out of tolerance consistent meanwhile.
            track.violation_since_ns = Some(t_ns);
            return false;
        }
        t_ns - since <= self.persistence_ns
    }
}

#[cfg(test)]
mod tests;
