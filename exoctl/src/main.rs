//! exoctl: the operator and developer command line of the exo stack.

mod demo;
mod model;
mod probe;
mod recorder_cmds;
mod status;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand, ValueEnum};
use exo_config::{LoadedConfig, StackConfig};
use exoctl::faults::{FaultSpec, Injection};
use exoctl::link::{Link, Requests};
use exoctl::stack::{SIM_SERVICES, SIM_SERVICES_RECORDED, ServiceLogs, Stack, default_bin_dir};
use ipc_types::{ControlMode, RejectReason, SafetyState};
use service_common::{exit, termination_requested};

#[derive(Debug, Parser)]
#[command(
    name = "exoctl",
    version,
    about = "Operate and develop the exo exoskeleton stack"
)]
struct Cli {
    /// The stack's configuration file [default: $EXO_CONFIG, else /etc/exo/exo.toml; from a
    /// checkout of the repository: deploy/exo.toml].
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Cmd,
}

/// The configuration file of the control PC.
const SYSTEM_CONFIG: &str = "/etc/exo/exo.toml";

/// Where the configuration comes from: `--config`, else `EXO_CONFIG`, else the control PC's
/// file where it exists. `None`, with what was tried, when there is none.
fn config_path(given: Option<&Path>, env: Option<&std::ffi::OsStr>) -> Result<PathBuf, String> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    if let Some(e) = env.filter(|e| !e.is_empty()) {
        return Ok(PathBuf::from(e));
    }
    if Path::new(SYSTEM_CONFIG).is_file() {
        return Ok(PathBuf::from(SYSTEM_CONFIG));
    }
    Err(format!(
        "no configuration file: no --config given, EXO_CONFIG is not set, and {SYSTEM_CONFIG} \
         does not exist. From a checkout of the repository use `--config deploy/exo.toml` \
         (or `export EXO_CONFIG=deploy/exo.toml`)"
    ))
}

/// How the simulated plant is paced (`up --sim`, `demo`).
#[derive(Debug, Clone, Copy, clap::Args)]
struct Pacing {
    /// Real time: the plant paces the cycle on CLOCK_MONOTONIC, as the electronics would. On a
    /// busy or virtual machine a scheduling stall longer than the staleness budget then stops
    /// the robot (correctly); the machine's wake-up latency is measured and printed first.
    #[arg(long, conflicts_with_all = ["fast", "real_time_factor"])]
    realtime: bool,
    /// Simulated time as fast as the processes allow (lockstep, real-time factor 0):
    /// deterministic, for tests.
    #[arg(long, alias = "lockstep", conflicts_with = "real_time_factor")]
    fast: bool,
    /// Simulated seconds per wall-clock second in lockstep (default: `sim.real_time_factor`
    /// of the configuration, 1.0 in the repository's).
    #[arg(long, value_name = "FACTOR")]
    real_time_factor: Option<f64>,
}

/// The `[sim]` keys that apply in lockstep only: a real-time run's effective configuration
/// leaves them out (the configuration refuses them beside `sim.mode = "realtime"`).
const LOCKSTEP_ONLY_KEYS: [&str; 2] = ["sim.real_time_factor", "sim.lockstep_timeout_ms"];

impl Pacing {
    /// The keys this choice removes from the configuration (before [`Self::overrides`]).
    fn removals(&self) -> &'static [&'static str] {
        if self.realtime {
            &LOCKSTEP_ONLY_KEYS
        } else {
            &[]
        }
    }

    /// The `[sim]` overrides this choice means, given the configuration's own factor.
    fn overrides(&self, configured_factor: f64) -> Vec<(&'static str, toml::Value)> {
        if self.realtime {
            return vec![("sim.mode", toml::Value::String("realtime".into()))];
        }
        let factor = if self.fast {
            0.0
        } else {
            self.real_time_factor.unwrap_or(configured_factor)
        };
        vec![
            ("sim.mode", toml::Value::String("lockstep".into())),
            ("sim.real_time_factor", toml::Value::Float(factor)),
        ]
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PressRelease {
    Press,
    Release,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Bring the stack up as child processes (development); Ctrl-C ends it. With --sim the
    /// plant runs in simulated time paced to the wall clock unless --realtime or --fast says
    /// otherwise.
    Up {
        /// Run against the simulated robot (the only backend `up` supports; on the control PC
        /// the services run under systemd).
        #[arg(long)]
        sim: bool,
        #[command(flatten)]
        pacing: Pacing,
        /// Folder with the service binaries (default: beside exoctl).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
    },
    /// Show the safety state, services, joints and (in simulation) the plant.
    Status {
        #[arg(long)]
        json: bool,
    },
    /// Close the relay (needs Ready and the dead-man held).
    Enable,
    /// Controlled stop, the arm lowered to its rest posture, then the relay opens.
    Disable,
    /// End the session: as disable (stop, lower to the rest posture, relay open).
    Rest,
    /// Clear a latched fault whose cause is gone.
    Reset,
    /// The simulated dead-man button.
    Deadman { action: PressRelease },
    /// The simulated e-stop button.
    Estop { action: PressRelease },
    /// Minimum-jerk move to joint positions in degrees (mm for a prismatic joint), in the robot
    /// file's joint order.
    Move {
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            required = true
        )]
        to: Vec<f64>,
        /// Duration in seconds (default: chosen from the therapy speeds).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
        /// Follow the trajectory with the impedance law instead of PD.
        #[arg(long)]
        impedance: bool,
    },
    /// Switch the controller's mode: passive, hold, transparent, impedance.
    Mode { name: String },
    /// Write a self-contained HTML page about a recording (plots of angles, currents, safety
    /// state, faults, loop latency; a summary): `<stem>.html` beside it, or in --out.
    Report {
        /// The recording (`.mcap`).
        file: PathBuf,
        /// Folder for the page (default: the recording's folder).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print one JSON object instead of the page's path: `page` and, per joint, `name`,
        /// `unit`, `tracking_error_rms` (in that unit) and `current_chatter_a_rms`.
        #[arg(long)]
        json: bool,
    },
    /// Recompute a recording's keyed chain and sequence continuity, or (a folder) every file's
    /// and then each session's across its files: no file missing, each continuing the chain of
    /// the one before, no missing tail. Says who sealed each file (the key id). Exit 0: OK and
    /// authenticated with --key; 3: OK but integrity not authenticated (no key given, or the
    /// file was sealed without one); 5: INCOMPLETE (the recorder did not seal the end: a killed
    /// recorder's file, or one `recover` closed); 4: FAILED (a segment does not match, the
    /// wrong key, a session's file missing or not continuing the chain); 1: not readable.
    Verify {
        /// The recording (`.mcap`, or a `.mcap.part` left behind), or a folder of them.
        file: PathBuf,
        /// The recording key the files were sealed with (e.g. `/etc/exo/recording-key`, or the
        /// file `exoctl up` printed).
        #[arg(long)]
        key: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Turn a truncated recording (a killed recorder's `.mcap.part`) into a valid, indexed
    /// file with all its metadata; the unsealed tail gets a segment marked `recovered` (SHA-256,
    /// no key: `verify` reports the file INCOMPLETE, its sealed segments still authenticated).
    Recover {
        file: PathBuf,
        /// Output file (default: `x.mcap.part` -> `x.mcap`, else `x.recovered.mcap`).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Feed a recording's inputs through the same estimator and supervisor step functions and
    /// report whether they reach the recorded decisions cycle for cycle (exit 0), or the first
    /// divergence (exit 4).
    Replay {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Injects a fault into the simulated plant (`encoder_jump`, `pot_open`, `external_torque`,
    /// ..., `estop`, `deadman_release`) or a message fault into a service's output
    /// (`<stream>:<kind>`, e.g. `controller:freeze`, `io:nan`, `supervisor:hang`; needs
    /// `sim.fault_injection = true`). Prints the plant time at which it starts.
    Inject {
        fault: String,
        /// Joint (or F/T sensor) index, 0-based in the robot file's order.
        #[arg(long, default_value_t = 0)]
        joint: u32,
        /// Size; the unit depends on the fault (counts, counts/s, rad/s, N, Nm, A, s).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        magnitude: f64,
        /// Start, in seconds of plant time from now (0 = the next cycle).
        #[arg(long, default_value_t = 0.0)]
        at: f64,
        /// How long a plant fault lasts, s (0 = until cleared).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
        /// Samples a message fault affects (0 = until cleared).
        #[arg(long, default_value_t = 0)]
        count: u32,
    },
    /// Run every row of the fault catalogue against a fresh simulated stack in lockstep and
    /// report detection, reaction, reaction time (plant time) and excursion per row. Exits 1 if
    /// any row fails.
    Campaign {
        /// One JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
        /// Only this row (e.g. `6` for 6a-6e, or `6b`).
        #[arg(long)]
        only: Option<String>,
        /// Folder with the service binaries (default: beside exoctl).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
    },
    /// State what the configuration's robot file and patient imply, without a stack: per joint
    /// what holds it without power (none, a brake, dynamic braking) and what a category 0 stop
    /// does to the raised arm (100 deg elevation, 70 deg elbow): held, sinks at most at a
    /// terminal speed, or falls onto its end stop (computed from gravity, spring, friction and
    /// the hold, not simulated).
    Model {
        /// One JSON object (`robot`, `patient`, `joints[]` with `hold`, `category0`, ...).
        #[arg(long)]
        json: bool,
    },
    /// Measure how late this machine wakes io's real-time thread: for `realtime.probe_ms`, in
    /// this process with io's real-time settings (priority, CPUs, memory lock, CPU idle latency
    /// request), against the staleness budget. Refused while a stack of the deployment runs and
    /// for a configuration in simulated time. Never changes what the stack does.
    Probe {
        /// One JSON object (figures in ns, `realtime`, `realtime_complete`) instead of the line.
        #[arg(long)]
        json: bool,
    },
    /// Bring up the simulated robot with its recorder, press the dead-man, enable, run a reach
    /// exercise of minimum-jerk moves, disable and shut down; report tracking, cycles, missed
    /// cycles, faults and the real-time factor. Exits 0 when the exercise completed without a
    /// fault. Runs in simulated time paced to the wall clock unless --realtime or --fast.
    Demo {
        /// One JSON object on stdout (`ok`, `mode`, `cycles`, `missed_cycles`, tracking,
        /// `faults`, `real_time_factor`, `recording`, ...) instead of the text summary.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        pacing: Pacing,
        /// Folder with the service binaries (default: beside exoctl).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
    },
}

fn main() {
    // Installs the SIGINT/SIGTERM handlers before anything else starts.
    let _ = termination_requested();
    let cli = Cli::parse();
    // A report reads only the recording (which carries its own configuration): it needs no
    // configuration file.
    if let Cmd::Report { file, out, json } = &cli.command {
        finish(report(file, out.as_deref(), *json));
    }
    // So do the recorder's offline commands.
    match &cli.command {
        Cmd::Verify { file, key, json } => {
            finish(recorder_cmds::verify_cmd(file, key.as_deref(), *json))
        }
        Cmd::Recover { file, output } => {
            finish(recorder_cmds::recover_cmd(file, output.as_deref()))
        }
        Cmd::Replay { file, json } => finish(recorder_cmds::replay_cmd(file, *json)),
        _ => {}
    }
    let config = match config_path(
        cli.config.as_deref(),
        std::env::var_os("EXO_CONFIG").as_deref(),
    ) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("exoctl: {e}");
            std::process::exit(exit::CONFIG_INVALID);
        }
    };
    let loaded = match StackConfig::load(&config) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("exoctl: configuration invalid: {e}");
            std::process::exit(exit::CONFIG_INVALID);
        }
    };
    match run(&cli, &config, &loaded) {
        Ok(code) => finish(code),
        Err(e) => {
            eprintln!("exoctl: {e:#}");
            // A service that differs from exo's contract (or a refused port) exits as the
            // services do; everything else is 1.
            std::process::exit(if service_common::is_ipc_refusal(&e) {
                exit::IPC_FAILURE
            } else {
                1
            });
        }
    }
}

/// Ends exoctl with a command's exit code (see [`exoctl::out::exit_code`]).
fn finish(code: i32) -> ! {
    std::process::exit(exoctl::out::exit_code(code))
}

fn run(cli: &Cli, config: &Path, loaded: &LoadedConfig) -> Result<i32> {
    match &cli.command {
        Cmd::Up {
            sim,
            pacing,
            bin_dir,
        } => {
            if !sim {
                bail!(
                    "`exoctl up` runs the simulated robot only: pass --sim (on the control PC the services run as systemd units)"
                );
            }
            up(config, loaded, pacing, bin_dir.as_deref())
        }
        Cmd::Status { json } => status::run(loaded, *json),
        Cmd::Enable => operator(loaded, |l| l.enable(), "enable"),
        Cmd::Disable => operator(loaded, |l| l.disable(), "disable"),
        Cmd::Rest => operator(loaded, |l| l.rest(), "rest"),
        Cmd::Reset => operator(loaded, |l| l.reset(), "reset"),
        Cmd::Deadman { action } => sim_input(
            loaded,
            |l| l.deadman(matches!(action, PressRelease::Press)),
            "dead-man",
        ),
        Cmd::Estop { action } => sim_input(
            loaded,
            |l| l.estop(matches!(action, PressRelease::Press)),
            "e-stop",
        ),
        Cmd::Move {
            to,
            duration,
            impedance,
        } => move_to(loaded, to, *duration, *impedance),
        Cmd::Mode { name } => {
            let mode = ControlMode::from_name(name).ok_or_else(|| {
                let names: Vec<&str> = ControlMode::ALL.iter().map(|m| m.name()).collect();
                anyhow!("unknown mode {name:?}; one of: {}", names.join(", "))
            })?;
            let link = Requests::open(&loaded.config.ipc)?;
            let r = link.set_mode(mode)?;
            report_controller(
                r.accepted,
                r.reason,
                &format!("mode {mode}"),
                r.joint,
                loaded,
            )
        }
        Cmd::Report { file, out, json } => Ok(report(file, out.as_deref(), *json)),
        Cmd::Verify { file, key, json } => {
            Ok(recorder_cmds::verify_cmd(file, key.as_deref(), *json))
        }
        Cmd::Recover { file, output } => Ok(recorder_cmds::recover_cmd(file, output.as_deref())),
        Cmd::Replay { file, json } => Ok(recorder_cmds::replay_cmd(file, *json)),
        Cmd::Inject {
            fault,
            joint,
            magnitude,
            at,
            duration,
            count,
        } => inject(loaded, fault, *joint, *magnitude, *at, *duration, *count),
        Cmd::Campaign {
            json,
            only,
            bin_dir,
        } => campaign(config, *json, only.as_deref(), bin_dir.as_deref()),
        Cmd::Demo {
            json,
            pacing,
            bin_dir,
        } => demo::run(config, loaded, *json, pacing, bin_dir.as_deref()),
        Cmd::Probe { json } => probe::run(config, loaded, *json),
        Cmd::Model { json } => model::run(loaded, *json),
    }
}

/// `exoctl report`: writes the page and prints its path (or, with `json`, the page's path and
/// per-joint figures as one JSON object); exit code 1 if that failed.
fn report(file: &Path, out: Option<&Path>, json: bool) -> i32 {
    match exoctl::report::convert::write_report_with_figures(file, out) {
        Ok((_, figures)) if json => {
            exoctl::outln!("{figures}");
            0
        }
        Ok((path, _)) => {
            exoctl::outln!("{}", path.display());
            0
        }
        Err(e) => {
            eprintln!("exoctl: report: {e}");
            1
        }
    }
}

/// The folder for a run's effective configuration and logs.
fn inject(
    loaded: &LoadedConfig,
    fault: &str,
    joint: u32,
    magnitude: f64,
    at_s: f64,
    duration_s: f64,
    count: u32,
) -> Result<i32> {
    let fault = FaultSpec::parse(fault)?;
    for (name, v) in [("--at", at_s), ("--duration", duration_s)] {
        if !v.is_finite() || v < 0.0 {
            bail!("{name} {v}: must be a number of seconds >= 0");
        }
    }
    if !magnitude.is_finite() {
        bail!("--magnitude {magnitude}: must be a finite number");
    }
    let link = Link::open(&loaded.config.ipc)?;
    // Plant time now, from the ground truth (history 1: the newest sample arrives at once).
    let mut latest = exoctl::link::Latest::default();
    let seen = link.wait_until(
        &mut latest,
        Duration::from_secs(3),
        |_| {},
        |l| l.truth.is_some(),
    )?;
    let Some(truth) = latest.truth.filter(|_| seen) else {
        bail!(
            "no simulated plant is running under ipc prefix {:?}",
            loaded.config.ipc.prefix
        );
    };
    let at_ns = truth.header.t_ns + (at_s * 1e9) as u64;
    let injection = Injection {
        fault,
        joint,
        magnitude,
        at_ns,
        duration_ns: (duration_s * 1e9) as u64,
        count,
    };
    exoctl::faults::inject(&link, &injection)?;
    exoctl::outln!(
        "inject {}: accepted, starts at plant time {:.3} s",
        fault.name(),
        at_ns as f64 * 1e-9
    );
    Ok(0)
}

fn campaign(
    config: &Path,
    as_json: bool,
    only: Option<&str>,
    bin_dir: Option<&Path>,
) -> Result<i32> {
    let bin_dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => default_bin_dir()?,
    };
    let work = run_dir("campaign");
    let results = exoctl::campaign::run(config, &bin_dir, only, &work, |r| {
        let ms = r.reaction_ms.map_or("-".to_string(), |m| format!("{m:.1}"));
        let budget = r.budget_ms.map_or("-".to_string(), |b| format!("{b:.0}"));
        eprintln!(
            "row {:<4} {:<4} {:<55} {:>6} / {:>4} ms  {:>6.2} deg  category {} (expected {})  descent {:.1} deg, peak {:.1} deg/s, end stop {}{}{}  {}{}",
            r.row,
            if r.pass { "ok" } else { "FAIL" },
            r.fault,
            ms,
            budget,
            r.excursion_deg,
            r.category_observed.name(),
            r.category_expected.name(),
            r.descent_deg,
            r.descent_peak_deg_s,
            r.end_stop_impact_deg_s
                .map_or("not hit".to_string(), |s| format!("hit at {s:.1} deg/s")),
            r.held_descent_deg
                .map_or(String::new(), |h| format!(", held within {h:.1} deg")),
            if r.descent_at_rest {
                ""
            } else {
                ", not at rest"
            },
            r.reaction,
            if r.note.is_empty() {
                String::new()
            } else {
                format!(" [{}]", r.note)
            }
        );
    })?;
    let passed = results.iter().filter(|r| r.pass).count();
    let failed = results.len() - passed;
    let summary = exoctl::campaign::Summary::of(&results);
    if as_json {
        eprintln!("{}", summary.describe());
        exoctl::outln!(
            "{}",
            serde_json::to_string(&serde_json::json!({
                "rows": results,
                "passed": passed,
                "failed": failed,
                "summary": summary,
            }))?
        );
    } else {
        exoctl::outln!("{}", summary.describe());
        exoctl::outln!("campaign: {passed} passed, {failed} failed");
    }
    if failed == 0 {
        let _ = std::fs::remove_dir_all(&work);
    }
    Ok(if failed == 0 { 0 } else { 1 })
}

pub(crate) fn run_dir(kind: &str) -> PathBuf {
    std::env::temp_dir().join(format!("exo-{kind}-{}", std::process::id()))
}

/// Refuses to start a second stack in a deployment that already has one running.
pub(crate) fn ensure_no_stack_running(loaded: &LoadedConfig) -> Result<()> {
    let iox = service_common::iceoryx_config(&loaded.config.ipc)?;
    let running: Vec<String> = service_common::live_nodes(&iox)
        .into_iter()
        .filter(|n| SIM_SERVICES.iter().any(|s| s.name() == n.name))
        .map(|n| format!("{} (pid {})", n.name, n.pid))
        .collect();
    if !running.is_empty() {
        bail!(
            "a stack is already running under ipc prefix {:?}: {}",
            loaded.config.ipc.prefix,
            running.join(", ")
        );
    }
    Ok(())
}

/// Starts the simulated stack with its recorder, paced as `pacing` says; `recordings` overrides
/// `recorder.directory`. Returns the stack, the effective configuration it runs with, and in
/// real time the wake-up probe measured before the stack started (`None` where it was off or
/// failed; why is printed).
pub(crate) fn start_sim_stack(
    config_path: &Path,
    loaded: &LoadedConfig,
    pacing: &Pacing,
    bin_dir: Option<&Path>,
    logs: ServiceLogs,
    dir: &Path,
    recordings: Option<&Path>,
) -> Result<(Stack, LoadedConfig, Option<probe::MachineProbe>)> {
    if !loaded.config.io.backend.is_simulated() {
        bail!(
            "{}: key `io.backend` has value {:?}: this runs the simulated plant, which needs \
             io.backend = \"sim_plant\"",
            config_path.display(),
            loaded.config.io.backend.name()
        );
    }
    ensure_no_stack_running(loaded)?;
    let mut overrides = pacing.overrides(loaded.config.sim.real_time_factor);
    if let Some(r) = recordings {
        overrides.push((
            "recorder.directory",
            toml::Value::String(r.to_string_lossy().into_owned()),
        ));
    }
    let effective = exoctl::effective_config_edited(
        config_path,
        &dir.join("exo.toml"),
        pacing.removals(),
        &overrides,
    )?;
    let effective_loaded = StackConfig::load(&effective)
        .map_err(|e| anyhow!("the effective configuration is invalid: {e}"))?;
    let bin_dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => default_bin_dir()?,
    };
    // The machine, measured before the stack's start-up competes with the probe for the CPU.
    let rt = &effective_loaded.config;
    let machine = if rt.timing().is_real_time() && rt.realtime.probe_ms > 0 {
        match probe::measure_in_child(&effective, rt.realtime.probe_ms) {
            Ok(p) => {
                eprintln!("exoctl: {}", p.describe());
                Some(p)
            }
            Err(e) => {
                eprintln!("exoctl: no wake-up probe: {e:#}");
                None
            }
        }
    } else {
        None
    };
    // Ctrl-C during the probe ends exoctl before any service starts.
    if termination_requested() {
        bail!("interrupted before the stack started");
    }
    let stack = Stack::start(&bin_dir, &effective, &SIM_SERVICES_RECORDED, logs)?;
    Ok((stack, effective_loaded, machine))
}

/// One line about how the stack is paced, for the operator.
pub(crate) fn pacing_text(loaded: &LoadedConfig) -> String {
    let timing = loaded.config.timing();
    match timing.paced() {
        _ if timing.is_real_time() => {
            "real time: the plant paces the cycle on CLOCK_MONOTONIC".to_string()
        }
        Some(factor) => format!(
            "simulated time, paced to {factor} x the wall clock (a stall of this machine slows it \
             down; --realtime for real time)"
        ),
        None => "simulated time, as fast as the processes allow".to_string(),
    }
}

fn up(
    config_path: &Path,
    loaded: &LoadedConfig,
    pacing: &Pacing,
    bin_dir: Option<&Path>,
) -> Result<i32> {
    let dir = run_dir("up");
    let (mut stack, effective, _probe) = start_sim_stack(
        config_path,
        loaded,
        pacing,
        bin_dir,
        ServiceLogs::Inherit,
        &dir,
        None,
    )?;
    for (name, pid) in stack.processes() {
        eprintln!("exoctl: started {name} (pid {pid})");
    }
    if let Some(key) = stack.recording_key() {
        let id = recording::key::RecordingKey::load(&key)
            .map_or_else(|e| e.to_string(), |k| k.id().to_string());
        eprintln!(
            "exoctl: recordings of this stack are sealed with key {id} ({}; kept after the \
             stack ends, among the keys of the deployment's last {} ended stacks: `exoctl \
             verify {} --key {}`)",
            key.display(),
            exoctl::stack::KEPT_KEY_FOLDERS,
            effective
                .config
                .recorder
                .directory_for(&dir.join("exo.toml"))
                .display(),
            key.display()
        );
    }
    eprintln!(
        "exoctl: stack up (ipc prefix {:?}), {}; Ctrl-C ends it",
        loaded.config.ipc.prefix,
        pacing_text(&effective)
    );
    while !termination_requested() {
        for event in stack.supervise() {
            eprintln!("exoctl: {event}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!("exoctl: stopping the stack");
    stack.stop(Duration::from_secs(3));
    let _ = std::fs::remove_dir_all(&dir);
    Ok(0)
}

fn reason_text(reason: u32) -> String {
    RejectReason::try_from(reason).map_or_else(|e| e.to_string(), |r| r.name().replace('_', " "))
}

fn operator(
    loaded: &LoadedConfig,
    call: impl Fn(&Requests) -> Result<ipc_types::requests::OperatorResponse>,
    what: &str,
) -> Result<i32> {
    let link = Requests::open(&loaded.config.ipc)?;
    let r = call(&link).with_context(|| format!("{what}: the supervisor did not answer"))?;
    let state = SafetyState::try_from(r.state).map_or("unknown", |s| s.name());
    if r.accepted == 1 {
        exoctl::outln!("{what}: accepted, state {state}");
        Ok(0)
    } else {
        let detail = refusal_detail(&loaded.robot, r.joint, r.value, r.reason);
        exoctl::outln!(
            "{what}: refused ({}{detail}), state {state}",
            reason_text(r.reason)
        );
        Ok(2)
    }
}

/// What an operator refusal names beside its reason: for `joint_moving` the joint and its
/// speed (", elevation at 23.4 deg/s"); nothing for the others.
fn refusal_detail(robot: &robot_model::Robot, joint: u32, value: f64, reason: u32) -> String {
    if reason != RejectReason::JointMoving.as_u32() {
        return String::new();
    }
    let Some(j) = robot.joints.get(joint as usize) else {
        return String::new();
    };
    match j.kind {
        robot_model::JointKind::Revolute => {
            format!(", {} at {:.1} deg/s", j.name, value.to_degrees().abs())
        }
        robot_model::JointKind::Prismatic => {
            format!(", {} at {:.1} mm/s", j.name, (value * 1e3).abs())
        }
    }
}

fn sim_input(
    loaded: &LoadedConfig,
    call: impl Fn(&Requests) -> Result<ipc_types::requests::SimResponse>,
    what: &str,
) -> Result<i32> {
    let link = Requests::open(&loaded.config.ipc)?;
    let r = call(&link).with_context(|| format!("{what}: the simulated plant did not answer"))?;
    if r.accepted == 1 {
        exoctl::outln!("{what}: done at plant time {:.3} s", r.t_ns as f64 * 1e-9);
        Ok(0)
    } else {
        exoctl::outln!("{what}: refused ({})", reason_text(r.reason));
        Ok(2)
    }
}

fn report_controller(
    accepted: u32,
    reason: u32,
    what: &str,
    joint: u32,
    loaded: &LoadedConfig,
) -> Result<i32> {
    if accepted == 1 {
        exoctl::outln!("{what}: accepted");
        return Ok(0);
    }
    let joint_text = loaded
        .robot
        .joints
        .get(joint as usize)
        .map(|j| format!(" (joint {} {})", joint + 1, j.name))
        .unwrap_or_default();
    exoctl::outln!("{what}: refused ({}){joint_text}", reason_text(reason));
    Ok(2)
}

fn move_to(loaded: &LoadedConfig, to_deg: &[f64], duration: f64, impedance: bool) -> Result<i32> {
    let dof = loaded.robot.dof();
    if to_deg.len() != dof {
        bail!(
            "--to needs {dof} values (one per joint of {}), got {}",
            loaded.robot.name,
            to_deg.len()
        );
    }
    if !duration.is_finite() || duration < 0.0 {
        bail!("--duration must be a non-negative number of seconds");
    }
    let target: Vec<f64> = to_deg
        .iter()
        .zip(&loaded.robot.joints)
        .map(|(v, joint)| match joint.kind {
            robot_model::JointKind::Revolute => v.to_radians(),
            robot_model::JointKind::Prismatic => v * 1e-3,
        })
        .collect();
    let mode = if impedance {
        ControlMode::Impedance
    } else {
        ControlMode::Trajectory
    };
    let link = Requests::open(&loaded.config.ipc)?;
    let r = link.move_to(&target, duration, mode)?;
    let code = report_controller(r.accepted, r.reason, "move", r.joint, loaded)?;
    if r.accepted == 1 {
        exoctl::outln!("move: {:.2} s", r.duration_s);
    }
    Ok(code)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configuration_comes_from_the_option_then_the_environment() {
        let given = Path::new("/a/given.toml");
        let env = std::ffi::OsStr::new("/from/env.toml");
        assert_eq!(config_path(Some(given), Some(env)), Ok(given.to_path_buf()));
        assert_eq!(
            config_path(None, Some(env)),
            Ok(PathBuf::from("/from/env.toml"))
        );
    }

    #[test]
    fn without_any_configuration_the_error_says_what_to_pass() {
        let empty = std::ffi::OsStr::new("");
        match config_path(None, Some(empty)) {
            // The control PC's file exists on this machine: it is the one taken.
            Ok(p) => assert_eq!(p, PathBuf::from(SYSTEM_CONFIG)),
            Err(e) => {
                assert!(e.contains("EXO_CONFIG"), "{e}");
                assert!(e.contains("--config deploy/exo.toml"), "{e}");
                assert!(e.contains(SYSTEM_CONFIG), "{e}");
            }
        }
    }

    #[test]
    fn pacing_options_become_sim_overrides() {
        let pacing = |realtime, fast, factor| Pacing {
            realtime,
            fast,
            real_time_factor: factor,
        };
        let mode = |o: &[(&str, toml::Value)]| {
            o.iter()
                .find(|(k, _)| *k == "sim.mode")
                .and_then(|(_, v)| v.as_str().map(String::from))
        };
        let factor = |o: &[(&str, toml::Value)]| {
            o.iter()
                .find(|(k, _)| *k == "sim.real_time_factor")
                .and_then(|(_, v)| v.as_float())
        };
        let default = pacing(false, false, None).overrides(1.0);
        assert_eq!(mode(&default).as_deref(), Some("lockstep"));
        assert_eq!(factor(&default), Some(1.0));
        let fast = pacing(false, true, None).overrides(1.0);
        assert_eq!(factor(&fast), Some(0.0));
        let given = pacing(false, false, Some(2.5)).overrides(1.0);
        assert_eq!(factor(&given), Some(2.5));
        let rt = pacing(true, false, None).overrides(1.0);
        assert_eq!(mode(&rt).as_deref(), Some("realtime"));
        assert_eq!(factor(&rt), None);
        // Real time removes the keys that apply in lockstep only (refused beside it); the
        // lockstep choices keep the file's.
        assert_eq!(pacing(true, false, None).removals(), LOCKSTEP_ONLY_KEYS);
        assert!(pacing(false, true, None).removals().is_empty());
        assert!(pacing(false, false, Some(2.5)).removals().is_empty());
    }

    #[test]
    fn every_pacing_choice_on_the_repository_file_is_a_valid_configuration() {
        let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/exo.toml");
        let dir = std::env::temp_dir().join(format!("exoctl-pacing-{}", std::process::id()));
        for (realtime, fast, factor) in [
            (true, false, None),
            (false, true, None),
            (false, false, Some(2.5)),
            (false, false, None),
        ] {
            let pacing = Pacing {
                realtime,
                fast,
                real_time_factor: factor,
            };
            let dest = dir.join("exo.toml");
            let path = exoctl::effective_config_edited(
                &source,
                &dest,
                pacing.removals(),
                &pacing.overrides(1.0),
            )
            .expect("written");
            let loaded = StackConfig::load(&path).unwrap_or_else(|e| panic!("{pacing:?}: {e}"));
            assert_eq!(
                loaded.config.timing().is_real_time(),
                realtime,
                "{pacing:?}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
