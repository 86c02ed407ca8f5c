//! Writing a recording: append-only MCAP that never seeks, sealed segment by segment.
//!
//! The file is written under a temporary name (`<name>.mcap.part`) and renamed to
//! `<name>.mcap` by [`RecordingWriter::finish`]. Every [`RecordingWriter::seal`] closes the
//! open chunk, writes the segment record of the hash chain, flushes and `fdatasync`s: a process
//! killed at any moment leaves a file that ends on a record boundary at its last seal (plus any
//! chunks that filled up since), which streaming readers read and `recover` makes whole.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::write::NoSeek;
use mcap::{Attachment, Compression, WriteOptions};

use crate::chain::{self, ChannelDescription, Hash, Seal, SegmentHasher, keys};
use crate::key::RecordingKey;
use crate::{
    CONFIG_ATTACHMENT, PROFILE, ROBOT_ATTACHMENT, SEGMENT_METADATA_PREFIX, SESSION_METADATA,
    Sample, SessionMetadata, Stream,
};

/// Suffix of a file being written.
pub const PART_SUFFIX: &str = ".part";

/// Target uncompressed chunk size. Larger than a second of data at 1 kHz, so that chunks are
/// normally written only at a seal and a killed recorder loses nothing but the unsealed tail.
const CHUNK_SIZE: u64 = 8 * 1024 * 1024;

/// Writing a recording failed.
#[derive(Debug)]
pub enum RecordingWriteError {
    /// Creating, writing, syncing or renaming the file failed.
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// The MCAP writer failed (it wraps I/O errors too).
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
    /// A file of that name exists already.
    Exists(PathBuf),
}

impl std::fmt::Display for RecordingWriteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Io { path, error } => write!(f, "{}: {error}", path.display()),
            Self::Mcap { path, error } => write!(f, "{}: {error}", path.display()),
            Self::Exists(p) => write!(f, "{} exists already", p.display()),
        }
    }
}

impl std::error::Error for RecordingWriteError {}

/// A recording file being written.
pub struct RecordingWriter {
    mcap: mcap::Writer<NoSeek<BufWriter<File>>>,
    /// A second handle of the same file, for `fdatasync` and its length.
    file: File,
    part_path: PathBuf,
    final_path: PathBuf,
    channel_ids: [u16; Stream::ALL.len()],
    /// MCAP sequence of the last message (file-wide, from 1).
    sequence: u32,
    hasher: SegmentHasher,
    chain: Hash,
    segments: u64,
    /// The key every segment is sealed with (`None`: sealed with SHA-256 only, and the session
    /// record says so).
    key: Option<RecordingKey>,
    scratch: Vec<u8>,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.part_path)
            .field("sequence", &self.sequence)
            .field("segments", &self.segments)
            .finish_non_exhaustive()
    }
}

impl RecordingWriter {
    /// Creates `<final_path>.part` and writes the schemas, channels, the two attachments and the
    /// session record. `final_path` is where [`Self::finish`] renames it to. Every segment is
    /// sealed with `key` (HMAC-SHA256); the session record names the key's id and this
    /// format, whatever `session` says. Without a key the segments are sealed with SHA-256
    /// and the session record's empty `key_id` says that the file cannot be authenticated.
    pub fn create(
        final_path: &Path,
        session: &SessionMetadata,
        key: Option<&RecordingKey>,
    ) -> Result<RecordingWriter, RecordingWriteError> {
        let mut part = final_path.as_os_str().to_owned();
        part.push(PART_SUFFIX);
        let part_path = PathBuf::from(part);
        if final_path.exists() {
            return Err(RecordingWriteError::Exists(final_path.to_path_buf()));
        }
        let io = |error| RecordingWriteError::Io {
            path: part_path.clone(),
            error,
        };
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&part_path)
            .map_err(io)?;
        let sync_handle = file.try_clone().map_err(io)?;
        let mcap_err = |error| RecordingWriteError::Mcap {
            path: part_path.clone(),
            error,
        };
        let mut mcap = WriteOptions::new()
            .profile(PROFILE)
            .compression(Some(Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE))
            .disable_seeking(true)
            .create(NoSeek::new(BufWriter::with_capacity(1 << 20, file)))
            .map_err(mcap_err)?;

        let mut channel_ids = [0u16; Stream::ALL.len()];
        let mut schema_texts = Vec::new();
        for stream in Stream::ALL {
            let text = stream.schema_text();
            let schema = mcap
                .add_schema(stream.schema_name(), "ros2msg", text.as_bytes())
                .map_err(mcap_err)?;
            channel_ids[stream.index()] = mcap
                .add_channel(schema, stream.topic(), "cdr", &BTreeMap::new())
                .map_err(mcap_err)?;
            schema_texts.push(text);
        }
        let descriptions: Vec<ChannelDescription<'_>> = Stream::ALL
            .iter()
            .zip(&schema_texts)
            .map(|(s, text)| ChannelDescription {
                id: channel_ids[s.index()],
                topic: s.topic(),
                message_encoding: "cdr",
                schema_name: s.schema_name(),
                schema_data: text.as_bytes(),
            })
            .collect();
        for (name, text) in [
            (CONFIG_ATTACHMENT, &session.config_text),
            (ROBOT_ATTACHMENT, &session.robot_text),
        ] {
            mcap.attach(&Attachment {
                log_time: 0,
                create_time: session.start_unix_ns,
                name: name.to_string(),
                media_type: "application/toml".to_string(),
                data: text.as_bytes().into(),
            })
            .map_err(mcap_err)?;
        }
        let mut session_map = session.to_map();
        session_map.insert("recording_format".into(), chain::FORMAT.to_string());
        session_map.insert(
            "key_id".into(),
            key.map_or_else(String::new, |k| k.id().to_string()),
        );
        mcap.write_metadata(&Metadata {
            name: SESSION_METADATA.to_string(),
            metadata: session_map.clone(),
        })
        .map_err(mcap_err)?;
        mcap.flush().map_err(mcap_err)?;
        let genesis = chain::genesis(chain::FORMAT, &session_map, &descriptions);
        Ok(RecordingWriter {
            mcap,
            file: sync_handle,
            part_path,
            final_path: final_path.to_path_buf(),
            channel_ids,
            sequence: 0,
            hasher: SegmentHasher::new(),
            chain: genesis,
            segments: 0,
            key: key.cloned(),
            scratch: Vec::with_capacity(1024),
        })
    }

    fn mcap_err(&self, error: mcap::McapError) -> RecordingWriteError {
        RecordingWriteError::Mcap {
            path: self.part_path.clone(),
            error,
        }
    }

    fn io_err(&self, error: std::io::Error) -> RecordingWriteError {
        RecordingWriteError::Io {
            path: self.part_path.clone(),
            error,
        }
    }

    /// Appends one sample, received at `log_time_ns` (its header's `t_ns` is the publish time).
    pub fn write(&mut self, sample: &Sample, log_time_ns: u64) -> Result<(), RecordingWriteError> {
        sample.encode(&mut self.scratch);
        let header = MessageHeader {
            channel_id: self.channel_ids[sample.stream().index()],
            sequence: self.sequence.wrapping_add(1),
            log_time: log_time_ns,
            publish_time: sample.header().t_ns,
        };
        self.mcap
            .write_to_known_channel(&header, &self.scratch)
            .map_err(|e| self.mcap_err(e))?;
        self.sequence = header.sequence;
        self.hasher.add(
            header.channel_id,
            header.sequence,
            header.log_time,
            header.publish_time,
            &self.scratch,
        );
        Ok(())
    }

    /// Messages written so far (the MCAP sequence of the last one).
    pub fn messages(&self) -> u64 {
        u64::from(self.sequence)
    }

    /// True once the file-wide MCAP sequence (u32) nears its end: time for a new file.
    pub fn sequence_nearly_exhausted(&self) -> bool {
        self.sequence > u32::MAX - 10_000_000
    }

    /// Seals the messages since the last seal as a segment (with `extra` fields: the
    /// recorder's counts), flushes and syncs to disk.
    pub fn seal(&mut self, extra: BTreeMap<String, String>) -> Result<(), RecordingWriteError> {
        self.seal_segment(extra, false)
    }

    fn seal_segment(
        &mut self,
        mut extra: BTreeMap<String, String>,
        last: bool,
    ) -> Result<(), RecordingWriteError> {
        self.segments += 1;
        if last {
            extra.insert(keys::FINAL.into(), "1".into());
        }
        let (digest, range) = self.hasher.take();
        let seal = self.key.as_ref().map_or(Seal::Unkeyed, Seal::Keyed);
        let (record, chain) =
            chain::segment_record(seal, self.segments, range, &digest, &self.chain, extra);
        self.mcap
            .write_metadata(&Metadata {
                name: format!("{SEGMENT_METADATA_PREFIX}{:06}", self.segments),
                metadata: record,
            })
            .map_err(|e| self.mcap_err(e))?;
        self.mcap.flush().map_err(|e| self.mcap_err(e))?;
        self.file.sync_data().map_err(|e| self.io_err(e))?;
        self.chain = chain;
        Ok(())
    }

    /// Bytes on disk so far (after the last seal).
    pub fn bytes_on_disk(&self) -> u64 {
        self.file.metadata().map_or(0, |m| m.len())
    }

    /// The chain value of the last sealed segment (the genesis before the first).
    pub fn chain_head(&self) -> Hash {
        self.chain
    }

    /// The name the file is being written under.
    pub fn part_path(&self) -> &Path {
        &self.part_path
    }

    /// Seals the last segment (marked final), writes the MCAP summary, syncs, and renames the
    /// file to its final name. Returns that name and the chain head. A file after which the
    /// session goes on (rotation) carries [`keys::NEXT_FILE`] = "1" in `extra`.
    pub fn finish(
        mut self,
        extra: BTreeMap<String, String>,
    ) -> Result<(PathBuf, Hash), RecordingWriteError> {
        self.seal_segment(extra, true)?;
        self.mcap.finish().map_err(|e| self.mcap_err(e))?;
        let part_path = self.part_path.clone();
        let io = |error| RecordingWriteError::Io {
            path: part_path.clone(),
            error,
        };
        let buffered = self.mcap.into_inner().into_inner();
        buffered
            .into_inner()
            .map_err(|e| io(e.into_error()))?
            .sync_all()
            .map_err(io)?;
        std::fs::rename(&part_path, &self.final_path).map_err(io)?;
        Ok((self.final_path, self.chain))
    }
}
