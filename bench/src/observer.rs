//! The latency observer: a subscriber of io's amplifier output that stands where the
//! amplifiers are and stamps CLOCK_MONOTONIC when each write arrives. Latency of cycle n =
//! arrival of io's output for n − t_n (the plant's sample instant, stamped in the header). The
//! same code observes all three variants, each over its own transport.

use anyhow::Result;
use ipc_types::AmpOutputs;
use serde::{Deserialize, Serialize};
use service_common::monotonic_ns;

use crate::ports::RxPort;
use cycle::IDLE_WAIT;

/// What to measure.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    pub period_ns: u64,
    /// Length of the measurement, ns of plant time.
    pub duration_ns: u64,
    /// The window opens with the first cycle whose amplifiers are enabled (the operator has
    /// enabled and the exercise runs); if that has not happened this long (wall clock) after
    /// the observer started, it opens anyway and the record says `enabled: false`.
    pub enable_timeout_ns: u64,
}

/// One run's latencies.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LatencyRecord {
    pub period_ns: u64,
    /// The window opened on an enabled cycle.
    pub enabled: bool,
    pub start_t_ns: u64,
    pub end_t_ns: u64,
    /// Cycles in the window.
    pub expected: u64,
    /// Cycles whose output arrived.
    pub received: u64,
    /// Outputs that arrived at or after io's output deadline (0.9 period): io gave up waiting
    /// for the command (or was late itself).
    pub late: u64,
    /// Latency of every received cycle, ns, in arrival order.
    pub latencies_ns: Vec<u32>,
}

impl LatencyRecord {
    /// Cycles whose output never arrived.
    pub fn missing(&self) -> u64 {
        self.expected.saturating_sub(self.received)
    }

    /// Deadline misses: late outputs plus missing ones.
    pub fn misses(&self) -> u64 {
        self.late + self.missing()
    }

    /// Appends another run's record (chunks of one variant).
    pub fn merge(&mut self, other: &LatencyRecord) {
        if self.period_ns == 0 {
            self.period_ns = other.period_ns;
            self.enabled = other.enabled;
        } else {
            self.enabled &= other.enabled;
        }
        self.expected += other.expected;
        self.received += other.received;
        self.late += other.late;
        self.latencies_ns.extend_from_slice(&other.latencies_ns);
    }
}

/// Accumulates arrivals into a record (the pure part of the observer).
#[derive(Debug)]
pub struct Recorder {
    window: Window,
    started_wall_ns: u64,
    start: Option<u64>,
    last_t: u64,
    record: LatencyRecord,
}

impl Recorder {
    pub fn new(window: Window, started_wall_ns: u64) -> Recorder {
        let capacity = (window.duration_ns / window.period_ns.max(1)) as usize + 16;
        Recorder {
            window,
            started_wall_ns,
            start: None,
            last_t: 0,
            record: LatencyRecord {
                period_ns: window.period_ns,
                latencies_ns: Vec::with_capacity(capacity),
                ..Default::default()
            },
        }
    }

    /// io's output `amp` arrived at `now_ns`. True if this opened the window.
    pub fn arrived(&mut self, amp: &AmpOutputs, now_ns: u64) -> bool {
        let t = amp.header.t_ns;
        let Some(start) = self.start else {
            let timed_out = now_ns >= self.started_wall_ns + self.window.enable_timeout_ns;
            if amp.enable != 0 || timed_out {
                self.start = Some(t + self.window.period_ns);
                self.record.enabled = amp.enable != 0;
                return true;
            }
            return false;
        };
        // In the window, once per cycle (io's last "disable" write on the way out is not a
        // cycle's output).
        if t < start || t >= start + self.window.duration_ns || t <= self.last_t {
            return false;
        }
        self.last_t = t;
        self.record.received += 1;
        let latency = now_ns.saturating_sub(t);
        if latency >= self.window.period_ns * 9 / 10 {
            self.record.late += 1;
        }
        self.record
            .latencies_ns
            .push(u32::try_from(latency).unwrap_or(u32::MAX));
        false
    }

    /// True once the window is over (one period of grace for its last output).
    pub fn done(&self, now_ns: u64) -> bool {
        self.start
            .is_some_and(|s| now_ns >= s + self.window.duration_ns + self.window.period_ns)
    }

    pub fn started(&self) -> bool {
        self.start.is_some()
    }

    pub fn finish(mut self) -> LatencyRecord {
        let start = self.start.unwrap_or(0);
        self.record.start_t_ns = start;
        self.record.end_t_ns = start + self.window.duration_ns;
        self.record.expected = if self.start.is_some() {
            self.window.duration_ns / self.window.period_ns.max(1)
        } else {
            0
        };
        self.record
    }
}

/// Observes `amp` until the window is over or `stop`; `on_start` runs when the window opens.
pub fn observe<R: RxPort<AmpOutputs>>(
    amp: &R,
    window: Window,
    stop: &dyn Fn() -> bool,
    mut on_start: impl FnMut(),
) -> Result<LatencyRecord> {
    let mut recorder = Recorder::new(window, monotonic_ns());
    while !stop() {
        amp.wait(IDLE_WAIT)?;
        let now = monotonic_ns();
        let mut opened = false;
        amp.drain(&mut |a| opened |= recorder.arrived(a, now))?;
        if opened {
            on_start();
        }
        if recorder.done(monotonic_ns()) {
            break;
        }
    }
    Ok(recorder.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    fn amp(t: u64, enable: u32) -> AmpOutputs {
        let mut a = AmpOutputs::zeroed();
        a.header.t_ns = t;
        a.enable = enable;
        a
    }

    #[test]
    fn the_window_opens_on_the_first_enabled_cycle_and_counts_late_and_missing_outputs() {
        let window = Window {
            period_ns: P,
            duration_ns: 5 * P,
            enable_timeout_ns: 100 * P,
        };
        let mut r = Recorder::new(window, 0);
        assert!(!r.arrived(&amp(10 * P, 0), 10 * P + 50_000));
        assert!(r.arrived(&amp(11 * P, 1), 11 * P + 50_000));
        // Window: cycles 12..17.
        r.arrived(&amp(12 * P, 1), 12 * P + 40_000);
        r.arrived(&amp(12 * P, 1), 12 * P + 45_000); // a duplicate is not a cycle
        r.arrived(&amp(13 * P, 1), 13 * P + 950_000); // after io's deadline
        // cycle 14 never arrives
        r.arrived(&amp(15 * P, 1), 15 * P + 30_000);
        r.arrived(&amp(16 * P, 1), 16 * P + 20_000);
        r.arrived(&amp(17 * P, 1), 17 * P + 20_000); // after the window
        assert!(!r.done(17 * P));
        assert!(r.done(18 * P));
        let rec = r.finish();
        assert!(rec.enabled);
        assert_eq!(rec.expected, 5);
        assert_eq!(rec.received, 4);
        assert_eq!(rec.late, 1);
        assert_eq!(rec.misses(), 2);
        assert_eq!(rec.latencies_ns, vec![40_000, 950_000, 30_000, 20_000]);
    }

    #[test]
    fn without_an_enable_the_window_opens_after_the_timeout_and_says_so() {
        let window = Window {
            period_ns: P,
            duration_ns: 2 * P,
            enable_timeout_ns: 3 * P,
        };
        let mut r = Recorder::new(window, 0);
        assert!(!r.arrived(&amp(P, 0), P));
        assert!(r.arrived(&amp(3 * P, 0), 3 * P + 10));
        r.arrived(&amp(4 * P, 0), 4 * P + 10);
        let rec = r.finish();
        assert!(!rec.enabled);
        assert_eq!(rec.received, 1);
    }
}
