//! Enumerations that travel as `u32` in samples, with checked decoding and stable names.

/// Declares a `#[repr(u32)]` enum with `TryFrom<u32>`, `as_u32()` and `name()`.
macro_rules! wire_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal => $text:literal),* $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name { $($(#[$vmeta])* $variant = $value),* }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),*];
            pub const fn as_u32(self) -> u32 { self as u32 }
            /// Stable lower-case name, used on the command line and in JSON.
            pub const fn name(self) -> &'static str {
                match self { $($name::$variant => $text),* }
            }
            /// Parses a [`Self::name`].
            pub fn from_name(text: &str) -> Option<Self> {
                Self::ALL.iter().copied().find(|v| v.name() == text)
            }
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownCode;
            fn try_from(value: u32) -> Result<Self, UnknownCode> {
                match value {
                    $($value => Ok($name::$variant),)*
                    other => Err(UnknownCode { kind: stringify!($name), value: other }),
                }
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}
pub(crate) use wire_enum;

/// A `u32` that is not a valid code of the named enumeration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCode {
    pub kind: &'static str,
    pub value: u32,
}

impl core::fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} is not a valid {}", self.value, self.kind)
    }
}

impl std::error::Error for UnknownCode {}

wire_enum! {
    /// The supervisor's safety state (ARCHITECTURE.md, safety state and latching).
    SafetyState {
        /// Relay open, waiting for all services to be alive and fresh.
        Off = 0 => "off",
        /// All services alive, no fault, relay open: may be enabled.
        Ready = 1 => "ready",
        /// Relay closed, dead-man held.
        Enabled = 2 => "enabled",
        /// Controlled stop: the controller decelerates to rest (relay closed), then Holding or
        /// Lowering.
        Stopping = 3 => "stopping",
        /// A fault is latched; relay open until the cause is gone and the operator resets.
        Fault = 4 => "fault",
        /// Pause (stop category 2): the posture where the arm came to rest is held with power
        /// on under standstill monitoring; an enable with the dead-man held resumes.
        Holding = 5 => "holding",
        /// Ending a session: the controller lowers the arm under control to the robot's rest
        /// posture (relay closed); the relay opens once it is there (-> Ready).
        Lowering = 6 => "lowering",
    }
}

wire_enum! {
    /// The controller's control law.
    ControlMode {
        /// Zero torque. The mode after every (re)start.
        Passive = 0 => "passive",
        /// PD hold of the position at entry, with model feedforward.
        Hold = 1 => "hold",
        /// Gravity- and friction-compensated: the patient moves freely.
        Transparent = 2 => "transparent",
        /// Minimum-jerk joint trajectory, PD plus model feedforward.
        Trajectory = 3 => "trajectory",
        /// Impedance (stiffness and damping per joint) around the trajectory or hold point.
        Impedance = 4 => "impedance",
    }
}

wire_enum! {
    /// The processes of the stack.
    ServiceId {
        Io = 0 => "io",
        Estimator = 1 => "estimator",
        Controller = 2 => "controller",
        Supervisor = 3 => "supervisor",
        SimPlant = 4 => "sim_plant",
        Recorder = 5 => "recorder",
    }
}

/// Number of [`ServiceId`]s: the length of the per-service arrays in samples
/// (`SafetyStatus::last_seq`), so a service added to [`ServiceId`] changes the wire layout.
pub const SERVICE_COUNT: usize = ServiceId::ALL.len();

/// A service's binary name ([`ServiceId::name`]), for APIs that name processes by it.
impl AsRef<str> for ServiceId {
    fn as_ref(&self) -> &str {
        self.name()
    }
}

wire_enum! {
    /// Faults the supervisor latches. Doc comments name the row of the fault catalogue
    /// (SAFETY.md).
    FaultCode {
        None = 0 => "none",
        /// Row 1.
        EstopPressed = 1 => "estop_pressed",
        /// Row 2: speed not falling during a category 1 stop.
        StopTooSlow = 2 => "stop_too_slow",
        /// Rows 3-5: the hardware watchdog removed power.
        WatchdogTripped = 3 => "watchdog_tripped",
        /// Row 6: command stream stale or frozen.
        ControllerStale = 4 => "controller_stale",
        /// Row 7: raw stream stale.
        IoStale = 5 => "io_stale",
        /// Row 8: estimate stale.
        EstimatorStale = 6 => "estimator_stale",
        /// Row 9: NaN, infinity or out-of-range value in a sample.
        InvalidSample = 7 => "invalid_sample",
        /// Row 10: repeated deadline misses.
        DeadlineMisses = 8 => "deadline_misses",
        /// Row 11: stale, replayed or reordered samples.
        SequenceFault = 9 => "sequence_fault",
        /// Row 13.
        EncoderJump = 10 => "encoder_jump",
        /// Row 14.
        EncoderPotMismatch = 11 => "encoder_pot_mismatch",
        /// Row 15.
        PotRail = 12 => "pot_rail",
        /// Row 16.
        SensorStuck = 13 => "sensor_stuck",
        /// Row 17 (hard limit).
        OverForce = 14 => "over_force",
        /// Row 18 (hard limit).
        Overspeed = 15 => "overspeed",
        /// Row 19 (hard limit).
        RangeOfMotion = 16 => "range_of_motion",
        /// Row 20.
        CommandInvalid = 17 => "command_invalid",
        /// Row 21.
        Overcurrent = 18 => "overcurrent",
        /// Row 21.
        CurrentNotTracking = 19 => "current_not_tracking",
        /// Row 21.
        CurrentWhileDisabled = 20 => "current_while_disabled",
        /// Row 22.
        AmplifierFault = 21 => "amplifier_fault",
        /// Row 23.
        RelayWelded = 22 => "relay_welded",
        /// The estimator's per-joint verdict (second channel of row 14).
        EstimatorVerdict = 23 => "estimator_verdict",
        /// Row 27: a service restarted while the robot was enabled.
        ServiceRestarted = 24 => "service_restarted",
        /// Row 28 (hard limit).
        Collision = 25 => "collision",
        /// The time base (the plant clock in simulation) did not advance or went back.
        ClockStale = 26 => "clock_stale",
        /// The relay feedback disagrees with the command in the opening direction (relay did not
        /// close when commanded).
        RelayNotClosing = 27 => "relay_not_closing",
        /// Rows 3, 4, 27: the supervisor started and its last persisted state had the relay
        /// closed (Enabled, Stopping, Holding or Lowering: it was killed or stopped while power
        /// was on). A state file it cannot trust is [`FaultCode::StateFileInvalid`].
        SupervisorRestarted = 28 => "supervisor_restarted",
        /// Row 19 (the patient's limit): a joint beyond the patient's soft range of motion plus
        /// the supervisor's margin.
        PatientRange = 29 => "patient_range",
        /// Row 18 (the patient's limit): a joint faster than its therapy speed times the
        /// supervisor's factor.
        TherapyOverspeed = 30 => "therapy_overspeed",
        /// Row 2: a held posture drifted from where it came to rest, or moved too fast.
        StandstillLost = 31 => "standstill_lost",
        /// Row 2: lowering to the rest posture did not complete in time (blocked).
        LoweringFailed = 32 => "lowering_failed",
        /// Row 29: a control topic had a publisher that is not the stack's own process of the
        /// topic's role (its executable, unit or stack marker differ).
        ForeignPublisher = 33 => "foreign_publisher",
        /// Rows 3, 27: the supervisor's state file is missing although a supervisor already ran
        /// in this boot, cannot be read (or is a symlink), is malformed or fails its checksum, or
        /// disagrees with the boot marker (the value says which:
        /// `supervisor::StateFileProblem`).
        StateFileInvalid = 34 => "state_file_invalid",
        /// Row 2: the compliant hold of a category 1 fault stop drifted further than
        /// `supervisor.fault_hold_max_drift_deg` from where the stop brought the arm to rest,
        /// or a joint that was inside the patient's range (plus margin) left it (category 0).
        FaultHoldLost = 36 => "fault_hold_lost",
    }
}

impl FaultCode {
    /// This code's bit in `SafetyStatus::failing_checks` (bit = code - 1; every code is at
    /// most 64, checked at compile time below; `None` has no bit). The one definition of that
    /// rule.
    pub const fn check_bit(self) -> u64 {
        match self as u32 {
            0 => 0,
            v => 1 << (v - 1),
        }
    }

    /// What was detected, for the operator (`exoctl status`, the report, the demo) and the
    /// supervisor's transition log: the one text of each fault.
    pub const fn description(self) -> &'static str {
        match self {
            Self::None => "no fault",
            Self::EstopPressed => "the e-stop was pressed",
            Self::StopTooSlow => "the joints did not slow down during a controlled stop",
            Self::WatchdogTripped => "hardware watchdog tripped while the relay was closed",
            Self::ControllerStale => "the controller's commands stopped or froze",
            Self::IoStale => "io's sensor data stopped or froze",
            Self::EstimatorStale => "the estimator's state estimate stopped or froze",
            Self::InvalidSample => "non-finite or out-of-range value in a raw sample or estimate",
            Self::DeadlineMisses => "commands repeatedly missed io's output deadline",
            Self::SequenceFault => "replayed, reordered or future samples in a row",
            Self::EncoderJump => "an encoder count jumped further than the joint can move",
            Self::EncoderPotMismatch => "encoder and potentiometer disagree",
            Self::PotRail => "a potentiometer reads at a supply rail (open or shorted)",
            Self::SensorStuck => {
                "encoder count standing still while the potentiometer moves, or an F/T sensor \
                 repeating its reading exactly"
            }
            Self::OverForce => "force or torque at a cuff over the hard limit",
            Self::Overspeed => "a joint exceeded its hard speed limit",
            Self::RangeOfMotion => "a joint left its hard range of motion",
            Self::CommandInvalid => "command non-finite, over a current limit or malformed",
            Self::Overcurrent => "a motor current exceeded its limit",
            Self::CurrentNotTracking => "a motor current did not follow its setpoint",
            Self::CurrentWhileDisabled => {
                "a motor carried current while its amplifier was disabled"
            }
            Self::AmplifierFault => "an amplifier reported a fault",
            Self::RelayWelded => "relay feedback closed while commanded open (welded contacts)",
            Self::EstimatorVerdict => {
                "estimator reports a joint inconsistent or lost its reference"
            }
            Self::ServiceRestarted => "a service restarted while the relay was closed",
            Self::Collision => {
                "estimated external joint torque over the hard limit (collision or spasm)"
            }
            Self::ClockStale => "the time base stalled, went back, or the supervisor missed cycles",
            Self::RelayNotClosing => "relay feedback open while commanded closed",
            Self::SupervisorRestarted => {
                "the supervisor restarted after it ended with motor power on"
            }
            Self::PatientRange => {
                "joint beyond the patient's soft range of motion plus the supervisor's margin"
            }
            Self::TherapyOverspeed => {
                "joint speed over the patient's therapy speed times the supervisor's factor"
            }
            Self::StandstillLost => {
                "a held joint drifted from where it came to rest or moved faster than the \
                 standstill speed"
            }
            Self::LoweringFailed => "the arm was not lowered to its rest posture in time",
            Self::ForeignPublisher => {
                "a process that is not the stack's own published on a control topic"
            }
            Self::FaultHoldLost => {
                "the compliant hold of a category 1 stop drifted or left the patient's range"
            }
            Self::StateFileInvalid => {
                "the supervisor's state file was missing, unreadable or inconsistent with this \
                 boot at start"
            }
        }
    }
}

wire_enum! {
    /// Faults sim_plant can inject (issue "Safety supervision" uses them all).
    PlantFault {
        None = 0 => "none",
        EncoderJump = 1 => "encoder_jump",
        EncoderDrift = 2 => "encoder_drift",
        EncoderStuck = 3 => "encoder_stuck",
        PotDrift = 4 => "pot_drift",
        PotOpen = 5 => "pot_open",
        PotShort = 6 => "pot_short",
        SensorNoise = 7 => "sensor_noise",
        FtOffset = 8 => "ft_offset",
        FtStuck = 9 => "ft_stuck",
        AmpFault = 10 => "amp_fault",
        AmpRunaway = 11 => "amp_runaway",
        RelayWelded = 12 => "relay_welded",
        ExternalTorque = 13 => "external_torque",
        WatchdogLineStuck = 14 => "watchdog_line_stuck",
    }
}

wire_enum! {
    /// Why a request was refused.
    RejectReason {
        None = 0 => "none",
        DeadmanNotHeld = 1 => "deadman_not_held",
        FaultLatched = 2 => "fault_latched",
        FaultPersists = 3 => "fault_persists",
        ServicesNotReady = 4 => "services_not_ready",
        NotReferenced = 5 => "not_referenced",
        NotInFault = 6 => "not_in_fault",
        InvalidRequest = 7 => "invalid_request",
        NotEnabled = 8 => "not_enabled",
        OutOfRange = 9 => "out_of_range",
        EstopPressed = 10 => "estop_pressed",
        Busy = 11 => "busy",
        /// The recording policy (`supervisor.require_recorder`) is on and the recorder is
        /// missing, not keeping up or cannot write (fault catalogue row 24).
        RecorderNotReady = 12 => "recorder_not_ready",
        /// A service of the stack runs with another configuration or robot file than the
        /// supervisor (its `ServiceInfo::config_hash` differs).
        ConfigurationMismatch = 13 => "configuration_mismatch",
        /// Passive (zero torque) with motor power on needs the arm at rest in the robot's
        /// supported rest posture: anywhere else it would fall.
        NotAtRest = 14 => "not_at_rest",
        /// A control topic has a publisher that is not the stack's own process of its role
        /// (fault catalogue row 29).
        ForeignPublisher = 15 => "foreign_publisher",
        /// Reset or enable with a joint faster than the rest speed, or not yet still for the
        /// settle time (`supervisor.rest_speed`, `supervisor.settle_ms`): power returns only
        /// to an arm at rest. The response names the joint and its speed.
        JointMoving = 16 => "joint_moving",
        /// Enable with the dead-man held but not pressed anew: since the supervisor started,
        /// since the last enable and since the last fault, an enable needs a new press (a
        /// release seen, then held), not a level held throughout.
        DeadmanNotPressed = 17 => "deadman_not_pressed",
    }
}

// `SafetyStatus::failing_checks` carries one bit per fault code (bit = code - 1) in a u64, and
// the supervisor's `FailSet` keeps one entry per bit: a code above 64 would be silently lost
// from both, so it fails to compile here instead (widen the field first).
const _: () = {
    let mut i = 0;
    while i < FaultCode::ALL.len() {
        let code = FaultCode::ALL[i] as u32;
        assert!(code <= 64, "a fault code above 64");
        i += 1;
    }
};
