//! Percentiles of latency samples (nearest rank), in microseconds.

use serde::Serialize;

/// Summary of a latency distribution, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
    pub n: usize,
}

/// Nearest-rank percentile `q` (0..1] of sorted values.
fn rank(sorted: &[u32], q: f64) -> u32 {
    let n = sorted.len();
    let k = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
    sorted[k]
}

/// The percentiles of `samples_ns`; None if there are none.
pub fn percentiles(samples_ns: &[u32]) -> Option<Percentiles> {
    if samples_ns.is_empty() {
        return None;
    }
    let mut sorted = samples_ns.to_vec();
    sorted.sort_unstable();
    let us = |ns: u32| f64::from(ns) / 1000.0;
    let sum: f64 = sorted.iter().map(|v| f64::from(*v)).sum();
    Some(Percentiles {
        p50: us(rank(&sorted, 0.50)),
        p99: us(rank(&sorted, 0.99)),
        p999: us(rank(&sorted, 0.999)),
        max: us(sorted[sorted.len() - 1]),
        mean: sum / sorted.len() as f64 / 1000.0,
        n: sorted.len(),
    })
}

/// Percentiles of a histogram of whole microseconds (`counts[us]`), as cyclictest reports it.
/// `overflow`: samples beyond the last bucket (counted at `max_us`).
pub fn histogram_percentiles(counts: &[u64], overflow: u64, max_us: f64) -> Option<Percentiles> {
    let total: u64 = counts.iter().sum::<u64>() + overflow;
    if total == 0 {
        return None;
    }
    let at = |q: f64| -> f64 {
        let target = ((q * total as f64).ceil() as u64).clamp(1, total);
        let mut seen = 0;
        for (us, c) in counts.iter().enumerate() {
            seen += c;
            if seen >= target {
                return us as f64;
            }
        }
        max_us
    };
    let sum: f64 = counts
        .iter()
        .enumerate()
        .map(|(us, c)| us as f64 * *c as f64)
        .sum::<f64>()
        + overflow as f64 * max_us;
    Some(Percentiles {
        p50: at(0.5),
        p99: at(0.99),
        p999: at(0.999),
        max: max_us,
        mean: sum / total as f64,
        n: total as usize,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles_of_a_known_set() {
        let samples: Vec<u32> = (1..=1000).map(|i| i * 1000).collect();
        let p = percentiles(&samples).expect("samples");
        assert_eq!(p.p50, 500.0);
        assert_eq!(p.p99, 990.0);
        assert_eq!(p.p999, 999.0);
        assert_eq!(p.max, 1000.0);
        assert_eq!(p.n, 1000);
        assert!((p.mean - 500.5).abs() < 1e-9);
        assert!(percentiles(&[]).is_none());
    }

    #[test]
    fn histogram_percentiles_find_the_bucket() {
        let mut counts = vec![0u64; 100];
        counts[10] = 90;
        counts[50] = 9;
        counts[99] = 1;
        let p = histogram_percentiles(&counts, 0, 99.0).expect("counts");
        assert_eq!(p.p50, 10.0);
        assert_eq!(p.p99, 50.0);
        assert_eq!(p.p999, 99.0);
        assert_eq!(p.max, 99.0);
    }
}
