//! Fault reaction in real time: SIGKILL of a service while the arm moves, measured from the
//! kill (CLOCK_MONOTONIC, just before the signal) to the plant time stamp of the first
//! ground-truth sample without motor power — both on CLOCK_MONOTONIC in a real-time run.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Result;
use exoctl::stack::{ProcessSignal, SIM_SERVICES, Stack};
use service_common::monotonic_ns;

use crate::deployment;
use crate::driver::Driver;

/// How long the stack may take to be enabled and moving again after a kill.
const RECOVERY: Duration = Duration::from_secs(30);
/// How long after a kill power must be gone for the sample to count.
const POWER_OFF: Duration = Duration::from_secs(3);

/// The kills of one service.
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub service: String,
    pub reaction_ms: Vec<f64>,
    /// Kills that gave no figure, and why.
    pub failures: Vec<String>,
}

/// Operates the stack until `ready` holds or `timeout`.
fn operate_until(
    driver: &mut Driver,
    stack: &mut Stack,
    timeout: Duration,
    ready: impl Fn(&Driver, &Stack) -> bool,
) -> Result<bool> {
    let started = Instant::now();
    while started.elapsed() < timeout {
        driver.operate()?;
        driver.drain_truth(|_| {})?;
        let _ = stack.supervise();
        if ready(driver, stack) {
            return Ok(true);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(false)
}

/// `repeats` kills of `service` on one real-time stack (each after the operator has
/// re-enabled and the arm is moving again).
pub fn series(source: &Path, bin_dir: &Path, service: &str, repeats: usize) -> Result<Series> {
    let dep = deployment::new(source, "react", false, &[])?;
    let mut stack = dep.start_stack(bin_dir, &SIM_SERVICES, &[])?;
    let mut driver = Driver::open(&dep.loaded, true)?;
    let mut out = Series {
        service: service.to_string(),
        ..Default::default()
    };
    let mut failed_in_a_row = 0;
    // A kill that gives no figure (the stack was not ready, or an unrelated fault had already
    // cut power) is tried again, a few times at most.
    let attempts = repeats + (repeats / 4).max(3);
    for _ in 0..attempts {
        if out.reaction_ms.len() >= repeats {
            break;
        }
        let ready = operate_until(&mut driver, &mut stack, RECOVERY, |d, s| {
            d.in_motion() && SIM_SERVICES.iter().all(|n| s.pid(n).is_some())
        })?;
        if !ready {
            out.failures
                .push("the stack was not enabled and moving within 30 s".into());
            failed_in_a_row += 1;
            if failed_in_a_row >= 3 {
                break;
            }
            continue;
        }
        failed_in_a_row = 0;
        driver.drain_truth(|_| {})?;
        let t_kill = monotonic_ns();
        stack.signal(service, ProcessSignal::Kill)?;
        driver.forget_status();
        let mut off: Option<u64> = None;
        let started = Instant::now();
        while off.is_none() && started.elapsed() < POWER_OFF {
            driver.drain_truth(|t| {
                if off.is_none() && !t.powered() {
                    off = Some(t.header.t_ns);
                }
            })?;
            std::thread::sleep(Duration::from_millis(1));
        }
        match off {
            Some(t) if t >= t_kill => out.reaction_ms.push((t - t_kill) as f64 * 1e-6),
            Some(_) => out
                .failures
                .push("power was off before the kill (an earlier fault)".into()),
            None => out
                .failures
                .push(format!("power still on {POWER_OFF:?} after the kill")),
        }
    }
    stack.stop(Duration::from_secs(3));
    Ok(out)
}
