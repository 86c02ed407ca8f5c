//! Variant (b)'s transport: crossbeam channels between threads of one process, one bounded
//! channel per (topic, subscriber), blocking receive with a timeout (a futex wait).

use std::any::Any;
use std::cell::Cell;
use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Result, anyhow};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError, bounded};

use crate::ports::{Net, Payload, Role, RxPort, TopicId, Transport, TxPort};

/// The crossbeam transport.
#[derive(Debug)]
pub struct Chan;

impl Transport for Chan {
    type Tx<T: Payload> = ChanTx<T>;
    type Rx<T: Payload> = ChanRx<T>;
}

/// Publisher: one channel per subscriber. A full channel loses its oldest sample, as an
/// iceoryx2 subscriber with safe overflow does; a stopped consumer is skipped.
pub struct ChanTx<T> {
    subscribers: Vec<(Sender<T>, Receiver<T>)>,
}

impl<T: Payload> TxPort<T> for ChanTx<T> {
    fn send(&self, value: &T) -> Result<()> {
        for (tx, rx) in &self.subscribers {
            match tx.try_send(*value) {
                Ok(()) | Err(TrySendError::Disconnected(_)) => {}
                Err(TrySendError::Full(v)) => {
                    let _ = rx.try_recv();
                    let _ = tx.try_send(v);
                }
            }
        }
        Ok(())
    }
}

/// Subscriber: `wait` blocks in `recv_timeout` and keeps the sample for the next `drain`.
pub struct ChanRx<T> {
    rx: Receiver<T>,
    pending: Cell<Option<T>>,
}

impl<T: Payload> RxPort<T> for ChanRx<T> {
    fn wait(&self, timeout: Duration) -> Result<bool> {
        if let Some(v) = self.pending.take() {
            self.pending.set(Some(v));
            return Ok(true);
        }
        match self.rx.recv_timeout(timeout) {
            Ok(v) => {
                self.pending.set(Some(v));
                Ok(true)
            }
            Err(RecvTimeoutError::Timeout) => Ok(false),
            Err(RecvTimeoutError::Disconnected) => {
                // The producer is gone (shutting down): wait as asked instead of spinning.
                std::thread::sleep(timeout);
                Ok(false)
            }
        }
    }

    fn drain(&self, f: &mut dyn FnMut(&T)) -> Result<usize> {
        let mut n = 0;
        if let Some(v) = self.pending.take() {
            f(&v);
            n += 1;
        }
        while let Ok(v) = self.rx.try_recv() {
            f(&v);
            n += 1;
        }
        Ok(n)
    }
}

/// Creates the channels of every topic on first use and hands out their ends.
#[derive(Debug, Default)]
pub struct ChanNet {
    topics: BTreeMap<TopicId, Box<dyn Any>>,
    /// The observer taps the chain ([`TopicId::subscribers_with`]).
    taps: bool,
}

type Channels<T> = Vec<(Role, Sender<T>, Receiver<T>)>;

impl ChanNet {
    /// A net whose chain topics have the observer's taps as subscribers if `taps`.
    pub fn new(taps: bool) -> ChanNet {
        ChanNet {
            topics: BTreeMap::new(),
            taps,
        }
    }

    fn channels<T: Payload>(&mut self, topic: TopicId) -> Result<&Channels<T>> {
        let taps = self.taps;
        let entry = self.topics.entry(topic).or_insert_with(|| {
            let list: Channels<T> = topic
                .subscribers_with(taps)
                .iter()
                .map(|role| {
                    let (tx, rx) = bounded(topic.buffer(*role));
                    (*role, tx, rx)
                })
                .collect();
            Box::new(list)
        });
        entry
            .downcast_ref::<Channels<T>>()
            .ok_or_else(|| anyhow!("topic {} opened with two payload types", topic.name()))
    }
}

impl Net for ChanNet {
    type X = Chan;

    fn rx<T: Payload>(&mut self, topic: TopicId, role: Role) -> Result<ChanRx<T>> {
        let rx = self
            .channels::<T>(topic)?
            .iter()
            .find(|(r, _, _)| *r == role)
            .map(|(_, _, rx)| rx.clone())
            .ok_or_else(|| anyhow!("{} does not subscribe to {}", role.name(), topic.name()))?;
        Ok(ChanRx {
            rx,
            pending: Cell::new(None),
        })
    }

    fn tx<T: Payload>(&mut self, topic: TopicId) -> Result<ChanTx<T>> {
        let subscribers = self
            .channels::<T>(topic)?
            .iter()
            .map(|(_, tx, rx)| (tx.clone(), rx.clone()))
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
