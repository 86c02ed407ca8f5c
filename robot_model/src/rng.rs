//! splitmix64: the workspace's one small seedable pseudo-random generator, for test inputs,
//! synthetic sensor noise and seeding the plant's noise source.
//!
//! Written here so that a seed's sequence is fixed by this code alone (no dependency whose
//! algorithm could change between versions), and in `robot_model` because it is the lowest
//! crate that every user (the services, their tests, the integration tests) already depends on.

/// splitmix64 (Steele, Lea and Flood's 64-bit mixer over a Weyl sequence).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator whose whole sequence is determined by `seed`.
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1), 53 bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in the open interval (0, 1): never 0, so that its logarithm is finite.
    pub fn uniform_open(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// A standard normal sample (Box-Muller, the cosine branch; two draws per sample).
    pub fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform_open(), self.uniform_open());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::SplitMix64;

    #[test]
    fn the_sequence_is_the_published_splitmix64() {
        // Seed 1234567: the first outputs of the reference implementation (Vigna's
        // splitmix64.c), so a change of the algorithm changes every seeded test's inputs.
        let mut rng = SplitMix64::new(1_234_567);
        assert_eq!(rng.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(rng.next_u64(), 3_203_168_211_198_807_973);
        assert_eq!(rng.next_u64(), 9_817_491_932_198_370_423);
    }

    #[test]
    fn uniform_draws_stay_in_their_intervals() {
        let mut rng = SplitMix64::new(0);
        for _ in 0..10_000 {
            let u = rng.uniform();
            assert!((0.0..1.0).contains(&u));
            let o = rng.uniform_open();
            assert!(o > 0.0 && o < 1.0);
            assert!(rng.gaussian().is_finite());
        }
    }
}
