//! The windowed hardware watchdog of the relay circuit (brief section 5, layer 3): it watches the
//! edges of the supervisor's pulse line and removes motor power when they stop or come too fast.

/// State of the simulated watchdog circuit.
///
/// It trips when no edge came for longer than the maximum interval, or when two edges came
/// closer than the minimum interval. It starts tripped (power-up) and re-arms only after a
/// number of consecutive in-window edge intervals during which the relay was commanded open:
/// a supervisor that resumes pulsing can never close the relay by that alone.
#[derive(Debug, Clone)]
pub(crate) struct Watchdog {
    min_interval_ns: u64,
    max_interval_ns: u64,
    rearm_edges: u32,
    tripped: bool,
    level: bool,
    last_edge_ns: Option<u64>,
    rearm_count: u32,
}

impl Watchdog {
    /// A tripped watchdog (as at power-up) with the given window.
    pub(crate) fn new(min_interval_ns: u64, max_interval_ns: u64, rearm_edges: u32) -> Self {
        Self {
            min_interval_ns,
            max_interval_ns,
            rearm_edges: rearm_edges.max(1),
            tripped: true,
            level: false,
            last_edge_ns: None,
            rearm_count: 0,
        }
    }

    /// True while the watchdog holds the relay open.
    pub(crate) fn tripped(&self) -> bool {
        self.tripped
    }

    /// The line level the watchdog last saw.
    #[cfg(test)]
    pub(crate) fn level(&self) -> bool {
        self.level
    }

    fn trip(&mut self) {
        self.tripped = true;
        self.rearm_count = 0;
    }

    fn in_window(&self, interval_ns: u64) -> bool {
        interval_ns >= self.min_interval_ns && interval_ns <= self.max_interval_ns
    }

    /// Observes the line at plant time `t_ns` (it keeps `level` until the next observation).
    /// `relay_commanded_closed` is the supervisor's relay command at the same time.
    pub(crate) fn observe(&mut self, level: bool, t_ns: u64, relay_commanded_closed: bool) {
        let edge = level != self.level;
        let interval = self.last_edge_ns.map(|e| t_ns.saturating_sub(e));
        if edge {
            self.level = level;
            self.last_edge_ns = Some(t_ns);
        }
        if self.tripped {
            if relay_commanded_closed {
                // Re-arming needs the relay commanded open throughout.
                self.rearm_count = 0;
            } else if edge {
                match interval {
                    Some(iv) if self.in_window(iv) => {
                        self.rearm_count += 1;
                        if self.rearm_count >= self.rearm_edges {
                            self.tripped = false;
                            self.rearm_count = 0;
                        }
                    }
                    // The first edge after a trip only starts the timing; an out-of-window
                    // interval starts the count again.
                    _ => self.rearm_count = 0,
                }
            }
            return;
        }
        match (edge, interval) {
            (true, Some(iv)) if !self.in_window(iv) => self.trip(),
            (false, Some(elapsed)) if elapsed > self.max_interval_ns => self.trip(),
            // Armed without any edge cannot happen (re-arming records one); stay safe anyway.
            (false, None) => self.trip(),
            _ => {}
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Toggles every `half_period_ms` from `from_ms` for `edges` edges, relay open.
    fn pulse(wd: &mut Watchdog, from_ms: u64, half_period_ms: u64, edges: u64) -> u64 {
        let mut t = from_ms;
        for _ in 0..edges {
            wd.observe(!wd.level(), t * MS, false);
            t += half_period_ms;
        }
        t - half_period_ms
    }

    #[test]
    fn starts_tripped_and_rearms_after_three_in_window_intervals() {
        let mut wd = Watchdog::new(2 * MS, 10 * MS, 3);
        assert!(wd.tripped());
        pulse(&mut wd, 0, 5, 3); // first edge starts timing, then two intervals
        assert!(wd.tripped());
        pulse(&mut wd, 15, 5, 1);
        assert!(!wd.tripped());
    }

    #[test]
    fn too_fast_interval_during_rearm_restarts_the_count() {
        let mut wd = Watchdog::new(2 * MS, 10 * MS, 3);
        pulse(&mut wd, 0, 5, 3);
        wd.observe(!wd.level(), 11 * MS, false); // 1 ms after the last edge: too fast
        assert!(wd.tripped());
        pulse(&mut wd, 16, 5, 2);
        assert!(wd.tripped());
        pulse(&mut wd, 26, 5, 1);
        assert!(!wd.tripped());
    }
}
