//! What power returning to the arm waits for (ARCHITECTURE.md, safety state and latching): a
//! fresh press of the dead-man ([`DeadmanPress`]) and an arm that has been still for the settle
//! time ([`RestWatch`]), both judged on the supervisor's own raw data.

use ipc_types::MAX_JOINTS;

/// A new press of the dead-man: a release seen on a fresh raw sample, then the dead-man held.
/// A level held throughout (since the supervisor started, since the last enable, since the
/// last fault) is no press.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct DeadmanPress {
    /// The dead-man was seen released (on a fresh raw sample) since it was last held.
    release_seen: bool,
    /// It is held, and this hold began with a press seen by this supervisor.
    pressed: bool,
}

impl DeadmanPress {
    /// Takes one step's dead-man level; `fresh`: the raw stream is fresh (else nothing is
    /// known about the dead-man, and a press must be seen again).
    pub(crate) fn observe(&mut self, fresh: bool, held: bool) {
        if !fresh {
            *self = Self::default();
        } else if held {
            self.pressed |= self.release_seen;
            self.release_seen = false;
        } else {
            self.release_seen = true;
            self.pressed = false;
        }
    }

    /// The press was used (an accepted enable) or no longer counts (a fault): the next enable
    /// needs another.
    pub(crate) fn consume(&mut self) {
        self.pressed = false;
    }

    /// A fresh press is held now.
    pub(crate) fn pressed(&self) -> bool {
        self.pressed
    }
}

/// Whether every joint has been below the rest speed for the settle time, from the
/// supervisor's own smoothed encoder speeds (not the estimator's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RestWatch {
    /// Per joint the last time it was faster than the rest speed, or (from when the raw stream
    /// became fresh) not yet known to be still.
    last_fast_ns: [Option<u64>; MAX_JOINTS],
    speed: [f64; MAX_JOINTS],
    now_ns: u64,
    fresh: bool,
}

impl RestWatch {
    pub(crate) fn new() -> Self {
        Self {
            last_fast_ns: [None; MAX_JOINTS],
            speed: [0.0; MAX_JOINTS],
            now_ns: 0,
            fresh: false,
        }
    }

    /// Takes one step's speeds of the first `n` joints at `now_ns`; `fresh`: the raw stream is
    /// fresh. A stream that becomes fresh starts the settle time of every joint again: nothing
    /// is known of how the arm moved while it was not.
    pub(crate) fn observe(
        &mut self,
        now_ns: u64,
        fresh: bool,
        speed: &[f64; MAX_JOINTS],
        n: usize,
        rest_speed: f64,
    ) {
        // A time base that went back (a restarted plant) restarts the settle time too: times
        // of the old base say nothing about the new one.
        let became_fresh = (fresh && !self.fresh) || now_ns < self.now_ns;
        self.fresh = fresh;
        self.now_ns = now_ns;
        self.speed = *speed;
        for (last, v) in self.last_fast_ns.iter_mut().zip(speed).take(n) {
            if became_fresh || !fresh || v.abs() > rest_speed || !v.is_finite() {
                *last = Some(now_ns);
            }
        }
    }

    /// The joint that moved last within `settle_ns` of the last step, with its speed now (rad/s
    /// or m/s); None: every joint has been still for the settle time.
    pub(crate) fn moving(&self, settle_ns: u64) -> Option<(u32, f64)> {
        let mut latest: Option<(usize, u64)> = None;
        for (j, t) in self.last_fast_ns.iter().enumerate() {
            if let Some(t) = *t
                && self.now_ns.saturating_sub(t) < settle_ns
                && latest.is_none_or(|(_, l)| t > l)
            {
                latest = Some((j, t));
            }
        }
        latest.map(|(j, _)| (j as u32, self.speed[j]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_release_then_a_hold_is_a_press_and_it_is_used_once() {
        let mut p = DeadmanPress::default();
        // Held from the first sample on: no press.
        p.observe(true, true);
        p.observe(true, true);
        assert!(!p.pressed());
        p.observe(true, false);
        assert!(!p.pressed());
        p.observe(true, true);
        assert!(p.pressed());
        p.observe(true, true);
        assert!(p.pressed(), "a press lasts while held");
        p.consume();
        p.observe(true, true);
        assert!(
            !p.pressed(),
            "used by an enable: the level held on is no new press"
        );
        // A stale stream forgets the release.
        p.observe(true, false);
        p.observe(false, false);
        p.observe(true, true);
        assert!(!p.pressed());
    }

    #[test]
    fn a_joint_is_moving_until_it_has_been_below_the_rest_speed_for_the_settle_time() {
        let mut w = RestWatch::new();
        let ms = 1_000_000;
        let mut speed = [0.0; MAX_JOINTS];
        w.observe(ms, true, &speed, 2, 0.035);
        assert_eq!(
            w.moving(500 * ms),
            Some((0, 0.0)),
            "not yet known to be still"
        );
        for k in 2..=501 {
            w.observe(k * ms, true, &speed, 2, 0.035);
        }
        assert_eq!(w.moving(500 * ms), None);
        speed[1] = -0.4;
        w.observe(502 * ms, true, &speed, 2, 0.035);
        assert_eq!(w.moving(500 * ms), Some((1, -0.4)));
        speed[1] = 0.0;
        for k in 503..1002 {
            w.observe(k * ms, true, &speed, 2, 0.035);
            assert_eq!(w.moving(500 * ms), Some((1, 0.0)), "{k}");
        }
        w.observe(1002 * ms, true, &speed, 2, 0.035);
        assert_eq!(w.moving(500 * ms), None);
    }
}
