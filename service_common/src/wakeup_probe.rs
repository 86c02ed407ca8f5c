//! How late this machine wakes a real-time thread: a short in-process cyclictest, so that the
//! operator learns before the first stop whether the host can hold the staleness budget at all.
//!
//! The probe sleeps to absolute deadlines one cycle period apart (CLOCK_MONOTONIC), at whatever
//! scheduling the calling thread has, and records how late each wake-up came. exoctl runs it in
//! a process of its own with io's real-time settings before it starts a stack (`exoctl probe`),
//! not in the services at their start: there the stages share one CPU while the others lock and
//! fault in their memory, and the probe measured that start-up rather than the machine. It never
//! refuses anything: the figures are reported, and the stack's checks stay as they are. A stall
//! the probe saw is a stall the supervisor will see during a run, and a stop for it is the
//! correct reaction.

use std::time::Duration;

use crate::{monotonic_ns, sleep_until_ns};

/// What one probe measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WakeupProbe {
    /// Wake-ups measured.
    pub wakeups: u32,
    /// How long the probe ran, ns.
    pub duration_ns: u64,
    /// Median lateness of a wake-up, ns.
    pub p50_late_ns: u64,
    /// 99th percentile of the lateness, ns.
    pub p99_late_ns: u64,
    /// Largest lateness, ns.
    pub max_late_ns: u64,
    /// Wake-ups later than the staleness budget the probe was judged against.
    pub over_budget: u32,
    /// The budget: how long a stream may go without a new sample before it counts as stale, ns.
    pub budget_ns: u64,
}

/// How the probe's figures compare with the staleness budget.
/// Ordered from the best to the worst, so that two verdicts can be compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ProbeVerdict {
    /// Every wake-up came well inside the budget (at most half of it late).
    WithinBudget,
    /// Some wake-up came more than half the budget late: a longer stall during a run is likely.
    CloseToBudget,
    /// Some wake-up came later than the budget: expect stops for stale streams.
    OverBudget,
}

impl ProbeVerdict {
    /// The verdict on a largest lateness of `late_ns` against the staleness budget `budget_ns`.
    pub fn of(late_ns: u64, budget_ns: u64) -> Self {
        if late_ns > budget_ns {
            Self::OverBudget
        } else if late_ns > budget_ns / 2 {
            Self::CloseToBudget
        } else {
            Self::WithinBudget
        }
    }
}

impl WakeupProbe {
    /// Summarises the measured lateness of each wake-up (ns; reordered in place).
    pub fn from_lateness(lateness_ns: &mut [u64], duration_ns: u64, budget_ns: u64) -> Self {
        lateness_ns.sort_unstable();
        let quantile = |q: f64| -> u64 {
            if lateness_ns.is_empty() {
                return 0;
            }
            let i = ((lateness_ns.len() - 1) as f64 * q).round() as usize;
            lateness_ns[i.min(lateness_ns.len() - 1)]
        };
        Self {
            wakeups: u32::try_from(lateness_ns.len()).unwrap_or(u32::MAX),
            duration_ns,
            p50_late_ns: quantile(0.5),
            p99_late_ns: quantile(0.99),
            max_late_ns: lateness_ns.last().copied().unwrap_or(0),
            over_budget: u32::try_from(lateness_ns.iter().filter(|l| **l > budget_ns).count())
                .unwrap_or(u32::MAX),
            budget_ns,
        }
    }

    /// The verdict against the budget.
    pub fn verdict(&self) -> ProbeVerdict {
        ProbeVerdict::of(self.max_late_ns, self.budget_ns)
    }

    /// One sentence for the operator, e.g. "this machine woke up to 2.7 ms late in 2.0 s
    /// (median 0.02 ms, p99 0.09 ms); streams are judged stale after 3.0 ms: expect stops, and
    /// they are correct".
    pub fn describe(&self) -> String {
        let ms = |ns: u64| ns as f64 * 1e-6;
        let judgement = match self.verdict() {
            ProbeVerdict::WithinBudget => "well within that",
            ProbeVerdict::CloseToBudget => {
                "close to that: a longer stall during the run would stop the robot, correctly"
            }
            ProbeVerdict::OverBudget => "expect stops, and they are correct",
        };
        format!(
            "this machine woke up to {:.2} ms late in {:.1} s (median {:.3} ms, p99 {:.3} ms, \
             {} of {} wake-ups over the budget); streams are judged stale after {:.1} ms: {judgement}",
            ms(self.max_late_ns),
            self.duration_ns as f64 * 1e-9,
            ms(self.p50_late_ns),
            ms(self.p99_late_ns),
            self.over_budget,
            self.wakeups,
            ms(self.budget_ns),
        )
    }
}

/// Sleeps to deadlines `period_ns` apart for `duration` and measures each wake-up's lateness.
pub fn measure(duration: Duration, period_ns: u64, budget_ns: u64) -> WakeupProbe {
    let period_ns = period_ns.max(1);
    let n = (duration.as_nanos() / u128::from(period_ns)).clamp(1, 1_000_000) as usize;
    let mut lateness = Vec::with_capacity(n);
    let start = monotonic_ns();
    let mut deadline = start;
    for _ in 0..n {
        deadline += period_ns;
        sleep_until_ns(deadline);
        lateness.push(monotonic_ns().saturating_sub(deadline));
    }
    let elapsed = monotonic_ns().saturating_sub(start);
    WakeupProbe::from_lateness(&mut lateness, elapsed, budget_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_takes_percentiles_and_counts_what_is_over_budget() {
        let mut late: Vec<u64> = (1..=100).map(|i| i * 10_000).collect();
        late.push(2_700_000);
        let p = WakeupProbe::from_lateness(&mut late, 2_000_000_000, 3_000_000);
        assert_eq!(p.wakeups, 101);
        assert_eq!(p.max_late_ns, 2_700_000);
        assert_eq!(p.p50_late_ns, 510_000);
        assert_eq!(p.p99_late_ns, 1_000_000);
        assert_eq!(p.over_budget, 0);
        assert_eq!(p.verdict(), ProbeVerdict::CloseToBudget);
        let text = p.describe();
        assert!(
            text.starts_with("this machine woke up to 2.70 ms late in 2.0 s"),
            "{text}"
        );
        assert!(
            text.contains("streams are judged stale after 3.0 ms: close to that"),
            "{text}"
        );
    }

    #[test]
    fn a_wake_up_later_than_the_budget_predicts_stops() {
        let mut late = vec![20_000, 30_000, 4_500_000];
        let p = WakeupProbe::from_lateness(&mut late, 1_000_000_000, 3_000_000);
        assert_eq!(p.over_budget, 1);
        assert_eq!(p.verdict(), ProbeVerdict::OverBudget);
        assert!(p.describe().ends_with("expect stops, and they are correct"));
        let mut quiet = vec![20_000, 30_000, 100_000];
        let q = WakeupProbe::from_lateness(&mut quiet, 1_000_000_000, 3_000_000);
        assert_eq!(q.verdict(), ProbeVerdict::WithinBudget);
        assert!(q.describe().ends_with("well within that"));
    }

    #[test]
    fn verdicts_are_ordered_from_the_best_to_the_worst() {
        assert_eq!(
            ProbeVerdict::of(1_500_000, 3_000_000),
            ProbeVerdict::WithinBudget
        );
        assert_eq!(
            ProbeVerdict::of(1_500_001, 3_000_000),
            ProbeVerdict::CloseToBudget
        );
        assert_eq!(
            ProbeVerdict::of(3_000_001, 3_000_000),
            ProbeVerdict::OverBudget
        );
        assert!(ProbeVerdict::WithinBudget < ProbeVerdict::CloseToBudget);
        assert!(ProbeVerdict::CloseToBudget < ProbeVerdict::OverBudget);
    }

    #[test]
    fn an_empty_probe_reports_zeros() {
        let p = WakeupProbe::from_lateness(&mut [], 0, 3_000_000);
        assert_eq!(p.wakeups, 0);
        assert_eq!(p.max_late_ns, 0);
    }

    #[test]
    fn a_measurement_sleeps_to_every_deadline() {
        // 20 wake-ups 1 ms apart: it never wakes before a deadline, so it takes at least 20 ms.
        let p = measure(Duration::from_millis(20), 1_000_000, 3_000_000);
        assert_eq!(p.wakeups, 20);
        assert!(p.duration_ns >= 20_000_000, "{p:?}");
        assert!(p.p50_late_ns <= p.p99_late_ns && p.p99_late_ns <= p.max_late_ns);
    }
}
