//! Paced lockstep: when the next cycle may start on the wall clock, and how fast simulated time
//! actually ran. Pure: every wall-clock time is an argument, so the rule is unit-tested.
//!
//! The plant advances one period only when every service has answered (lockstep), and then
//! waits until the wall clock reaches `anchor_wall + (plant_time - anchor_plant) / factor`. It
//! never runs ahead of that line. A host stall puts it behind the line; a short lag (up to
//! [`Pacer::MAX_CATCH_UP_NS`]) is made up by not sleeping, a longer one moves the anchor to now,
//! so that simulated time slows down during a stall instead of racing afterwards — as a
//! simulation on a published clock behaves. Nothing in the stack's safety logic depends on it:
//! that all runs in plant time.

/// Decides when the next lockstep cycle may start.
#[derive(Debug, Clone)]
pub struct Pacer {
    factor: f64,
    anchor_wall_ns: u64,
    anchor_plant_ns: u64,
    /// Times the anchor was moved because the plant fell too far behind.
    pub stalls: u64,
}

impl Pacer {
    /// How far behind the wall clock the plant may fall and still catch up by running flat out;
    /// beyond it the anchor moves. A few cycles of jitter are absorbed, a stall is not replayed
    /// at high speed.
    pub const MAX_CATCH_UP_NS: u64 = 20_000_000;

    /// A pacer for `factor` simulated seconds per wall second (> 0), anchored at plant time
    /// `plant_ns` = wall time `wall_ns`.
    pub fn new(factor: f64, plant_ns: u64, wall_ns: u64) -> Self {
        Self {
            factor,
            anchor_wall_ns: wall_ns,
            anchor_plant_ns: plant_ns,
            stalls: 0,
        }
    }

    /// The wall-clock time at which plant time `plant_ns` is due.
    pub fn due_wall_ns(&self, plant_ns: u64) -> u64 {
        let plant_elapsed = plant_ns.saturating_sub(self.anchor_plant_ns) as f64;
        self.anchor_wall_ns + (plant_elapsed / self.factor) as u64
    }

    /// The wall-clock time to sleep until before the cycle at plant time `plant_ns` starts, given
    /// the wall clock now: `None` when it is due already (and the plant may go on at once).
    pub fn wake_at(&mut self, plant_ns: u64, wall_now_ns: u64) -> Option<u64> {
        let due = self.due_wall_ns(plant_ns);
        if due > wall_now_ns {
            return Some(due);
        }
        if wall_now_ns - due > Self::MAX_CATCH_UP_NS {
            // A stall: carry on from here at the configured pace.
            self.anchor_wall_ns = wall_now_ns;
            self.anchor_plant_ns = plant_ns;
            self.stalls += 1;
        }
        None
    }
}

/// Simulated seconds per wall second, over windows of [`RateMeter::WINDOW_NS`] of wall time.
#[derive(Debug, Clone, Default)]
pub struct RateMeter {
    start: Option<(u64, u64)>,
    factor: f64,
}

impl RateMeter {
    /// The window the achieved factor is measured over: one second of wall time.
    pub const WINDOW_NS: u64 = 1_000_000_000;

    /// Observes plant time `plant_ns` at wall time `wall_ns`; returns the factor of the last
    /// complete window (0 until one is complete).
    pub fn observe(&mut self, plant_ns: u64, wall_ns: u64) -> f64 {
        match self.start {
            None => self.start = Some((plant_ns, wall_ns)),
            Some((p0, w0)) if wall_ns.saturating_sub(w0) >= Self::WINDOW_NS => {
                self.factor = plant_ns.saturating_sub(p0) as f64 / (wall_ns - w0) as f64;
                self.start = Some((plant_ns, wall_ns));
            }
            Some(_) => {}
        }
        self.factor
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_plant_never_starts_a_cycle_before_the_wall_clock_allows_it() {
        // Factor 1, anchored at plant 0 = wall 1000 ms; cycles 1 ms apart, the machine
        // answering instantly: every cycle waits for its due time and none is early.
        let mut pacer = Pacer::new(1.0, 0, 1000 * MS);
        let mut wall = 1000 * MS;
        for n in 1..=2000u64 {
            let plant = n * MS;
            if let Some(at) = pacer.wake_at(plant, wall) {
                assert!(at > wall);
                wall = at;
            }
            assert!(
                wall >= 1000 * MS + plant,
                "cycle {n} started at wall {wall} before it was due"
            );
        }
        assert_eq!(wall, 1000 * MS + 2000 * MS);
        assert_eq!(pacer.stalls, 0);
    }

    #[test]
    fn other_factors_scale_the_wall_time() {
        let pacer = Pacer::new(2.0, 0, 0);
        assert_eq!(pacer.due_wall_ns(1000 * MS), 500 * MS);
        let slow = Pacer::new(0.5, 0, 0);
        assert_eq!(slow.due_wall_ns(1000 * MS), 2000 * MS);
    }

    #[test]
    fn a_short_lag_is_made_up_and_a_stall_slows_simulated_time_down() {
        let mut pacer = Pacer::new(1.0, 0, 0);
        // 5 ms behind: no sleep, no re-anchoring; the next cycles catch up.
        assert_eq!(pacer.wake_at(10 * MS, 15 * MS), None);
        assert_eq!(pacer.stalls, 0);
        assert_eq!(pacer.wake_at(11 * MS, 15 * MS), None);
        // A 300 ms stall: the anchor moves, the plant does not race to make it up...
        assert_eq!(pacer.wake_at(12 * MS, 312 * MS), None);
        assert_eq!(pacer.stalls, 1);
        // ...and from now on runs at the configured pace again, never ahead of the wall clock.
        assert_eq!(pacer.wake_at(13 * MS, 312 * MS), Some(313 * MS));
    }

    #[test]
    fn the_meter_reports_the_factor_of_each_complete_window() {
        let mut meter = RateMeter::default();
        assert_eq!(meter.observe(0, 0), 0.0);
        assert_eq!(
            meter.observe(400 * MS, 900 * MS),
            0.0,
            "window not complete"
        );
        let f = meter.observe(500 * MS, 1000 * MS);
        assert!((f - 0.5).abs() < 1e-12, "{f}");
        let f = meter.observe(2500 * MS, 2000 * MS);
        assert!((f - 2.0).abs() < 1e-12, "{f}");
    }
}
