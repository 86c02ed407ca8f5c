//! Variant (c): the same step functions in separate processes (this binary started once per
//! stage, `exobench uds-stage`), connected by Unix datagram sockets carrying postcard-encoded
//! samples — the usual hand-rolled multi-process design. Every process applies the
//! `[realtime]` policy of the service it stands for, as the services do.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use exo_config::StackConfig;
use exoctl::stack::{ProcessSignal, send_signal};
use ipc_types::{AmpOutputs, SafetyStatus};
use service_common::{monotonic_ns, realtime, termination_requested};

use crate::deployment;
use crate::observer::{LatencyRecord, NetTaps, Window, observe, open_net_taps};
use crate::ports::{Net, Role, TopicId};
use crate::procfs;
use crate::real::{POLL, RUN_SLACK};
use crate::stages::{
    ControllerPorts, EstimatorPorts, IoPorts, PlantPorts, SupervisorPorts, controller_stage,
    estimator_stage, io_stage, plant_stage, supervisor_stage,
};
use crate::threads::count_faults;
use crate::uds::{Uds, UdsNet, UdsRx};
use crate::variant::{CpuSnapshot, VariantRun};

const WINDOW_STARTED: &str = "window.started";
const RESULT: &str = "result.json";

/// The stage processes of one run; killed if still there when dropped.
struct Children(Vec<(Role, Child)>);

impl Children {
    fn stop(&mut self) {
        for (_, child) in &self.0 {
            let _ = send_signal(child.id(), ProcessSignal::Terminate);
        }
        let started = Instant::now();
        for (_, child) in &mut self.0 {
            loop {
                match child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if started.elapsed() > Duration::from_secs(3) => {
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        }
        self.0.clear();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Runs the socket variant at `rate_hz` for one window; `exe` is this binary.
pub fn run(source: &Path, exe: &Path, rate_hz: u64, window: Window) -> Result<VariantRun> {
    let dep = deployment::new(
        source,
        "uds",
        false,
        &[("cycle.rate_hz", toml::Value::Integer(rate_hz as i64))],
    )?;
    let sockets = dep.dir.join("sock");
    let mut net = UdsNet::new(&sockets, window.taps)?;
    let driver_rx: UdsRx<SafetyStatus> = net.rx(TopicId::Status, Role::Driver)?;
    std::fs::create_dir_all(dep.logs())?;
    let mut children = Children(Vec::new());
    for role in Role::STAGES {
        let log = File::create(dep.logs().join(format!("{}.log", role.name())))?;
        let mut command = Command::new(exe);
        command
            .arg("uds-stage")
            .args(["--role", role.name()])
            .arg("--config")
            .arg(&dep.config_path)
            .arg("--dir")
            .arg(&sockets)
            .args(["--period-ns", &window.period_ns.to_string()])
            .args(["--duration-ns", &window.duration_ns.to_string()])
            .args(["--enable-timeout-ns", &window.enable_timeout_ns.to_string()])
            .args(window.taps.then_some("--taps"))
            .arg(service_common::parent::END_WITH_PARENT_FLAG)
            .arg(std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(log));
        // From the thread that spawns the stack's services too: the stage's parent-death
        // signal fires when the thread that forked it exits.
        let child = exoctl::stack::spawn_from_lasting_thread(command)
            .with_context(|| format!("starting the {} stage", role.name()))?;
        children.0.push((role, child));
    }
    let pids: Vec<(String, u32)> = children
        .0
        .iter()
        .map(|(r, c)| (r.name().to_string(), c.id()))
        .collect();
    let snapshot = || {
        CpuSnapshot(
            pids.iter()
                .filter_map(|(k, pid)| procfs::process_cpu_ns(*pid).map(|ns| (k.clone(), ns)))
                .collect(),
        )
    };
    let limit = Duration::from_nanos(window.enable_timeout_ns + window.duration_ns) + RUN_SLACK;
    let began = Instant::now();
    let mut previous = None;
    let mut faults = 0;
    let mut first: Option<(CpuSnapshot, u64)> = None;
    let mut realtime = BTreeMap::new();
    loop {
        let new_faults = count_faults(&driver_rx, &mut previous)?;
        if first.is_some() {
            faults += new_faults;
        }
        if first.is_none() && sockets.join(WINDOW_STARTED).exists() {
            first = Some((snapshot(), monotonic_ns()));
            // Every stage has applied its policy by now.
            for (name, pid) in &pids {
                realtime.insert(name.clone(), procfs::process_policy(*pid));
            }
        }
        if sockets.join(RESULT).exists() {
            break;
        }
        for (role, child) in &mut children.0 {
            if let Ok(Some(status)) = child.try_wait() {
                bail!(
                    "the {} stage exited ({status}); its log is in {}",
                    role.name(),
                    dep.logs().display()
                );
            }
        }
        if began.elapsed() > limit {
            bail!("the socket run did not finish within {limit:?}");
        }
        std::thread::sleep(POLL);
    }
    let last = snapshot();
    let now = monotonic_ns();
    children.stop();
    let (first_cpu, t_first) = first.unwrap_or_else(|| (last.clone(), now));
    let text = std::fs::read_to_string(sockets.join(RESULT))?;
    let record: LatencyRecord = serde_json::from_str(&text).context("the observer's result")?;
    // The observer runs in the plant's process, inheriting its policy.
    if let Some(p) = realtime.get("sim_plant").cloned() {
        realtime.insert("observer".into(), p);
    }
    Ok(VariantRun {
        record,
        cpu_ns: first_cpu.delta(&last),
        window_wall_ns: now - t_first,
        faults,
        realtime,
        chunks: 1,
    })
}

/// The arguments of one stage process.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    #[arg(long)]
    pub role: String,
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long)]
    pub dir: PathBuf,
    #[arg(long)]
    pub period_ns: u64,
    #[arg(long)]
    pub duration_ns: u64,
    #[arg(long)]
    pub enable_timeout_ns: u64,
    /// The observer taps the chain for the per-hop breakdown.
    #[arg(long)]
    pub taps: bool,
    /// The exobench that started this stage: the stage ends (SIGKILL from the kernel) with it,
    /// as the stack's services end with exoctl (`service_common::parent`).
    #[arg(long, value_name = "PID")]
    pub end_with_parent: Option<u32>,
}

/// One stage process of variant (c), until SIGTERM.
pub fn stage_main(args: &StageArgs) -> Result<()> {
    // First: from here on the stage, real-time or not, cannot outlive the exobench that
    // started it.
    if let Some(pid) = args.end_with_parent {
        service_common::parent::end_with_parent_process(pid).map_err(|e| anyhow!(e))?;
    }
    // Installs the SIGTERM/SIGINT handlers before anything else.
    let _ = termination_requested();
    let role = Role::from_name(&args.role).ok_or_else(|| anyhow!("no stage {}", args.role))?;
    let loaded = StackConfig::load(&args.config)?;
    let config = &loaded.config;
    let mut net = UdsNet::new(&args.dir, args.taps)?;
    let stop = || termination_requested();
    let apply = |name: &str| eprintln!("{name}: real-time: {}", realtime::apply(name, config));
    match role {
        Role::SimPlant => {
            let ports = PlantPorts::<Uds>::open(&mut net)?;
            let amp_rx: UdsRx<AmpOutputs> = net.rx(TopicId::Amp, Role::Observer)?;
            let taps = if args.taps {
                Some(open_net_taps(&mut net)?)
            } else {
                None
            };
            apply("sim_plant");
            let window = Window {
                period_ns: args.period_ns,
                duration_ns: args.duration_ns,
                enable_timeout_ns: args.enable_timeout_ns,
                taps: args.taps,
            };
            let dir = args.dir.clone();
            // Spawned after the policy is applied: the observer inherits the plant's.
            let observer = std::thread::spawn(move || -> Result<()> {
                let taps = taps.as_ref().map(NetTaps::<Uds>::taps);
                let record = observe(&amp_rx, taps, window, &termination_requested, || {
                    let _ = std::fs::write(dir.join(WINDOW_STARTED), b"");
                })?;
                let tmp = dir.join(format!("{RESULT}.tmp"));
                std::fs::write(&tmp, serde_json::to_vec(&record)?)?;
                std::fs::rename(&tmp, dir.join(RESULT))?;
                Ok(())
            });
            let result = plant_stage(&ports, &loaded, &stop);
            let observed = observer
                .join()
                .map_err(|_| anyhow!("the observer thread panicked"))?;
            result.and(observed)
        }
        Role::Io => {
            let ports = IoPorts::<Uds>::open(&mut net)?;
            apply("io");
            io_stage(&ports, &loaded, &stop)
        }
        Role::Estimator => {
            let ports = EstimatorPorts::<Uds>::open(&mut net)?;
            apply("estimator");
            estimator_stage(&ports, &loaded, &stop)
        }
        Role::Controller => {
            let ports = ControllerPorts::<Uds>::open(&mut net)?;
            apply("controller");
            controller_stage(&ports, &loaded, &stop)
        }
        Role::Supervisor => {
            let ports = SupervisorPorts::<Uds>::open(&mut net)?;
            apply("supervisor");
            supervisor_stage(&ports, &loaded, &stop)
        }
        Role::Observer | Role::Driver => bail!("{} is not a stage", role.name()),
    }
}
