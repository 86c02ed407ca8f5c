//! The supervisor service's pure core: liveness and freshness of every stream, its own coarse
//! checks on io's raw data, the estimator's verdict as a second channel, e-stop and dead-man,
//! the safety state machine, the relay command and the watchdog pulses (ARCHITECTURE.md, safety state and latching).
//!
//! # States
//!
//! - **Off**: relay open, waiting until raw, estimate and command are fresh, the estimator is
//!   referenced and the supervisor's own coarse encoder reference is done.
//! - **Ready**: all of that, no fault, relay open, and nothing else that would refuse an
//!   enable (no check failing, the arm still for `settle_ms` below `rest_speed`, ...): only the
//!   dead-man's press is missing. Otherwise Off, with `SafetyStatus::enable_blocked` saying
//!   why. An enable request with a fresh press of the dead-man (released, then held, seen since
//!   the start, the last enable and the last fault) closes the relay.
//! - **Enabled**: relay closed while the dead-man is held.
//! - **Stopping**: controlled stop after a dead-man release, a disable or rest request or a
//!   soft overspeed: the relay stays closed while the controller decelerates; when every joint
//!   is below the stop speed (or after the longest stop time) the stop ends in Holding (a pause)
//!   or Lowering (the end of a session); a speed not falling within 50 ms is a category 0 fault
//!   ([`FaultCode::StopTooSlow`]).
//! - **Holding**: stop category 2: the posture is held with power on; a joint drifting more than
//!   `standstill_max_drift_rad` from where it came to rest, or faster than
//!   `standstill_max_speed`, is [`FaultCode::StandstillLost`]. An enable with a fresh press
//!   resumes Enabled (relay closed throughout); disable or rest with the dead-man held lowers
//!   the arm (released: refused, `deadman_not_held`). A hold longer than `max_hold_s` raises
//!   `alarm_bits::HOLD_TIMEOUT` and goes on holding: nothing moves without the dead-man.
//! - **Lowering**: the controller moves the arm to the robot file's rest posture; the relay
//!   opens (Ready) once every joint is within its rest tolerance and at rest; not there within
//!   `max_lowering_s` is [`FaultCode::LoweringFailed`]. Opening the relay with the arm raised
//!   would drop it: no pause and no session end does that. The dead-man not held (its level)
//!   stops the lowering under control and holds.
//! - **Fault**: latched, relay open. Leaving it needs every check passing, an operator reset
//!   (-> Ready, or Off while an enable would be refused), and then a new enable request with a
//!   fresh press. Reset and enable are refused (`joint_moving`, naming the joint and its speed)
//!   while a joint is faster than `rest_speed` or has not been still for `settle_ms`.
//!
//! # Which checks latch when
//!
//! Every check is evaluated in every cycle and state, and reported in
//! `SafetyStatus::failing_checks`. While the relay is closed (Enabled, Stopping) every failing
//! check latches a fault at once and the relay opens in that cycle's output (category 0).
//! While the relay is open (Off, Ready), checks that describe the robot's motion or the
//! services' timing — stale streams (services may just be starting), deadline misses, range of
//! motion and overspeed, the robot's and the patient's (the unpowered arm may be moved by hand
//! or rest outside the patient's range) — do not latch: they keep the
//! state Off (stale streams) or make an enable request fail. Checks that show broken equipment
//! — e-stop, invalid or out-of-order samples, sensor faults (encoder jump, encoder/pot mismatch,
//! potentiometer at a rail), currents, amplifier fault, relay feedback, the estimator's verdict
//! — latch in every state, so that a broken sensor is never found only after enabling.
//!
//! A restarted service (new header instance) never re-enables anything: nothing but an enable
//! request closes the relay, and a restart while the relay is closed is a fault
//! ([`FaultCode::ServiceRestarted`]).
//!
//! # Restart of the supervisor itself
//!
//! The process persists its state and latched fault ([`PersistedState`]) before it publishes
//! an output with a new state, and hands what it finds at start to [`Supervisor::new`]
//! ([`RestoredState`]): a persisted Enabled or Stopping (it ended with the relay closed: killed
//! or stopped while power was on) starts in Fault with
//! [`FaultCode::SupervisorRestarted`]; a state file it cannot trust (missing although a
//! supervisor already ran in this boot, unreadable, a symlink, malformed, inconsistent with the
//! boot marker: `persist.rs`) in Fault [`FaultCode::StateFileInvalid`]; a
//! persisted fault starts in that fault (also after a reboot); Off, Ready or no state on the
//! first start after boot start Off. The hardware watchdog latches a trip that happened with the relay
//! commanded closed, and every fault this supervisor latches (the fault-latch line
//! `SafetyOutputs::fault_latch` is high in Fault) (`input_bits::WATCHDOG_LATCHED`); that bit, outside Fault and not caused by
//! this supervisor's own reset, latches [`FaultCode::WatchdogTripped`], so a lost or stale
//! state file still cannot skip the operator. An accepted reset raises the watchdog's reset line
//! (`SafetyOutputs::watchdog_reset`) for [`WATCHDOG_RESET_PULSE_CYCLES`]; the latch must read
//! clear within [`WATCHDOG_RESET_GRACE_CYCLES`], and enable is refused until it does.
//!
//! Over-force at a cuff and the collision check (the estimated external torque) latch only
//! with the relay closed, like overspeed; a stuck sensor is broken equipment and latches in
//! every state.
//!
//! # Soft limits and alarms
//!
//! `SafetyStatus::alarms` carries what does not stop the robot by itself:
//! - `SOFT_LIMIT`: a cuff force or torque over its soft limit, or the estimated external joint
//!   torque over its soft limit (rows 17, 28) — the controller yields while it is set; it is
//!   released with hysteresis (below a fraction of the soft limit for a hold time). Also set
//!   while a joint is over its soft speed limit and during the category 1 stop that causes.
//! - `RECORDER`: the recorder's heartbeat is missing, older than the maximum lag, not
//!   recording, or reports a write error (row 24). Never a stop; with the recording policy on
//!   (`supervisor.require_recorder`) an enable request is refused meanwhile.
//!
//! # Invariants (property-tested)
//!
//! Relay closed implies that no check failed in that cycle, no fault is latched, and either
//! Enabled with the dead-man held, or Stopping, Holding or Lowering (the dead-man may be
//! released then: that is how a pause begins). After a fault the relay closes
//! only after an accepted reset and then an accepted enable with the dead-man held. No output
//! carries NaN or infinity.

mod category;
mod checks;
mod collision;
pub mod cycle;
mod facts;
mod motion;
mod persist;
pub mod process;
mod state;
mod stream;

pub use facts::{ConfigHash, RequestRoute, ShellFact, WatchedTopic};
pub use persist::{PersistedState, RestoredState, StateFileContent, StateFileProblem};

use category::{Attribution, JointInteraction, StopCategory, attribute, stop_category};
use checks::{FailSet, Failure, FtRange, JointParams, RawLimits, RawMonitor};
use exo_config::SupervisorConfig;
use exo_config::controller::SoftRom;
use facts::ShellKnowledge;
use ipc_types::events::OperatorEvent;
use ipc_types::requests::{OperatorRequest, OperatorResponse, operator_kind};
use ipc_types::{
    Command, Estimate, FaultCode, Header, MAX_JOINTS, NO_JOINT, RawSensors, RecorderStatus,
    RejectReason, SERVICE_COUNT, SafetyOutputs, SafetyState, SafetyStatus, ServiceId, alarm_bits,
    input_bits, recorder_flag_bits,
};
use motion::{DeadmanPress, RestWatch};
use robot_model::{Patient, Robot};
use state::{AfterStop, FaultStep, FaultStop, Hold, Latched, Lowering, Phase, Stop};
use stream::{Observation, StreamTracker};

/// What the supervisor has in one cycle: the latest sample of each stream it received.
#[derive(Debug, Clone, Copy, Default)]
pub struct SupervisorInputs<'a> {
    /// Latest raw sample received (None: never).
    pub raw: Option<&'a RawSensors>,
    /// Latest estimate received (None: never).
    pub estimate: Option<&'a Estimate>,
    /// Latest command received (None: never).
    pub command: Option<&'a Command>,
    /// Latest recorder heartbeat received (None: never; no recorder attached). Only the
    /// recording policy reads it (alarm, enable refusal): it never stops an enabled robot.
    pub recorder: Option<&'a RecorderStatus>,
}

/// A change of safety state made by [`Supervisor::step`], for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub from: SafetyState,
    pub to: SafetyState,
    /// The fault latched by this transition ([`FaultCode::None`] unless `to` is Fault).
    pub fault: FaultCode,
    /// Joint the fault concerns, or [`NO_JOINT`].
    pub fault_joint: u32,
    /// The value that tripped the fault (unit depends on the fault; see [`Supervisor::step`]).
    pub fault_value: f64,
    /// Why, in words.
    pub text: &'static str,
}

impl Transition {
    /// The audit record of this transition, made by the step at plant time `t_ns` whose status
    /// has `status_seq`.
    pub fn event(&self, t_ns: u64, status_seq: u64) -> OperatorEvent {
        OperatorEvent::transition(
            self.from,
            self.to,
            self.fault,
            self.fault_joint,
            self.fault_value,
            self.text,
            t_ns,
            status_seq,
        )
    }
}

impl core::fmt::Display for Transition {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} -> {}: {}", self.from, self.to, self.text)?;
        if self.fault != FaultCode::None {
            write!(f, " (fault {}", self.fault)?;
            if self.fault_joint != NO_JOINT {
                write!(f, ", joint {}", self.fault_joint)?;
            }
            write!(f, ", value {})", self.fault_value)?;
        }
        Ok(())
    }
}

/// Everything one step produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorOutputs {
    /// The safety status to publish (io gates on it).
    pub status: SafetyStatus,
    /// Relay command and watchdog line level to publish.
    pub outputs: SafetyOutputs,
    /// State change this cycle (for the log: from, to, fault, text).
    pub transition: Option<Transition>,
}

/// Cycles for which the watchdog reset line is high after an accepted operator reset (the plant
/// acts on its rising edge; a few cycles so that one lost output does not lose the reset).
pub const WATCHDOG_RESET_PULSE_CYCLES: u32 = 3;
/// Cycles after an accepted reset during which the watchdog's restart latch may still read set
/// (the reset travels to the plant and back through io); still set after that is a fault.
pub const WATCHDOG_RESET_GRACE_CYCLES: u32 = 20;

/// Order in which simultaneously failing checks are latched: the first one is the cause
/// recorded in the status.
const LATCH_PRIORITY: &[FaultCode] = &[
    FaultCode::ClockStale,
    FaultCode::EstopPressed,
    FaultCode::WatchdogTripped,
    FaultCode::RelayWelded,
    FaultCode::RelayNotClosing,
    FaultCode::SequenceFault,
    FaultCode::InvalidSample,
    FaultCode::CommandInvalid,
    FaultCode::ServiceRestarted,
    FaultCode::IoStale,
    FaultCode::EstimatorStale,
    FaultCode::ControllerStale,
    FaultCode::AmplifierFault,
    FaultCode::PotRail,
    FaultCode::EncoderJump,
    FaultCode::SensorStuck,
    FaultCode::Overspeed,
    FaultCode::TherapyOverspeed,
    FaultCode::RangeOfMotion,
    FaultCode::PatientRange,
    FaultCode::Collision,
    FaultCode::OverForce,
    FaultCode::EncoderPotMismatch,
    FaultCode::EstimatorVerdict,
    FaultCode::Overcurrent,
    FaultCode::CurrentWhileDisabled,
    FaultCode::CurrentNotTracking,
    FaultCode::DeadlineMisses,
    FaultCode::StopTooSlow,
    FaultCode::StandstillLost,
    FaultCode::LoweringFailed,
    FaultCode::FaultHoldLost,
];

/// A command's torque (or current) at or above this fraction of the joint's limit counts as
/// saturated: the controller clamps there, so a command that reaches it is not asking for a
/// particular torque any more (a runaway looks like that).
const SATURATED_FRACTION: f64 = 0.98;

/// Checks that latch only while the relay is closed (see the module documentation).
fn latches_when_relay_open(code: FaultCode) -> bool {
    !matches!(
        code,
        FaultCode::IoStale
            | FaultCode::EstimatorStale
            | FaultCode::ControllerStale
            | FaultCode::DeadlineMisses
            | FaultCode::RangeOfMotion
            | FaultCode::PatientRange
            | FaultCode::Overspeed
            | FaultCode::TherapyOverspeed
            | FaultCode::OverForce
            | FaultCode::Collision
            | FaultCode::StopTooSlow
            | FaultCode::StandstillLost
            | FaultCode::LoweringFailed
            | FaultCode::FaultHoldLost
            | FaultCode::ServiceRestarted
    )
}

/// The text of a transition for a cause: `$prefix` and the cause's wire name, for every cause
/// of category 1 ([`stop_category`]); event texts are static and at most 64 bytes.
macro_rules! per_cause {
    ($code:expr, $prefix:literal, $suffix:literal) => {
        match $code {
            FaultCode::PatientRange => concat!($prefix, "patient_range", $suffix),
            FaultCode::TherapyOverspeed => concat!($prefix, "therapy_overspeed", $suffix),
            FaultCode::StandstillLost => concat!($prefix, "standstill_lost", $suffix),
            FaultCode::DeadlineMisses => concat!($prefix, "deadline_misses", $suffix),
            FaultCode::SensorStuck => concat!($prefix, "sensor_stuck", $suffix),
            FaultCode::ForeignPublisher => concat!($prefix, "foreign_publisher", $suffix),
            FaultCode::OverForce => concat!($prefix, "over_force", $suffix),
            FaultCode::Collision => concat!($prefix, "collision", $suffix),
            _ => concat!($prefix, "a fault", $suffix),
        }
    };
}

/// Why a category 1 fault stop began.
fn fault_stop_text(cause: FaultCode) -> &'static str {
    per_cause!(cause, "category 1 stop for ", ": stop, hold, then lower")
}

/// Why a category 1 fault stop ended at rest with the relay open.
fn fault_stop_done_text(cause: FaultCode) -> &'static str {
    per_cause!(cause, "category 1 stop for ", ": at rest, relay opened")
}

/// Why a category 0 fault ended a category 1 fault stop (the new fault is the transition's).
fn escalation_text(cause: FaultCode) -> &'static str {
    per_cause!(cause, "category 0 during the category 1 stop for ", "")
}

/// Why a request is refused, with the joint and the value it concerns ([`NO_JOINT`] and 0 where
/// none): what the operator's response carries.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Refusal {
    reason: RejectReason,
    joint: u32,
    value: f64,
}

impl From<RejectReason> for Refusal {
    fn from(reason: RejectReason) -> Self {
        Refusal {
            reason,
            joint: NO_JOINT,
            value: 0.0,
        }
    }
}

/// Why the state leaves Ready for Off, for the transition (the status's `enable_blocked`
/// names the reason exactly).
fn not_ready_text(reason: RejectReason) -> &'static str {
    match reason {
        RejectReason::ServicesNotReady | RejectReason::NotReferenced => {
            "a service is not alive, fresh or referenced"
        }
        RejectReason::JointMoving => "a joint moves: enable waits for the arm at rest",
        RejectReason::EstopPressed => "the e-stop is pressed",
        RejectReason::FaultPersists => "a check fails: enable would be refused",
        RejectReason::RecorderNotReady => "the recorder is not ready (recording policy)",
        _ => "an enable would be refused (see enable_blocked)",
    }
}

/// Limits from the configuration, in the units the step uses.
#[derive(Debug, Clone)]
struct Limits {
    max_stale_cycles: u64,
    max_stale_ns: u64,
    max_future_ns: u64,
    max_dropped_in_row: u64,
    stop_speed: f64,
    stop_check_ns: u64,
    stop_falling_ratio: f64,
    max_stop_ns: u64,
    standstill_max_drift: f64,
    standstill_max_speed: f64,
    max_hold_ns: u64,
    rest_speed: f64,
    settle_ns: u64,
    max_lowering_ns: u64,
    /// The compliant hold of a category 1 fault stop: its drift band, rad, and how long it
    /// lasts at least before the lowering may begin.
    fault_hold_max_drift: f64,
    fault_hold_min_ns: u64,
    /// Below this speed a joint counts as still for the attribution of a force, rad/s.
    attribution_still_speed: f64,
    watchdog_toggle_cycles: u64,
    /// A gap in the supervisor's own cycles longer than this (one watchdog pulse period) while
    /// the relay is closed is a fault.
    max_own_gap_ns: u64,
    soft_release_fraction: f64,
    soft_hold_ns: u64,
    require_recorder: bool,
    recorder_max_lag_ns: u64,
    raw: RawLimits,
}

/// What the phases of one [`Supervisor::step`] found so far, handed from phase to phase. Each
/// field names the phase that sets it; a phase reads only what earlier phases set.
#[derive(Debug, Clone, Copy)]
struct CycleVerdicts {
    /// The state at the end of the last step (set at the start): the transition reported
    /// covers changes that requests made since then too.
    from: SafetyState,
    /// The relay command of the last output (set at the start).
    relay_was_closed: bool,
    /// Every check failing in this cycle (each checking phase adds its own).
    fails: FailSet,
    /// The last stream, in the order raw, estimate, command, whose service came back with a new
    /// header instance in this cycle (the stream phases).
    restarted: Option<ServiceId>,
    /// Raw, estimate and command fresh in this cycle (stream liveness).
    raw_fresh: bool,
    est_fresh: bool,
    cmd_fresh: bool,
    /// The state at the checks is one with the relay closed (service readiness).
    relay_phase: bool,
    /// Why the controlled stop in progress ends in this cycle (stop supervision).
    stop_complete: Option<&'static str>,
    /// The lowering reached the rest posture (lowering supervision).
    lowered: bool,
    /// A joint is over its soft speed limit (soft limits).
    soft_overspeed: bool,
    /// Why the state changed, for the transition (the state machine phases).
    text: &'static str,
    /// A category 1 fault stop began in this cycle (latching): reported as a transition even
    /// where the wire's state stays the same (a stop that becomes a fault stop).
    fault_stop_began: bool,
}

impl CycleVerdicts {
    /// The verdicts before any phase ran: nothing failing, nothing fresh, nothing decided.
    fn new(from: SafetyState, relay_was_closed: bool) -> Self {
        Self {
            from,
            relay_was_closed,
            fails: FailSet::new(),
            restarted: None,
            raw_fresh: false,
            est_fresh: false,
            cmd_fresh: false,
            relay_phase: false,
            stop_complete: None,
            lowered: false,
            soft_overspeed: false,
            text: "",
            fault_stop_began: false,
        }
    }
}

/// A value for the status: the status never carries NaN or infinity (a non-finite value that
/// tripped a check is reported as +-f64::MAX, NaN as +f64::MAX).
fn finite_value(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else if v == f64::NEG_INFINITY {
        -f64::MAX
    } else {
        f64::MAX
    }
}

/// True if the recorder's heartbeat says it is recording, can write, and has written a cycle
/// within `max_lag_ns` of `now_ns` (in either direction: a heartbeat from another time base
/// is not fresh either).
fn recorder_fresh(recorder: Option<&RecorderStatus>, now_ns: u64, max_lag_ns: u64) -> bool {
    recorder.is_some_and(|r| {
        r.flags & recorder_flag_bits::RECORDING != 0
            && r.flags & recorder_flag_bits::WRITE_ERROR == 0
            && r.header.t_ns != 0
            && now_ns.abs_diff(r.header.t_ns) <= max_lag_ns
    })
}

/// The supervisor: one per supervisor process instance.
#[derive(Debug, Clone)]
pub struct Supervisor {
    robot: Robot,
    /// The robot with the patient's arm: the dynamics of the external torque estimate.
    model: Robot,
    params: Vec<JointParams>,
    ft: Vec<FtRange>,
    limits: Limits,
    instance: u64,
    seq: u64,
    /// The safety state with its data (a stop's peaks, the held posture, the fault).
    phase: Phase,
    /// A fresh press of the dead-man, which an enable needs.
    press: DeadmanPress,
    /// Whether the arm has been still for the settle time, which reset and enable need.
    rest: RestWatch,
    raw_stream: StreamTracker,
    estimate_stream: StreamTracker,
    command_stream: StreamTracker,
    /// The raw stream was fresh at the end of the previous cycle.
    raw_was_fresh: bool,
    monitor: RawMonitor,
    estimate_fails: FailSet,
    command_fails: FailSet,
    estimate_referenced: bool,
    /// Failing checks and aliveness of the last step (for requests between cycles).
    last_fails: FailSet,
    all_alive: bool,
    /// Raw, estimate and command were all fresh in the last step.
    streams_fresh: bool,
    /// Relay command of the last output.
    relay_closed: bool,
    watchdog_level: u32,
    watchdog_count: u64,
    last_now: Option<u64>,
    /// State at the end of the last step, and why a request changed it since.
    state_after_step: SafetyState,
    request_text: &'static str,
    /// A soft F/T or collision limit is active (alarm SOFT_LIMIT; the controller yields), and
    /// since when the measures are below the release level.
    soft_active: bool,
    soft_below_since: Option<u64>,
    /// A joint was over its soft speed limit in the last step (refuses enable).
    soft_overspeed: bool,
    /// The recorder was fresh in the last step.
    recorder_ok: bool,
    /// Cycles the watchdog reset line stays high (after an accepted reset).
    watchdog_reset_cycles: u32,
    /// Cycles the watchdog's restart latch may still read set (after an accepted reset).
    watchdog_latch_grace: u32,
    /// What the process observed outside the samples ([`ShellFact`]): the services'
    /// configurations, foreign publishers, failed state writes.
    shell: ShellKnowledge,
    /// Per joint: the last accepted command's torque or current is at its limit (the
    /// attribution of a force: a saturated command may be a runaway).
    command_saturated: [bool; MAX_JOINTS],
    /// Per joint: the last accepted command's reference speed (the attribution of a force).
    command_qd_ref: [f64; MAX_JOINTS],
}

impl Supervisor {
    /// The supervisor of a deployment: `robot` as loaded from `config`'s robot file, the
    /// patient, the safety section, the patient's soft range of motion and the cycle period all
    /// from `config` (the one place the processes, the benchmark, the in-process harness and
    /// replay build it from).
    pub fn for_deployment(
        config: &exo_config::StackConfig,
        robot: &Robot,
        instance: u64,
        restored: &RestoredState,
    ) -> Supervisor {
        Supervisor::new(
            robot,
            &config.patient.model(),
            &config.supervisor,
            &config.controller.patient_soft_rom(robot),
            config.cycle.period_ns(),
            instance,
            restored,
        )
    }

    /// A supervisor for `robot` (as loaded from the robot file) and the `patient` strapped in
    /// (whose arm's masses the external torque estimate needs), with the (validated) `config`
    /// and the patient's soft range of motion `patient_rom` (`ControllerConfig::
    /// patient_soft_rom` of the same file) at cycle period `period_ns`, publishing with header
    /// instance `instance`. It starts Off with the relay open, or in Fault if `restored` (what the
    /// previous instance persisted) says so (see the module documentation); a fault it starts
    /// with is reported as a transition from Off by the first step.
    pub fn new(
        robot: &Robot,
        patient: &Patient,
        config: &SupervisorConfig,
        patient_rom: &SoftRom,
        period_ns: u64,
        instance: u64,
        restored: &RestoredState,
    ) -> Supervisor {
        let phase = Phase::restored(restored);
        let params = JointParams::resolve(robot, config, patient_rom);
        let raw = RawLimits::new(config, period_ns);
        let ft = robot
            .ft_sensors
            .iter()
            .take(ipc_types::MAX_FT_SENSORS)
            .map(|s| FtRange {
                force: s.max_force_n,
                torque: s.max_torque_nm,
            })
            .collect();
        let ms = 1_000_000u64;
        let limits = Limits {
            max_stale_cycles: config.max_stale_cycles,
            max_stale_ns: config.max_stale_cycles.saturating_mul(period_ns),
            max_future_ns: config.max_future_cycles.saturating_mul(period_ns),
            max_dropped_in_row: config.max_bad_samples_in_row.max(1),
            stop_speed: config.stop_speed,
            stop_check_ns: config.stop_check_ms * ms,
            stop_falling_ratio: config.stop_falling_ratio,
            max_stop_ns: config.max_stop_ms * ms,
            standstill_max_drift: config.standstill_max_drift_rad,
            standstill_max_speed: config.standstill_max_speed,
            max_hold_ns: (config.max_hold_s * 1e9) as u64,
            rest_speed: config.rest_speed,
            settle_ns: config.settle_ms * ms,
            max_lowering_ns: (config.max_lowering_s * 1e9) as u64,
            fault_hold_max_drift: config.fault_hold_max_drift_deg.to_radians(),
            fault_hold_min_ns: config.fault_hold_min_ms * ms,
            attribution_still_speed: config.attribution_still_speed,
            watchdog_toggle_cycles: config.watchdog_toggle_cycles(period_ns).max(1),
            max_own_gap_ns: config
                .watchdog_toggle_cycles(period_ns)
                .max(1)
                .saturating_mul(2)
                .saturating_mul(period_ns),
            soft_release_fraction: config.soft_limit_release_fraction,
            soft_hold_ns: config.soft_limit_hold_ms * ms,
            require_recorder: config.require_recorder,
            recorder_max_lag_ns: config.recorder_max_lag_ms * ms,
            raw,
        };
        let model = robot.with_patient(patient);
        let monitor = RawMonitor::new(params.len(), &limits.raw, &model);
        Supervisor {
            robot: robot.clone(),
            model,
            params,
            ft,
            limits,
            instance,
            seq: 0,
            phase,
            press: DeadmanPress::default(),
            rest: RestWatch::new(),
            raw_stream: StreamTracker::new(),
            estimate_stream: StreamTracker::new(),
            command_stream: StreamTracker::new(),
            raw_was_fresh: false,
            monitor,
            estimate_fails: FailSet::new(),
            command_fails: FailSet::new(),
            estimate_referenced: false,
            last_fails: FailSet::new(),
            all_alive: false,
            streams_fresh: false,
            relay_closed: false,
            watchdog_level: 0,
            watchdog_count: 0,
            last_now: None,
            state_after_step: SafetyState::Off,
            request_text: if phase.state() == SafetyState::Fault {
                "restored at start: the previous supervisor's state"
            } else {
                ""
            },
            soft_active: false,
            soft_below_since: None,
            soft_overspeed: false,
            recorder_ok: false,
            watchdog_reset_cycles: 0,
            watchdog_latch_grace: 0,
            shell: ShellKnowledge::default(),
            command_saturated: [false; MAX_JOINTS],
            command_qd_ref: [0.0; MAX_JOINTS],
        }
    }

    /// What the process persists: the state and latched fault. Called after a step (then it is
    /// the state that step's outputs show) and at start.
    pub fn persisted(&self) -> PersistedState {
        let fault = self.phase.latched();
        PersistedState {
            state: self.phase.state(),
            fault: fault.code,
            fault_joint: fault.joint,
            fault_value: fault.value,
            fault_t_ns: fault.t_ns,
        }
    }

    /// Takes what the process observed outside the samples, at once (the next request and
    /// step see it); returns true if it changed what the core knows, which is when the process
    /// records it (`SUPERVISOR_INPUT` events), so that replay can feed it back at the same
    /// point. What the facts mean is decided here:
    ///
    /// - a service whose reported configuration hash differs from the supervisor's own (the
    ///   first in [`ServiceId`] order) refuses enable
    ///   ([`RejectReason::ConfigurationMismatch`]) while it differs; an enabled robot is not
    ///   stopped for it (a service restarted while enabled is a fault anyway);
    /// - a foreign publisher on a control topic (the first in [`WatchedTopic::ALL`] order)
    ///   latches [`FaultCode::ForeignPublisher`] at the next step in any state (the stack is
    ///   not what it was started as; the value is its pid), and refuses reset while it is there;
    /// - a failed write of the state file refuses enable until the process restarts (a restart
    ///   after a kill would not know that the relay was closed), so that the operator has it
    ///   repaired;
    /// - a request service with every client slot taken sets the alarm
    ///   `OPERATOR_CLIENTS_EXHAUSTED` while it lasts (no stop: stops still reach the supervisor
    ///   over its stop socket).
    pub fn observe(&mut self, fact: &ShellFact) -> bool {
        self.shell.observe(fact)
    }

    /// The status seq the next step will publish: what a request or fact handled now comes
    /// before.
    pub fn next_step_seq(&self) -> u64 {
        self.seq
    }

    /// The time of the last step (0 before the first): a request or fact handled between
    /// steps is applied at it.
    pub fn last_step_t_ns(&self) -> u64 {
        self.last_now.unwrap_or(0)
    }

    /// The pid of the foreign publisher that counts, if any.
    pub fn foreign_publisher(&self) -> Option<u32> {
        self.shell.foreign_publisher()
    }

    /// The service whose configuration differs, if any.
    pub fn configuration_mismatch(&self) -> Option<ServiceId> {
        self.shell.configuration_mismatch()
    }

    /// The current safety state.
    pub fn state(&self) -> SafetyState {
        self.phase.state()
    }

    /// The latched fault ([`FaultCode::None`] unless in Fault).
    pub fn fault(&self) -> FaultCode {
        self.phase.latched().code
    }

    /// Operator requests, handled between cycles at time now_ns (the last cycle's time).
    ///
    /// - enable: accepted only in Ready or Holding (a pause resumes, relay still closed), with the dead-man held, the e-stop released, the
    ///   hardware watchdog not tripped and no check failing in the last cycle; the relay closes
    ///   in the next step's output (if that step's checks pass and the dead-man is still held).
    ///   Refused with FaultLatched (Fault), ServicesNotReady / NotReferenced (Off), Busy
    ///   (Stopping, Lowering), InvalidRequest (already Enabled), EstopPressed, FaultPersists (a
    ///   check failing, or a joint over its soft speed limit), ServicesNotReady (watchdog tripped
    ///   or its restart latch set, or the state could not be persisted),
    ///   RecorderNotReady (recording policy on and the recorder not fresh),
    ///   ConfigurationMismatch (a service runs with another configuration or robot file),
    ///   ForeignPublisher (a foreign process publishes on a control topic; reset too),
    ///   DeadmanNotHeld.
    /// - disable and rest: the end of a session. Enabled -> Stopping (controlled stop), which
    ///   then lowers the arm (Lowering) instead of holding it; Holding -> Lowering; accepted
    ///   without further change in Stopping (it now ends in Lowering) and Lowering; refused
    ///   with NotEnabled otherwise. The relay opens once the arm is in the rest posture.
    /// - reset: only in Fault (NotInFault otherwise); refused with FaultPersists while any check
    ///   fails or the relay was ever seen welded; then -> Ready if every service is alive,
    ///   else Off. The relay stays open: only a new enable closes it. An accepted reset also
    ///   pulses the hardware watchdog's reset line, which clears its restart latch.
    pub fn handle_request(&mut self, req: &OperatorRequest, now_ns: u64) -> OperatorResponse {
        self.handle(req, now_ns)
    }

    /// A request that came over the stop service: handled as [`Supervisor::handle_request`] if
    /// it is a stop (disable), else refused with InvalidRequest without any effect, so that the
    /// path kept free for stops can never enable or reset anything.
    pub fn handle_stop_request(&mut self, req: &OperatorRequest, now_ns: u64) -> OperatorResponse {
        if req.is_stop() {
            return self.handle(req, now_ns);
        }
        self.response(Err(RejectReason::InvalidRequest.into()))
    }

    /// The answer to a request with `result`, in the state after it.
    fn response(&self, result: Result<(), Refusal>) -> OperatorResponse {
        let refusal = result.err().unwrap_or(Refusal::from(RejectReason::None));
        OperatorResponse {
            accepted: u32::from(result.is_ok()),
            reason: refusal.reason.as_u32(),
            state: self.phase.state().as_u32(),
            fault: self.phase.latched().code.as_u32(),
            joint: refusal.joint,
            _reserved: 0,
            value: finite_value(refusal.value),
        }
    }

    fn handle(&mut self, req: &OperatorRequest, now_ns: u64) -> OperatorResponse {
        let result = match req.kind {
            operator_kind::ENABLE => self.request_enable(),
            operator_kind::DISABLE | operator_kind::REST => {
                self.request_disable(now_ns).map_err(Refusal::from)
            }
            operator_kind::RESET => self.request_reset(),
            _ => Err(RejectReason::InvalidRequest.into()),
        };
        if result.is_ok() && self.phase.state() != self.state_after_step {
            self.request_text = match req.kind {
                operator_kind::ENABLE => "operator enable request accepted",
                operator_kind::DISABLE => "operator disable request: stop, then lower to rest",
                operator_kind::REST => "operator rest request: stop, then lower to rest",
                _ => "operator reset request accepted",
            };
        }
        self.response(result)
    }

    /// Why an enable request would be refused now, the dead-man aside (its level and its
    /// press are the request's own checks); with the relay open, and in Holding, Ready is only
    /// shown while this is None. `fails`: the checks failing in the last (or this) step.
    fn enable_refusal(&self, fails: &FailSet) -> Option<Refusal> {
        let by_state = match self.phase {
            Phase::Fault(_) | Phase::FaultStop(_) => Some(RejectReason::FaultLatched),
            Phase::Off if !self.all_alive && self.streams_fresh => {
                Some(RejectReason::NotReferenced)
            }
            Phase::Off if !self.all_alive => Some(RejectReason::ServicesNotReady),
            Phase::Stopping(_) | Phase::Lowering(_) => Some(RejectReason::Busy),
            Phase::Enabled => Some(RejectReason::InvalidRequest),
            Phase::Off | Phase::Ready | Phase::Holding(_) => None,
        };
        if let Some(reason) = by_state {
            return Some(reason.into());
        }
        if self.shell.foreign_publisher().is_some() {
            return Some(RejectReason::ForeignPublisher.into());
        }
        if self.shell.configuration_mismatch().is_some() {
            return Some(RejectReason::ConfigurationMismatch.into());
        }
        let inputs = self.monitor.inputs();
        if inputs & input_bits::ESTOP_PRESSED != 0 {
            return Some(RejectReason::EstopPressed.into());
        }
        if !fails.is_empty() {
            return Some(RejectReason::FaultPersists.into());
        }
        if !self.all_alive {
            return Some(RejectReason::ServicesNotReady.into());
        }
        if inputs & (input_bits::WATCHDOG_TRIPPED | input_bits::WATCHDOG_LATCHED) != 0
            || self.shell.state_write_failed()
        {
            return Some(RejectReason::ServicesNotReady.into());
        }
        if self.soft_overspeed {
            return Some(RejectReason::FaultPersists.into());
        }
        if self.limits.require_recorder && !self.recorder_ok {
            return Some(RejectReason::RecorderNotReady.into());
        }
        self.moving_refusal()
    }

    /// Power returns only to an arm at rest: the joint still moving (or not still for the
    /// settle time yet), with its speed.
    fn moving_refusal(&self) -> Option<Refusal> {
        self.rest
            .moving(self.limits.settle_ns)
            .map(|(joint, value)| Refusal {
                reason: RejectReason::JointMoving,
                joint,
                value,
            })
    }

    fn request_enable(&mut self) -> Result<(), Refusal> {
        if let Some(refusal) = self.enable_refusal(&self.last_fails) {
            return Err(refusal);
        }
        if self.monitor.inputs() & input_bits::DEADMAN_HELD == 0 {
            return Err(RejectReason::DeadmanNotHeld.into());
        }
        if !self.press.pressed() {
            return Err(RejectReason::DeadmanNotPressed.into());
        }
        self.press.consume();
        // From Holding the relay stays closed and the controller keeps the held posture.
        self.phase = Phase::Enabled;
        Ok(())
    }

    /// Disable and rest. A stop is accepted without the dead-man (it takes motion away); the
    /// lowering that follows it is a motion and needs the dead-man held: from a hold, or during
    /// a stop, with the dead-man released they are refused and the arm stays held.
    fn request_disable(&mut self, now_ns: u64) -> Result<(), RejectReason> {
        let held = self.monitor.inputs() & input_bits::DEADMAN_HELD != 0;
        match &mut self.phase {
            Phase::Enabled => {
                self.begin_stop(now_ns, AfterStop::Lower, false);
                Ok(())
            }
            Phase::Stopping(_) | Phase::Holding(_) if !held => Err(RejectReason::DeadmanNotHeld),
            Phase::Stopping(stop) => {
                stop.then = AfterStop::Lower;
                Ok(())
            }
            Phase::Holding(_) => {
                self.begin_lowering(now_ns);
                Ok(())
            }
            // A category 1 fault stop already ends lowered with the relay open.
            Phase::Lowering(_) | Phase::FaultStop(_) => Ok(()),
            Phase::Off | Phase::Ready | Phase::Fault(_) => Err(RejectReason::NotEnabled),
        }
    }

    fn request_reset(&mut self) -> Result<(), Refusal> {
        if matches!(self.phase, Phase::FaultStop(_)) {
            return Err(RejectReason::FaultLatched.into());
        }
        if !matches!(self.phase, Phase::Fault(_)) {
            return Err(RejectReason::NotInFault.into());
        }
        if self.shell.foreign_publisher().is_some() {
            return Err(RejectReason::ForeignPublisher.into());
        }
        if !self.last_fails.is_empty() || self.monitor.relay_welded() {
            return Err(RejectReason::FaultPersists.into());
        }
        if let Some(refusal) = self.moving_refusal() {
            return Err(refusal);
        }
        // The watchdog's restart latch (if set) clears on the reset line.
        self.watchdog_reset_cycles = WATCHDOG_RESET_PULSE_CYCLES;
        self.watchdog_latch_grace = WATCHDOG_RESET_GRACE_CYCLES;
        self.phase = Phase::Off;
        if self.enable_refusal(&self.last_fails).is_none() {
            self.phase = Phase::Ready;
        }
        Ok(())
    }

    /// Enters the controlled stop (or, if the relay never closed, goes straight to Ready);
    /// `then`: hold or lower once at rest; `soft`: a soft limit caused it.
    fn begin_stop(&mut self, now_ns: u64, then: AfterStop, soft: bool) {
        if !self.relay_closed {
            self.phase = Phase::Ready;
            return;
        }
        self.phase = Phase::Stopping(self.new_stop(now_ns, then, soft));
    }

    /// A controlled stop beginning now, its peaks the present speeds.
    fn new_stop(&self, now_ns: u64, then: AfterStop, soft: bool) -> Stop {
        let mut peak_speed = [0.0; MAX_JOINTS];
        for (v, w) in peak_speed
            .iter_mut()
            .zip(self.monitor.window_speed().iter())
        {
            *v = w.abs();
        }
        Stop {
            start_ns: now_ns,
            peak_speed,
            then,
            soft,
        }
    }

    /// Holds the posture where the stop brought the arm to rest (category 2: power on).
    fn begin_hold(&mut self, now_ns: u64) {
        self.phase = Phase::Holding(Hold {
            start_ns: now_ns,
            q: *self.monitor.position(),
        });
    }

    /// Lowers the arm to the rest posture (the controller plans it), relay closed.
    fn begin_lowering(&mut self, now_ns: u64) {
        self.phase = Phase::Lowering(Lowering { start_ns: now_ns });
    }

    /// Every joint within its rest tolerance of the rest posture and below the stop speed.
    fn at_rest_posture(&self) -> bool {
        let (q, v) = (self.monitor.position(), self.monitor.window_speed());
        self.robot
            .joints
            .iter()
            .take(self.params.len())
            .enumerate()
            .all(|(j, joint)| {
                joint.limits.in_rest_posture(q[j]) && v[j].abs() < self.limits.stop_speed
            })
    }

    /// One complete check cycle at plant/monotonic time now_ns.
    ///
    /// Call it once per cycle with a strictly increasing `now_ns`: a time that does not advance
    /// is a [`FaultCode::ClockStale`] fault. The watchdog line toggles at the end of the step,
    /// in every state.
    ///
    /// Fault values: stale streams: age of the newest sample, ms; sequence fault: dropped
    /// samples in a row; invalid sample/command: the offending value (or the joint count; a
    /// non-finite value is reported as +-f64::MAX); encoder jump: counts; encoder/pot mismatch:
    /// residual, rad; pot rail: ADC code; overspeed (hard, or soft after its category 1 stop):
    /// rad/s; range of motion: potentiometer or encoder position, rad; sensor stuck: the
    /// potentiometer's motion while the encoder stood still, rad (joint set), or the F/T
    /// sensor's index (joint [`NO_JOINT`]); over-force: |F| in N or |M| in Nm; collision: the
    /// estimated external torque, Nm; currents: A; amplifier fault: the fault bits; relay not
    /// closing: ms; deadline misses: misses in a row or in the window; stop too slow: rad/s;
    /// service restarted: the [`ServiceId`]; clock: ns back; watchdog tripped: 1 (tripped with the
    /// relay closed) or 2 (its restart latch set, not reset by this supervisor); supervisor
    /// restarted: the persisted [`SafetyState`]'s code; state file invalid:
    /// [`StateFileProblem::value`].
    pub fn step(&mut self, inputs: &SupervisorInputs, now_ns: u64) -> SupervisorOutputs {
        let mut cycle = CycleVerdicts::new(self.state_after_step, self.relay_closed);
        // The checks: every one is evaluated in every cycle and state.
        self.check_time_base(now_ns, &mut cycle);
        self.observe_raw(inputs.raw, now_ns, &mut cycle);
        self.observe_estimate(inputs.estimate, now_ns, &mut cycle);
        self.observe_command(inputs.command, now_ns, &mut cycle);
        self.check_stream_liveness(now_ns, &mut cycle);
        self.check_services_ready(&mut cycle);
        self.supervise_stop(now_ns, &mut cycle);
        self.supervise_standstill(&mut cycle);
        self.supervise_fault_hold(&mut cycle);
        self.supervise_lowering(now_ns, &mut cycle);
        self.update_soft_limits(inputs.recorder, now_ns, &mut cycle);
        self.check_watchdog_latch(&mut cycle);
        self.watch_rest(now_ns, &cycle);
        // The state machine.
        self.take_request_reason(&mut cycle);
        self.latch_fault(now_ns, &mut cycle);
        self.track_deadman_press(&cycle);
        self.pause_on_soft_overspeed(now_ns, &mut cycle);
        self.advance_state(now_ns, &mut cycle);
        self.settle_readiness(&mut cycle);
        // What this cycle publishes.
        let header = self.close_cycle(inputs.raw, now_ns, &cycle);
        let status = self.fill_status(header, &cycle);
        let outputs = self.pulse_outputs(header);
        let transition = self.report_transition(&cycle);
        SupervisorOutputs {
            status,
            outputs,
            transition,
        }
    }

    /// Time base: a cycle time that does not advance is [`FaultCode::ClockStale`]; one that
    /// went back also rebases the streams. A gap in the supervisor's own cycles as long as the
    /// hardware watchdog allows between pulses is ClockStale too while the relay is closed.
    fn check_time_base(&mut self, now_ns: u64, cycle: &mut CycleVerdicts) {
        if let Some(last) = self.last_now
            && now_ns <= last
        {
            cycle
                .fails
                .set(FaultCode::ClockStale, NO_JOINT, (last - now_ns) as f64);
            if now_ns < last {
                // The time base went back (a restarted simulated plant): the fault latches, and
                // the streams are judged against the new base so that the stack can recover
                // after a reset instead of dropping every sample from now on.
                for s in [
                    &mut self.raw_stream,
                    &mut self.estimate_stream,
                    &mut self.command_stream,
                ] {
                    s.rebase_time();
                }
                self.monitor.restart_stream();
            }
        }
        // The supervisor itself missed cycles for as long as the hardware watchdog allows
        // between pulses (it was stopped or stuck): it cannot vouch for what it did not check,
        // so with the relay closed that is a fault even if the watchdog has not tripped yet.
        // Shorter gaps (a descheduled process on a busy machine) are left to the stream checks.
        if let Some(last) = self.last_now
            && cycle.relay_was_closed
            && now_ns > last.saturating_add(self.limits.max_own_gap_ns)
        {
            cycle.fails.set(
                FaultCode::ClockStale,
                NO_JOINT,
                (now_ns - last) as f64 * 1e-6,
            );
        }
        self.last_now = Some(now_ns);
    }

    /// Raw stream and the supervisor's own checks on it: an accepted sample is validated and
    /// handed to the [`RawMonitor`] (whose stream restarts after a service restart or a stale
    /// stream, so that speeds are not taken across the gap); the monitor's failures count in
    /// every cycle, a new sample or not.
    fn observe_raw(&mut self, raw: Option<&RawSensors>, now_ns: u64, cycle: &mut CycleVerdicts) {
        let raw_obs =
            self.raw_stream
                .observe(raw.map(|r| &r.header), now_ns, self.limits.max_future_ns);
        if let (Observation::Accepted { restarted: r }, Some(raw)) = (raw_obs, raw) {
            if r {
                cycle.restarted = Some(ServiceId::Io);
            }
            if r || !self.raw_was_fresh {
                self.monitor.restart_stream();
            }
            match checks::validate_raw(raw, &self.robot, &self.params, &self.ft) {
                Some(failure) => self.monitor.invalid_sample(failure),
                None => self.monitor.check(
                    raw,
                    &self.robot,
                    &self.model,
                    &self.params,
                    &self.limits.raw,
                    cycle.relay_was_closed,
                ),
            }
        }
        cycle.fails.merge(self.monitor.fails());
    }

    /// Estimate stream: an accepted estimate is validated, and gives the estimator's reference
    /// and its verdict (the second channel); its failures hold until the next accepted estimate.
    fn observe_estimate(
        &mut self,
        estimate: Option<&Estimate>,
        now_ns: u64,
        cycle: &mut CycleVerdicts,
    ) {
        let est_obs = self.estimate_stream.observe(
            estimate.map(|e| &e.header),
            now_ns,
            self.limits.max_future_ns,
        );
        if let (Observation::Accepted { restarted: r }, Some(est)) = (est_obs, estimate) {
            if r {
                cycle.restarted = Some(ServiceId::Estimator);
            }
            self.estimate_fails = FailSet::new();
            match checks::validate_estimate(est, &self.params) {
                Some(Failure { joint, value }) => {
                    self.estimate_fails
                        .set(FaultCode::InvalidSample, joint, value);
                    self.estimate_referenced = false;
                }
                None => {
                    self.estimate_referenced = est.referenced == 1;
                    if let Some(Failure { joint, value }) =
                        checks::estimator_verdict(est, self.params.len())
                    {
                        self.estimate_fails
                            .set(FaultCode::EstimatorVerdict, joint, value);
                    }
                }
            }
        }
        cycle.fails.merge(&self.estimate_fails);
    }

    /// Command stream: an accepted command is validated; its failure holds until the next
    /// accepted command.
    fn observe_command(
        &mut self,
        command: Option<&Command>,
        now_ns: u64,
        cycle: &mut CycleVerdicts,
    ) {
        let cmd_obs = self.command_stream.observe(
            command.map(|c| &c.header),
            now_ns,
            self.limits.max_future_ns,
        );
        if let (Observation::Accepted { restarted: r }, Some(cmd)) = (cmd_obs, command) {
            if r {
                cycle.restarted = Some(ServiceId::Controller);
            }
            self.command_fails = FailSet::new();
            for (j, p) in self.params.iter().enumerate() {
                self.command_saturated[j] = cmd.torque_nm[j].abs()
                    >= SATURATED_FRACTION * p.max_torque
                    || cmd.current_a[j].abs() >= SATURATED_FRACTION * p.current_limit;
                self.command_qd_ref[j] = cmd.qd_ref[j];
            }
            if let Some(Failure { joint, value }) = checks::validate_command(cmd, &self.params) {
                self.command_fails
                    .set(FaultCode::CommandInvalid, joint, value);
            }
        }
        cycle.fails.merge(&self.command_fails);
    }

    /// Stream liveness: too many samples dropped in a row on any stream is a sequence fault; a
    /// stream without a new sample for too long is stale (its age in ms is the value).
    fn check_stream_liveness(&mut self, now_ns: u64, cycle: &mut CycleVerdicts) {
        let max_dropped = self.limits.max_dropped_in_row;
        for s in [
            &self.raw_stream,
            &self.estimate_stream,
            &self.command_stream,
        ] {
            if s.dropped_in_row() >= max_dropped {
                cycle.fails.set(
                    FaultCode::SequenceFault,
                    NO_JOINT,
                    s.dropped_in_row() as f64,
                );
            }
        }
        let (cycles, age) = (self.limits.max_stale_cycles, self.limits.max_stale_ns);
        cycle.raw_fresh = self.raw_stream.fresh(now_ns, cycles, age);
        cycle.est_fresh = self.estimate_stream.fresh(now_ns, cycles, age);
        cycle.cmd_fresh = self.command_stream.fresh(now_ns, cycles, age);
        for (fresh, stream, code) in [
            (cycle.raw_fresh, &self.raw_stream, FaultCode::IoStale),
            (
                cycle.est_fresh,
                &self.estimate_stream,
                FaultCode::EstimatorStale,
            ),
            (
                cycle.cmd_fresh,
                &self.command_stream,
                FaultCode::ControllerStale,
            ),
        ] {
            if !fresh {
                cycle
                    .fails
                    .set(code, NO_JOINT, stream.age_ns(now_ns) as f64 * 1e-6);
            }
        }
        self.raw_was_fresh = cycle.raw_fresh;
    }

    /// Service readiness: with the relay closed, a restarted service or an estimator that lost
    /// its reference fails; every service alive (fresh and referenced) is what lets Off become
    /// Ready and what an enable request needs.
    fn check_services_ready(&mut self, cycle: &mut CycleVerdicts) {
        cycle.relay_phase = self.phase.relay_closed();
        if cycle.relay_phase {
            if let Some(service) = cycle.restarted {
                cycle.fails.set(
                    FaultCode::ServiceRestarted,
                    NO_JOINT,
                    f64::from(service.as_u32()),
                );
            }
            if cycle.est_fresh && !self.estimate_referenced {
                cycle.fails.set(FaultCode::EstimatorVerdict, NO_JOINT, 0.0);
            }
        }
        self.streams_fresh = cycle.raw_fresh && cycle.est_fresh && cycle.cmd_fresh;
        self.all_alive = cycle.raw_fresh
            && cycle.est_fresh
            && cycle.cmd_fresh
            && self.estimate_referenced
            && self.monitor.referenced();
    }

    /// Controlled stop in progress (Stopping): after stop_check every joint's speed must have
    /// fallen below a ratio of its peak since the stop began ([`FaultCode::StopTooSlow`]); the
    /// stop is complete once every joint is below the stop speed, or at the longest stop time.
    fn supervise_stop(&mut self, now_ns: u64, cycle: &mut CycleVerdicts) {
        if let Some(stop) = self.phase.stop_mut() {
            let elapsed = now_ns.saturating_sub(stop.start_ns);
            let speeds = self.monitor.window_speed();
            for (peak, speed) in stop.peak_speed.iter_mut().zip(speeds.iter()) {
                *peak = peak.max(speed.abs());
            }
            if elapsed >= self.limits.stop_check_ns {
                let joints = speeds
                    .iter()
                    .zip(stop.peak_speed.iter())
                    .take(self.params.len());
                // Falling: below the ratio of its peak since the stop began. A joint that never
                // slows (constant or rising speed) is at its peak and fails.
                for (j, (&speed, &peak)) in joints.enumerate() {
                    let allowed = self
                        .limits
                        .stop_speed
                        .max(self.limits.stop_falling_ratio * peak);
                    if speed.abs() > allowed {
                        cycle.fails.set(FaultCode::StopTooSlow, j as u32, speed);
                        break;
                    }
                }
            }
            if speeds
                .iter()
                .take(self.params.len())
                .all(|v| v.abs() < self.limits.stop_speed)
            {
                cycle.stop_complete =
                    Some("controlled stop complete: every joint below the stop speed");
            } else if elapsed >= self.limits.max_stop_ns {
                cycle.stop_complete =
                    Some("controlled stop: longest stop time reached, standstill monitored");
            }
        }
    }

    /// Standstill monitoring of a held posture (category 2) [2]: drifting from where the arm
    /// came to rest, or moving, means the hold is lost ([`FaultCode::StandstillLost`],
    /// category 0).
    fn supervise_standstill(&self, cycle: &mut CycleVerdicts) {
        if let Phase::Holding(hold) = self.phase {
            let (q, v) = (self.monitor.position(), self.monitor.window_speed());
            for j in 0..self.params.len() {
                let drift = q[j] - hold.q[j];
                if drift.abs() > self.limits.standstill_max_drift {
                    cycle.fails.set(FaultCode::StandstillLost, j as u32, drift);
                    break;
                }
                if v[j].abs() > self.limits.standstill_max_speed {
                    cycle.fails.set(FaultCode::StandstillLost, j as u32, v[j]);
                    break;
                }
            }
        }
    }

    /// The compliant hold of a category 1 fault stop: it yields to a spasm by design, but a
    /// joint further than the hold's band from where the stop brought it to rest, or one that
    /// was inside the patient's range (plus margin) when the hold began and has left it, is a
    /// lost hold ([`FaultCode::FaultHoldLost`], category 0). A joint already outside the
    /// patient's range (the cause of a `patient_range` stop) is bounded by the band alone.
    fn supervise_fault_hold(&self, cycle: &mut CycleVerdicts) {
        let Some(FaultStop {
            step: FaultStep::Holding(hold),
            ..
        }) = self.phase.fault_stop()
        else {
            return;
        };
        let q = self.monitor.position();
        for (j, p) in self.params.iter().enumerate() {
            let drift = q[j] - hold.q[j];
            let inside = |x: f64| x >= p.patient_min && x <= p.patient_max;
            if drift.abs() > self.limits.fault_hold_max_drift
                || (inside(hold.q[j]) && !inside(q[j]))
            {
                cycle.fails.set(FaultCode::FaultHoldLost, j as u32, drift);
                break;
            }
        }
    }

    /// Lowering must reach the rest posture in time; blocked or too slow is
    /// [`FaultCode::LoweringFailed`] (category 0). Reaching it lets the state machine open the
    /// relay.
    fn supervise_lowering(&self, now_ns: u64, cycle: &mut CycleVerdicts) {
        cycle.lowered = self.phase.lowering().is_some() && self.at_rest_posture();
        if let (Some(lowering), false) = (self.phase.lowering(), cycle.lowered) {
            let elapsed = now_ns.saturating_sub(lowering.start_ns);
            if elapsed > self.limits.max_lowering_ns {
                cycle
                    .fails
                    .set(FaultCode::LoweringFailed, NO_JOINT, elapsed as f64 * 1e-9);
            }
        }
    }

    /// Soft limits [17, 28] and the recorder: an F/T or collision measure over its soft limit
    /// sets the SOFT_LIMIT alarm (the controller yields); it clears once every measure stayed
    /// below the release level for the hold time. A joint over its soft speed limit is noted
    /// for the state machine (a pause) and for enable requests, and so is the recorder's
    /// freshness (recording policy). None of these is a failing check.
    fn update_soft_limits(
        &mut self,
        recorder: Option<&RecorderStatus>,
        now_ns: u64,
        cycle: &mut CycleVerdicts,
    ) {
        let soft = *self.monitor.soft();
        let measure = soft.ft_ratio.max(soft.collision_ratio);
        if measure > 1.0 {
            self.soft_active = true;
            self.soft_below_since = None;
        } else if self.soft_active {
            if measure < self.limits.soft_release_fraction {
                let since = *self.soft_below_since.get_or_insert(now_ns);
                if now_ns.saturating_sub(since) >= self.limits.soft_hold_ns {
                    self.soft_active = false;
                    self.soft_below_since = None;
                }
            } else {
                self.soft_below_since = None;
            }
        }
        cycle.soft_overspeed = soft.overspeed.is_some();
        self.soft_overspeed = cycle.soft_overspeed;
        self.recorder_ok = recorder_fresh(recorder, now_ns, self.limits.recorder_max_lag_ns);
    }

    /// The hardware watchdog's restart latch [3-5]: it tripped with the relay commanded closed
    /// and this supervisor has not reset it (a restart whose state file was lost, or a reset
    /// that did not reach the watchdog). In Fault it is what the reset will clear.
    fn check_watchdog_latch(&self, cycle: &mut CycleVerdicts) {
        if self.monitor.inputs() & input_bits::WATCHDOG_LATCHED != 0
            && !matches!(self.phase, Phase::Fault(_))
            && self.watchdog_latch_grace == 0
        {
            cycle.fails.set(FaultCode::WatchdogTripped, NO_JOINT, 2.0);
        }
    }

    /// The reason for a change that a request made since the last step, if it made one: the
    /// transition's text unless this step changes the state again.
    fn take_request_reason(&mut self, cycle: &mut CycleVerdicts) {
        cycle.text = if self.phase.state() != cycle.from {
            self.request_text
        } else {
            ""
        };
        self.request_text = "";
    }

    /// Latching. With the relay open, a foreign publisher on a control topic latches first
    /// (whatever follows from its samples, which are dropped, is a consequence), else the first
    /// failing check in [`LATCH_PRIORITY`] that latches with the relay open (the equipment
    /// checks) does: Fault. With the relay closed, every failing check counts, by its stop
    /// category ([`stop_category`]): the first of category 0 latches Fault and the relay opens
    /// in this cycle's output (also during a category 1 fault stop: the transition says so);
    /// else the first of category 1 (the foreign publisher first) begins a category 1 fault
    /// stop for it, unless one is under way (a category 1 check then is its cause or a
    /// consequence, and does not latch again).
    fn latch_fault(&mut self, now_ns: u64, cycle: &mut CycleVerdicts) {
        if matches!(self.phase, Phase::Fault(_)) {
            return;
        }
        let (fails, relay_phase) = (cycle.fails, cycle.relay_phase);
        let foreign = self.shell.foreign_publisher().map(|pid| {
            let f = Failure {
                joint: NO_JOINT,
                value: f64::from(pid),
            };
            (FaultCode::ForeignPublisher, f)
        });
        let candidates = || {
            foreign.into_iter().chain(
                LATCH_PRIORITY
                    .iter()
                    .copied()
                    .filter(|&code| {
                        fails.has(code) && (relay_phase || latches_when_relay_open(code))
                    })
                    .map(|code| {
                        let f = fails.get(code).unwrap_or(Failure {
                            joint: NO_JOINT,
                            value: 0.0,
                        });
                        (code, f)
                    }),
            )
        };
        let latched = |(code, f): (FaultCode, Failure)| Latched {
            code,
            joint: f.joint,
            value: finite_value(f.value),
            t_ns: now_ns,
        };
        if !relay_phase {
            if let Some(first) = candidates().next() {
                let cause = latched(first);
                self.phase = Phase::Fault(cause);
                cycle.text = cause.code.description();
            }
            return;
        }
        let attributed = [
            FaultCode::OverForce,
            FaultCode::Collision,
            FaultCode::PatientRange,
            FaultCode::TherapyOverspeed,
        ];
        let attribution = if attributed.iter().any(|&code| fails.has(code)) {
            self.attribution()
        } else {
            Attribution::Robot
        };
        // An ordinary lowering is the supervisor's own planned motion to the rest target: if it
        // leaves the patient's range, the target is to blame, not a runaway command: hold.
        // A patient_range that began a fault stop does not latch again while the arm is being
        // brought back (the other causes are judged again every cycle).
        let lowering = matches!(self.phase, Phase::Lowering(_));
        let cause = self.phase.fault_stop().map(|fs| fs.cause.code);
        let category = |&(code, f): &(FaultCode, Failure)| {
            if code == FaultCode::PatientRange
                && (lowering || cause == Some(FaultCode::PatientRange))
            {
                StopCategory::One
            } else {
                stop_category(code, f.joint, attribution)
            }
        };
        if let Some(first) = candidates().find(|c| category(c) == StopCategory::Zero) {
            let cause = latched(first);
            cycle.text = match self.phase.fault_stop() {
                Some(fs) => escalation_text(fs.cause.code),
                None => cause.code.description(),
            };
            self.phase = Phase::Fault(cause);
            return;
        }
        if self.phase.fault_stop().is_some() {
            return;
        }
        if let Some(first) = candidates().next() {
            self.begin_fault_stop(latched(first), now_ns, cycle);
        }
    }

    /// Who an over-force or a collision failing now is attributed to, from the external
    /// torque estimate, the joints' speeds and the last command ([`attribute`]).
    fn attribution(&self) -> Attribution {
        let (tau, v) = (self.monitor.external_torque(), self.monitor.window_speed());
        let mut joints = [JointInteraction {
            tau_ext: 0.0,
            speed: 0.0,
            reference_speed: 0.0,
            saturated: false,
            significant: f64::MAX,
        }; MAX_JOINTS];
        for (j, p) in self.params.iter().enumerate() {
            joints[j] = JointInteraction {
                tau_ext: tau[j],
                speed: v[j],
                reference_speed: self.command_qd_ref[j],
                saturated: self.command_saturated[j],
                significant: p.collision_soft,
            };
        }
        attribute(
            &joints[..self.params.len()],
            self.limits.attribution_still_speed,
        )
    }

    /// Begins a category 1 fault stop for `cause`: the controlled stop (continuing one under
    /// way, so that its supervision keeps its timeline), then the compliant hold. If the relay
    /// never closed (an enable accepted since the last output) there is nothing to stop: Fault.
    fn begin_fault_stop(&mut self, cause: Latched, now_ns: u64, cycle: &mut CycleVerdicts) {
        if !self.relay_closed {
            self.phase = Phase::Fault(cause);
            cycle.text = cause.code.description();
            return;
        }
        let stop = match self.phase {
            Phase::Stopping(stop) => Stop {
                then: AfterStop::Hold,
                soft: false,
                ..stop
            },
            _ => self.new_stop(now_ns, AfterStop::Hold, false),
        };
        self.phase = Phase::FaultStop(FaultStop {
            cause,
            step: FaultStep::Stopping(stop),
        });
        cycle.text = fault_stop_text(cause.code);
        cycle.fault_stop_began = true;
    }

    /// The steps of a category 1 fault stop: the stop ends in the compliant hold; the hold,
    /// once it has lasted `fault_hold_min_ms` and with the dead-man held, begins the lowering
    /// (released, the arm stays held: no motion without the enabling device); the dead-man
    /// released while lowering stops and holds again; at rest the relay opens and the cause
    /// stays latched (Fault).
    fn advance_fault_stop(
        &mut self,
        fs: FaultStop,
        now_ns: u64,
        deadman: bool,
        cycle: &mut CycleVerdicts,
    ) {
        let step = match fs.step {
            FaultStep::Stopping(_) => match cycle.stop_complete {
                Some(_) => {
                    cycle.text = "category 1 stop: at rest, held compliantly";
                    FaultStep::Holding(Hold {
                        start_ns: now_ns,
                        q: *self.monitor.position(),
                    })
                }
                None => return,
            },
            FaultStep::Holding(hold) => {
                if !(deadman
                    && now_ns.saturating_sub(hold.start_ns) >= self.limits.fault_hold_min_ns)
                {
                    return;
                }
                cycle.text = "category 1 stop: dead-man held, lowering to the rest posture";
                FaultStep::Lowering(Lowering { start_ns: now_ns })
            }
            FaultStep::Lowering(_) if cycle.lowered => {
                self.phase = Phase::Fault(fs.cause);
                cycle.text = fault_stop_done_text(fs.cause.code);
                return;
            }
            FaultStep::Lowering(_) if !deadman => {
                cycle.text = "category 1 stop: dead-man released, stop and hold again";
                FaultStep::Stopping(self.new_stop(now_ns, AfterStop::Hold, false))
            }
            FaultStep::Lowering(_) => return,
        };
        self.phase = Phase::FaultStop(FaultStop { step, ..fs });
    }

    /// Soft overspeed [18] while enabled: a pause (controlled stop, then the posture held with
    /// power on, category 2); the SOFT_LIMIT alarm shows during the stop and the transition
    /// says why. Opening the relay would drop a raised arm.
    fn pause_on_soft_overspeed(&mut self, now_ns: u64, cycle: &mut CycleVerdicts) {
        if cycle.soft_overspeed && self.phase == Phase::Enabled && cycle.relay_phase {
            self.begin_stop(now_ns, AfterStop::Hold, true);
            cycle.text = if matches!(self.phase, Phase::Stopping(_)) {
                "soft overspeed: controlled stop, then the posture is held"
            } else {
                "soft overspeed before the relay closed"
            };
        }
    }

    /// Whether the arm is at rest, from the supervisor's own encoder speeds (reset and enable
    /// need it).
    fn watch_rest(&mut self, now_ns: u64, cycle: &CycleVerdicts) {
        self.rest.observe(
            now_ns,
            cycle.raw_fresh,
            self.monitor.window_speed(),
            self.params.len(),
            self.limits.rest_speed,
        );
    }

    /// A fresh press of the dead-man (release seen, then held): an enable uses it up, and a
    /// fault entered in this step makes the next enable need another.
    fn track_deadman_press(&mut self, cycle: &CycleVerdicts) {
        if matches!(self.phase, Phase::Fault(_)) && cycle.from != SafetyState::Fault {
            self.press.consume();
        }
        let held = self.monitor.inputs() & input_bits::DEADMAN_HELD != 0;
        self.press.observe(cycle.raw_fresh, held);
    }

    /// Readiness: Ready only while an enable would be accepted but for the dead-man's press
    /// (every service alive, fresh and referenced, no check failing, the arm at rest, ...),
    /// else Off; the status's `enable_blocked` says why.
    fn settle_readiness(&mut self, cycle: &mut CycleVerdicts) {
        match self.phase {
            Phase::Off if self.enable_refusal(&cycle.fails).is_none() => {
                self.phase = Phase::Ready;
                cycle.text = "every service alive and fresh, estimator and own reference done, \
                              no check failing, the arm at rest";
            }
            Phase::Ready => {
                if let Some(refusal) = self.enable_refusal(&cycle.fails) {
                    self.phase = Phase::Off;
                    cycle.text = not_ready_text(refusal.reason);
                }
            }
            _ => {}
        }
    }

    /// The rest of the state machine: the dead-man (its release stops an enabled robot and
    /// turns a stop or a lowering into a hold: no motion without it), and the ends of a stop
    /// and a lowering. A hold never ends by itself (its timeout is an alarm).
    fn advance_state(&mut self, now_ns: u64, cycle: &mut CycleVerdicts) {
        let deadman = self.monitor.inputs() & input_bits::DEADMAN_HELD != 0;
        match self.phase {
            Phase::Enabled if !deadman => {
                self.begin_stop(now_ns, AfterStop::Hold, false);
                cycle.text = if matches!(self.phase, Phase::Stopping(_)) {
                    "dead-man released: controlled stop, then the posture is held"
                } else {
                    "dead-man released before the relay closed"
                };
            }
            Phase::Stopping(mut stop) => {
                // The dead-man not held during a stop that would lower the arm: the therapist
                // wants no motion, so the stop ends in a hold (rest or disable with the
                // dead-man held lowers it then).
                if !deadman && stop.then == AfterStop::Lower {
                    stop.then = AfterStop::Hold;
                    self.phase = Phase::Stopping(stop);
                    cycle.text = "dead-man released during the stop: the posture will be held";
                }
                if let Some(why) = cycle.stop_complete {
                    match stop.then {
                        AfterStop::Hold => self.begin_hold(now_ns),
                        AfterStop::Lower => self.begin_lowering(now_ns),
                    }
                    cycle.text = why;
                }
            }
            Phase::Lowering(_) if cycle.lowered => {
                // Ready, or Off while the arm settles (readiness).
                self.phase = Phase::Ready;
                cycle.text = "lowered to the rest posture: relay opened";
            }
            // The dead-man not held while lowering (its level: every lowering starts with it
            // held): motion stops, the posture is held (category 2); rest or disable with the
            // dead-man held lowers again.
            Phase::Lowering(_) if !deadman => {
                self.begin_stop(now_ns, AfterStop::Hold, false);
                cycle.text =
                    "dead-man released while lowering: controlled stop, then the posture is held";
            }
            Phase::FaultStop(fs) => self.advance_fault_stop(fs, now_ns, deadman, cycle),
            Phase::Off
            | Phase::Ready
            | Phase::Enabled
            | Phase::Holding(_)
            | Phase::Lowering(_)
            | Phase::Fault(_) => {}
        }
    }

    /// The relay command follows the new state; the cycle's failing checks are kept for
    /// requests until the next step; the header of this cycle's outputs takes the next
    /// sequence number.
    fn close_cycle(
        &mut self,
        raw: Option<&RawSensors>,
        now_ns: u64,
        cycle: &CycleVerdicts,
    ) -> Header {
        self.relay_closed = self.phase.relay_closed();
        self.last_fails = cycle.fails;
        let header = Header {
            seq: self.seq,
            source_seq: raw.map_or(0, |r| r.header.seq),
            t_ns: now_ns,
            instance: self.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.seq += 1;
        header
    }

    /// The safety status of this cycle: state, latched fault, relay, inputs, the services
    /// alive, every failing check, the alarms (recorder, soft limits) and the last sequence
    /// number of every stream.
    fn fill_status(&self, header: Header, cycle: &CycleVerdicts) -> SafetyStatus {
        let mut status = SafetyStatus::zeroed();
        status.header = header;
        let fault = self.phase.latched();
        status.state = self.phase.state().as_u32();
        status.fault = fault.code.as_u32();
        status.fault_joint = fault.joint;
        status.relay_closed = u32::from(self.relay_closed);
        status.inputs = self.monitor.inputs();
        for (fresh, id) in [
            (cycle.raw_fresh, ServiceId::Io),
            (cycle.est_fresh, ServiceId::Estimator),
            (cycle.cmd_fresh, ServiceId::Controller),
        ] {
            if fresh {
                status.services_alive |= 1 << id.as_u32();
            }
        }
        status.failing_checks = cycle.fails.bits();
        status.foreign_pid = self.shell.foreign_publisher().unwrap_or(0);
        if !self.recorder_ok {
            status.alarms |= alarm_bits::RECORDER;
        }
        let soft_stop = matches!(self.phase, Phase::Stopping(stop) if stop.soft);
        if self.soft_active || self.soft_overspeed || soft_stop {
            status.alarms |= alarm_bits::SOFT_LIMIT;
        }
        if self.phase.fault_stop().is_some() {
            status.alarms |= alarm_bits::FAULT_STOP;
        }
        if self.shell.clients_exhausted() {
            status.alarms |= alarm_bits::OPERATOR_CLIENTS_EXHAUSTED;
        }
        if let Phase::Holding(hold) = self.phase
            && header.t_ns.saturating_sub(hold.start_ns) >= self.limits.max_hold_ns
        {
            status.alarms |= alarm_bits::HOLD_TIMEOUT;
        }
        let blocked = match self.phase {
            Phase::Enabled => None,
            _ => self.enable_refusal(&cycle.fails),
        };
        if let Some(refusal) = blocked {
            status.enable_blocked = refusal.reason.as_u32();
            status.enable_blocked_joint = refusal.joint;
        }
        status.fault_value = fault.value;
        status.fault_t_ns = fault.t_ns;
        let mut last_seq = [0u64; SERVICE_COUNT];
        last_seq[ServiceId::Io.as_u32() as usize] = self.raw_stream.last_seq();
        last_seq[ServiceId::Estimator.as_u32() as usize] = self.estimate_stream.last_seq();
        last_seq[ServiceId::Controller.as_u32() as usize] = self.command_stream.last_seq();
        last_seq[ServiceId::Supervisor.as_u32() as usize] = header.seq;
        status.last_seq = last_seq;
        status
    }

    /// The outputs: relay command, the watchdog pulse (the last thing a complete check cycle
    /// does, so that a supervisor stuck before it lets the watchdog trip), the watchdog's
    /// reset line, high for a few cycles after an accepted reset, whose grace then runs down,
    /// and the fault-latch line, high in Fault, which the safety relay latches until that
    /// reset (so the hardware keeps every latched fault, whatever happens to the state file).
    fn pulse_outputs(&mut self, header: Header) -> SafetyOutputs {
        self.watchdog_count += 1;
        if self.watchdog_count >= self.limits.watchdog_toggle_cycles {
            self.watchdog_count = 0;
            self.watchdog_level ^= 1;
        }
        let outputs = SafetyOutputs {
            header,
            relay_close: u32::from(self.relay_closed),
            watchdog_level: self.watchdog_level,
            watchdog_reset: u32::from(self.watchdog_reset_cycles > 0),
            fault_latch: u32::from(matches!(self.phase, Phase::Fault(_))),
        };
        self.watchdog_reset_cycles = self.watchdog_reset_cycles.saturating_sub(1);
        self.watchdog_latch_grace = self.watchdog_latch_grace.saturating_sub(1);
        outputs
    }

    /// The state this step ends in (requests until the next step are judged against it) and
    /// the transition for the log, if the state differs from the last step's.
    fn report_transition(&mut self, cycle: &CycleVerdicts) -> Option<Transition> {
        let to = self.phase.state();
        self.state_after_step = to;
        let from = cycle.from;
        // The fault's fields are NO_FAULT's outside Fault.
        let fault = self.phase.latched();
        (to != from || cycle.fault_stop_began).then_some(Transition {
            from,
            to,
            fault: fault.code,
            fault_joint: fault.joint,
            fault_value: fault.value,
            text: cycle.text,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests;
