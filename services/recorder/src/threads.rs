//! The recorder's two threads put together: the receive side on the caller's thread, the
//! writer on a thread of its own, a bounded queue between them (its capacity
//! `recorder.queue_capacity`). The receive side never waits for the writer: a full queue
//! drops and counts. When the shell says stop, the queue closes, the writer finishes its file
//! and the recorder logs what it did.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use cycle::{Clock, Shell, TxPort};
use exo_config::RecorderConfig;
use ipc_types::recorder::RecorderStatus;
use recording::SessionMetadata;
use recording::key::RecordingKey;

use crate::receive::{self, Drain, Item, Receive};
use crate::shared::Shared;
use crate::writer::{self, Writer};
use crate::{Counters, Log, RotationLimits};

/// What a recorder records and where.
#[derive(Debug)]
pub struct Setup {
    pub session: SessionMetadata,
    pub key: Option<RecordingKey>,
    /// The recordings folder (created before).
    pub dir: PathBuf,
    pub limits: RotationLimits,
    /// A segment is sealed and synced this often.
    pub flush_ns: u64,
    /// Samples the queue between the threads holds.
    pub queue_capacity: usize,
}

impl Setup {
    /// The setup `cfg` asks for, recording `session` into `dir` with `key`.
    pub fn from_config(
        cfg: &RecorderConfig,
        session: SessionMetadata,
        key: Option<RecordingKey>,
        dir: PathBuf,
    ) -> Setup {
        Setup {
            session,
            key,
            dir,
            limits: RotationLimits {
                max_bytes: cfg.max_file_bytes,
                max_age_ns: cfg.max_file_s.saturating_mul(1_000_000_000),
            },
            flush_ns: cfg.flush_interval_ms.saturating_mul(1_000_000),
            queue_capacity: usize::try_from(cfg.queue_capacity).unwrap_or(usize::MAX),
        }
    }
}

/// Records every stream of `taps` as `setup` says until `shell.stop()` (then the file is
/// finished and renamed) or an error of a stream or of the heartbeat's port `status` (then
/// the writer is left as it is: its `.part` is what a killed recorder leaves). Returns every
/// count. `clock` keeps both threads' time and stamps the samples' receive time.
pub fn run<C: Clock + Clone + Send + 'static>(
    setup: Setup,
    taps: &[Box<dyn Drain + '_>],
    status: &dyn TxPort<RecorderStatus>,
    clock: C,
    shell: &mut dyn Shell,
    log: Log,
) -> Result<Counters> {
    let instance = setup.session.recorder_instance;
    let (queue_tx, queue_rx) = crossbeam_channel::bounded::<Item>(setup.queue_capacity);
    let shared = Arc::new(Shared::default());
    let writer = {
        let files = Writer::new(
            setup.session,
            setup.key,
            &setup.dir,
            setup.limits,
            Arc::clone(&shared),
            log,
        );
        let clock = clock.clone();
        let flush_ns = setup.flush_ns;
        std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || writer::run(queue_rx, files, flush_ns, &clock))
            .context("starting the writer thread")?
    };
    log(&format!("recording into {}", setup.dir.display()));
    let receive = Receive::new(queue_tx, Arc::clone(&shared), instance, clock.now_ns());
    let counters = receive::run(receive, taps, status, &clock, shell)?;
    if writer.join().is_err() {
        log("the writer thread panicked");
    }
    for f in shared.finished() {
        log(&format!("finished {}", f.display()));
    }
    log(&format!(
        "received {} samples, {} sequence gaps, {} dropped",
        counters.streams.iter().map(|c| c.received).sum::<u64>(),
        counters.total_gaps(),
        counters.total_dropped()
    ));
    Ok(counters)
}
