//! systemd's service notification protocol (`sd_notify`): readiness, status text, stopping and
//! watchdog keep-alives as datagrams to the socket named by `$NOTIFY_SOCKET`, with std's
//! `UnixDatagram` (no extra crate, no unsafe). Where the variable is unset — tests, `exoctl up`
//! — every call is a no-op.

use std::ffi::OsStr;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// `$NOTIFY_SOCKET` is set but cannot be used.
#[derive(Debug)]
pub enum NotifySocketOpenError {
    /// Neither a path (`/...`) nor an abstract name (`@...`).
    UnsupportedAddress(String),
    /// The address is too long for a Unix socket, or the socket could not be created.
    Socket(String, std::io::Error),
}

impl std::fmt::Display for NotifySocketOpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UnsupportedAddress(a) => write!(
                f,
                "NOTIFY_SOCKET={a:?} is neither a path nor an abstract socket name (@...)"
            ),
            Self::Socket(a, e) => write!(f, "NOTIFY_SOCKET={a:?}: {e}"),
        }
    }
}

impl std::error::Error for NotifySocketOpenError {}

/// The address of `$NOTIFY_SOCKET`: a file system path, or an abstract name written with a
/// leading `@` (Linux).
pub fn parse_notify_address(value: &OsStr) -> Result<SocketAddr, NotifySocketOpenError> {
    let bytes = value.as_bytes();
    let text = || value.to_string_lossy().into_owned();
    match bytes.first() {
        Some(b'/') => {
            SocketAddr::from_pathname(value).map_err(|e| NotifySocketOpenError::Socket(text(), e))
        }
        Some(b'@') => SocketAddr::from_abstract_name(&bytes[1..])
            .map_err(|e| NotifySocketOpenError::Socket(text(), e)),
        _ => Err(NotifySocketOpenError::UnsupportedAddress(text())),
    }
}

/// The channel to the service manager. Messages are small; a failed send is reported to the
/// caller, who logs it once: notification never stops a service.
#[derive(Debug)]
pub struct SystemdNotifier {
    socket: Option<(UnixDatagram, SocketAddr)>,
}

impl SystemdNotifier {
    /// A notifier that sends nothing (no service manager).
    pub fn disabled() -> Self {
        Self { socket: None }
    }

    /// Opens the socket `$NOTIFY_SOCKET` names; disabled where it is unset or empty.
    pub fn from_env() -> Result<Self, NotifySocketOpenError> {
        match std::env::var_os("NOTIFY_SOCKET") {
            Some(value) if !value.is_empty() => Self::to_address(&value),
            _ => Ok(Self::disabled()),
        }
    }

    /// A notifier that sends to `address` (the syntax of `$NOTIFY_SOCKET`).
    pub fn to_address(address: &OsStr) -> Result<Self, NotifySocketOpenError> {
        let addr = parse_notify_address(address)?;
        let socket = UnixDatagram::unbound().map_err(|e| {
            NotifySocketOpenError::Socket(address.to_string_lossy().into_owned(), e)
        })?;
        Ok(Self {
            socket: Some((socket, addr)),
        })
    }

    /// True if a service manager listens.
    pub fn is_enabled(&self) -> bool {
        self.socket.is_some()
    }

    /// Sends one notification (newline-separated `KEY=value` assignments).
    pub fn notify(&self, message: &str) -> std::io::Result<()> {
        match &self.socket {
            Some((socket, addr)) => socket.send_to_addr(message.as_bytes(), addr).map(|_| ()),
            None => Ok(()),
        }
    }

    /// `READY=1` with a status line: the service's ports are open.
    pub fn ready(&self, status: &str) -> std::io::Result<()> {
        self.notify(&format!("READY=1\nSTATUS={}", one_line(status)))
    }

    /// `STATUS=`: a line `systemctl status` shows.
    pub fn status(&self, status: &str) -> std::io::Result<()> {
        self.notify(&format!("STATUS={}", one_line(status)))
    }

    /// `STOPPING=1`: the service is shutting down on purpose.
    pub fn stopping(&self) -> std::io::Result<()> {
        self.notify("STOPPING=1")
    }

    /// `WATCHDOG=1`: the keep-alive of `WatchdogSec=`.
    pub fn watchdog(&self) -> std::io::Result<()> {
        self.notify("WATCHDOG=1")
    }
}

/// A status text is one line of the protocol.
fn one_line(text: &str) -> String {
    text.replace('\n', " ")
}

/// The keep-alive interval the service manager asks for: `$WATCHDOG_USEC`, if
/// `$WATCHDOG_PID` is unset or names this process. `None` if there is no watchdog.
pub fn watchdog_timeout(usec: Option<&str>, pid: Option<&str>, my_pid: u32) -> Option<Duration> {
    if let Some(pid) = pid
        && pid.trim().parse::<u32>().ok() != Some(my_pid)
    {
        return None;
    }
    let usec: u64 = usec?.trim().parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec))
}

/// When to send the next keep-alive: at most once per quarter of the watchdog timeout, counted
/// on CLOCK_MONOTONIC, so a 1 kHz loop costs one comparison per cycle and one datagram per
/// quarter timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogPacer {
    interval_ns: u64,
    last_ns: Option<u64>,
}

impl WatchdogPacer {
    /// Keep-alives for a watchdog of `timeout`.
    pub fn new(timeout: Duration) -> Self {
        Self {
            interval_ns: (timeout.as_nanos() / 4).max(1) as u64,
            last_ns: None,
        }
    }

    /// The spacing of keep-alives.
    pub fn interval(&self) -> Duration {
        Duration::from_nanos(self.interval_ns)
    }

    /// True if a keep-alive is due at `now_ns`; it then counts as sent.
    pub fn due(&mut self, now_ns: u64) -> bool {
        let due = self
            .last_ns
            .is_none_or(|last| now_ns.saturating_sub(last) >= self.interval_ns);
        if due {
            self.last_ns = Some(now_ns);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::net::UnixDatagram;

    #[test]
    fn paths_and_abstract_names_are_addresses_and_nothing_else_is() {
        let path = parse_notify_address(OsStr::new("/run/systemd/notify")).expect("path");
        assert_eq!(
            path.as_pathname(),
            Some(std::path::Path::new("/run/systemd/notify"))
        );
        let abs = parse_notify_address(OsStr::new("@exo/notify")).expect("abstract");
        assert_eq!(abs.as_abstract_name(), Some(&b"exo/notify"[..]));
        assert!(matches!(
            parse_notify_address(OsStr::new("vsock:2:1234")),
            Err(NotifySocketOpenError::UnsupportedAddress(_))
        ));
        assert!(parse_notify_address(OsStr::new("")).is_err());
    }

    #[test]
    fn messages_arrive_on_an_abstract_socket() {
        let name = format!("exo-notify-test-{}", std::process::id());
        let receiver = UnixDatagram::bind_addr(
            &SocketAddr::from_abstract_name(name.as_bytes()).expect("address"),
        )
        .expect("bind");
        let notifier = SystemdNotifier::to_address(OsStr::new(&format!("@{name}"))).expect("open");
        assert!(notifier.is_enabled());
        notifier.ready("running\nnow").expect("send");
        notifier.watchdog().expect("send");
        let mut buf = [0u8; 256];
        let n = receiver.recv(&mut buf).expect("receive");
        assert_eq!(&buf[..n], b"READY=1\nSTATUS=running now");
        let n = receiver.recv(&mut buf).expect("receive");
        assert_eq!(&buf[..n], b"WATCHDOG=1");
    }

    #[test]
    fn a_disabled_notifier_sends_nothing_and_never_fails() {
        let notifier = SystemdNotifier::disabled();
        assert!(!notifier.is_enabled());
        assert!(notifier.ready("x").is_ok());
        assert!(notifier.watchdog().is_ok());
    }

    #[test]
    fn the_watchdog_belongs_to_the_pid_it_names() {
        let two_s = Some(Duration::from_secs(2));
        assert_eq!(watchdog_timeout(Some("2000000"), None, 7), two_s);
        assert_eq!(watchdog_timeout(Some("2000000"), Some("7"), 7), two_s);
        assert_eq!(watchdog_timeout(Some("2000000"), Some("8"), 7), None);
        assert_eq!(watchdog_timeout(Some("0"), None, 7), None);
        assert_eq!(watchdog_timeout(Some("soon"), None, 7), None);
        assert_eq!(watchdog_timeout(None, None, 7), None);
    }

    #[test]
    fn keep_alives_are_spaced_a_quarter_timeout_apart() {
        let mut pacer = WatchdogPacer::new(Duration::from_secs(2));
        assert_eq!(pacer.interval(), Duration::from_millis(500));
        assert!(pacer.due(1_000), "the first is due at once");
        // A 1 kHz loop: no keep-alive for the next 499 cycles.
        let sent = (1..500u64)
            .filter(|ms| pacer.due(1_000 + ms * 1_000_000))
            .count();
        assert_eq!(sent, 0);
        assert!(pacer.due(1_000 + 500 * 1_000_000));
        assert!(!pacer.due(1_000 + 501 * 1_000_000));
    }
}
