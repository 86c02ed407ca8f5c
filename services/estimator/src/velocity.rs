//! Joint velocity from the encoder: a finite difference over the actual sample interval,
//! smoothed by a second-order low-pass (two equal first-order stages, critically damped), each
//! stage exactly discretised for that interval.
//!
//! Why second order: the encoder quantises position (ARMin III: 6.3e-5 rad per count on the
//! 1:100 axes), so the finite difference jumps by a count per period (0.063 rad/s at 1 kHz)
//! whenever a count changes. A first-order low-pass passes a fixed fraction of every jump into
//! the next sample (its high-frequency gain on the differentiated noise is flat up to Nyquist),
//! and the controller's velocity gain turns it into current that changes every cycle: at 50 Hz
//! that was 0.3 A rms of cycle-to-cycle current on the 1:100 axes, a vibration the patient
//! feels. A second stage rolls the noise off with another 20 dB/decade, so a count change
//! becomes a smooth bump spread over several periods. The price is phase lag (2 atan(w/w_c) at
//! frequency w, twice one stage's), which the controller's gains are chosen for.

/// Velocity filter of one joint.
#[derive(Debug, Clone, Copy)]
pub(crate) struct VelocityFilter {
    /// Low-pass corner, rad/s.
    cutoff_rad_s: f64,
    /// Intervals longer than this restart the filter, ns.
    reset_gap_ns: u64,
    /// Last good encoder position and its sample time.
    previous: Option<(u64, f64)>,
    /// Output of the first and the second stage, once the filter has a difference to start
    /// from.
    filtered: Option<(f64, f64)>,
}

impl VelocityFilter {
    pub(crate) fn new(cutoff_rad_s: f64, reset_gap_ns: u64) -> Self {
        Self {
            cutoff_rad_s,
            reset_gap_ns,
            previous: None,
            filtered: None,
        }
    }

    /// Feeds a finite encoder position taken at `t_ns`; returns the velocity to publish, or
    /// `None` to keep the last published one.
    ///
    /// - First sample, or a gap longer than the reset gap: the filter restarts and the velocity
    ///   is 0 until the next sample gives a difference (an old state is stale, a difference
    ///   across a long gap is an average, not a velocity).
    /// - Interval <= 0 (a repeated or earlier time stamp): nothing can be differentiated; the
    ///   velocity holds and the next sample is differenced against this one.
    /// - Otherwise: raw difference over the actual interval (so a skipped sample just means a
    ///   longer interval), low-passed by two stages with `alpha = 1 - exp(-w_c dt)` each; the
    ///   first difference after a restart initialises both stages directly.
    pub(crate) fn update(&mut self, t_ns: u64, position: f64) -> Option<f64> {
        let Some((t_prev, q_prev)) = self.previous else {
            self.previous = Some((t_ns, position));
            self.filtered = None;
            return Some(0.0);
        };
        self.previous = Some((t_ns, position));
        if t_ns <= t_prev {
            return None;
        }
        let dt_ns = t_ns - t_prev;
        if dt_ns > self.reset_gap_ns {
            self.filtered = None;
            return Some(0.0);
        }
        let dt = dt_ns as f64 * 1e-9;
        let raw = (position - q_prev) / dt;
        if !raw.is_finite() {
            self.filtered = None;
            return Some(0.0);
        }
        let next = match self.filtered {
            None => (raw, raw),
            Some((v1, v2)) => {
                let alpha = 1.0 - (-self.cutoff_rad_s * dt).exp();
                let v1 = v1 + alpha * (raw - v1);
                (v1, v2 + alpha * (v1 - v2))
            }
        };
        self.filtered = Some(next);
        Some(next.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 1_000_000;
    const CUTOFF_RAD_S: f64 = 2.0 * core::f64::consts::PI * 40.0;
    /// One encoder count of the ARMin III 1:100 axes (1000 counts per motor revolution), rad.
    const COUNT: f64 = 2.0 * core::f64::consts::PI / 100_000.0;

    /// The velocities of `positions` sampled every period, from the first sample on.
    fn run(positions: impl Iterator<Item = f64>) -> Vec<f64> {
        let mut f = VelocityFilter::new(CUTOFF_RAD_S, 20 * PERIOD_NS);
        positions
            .enumerate()
            .filter_map(|(i, q)| f.update(i as u64 * PERIOD_NS, q))
            .collect()
    }

    #[test]
    fn a_speed_step_is_followed_with_the_documented_second_order_bandwidth() {
        // At rest for 50 ms, then 1 rad/s: the finite difference steps from 0 to 1.
        let v = run((0..150).map(|i| (i.max(50) - 50) as f64 * 1e-3));
        let after = |ms: usize| v[50 + ms];
        // Two critically damped stages: 1 - (1 + w t) e^(-w t); it starts slowly (a count
        // change is spread out, not passed on at once) ...
        assert!(after(1) < 0.1, "{}", after(1));
        // ... crosses ~60 % at 2 / w (8 ms at 40 Hz) ...
        assert!((0.5..0.7).contains(&after(8)), "{}", after(8));
        // ... and is within 1 % after 30 ms, without overshoot.
        assert!((after(30) - 1.0).abs() < 0.01, "{}", after(30));
        assert!(v.iter().all(|x| *x <= 1.0 + 1e-9));
    }

    #[test]
    fn a_quantised_slow_ramp_gives_a_smooth_estimate_of_its_slope() {
        // 0.05 rad/s: a count every 1.26 ms, so the finite difference jumps between 0 and
        // 0.063 rad/s from one sample to the next.
        let slope = 0.05;
        let v = run((0..2000).map(|i| (slope * i as f64 * 1e-3 / COUNT).round() * COUNT));
        let settled = &v[200..];
        let worst = settled
            .iter()
            .map(|x| (x - slope).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.005, "off the slope by {worst} rad/s");
        // Cycle-to-cycle change: what the controller's velocity gain turns into current.
        let change = (settled
            .windows(2)
            .map(|w| (w[1] - w[0]).powi(2))
            .sum::<f64>()
            / (settled.len() - 1) as f64)
            .sqrt();
        // A single 50 Hz stage gives ~0.008 rad/s here (40 x the 1.5 % of a count per cycle).
        assert!(change < 0.002, "changes by {change} rad/s rms per cycle");
    }
}
