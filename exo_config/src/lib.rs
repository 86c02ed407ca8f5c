//! The stack's configuration file: typed sections, defaults and validation with errors that name
//! the file, the key, the value and what is allowed.
//!
//! One TOML file configures the whole deployment; every service loads and validates all of it at
//! start (so a bad file is refused by every service alike). Sections that are absent take their
//! defaults; unknown keys are errors, so that a typo never silently falls back to a default.

pub mod controller;
pub mod estimator;
pub mod io;
pub mod plant;
pub mod recorder;
pub mod supervisor;

use std::path::{Path, PathBuf};

use robot_model::Robot;
use serde::Deserialize;

pub use controller::ControllerConfig;
pub use estimator::EstimatorConfig;
pub use io::IoConfig;
pub use plant::PlantConfig;
pub use recorder::RecorderConfig;
pub use supervisor::SupervisorConfig;

/// A configuration problem, always naming where it is.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// The file could not be read.
    Read { file: PathBuf, message: String },
    /// The file is not valid TOML, has a key of the wrong type, or an unknown key.
    Parse { file: PathBuf, message: String },
    /// A value is outside what is allowed.
    Invalid {
        file: PathBuf,
        key: String,
        value: String,
        allowed: String,
    },
    /// The robot file named by `robot.file` could not be loaded.
    Robot {
        file: PathBuf,
        robot_file: PathBuf,
        message: String,
    },
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Read { file, message } => {
                write!(
                    f,
                    "{}: cannot read configuration: {message}",
                    file.display()
                )
            }
            Self::Parse { file, message } => write!(f, "{}: {message}", file.display()),
            Self::Invalid {
                file,
                key,
                value,
                allowed,
            } => write!(
                f,
                "{}: key `{key}` has value {value}, allowed: {allowed}",
                file.display()
            ),
            Self::Robot {
                file,
                robot_file,
                message,
            } => write!(
                f,
                "{}: key `robot.file` = {:?}: {message}",
                file.display(),
                robot_file.display().to_string()
            ),
        }
    }
}

impl std::error::Error for ConfigError {}

/// A value out of range, before the file name is known. Section validators return these;
/// [`StackConfig::validate`] adds the file.
#[derive(Debug, Clone, PartialEq)]
pub struct InvalidValue {
    /// Full dotted key, e.g. `supervisor.max_stale_cycles`.
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl InvalidValue {
    pub fn new(
        key: impl Into<String>,
        value: impl std::fmt::Debug,
        allowed: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            value: format!("{value:?}"),
            allowed: allowed.into(),
        }
    }
}

/// Checks `min <= value <= max` (and that it is finite).
pub fn check_range(key: &str, value: f64, min: f64, max: f64) -> Result<(), InvalidValue> {
    if value.is_finite() && value >= min && value <= max {
        Ok(())
    } else {
        Err(InvalidValue::new(
            key,
            value,
            format!("a number from {min} to {max}"),
        ))
    }
}

/// Checks `min <= value <= max` for integers.
pub fn check_range_u64(key: &str, value: u64, min: u64, max: u64) -> Result<(), InvalidValue> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(InvalidValue::new(
            key,
            value,
            format!("a whole number from {min} to {max}"),
        ))
    }
}

/// Checks a per-joint list: exactly `n` entries, each within `min..=max`.
pub fn check_joint_list(
    key: &str,
    values: &[f64],
    n: usize,
    min: f64,
    max: f64,
) -> Result<(), InvalidValue> {
    if values.len() != n {
        return Err(InvalidValue::new(
            key,
            values,
            format!("a list of {n} numbers (one per joint of the robot)"),
        ));
    }
    for (j, v) in values.iter().enumerate() {
        check_range(&format!("{key}[{j}]"), *v, min, max)?;
    }
    Ok(())
}

/// `[robot]`: which robot description to load.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// Robot description file, relative to the configuration file's folder.
    pub file: PathBuf,
}

impl Default for RobotSection {
    fn default() -> Self {
        Self {
            file: PathBuf::from("robots/armin3.toml"),
        }
    }
}

/// `[patient]`: the patient strapped in (scales the virtual arm and the controller's model).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PatientConfig {
    /// Body height, m. ARMin III fits 1.50..2.10 m (the ARMin III paper (Nef, Guidali, Riener 2009), Table 4).
    pub height_m: f64,
    /// Body mass, kg.
    pub mass_kg: f64,
}

impl PatientConfig {
    /// The patient as the robot model takes it (the arm's segment masses and lengths follow
    /// from height and mass).
    pub fn model(&self) -> robot_model::Patient {
        robot_model::Patient {
            height_m: self.height_m,
            mass_kg: self.mass_kg,
        }
    }
}

impl Default for PatientConfig {
    fn default() -> Self {
        Self {
            height_m: 1.70,
            mass_kg: 70.0,
        }
    }
}

impl PatientConfig {
    fn validate(&self) -> Result<(), InvalidValue> {
        check_range("patient.height_m", self.height_m, 1.50, 2.10)?;
        check_range("patient.mass_kg", self.mass_kg, 30.0, 200.0)
    }
}

/// `[cycle]`: the control cycle.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CycleConfig {
    /// Cycle rate, Hz (ARMin III: 1 kHz; CINVESRobot-1 ran 500 Hz).
    pub rate_hz: u64,
}

impl Default for CycleConfig {
    fn default() -> Self {
        Self { rate_hz: 1000 }
    }
}

impl CycleConfig {
    pub fn period_ns(&self) -> u64 {
        1_000_000_000 / self.rate_hz.max(1)
    }
}

/// `[ipc]`: the iceoryx2 settings every process of the deployment shares.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Prefix of iceoryx2's shared-memory files: keeps deployments (and tests) apart.
    pub prefix: String,
    /// iceoryx2's root path (on tmpfs).
    pub root_path: PathBuf,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: "exo_".into(),
            root_path: PathBuf::from("/dev/shm/exo/"),
        }
    }
}

impl IpcConfig {
    fn validate(&self) -> Result<(), InvalidValue> {
        let ok = !self.prefix.is_empty()
            && self.prefix.len() <= 32
            && self
                .prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.');
        if !ok {
            return Err(InvalidValue::new(
                "ipc.prefix",
                &self.prefix,
                "1 to 32 characters of A-Z a-z 0-9 _ - .",
            ));
        }
        if !self.root_path.is_absolute() {
            return Err(InvalidValue::new(
                "ipc.root_path",
                &self.root_path,
                "an absolute path",
            ));
        }
        Ok(())
    }
}

/// How the simulated plant paces the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SimMode {
    /// The plant paces the cycle on the wall clock (CLOCK_MONOTONIC), as the electronics would:
    /// for real-time tests and benchmarks. A scheduling stall of the host longer than the
    /// staleness budget stops the robot (correctly: a stream was stale).
    Realtime,
    /// The plant advances one period when io's and the supervisor's outputs for the cycle
    /// have arrived (or a wall-clock timeout says a process is gone), then waits for the wall
    /// clock to catch up with plant time / [`SimConfig::real_time_factor`]. Deterministic; a
    /// host stall slows simulated time down instead of stopping the robot. The default.
    #[default]
    Lockstep,
}

impl SimMode {
    /// The configuration's spelling.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// `[sim]`: simulation settings (ignored with real hardware).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub mode: SimMode,
    /// Lockstep only: simulated seconds per wall-clock second. 1.0 (the default) looks like
    /// real time to a person watching; 0 runs as fast as the processes allow (the tests and the
    /// fault campaign). The plant never runs ahead of `t0 + plant_time / factor`; after a
    /// stall it does not race to catch up but carries on from where the wall clock is, so a
    /// stall only slows simulated time down. No safety check, threshold or budget depends on
    /// it: they all run in plant time.
    pub real_time_factor: f64,
    /// Lockstep only: how long a process waits on the wall clock for an input of the current
    /// cycle before it takes the producer for gone (the plant waits twice as long for io's and
    /// the supervisor's outputs). Plant time is unaffected by it. Generous, so that a
    /// descheduled process on a loaded machine is not mistaken for a dead one.
    pub lockstep_timeout_ms: u64,
    /// Seed of the plant's noise generators.
    pub seed: u64,
    /// Test benches only: every service serves message-fault injection requests
    /// (`exoctl inject <service>:<fault>`, the fault campaign). Off by default and in every
    /// clinical deployment: a tampering port has no place next to a patient.
    pub fault_injection: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            mode: SimMode::Lockstep,
            real_time_factor: 1.0,
            lockstep_timeout_ms: 100,
            seed: 1,
            fault_injection: false,
        }
    }
}

impl SimConfig {
    /// The smallest real-time factor other than 0 (as fast as possible): slower than this a
    /// demo would look frozen.
    pub const MIN_REAL_TIME_FACTOR: f64 = 0.01;
    /// The largest real-time factor.
    pub const MAX_REAL_TIME_FACTOR: f64 = 100.0;

    /// True if the plant waits for the wall clock (lockstep with a factor above 0).
    pub fn paced(&self) -> bool {
        self.mode == SimMode::Lockstep && self.real_time_factor > 0.0
    }

    fn validate(&self) -> Result<(), InvalidValue> {
        let f = self.real_time_factor;
        if !(f == 0.0 || (Self::MIN_REAL_TIME_FACTOR..=Self::MAX_REAL_TIME_FACTOR).contains(&f)) {
            return Err(InvalidValue::new(
                "sim.real_time_factor",
                f,
                format!(
                    "0 (as fast as possible) or {} to {}",
                    Self::MIN_REAL_TIME_FACTOR,
                    Self::MAX_REAL_TIME_FACTOR
                ),
            ));
        }
        check_range_u64(
            "sim.lockstep_timeout_ms",
            self.lockstep_timeout_ms,
            5,
            10_000,
        )
        .map(|_| ())
    }
}

/// `[realtime]`: scheduling of the cycle processes in real-time operation (never in lockstep,
/// where every process runs flat out and real-time priority would starve the machine).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// Apply SCHED_FIFO with the priorities below, where the process is permitted to.
    pub enabled: bool,
    /// Lock all current and future memory (no page faults on the cycle path).
    pub lock_memory: bool,
    /// SCHED_FIFO priorities (1..99). The plant stands in for the electronics and sets the
    /// pace, so it is highest; io and the supervisor, the two processes that can remove motor
    /// power, come next; estimator and controller after them.
    pub sim_plant_priority: u64,
    pub io_priority: u64,
    pub supervisor_priority: u64,
    pub estimator_priority: u64,
    pub controller_priority: u64,
    /// Before its first real-time cycle, every cycle process measures for this long how late the
    /// machine wakes it at its priority (an in-process cyclictest), logs the figures against the
    /// staleness budget and publishes them (`exoctl status`). 0: no probe. It never refuses to
    /// run: it tells the operator whether stops for stale streams are to be expected.
    pub probe_ms: u64,
    /// The deepest CPU idle state allowed while the stack runs, as the exit latency in µs the
    /// kernel may not exceed (its PM QoS CPU latency request, `/dev/cpu_dma_latency`). Held by
    /// io, the process whose wake-up begins every cycle ([`Self::holds_cpu_latency`]), for as
    /// long as it runs; the request is machine-wide, so every stage (and the simulated plant)
    /// wakes under it. 0: idle CPUs poll instead of halting, so a wake-up costs no exit from an
    /// idle state (on this VM the plant's timer wakes about 25 µs sooner at the median). None
    /// (the default): no request.
    pub cpu_latency_us: Option<u64>,
    /// The CPUs each process may run on (`[realtime.cpus]`, e.g. `io = [0]`), applied at start
    /// in real-time operation; a service not listed runs wherever the kernel puts it. The
    /// systemd units' `CPUAffinity=` say the same (checked by the deployment tests).
    pub cpus: CpuPlacement,
}

/// `[realtime.cpus]`: CPU numbers per process; a process not listed is not placed (the default
/// for every process: a configuration cannot know the machine's CPUs). The repository's and the
/// control PC's configuration files set the placement measured best (BENCHMARKS.md,
/// "Placement").
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CpuPlacement {
    pub sim_plant: Option<Vec<u32>>,
    pub io: Option<Vec<u32>>,
    pub supervisor: Option<Vec<u32>>,
    pub estimator: Option<Vec<u32>>,
    pub controller: Option<Vec<u32>>,
    pub recorder: Option<Vec<u32>>,
}

impl CpuPlacement {
    /// The highest CPU number a placement may name.
    pub const MAX_CPU: u32 = 1023;

    /// The processes a placement may name.
    pub const SERVICES: [&'static str; 6] = [
        "sim_plant",
        "io",
        "supervisor",
        "estimator",
        "controller",
        "recorder",
    ];

    /// The CPUs of the named service, if it is placed.
    pub fn of(&self, service: &str) -> Option<&[u32]> {
        match service {
            "sim_plant" => self.sim_plant.as_deref(),
            "io" => self.io.as_deref(),
            "supervisor" => self.supervisor.as_deref(),
            "estimator" => self.estimator.as_deref(),
            "controller" => self.controller.as_deref(),
            "recorder" => self.recorder.as_deref(),
            _ => None,
        }
    }

    fn validate(&self) -> Result<(), InvalidValue> {
        for service in Self::SERVICES {
            let Some(cpus) = self.of(service) else {
                continue;
            };
            let distinct = cpus.iter().enumerate().all(|(i, c)| !cpus[..i].contains(c));
            if cpus.is_empty() || !distinct || cpus.iter().any(|c| *c > Self::MAX_CPU) {
                return Err(InvalidValue::new(
                    format!("realtime.cpus.{service}"),
                    cpus,
                    format!(
                        "a non-empty list of distinct CPU numbers from 0 to {}, e.g. [0]",
                        Self::MAX_CPU
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            lock_memory: true,
            sim_plant_priority: 90,
            io_priority: 85,
            supervisor_priority: 85,
            estimator_priority: 80,
            controller_priority: 80,
            probe_ms: 2000,
            cpu_latency_us: None,
            cpus: CpuPlacement::default(),
        }
    }
}

impl RealtimeConfig {
    /// The largest [`Self::cpu_latency_us`]: beyond a few ms no idle state is deeper.
    pub const MAX_CPU_LATENCY_US: u64 = 10_000;

    /// The configured priority of the named service, if it is a cycle process.
    pub fn priority_of(&self, service: &str) -> Option<u64> {
        match service {
            "sim_plant" => Some(self.sim_plant_priority),
            "io" => Some(self.io_priority),
            "supervisor" => Some(self.supervisor_priority),
            "estimator" => Some(self.estimator_priority),
            "controller" => Some(self.controller_priority),
            _ => None,
        }
    }

    /// True for the process that holds [`Self::cpu_latency_us`]: io, whose wake-up on the
    /// electronics' data begins every cycle (one holder is enough: the request is machine-wide).
    pub fn holds_cpu_latency(service: &str) -> bool {
        service == "io"
    }

    fn validate(&self) -> Result<(), InvalidValue> {
        for (key, value) in [
            ("realtime.sim_plant_priority", self.sim_plant_priority),
            ("realtime.io_priority", self.io_priority),
            ("realtime.supervisor_priority", self.supervisor_priority),
            ("realtime.estimator_priority", self.estimator_priority),
            ("realtime.controller_priority", self.controller_priority),
        ] {
            check_range_u64(key, value, 1, 99)?;
        }
        check_range_u64("realtime.probe_ms", self.probe_ms, 0, 10_000)?;
        if let Some(us) = self.cpu_latency_us {
            check_range_u64("realtime.cpu_latency_us", us, 0, Self::MAX_CPU_LATENCY_US)?;
        }
        self.cpus.validate()
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct StackConfig {
    pub robot: RobotSection,
    pub patient: PatientConfig,
    pub cycle: CycleConfig,
    pub ipc: IpcConfig,
    pub sim: SimConfig,
    pub realtime: RealtimeConfig,
    pub io: IoConfig,
    pub estimator: EstimatorConfig,
    pub controller: ControllerConfig,
    pub supervisor: SupervisorConfig,
    pub plant: PlantConfig,
    pub recorder: RecorderConfig,
}

/// A validated configuration with its robot loaded.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    pub path: PathBuf,
    pub config: StackConfig,
    /// The robot as described by its file (without the patient).
    pub robot: Robot,
    pub robot_path: PathBuf,
    /// The configuration file's text, for recordings and hashes.
    pub text: String,
    /// The robot file's text as it was loaded, for hashes: with the configuration text it is
    /// everything that determines a service's behaviour.
    pub robot_text: String,
}

impl StackConfig {
    /// Reads, parses and validates the file at `path`, and loads the robot it names.
    pub fn load(path: &Path) -> Result<LoadedConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::load_from_str(&text, path)
    }

    /// As [`Self::load`], with the text given; `path` names the file in errors and anchors
    /// `robot.file`.
    pub fn load_from_str(text: &str, path: &Path) -> Result<LoadedConfig, ConfigError> {
        let config: StackConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let base = path.parent().unwrap_or_else(|| Path::new("."));
        let robot_path = if config.robot.file.is_absolute() {
            config.robot.file.clone()
        } else {
            base.join(&config.robot.file)
        };
        let robot = Robot::load(&robot_path).map_err(|e| ConfigError::Robot {
            file: path.to_path_buf(),
            robot_file: config.robot.file.clone(),
            message: e.to_string(),
        })?;
        // Read once more for the hash: the file loaded a moment ago exists.
        let robot_text = std::fs::read_to_string(&robot_path).map_err(|e| ConfigError::Robot {
            file: path.to_path_buf(),
            robot_file: config.robot.file.clone(),
            message: e.to_string(),
        })?;
        config.validate(&robot).map_err(|e| ConfigError::Invalid {
            file: path.to_path_buf(),
            key: e.key,
            value: e.value,
            allowed: e.allowed,
        })?;
        Ok(LoadedConfig {
            path: path.to_path_buf(),
            config,
            robot,
            robot_path,
            text: text.to_string(),
            robot_text,
        })
    }

    /// Checks every value against what is allowed for `robot`.
    pub fn validate(&self, robot: &Robot) -> Result<(), InvalidValue> {
        self.patient.validate()?;
        check_range_u64("cycle.rate_hz", self.cycle.rate_hz, 100, 8000)?;
        self.ipc.validate()?;
        self.sim.validate()?;
        self.realtime.validate()?;
        let period_ns = self.cycle.period_ns();
        self.io.validate(robot, period_ns)?;
        self.estimator.validate(robot, period_ns)?;
        self.controller.validate(robot, period_ns)?;
        self.supervisor.validate(robot, period_ns)?;
        self.plant.validate(robot, period_ns)?;
        self.recorder.validate()?;
        Ok(())
    }
}
