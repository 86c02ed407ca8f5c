//! What the writer thread shares with the receive thread: its state for the heartbeat, the
//! samples it could not write, the files it finished, and (the other way) the counts that go
//! into every segment record.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use recording::{Stream, StreamCounts};

use crate::{Counters, WriterState};

/// Shared by the receive and the writer thread (behind an `Arc`).
#[derive(Debug, Default)]
pub struct Shared {
    pub(crate) recording: AtomicBool,
    pub(crate) write_error: AtomicBool,
    pub(crate) newest_t_ns: AtomicU64,
    pub(crate) bytes: AtomicU64,
    /// Samples the writer could not write (no file open, write error), per received stream.
    write_dropped: [AtomicU64; Stream::RECEIVED],
    /// The counts the next segment record carries (set by the receive thread).
    counts: Mutex<Vec<StreamCounts>>,
    /// Files finished so far.
    finished: Mutex<Vec<PathBuf>>,
}

impl Shared {
    /// What the writer did, for the heartbeat.
    pub fn writer_state(&self) -> WriterState {
        WriterState {
            recording: self.recording.load(Ordering::Relaxed),
            write_error: self.write_error.load(Ordering::Relaxed),
            newest_t_ns: self.newest_t_ns.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
        }
    }

    /// The receive thread's counts with the writer's losses added to each stream's dropped
    /// count.
    pub fn with_write_drops(&self, counters: &Counters) -> Counters {
        let mut all = counters.clone();
        for (c, lost) in all.streams.iter_mut().zip(&self.write_dropped) {
            c.dropped += lost.load(Ordering::Relaxed);
        }
        all
    }

    /// A received sample of `stream` was not written.
    pub(crate) fn write_lost(&self, stream: Stream) {
        if let Some(c) = self.write_dropped.get(stream.index()) {
            c.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The counts the writer's next segment records carry.
    pub(crate) fn set_counts(&self, counts: Vec<StreamCounts>) {
        if let Ok(mut c) = self.counts.lock() {
            *c = counts;
        }
    }

    /// The counts as a segment record's fields.
    pub(crate) fn count_fields(&self) -> std::collections::BTreeMap<String, String> {
        self.counts
            .lock()
            .map(|c| recording::read::counts_to_fields(&c))
            .unwrap_or_default()
    }

    pub(crate) fn file_finished(&self, path: PathBuf) {
        if let Ok(mut f) = self.finished.lock() {
            f.push(path);
        }
    }

    /// The files finished so far, oldest first.
    pub fn finished(&self) -> Vec<PathBuf> {
        self.finished.lock().map(|f| f.clone()).unwrap_or_default()
    }
}
