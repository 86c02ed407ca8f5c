//! The two futex operations the event needs, on a 32-bit word that may live in shared memory.
//!
//! Shared (not `FUTEX_PRIVATE_FLAG`) futexes: the kernel keys them by the page's backing
//! object and offset, so processes that map the same segment at different addresses wait on
//! and wake the same word.

use std::sync::atomic::AtomicU32;
use std::time::Duration;

/// How a [`wait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// Woken by [`wake`], or the word no longer held the expected value (the caller looks).
    Woken,
    /// The timeout passed.
    TimedOut,
    /// A signal handler ran.
    Interrupted,
}

/// Sleeps while `word` holds `expected`, at most `timeout` (`None`: without limit). The kernel
/// measures the timeout on CLOCK_MONOTONIC with a high-resolution timer (not in scheduler
/// ticks), so a sub-millisecond deadline is kept to the timer's slack.
pub fn wait(
    word: &AtomicU32,
    expected: u32,
    timeout: Option<Duration>,
) -> Result<WaitOutcome, i32> {
    let timespec = timeout.map(|t| libc::timespec {
        tv_sec: libc::time_t::try_from(t.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: t.subsec_nanos() as libc::c_long,
    });
    let timespec_ptr = timespec
        .as_ref()
        .map_or(std::ptr::null(), |t| t as *const libc::timespec);
    // SAFETY: FUTEX_WAIT reads the u32 at `word.as_ptr()`, which is valid and aligned for the
    // lifetime of the borrow (an AtomicU32 has the layout of a u32), and the timespec, which
    // is either null (no timeout) or points to `timespec` above, alive across the call. The
    // kernel writes to neither. The remaining arguments are ignored by FUTEX_WAIT.
    #[allow(unsafe_code)]
    let rc = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            timespec_ptr,
            std::ptr::null::<u32>(),
            0u32,
        )
    };
    if rc == 0 {
        return Ok(WaitOutcome::Woken);
    }
    match std::io::Error::last_os_error().raw_os_error().unwrap_or(0) {
        libc::EAGAIN => Ok(WaitOutcome::Woken),
        libc::ETIMEDOUT => Ok(WaitOutcome::TimedOut),
        libc::EINTR => Ok(WaitOutcome::Interrupted),
        errno => Err(errno),
    }
}

/// Wakes one sleeper waiting on `word`, if there is one.
pub fn wake_one(word: &AtomicU32) -> Result<(), i32> {
    // SAFETY: FUTEX_WAKE only uses the address of `word` as a key (valid and aligned for the
    // borrow); it reads and writes no memory. The remaining arguments are ignored.
    #[allow(unsafe_code)]
    let rc = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            1i32,
            std::ptr::null::<libc::timespec>(),
            std::ptr::null::<u32>(),
            0u32,
        )
    };
    if rc < 0 {
        return Err(std::io::Error::last_os_error().raw_os_error().unwrap_or(0));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::Ordering;

    #[test]
    fn a_wait_on_a_changed_word_returns_at_once() {
        let word = AtomicU32::new(1);
        assert_eq!(wait(&word, 0, None), Ok(WaitOutcome::Woken));
    }

    #[test]
    fn a_zero_timeout_polls_instead_of_blocking() {
        let word = AtomicU32::new(0);
        assert_eq!(
            wait(&word, 0, Some(Duration::ZERO)),
            Ok(WaitOutcome::TimedOut)
        );
    }

    #[test]
    fn a_sub_millisecond_timeout_expires() {
        let word = AtomicU32::new(0);
        let started = std::time::Instant::now();
        assert_eq!(
            wait(&word, 0, Some(Duration::from_micros(200))),
            Ok(WaitOutcome::TimedOut)
        );
        // Never before the timeout (a bound, not a performance figure).
        assert!(started.elapsed() >= Duration::from_micros(200));
    }

    #[test]
    fn wake_ends_a_wait_of_another_thread() {
        let word = Arc::new(AtomicU32::new(0));
        let sleeper = {
            let word = Arc::clone(&word);
            std::thread::spawn(move || {
                loop {
                    if word.load(Ordering::SeqCst) == 1 {
                        return true;
                    }
                    match wait(&word, 0, Some(Duration::from_secs(10))) {
                        Ok(WaitOutcome::TimedOut) | Err(_) => return false,
                        Ok(_) => {}
                    }
                }
            })
        };
        std::thread::sleep(Duration::from_millis(20));
        word.store(1, Ordering::SeqCst);
        assert_eq!(wake_one(&word), Ok(()));
        assert!(sleeper.join().unwrap_or(false), "the sleeper timed out");
    }
}
