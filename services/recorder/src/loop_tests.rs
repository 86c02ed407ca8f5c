//! Unit tests of the recorder's receive side, writer and threads without iceoryx2: scripted
//! streams, a heartbeat port that keeps what it was sent, and recordings in a folder of the
//! test's own under the temporary directory, read back with the `recording` crate.

use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::Result;
use cycle::{Clock, Shell, TxPort};
use ipc_types::RawSensors;
use ipc_types::recorder::{RecorderStatus, recorder_flag_bits};
use recording::key::RecordingKey;
use recording::read::read_recording;
use recording::sessions::verify_folder;
use recording::verify::VerifyOutcome;
use recording::{Sample, SessionMetadata, Stream};

use crate::receive::{self, Drain, HEARTBEAT_NS, Receive};
use crate::shared::Shared;
use crate::writer::{RETRY_NS, Writer};
use crate::{RotationLimits, Setup};

/// A folder of the test's own, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let path = std::env::temp_dir().join(format!(
            "exo-recorder-{name}-{}-{}",
            std::process::id(),
            NEXT_DIR.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("temporary folder");
        TempDir(path)
    }
}

static NEXT_DIR: AtomicU64 = AtomicU64::new(0);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn quiet(_: &str) {}

fn session() -> SessionMetadata {
    let config_text = "[patient]\n".to_string();
    let robot_text = "name = \"test robot\"\n".to_string();
    SessionMetadata {
        config_sha256: recording::sha256_hex(config_text.as_bytes()),
        robot_sha256: recording::sha256_hex(robot_text.as_bytes()),
        robot_name: "test robot".into(),
        rate_hz: 1000,
        sim_mode: "lockstep".into(),
        start_time_utc: "1970-01-01T00:00:00.000Z".into(),
        start_unix_ns: 1_709_210_096_789_000_000,
        recorder_instance: 0xab,
        file_index: 1,
        format: recording::chain::FORMAT,
        config_text,
        robot_text,
        ..SessionMetadata::default()
    }
}

fn raw(seq: u64) -> Sample {
    let mut r = RawSensors::zeroed();
    r.header.seq = seq;
    r.header.t_ns = seq * 1_000_000;
    r.header.instance = 7;
    Sample::Raw(r)
}

fn raw_seqs(path: &Path) -> Vec<u64> {
    read_recording(path)
        .expect("the recording reads")
        .messages
        .iter()
        .filter_map(|m| match m.sample {
            Sample::Raw(r) => Some(r.header.seq),
            _ => None,
        })
        .collect()
}

/// A stream whose samples the test scripts.
#[derive(Default)]
struct Script(RefCell<VecDeque<Sample>>);

impl Script {
    fn push(&self, s: Sample) {
        self.0.borrow_mut().push_back(s);
    }
}

impl Drain for Script {
    fn drain_into(&self, each: &mut dyn FnMut(Sample)) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.0.borrow_mut().pop_front() {
            each(s);
            n += 1;
        }
        Ok(n)
    }
}

impl Drain for &Script {
    fn drain_into(&self, each: &mut dyn FnMut(Sample)) -> Result<usize> {
        (*self).drain_into(each)
    }
}

/// Simulated time: sleeping moves it on.
#[derive(Default)]
struct SimClock(Cell<u64>);

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.0.get()
    }
    fn sleep_until_ns(&self, t_ns: u64) {
        self.0.set(self.0.get().max(t_ns));
    }
}

/// The wall clock, for the test that runs both threads.
#[derive(Clone)]
struct WallClock(Instant);

impl Clock for WallClock {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
    fn sleep_until_ns(&self, t_ns: u64) {
        let now = self.now_ns();
        if t_ns > now {
            std::thread::sleep(std::time::Duration::from_nanos(t_ns - now));
        }
    }
}

/// The heartbeat's port: keeps every status sent.
#[derive(Default)]
struct Published(RefCell<Vec<RecorderStatus>>);

impl TxPort<RecorderStatus> for Published {
    fn send(&self, value: &RecorderStatus) -> Result<()> {
        self.0.borrow_mut().push(*value);
        Ok(())
    }
}

/// A shell that stops after `left` loop iterations, calling `each` at the start of every one.
struct Iterations<'a> {
    left: Cell<u32>,
    each: &'a mut dyn FnMut(),
}

impl Shell for Iterations<'_> {
    fn stop(&self) -> bool {
        let left = self.left.get();
        self.left.set(left.saturating_sub(1));
        left == 0
    }
    fn tick(&mut self) {
        (self.each)();
    }
}

#[test]
fn a_full_queue_drops_and_counts_and_never_blocks_the_receiver() {
    let (tx, rx) = crossbeam_channel::bounded(3);
    let shared = Arc::new(Shared::default());
    let mut receive = Receive::new(tx, Arc::clone(&shared), 9, 0);
    let script = Script::default();
    for seq in 0..10 {
        script.push(raw(seq));
    }
    let taps: Vec<Box<dyn Drain + '_>> = vec![Box::new(&script)];
    // Nobody takes from the queue: draining ten samples into three places returns at once.
    receive.drain(&taps, &SimClock::default()).expect("drains");
    let raw_counts = &receive.counters().streams[Stream::Raw.index()];
    assert_eq!((raw_counts.received, raw_counts.dropped), (10, 7));
    let queued: Vec<u64> = rx.try_iter().map(|(s, _)| s.header().seq).collect();
    assert_eq!(
        queued,
        vec![0, 1, 2],
        "the oldest are kept, the newest dropped"
    );
    let status = receive
        .heartbeat_due(0)
        .expect("the first heartbeat is due at once");
    assert_eq!(status.dropped, 7);
    assert_ne!(status.flags & recorder_flag_bits::QUEUE_OVERFLOW, 0);
    // No drop since: the next heartbeat does not report an overflow, but keeps the count.
    assert_eq!(receive.heartbeat_due(HEARTBEAT_NS - 1), None);
    let next = receive
        .heartbeat_due(HEARTBEAT_NS)
        .expect("due a period later");
    assert_eq!((next.header.seq, next.dropped), (1, 7));
    assert_eq!(next.flags & recorder_flag_bits::QUEUE_OVERFLOW, 0);
    // A writer that is gone drops too, without blocking.
    drop(rx);
    receive.take(raw(10), 0);
    assert_eq!(receive.close().streams[Stream::Raw.index()].dropped, 8);
}

#[test]
fn the_heartbeat_is_published_every_period_with_the_counts_and_recorded_too() {
    let (tx, rx) = crossbeam_channel::bounded(1000);
    let shared = Arc::new(Shared::default());
    let clock = SimClock::default();
    let receive = Receive::new(tx, Arc::clone(&shared), 9, 0);
    let script = Script::default();
    let taps: Vec<Box<dyn Drain + '_>> = vec![Box::new(&script)];
    let published = Published::default();
    let mut seq = 0;
    // 60 polls of 4 ms: 240 ms, heartbeats at 0 (first poll, 4 ms), 100 and 200 ms.
    let mut feed = || {
        script.push(raw(seq));
        // A gap of one sample every tenth.
        seq += if seq % 10 == 9 { 2 } else { 1 };
    };
    let mut shell = Iterations {
        left: Cell::new(60),
        each: &mut feed,
    };
    let counters = receive::run(receive, &taps, &published, &clock, &mut shell).expect("runs");
    let sent = published.0.borrow();
    assert_eq!(
        sent.iter().map(|s| s.header.seq).collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    let last = sent[2];
    assert_eq!(last.header.instance, 9);
    assert_eq!(last.n_streams as usize, Stream::RECEIVED);
    // Polls at 4, 8, ..., 240 ms; the third heartbeat at the first poll from 200 ms on.
    assert_eq!(last.received[Stream::Raw.index()], 50);
    // Sequence numbers 10, 20, 30, 40 and 50 never came.
    assert_eq!(last.gaps[Stream::Raw.index()], 5);
    assert_eq!((last.dropped, last.flags), (0, 0), "no writer yet, no file");
    assert_eq!(counters.streams[Stream::Raw.index()].received, 60);
    // The heartbeats go into the recording as well, after the samples before them.
    let recorded: Vec<Stream> = rx.try_iter().map(|(s, _)| s.stream()).collect();
    assert_eq!(recorded.len(), 63);
    assert_eq!(recorded[1], Stream::Recorder);
    assert_eq!(
        recorded.iter().filter(|s| **s == Stream::Recorder).count(),
        3
    );
}

#[test]
fn a_write_error_is_flagged_in_the_heartbeat_and_the_lost_samples_counted() {
    let tmp = TempDir::new("write-error");
    // A file where the folder should be: no recording can be created in it.
    let not_a_folder = tmp.0.join("recordings");
    std::fs::write(&not_a_folder, b"").expect("file");
    let shared = Arc::new(Shared::default());
    let limits = RotationLimits {
        max_bytes: u64::MAX,
        max_age_ns: u64::MAX,
    };
    let mut writer = Writer::new(
        session(),
        None,
        &not_a_folder,
        limits,
        Arc::clone(&shared),
        quiet,
    );
    writer.open_if_due(0);
    assert!(!writer.is_open());
    writer.write(&raw(0), 0, 0);
    writer.write(&raw(1), 0, 0);
    let (tx, _rx) = crossbeam_channel::bounded(10);
    let mut receive = Receive::new(tx, Arc::clone(&shared), 9, 0);
    receive.take(raw(0), 0);
    receive.take(raw(1), 0);
    let status = receive.heartbeat_due(0).expect("due");
    assert_ne!(status.flags & recorder_flag_bits::WRITE_ERROR, 0);
    assert_eq!(status.flags & recorder_flag_bits::RECORDING, 0);
    assert_eq!(
        status.dropped, 2,
        "the samples the writer lost count as dropped"
    );
    // No new attempt before the retry time; once the folder is there, recording resumes and
    // the flag clears.
    std::fs::remove_file(&not_a_folder).expect("removed");
    std::fs::create_dir(&not_a_folder).expect("folder");
    writer.open_if_due(RETRY_NS - 1);
    assert!(!writer.is_open());
    writer.open_if_due(RETRY_NS);
    assert!(writer.is_open());
    let status = receive.heartbeat_due(HEARTBEAT_NS).expect("due");
    assert_eq!(status.flags & recorder_flag_bits::WRITE_ERROR, 0);
    assert_ne!(status.flags & recorder_flag_bits::RECORDING, 0);
    writer.finish();
    let files = shared.finished();
    assert_eq!(files.len(), 1);
    // The failed attempt left no half-created file: the session's first file is number 1.
    assert!(
        files[0].to_string_lossy().ends_with("-0001.mcap"),
        "{files:?}"
    );
}

fn rotated_session(limits: RotationLimits, seal_times: &[u64]) -> (TempDir, Vec<PathBuf>) {
    let tmp = TempDir::new("rotation");
    let shared = Arc::new(Shared::default());
    let key = RecordingKey::from_bytes(vec![7; 32], "test").expect("key");
    let mut writer = Writer::new(
        session(),
        Some(key),
        &tmp.0,
        limits,
        Arc::clone(&shared),
        quiet,
    );
    for (i, &t) in seal_times.iter().enumerate() {
        writer.open_if_due(t);
        writer.write(&raw(i as u64), t, t);
        writer.seal(t);
    }
    // The session's last file, opened after the last rotation if there was one.
    writer.open_if_due(seal_times.last().copied().unwrap_or(0));
    writer.finish();
    let files = shared.finished();
    (tmp, files)
}

fn check_one_session(dir: &Path, files: &[PathBuf]) {
    let key = RecordingKey::from_bytes(vec![7; 32], "test").expect("key");
    let report = verify_folder(dir, Some(&key)).expect("verifies");
    assert_eq!(report.files.len(), files.len());
    for f in &report.files {
        assert!(
            matches!(&f.outcome, Ok(VerifyOutcome::Ok(r)) if r.authenticated()),
            "{:?}",
            f.outcome
        );
    }
    assert_eq!(report.sessions.len(), 1);
    assert_eq!(report.sessions[0].files.len(), files.len());
    assert!(
        report.sessions[0].problems.is_empty(),
        "{:?}",
        report.sessions[0].problems
    );
    for f in &report.files {
        assert!(
            matches!(&f.outcome, Ok(VerifyOutcome::Ok(r)) if r.authenticated()),
            "{:?}",
            f.outcome
        );
    }
}

#[test]
fn a_new_file_of_the_same_session_starts_at_the_size_limit() {
    // Every sealed file is over one byte: each seal finishes the file.
    let limits = RotationLimits {
        max_bytes: 1,
        max_age_ns: u64::MAX,
    };
    let (tmp, files) = rotated_session(limits, &[10, 20, 30]);
    assert_eq!(files.len(), 4);
    for (i, f) in files.iter().enumerate() {
        let expected: Vec<u64> = if i < 3 { vec![i as u64] } else { vec![] };
        assert_eq!(raw_seqs(f), expected);
        let name = f.file_name().map(|n| n.to_string_lossy().into_owned());
        assert_eq!(
            name.as_deref(),
            Some(crate::file_name(session().start_unix_ns, 0xab, i as u64 + 1).as_str())
        );
    }
    check_one_session(&tmp.0, &files);
}

#[test]
fn a_new_file_of_the_same_session_starts_at_the_age_limit() {
    let limits = RotationLimits {
        max_bytes: u64::MAX,
        max_age_ns: 1000,
    };
    // Opened at 0: sealed at 500 (kept), at 1000 (finished); the next opened at 1999, sealed
    // then (kept), and finished at the end.
    let (tmp, files) = rotated_session(limits, &[0, 500, 1000, 1999]);
    assert_eq!(files.len(), 2);
    assert_eq!(raw_seqs(&files[0]), vec![0, 1, 2]);
    assert_eq!(raw_seqs(&files[1]), vec![3]);
    check_one_session(&tmp.0, &files);
}

#[test]
fn a_stop_finishes_seals_and_renames_the_file_with_every_sample() {
    let tmp = TempDir::new("stop");
    let key = RecordingKey::from_bytes(vec![7; 32], "test").expect("key");
    let setup = Setup {
        session: session(),
        key: Some(key.clone()),
        dir: tmp.0.clone(),
        limits: RotationLimits {
            max_bytes: u64::MAX,
            max_age_ns: u64::MAX,
        },
        flush_ns: 2_000_000,
        queue_capacity: 10_000,
    };
    let script = Script::default();
    let taps: Vec<Box<dyn Drain + '_>> = vec![Box::new(&script)];
    let published = Published::default();
    let mut seq = 0;
    let mut feed = || {
        script.push(raw(seq));
        seq += 1;
    };
    let mut shell = Iterations {
        left: Cell::new(50),
        each: &mut feed,
    };
    let clock = WallClock(Instant::now());
    let counters = crate::run(setup, &taps, &published, clock, &mut shell, quiet).expect("records");
    assert_eq!(counters.total_dropped(), 0);
    let names: Vec<PathBuf> = std::fs::read_dir(&tmp.0)
        .expect("folder")
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    let file = &names[0];
    assert!(
        file.to_string_lossy().ends_with(".mcap"),
        "renamed: {file:?}"
    );
    let recording = read_recording(file).expect("reads");
    assert!(recording.complete, "sealed and finished");
    assert_eq!(raw_seqs(file), (0..50).collect::<Vec<_>>());
    let heartbeats = recording
        .messages
        .iter()
        .filter(|m| matches!(m.sample, Sample::Recorder(_)))
        .count();
    assert_eq!(heartbeats, published.0.borrow().len());
    assert!(heartbeats >= 1);
    let raw_counts = recording
        .stream_counts
        .iter()
        .find(|c| c.topic == Stream::Raw.topic())
        .expect("raw counts");
    assert_eq!((raw_counts.received, raw_counts.dropped), (50, 0));
    let verdict = recording::verify::verify(file, Some(&key));
    assert!(
        matches!(&verdict, Ok(VerifyOutcome::Ok(r)) if r.authenticated() && !r.continues_in_next_file),
        "{verdict:?}"
    );
}
