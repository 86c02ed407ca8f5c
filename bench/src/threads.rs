//! Variant (b): the same step functions in one process, one thread per stage, connected by
//! in-process queues with blocking receive (`chan`: a mutex and a condition variable per
//! queue) — the single-process design (ros2_control, copper-rs). Every thread runs under the `[realtime]` policy of the service it stands for.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::{Scope, ScopedJoinHandle};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use exo_config::StackConfig;
use ipc_types::{AmpOutputs, SafetyState, SafetyStatus};

use crate::chan::{Chan, ChanNet, ChanRx};
use crate::deployment;
use crate::observer::{LatencyRecord, NetTaps, Window, observe, open_net_taps};
use crate::ports::{Net, Role, RxPort, TopicId};
use crate::procfs;
use crate::real::{POLL, RUN_SLACK};
use crate::rt::with_policy_of;
use crate::stages::{
    ControllerPorts, EstimatorPorts, IoPorts, PlantPorts, SupervisorPorts, controller_stage,
    estimator_stage, io_stage, plant_stage, supervisor_stage,
};
use crate::variant::{CpuSnapshot, VariantRun};

/// Counts transitions into Fault in the statuses that arrived.
pub fn count_faults(
    rx: &impl RxPort<SafetyStatus>,
    previous: &mut Option<SafetyState>,
) -> Result<u32> {
    let mut faults = 0;
    rx.drain(&mut |s| {
        let state = s.safety_state();
        if state == Some(SafetyState::Fault) && *previous != Some(SafetyState::Fault) {
            faults += 1;
        }
        *previous = state;
    })?;
    Ok(faults)
}

/// Starts the thread of stage `role` under that service's real-time policy.
fn spawn_stage<'scope, 'env>(
    scope: &'scope Scope<'scope, 'env>,
    role: Role,
    config: &StackConfig,
    announce: impl FnOnce() + Send + 'scope,
    body: impl FnOnce() -> Result<()> + Send + 'scope,
) -> std::io::Result<ScopedJoinHandle<'scope, Result<()>>> {
    with_policy_of(role.name(), config, || {
        std::thread::Builder::new()
            .name(role.name().into())
            .spawn_scoped(scope, move || {
                announce();
                body()
            })
    })
    .0
}

/// Runs the threaded variant at `rate_hz` for one window.
pub fn run(source: &Path, rate_hz: u64, window: Window) -> Result<VariantRun> {
    let result = run_window(source, rate_hz, window);
    // The io thread's CPU idle latency request is this process's: it ends with the run.
    service_common::realtime::release_cpu_latency();
    result
}

fn run_window(source: &Path, rate_hz: u64, window: Window) -> Result<VariantRun> {
    let dep = deployment::new(
        source,
        "threads",
        false,
        &[("cycle.rate_hz", toml::Value::Integer(rate_hz as i64))],
    )?;
    let loaded = &dep.loaded;
    let config = &loaded.config;
    let mut net = ChanNet::new(window.taps);
    let plant = PlantPorts::<Chan>::open(&mut net)?;
    let io = IoPorts::<Chan>::open(&mut net)?;
    let estimator = EstimatorPorts::<Chan>::open(&mut net)?;
    let controller = ControllerPorts::<Chan>::open(&mut net)?;
    let supervisor = SupervisorPorts::<Chan>::open(&mut net)?;
    let observer_rx: ChanRx<AmpOutputs> = net.rx(TopicId::Amp, Role::Observer)?;
    let taps = if window.taps {
        Some(open_net_taps(&mut net)?)
    } else {
        None
    };
    let driver_rx: ChanRx<SafetyStatus> = net.rx(TopicId::Status, Role::Driver)?;

    let stop = AtomicBool::new(false);
    let started = AtomicBool::new(false);
    let done = AtomicBool::new(false);
    let (report_tx, report_rx) = mpsc::channel::<(Role, Option<u32>, String)>();
    let limit = Duration::from_nanos(window.enable_timeout_ns + window.duration_ns) + RUN_SLACK;

    let stop_now = || stop.load(Ordering::Relaxed);
    let (started, done) = (&started, &done);
    std::thread::scope(|scope| -> Result<VariantRun> {
        let report = |role: Role| {
            let tx = report_tx.clone();
            move || {
                let _ = tx.send((role, procfs::current_tid(), procfs::current_thread_policy()));
            }
        };
        let mut stages = Vec::new();
        stages.push(spawn_stage(
            scope,
            Role::SimPlant,
            config,
            report(Role::SimPlant),
            move || plant_stage(&plant, loaded, &stop_now),
        )?);
        let announce = report(Role::Observer);
        let (observer, _) = with_policy_of(Role::SimPlant.name(), config, || {
            std::thread::Builder::new()
                .name("observer".into())
                .spawn_scoped(scope, move || -> Result<LatencyRecord> {
                    announce();
                    let taps = taps.as_ref().map(NetTaps::<Chan>::taps);
                    let record = observe(&observer_rx, taps, window, &stop_now, || {
                        started.store(true, Ordering::Release)
                    });
                    done.store(true, Ordering::Release);
                    record
                })
        });
        let observer = observer?;
        stages.push(spawn_stage(
            scope,
            Role::Supervisor,
            config,
            report(Role::Supervisor),
            move || supervisor_stage(&supervisor, loaded, &stop_now),
        )?);
        stages.push(spawn_stage(
            scope,
            Role::Io,
            config,
            report(Role::Io),
            move || io_stage(&io, loaded, &stop_now),
        )?);
        stages.push(spawn_stage(
            scope,
            Role::Estimator,
            config,
            report(Role::Estimator),
            move || estimator_stage(&estimator, loaded, &stop_now),
        )?);
        stages.push(spawn_stage(
            scope,
            Role::Controller,
            config,
            report(Role::Controller),
            move || controller_stage(&controller, loaded, &stop_now),
        )?);

        let measured = (|| -> Result<VariantRun> {
            let mut tids: BTreeMap<String, u32> = BTreeMap::new();
            let mut realtime = BTreeMap::new();
            for _ in 0..6 {
                let (role, tid, policy) = report_rx
                    .recv_timeout(Duration::from_secs(10))
                    .map_err(|_| anyhow!("a stage thread did not start"))?;
                if let Some(tid) = tid
                    && role != Role::Observer
                {
                    tids.insert(role.name().to_string(), tid);
                }
                realtime.insert(role.name().to_string(), policy);
            }
            let snapshot = || {
                CpuSnapshot(
                    tids.iter()
                        .filter_map(|(k, tid)| {
                            procfs::thread_cpu_ns(*tid).map(|ns| (k.clone(), ns))
                        })
                        .collect(),
                )
            };
            let began = Instant::now();
            let mut previous = None;
            let mut first: Option<(CpuSnapshot, u64)> = None;
            let mut faults = 0;
            loop {
                let new_faults = count_faults(&driver_rx, &mut previous)?;
                if first.is_some() {
                    faults += new_faults;
                }
                if first.is_none() && started.load(Ordering::Acquire) {
                    first = Some((snapshot(), service_common::monotonic_ns()));
                }
                if done.load(Ordering::Acquire) {
                    break;
                }
                if began.elapsed() > limit {
                    bail!("the threaded run did not finish within {limit:?}");
                }
                std::thread::sleep(POLL);
            }
            let last = snapshot();
            let now = service_common::monotonic_ns();
            let (first_cpu, t_first) = first.unwrap_or_else(|| (last.clone(), now));
            Ok(VariantRun {
                record: LatencyRecord::default(),
                cpu_ns: first_cpu.delta(&last),
                window_wall_ns: now - t_first,
                faults,
                realtime,
                chunks: 1,
            })
        })();
        stop.store(true, Ordering::Relaxed);
        let record = observer
            .join()
            .map_err(|_| anyhow!("the observer thread panicked"))?;
        for stage in stages {
            stage
                .join()
                .map_err(|_| anyhow!("a stage thread panicked"))??;
        }
        let mut run = measured?;
        run.record = record?;
        Ok(run)
    })
}
