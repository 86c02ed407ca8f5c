//! Recovering a recording that a killed recorder left behind: everything readable is copied into
//! a new, indexed MCAP file — schemas, channels, attachments, the session record, every message
//! and every segment record unchanged (so the chain still verifies) — and the messages written
//! after the last seal get a segment of their own, marked `recovered`, that continues the chain.
//!
//! Recovery has no key. The segment it adds is sealed with SHA-256 under a tag of its own
//! (never mistaken for one the recorder sealed, keyed or not), and `verify` calls such a file
//! incomplete: the recorder never sealed its end, and a file cut after any sealed segment and
//! recovered would look the same.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{Metadata, Record};
use mcap::{Attachment, Compression, WriteOptions};

use crate::chain::{self, Hash, Seal, SegmentHasher, keys};
use crate::read::{RecordingReadError, records};
use crate::write::PART_SUFFIX;
use crate::{PROFILE, SEGMENT_METADATA_PREFIX, SESSION_METADATA, from_hex};

/// Recovery failed.
#[derive(Debug)]
pub enum RecordingRecoverError {
    /// The input could not be read at all (or is not an exo recording).
    Read(RecordingReadError),
    /// The output exists already (recover never overwrites).
    OutputExists(PathBuf),
    /// Writing the output failed.
    Write { path: PathBuf, error: String },
}

impl std::fmt::Display for RecordingRecoverError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Read(e) => write!(f, "{e}"),
            Self::OutputExists(p) => write!(f, "{} exists already", p.display()),
            Self::Write { path, error } => write!(f, "{}: {error}", path.display()),
        }
    }
}

impl std::error::Error for RecordingRecoverError {}

/// What recovery did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecoverReport {
    pub output: PathBuf,
    /// Messages copied.
    pub messages: u64,
    /// Segment records copied (sealed by the recorder).
    pub segments: u64,
    /// Messages after the last seal, now in the recovered segment.
    pub unsealed: u64,
    /// The input was a complete file already (it was copied as it is).
    pub was_complete: bool,
}

/// The default output of recovering `input`: `x.mcap.part` -> `x.mcap`, else
/// `x.recovered.mcap`.
pub fn default_output(input: &Path) -> PathBuf {
    let text = input.to_string_lossy();
    if let Some(stem) = text.strip_suffix(PART_SUFFIX) {
        return PathBuf::from(stem);
    }
    let stem = text.strip_suffix(".mcap").unwrap_or(&text);
    PathBuf::from(format!("{stem}.recovered.mcap"))
}

/// Recovers `input` into `output`.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecordingRecoverError> {
    copy_with(input, output, &mut |_, _| {})
}

/// Copies `input` to `output` record by record as [`recover`] does, passing every message's
/// MCAP sequence and payload through `edit` first. With an edit that changes nothing this is
/// [`recover`]; tests use it to forge a file that is valid MCAP but has a changed payload.
pub fn copy_with(
    input: &Path,
    output: &Path,
    edit: &mut dyn FnMut(u32, &mut Vec<u8>),
) -> Result<RecoverReport, RecordingRecoverError> {
    copy_records(input, output, edit, None)
}

/// A forgery for tests: what someone who can write the recordings but has no key can do.
/// Copies `input` up to and including its segment `keep_segments`, then closes the copy with
/// a final segment that claims to be the recorder's (not marked recovered), sealed with
/// SHA-256 as a recorder without a key would, and the MCAP summary. `verify` with the key
/// must refuse it.
pub fn forge_cut_and_reseal(
    input: &Path,
    output: &Path,
    keep_segments: u64,
) -> Result<RecoverReport, RecordingRecoverError> {
    copy_records(input, output, &mut |_, _| {}, Some(keep_segments))
}

fn copy_records(
    input: &Path,
    output: &Path,
    edit: &mut dyn FnMut(u32, &mut Vec<u8>),
    cut_after_segment: Option<u64>,
) -> Result<RecoverReport, RecordingRecoverError> {
    let read_err = RecordingRecoverError::Read;
    let buf = std::fs::read(input).map_err(|error| {
        read_err(RecordingReadError::Io {
            path: input.to_path_buf(),
            error,
        })
    })?;
    if output.exists() {
        return Err(RecordingRecoverError::OutputExists(output.to_path_buf()));
    }
    let werr = |error: String| RecordingRecoverError::Write {
        path: output.to_path_buf(),
        error,
    };
    let iter = records(&buf).map_err(|error| {
        read_err(RecordingReadError::Mcap {
            path: input.to_path_buf(),
            error,
        })
    })?;
    let file = File::options()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|e| werr(e.to_string()))?;
    let mut out = WriteOptions::new()
        .profile(PROFILE)
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .create(BufWriter::new(file))
        .map_err(|e| werr(e.to_string()))?;

    let mut schemas = chain::ReadSchemas::new();
    let mut channels = chain::ReadChannels::new();
    let mut genesis_or_chain: Option<Hash> = None;
    let mut hasher = SegmentHasher::new();
    let mut report = RecoverReport {
        output: output.to_path_buf(),
        messages: 0,
        segments: 0,
        unsealed: 0,
        was_complete: false,
    };
    let mut last_fields: BTreeMap<String, String> = BTreeMap::new();
    let mut final_seen = false;
    let mut session_seen = false;
    let mut format = chain::FORMAT;
    for record in iter {
        let Ok(record) = record else { break };
        match record {
            Record::Schema { header, data } => {
                if let std::collections::btree_map::Entry::Vacant(v) = schemas.entry(header.id) {
                    out.add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                        .map_err(|e| werr(e.to_string()))?;
                    v.insert((header.name.clone(), data.to_vec()));
                }
            }
            Record::Channel(c) => {
                if let std::collections::btree_map::Entry::Vacant(v) = channels.entry(c.id) {
                    out.add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .map_err(|e| werr(e.to_string()))?;
                    v.insert((c.topic.clone(), c.message_encoding.clone(), c.schema_id));
                }
            }
            Record::Attachment { header, data, .. } => {
                out.attach(&Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(|e| werr(e.to_string()))?;
            }
            Record::Metadata(m) => {
                if m.name == SESSION_METADATA && !session_seen {
                    session_seen = true;
                    format = m
                        .metadata
                        .get("recording_format")
                        .map_or(Some(chain::LEGACY_FORMAT), |v| v.parse().ok())
                        .unwrap_or(chain::FORMAT);
                    genesis_or_chain = Some(chain::genesis_of_read_file(
                        format,
                        &m.metadata,
                        &channels,
                        &schemas,
                    ));
                } else if m.name.starts_with(SEGMENT_METADATA_PREFIX) {
                    report.segments += 1;
                    hasher = SegmentHasher::new();
                    // Continue from the chain value the recorder wrote (verify judges it).
                    if let Some(v) = m
                        .metadata
                        .get(keys::CHAIN)
                        .and_then(|c| from_hex(c))
                        .and_then(|b| <Hash>::try_from(b.as_slice()).ok())
                    {
                        genesis_or_chain = Some(v);
                    }
                    final_seen = m.metadata.get(keys::FINAL).is_some_and(|v| v == "1");
                    last_fields = m.metadata.clone();
                }
                let is_segment = m.name.starts_with(SEGMENT_METADATA_PREFIX);
                out.write_metadata(&m).map_err(|e| werr(e.to_string()))?;
                if is_segment && Some(report.segments) == cut_after_segment {
                    final_seen = false;
                    break;
                }
            }
            Record::Message { header, data } => {
                let mut data = data.into_owned();
                edit(header.sequence, &mut data);
                out.write_to_known_channel(&header, &data)
                    .map_err(|e| werr(e.to_string()))?;
                hasher.add(
                    header.channel_id,
                    header.sequence,
                    header.log_time,
                    header.publish_time,
                    &data,
                );
                report.messages += 1;
            }
            Record::Footer(_) => report.was_complete = final_seen,
            _ => {}
        }
    }
    if !session_seen {
        drop(out);
        let _ = std::fs::remove_file(output);
        return Err(read_err(RecordingReadError::NoSession(input.to_path_buf())));
    }
    report.unsealed = hasher.messages;
    if cut_after_segment.is_some() {
        let mut extra = last_fields;
        extra.retain(|k, _| {
            k.starts_with(keys::RECEIVED_PREFIX)
                || k.starts_with(keys::GAPS_PREFIX)
                || k.starts_with(keys::DROPPED_PREFIX)
        });
        extra.insert(keys::FINAL.into(), "1".into());
        let prev = genesis_or_chain.unwrap_or([0; 32]);
        let (digest, range) = SegmentHasher::new().take();
        let index = report.segments + 1;
        let (record, _) = chain::segment_record(Seal::Unkeyed, index, range, &digest, &prev, extra);
        out.write_metadata(&Metadata {
            name: format!("{SEGMENT_METADATA_PREFIX}{index:06}"),
            metadata: record,
        })
        .map_err(|e| werr(e.to_string()))?;
    } else if !final_seen || hasher.messages > 0 {
        // The recorder's last counts are the best there are; the recovered segment says that
        // its messages were never sealed by the recorder.
        let mut extra: BTreeMap<String, String> = last_fields
            .into_iter()
            .filter(|(k, _)| {
                k.starts_with(keys::RECEIVED_PREFIX)
                    || k.starts_with(keys::GAPS_PREFIX)
                    || k.starts_with(keys::DROPPED_PREFIX)
            })
            .collect();
        extra.insert(keys::RECOVERED.into(), "1".into());
        extra.insert(keys::FINAL.into(), "1".into());
        let prev = genesis_or_chain.unwrap_or([0; 32]);
        let (digest, range) = hasher.take();
        let index = report.segments + 1;
        let seal = if format == chain::LEGACY_FORMAT {
            Seal::LegacyV1
        } else {
            Seal::Recovered
        };
        let (record, _) = chain::segment_record(seal, index, range, &digest, &prev, extra);
        out.write_metadata(&Metadata {
            name: format!("{SEGMENT_METADATA_PREFIX}{index:06}"),
            metadata: record,
        })
        .map_err(|e| werr(e.to_string()))?;
    }
    out.finish().map_err(|e| werr(e.to_string()))?;
    out.into_inner()
        .into_inner()
        .map_err(|e| werr(e.error().to_string()))?
        .sync_all()
        .map_err(|e| werr(e.to_string()))?;
    Ok(report)
}
