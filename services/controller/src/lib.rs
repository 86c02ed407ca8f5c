//! The controller's pure core: the control law per mode (passive, hold, transparent, minimum-jerk
//! trajectory, impedance), the category 1 stop, the soft range of motion, and the conversion of
//! joint torque to motor current within the configured limits.
//!
//! [`Controller::step`] takes one [`Estimate`] and the latest [`SafetyStatus`] and returns one
//! [`Command`]; [`Controller::handle_request`] applies an operator request between cycles. Neither
//! reads a clock (time comes from `header.t_ns`), does I/O or allocates.
//!
//! Rules a consumer relies on:
//! - After [`Controller::new`] the mode is passive; nothing ever resumes by itself. Whenever
//!   motion is not allowed (status missing, stale, or not allowing motion; estimate not
//!   referenced, invalid or after a gap) the output is zero and the mode drops to passive with
//!   the reference cleared, so after a fault and a new enable the operator picks a mode again.
//! - Power coming on (Enabled after a state without motion) starts by holding the measured
//!   posture (mode hold, zero speed reference), never passive: the arm is held while the
//!   operator chooses what comes next.
//! - In the supervisor's Stopping state the controller decelerates every joint at its configured
//!   rate to rest and holds there (mode hold, flag STOPPING). In the hold of a category 1 fault
//!   stop (Holding with `alarm_bits::FAULT_STOP`) it holds compliantly (flag COMPLIANT_HOLD):
//!   the hold's stiffness times `fault_hold_stiffness_fraction`, gravity compensated.
//! - The reference never leaves the soft range of motion (flag AT_SOFT_LIMIT when clamped); in
//!   transparent and impedance mode (and while yielding) a virtual spring-damper wall holds the
//!   patient at the soft limits (flag AT_SOFT_LIMIT while the arm is beyond one) [row 19].
//! - Yielding [rows 17, 28]: while the supervisor's status carries `alarm_bits::SOFT_LIMIT` (a
//!   cuff force or the estimated external torque over its soft limit) and motion is allowed
//!   and no category 1 stop is under way, the controller yields (flag YIELDING): in every mode
//!   with a reference it drives the transparent law instead, with the heavier yield damping
//!   (gravity and friction compensated, a viscous damper `yield_damping_nm_s_per_rad`, the
//!   soft-ROM wall), so the arm follows the interaction force in every direction at a speed
//!   proportional to it instead of being pushed back (or accelerating freely); a wrench at a
//!   cuff loads several joints, so yielding in all of them is the simple conservative choice. Motion requests other than
//!   passive, transparent and STOP are refused (`Busy`) meanwhile. When the alarm clears the
//!   arm is held where it is (decelerated to rest from the measured state): a trajectory
//!   becomes a hold, impedance keeps its gains around the new point; nothing springs back to
//!   the old reference and nothing resumes.
//! - An estimate that does not move the stream forward is dropped, not acted on: from the same
//!   estimator instance, a sequence number that does not increase (replayed, reordered) or a
//!   time that goes back (stale). [`Controller::step`] then returns its previous command
//!   unchanged (same header), which every consumer treats as "nothing new". The third stale
//!   sample in a row is taken as a new time base (a restarted plant) and the controller drops
//!   to passive.
//! - Every output is finite; |torque| <= the torque limit and |current| <= the current limit of
//!   each joint. A non-finite intermediate value gives zero current and passive.
//! - A trajectory ends holding the target: the mode stays trajectory (or impedance), only the
//!   TRAJECTORY_ACTIVE flag goes off.
//!
//! Gains of hold and trajectory tracking: a PD at `pd_bandwidth_hz` (5 Hz), chosen with the
//! estimator's velocity filter (two 40 Hz stages) so that encoder quantisation does not become
//! cycle-to-cycle current, plus a static stiffness (`kp_static_nm_per_rad`, that of an 8 Hz
//! PD) acting on the position error low-passed at `kp_static_corner_hz` (0.5 Hz): against slow
//! loads (a patient heavier than modelled, friction) the hold is as stiff as the 8 Hz PD was,
//! while the crossover (~11 Hz, ~44 deg phase margin) and the velocity gain stay the 5 Hz
//! PD's. The low-passed error starts from zero with every reference taken from the measured
//! state and in every mode without it (passive, transparent, yielding, impedance).

// Per-joint loops index several parallel arrays (gains, limits, model terms) by joint; the
// index reads better than nested zips.
#![allow(clippy::needless_range_loop)]

pub mod cycle;
mod trajectory;

use exo_config::ControllerConfig;
use ipc_types::requests::{ControllerRequest, ControllerResponse, controller_kind};
use ipc_types::{
    Command, ControlMode, Estimate, Header, JointArray, MAX_JOINTS, NO_JOINT, RejectReason,
    SafetyState, SafetyStatus, alarm_bits, command_flag_bits,
};
use robot_model::Robot;

use trajectory::{Quintic, RefState, StopRamp, min_jerk_peak_speed};

/// What the reference follows in the modes that have one (hold, trajectory, impedance).
// The variants differ in size (a quintic holds 6 coefficients per joint), but boxing would
// allocate on a request and buy nothing: there is exactly one reference.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
enum Reference {
    /// Decelerate to rest, then hold (a hold point is a ramp that starts at rest).
    Ramp(StopRamp),
    /// A minimum-jerk move to a target, then hold there.
    Move(Quintic),
}

impl Reference {
    fn eval(&self, t_ns: u64) -> RefState {
        match self {
            Reference::Ramp(r) => r.eval(t_ns),
            Reference::Move(m) => m.eval(t_ns),
        }
    }
}

/// Per-joint constants, resolved from the configuration and the robot at start.
#[derive(Debug, Clone, Copy)]
struct JointParams {
    kp: JointArray,
    /// Stiffness added against slow loads in hold and trajectory tracking (kp_static - kp),
    /// Nm/rad, acting on the position error low-passed at `slow_corner_rad_s`.
    kp_slow: JointArray,
    /// Corner of that low-pass, rad/s.
    slow_corner_rad_s: f64,
    kd: JointArray,
    impedance_k: JointArray,
    impedance_d: JointArray,
    transparent_d: JointArray,
    yield_d: JointArray,
    wall_k: JointArray,
    wall_d: JointArray,
    soft_min: JointArray,
    soft_max: JointArray,
    /// The robot's range of motion (its mechanical end stops): a move may start between it and
    /// the soft range, e.g. from the end stop the arm sank onto after a power loss.
    rom_min: JointArray,
    rom_max: JointArray,
    stop_decel: JointArray,
    max_torque: JointArray,
    torque_per_amp: JointArray,
    current_limit: JointArray,
    therapy_speed: JointArray,
    /// The compliant hold of a category 1 fault stop: its stiffness as a fraction of the
    /// hold's (`fault_hold_stiffness_fraction`).
    fault_hold_fraction: f64,
}

fn to_array(values: &[f64]) -> JointArray {
    let mut out = [0.0; MAX_JOINTS];
    for (o, v) in out.iter_mut().zip(values) {
        *o = *v;
    }
    out
}

/// The controller of one robot. Create it with [`Controller::new`].
#[derive(Debug, Clone)]
pub struct Controller {
    robot: Robot,
    dof: usize,
    instance: u64,
    seq: u64,
    p: JointParams,
    friction_fraction: f64,
    friction_smoothing: f64,
    speed_fraction: f64,
    min_duration_s: f64,
    max_duration_s: f64,
    status_max_age_ns: u64,
    max_gap_ns: u64,
    mode: ControlMode,
    reference: Option<Reference>,
    /// A category 1 stop is in progress (the supervisor says Stopping).
    cat1_stop: bool,
    /// Time of the last estimate stepped.
    last_t_ns: Option<u64>,
    /// The reference as evaluated (and clamped) in the last step, where the mode has one.
    last_ref: Option<RefState>,
    /// Motion is allowed (status fresh and allowing, estimate valid): as the last step found,
    /// or as a status that arrived after it says ([`Self::observe_status`]).
    motion_allowed: bool,
    /// The status (as for `motion_allowed`) was Stopping or Holding (a pause: decelerate, then
    /// hold).
    status_stopping: bool,
    /// The status (as for `motion_allowed`) was Lowering (the end of a session).
    status_lowering: bool,
    /// The last estimate stepped (at `last_t_ns`) was in sequence and valid: what a status that
    /// arrives after the step is judged with.
    stepped_estimate_ok: bool,
    /// The lowering trajectory to the rest posture is planned (state Lowering).
    lowering: bool,
    /// The state of the last step's status, if it allowed motion.
    last_state: Option<SafetyState>,
    /// Bounds the reference is clamped to: the soft ROM, widened to include the start of a move
    /// that began outside it (so that the reference never jumps to the soft limit).
    ref_min: JointArray,
    ref_max: JointArray,
    /// Yielding to an interaction force (the supervisor's SOFT_LIMIT alarm).
    yielding: bool,
    /// Hold and trajectory tracking: the position error low-passed at the static-stiffness
    /// corner (what `kp_slow` acts on), rad. Zero whenever a reference starts from the measured
    /// state or the mode has no such term, so that it never carries an old load into a new
    /// reference.
    slow_error: JointArray,
    /// Header of the last estimate acted on, the command returned for it, and stale samples
    /// (time going back) dropped in a row.
    last_input: Option<Header>,
    last_command: Option<Command>,
    stale_in_row: u32,
}

/// Stale estimates (same instance, sequence advancing, time going back) dropped in a row after
/// which the next one is taken as a new time base.
const STALE_REBASE: u32 = 3;

/// How far outside the robot's range of motion a move may still start: the end-stop
/// penetration under gravity plus the estimate's quantisation, with margin.
const ROM_ENTRY_TOLERANCE_RAD: f64 = 0.01;

impl Controller {
    /// The controller of a deployment: `robot` (as loaded from `config`'s robot file) with the
    /// configured patient's arm, the control section and the cycle period of `config`.
    pub fn for_deployment(
        config: &exo_config::StackConfig,
        robot: &Robot,
        instance: u64,
    ) -> Controller {
        Controller::new(
            &robot.with_patient(&config.patient.model()),
            &config.controller,
            config.cycle.period_ns(),
            instance,
        )
    }

    /// `robot` is the robot WITH the patient model (the lead passes robot.with_patient(...)).
    /// `config` must have been validated for this robot and `period_ns`.
    pub fn new(
        robot: &Robot,
        config: &ControllerConfig,
        period_ns: u64,
        instance: u64,
    ) -> Controller {
        let dof = robot.dof().min(MAX_JOINTS);
        let soft_rom = config.patient_soft_rom(robot);
        let mut torque_per_amp = [0.0; MAX_JOINTS];
        let mut current_limit = [0.0; MAX_JOINTS];
        let mut therapy_speed = [0.0; MAX_JOINTS];
        let mut rom_min = [0.0; MAX_JOINTS];
        let mut rom_max = [0.0; MAX_JOINTS];
        for j in 0..dof {
            let joint = &robot.joints[j];
            rom_min[j] = joint.limits.rom_min;
            rom_max[j] = joint.limits.rom_max;
            torque_per_amp[j] = joint.actuator.torque_per_amp();
            current_limit[j] = joint.actuator.current_limit_a.max(0.0);
            therapy_speed[j] = joint.limits.therapy_speed;
        }
        let p = JointParams {
            kp: to_array(&config.resolved_kp(robot, period_ns)),
            kp_slow: to_array(&config.resolved_kp_slow(robot, period_ns)),
            slow_corner_rad_s: 2.0 * core::f64::consts::PI * config.kp_static_corner_hz,
            kd: to_array(&config.resolved_kd(robot, period_ns)),
            impedance_k: to_array(&config.resolved_impedance_stiffness(robot)),
            impedance_d: to_array(&config.resolved_impedance_damping(robot)),
            transparent_d: to_array(&config.resolved_transparent_damping(robot)),
            yield_d: to_array(&config.resolved_yield_damping(robot)),
            wall_k: to_array(&config.resolved_wall_stiffness(robot)),
            wall_d: to_array(&config.resolved_wall_damping(robot)),
            soft_min: to_array(&soft_rom.min),
            soft_max: to_array(&soft_rom.max),
            rom_min,
            rom_max,
            stop_decel: to_array(&config.resolved_stop_deceleration(robot)),
            max_torque: to_array(&config.resolved_max_torque(robot)),
            torque_per_amp,
            current_limit,
            therapy_speed,
            fault_hold_fraction: config.fault_hold_stiffness_fraction,
        };
        Controller {
            robot: robot.clone(),
            dof,
            instance,
            seq: 0,
            p,
            friction_fraction: config.friction_compensation,
            friction_smoothing: config.friction_smoothing_rad_s,
            speed_fraction: config.trajectory_speed_fraction,
            min_duration_s: config.trajectory_min_duration_s,
            max_duration_s: config.trajectory_max_duration_s,
            status_max_age_ns: config.status_max_age_cycles.saturating_mul(period_ns),
            max_gap_ns: config.max_estimate_gap_cycles.saturating_mul(period_ns),
            mode: ControlMode::Passive,
            reference: None,
            cat1_stop: false,
            last_t_ns: None,
            last_ref: None,
            motion_allowed: false,
            stepped_estimate_ok: false,
            status_stopping: false,
            status_lowering: false,
            lowering: false,
            last_state: None,
            ref_min: p.soft_min,
            ref_max: p.soft_max,
            yielding: false,
            slow_error: [0.0; MAX_JOINTS],
            last_input: None,
            last_command: None,
            stale_in_row: 0,
        }
    }

    /// The current control mode.
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// Drops to passive and forgets the reference: nothing resumes from here.
    fn go_passive(&mut self) {
        self.ref_min = self.p.soft_min;
        self.ref_max = self.p.soft_max;
        self.mode = ControlMode::Passive;
        self.reference = None;
        self.last_ref = None;
        self.cat1_stop = false;
        self.lowering = false;
        self.yielding = false;
        self.slow_error = [0.0; MAX_JOINTS];
    }

    /// The response to a request: accepted when `reason` is `None`, with the mode after it.
    fn response(&self, reason: RejectReason, joint: u32, duration_s: f64) -> ControllerResponse {
        ControllerResponse {
            accepted: u32::from(reason == RejectReason::None),
            reason: reason.as_u32(),
            mode: self.mode.as_u32(),
            joint,
            duration_s,
        }
    }

    /// As [`Self::response`], for answers that concern no joint and no duration.
    fn answer(&self, reason: RejectReason) -> ControllerResponse {
        self.response(reason, NO_JOINT, 0.0)
    }

    /// Requests arrive between cycles; `latest` is the last estimate the controller saw (None
    /// before the first).
    ///
    /// - SET_MODE passive is always accepted. SET_MODE hold / impedance / transparent and
    ///   MOVE_TO need motion allowed in the last step and not a category 1 stop (else
    ///   NotEnabled) and a referenced, valid `latest` (else NotReferenced). SET_MODE trajectory
    ///   is refused (InvalidRequest): a trajectory needs a target, use MOVE_TO. While the
    ///   controller yields to an interaction force, hold, impedance and MOVE_TO are refused
    ///   (Busy); transparent is accepted.
    /// - Hold and impedance start from the present state and decelerate it to rest at the stop
    ///   deceleration (so a joint that is moving is not jerked to a halt); that rest point is the
    ///   hold point. The present state must lie inside the soft ROM (else OutOfRange + joint).
    /// - MOVE_TO (`mode` trajectory or impedance; any other mode is InvalidRequest): `n_joints`
    ///   must equal the robot's, `duration_s` and the targets must be finite (InvalidRequest),
    ///   `duration_s` 0 or within the configured min..max (InvalidRequest), every target inside
    ///   the soft ROM (OutOfRange + joint); the start may lie outside the soft ROM but not
    ///   outside the robot's ROM (the move then brings the joint back in). Duration 0 chooses the shortest duration >= the
    ///   minimum at which no joint exceeds `trajectory_speed_fraction` of its therapy speed; an
    ///   explicit duration whose peak speed exceeds a joint's therapy speed is refused
    ///   (OutOfRange + joint). The move starts from the present reference (a moving one is
    ///   continued smoothly) or the measured state. Only MOVE_TO and SET_MODE look at their
    ///   request fields; SET_MODE and STOP ignore `n_joints`, `duration_s` and `target`.
    /// - STOP is always accepted: a moving reference decelerates to rest and holds (trajectory
    ///   and transparent become hold, impedance stays impedance); passive stays passive.
    pub fn handle_request(
        &mut self,
        req: &ControllerRequest,
        latest: Option<&Estimate>,
    ) -> ControllerResponse {
        match req.kind {
            controller_kind::SET_MODE => {
                let Ok(mode) = ControlMode::try_from(req.mode) else {
                    return self.answer(RejectReason::InvalidRequest);
                };
                match mode {
                    // Zero torque with power on drops a raised arm: only where it is supported.
                    ControlMode::Passive
                        if self.motion_allowed && !self.at_rest_posture(latest) =>
                    {
                        self.answer(RejectReason::NotAtRest)
                    }
                    ControlMode::Passive => {
                        self.go_passive();
                        self.answer(RejectReason::None)
                    }
                    ControlMode::Trajectory => self.answer(RejectReason::InvalidRequest),
                    ControlMode::Transparent | ControlMode::Hold | ControlMode::Impedance => {
                        self.set_mode(mode, latest)
                    }
                }
            }
            controller_kind::MOVE_TO => self.move_to(req, latest),
            controller_kind::STOP => self.stop(latest),
            _ => self.answer(RejectReason::InvalidRequest),
        }
    }

    /// Why motion-starting requests are refused now, if they are.
    fn motion_refusal(&self, latest: Option<&Estimate>) -> Option<RejectReason> {
        if !self.motion_allowed || self.status_stopping || self.status_lowering {
            return Some(RejectReason::NotEnabled);
        }
        if self.yielding {
            return Some(RejectReason::Busy);
        }
        match latest {
            Some(est) if self.estimate_valid(est) => None,
            _ => Some(RejectReason::NotReferenced),
        }
    }

    fn set_mode(&mut self, mode: ControlMode, latest: Option<&Estimate>) -> ControllerResponse {
        // Transparent is the law a yielding controller drives anyway: it may be chosen then.
        let refusal = self
            .motion_refusal(latest)
            .filter(|r| !(*r == RejectReason::Busy && mode == ControlMode::Transparent));
        if let Some(reason) = refusal {
            return self.answer(reason);
        }
        let Some(est) = latest else {
            return self.answer(RejectReason::NotReferenced);
        };
        if mode == ControlMode::Transparent {
            self.mode = mode;
            self.reference = None;
            self.last_ref = None;
            return self.answer(RejectReason::None);
        }
        let (t0, start) = self.start_state(mode, est);
        if let Some(j) = self.outside_soft_rom(&start.q) {
            return self.response(RejectReason::OutOfRange, j as u32, 0.0);
        }
        self.ref_min = self.p.soft_min;
        self.ref_max = self.p.soft_max;
        self.reference = Some(Reference::Ramp(StopRamp::new(
            t0,
            &start.q,
            &start.qd,
            &self.p.stop_decel,
            self.dof,
        )));
        self.mode = mode;
        self.answer(RejectReason::None)
    }

    fn move_to(
        &mut self,
        req: &ControllerRequest,
        latest: Option<&Estimate>,
    ) -> ControllerResponse {
        let n = self.dof;
        let mode = match ControlMode::try_from(req.mode) {
            Ok(m @ (ControlMode::Trajectory | ControlMode::Impedance)) => m,
            _ => return self.answer(RejectReason::InvalidRequest),
        };
        let d = req.duration_s;
        let duration_ok = d == 0.0 || (d >= self.min_duration_s && d <= self.max_duration_s);
        if req.n_joints as usize != n
            || !ipc_types::all_finite(&req.target, n)
            || !d.is_finite()
            || !duration_ok
        {
            return self.answer(RejectReason::InvalidRequest);
        }
        if let Some(j) = self.outside_soft_rom(&req.target) {
            return self.response(RejectReason::OutOfRange, j as u32, 0.0);
        }
        if let Some(reason) = self.motion_refusal(latest) {
            return self.answer(reason);
        }
        let Some(est) = latest else {
            return self.answer(RejectReason::NotReferenced);
        };
        let (t0, start) = self.start_state(mode, est);
        // A move may start outside the soft range (but within the robot's range of motion):
        // the minimum-jerk path to a target inside is monotonic, so it only ever brings the
        // joint back in.
        if let Some(j) = (0..n).find(|&j| {
            !(start.q[j] >= self.p.rom_min[j] - ROM_ENTRY_TOLERANCE_RAD
                && start.q[j] <= self.p.rom_max[j] + ROM_ENTRY_TOLERANCE_RAD)
        }) {
            return self.response(RejectReason::OutOfRange, j as u32, 0.0);
        }
        let mut target = [0.0; MAX_JOINTS];
        target[..n].copy_from_slice(&req.target[..n]);
        let traj = if d == 0.0 {
            match self.auto_duration_move(t0, &start, &target) {
                Some(traj) => traj,
                None => return self.answer(RejectReason::InvalidRequest),
            }
        } else {
            let traj = Quintic::new(t0, &start, &target, d, n);
            if let Some(j) = (0..n).find(|&j| traj.peak_speed(j) > self.p.therapy_speed[j]) {
                return self.response(RejectReason::OutOfRange, j as u32, 0.0);
            }
            traj
        };
        for j in 0..n {
            self.ref_min[j] = self.p.soft_min[j].min(start.q[j]);
            self.ref_max[j] = self.p.soft_max[j].max(start.q[j]);
        }
        self.reference = Some(Reference::Move(traj));
        self.mode = mode;
        self.cat1_stop = false;
        self.response(RejectReason::None, NO_JOINT, traj.duration_s())
    }

    /// The shortest move (>= the minimum duration) whose peak speed stays within the configured
    /// fraction of every joint's therapy speed; None if that needs more than the maximum.
    fn auto_duration_move(
        &self,
        t0: u64,
        start: &RefState,
        target: &JointArray,
    ) -> Option<Quintic> {
        let n = self.dof;
        let limit = |j: usize| self.speed_fraction * self.p.therapy_speed[j];
        // From rest the peak speed is 1.875 h / T: solve for T per joint.
        let mut duration = (0..n)
            .map(|j| min_jerk_peak_speed(target[j] - start.q[j], 1.0) / limit(j))
            .fold(self.min_duration_s, f64::max);
        // A moving start can raise the peak; stretch until it fits.
        for _ in 0..40 {
            if !(duration.is_finite() && duration <= self.max_duration_s) {
                return None;
            }
            let traj = Quintic::new(t0, start, target, duration, n);
            if (0..n).all(|j| traj.peak_speed(j) <= limit(j) * (1.0 + 1e-9)) {
                return Some(traj);
            }
            duration *= 1.15;
        }
        None
    }

    fn stop(&mut self, latest: Option<&Estimate>) -> ControllerResponse {
        let new_mode = match self.mode {
            ControlMode::Passive => return self.answer(RejectReason::None),
            ControlMode::Impedance => ControlMode::Impedance,
            _ => ControlMode::Hold,
        };
        let start = match (latest, self.reference) {
            (Some(est), _) if self.estimate_valid(est) => Some(self.start_state(new_mode, est)),
            // Without a usable estimate, continue from the reference where there is one.
            (_, Some(_)) => self.last_t_ns.zip(self.last_ref),
            _ => None,
        };
        match start {
            Some((t0, s)) => {
                self.reference = Some(Reference::Ramp(StopRamp::new(
                    t0,
                    &s.q,
                    &s.qd,
                    &self.p.stop_decel,
                    self.dof,
                )));
                self.mode = new_mode;
            }
            // Nothing to hold against: do not drive at all.
            None => self.go_passive(),
        }
        self.answer(RejectReason::None)
    }

    /// Where a new reference for `new_mode` starts, and at what time: the present reference
    /// where the gains stay the same (so that it continues without a jump), else the measured
    /// state (so that switching to other gains does not turn an old tracking error into a
    /// torque step).
    fn start_state(&mut self, new_mode: ControlMode, est: &Estimate) -> (u64, RefState) {
        let same_gains = match self.mode {
            ControlMode::Hold | ControlMode::Trajectory => {
                matches!(new_mode, ControlMode::Hold | ControlMode::Trajectory)
            }
            ControlMode::Impedance => new_mode == ControlMode::Impedance,
            ControlMode::Passive | ControlMode::Transparent => false,
        };
        if same_gains
            && self.reference.is_some()
            && let Some(pair) = self.last_t_ns.zip(self.last_ref)
        {
            return pair;
        }
        self.slow_error = [0.0; MAX_JOINTS];
        let mut s = RefState::default();
        s.q[..self.dof].copy_from_slice(&est.q[..self.dof]);
        s.qd[..self.dof].copy_from_slice(&est.qd[..self.dof]);
        (est.header.t_ns, s)
    }

    /// The arm at rest in the robot's supported rest posture: every joint within its rest
    /// tolerance and slower than the tolerance per second (a still arm, not one passing by).
    fn at_rest_posture(&self, latest: Option<&Estimate>) -> bool {
        let Some(est) = latest.filter(|e| self.estimate_valid(e)) else {
            return false;
        };
        self.robot
            .joints
            .iter()
            .take(self.dof)
            .enumerate()
            .all(|(j, joint)| joint.limits.at_rest(est.q[j], est.qd[j]))
    }

    fn outside_soft_rom(&self, q: &JointArray) -> Option<usize> {
        (0..self.dof).find(|&j| !(q[j] >= self.p.soft_min[j] && q[j] <= self.p.soft_max[j]))
    }

    /// Sets `motion_allowed`, `status_stopping` and `status_lowering` from `safety` judged at
    /// the time `t` of the last estimate stepped; returns the status if it is fresh and its
    /// state if it allows motion.
    fn judge_status<'s>(
        &mut self,
        t: u64,
        safety: Option<&'s SafetyStatus>,
    ) -> (Option<&'s SafetyStatus>, Option<SafetyState>) {
        // Fresh in both directions: a status stamped far ahead of the estimate (a time base that
        // went back) is as unusable as an old one.
        let status = safety.filter(|s| {
            t.saturating_sub(s.header.t_ns) <= self.status_max_age_ns
                && s.header.t_ns.saturating_sub(t) <= self.status_max_age_ns
        });
        let allowed = status.is_some_and(SafetyStatus::allows_motion);
        let state = status
            .and_then(SafetyStatus::safety_state)
            .filter(|_| allowed);
        self.status_stopping = matches!(state, Some(SafetyState::Stopping | SafetyState::Holding));
        self.status_lowering = state == Some(SafetyState::Lowering);
        self.motion_allowed = allowed && self.stepped_estimate_ok;
        (status, state)
    }

    /// A status that arrived after the last step: the supervisor steps on the command that step
    /// sent, so its verdict for a cycle (an enable accepted, a stop begun) is published after
    /// the controller's step of that cycle. Requests served before the next step are judged
    /// against it: an operator who saw "enabled" and asks for a move is not refused as "not
    /// enabled", and a stop the supervisor has begun refuses motion at once. The next step
    /// judges its own status as always; nothing else changes.
    pub fn observe_status(&mut self, safety: &SafetyStatus) {
        if let Some(t) = self.last_t_ns {
            self.judge_status(t, Some(safety));
        }
    }

    /// The estimate can be controlled on: referenced, right joint count, finite q and qd.
    fn estimate_valid(&self, est: &Estimate) -> bool {
        est.referenced == 1
            && est.n_joints as usize == self.dof
            && ipc_types::all_finite(&est.q, self.dof)
            && ipc_types::all_finite(&est.qd, self.dof)
    }

    /// One estimate in, one command out (header: own seq, `source_seq = est.header.seq`,
    /// `t_ns = est.header.t_ns`, instance). `safety` is the latest status seen (None = none
    /// yet); it counts only if at most `status_max_age_cycles` older than the estimate.
    ///
    /// An estimate that does not move its stream forward (see the module documentation) is
    /// dropped: the previous command is returned unchanged and nothing else changes.
    pub fn step(&mut self, est: &Estimate, safety: Option<&SafetyStatus>) -> Command {
        if let (Some(last), Some(previous)) = (self.last_input, self.last_command)
            && last.instance == est.header.instance
        {
            let replayed = est.header.seq <= last.seq;
            let stale = est.header.t_ns < last.t_ns;
            if replayed || (stale && self.stale_in_row + 1 < STALE_REBASE) {
                if !replayed {
                    self.stale_in_row += 1;
                }
                return previous;
            }
        }
        self.stale_in_row = 0;
        self.last_input = Some(est.header);
        let cmd = self.step_accepted(est, safety);
        self.last_command = Some(cmd);
        cmd
    }

    /// [`Self::step`] for an estimate that moves the stream forward.
    fn step_accepted(&mut self, est: &Estimate, safety: Option<&SafetyStatus>) -> Command {
        let t = est.header.t_ns;
        // Interval since the last estimate, for the static-stiffness low-pass; only used while
        // in sequence (at most `max_estimate_gap_cycles` periods).
        let dt_s = self
            .last_t_ns
            .map_or(0.0, |last| t.saturating_sub(last) as f64 * 1e-9);
        let in_sequence = match self.last_t_ns {
            None => true,
            Some(last) => t >= last && t - last <= self.max_gap_ns,
        };
        self.last_t_ns = Some(t);
        self.stepped_estimate_ok = in_sequence && self.estimate_valid(est);
        let (status, state) = self.judge_status(t, safety);
        let previous_state = self.last_state;
        self.last_state = state;
        let soft_limit = status.is_some_and(|s| s.alarms & alarm_bits::SOFT_LIMIT != 0);
        // The hold of a category 1 fault stop: compliant (see `compliant_gains`).
        let fault_hold = state == Some(SafetyState::Holding)
            && status.is_some_and(|s| s.alarms & alarm_bits::FAULT_STOP != 0);

        let mut cmd = self.passive_command(est);
        if !self.motion_allowed {
            self.go_passive();
            return self.finish(cmd);
        }
        if previous_state.is_none() && state == Some(SafetyState::Enabled) {
            self.hold_on_enable(est);
        }
        if self.status_lowering {
            if !self.lowering {
                self.begin_lowering(est);
            }
            self.yielding = false;
        } else if self.status_stopping {
            // From passive too: a pause holds the posture wherever the arm is. A lowering that
            // the supervisor paused (dead-man released) stops where it is, too.
            if !self.cat1_stop || self.lowering {
                self.lowering = false;
                self.begin_cat1_stop(est);
            }
            // The stop takes precedence over yielding; it starts from the measured state.
            self.yielding = false;
        } else if self.cat1_stop && previous_state == Some(SafetyState::Holding) {
            // Resumed from a hold (Holding -> Enabled, relay closed throughout: every path
            // through Ready passes Lowering first): keep holding the posture; the operator
            // chooses what comes next.
            self.cat1_stop = false;
        } else if self.cat1_stop {
            // Enabled right after a stop without a hold seen in between: this controller missed
            // statuses (a hold resumed, or Ready with the relay open) and the arm may have moved
            // since. Never resume the old reference, and never go passive with power on (a
            // raised arm would fall): hold where the arm is now, decelerating from its measured
            // speed; the operator chooses what comes next.
            self.reference = None;
            self.mode = ControlMode::Passive;
            self.begin_cat1_stop(est);
            self.cat1_stop = false;
            self.lowering = false;
        }

        if !self.status_stopping && !self.status_lowering {
            if soft_limit {
                self.yielding = true;
            } else if self.yielding {
                self.end_yield(est);
            }
        }
        if self.yielding {
            cmd.flags |= command_flag_bits::YIELDING;
        }
        let tau = match self.mode {
            ControlMode::Passive => {
                self.last_ref = None;
                self.slow_error = [0.0; MAX_JOINTS];
                return self.finish(cmd);
            }
            _ if self.yielding => {
                self.last_ref = None;
                self.slow_error = [0.0; MAX_JOINTS];
                self.transparent_torque(est, &mut cmd)
            }
            ControlMode::Transparent => {
                self.last_ref = None;
                self.slow_error = [0.0; MAX_JOINTS];
                self.transparent_torque(est, &mut cmd)
            }
            ControlMode::Hold | ControlMode::Trajectory | ControlMode::Impedance => {
                let Some(reference) = self.reference else {
                    // A mode with a reference but none set cannot happen; be safe if it does.
                    self.go_passive();
                    return self.finish(cmd);
                };
                let mut r = reference.eval(t);
                if let Reference::Move(m) = reference
                    && m.active(t)
                {
                    cmd.flags |= command_flag_bits::TRAJECTORY_ACTIVE;
                }
                if self.clamp_to_soft_rom(&mut r) {
                    cmd.flags |= command_flag_bits::AT_SOFT_LIMIT;
                }
                self.last_ref = Some(r);
                cmd.q_ref = r.q;
                cmd.qd_ref = r.qd;
                let (kp, kd) = if self.mode == ControlMode::Impedance {
                    (self.p.impedance_k, self.p.impedance_d)
                } else {
                    (self.p.kp, self.p.kd)
                };
                let compliant = fault_hold
                    && self.cat1_stop
                    && !self.lowering
                    && self.mode == ControlMode::Hold;
                let (kp, kd, static_scale) = if compliant {
                    cmd.flags |= command_flag_bits::COMPLIANT_HOLD;
                    self.compliant_gains(&kp, &kd)
                } else {
                    (kp, kd, 1.0)
                };
                let mut tau = self.tracking_torque(est, &r, &kp, &kd);
                if self.mode == ControlMode::Impedance {
                    // Impedance is compliant by design: its stiffness is the configured one at
                    // every frequency.
                    self.slow_error = [0.0; MAX_JOINTS];
                } else {
                    self.add_static_stiffness(est, &r, dt_s, static_scale, &mut tau);
                }
                if self.mode == ControlMode::Impedance {
                    // The soft impedance spring alone would let a patient push far beyond the
                    // soft limit: the wall holds there, as in transparent mode.
                    let (q, qd) = self.measured(est);
                    for j in 0..self.dof {
                        let (lo, hi) = (self.ref_min[j], self.ref_max[j]);
                        if let Some(wall) = self.wall_torque(j, q[j], qd[j], lo, hi) {
                            tau[j] += wall;
                            cmd.flags |= command_flag_bits::AT_SOFT_LIMIT;
                        }
                    }
                }
                tau
            }
        };
        if self.cat1_stop {
            cmd.flags |= command_flag_bits::STOPPING;
        }
        cmd.mode = self.mode.as_u32();
        if !ipc_types::all_finite(&tau, self.dof) {
            self.go_passive();
            let cmd = self.passive_command(est);
            return self.finish(cmd);
        }
        self.apply_torque(&tau, &mut cmd);
        self.finish(cmd)
    }

    /// The interaction force went away: the arm is held where it is now (decelerated to rest
    /// from the measured state); a trajectory becomes a hold, impedance keeps its gains,
    /// transparent stays transparent. The old reference is gone.
    fn end_yield(&mut self, est: &Estimate) {
        self.yielding = false;
        self.slow_error = [0.0; MAX_JOINTS];
        let new_mode = match self.mode {
            ControlMode::Passive | ControlMode::Transparent => return,
            ControlMode::Impedance => ControlMode::Impedance,
            ControlMode::Hold | ControlMode::Trajectory => ControlMode::Hold,
        };
        let (q, qd) = self.measured(est);
        for j in 0..self.dof {
            self.ref_min[j] = self.p.soft_min[j].min(q[j]);
            self.ref_max[j] = self.p.soft_max[j].max(q[j]);
        }
        self.reference = Some(Reference::Ramp(StopRamp::new(
            est.header.t_ns,
            &q,
            &qd,
            &self.p.stop_decel,
            self.dof,
        )));
        self.last_ref = None;
        self.mode = new_mode;
    }

    /// Power has just come on (Enabled from a state without motion: Ready, or a status this
    /// controller missed): the arm is held where it is measured, with zero speed reference,
    /// never passive (a raised arm would fall). A mode the operator chose already (a request
    /// answered between the supervisor's enable and this step) is kept; else the operator
    /// chooses what comes next while the arm is held.
    fn hold_on_enable(&mut self, est: &Estimate) {
        if self.mode != ControlMode::Passive {
            return;
        }
        let (q, _) = self.measured(est);
        for j in 0..self.dof {
            self.ref_min[j] = self.p.soft_min[j].min(q[j]);
            self.ref_max[j] = self.p.soft_max[j].max(q[j]);
        }
        self.slow_error = [0.0; MAX_JOINTS];
        self.reference = Some(Reference::Ramp(StopRamp::new(
            est.header.t_ns,
            &q,
            &[0.0; MAX_JOINTS],
            &self.p.stop_decel,
            self.dof,
        )));
        self.last_ref = None;
        self.mode = ControlMode::Hold;
    }

    /// Starts the category 1 stop: the present reference (or, in transparent mode or while
    /// yielding, the measured state) decelerates at the stop rate and then holds, with the hold
    /// gains.
    fn begin_cat1_stop(&mut self, est: &Estimate) {
        let t = est.header.t_ns;
        let start = match (self.mode, self.reference) {
            (ControlMode::Hold | ControlMode::Trajectory, Some(r)) if !self.yielding => r.eval(t),
            _ => {
                self.slow_error = [0.0; MAX_JOINTS];
                let mut s = RefState::default();
                s.q[..self.dof].copy_from_slice(&est.q[..self.dof]);
                s.qd[..self.dof].copy_from_slice(&est.qd[..self.dof]);
                s
            }
        };
        for j in 0..self.dof {
            self.ref_min[j] = self.ref_min[j].min(start.q[j]);
            self.ref_max[j] = self.ref_max[j].max(start.q[j]);
        }
        self.reference = Some(Reference::Ramp(StopRamp::new(
            t,
            &start.q,
            &start.qd,
            &self.p.stop_decel,
            self.dof,
        )));
        self.mode = ControlMode::Hold;
        self.cat1_stop = true;
    }

    /// Starts the lowering to the robot's rest posture (the supervisor says Lowering): a
    /// minimum-jerk move from the present reference (or the measured state) whose peak speed
    /// stays within `trajectory_speed_fraction` of every joint's therapy speed; the reference
    /// bounds widen to include the rest posture (which may lie below the soft range, next to an
    /// end stop, where the unpowered arm is supported).
    fn begin_lowering(&mut self, est: &Estimate) {
        let t = est.header.t_ns;
        let start = match (self.mode, self.reference, self.last_ref) {
            (ControlMode::Hold | ControlMode::Trajectory, Some(r), _) if !self.yielding => {
                r.eval(t)
            }
            _ => {
                let mut s = RefState::default();
                s.q[..self.dof].copy_from_slice(&est.q[..self.dof]);
                s.qd[..self.dof].copy_from_slice(&est.qd[..self.dof]);
                s
            }
        };
        let mut target = [0.0; MAX_JOINTS];
        for j in 0..self.dof {
            target[j] = self.robot.joints[j].limits.rest;
            self.ref_min[j] = self.p.soft_min[j].min(start.q[j]).min(target[j]);
            self.ref_max[j] = self.p.soft_max[j].max(start.q[j]).max(target[j]);
        }
        // Lowering is never refused for its length: the maximum duration bounds operator
        // moves, not the end of a session.
        let saved = self.max_duration_s;
        self.max_duration_s = f64::MAX;
        let traj = self.auto_duration_move(t, &start, &target);
        self.max_duration_s = saved;
        match traj {
            Some(traj) => {
                self.reference = Some(Reference::Move(traj));
                self.mode = ControlMode::Trajectory;
            }
            // Cannot plan (a non-finite state): hold where the arm is; the supervisor's
            // lowering deadline makes that a fault.
            None => self.begin_cat1_stop(est),
        }
        self.lowering = true;
        self.cat1_stop = true;
        self.yielding = false;
    }

    /// Clamps the reference into the soft ROM (at rest where clamped); true if any joint was.
    /// A move that started outside the soft ROM is clamped to the range from its start.
    fn clamp_to_soft_rom(&self, r: &mut RefState) -> bool {
        let mut clamped = false;
        for j in 0..self.dof {
            let (lo, hi) = (self.ref_min[j], self.ref_max[j]);
            if r.q[j] < lo || r.q[j] > hi {
                r.q[j] = r.q[j].clamp(lo, hi);
                r.qd[j] = 0.0;
                r.qdd[j] = 0.0;
                clamped = true;
            }
        }
        clamped
    }

    fn measured(&self, est: &Estimate) -> (JointArray, JointArray) {
        let mut q = [0.0; MAX_JOINTS];
        let mut qd = [0.0; MAX_JOINTS];
        q[..self.dof].copy_from_slice(&est.q[..self.dof]);
        qd[..self.dof].copy_from_slice(&est.qd[..self.dof]);
        (q, qd)
    }

    /// PD (or impedance) around the reference plus the model's feedforward:
    /// kp (q_r - q) + kd (qd_r - qd) + M(q) qdd_r + C(q, qd_r) qd_r + G(q) - spring(q)
    /// + friction(qd_r) (the configured fraction of it).
    fn tracking_torque(
        &self,
        est: &Estimate,
        r: &RefState,
        kp: &JointArray,
        kd: &JointArray,
    ) -> JointArray {
        let (q, qd) = self.measured(est);
        let model = self.robot.inverse_dynamics(&q, &r.qd, &r.qdd);
        let spring = self.robot.spring_torque(&q);
        let friction = self.robot.friction_torque(&r.qd, self.friction_smoothing);
        let mut tau = [0.0; MAX_JOINTS];
        for j in 0..self.dof {
            tau[j] = kp[j] * (r.q[j] - q[j]) + kd[j] * (r.qd[j] - qd[j]) + model[j] - spring[j]
                + self.friction_fraction * friction[j];
        }
        tau
    }

    /// The stiffness against slow loads (hold and trajectory tracking): `kp_slow` times the
    /// position error low-passed at the static-stiffness corner. Together with kp the hold is
    /// as stiff as `kp_static` for loads that change slower than the corner (gravity of a
    /// patient heavier than modelled, friction), while the loop's crossover, and with it the
    /// velocity gain that turns encoder quantisation into current, stays that of kp. Bounded:
    /// never more than (kp_static - kp) x the largest recent error, no integrator to wind up.
    /// `scale`: the fraction of the static stiffness applied (1 but in the compliant hold).
    fn add_static_stiffness(
        &mut self,
        est: &Estimate,
        r: &RefState,
        dt_s: f64,
        scale: f64,
        tau: &mut JointArray,
    ) {
        let alpha = 1.0 - (-self.p.slow_corner_rad_s * dt_s).exp();
        for j in 0..self.dof {
            let error = r.q[j] - est.q[j];
            self.slow_error[j] += alpha * (error - self.slow_error[j]);
            tau[j] += scale * self.p.kp_slow[j] * self.slow_error[j];
        }
    }

    /// The gains of the compliant hold of a category 1 fault stop (the supervisor's status
    /// carries `alarm_bits::FAULT_STOP` in Holding): stiffness (kp and the static stiffness)
    /// times `fault_hold_stiffness_fraction`, damping times its square root (the damping ratio
    /// stays the hold's), the model's gravity compensation in full. A spasm meets a fraction of
    /// the hold's resistance, and the arm stays supported. Returns kp, kd and the static
    /// stiffness's factor.
    fn compliant_gains(&self, kp: &JointArray, kd: &JointArray) -> (JointArray, JointArray, f64) {
        let f = self.p.fault_hold_fraction;
        let (mut kp_c, mut kd_c) = (*kp, *kd);
        for j in 0..self.dof {
            kp_c[j] *= f;
            kd_c[j] *= f.sqrt();
        }
        (kp_c, kd_c, f)
    }

    /// Gravity and friction compensation with a little damping (the yield damping while
    /// yielding), and a spring-damper wall beyond the soft ROM:
    /// G(q) - spring(q) + friction(qd) (fraction) - b qd + wall.
    fn transparent_torque(&self, est: &Estimate, cmd: &mut Command) -> JointArray {
        let (q, qd) = self.measured(est);
        let gravity = self.robot.gravity_torque(&q);
        let spring = self.robot.spring_torque(&q);
        let friction = self.robot.friction_torque(&qd, self.friction_smoothing);
        let mut tau = [0.0; MAX_JOINTS];
        for j in 0..self.dof {
            let b = if self.yielding {
                self.p.yield_d[j]
            } else {
                self.p.transparent_d[j]
            };
            tau[j] = gravity[j] - spring[j] + self.friction_fraction * friction[j] - b * qd[j];
            // The soft ROM, widened to where a move that started outside it began (a yield
            // during such a move must not throw the arm back to the soft limit).
            let (lo, hi) = if self.mode == ControlMode::Transparent {
                (self.p.soft_min[j], self.p.soft_max[j])
            } else {
                (self.ref_min[j], self.ref_max[j])
            };
            if let Some(wall) = self.wall_torque(j, q[j], qd[j], lo, hi) {
                tau[j] += wall;
                cmd.q_ref[j] = q[j].clamp(lo, hi);
                cmd.qd_ref[j] = 0.0;
                cmd.flags |= command_flag_bits::AT_SOFT_LIMIT;
            }
        }
        tau
    }

    /// The virtual wall's torque on joint `j` at position `q`, speed `qd` with the free range
    /// `lo..hi`: None inside it. Damps only motion further into the wall, so that the wall does
    /// not hold the arm back when the patient moves out of it.
    fn wall_torque(&self, j: usize, q: f64, qd: f64, lo: f64, hi: f64) -> Option<f64> {
        if q < lo {
            Some(self.p.wall_k[j] * (lo - q) - self.p.wall_d[j] * qd.min(0.0))
        } else if q > hi {
            Some(self.p.wall_k[j] * (hi - q) - self.p.wall_d[j] * qd.max(0.0))
        } else {
            None
        }
    }

    /// Clamps the torque to the torque limit, converts it to current clamped to the current
    /// limit, and reports the torque that current corresponds to.
    fn apply_torque(&self, tau: &JointArray, cmd: &mut Command) {
        for j in 0..self.dof {
            let max_tau = self.p.max_torque[j];
            let tau_j = tau[j].clamp(-max_tau, max_tau);
            let tpa = self.p.torque_per_amp[j];
            let limit = self.p.current_limit[j];
            let current = if tpa > 0.0 {
                (tau_j / tpa).clamp(-limit, limit)
            } else {
                0.0
            };
            if current.is_finite() {
                cmd.current_a[j] = current;
                cmd.torque_nm[j] = current * tpa;
            }
        }
    }

    /// Zero current; the reference shows the measured state (zero where not finite).
    fn passive_command(&self, est: &Estimate) -> Command {
        let mut cmd = Command::zeroed();
        cmd.header.source_seq = est.header.seq;
        cmd.header.t_ns = est.header.t_ns;
        cmd.n_joints = self.dof as u32;
        cmd.mode = self.mode.as_u32();
        for j in 0..self.dof {
            cmd.q_ref[j] = if est.q[j].is_finite() { est.q[j] } else { 0.0 };
            cmd.qd_ref[j] = if est.qd[j].is_finite() {
                est.qd[j]
            } else {
                0.0
            };
        }
        cmd
    }

    /// Stamps the header (own seq and instance; source_seq and t_ns are the estimate's, set by
    /// [`Self::passive_command`]) and the mode.
    fn finish(&mut self, mut cmd: Command) -> Command {
        cmd.header = Header {
            seq: self.seq,
            source_seq: cmd.header.source_seq,
            t_ns: cmd.header.t_ns,
            instance: self.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        cmd.mode = self.mode.as_u32();
        self.seq = self.seq.wrapping_add(1);
        cmd
    }
}

#[cfg(test)]
mod tests;
