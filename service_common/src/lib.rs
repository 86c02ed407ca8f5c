//! Shell helpers shared by the service binaries: configuration loading, the iceoryx2 node and
//! typed ports, waiting on events, time, signals, exit codes, the log, real-time setup and the
//! service's presence towards systemd and `exoctl status`.
//!
//! Everything here is "thin shell": it moves bytes and time into the pure step functions of the
//! services and back out. No control or safety decision is made here.

pub mod identity;
pub mod logging;
pub mod notify;
pub mod parent;
pub mod ports;
pub mod presence;
pub mod procfs;
pub mod realtime;
pub mod shell;
pub mod tamper;
pub mod wakeup_probe;

use ipc_topics::StackService;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use exo_config::{IpcConfig, LoadedConfig, StackConfig};
use iceoryx2::node::NodeBuilder;
use iceoryx2::prelude::{CallbackProgression, Node};
use iceoryx2::prelude::{FileName, NodeName, NodeState, Path as IoxPath, SemanticString};
use iceoryx2_bb_posix::clock::{ClockType, Time};

/// The port traits the processes implement and hand to the loops (for [`delegate_shell!`]).
pub use cycle;
pub use ports::{
    Client, Observer, ObserverRefused, Receiver, Sender, Server, StagePorts, client_count,
    publisher_pids, server_pids, stop_request, subscriber_count, subscriber_pids,
};
pub use presence::Presence;
/// The services log through this (`service_common::tracing::warn!(...)`).
pub use tracing;

/// Process exit codes. systemd's `RestartPreventExitStatus=` uses [`exit::CONFIG_INVALID`] so
/// that a bad configuration is not restarted in a loop.
pub mod exit {
    /// Clean shutdown on SIGTERM/SIGINT.
    pub const OK: i32 = 0;
    /// The configuration (or the robot file it names) is invalid (sysexits EX_CONFIG).
    pub const CONFIG_INVALID: i32 = 78;
    /// Shared memory could not be set up, a port was refused (e.g. a second publisher), or a
    /// service differs from exo's contract for it (sysexits EX_UNAVAILABLE).
    pub const IPC_FAILURE: i32 = 69;
    /// Any other runtime failure.
    pub const RUNTIME_FAILURE: i32 = 70;
}

/// The command line every service takes: the configuration file, and whether it ends with
/// the process that started it.
#[derive(Debug, clap::Parser)]
pub struct ServiceArgs {
    /// The stack's configuration file (TOML).
    #[arg(long, default_value = "/etc/exo/exo.toml")]
    pub config: PathBuf,
    /// Validate the configuration (and the robot file it names), say so, and exit: 0 if it is
    /// valid, 78 if not. Opens no shared memory.
    #[arg(long)]
    pub check_config: bool,
    /// Started by exoctl's stack, process PID: the kernel ends this service (SIGKILL) when
    /// that process does, and it refuses to start if PID is no longer its parent. Never passed
    /// under systemd.
    #[arg(long, value_name = "PID")]
    pub end_with_parent: Option<u32>,
}

/// Loads and validates the configuration, or logs why not and exits with
/// [`exit::CONFIG_INVALID`] (telling systemd why, where it listens).
pub fn load_config_or_exit(service: &str, args: &ServiceArgs) -> LoadedConfig {
    match StackConfig::load(&args.config) {
        Ok(loaded) => loaded,
        Err(e) => {
            logging::error_line(service, &format!("configuration invalid: {e}"));
            let notifier = notify::SystemdNotifier::from_env();
            if let Ok(n) = notifier {
                let _ = n.status(&format!("configuration invalid: {e}"));
            }
            std::process::exit(exit::CONFIG_INVALID);
        }
    }
}

/// Logs a line at info level (journald picks it up). Use it for state transitions and
/// faults, never once per cycle. The service name comes from the log's set-up; `service`
/// stays for the callers' sake.
pub fn log(service: &str, message: impl std::fmt::Display) {
    let _ = service;
    tracing::info!("{message}");
}

/// What a service runs with, as [`ipc_types::ServiceInfo::config_hash`] carries it: the
/// first bytes of SHA-256 over the configuration file's text and the robot file's text, each
/// preceded by its length (so that no split of the same bytes between the two files hashes
/// alike). Exactly the files' texts: every service of a stack reads the same files (exoctl
/// writes one effective configuration per stack), and a service started by hand with another
/// file, or a file edited between two starts, hashes differently.
pub fn config_hash(
    config_text: &str,
    robot_text: &str,
) -> [u8; ipc_types::service_info::CONFIG_HASH_BYTES] {
    use sha2::{Digest, Sha256};
    let mut hasher = Sha256::new();
    hasher.update(b"exo configuration v1\0");
    for text in [config_text, robot_text] {
        hasher.update((text.len() as u64).to_le_bytes());
        hasher.update(text.as_bytes());
    }
    let digest = hasher.finalize();
    let mut hash = [0u8; ipc_types::service_info::CONFIG_HASH_BYTES];
    hash.copy_from_slice(&digest[..ipc_types::service_info::CONFIG_HASH_BYTES]);
    hash
}

static CONFIG_HASH: OnceLock<[u8; ipc_types::service_info::CONFIG_HASH_BYTES]> = OnceLock::new();

/// This process's [`config_hash`] (set by [`run_service`] before `run`; all zero before).
pub fn own_config_hash() -> [u8; ipc_types::service_info::CONFIG_HASH_BYTES] {
    CONFIG_HASH.get().copied().unwrap_or_default()
}

static REALTIME: OnceLock<realtime::RealtimeReport> = OnceLock::new();

/// What this process's real-time setup achieved (set by [`run_service`] before `run`).
pub fn realtime_report() -> Option<&'static realtime::RealtimeReport> {
    REALTIME.get()
}

/// The iceoryx2 configuration of a deployment: the global defaults with the deployment's prefix
/// and root path.
pub fn iceoryx_config(ipc_settings: &IpcConfig) -> Result<iceoryx2::config::Config> {
    let mut config = iceoryx2::config::Config::default();
    config.global.prefix = FileName::new(ipc_settings.prefix.as_bytes())
        .with_context(|| format!("ipc.prefix {:?}", ipc_settings.prefix))?;
    let mut root = ipc_settings.root_path.to_string_lossy().to_string();
    if !root.ends_with('/') {
        root.push('/');
    }
    std::fs::create_dir_all(&root).with_context(|| format!("creating ipc.root_path {root}"))?;
    config.global.set_root_path(
        &IoxPath::new(root.as_bytes()).with_context(|| format!("ipc.root_path {root:?}"))?,
    );
    Ok(config)
}

/// Where iceoryx2 keeps its shared-memory segments on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Removes a deployment's files in [`SHM_DIR`]: what killed processes leave there, and
/// iceoryx2's global management segment, which outlives the prefix's last node. Matched by the
/// whole prefix at the start of the name, so that prefix `x_1_` never removes `x_10_`'s files.
/// For a deployment that has ended (tests, benchmark runs); nothing of it may still be running.
pub fn remove_shared_memory_of(prefix: &str) {
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Creates the process's node and removes what dead nodes of earlier runs left behind (a
/// restarted service would otherwise find its old publisher slot taken).
pub fn create_node(name: &str, config: &iceoryx2::config::Config) -> Result<Node<StackService>> {
    // One short line per warning, the routine dead-node clean-up at info (logging.rs).
    logging::bridge_iceoryx2();
    let node_name = NodeName::new(name).with_context(|| format!("node name {name:?}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .create::<StackService>()
        .with_context(|| format!("creating iceoryx2 node {name}"))?;
    cleanup_dead_nodes(config);
    Ok(node)
}

/// Removes the resources of every dead node of this deployment. Returns how many were removed.
pub fn cleanup_dead_nodes(config: &iceoryx2::config::Config) -> usize {
    let mut removed = 0;
    let _ = Node::<StackService>::list(config, |state| {
        if let NodeState::Dead(dead) = state
            && dead.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// Nanoseconds of CLOCK_MONOTONIC (the time base in real-time mode).
pub fn monotonic_ns() -> u64 {
    match Time::now_with_clock(ClockType::Monotonic) {
        Ok(t) => t.as_duration().as_nanos() as u64,
        // CLOCK_MONOTONIC is mandatory on Linux; if it ever failed, a zero time makes every
        // freshness check fail, which is the safe direction.
        Err(_) => 0,
    }
}

/// The deadline of a cycle's wait for its inputs in this deployment (`StackConfig::timing`):
/// `real_time` in real time (every hardware deployment); in lockstep, where sample times are
/// plant time, a wall-clock timeout of `sim.lockstep_timeout_ms` (only a process that is gone
/// is that slow).
pub fn input_deadline(
    config: &exo_config::StackConfig,
    real_time: cycle::InputDeadline,
) -> cycle::InputDeadline {
    match config.timing().lockstep_timeout_ns() {
        Some(timeout_ns) => cycle::InputDeadline::Timeout { timeout_ns },
        None => real_time,
    }
}

/// CLOCK_MONOTONIC as a cycle's [`cycle::Clock`].
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl cycle::Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until_ns(&self, t_ns: u64) {
        sleep_until_ns(t_ns)
    }
}

/// An identifier of this process instance: differs across restarts (pid and start time).
pub fn instance_id() -> u64 {
    let pid = u64::from(std::process::id());
    (pid << 40) ^ (monotonic_ns() & ((1 << 40) - 1)) ^ 0x5a5a_0000_0000_0000
}

static TERMINATION: AtomicBool = AtomicBool::new(false);

/// Sets [`TERMINATION`] from the signal handler (an atomic store: async-signal-safe).
fn on_termination_signal(_: iceoryx2_bb_posix::signal::FetchableSignal) {
    TERMINATION.store(true, Ordering::Relaxed);
}

static ON_TERMINATION: fn(iceoryx2_bb_posix::signal::FetchableSignal) = on_termination_signal;

/// True once SIGINT or SIGTERM arrived (sticky). The first call registers a handler that sets
/// the flag itself: iceoryx2 keeps only the last signal, so a SIGCONT right after SIGTERM (as
/// systemd sends when stopping a unit) would otherwise erase the stop request.
pub fn termination_requested() -> bool {
    static REGISTERED: std::sync::Once = std::sync::Once::new();
    REGISTERED.call_once(|| {
        use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal, SignalHandler};
        let signals = vec![
            NonFatalFetchableSignal::Terminate.into(),
            NonFatalFetchableSignal::Interrupt.into(),
        ];
        // Kept for the life of the process: dropping the guard would unregister it.
        if let Ok(guard) = SignalHandler::register_multiple_signals(&signals, &ON_TERMINATION) {
            std::mem::forget(guard);
        }
    });
    if TERMINATION.load(Ordering::Relaxed) {
        return true;
    }
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        TERMINATION.store(true, Ordering::Relaxed);
        return true;
    }
    false
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it already has).
pub fn sleep_until_ns(deadline_ns: u64) {
    let now = monotonic_ns();
    if deadline_ns > now {
        std::thread::sleep(Duration::from_nanos(deadline_ns - now));
    }
}

/// The whole life of a service process: parse `--config`, end with the process that started
/// it if told so (`--end-with-parent`, [`parent`]), load and validate the configuration
/// (exit [`exit::CONFIG_INVALID`] if it is bad), create the iceoryx2 node of the deployment, run
/// `run` until it returns, and exit with the code its result means.
pub fn run_service(
    name: &'static str,
    run: impl FnOnce(&LoadedConfig, &Node<StackService>) -> Result<()>,
) -> ! {
    run_service_refusing(name, |_| None, run)
}

/// As [`run_service`], with a check of what this service in particular cannot run with
/// (`refuse` returns why, naming key, value and what is allowed): a valid configuration this
/// service has no means for (io and a backend it has no driver for) is refused like an invalid
/// one — exit [`exit::CONFIG_INVALID`], also with `--check-config` — before any real-time setup
/// or shared memory.
pub fn run_service_refusing(
    name: &'static str,
    refuse: impl FnOnce(&LoadedConfig) -> Option<String>,
    run: impl FnOnce(&LoadedConfig, &Node<StackService>) -> Result<()>,
) -> ! {
    use clap::Parser;
    logging::init(name);
    let args = ServiceArgs::parse();
    // First, before anything that takes time: from here on the service cannot outlive the
    // exoctl that started it.
    if let Some(pid) = args.end_with_parent
        && let Err(e) = parent::end_with_parent_process(pid)
    {
        logging::error_line(name, &e);
        std::process::exit(exit::RUNTIME_FAILURE);
    }
    let loaded = load_config_or_exit(name, &args);
    if let Some(why) = refuse(&loaded) {
        let text = format!("configuration invalid: {}: {why}", loaded.path.display());
        logging::error_line(name, &text);
        if let Ok(n) = notify::SystemdNotifier::from_env() {
            let _ = n.status(&text);
        }
        std::process::exit(exit::CONFIG_INVALID);
    }
    if args.check_config {
        tracing::info!(
            "configuration valid: {} (robot {} from {})",
            loaded.path.display(),
            loaded.robot.name,
            loaded.robot_path.display()
        );
        std::process::exit(exit::OK);
    }
    CONFIG_HASH.get_or_init(|| config_hash(&loaded.text, &loaded.robot_text));
    let result = iceoryx_config(&loaded.config.ipc)
        .and_then(|iox| create_node(name, &iox))
        .and_then(|node| {
            // Before the ports: their shared memory is mapped after mlockall and so locked too.
            let report = REALTIME.get_or_init(|| realtime::apply(name, &loaded.config));
            if report.complete() {
                tracing::info!("real-time: {report}");
            } else {
                tracing::warn!("real-time: {report}");
            }
            // No wake-up probe here: at start-up the stages share a CPU while the others lock
            // and fault in their memory, so a probe would measure the stack's start, not the
            // machine. exoctl measures the machine before it starts a stack (`exoctl probe`).
            run(&loaded, &node)
        });
    exit_with(name, result)
}

/// A failure of a service's `run` that a restart cannot cure: something the configuration or
/// the unit provides is unusable (exit [`exit::CONFIG_INVALID`], which systemd does not
/// restart). The text names the file or key, the value and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SetupRefused(pub String);

impl std::fmt::Display for SetupRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for SetupRefused {}

/// Converts the result of a service's `run` into its exit code, printing the error chain.
pub fn exit_with(service: &str, result: Result<()>) -> ! {
    let notifier =
        notify::SystemdNotifier::from_env().unwrap_or_else(|_| notify::SystemdNotifier::disabled());
    match result {
        Ok(()) => {
            let _ = notifier.stopping();
            log(service, "stopped");
            std::process::exit(exit::OK)
        }
        Err(e) => {
            let _ = notifier.status(&format!("failed: {e:#}"));
            logging::error_line(service, &format!("{e:#}"));
            let code = if is_ipc_refusal(&e) {
                exit::IPC_FAILURE
            } else if e.downcast_ref::<SetupRefused>().is_some() {
                exit::CONFIG_INVALID
            } else {
                exit::RUNTIME_FAILURE
            };
            std::process::exit(code)
        }
    }
}

/// True if `error` means that this deployment's shared memory is not as exo defines it: a port
/// was refused (another live process holds the one publisher or server slot), or a service
/// differs from exo's contract for it (`ipc_topics::contract`), wherever in the error's chain.
pub fn is_ipc_refusal(error: &anyhow::Error) -> bool {
    error.downcast_ref::<ports::PortRefused>().is_some()
        || error
            .chain()
            .any(|cause| cause.is::<ipc_topics::contract::ContractMismatch>())
}

/// A live process of the deployment, as iceoryx2's node registry sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveNode {
    pub name: String,
    pub pid: i32,
}

/// Every node of the deployment whose process is alive.
pub fn live_nodes(config: &iceoryx2::config::Config) -> Vec<LiveNode> {
    use iceoryx2::node::NodeView;
    let mut nodes = Vec::new();
    let _ = Node::<StackService>::list(config, |state| {
        if let NodeState::Alive(view) = &state
            && let Some(details) = view.details()
        {
            nodes.push(LiveNode {
                name: details.name().as_str().to_string(),
                pid: details.process_id().value(),
            });
        }
        CallbackProgression::Continue
    });
    nodes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_have_deadlines_in_real_time_and_wall_clock_timeouts_only_in_lockstep() {
        let real_time = cycle::InputDeadline::AfterSample { budget_ns: 900_000 };
        let mut config = StackConfig::default();
        config.sim.lockstep_timeout_ms = 30;
        assert_eq!(
            input_deadline(&config, real_time),
            cycle::InputDeadline::Timeout {
                timeout_ns: 30_000_000
            }
        );
        config.sim.mode = exo_config::SimMode::Realtime;
        assert_eq!(input_deadline(&config, real_time), real_time);
        // Hardware: real time, whatever [sim]'s defaults say.
        config.sim.mode = exo_config::SimMode::Lockstep;
        config.io.backend = exo_config::IoBackend::Ethercat;
        assert_eq!(input_deadline(&config, real_time), real_time);
    }

    #[test]
    fn the_config_hash_changes_with_either_file_and_with_nothing_else() {
        let a = config_hash("[robot]\nfile = \"r.toml\"\n", "name = \"ARMin III\"\n");
        assert_eq!(
            a,
            config_hash("[robot]\nfile = \"r.toml\"\n", "name = \"ARMin III\"\n")
        );
        assert_ne!(
            a,
            config_hash("[robot]\nfile = \"r.toml\"\n\n", "name = \"ARMin III\"\n")
        );
        assert_ne!(
            a,
            config_hash("[robot]\nfile = \"r.toml\"\n", "name = \"ARMin IV\"\n")
        );
        // The same bytes split differently between the two files are other files.
        assert_ne!(config_hash("ab", "c"), config_hash("a", "bc"));
        assert_ne!(a, [0; ipc_types::service_info::CONFIG_HASH_BYTES]);
    }
}
