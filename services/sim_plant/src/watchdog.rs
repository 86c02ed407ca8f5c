//! The windowed hardware watchdog of the relay circuit (layer 3 of the fail-safe layers in ARCHITECTURE.md): it watches the
//! edges of the supervisor's pulse line and removes motor power when they stop or come too fast.

/// State of the simulated watchdog circuit.
///
/// It trips when no edge came for longer than the maximum interval, or when two edges came
/// closer than the minimum interval. It starts tripped (power-up) and re-arms only after a
/// number of consecutive in-window edge intervals during which the relay was commanded open:
/// a supervisor that resumes pulsing can never close the relay by that alone.
///
/// Like a safety relay with a manual reset, a trip while the relay was commanded closed (motor
/// power was wanted, so this is never the power-up state) also sets the restart latch: it holds
/// the relay open after the watchdog has re-armed, until a rising edge of the reset line while
/// the relay is commanded open. A supervisor that is killed, stopped or stuck while the robot
/// moves therefore cannot bring power back by restarting and pulsing: only the reset it sends
/// after an operator's reset can.
///
/// The same latch keeps every fault the supervisor latches: it is set while the supervisor's
/// fault-latch line is high (`SafetyOutputs::fault_latch`, high in Fault), and the reset edge
/// clears it only with that line low. A supervisor restarted with a rewritten or deleted state
/// file still finds it set (`input_bits::WATCHDOG_LATCHED`) and starts in Fault.
#[derive(Debug, Clone)]
pub(crate) struct Watchdog {
    min_interval_ns: u64,
    max_interval_ns: u64,
    rearm_edges: u32,
    tripped: bool,
    /// The restart latch (see the type's documentation).
    latched: bool,
    /// The reset line level the watchdog last saw (for its rising edge).
    reset_level: bool,
    /// The fault-latch line level it last saw (high: the supervisor is in Fault).
    fault_line: bool,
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
            latched: false,
            reset_level: false,
            fault_line: false,
            level: false,
            last_edge_ns: None,
            rearm_count: 0,
        }
    }

    /// True while the watchdog holds the relay open.
    pub(crate) fn tripped(&self) -> bool {
        self.tripped
    }

    /// True while the restart latch holds the relay open (a trip with the relay commanded
    /// closed, or a fault the supervisor latched, not yet reset).
    pub(crate) fn latched(&self) -> bool {
        self.latched
    }

    /// True while either the watchdog or its restart latch holds the relay open.
    pub(crate) fn holds_relay_open(&self) -> bool {
        self.tripped || self.latched
    }

    /// Observes the fault-latch line: high sets the restart latch (the supervisor latched a
    /// fault), in any state of the watchdog.
    pub(crate) fn observe_fault_latch(&mut self, level: bool) {
        self.fault_line = level;
        if level {
            self.latched = true;
        }
    }

    /// Observes the manual reset line: a rising edge while the relay is commanded open and the
    /// fault-latch line is low clears the restart latch. A line held high does nothing more
    /// (only an edge resets), and an edge with the relay commanded closed or the fault line
    /// high is ignored: a reset never closes the relay by itself, nor outlasts a latched fault.
    pub(crate) fn observe_reset(&mut self, level: bool, relay_commanded_closed: bool) {
        let rising = level && !self.reset_level;
        self.reset_level = level;
        if rising && !relay_commanded_closed && !self.fault_line {
            self.latched = false;
        }
    }

    /// The line level the watchdog last saw.
    #[cfg(test)]
    pub(crate) fn level(&self) -> bool {
        self.level
    }

    fn trip(&mut self, relay_commanded_closed: bool) {
        self.tripped = true;
        self.rearm_count = 0;
        if relay_commanded_closed {
            self.latched = true;
        }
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
            (true, Some(iv)) if !self.in_window(iv) => self.trip(relay_commanded_closed),
            (false, Some(elapsed)) if elapsed > self.max_interval_ns => {
                self.trip(relay_commanded_closed)
            }
            // Armed without any edge cannot happen (re-arming records one); stay safe anyway.
            (false, None) => self.trip(relay_commanded_closed),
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

    /// Arms the watchdog (relay open), then keeps pulsing with the relay commanded closed until
    /// `stop_ms`, then goes silent with the relay still commanded closed (a killed supervisor's
    /// outputs keep their level) until `until_ms`.
    fn armed_then_silent(wd: &mut Watchdog, stop_ms: u64, until_ms: u64) {
        let t = pulse(wd, 0, 5, 4);
        assert!(!wd.tripped());
        let mut t = t + 5;
        while t <= stop_ms {
            wd.observe(!wd.level(), t * MS, true);
            t += 5;
        }
        for ms in stop_ms + 1..=until_ms {
            wd.observe(wd.level(), ms * MS, true);
        }
    }

    #[test]
    fn never_latches_from_the_power_up_state() {
        let mut wd = Watchdog::new(2 * MS, 10 * MS, 3);
        // Silence and too-fast edges at power-up, with the relay commanded closed or open.
        for ms in 0..50 {
            wd.observe(ms % 2 == 0, ms * MS, ms % 3 == 0);
        }
        assert!(wd.tripped());
        assert!(!wd.latched());
        pulse(&mut wd, 100, 5, 4);
        assert!(!wd.holds_relay_open());
    }

    #[test]
    fn a_trip_with_the_relay_closed_latches_until_a_reset_edge_with_the_relay_open() {
        let mut wd = Watchdog::new(2 * MS, 10 * MS, 3);
        armed_then_silent(&mut wd, 60, 80);
        assert!(wd.tripped() && wd.latched());
        // A restarted supervisor pulses in window with the relay open: the watchdog re-arms,
        // the latch still holds the relay open.
        pulse(&mut wd, 100, 5, 10);
        assert!(!wd.tripped());
        assert!(wd.latched() && wd.holds_relay_open());
        // A reset edge while the relay is commanded closed is ignored.
        wd.observe_reset(true, true);
        assert!(wd.latched());
        // The line already high: no edge, no reset.
        wd.observe_reset(true, false);
        assert!(wd.latched());
        wd.observe_reset(false, false);
        wd.observe_reset(true, false);
        assert!(!wd.latched() && !wd.holds_relay_open());
    }

    #[test]
    fn a_latched_fault_holds_until_a_reset_edge_after_the_fault_line_fell() {
        let mut wd = Watchdog::new(2 * MS, 10 * MS, 3);
        pulse(&mut wd, 0, 5, 4);
        assert!(!wd.holds_relay_open());
        // The supervisor latches a fault with the relay open (no watchdog trip at all).
        wd.observe_fault_latch(true);
        assert!(wd.latched() && wd.holds_relay_open() && !wd.tripped());
        // A reset edge while the fault line is still high does not clear it.
        wd.observe_reset(true, false);
        assert!(wd.latched());
        // The line falling alone (a supervisor restarted without its fault) does not either.
        wd.observe_fault_latch(false);
        wd.observe_reset(true, false);
        assert!(wd.latched(), "no edge: the reset line stayed high");
        // Pulses in window do not clear it.
        pulse(&mut wd, 30, 5, 10);
        assert!(wd.latched());
        // The reset edge after an operator's reset (fault line low, relay open) does.
        wd.observe_reset(false, false);
        wd.observe_reset(true, false);
        assert!(!wd.latched() && !wd.holds_relay_open());
    }

    #[test]
    fn a_trip_with_the_relay_open_does_not_latch() {
        let mut wd = Watchdog::new(2 * MS, 10 * MS, 3);
        pulse(&mut wd, 0, 5, 4);
        assert!(!wd.tripped());
        for ms in 16..40 {
            wd.observe(wd.level(), ms * MS, false);
        }
        assert!(wd.tripped());
        assert!(!wd.latched());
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
