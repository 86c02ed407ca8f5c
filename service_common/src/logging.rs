//! The services' log: `tracing` events as one line each on stderr, which journald collects
//! under systemd. Log state transitions and faults, never cycles.
//!
//! Under journald (stderr is the stream `$JOURNAL_STREAM` names) each line starts with its
//! syslog priority (`<4>` for a warning) and carries no timestamp, since the journal adds its
//! own; elsewhere (`exoctl up`, tests) a line is `<UTC time> <service>: [warning: ]<message>`.
//! No colours ever: the lines end up in files and the journal. The level is `info`, or what
//! `RUST_LOG` names (`error`, `warn`, `info`, `debug`, `trace`, `off`; no per-module filters).
//! iceoryx2's own messages go through the same path.

use std::fmt;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// How a line starts: with a journald priority, or with a timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineStyle {
    /// `<N>` syslog priority prefix, no timestamp (systemd's `SyslogLevelPrefix=`).
    Journald,
    /// UTC timestamp first.
    Plain,
}

/// The line format of the stack's services.
#[derive(Debug, Clone, Copy)]
pub struct ServiceLineFormat {
    service: &'static str,
    style: LineStyle,
}

/// syslog priority of a tracing level (err 3, warning 4, info 6, debug 7).
pub fn syslog_priority(level: Level) -> u8 {
    match level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

impl<S, N> FormatEvent<S, N> for ServiceLineFormat
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let level = *event.metadata().level();
        let mut message = String::new();
        ctx.field_format()
            .format_fields(Writer::new(&mut message), event)?;
        let label = match level {
            Level::ERROR => "error: ",
            Level::WARN => "warning: ",
            Level::DEBUG => "debug: ",
            Level::TRACE => "trace: ",
            Level::INFO => "",
        };
        match self.style {
            LineStyle::Journald => {
                // journald splits at newlines: every line of a multi-line message (a TOML
                // error's excerpt) carries the priority, so none of it reads as info.
                let prefix = format!("<{}>", syslog_priority(level));
                write!(writer, "{prefix}{label}")?;
                for (i, line) in message.lines().enumerate() {
                    if i > 0 {
                        write!(writer, "\n{prefix}")?;
                    }
                    write!(writer, "{line}")?;
                }
            }
            LineStyle::Plain => {
                SystemTime.format_time(&mut writer)?;
                write!(writer, " {}: {label}{message}", self.service)?;
            }
        }
        writeln!(writer)
    }
}

/// The level `RUST_LOG` names; `Err` with the value if it names none.
pub fn level_from(value: Option<&str>) -> Result<Option<Level>, String> {
    let Some(value) = value.map(str::trim).filter(|v| !v.is_empty()) else {
        return Ok(Some(Level::INFO));
    };
    match value.to_ascii_lowercase().as_str() {
        "off" => Ok(None),
        "error" => Ok(Some(Level::ERROR)),
        "warn" | "warning" => Ok(Some(Level::WARN)),
        "info" => Ok(Some(Level::INFO)),
        "debug" => Ok(Some(Level::DEBUG)),
        "trace" => Ok(Some(Level::TRACE)),
        _ => Err(value.to_string()),
    }
}

/// True if stderr is the journal stream systemd connected (`$JOURNAL_STREAM` is
/// `<device>:<inode>` of it).
fn stderr_is_journal() -> bool {
    use std::os::unix::fs::MetadataExt;
    let Some(stream) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Some((dev, ino)) = stream.to_str().and_then(|s| s.split_once(':')) else {
        return false;
    };
    match std::fs::metadata("/proc/self/fd/2") {
        Ok(m) => dev.parse() == Ok(m.dev()) && ino.parse() == Ok(m.ino()),
        Err(_) => false,
    }
}

/// Forwards iceoryx2's log to tracing, or, in a process without a log (exoctl, the tests), its
/// warnings and errors to stderr: one line with what happened. iceoryx2 also passes where a
/// line comes from, often a whole builder or configuration struct's debug form (thousands of
/// characters on one line): that goes to debug level only.
struct Iceoryx2Bridge;

/// The level a line of iceoryx2's is logged at: its warnings and errors as such, except the
/// dead-node clean-up, which the stack asks for itself at every node creation and after every
/// refused port (`cleanup_dead_nodes`) and which follows every killed process (info); its
/// info and below at debug.
fn bridged_level(level: iceoryx2_log::LogLevel, message: &str) -> Level {
    use iceoryx2_log::LogLevel as L;
    match level {
        L::Trace | L::Debug | L::Info => Level::DEBUG,
        L::Warn if message.starts_with("Detected dead node") => Level::INFO,
        L::Warn => Level::WARN,
        L::Error | L::Fatal => Level::ERROR,
    }
}

impl iceoryx2_log::Log for Iceoryx2Bridge {
    fn log(
        &self,
        log_level: iceoryx2_log::LogLevel,
        origin: fmt::Arguments,
        formatted_message: fmt::Arguments,
    ) {
        let message = formatted_message.to_string();
        let message = message.trim_end();
        let level = bridged_level(log_level, message);
        if tracing::dispatcher::has_been_set() {
            match level {
                Level::ERROR => tracing::error!("iceoryx2: {message}"),
                Level::WARN => tracing::warn!("iceoryx2: {message}"),
                Level::INFO => tracing::info!("iceoryx2: {message}"),
                _ => tracing::debug!("iceoryx2: {message}"),
            }
            tracing::debug!("iceoryx2: (from {origin})");
        } else if level == Level::ERROR {
            eprintln!("iceoryx2: error: {message}");
        } else if level == Level::WARN {
            eprintln!("iceoryx2: warning: {message}");
        }
    }
}

static ICEORYX2_BRIDGE: Iceoryx2Bridge = Iceoryx2Bridge;

/// Logs `message` at error level; straight to stderr (with the service name) if no log is
/// installed, so that a reason for exiting is never lost.
pub fn error_line(service: &str, message: &str) {
    if tracing::dispatcher::has_been_set() {
        tracing::error!("{message}");
    } else {
        eprintln!("{service}: error: {message}");
    }
}

/// Routes iceoryx2's log through [`Iceoryx2Bridge`] in this process (once; it must come before
/// iceoryx2 logs anything, or iceoryx2 keeps its own console logger) and keeps only its
/// warnings and errors. Every process that creates a node does this ([`crate::create_node`]).
pub fn bridge_iceoryx2() {
    iceoryx2::prelude::set_logger(&ICEORYX2_BRIDGE);
    // iceoryx2 reports at info level by default; keep its warnings and errors only.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
}

/// Installs the log of service `service` (once per process; later calls do nothing).
pub fn init(service: &'static str) {
    let requested = std::env::var("RUST_LOG").ok();
    let (level, bad) = match level_from(requested.as_deref()) {
        Ok(level) => (level, None),
        Err(value) => (Some(Level::INFO), Some(value)),
    };
    let style = if stderr_is_journal() {
        LineStyle::Journald
    } else {
        LineStyle::Plain
    };
    let max = match level {
        Some(l) => tracing_subscriber::filter::LevelFilter::from_level(l),
        None => tracing_subscriber::filter::LevelFilter::OFF,
    };
    let installed = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_max_level(max)
        .event_format(ServiceLineFormat { service, style })
        .try_init()
        .is_ok();
    if installed {
        bridge_iceoryx2();
    }
    if let Some(value) = bad {
        tracing::warn!(
            "RUST_LOG={value:?} names no level (error, warn, info, debug, trace, off): logging at info"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iceoryx2s_routine_dead_node_clean_up_is_info_and_its_chatter_debug() {
        use iceoryx2_log::LogLevel as L;
        let dead =
            "Detected dead node 3000043ae in service bcdd41. Trying to cleanup stale resources.";
        assert_eq!(bridged_level(L::Warn, dead), Level::INFO);
        assert_eq!(
            bridged_level(L::Warn, "Unable to open the service"),
            Level::WARN
        );
        assert_eq!(bridged_level(L::Error, dead), Level::ERROR);
        assert_eq!(bridged_level(L::Fatal, "x"), Level::ERROR);
        assert_eq!(bridged_level(L::Info, "x"), Level::DEBUG);
    }

    #[test]
    fn rust_log_names_one_level_or_is_refused() {
        assert_eq!(level_from(None), Ok(Some(Level::INFO)));
        assert_eq!(level_from(Some(" ")), Ok(Some(Level::INFO)));
        assert_eq!(level_from(Some("WARN")), Ok(Some(Level::WARN)));
        assert_eq!(level_from(Some("debug")), Ok(Some(Level::DEBUG)));
        assert_eq!(level_from(Some("off")), Ok(None));
        assert_eq!(level_from(Some("io=debug")), Err("io=debug".to_string()));
    }

    #[test]
    fn journald_priorities_follow_syslog() {
        assert_eq!(syslog_priority(Level::ERROR), 3);
        assert_eq!(syslog_priority(Level::WARN), 4);
        assert_eq!(syslog_priority(Level::INFO), 6);
        assert_eq!(syslog_priority(Level::TRACE), 7);
    }

    #[test]
    fn a_line_is_service_level_and_message() {
        use std::sync::{Arc, Mutex};
        #[derive(Clone, Default)]
        struct Buffer(Arc<Mutex<Vec<u8>>>);
        impl std::io::Write for Buffer {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0
                    .lock()
                    .map_err(|_| std::io::ErrorKind::Other)?
                    .extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        for (style, expected) in [
            (
                LineStyle::Journald,
                "<4>warning: relay opened joint=2\n<3>error: bad file\n<3>  | line 3\n",
            ),
            (
                LineStyle::Plain,
                " supervisor: error: bad file\n  | line 3\n",
            ),
        ] {
            let buffer = Buffer::default();
            let sink = buffer.clone();
            let subscriber = tracing_subscriber::fmt()
                .with_writer(move || sink.clone())
                .event_format(ServiceLineFormat {
                    service: "supervisor",
                    style,
                })
                .finish();
            tracing::subscriber::with_default(subscriber, || {
                tracing::warn!(joint = 2, "relay opened");
                tracing::error!("bad file\n  | line 3");
            });
            let text = String::from_utf8(buffer.0.lock().expect("buffer").clone()).expect("utf8");
            assert!(text.ends_with(expected), "{text:?}");
            match style {
                LineStyle::Plain => {
                    assert!(text.starts_with("20"), "a UTC timestamp first: {text:?}");
                    assert!(text.contains(" supervisor: warning: relay opened joint=2\n"));
                }
                LineStyle::Journald => assert!(text.starts_with("<4>warning: relay")),
            }
        }
    }
}
