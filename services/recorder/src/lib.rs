//! The recorder service: per-stream counts of samples received, of gaps in their sequence
//! numbers and of samples dropped; the heartbeat it publishes; when to start a new file; the
//! names of its files (this module: no clock reads, no I/O); and the process's work behind
//! seams — the receive side over [`receive::Drain`] streams and a [`cycle::TxPort`] for the
//! heartbeat ([`receive`]), the writer and its files in a given folder ([`writer`]), both
//! threads with the queue between them ([`threads`]), the key ([`recording_key`]). No IPC:
//! its process (`services/processes/src/bin/recorder.rs`) opens the iceoryx2 ports.
//!
//! Gaps are counted per publisher instance: a restarted publisher starts its sequence again
//! from 0, which is not a gap; a stream with several publishers (the events) keeps one count
//! per instance.

use ipc_types::Header;
use ipc_types::recorder::{MAX_RECORDED_STREAMS, RecorderStatus, recorder_flag_bits};
use recording::{Stream, StreamCounts};

pub mod receive;
pub mod recording_key;
pub mod shared;
pub mod threads;
pub mod writer;

#[cfg(test)]
mod loop_tests;

pub use threads::{Setup, run};

/// Where the recorder's lines go (the process logs them under its name).
pub type Log = fn(&str);

/// Publisher instances remembered per stream (the events have three publishers, and restarts
/// add more); the least recently seen is forgotten first.
const INSTANCES_PER_STREAM: usize = 8;

/// Counts of one stream.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamCounter {
    pub received: u64,
    pub gaps: u64,
    pub dropped: u64,
    /// (instance, highest seq seen), most recently seen first.
    instances: Vec<(u64, u64)>,
}

impl StreamCounter {
    /// A sample with `header` arrived.
    pub fn observe(&mut self, header: &Header) {
        self.received += 1;
        match self
            .instances
            .iter()
            .position(|(instance, _)| *instance == header.instance)
        {
            Some(i) => {
                let (instance, last) = self.instances.remove(i);
                if header.seq > last {
                    self.gaps += header.seq - last - 1;
                }
                self.instances.insert(0, (instance, header.seq.max(last)));
            }
            None => {
                self.instances.truncate(INSTANCES_PER_STREAM - 1);
                self.instances.insert(0, (header.instance, header.seq));
            }
        }
    }
}

/// Counts of every received stream ([`Stream::ALL`] but the recorder's own heartbeat).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Counters {
    pub streams: Vec<StreamCounter>,
}

impl Default for Counters {
    fn default() -> Self {
        Self {
            streams: vec![StreamCounter::default(); Stream::RECEIVED],
        }
    }
}

impl Counters {
    /// A sample of `stream` arrived (the recorder's own stream is not counted).
    pub fn observe(&mut self, stream: Stream, header: &Header) {
        if let Some(c) = self.streams.get_mut(stream.index()) {
            c.observe(header);
        }
    }

    /// A received sample of `stream` could not be written (queue full, write error).
    pub fn dropped(&mut self, stream: Stream) {
        if let Some(c) = self.streams.get_mut(stream.index()) {
            c.dropped += 1;
        }
    }

    /// Samples dropped on every stream.
    pub fn total_dropped(&self) -> u64 {
        self.streams.iter().map(|c| c.dropped).sum()
    }

    /// Gaps on every stream.
    pub fn total_gaps(&self) -> u64 {
        self.streams.iter().map(|c| c.gaps).sum()
    }

    /// The counts as a recording's segment records carry them.
    pub fn to_counts(&self) -> Vec<StreamCounts> {
        Stream::ALL
            .iter()
            .zip(&self.streams)
            .map(|(s, c)| StreamCounts {
                topic: s.topic().to_string(),
                received: c.received,
                gaps: c.gaps,
                dropped: c.dropped,
            })
            .collect()
    }
}

/// What the writer reports to the heartbeat.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WriterState {
    /// A file is open and being written.
    pub recording: bool,
    /// The last write, seal or file creation failed.
    pub write_error: bool,
    /// `t_ns` of the newest raw sample written to the file (0 before the first).
    pub newest_t_ns: u64,
    /// Bytes of the current file on disk.
    pub bytes: u64,
}

/// The heartbeat: `seq` of this recorder instance, what was counted, what the writer did;
/// `dropped_recently`: samples were dropped since the previous heartbeat.
pub fn heartbeat(
    seq: u64,
    instance: u64,
    counters: &Counters,
    writer: &WriterState,
    dropped_recently: bool,
) -> RecorderStatus {
    let mut status = RecorderStatus {
        header: Header {
            seq,
            source_seq: 0,
            t_ns: writer.newest_t_ns,
            instance,
            woke_ns: 0,
            sent_ns: 0,
        },
        n_streams: counters.streams.len().min(MAX_RECORDED_STREAMS) as u32,
        dropped: counters.total_dropped(),
        bytes_written: writer.bytes,
        ..RecorderStatus::default()
    };
    for (i, c) in counters
        .streams
        .iter()
        .take(MAX_RECORDED_STREAMS)
        .enumerate()
    {
        status.received[i] = c.received;
        status.gaps[i] = c.gaps;
    }
    if writer.recording {
        status.flags |= recorder_flag_bits::RECORDING;
    }
    if writer.write_error {
        status.flags |= recorder_flag_bits::WRITE_ERROR;
    }
    if dropped_recently {
        status.flags |= recorder_flag_bits::QUEUE_OVERFLOW;
    }
    status
}

/// Limits after which the writer starts a new file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RotationLimits {
    pub max_bytes: u64,
    pub max_age_ns: u64,
}

/// True when the current file (`bytes` on disk, opened `age_ns` ago) is due to be finished and
/// a new one started.
pub fn rotation_due(limits: &RotationLimits, bytes: u64, age_ns: u64) -> bool {
    bytes >= limits.max_bytes || age_ns >= limits.max_age_ns
}

/// The file name of file `index` of a session started at `start_unix_ns` by recorder
/// `instance`: `exo-<UTC start>-<instance, hex>-<index>.mcap`. Sorting the names sorts the
/// files by start time.
pub fn file_name(start_unix_ns: u64, instance: u64, index: u64) -> String {
    format!(
        "exo-{}-{:016x}-{index:04}.mcap",
        recording::session::compact_utc(start_unix_ns),
        instance
    )
}

/// Git commit of this build, for the recordings' session metadata (set by build.rs; "unknown"
/// outside a git checkout).
pub const GIT_COMMIT: &str = env!("EXO_GIT_COMMIT");

/// Name of the systemd credential holding the recording key (`LoadCredential=` in the
/// recorder's unit; `exoctl up` provides its own the same way).
pub const KEY_CREDENTIAL: &str = "recording-key";

/// Where the recording key comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeySource {
    /// `$CREDENTIALS_DIRECTORY/recording-key` (systemd, or `exoctl up`).
    Credential(std::path::PathBuf),
    /// `recorder.key_file` of the configuration.
    ConfiguredFile(std::path::PathBuf),
    /// No key: segments sealed with SHA-256 only, the files marked unkeyed.
    None,
}

/// The key source: the credential if the service has one (`credential` is the path it would
/// have and whether that file exists), else the configured key file, else none.
pub fn key_source(
    credential: Option<(std::path::PathBuf, bool)>,
    key_file: Option<std::path::PathBuf>,
) -> KeySource {
    match (credential, key_file) {
        (Some((path, true)), _) => KeySource::Credential(path),
        (_, Some(path)) => KeySource::ConfiguredFile(path),
        _ => KeySource::None,
    }
}

/// Why the recorder refuses to run without a key, if it does: when the recording policy
/// requires a recorder (a clinical session), a record that nobody can authenticate is not the
/// record the policy asks for. Refusing to start keeps enable refused (the supervisor sees no
/// recorder) until the key is provided; it never stops a moving robot.
pub fn refuse_without_key(require_recorder: bool) -> Option<String> {
    require_recorder.then(|| {
        format!(
            "no recording key: `supervisor.require_recorder` is true, so the recorder needs a \
             key — the systemd credential `{KEY_CREDENTIAL}` (LoadCredential= in the unit) or \
             `recorder.key_file`, at least {} bytes, outside the recordings folder",
            recording::key::MIN_KEY_BYTES
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_credential_comes_first_then_the_configured_file() {
        use std::path::PathBuf;
        let cred = PathBuf::from("/run/credentials/exo-recorder.service/recording-key");
        let file = PathBuf::from("/etc/exo/recording.key");
        assert_eq!(
            key_source(Some((cred.clone(), true)), Some(file.clone())),
            KeySource::Credential(cred.clone())
        );
        assert_eq!(
            key_source(Some((cred, false)), Some(file.clone())),
            KeySource::ConfiguredFile(file)
        );
        assert_eq!(key_source(None, None), KeySource::None);
        assert!(refuse_without_key(true).is_some_and(|t| t.contains("require_recorder")));
        assert_eq!(refuse_without_key(false), None);
    }

    fn h(instance: u64, seq: u64) -> Header {
        Header {
            seq,
            source_seq: 0,
            t_ns: 0,
            instance,
            woke_ns: 0,
            sent_ns: 0,
        }
    }

    #[test]
    fn gaps_are_counted_per_publisher_instance_and_a_restart_is_not_one() {
        let mut c = StreamCounter::default();
        for seq in [0, 1, 2, 5, 6] {
            c.observe(&h(1, seq));
        }
        assert_eq!((c.received, c.gaps), (5, 2));
        // A restarted publisher starts at 0 again; a second publisher interleaves.
        for (instance, seq) in [(2, 0), (3, 10), (2, 1), (3, 11), (2, 3), (1, 7)] {
            c.observe(&h(instance, seq));
        }
        assert_eq!((c.received, c.gaps), (11, 3));
        // A repeated or older sample is not a gap and does not move the stream back.
        c.observe(&h(2, 2));
        c.observe(&h(2, 4));
        assert_eq!(c.gaps, 3);
    }

    #[test]
    fn the_heartbeat_carries_counts_flags_and_the_newest_cycle_time() {
        let mut counters = Counters::default();
        counters.observe(Stream::Raw, &h(1, 0));
        counters.observe(Stream::Raw, &h(1, 2));
        counters.dropped(Stream::Estimate);
        counters.observe(Stream::Recorder, &h(9, 0));
        let writer = WriterState {
            recording: true,
            write_error: false,
            newest_t_ns: 123,
            bytes: 4096,
        };
        let s = heartbeat(7, 9, &counters, &writer, true);
        assert_eq!(
            (s.header.seq, s.header.t_ns, s.header.instance),
            (7, 123, 9)
        );
        assert_eq!(s.n_streams as usize, Stream::RECEIVED);
        assert_eq!(s.received[Stream::Raw.index()], 2);
        assert_eq!(s.gaps[Stream::Raw.index()], 1);
        assert_eq!(s.dropped, 1);
        assert_eq!(s.bytes_written, 4096);
        assert_eq!(
            s.flags,
            recorder_flag_bits::RECORDING | recorder_flag_bits::QUEUE_OVERFLOW
        );
        let counts = counters.to_counts();
        assert_eq!(counts[Stream::Raw.index()].topic, "/exo/raw");
        assert_eq!(counts.len(), Stream::RECEIVED);
    }

    #[test]
    fn a_new_file_starts_at_the_size_or_age_limit() {
        let l = RotationLimits {
            max_bytes: 100,
            max_age_ns: 1000,
        };
        assert!(!rotation_due(&l, 99, 999));
        assert!(rotation_due(&l, 100, 0));
        assert!(rotation_due(&l, 0, 1000));
        assert_eq!(
            file_name(1_709_210_096_789_000_000, 0xab, 2),
            "exo-20240229T123456Z-00000000000000ab-0002.mcap"
        );
    }
}
