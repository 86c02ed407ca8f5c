//! Verifying a recording: recomputes the hash chain segment by segment (with the recording key
//! for a keyed file, when it is given), checks that the MCAP sequence runs without gaps, that
//! the attachments match the hashes in the session record, and counts per stream the samples
//! and the gaps in their own sequence numbers.
//!
//! Only a complete file whose every segment the recorder sealed with the key given is
//! authenticated ([`Sealing::Authenticated`]). A file without a key, or checked without one,
//! matches at best "not authenticated": anyone who can write it could have recomputed its
//! chain. A file that does not end with a final segment the recorder sealed — a killed
//! recorder's `.part`, or a file whose tail `exoctl recover` sealed — is incomplete, never OK:
//! a cut after any sealed segment looks just like it.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use mcap::records::Record;

use crate::chain::{self, Hash, Seal, SegmentHasher, keys};
use crate::key::RecordingKey;
use crate::read::{RecordingReadError, StreamCounts, counts_from_fields, records};
use crate::{
    CONFIG_ATTACHMENT, ROBOT_ATTACHMENT, SEGMENT_METADATA_PREFIX, SESSION_METADATA,
    SessionMetadata, from_hex, hex,
};

/// One stream as found in the file.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct StreamCheck {
    pub topic: String,
    /// Messages on it in this file.
    pub messages: u64,
    /// Samples missing between consecutive ones of one publisher instance (header `seq`).
    pub sequence_gaps: u64,
    /// Publisher instances seen (a restarted publisher is a new one).
    pub instances: u64,
}

/// Who sealed a file's segments, and whether that was checked.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Sealing {
    /// Sealed with the key `key_id`, and every recorder-sealed segment's HMAC was checked with
    /// the key given.
    Authenticated { key_id: String },
    /// Sealed with the key `key_id`, but no key was given: the links and digests were checked,
    /// the HMACs could not be.
    KeyNotGiven { key_id: String },
    /// Sealed without a key (the recorder had none): SHA-256 only.
    #[default]
    Unkeyed,
    /// A format-1 file, written before keyed recordings: SHA-256 only.
    Legacy,
}

impl Sealing {
    /// The id of the key the file names, if any.
    pub fn key_id(&self) -> Option<&str> {
        match self {
            Self::Authenticated { key_id } | Self::KeyNotGiven { key_id } => Some(key_id),
            Self::Unkeyed | Self::Legacy => None,
        }
    }
}

/// What a verification found (complete for an OK file; up to the failure otherwise).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VerifyReport {
    /// Segments whose chain value matched.
    pub segments: u64,
    /// Of those, segments that `exoctl recover` added (messages never sealed by the recorder).
    pub recovered_segments: u64,
    /// Messages in those.
    pub recovered_messages: u64,
    /// Who sealed the file, and whether the key was checked.
    pub sealing: Sealing,
    /// The file's final segment says the session goes on in the next file (rotation).
    pub continues_in_next_file: bool,
    /// Messages covered by matching segments.
    pub messages: u64,
    /// Chain value of the last matching segment (hex).
    pub chain_head: String,
    /// The file ends with a final segment that the recorder sealed, and the MCAP footer.
    pub complete: bool,
    pub streams: Vec<StreamCheck>,
    /// The recorder's own counts from the last matching segment.
    pub recorder_counts: Vec<StreamCounts>,
    pub session: Option<SessionMetadata>,
}

/// The first thing that does not match.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mismatch {
    /// The segment (1-based) that does not match; 0 for the session record, schemas, channels
    /// or attachments (everything before the first segment).
    pub segment: u64,
    /// MCAP sequence range the segment covers, as far as known.
    pub first_sequence: u32,
    pub last_sequence: u32,
    pub what: String,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.segment == 0 {
            write!(f, "the session header does not match: {}", self.what)
        } else {
            write!(
                f,
                "segment {} (messages {}..={}) does not match: {}",
                self.segment, self.first_sequence, self.last_sequence, self.what
            )
        }
    }
}

impl VerifyReport {
    /// Every segment was checked with the key the file was sealed with.
    pub fn authenticated(&self) -> bool {
        matches!(self.sealing, Sealing::Authenticated { .. })
    }
}

/// The verdict.
#[derive(Debug, Clone, PartialEq)]
pub enum VerifyOutcome {
    /// Every segment matches, the sequence is continuous, and the file is complete: the
    /// recorder sealed its end. Authenticated only if `report.authenticated()`.
    Ok(VerifyReport),
    /// Everything present matches, but the recorder did not seal the file's end: a killed
    /// recorder's file (`unsealed` messages after the last segment are not covered by the
    /// chain), or one whose tail `exoctl recover` sealed (`report.recovered_segments` > 0).
    Incomplete { report: VerifyReport, unsealed: u64 },
    /// The first segment that does not match, and what matched before it.
    Mismatch {
        report: VerifyReport,
        mismatch: Mismatch,
    },
}

#[derive(Debug, Default)]
struct StreamState {
    messages: u64,
    gaps: u64,
    /// Last seq per publisher instance.
    last: HashMap<u64, u64>,
}

/// Verifies the file at `path`, with the recording key if one is given.
pub fn verify(
    path: &Path,
    key: Option<&RecordingKey>,
) -> Result<VerifyOutcome, RecordingReadError> {
    let buf = std::fs::read(path).map_err(|error| RecordingReadError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let ends_with_magic = buf.ends_with(mcap::MAGIC);
    let iter = records(&buf).map_err(|error| RecordingReadError::Mcap {
        path: path.to_path_buf(),
        error,
    })?;

    let mut report = VerifyReport::default();
    let mut schemas = chain::ReadSchemas::new();
    let mut channels = chain::ReadChannels::new();
    let mut attachments: HashMap<String, Vec<u8>> = HashMap::new();
    let mut chain: Option<Hash> = None;
    let mut hasher = SegmentHasher::new();
    let mut next_sequence: u32 = 1;
    let mut streams: BTreeMap<String, StreamState> = BTreeMap::new();
    let mut final_seen = false;
    let mut recovered_seen = false;
    let mut format = chain::FORMAT;
    let mut file_key_id = String::new();
    let mut footer = false;
    let mut read_error: Option<String> = None;

    let mismatch = |report: VerifyReport, segment: u64, hasher: &SegmentHasher, what: String| {
        VerifyOutcome::Mismatch {
            report,
            mismatch: Mismatch {
                segment,
                first_sequence: hasher.first_sequence.unwrap_or(0),
                last_sequence: hasher.last_sequence,
                what,
            },
        }
    };

    for record in iter {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                read_error = Some(e.to_string());
                break;
            }
        };
        let segment = report.segments + 1;
        match record {
            Record::Schema { header, data } => {
                let entry = (header.name.clone(), data.to_vec());
                if chain.is_some() && schemas.get(&header.id) != Some(&entry) {
                    return Ok(mismatch(
                        report,
                        segment,
                        &hasher,
                        format!("schema {} redefined after the session record", header.id),
                    ));
                }
                schemas.insert(header.id, entry);
            }
            Record::Channel(c) => {
                let entry = (c.topic.clone(), c.message_encoding.clone(), c.schema_id);
                if chain.is_some() && channels.get(&c.id) != Some(&entry) {
                    return Ok(mismatch(
                        report,
                        segment,
                        &hasher,
                        format!(
                            "channel {} ({}) added after the session record",
                            c.id, c.topic
                        ),
                    ));
                }
                channels.insert(c.id, entry);
            }
            Record::Attachment { header, data, .. } => {
                attachments.insert(header.name, data.to_vec());
            }
            Record::Metadata(m) if m.name == SESSION_METADATA => {
                if chain.is_some() {
                    return Ok(mismatch(
                        report,
                        segment,
                        &hasher,
                        "a second session record".into(),
                    ));
                }
                let session = match SessionMetadata::from_map(&m.metadata) {
                    Ok(s) => s,
                    Err(e) => return Ok(mismatch(report, 0, &hasher, e.to_string())),
                };
                if session.format > chain::FORMAT {
                    let what = format!(
                        "recording format {} is newer than this verifier knows ({})",
                        session.format,
                        chain::FORMAT
                    );
                    return Ok(mismatch(report, 0, &hasher, what));
                }
                format = session.format;
                file_key_id = session.key_id.clone();
                report.sealing = if format == chain::LEGACY_FORMAT {
                    Sealing::Legacy
                } else if file_key_id.is_empty() {
                    Sealing::Unkeyed
                } else {
                    match key {
                        Some(k) if k.id() == file_key_id => Sealing::Authenticated {
                            key_id: file_key_id.clone(),
                        },
                        Some(k) => {
                            let what = format!(
                                "sealed with key {file_key_id}, the key given is {}",
                                k.id()
                            );
                            return Ok(mismatch(report, 0, &hasher, what));
                        }
                        None => Sealing::KeyNotGiven {
                            key_id: file_key_id.clone(),
                        },
                    }
                };
                for (name, expected) in [
                    (CONFIG_ATTACHMENT, &session.config_sha256),
                    (ROBOT_ATTACHMENT, &session.robot_sha256),
                ] {
                    let actual = attachments.get(name).map(|d| crate::sha256_hex(d));
                    if actual.as_ref() != Some(expected) {
                        return Ok(mismatch(
                            report,
                            0,
                            &hasher,
                            format!(
                                "attachment {name} does not have the SHA-256 the session record names"
                            ),
                        ));
                    }
                }
                let genesis = chain::genesis_of_read_file(format, &m.metadata, &channels, &schemas);
                chain = Some(genesis);
                report.chain_head = hex(&genesis);
                report.session = Some(session);
            }
            Record::Message { header, data } => {
                if chain.is_none() {
                    return Ok(mismatch(
                        report,
                        0,
                        &hasher,
                        "a message before the session record".into(),
                    ));
                }
                if header.sequence != next_sequence {
                    let what = format!(
                        "message sequence jumps from {} to {} (messages removed, inserted or reordered)",
                        next_sequence.wrapping_sub(1),
                        header.sequence
                    );
                    return Ok(mismatch(report, segment, &hasher, what));
                }
                next_sequence = header.sequence.wrapping_add(1);
                hasher.add(
                    header.channel_id,
                    header.sequence,
                    header.log_time,
                    header.publish_time,
                    &data,
                );
                let topic = channels
                    .get(&header.channel_id)
                    .map_or_else(|| format!("channel {}", header.channel_id), |c| c.0.clone());
                let state = streams.entry(topic).or_default();
                state.messages += 1;
                if let Some((seq, instance)) = header_seq(&data) {
                    if let Some(last) = state.last.get(&instance)
                        && seq > last + 1
                    {
                        state.gaps += seq - last - 1;
                    }
                    state.last.insert(instance, seq);
                }
            }
            Record::Metadata(m) if m.name.starts_with(SEGMENT_METADATA_PREFIX) => {
                let Some(prev) = chain else {
                    return Ok(mismatch(
                        report,
                        0,
                        &hasher,
                        "a segment before the session record".into(),
                    ));
                };
                let fields = m.metadata;
                let (digest, range) = hasher.clone().take();
                let field = |k: &str| fields.get(k).map(String::as_str).unwrap_or("");
                if recovered_seen {
                    return Ok(mismatch(
                        report,
                        segment,
                        &hasher,
                        "a segment after the one `exoctl recover` added".into(),
                    ));
                }
                let recovered = field(keys::RECOVERED) == "1";
                let checks = [
                    (keys::INDEX, segment.to_string(), "segment index"),
                    (
                        keys::FIRST_SEQUENCE,
                        range.first_sequence.to_string(),
                        "first message",
                    ),
                    (
                        keys::LAST_SEQUENCE,
                        range.last_sequence.to_string(),
                        "last message",
                    ),
                    (keys::MESSAGES, range.messages.to_string(), "message count"),
                    (
                        keys::DIGEST,
                        hex(&digest),
                        "digest of the messages (a message was changed)",
                    ),
                    (
                        keys::PREV,
                        hex(&prev),
                        "link to the previous segment (a segment record was changed or removed)",
                    ),
                ];
                for (key, expected, what) in checks {
                    if field(key) != expected {
                        return Ok(mismatch(
                            report,
                            segment,
                            &hasher,
                            format!("{what}: recorded {:?}, recomputed {expected:?}", field(key)),
                        ));
                    }
                }
                let seal = if format == chain::LEGACY_FORMAT {
                    Some(Seal::LegacyV1)
                } else if recovered {
                    Some(Seal::Recovered)
                } else if file_key_id.is_empty() {
                    Some(Seal::Unkeyed)
                } else {
                    // Keyed: checkable only with the key (its id was matched above).
                    key.map(Seal::Keyed)
                };
                let recorded: Option<Hash> =
                    from_hex(field(keys::CHAIN)).and_then(|b| <Hash>::try_from(b.as_slice()).ok());
                let value = match (seal, recorded) {
                    (Some(seal), _) => chain::chain_value(seal, &prev, &digest, &fields),
                    (None, Some(v)) => v,
                    (None, None) => [0; 32],
                };
                if recorded != Some(value) {
                    let what = match seal {
                        Some(Seal::Keyed(_)) => {
                            "chain value: not sealed with the key given (the segment record \
                             was changed, or written by someone without the key)"
                        }
                        _ => "chain value (the segment record was changed)",
                    };
                    return Ok(mismatch(report, segment, &hasher, what.into()));
                }
                chain = Some(value);
                hasher = SegmentHasher::new();
                report.segments = segment;
                report.messages += range.messages;
                report.chain_head = hex(&value);
                report.recorder_counts = counts_from_fields(&fields);
                if recovered {
                    report.recovered_segments += 1;
                    report.recovered_messages += range.messages;
                    recovered_seen = true;
                }
                final_seen = field(keys::FINAL) == "1";
                report.continues_in_next_file = final_seen && field(keys::NEXT_FILE) == "1";
            }
            Record::Footer(_) => footer = true,
            _ => {}
        }
    }
    report.streams = streams
        .into_iter()
        .map(|(topic, s)| StreamCheck {
            topic,
            messages: s.messages,
            sequence_gaps: s.gaps,
            instances: s.last.len() as u64,
        })
        .collect();
    if report.session.is_none() {
        return Err(RecordingReadError::NoSession(path.to_path_buf()));
    }
    let segment = report.segments + 1;
    let unsealed = hasher.messages;
    if let Some(e) = read_error {
        // A file that still ends with the MCAP magic was finished: a record that cannot be read
        // in it was damaged, not cut off.
        if ends_with_magic {
            return Ok(mismatch(
                report,
                segment,
                &hasher,
                format!("unreadable: {e}"),
            ));
        }
        return Ok(VerifyOutcome::Incomplete { report, unsealed });
    }
    if !(footer && final_seen) {
        return Ok(VerifyOutcome::Incomplete { report, unsealed });
    }
    if unsealed > 0 {
        return Ok(mismatch(
            report,
            segment,
            &hasher,
            format!("{unsealed} messages after the final segment"),
        ));
    }
    if report.recovered_segments > 0 {
        // The recorder never sealed this end: someone who cut the file after any sealed
        // segment and ran `exoctl recover` would leave the same.
        return Ok(VerifyOutcome::Incomplete {
            report,
            unsealed: 0,
        });
    }
    report.complete = true;
    Ok(VerifyOutcome::Ok(report))
}

/// (seq, instance) of a CDR message body: every payload starts with the header.
fn header_seq(data: &[u8]) -> Option<(u64, u64)> {
    let word = |i: usize| -> Option<u64> {
        Some(u64::from_le_bytes(
            data.get(4 + 8 * i..12 + 8 * i)?.try_into().ok()?,
        ))
    };
    Some((word(0)?, word(3)?))
}
