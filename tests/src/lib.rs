//! Test harness: a simulated stack of the real binaries with its own iceoryx2 prefix and root,
//! bounded waits in plant time and wall time, and cleanup.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use exo_config::{LoadedConfig, StackConfig};
use exoctl::link::{Latest, Link, Observed};
use exoctl::stack::{SIM_SERVICES_RECORDED, ServiceLogs, Stack, default_bin_dir};
use ipc_types::{GroundTruth, RawSensors, SafetyState, SafetyStatus};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Multi-process tests run one at a time: each stack keeps both cores busy, and lockstep only
/// gets slower, not more deterministic, when two compete.
static SERIAL: Mutex<()> = Mutex::new(());
static COUNTER: AtomicU32 = AtomicU32::new(0);

/// The lock every [`TestStack`] holds, for a multi-process test that runs a stack another way
/// (e.g. `exoctl demo` as a child process).
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// A unique name for this test's deployment.
pub fn unique_name(test: &str) -> String {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let short: String = test
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(10)
        .collect();
    format!("t{}_{}_{n}", std::process::id(), short)
}

/// Everything one test's deployment owns on disk, removed on drop.
#[derive(Debug)]
pub struct Deployment {
    pub name: String,
    pub dir: PathBuf,
    pub root_path: PathBuf,
    pub config_path: PathBuf,
    pub loaded: LoadedConfig,
}

impl Deployment {
    /// Writes a configuration derived from `deploy/exo.toml` with this test's own prefix and
    /// root path, and `overrides`.
    pub fn new(test: &str, lockstep: bool, overrides: &[(&str, toml::Value)]) -> Deployment {
        let name = unique_name(test);
        let dir = std::env::temp_dir().join(format!("exo-test-{name}"));
        let root_path = PathBuf::from(format!("/dev/shm/exo-test-{name}/"));
        let mut all: Vec<(&str, toml::Value)> = vec![
            ("ipc.prefix", toml::Value::String(format!("{name}_"))),
            (
                "ipc.root_path",
                toml::Value::String(root_path.to_string_lossy().into_owned()),
            ),
            (
                "sim.mode",
                toml::Value::String(if lockstep { "lockstep" } else { "realtime" }.into()),
            ),
            // Lockstep as fast as the processes allow: plant time, not the wall clock, is what
            // every check and budget runs on.
            ("sim.real_time_factor", toml::Value::Float(0.0)),
            // Every test stack records, into its own folder (removed with the deployment).
            (
                "recorder.directory",
                toml::Value::String(dir.join("recordings").to_string_lossy().into_owned()),
            ),
        ];
        all.extend(overrides.iter().cloned());
        let config_path = exoctl::effective_config(
            &repo_root().join("deploy/exo.toml"),
            &dir.join("exo.toml"),
            &all,
        )
        .expect("writing the test configuration");
        let loaded = StackConfig::load(&config_path).expect("the test configuration is valid");
        Deployment {
            name,
            dir,
            root_path,
            config_path,
            loaded,
        }
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root_path);
        // Killed processes leave their shared-memory segments behind.
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.name) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        if std::thread::panicking() {
            eprintln!(
                "test deployment kept for inspection: {}",
                self.dir.display()
            );
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Samples recorded by the harness while it waits.
#[derive(Debug, Default)]
pub struct Recorded {
    pub truth: Vec<GroundTruth>,
    pub raw: Vec<RawSensors>,
    pub status: Vec<SafetyStatus>,
}

/// A running stack of the real binaries, driven over iceoryx2.
pub struct TestStack {
    // Field order matters for drop: the stack stops before the deployment is removed.
    pub stack: Stack,
    pub link: Link,
    pub latest: Latest,
    pub recording: bool,
    pub recorded: Recorded,
    pub deployment: Deployment,
    _serial: MutexGuard<'static, ()>,
}

impl std::fmt::Debug for TestStack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TestStack")
            .field("deployment", &self.deployment.name)
            .finish()
    }
}

/// Wall-clock bound for any single wait in a test.
pub const WAIT: Duration = Duration::from_secs(60);

impl TestStack {
    pub fn start(test: &str, lockstep: bool, overrides: &[(&str, toml::Value)]) -> TestStack {
        let serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let deployment = Deployment::new(test, lockstep, overrides);
        let bin_dir = default_bin_dir().expect("binary folder");
        let stack = Stack::start(
            &bin_dir,
            &deployment.config_path,
            &SIM_SERVICES_RECORDED,
            ServiceLogs::Directory(deployment.dir.join("logs")),
        )
        .expect("starting the stack (build the binaries first: cargo build --release)");
        let link = Link::open(&deployment.loaded.config.ipc).expect("opening the link");
        TestStack {
            stack,
            link,
            latest: Latest::default(),
            recording: false,
            recorded: Recorded::default(),
            deployment,
            _serial: serial,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.deployment.loaded.config.cycle.period_ns()
    }

    pub fn poll(&mut self) {
        let recording = self.recording;
        let rec = &mut self.recorded;
        self.link
            .poll(&mut self.latest, |s| {
                if recording {
                    match s {
                        Observed::Truth(t) => rec.truth.push(*t),
                        Observed::Raw(r) => rec.raw.push(*r),
                        Observed::Status(st) => rec.status.push(*st),
                        _ => {}
                    }
                }
            })
            .expect("polling the stack");
        for event in self.stack.supervise() {
            eprintln!("[{}] {event}", self.deployment.name);
        }
    }

    /// Polls until `done` holds; panics with `what` after [`WAIT`].
    pub fn wait_until(&mut self, what: &str, done: impl Fn(&Latest) -> bool) {
        let started = Instant::now();
        loop {
            self.poll();
            if done(&self.latest) {
                return;
            }
            assert!(
                started.elapsed() < WAIT,
                "timed out waiting for {what}; latest status: {:?}; logs in {}",
                self.latest.status,
                self.deployment.dir.join("logs").display()
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    pub fn plant_time(&self) -> u64 {
        self.latest.truth.map_or(0, |t| t.header.t_ns)
    }

    /// Waits `seconds` of plant time.
    pub fn wait_plant(&mut self, seconds: f64) {
        let until = self.plant_time() + (seconds * 1e9) as u64;
        self.wait_until("plant time", |l| {
            l.truth.is_some_and(|t| t.header.t_ns >= until)
        });
    }

    pub fn state(&self) -> Option<SafetyState> {
        self.latest.status.and_then(|s| s.safety_state())
    }

    pub fn wait_state(&mut self, state: SafetyState) {
        self.wait_until(&format!("state {state}"), |l| {
            l.status.is_some_and(|s| s.safety_state() == Some(state))
        });
    }

    /// Presses the dead-man (fresh edge) and enables; panics if refused.
    pub fn enable(&mut self) {
        self.link.deadman(false).expect("dead-man release");
        self.wait_until("dead-man released", |l| {
            l.status
                .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD == 0)
        });
        let r = self.link.deadman(true).expect("dead-man press");
        assert_eq!(r.accepted, 1, "dead-man press refused");
        self.wait_until("dead-man held", |l| {
            l.status
                .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
        });
        let r = self.link.enable().expect("enable answered");
        assert_eq!(r.accepted, 1, "enable refused: reason {}", r.reason);
        self.wait_state(SafetyState::Enabled);
        self.wait_until("power on", |l| l.truth.is_some_and(|t| t.powered()));
    }

    /// Starts recording truth, raw and status samples (clearing what was recorded before).
    pub fn start_recording(&mut self) {
        self.poll();
        self.recorded = Recorded::default();
        self.recording = true;
    }
}

/// Runs a command with a wall-clock bound; returns (exit code, stdout, stderr). Panics, with
/// the command's stderr, if it does not finish in time.
pub fn run_bounded(mut command: Command, timeout: Duration) -> (Option<i32>, String, String) {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning");
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("waiting") {
            let out = child.wait_with_output().expect("output");
            return (
                status.code(),
                String::from_utf8_lossy(&out.stdout).into_owned(),
                String::from_utf8_lossy(&out.stderr).into_owned(),
            );
        }
        if started.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "command did not finish within {timeout:?}; stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
