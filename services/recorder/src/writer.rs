//! The writer thread and the recording files: it takes the samples off the queue and writes
//! them MCAP append-only, seals a segment of the hash chain and syncs every flush interval,
//! starts a new file of the same session at the size or age limit (the finished file's final
//! segment says the session goes on, the next file names its chain head), starts a new file
//! after a failed creation, write or seal (after [`RETRY_NS`]), and when the queue closes
//! finishes the open file: final segment, footer, sync, rename from `.part`.
//!
//! Time comes from a [`Clock`]; the files go into the folder the [`Writer`] is given.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crossbeam_channel::{Receiver as QueueRx, RecvTimeoutError};
use cycle::Clock;
use recording::chain::keys;
use recording::key::RecordingKey;
use recording::write::RecordingWriter;
use recording::{Sample, SessionMetadata};

use crate::receive::Item;
use crate::shared::Shared;
use crate::{Log, RotationLimits, file_name, rotation_due};

/// The writer works in batches: after the queue is empty it sleeps this long.
pub const WRITER_BATCH_NS: u64 = 10_000_000;
/// After a failed file creation or write, wait this long before trying a new file.
pub const RETRY_NS: u64 = 1_000_000_000;

/// The open file and when it was opened.
#[derive(Debug)]
struct OpenFile {
    writer: RecordingWriter,
    opened_ns: u64,
}

/// The files of one recording session in one folder.
#[derive(Debug)]
pub struct Writer {
    session: SessionMetadata,
    key: Option<RecordingKey>,
    dir: PathBuf,
    limits: RotationLimits,
    file: Option<OpenFile>,
    /// No file is created before this time (after a failure).
    retry_at_ns: u64,
    shared: Arc<Shared>,
    log: Log,
}

impl Writer {
    /// The session's files in `dir`, sealed with `key` (without one, marked unkeyed), a new one
    /// at `limits`; the first is created at the first [`Self::open_if_due`].
    pub fn new(
        session: SessionMetadata,
        key: Option<RecordingKey>,
        dir: &Path,
        limits: RotationLimits,
        shared: Arc<Shared>,
        log: Log,
    ) -> Writer {
        Writer {
            session,
            key,
            dir: dir.to_path_buf(),
            limits,
            file: None,
            retry_at_ns: 0,
            shared,
            log,
        }
    }

    /// A file is open.
    pub fn is_open(&self) -> bool {
        self.file.is_some()
    }

    fn fail(&self, what: &str, e: &dyn std::fmt::Display) {
        self.shared.write_error.store(true, Ordering::Relaxed);
        self.shared.recording.store(false, Ordering::Relaxed);
        (self.log)(&format!("{what}: {e}"));
    }

    /// The open file is given up after `what` failed: the next file, after [`RETRY_NS`],
    /// continues the chain from its last seal.
    fn abandon(&mut self, what: &str, e: &dyn std::fmt::Display, now_ns: u64) {
        self.fail(what, e);
        if let Some(open) = self.file.take() {
            self.session.previous_chain_head = recording::hex(&open.writer.chain_head());
        }
        self.retry_at_ns = now_ns.saturating_add(RETRY_NS);
        self.session.file_index += 1;
    }

    /// Creates the session's next file if none is open and no failure is being waited out.
    pub fn open_if_due(&mut self, now_ns: u64) {
        if self.file.is_some() || now_ns < self.retry_at_ns {
            return;
        }
        let name = file_name(
            self.session.start_unix_ns,
            self.session.recorder_instance,
            self.session.file_index,
        );
        match RecordingWriter::create(&self.dir.join(&name), &self.session, self.key.as_ref()) {
            Ok(w) => {
                (self.log)(&format!("writing {}", w.part_path().display()));
                self.shared.recording.store(true, Ordering::Relaxed);
                self.shared.write_error.store(false, Ordering::Relaxed);
                self.file = Some(OpenFile {
                    writer: w,
                    opened_ns: now_ns,
                });
            }
            Err(e) => {
                self.fail("cannot create a recording", &e);
                self.retry_at_ns = now_ns.saturating_add(RETRY_NS);
                // The next attempt must not collide with a half-created file; without one
                // the index is kept, so that the session's files number without a gap.
                let mut part = self.dir.join(&name).into_os_string();
                part.push(recording::write::PART_SUFFIX);
                if Path::new(&part).exists() {
                    self.session.file_index += 1;
                }
            }
        }
    }

    /// Writes `sample`, received at `log_time_ns`; without an open file, or if the write
    /// fails, it is counted as lost (a failed write gives the file up).
    pub fn write(&mut self, sample: &Sample, log_time_ns: u64, now_ns: u64) {
        let Some(open) = self.file.as_mut() else {
            self.shared.write_lost(sample.stream());
            return;
        };
        match open.writer.write(sample, log_time_ns) {
            Ok(()) => {
                if let Sample::Raw(r) = sample {
                    self.shared
                        .newest_t_ns
                        .store(r.header.t_ns, Ordering::Relaxed);
                }
            }
            Err(e) => {
                self.shared.write_lost(sample.stream());
                self.abandon("writing failed; starting a new file", &e, now_ns);
            }
        }
    }

    /// Seals a segment (with the counts of the last heartbeat) and syncs; at the size or age
    /// limit, or before the file's sequence runs out, finishes the file saying that the session
    /// goes on, so that the next [`Self::open_if_due`] starts the next one.
    pub fn seal(&mut self, now_ns: u64) {
        let Some(open) = self.file.as_mut() else {
            return;
        };
        if let Err(e) = open.writer.seal(self.shared.count_fields()) {
            self.abandon("sealing a segment failed; starting a new file", &e, now_ns);
            return;
        }
        let bytes = open.writer.bytes_on_disk();
        self.shared.bytes.store(bytes, Ordering::Relaxed);
        let age_ns = now_ns.saturating_sub(open.opened_ns);
        let due =
            rotation_due(&self.limits, bytes, age_ns) || open.writer.sequence_nearly_exhausted();
        if due && let Some(open) = self.file.take() {
            // The session goes on in the next file: the final segment says so (a folder
            // verified without that file reports it missing).
            let mut last = self.shared.count_fields();
            last.insert(keys::NEXT_FILE.into(), "1".into());
            let sealed = recording::hex(&open.writer.chain_head());
            let head = self.finish_file(open.writer, last);
            self.session.previous_chain_head = head.unwrap_or(sealed);
            self.session.file_index += 1;
            self.retry_at_ns = now_ns;
        }
    }

    /// Finishes the open file, if any: the end of the session.
    pub fn finish(mut self) {
        if let Some(open) = self.file.take() {
            let counts = self.shared.count_fields();
            self.finish_file(open.writer, counts);
        }
        self.shared.recording.store(false, Ordering::Relaxed);
    }

    /// Finishes a file; returns its chain head (hex) if that worked.
    fn finish_file(
        &self,
        writer: RecordingWriter,
        counts: BTreeMap<String, String>,
    ) -> Option<String> {
        match writer.finish(counts) {
            Ok((path, head)) => {
                self.shared.file_finished(path);
                Some(recording::hex(&head))
            }
            Err(e) => {
                self.shared.write_error.store(true, Ordering::Relaxed);
                (self.log)(&format!("finishing the recording failed: {e}"));
                None
            }
        }
    }
}

/// Runs the writer until the queue closes (every sender dropped), then finishes the file:
/// the queue is emptied in batches, and a segment is sealed every `flush_ns` of `clock`.
pub fn run(queue: QueueRx<Item>, mut writer: Writer, flush_ns: u64, clock: &dyn Clock) {
    let mut next_seal_ns = clock.now_ns().saturating_add(flush_ns);
    loop {
        writer.open_if_due(clock.now_ns());
        let timeout = Duration::from_nanos(next_seal_ns.saturating_sub(clock.now_ns()));
        let first = match queue.recv_timeout(timeout) {
            Ok(item) => Some(item),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        for (sample, log_time_ns) in first.into_iter().chain(queue.try_iter()) {
            writer.write(&sample, log_time_ns, clock.now_ns());
            if clock.now_ns() >= next_seal_ns {
                break;
            }
        }
        let now = clock.now_ns();
        if now < next_seal_ns {
            // Batches keep the wake-ups few; the queue holds seconds of samples.
            clock.sleep_until_ns(now.saturating_add(WRITER_BATCH_NS).min(next_seal_ns));
            continue;
        }
        next_seal_ns = now.saturating_add(flush_ns);
        writer.seal(now);
    }
    writer.finish();
}
