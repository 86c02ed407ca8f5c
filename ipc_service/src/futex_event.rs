//! The wake-up of an iceoryx2 event as one futex word in the listener's shared memory.
//!
//! iceoryx2-cal keeps an event's state (which event ids fired, whether a notification is
//! pending) in a shared-memory segment per listener and leaves the actual sleeping and waking
//! to a *trigger*. Its recommended trigger is a Unix datagram socket (every wait toggles the
//! socket's blocking mode and sets `SO_RCVTIMEO`, which the kernel keeps in scheduler ticks:
//! 4 ms on a 250 Hz kernel); its semaphore trigger waits with a timeout by polling. This one
//! is a futex word next to the state:
//!
//! - notify: set the word to 1; if it was 0 and the listener sleeps, one `FUTEX_WAKE`;
//! - wait: if the word is 1, take it (set 0) and return; otherwise `FUTEX_WAIT` on 0 with the
//!   remaining timeout (a high-resolution timer on CLOCK_MONOTONIC).
//!
//! The `sleeping` flag spares the wake call when the listener is not asleep: the notifier
//! stores the word and then reads the flag, the listener stores the flag and then reads the
//! word (both sequentially consistent), so at least one of them sees the other's store; and
//! `FUTEX_WAIT` itself re-checks the word atomically with going to sleep.

use std::fmt::Debug;
use std::mem::MaybeUninit;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_bb_system_types::path::Path;
use iceoryx2_cal::dynamic_storage::DynamicStorage;
use iceoryx2_cal::event::common::EventImpl;
use iceoryx2_cal::event::event_state::EventState;
use iceoryx2_cal::event::trigger::{Configuration, HandlerInterface, State, WaiterInterface};
use iceoryx2_cal::event::{
    ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError,
};
use iceoryx2_cal::named_concept::{NamedConceptPathHintRemoveError, NamedConceptRemoveError};

use crate::futex::{self, WaitOutcome};

/// The word's value once a notification is pending.
const NOTIFIED: u32 = 1;
/// The word's value while nothing is pending.
const IDLE: u32 = 0;

/// The trigger's part of the listener's shared memory.
#[derive(Debug)]
#[repr(C)]
pub struct FutexMgmt {
    /// [`NOTIFIED`] or [`IDLE`]; the futex word.
    word: AtomicU32,
    /// 1 while the listener is in (or about to enter) `FUTEX_WAIT`.
    sleeping: AtomicU32,
}

// SAFETY: two plain 32-bit atomics in a `repr(C)` struct: no pointers, references or handles
// to anything outside the struct, the same layout in every process built from this source.
#[allow(unsafe_code)]
unsafe impl ZeroCopySend for FutexMgmt {}

impl FutexMgmt {
    fn new() -> Self {
        Self {
            word: AtomicU32::new(IDLE),
            sleeping: AtomicU32::new(0),
        }
    }

    fn notify(&self) -> Result<(), i32> {
        if self.word.swap(NOTIFIED, Ordering::SeqCst) == IDLE
            && self.sleeping.load(Ordering::SeqCst) != 0
        {
            futex::wake_one(&self.word)?;
        }
        Ok(())
    }

    /// Takes a pending notification; true if there was one.
    fn take(&self) -> bool {
        self.word.swap(IDLE, Ordering::SeqCst) == NOTIFIED
    }

    /// Waits until a notification is pending (and takes it) or `deadline` passes (`None`:
    /// without limit). A signal ends the wait with `InterruptSignal`, like iceoryx2's others.
    fn wait_until(&self, deadline: Option<Instant>) -> Result<(), ListenerWaitError> {
        loop {
            if self.take() {
                return Ok(());
            }
            let remaining = match deadline {
                None => None,
                Some(deadline) => {
                    let now = Instant::now();
                    if now >= deadline {
                        return Ok(());
                    }
                    Some(deadline - now)
                }
            };
            self.sleeping.store(1, Ordering::SeqCst);
            let outcome = if self.word.load(Ordering::SeqCst) == IDLE {
                futex::wait(&self.word, IDLE, remaining)
            } else {
                Ok(WaitOutcome::Woken)
            };
            self.sleeping.store(0, Ordering::SeqCst);
            match outcome {
                Ok(WaitOutcome::Woken) => {}
                Ok(WaitOutcome::TimedOut) => {
                    self.take();
                    return Ok(());
                }
                Ok(WaitOutcome::Interrupted) => return Err(ListenerWaitError::InterruptSignal),
                Err(_) => return Err(ListenerWaitError::InternalFailure),
            }
        }
    }
}

/// A pointer to a [`FutexMgmt`] in a listener's shared-memory segment, as each side of the
/// trigger holds it. The segment stays mapped for as long as the pointer lives: the iceoryx2-cal
/// `Handle` (notifier) or `Waiter` (listener) that owns the side drops its storage after it.
#[derive(Debug)]
struct MgmtRef(NonNull<FutexMgmt>);

// SAFETY: the pointee is two atomics, made to be shared between threads and processes; the
// pointer itself is never written after construction.
#[allow(unsafe_code)]
unsafe impl Send for MgmtRef {}
// SAFETY: as for `Send`: `&MgmtRef` only ever reaches the atomics.
#[allow(unsafe_code)]
unsafe impl Sync for MgmtRef {}

impl MgmtRef {
    fn new(mgmt: &FutexMgmt) -> Self {
        Self(NonNull::from(mgmt))
    }

    fn get(&self) -> &FutexMgmt {
        // SAFETY: made from a reference to an initialised `FutexMgmt` (the listener writes it
        // in `create`; a notifier opens the segment only after the listener's initialiser
        // finished), in a segment that stays mapped while this value lives (see the type).
        #[allow(unsafe_code)]
        unsafe {
            self.0.as_ref()
        }
    }
}

/// The notifier's side: a pointer to the listener's [`FutexMgmt`].
#[derive(Debug)]
pub struct FutexNotifier {
    mgmt: MgmtRef,
}

impl Abandonable for FutexNotifier {
    #[allow(unsafe_code)]
    unsafe fn abandon_in_place(_this: NonNull<Self>) {
        // Owns nothing besides the pointer: nothing to leak on purpose.
    }
}

impl<E: EventState, Storage: DynamicStorage<State<E, FutexMgmt>>>
    HandlerInterface<E, FutexMgmt, Storage> for FutexNotifier
{
    fn open(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &FutexMgmt,
    ) -> Result<Self, NotifierOpenError> {
        Ok(Self {
            mgmt: MgmtRef::new(mgmt),
        })
    }

    fn notify(&self) -> Result<(), NotifierNotifyError> {
        self.mgmt
            .get()
            .notify()
            .map_err(|_| NotifierNotifyError::InternalFailure)
    }
}

/// The listener's side: a pointer to its own [`FutexMgmt`].
#[derive(Debug)]
pub struct FutexWaiter {
    mgmt: MgmtRef,
}

impl Abandonable for FutexWaiter {
    #[allow(unsafe_code)]
    unsafe fn abandon_in_place(_this: NonNull<Self>) {
        // Owns nothing besides the pointer (no drop glue): nothing to leak on purpose.
    }
}

impl<E: EventState, Storage: DynamicStorage<State<E, FutexMgmt>>>
    WaiterInterface<E, FutexMgmt, Storage> for FutexWaiter
{
    const IS_FILE_DESCRIPTOR_BASED: bool = false;

    #[allow(unsafe_code)]
    unsafe fn remove(
        _name: &FileName,
        _config: &Configuration,
    ) -> Result<bool, NamedConceptRemoveError> {
        // The futex lives in the management segment, which iceoryx2-cal removes itself.
        Ok(true)
    }

    fn remove_path_hint(_value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        Ok(())
    }

    fn create(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &mut MaybeUninit<FutexMgmt>,
    ) -> Result<Self, ListenerCreateError> {
        let mgmt = mgmt.write(FutexMgmt::new());
        Ok(Self {
            mgmt: MgmtRef::new(mgmt),
        })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt.get().take();
        Ok(())
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        // A timeout too long for an Instant waits without one.
        self.mgmt
            .get()
            .wait_until(Instant::now().checked_add(timeout))
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt.get().wait_until(None)
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        self.mgmt.get().take();
        Ok(())
    }
}

/// The futex trigger around iceoryx2-cal's shared-memory event state (a counting bit set, as
/// in iceoryx2's recommended ipc event).
pub type FutexEvent<E, Storage> = EventImpl<E, FutexMgmt, Storage, FutexNotifier, FutexWaiter>;

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn a_notification_before_the_wait_is_not_lost() {
        let mgmt = FutexMgmt::new();
        assert_eq!(mgmt.notify(), Ok(()));
        let started = Instant::now();
        assert_eq!(
            mgmt.wait_until(Some(started + Duration::from_secs(10))),
            Ok(())
        );
        assert!(started.elapsed() < Duration::from_secs(10));
        assert!(!mgmt.take(), "the wait took the notification");
    }

    #[test]
    fn a_wait_without_notification_ends_at_its_deadline() {
        let mgmt = FutexMgmt::new();
        let deadline = Instant::now() + Duration::from_micros(300);
        assert_eq!(mgmt.wait_until(Some(deadline)), Ok(()));
        assert!(Instant::now() >= deadline);
    }

    #[test]
    fn a_deadline_in_the_past_polls() {
        let mgmt = FutexMgmt::new();
        assert_eq!(mgmt.wait_until(Some(Instant::now())), Ok(()));
        assert_eq!(mgmt.notify(), Ok(()));
        assert_eq!(mgmt.wait_until(Some(Instant::now())), Ok(()));
        assert!(!mgmt.take(), "a poll takes a pending notification");
    }

    #[test]
    fn notifications_from_another_thread_wake_every_wait() {
        // Ping-pong through two words: each side notifies only after it was woken, so the
        // test hangs (and fails at its deadline) if a single wake-up is lost.
        let ping = Arc::new(FutexMgmt::new());
        let pong = Arc::new(FutexMgmt::new());
        const ROUNDS: usize = 2000;
        let echo = {
            let (ping, pong) = (Arc::clone(&ping), Arc::clone(&pong));
            std::thread::spawn(move || {
                for _ in 0..ROUNDS {
                    let deadline = Instant::now() + Duration::from_secs(10);
                    if ping.wait_until(Some(deadline)).is_err() || Instant::now() >= deadline {
                        return false;
                    }
                    if pong.notify().is_err() {
                        return false;
                    }
                }
                true
            })
        };
        for round in 0..ROUNDS {
            assert_eq!(ping.notify(), Ok(()));
            let deadline = Instant::now() + Duration::from_secs(10);
            assert_eq!(pong.wait_until(Some(deadline)), Ok(()));
            assert!(Instant::now() < deadline, "wake-up {round} was lost");
        }
        assert!(echo.join().unwrap_or(false));
    }
}
