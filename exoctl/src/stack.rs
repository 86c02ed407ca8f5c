//! A simulated stack as child processes of exoctl (development and tests): started, restarted
//! when one exits (as systemd's `Restart=always` would, but not after a configuration error),
//! signalled, and stopped. Nothing in the safety chain depends on this process being alive.
//!
//! Nothing of the stack outlives exoctl, even a SIGKILLed one: every service is started with
//! `--end-with-parent <exoctl's pid>` (`service_common::parent`), so the kernel SIGKILLs it
//! when exoctl's spawning thread exits, and one thread that lives as long as exoctl spawns
//! every service ([`spawn_from_lasting_thread`]): the kernel's parent is the forking
//! *thread*, and a stack started or restarted from a thread that ends would otherwise be
//! killed with it. An orderly end of exoctl still stops the stack with SIGTERM first
//! ([`Stack::stop`]); the parent-death signal is for the end that runs no code.
//!
//! A stack with a recorder gets a recording key of its own: 32 random bytes from
//! `/dev/urandom`, written to `<ipc.root_path>/exoctl-stack-<pid>-<n>/recording-key` (the
//! deployment's runtime directory, never the recordings folder) and handed to the recorder as
//! systemd would hand it a credential (`CREDENTIALS_DIRECTORY`). The key is kept after the
//! stack stops, so that its recordings can be verified with it (`exoctl verify --key`), but
//! not without bound: the stack holds a lock on `<folder>/lock` while it lives (released by
//! the kernel however exoctl ends, so no pid is trusted, reused or not), and each new stack of
//! the deployment removes the folders of ended stacks but the newest [`KEPT_KEY_FOLDERS`]
//! ([`sweep_key_folders`]).

use std::fs::File;
use std::io::{Read, Write};
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, anyhow};
use iceoryx2_bb_posix::process::{Process, ProcessId};
use iceoryx2_bb_posix::signal::Signal;
use ipc_types::ServiceId;
use service_common::exit;
pub use service_common::identity::STACK_MARKER_ENV;
use service_common::parent::END_WITH_PARENT_FLAG;

/// The services of a simulated stack, in start order.
pub const SIM_SERVICES: [ServiceId; 5] = [
    ServiceId::SimPlant,
    ServiceId::Supervisor,
    ServiceId::Io,
    ServiceId::Estimator,
    ServiceId::Controller,
];

/// The recorder service. Not on the control path: it is restarted like the others, but its
/// failure (or absence) never stops anything.
pub const RECORDER: ServiceId = ServiceId::Recorder;

/// The simulated stack with its recorder, in start order: the recorder first, so that the
/// recording starts with the stack's first cycle.
pub const SIM_SERVICES_RECORDED: [ServiceId; 6] = [
    RECORDER,
    ServiceId::SimPlant,
    ServiceId::Supervisor,
    ServiceId::Io,
    ServiceId::Estimator,
    ServiceId::Controller,
];

/// A marker no other stack has: exoctl's pid and the time, and a per-process counter.
fn new_marker() -> String {
    static COUNT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("{:x}-{nanos:x}-{n}", std::process::id())
}

/// How long after an exit a service is started again (systemd `RestartSec=`).
pub const RESTART_DELAY: Duration = Duration::from_millis(200);

/// A signal exoctl or a test sends to a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessSignal {
    Kill,
    Stop,
    Continue,
    Terminate,
}

impl ProcessSignal {
    fn posix(self) -> Signal {
        match self {
            Self::Kill => Signal::Kill,
            Self::Stop => Signal::StopExecution,
            Self::Continue => Signal::Continue,
            Self::Terminate => Signal::Terminate,
        }
    }
}

/// Sends `signal` to process `pid`.
pub fn send_signal(pid: u32, signal: ProcessSignal) -> Result<()> {
    let pid = i32::try_from(pid).map_err(|_| anyhow!("pid {pid} out of range"))?;
    Process::from_pid(ProcessId::new(pid))
        .send_signal(signal.posix())
        .with_context(|| format!("sending {signal:?} to {pid}"))
}

/// What happened to a service, for the operator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StackEvent {
    Exited { service: ServiceId, status: String },
    Restarted { service: ServiceId, pid: u32 },
    NotRestarted { service: ServiceId, reason: String },
}

impl std::fmt::Display for StackEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Exited { service, status } => write!(f, "{service} exited ({status})"),
            Self::Restarted { service, pid } => write!(f, "{service} restarted (pid {pid})"),
            Self::NotRestarted { service, reason } => {
                write!(f, "{service} not restarted: {reason}")
            }
        }
    }
}

#[derive(Debug)]
struct Managed {
    service: ServiceId,
    child: Option<Child>,
    exited_at: Option<Instant>,
    last_status: Option<ExitStatus>,
    restarts: u32,
    /// Restarting is paused for this service (a test that wants it to stay down).
    held_down: bool,
}

/// Where a service's stderr goes.
#[derive(Debug, Clone)]
pub enum ServiceLogs {
    /// Inherit exoctl's stderr (interactive `up`).
    Inherit,
    /// Append to `<dir>/<service>.log`.
    Directory(PathBuf),
}

/// The running simulated stack. Its methods name a service by its [`ipc_types::ServiceId`]
/// (or by the same binary name as text).
#[derive(Debug)]
pub struct Stack {
    bin_dir: PathBuf,
    config: PathBuf,
    logs: ServiceLogs,
    services: Vec<Managed>,
    auto_restart: bool,
    /// Extra environment of every service process (test benches: e.g. a faked wall clock).
    env: Vec<(String, String)>,
    /// This stack's marker ([`STACK_MARKER_ENV`]), in the environment of every service it
    /// starts: the services attest each other's publishers by it (and by executable), so a
    /// binary started by hand beside the stack is a foreign publisher.
    marker: String,
    /// The folder holding this stack's recording key (the recorder's `CREDENTIALS_DIRECTORY`).
    credentials: Option<PathBuf>,
    /// The lock on that folder, held while this stack lives: a stack starting later in the
    /// deployment never removes it ([`sweep_key_folders`]).
    _key_folder_lock: Option<File>,
}

impl Stack {
    /// Starts `services` (binaries in `bin_dir`) with `--config config`.
    pub fn start(
        bin_dir: &Path,
        config: &Path,
        services: &[ServiceId],
        logs: ServiceLogs,
    ) -> Result<Stack> {
        Self::start_with_env(bin_dir, config, services, logs, &[])
    }

    /// [`Self::start`] with extra environment variables for every service (and its restarts).
    pub fn start_with_env(
        bin_dir: &Path,
        config: &Path,
        services: &[ServiceId],
        logs: ServiceLogs,
        env: &[(String, String)],
    ) -> Result<Stack> {
        for service in services {
            let path = bin_dir.join(service.name());
            if !path.is_file() {
                return Err(anyhow!(
                    "service binary {} not found (build with `cargo build --release`, or pass --bin-dir)",
                    path.display()
                ));
            }
        }
        let mut stack = Stack {
            bin_dir: bin_dir.to_path_buf(),
            config: config.to_path_buf(),
            logs,
            services: services
                .iter()
                .map(|service| Managed {
                    service: *service,
                    child: None,
                    exited_at: None,
                    last_status: None,
                    restarts: 0,
                    held_down: false,
                })
                .collect(),
            auto_restart: true,
            env: env.to_vec(),
            marker: env
                .iter()
                .find(|(k, _)| k == STACK_MARKER_ENV)
                .map_or_else(new_marker, |(_, v)| v.clone()),
            credentials: None,
            _key_folder_lock: None,
        };
        if services.contains(&RECORDER) {
            let (dir, lock) = create_recording_key(config)?;
            stack.credentials = Some(dir);
            stack._key_folder_lock = Some(lock);
        }
        for i in 0..stack.services.len() {
            let pid = stack.spawn(i)?;
            if stack.services[i].service == RECORDER && i + 1 < stack.services.len() {
                // A subscriber misses what a publisher sent before it existed: let the
                // recorder open its subscribers before the services it records start. Its
                // failure never stops anything: after the wait the stack starts regardless.
                if !wait_for_recorder(config, pid, RECORDER_READY_WAIT) {
                    eprintln!(
                        "exoctl: the recorder did not report ready within {RECORDER_READY_WAIT:?}; \
                         starting the stack anyway"
                    );
                }
            }
        }
        Ok(stack)
    }

    fn spawn(&mut self, index: usize) -> Result<u32> {
        let service = self.services[index].service;
        let name = service.name();
        let mut command = Command::new(self.bin_dir.join(name));
        command
            .arg("--config")
            .arg(&self.config)
            .arg(END_WITH_PARENT_FLAG)
            .arg(std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .env(STACK_MARKER_ENV, &self.marker);
        if service == RECORDER
            && let Some(dir) = &self.credentials
        {
            command.env("CREDENTIALS_DIRECTORY", dir);
        }
        match &self.logs {
            ServiceLogs::Inherit => {
                command.stderr(Stdio::inherit());
            }
            ServiceLogs::Directory(dir) => {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                let file = File::options()
                    .create(true)
                    .append(true)
                    .open(dir.join(format!("{name}.log")))
                    .with_context(|| format!("opening the log of {name}"))?;
                command.stderr(Stdio::from(file));
            }
        }
        let child =
            spawn_from_lasting_thread(command).with_context(|| format!("starting {name}"))?;
        let pid = child.id();
        let managed = &mut self.services[index];
        managed.child = Some(child);
        managed.exited_at = None;
        Ok(pid)
    }

    /// This stack's marker (the value of [`STACK_MARKER_ENV`] of its services).
    pub fn marker(&self) -> &str {
        &self.marker
    }

    fn index(&self, name: &str) -> Result<usize> {
        self.services
            .iter()
            .position(|m| m.service.name() == name)
            .ok_or_else(|| anyhow!("no service {name} in this stack"))
    }

    /// The recording key this stack's recorder seals with (none without a recorder).
    pub fn recording_key(&self) -> Option<PathBuf> {
        self.credentials
            .as_ref()
            .map(|d| d.join(RECORDING_KEY_CREDENTIAL))
    }

    /// Turns automatic restarts on or off (off while shutting down).
    pub fn set_auto_restart(&mut self, on: bool) {
        self.auto_restart = on;
    }

    /// Keeps `name` down (no restart) until [`Self::release`].
    pub fn hold_down(&mut self, name: impl AsRef<str>) -> Result<()> {
        let name = name.as_ref();
        let i = self.index(name)?;
        self.services[i].held_down = true;
        Ok(())
    }

    /// Lets a held-down service be restarted again.
    pub fn release(&mut self, name: impl AsRef<str>) -> Result<()> {
        let name = name.as_ref();
        let i = self.index(name)?;
        self.services[i].held_down = false;
        Ok(())
    }

    /// Reaps exited services and restarts them after [`RESTART_DELAY`]. Call it regularly.
    pub fn supervise(&mut self) -> Vec<StackEvent> {
        let mut events = Vec::new();
        for i in 0..self.services.len() {
            let managed = &mut self.services[i];
            if let Some(child) = managed.child.as_mut()
                && let Ok(Some(status)) = child.try_wait()
            {
                managed.child = None;
                managed.exited_at = Some(Instant::now());
                managed.last_status = Some(status);
                events.push(StackEvent::Exited {
                    service: managed.service,
                    status: describe(status),
                });
            }
            let managed = &self.services[i];
            let due = managed.child.is_none()
                && managed
                    .exited_at
                    .is_some_and(|t| t.elapsed() >= RESTART_DELAY);
            if !(due && self.auto_restart && !managed.held_down) {
                continue;
            }
            if managed.last_status.and_then(|s| s.code()) == Some(exit::CONFIG_INVALID) {
                if managed.restarts != u32::MAX {
                    events.push(StackEvent::NotRestarted {
                        service: managed.service,
                        reason: "its configuration is invalid".into(),
                    });
                    self.services[i].restarts = u32::MAX;
                }
                continue;
            }
            match self.spawn(i) {
                Ok(pid) => {
                    self.services[i].restarts += 1;
                    events.push(StackEvent::Restarted {
                        service: self.services[i].service,
                        pid,
                    });
                }
                Err(e) => events.push(StackEvent::NotRestarted {
                    service: self.services[i].service,
                    reason: format!("{e:#}"),
                }),
            }
        }
        events
    }

    /// The pid of a running service.
    pub fn pid(&self, name: impl AsRef<str>) -> Option<u32> {
        let name = name.as_ref();
        self.services
            .iter()
            .find(|m| m.service.name() == name)
            .and_then(|m| m.child.as_ref().map(Child::id))
    }

    /// (service, pid) of every running service.
    pub fn processes(&self) -> Vec<(ServiceId, u32)> {
        self.services
            .iter()
            .filter_map(|m| m.child.as_ref().map(|c| (m.service, c.id())))
            .collect()
    }

    /// How often `name` was restarted.
    pub fn restarts(&self, name: impl AsRef<str>) -> u32 {
        let name = name.as_ref();
        self.services
            .iter()
            .find(|m| m.service.name() == name)
            .map_or(0, |m| m.restarts)
    }

    /// Sends `signal` to a running service.
    pub fn signal(&self, name: impl AsRef<str>, signal: ProcessSignal) -> Result<()> {
        let name = name.as_ref();
        let pid = self
            .pid(name)
            .ok_or_else(|| anyhow!("{name} is not running"))?;
        send_signal(pid, signal)
    }

    /// Stops every service: SIGTERM, then SIGKILL for those still there after `grace`.
    pub fn stop(&mut self, grace: Duration) {
        self.auto_restart = false;
        // A stopped (SIGSTOP) child cannot act on SIGTERM until continued. SIGCONT goes only to
        // stopped children, and SIGTERM only once they run again: a SIGCONT pending together
        // with SIGTERM is delivered after it (signals arrive in number order), and the
        // services' signal flag keeps only the last signal, so the termination would be lost.
        let pids: Vec<u32> = self
            .services
            .iter()
            .filter_map(|m| m.child.as_ref().map(Child::id))
            .collect();
        for pid in pids.iter().filter(|p| is_stopped(**p)) {
            let _ = send_signal(*pid, ProcessSignal::Continue);
        }
        let resumed = Instant::now();
        while pids.iter().any(|p| is_stopped(*p)) && resumed.elapsed() < Duration::from_millis(500)
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        for pid in &pids {
            let _ = send_signal(*pid, ProcessSignal::Terminate);
        }
        let started = Instant::now();
        loop {
            let mut running = 0;
            for m in &mut self.services {
                if let Some(child) = m.child.as_mut() {
                    match child.try_wait() {
                        Ok(Some(status)) => {
                            m.last_status = Some(status);
                            m.child = None;
                        }
                        _ => running += 1,
                    }
                }
            }
            if running == 0 {
                break;
            }
            if started.elapsed() > grace {
                for m in &mut self.services {
                    if let Some(mut child) = m.child.take() {
                        let _ = child.kill();
                        let _ = child.wait();
                    }
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The exit status of a service's last run, once it has exited.
    pub fn last_exit(&self, name: impl AsRef<str>) -> Option<ExitStatus> {
        let name = name.as_ref();
        self.services
            .iter()
            .find(|m| m.service.name() == name)
            .and_then(|m| m.last_status)
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
    }
}

/// Spawns `command` from the one thread of this process that spawns services, which lives as
/// long as the process. The services' parent-death signal (`--end-with-parent`) fires when
/// the thread that forked them exits, not when exoctl does: spawned from a caller's thread (a
/// test's, a benchmark's scoped thread), a stack would die when that thread ends, though the
/// `Stack` lived on.
pub fn spawn_from_lasting_thread(command: Command) -> std::io::Result<Child> {
    type Job = (Command, mpsc::Sender<std::io::Result<Child>>);
    static SPAWNER: OnceLock<Result<mpsc::Sender<Job>, String>> = OnceLock::new();
    let spawner = SPAWNER.get_or_init(|| {
        let (jobs, incoming) = mpsc::channel::<Job>();
        std::thread::Builder::new()
            .name("exoctl-spawner".into())
            .spawn(move || {
                // Ends only with the process: the sender lives in a static.
                for (mut command, reply) in incoming {
                    let _ = reply.send(command.spawn());
                }
            })
            .map(|_| jobs)
            .map_err(|e| format!("starting the thread that spawns services: {e}"))
    });
    let spawner = spawner
        .as_ref()
        .map_err(|e| std::io::Error::other(e.clone()))?;
    let (reply, answer) = mpsc::channel();
    spawner
        .send((command, reply))
        .map_err(|_| std::io::Error::other("the thread that spawns services is gone"))?;
    answer
        .recv()
        .map_err(|_| std::io::Error::other("the thread that spawns services did not answer"))?
}

/// The credential name the recorder reads its key from (as in its systemd unit).
pub const RECORDING_KEY_CREDENTIAL: &str = "recording-key";

/// How many key folders of ended stacks a deployment keeps under its runtime root (the newest;
/// a running stack's folder is never counted or removed): enough to verify the recordings of
/// the last few runs, bounded however often stacks start or how they end.
pub const KEPT_KEY_FOLDERS: usize = 8;

/// The start of every stack key folder's name under `ipc.root_path`.
pub const KEY_FOLDER_PREFIX: &str = "exoctl-stack-";

/// The file in a key folder that its stack holds locked while it lives.
pub const KEY_FOLDER_LOCK: &str = "lock";

/// True if a stack holds `dir`'s lock. A folder without a lock file (older than this rule, or
/// of an exoctl killed between making it and locking it) counts as ended.
fn key_folder_in_use(dir: &Path) -> bool {
    match File::open(dir.join(KEY_FOLDER_LOCK)) {
        Ok(file) => matches!(
            file.try_lock_shared(),
            Err(std::fs::TryLockError::WouldBlock)
        ),
        Err(_) => false,
    }
}

/// Removes the key folders (`exoctl-stack-*`) in `root` of stacks that ended — however they
/// ended: the lock dies with its process — but the newest `keep` (by the folder's time of
/// change, set when its key was written). Returns the folders removed. A folder being made
/// by another exoctl at this moment is the newest and so kept. Only real folders count (a
/// symbolic link of that name is left alone).
pub fn sweep_key_folders(root: &Path, keep: usize) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(root) else {
        return Vec::new();
    };
    let mut ended: Vec<(SystemTime, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(KEY_FOLDER_PREFIX)
        })
        .filter_map(|e| {
            let meta = std::fs::symlink_metadata(e.path()).ok()?;
            meta.is_dir()
                .then(|| (meta.modified().unwrap_or(SystemTime::UNIX_EPOCH), e.path()))
        })
        .filter(|(_, dir)| !key_folder_in_use(dir))
        .collect();
    ended.sort_by(|a, b| b.cmp(a));
    ended
        .into_iter()
        .skip(keep)
        .filter_map(|(_, dir)| std::fs::remove_dir_all(&dir).ok().map(|()| dir))
        .collect()
}

/// Creates a fresh random recording key for one stack of the deployment configured in
/// `config`, in its runtime directory (`ipc.root_path`), readable only by this user, after
/// removing the key folders of ended stacks but the newest [`KEPT_KEY_FOLDERS`]. Returns the
/// folder holding it and its lock, held (the stack keeps the file) while the stack lives.
fn create_recording_key(config: &Path) -> Result<(PathBuf, File)> {
    let loaded = exo_config::StackConfig::load(config)
        .map_err(|e| anyhow!("the configuration is invalid: {e}"))?;
    let root = &loaded.config.ipc.root_path;
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    sweep_key_folders(root, KEPT_KEY_FOLDERS);
    // A folder of its own per stack (one exoctl may run several, e.g. the campaign), never
    // one a stack before it used: its recordings are verified with the key it holds.
    let dir = (0u32..)
        .map(|n| root.join(format!("exoctl-stack-{}-{n}", std::process::id())))
        .find_map(
            |dir| match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
                Ok(()) => Some(Ok(dir)),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => None,
                Err(e) => Some(Err(e).with_context(|| format!("creating {}", dir.display()))),
            },
        )
        .unwrap_or_else(|| Err(anyhow!("no free key folder in {}", root.display())))?;
    let lock_path = dir.join(KEY_FOLDER_LOCK);
    let lock = File::options()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&lock_path)
        .with_context(|| format!("creating {}", lock_path.display()))?;
    // Blocking: another exoctl's sweep may be looking at it this instant (a shared lock it
    // drops at once).
    lock.lock()
        .with_context(|| format!("locking {}", lock_path.display()))?;
    let mut key = [0u8; recording::key::GENERATED_KEY_BYTES];
    File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut key))
        .context("reading a recording key from /dev/urandom")?;
    let path = dir.join(RECORDING_KEY_CREDENTIAL);
    File::options()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&path)
        .and_then(|mut f| f.write_all(&key))
        .with_context(|| format!("writing the recording key {}", path.display()))?;
    Ok((dir, lock))
}

/// How long [`Stack::start`] waits for the recorder to be ready before it starts the rest.
pub const RECORDER_READY_WAIT: Duration = Duration::from_secs(5);

/// Waits until the recorder `pid` of the deployment configured in `config` publishes its
/// heartbeat (it does once every subscriber is open). False after `timeout`.
fn wait_for_recorder(config: &Path, pid: u32, timeout: Duration) -> bool {
    use ipc_topics::recorder::RecorderStatusTopic;
    let Ok(loaded) = exo_config::StackConfig::load(config) else {
        return false;
    };
    let Ok(iox) = service_common::iceoryx_config(&loaded.config.ipc) else {
        return false;
    };
    let Ok(node) = service_common::create_node("exoctl_stack", &iox) else {
        return false;
    };
    let Ok(rx) = service_common::Observer::<RecorderStatusTopic>::open(
        &node,
        ipc_topics::topics::CONTROL_BUFFER,
    ) else {
        return false;
    };
    let started = Instant::now();
    while started.elapsed() < timeout {
        let alive = service_common::live_nodes(&iox)
            .iter()
            .any(|n| n.name == RECORDER.name() && u32::try_from(n.pid) == Ok(pid));
        if alive && matches!(rx.latest(), Ok(Some(_))) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// True if process `pid` is stopped (state `T` in `/proc/<pid>/stat`).
fn is_stopped(pid: u32) -> bool {
    use service_common::procfs::{Task, stat};
    stat(Task::Pid(pid)).is_ok_and(|s| s.is_stopped())
}

/// Human description of an exit status.
pub fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => "unknown".into(),
    }
}

/// The folder holding the service binaries: next to the running executable (exoctl lives beside
/// them in `target/<profile>/` and in the install tree); a test binary lives one level deeper.
pub fn default_bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the running executable")?;
    let dir = exe
        .parent()
        .ok_or_else(|| anyhow!("executable has no folder"))?;
    if dir.join("sim_plant").is_file() {
        return Ok(dir.to_path_buf());
    }
    if let Some(up) = dir.parent()
        && up.join("sim_plant").is_file()
    {
        return Ok(up.to_path_buf());
    }
    Ok(dir.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh folder standing for a deployment's runtime root, removed on drop.
    struct Root(PathBuf);

    impl Root {
        fn new(test: &str) -> Root {
            let dir = std::env::temp_dir().join(format!(
                "exoctl-unit-{test}-{}-{}",
                std::process::id(),
                new_marker()
            ));
            std::fs::create_dir_all(&dir).expect("test root");
            Root(dir)
        }

        /// A key folder changed `age_s` seconds ago, with its lock file (locked if `live`).
        fn folder(&self, name: &str, age_s: u64, live: bool) -> (PathBuf, Option<File>) {
            let dir = self.0.join(name);
            std::fs::create_dir(&dir).expect("key folder");
            let lock = File::create(dir.join(KEY_FOLDER_LOCK)).expect("lock file");
            let held = live.then(|| {
                lock.try_lock().expect("locked");
                lock
            });
            File::open(&dir)
                .and_then(|d| d.set_modified(SystemTime::now() - Duration::from_secs(age_s)))
                .expect("folder time");
            (dir, held)
        }
    }

    impl Drop for Root {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn ended_stacks_folders_beyond_the_newest_are_removed_and_running_ones_never() {
        let root = Root::new("sweep");
        // Ten ended stacks, the oldest first, and two running ones older than all of them.
        let ended: Vec<PathBuf> = (0..10)
            .map(|i| {
                root.folder(&format!("exoctl-stack-{i}-0"), 100 - i, false)
                    .0
            })
            .collect();
        let (running_a, _held_a) = root.folder("exoctl-stack-77-0", 1000, true);
        let (running_b, _held_b) = root.folder("exoctl-stack-77-1", 1000, true);
        // Not a key folder: left alone.
        std::fs::create_dir(root.0.join("supervisor-state")).expect("other folder");

        let mut removed = sweep_key_folders(&root.0, 8);
        removed.sort();
        assert_eq!(removed, vec![ended[0].clone(), ended[1].clone()]);
        for dir in &ended[2..] {
            assert!(dir.is_dir(), "{} was kept", dir.display());
        }
        assert!(running_a.is_dir() && running_b.is_dir());
        assert!(root.0.join("supervisor-state").is_dir());
        // Nothing more to remove: the bound holds, and a second sweep is a no-op.
        assert!(sweep_key_folders(&root.0, 8).is_empty());
    }

    #[test]
    fn a_folder_whose_stack_ended_without_a_lock_file_counts_as_ended() {
        let root = Root::new("nolock");
        let dir = root.0.join("exoctl-stack-5-0");
        std::fs::create_dir(&dir).expect("key folder");
        assert_eq!(sweep_key_folders(&root.0, 0), vec![dir.clone()]);
        assert!(!dir.exists());
    }

    #[test]
    fn a_released_lock_is_an_ended_stack() {
        let root = Root::new("released");
        let (dir, held) = root.folder("exoctl-stack-9-0", 5, true);
        assert!(key_folder_in_use(&dir));
        drop(held);
        assert!(!key_folder_in_use(&dir));
        assert_eq!(sweep_key_folders(&root.0, 0), vec![dir]);
    }

    #[test]
    fn a_missing_root_has_nothing_to_sweep() {
        let root = Root::new("missing");
        assert!(sweep_key_folders(&root.0.join("not-there"), 0).is_empty());
    }
}
