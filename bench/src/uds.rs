//! Variant (c)'s transport: Unix datagram sockets between processes, one socket per (topic,
//! subscriber) bound at `<dir>/<topic>.<subscriber>.sock`, every sample postcard-encoded. The
//! usual hand-rolled design: blocking `recv` with `SO_RCVTIMEO` to wait, non-blocking `recv`
//! to drain, non-blocking `send` that drops when the receiver's queue is full.

use std::cell::{Cell, RefCell};
use std::io::ErrorKind;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};

use crate::ports::{Net, Payload, Role, RxPort, TopicId, Transport, TxPort};
use crate::wire::MAX_ENCODED;

/// The Unix-socket transport.
#[derive(Debug)]
pub struct Uds;

impl Transport for Uds {
    type Tx<T: Payload> = UdsTx<T>;
    type Rx<T: Payload> = UdsRx<T>;
}

/// The socket path of `topic` for `subscriber` under `dir`.
pub fn socket_path(dir: &Path, topic: TopicId, subscriber: Role) -> PathBuf {
    dir.join(format!("{}.{}.sock", topic.name(), subscriber.name()))
}

/// Subscriber: a bound datagram socket. Its blocking mode and receive timeout are changed only
/// when they differ from what is set (each change is a system call).
pub struct UdsRx<T> {
    socket: UnixDatagram,
    pending: Cell<Option<T>>,
    nonblocking: Cell<bool>,
    timeout: Cell<Option<Duration>>,
    buf: RefCell<[u8; MAX_ENCODED]>,
}

impl<T: Payload> UdsRx<T> {
    /// Binds the subscriber's socket (replacing a stale file of an earlier run).
    pub fn bind(path: &Path) -> Result<UdsRx<T>> {
        let _ = std::fs::remove_file(path);
        let socket =
            UnixDatagram::bind(path).with_context(|| format!("binding {}", path.display()))?;
        Ok(UdsRx {
            socket,
            pending: Cell::new(None),
            nonblocking: Cell::new(false),
            timeout: Cell::new(None),
            buf: RefCell::new([0; MAX_ENCODED]),
        })
    }

    fn set_nonblocking(&self, on: bool) -> Result<()> {
        if self.nonblocking.get() != on {
            self.socket.set_nonblocking(on)?;
            self.nonblocking.set(on);
        }
        Ok(())
    }

    /// One `recv`; None if nothing came (timeout, would block, signal).
    fn recv_one(&self) -> Result<Option<T>> {
        let mut buf = self.buf.borrow_mut();
        match self.socket.recv(&mut buf[..]) {
            Ok(n) => Ok(Some(T::decode(&buf[..n])?)),
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e.into()),
        }
    }
}

impl<T: Payload> RxPort<T> for UdsRx<T> {
    fn wait(&self, timeout: Duration) -> Result<bool> {
        if let Some(v) = self.pending.take() {
            self.pending.set(Some(v));
            return Ok(true);
        }
        if timeout.is_zero() {
            return Ok(false);
        }
        self.set_nonblocking(false)?;
        if self.timeout.get() != Some(timeout) {
            self.socket.set_read_timeout(Some(timeout))?;
            self.timeout.set(Some(timeout));
        }
        let sample = self.recv_one()?;
        let arrived = sample.is_some();
        self.pending.set(sample);
        Ok(arrived)
    }

    fn drain(&self, f: &mut dyn FnMut(&T)) -> Result<usize> {
        let mut n = 0;
        if let Some(v) = self.pending.take() {
            f(&v);
            n += 1;
        }
        self.set_nonblocking(true)?;
        while let Some(v) = self.recv_one()? {
            f(&v);
            n += 1;
        }
        Ok(n)
    }
}

/// Publisher: one non-blocking socket per subscriber, connected on first use (a subscriber
/// that is not there yet, or is gone, just misses the sample).
pub struct UdsTx<T> {
    peers: Vec<(PathBuf, RefCell<Option<UnixDatagram>>)>,
    buf: RefCell<[u8; MAX_ENCODED]>,
    dropped: Cell<u64>,
    _payload: std::marker::PhantomData<fn(T)>,
}

impl<T> UdsTx<T> {
    /// Samples that could not be delivered (queue full, subscriber absent).
    pub fn dropped(&self) -> u64 {
        self.dropped.get()
    }
}

fn connect(path: &Path) -> Option<UnixDatagram> {
    let socket = UnixDatagram::unbound().ok()?;
    socket.connect(path).ok()?;
    socket.set_nonblocking(true).ok()?;
    Some(socket)
}

impl<T: Payload> TxPort<T> for UdsTx<T> {
    fn send(&self, value: &T) -> Result<()> {
        let mut buf = self.buf.borrow_mut();
        let n = value.encode(&mut buf[..])?;
        for (path, slot) in &self.peers {
            let mut slot = slot.borrow_mut();
            if slot.is_none() {
                *slot = connect(path);
            }
            let delivered = slot.as_ref().is_some_and(|s| s.send(&buf[..n]).is_ok());
            if !delivered {
                self.dropped.set(self.dropped.get() + 1);
            }
        }
        Ok(())
    }
}

/// Binds and connects the sockets of one process under one folder.
#[derive(Debug)]
pub struct UdsNet {
    dir: PathBuf,
    /// The observer taps the chain ([`TopicId::subscribers_with`]).
    taps: bool,
}

impl UdsNet {
    /// The sockets under `dir`; the chain topics have the observer's taps as peers if `taps`.
    pub fn new(dir: &Path, taps: bool) -> Result<UdsNet> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(UdsNet {
            dir: dir.to_path_buf(),
            taps,
        })
    }
}

impl Net for UdsNet {
    type X = Uds;

    fn open_rx<T: Payload>(&mut self, topic: TopicId, role: Role) -> Result<UdsRx<T>> {
        UdsRx::bind(&socket_path(&self.dir, topic, role))
    }

    fn open_tx<T: Payload>(&mut self, topic: TopicId) -> Result<UdsTx<T>> {
        Ok(UdsTx {
            peers: topic
                .subscribers_with(self.taps)
                .iter()
                .map(|role| (socket_path(&self.dir, topic, *role), RefCell::new(None)))
                .collect(),
            buf: RefCell::new([0; MAX_ENCODED]),
            dropped: Cell::new(0),
            _payload: std::marker::PhantomData,
        })
    }
}

impl<T> std::fmt::Debug for UdsRx<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UdsRx").finish_non_exhaustive()
    }
}

impl<T> std::fmt::Debug for UdsTx<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UdsTx").finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Command;

    #[test]
    fn a_sample_sent_to_both_subscribers_arrives_once_at_each() {
        let dir = std::env::temp_dir().join(format!("exobench-uds-{}", std::process::id()));
        let mut net = UdsNet::new(&dir, false).expect("dir");
        let io: UdsRx<Command> = net.rx(TopicId::Command, Role::Io).expect("io");
        let sup: UdsRx<Command> = net.rx(TopicId::Command, Role::Supervisor).expect("sup");
        let tx: UdsTx<Command> = net.tx(TopicId::Command, Role::Controller).expect("tx");
        let mut c = Command::zeroed();
        c.header.t_ns = 42;
        tx.send(&c).expect("sent");
        for rx in [&io, &sup] {
            assert!(rx.wait(Duration::from_secs(5)).expect("wait"));
            let mut got = Vec::new();
            rx.drain(&mut |s: &ipc_types::Command| got.push(s.header.t_ns))
                .expect("drain");
            assert_eq!(got, vec![42]);
            assert!(!rx.wait(Duration::from_millis(1)).expect("wait"));
        }
        assert_eq!(tx.dropped(), 0);
        let _ = std::fs::remove_dir_all(dir);
    }
}
