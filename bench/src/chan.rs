//! Variant (b)'s transport: queues between threads of one process, one bounded queue per
//! (topic, subscriber), a mutex and a condition variable each (std's, futex based), blocking
//! receive with a timeout.
//!
//! Not crossbeam's channels, which this variant first used: under SCHED_FIFO on one CPU they
//! can livelock. A receiver that finds a slot whose sender has claimed it but not finished
//! writing spins and then yields until the write completes; when that sender is a stage of
//! lower priority preempted mid-send (io, 85, by the plant, 90, draining io's output at the
//! next sample instant after a late cycle), a yield never lets it run again, and the higher
//! stage spins forever. A benchmark run hung that way. A contended mutex here puts the waiter to
//! sleep in the kernel instead, so the holder runs and finishes.

use std::any::Any;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};

use crate::ports::{Net, Payload, Role, RxPort, TopicId, Transport, TxPort};

/// The in-process transport.
#[derive(Debug)]
pub struct Chan;

impl Transport for Chan {
    type Tx<T: Payload> = ChanTx<T>;
    type Rx<T: Payload> = ChanRx<T>;
}

/// One subscriber's queue: at most `capacity` samples, the oldest lost on overflow.
struct Queue<T> {
    samples: Mutex<VecDeque<T>>,
    arrived: Condvar,
    capacity: usize,
}

impl<T> Queue<T> {
    fn new(capacity: usize) -> Arc<Queue<T>> {
        Arc::new(Queue {
            samples: Mutex::new(VecDeque::with_capacity(capacity.max(1))),
            arrived: Condvar::new(),
            capacity: capacity.max(1),
        })
    }

    /// The samples, also after a thread panicked while holding them (a sample is whole or
    /// not there: a push or a pop is all that is done under the lock).
    fn lock(&self) -> MutexGuard<'_, VecDeque<T>> {
        self.samples.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// Publisher: one queue per subscriber. A full queue loses its oldest sample, as an iceoryx2
/// subscriber with safe overflow does.
pub struct ChanTx<T> {
    subscribers: Vec<Arc<Queue<T>>>,
}

impl<T: Payload> TxPort<T> for ChanTx<T> {
    fn send(&self, value: &T) -> Result<()> {
        for queue in &self.subscribers {
            {
                let mut samples = queue.lock();
                if samples.len() >= queue.capacity {
                    samples.pop_front();
                }
                samples.push_back(*value);
            }
            queue.arrived.notify_one();
        }
        Ok(())
    }
}

/// Subscriber: waits on its queue's condition variable.
pub struct ChanRx<T> {
    queue: Arc<Queue<T>>,
}

impl<T: Payload> RxPort<T> for ChanRx<T> {
    fn wait(&self, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        let mut samples = self.queue.lock();
        while samples.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            samples = self
                .queue
                .arrived
                .wait_timeout(samples, left)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
        Ok(true)
    }

    fn drain(&self, f: &mut dyn FnMut(&T)) -> Result<usize> {
        let mut n = 0;
        // One sample at a time, the lock released before `f` runs: a publisher never waits on
        // this consumer's work.
        loop {
            let Some(sample) = self.queue.lock().pop_front() else {
                return Ok(n);
            };
            f(&sample);
            n += 1;
        }
    }
}

/// Creates the queues of every topic on first use and hands out their ends.
#[derive(Debug, Default)]
pub struct ChanNet {
    topics: BTreeMap<TopicId, Box<dyn Any>>,
    /// The observer taps the chain ([`TopicId::subscribers_with`]).
    taps: bool,
}

type Queues<T> = Vec<(Role, Arc<Queue<T>>)>;

impl ChanNet {
    /// A net whose chain topics have the observer's taps as subscribers if `taps`.
    pub fn new(taps: bool) -> ChanNet {
        ChanNet {
            topics: BTreeMap::new(),
            taps,
        }
    }

    fn queues<T: Payload>(&mut self, topic: TopicId) -> Result<&Queues<T>> {
        let taps = self.taps;
        let entry = self.topics.entry(topic).or_insert_with(|| {
            let list: Queues<T> = topic
                .subscribers_with(taps)
                .iter()
                .map(|role| (*role, Queue::new(topic.buffer(*role))))
                .collect();
            Box::new(list)
        });
        entry
            .downcast_ref::<Queues<T>>()
            .ok_or_else(|| anyhow!("topic {} opened with two payload types", topic.name()))
    }
}

impl Net for ChanNet {
    type X = Chan;

    fn open_rx<T: Payload>(&mut self, topic: TopicId, role: Role) -> Result<ChanRx<T>> {
        let queue = self
            .queues::<T>(topic)?
            .iter()
            .find(|(r, _)| *r == role)
            .map(|(_, q)| Arc::clone(q))
            .ok_or_else(|| anyhow!("{} does not subscribe to {}", role.name(), topic.name()))?;
        Ok(ChanRx { queue })
    }

    fn open_tx<T: Payload>(&mut self, topic: TopicId) -> Result<ChanTx<T>> {
        let subscribers = self
            .queues::<T>(topic)?
            .iter()
            .map(|(_, q)| Arc::clone(q))
            .collect();
        Ok(ChanTx { subscribers })
    }
}

impl<T> std::fmt::Debug for ChanRx<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChanRx").finish_non_exhaustive()
    }
}

impl<T> std::fmt::Debug for ChanTx<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChanTx").finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Command;

    fn command(t_ns: u64) -> Command {
        let mut c = Command::zeroed();
        c.header.t_ns = t_ns;
        c
    }

    #[test]
    fn every_subscriber_gets_each_sample_and_a_full_queue_loses_its_oldest() {
        let mut net = ChanNet::new(false);
        let io: ChanRx<Command> = net.rx(TopicId::Command, Role::Io).expect("io");
        let sup: ChanRx<Command> = net.rx(TopicId::Command, Role::Supervisor).expect("sup");
        let tx: ChanTx<Command> = net.tx(TopicId::Command, Role::Controller).expect("tx");
        let capacity = TopicId::Command.buffer(Role::Io) as u64;
        for t in 0..capacity + 2 {
            tx.send(&command(t)).expect("sent");
        }
        for rx in [&io, &sup] {
            assert!(rx.wait(Duration::ZERO).expect("wait"));
            let mut got = Vec::new();
            rx.drain(&mut |c| got.push(c.header.t_ns)).expect("drain");
            assert_eq!(got, (2..capacity + 2).collect::<Vec<_>>());
            assert!(!rx.wait(Duration::from_millis(1)).expect("wait"));
        }
        assert!(
            net.rx::<Command>(TopicId::Command, Role::Observer).is_err(),
            "no tap without taps"
        );
    }

    #[test]
    fn a_waiting_receiver_is_woken_by_a_send_from_another_thread() {
        let mut net = ChanNet::new(true);
        let rx: ChanRx<Command> = net.rx(TopicId::Command, Role::Observer).expect("tap");
        let tx: ChanTx<Command> = net.tx(TopicId::Command, Role::Controller).expect("tx");
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            tx.send(&command(7)).expect("sent");
        });
        assert!(rx.wait(Duration::from_secs(10)).expect("wait"));
        assert_eq!(rx.latest().expect("latest").map(|c| c.header.t_ns), Some(7));
        sender.join().expect("sender");
    }
}
