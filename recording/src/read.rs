//! Reading a recording back: the session, every message decoded, the recorder's counts.
//!
//! Reads finished files and files a killed recorder left (up to the last complete record).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use ipc_types::events::{OperatorEvent, SupervisorCycle};
use ipc_types::{
    AmpOutputs, ClockTick, Command, Estimate, GroundTruth, HwSensors, RawSensors, RecorderStatus,
    SafetyOutputs, SafetyStatus,
};
use mcap::read::{ChunkFlattener, Options};
use mcap::records::Record;

use crate::chain::keys;
use crate::session::SessionParseError;
use crate::{
    CONFIG_ATTACHMENT, CdrDecodeError, ROBOT_ATTACHMENT, SEGMENT_METADATA_PREFIX, SESSION_METADATA,
    SessionMetadata, Stream,
};

/// One recorded sample, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sample {
    HwSensors(HwSensors),
    AmpOutputs(AmpOutputs),
    SafetyOutputs(SafetyOutputs),
    Raw(RawSensors),
    Estimate(Estimate),
    Command(Command),
    Safety(SafetyStatus),
    Clock(ClockTick),
    Truth(GroundTruth),
    /// A handled request or a safety state transition.
    Event(OperatorEvent),
    /// Which samples one supervisor step judged (for replay).
    SupervisorCycle(SupervisorCycle),
    Recorder(RecorderStatus),
}

/// One message of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// MCAP topic, `/exo/<stream>`.
    pub topic: String,
    /// When the recorder received it (its CLOCK_MONOTONIC, ns).
    pub log_time_ns: u64,
    /// The sample's own cycle time (`header.t_ns`).
    pub publish_time_ns: u64,
    /// MCAP sequence: file-wide, from 1, without gaps.
    pub sequence: u32,
    pub sample: Sample,
}

/// What the recorder counted on one stream (since it started), as of the last sealed segment.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct StreamCounts {
    pub topic: String,
    /// Samples received.
    pub received: u64,
    /// Samples missing between received ones (sequence gaps within one publisher instance).
    pub gaps: u64,
    /// Samples received but not written (queue overflow or write error).
    pub dropped: u64,
}

/// A recording read into memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub metadata: SessionMetadata,
    /// Every message, in file order.
    pub messages: Vec<RecordedMessage>,
    /// Per stream, from the last segment record (received and stack streams only).
    pub stream_counts: Vec<StreamCounts>,
    /// Sealed segments read.
    pub segments: u64,
    /// The file was finished cleanly (final segment and MCAP footer). False for a file a killed
    /// recorder left behind: it was read up to its last complete record.
    pub complete: bool,
}

/// Reading a recording failed.
#[derive(Debug)]
pub enum RecordingReadError {
    /// The file could not be read.
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// Not an MCAP file (or broken before the session record).
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
    /// No `exo.session` record: not an exo recording.
    NoSession(PathBuf),
    /// The session record is malformed.
    Session {
        path: PathBuf,
        error: SessionParseError,
    },
    /// A message's body does not decode as its channel's payload.
    Decode {
        path: PathBuf,
        topic: String,
        sequence: u32,
        error: CdrDecodeError,
    },
}

impl std::fmt::Display for RecordingReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Io { path, error } => write!(f, "{}: {error}", path.display()),
            Self::Mcap { path, error } => {
                write!(f, "{}: not a readable MCAP file: {error}", path.display())
            }
            Self::NoSession(path) => write!(
                f,
                "{}: no `{SESSION_METADATA}` metadata record: not an exo recording",
                path.display()
            ),
            Self::Session { path, error } => write!(f, "{}: {error}", path.display()),
            Self::Decode {
                path,
                topic,
                sequence,
                error,
            } => write!(
                f,
                "{}: message {sequence} on {topic}: {error}",
                path.display()
            ),
        }
    }
}

impl std::error::Error for RecordingReadError {}

/// Reads the file at `path`.
pub fn read_recording(path: &Path) -> Result<Recording, RecordingReadError> {
    let buf = std::fs::read(path).map_err(|error| RecordingReadError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    // Per channel: its topic, its stream, and whether it was recorded before the headers carried
    // timing stamps (its schema's header has no `woke_ns`).
    let mut channels: HashMap<u16, (String, Option<Stream>, bool)> = HashMap::new();
    let mut untimed_schemas: HashMap<u16, bool> = HashMap::new();
    let mut messages = Vec::new();
    let mut session: Option<SessionMetadata> = None;
    let mut attachments: BTreeMap<String, String> = BTreeMap::new();
    let mut last_segment: Option<BTreeMap<String, String>> = None;
    let mut segments = 0;
    let mut complete = false;
    let mut final_seen = false;
    let records = records(&buf).map_err(|error| RecordingReadError::Mcap {
        path: path.to_path_buf(),
        error,
    })?;
    for record in records {
        // A killed recorder's file ends in a partial record: everything before it counts.
        let Ok(record) = record else { break };
        match record {
            Record::Schema { header, data } => {
                let text = String::from_utf8_lossy(&data);
                untimed_schemas.insert(header.id, !crate::cdr::schema_has_timing(&text));
            }
            Record::Channel(c) => {
                let stream = Stream::from_topic(&c.topic);
                let untimed = untimed_schemas.get(&c.schema_id).copied().unwrap_or(false);
                channels.entry(c.id).or_insert((c.topic, stream, untimed));
            }
            Record::Message { header, data } => {
                let Some((topic, stream, untimed)) = channels.get(&header.channel_id) else {
                    continue;
                };
                let Some(stream) = stream else { continue };
                // A recording made before the timing stamps: read with the stamps 0.
                let upgraded = untimed
                    .then(|| crate::cdr::with_untimed_header(&data))
                    .flatten();
                let body = upgraded.as_deref().unwrap_or(&data);
                let sample = crate::Sample::decode(*stream, body).map_err(|error| {
                    RecordingReadError::Decode {
                        path: path.to_path_buf(),
                        topic: topic.clone(),
                        sequence: header.sequence,
                        error,
                    }
                })?;
                messages.push(RecordedMessage {
                    topic: topic.clone(),
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    sequence: header.sequence,
                    sample,
                });
            }
            Record::Metadata(m) if m.name == SESSION_METADATA && session.is_none() => {
                session = Some(SessionMetadata::from_map(&m.metadata).map_err(|error| {
                    RecordingReadError::Session {
                        path: path.to_path_buf(),
                        error,
                    }
                })?);
            }
            Record::Metadata(m) if m.name.starts_with(SEGMENT_METADATA_PREFIX) => {
                segments += 1;
                final_seen |= m.metadata.get(keys::FINAL).is_some_and(|v| v == "1");
                last_segment = Some(m.metadata);
            }
            Record::Attachment { header, data, .. } => {
                attachments.insert(header.name, String::from_utf8_lossy(&data).into_owned());
            }
            Record::Footer(_) => complete = final_seen,
            _ => {}
        }
    }
    let mut metadata = session.ok_or_else(|| RecordingReadError::NoSession(path.to_path_buf()))?;
    metadata.config_text = attachments.remove(CONFIG_ATTACHMENT).unwrap_or_default();
    metadata.robot_text = attachments.remove(ROBOT_ATTACHMENT).unwrap_or_default();
    let stream_counts = last_segment
        .map(|fields| counts_from_fields(&fields))
        .unwrap_or_default();
    Ok(Recording {
        metadata,
        messages,
        stream_counts,
        segments,
        complete,
    })
}

/// The per-stream counts of a segment record, in stream order.
pub fn counts_from_fields(fields: &BTreeMap<String, String>) -> Vec<StreamCounts> {
    let get = |prefix: &str, topic: &str| -> Option<u64> {
        fields
            .get(&format!("{prefix}{topic}"))
            .and_then(|v| v.parse().ok())
    };
    Stream::ALL
        .iter()
        .filter_map(|s| {
            let topic = s.topic();
            Some(StreamCounts {
                topic: topic.to_string(),
                received: get(keys::RECEIVED_PREFIX, topic)?,
                gaps: get(keys::GAPS_PREFIX, topic).unwrap_or(0),
                dropped: get(keys::DROPPED_PREFIX, topic).unwrap_or(0),
            })
        })
        .collect()
}

/// The segment-record fields of `counts`.
pub fn counts_to_fields(counts: &[StreamCounts]) -> BTreeMap<String, String> {
    let mut fields = BTreeMap::new();
    for c in counts {
        fields.insert(
            format!("{}{}", keys::RECEIVED_PREFIX, c.topic),
            c.received.to_string(),
        );
        fields.insert(
            format!("{}{}", keys::GAPS_PREFIX, c.topic),
            c.gaps.to_string(),
        );
        fields.insert(
            format!("{}{}", keys::DROPPED_PREFIX, c.topic),
            c.dropped.to_string(),
        );
    }
    fields
}

/// Every record of a file in memory, chunks unpacked, chunk CRCs checked; a file without end
/// magic (a killed recorder's) is read up to where it breaks.
pub(crate) fn records(
    buf: &[u8],
) -> Result<impl Iterator<Item = mcap::McapResult<Record<'_>>>, mcap::McapError> {
    ChunkFlattener::new_with_options(buf, Options::IgnoreEndMagic | Options::ValidateChunkCrcs)
}
