//! The hash chain across a recording's segments (tamper evidence beyond MCAP's CRCs), keyed
//! with the recording key so that nobody without it can rewrite the record.
//!
//! - **Genesis**: SHA-256 over a domain tag, the session metadata record (canonical form), and
//!   every channel (id, topic, message encoding, schema name, SHA-256 of the schema text), so
//!   the session and the meaning of every byte are bound into the chain before the first message.
//! - **Segment digest**: SHA-256 over every message of the segment in file order: channel id,
//!   MCAP sequence, log time, publish time, payload length, payload.
//! - **Chain value** of segment k: over a domain tag, the previous chain value (the genesis for
//!   the first segment), the segment digest, and the canonical form of the segment record's
//!   other fields (sequence range, count, the recorder's per-stream counts, ...) — how, the
//!   segment's [`Seal`] says: HMAC-SHA256 with the recording key for a segment the recorder
//!   sealed with a key, SHA-256 for one sealed without a key or added by `exoctl recover`
//!   (each with its own tag, so that one kind can never pass for another).
//!
//! Changing, removing, inserting or reordering any message, or editing the session metadata, a
//! schema or a segment record, breaks the chain from that segment on; [`crate::verify`] names the
//! first segment that does not match. Whoever can rewrite the whole file can recompute a
//! SHA-256 chain, but not a keyed one: without the key a cut, edited or re-sealed file fails
//! verification with the key.
//!
//! Format versions (`recording_format` in the session record): 1 — files written before keyed
//! recordings (no such key; SHA-256 only, `-v1` tags); 2 — this layout, keyed when the session
//! names a `key_id`.

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};

use crate::key::RecordingKey;

/// A SHA-256 value.
pub type Hash = [u8; 32];

/// The format this code writes (`recording_format` in the session record).
pub const FORMAT: u64 = 2;
/// The format of files that carry no `recording_format` (written before keyed recordings).
pub const LEGACY_FORMAT: u64 = 1;

const GENESIS_TAG_V1: &[u8] = b"exo-recording-genesis-v1\0";
const SEGMENT_TAG_V1: &[u8] = b"exo-recording-segment-v1\0";
const GENESIS_TAG: &[u8] = b"exo-recording-genesis-v2\0";
const KEYED_SEGMENT_TAG: &[u8] = b"exo-recording-segment-hmac-sha256-v2\0";
const UNKEYED_SEGMENT_TAG: &[u8] = b"exo-recording-segment-sha256-v2\0";
const RECOVERED_SEGMENT_TAG: &[u8] = b"exo-recording-segment-recovered-v2\0";

/// How a segment's chain value is computed: who could have sealed it.
#[derive(Debug, Clone, Copy)]
pub enum Seal<'a> {
    /// Sealed by a recorder that holds the key: HMAC-SHA256.
    Keyed(&'a RecordingKey),
    /// Sealed by a recorder without a key: SHA-256 (anyone can recompute it).
    Unkeyed,
    /// Added by `exoctl recover` for messages the recorder never sealed: SHA-256.
    Recovered,
    /// Any segment of a format-1 file: SHA-256 with the `-v1` tag.
    LegacyV1,
}

/// Keys of a segment record.
pub mod keys {
    pub const INDEX: &str = "index";
    pub const FIRST_SEQUENCE: &str = "first_sequence";
    pub const LAST_SEQUENCE: &str = "last_sequence";
    pub const MESSAGES: &str = "messages";
    pub const DIGEST: &str = "digest";
    pub const PREV: &str = "prev";
    pub const CHAIN: &str = "chain";
    /// "1" in the segment written by a clean finish.
    pub const FINAL: &str = "final";
    /// "1" in a segment that `exoctl recover` added for messages the recorder had written after
    /// its last seal (they were never sealed by the recorder).
    pub const RECOVERED: &str = "recovered";
    /// "1" in the final segment of a file after which the session goes on in the next file
    /// (rotation); absent where the session ended. Verifying a folder finds a missing tail so.
    pub const NEXT_FILE: &str = "next_file";
    /// Prefixes of the per-stream counts: `received:/exo/raw` = "1234".
    pub const RECEIVED_PREFIX: &str = "received:";
    pub const GAPS_PREFIX: &str = "gaps:";
    pub const DROPPED_PREFIX: &str = "dropped:";
}

/// Canonical bytes of a string map: each key and value with a u32 length prefix, in key order.
pub fn canonical(map: &BTreeMap<String, String>, skip: &[&str]) -> Vec<u8> {
    let mut out = Vec::new();
    for (k, v) in map {
        if skip.contains(&k.as_str()) {
            continue;
        }
        for s in [k, v] {
            out.extend_from_slice(&(s.len() as u32).to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
    }
    out
}

/// One channel as the genesis covers it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelDescription<'a> {
    pub id: u16,
    pub topic: &'a str,
    pub message_encoding: &'a str,
    pub schema_name: &'a str,
    pub schema_data: &'a [u8],
}

/// The genesis value of a file's chain (`format` from its session record).
pub fn genesis(
    format: u64,
    session: &BTreeMap<String, String>,
    channels: &[ChannelDescription<'_>],
) -> Hash {
    let mut h = Sha256::new();
    h.update(if format == LEGACY_FORMAT {
        GENESIS_TAG_V1
    } else {
        GENESIS_TAG
    });
    h.update(canonical(session, &[]));
    let mut sorted: Vec<&ChannelDescription<'_>> = channels.iter().collect();
    sorted.sort_by_key(|c| c.id);
    for c in sorted {
        h.update(c.id.to_le_bytes());
        for s in [c.topic, c.message_encoding, c.schema_name] {
            h.update((s.len() as u32).to_le_bytes());
            h.update(s.as_bytes());
        }
        h.update(Sha256::digest(c.schema_data));
    }
    h.finalize().into()
}

/// Schemas of a file being read back, by id: name and data.
pub type ReadSchemas = BTreeMap<u16, (String, Vec<u8>)>;
/// Channels of a file being read back, by id: topic, message encoding and schema id.
pub type ReadChannels = BTreeMap<u16, (String, String, u16)>;

/// The genesis of a file being read back (verify and recover derive it the same way): the
/// channels seen before its session record, each with its schema; a schema id the file did
/// not define counts as an empty schema (no name, no data).
pub fn genesis_of_read_file(
    format: u64,
    session: &BTreeMap<String, String>,
    channels: &ReadChannels,
    schemas: &ReadSchemas,
) -> Hash {
    let descriptions: Vec<ChannelDescription<'_>> = channels
        .iter()
        .map(|(id, (topic, encoding, schema_id))| {
            let (schema_name, schema_data) = schemas
                .get(schema_id)
                .map_or(("", &[][..]), |(n, d)| (n.as_str(), d.as_slice()));
            ChannelDescription {
                id: *id,
                topic,
                message_encoding: encoding,
                schema_name,
                schema_data,
            }
        })
        .collect();
    genesis(format, session, &descriptions)
}

/// The digest of one segment's messages, fed message by message.
#[derive(Debug, Clone, Default)]
pub struct SegmentHasher {
    hasher: Sha256,
    /// MCAP sequence of the first and last message fed.
    pub first_sequence: Option<u32>,
    pub last_sequence: u32,
    pub messages: u64,
}

impl SegmentHasher {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one message.
    pub fn add(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) {
        self.hasher.update(channel_id.to_le_bytes());
        self.hasher.update(sequence.to_le_bytes());
        self.hasher.update(log_time.to_le_bytes());
        self.hasher.update(publish_time.to_le_bytes());
        self.hasher.update((data.len() as u32).to_le_bytes());
        self.hasher.update(data);
        self.first_sequence.get_or_insert(sequence);
        self.last_sequence = sequence;
        self.messages += 1;
    }

    /// The digest, and a fresh hasher for the next segment.
    pub fn take(&mut self) -> (Hash, SegmentRange) {
        let done = std::mem::take(self);
        let range = SegmentRange {
            first_sequence: done.first_sequence.unwrap_or(0),
            last_sequence: done.last_sequence,
            messages: done.messages,
        };
        (done.hasher.finalize().into(), range)
    }
}

/// The messages one segment covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SegmentRange {
    /// 0 and 0 for an empty segment.
    pub first_sequence: u32,
    pub last_sequence: u32,
    pub messages: u64,
}

/// The chain value of a segment record `fields` (which must hold every key but `prev` and
/// `chain`; those two are ignored if present) following `prev`, sealed as `seal` says.
pub fn chain_value(
    seal: Seal<'_>,
    prev: &Hash,
    digest: &Hash,
    fields: &BTreeMap<String, String>,
) -> Hash {
    let body = canonical(fields, &[keys::PREV, keys::CHAIN]);
    let plain = |tag: &[u8]| -> Hash {
        let mut h = Sha256::new();
        h.update(tag);
        h.update(prev);
        h.update(digest);
        h.update(&body);
        h.finalize().into()
    };
    match seal {
        Seal::Keyed(key) => {
            let mut mac = key.mac();
            mac.update(KEYED_SEGMENT_TAG);
            mac.update(prev);
            mac.update(digest);
            mac.update(&body);
            mac.finalize()
        }
        Seal::Unkeyed => plain(UNKEYED_SEGMENT_TAG),
        Seal::Recovered => plain(RECOVERED_SEGMENT_TAG),
        Seal::LegacyV1 => plain(SEGMENT_TAG_V1),
    }
}

/// Builds the record of segment `index` sealed as `seal`: the range, the digest, the extra fields (counts,
/// flags), the previous chain value and the new one. Returns the record and the new value.
pub fn segment_record(
    seal: Seal<'_>,
    index: u64,
    range: SegmentRange,
    digest: &Hash,
    prev: &Hash,
    extra: BTreeMap<String, String>,
) -> (BTreeMap<String, String>, Hash) {
    let mut fields = extra;
    fields.insert(keys::INDEX.into(), index.to_string());
    fields.insert(
        keys::FIRST_SEQUENCE.into(),
        range.first_sequence.to_string(),
    );
    fields.insert(keys::LAST_SEQUENCE.into(), range.last_sequence.to_string());
    fields.insert(keys::MESSAGES.into(), range.messages.to_string());
    fields.insert(keys::DIGEST.into(), crate::hex(digest));
    let chain = chain_value(seal, prev, digest, &fields);
    fields.insert(keys::PREV.into(), crate::hex(prev));
    fields.insert(keys::CHAIN.into(), crate::hex(&chain));
    (fields, chain)
}
