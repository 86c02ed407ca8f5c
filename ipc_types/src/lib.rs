//! Every payload of the exo stack, in one place: plain data, no IPC.
//!
//! Payloads are fixed-size `#[repr(C)]` plain data, sized for the largest robot
//! ([`MAX_JOINTS`]) with the active joint count inside the sample. Every sample starts with a
//! [`Header`]. Enumerations travel as `u32` and are decoded with `TryFrom`, so that a value from
//! another process can never panic a consumer. Every payload is a [`WireType`] ([`wire`]: its
//! name on the wire and a compile-time check of its layout), which is all the transport needs:
//! the service definitions — names, QoS, contracts, opening — are the `ipc_topics` crate's, so
//! that the pure cores, which use these types, never compile iceoryx2.

pub mod codes;
pub mod events;
pub mod recorder;
pub mod requests;
pub mod service_info;
pub mod tamper;
pub mod wire;

pub use codes::*;
pub use recorder::{MAX_RECORDED_STREAMS, RecorderStatus, recorder_flag_bits};
pub use wire::{Plain, WireType};

/// Joints in the largest robot we support (every seed robot fits).
pub const MAX_JOINTS: usize = 8;
/// Force/torque sensors per robot (a cuff on the upper and one on the lower arm).
pub const MAX_FT_SENSORS: usize = 2;
/// Buffer of a subscriber on the control path, in samples: small, so a consumer always sees
/// recent data, and the most one drain of such a port can hand a core at once (a core sizes
/// its per-cycle storage by it). `ipc_topics` opens the control path's subscribers with it.
pub const CONTROL_BUFFER: usize = 4;

/// Per-joint array of SI values (rad, rad/s, A, Nm), indexed in the robot file's joint order.
pub type JointArray = [f64; MAX_JOINTS];

/// Common header of every sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct Header {
    /// Sequence number of this publisher instance, counting from 0 at its start.
    pub seq: u64,
    /// `seq` of the sample this one was computed from (0 where there is none).
    pub source_seq: u64,
    /// Time of the cycle this sample belongs to, in ns of the stack's time base (plant time in
    /// lockstep, CLOCK_MONOTONIC otherwise): io's sample instant, copied downstream.
    pub t_ns: u64,
    /// Identifies the publishing process instance; changes when the publisher restarts.
    pub instance: u64,
    /// When the publishing stage had the input this sample was computed from: its wait
    /// returned (CLOCK_MONOTONIC ns in every mode, also in lockstep). With [`Self::sent_ns`],
    /// the timing of the hop that brought the input and of the stage's work on it. Timing only:
    /// no step function reads it. 0 where the publisher is not a cycle stage.
    pub woke_ns: u64,
    /// CLOCK_MONOTONIC ns just before this sample was published (0: as [`Self::woke_ns`]).
    pub sent_ns: u64,
}
crate::wire::wire_type!(Header = "exo::Header" {
    seq,
    source_seq,
    t_ns,
    instance,
    woke_ns,
    sent_ns
});

/// Bytes of [`Header`] in every sample.
pub const HEADER_BYTES: usize = 48;

impl Header {
    /// Stamps the stage's timing: it had its input at `woke_ns` and publishes at `sent_ns`.
    pub fn stamp(&mut self, woke_ns: u64, sent_ns: u64) {
        self.woke_ns = woke_ns;
        self.sent_ns = sent_ns;
    }

    /// This header as the stage's step function made it: without the timing stamps (which
    /// differ from run to run even in lockstep; replay compares the rest).
    pub fn without_timing(mut self) -> Header {
        self.stamp(0, 0);
        self
    }
}

/// Bits of [`HwSensors::inputs`] and [`RawSensors::inputs`] (digital inputs of the robot).
pub mod input_bits {
    /// The e-stop button is pressed (its contact is open).
    pub const ESTOP_PRESSED: u32 = 1 << 0;
    /// The therapist holds the dead-man button.
    pub const DEADMAN_HELD: u32 = 1 << 1;
    /// Relay auxiliary contact: the motor power relay is closed.
    pub const RELAY_FEEDBACK_CLOSED: u32 = 1 << 2;
    /// Status output of the hardware watchdog: it holds the relay open now (at power-up, and
    /// after a trip until its pulses are in window again with the relay commanded open).
    pub const WATCHDOG_TRIPPED: u32 = 1 << 3;
    /// Status output of the hardware watchdog's restart latch: it tripped while the relay was
    /// commanded closed, and holds motor power off until the supervisor pulses
    /// [`SafetyOutputs::watchdog_reset`](crate::SafetyOutputs::watchdog_reset) after an
    /// operator reset. Never set at power-up. The same latch also keeps every fault the
    /// supervisor latches: it is set while [`SafetyOutputs::fault_latch`](crate::SafetyOutputs::fault_latch)
    /// is high, so that a restarted supervisor whose state file was rewritten or deleted still
    /// finds it set.
    pub const WATCHDOG_LATCHED: u32 = 1 << 4;
}

/// The robot's electronics as read in one cycle: what the ADCs and counters deliver, before io
/// converts it to SI units. Published by sim_plant (or read by a hardware backend).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct HwSensors {
    pub header: Header,
    pub n_joints: u32,
    pub n_ft: u32,
    /// [`input_bits`].
    pub inputs: u32,
    /// Amplifier fault inputs, one bit per joint.
    pub amp_fault: u32,
    /// Incremental encoder counts since power-up (motor side), per joint.
    pub encoder_counts: [i64; MAX_JOINTS],
    /// Potentiometer ADC codes, per joint.
    pub pot_adc: [u32; MAX_JOINTS],
    /// Amplifier current monitor ADC codes (signed), per joint.
    pub current_adc: [i32; MAX_JOINTS],
    /// Force/torque sensor gauge counts: fx, fy, fz, tx, ty, tz per sensor.
    pub ft_counts: [[i32; 6]; MAX_FT_SENSORS],
}
crate::wire::wire_type!(HwSensors = "exo::HwSensors" {
    header,
    n_joints,
    n_ft,
    inputs,
    amp_fault,
    encoder_counts,
    pot_adc,
    current_adc,
    ft_counts
});

/// What io writes to the current amplifiers in one cycle. Consumed by sim_plant.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct AmpOutputs {
    pub header: Header,
    pub n_joints: u32,
    /// Amplifier enable lines, one bit per joint.
    pub enable: u32,
    /// Holding-brake release lines, one bit per joint with a brake: a set bit energises the
    /// brake's coil and releases it; a clear bit (and any joint without a brake) leaves it
    /// engaged. io sets a bit only together with that joint's enable bit.
    pub brake_release: u32,
    pub _reserved: u32,
    /// Current setpoints in A (the analogue outputs), per joint. Zero where not enabled.
    pub current_a: JointArray,
}
crate::wire::wire_type!(AmpOutputs = "exo::AmpOutputs" {
    header,
    n_joints,
    enable,
    brake_release,
    _reserved,
    current_a
});

/// The supervisor's digital outputs to the relay circuit and the hardware watchdog.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct SafetyOutputs {
    pub header: Header,
    /// 1: close (energise) the motor power relay; 0: open it.
    pub relay_close: u32,
    /// Level of the watchdog pulse line (0 or 1); the watchdog wants edges within its window.
    pub watchdog_level: u32,
    /// The watchdog's manual reset line (0 or 1): a rising edge while the relay is commanded
    /// open clears its restart latch ([`input_bits::WATCHDOG_LATCHED`]). The supervisor raises
    /// it only after an accepted operator reset.
    pub watchdog_reset: u32,
    /// The fault-latch line (0 or 1): high while the supervisor is in Fault. The safety relay
    /// latches it like a watchdog trip with the relay closed ([`input_bits::WATCHDOG_LATCHED`]),
    /// and only a rising edge of [`Self::watchdog_reset`] with this line low and the relay
    /// commanded open clears it: the latch lives in the hardware, not only in the state file.
    pub fault_latch: u32,
}
crate::wire::wire_type!(SafetyOutputs = "exo::SafetyOutputs" {
    header,
    relay_close,
    watchdog_level,
    watchdog_reset,
    fault_latch
});

/// Bits of [`RawSensors::io_flags`]: what io did in the previous cycle.
pub mod io_flag_bits {
    /// The command for the previous cycle did not arrive by the output deadline.
    pub const COMMAND_MISSED: u32 = 1 << 0;
    /// The command for the previous cycle was rejected (not finite, over a limit, wrong cycle).
    pub const COMMAND_REJECTED: u32 = 1 << 1;
    /// Output was gated off because the safety status did not allow motion or was not fresh.
    pub const GATED_BY_STATUS: u32 = 1 << 2;
    /// The hardware sample was invalid (wrong joint count, sequence not advancing) and dropped.
    pub const HW_SAMPLE_INVALID: u32 = 1 << 3;
    /// The electronics restarted (a new hardware instance: encoder counters start again from
    /// wherever the arm is), set in the first raw sample after it: absolute referencing must
    /// be redone.
    pub const HW_RESTARTED: u32 = 1 << 4;
}

/// io's sensor sample in SI units, one per cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct RawSensors {
    pub header: Header,
    pub n_joints: u32,
    pub n_ft: u32,
    /// [`input_bits`].
    pub inputs: u32,
    /// Amplifier fault inputs, one bit per joint.
    pub amp_fault: u32,
    /// [`io_flag_bits`] for the previous cycle.
    pub io_flags: u32,
    /// Amplifier enable bits io wrote in the previous cycle.
    pub amp_enabled_out: u32,
    /// Commands that missed io's output deadline since io started.
    pub commands_missed: u64,
    /// Commands io rejected since it started.
    pub commands_rejected: u64,
    /// Encoder counts as read (motor side, relative to power-up).
    pub encoder_counts: [i64; MAX_JOINTS],
    /// Joint angle from the encoder in rad, relative to the angle at power-up.
    pub q_encoder_rel: JointArray,
    /// Potentiometer ADC codes as read (kept for rail detection).
    pub pot_adc: [u32; MAX_JOINTS],
    /// Absolute joint angle from the potentiometer in rad.
    pub q_pot: JointArray,
    /// Measured motor current in A.
    pub current_measured_a: JointArray,
    /// Current setpoint io wrote in the previous cycle, in A.
    pub current_out_a: JointArray,
    /// Forces (N) and torques (Nm) per F/T sensor.
    pub ft: [[f64; 6]; MAX_FT_SENSORS],
}
crate::wire::wire_type!(RawSensors = "exo::RawSensors" {
    header,
    n_joints,
    n_ft,
    inputs,
    amp_fault,
    io_flags,
    amp_enabled_out,
    commands_missed,
    commands_rejected,
    encoder_counts,
    q_encoder_rel,
    pot_adc,
    q_pot,
    current_measured_a,
    current_out_a,
    ft
});

/// The estimator's state estimate, one per raw sample.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct Estimate {
    pub header: Header,
    pub n_joints: u32,
    /// 1 once absolute referencing from the potentiometers is complete; until then q is invalid.
    pub referenced: u32,
    /// Per-joint consistency verdict (encoder vs potentiometer), bit set = consistent.
    pub joint_ok: u32,
    pub _reserved: u32,
    /// Joint position, rad.
    pub q: JointArray,
    /// Joint velocity, rad/s (filtered).
    pub qd: JointArray,
    /// Encoder-minus-potentiometer residual, rad.
    pub residual: JointArray,
    /// End point (wrist/hand) in the base frame, m.
    pub end_point: [f64; 3],
    /// Humerus head (shoulder centre) in the base frame, m.
    pub humerus_head: [f64; 3],
}
crate::wire::wire_type!(Estimate = "exo::Estimate" {
    header,
    n_joints,
    referenced,
    joint_ok,
    _reserved,
    q,
    qd,
    residual,
    end_point,
    humerus_head
});

/// Bits of [`Command::flags`].
pub mod command_flag_bits {
    /// A trajectory is being followed.
    pub const TRAJECTORY_ACTIVE: u32 = 1 << 0;
    /// The reference is clamped at a soft range-of-motion limit.
    pub const AT_SOFT_LIMIT: u32 = 1 << 1;
    /// The controller is yielding to an interaction force above its soft limit.
    pub const YIELDING: u32 = 1 << 2;
    /// The controller is decelerating for a category 1 stop.
    pub const STOPPING: u32 = 1 << 3;
    /// The controller holds compliantly (reduced stiffness and damping, gravity compensated):
    /// the hold of a category 1 fault stop (`alarm_bits::FAULT_STOP` in Holding).
    pub const COMPLIANT_HOLD: u32 = 1 << 4;
}

/// The controller's output, one per estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct Command {
    pub header: Header,
    pub n_joints: u32,
    /// [`ControlMode`] as u32.
    pub mode: u32,
    /// [`command_flag_bits`].
    pub flags: u32,
    pub _reserved: u32,
    /// Motor current setpoint, A (what io is asked to write).
    pub current_a: JointArray,
    /// Joint torque the current corresponds to, Nm.
    pub torque_nm: JointArray,
    /// Reference position, rad (equal to the measured position in passive/transparent mode).
    pub q_ref: JointArray,
    /// Reference velocity, rad/s.
    pub qd_ref: JointArray,
}
crate::wire::wire_type!(Command = "exo::Command" {
    header,
    n_joints,
    mode,
    flags,
    _reserved,
    current_a,
    torque_nm,
    q_ref,
    qd_ref
});

/// The supervisor's decision, one per cycle. Read by io (gating), the controller, exoctl.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct SafetyStatus {
    pub header: Header,
    /// [`SafetyState`] as u32.
    pub state: u32,
    /// Latched [`FaultCode`] as u32 (0 = none).
    pub fault: u32,
    /// Joint the fault concerns, or [`NO_JOINT`].
    pub fault_joint: u32,
    /// 1 while the relay is commanded closed.
    pub relay_closed: u32,
    /// [`input_bits`] as the supervisor saw them this cycle.
    pub inputs: u32,
    /// Bit per [`ServiceId`]: the service's stream is alive and fresh.
    pub services_alive: u32,
    /// [`alarm_bits`]: conditions that do not stop the robot but must be shown to the operator.
    pub alarms: u32,
    /// The pid of a process that is not the stack's own and publishes on a control topic, as
    /// the supervisor last found it (0: none). Enable and reset are refused while it is set.
    pub foreign_pid: u32,
    /// The [`RejectReason`] an enable request would get now, the dead-man's press aside (0:
    /// none; always 0 in Enabled). Ready is shown only while it is 0; Off, Holding or Fault
    /// with it set say what blocks the enable.
    pub enable_blocked: u32,
    /// The joint `enable_blocked` concerns ([`NO_JOINT`] where none; `joint_moving`: the joint
    /// that moves).
    pub enable_blocked_joint: u32,
    /// Checks failing in this cycle (bit = [`FaultCode`] value - 1, every code is at most 64,
    /// checked at compile time).
    pub failing_checks: u64,
    /// The measured value that tripped the latched fault (unit depends on the fault).
    pub fault_value: f64,
    /// Cycle time at which the fault was latched.
    pub fault_t_ns: u64,
    /// Last `seq` seen per [`ServiceId`].
    pub last_seq: [u64; SERVICE_COUNT],
}
crate::wire::wire_type!(SafetyStatus = "exo::SafetyStatus" {
    header,
    state,
    fault,
    fault_joint,
    relay_closed,
    inputs,
    services_alive,
    alarms,
    foreign_pid,
    enable_blocked,
    enable_blocked_joint,
    failing_checks,
    fault_value,
    fault_t_ns,
    last_seq
});

/// Bits of [`SafetyStatus::alarms`].
pub mod alarm_bits {
    /// The recorder is not attached, not keeping up, or cannot write (catalogue row 24). With
    /// the recording policy on, no enable is accepted while it is set.
    pub const RECORDER: u32 = 1 << 0;
    /// A soft limit is active (soft overspeed stop, soft force or collision yield).
    pub const SOFT_LIMIT: u32 = 1 << 1;
    /// The posture has been held (Holding) longer than `supervisor.max_hold_s`: the arm stays
    /// held under standstill monitoring (nothing moves without the dead-man); the operator
    /// should press the dead-man and resume or lower it.
    pub const HOLD_TIMEOUT: u32 = 1 << 2;
    /// A category 1 fault stop is under way (states Stopping, Holding, Lowering): the status's
    /// `fault`, `fault_joint`, `fault_value` and `fault_t_ns` carry its cause; it ends in Fault
    /// with the relay open once the arm is lowered to rest.
    pub const FAULT_STOP: u32 = 1 << 4;
    /// Every client slot of the supervisor's operator or stop service is taken: an operator's
    /// request over it would find no route (stops still go over the stop socket).
    pub const OPERATOR_CLIENTS_EXHAUSTED: u32 = 1 << 3;
}

/// One cycle of the simulated plant's clock. Paces the supervisor in simulation; in production
/// the supervisor runs on its own timer.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct ClockTick {
    pub header: Header,
    pub period_ns: u64,
}
crate::wire::wire_type!(ClockTick = "exo::ClockTick" {
    header,
    period_ns
});

/// Bits of [`GroundTruth::flags`].
pub mod truth_bits {
    /// Motor power is on: the relay contacts are closed (a welded relay keeps power on even
    /// while the watchdog has tripped: that is the hazard of catalogue row 23).
    pub const POWERED: u32 = 1 << 0;
    pub const RELAY_CLOSED: u32 = 1 << 1;
    pub const WATCHDOG_TRIPPED: u32 = 1 << 2;
    pub const ESTOP_PRESSED: u32 = 1 << 3;
    pub const DEADMAN_HELD: u32 = 1 << 4;
    /// io's amplifier output for this cycle arrived.
    pub const IO_OUTPUT_RECEIVED: u32 = 1 << 5;
    /// The supervisor's relay/watchdog output for this cycle arrived.
    pub const SUPERVISOR_OUTPUT_RECEIVED: u32 = 1 << 6;
    pub const LOCKSTEP: u32 = 1 << 7;
}

/// The simulated plant's ground truth, one per cycle: for tests and audits, never for control.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct GroundTruth {
    pub header: Header,
    pub n_joints: u32,
    /// [`truth_bits`].
    pub flags: u32,
    /// Amplifiers actually enabled (enable line high and motor power on), bit per joint.
    pub amp_enabled: u32,
    /// Injected [`PlantFault`] as u32 (0 = none).
    pub fault_kind: u32,
    pub fault_joint: u32,
    pub _reserved: u32,
    pub fault_magnitude: f64,
    /// Plant time at which the injected fault became active (0 = none).
    pub fault_start_ns: u64,
    /// Cycles in which io's output did not arrive.
    pub io_missing_cycles: u64,
    /// Cycles in which the supervisor's output did not arrive.
    pub supervisor_missing_cycles: u64,
    /// CLOCK_MONOTONIC at which the plant published this sample, ns. In real time
    /// `wall_ns - header.t_ns` is how late the plant itself woke up for the cycle.
    pub wall_ns: u64,
    /// Simulated seconds per wall-clock second over the last second of wall time (0 until a
    /// second has passed). About 1 in real time and in paced lockstep at factor 1; below the
    /// configured factor when the machine cannot keep up.
    pub real_time_factor: f64,
    /// True joint position, rad.
    pub q: JointArray,
    /// True joint velocity, rad/s.
    pub qd: JointArray,
    /// Actual motor current, A.
    pub motor_current_a: JointArray,
    /// Joint torque produced by the motors, Nm.
    pub motor_torque_nm: JointArray,
    /// Torque the virtual patient applies, Nm.
    pub patient_torque_nm: JointArray,
}
crate::wire::wire_type!(GroundTruth = "exo::GroundTruth" {
    header,
    n_joints,
    flags,
    amp_enabled,
    fault_kind,
    fault_joint,
    _reserved,
    fault_magnitude,
    fault_start_ns,
    io_missing_cycles,
    supervisor_missing_cycles,
    wall_ns,
    real_time_factor,
    q,
    qd,
    motor_current_a,
    motor_torque_nm,
    patient_torque_nm
});

const _: () = assert!(core::mem::size_of::<Header>() == HEADER_BYTES);
const _: () =
    assert!(core::mem::size_of::<HwSensors>() == crate::HEADER_BYTES + 16 + 64 + 32 + 32 + 48);
const _: () = assert!(core::mem::size_of::<AmpOutputs>() == crate::HEADER_BYTES + 16 + 64);
const _: () = assert!(core::mem::size_of::<SafetyOutputs>() == crate::HEADER_BYTES + 16);
const _: () = assert!(
    core::mem::size_of::<RawSensors>() == crate::HEADER_BYTES + 24 + 16 + 64 * 2 + 32 + 64 * 3 + 96
);
const _: () = assert!(core::mem::size_of::<Estimate>() == crate::HEADER_BYTES + 16 + 64 * 3 + 48);
const _: () = assert!(core::mem::size_of::<Command>() == crate::HEADER_BYTES + 16 + 64 * 4);
const _: () = assert!(
    core::mem::size_of::<SafetyStatus>() == crate::HEADER_BYTES + 40 + 24 + 8 * SERVICE_COUNT
);
const _: () = assert!(core::mem::size_of::<ClockTick>() == crate::HEADER_BYTES + 8);
const _: () =
    assert!(core::mem::size_of::<GroundTruth>() == crate::HEADER_BYTES + 24 + 32 + 16 + 64 * 5);

/// Joint index meaning "no joint".
pub const NO_JOINT: u32 = u32::MAX;

/// True if every one of the first `n` values is finite.
pub fn all_finite(values: &[f64], n: usize) -> bool {
    values.iter().take(n).all(|v| v.is_finite())
}

/// Bit mask with the lowest `n` bits set (for per-joint bit fields).
pub const fn joint_mask(n: usize) -> u32 {
    if n >= 32 { u32::MAX } else { (1u32 << n) - 1 }
}

macro_rules! zeroed_default {
    ($($t:ty),*) => {$(
        impl Default for $t {
            fn default() -> Self {
                // Every field is a number or an array of numbers: all-zero is a valid value.
                Self::zeroed()
            }
        }
    )*};
}

macro_rules! impl_zeroed {
    ($t:ident { $($field:ident : $value:expr),* $(,)? }) => {
        impl $t {
            /// A sample with every field zero.
            pub const fn zeroed() -> Self {
                Self { $($field: $value),* }
            }
        }
    };
}

const H0: Header = Header {
    seq: 0,
    source_seq: 0,
    t_ns: 0,
    instance: 0,
    woke_ns: 0,
    sent_ns: 0,
};
const J0: JointArray = [0.0; MAX_JOINTS];

impl_zeroed!(HwSensors {
    header: H0,
    n_joints: 0,
    n_ft: 0,
    inputs: 0,
    amp_fault: 0,
    encoder_counts: [0; MAX_JOINTS],
    pot_adc: [0; MAX_JOINTS],
    current_adc: [0; MAX_JOINTS],
    ft_counts: [[0; 6]; MAX_FT_SENSORS],
});
impl_zeroed!(AmpOutputs {
    header: H0,
    n_joints: 0,
    enable: 0,
    brake_release: 0,
    _reserved: 0,
    current_a: J0
});
impl_zeroed!(SafetyOutputs {
    header: H0,
    relay_close: 0,
    watchdog_level: 0,
    watchdog_reset: 0,
    fault_latch: 0,
});
impl_zeroed!(RawSensors {
    header: H0,
    n_joints: 0,
    n_ft: 0,
    inputs: 0,
    amp_fault: 0,
    io_flags: 0,
    amp_enabled_out: 0,
    commands_missed: 0,
    commands_rejected: 0,
    encoder_counts: [0; MAX_JOINTS],
    q_encoder_rel: J0,
    pot_adc: [0; MAX_JOINTS],
    q_pot: J0,
    current_measured_a: J0,
    current_out_a: J0,
    ft: [[0.0; 6]; MAX_FT_SENSORS],
});
impl_zeroed!(Estimate {
    header: H0,
    n_joints: 0,
    referenced: 0,
    joint_ok: 0,
    _reserved: 0,
    q: J0,
    qd: J0,
    residual: J0,
    end_point: [0.0; 3],
    humerus_head: [0.0; 3],
});
impl_zeroed!(Command {
    header: H0,
    n_joints: 0,
    mode: 0,
    flags: 0,
    _reserved: 0,
    current_a: J0,
    torque_nm: J0,
    q_ref: J0,
    qd_ref: J0,
});
impl_zeroed!(SafetyStatus {
    header: H0,
    state: 0,
    fault: 0,
    fault_joint: NO_JOINT,
    relay_closed: 0,
    inputs: 0,
    services_alive: 0,
    alarms: 0,
    foreign_pid: 0,
    enable_blocked: 0,
    enable_blocked_joint: NO_JOINT,
    failing_checks: 0,
    fault_value: 0.0,
    fault_t_ns: 0,
    last_seq: [0; SERVICE_COUNT],
});
impl_zeroed!(ClockTick {
    header: H0,
    period_ns: 0
});
impl_zeroed!(GroundTruth {
    header: H0,
    n_joints: 0,
    flags: 0,
    amp_enabled: 0,
    fault_kind: 0,
    fault_joint: NO_JOINT,
    _reserved: 0,
    fault_magnitude: 0.0,
    fault_start_ns: 0,
    io_missing_cycles: 0,
    supervisor_missing_cycles: 0,
    wall_ns: 0,
    real_time_factor: 0.0,
    q: J0,
    qd: J0,
    motor_current_a: J0,
    motor_torque_nm: J0,
    patient_torque_nm: J0,
});
zeroed_default!(
    HwSensors,
    AmpOutputs,
    SafetyOutputs,
    RawSensors,
    Estimate,
    Command,
    SafetyStatus,
    ClockTick,
    GroundTruth
);

impl SafetyStatus {
    /// The decoded state; an unknown value decodes as `None` and must be treated as not enabled.
    pub fn safety_state(&self) -> Option<SafetyState> {
        SafetyState::try_from(self.state).ok()
    }
    /// True if this status allows io to drive the amplifiers (Enabled, Stopping, Holding,
    /// Lowering: every state with the relay closed; a held or lowering arm needs its current).
    pub fn allows_motion(&self) -> bool {
        matches!(
            self.safety_state(),
            Some(
                SafetyState::Enabled
                    | SafetyState::Stopping
                    | SafetyState::Holding
                    | SafetyState::Lowering
            )
        ) && self.relay_closed == 1
    }
}

impl GroundTruth {
    pub fn powered(&self) -> bool {
        self.flags & truth_bits::POWERED != 0
    }
}
