//! Variant (a): the real multi-process stack over iceoryx2 — the release binaries started by
//! exoctl's `Stack`, driven by the benchmark's operator, observed by a subscriber of io's
//! amplifier output running at the plant's priority. Nothing of the production path changes.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use exoctl::stack::{SIM_SERVICES, Stack};
use ipc_topics::topics::{
    AmpOutputsTopic, CommandTopic, EstimateTopic, HwSensorsTopic, RECORDER_BUFFER, RawTopic,
};
use ipc_types::ServiceId;
use service_common::{Receiver, create_node, iceoryx_config, monotonic_ns};

use crate::deployment::{self, Deployment};
use crate::driver::Driver;
use crate::observer::{ChainTaps, LatencyRecord, Window, observe};
use crate::procfs;
use crate::rt::with_policy_of;
use crate::variant::{CpuSnapshot, VariantRun};

/// How often the orchestrating thread looks at the run.
pub const POLL: Duration = Duration::from_millis(5);

/// Extra wall time a run may take beyond its window and enable timeout before it is abandoned.
pub const RUN_SLACK: Duration = Duration::from_secs(30);

fn snapshot(stack: &Stack) -> CpuSnapshot {
    CpuSnapshot(
        stack
            .processes()
            .into_iter()
            .filter_map(|(service, pid)| {
                procfs::process_cpu_ns(pid).map(|ns| (service.name().to_string(), ns))
            })
            .collect(),
    )
}

/// The observer's subscriptions to the chain, for the per-hop breakdown: instruments, as the
/// recorder's are (never woken; drained when io's output arrives).
type StackTaps = ChainTaps<
    Receiver<HwSensorsTopic>,
    Receiver<RawTopic>,
    Receiver<EstimateTopic>,
    Receiver<CommandTopic>,
>;

fn open_stack_taps(node: &iceoryx2::node::Node<ipc_topics::StackService>) -> Result<StackTaps> {
    Ok(ChainTaps {
        hw: Receiver::open_instrument(node, RECORDER_BUFFER)?,
        raw: Receiver::open_instrument(node, RECORDER_BUFFER)?,
        estimate: Receiver::open_instrument(node, RECORDER_BUFFER)?,
        command: Receiver::open_instrument(node, RECORDER_BUFFER)?,
    })
}

/// Runs the real stack at `rate_hz` (extra configuration `overrides`) for one window.
pub fn run(
    source: &Path,
    bin_dir: &Path,
    rate_hz: u64,
    window: Window,
    services: &[ServiceId],
) -> Result<VariantRun> {
    let dep = deployment::new(
        source,
        "iox",
        false,
        &[("cycle.rate_hz", toml::Value::Integer(rate_hz as i64))],
    )?;
    let iox = iceoryx_config(&dep.loaded.config.ipc)?;
    let stop = AtomicBool::new(false);
    let subscribed = AtomicBool::new(false);
    let started = AtomicBool::new(false);
    let done = AtomicBool::new(false);
    let limit = Duration::from_nanos(window.enable_timeout_ns + window.duration_ns) + RUN_SLACK;

    std::thread::scope(|scope| -> Result<VariantRun> {
        let (observer, _) = with_policy_of("sim_plant", &dep.loaded.config, || {
            std::thread::Builder::new()
                .name("observer".into())
                .spawn_scoped(scope, || -> Result<(LatencyRecord, String)> {
                    let run = || -> Result<(LatencyRecord, String)> {
                        let node = create_node("exobench_observer", &iox)?;
                        let rx =
                            Receiver::<AmpOutputsTopic>::open_instrument(&node, RECORDER_BUFFER)?;
                        let chain = if window.taps {
                            Some(open_stack_taps(&node)?)
                        } else {
                            None
                        };
                        let policy = procfs::current_thread_policy();
                        subscribed.store(true, Ordering::Release);
                        let record = observe(
                            &rx,
                            chain.as_ref().map(StackTaps::taps),
                            window,
                            &|| stop.load(Ordering::Relaxed),
                            || started.store(true, Ordering::Release),
                        )?;
                        Ok((record, policy))
                    };
                    let result = run();
                    subscribed.store(true, Ordering::Release);
                    done.store(true, Ordering::Release);
                    result
                })
        });
        let observer = observer?;
        let t0 = Instant::now();
        while !subscribed.load(Ordering::Acquire) && t0.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(POLL);
        }

        let measured = measure(&dep, bin_dir, services, &started, &done, limit);
        stop.store(true, Ordering::Relaxed);
        let observed = observer
            .join()
            .map_err(|_| anyhow!("the observer thread panicked"))?;
        let mut run = measured?;
        let (record, observer_policy) = observed?;
        run.record = record;
        run.realtime.insert("observer".into(), observer_policy);
        Ok(run)
    })
}

/// Starts the stack, operates it until the observer is done, and takes the CPU time of every
/// service over the observer's window.
fn measure(
    dep: &Deployment,
    bin_dir: &Path,
    services: &[ServiceId],
    started: &AtomicBool,
    done: &AtomicBool,
    limit: Duration,
) -> Result<VariantRun> {
    let mut stack = dep.start_stack(bin_dir, services, &[])?;
    let mut driver = Driver::open(&dep.loaded, false)?;
    let began = Instant::now();
    let mut first: Option<(CpuSnapshot, u64, u32)> = None;
    loop {
        driver.operate()?;
        for event in stack.supervise() {
            eprintln!("exobench: iceoryx2 stack: {event}");
        }
        if first.is_none() && started.load(Ordering::Acquire) {
            first = Some((snapshot(&stack), monotonic_ns(), driver.faults));
        }
        if done.load(Ordering::Acquire) {
            break;
        }
        if began.elapsed() > limit {
            bail!("the iceoryx2 run did not finish within {limit:?}");
        }
        std::thread::sleep(POLL);
    }
    let last = snapshot(&stack);
    let now = monotonic_ns();
    let (first_cpu, t_first, faults_first) = first.unwrap_or_else(|| (last.clone(), now, 0));
    let realtime = stack
        .processes()
        .into_iter()
        .map(|(service, pid)| (service.name().to_string(), procfs::process_policy(pid)))
        .collect();
    stack.stop(Duration::from_secs(3));
    Ok(VariantRun {
        record: LatencyRecord::default(),
        cpu_ns: first_cpu.delta(&last),
        window_wall_ns: now - t_first,
        faults: driver.faults - faults_first,
        realtime,
        chunks: 1,
    })
}

/// The real stack's services.
pub fn services() -> Vec<ServiceId> {
    SIM_SERVICES.to_vec()
}
