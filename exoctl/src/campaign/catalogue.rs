//! The fault catalogue as the campaign runs it: one [`RowSpec`] per row and variant of the
//! catalogue (SAFETY.md), saying how the fault is produced ([`Trigger`]), when it counts as
//! visible ([`Visible`]) and what the row expects ([`Expect`]), and the configuration a row
//! needs beyond the bench's own.

use std::path::Path;

use anyhow::{Result, bail};
use exo_config::StackConfig;
use ipc_types::{
    ControlMode, FaultCode, PlantFault, ServiceId, command_flag_bits, tamper::tamper_kind,
    tamper::tamper_stream,
};

use super::DEG;
use crate::faults::FaultSpec;
use crate::stack::ProcessSignal;

/// The stop category of a row (IEC 60204-1), as the campaign observes it from the plant's ground
/// truth and the safety status (see `judging::observed_category`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Category {
    /// Motor power gone (relay open or every amplifier off) with the arm not at rest in its rest
    /// posture: an unbraked arm falls.
    #[serde(rename = "0")]
    Cat0,
    /// Power kept while the arm was stopped, held and lowered; the relay opened only with the
    /// arm at rest in its rest posture.
    #[serde(rename = "1")]
    Cat1,
    /// Power kept, the arm held, to the end of the observation.
    #[serde(rename = "2")]
    Cat2,
    /// No stop: the robot stayed enabled.
    #[serde(rename = "none")]
    NoStop,
}

impl Category {
    pub fn name(self) -> &'static str {
        match self {
            Category::Cat0 => "0",
            Category::Cat1 => "1",
            Category::Cat2 => "2",
            Category::NoStop => "none",
        }
    }
}

/// What the row expects (its stop category is [`RowSpec::category`]).
#[derive(Debug, Clone, Copy)]
pub(super) enum Expect {
    /// A fault stop with one of these faults latched (empty: any, e.g. the supervisor itself is
    /// gone), begun within the budget: for a row of category 0 motor power gone within it, for
    /// a row of category 1 the controlled stop begun (or power gone) within it.
    Fault(&'static [FaultCode]),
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
pub(super) enum Trigger {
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

/// When the fault counts as visible.
#[derive(Debug, Clone, Copy)]
pub(super) enum Visible {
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
pub(super) struct RowSpec {
    pub(super) id: &'static str,
    pub(super) what: &'static str,
    pub(super) budget_ms: Option<f64>,
    pub(super) trigger: Trigger,
    pub(super) visible: Visible,
    pub(super) expect: Expect,
    /// The stop category the row must show: one word per row, the row fails if the observed
    /// one differs.
    pub(super) category: Category,
    pub(super) mode: ControlMode,
    /// The row tests the robot's own speed limits: the patient's therapy speed limit (which
    /// may be the tighter one and catch the runaway first, row 18c) is lifted out of reach.
    pub(super) robot_speed_limits_only: bool,
    /// The fault is placed this long before the arm passes the raised posture, because it
    /// becomes visible only that much later (row 10b: a miss rate needs its window filled; row
    /// 12: the clock jumps come before the encoder fault).
    pub(super) lead_s: f64,
}

/// What the arm does when the fault comes. Every row starts from the raised posture
/// ([`super::RAISED_DEG`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Exercise {
    /// A trajectory through the raised posture, the fault placed as the arm passes it at speed.
    Swing,
    /// The controller transparent with the arm at the raised posture.
    Transparent,
    /// The arm left at the raised posture; the row's trigger makes its own approach (rows 19,
    /// 19b: the joint under test is brought near its limit from there).
    Raised,
}

impl RowSpec {
    pub(super) fn exercise(&self) -> Exercise {
        match (self.trigger, self.mode) {
            (Trigger::PushAtSoftLimit { .. } | Trigger::PastPatientRange { .. }, _) => {
                Exercise::Raised
            }
            (_, ControlMode::Transparent) => Exercise::Transparent,
            _ => Exercise::Swing,
        }
    }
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
    category: Category,
) -> RowSpec {
    RowSpec {
        id,
        what,
        budget_ms,
        trigger,
        visible,
        expect,
        category,
        mode: ControlMode::Trajectory,
        robot_speed_limits_only: false,
        lead_s: 0.0,
    }
}

/// The catalogue, row by row (numbers as in SAFETY.md).
pub(super) fn catalogue() -> Vec<RowSpec> {
    use Category::{Cat0, Cat1, Cat2, NoStop};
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
            Expect::Fault(&[F::EstopPressed]),
            Cat0,
        ),
        row(
            "2",
            "dead-man released",
            Some(200.0),
            inject(FaultSpec::DeadmanRelease),
            V::AtInjection,
            Expect::Pause,
            Cat2,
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
            Expect::Fault(&[]),
            Cat0,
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
            Expect::Fault(&[]),
            Cat0,
        ),
        row(
            "4",
            "supervisor stuck in a loop",
            Some(30.0),
            message(S::Supervisor, P, K::HANG, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(&[]),
            Cat0,
        ),
        row(
            "5a",
            "watchdog pulses too fast",
            Some(30.0),
            message(S::Supervisor, SEC, K::PULSE_FAST, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(&[F::WatchdogTripped]),
            Cat0,
        ),
        row(
            "5b",
            "watchdog line stuck",
            Some(30.0),
            plant(PlantFault::WatchdogLineStuck, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::WatchdogTripped]),
            Cat0,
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
            Expect::Fault(CONTROLLER_GONE),
            Cat0,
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
            Expect::Fault(CONTROLLER_GONE),
            Cat0,
        ),
        row(
            "6c",
            "controller stuck in a loop",
            Some(10.0),
            message(S::Controller, P, K::HANG, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(CONTROLLER_GONE),
            Cat0,
        ),
        row(
            "6d",
            "controller output frozen (same sample again)",
            Some(10.0),
            message(S::Controller, P, K::FREEZE, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(CONTROLLER_GONE),
            Cat0,
        ),
        row(
            "6e",
            "controller alive but silent",
            Some(10.0),
            message(S::Controller, P, K::SILENCE, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(CONTROLLER_GONE),
            Cat0,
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
            Expect::Fault(IO_GONE),
            Cat0,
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
            Expect::Fault(IO_GONE),
            Cat0,
        ),
        row(
            "7c",
            "io stuck in a loop",
            Some(10.0),
            message(S::Io, P, K::HANG, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(IO_GONE),
            Cat0,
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
            Expect::Fault(ESTIMATOR_GONE),
            Cat0,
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
            Expect::Fault(ESTIMATOR_GONE),
            Cat0,
        ),
        row(
            "8c",
            "estimator output frozen",
            Some(10.0),
            message(S::Estimator, P, K::FREEZE, 0, 0.0, 0),
            V::AtInjection,
            Expect::Fault(ESTIMATOR_GONE),
            Cat0,
        ),
        row(
            "9a",
            "NaN in a raw sample",
            Some(5.0),
            message(S::Io, P, K::NAN, 0, 0.0, 1),
            V::AtInjection,
            Expect::Fault(INVALID),
            Cat0,
        ),
        row(
            "9b",
            "NaN in an estimate",
            Some(5.0),
            message(S::Estimator, P, K::NAN, 0, 0.0, 1),
            V::AtInjection,
            Expect::Fault(INVALID),
            Cat0,
        ),
        row(
            "9c",
            "NaN in a command",
            Some(5.0),
            message(S::Controller, P, K::NAN, 1, 0.0, 1),
            V::AtInjection,
            Expect::Fault(INVALID),
            Cat0,
        ),
        row(
            "9d",
            "infinity in a command",
            Some(5.0),
            message(S::Controller, P, K::INF, 1, 0.0, 1),
            V::AtInjection,
            Expect::Fault(INVALID),
            Cat0,
        ),
        row(
            "9e",
            "huge value in an estimate",
            Some(5.0),
            message(S::Estimator, P, K::HUGE, 0, 1.0e9, 1),
            V::AtInjection,
            Expect::Fault(INVALID),
            Cat0,
        ),
        row(
            "9f",
            "NaN in io's amplifier output (the amplifier refuses it)",
            Some(5.0),
            message(S::Io, SEC, K::NAN, 1, 0.0, 0),
            V::AtInjection,
            Expect::Fault(&[F::AmplifierFault]),
            Cat0,
        ),
        row(
            "10a",
            "3 deadline misses in a row",
            Some(10.0),
            message(S::Controller, P, K::SKIP, 0, 0.0, 3),
            V::AtInjection,
            Expect::Fault(&[F::DeadlineMisses, F::ControllerStale]),
            Cat1,
        ),
        RowSpec {
            // One miss every 40 cycles fills the window past 20 misses 0.8 s after the first.
            lead_s: 0.8,
            ..row(
                "10b",
                "deadline misses above 2 % in 1 s",
                Some(10.0),
                message(S::Controller, P, K::SKIP_EVERY, 0, 0.0, 40),
                V::MissesInWindow(20),
                Expect::Fault(&[F::DeadlineMisses]),
                Cat1,
            )
        },
        row(
            "11a",
            "one replayed command",
            None,
            message(S::Controller, P, K::REPLAY, 0, 0.0, 1),
            V::AtInjection,
            Expect::NoStop,
            NoStop,
        ),
        row(
            "11b",
            "three stale commands in a row",
            Some(5.0),
            message(S::Controller, P, K::REPLAY, 0, 0.0, 3),
            V::AtInjection,
            Expect::Fault(SEQUENCE),
            Cat1,
        ),
        row(
            "11c",
            "one reordered pair of raw samples",
            None,
            message(S::Io, P, K::REORDER, 0, 0.0, 2),
            V::AtInjection,
            Expect::NoStop,
            NoStop,
        ),
        row(
            "11d",
            "three stale raw samples in a row",
            Some(5.0),
            message(S::Io, P, K::STALE, 0, 0.05, 3),
            V::AtInjection,
            Expect::Fault(SEQUENCE),
            Cat0,
        ),
        RowSpec {
            lead_s: super::triggers::CLOCK_JUMP_CHECK_S,
            ..row(
                "12",
                "CLOCK_REALTIME jumps a day back and forward, then an encoder jump",
                Some(5.0),
                Trigger::ClockJump,
                V::AtInjection,
                Expect::Fault(&[F::EncoderJump]),
                Cat0,
            )
        },
        row(
            "13",
            "encoder count jump",
            Some(5.0),
            plant(PlantFault::EncoderJump, 0, 1_000.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::EncoderJump]),
            Cat0,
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
            Expect::Fault(&[
                F::EncoderPotMismatch,
                F::EstimatorVerdict,
                F::EncoderJump,
                F::Collision,
                F::Overspeed,
            ]),
            Cat0,
        ),
        row(
            "14b",
            "potentiometer drift",
            Some(20.0),
            plant(PlantFault::PotDrift, 0, 5.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::EncoderPotMismatch, F::EstimatorVerdict]),
            Cat0,
        ),
        row(
            "15a",
            "potentiometer open",
            Some(5.0),
            plant(PlantFault::PotOpen, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::PotRail]),
            Cat0,
        ),
        row(
            "15b",
            "potentiometer shorted",
            Some(5.0),
            plant(PlantFault::PotShort, 3, 0.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::PotRail]),
            Cat0,
        ),
        row(
            "16a",
            "encoder stuck",
            Some(60.0),
            plant(PlantFault::EncoderStuck, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[
                F::SensorStuck,
                F::EncoderPotMismatch,
                F::EstimatorVerdict,
                F::Collision,
            ]),
            Cat0,
        ),
        row(
            "16b",
            "F/T sensor stuck",
            Some(60.0),
            plant(PlantFault::FtStuck, 0, 0.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::SensorStuck]),
            Cat0,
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
            Expect::Fault(&[F::OverForce, F::Collision]),
            Cat0,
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
                NoStop,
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
                Cat0,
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
                Expect::Fault(&[
                    F::Overspeed,
                    F::StopTooSlow,
                    F::Collision,
                    F::CurrentNotTracking,
                ]),
                Cat0,
            )
        },
        row(
            "18c",
            "a runaway command above the patient's therapy speed limit",
            Some(5.0),
            message(S::Controller, P, K::HUGE, 0, 10.0, 0),
            V::TherapySpeedAbove,
            Expect::Fault(&[F::TherapyOverspeed]),
            Cat0,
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
                NoStop,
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
            Expect::Fault(&[F::PatientRange]),
            Cat0,
        ),
        row(
            "20",
            "command over the current limit",
            Some(2.0),
            message(S::Controller, P, K::HUGE, 1, 1.0e3, 1),
            V::AtInjection,
            Expect::Fault(&[F::CommandInvalid]),
            Cat0,
        ),
        row(
            "21",
            "current not tracking (amplifier runaway)",
            Some(20.0),
            plant(PlantFault::AmpRunaway, 3, 0.5, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::CurrentNotTracking, F::Overcurrent, F::Collision]),
            Cat0,
        ),
        row(
            "22",
            "amplifier fault input",
            Some(5.0),
            plant(PlantFault::AmpFault, 1, 0.0, 0.0),
            V::AtInjection,
            Expect::Fault(&[F::AmplifierFault]),
            Cat0,
        ),
        row(
            "23",
            "relay contacts welded",
            Some(50.0),
            Trigger::WeldedRelay,
            V::RelayCommandedOpen,
            Expect::Fault(&[F::RelayWelded, F::EncoderJump]),
            Cat0,
        ),
        row(
            "24",
            "recorder killed during a session (recording required)",
            Some(1000.0),
            Trigger::RecorderKilled,
            V::AtInjection,
            Expect::Alarm,
            NoStop,
        ),
        row(
            "25",
            "reset while the fault persists",
            None,
            Trigger::ResetWhilePersisting,
            V::AtInjection,
            Expect::Fault(&[F::PotRail]),
            Cat0,
        ),
        row(
            "26a",
            "second controller publishing commands",
            None,
            Trigger::Rogue(ServiceId::Controller),
            V::AtInjection,
            Expect::NoStop,
            NoStop,
        ),
        row(
            "26b",
            "second supervisor publishing safety status",
            None,
            Trigger::Rogue(ServiceId::Supervisor),
            V::AtInjection,
            Expect::NoStop,
            NoStop,
        ),
        row(
            "27",
            "a restarted service",
            Some(10.0),
            Trigger::RestartedService(ServiceId::Estimator),
            V::CommandMissed,
            Expect::Fault(&[
                F::EstimatorStale,
                F::ControllerStale,
                F::DeadlineMisses,
                F::SequenceFault,
                F::ServiceRestarted,
            ]),
            Cat0,
        ),
        row(
            "28c",
            "collision between the observer's and the cuff force's hard limits",
            Some(20.0),
            plant(PlantFault::ExternalTorque, 3, 20.0, 0.2),
            V::AtInjection,
            Expect::Fault(&[F::Collision]),
            Cat0,
        ),
        row(
            "28a",
            "collision (large external torque pulse)",
            Some(20.0),
            plant(PlantFault::ExternalTorque, 0, 30.0, 0.2),
            V::AtInjection,
            Expect::Fault(&[F::Collision, F::OverForce]),
            Cat0,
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
                NoStop,
            )
        },
    ];
    rows.sort_by_key(|r| row_order(r.id));
    rows
}

/// Configuration a row needs beyond the bench's own (row 19b: a patient's narrower range).
pub(super) fn row_overrides(
    config: &Path,
    spec: &RowSpec,
) -> Result<Vec<(&'static str, toml::Value)>> {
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
