//! Recorder cost: the recorder's CPU (from /proc) and the samples it lost (dropped plus
//! sequence gaps, from its heartbeat) while the stack runs the exercise at each rate.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use exoctl::stack::{RECORDER, SIM_SERVICES};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::RECORDER_BUFFER;
use ipc_types::RecorderStatus;
use serde_json::{Value, json};
use service_common::{Receiver, create_node, iceoryx_config};

use crate::deployment;
use crate::driver::Driver;
use crate::procfs;
use crate::variant::round;

/// How long the stack may take to be enabled and moving with a recorder heartbeat.
const SETTLE: Duration = Duration::from_secs(30);

fn lost(s: &RecorderStatus) -> u64 {
    let n = (s.n_streams as usize).min(s.gaps.len());
    s.dropped + s.gaps[..n].iter().sum::<u64>()
}

fn received(s: &RecorderStatus) -> u64 {
    let n = (s.n_streams as usize).min(s.received.len());
    s.received[..n].iter().sum()
}

/// One rate: the stack with its recorder, enabled and moving, for `seconds`.
fn at_rate(source: &Path, bin_dir: &Path, rate_hz: u64, seconds: f64) -> Result<Value> {
    let recordings = std::env::temp_dir().join(format!(
        "exobench-recordings-{}-{rate_hz}",
        std::process::id()
    ));
    let result = recorded_run(source, bin_dir, rate_hz, seconds, &recordings);
    let _ = std::fs::remove_dir_all(&recordings);
    result
}

fn recorded_run(
    source: &Path,
    bin_dir: &Path,
    rate_hz: u64,
    seconds: f64,
    recordings: &Path,
) -> Result<Value> {
    let dep = deployment::new(
        source,
        "rec",
        false,
        &[
            ("cycle.rate_hz", toml::Value::Integer(rate_hz as i64)),
            (
                "recorder.directory",
                toml::Value::String(recordings.to_string_lossy().into_owned()),
            ),
        ],
    )?;
    let mut services = vec![RECORDER];
    services.extend(SIM_SERVICES);
    let mut stack = dep.start_stack(bin_dir, &services, &[])?;
    let mut driver = Driver::open(&dep.loaded, false)?;
    let node = create_node("exobench_rec", &iceoryx_config(&dep.loaded.config.ipc)?)?;
    let heartbeat = Receiver::<RecorderStatusTopic>::open_instrument(&node, RECORDER_BUFFER)?;
    let mut latest: Option<RecorderStatus> = None;
    let started = Instant::now();
    loop {
        driver.operate()?;
        let _ = stack.supervise();
        if let Some(s) = heartbeat.latest()? {
            latest = Some(s);
        }
        if driver.in_motion() && latest.is_some() {
            break;
        }
        if started.elapsed() > SETTLE {
            bail!(
                "no recorder heartbeat with the arm moving within {SETTLE:?} at {rate_hz} Hz \
                 (recorder log in {})",
                dep.logs().display()
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let Some(pid) = stack.pid(RECORDER) else {
        bail!("the recorder is not running");
    };
    let first = latest;
    let cpu0 = procfs::process_cpu_ns(pid).unwrap_or(0);
    let w0 = Instant::now();
    let faults0 = driver.faults;
    while w0.elapsed().as_secs_f64() < seconds {
        driver.operate()?;
        let _ = stack.supervise();
        if let Some(s) = heartbeat.latest()? {
            latest = Some(s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let cpu1 = procfs::process_cpu_ns(pid).unwrap_or(cpu0);
    let wall = w0.elapsed().as_secs_f64();
    let restarted = stack.pid(RECORDER) != Some(pid);
    stack.stop(Duration::from_secs(3));
    let (Some(a), Some(b)) = (first, latest) else {
        bail!("no recorder heartbeat");
    };
    Ok(json!({
        "cpu_percent": round((cpu1.saturating_sub(cpu0)) as f64 / (wall * 1e9) * 100.0, 2),
        "drops": lost(&b).saturating_sub(lost(&a)),
        "samples_per_s": round(received(&b).saturating_sub(received(&a)) as f64 / wall, 0),
        "bytes_per_s": round(b.bytes_written.saturating_sub(a.bytes_written) as f64 / wall, 0),
        "restarted": restarted,
        "faults": driver.faults - faults0,
    }))
}

/// Measures the recorder at each rate for `seconds`.
pub fn measure(source: &Path, bin_dir: &Path, rates: &[u64], seconds: f64) -> Result<Value> {
    if !bin_dir.join(RECORDER.name()).is_file() {
        bail!("no recorder binary in {}", bin_dir.display());
    }
    let mut out = serde_json::Map::new();
    for rate in rates {
        out.insert(rate.to_string(), at_rate(source, bin_dir, *rate, seconds)?);
    }
    Ok(Value::Object(out))
}
