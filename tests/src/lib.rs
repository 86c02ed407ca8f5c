//! Test harness: a simulated stack of the real binaries with its own iceoryx2 prefix and root,
//! bounded waits in plant time and wall time, and cleanup.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use exoctl::link::Latest;
pub use exoctl::session::{Deployment, Folder, Recorded, Session};
use exoctl::stack::{SIM_SERVICES_RECORDED, default_bin_dir};
use ipc_types::{ControlMode, SafetyState};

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

/// Writes a configuration derived from `deploy/exo.toml` with this test's own prefix and root
/// path (`/dev/shm/exo-test-<name>/`), recording into its folder, and `overrides`. The
/// deployment (folder kept if the test fails) is removed on drop.
pub fn deployment(test: &str, lockstep: bool, overrides: &[(&str, toml::Value)]) -> Deployment {
    let name = unique_name(test);
    let dir = std::env::temp_dir().join(format!("exo-test-{name}"));
    // Every test stack records, into its own folder (removed with the deployment).
    let mut all: Vec<(&str, toml::Value)> = vec![(
        "recorder.directory",
        toml::Value::String(dir.join("recordings").to_string_lossy().into_owned()),
    )];
    all.extend(overrides.iter().cloned());
    Deployment::create(
        &repo_root().join("deploy/exo.toml"),
        "exo-test",
        name,
        dir,
        lockstep,
        &all,
        Folder::KeepOnPanic,
    )
    .unwrap_or_else(|e| panic!("writing a valid test configuration: {e:#}"))
}

/// A running stack of the real binaries, driven over iceoryx2: a [`Session`] that panics
/// where the session returns an error, holding the [`serial`] lock.
pub struct TestStack {
    pub session: Session,
    _serial: MutexGuard<'static, ()>,
}

impl std::ops::Deref for TestStack {
    type Target = Session;
    fn deref(&self) -> &Session {
        &self.session
    }
}

impl std::ops::DerefMut for TestStack {
    fn deref_mut(&mut self) -> &mut Session {
        &mut self.session
    }
}

impl std::fmt::Debug for TestStack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TestStack")
            .field("deployment", &self.session.deployment.name)
            .finish()
    }
}

/// Wall-clock bound for any single wait in a test.
pub const WAIT: Duration = Duration::from_secs(60);

impl TestStack {
    pub fn start(test: &str, lockstep: bool, overrides: &[(&str, toml::Value)]) -> TestStack {
        let serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let deployment = deployment(test, lockstep, overrides);
        let bin_dir = default_bin_dir().expect("binary folder");
        let mut session = Session::start(deployment, &bin_dir, &SIM_SERVICES_RECORDED, &[], WAIT)
            .unwrap_or_else(|e| {
                panic!(
                    "starting the stack (build the binaries first: cargo build --release): \
                         {e:#}"
                )
            });
        session.echo_events = true;
        TestStack {
            session,
            _serial: serial,
        }
    }

    pub fn poll(&mut self) {
        self.session.poll().expect("polling the stack");
    }

    /// Polls until `done` holds; panics with `what` after [`WAIT`].
    pub fn wait_until(&mut self, what: &str, done: impl Fn(&Latest) -> bool) {
        if let Err(e) = self.session.wait_until(what, done) {
            panic!("{e:#}; latest status: {:?}", self.session.latest.status);
        }
    }

    /// Waits `seconds` of plant time.
    pub fn wait_plant(&mut self, seconds: f64) {
        let until = self.plant_time() + (seconds * 1e9) as u64;
        self.wait_until("plant time", |l| {
            l.truth.is_some_and(|t| t.header.t_ns >= until)
        });
    }

    pub fn wait_state(&mut self, state: SafetyState) {
        self.wait_until(&format!("state {state}"), |l| {
            l.status.is_some_and(|s| s.safety_state() == Some(state))
        });
    }

    /// Presses the dead-man (fresh edge) and enables; panics if refused.
    pub fn enable(&mut self) {
        if let Err(e) = self.session.enable() {
            panic!("{e:#}; latest status: {:?}", self.session.latest.status);
        }
    }

    /// Asks for a minimum-jerk move to `target` (robot joint order, rad) over `duration_s`;
    /// panics, naming `when`, the reason, the joint and the estimate, if it is refused.
    pub fn start_move(&mut self, target: &[f64], duration_s: f64, when: &str) {
        let r = self
            .link
            .move_to(target, duration_s, ControlMode::Trajectory)
            .expect("move answered");
        assert_eq!(
            r.accepted,
            1,
            "{when}: move refused: reason {} joint {}; estimate {:?}",
            r.reason,
            r.joint,
            self.latest.estimate.map(|e| e.q)
        );
    }

    /// Waits until some joint of the arm moves faster than 5 deg/s (ground truth).
    pub fn wait_moving(&mut self) {
        let fast = 5f64.to_radians();
        self.wait_until("the arm moving", |l| {
            l.truth.is_some_and(|t| t.qd.iter().any(|v| v.abs() > fast))
        });
    }

    /// Starts recording truth, raw and status samples (clearing what was recorded before).
    pub fn start_recording(&mut self) {
        self.session.start_recording().expect("polling the stack");
    }
}

/// `exoctl status --json` of the deployment at `config`, parsed, with exit code 0 or, if
/// `no_stack_answering_is_a_report`, 3 (no stack answering) accepted; panics otherwise.
pub fn exoctl_status_json(
    config: &Path,
    no_stack_answering_is_a_report: bool,
) -> serde_json::Value {
    let mut exoctl = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    exoctl
        .arg("--config")
        .arg(config)
        .args(["status", "--json"]);
    let (code, out, err) = run_bounded(exoctl, WAIT);
    let accepted = code == Some(0) || (no_stack_answering_is_a_report && code == Some(3));
    assert!(accepted, "exoctl status --json exited {code:?}: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("status JSON: {e}: {out}"))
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

/// Stops `s`'s stack (the recorder seals its file on SIGTERM) and replays each recording of its
/// deployment with `exoctl replay --json`: the supervisor's step and requests fed the recorded
/// inputs and facts. Returns every file's report; panics if there is none or a replay does not
/// run.
pub fn stop_and_replay(s: &mut TestStack) -> Vec<serde_json::Value> {
    s.session.stack.stop(Duration::from_secs(10));
    let dir = s.session.deployment.dir.join("recordings");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    assert!(!files.is_empty(), "no sealed recording in {dir:?}");
    files
        .iter()
        .map(|file| {
            let mut exoctl = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
            exoctl.arg("replay").arg("--json").arg(file);
            let (code, out, err) = run_bounded(exoctl, Duration::from_secs(300));
            let v: serde_json::Value = serde_json::from_str(out.trim())
                .unwrap_or_else(|e| panic!("replay JSON of {file:?} ({e}): {out}{err}"));
            assert!(
                code == Some(0) || code == Some(4),
                "replay of {file:?}: {v} {err}"
            );
            v
        })
        .collect()
}
