//! The MCAP layout of exo recordings: one channel per topic (`/exo/<stream>`) with a `ros2msg`
//! schema and `cdr` messages, session metadata, a hash chain across the file's segments keyed
//! with the recording key (HMAC-SHA256), and the writer, reader, verifier and recovery that
//! use them.
//!
//! # File layout
//!
//! An exo recording is an MCAP file written append-only, without seeking
//! ([`write::RecordingWriter`]):
//!
//! 1. every schema and channel ([`Stream::ALL`]), then the attachments `exo.toml` (the
//!    configuration file's text) and `robot.toml` (the robot file's text), then the metadata
//!    record `exo.session` ([`SessionMetadata`]);
//! 2. messages in zstd chunks; at every flush (at least once per second) a metadata record
//!    `exo.segment.NNNNNN` seals the messages written since the previous one: their MCAP
//!    sequence range, the SHA-256 of their channel, sequence, times and payloads, the
//!    recorder's per-stream counts, the previous chain value and the new one ([`chain`],
//!    keyed with [`key`]);
//! 3. on a clean finish, a last segment (`final` = 1; `next_file` = 1 where the session goes
//!    on in a new file) and the MCAP summary.
//!
//! A SIGKILLed recorder leaves a file that ends on a record boundary at its last flush:
//! streaming readers read it, and [`recover::recover`] makes it an indexed file again.

pub mod cdr;
pub mod chain;
pub mod key;
mod messages;
pub mod read;
pub mod recover;
pub mod session;
pub mod sessions;
pub mod verify;
pub mod write;

use ipc_types::events::{OperatorEvent, SupervisorCycle};
use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, GroundTruth, Header, HwSensors, RawSensors,
    RecorderStatus, SafetyOutputs, SafetyStatus,
};

pub use cdr::{CdrDecodeError, CdrMessage};
pub use read::{
    RecordedMessage, Recording, RecordingReadError, Sample, StreamCounts, read_recording,
};
pub use session::SessionMetadata;

/// Metadata record holding the session ([`SessionMetadata`]).
pub const SESSION_METADATA: &str = "exo.session";
/// Prefix of the segment metadata records (`exo.segment.000001`, ...).
pub const SEGMENT_METADATA_PREFIX: &str = "exo.segment.";
/// Attachment holding the configuration file's text.
pub const CONFIG_ATTACHMENT: &str = "exo.toml";
/// Attachment holding the robot file's text.
pub const ROBOT_ATTACHMENT: &str = "robot.toml";
/// MCAP profile of exo recordings.
pub const PROFILE: &str = "exo";

/// One recorded stream: a topic of the stack, one MCAP channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    HwSensors,
    AmpOutputs,
    SafetyOutputs,
    Raw,
    Estimate,
    Command,
    Safety,
    Clock,
    Truth,
    Event,
    SupervisorCycle,
    /// The recorder's own heartbeat (written, not received: it is not counted).
    Recorder,
}

impl Stream {
    /// Every stream, in channel order. The index in this list is the stream's index in
    /// [`RecorderStatus`]'s per-stream arrays.
    pub const ALL: [Stream; 12] = [
        Stream::HwSensors,
        Stream::AmpOutputs,
        Stream::SafetyOutputs,
        Stream::Raw,
        Stream::Estimate,
        Stream::Command,
        Stream::Safety,
        Stream::Clock,
        Stream::Truth,
        Stream::Event,
        Stream::SupervisorCycle,
        Stream::Recorder,
    ];
    /// The streams the recorder receives from the stack (and counts): all but its own.
    pub const RECEIVED: usize = 11;

    /// Index in [`Self::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The MCAP topic: `/` and the iceoryx2 service name the stream was received on
    /// (`ipc_topics`). Part of the file format: a recording names its channels by it.
    pub fn topic(self) -> &'static str {
        match self {
            Stream::HwSensors => "/exo/hw/sensors",
            Stream::AmpOutputs => "/exo/hw/amp",
            Stream::SafetyOutputs => "/exo/hw/safety_out",
            Stream::Raw => "/exo/raw",
            Stream::Estimate => "/exo/estimate",
            Stream::Command => "/exo/command",
            Stream::Safety => "/exo/safety",
            Stream::Clock => "/exo/sim/clock",
            Stream::Truth => "/exo/sim/truth",
            Stream::Event => "/exo/events",
            Stream::SupervisorCycle => "/exo/supervisor/cycle",
            Stream::Recorder => "/exo/recorder/status",
        }
    }

    /// The stream recorded on MCAP topic `topic`.
    pub fn from_topic(topic: &str) -> Option<Stream> {
        Self::ALL.iter().copied().find(|s| s.topic() == topic)
    }

    /// Schema name (`exo/msg/<Type>`).
    pub fn schema_name(self) -> &'static str {
        macro_rules! name {
            ($($s:ident => $t:ty),*) => {
                match self { $(Stream::$s => <$t as CdrMessage>::SCHEMA_NAME),* }
            };
        }
        name!(HwSensors => HwSensors, AmpOutputs => AmpOutputs, SafetyOutputs => SafetyOutputs,
              Raw => RawSensors, Estimate => Estimate, Command => Command, Safety => SafetyStatus,
              Clock => ClockTick, Truth => GroundTruth, Event => OperatorEvent,
              SupervisorCycle => SupervisorCycle, Recorder => RecorderStatus)
    }

    /// The `ros2msg` schema text.
    pub fn schema_text(self) -> String {
        macro_rules! text {
            ($($s:ident => $t:ty),*) => {
                match self { $(Stream::$s => <$t as CdrMessage>::schema_text()),* }
            };
        }
        text!(HwSensors => HwSensors, AmpOutputs => AmpOutputs, SafetyOutputs => SafetyOutputs,
              Raw => RawSensors, Estimate => Estimate, Command => Command, Safety => SafetyStatus,
              Clock => ClockTick, Truth => GroundTruth, Event => OperatorEvent,
              SupervisorCycle => SupervisorCycle, Recorder => RecorderStatus)
    }
}

macro_rules! sample_impl {
    ($($variant:ident($t:ty)),* $(,)?) => {
        impl Sample {
            /// The stream this sample is recorded on.
            pub fn stream(&self) -> Stream {
                match self { $(Sample::$variant(_) => Stream::$variant),* }
            }
            /// The sample's header.
            pub fn header(&self) -> &Header {
                match self { $(Sample::$variant(s) => &s.header),* }
            }
            /// The sample's header, to change.
            pub fn header_mut(&mut self) -> &mut Header {
                match self { $(Sample::$variant(s) => &mut s.header),* }
            }
            /// The CDR message body (into `out`, cleared first).
            pub fn encode(&self, out: &mut Vec<u8>) {
                match self { $(Sample::$variant(s) => s.encode(out)),* }
            }
            /// Decodes a message body of `stream`.
            pub fn decode(stream: Stream, data: &[u8]) -> Result<Sample, CdrDecodeError> {
                Ok(match stream { $(Stream::$variant => Sample::$variant(<$t>::decode(data)?)),* })
            }
            /// The sample as JSON, field by field as its schema names them.
            pub fn to_json(&self) -> String {
                match self { $(Sample::$variant(s) => s.to_json()),* }
            }
            /// A test sample of `stream` with every field different.
            pub fn example(stream: Stream) -> Sample {
                match stream { $(Stream::$variant => Sample::$variant(<$t>::example())),* }
            }
            /// Size of the payload struct in memory.
            pub fn struct_size(stream: Stream) -> usize {
                match stream { $(Stream::$variant => core::mem::size_of::<$t>()),* }
            }
        }
    };
}

sample_impl!(
    HwSensors(HwSensors),
    AmpOutputs(AmpOutputs),
    SafetyOutputs(SafetyOutputs),
    Raw(RawSensors),
    Estimate(Estimate),
    Command(Command),
    Safety(SafetyStatus),
    Clock(ClockTick),
    Truth(GroundTruth),
    Event(OperatorEvent),
    SupervisorCycle(SupervisorCycle),
    Recorder(RecorderStatus),
);

/// SHA-256 of `bytes`, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex(&sha2::Sha256::digest(bytes))
}

/// Lower-case hex of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Bytes of a lower-case or upper-case hex string.
pub fn from_hex(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(text.get(i..i + 2)?, 16).ok())
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests;
