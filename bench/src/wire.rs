//! Serde mirrors of the payloads and their postcard encoding, for the socket variant (c): the
//! hand-rolled multi-process design serialises every sample. `ipc_types` stays serde-free; the
//! mirrors use serde's remote derive, so a field added to a payload fails to compile here
//! instead of being silently left out.
//!
//! postcard: compact (varint integers, raw little-endian floats), encodes into a caller's buffer
//! without allocating, and is already in the dependency tree through iceoryx2-cal.

use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, Header, HwSensors, MAX_FT_SENSORS, MAX_JOINTS,
    RawSensors, SERVICE_COUNT, SafetyOutputs, SafetyStatus,
};
use serde::{Deserialize, Serialize};

/// The largest encoded sample (RawSensors is about 600 bytes).
pub const MAX_ENCODED: usize = 1024;

/// Encoding or decoding a sample failed.
#[derive(Debug)]
pub struct WireCodecError(pub postcard::Error);

impl std::fmt::Display for WireCodecError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "postcard: {}", self.0)
    }
}

impl std::error::Error for WireCodecError {}

/// A payload with a serialised form.
pub trait Wire: Sized {
    /// Writes the encoding into `buf`; returns its length.
    fn encode(&self, buf: &mut [u8]) -> Result<usize, WireCodecError>;
    fn decode(bytes: &[u8]) -> Result<Self, WireCodecError>;
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "Header")]
struct HeaderDef {
    seq: u64,
    source_seq: u64,
    t_ns: u64,
    instance: u64,
    woke_ns: u64,
    sent_ns: u64,
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "HwSensors")]
struct HwSensorsDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    n_joints: u32,
    n_ft: u32,
    inputs: u32,
    amp_fault: u32,
    encoder_counts: [i64; MAX_JOINTS],
    pot_adc: [u32; MAX_JOINTS],
    current_adc: [i32; MAX_JOINTS],
    ft_counts: [[i32; 6]; MAX_FT_SENSORS],
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "AmpOutputs")]
struct AmpOutputsDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    n_joints: u32,
    enable: u32,
    brake_release: u32,
    _reserved: u32,
    current_a: [f64; MAX_JOINTS],
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "SafetyOutputs")]
struct SafetyOutputsDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    relay_close: u32,
    watchdog_level: u32,
    watchdog_reset: u32,
    fault_latch: u32,
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "RawSensors")]
struct RawSensorsDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    n_joints: u32,
    n_ft: u32,
    inputs: u32,
    amp_fault: u32,
    io_flags: u32,
    amp_enabled_out: u32,
    commands_missed: u64,
    commands_rejected: u64,
    encoder_counts: [i64; MAX_JOINTS],
    q_encoder_rel: [f64; MAX_JOINTS],
    pot_adc: [u32; MAX_JOINTS],
    q_pot: [f64; MAX_JOINTS],
    current_measured_a: [f64; MAX_JOINTS],
    current_out_a: [f64; MAX_JOINTS],
    ft: [[f64; 6]; MAX_FT_SENSORS],
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "Estimate")]
struct EstimateDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    n_joints: u32,
    referenced: u32,
    joint_ok: u32,
    _reserved: u32,
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    residual: [f64; MAX_JOINTS],
    end_point: [f64; 3],
    humerus_head: [f64; 3],
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "Command")]
struct CommandDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    n_joints: u32,
    mode: u32,
    flags: u32,
    _reserved: u32,
    current_a: [f64; MAX_JOINTS],
    torque_nm: [f64; MAX_JOINTS],
    q_ref: [f64; MAX_JOINTS],
    qd_ref: [f64; MAX_JOINTS],
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "SafetyStatus")]
struct SafetyStatusDef {
    #[serde(with = "HeaderDef")]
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
    last_seq: [u64; SERVICE_COUNT],
}

#[derive(Serialize, Deserialize)]
#[serde(remote = "ClockTick")]
struct ClockTickDef {
    #[serde(with = "HeaderDef")]
    header: Header,
    period_ns: u64,
}

/// Implements [`Wire`] for a payload through a newtype over its remote definition.
macro_rules! wire {
    ($payload:ty, $def:literal, $wrapper:ident) => {
        #[derive(Serialize, Deserialize)]
        struct $wrapper(#[serde(with = $def)] $payload);

        impl Wire for $payload {
            fn encode(&self, buf: &mut [u8]) -> Result<usize, WireCodecError> {
                postcard::to_slice(&$wrapper(*self), buf)
                    .map(|used| used.len())
                    .map_err(WireCodecError)
            }
            fn decode(bytes: &[u8]) -> Result<Self, WireCodecError> {
                postcard::from_bytes::<$wrapper>(bytes)
                    .map(|w| w.0)
                    .map_err(WireCodecError)
            }
        }
    };
}

wire!(HwSensors, "HwSensorsDef", HwSensorsWire);
wire!(AmpOutputs, "AmpOutputsDef", AmpOutputsWire);
wire!(SafetyOutputs, "SafetyOutputsDef", SafetyOutputsWire);
wire!(RawSensors, "RawSensorsDef", RawSensorsWire);
wire!(Estimate, "EstimateDef", EstimateWire);
wire!(Command, "CommandDef", CommandWire);
wire!(SafetyStatus, "SafetyStatusDef", SafetyStatusWire);
wire!(ClockTick, "ClockTickDef", ClockTickWire);

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: Wire + PartialEq + std::fmt::Debug>(value: T) {
        let mut buf = [0u8; MAX_ENCODED];
        let n = value.encode(&mut buf).expect("encodes");
        assert!(n <= MAX_ENCODED);
        assert_eq!(T::decode(&buf[..n]).expect("decodes"), value);
    }

    #[test]
    fn every_payload_survives_the_socket_encoding_unchanged() {
        let header = Header {
            seq: 7,
            source_seq: 6,
            t_ns: 123_456_789_000,
            instance: u64::MAX - 3,
            woke_ns: 0,
            sent_ns: 0,
        };
        let mut raw = RawSensors::zeroed();
        raw.header = header;
        raw.q_pot = [0.5, -1.25, f64::MIN_POSITIVE, 3.0, 0.0, 0.0, 0.0, -0.0];
        raw.encoder_counts[2] = i64::MIN;
        raw.ft[1][5] = 2.5;
        round_trip(raw);
        let mut hw = HwSensors::zeroed();
        hw.header = header;
        hw.ft_counts[1][3] = -42;
        hw.pot_adc[7] = u32::MAX;
        round_trip(hw);
        let mut status = SafetyStatus::zeroed();
        status.header = header;
        status.last_seq[SERVICE_COUNT - 1] = 99;
        status.fault_value = 1.5;
        round_trip(status);
        let mut command = Command::zeroed();
        command.current_a[0] = -9.75;
        round_trip(command);
        let mut estimate = Estimate::zeroed();
        estimate.humerus_head = [0.1, 0.2, 0.3];
        round_trip(estimate);
        let mut amp = AmpOutputs::zeroed();
        amp.enable = 0b1111;
        round_trip(amp);
        round_trip(SafetyOutputs {
            header,
            relay_close: 1,
            watchdog_level: 1,
            watchdog_reset: 1,
            fault_latch: 1,
        });
        round_trip(ClockTick {
            header,
            period_ns: 1_000_000,
        });
    }

    #[test]
    fn the_largest_sample_fits_the_socket_buffer() {
        let mut raw = RawSensors::zeroed();
        raw.header.seq = u64::MAX;
        raw.header.source_seq = u64::MAX;
        raw.header.t_ns = u64::MAX;
        raw.header.instance = u64::MAX;
        raw.encoder_counts = [i64::MIN; MAX_JOINTS];
        raw.pot_adc = [u32::MAX; MAX_JOINTS];
        raw.commands_missed = u64::MAX;
        raw.commands_rejected = u64::MAX;
        let mut buf = [0u8; MAX_ENCODED];
        assert!(raw.encode(&mut buf).is_ok());
    }
}
