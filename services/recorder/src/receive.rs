//! The receive thread: every [`POLL_NS`] it drains every subscribed stream, counts each sample
//! and hands it to the bounded queue without ever blocking — a full queue drops and counts —
//! and about every [`HEARTBEAT_NS`] it publishes the heartbeat and records it too. It reaches
//! the streams only through [`Drain`] (the process implements it over its iceoryx2
//! subscribers), so a stalled writer or disk never holds up a publisher of the stack.

use std::sync::Arc;

use anyhow::Result;
use crossbeam_channel::{Sender as QueueTx, TrySendError};
use cycle::{Clock, Shell, TxPort};
use ipc_types::recorder::RecorderStatus;
use recording::Sample;

use crate::shared::Shared;
use crate::{Counters, heartbeat};

/// The receive thread drains every subscriber this often. Each holds `RECORDER_BUFFER` (512)
/// samples, 0.5 s at 1 kHz (about 0.1 s of a lockstep stack running flat out): a poll every
/// few ms keeps far ahead of that at a fraction of the wake-ups of one per sample.
pub const POLL_NS: u64 = 4_000_000;
/// Heartbeat period.
pub const HEARTBEAT_NS: u64 = 100_000_000;

/// One sample on its way to the file, with the time it was received (the clock's ns).
pub type Item = (Sample, u64);

/// One subscribed stream: hands every sample received since the last call to `each`, oldest
/// first, and returns how many.
pub trait Drain {
    fn drain_into(&self, each: &mut dyn FnMut(Sample)) -> Result<usize>;
}

/// The receive side's state: counts, the queue to the writer, the heartbeat's schedule.
#[derive(Debug)]
pub struct Receive {
    counters: Counters,
    queue: QueueTx<Item>,
    shared: Arc<Shared>,
    instance: u64,
    heartbeat_seq: u64,
    next_heartbeat_ns: u64,
    dropped_at_heartbeat: u64,
}

impl Receive {
    /// Recorder `instance` feeding `queue`, its first heartbeat due at `start_ns` (right away:
    /// it tells that every subscriber is open).
    pub fn new(queue: QueueTx<Item>, shared: Arc<Shared>, instance: u64, start_ns: u64) -> Self {
        Receive {
            counters: Counters::default(),
            queue,
            shared,
            instance,
            heartbeat_seq: 0,
            next_heartbeat_ns: start_ns,
            dropped_at_heartbeat: 0,
        }
    }

    /// Counts `sample` and queues it, received at `log_time_ns`; a full queue (or a writer
    /// that is gone) drops it and counts the drop. Never blocks.
    pub fn take(&mut self, sample: Sample, log_time_ns: u64) {
        self.counters.observe(sample.stream(), sample.header());
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            self.queue.try_send((sample, log_time_ns))
        {
            self.counters.dropped(sample.stream());
        }
    }

    /// Drains every stream of `taps` into the queue, each sample stamped with `clock`.
    pub fn drain(&mut self, taps: &[Box<dyn Drain + '_>], clock: &dyn Clock) -> Result<()> {
        for t in taps {
            t.drain_into(&mut |s| self.take(s, clock.now_ns()))?;
        }
        Ok(())
    }

    /// The heartbeat if one is due at `now_ns`: the counts (the writer's losses included) and
    /// the writer's state. The counts also go to the writer's next segment records.
    pub fn heartbeat_due(&mut self, now_ns: u64) -> Option<RecorderStatus> {
        if now_ns < self.next_heartbeat_ns {
            return None;
        }
        self.next_heartbeat_ns += HEARTBEAT_NS;
        let all = self.shared.with_write_drops(&self.counters);
        let dropped_now = all.total_dropped();
        let status = heartbeat(
            self.heartbeat_seq,
            self.instance,
            &all,
            &self.shared.writer_state(),
            dropped_now > self.dropped_at_heartbeat,
        );
        self.dropped_at_heartbeat = dropped_now;
        self.heartbeat_seq += 1;
        self.shared.set_counts(all.to_counts());
        Some(status)
    }

    /// The counts so far (the writer's losses not included).
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Ends the receive side: the writer's last records get the final counts, and the queue
    /// closes (the writer then finishes its file). Returns every count, losses included.
    pub fn close(self) -> Counters {
        let all = self.shared.with_write_drops(&self.counters);
        self.shared.set_counts(all.to_counts());
        all
    }
}

/// Runs the receive side until `shell.stop()` or an error of a stream or of `status`:
/// drains `taps` every [`POLL_NS`], publishes the heartbeat on `status` and records it.
/// Returns every count (see [`Receive::close`]).
pub fn run(
    mut receive: Receive,
    taps: &[Box<dyn Drain + '_>],
    status: &dyn TxPort<RecorderStatus>,
    clock: &dyn Clock,
    shell: &mut dyn Shell,
) -> Result<Counters> {
    while !shell.stop() {
        shell.tick();
        clock.sleep_until_ns(clock.now_ns().saturating_add(POLL_NS));
        receive.drain(taps, clock)?;
        if let Some(heartbeat) = receive.heartbeat_due(clock.now_ns()) {
            status.send(&heartbeat)?;
            receive.take(Sample::Recorder(heartbeat), clock.now_ns());
        }
    }
    Ok(receive.close())
}
