//! The CDR layout of every recorded payload: one field list per type, in struct order.

use ipc_types::events::{OperatorEvent, SupervisorCycle};
use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, GroundTruth, Header, HwSensors, RawSensors,
    RecorderStatus, SafetyOutputs, SafetyStatus,
};

use crate::cdr::cdr_message;

cdr_message!(HwSensors {
    header: Header,
    n_joints: u32,
    n_ft: u32,
    inputs: u32,
    amp_fault: u32,
    encoder_counts: [i64; 8],
    pot_adc: [u32; 8],
    current_adc: [i32; 8],
    ft_counts: [[i32; 6]; 2],
});

cdr_message!(AmpOutputs {
    header: Header,
    n_joints: u32,
    enable: u32,
    brake_release: u32,
    _reserved as "reserved": u32,
    current_a: [f64; 8],
});

cdr_message!(SafetyOutputs {
    header: Header,
    relay_close: u32,
    watchdog_level: u32,
    watchdog_reset: u32,
    fault_latch: u32,
});

cdr_message!(RawSensors {
    header: Header,
    n_joints: u32,
    n_ft: u32,
    inputs: u32,
    amp_fault: u32,
    io_flags: u32,
    amp_enabled_out: u32,
    commands_missed: u64,
    commands_rejected: u64,
    encoder_counts: [i64; 8],
    q_encoder_rel: [f64; 8],
    pot_adc: [u32; 8],
    q_pot: [f64; 8],
    current_measured_a: [f64; 8],
    current_out_a: [f64; 8],
    ft: [[f64; 6]; 2],
});

cdr_message!(Estimate {
    header: Header,
    n_joints: u32,
    referenced: u32,
    joint_ok: u32,
    _reserved as "reserved": u32,
    q: [f64; 8],
    qd: [f64; 8],
    residual: [f64; 8],
    end_point: [f64; 3],
    humerus_head: [f64; 3],
});

cdr_message!(Command {
    header: Header,
    n_joints: u32,
    mode: u32,
    flags: u32,
    _reserved as "reserved": u32,
    current_a: [f64; 8],
    torque_nm: [f64; 8],
    q_ref: [f64; 8],
    qd_ref: [f64; 8],
});

cdr_message!(SafetyStatus {
    header: Header,
    state: u32,
    fault: u32,
    fault_joint: u32,
    relay_closed: u32,
    inputs: u32,
    services_alive: u32,
    alarms: u32,
    foreign_pid: u32,
    enable_blocked: u32,
    enable_blocked_joint: u32,
    failing_checks: u64,
    fault_value: f64,
    fault_t_ns: u64,
    last_seq: [u64; 6],
});

cdr_message!(ClockTick {
    header: Header,
    period_ns: u64,
});

cdr_message!(GroundTruth {
    header: Header,
    n_joints: u32,
    flags: u32,
    amp_enabled: u32,
    fault_kind: u32,
    fault_joint: u32,
    _reserved as "reserved": u32,
    fault_magnitude: f64,
    fault_start_ns: u64,
    io_missing_cycles: u64,
    supervisor_missing_cycles: u64,
    wall_ns: u64,
    real_time_factor: f64,
    q: [f64; 8],
    qd: [f64; 8],
    motor_current_a: [f64; 8],
    motor_torque_nm: [f64; 8],
    patient_torque_nm: [f64; 8],
});

cdr_message!(RecorderStatus {
    header: Header,
    flags: u32,
    n_streams: u32,
    received: [u64; 16],
    gaps: [u64; 16],
    dropped: u64,
    bytes_written: u64,
});

cdr_message!(OperatorEvent {
    header: Header,
    source: u32,
    kind: u32,
    request_kind: u32,
    accepted: u32,
    reason: u32,
    joint: u32,
    request_code: u32,
    result_code: u32,
    fault: u32,
    n_joints: u32,
    value: f64,
    result_value: f64,
    at_ns: u64,
    duration_ns: u64,
    result_t_ns: u64,
    target: [f64; 8],
    text: [u8; 64],
});

cdr_message!(SupervisorCycle {
    header: Header,
    present: u32,
    requests: u32,
    raw_instance: u64,
    raw_seq: u64,
    estimate_instance: u64,
    estimate_seq: u64,
    command_instance: u64,
    command_seq: u64,
    recorder_instance: u64,
    recorder_seq: u64,
});
