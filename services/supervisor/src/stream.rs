//! Sequence and freshness tracking of one input stream (raw, estimate or command).
//!
//! The shell passes the latest sample it holds every cycle, so a dead producer looks like the
//! same sample passed again. A sample is new when its (instance, seq) differs from the one
//! passed in the previous cycle; a new sample is accepted only if it moves the stream forward
//! (within one publisher instance: seq increasing, time not going back, and never from the
//! future). Dropped samples are counted in a row (fault catalogue row 11).

use ipc_types::Header;

/// What one cycle's sample did to the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Observation {
    /// No sample was ever received.
    Nothing,
    /// The same sample as in the previous cycle (the producer did not publish).
    Repeat,
    /// A new sample that does not move the stream forward: replayed, reordered, time going
    /// backwards, or from the future. It must not be used.
    Dropped,
    /// A new, in-order sample. `restarted`: it comes from a new publisher instance.
    Accepted { restarted: bool },
}

/// Tracker of one stream.
#[derive(Debug, Clone)]
pub(crate) struct StreamTracker {
    /// (instance, seq) of the sample passed in the previous cycle.
    last_input: Option<(u64, u64)>,
    /// Header of the last accepted sample.
    accepted: Option<Header>,
    /// Cycles since a sample was last accepted (0 in the cycle it was).
    cycles_since_accept: u64,
    /// New samples dropped in a row.
    dropped_in_row: u64,
}

impl StreamTracker {
    pub(crate) fn new() -> Self {
        Self {
            last_input: None,
            accepted: None,
            cycles_since_accept: u64::MAX,
            dropped_in_row: 0,
        }
    }

    /// Looks at this cycle's sample header (None: never received) at time `now_ns`; a sample
    /// more than `max_future_ns` ahead of `now_ns` is from the future.
    pub(crate) fn observe(
        &mut self,
        header: Option<&Header>,
        now_ns: u64,
        max_future_ns: u64,
    ) -> Observation {
        self.cycles_since_accept = self.cycles_since_accept.saturating_add(1);
        let Some(h) = header else {
            return Observation::Nothing;
        };
        let id = (h.instance, h.seq);
        if self.last_input == Some(id) {
            return Observation::Repeat;
        }
        self.last_input = Some(id);
        let from_future = h.t_ns > now_ns.saturating_add(max_future_ns);
        let (in_order, restarted) = match self.accepted {
            Some(a) if a.instance == h.instance => (h.seq > a.seq && h.t_ns >= a.t_ns, false),
            Some(_) => (true, true),
            None => (true, false),
        };
        if from_future || !in_order {
            self.dropped_in_row = self.dropped_in_row.saturating_add(1);
            return Observation::Dropped;
        }
        self.dropped_in_row = 0;
        self.accepted = Some(*h);
        self.cycles_since_accept = 0;
        Observation::Accepted { restarted }
    }

    /// The time base went backwards (e.g. a simulated plant restarted at t = 0): the next
    /// samples' times are compared with the new base, not the old one. Sequence numbers must
    /// still advance.
    pub(crate) fn rebase_time(&mut self) {
        if let Some(a) = &mut self.accepted {
            a.t_ns = 0;
        }
    }

    /// True if a sample was accepted within the last `max_cycles` cycles and it is at most
    /// `max_age_ns` old at `now_ns`.
    pub(crate) fn fresh(&self, now_ns: u64, max_cycles: u64, max_age_ns: u64) -> bool {
        self.accepted.is_some_and(|a| {
            self.cycles_since_accept <= max_cycles && now_ns.saturating_sub(a.t_ns) <= max_age_ns
        })
    }

    /// Age of the last accepted sample at `now_ns`, ns (u64::MAX if none).
    pub(crate) fn age_ns(&self, now_ns: u64) -> u64 {
        self.accepted
            .map_or(u64::MAX, |a| now_ns.saturating_sub(a.t_ns))
    }

    /// New samples dropped in a row.
    pub(crate) fn dropped_in_row(&self) -> u64 {
        self.dropped_in_row
    }

    /// `seq` of the last accepted sample (0 if none).
    pub(crate) fn last_seq(&self) -> u64 {
        self.accepted.map_or(0, |a| a.seq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(instance: u64, seq: u64, t_ns: u64) -> Header {
        Header {
            seq,
            source_seq: 0,
            t_ns,
            instance,
            woke_ns: 0,
            sent_ns: 0,
        }
    }

    #[test]
    fn repeat_replay_reorder_future_and_restart() {
        let mut s = StreamTracker::new();
        assert_eq!(s.observe(None, 0, 0), Observation::Nothing);
        assert!(!s.fresh(0, 3, 3));
        assert_eq!(
            s.observe(Some(&h(1, 5, 100)), 100, 0),
            Observation::Accepted { restarted: false }
        );
        assert_eq!(s.observe(Some(&h(1, 5, 100)), 101, 0), Observation::Repeat);
        assert_eq!(s.observe(Some(&h(1, 4, 101)), 102, 0), Observation::Dropped);
        // The accepted sample again, after a different one: a replay.
        assert_eq!(s.observe(Some(&h(1, 5, 100)), 103, 0), Observation::Dropped);
        assert_eq!(s.observe(Some(&h(1, 6, 99)), 104, 0), Observation::Dropped);
        assert_eq!(s.dropped_in_row(), 3);
        assert_eq!(
            s.observe(Some(&h(1, 7, 200)), 104, 95),
            Observation::Dropped
        );
        // The same (instance, seq) again is a repeat, whatever else it carries.
        assert_eq!(s.observe(Some(&h(1, 7, 199)), 104, 95), Observation::Repeat);
        assert_eq!(
            s.observe(Some(&h(1, 8, 199)), 104, 95),
            Observation::Accepted { restarted: false }
        );
        assert_eq!(s.dropped_in_row(), 0);
        assert_eq!(
            s.observe(Some(&h(2, 0, 50)), 210, 0),
            Observation::Accepted { restarted: true }
        );
        assert_eq!(s.last_seq(), 0);
    }

    #[test]
    fn freshness_by_cycles_and_by_age() {
        let mut s = StreamTracker::new();
        s.observe(Some(&h(1, 1, 1000)), 1000, 0);
        for k in 1..=3 {
            s.observe(Some(&h(1, 1, 1000)), 1000 + k, 0);
            assert!(s.fresh(1000 + k, 3, 10));
        }
        s.observe(Some(&h(1, 1, 1000)), 1004, 0);
        assert!(!s.fresh(1004, 3, 10), "four cycles without a new sample");
        // New sequence numbers with old time stamps are stale by age.
        let mut s = StreamTracker::new();
        s.observe(Some(&h(1, 1, 1000)), 1000, 0);
        s.observe(Some(&h(1, 2, 1000)), 1011, 0);
        assert!(!s.fresh(1011, 3, 10));
        assert_eq!(s.age_ns(1011), 11);
    }
}
