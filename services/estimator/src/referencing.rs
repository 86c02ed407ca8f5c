//! Absolute referencing at start: averages the potentiometers and the relative encoders over a
//! window in which every joint is still, giving the encoder offset.

use ipc_types::{JointArray, MAX_JOINTS};

/// What a referencing window must satisfy.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ReferencingLimits {
    /// Window length by header time, ns.
    pub window_ns: u64,
    /// Samples the window must contain at least.
    pub min_samples: u64,
    /// Largest encoder spread in the window (joint still), rad.
    pub max_encoder_spread_rad: f64,
    /// Largest potentiometer spread per joint (pot quiet and still), rad.
    pub max_pot_spread_rad: JointArray,
}

/// Running statistics of the current referencing window.
#[derive(Debug, Clone)]
pub(crate) struct Referencing {
    dof: usize,
    limits: ReferencingLimits,
    start_ns: u64,
    count: u64,
    sum_pot: JointArray,
    sum_enc: JointArray,
    min_pot: JointArray,
    max_pot: JointArray,
    min_enc: JointArray,
    max_enc: JointArray,
}

impl Referencing {
    pub(crate) fn new(dof: usize, limits: ReferencingLimits) -> Self {
        let zero = [0.0; MAX_JOINTS];
        Self {
            dof,
            limits,
            start_ns: 0,
            count: 0,
            sum_pot: zero,
            sum_enc: zero,
            min_pot: zero,
            max_pot: zero,
            min_enc: zero,
            max_enc: zero,
        }
    }

    /// Discards the current window; the next sample starts a new one.
    pub(crate) fn restart(&mut self) {
        self.count = 0;
    }

    /// Adds one sample. Returns the offsets (pot mean - encoder mean per joint; zero beyond the
    /// robot's joints) once a complete window of still joints has been seen.
    pub(crate) fn add(
        &mut self,
        t_ns: u64,
        enc: &JointArray,
        pot: &JointArray,
    ) -> Option<JointArray> {
        let n = self.dof;
        if !(enc[..n].iter().all(|v| v.is_finite()) && pot[..n].iter().all(|v| v.is_finite())) {
            self.restart();
            return None;
        }
        if self.count > 0 && t_ns < self.start_ns {
            // Time went backwards: whatever we averaged belongs to another time line.
            self.restart();
        }
        if self.count > 0 && !self.still_with(enc, pot) {
            // Something moved (or a pot is noisy): start again with this sample, so that the
            // window ends as soon as the arm has been still long enough.
            self.restart();
        }
        if self.count == 0 {
            self.start_ns = t_ns;
            self.sum_pot = [0.0; MAX_JOINTS];
            self.sum_enc = [0.0; MAX_JOINTS];
            self.min_pot = *pot;
            self.max_pot = *pot;
            self.min_enc = *enc;
            self.max_enc = *enc;
        }
        for j in 0..n {
            self.sum_pot[j] += pot[j];
            self.sum_enc[j] += enc[j];
            self.min_pot[j] = self.min_pot[j].min(pot[j]);
            self.max_pot[j] = self.max_pot[j].max(pot[j]);
            self.min_enc[j] = self.min_enc[j].min(enc[j]);
            self.max_enc[j] = self.max_enc[j].max(enc[j]);
        }
        self.count += 1;
        if self.count < self.limits.min_samples || t_ns - self.start_ns < self.limits.window_ns {
            return None;
        }
        let mut offset = [0.0; MAX_JOINTS];
        let count = self.count as f64;
        for j in 0..n {
            offset[j] = self.sum_pot[j] / count - self.sum_enc[j] / count;
        }
        if offset.iter().all(|v| v.is_finite()) {
            Some(offset)
        } else {
            self.restart();
            None
        }
    }

    /// True if adding this sample keeps every joint's spreads within the limits.
    fn still_with(&self, enc: &JointArray, pot: &JointArray) -> bool {
        (0..self.dof).all(|j| {
            let enc_spread = self.max_enc[j].max(enc[j]) - self.min_enc[j].min(enc[j]);
            let pot_spread = self.max_pot[j].max(pot[j]) - self.min_pot[j].min(pot[j]);
            enc_spread <= self.limits.max_encoder_spread_rad
                && pot_spread <= self.limits.max_pot_spread_rad[j]
        })
    }
}
