//! The seam between each service's cycle and whatever carries its samples.
//!
//! A service's loop (`io::cycle::run`, `estimator::cycle::run`, ...) lives in the service's
//! library and talks only to the traits here: it receives through [`RxPort`]s, publishes
//! through [`TxPort`]s and keeps time by a [`Clock`]. The transports are implementations of
//! them: iceoryx2 in `service_common` (the real stack), in-process queues and Unix sockets in
//! the benchmark (variants b and c run the services' own loops), and [`memory`] for unit tests,
//! where time is simulated and every wait is deterministic.
//!
//! The traits are object safe: a cycle takes `&dyn RxPort<T>`, so one compiled loop serves
//! every transport, and a wrapper (fault injection, say) is just another port.

use std::time::Duration;

use anyhow::Result;

pub mod memory;

/// The receiving end of one topic for one consumer.
pub trait RxPort<T: Copy> {
    /// Waits up to `timeout` for a sample; true if one is ready to drain. A zero timeout only
    /// looks.
    fn wait(&self, timeout: Duration) -> Result<bool>;
    /// Calls `f` with every sample received since the last call, oldest first; returns how
    /// many.
    fn drain(&self, f: &mut dyn FnMut(&T)) -> Result<usize>;
    /// Drains and returns the newest sample, if any arrived.
    fn latest(&self) -> Result<Option<T>> {
        let mut newest = None;
        self.drain(&mut |v| newest = Some(*v))?;
        Ok(newest)
    }
}

/// The sending end of one topic, delivering to every consumer. Never blocks on a slow or
/// stopped consumer.
pub trait TxPort<T> {
    fn send(&self, value: &T) -> Result<()>;
}

/// A port in a `#[derive(Debug)]` struct of ports shows as what it is, not what it holds.
impl<T: Copy> std::fmt::Debug for dyn RxPort<T> + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RxPort")
    }
}

impl<T> std::fmt::Debug for dyn TxPort<T> + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TxPort")
    }
}

/// The time a cycle keeps its deadlines by: CLOCK_MONOTONIC in a service, simulated time in a
/// unit test. Sample timestamps are on the same clock in real-time mode (plant time in
/// lockstep, where deadlines are wall-clock timeouts instead).
pub trait Clock {
    fn now_ns(&self) -> u64;
    /// Returns at or after `t_ns` (at once if it has passed).
    fn sleep_until_ns(&self, t_ns: u64);
}

/// What a process around a cycle adds to it: the stop signal, and the hooks where a service
/// reports its presence and takes fault-injection requests. Every hook but [`Shell::stop`] does
/// nothing by default, as in the benchmark.
pub trait Shell {
    /// True once the loop must end (SIGTERM in a service, the end of a benchmark window).
    fn stop(&self) -> bool;
    /// Once per loop iteration, before the wait: the process is alive (systemd's watchdog).
    fn tick(&mut self) {}
    /// Serves pending fault-injection requests (simulation only).
    fn fault_requests(&mut self) -> Result<()> {
        Ok(())
    }
    /// True if an injected hang was due at cycle time `t_ns`: the shell has hung until told to
    /// stop, and the loop ends.
    fn hung_at(&mut self, _t_ns: u64) -> bool {
        false
    }
}

/// How long a loop waits for its input before it looks at [`Shell::stop`] again, and the
/// longest a service goes without [`Shell::tick`] while its producer is gone.
pub const IDLE_WAIT: Duration = Duration::from_millis(100);

/// The deadline of a wait for this cycle's inputs: `budget_ns` after the sample instant in real
/// time; in lockstep, where sample times are plant time, a wall-clock timeout from now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputDeadline {
    /// Real time: the input is late `budget_ns` after the cycle's sample instant.
    AfterSample { budget_ns: u64 },
    /// Lockstep: wait up to `timeout_ns` of wall-clock time (only a gone process is that slow).
    Timeout { timeout_ns: u64 },
}

impl InputDeadline {
    /// The deadline on `clock` for the cycle sampled at `cycle_t_ns`.
    pub fn at(self, cycle_t_ns: u64, clock: &dyn Clock) -> u64 {
        match self {
            InputDeadline::AfterSample { budget_ns } => cycle_t_ns.saturating_add(budget_ns),
            InputDeadline::Timeout { timeout_ns } => clock.now_ns().saturating_add(timeout_ns),
        }
    }

    /// The deadline of the cycle after the one sampled at `cycle_t_ns`, if it is known before
    /// that cycle begins: in real time, one period later, but never later than a period after
    /// `now_ns` (a time base stamped ahead of the clock does not stretch a wait); in lockstep,
    /// where the next cycle begins whenever the plant has its outputs, it is not known.
    pub fn of_next_cycle(self, cycle_t_ns: u64, period_ns: u64, now_ns: u64) -> Option<u64> {
        match self {
            InputDeadline::AfterSample { budget_ns } => Some(
                cycle_t_ns
                    .min(now_ns)
                    .saturating_add(period_ns)
                    .saturating_add(budget_ns),
            ),
            InputDeadline::Timeout { .. } => None,
        }
    }
}

/// Calls `gather` until it reports the cycle's inputs complete, `deadline_ns` on `clock` has
/// passed or `shell.stop()`; between two calls, `wait` blocks for at most the time left (on the
/// port whose sample is expected next). The one gathering loop of every cycle that waits for
/// its inputs with a deadline: io for the command, the supervisor for raw, estimate and
/// command, the lockstep plant for the outputs.
pub fn gather_until(
    deadline_ns: u64,
    clock: &dyn Clock,
    shell: &dyn Shell,
    mut gather: impl FnMut() -> Result<bool>,
    mut wait: impl FnMut(Duration) -> Result<bool>,
) -> Result<()> {
    loop {
        let complete = gather()?;
        let now = clock.now_ns();
        if complete || now >= deadline_ns || shell.stop() {
            return Ok(());
        }
        wait(Duration::from_nanos(deadline_ns - now))?;
    }
}

#[cfg(test)]
mod tests {
    use super::InputDeadline;

    const PERIOD: u64 = 1_000_000;

    #[test]
    fn the_next_cycles_deadline_is_known_in_real_time_and_never_stretched_by_the_time_base() {
        let real_time = InputDeadline::AfterSample { budget_ns: 700_000 };
        let t = 5_000_000_000;
        assert_eq!(
            real_time.of_next_cycle(t, PERIOD, t + 200_000),
            Some(t + PERIOD + 700_000)
        );
        // A tick stamped a second ahead of the clock: one period and the budget from now.
        assert_eq!(
            real_time.of_next_cycle(t + 1_000_000_000, PERIOD, t),
            Some(t + PERIOD + 700_000)
        );
        let lockstep = InputDeadline::Timeout {
            timeout_ns: 100_000_000,
        };
        assert_eq!(lockstep.of_next_cycle(t, PERIOD, t), None);
    }
}
