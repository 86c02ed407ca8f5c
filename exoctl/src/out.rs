//! Standard output that a closed pipe ends quietly: `exoctl status | head -1` must not panic.
//!
//! `println!` panics when the write fails, and Rust ignores SIGPIPE, so a reader that goes away
//! (`head`, a closed terminal) made exoctl panic with a backtrace. Restoring SIGPIPE's default
//! would need `unsafe` (forbidden outside `ipc_service`) and would kill exoctl on the spot —
//! with `up` and `demo`, before it stops the services it started. Instead every line goes
//! through [`line`]: once stdout is closed, the rest of the output is dropped and the command
//! runs to its end as it would have, stopping its children and returning its own exit code (0
//! for a report nobody read to the end, as `git log | head` does). Another write error (a full
//! disk behind a redirection) is said once on stderr and makes a successful command exit 1
//! ([`exit_code`]).

use std::fmt;
use std::io::{self, Write};
use std::sync::atomic::{AtomicU8, Ordering};

/// What became of standard output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stdout {
    /// Every line so far was written.
    Open,
    /// The reader went away (`EPIPE`): later lines are dropped, quietly.
    Closed,
    /// A write failed otherwise (said on stderr): later lines are dropped.
    Failed,
}

static STATE: AtomicU8 = AtomicU8::new(0);

fn state() -> Stdout {
    match STATE.load(Ordering::Relaxed) {
        0 => Stdout::Open,
        1 => Stdout::Closed,
        _ => Stdout::Failed,
    }
}

/// Writes one line (`args` and a newline) to standard output, unless it was closed or failed.
pub fn line(args: fmt::Arguments<'_>) {
    if state() != Stdout::Open {
        return;
    }
    let after = write_line(&mut io::stdout().lock(), args);
    if after != Stdout::Open {
        STATE.store(
            if after == Stdout::Closed { 1 } else { 2 },
            Ordering::Relaxed,
        );
    }
}

/// Writes `args` and a newline to `w` and flushes it; what became of `w`. A failure other than
/// a closed pipe is said on stderr.
pub fn write_line(w: &mut impl Write, args: fmt::Arguments<'_>) -> Stdout {
    let result = w
        .write_fmt(args)
        .and_then(|()| w.write_all(b"\n"))
        .and_then(|()| w.flush());
    match result {
        Ok(()) => Stdout::Open,
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Stdout::Closed,
        Err(e) => {
            eprintln!("exoctl: writing to standard output failed: {e}");
            Stdout::Failed
        }
    }
}

/// The exit code of a command that returned `code`: a successful one whose output could not be
/// written (other than to a reader that left) did not do its job.
pub fn exit_code(code: i32) -> i32 {
    if code == 0 && state() == Stdout::Failed {
        1
    } else {
        code
    }
}

/// `println!` through [`line`]: quiet on a closed stdout.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::out::line(format_args!($($arg)*))
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer whose reader went away after `room` bytes.
    struct Pipe {
        written: Vec<u8>,
        room: usize,
        error: io::ErrorKind,
    }

    impl Write for Pipe {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if self.written.len() + buf.len() > self.room {
                return Err(io::Error::from(self.error));
            }
            self.written.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_closed_pipe_ends_the_output_quietly() {
        let mut pipe = Pipe {
            written: Vec::new(),
            room: 8,
            error: io::ErrorKind::BrokenPipe,
        };
        assert_eq!(write_line(&mut pipe, format_args!("first")), Stdout::Open);
        assert_eq!(
            write_line(&mut pipe, format_args!("second")),
            Stdout::Closed
        );
        assert_eq!(pipe.written, b"first\n");
    }

    #[test]
    fn any_other_write_error_is_a_failure() {
        let mut full = Pipe {
            written: Vec::new(),
            room: 0,
            error: io::ErrorKind::StorageFull,
        };
        assert_eq!(write_line(&mut full, format_args!("x")), Stdout::Failed);
    }
}
