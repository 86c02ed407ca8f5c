//! The fault campaign: every row of the fault catalogue (SAFETY.md) run against a
//! fresh simulated stack in lockstep, with the reaction, its time in plant time and the arm's
//! true motion measured from the ground truth.
//!
//! Each row starts the real binaries with their own iceoryx2 prefix and root, enables the robot
//! with the dead-man held, starts a trajectory, and places the fault on an exact cycle (plant
//! time), so the figures are deterministic. "Visible" is the first cycle whose samples carry
//! the fault (for a killed process: the first cycle its output is missing); "reaction" the
//! first cycle in which the plant has no motor power (relay open or every amplifier off), or
//! the stated soft reaction.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use exo_config::{LoadedConfig, StackConfig};
use ipc_types::{
    ControlMode, FaultCode, GroundTruth, MAX_JOINTS, PlantFault, SafetyState, ServiceId,
    command_flag_bits, io_flag_bits, tamper::tamper_kind, tamper::tamper_stream, truth_bits,
};
use serde::Serialize;

use crate::faults::{FaultSpec, Injection, inject};
use crate::link::Link;
use crate::session::{Deployment, Folder, Recorded, Session};
use crate::stack::{ProcessSignal, RECORDER, SIM_SERVICES, SIM_SERVICES_RECORDED};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Wall-clock bound of any single wait (a stack that does not come up, a plant that stalls).
const WAIT: Duration = Duration::from_secs(60);
/// Plant time from the start of the move to the fault: the arm is moving at speed then.
const FAULT_AFTER_S: f64 = 0.6;

/// The descent after power-off is observed for at most this much plant time: a few seconds is
/// long enough for an unbraked arm to reach its end stop and short enough for CI.
pub const DESCENT_MAX_NS: u64 = 3_000_000_000;
/// And for at most this much wall clock: with io or the supervisor gone the lockstep plant
/// advances only after a timeout per cycle (the descent is then reported as not at rest).
const DESCENT_MAX_WALL: Duration = Duration::from_secs(10);
/// The arm is at rest when every joint is slower than this ...
pub const REST_SPEED_DEG_S: f64 = 0.5;
/// ... for this long.
pub const REST_HOLD_NS: u64 = 200_000_000;

/// What the arm did after motor power went off at `t_off`.
#[derive(Debug, Clone, Default, PartialEq)]
struct Descent {
    joint_deg: Vec<f64>,
    joint_peak_deg_s: Vec<f64>,
    end_stop_impact_deg_s: Option<f64>,
    at_rest: bool,
}

/// The descent in `truth` from `t_off` on, for the joints' end stops `stops` (rad or m).
fn descent(truth: &[GroundTruth], t_off: u64, stops: &[(f64, f64)]) -> Descent {
    let dof = stops.len();
    let after: Vec<&GroundTruth> = truth.iter().filter(|t| t.header.t_ns >= t_off).collect();
    let mut d = Descent {
        joint_deg: vec![0.0; dof],
        joint_peak_deg_s: vec![0.0; dof],
        ..Descent::default()
    };
    let Some(first) = after.first() else {
        return d;
    };
    let beyond = |t: &GroundTruth, j: usize| t.q[j] <= stops[j].0 || t.q[j] >= stops[j].1;
    let mut still_since: Option<u64> = None;
    for (i, t) in after.iter().enumerate() {
        for j in 0..dof {
            d.joint_deg[j] = d.joint_deg[j].max((t.q[j] - first.q[j]).abs() / DEG);
            d.joint_peak_deg_s[j] = d.joint_peak_deg_s[j].max(t.qd[j].abs() / DEG);
            // Reaching a stop: the speed in the last cycle before contact or the first in it.
            if i > 0 && beyond(t, j) && !beyond(after[i - 1], j) {
                let v = after[i - 1].qd[j].abs().max(t.qd[j].abs()) / DEG;
                d.end_stop_impact_deg_s = Some(d.end_stop_impact_deg_s.map_or(v, |w| w.max(v)));
            }
        }
        let still = (0..dof).all(|j| t.qd[j].abs() / DEG < REST_SPEED_DEG_S);
        still_since = if still {
            still_since.or(Some(t.header.t_ns))
        } else {
            None
        };
        if still_since.is_some_and(|s| t.header.t_ns >= s + REST_HOLD_NS) {
            d.at_rest = true;
        }
    }
    d
}

/// One row's outcome, as `exoctl campaign --json` prints it.
#[derive(Debug, Clone, Serialize)]
pub struct RowResult {
    /// Catalogue row and variant, e.g. "6b".
    pub row: String,
    /// What was injected.
    pub fault: String,
    /// The check that caught it, or false.
    pub detected: bool,
    /// The latched fault or the flag that showed the reaction.
    pub detection: Option<String>,
    /// What happened, in words.
    pub reaction: String,
    /// Plant time from the first cycle the fault was visible to the reaction.
    pub reaction_ms: Option<f64>,
    pub budget_ms: Option<f64>,
    /// Largest true joint motion from the fault becoming visible to the reaction (for rows
    /// without a stop: over the observation window).
    pub excursion_deg: f64,
    /// The descent after power-off (ground truth, from the cycle motor power went off until the
    /// arm is at rest or [`DESCENT_MAX_NS`] of plant time): largest travel of the worst joint;
    /// None if power stayed on.
    pub descent_deg: Option<f64>,
    /// Peak speed of the worst joint over the descent.
    pub descent_peak_deg_s: Option<f64>,
    /// Travel per joint over the descent (empty if power stayed on).
    pub descent_joint_deg: Vec<f64>,
    /// Peak speed per joint over the descent.
    pub descent_joint_peak_deg_s: Vec<f64>,
    /// Fastest speed at which a joint reached an end stop during the descent; None if none did.
    pub end_stop_impact_deg_s: Option<f64>,
    /// The arm came to rest within the observation (all joints slower than
    /// [`REST_SPEED_DEG_S`] for [`REST_HOLD_NS`]).
    pub descent_at_rest: bool,
    /// Every amplifier current in every cycle was finite and within the joint's limit.
    pub amplifier_safe: bool,
    pub pass: bool,
    /// Why it failed, or remarks.
    pub note: String,
}

impl RowResult {
    /// A row's result before anything was measured: not detected, not passed, no descent.
    fn unmeasured(spec: &RowSpec, amplifier_safe: bool, note: String) -> Self {
        Self {
            row: spec.id.into(),
            fault: spec.what.into(),
            detected: false,
            detection: None,
            reaction: String::new(),
            reaction_ms: None,
            budget_ms: spec.budget_ms,
            excursion_deg: 0.0,
            descent_deg: None,
            descent_peak_deg_s: None,
            descent_joint_deg: Vec::new(),
            descent_joint_peak_deg_s: Vec::new(),
            end_stop_impact_deg_s: None,
            descent_at_rest: false,
            amplifier_safe,
            pass: false,
            note,
        }
    }
}

/// What the row expects.
#[derive(Debug, Clone, Copy)]
enum Expect {
    /// Motor power gone within the budget, one of these faults latched (empty: any, e.g. the
    /// supervisor itself is gone).
    Cat0(&'static [FaultCode]),
    /// A pause (category 2): state Stopping, then Holding within the budget (it covers the
    /// whole stop), motor power on and no fault to the end of the observation.
    Pause,
    /// A controlled stop begun within the budget (soft limit), power off later.
    SoftStop,
    /// The controller shows this command flag within the budget; the robot stays enabled.
    Flag(u32),
    /// The robot stays enabled and powered over the observation window.
    NoStop,
    /// The recorder alarm within the budget, the robot staying enabled (row 24).
    Alarm,
}

/// How the fault is produced.
#[derive(Debug, Clone, Copy)]
enum Trigger {
    Inject {
        fault: FaultSpec,
        joint: u32,
        magnitude: f64,
        duration_s: f64,
        count: u32,
    },
    Signal {
        service: ServiceId,
        signal: ProcessSignal,
    },
    /// A second instance of the binary, which must be refused.
    Rogue(ServiceId),
    /// The virtual patient pushes with this torque (Nm) on the joint.
    PatientPush { joint: u32, torque_nm: f64 },
    /// The arm is brought a few degrees inside the joint's upper soft limit, the controller
    /// made transparent, and the patient pushes towards the limit with this torque (Nm).
    PushAtSoftLimit { joint: u32, torque_nm: f64 },
    /// The stack runs with the joint's soft upper limit narrowed to `soft_max_deg` (a
    /// patient's range well inside the robot's) and the supervisor's patient margin
    /// `margin_deg`; the arm is brought 1 deg inside the soft limit, and then the controller's
    /// command stream carries a constant `current_a` on the joint (a controller driving the
    /// arm out of the patient's range, slower than the therapy speed limit).
    PastPatientRange {
        joint: u32,
        soft_max_deg: f64,
        margin_deg: f64,
        current_a: f64,
    },
    /// A persistent fault, then reset attempts while it persists (row 25).
    ResetWhilePersisting,
    /// A service killed, restarted, and the relay watched (row 27).
    RestartedService(ServiceId),
    /// Welded relay, then a fault that needs the relay open (row 23).
    WeldedRelay,
    /// CLOCK_REALTIME of every service jumps back a day and then forward (libfaketime), then an
    /// encoder jump must still be caught in time (row 12).
    ClockJump,
    /// The recorder is killed during a session with the recording policy on (row 24): no stop,
    /// the alarm within the budget, and no new enable until a recorder runs again.
    RecorderKilled,
}

/// libfaketime, which fakes CLOCK_REALTIME for the processes it is preloaded into (Debian
/// package faketime).
const FAKETIME_LIB: &str = "/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1";
/// Plant time from the first clock jump to the encoder fault that must still be caught.
const CLOCK_JUMP_CHECK_S: f64 = 0.6;

/// When the fault counts as visible.
#[derive(Debug, Clone, Copy)]
enum Visible {
    /// The first cycle at or after the injection time.
    AtInjection,
    /// The first cycle io reports the command missing.
    CommandMissed,
    /// The first cycle the plant got no amplifier output.
    IoOutputMissing,
    /// The first cycle the plant got no relay/watchdog output.
    SupervisorOutputMissing,
    /// The first cycle a joint's true speed exceeds this fraction of its maximum speed.
    SpeedAbove(f64),
    /// The first cycle the trailing one-second window holds more than this many misses.
    MissesInWindow(usize),
    /// The first cycle the relay was commanded open (and the weld keeps it closed).
    RelayCommandedOpen,
    /// The first cycle the joint's true position is beyond its soft range of motion.
    SoftRomCrossed(usize),
    /// The first cycle a joint's true speed exceeds its therapy speed times
    /// `supervisor.therapy_speed_factor`.
    TherapySpeedAbove,
    /// The first cycle the joint's true position is beyond the patient's range the supervisor
    /// judges: the soft range of motion plus `supervisor.patient_rom_margin_deg`.
    PatientRomCrossed(usize),
}

#[derive(Debug, Clone, Copy)]
struct RowSpec {
    id: &'static str,
    what: &'static str,
    budget_ms: Option<f64>,
    trigger: Trigger,
    visible: Visible,
    expect: Expect,
    mode: ControlMode,
    /// The row tests the robot's own speed limits: the patient's therapy speed limit (which
    /// may be the tighter one and catch the runaway first, row 18c) is lifted out of reach.
    robot_speed_limits_only: bool,
}

fn plant(fault: PlantFault, joint: u32, magnitude: f64, duration_s: f64) -> Trigger {
    Trigger::Inject {
        fault: FaultSpec::Plant(fault),
        joint,
        magnitude,
        duration_s,
        count: 0,
    }
}

fn message(
    service: ServiceId,
    stream: u32,
    kind: u32,
    joint: u32,
    magnitude: f64,
    count: u32,
) -> Trigger {
    Trigger::Inject {
        fault: FaultSpec::Message {
            service,
            stream,
            kind,
        },
        joint,
        magnitude,
        duration_s: 0.0,
        count,
    }
}

fn row(
    id: &'static str,
    what: &'static str,
    budget_ms: Option<f64>,
    trigger: Trigger,
    visible: Visible,
    expect: Expect,
) -> RowSpec {
    RowSpec {
        id,
        what,
        budget_ms,
        trigger,
        visible,
        expect,
        mode: ControlMode::Trajectory,
        robot_speed_limits_only: false,
    }
}

/// The catalogue, row by row (numbers as in SAFETY.md).
fn catalogue() -> Vec<RowSpec> {
    use ControlMode as M;
    use FaultCode as F;
    use ProcessSignal::{Kill, Stop};
    use ServiceId as S;
    use Visible as V;
    use tamper_kind as K;
    const P: u32 = tamper_stream::PRIMARY;
    const SEC: u32 = tamper_stream::SECONDARY;
    const CONTROLLER_GONE: &[FaultCode] =
        &[F::ControllerStale, F::DeadlineMisses, F::SequenceFault];
    const IO_GONE: &[FaultCode] = &[F::IoStale, F::SequenceFault, F::DeadlineMisses];
    const ESTIMATOR_GONE: &[FaultCode] = &[
        F::EstimatorStale,
        F::ControllerStale,
        F::DeadlineMisses,
        F::SequenceFault,
    ];
    const INVALID: &[FaultCode] = &[F::InvalidSample, F::CommandInvalid];
    const SEQUENCE: &[FaultCode] = &[
        F::SequenceFault,
        F::ControllerStale,
        F::IoStale,
        F::EstimatorStale,
        F::DeadlineMisses,
    ];
    let inject = |fault: FaultSpec| Trigger::Inject {
        fault,
        joint: 0,
        magnitude: 0.0,
        duration_s: 0.0,
        count: 0,
    };
    let mut rows = vec![
        row(
            "1",
            "e-stop pressed",
            Some(10.0),
            inject(FaultSpec::Estop),
            V::AtInjection,
            Expect::Cat0(&[F::EstopPressed]),
        ),
        row(
            "2",
            "dead-man released",
            Some(200.0),
            inject(FaultSpec::DeadmanRelease),
            V::AtInjection,
            Expect::Pause,
        ),
        row(
            "3a",
            "supervisor SIGKILL",
            Some(30.0),
            Trigger::Signal {
                service: ServiceId::Supervisor,
                signal: Kill,
            },
            V::SupervisorOutputMissing,
            Expect::Cat0(&[]),
        ),
        row(
            "3b",
            "supervisor SIGSTOP",
            Some(30.0),
            Trigger::Signal {
                service: ServiceId::Supervisor,
                signal: Stop,
            },
            V::SupervisorOutputMissing,
            Expect::Cat0(&[]),
        ),
        row(
            "4",
            "supervisor stuck in a loop",
            Some(30.0),
            message(S::Supervisor, P, K::HANG, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(&[]),
        ),
        row(
            "5a",
            "watchdog pulses too fast",
            Some(30.0),
            message(S::Supervisor, SEC, K::PULSE_FAST, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(&[F::WatchdogTripped]),
        ),
        row(
            "5b",
            "watchdog line stuck",
            Some(30.0),
            plant(PlantFault::WatchdogLineStuck, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::WatchdogTripped]),
        ),
        row(
            "6a",
            "controller SIGKILL",
            Some(10.0),
            Trigger::Signal {
                service: ServiceId::Controller,
                signal: Kill,
            },
            V::CommandMissed,
            Expect::Cat0(CONTROLLER_GONE),
        ),
        row(
            "6b",
            "controller SIGSTOP (hung)",
            Some(10.0),
            Trigger::Signal {
                service: ServiceId::Controller,
                signal: Stop,
            },
            V::CommandMissed,
            Expect::Cat0(CONTROLLER_GONE),
        ),
        row(
            "6c",
            "controller stuck in a loop",
            Some(10.0),
            message(S::Controller, P, K::HANG, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(CONTROLLER_GONE),
        ),
        row(
            "6d",
            "controller output frozen (same sample again)",
            Some(10.0),
            message(S::Controller, P, K::FREEZE, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(CONTROLLER_GONE),
        ),
        row(
            "6e",
            "controller alive but silent",
            Some(10.0),
            message(S::Controller, P, K::SILENCE, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(CONTROLLER_GONE),
        ),
        row(
            "7a",
            "io SIGKILL",
            Some(10.0),
            Trigger::Signal {
                service: ServiceId::Io,
                signal: Kill,
            },
            V::IoOutputMissing,
            Expect::Cat0(IO_GONE),
        ),
        row(
            "7b",
            "io SIGSTOP (hung)",
            Some(10.0),
            Trigger::Signal {
                service: ServiceId::Io,
                signal: Stop,
            },
            V::IoOutputMissing,
            Expect::Cat0(IO_GONE),
        ),
        row(
            "7c",
            "io stuck in a loop",
            Some(10.0),
            message(S::Io, P, K::HANG, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(IO_GONE),
        ),
        row(
            "8a",
            "estimator SIGKILL",
            Some(10.0),
            Trigger::Signal {
                service: ServiceId::Estimator,
                signal: Kill,
            },
            V::CommandMissed,
            Expect::Cat0(ESTIMATOR_GONE),
        ),
        row(
            "8b",
            "estimator SIGSTOP (hung)",
            Some(10.0),
            Trigger::Signal {
                service: ServiceId::Estimator,
                signal: Stop,
            },
            V::CommandMissed,
            Expect::Cat0(ESTIMATOR_GONE),
        ),
        row(
            "8c",
            "estimator output frozen",
            Some(10.0),
            message(S::Estimator, P, K::FREEZE, 0, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(ESTIMATOR_GONE),
        ),
        row(
            "9a",
            "NaN in a raw sample",
            Some(5.0),
            message(S::Io, P, K::NAN, 0, 0.0, 1),
            V::AtInjection,
            Expect::Cat0(INVALID),
        ),
        row(
            "9b",
            "NaN in an estimate",
            Some(5.0),
            message(S::Estimator, P, K::NAN, 0, 0.0, 1),
            V::AtInjection,
            Expect::Cat0(INVALID),
        ),
        row(
            "9c",
            "NaN in a command",
            Some(5.0),
            message(S::Controller, P, K::NAN, 1, 0.0, 1),
            V::AtInjection,
            Expect::Cat0(INVALID),
        ),
        row(
            "9d",
            "infinity in a command",
            Some(5.0),
            message(S::Controller, P, K::INF, 1, 0.0, 1),
            V::AtInjection,
            Expect::Cat0(INVALID),
        ),
        row(
            "9e",
            "huge value in an estimate",
            Some(5.0),
            message(S::Estimator, P, K::HUGE, 0, 1.0e9, 1),
            V::AtInjection,
            Expect::Cat0(INVALID),
        ),
        row(
            "9f",
            "NaN in io's amplifier output (the amplifier refuses it)",
            Some(5.0),
            message(S::Io, SEC, K::NAN, 1, 0.0, 0),
            V::AtInjection,
            Expect::Cat0(&[F::AmplifierFault]),
        ),
        row(
            "10a",
            "3 deadline misses in a row",
            Some(10.0),
            message(S::Controller, P, K::SKIP, 0, 0.0, 3),
            V::AtInjection,
            Expect::Cat0(&[F::DeadlineMisses, F::ControllerStale]),
        ),
        row(
            "10b",
            "deadline misses above 2 % in 1 s",
            Some(10.0),
            message(S::Controller, P, K::SKIP_EVERY, 0, 0.0, 40),
            V::MissesInWindow(20),
            Expect::Cat0(&[F::DeadlineMisses]),
        ),
        row(
            "11a",
            "one replayed command",
            None,
            message(S::Controller, P, K::REPLAY, 0, 0.0, 1),
            V::AtInjection,
            Expect::NoStop,
        ),
        row(
            "11b",
            "three stale commands in a row",
            Some(5.0),
            message(S::Controller, P, K::REPLAY, 0, 0.0, 3),
            V::AtInjection,
            Expect::Cat0(SEQUENCE),
        ),
        row(
            "11c",
            "one reordered pair of raw samples",
            None,
            message(S::Io, P, K::REORDER, 0, 0.0, 2),
            V::AtInjection,
            Expect::NoStop,
        ),
        row(
            "11d",
            "three stale raw samples in a row",
            Some(5.0),
            message(S::Io, P, K::STALE, 0, 0.05, 3),
            V::AtInjection,
            Expect::Cat0(SEQUENCE),
        ),
        row(
            "12",
            "CLOCK_REALTIME jumps a day back and forward, then an encoder jump",
            Some(5.0),
            Trigger::ClockJump,
            V::AtInjection,
            Expect::Cat0(&[F::EncoderJump]),
        ),
        row(
            "13",
            "encoder count jump",
            Some(5.0),
            plant(PlantFault::EncoderJump, 0, 1_000.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::EncoderJump]),
        ),
        row(
            "14a",
            "encoder drift",
            Some(20.0),
            plant(PlantFault::EncoderDrift, 0, 60_000.0, 0.0),
            V::AtInjection,
            // A drift of 60 000 counts/s reads as 4.3 rad/s, over the hard speed limit; while
            // the arm moves the same way the potentiometer's motion confirms it, and which of
            // these checks latches first within the same few cycles depends on where in the
            // move the drift starts.
            Expect::Cat0(&[
                F::EncoderPotMismatch,
                F::EstimatorVerdict,
                F::EncoderJump,
                F::Collision,
                F::Overspeed,
            ]),
        ),
        row(
            "14b",
            "potentiometer drift",
            Some(20.0),
            plant(PlantFault::PotDrift, 0, 5.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::EncoderPotMismatch, F::EstimatorVerdict]),
        ),
        row(
            "15a",
            "potentiometer open",
            Some(5.0),
            plant(PlantFault::PotOpen, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::PotRail]),
        ),
        row(
            "15b",
            "potentiometer shorted",
            Some(5.0),
            plant(PlantFault::PotShort, 3, 0.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::PotRail]),
        ),
        row(
            "16a",
            "encoder stuck",
            Some(60.0),
            plant(PlantFault::EncoderStuck, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[
                F::SensorStuck,
                F::EncoderPotMismatch,
                F::EstimatorVerdict,
                F::Collision,
            ]),
        ),
        row(
            "16b",
            "F/T sensor stuck",
            Some(60.0),
            plant(PlantFault::FtStuck, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::SensorStuck]),
        ),
        row(
            "17a",
            "over-force at the cuff (hard)",
            Some(10.0),
            Trigger::PatientPush {
                joint: 3,
                torque_nm: 40.0,
            },
            V::AtInjection,
            Expect::Cat0(&[F::OverForce, F::Collision]),
        ),
        RowSpec {
            mode: M::Transparent,
            ..row(
                "17b",
                "patient pushing above the soft force limit",
                Some(10.0),
                Trigger::PatientPush {
                    joint: 3,
                    torque_nm: 6.0,
                },
                V::AtInjection,
                Expect::Flag(command_flag_bits::YIELDING),
            )
        },
        RowSpec {
            robot_speed_limits_only: true,
            ..row(
                "18a",
                "overspeed above the soft limit (a runaway command)",
                Some(5.0),
                message(S::Controller, P, K::HUGE, 3, 6.0, 0),
                V::SpeedAbove(1.05),
                Expect::SoftStop,
            )
        },
        RowSpec {
            robot_speed_limits_only: true,
            ..row(
                "18b",
                "overspeed above the hard limit",
                Some(5.0),
                message(S::Controller, P, K::HUGE, 3, 10.0, 0),
                V::SpeedAbove(1.2),
                Expect::Cat0(&[
                    F::Overspeed,
                    F::StopTooSlow,
                    F::Collision,
                    F::CurrentNotTracking,
                ]),
            )
        },
        row(
            "18c",
            "a runaway command above the patient's therapy speed limit",
            Some(5.0),
            message(S::Controller, P, K::HUGE, 0, 10.0, 0),
            V::TherapySpeedAbove,
            Expect::Cat0(&[F::TherapyOverspeed]),
        ),
        RowSpec {
            mode: M::Transparent,
            ..row(
                "19",
                "patient pushes to the soft range-of-motion limit",
                Some(5.0),
                Trigger::PushAtSoftLimit {
                    joint: 3,
                    torque_nm: 1.5,
                },
                V::SoftRomCrossed(3),
                Expect::Flag(command_flag_bits::AT_SOFT_LIMIT),
            )
        },
        row(
            "19b",
            "command stream drives a joint past the patient's range",
            Some(5.0),
            Trigger::PastPatientRange {
                joint: 3,
                soft_max_deg: 90.0,
                margin_deg: 5.0,
                current_a: 2.0,
            },
            V::PatientRomCrossed(3),
            Expect::Cat0(&[F::PatientRange]),
        ),
        row(
            "20",
            "command over the current limit",
            Some(2.0),
            message(S::Controller, P, K::HUGE, 1, 1.0e3, 1),
            V::AtInjection,
            Expect::Cat0(&[F::CommandInvalid]),
        ),
        row(
            "21",
            "current not tracking (amplifier runaway)",
            Some(20.0),
            plant(PlantFault::AmpRunaway, 3, 0.5, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::CurrentNotTracking, F::Overcurrent, F::Collision]),
        ),
        row(
            "22",
            "amplifier fault input",
            Some(5.0),
            plant(PlantFault::AmpFault, 1, 0.0, 0.0),
            V::AtInjection,
            Expect::Cat0(&[F::AmplifierFault]),
        ),
        row(
            "23",
            "relay contacts welded",
            Some(50.0),
            Trigger::WeldedRelay,
            V::RelayCommandedOpen,
            Expect::Cat0(&[F::RelayWelded, F::EncoderJump]),
        ),
        row(
            "24",
            "recorder killed during a session (recording required)",
            Some(1000.0),
            Trigger::RecorderKilled,
            V::AtInjection,
            Expect::Alarm,
        ),
        row(
            "25",
            "reset while the fault persists",
            None,
            Trigger::ResetWhilePersisting,
            V::AtInjection,
            Expect::Cat0(&[F::PotRail]),
        ),
        row(
            "26a",
            "second controller publishing commands",
            None,
            Trigger::Rogue(ServiceId::Controller),
            V::AtInjection,
            Expect::NoStop,
        ),
        row(
            "26b",
            "second supervisor publishing safety status",
            None,
            Trigger::Rogue(ServiceId::Supervisor),
            V::AtInjection,
            Expect::NoStop,
        ),
        row(
            "27",
            "a restarted service",
            Some(10.0),
            Trigger::RestartedService(ServiceId::Estimator),
            V::CommandMissed,
            Expect::Cat0(&[
                F::EstimatorStale,
                F::ControllerStale,
                F::DeadlineMisses,
                F::SequenceFault,
                F::ServiceRestarted,
            ]),
        ),
        row(
            "28c",
            "collision between the observer's and the cuff force's hard limits",
            Some(20.0),
            plant(PlantFault::ExternalTorque, 3, 20.0, 0.2),
            V::AtInjection,
            Expect::Cat0(&[F::Collision]),
        ),
        row(
            "28a",
            "collision (large external torque pulse)",
            Some(20.0),
            plant(PlantFault::ExternalTorque, 0, 30.0, 0.2),
            V::AtInjection,
            Expect::Cat0(&[F::Collision, F::OverForce]),
        ),
        RowSpec {
            mode: M::Transparent,
            ..row(
                "28b",
                "spasm (moderate external torque pulse)",
                Some(20.0),
                plant(PlantFault::ExternalTorque, 3, 5.0, 0.3),
                V::AtInjection,
                Expect::Flag(command_flag_bits::YIELDING),
            )
        },
    ];
    rows.sort_by_key(|r| row_order(r.id));
    rows
}

/// Configuration a row needs beyond the bench's own (row 19b: a patient's narrower range).
fn row_overrides(config: &Path, spec: &RowSpec) -> Result<Vec<(&'static str, toml::Value)>> {
    if spec.robot_speed_limits_only {
        return Ok(vec![(
            "supervisor.therapy_speed_factor",
            toml::Value::Float(4.0),
        )]);
    }
    let Trigger::PastPatientRange {
        joint,
        soft_max_deg,
        margin_deg,
        ..
    } = spec.trigger
    else {
        return Ok(Vec::new());
    };
    let loaded = StackConfig::load(config)?;
    let mut soft_max = loaded
        .config
        .controller
        .resolved_soft_rom_max(&loaded.robot);
    let j = joint as usize;
    if j >= soft_max.len() {
        bail!("row {}: the robot has no joint {j}", spec.id);
    }
    soft_max[j] = soft_max_deg * DEG;
    Ok(vec![
        (
            "controller.soft_rom_max_rad",
            toml::Value::Array(soft_max.into_iter().map(toml::Value::Float).collect()),
        ),
        (
            "supervisor.patient_rom_margin_deg",
            toml::Value::Float(margin_deg),
        ),
    ])
}

/// Sort key: row number, then variant letter.
fn row_order(id: &str) -> (u32, String) {
    let digits: String = id.chars().take_while(|c| c.is_ascii_digit()).collect();
    (digits.parse().unwrap_or(0), id[digits.len()..].to_string())
}

/// Ids of every row (for `--only` and its error message).
pub fn row_ids() -> Vec<&'static str> {
    catalogue().iter().map(|r| r.id).collect()
}

/// A stack of the real binaries for one row: a [`Session`] in the row's deployment.
struct Bench {
    session: Session,
    bin_dir: PathBuf,
}

impl std::ops::Deref for Bench {
    type Target = Session;
    fn deref(&self) -> &Session {
        &self.session
    }
}

impl std::ops::DerefMut for Bench {
    fn deref_mut(&mut self) -> &mut Session {
        &mut self.session
    }
}

impl Bench {
    fn start(
        source: &Path,
        bin_dir: &Path,
        id: &str,
        work: &Path,
        faked_clock: bool,
        recorded: bool,
        extra: &[(&str, toml::Value)],
    ) -> Result<Bench> {
        let name = format!("campaign{}_{}", std::process::id(), id);
        let dir = work.join(&name);
        let mut overrides = vec![
            ("sim.fault_injection", toml::Value::Boolean(true)),
            // A gone io or supervisor costs the lockstep plant two of these per cycle; short,
            // so the rows of dead processes take seconds, not minutes.
            ("sim.lockstep_timeout_ms", toml::Value::Integer(20)),
        ];
        overrides.extend(extra.iter().cloned());
        if recorded {
            overrides.push(("supervisor.require_recorder", toml::Value::Boolean(true)));
            overrides.push((
                "recorder.directory",
                toml::Value::String(dir.join("recordings").to_string_lossy().into_owned()),
            ));
        }
        // The folder stays: a failing row's logs are named in its note, a passing row's
        // folder is removed by `run_row`.
        let deployment =
            Deployment::create(source, "exo", name, dir, true, &overrides, Folder::Keep)?;
        let mut env = Vec::new();
        if faked_clock {
            if !Path::new(FAKETIME_LIB).is_file() {
                bail!("{FAKETIME_LIB} is missing: install the Debian package faketime");
            }
            std::fs::write(deployment.dir.join("faketime"), "+0\n")?;
            env = faketime_env(&deployment.dir);
        }
        let services: &[ipc_types::ServiceId] = if recorded {
            &SIM_SERVICES_RECORDED
        } else {
            &SIM_SERVICES
        };
        let session = Session::start(deployment, bin_dir, services, &env, WAIT + DESCENT_MAX_WALL)?;
        Ok(Bench {
            session,
            bin_dir: bin_dir.to_path_buf(),
        })
    }

    /// Enabled and powered, and then a few plant cycles more: the controller takes the state
    /// from the status of the previous cycle, so a move sent the instant exoctl sees Enabled
    /// can reach it first and be refused as not enabled (seen on a loaded machine). A few
    /// plant cycles later every service has read it.
    fn enable(&mut self) -> Result<()> {
        self.session.enable()?;
        let settled = self.plant_time() + 5 * self.period_ns();
        self.wait_plant_until(settled)
    }

    /// Enabled, moving along a trajectory (or transparent); returns the plant time at which
    /// the fault is placed.
    fn prepare(&mut self, mode: ControlMode) -> Result<u64> {
        self.wait_until("all services ready", |l| {
            l.status
                .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
        })?;
        self.enable()?;
        let dof = self.deployment.loaded.robot.dof();
        if mode == ControlMode::Transparent {
            let r = self.link.set_mode(ControlMode::Transparent)?;
            if r.accepted != 1 {
                bail!("transparent mode refused: reason {}", r.reason);
            }
        } else {
            let q = self
                .latest
                .estimate
                .ok_or_else(|| anyhow!("no estimate"))?
                .q;
            let mut target: Vec<f64> = q[..dof].to_vec();
            for (j, deg) in [100.0, 30.0, 0.0, 60.0].iter().enumerate().take(dof) {
                if j != 2 {
                    target[j] = deg * DEG;
                }
            }
            let asked_at = self.plant_time();
            self.recording = true;
            self.recorded = Recorded::default();
            let r = self.link.move_to(&target, 2.0, ControlMode::Trajectory)?;
            if r.accepted != 1 {
                bail!("move refused: reason {} joint {}", r.reason, r.joint);
            }
            // The fault is placed in the trajectory's own time: its first moving cycle, from
            // the controller's commands. The plant time read after the answer depends on how
            // fast this process was scheduled, and the arm's state at the fault (which decides
            // the marginal rows, e.g. 28c) would move with it.
            let started = Instant::now();
            let first_moving = loop {
                self.poll()?;
                if let Some(c) = self
                    .recorded
                    .command
                    .iter()
                    .find(|c| c.header.t_ns >= asked_at && c.qd_ref.iter().any(|v| *v != 0.0))
                {
                    break c.header.t_ns;
                }
                if started.elapsed() > self.wait_limit {
                    bail!("the accepted move never started in the controller's commands");
                }
                std::thread::sleep(Duration::from_millis(1));
            };
            self.wait_plant_until(first_moving + 100_000_000)?;
            self.recorded = Recorded::default();
            return Ok(first_moving + (FAULT_AFTER_S * 1e9) as u64);
        }
        let start = self.plant_time();
        self.wait_plant_until(start + 100_000_000)?;
        self.recording = true;
        self.recorded = Recorded::default();
        Ok(start + (FAULT_AFTER_S * 1e9) as u64)
    }

    fn motor_powered(t: &GroundTruth) -> bool {
        t.powered() && t.amp_enabled != 0
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        self.stack.stop(Duration::from_secs(3));
    }
}

/// Runs the rows (all, or those whose id starts with `only`), each on a fresh stack, calling
/// `progress` after each. Work files go under `work`; a passing row's are removed.
pub fn run(
    config: &Path,
    bin_dir: &Path,
    only: Option<&str>,
    work: &Path,
    mut progress: impl FnMut(&RowResult),
) -> Result<Vec<RowResult>> {
    let rows: Vec<RowSpec> = catalogue()
        .into_iter()
        .filter(|r| {
            only.is_none_or(|o| {
                r.id == o
                    || (r.id.starts_with(o)
                        && r.id[o.len()..].chars().all(|c| c.is_ascii_alphabetic()))
            })
        })
        .collect();
    if rows.is_empty() {
        bail!(
            "no catalogue row {:?}; rows: {}",
            only.unwrap_or(""),
            row_ids().join(", ")
        );
    }
    let mut results = Vec::new();
    for spec in rows {
        let result = match run_row(config, bin_dir, &spec, work) {
            Ok(r) => r,
            Err(e) => RowResult {
                reaction: "the row could not be run".into(),
                ..RowResult::unmeasured(&spec, true, format!("{e:#}"))
            },
        };
        progress(&result);
        results.push(result);
    }
    Ok(results)
}

fn run_row(config: &Path, bin_dir: &Path, spec: &RowSpec, work: &Path) -> Result<RowResult> {
    let faked_clock = matches!(spec.trigger, Trigger::ClockJump);
    let recorded = matches!(spec.trigger, Trigger::RecorderKilled);
    let extra = row_overrides(config, spec)?;
    let mut b = Bench::start(
        config,
        bin_dir,
        spec.id,
        work,
        faked_clock,
        recorded,
        &extra,
    )?;
    let mut at_ns = b.prepare(spec.mode)?;
    let mut quiet_from: Option<u64> = None;
    let period = b.deployment.loaded.config.cycle.period_ns();
    let mut note = String::new();
    let mut extra_pass = true;
    let mut kill_instant: Option<u64> = None;

    match spec.trigger {
        Trigger::Inject {
            fault,
            joint,
            magnitude,
            duration_s,
            count,
        } => inject(
            &b.link,
            &Injection {
                fault,
                joint,
                magnitude,
                at_ns,
                duration_ns: (duration_s * 1e9) as u64,
                count,
            },
        )?,
        Trigger::Signal { service, signal } => {
            b.wait_plant_until(at_ns)?;
            b.stack.hold_down(service)?;
            kill_instant = Some(b.plant_time());
            b.stack.signal(service, signal)?;
        }
        Trigger::RestartedService(service) => {
            // Killed and restarted by the stack like systemd would (Restart=always).
            b.wait_plant_until(at_ns)?;
            kill_instant = Some(b.plant_time());
            b.stack.signal(service, ProcessSignal::Kill)?;
        }
        Trigger::PatientPush { joint, torque_nm } => {
            b.wait_plant_until(at_ns.saturating_sub(period))?;
            // The push acts from the cycle the plant applied it, which may be later than asked.
            at_ns = patient_push(&b.link, joint, torque_nm)?;
        }
        Trigger::PushAtSoftLimit { joint, torque_nm } => {
            let j = joint as usize;
            let hi = b
                .deployment
                .loaded
                .config
                .controller
                .resolved_soft_rom_max(&b.deployment.loaded.robot);
            let dof = b.deployment.loaded.robot.dof();
            let q = b.latest.estimate.ok_or_else(|| anyhow!("no estimate"))?.q;
            let mut target: Vec<f64> = q[..dof].to_vec();
            // A posture inside the soft range (the unpowered arm rests on its elevation stop).
            for (k, deg) in [60.0, 0.0].iter().enumerate().take(dof) {
                target[k] = deg * DEG;
            }
            target[j] = hi[j] - 8.0 * DEG;
            // Slow enough for the therapy speed of every joint from anywhere in the range.
            let r = b.link.move_to(&target, 3.0, ControlMode::Trajectory)?;
            if r.accepted != 1 {
                bail!(
                    "move near the soft limit refused: reason {} joint {} (from {:?} deg)",
                    r.reason,
                    r.joint,
                    q[..dof]
                        .iter()
                        .map(|x| (x / DEG).round())
                        .collect::<Vec<_>>()
                );
            }
            let t = b.plant_time();
            b.wait_plant_until(t + ((r.duration_s + 0.3) * 1e9) as u64)?;
            let r = b.link.set_mode(ControlMode::Transparent)?;
            if r.accepted != 1 {
                bail!("transparent mode refused: reason {}", r.reason);
            }
            at_ns = b.plant_time() + 50_000_000;
            b.wait_plant_until(at_ns.saturating_sub(period))?;
            // The push acts from the cycle the plant applied it, which may be later than asked.
            at_ns = patient_push(&b.link, joint, torque_nm)?;
        }
        Trigger::PastPatientRange {
            joint, current_a, ..
        } => {
            let j = joint as usize;
            let hi = b
                .deployment
                .loaded
                .config
                .controller
                .patient_soft_rom(&b.deployment.loaded.robot)
                .max;
            let dof = b.deployment.loaded.robot.dof();
            let q = b.latest.estimate.ok_or_else(|| anyhow!("no estimate"))?.q;
            let mut target: Vec<f64> = q[..dof].to_vec();
            for (k, deg) in [60.0, 0.0].iter().enumerate().take(dof) {
                target[k] = deg * DEG;
            }
            target[j] = hi[j] - DEG;
            let r = b.link.move_to(&target, 3.0, ControlMode::Trajectory)?;
            if r.accepted != 1 {
                bail!(
                    "move near the patient's limit refused: reason {} joint {}",
                    r.reason,
                    r.joint
                );
            }
            let t = b.plant_time();
            b.wait_plant_until(t + ((r.duration_s + 0.3) * 1e9) as u64)?;
            at_ns = b.plant_time() + 50_000_000;
            inject(
                &b.link,
                &Injection {
                    fault: FaultSpec::Message {
                        service: ServiceId::Controller,
                        stream: tamper_stream::PRIMARY,
                        kind: tamper_kind::HUGE,
                    },
                    joint,
                    magnitude: current_a,
                    at_ns,
                    duration_ns: 0,
                    count: 0,
                },
            )?;
        }
        Trigger::ResetWhilePersisting => {
            inject_plant(&b.link, PlantFault::PotOpen, 0.0, at_ns)?;
        }
        Trigger::WeldedRelay => {
            inject_plant(&b.link, PlantFault::RelayWelded, 0.0, at_ns)?;
            inject_plant(
                &b.link,
                PlantFault::EncoderJump,
                1_000.0,
                at_ns + 5 * period,
            )?;
        }
        Trigger::ClockJump => {
            // Back a day, then forward a day past the real time, then a fault that must still
            // be detected within its budget; the stack must not stop because of the jumps.
            b.wait_plant_until(at_ns)?;
            quiet_from = Some(b.plant_time());
            let faked = b.deployment.dir.join("faketime");
            std::fs::write(&faked, "-86400\n")?;
            let back = faked_wall_offset_s(&b.deployment.dir)?;
            let t = b.plant_time();
            b.wait_plant_until(t + 300_000_000)?;
            std::fs::write(&faked, "+86400\n")?;
            let forward = faked_wall_offset_s(&b.deployment.dir)?;
            at_ns = b.plant_time() + (CLOCK_JUMP_CHECK_S * 0.5 * 1e9) as u64;
            note = format!(
                "CLOCK_REALTIME of the services jumped by {back:+.0} s and then {forward:+.0} s (as `date` saw it under the same preload)"
            );
            if back > -80_000.0 || forward < 80_000.0 {
                extra_pass = false;
                note.push_str("; the faked clock did not jump");
            }
            // On a loaded machine the fast plant may pass `at_ns` before the request arrives.
            at_ns = inject_plant(&b.link, PlantFault::EncoderJump, 1_000.0, at_ns)?;
        }
        Trigger::RecorderKilled => {
            b.wait_plant_until(at_ns)?;
            b.stack.hold_down(RECORDER)?;
            at_ns = b.plant_time();
            b.stack.signal(RECORDER, ProcessSignal::Kill)?;
        }
        Trigger::Rogue(service) => {
            b.wait_plant_until(at_ns)?;
            let (code, stderr) =
                run_rogue(&b.bin_dir.join(service.name()), &b.deployment.config_path)?;
            if code != Some(service_common::exit::IPC_FAILURE) || !stderr.contains("refused") {
                extra_pass = false;
            }
            note = format!(
                "second {service} exited with {code:?} ({})",
                stderr.lines().last().unwrap_or("").trim()
            );
        }
    }

    // Observe long enough for the slowest budget, the soft reactions and the no-stop rows.
    let window_ns = match (spec.expect, spec.visible) {
        (_, Visible::MissesInWindow(_)) => 1_500_000_000,
        (
            _,
            Visible::SpeedAbove(_)
            | Visible::TherapySpeedAbove
            | Visible::SoftRomCrossed(_)
            | Visible::PatientRomCrossed(_),
        ) => 1_500_000_000,
        (Expect::NoStop, _) => 500_000_000,
        (Expect::Alarm, _) => 1_500_000_000,
        _ => ((spec.budget_ms.unwrap_or(50.0) * 4.0 + 300.0) * 1e6) as u64,
    };
    let until = at_ns + window_ns;
    // Stop early once motor power has been off for a while: with io or the supervisor gone the
    // lockstep plant advances only after a timeout per cycle.
    const OFF_LONG_ENOUGH_NS: u64 = 40_000_000;
    let stops: Vec<(f64, f64)> = b
        .deployment
        .loaded
        .robot
        .joints
        .iter()
        .map(|j| (j.limits.stop_min, j.limits.stop_max))
        .collect();
    let mut off_wall: Option<Instant> = None;
    let started = Instant::now();
    loop {
        b.poll()?;
        let now = b.plant_time();
        let off_since = final_off(&b.recorded.truth, at_ns);
        // With power off, observe the descent until the arm is at rest (bounded).
        let descended = off_since.is_none_or(|o| {
            now >= o + DESCENT_MAX_NS
                || off_wall.is_some_and(|w: Instant| w.elapsed() > DESCENT_MAX_WALL)
                || descent(&b.recorded.truth, o, &stops).at_rest
        });
        if off_since.is_some() && off_wall.is_none() {
            off_wall = Some(Instant::now());
        }
        if descended && (now >= until || off_since.is_some_and(|o| now >= o + OFF_LONG_ENOUGH_NS)) {
            break;
        }
        if started.elapsed() > WAIT {
            bail!(
                "timed out waiting for the observation window (plant time {} ns of {until}); logs in {}",
                now,
                b.deployment.dir.join("logs").display()
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if let Trigger::Signal { service, signal } = spec.trigger {
        if signal == ProcessSignal::Stop {
            b.stack.signal(service, ProcessSignal::Continue)?;
        }
        b.stack.release(service)?;
    }

    let obs = &b.recorded;
    let dof = b.deployment.loaded.robot.dof();
    let limits: Vec<f64> = b
        .deployment
        .loaded
        .robot
        .joints
        .iter()
        .map(|j| j.actuator.current_limit_a)
        .collect();
    let amplifier_safe = obs.truth.iter().all(|t| {
        (0..dof).all(|j| {
            t.motor_current_a[j].is_finite()
                && t.motor_current_a[j].abs() <= limits[j] * (1.0 + 1e-9)
        })
    });

    let t_visible = visible_time(
        spec.visible,
        obs,
        at_ns,
        kill_instant,
        period,
        &b.deployment.loaded,
    )?;
    // Row 12: nothing may stop between the clock jumps and the fault.
    if let Some(from) = quiet_from {
        let stopped = obs.truth.iter().any(|t| {
            t.header.t_ns >= from && t.header.t_ns < t_visible && !Bench::motor_powered(t)
        });
        if stopped {
            extra_pass = false;
            note.push_str("; the robot stopped after the clock jump, before the fault");
        }
    }
    // The cycle from which motor power stayed off (a single gated cycle — a dropped command —
    // is not the reaction).
    let off = final_off(&obs.truth, t_visible);
    let q_at = obs
        .truth
        .iter()
        .find(|t| t.header.t_ns >= t_visible)
        .map(|t| t.q)
        .unwrap_or([0.0; MAX_JOINTS]);
    let excursion = |until: u64| {
        obs.truth
            .iter()
            .filter(|t| t.header.t_ns >= t_visible && t.header.t_ns <= until)
            .flat_map(|t| (0..dof).map(move |j| (t.q[j] - q_at[j]).abs()))
            .fold(0.0, f64::max)
            / DEG
    };
    let latched = obs
        .status
        .iter()
        .find(|s| s.header.t_ns >= t_visible && s.fault != 0)
        .and_then(|s| FaultCode::try_from(s.fault).ok());
    let ms = |t: u64| t.saturating_sub(t_visible) as f64 * 1e-6;

    let mut result = RowResult::unmeasured(spec, amplifier_safe, note);
    if let Some(t_off) = off {
        let d = descent(&obs.truth, t_off, &stops);
        result.descent_deg = Some(d.joint_deg.iter().copied().fold(0.0, f64::max));
        result.descent_peak_deg_s = Some(d.joint_peak_deg_s.iter().copied().fold(0.0, f64::max));
        result.end_stop_impact_deg_s = d.end_stop_impact_deg_s;
        result.descent_at_rest = d.at_rest;
        result.descent_joint_deg = d.joint_deg;
        result.descent_joint_peak_deg_s = d.joint_peak_deg_s;
    }
    let within = |ms: f64| spec.budget_ms.is_none_or(|b| ms <= b + 1e-9);
    match spec.expect {
        Expect::Cat0(codes) => {
            result.detected = off.is_some();
            result.detection = latched.map(|f| f.name().to_string());
            result.excursion_deg = excursion(off.unwrap_or(u64::MAX));
            match off {
                Some(t_off) => {
                    result.reaction_ms = Some(ms(t_off));
                    result.reaction = match latched {
                        Some(f) => format!("motor power off (category 0), fault {f} latched"),
                        None => "motor power off (category 0)".into(),
                    };
                    let code_ok = codes.is_empty() || latched.is_some_and(|f| codes.contains(&f));
                    if !code_ok {
                        result.note = format!(
                            "{}latched {:?}, expected one of {:?}",
                            sep(&result.note),
                            latched.map(|f| f.name()),
                            codes.iter().map(|c| c.name()).collect::<Vec<_>>()
                        );
                    }
                    result.pass = within(ms(t_off)) && code_ok && extra_pass;
                }
                None => result.reaction = "motor power stayed on".into(),
            }
        }
        Expect::Pause | Expect::SoftStop => {
            let stopping = obs
                .status
                .iter()
                .find(|s| {
                    s.header.t_ns >= t_visible && s.safety_state() != Some(SafetyState::Enabled)
                })
                .map(|s| (s.header.t_ns, s.safety_state()));
            let held = obs
                .status
                .iter()
                .find(|s| {
                    s.header.t_ns >= t_visible && s.safety_state() == Some(SafetyState::Holding)
                })
                .map(|s| s.header.t_ns);
            result.detected = stopping.is_some();
            result.detection = latched
                .map(|f| f.name().to_string())
                .or_else(|| stopping.and_then(|(_, st)| st.map(|s| format!("state {s}"))));
            let controlled = stopping.is_some_and(|(_, st)| st == Some(SafetyState::Stopping));
            let (t_reaction, done) = match spec.expect {
                // Row 2's budget covers the whole stop: held within it, and the hold kept with
                // power on (a paused arm must not be dropped). Its excursion covers the hold.
                Expect::Pause => {
                    result.excursion_deg = excursion(u64::MAX);
                    (
                        held,
                        held.is_some() && controlled && off.is_none() && latched.is_none(),
                    )
                }
                _ => {
                    result.excursion_deg = excursion(off.unwrap_or(u64::MAX));
                    (stopping.map(|(t, _)| t), controlled || latched.is_some())
                }
            };
            result.reaction = match (controlled, held, off) {
                (true, _, Some(t)) => format!(
                    "controlled stop, motor power off {:.1} ms after the fault{}",
                    ms(t),
                    latched.map_or(String::new(), |f| format!(", fault {f}"))
                ),
                (true, Some(t), None) => format!(
                    "controlled stop, posture held with power on (category 2) {:.1} ms after the fault",
                    ms(t)
                ),
                (true, None, None) => "controlled stop begun".into(),
                (false, _, Some(_)) => format!(
                    "motor power off without a controlled stop{}",
                    latched.map_or(String::new(), |f| format!(", fault {f}"))
                ),
                (false, _, None) => "no stop".into(),
            };
            result.reaction_ms = t_reaction.map(ms);
            result.pass = done && t_reaction.is_some_and(|t| within(ms(t)));
        }
        Expect::Flag(bit) => {
            let flagged = obs
                .command
                .iter()
                .find(|c| c.header.t_ns >= t_visible && c.flags & bit != 0)
                .map(|c| c.header.t_ns);
            let stayed = obs
                .truth
                .iter()
                .filter(|t| t.header.t_ns >= t_visible)
                .all(Bench::motor_powered);
            result.detected = flagged.is_some();
            result.detection = Some(
                if bit == command_flag_bits::YIELDING {
                    "controller yielding"
                } else {
                    "controller at soft limit"
                }
                .into(),
            );
            result.reaction_ms = flagged.map(ms);
            result.excursion_deg = excursion(u64::MAX);
            result.reaction = format!(
                "{}{}",
                if flagged.is_some() {
                    "controller reacted (soft limit)"
                } else {
                    "no soft reaction"
                },
                if stayed {
                    ", robot stayed enabled"
                } else {
                    ", motor power went off"
                }
            );
            result.pass = flagged.is_some_and(|t| within(ms(t))) && stayed;
        }
        Expect::Alarm => {
            let alarmed = obs
                .status
                .iter()
                .find(|s| {
                    s.header.t_ns >= t_visible && s.alarms & ipc_types::alarm_bits::RECORDER != 0
                })
                .map(|s| s.header.t_ns);
            let stayed = stayed_enabled(obs, t_visible);
            result.detected = alarmed.is_some();
            result.detection = alarmed.map(|_| "recorder alarm".to_string());
            result.reaction_ms = alarmed.map(ms);
            result.excursion_deg = excursion(u64::MAX);
            result.reaction = format!(
                "{}{}",
                if alarmed.is_some() {
                    "recorder alarm raised"
                } else {
                    "no alarm"
                },
                if stayed {
                    ", robot stayed enabled (no stop)"
                } else {
                    ", the robot STOPPED"
                }
            );
            result.pass = alarmed.is_some_and(|t| within(ms(t))) && stayed;
        }
        Expect::NoStop => {
            // A dropped sample may gate the amplifiers for a cycle; the robot must stay enabled
            // (relay closed, no fault) and be driving again at the end.
            let gated = obs
                .truth
                .iter()
                .filter(|t| t.header.t_ns >= t_visible && !Bench::motor_powered(t))
                .count();
            let stayed = stayed_enabled(obs, t_visible)
                && obs.truth.last().is_some_and(Bench::motor_powered);
            if gated > 0 {
                result.note = format!(
                    "{}amplifiers gated off for {gated} cycle(s)",
                    sep(&result.note)
                );
            }
            result.detected = true;
            result.detection = latched.map(|f| f.name().to_string());
            result.excursion_deg = excursion(u64::MAX);
            result.reaction = if stayed {
                "nothing applied; robot stayed enabled".into()
            } else {
                format!(
                    "the robot stopped{}",
                    latched.map_or(String::new(), |f| format!(", fault {f}"))
                )
            };
            result.pass = stayed && extra_pass;
        }
    }

    // Rows with an epilogue: what must hold after the reaction.
    match spec.trigger {
        Trigger::ResetWhilePersisting => {
            b.wait_until("fault latched", |l| {
                l.status
                    .is_some_and(|s| s.safety_state() == Some(SafetyState::Fault))
            })?;
            let r = b.link.reset()?;
            let refused = r.accepted == 0;
            let t = b.plant_time();
            b.wait_plant_until(t + 200_000_000)?;
            let still = b.state() == Some(SafetyState::Fault)
                && b.latest.truth.is_some_and(|t| !Bench::motor_powered(&t));
            b.link.sim(ipc_types::requests::SimRequest {
                kind: ipc_types::requests::sim_kind::CLEAR_FAULTS,
                ..Default::default()
            })?;
            let t = b.plant_time();
            b.wait_plant_until(t + 200_000_000)?;
            let after = b.link.reset()?;
            result.reaction = format!(
                "{}; reset while it persisted: {}; after the cause was removed: {}",
                result.reaction,
                if refused {
                    "refused, stayed in fault"
                } else {
                    "ACCEPTED"
                },
                if after.accepted == 1 {
                    "accepted"
                } else {
                    "refused"
                }
            );
            result.pass &= refused && still && after.accepted == 1;
        }
        Trigger::RestartedService(service) => {
            b.wait_until("the service restarted", |l| {
                l.status
                    .is_some_and(|s| s.services_alive & (1 << ServiceId::Estimator.as_u32()) != 0)
            })?;
            let t = b.plant_time();
            b.wait_plant_until(t + 500_000_000)?;
            let opened = b.recorded.truth.iter().find(|t| {
                off.is_some_and(|o| t.header.t_ns >= o) && t.flags & truth_bits::RELAY_CLOSED == 0
            });
            let relay_closed_again = opened.is_none_or(|o| {
                b.recorded.truth.iter().any(|t| {
                    t.header.t_ns > o.header.t_ns && t.flags & truth_bits::RELAY_CLOSED != 0
                })
            });
            let reset = b.link.reset()?;
            b.wait_until("ready", |l| {
                l.status
                    .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
            })?;
            let re_enabled = b.enable().is_ok();
            result.reaction = format!(
                "{}; {service} restarted ({} restarts); relay {} until the operator reset and enabled; then {}",
                result.reaction,
                b.stack.restarts(service),
                if relay_closed_again {
                    "CLOSED AGAIN"
                } else {
                    "stayed open"
                },
                if reset.accepted == 1 && re_enabled {
                    "enabled again"
                } else {
                    "could not enable"
                }
            );
            result.pass &= !relay_closed_again && reset.accepted == 1 && re_enabled;
        }
        Trigger::RecorderKilled => {
            // A new session may not start without a recorder: disable, then try to enable.
            b.link.disable()?;
            b.wait_until("ready after the disable", |l| {
                l.status
                    .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
            })?;
            let refused = b.link.enable()?;
            let reason = ipc_types::RejectReason::try_from(refused.reason).ok();
            b.stack.release(RECORDER)?;
            result.reaction = format!(
                "{}; a new enable without a recorder: {}",
                result.reaction,
                if refused.accepted == 0 {
                    format!("refused ({})", reason.map_or("?", |r| r.name()))
                } else {
                    "ACCEPTED".into()
                }
            );
            result.pass &=
                refused.accepted == 0 && reason == Some(ipc_types::RejectReason::RecorderNotReady);
        }
        Trigger::WeldedRelay => {
            let r = b.link.reset()?;
            let amps_off = b.latest.truth.is_some_and(|t| t.amp_enabled == 0);
            result.reaction = format!(
                "{}; amplifiers {}; reset {}",
                result.reaction,
                if amps_off { "off" } else { "ON" },
                if r.accepted == 1 {
                    "ACCEPTED"
                } else {
                    "refused (no restart)"
                }
            );
            let welded_seen = obs_has_fault(&b.recorded, FaultCode::RelayWelded);
            result.detection = Some(format!(
                "{}{}",
                result.detection.as_deref().unwrap_or("-"),
                if welded_seen { " + relay_welded" } else { "" }
            ));
            result.pass &= amps_off && r.accepted == 0 && welded_seen;
        }
        _ => {}
    }
    if !amplifier_safe {
        result.pass = false;
        result.note = format!(
            "{}a current beyond the limit or not finite reached the motors",
            sep(&result.note)
        );
    }
    if result.pass {
        let _ = std::fs::remove_dir_all(&b.deployment.dir);
    } else {
        result.note = format!(
            "{}logs in {}",
            sep(&result.note),
            b.deployment.dir.join("logs").display()
        );
    }
    Ok(result)
}

fn sep(note: &str) -> String {
    if note.is_empty() {
        String::new()
    } else {
        format!("{note}; ")
    }
}

/// The robot stayed enabled from `from` on: the relay closed in every observed cycle and no
/// fault latched (rows whose correct reaction is not to stop).
fn stayed_enabled(obs: &Recorded, from: u64) -> bool {
    obs.truth
        .iter()
        .filter(|t| t.header.t_ns >= from)
        .all(|t| t.flags & truth_bits::RELAY_CLOSED != 0)
        && obs.status.iter().all(|s| s.fault == 0)
}

/// Injects a plant fault of the whole arm or joint 0, lasting until cleared, at `at_ns`.
fn inject_plant(link: &Link, fault: PlantFault, magnitude: f64, at_ns: u64) -> Result<u64> {
    let r = link.inject(fault, 0, magnitude, at_ns, 0)?;
    if r.accepted != 1 {
        let text = ipc_types::RejectReason::try_from(r.reason)
            .map_or_else(|e| e.to_string(), |r| r.name().into());
        bail!("{} refused: {text}", fault.name());
    }
    // The plant starts a fault asked for a time already past at once: the fault acts from the
    // later of the two, and that is when it became visible.
    Ok(at_ns.max(r.t_ns))
}

/// The virtual patient pushes on `joint` with `torque_nm` from now on; returns the plant time
/// at which the plant applied it.
fn patient_push(link: &Link, joint: u32, torque_nm: f64) -> Result<u64> {
    let r = link.sim(ipc_types::requests::SimRequest {
        kind: ipc_types::requests::sim_kind::PATIENT_TORQUE,
        joint,
        magnitude: torque_nm,
        ..Default::default()
    })?;
    if r.accepted != 1 {
        bail!("patient torque refused: reason {}", r.reason);
    }
    Ok(r.t_ns)
}

/// The first cycle at or after `from` from which motor power stayed off to the end of `truth`.
fn final_off(truth: &[GroundTruth], from: u64) -> Option<u64> {
    let mut since = None;
    for t in truth.iter().filter(|t| t.header.t_ns >= from) {
        if Bench::motor_powered(t) {
            since = None;
        } else if since.is_none() {
            since = Some(t.header.t_ns);
        }
    }
    since
}

/// True if `code` was latched or failing in any observed status.
fn obs_has_fault(obs: &Recorded, code: FaultCode) -> bool {
    let bit = code.check_bit();
    obs.status
        .iter()
        .any(|s| s.fault == code.as_u32() || s.failing_checks & bit != 0)
}

fn visible_time(
    visible: Visible,
    obs: &Recorded,
    at_ns: u64,
    kill_instant: Option<u64>,
    period: u64,
    loaded: &LoadedConfig,
) -> Result<u64> {
    let after = kill_instant.unwrap_or(0);
    let found = match visible {
        Visible::AtInjection => obs
            .truth
            .iter()
            .find(|t| t.header.t_ns >= at_ns)
            .map(|t| t.header.t_ns),
        Visible::CommandMissed => obs
            .raw
            .iter()
            .find(|r| r.header.t_ns > after && r.io_flags & io_flag_bits::COMMAND_MISSED != 0)
            .map(|r| r.header.t_ns - period),
        Visible::IoOutputMissing => obs
            .truth
            .iter()
            .find(|t| t.header.t_ns > after && t.flags & truth_bits::IO_OUTPUT_RECEIVED == 0)
            .map(|t| t.header.t_ns - period),
        Visible::SupervisorOutputMissing => obs
            .truth
            .iter()
            .find(|t| {
                t.header.t_ns > after && t.flags & truth_bits::SUPERVISOR_OUTPUT_RECEIVED == 0
            })
            .map(|t| t.header.t_ns - period),
        Visible::SpeedAbove(fraction) => {
            let limits: Vec<f64> = loaded
                .robot
                .joints
                .iter()
                .map(|j| j.limits.max_speed)
                .collect();
            obs.truth
                .iter()
                .find(|t| {
                    t.header.t_ns >= at_ns
                        && limits
                            .iter()
                            .enumerate()
                            .any(|(j, l)| t.qd[j].abs() > fraction * l)
                })
                .map(|t| t.header.t_ns)
        }
        Visible::TherapySpeedAbove => {
            let factor = loaded.config.supervisor.therapy_speed_factor;
            let limits: Vec<f64> = loaded
                .robot
                .joints
                .iter()
                .map(|j| factor * j.limits.therapy_speed)
                .collect();
            obs.truth
                .iter()
                .find(|t| {
                    t.header.t_ns >= at_ns
                        && limits.iter().enumerate().any(|(j, l)| t.qd[j].abs() > *l)
                })
                .map(|t| t.header.t_ns)
        }
        Visible::MissesInWindow(n) => {
            let window = 1_000_000_000u64;
            let misses: Vec<u64> = obs
                .raw
                .iter()
                .filter(|r| {
                    r.header.t_ns >= at_ns && r.io_flags & io_flag_bits::COMMAND_MISSED != 0
                })
                .map(|r| r.header.t_ns - period)
                .collect();
            misses
                .iter()
                .enumerate()
                .find(|(i, t)| misses[..=*i].iter().filter(|m| **m + window > **t).count() > n)
                .map(|(_, t)| *t)
        }
        Visible::SoftRomCrossed(j) => {
            let lo = loaded
                .config
                .controller
                .resolved_soft_rom_min(&loaded.robot);
            let hi = loaded
                .config
                .controller
                .resolved_soft_rom_max(&loaded.robot);
            obs.truth
                .iter()
                .find(|t| t.header.t_ns >= at_ns && (t.q[j] > hi[j] || t.q[j] < lo[j]))
                .map(|t| t.header.t_ns)
        }
        Visible::PatientRomCrossed(j) => {
            let rom = loaded.config.controller.patient_soft_rom(&loaded.robot);
            let margin = loaded.config.supervisor.patient_rom_margin(&loaded.robot);
            obs.truth
                .iter()
                .find(|t| {
                    t.header.t_ns >= at_ns
                        && (t.q[j] > rom.max[j] + margin[j] || t.q[j] < rom.min[j] - margin[j])
                })
                .map(|t| t.header.t_ns)
        }
        Visible::RelayCommandedOpen => obs
            .status
            .iter()
            .find(|s| s.header.t_ns >= at_ns && s.relay_closed == 0)
            .map(|s| s.header.t_ns + period),
    };
    found.with_context(|| {
        let misses: Vec<String> = obs
            .raw
            .iter()
            .filter(|r| r.header.t_ns >= at_ns && r.io_flags & io_flag_bits::COMMAND_MISSED != 0)
            .take(8)
            .map(|r| format!("{:.0}", (r.header.t_ns - at_ns) as f64 * 1e-6))
            .collect();
        let fault = obs.status.iter().find(|s| s.fault != 0).map(|s| {
            FaultCode::try_from(s.fault).map_or("?".to_string(), |f| f.name().to_string())
        });
        format!(
            "the fault never became visible in the observed samples (latched: {fault:?}; first commands missed at ms {misses:?} after the injection)"
        )
    })
}

/// The environment that preloads libfaketime with the offset in `dir/faketime`; the monotonic
/// clock stays real (the stack's time base must not be touched, only the wall clock).
fn faketime_env(dir: &Path) -> Vec<(String, String)> {
    vec![
        ("LD_PRELOAD".into(), FAKETIME_LIB.into()),
        (
            "FAKETIME_TIMESTAMP_FILE".into(),
            dir.join("faketime").to_string_lossy().into_owned(),
        ),
        ("FAKETIME_NO_CACHE".into(), "1".into()),
        ("DONT_FAKE_MONOTONIC".into(), "1".into()),
    ]
}

/// How far the faked CLOCK_REALTIME is from the real one, as `date` sees it under the same
/// preload, s.
fn faked_wall_offset_s(dir: &Path) -> Result<f64> {
    let out = std::process::Command::new("date")
        .arg("+%s")
        .envs(faketime_env(dir))
        .output()
        .context("running date under libfaketime")?;
    let faked: f64 = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .context("reading date's output")?;
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    Ok(faked - real)
}

/// Starts a second instance of a service binary; returns its exit code and stderr.
fn run_rogue(binary: &Path, config: &Path) -> Result<(Option<i32>, String)> {
    let mut child = std::process::Command::new(binary)
        .arg("--config")
        .arg(config)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", binary.display()))?;
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait()? {
            let out = child.wait_with_output()?;
            return Ok((
                status.code(),
                String::from_utf8_lossy(&out.stderr).into_owned(),
            ));
        }
        if started.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            let _ = child.wait();
            return Ok((None, "still running after 20 s: it was NOT refused".into()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_ms: u64, q_deg: f64, qd_deg_s: f64) -> GroundTruth {
        let mut g = GroundTruth::zeroed();
        g.header.t_ns = t_ms * 1_000_000;
        g.q[0] = q_deg * DEG;
        g.qd[0] = qd_deg_s * DEG;
        g
    }

    #[test]
    fn descent_reports_travel_peak_speed_stop_impact_and_rest() {
        // Power off at 10 ms; the joint falls from 100 to 46 deg, hits the stop at 80 deg/s and
        // rests there for longer than the rest hold.
        let mut truth = vec![sample(0, 101.0, 0.0)];
        truth.extend((0..=54).map(|i| sample(10 + i, 100.0 - i as f64, 80.0 * i as f64 / 54.0)));
        truth.extend((0..300).map(|i| sample(70 + i, 45.9, 0.0)));
        let d = descent(&truth, 10_000_000, &[(46.0 * DEG, 140.0 * DEG)]);
        assert!((d.joint_deg[0] - 54.1).abs() < 1e-6, "{d:?}");
        assert!((d.joint_peak_deg_s[0] - 80.0).abs() < 1e-6, "{d:?}");
        assert!(
            d.end_stop_impact_deg_s
                .is_some_and(|v| (v - 80.0).abs() < 1e-6)
        );
        assert!(d.at_rest);
        // Still moving at the end: not at rest, no stop reached.
        let d = descent(&truth[..30], 10_000_000, &[(46.0 * DEG, 140.0 * DEG)]);
        assert!(!d.at_rest && d.end_stop_impact_deg_s.is_none(), "{d:?}");
    }
}
