//! The per-hop breakdown of the chain: every stage stamps when it had its input and when it
//! publishes (`Header::woke_ns`, `sent_ns`, on every transport), the observer taps every sample
//! of the chain, and each cycle's latency is cut into the segments between consecutive stamps.
//! The segments of a cycle add up to its latency exactly, so every microsecond is attributed:
//! to a stage's work (its step function, the reads and the copy into the sample), or to the
//! hop between two stages (the publish, the notification, the scheduler and the wake-up).

use std::collections::{BTreeMap, VecDeque};

use ipc_types::Header;
use serde::{Deserialize, Serialize};

/// A stage's stamps as the observer saw them on one topic of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Tap {
    /// The plant's sensors (`hw`).
    Plant,
    /// io's raw sample.
    IoSensors,
    /// The estimate.
    Estimator,
    /// The command.
    Controller,
}

const TAPS: usize = 4;

/// The segments of one cycle, in the order of the chain: (key, what it is).
pub const SEGMENTS: [(&str, &str); 11] = [
    (
        "plant_wake",
        "the plant's timer: from the sample instant to its wake-up",
    ),
    ("plant", "the plant: its step and the sensors' publish"),
    ("to_io", "hop: the sensors' delivery and io's wake-up"),
    ("io_sensors", "io: the sensors' conversion into raw"),
    (
        "to_estimator",
        "hop: raw's delivery and the estimator's wake-up",
    ),
    ("estimator", "the estimator's step"),
    (
        "to_controller",
        "hop: the estimate's delivery and the controller's wake-up",
    ),
    ("controller", "the controller's step"),
    (
        "to_io_command",
        "hop: the command's delivery and io's wake-up",
    ),
    ("io_output", "io: the amplifier output from the command"),
    (
        "to_amplifier",
        "hop: io's output to the amplifier (the observer)",
    ),
];

/// The breakdown of the cycles of one run.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct HopRecord {
    /// Cycles of the window whose every stamp was seen.
    pub joined: u64,
    /// Cycles of the window with a sample of the chain missing or unstamped.
    pub unjoined: u64,
    /// Cycles whose stamps were out of order (a clock step; never expected on one clock).
    pub unordered: u64,
    /// ns per cycle of each segment, in [`SEGMENTS`] order (empty until a cycle joined).
    pub segments_ns: Vec<Vec<u32>>,
}

impl HopRecord {
    /// Appends another run's record (chunks of one variant).
    pub fn merge(&mut self, other: &HopRecord) {
        self.joined += other.joined;
        self.unjoined += other.unjoined;
        self.unordered += other.unordered;
        for (mine, theirs) in self.segment_lists().iter_mut().zip(&other.segments_ns) {
            mine.extend_from_slice(theirs);
        }
    }

    /// The per-segment lists, made on first use.
    fn segment_lists(&mut self) -> &mut [Vec<u32>] {
        if self.segments_ns.is_empty() {
            self.segments_ns = vec![Vec::new(); SEGMENTS.len()];
        }
        &mut self.segments_ns
    }
}

/// Outputs that wait for a tap delivered after them, at most. The threaded and the socket
/// transports deliver to their subscribers one after the other: a stage of higher priority
/// woken by the first delivery may run the rest of the chain (io's output, the observer's
/// wake-up) before the sender gets to the observer's copy. It comes by the next cycle.
const WAITING_OUTPUTS: usize = 2;

/// Joins the taps' stamps by cycle (the pure part of the breakdown).
#[derive(Debug, Default)]
pub struct HopJoin {
    /// (woke, sent) of each tap, by cycle time.
    stamps: BTreeMap<u64, [Option<(u64, u64)>; TAPS]>,
    /// io's outputs of the window whose cycle is not complete yet: the output, when it arrived
    /// and how many outputs had come before it.
    waiting: VecDeque<(Header, u64, u64)>,
    /// Outputs of the window so far.
    outputs: u64,
    record: HopRecord,
}

impl HopJoin {
    /// A sample of `tap` with `header` arrived at the observer. The first of a cycle counts (a
    /// restarted stage's repeat does not replace it).
    pub fn tapped(&mut self, tap: Tap, header: &Header) {
        let slot = &mut self.stamps.entry(header.t_ns).or_default()[tap as usize];
        if slot.is_none() {
            *slot = Some((header.woke_ns, header.sent_ns));
        }
    }

    /// io's amplifier output `amp` of a cycle in the window arrived at `arrival_ns`: the cycle
    /// is cut into its segments once every stamp is in, or counted as unjoined when
    /// [`WAITING_OUTPUTS`] later outputs have come first.
    pub fn output(&mut self, amp: &Header, arrival_ns: u64) {
        self.waiting.push_back((*amp, arrival_ns, self.outputs));
        self.outputs += 1;
        self.settle(false);
    }

    /// Cuts the waiting cycles that are complete; gives up on those waited for too long (all
    /// of them if `last`).
    fn settle(&mut self, last: bool) {
        // Each waiting output once, oldest first; those still waiting go back in order.
        for _ in 0..self.waiting.len() {
            let Some((amp, arrival_ns, before)) = self.waiting.pop_front() else {
                break;
            };
            let later_outputs = self.outputs - 1 - before;
            let cut = self
                .stamps
                .get(&amp.t_ns)
                .and_then(|s| chain(amp.t_ns, s, &amp, arrival_ns));
            match cut {
                Some(Some(segments)) => self.record_cycle(segments),
                Some(None) => self.record.unordered += 1,
                None if last || later_outputs >= WAITING_OUTPUTS as u64 => {
                    self.record.unjoined += 1
                }
                None => {
                    self.waiting.push_back((amp, arrival_ns, before));
                    continue;
                }
            }
            self.stamps.remove(&amp.t_ns);
        }
    }

    fn record_cycle(&mut self, segments: [u32; SEGMENTS.len()]) {
        for (list, ns) in self.record.segment_lists().iter_mut().zip(segments) {
            list.push(ns);
        }
        self.record.joined += 1;
    }

    /// Forgets the stamps of cycles before `t_ns` that no waiting output needs.
    pub fn forget_before(&mut self, t_ns: u64) {
        let oldest_needed = self
            .waiting
            .front()
            .map_or(t_ns, |(amp, _, _)| amp.t_ns.min(t_ns));
        self.stamps = self.stamps.split_off(&oldest_needed);
    }

    /// The record, once the window is over (the cycles still incomplete are unjoined).
    pub fn finish(mut self) -> HopRecord {
        self.settle(true);
        self.record
    }
}

/// The segments of the cycle sampled at `t`: None if a stamp is missing (or 0: unstamped),
/// Some(None) if they are out of order.
fn chain(
    t: u64,
    taps: &[Option<(u64, u64)>; TAPS],
    amp: &Header,
    arrival_ns: u64,
) -> Option<Option<[u32; SEGMENTS.len()]>> {
    let mut instants = [0u64; 2 * TAPS + 4];
    instants[0] = t;
    for (i, tap) in taps.iter().enumerate() {
        let (woke, sent) = (*tap)?;
        instants[1 + 2 * i] = woke;
        instants[2 + 2 * i] = sent;
    }
    instants[2 * TAPS + 1] = amp.woke_ns;
    instants[2 * TAPS + 2] = amp.sent_ns;
    instants[2 * TAPS + 3] = arrival_ns;
    if instants[1..].contains(&0) {
        return None;
    }
    let mut segments = [0u32; SEGMENTS.len()];
    for (k, pair) in instants.windows(2).enumerate() {
        let Some(ns) = pair[1].checked_sub(pair[0]) else {
            return Some(None);
        };
        segments[k] = u32::try_from(ns).unwrap_or(u32::MAX);
    }
    Some(Some(segments))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(t_ns: u64, woke_ns: u64, sent_ns: u64) -> Header {
        Header {
            t_ns,
            woke_ns,
            sent_ns,
            ..Header::default()
        }
    }

    const T: u64 = 5_000_000;

    fn tap_all(join: &mut HopJoin, t: u64) {
        join.tapped(Tap::Plant, &header(t, t + 10_000, t + 14_000));
        join.tapped(Tap::IoSensors, &header(t, t + 20_000, t + 23_000));
        join.tapped(Tap::Estimator, &header(t, t + 30_000, t + 33_000));
        join.tapped(Tap::Controller, &header(t, t + 40_000, t + 46_000));
    }

    #[test]
    fn a_cycle_is_cut_into_segments_that_add_up_to_its_latency() {
        let mut join = HopJoin::default();
        tap_all(&mut join, T);
        // A restarted controller's repeat of the cycle does not replace the first.
        join.tapped(Tap::Controller, &header(T, T + 90_000, T + 95_000));
        join.output(&header(T, T + 50_000, T + 52_000), T + 60_000);
        let rec = join.finish();
        assert_eq!((rec.joined, rec.unjoined, rec.unordered), (1, 0, 0));
        let segments: Vec<u32> = rec.segments_ns.iter().map(|s| s[0]).collect();
        assert_eq!(
            segments,
            vec![
                10_000, 4_000, 6_000, 3_000, 7_000, 3_000, 7_000, 6_000, 4_000, 2_000, 8_000
            ]
        );
        assert_eq!(segments.iter().sum::<u32>(), 60_000, "the cycle's latency");
    }

    #[test]
    fn cycles_with_a_missing_unstamped_or_unordered_stamp_are_counted_not_cut() {
        let mut join = HopJoin::default();
        // Cycle 1: the estimate never arrived.
        join.tapped(Tap::Plant, &header(T, T + 1, T + 2));
        join.tapped(Tap::IoSensors, &header(T, T + 3, T + 4));
        join.tapped(Tap::Controller, &header(T, T + 7, T + 8));
        join.output(&header(T, T + 9, T + 10), T + 11);
        // Cycle 2: io's output is unstamped.
        let t2 = T + 1_000_000;
        tap_all(&mut join, t2);
        join.output(&header(t2, 0, 0), t2 + 60_000);
        // Cycle 3: a stamp goes back in time.
        let t3 = t2 + 1_000_000;
        tap_all(&mut join, t3);
        join.output(&header(t3, t3 + 45_000, t3 + 52_000), t3 + 60_000);
        let rec = join.finish();
        assert_eq!((rec.joined, rec.unjoined, rec.unordered), (0, 2, 1));
    }

    #[test]
    fn a_tap_delivered_after_the_output_is_waited_for_until_two_later_outputs() {
        let mut join = HopJoin::default();
        let t = |i: u64| T + i * 1_000_000;
        let out = |join: &mut HopJoin, i: u64| {
            join.output(&header(t(i), t(i) + 50_000, t(i) + 52_000), t(i) + 60_000)
        };
        // Cycle 0: the command's tap comes after the output (a transport that delivers to the
        // observer last), before cycle 1's output.
        join.tapped(Tap::Plant, &header(t(0), t(0) + 10_000, t(0) + 14_000));
        join.tapped(Tap::IoSensors, &header(t(0), t(0) + 20_000, t(0) + 23_000));
        join.tapped(Tap::Estimator, &header(t(0), t(0) + 30_000, t(0) + 33_000));
        out(&mut join, 0);
        join.forget_before(t(1));
        join.tapped(Tap::Controller, &header(t(0), t(0) + 40_000, t(0) + 46_000));
        tap_all(&mut join, t(1));
        join.forget_before(t(1));
        out(&mut join, 1);
        // Cycle 2 never gets its command: given up after cycles 3 and 4's outputs.
        join.tapped(Tap::Plant, &header(t(2), t(2) + 1, t(2) + 2));
        out(&mut join, 2);
        for i in [3, 4] {
            tap_all(&mut join, t(i));
            join.forget_before(t(i));
            out(&mut join, i);
        }
        assert_eq!(join.record.unjoined, 1);
        assert!(join.waiting.is_empty());
        assert!(
            join.stamps.is_empty(),
            "every cycle settled: {:?}",
            join.stamps
        );
        // The last cycle's missing tap: unjoined at the end of the window.
        join.tapped(Tap::Plant, &header(t(5), t(5) + 1, t(5) + 2));
        out(&mut join, 5);
        let rec = join.finish();
        assert_eq!((rec.joined, rec.unjoined, rec.unordered), (4, 2, 0));
    }
}
