//! The machine's floor: cyclictest's wake-up latency of a SCHED_FIFO thread on an
//! absolute-deadline timer at the cycle rate (Debian package rt-tests), run in the same
//! interleaving as the variants, so every latency figure can be read against what one wake-up
//! costs on this machine.

use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};

use crate::stats::{Percentiles, histogram_percentiles};

/// Histogram range of cyclictest, µs (later wake-ups count as overflows).
const HISTOGRAM_US: usize = 20_000;

/// The cyclictest binary, if installed.
pub fn cyclictest() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join("cyclictest"))
        .find(|p| p.is_file())
}

/// A cyclictest histogram: counts per whole µs, overflows and the maximum.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Histogram {
    pub counts: Vec<u64>,
    pub overflows: u64,
    pub max_us: f64,
}

impl Histogram {
    pub fn merge(&mut self, other: &Histogram) {
        if self.counts.len() < other.counts.len() {
            self.counts.resize(other.counts.len(), 0);
        }
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.overflows += other.overflows;
        self.max_us = self.max_us.max(other.max_us);
    }

    pub fn percentiles(&self) -> Option<Percentiles> {
        histogram_percentiles(&self.counts, self.overflows, self.max_us)
    }

    /// The share of wake-ups later than io's output deadline at `rate_hz` (0.9 period): what
    /// the machine alone does to a deadline-miss rate. None without samples.
    pub fn late_fraction(&self, rate_hz: u64) -> Option<f64> {
        let deadline_us = (900_000 / rate_hz.max(1)) as usize;
        let total: u64 = self.counts.iter().sum::<u64>() + self.overflows;
        let late: u64 = self.counts.iter().skip(deadline_us).sum::<u64>() + self.overflows;
        (total > 0).then(|| late as f64 / total as f64)
    }
}

/// A rate is sustained by the fair criterion when the stack misses at most this many times as
/// many deadlines as the bare timer is late for at the same deadline, in the same run.
pub const FAIR_MISS_FACTOR: f64 = 2.0;

/// The fair criterion: `miss_rate` at most [`FAIR_MISS_FACTOR`] times the bare timer's late
/// fraction at the same deadline.
pub fn sustained_against_floor(miss_rate: f64, timer_late_fraction: f64) -> bool {
    miss_rate <= FAIR_MISS_FACTOR * timer_late_fraction
}

/// Parses cyclictest's `-q -h` output.
pub fn parse(text: &str) -> Histogram {
    let mut h = Histogram {
        counts: vec![0; HISTOGRAM_US],
        ..Default::default()
    };
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            if let Some(v) = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
            {
                h.max_us = h.max_us.max(v as f64);
            }
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            h.overflows += rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
        } else if !line.starts_with('#') {
            let mut parts = line.split_whitespace();
            if let (Some(us), Some(count)) = (parts.next(), parts.next())
                && let (Ok(us), Ok(count)) = (us.parse::<usize>(), count.parse::<u64>())
                && us < h.counts.len()
            {
                h.counts[us] += count;
            }
        }
    }
    h
}

/// Runs cyclictest for `seconds` at `rate_hz` with the plant's SCHED_FIFO priority.
pub fn run(
    binary: &std::path::Path,
    rate_hz: u64,
    seconds: u64,
    priority: u64,
) -> Result<Histogram> {
    let interval_us = 1_000_000 / rate_hz.max(1);
    let out = Command::new(binary)
        .args(["-m", "-q", "-t", "1"])
        .args(["-p", &priority.to_string()])
        .args(["-i", &interval_us.to_string()])
        .args(["-D", &format!("{seconds}s")])
        .args(["-h", &HISTOGRAM_US.to_string()])
        .stdin(Stdio::null())
        .output()
        .context("running cyclictest")?;
    if !out.status.success() {
        bail!(
            "cyclictest failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(parse(&String::from_utf8_lossy(&out.stdout)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cyclictest_histogram_output() {
        let text = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n000008 000009\n000010 000090\n\
                    001900 000001\n# Total: 000000100\n# Min Latencies: 00008\n\
                    # Avg Latencies: 00020\n# Max Latencies: 01900\n# Histogram Overflows: 00002\n";
        let h = parse(text);
        assert_eq!(h.counts[8], 9);
        assert_eq!(h.counts[10], 90);
        assert_eq!(h.counts[1900], 1);
        assert_eq!(h.overflows, 2);
        assert_eq!(h.max_us, 1900.0);
        let p = h.percentiles().expect("samples");
        assert_eq!(p.p50, 10.0);
        assert_eq!(p.n, 102);
        // 1 kHz: the deadline is 900 us; the 1900 us wake-up and both overflows are late.
        assert_eq!(h.late_fraction(1000), Some(3.0 / 102.0));
        // 500 Hz: 1800 us; the same three.
        assert_eq!(h.late_fraction(500), Some(3.0 / 102.0));
        // 100 Hz: 9 ms; only the overflows.
        assert_eq!(h.late_fraction(100), Some(2.0 / 102.0));
        assert_eq!(Histogram::default().late_fraction(1000), None);
    }

    #[test]
    fn the_fair_criterion_allows_twice_the_timers_lateness_and_nothing_on_a_perfect_timer() {
        assert!(sustained_against_floor(2e-3, 1e-3));
        assert!(!sustained_against_floor(2.1e-3, 1e-3));
        assert!(sustained_against_floor(0.0, 0.0));
        assert!(!sustained_against_floor(1e-6, 0.0));
    }
}
