//! exoctl: the operator and developer command line of the exo stack.

mod demo;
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
    /// The stack's configuration file.
    #[arg(long, global = true, default_value = "/etc/exo/exo.toml")]
    config: PathBuf,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PressRelease {
    Press,
    Release,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Bring the stack up as child processes (development); Ctrl-C ends it.
    Up {
        /// Run against the simulated robot (the only backend `up` supports; on the control PC
        /// the services run under systemd).
        #[arg(long)]
        sim: bool,
        /// Lockstep simulation: deterministic, as fast as the processes allow.
        #[arg(long)]
        lockstep: bool,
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
    /// Controlled stop, then open the relay.
    Disable,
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
    },
    /// Recompute a recording's hash chain and sequence continuity: prints OK with counts
    /// (exit 0), the first segment that does not match (exit 4), or INCOMPLETE for a file a
    /// killed recorder left (exit 5; run `recover`). Exit 1: not readable.
    Verify {
        /// The recording (`.mcap`, or a `.mcap.part` left behind).
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Turn a truncated recording (a killed recorder's `.mcap.part`) into a valid, indexed
    /// file with all its metadata; the unsealed tail gets a segment marked `recovered`.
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
    /// Bring up the simulated ARMin III, run a reach exercise, shut down.
    /// Runs every row of the fault catalogue against a fresh simulated stack in lockstep and
    /// reports detection, reaction, reaction time (plant time) and excursion per row. Exits 1 if
    /// any row fails.
    Campaign {
        #[arg(long)]
        json: bool,
        /// Only this row (e.g. `6` for 6a-6e, or `6b`).
        #[arg(long)]
        only: Option<String>,
        #[arg(long)]
        bin_dir: Option<PathBuf>,
    },
    Demo {
        #[arg(long)]
        json: bool,
        #[arg(long)]
        lockstep: bool,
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
    if let Cmd::Report { file, out } = &cli.command {
        std::process::exit(report(file, out.as_deref()));
    }
    // So do the recorder's offline commands.
    match &cli.command {
        Cmd::Verify { file, json } => std::process::exit(recorder_cmds::verify_cmd(file, *json)),
        Cmd::Recover { file, output } => {
            std::process::exit(recorder_cmds::recover_cmd(file, output.as_deref()))
        }
        Cmd::Replay { file, json } => std::process::exit(recorder_cmds::replay_cmd(file, *json)),
        _ => {}
    }
    let loaded = match StackConfig::load(&cli.config) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("exoctl: configuration invalid: {e}");
            std::process::exit(exit::CONFIG_INVALID);
        }
    };
    match run(&cli, &loaded) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("exoctl: {e:#}");
            std::process::exit(1);
        }
    }
}

fn run(cli: &Cli, loaded: &LoadedConfig) -> Result<i32> {
    match &cli.command {
        Cmd::Up {
            sim,
            lockstep,
            bin_dir,
        } => {
            if !sim {
                bail!(
                    "`exoctl up` runs the simulated robot only: pass --sim (on the control PC the services run as systemd units)"
                );
            }
            up(&cli.config, loaded, *lockstep, bin_dir.as_deref())
        }
        Cmd::Status { json } => status::run(loaded, *json),
        Cmd::Enable => operator(loaded, |l| l.enable(), "enable"),
        Cmd::Disable => operator(loaded, |l| l.disable(), "disable"),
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
        Cmd::Report { file, out } => Ok(report(file, out.as_deref())),
        Cmd::Verify { file, json } => Ok(recorder_cmds::verify_cmd(file, *json)),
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
        } => campaign(&cli.config, *json, only.as_deref(), bin_dir.as_deref()),
        Cmd::Demo {
            json,
            lockstep,
            bin_dir,
        } => demo::run(&cli.config, loaded, *json, *lockstep, bin_dir.as_deref()),
    }
}

/// `exoctl report`: writes the page and prints its path; exit code 1 if that failed.
fn report(file: &Path, out: Option<&Path>) -> i32 {
    match exoctl::report::convert::write_report(file, out) {
        Ok(path) => {
            println!("{}", path.display());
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
    println!(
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
            "row {:<4} {:<4} {:<55} {:>6} / {:>4} ms  {:>6.2} deg  {}{}",
            r.row,
            if r.pass { "ok" } else { "FAIL" },
            r.fault,
            ms,
            budget,
            r.excursion_deg,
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
    if as_json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({
                "rows": results,
                "passed": passed,
                "failed": failed,
            }))?
        );
    } else {
        println!("campaign: {passed} passed, {failed} failed");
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
        .filter(|n| SIM_SERVICES.contains(&n.name.as_str()))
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

/// Starts the simulated stack with its recorder; `recordings` overrides `recorder.directory`.
pub(crate) fn start_sim_stack(
    config_path: &Path,
    loaded: &LoadedConfig,
    lockstep: bool,
    bin_dir: Option<&Path>,
    logs: ServiceLogs,
    dir: &Path,
    recordings: Option<&Path>,
) -> Result<Stack> {
    ensure_no_stack_running(loaded)?;
    let mode = if lockstep { "lockstep" } else { "realtime" };
    let mut overrides = vec![("sim.mode", toml::Value::String(mode.into()))];
    if let Some(r) = recordings {
        overrides.push((
            "recorder.directory",
            toml::Value::String(r.to_string_lossy().into_owned()),
        ));
    }
    let effective = exoctl::effective_config(config_path, &dir.join("exo.toml"), &overrides)?;
    let bin_dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => default_bin_dir()?,
    };
    Stack::start(&bin_dir, &effective, &SIM_SERVICES_RECORDED, logs)
}

fn up(
    config_path: &Path,
    loaded: &LoadedConfig,
    lockstep: bool,
    bin_dir: Option<&Path>,
) -> Result<i32> {
    let dir = run_dir("up");
    let mut stack = start_sim_stack(
        config_path,
        loaded,
        lockstep,
        bin_dir,
        ServiceLogs::Inherit,
        &dir,
        None,
    )?;
    for (name, pid) in stack.processes() {
        eprintln!("exoctl: started {name} (pid {pid})");
    }
    eprintln!(
        "exoctl: stack up (ipc prefix {:?}); Ctrl-C ends it",
        loaded.config.ipc.prefix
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
        println!("{what}: accepted, state {state}");
        Ok(0)
    } else {
        println!("{what}: refused ({}), state {state}", reason_text(r.reason));
        Ok(2)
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
        println!("{what}: done at plant time {:.3} s", r.t_ns as f64 * 1e-9);
        Ok(0)
    } else {
        println!("{what}: refused ({})", reason_text(r.reason));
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
        println!("{what}: accepted");
        return Ok(0);
    }
    let joint_text = loaded
        .robot
        .joints
        .get(joint as usize)
        .map(|j| format!(" (joint {} {})", joint + 1, j.name))
        .unwrap_or_default();
    println!("{what}: refused ({}){joint_text}", reason_text(reason));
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
        println!("move: {:.2} s", r.duration_s);
    }
    Ok(code)
}
