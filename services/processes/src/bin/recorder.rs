//! recorder process: subscribes to every topic of the stack and writes every sample to MCAP.
//!
//! Segments are sealed with the recording key (HMAC-SHA256) read at start from the systemd
//! credential `recording-key` or `recorder.key_file`, never from the recordings folder;
//! without a key the files are marked unkeyed, and with `supervisor.require_recorder` the
//! recorder refuses to start instead (exit 78).
//!
//! Two threads with a bounded crossbeam queue between them. The receive thread owns every
//! iceoryx2 port: it wakes on each raw sample (or every 10 ms), drains every subscriber
//! (buffer `RECORDER_BUFFER`), counts, and hands the samples to the queue without ever
//! blocking — a full queue drops and counts. The writer thread owns the file: it writes,
//! seals a segment of the hash chain and syncs every `flush_interval_ms`, starts a new file at
//! the size or age limit, and finishes the file (rename from `.part`) on SIGTERM/SIGINT. A
//! stalled disk therefore stalls only the writer; the stack's publishers never wait for the
//! recorder (safe overflow), and the recorder uses no publisher slot of any stack topic.

use ipc_topics::StackService;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossbeam_channel::{Receiver as QueueRx, RecvTimeoutError, Sender as QueueTx, TrySendError};
use exo_config::{LoadedConfig, RecorderConfig};
use iceoryx2::node::Node;
use ipc_topics::events::{OperatorEventTopic, SupervisorCycleTopic};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::{
    AmpOutputsTopic, ClockTopic, CommandTopic, EstimateTopic, GroundTruthTopic, HwSensorsTopic,
    RECORDER_BUFFER, RawTopic, SafetyOutputsTopic, SafetyStatusTopic, Topic,
};
use recorder::{
    Counters, KEY_CREDENTIAL, KeySource, RotationLimits, WriterState, file_name, heartbeat,
    key_source, refuse_without_key, rotation_due,
};
use recording::chain::keys;
use recording::key::RecordingKey;
use recording::read::counts_to_fields;
use recording::write::RecordingWriter;
use recording::{Sample, SessionMetadata, Stream, StreamCounts};
use service_common::{Receiver, Sender, SetupRefused, log, monotonic_ns, termination_requested};

const NAME: &str = "recorder";
/// The receive thread drains every subscriber this often. Each holds `RECORDER_BUFFER` (512)
/// samples, 0.5 s at 1 kHz (about 0.1 s of a lockstep stack running flat out): a poll every
/// few ms keeps far ahead of that at a fraction of the wake-ups of one per sample.
const POLL: Duration = Duration::from_millis(4);
/// The writer works in batches: after the queue is empty it sleeps this long.
const WRITER_BATCH: Duration = Duration::from_millis(10);
/// Heartbeat period (wall clock).
const HEARTBEAT: Duration = Duration::from_millis(100);
/// After a failed file creation or write, wait this long before trying a new file.
const RETRY: Duration = Duration::from_secs(1);
/// Git commit of this build.
const COMMIT: &str = recorder::GIT_COMMIT;

fn main() {
    service_common::run_service(NAME, run)
}

/// One sample on its way to the file, with the time it was received.
type Item = (Sample, u64);

/// A subscriber of one topic that hands its samples to the queue as [`Sample`]s.
struct Tap<T: Topic> {
    rx: Receiver<T>,
    wrap: fn(T::Payload) -> Sample,
}

trait Drain {
    fn drain_into(&self, each: &mut dyn FnMut(Sample)) -> Result<usize>;
}

impl<T: Topic> Drain for Tap<T> {
    fn drain_into(&self, each: &mut dyn FnMut(Sample)) -> Result<usize> {
        self.rx.drain(|p| each((self.wrap)(*p)))
    }
}

fn tap<T: Topic + 'static>(
    node: &Node<StackService>,
    wrap: fn(T::Payload) -> Sample,
) -> Result<Box<dyn Drain>> {
    Ok(Box::new(Tap::<T> {
        rx: Receiver::open(node, RECORDER_BUFFER)?,
        wrap,
    }))
}

/// What the writer thread shares with the receive thread (for the heartbeat) and back (the
/// counts that go into every segment record).
#[derive(Debug, Default)]
struct Shared {
    recording: AtomicBool,
    write_error: AtomicBool,
    newest_t_ns: AtomicU64,
    bytes: AtomicU64,
    /// Samples the writer could not write (no file open, write error), per received stream.
    write_dropped: [AtomicU64; Stream::RECEIVED],
    counts: Mutex<Vec<StreamCounts>>,
    /// Files finished so far.
    finished: Mutex<Vec<PathBuf>>,
}

fn run(loaded: &LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = loaded.config.recorder.clone();
    let dir = cfg.directory_for(&loaded.path);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating the recordings folder {}", dir.display()))?;
    let robot_text = std::fs::read_to_string(&loaded.robot_path)
        .with_context(|| format!("reading {}", loaded.robot_path.display()))?;
    let key = load_key(loaded, &dir)?;
    let instance = service_common::instance_id();
    let session = SessionMetadata::new(
        loaded,
        &robot_text,
        env!("CARGO_PKG_VERSION"),
        COMMIT,
        instance,
    );

    // Subscribers only: the recorder takes no publisher slot of any stack topic.
    let taps: Vec<Box<dyn Drain>> = vec![
        tap::<HwSensorsTopic>(node, Sample::HwSensors)?,
        tap::<RawTopic>(node, Sample::Raw)?,
        tap::<AmpOutputsTopic>(node, Sample::AmpOutputs)?,
        tap::<SafetyOutputsTopic>(node, Sample::SafetyOutputs)?,
        tap::<EstimateTopic>(node, Sample::Estimate)?,
        tap::<CommandTopic>(node, Sample::Command)?,
        tap::<SafetyStatusTopic>(node, Sample::Safety)?,
        tap::<ClockTopic>(node, Sample::Clock)?,
        tap::<GroundTruthTopic>(node, Sample::Truth)?,
        tap::<OperatorEventTopic>(node, Sample::Event)?,
        tap::<SupervisorCycleTopic>(node, Sample::SupervisorCycle)?,
    ];
    let status_tx = Sender::<RecorderStatusTopic>::open(node)?;

    let (queue_tx, queue_rx) = crossbeam_channel::bounded::<Item>(cfg.queue_capacity as usize);
    let shared = Arc::new(Shared::default());
    let writer = {
        let shared = Arc::clone(&shared);
        let dir = dir.clone();
        std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || write_loop(queue_rx, session, key, &dir, &cfg, &shared))
            .context("starting the writer thread")?
    };
    let mut presence = service_common::Presence::announce(NAME, node)?;
    log(NAME, format!("recording into {}", dir.display()));

    let mut counters = Counters::default();
    let mut heartbeat_seq = 0u64;
    // The first heartbeat right away: it tells that every subscriber is open.
    let mut next_heartbeat = Instant::now();
    let mut dropped_at_heartbeat = 0u64;
    let send = |counters: &mut Counters, sample: Sample, tx: &QueueTx<Item>| {
        counters.observe(sample.stream(), sample.header());
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            tx.try_send((sample, monotonic_ns()))
        {
            counters.dropped(sample.stream());
        }
    };
    while !termination_requested() {
        presence.tick();
        std::thread::sleep(POLL);
        for t in &taps {
            t.drain_into(&mut |s| send(&mut counters, s, &queue_tx))?;
        }
        if Instant::now() >= next_heartbeat {
            next_heartbeat += HEARTBEAT;
            let all = with_write_drops(&counters, &shared);
            let state = WriterState {
                recording: shared.recording.load(Ordering::Relaxed),
                write_error: shared.write_error.load(Ordering::Relaxed),
                newest_t_ns: shared.newest_t_ns.load(Ordering::Relaxed),
                bytes: shared.bytes.load(Ordering::Relaxed),
            };
            let dropped_now = all.total_dropped();
            let status = heartbeat(
                heartbeat_seq,
                instance,
                &all,
                &state,
                dropped_now > dropped_at_heartbeat,
            );
            dropped_at_heartbeat = dropped_now;
            heartbeat_seq += 1;
            status_tx.send(&status)?;
            if let Ok(mut c) = shared.counts.lock() {
                *c = all.to_counts();
            }
            send(&mut counters, Sample::Recorder(status), &queue_tx);
        }
    }
    if let Ok(mut c) = shared.counts.lock() {
        *c = with_write_drops(&counters, &shared).to_counts();
    }
    drop(queue_tx);
    match writer.join() {
        Ok(()) => {}
        Err(_) => log(NAME, "the writer thread panicked"),
    }
    if let Ok(files) = shared.finished.lock() {
        for f in files.iter() {
            log(NAME, format!("finished {}", f.display()));
        }
    }
    log(
        NAME,
        format!(
            "received {} samples, {} sequence gaps, {} dropped",
            counters.streams.iter().map(|c| c.received).sum::<u64>(),
            counters.total_gaps(),
            with_write_drops(&counters, &shared).total_dropped()
        ),
    );
    Ok(())
}

/// The recording key from the credential or `recorder.key_file`, checked to lie outside the
/// recordings folder `dir`; `None` (files marked unkeyed) only where the policy allows it.
fn load_key(loaded: &LoadedConfig, dir: &Path) -> Result<Option<RecordingKey>> {
    let credential = std::env::var_os("CREDENTIALS_DIRECTORY").map(|d| {
        let path = PathBuf::from(d).join(KEY_CREDENTIAL);
        let present = path.is_file();
        (path, present)
    });
    let configured = loaded.config.recorder.key_file_for(&loaded.path);
    let path = match key_source(credential, configured) {
        KeySource::Credential(p) | KeySource::ConfiguredFile(p) => p,
        KeySource::None => {
            if let Some(why) = refuse_without_key(loaded.config.supervisor.require_recorder) {
                return Err(SetupRefused(format!("{}: {why}", loaded.path.display())).into());
            }
            log(
                NAME,
                "no recording key: sealing with SHA-256 only; the files are marked unkeyed and \
                 verify reports their integrity as not authenticated",
            );
            return Ok(None);
        }
    };
    // A key beside the recordings protects nothing: whoever can rewrite them can read it.
    if let (Ok(k), Ok(d)) = (path.canonicalize(), dir.canonicalize())
        && k.starts_with(&d)
    {
        return Err(SetupRefused(format!(
            "recording key {}: lies inside the recordings folder {}; allowed: a file outside it \
             (a systemd credential, or recorder.key_file elsewhere)",
            path.display(),
            d.display()
        ))
        .into());
    }
    let key = RecordingKey::load(&path).map_err(|e| SetupRefused(e.to_string()))?;
    log(
        NAME,
        format!(
            "sealing segments with recording key {} from {}",
            key.id(),
            path.display()
        ),
    );
    Ok(Some(key))
}

/// The receive thread's counts with the writer's losses added to each stream's dropped count.
fn with_write_drops(counters: &Counters, shared: &Shared) -> Counters {
    let mut all = counters.clone();
    for (c, lost) in all.streams.iter_mut().zip(&shared.write_dropped) {
        c.dropped += lost.load(Ordering::Relaxed);
    }
    all
}

/// The open file and when it was opened.
struct OpenFile {
    writer: RecordingWriter,
    opened: Instant,
}

fn write_loop(
    queue: QueueRx<Item>,
    session: SessionMetadata,
    key: Option<RecordingKey>,
    dir: &Path,
    cfg: &RecorderConfig,
    shared: &Shared,
) {
    let flush = Duration::from_millis(cfg.flush_interval_ms);
    let limits = RotationLimits {
        max_bytes: cfg.max_file_bytes,
        max_age_ns: cfg.max_file_s.saturating_mul(1_000_000_000),
    };
    let mut session = session;
    let mut file: Option<OpenFile> = None;
    let mut retry_at = Instant::now();
    let mut next_seal = Instant::now() + flush;
    let counts = || {
        shared
            .counts
            .lock()
            .map(|c| counts_to_fields(&c))
            .unwrap_or_default()
    };
    let fail = |what: &str, e: &dyn std::fmt::Display| {
        shared.write_error.store(true, Ordering::Relaxed);
        shared.recording.store(false, Ordering::Relaxed);
        log(NAME, format!("{what}: {e}"));
    };
    loop {
        if file.is_none() && Instant::now() >= retry_at {
            let name = file_name(
                session.start_unix_ns,
                session.recorder_instance,
                session.file_index,
            );
            match RecordingWriter::create(&dir.join(&name), &session, key.as_ref()) {
                Ok(w) => {
                    log(NAME, format!("writing {}", w.part_path().display()));
                    shared.recording.store(true, Ordering::Relaxed);
                    shared.write_error.store(false, Ordering::Relaxed);
                    file = Some(OpenFile {
                        writer: w,
                        opened: Instant::now(),
                    });
                }
                Err(e) => {
                    fail("cannot create a recording", &e);
                    retry_at = Instant::now() + RETRY;
                    // The next attempt must not collide with a half-created file; without one
                    // the index is kept, so that the session's files number without a gap.
                    let mut part = dir.join(&name).into_os_string();
                    part.push(recording::write::PART_SUFFIX);
                    if Path::new(&part).exists() {
                        session.file_index += 1;
                    }
                }
            }
        }
        let timeout = next_seal.saturating_duration_since(Instant::now());
        let first = match queue.recv_timeout(timeout) {
            Ok(item) => Some(item),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        for (sample, log_time) in first.into_iter().chain(queue.try_iter()) {
            let lost = || {
                if let Some(c) = shared.write_dropped.get(sample.stream().index()) {
                    c.fetch_add(1, Ordering::Relaxed);
                }
            };
            let Some(open) = file.as_mut() else {
                lost();
                continue;
            };
            match open.writer.write(&sample, log_time) {
                Ok(()) => {
                    if let Sample::Raw(r) = &sample {
                        shared.newest_t_ns.store(r.header.t_ns, Ordering::Relaxed);
                    }
                }
                Err(e) => {
                    lost();
                    fail("writing failed; starting a new file", &e);
                    // The next file continues the chain from this one's last seal.
                    if let Some(open) = file.take() {
                        session.previous_chain_head = recording::hex(&open.writer.chain_head());
                    }
                    retry_at = Instant::now() + RETRY;
                    session.file_index += 1;
                }
            }
            if Instant::now() >= next_seal {
                break;
            }
        }
        if Instant::now() < next_seal {
            // Batches keep the wake-ups few; the queue holds seconds of samples.
            let left = next_seal.saturating_duration_since(Instant::now());
            std::thread::sleep(WRITER_BATCH.min(left));
            continue;
        }
        next_seal = Instant::now() + flush;
        let Some(open) = file.as_mut() else { continue };
        if let Err(e) = open.writer.seal(counts()) {
            fail("sealing a segment failed; starting a new file", &e);
            session.previous_chain_head = recording::hex(&open.writer.chain_head());
            file = None;
            retry_at = Instant::now() + RETRY;
            session.file_index += 1;
            continue;
        }
        let bytes = open.writer.bytes_on_disk();
        shared.bytes.store(bytes, Ordering::Relaxed);
        let age_ns = open.opened.elapsed().as_nanos() as u64;
        let due = rotation_due(&limits, bytes, age_ns) || open.writer.sequence_nearly_exhausted();
        if due && let Some(open) = file.take() {
            // The session goes on in the next file: the final segment says so (a folder
            // verified without that file reports it missing).
            let mut last = counts();
            last.insert(keys::NEXT_FILE.into(), "1".into());
            let sealed = recording::hex(&open.writer.chain_head());
            let head = finish(open.writer, last, shared);
            session.previous_chain_head = head.unwrap_or(sealed);
            session.file_index += 1;
            retry_at = Instant::now();
        }
    }
    if let Some(open) = file.take() {
        finish(open.writer, counts(), shared);
    }
    shared.recording.store(false, Ordering::Relaxed);
}

/// Finishes a file; returns its chain head (hex) if that worked.
fn finish(
    writer: RecordingWriter,
    counts: std::collections::BTreeMap<String, String>,
    shared: &Shared,
) -> Option<String> {
    match writer.finish(counts) {
        Ok((path, head)) => {
            if let Ok(mut f) = shared.finished.lock() {
                f.push(path);
            }
            Some(recording::hex(&head))
        }
        Err(e) => {
            shared.write_error.store(true, Ordering::Relaxed);
            log(NAME, format!("finishing the recording failed: {e}"));
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The MCAP topic a stream's channel is named by (the recording crate's, part of the file
    /// format) is `/` and the service the receive thread takes it from.
    #[test]
    fn every_stream_is_recorded_under_the_name_of_the_service_it_comes_from() {
        fn recorded<T: Topic>() -> String {
            format!("/{}", T::NAME)
        }
        let pairs = [
            (Stream::HwSensors, recorded::<HwSensorsTopic>()),
            (Stream::AmpOutputs, recorded::<AmpOutputsTopic>()),
            (Stream::SafetyOutputs, recorded::<SafetyOutputsTopic>()),
            (Stream::Raw, recorded::<RawTopic>()),
            (Stream::Estimate, recorded::<EstimateTopic>()),
            (Stream::Command, recorded::<CommandTopic>()),
            (Stream::Safety, recorded::<SafetyStatusTopic>()),
            (Stream::Clock, recorded::<ClockTopic>()),
            (Stream::Truth, recorded::<GroundTruthTopic>()),
            (Stream::Event, recorded::<OperatorEventTopic>()),
            (Stream::SupervisorCycle, recorded::<SupervisorCycleTopic>()),
            (Stream::Recorder, recorded::<RecorderStatusTopic>()),
        ];
        assert_eq!(pairs.len(), Stream::ALL.len());
        for (stream, name) in pairs {
            assert_eq!(stream.topic(), name, "{stream:?}");
        }
    }
}
