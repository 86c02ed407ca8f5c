//! What one run of a latency variant yields, and how chunks of one variant add up.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::observer::LatencyRecord;

/// One run (or the sum of the chunks) of one variant.
#[derive(Debug, Clone, Default)]
pub struct VariantRun {
    pub record: LatencyRecord,
    /// CPU time per stage over the measurement window, ns.
    pub cpu_ns: BTreeMap<String, u64>,
    /// Wall-clock length of the window the CPU time covers, ns.
    pub window_wall_ns: u64,
    /// Faults the supervisor latched during the window.
    pub faults: u32,
    /// Scheduling policy in effect per stage, as /proc reports it.
    pub realtime: BTreeMap<String, String>,
    /// Runs that went into this one.
    pub chunks: u32,
}

impl VariantRun {
    pub fn merge(&mut self, other: VariantRun) {
        self.record.merge(&other.record);
        for (k, v) in other.cpu_ns {
            *self.cpu_ns.entry(k).or_default() += v;
        }
        self.window_wall_ns += other.window_wall_ns;
        self.faults += other.faults;
        for (k, v) in other.realtime {
            let entry = self.realtime.entry(k).or_insert_with(|| v.clone());
            if *entry != v && !entry.contains(&v) {
                entry.push_str(&format!(" / {v}"));
            }
        }
        self.chunks += other.chunks.max(1);
    }

    /// CPU time per cycle and stage, µs.
    pub fn cpu_us_per_cycle(&self) -> BTreeMap<String, f64> {
        let period = self.record.period_ns.max(1) as f64;
        let cycles = self.window_wall_ns as f64 / period;
        self.cpu_ns
            .iter()
            .map(|(k, ns)| {
                let per = if cycles > 0.0 {
                    *ns as f64 / cycles / 1000.0
                } else {
                    0.0
                };
                (k.clone(), round(per, 2))
            })
            .collect()
    }
}

/// `x` rounded to `digits` decimals (for the report).
pub fn round(x: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (x * f).round() / f
}

/// CPU-time snapshot of named tasks, ns.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CpuSnapshot(pub BTreeMap<String, u64>);

impl CpuSnapshot {
    /// `later - self` per task present in both.
    pub fn delta(&self, later: &CpuSnapshot) -> BTreeMap<String, u64> {
        later
            .0
            .iter()
            .filter_map(|(k, v)| self.0.get(k).map(|b| (k.clone(), v.saturating_sub(*b))))
            .collect()
    }
}
