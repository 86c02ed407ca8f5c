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
pub use io::{IoBackend, IoConfig};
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

/// `[sim]`: settings of the simulated plant (`io.backend = "sim_plant"` only: a file of any
/// other backend with a `[sim]` section is refused, see [`StackConfig::load`]).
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
    /// How long the wake-up probe measures how late the machine wakes a thread with io's
    /// real-time settings (a cyclictest in a process of its own), judged against the staleness
    /// budget: `exoctl probe` with the stack stopped, and `exoctl up --sim --realtime` and `exoctl
    /// demo --realtime` before they start the stack. 0: no probe. It never refuses to run: it
    /// tells the operator whether stops for stale streams are to be expected.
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

/// How a deployment keeps time: the one answer every service, exoctl and the benchmark take
/// ([`StackConfig::timing`]), derived from what io drives first and from `[sim]` only with the
/// simulated plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing {
    /// Real time: the electronics (or the plant standing in for them) pace the cycle on
    /// CLOCK_MONOTONIC, every input has a deadline within the period, and the cycle processes
    /// apply `[realtime]` (SCHED_FIFO, locked memory, placement).
    RealTime,
    /// Lockstep (the simulated plant only): samples carry plant time, a process waits
    /// `timeout_ms` of wall clock for an input before it takes the producer for gone, nothing
    /// runs with real-time priority, and the plant waits for the wall clock to reach plant
    /// time / `real_time_factor` (0: as fast as the processes allow).
    Lockstep {
        timeout_ms: u64,
        real_time_factor: f64,
    },
}

impl Timing {
    /// True in real time.
    pub const fn is_real_time(&self) -> bool {
        matches!(self, Self::RealTime)
    }

    /// The wall-clock wait for an input in lockstep, ns (`None` in real time, where inputs have
    /// deadlines within the period).
    pub const fn lockstep_timeout_ns(&self) -> Option<u64> {
        match self {
            Self::RealTime => None,
            Self::Lockstep { timeout_ms, .. } => Some(*timeout_ms * 1_000_000),
        }
    }

    /// The real-time factor the plant is paced to, if it waits for the wall clock at all
    /// (lockstep with a factor above 0).
    pub fn paced(&self) -> Option<f64> {
        match self {
            Self::Lockstep {
                real_time_factor, ..
            } if *real_time_factor > 0.0 => Some(*real_time_factor),
            _ => None,
        }
    }

    /// `realtime` or `lockstep`, as `sim.mode` spells them (status, recordings, summaries).
    pub const fn name(&self) -> &'static str {
        match self {
            Self::RealTime => SimMode::Realtime.name(),
            Self::Lockstep { .. } => SimMode::Lockstep.name(),
        }
    }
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
        // Serde's defaults make an absent key and a key set to its default look alike; what
        // the file itself states is in its table.
        let stated: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config
            .validate(&robot)
            .and_then(|()| config.validate_stated(&stated))
            .map_err(|e| ConfigError::Invalid {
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

    /// How this deployment keeps time: real time with any backend but the simulated plant;
    /// with the simulated plant as `sim.mode` says.
    pub fn timing(&self) -> Timing {
        if !self.io.backend.is_simulated() {
            return Timing::RealTime;
        }
        match self.sim.mode {
            SimMode::Realtime => Timing::RealTime,
            SimMode::Lockstep => Timing::Lockstep {
                timeout_ms: self.sim.lockstep_timeout_ms,
                real_time_factor: self.sim.real_time_factor,
            },
        }
    }

    /// Checks what the file states beside the values ([`Self::validate`]), given its table:
    /// `io.backend` is there (a deployment never guesses what it drives); a backend other than
    /// the simulated plant has no `[sim]` section (it would configure a plant that is not
    /// there, and such a deployment always runs in real time); `sim.real_time_factor` and
    /// `sim.lockstep_timeout_ms` are stated only in lockstep, where they apply.
    pub fn validate_stated(&self, stated: &toml::Table) -> Result<(), InvalidValue> {
        let section = |name: &str| stated.get(name).and_then(toml::Value::as_table);
        if section("io").is_none_or(|io| !io.contains_key("backend")) {
            return Err(InvalidValue {
                key: "io.backend".into(),
                value: "(missing)".into(),
                allowed: format!(
                    "{}; every configuration file says what io drives",
                    IoBackend::allowed()
                ),
            });
        }
        let backend = self.io.backend;
        if let Some(sim) = section("sim") {
            if !backend.is_simulated() {
                let (key, value) = match sim.iter().next() {
                    Some((k, v)) => (format!("sim.{k}"), v.to_string()),
                    None => ("sim".to_string(), "[sim]".to_string()),
                };
                return Err(InvalidValue {
                    key,
                    value,
                    allowed: format!(
                        "no [sim] section with io.backend = {:?}: it configures the simulated \
                         plant, and a deployment on hardware always runs in real time",
                        backend.name()
                    ),
                });
            }
            if self.sim.mode == SimMode::Realtime {
                for key in ["real_time_factor", "lockstep_timeout_ms"] {
                    if let Some(value) = sim.get(key) {
                        return Err(InvalidValue {
                            key: format!("sim.{key}"),
                            value: value.to_string(),
                            allowed: "nothing with sim.mode = \"realtime\" (lockstep only: in \
                                      real time the plant paces the cycle on CLOCK_MONOTONIC and \
                                      inputs have deadlines within the period); remove the key"
                                .into(),
                        });
                    }
                }
            }
        }
        Ok(())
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

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    /// Loads `text` (after a `[robot]` section naming the repository's ARMin III) as
    /// `/x/t.toml`.
    fn load(text: &str) -> Result<LoadedConfig, ConfigError> {
        let robot = Path::new(env!("CARGO_MANIFEST_DIR")).join("../robots/armin3.toml");
        let text = format!("[robot]\nfile = {:?}\n{text}", robot.to_string_lossy());
        StackConfig::load_from_str(&text, Path::new("/x/t.toml"))
    }

    fn invalid_key(text: &str) -> (String, String, String) {
        match load(text) {
            Err(ConfigError::Invalid {
                file,
                key,
                value,
                allowed,
            }) => {
                assert_eq!(file, Path::new("/x/t.toml"));
                (key, value, allowed)
            }
            other => panic!("{text}: expected an invalid value, got {other:?}"),
        }
    }

    #[test]
    fn a_file_must_say_what_io_drives() {
        let (key, value, allowed) = invalid_key("[cycle]\nrate_hz = 1000\n");
        assert_eq!((key.as_str(), value.as_str()), ("io.backend", "(missing)"));
        assert!(
            allowed.contains("\"sim_plant\"") && allowed.contains("\"ethercat\""),
            "{allowed}"
        );
        assert!(load("[io]\nbackend = \"sim_plant\"\n").is_ok());
    }

    #[test]
    fn timing_comes_from_the_backend_first_and_from_sim_only_with_the_plant() {
        let sim = load("[io]\nbackend = \"sim_plant\"\n").unwrap().config;
        assert_eq!(
            sim.timing(),
            Timing::Lockstep {
                timeout_ms: 100,
                real_time_factor: 1.0
            },
            "the simulated plant's default is paced lockstep"
        );
        assert_eq!(sim.timing().paced(), Some(1.0));
        assert_eq!(sim.timing().lockstep_timeout_ns(), Some(100_000_000));
        let fast = load(
            "[io]\nbackend = \"sim_plant\"\n[sim]\nreal_time_factor = 0.0\nlockstep_timeout_ms = 40\n",
        )
        .unwrap()
        .config;
        assert_eq!(fast.timing().paced(), None);
        assert_eq!(fast.timing().lockstep_timeout_ns(), Some(40_000_000));
        assert!(!fast.timing().is_real_time());
        let rt = load("[io]\nbackend = \"sim_plant\"\n[sim]\nmode = \"realtime\"\nseed = 3\n")
            .unwrap()
            .config;
        assert_eq!(rt.timing(), Timing::RealTime);
        assert_eq!(rt.timing().lockstep_timeout_ns(), None);
        // A hardware deployment without [sim] runs in real time, whatever [sim]'s defaults say.
        let hw = load("[io]\nbackend = \"ethercat\"\n").unwrap().config;
        assert_eq!(hw.sim.mode, SimMode::Lockstep, "the section's default");
        assert_eq!(hw.timing(), Timing::RealTime);
        assert_eq!(hw.timing().name(), "realtime");
        assert_eq!(sim.timing().name(), "lockstep");
    }

    #[test]
    fn a_hardware_deployment_with_a_sim_section_is_refused_naming_it() {
        let (key, value, allowed) = invalid_key("[io]\nbackend = \"ethercat\"\n[sim]\nseed = 2\n");
        assert_eq!((key.as_str(), value.as_str()), ("sim.seed", "2"));
        assert!(allowed.contains("io.backend = \"ethercat\""), "{allowed}");
        assert!(allowed.contains("real time"), "{allowed}");
        // Even an empty section, and even one that states only the defaults.
        let (key, _, _) = invalid_key("[io]\nbackend = \"ethercat\"\n[sim]\n");
        assert_eq!(key, "sim");
        let (key, value, _) =
            invalid_key("[io]\nbackend = \"ethercat\"\n[sim]\nmode = \"lockstep\"\n");
        assert_eq!((key.as_str(), value.as_str()), ("sim.mode", "\"lockstep\""));
    }

    #[test]
    fn lockstep_keys_are_refused_in_real_time_even_at_their_defaults() {
        for (key, value) in [("real_time_factor", "1.0"), ("lockstep_timeout_ms", "100")] {
            let text = format!(
                "[io]\nbackend = \"sim_plant\"\n[sim]\nmode = \"realtime\"\n{key} = {value}\n"
            );
            let (k, v, allowed) = invalid_key(&text);
            assert_eq!(
                (k.as_str(), v.as_str()),
                (format!("sim.{key}").as_str(), value)
            );
            assert!(allowed.contains("sim.mode = \"realtime\""), "{allowed}");
            assert!(allowed.contains("remove the key"), "{allowed}");
        }
        // In lockstep they apply.
        assert!(
            load("[io]\nbackend = \"sim_plant\"\n[sim]\nmode = \"lockstep\"\nreal_time_factor = 1.0\nlockstep_timeout_ms = 100\n")
                .is_ok()
        );
    }

    #[test]
    fn the_repository_and_control_pc_files_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        for file in ["deploy/exo.toml", "deploy/etc/exo/exo.toml"] {
            let path = root.join(file);
            let text = std::fs::read_to_string(&path).unwrap();
            // The control PC's file names its robot by the installed path; take the repository's.
            let text = text.replace(
                "file = \"robots/armin3.toml\"",
                "file = \"../../../robots/armin3.toml\"",
            );
            let loaded = StackConfig::load_from_str(&text, &path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(loaded.config.io.backend, IoBackend::SimPlant, "{file}");
        }
    }
}
