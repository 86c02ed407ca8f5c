//! Lockstep speed: simulated seconds per wall-clock second of the whole stack (the real
//! binaries in lockstep, enabled and moving through the exercise), as fast as possible and paced
//! to the wall clock (how close paced simulated time keeps to the factor it is set to).

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use exoctl::stack::SIM_SERVICES;

use crate::deployment;
use crate::driver::Driver;

/// Plant seconds per wall second over `seconds` of wall clock once the arm moves, with
/// `sim.real_time_factor = factor` (0: as fast as possible).
pub fn rtf(source: &Path, bin_dir: &Path, seconds: f64, factor: f64) -> Result<f64> {
    let dep = deployment::new(
        source,
        "lockstep",
        true,
        &[("sim.real_time_factor", toml::Value::Float(factor))],
    )?;
    let mut stack = dep.start_stack(bin_dir, &SIM_SERVICES, &[])?;
    let mut driver = Driver::open(&dep.loaded, false)?;
    let started = Instant::now();
    while !driver.in_motion() {
        driver.operate()?;
        let _ = stack.supervise();
        if started.elapsed() > Duration::from_secs(60) {
            bail!("the lockstep stack was not moving within 60 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let t0 = driver.state().map_or(0, |(_, t)| t);
    let w0 = Instant::now();
    while w0.elapsed().as_secs_f64() < seconds {
        driver.operate()?;
        let _ = stack.supervise();
        std::thread::sleep(Duration::from_millis(10));
    }
    driver.poll_status()?;
    let wall = w0.elapsed().as_secs_f64();
    let t1 = driver.state().map_or(t0, |(_, t)| t);
    stack.stop(Duration::from_secs(3));
    Ok((t1.saturating_sub(t0)) as f64 * 1e-9 / wall)
}
