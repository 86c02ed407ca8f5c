//! In-memory ports on simulated time, for unit tests of the cycles: samples are scripted to
//! arrive at given instants, a wait moves the simulated clock to the next arrival (or by its
//! whole timeout if none comes in time), and everything sent is kept with the instant it was
//! sent. Nothing sleeps: a test of a 1 kHz loop over seconds of simulated time runs in
//! microseconds and gives the same answer every time.

use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

use anyhow::Result;

use crate::{Clock, RxPort, Shell, TxPort};

/// Simulated CLOCK_MONOTONIC, shared by the ports and the shell of one test.
#[derive(Debug, Default)]
pub struct SimClock {
    now_ns: Cell<u64>,
}

impl SimClock {
    pub fn starting_at(t_ns: u64) -> Rc<SimClock> {
        Rc::new(SimClock {
            now_ns: Cell::new(t_ns),
        })
    }

    /// Moves the clock forward to `t_ns` (never back).
    pub fn advance_to(&self, t_ns: u64) {
        self.now_ns.set(self.now_ns.get().max(t_ns));
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.get()
    }

    fn sleep_until_ns(&self, t_ns: u64) {
        self.advance_to(t_ns);
    }
}

/// A receiver whose samples arrive when the test says.
#[derive(Debug)]
pub struct ScriptedRx<T> {
    clock: Rc<SimClock>,
    /// (arrival instant, sample), in arrival order.
    script: RefCell<VecDeque<(u64, T)>>,
}

impl<T: Copy> ScriptedRx<T> {
    pub fn new(clock: &Rc<SimClock>) -> ScriptedRx<T> {
        ScriptedRx {
            clock: Rc::clone(clock),
            script: RefCell::new(VecDeque::new()),
        }
    }

    /// `sample` becomes receivable at `at_ns` (samples keep their arrival order).
    pub fn arrive_at(&self, at_ns: u64, sample: T) {
        let mut script = self.script.borrow_mut();
        let index = script.partition_point(|(at, _)| *at <= at_ns);
        script.insert(index, (at_ns, sample));
    }

    /// Samples scripted but not yet drained.
    pub fn pending(&self) -> usize {
        self.script.borrow().len()
    }

    fn next_arrival(&self) -> Option<u64> {
        self.script.borrow().front().map(|(at, _)| *at)
    }
}

impl<T: Copy> RxPort<T> for ScriptedRx<T> {
    fn wait(&self, timeout: Duration) -> Result<bool> {
        let now = self.clock.now_ns();
        let until = now.saturating_add(timeout.as_nanos() as u64);
        match self.next_arrival() {
            Some(at) if at <= until => {
                self.clock.advance_to(at);
                Ok(true)
            }
            _ => {
                self.clock.advance_to(until);
                Ok(false)
            }
        }
    }

    fn drain(&self, f: &mut dyn FnMut(&T)) -> Result<usize> {
        let now = self.clock.now_ns();
        let mut n = 0;
        loop {
            // The borrow ends before `f` runs: `f` may script further arrivals.
            let next = {
                let mut script = self.script.borrow_mut();
                match script.front() {
                    Some((at, _)) if *at <= now => script.pop_front(),
                    _ => None,
                }
            };
            let Some((_, sample)) = next else {
                return Ok(n);
            };
            f(&sample);
            n += 1;
        }
    }
}

/// A sender that keeps everything sent, with the simulated instant of sending.
#[derive(Debug)]
pub struct RecordingTx<T> {
    clock: Rc<SimClock>,
    sent: RefCell<Vec<(u64, T)>>,
}

impl<T: Copy> RecordingTx<T> {
    pub fn new(clock: &Rc<SimClock>) -> RecordingTx<T> {
        RecordingTx {
            clock: Rc::clone(clock),
            sent: RefCell::new(Vec::new()),
        }
    }

    /// Everything sent so far: (instant, sample), in order.
    pub fn sent(&self) -> Vec<(u64, T)> {
        self.sent.borrow().clone()
    }
}

impl<T: Copy> TxPort<T> for RecordingTx<T> {
    fn send(&self, value: &T) -> Result<()> {
        self.sent.borrow_mut().push((self.clock.now_ns(), *value));
        Ok(())
    }
}

/// A shell that stops the loop once the simulated clock reaches `stop_at_ns`, and counts its
/// ticks.
#[derive(Debug)]
pub struct StopAt {
    clock: Rc<SimClock>,
    stop_at_ns: u64,
    pub ticks: u64,
}

impl StopAt {
    pub fn new(clock: &Rc<SimClock>, stop_at_ns: u64) -> StopAt {
        StopAt {
            clock: Rc::clone(clock),
            stop_at_ns,
            ticks: 0,
        }
    }
}

impl Shell for StopAt {
    fn stop(&self) -> bool {
        self.clock.now_ns() >= self.stop_at_ns
    }

    fn tick(&mut self) {
        self.ticks += 1;
    }
}

#[cfg(test)]
// Tests may unwrap: a panic is a test failure with a message.
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_moves_the_clock_to_the_next_arrival_or_by_its_timeout() {
        let clock = SimClock::starting_at(1_000);
        let rx = ScriptedRx::new(&clock);
        rx.arrive_at(1_500, 7u32);
        assert!(!rx.wait(Duration::from_nanos(100)).unwrap());
        assert_eq!(clock.now_ns(), 1_100);
        assert_eq!(rx.latest().unwrap(), None, "not there yet");
        assert!(rx.wait(Duration::from_nanos(1_000)).unwrap());
        assert_eq!(clock.now_ns(), 1_500);
        assert_eq!(rx.latest().unwrap(), Some(7));
        assert_eq!(rx.pending(), 0);
    }

    #[test]
    fn drain_gives_what_arrived_in_order_and_keeps_the_rest() {
        let clock = SimClock::starting_at(0);
        let rx = ScriptedRx::new(&clock);
        rx.arrive_at(30, 3u32);
        rx.arrive_at(10, 1);
        rx.arrive_at(20, 2);
        clock.advance_to(20);
        let mut got = Vec::new();
        assert_eq!(rx.drain(&mut |v| got.push(*v)).unwrap(), 2);
        assert_eq!(got, [1, 2]);
        assert_eq!(rx.pending(), 1);
    }

    #[test]
    fn a_recording_sender_keeps_the_instant_of_each_send() {
        let clock = SimClock::starting_at(5);
        let tx = RecordingTx::new(&clock);
        tx.send(&1u8).unwrap();
        clock.sleep_until_ns(9);
        tx.send(&2u8).unwrap();
        assert_eq!(tx.sent(), [(5, 1), (9, 2)]);
    }
}
