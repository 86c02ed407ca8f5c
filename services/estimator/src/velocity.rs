//! Joint velocity from the encoder: a finite difference over the actual sample interval,
//! smoothed by a first-order low-pass that is exactly discretised for that interval.

/// Velocity filter of one joint.
#[derive(Debug, Clone, Copy)]
pub(crate) struct VelocityFilter {
    /// Low-pass corner, rad/s.
    cutoff_rad_s: f64,
    /// Intervals longer than this restart the filter, ns.
    reset_gap_ns: u64,
    /// Last good encoder position and its sample time.
    previous: Option<(u64, f64)>,
    /// Filtered velocity, once the filter has a difference to start from.
    filtered: Option<f64>,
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
    ///   longer interval), low-passed with `alpha = 1 - exp(-w_c dt)`; the first difference
    ///   after a restart initialises the filter directly.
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
            None => raw,
            Some(v) => v + (1.0 - (-self.cutoff_rad_s * dt).exp()) * (raw - v),
        };
        self.filtered = Some(next);
        Some(next)
    }
}
