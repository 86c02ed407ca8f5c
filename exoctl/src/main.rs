//! exoctl: the operator and developer command line of the exo stack.

mod demo;
mod status;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand, ValueEnum};
use exo_config::{LoadedConfig, StackConfig};
use exoctl::link::Link;
use exoctl::stack::{SIM_SERVICES, ServiceLogs, Stack, default_bin_dir};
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
    /// Bring up the simulated ARMin III, run a reach exercise, shut down.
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
            let link = Link::open(&loaded.config.ipc)?;
            let r = link.set_mode(mode)?;
            report_controller(
                r.accepted,
                r.reason,
                &format!("mode {mode}"),
                r.joint,
                loaded,
            )
        }
        Cmd::Demo {
            json,
            lockstep,
            bin_dir,
        } => demo::run(&cli.config, loaded, *json, *lockstep, bin_dir.as_deref()),
    }
}

/// The folder for a run's effective configuration and logs.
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

pub(crate) fn start_sim_stack(
    config_path: &Path,
    loaded: &LoadedConfig,
    lockstep: bool,
    bin_dir: Option<&Path>,
    logs: ServiceLogs,
    dir: &Path,
) -> Result<Stack> {
    ensure_no_stack_running(loaded)?;
    let mode = if lockstep { "lockstep" } else { "realtime" };
    let effective = exoctl::effective_config(
        config_path,
        &dir.join("exo.toml"),
        &[("sim.mode", toml::Value::String(mode.into()))],
    )?;
    let bin_dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => default_bin_dir()?,
    };
    Stack::start(&bin_dir, &effective, &SIM_SERVICES, logs)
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
    call: impl Fn(&Link) -> Result<ipc_types::requests::OperatorResponse>,
    what: &str,
) -> Result<i32> {
    let link = Link::open(&loaded.config.ipc)?;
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
    call: impl Fn(&Link) -> Result<ipc_types::requests::SimResponse>,
    what: &str,
) -> Result<i32> {
    let link = Link::open(&loaded.config.ipc)?;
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
    let link = Link::open(&loaded.config.ipc)?;
    let r = link.move_to(&target, duration, mode)?;
    let code = report_controller(r.accepted, r.reason, "move", r.joint, loaded)?;
    if r.accepted == 1 {
        println!("move: {:.2} s", r.duration_s);
    }
    Ok(code)
}
