//! The latency observer: a subscriber of io's amplifier output that stands where the
//! amplifiers are and stamps CLOCK_MONOTONIC when each write arrives. Latency of cycle n =
//! arrival of io's output for n − t_n (the plant's sample instant, stamped in the header). The
//! same code observes all three variants, each over its own transport. With taps, it also
//! takes every sample of the chain and cuts each cycle's latency into its hops
//! ([`crate::hops`]).

use anyhow::Result;
use ipc_types::{AmpOutputs, Command, Estimate, HwSensors, RawSensors};
use serde::{Deserialize, Serialize};
use service_common::monotonic_ns;

use crate::hops::{HopJoin, HopRecord, Tap};
use crate::ports::{Net, Role, RxPort, TopicId, Transport};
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
    /// The observer also subscribes to every topic of the chain, for the per-hop breakdown
    /// ([`Taps`]). Off for the headline latency: the extra subscribers cost the variants
    /// unequally (a system call per sample on the sockets).
    pub taps: bool,
}

/// The observer's subscriptions to the chain before io's output, for the per-hop breakdown.
#[derive(Debug, Clone, Copy)]
pub struct Taps<'a> {
    pub hw: &'a dyn RxPort<HwSensors>,
    pub raw: &'a dyn RxPort<RawSensors>,
    pub estimate: &'a dyn RxPort<Estimate>,
    pub command: &'a dyn RxPort<Command>,
}

/// The observer's own subscriptions to the chain, lent out as [`Taps`].
#[derive(Debug)]
pub struct ChainTaps<H, R, E, C> {
    pub hw: H,
    pub raw: R,
    pub estimate: E,
    pub command: C,
}

impl<H, R, E, C> ChainTaps<H, R, E, C>
where
    H: RxPort<HwSensors>,
    R: RxPort<RawSensors>,
    E: RxPort<Estimate>,
    C: RxPort<Command>,
{
    pub fn taps(&self) -> Taps<'_> {
        Taps {
            hw: &self.hw,
            raw: &self.raw,
            estimate: &self.estimate,
            command: &self.command,
        }
    }
}

/// The taps of a variant built from the stages' port traits (threads, sockets).
pub type NetTaps<X> = ChainTaps<
    <X as Transport>::Rx<HwSensors>,
    <X as Transport>::Rx<RawSensors>,
    <X as Transport>::Rx<Estimate>,
    <X as Transport>::Rx<Command>,
>;

/// Opens the observer's taps on `net` (whose chain topics must have been made with taps).
pub fn open_net_taps<N: Net>(net: &mut N) -> Result<NetTaps<N::X>> {
    Ok(ChainTaps {
        hw: net.rx(TopicId::Hw, Role::Observer)?,
        raw: net.rx(TopicId::Raw, Role::Observer)?,
        estimate: net.rx(TopicId::Estimate, Role::Observer)?,
        command: net.rx(TopicId::Command, Role::Observer)?,
    })
}

impl Taps<'_> {
    /// Hands every sample that arrived on the taps to `join`.
    fn drain_into(&self, join: &mut HopJoin) -> Result<()> {
        self.hw.drain(&mut |s| join.tapped(Tap::Plant, &s.header))?;
        self.raw
            .drain(&mut |s| join.tapped(Tap::IoSensors, &s.header))?;
        self.estimate
            .drain(&mut |s| join.tapped(Tap::Estimator, &s.header))?;
        self.command
            .drain(&mut |s| join.tapped(Tap::Controller, &s.header))?;
        Ok(())
    }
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
    /// The per-hop breakdown (empty without taps).
    #[serde(default)]
    pub hops: HopRecord,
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
        self.hops.merge(&other.hops);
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
    hops: HopJoin,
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
            hops: HopJoin::default(),
        }
    }

    /// The taps' stamps, for the breakdown of the cycles still to come.
    pub fn hops_mut(&mut self) -> &mut HopJoin {
        &mut self.hops
    }

    /// io's output `amp` arrived at `now_ns`. True if this opened the window.
    pub fn arrived(&mut self, amp: &AmpOutputs, now_ns: u64) -> bool {
        let t = amp.header.t_ns;
        self.hops.forget_before(t);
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
        if self.window.taps {
            self.hops.output(&amp.header, now_ns);
        }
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
        self.record.hops = self.hops.finish();
        self.record
    }
}

/// Observes `amp` (and with `window.taps`, `taps`) until the window is over or `stop`;
/// `on_start` runs when the window opens.
pub fn observe<R: RxPort<AmpOutputs>>(
    amp: &R,
    taps: Option<Taps<'_>>,
    window: Window,
    stop: &dyn Fn() -> bool,
    mut on_start: impl FnMut(),
) -> Result<LatencyRecord> {
    let mut recorder = Recorder::new(window, monotonic_ns());
    while !stop() {
        amp.wait(IDLE_WAIT)?;
        let now = monotonic_ns();
        // The chain's samples of a cycle were published before its output: drained first.
        if let Some(taps) = taps.as_ref().filter(|_| window.taps) {
            taps.drain_into(recorder.hops_mut())?;
        }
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
            taps: false,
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
    fn with_taps_each_cycle_of_the_window_is_cut_into_its_hops() {
        use crate::hops::{SEGMENTS, Tap};
        let window = Window {
            period_ns: P,
            duration_ns: 3 * P,
            enable_timeout_ns: 100 * P,
            taps: true,
        };
        let mut r = Recorder::new(window, 0);
        let stamped = |t_ns: u64, woke_ns: u64, sent_ns: u64| ipc_types::Header {
            t_ns,
            woke_ns,
            sent_ns,
            ..Default::default()
        };
        let tap_cycle = |r: &mut Recorder, t: u64| {
            let hops = r.hops_mut();
            hops.tapped(Tap::Plant, &stamped(t, t + 5_000, t + 8_000));
            hops.tapped(Tap::IoSensors, &stamped(t, t + 12_000, t + 14_000));
            hops.tapped(Tap::Estimator, &stamped(t, t + 20_000, t + 22_000));
            hops.tapped(Tap::Controller, &stamped(t, t + 30_000, t + 33_000));
        };
        let output = |t: u64| {
            let mut a = amp(t, 1);
            a.header.stamp(t + 40_000, t + 41_000);
            a
        };
        // Before the window: opened, not cut.
        tap_cycle(&mut r, 10 * P);
        assert!(r.arrived(&output(10 * P), 10 * P + 45_000));
        // Cycles 11 and 12 are cut; 13's estimate is lost.
        for i in [11, 12] {
            tap_cycle(&mut r, i * P);
            r.arrived(&output(i * P), i * P + 45_000);
        }
        r.hops_mut()
            .tapped(Tap::Plant, &stamped(13 * P, 13 * P + 1, 13 * P + 2));
        r.arrived(&output(13 * P), 13 * P + 45_000);
        let rec = r.finish();
        assert_eq!(rec.received, 3);
        assert_eq!((rec.hops.joined, rec.hops.unjoined), (2, 1));
        assert_eq!(rec.hops.segments_ns.len(), SEGMENTS.len());
        for cycle in 0..2 {
            let sum: u32 = rec.hops.segments_ns.iter().map(|s| s[cycle]).sum();
            assert_eq!(
                sum, rec.latencies_ns[cycle],
                "the hops add up to the latency"
            );
        }
    }

    #[test]
    fn without_an_enable_the_window_opens_after_the_timeout_and_says_so() {
        let window = Window {
            period_ns: P,
            duration_ns: 2 * P,
            enable_timeout_ns: 3 * P,
            taps: false,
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
