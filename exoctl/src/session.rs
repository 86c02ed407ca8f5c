//! A simulated stack of the real binaries in a deployment of its own, driven over iceoryx2: the
//! one harness of the campaign, the integration tests (`tests/src/lib.rs`) and the benchmark.
//!
//! [`Deployment`] is what a run owns on disk — a configuration derived from an operator's file
//! with a unique iceoryx2 prefix and root, its folder — and removes it afterwards, with the
//! shared-memory files its killed processes leave. [`Session`] runs a stack in one and waits for
//! it with a bound on every wait.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use exo_config::{LoadedConfig, StackConfig};
use ipc_types::{
    Command, FaultCode, GroundTruth, RawSensors, SafetyState, SafetyStatus, ServiceId,
};
use service_common::SHM_DIR;

use crate::link::{Latest, Link, Observed};
use crate::stack::{ServiceLogs, Stack};

/// The names of the checks a status reports failing.
pub fn failing_checks(status: &SafetyStatus) -> Vec<&'static str> {
    FaultCode::ALL
        .iter()
        .filter(|f| status.failing_checks & f.check_bit() != 0)
        .map(|f| f.name())
        .collect()
}

/// An enable or a reset now would be refused for a cause that may clear by itself: a check
/// fails (io's output deadline is missed in every cycle before the controller's first command,
/// and those misses stay in the deadline-miss window for its length), or, with the recording
/// policy on (`recorder_required`), the recorder has not been heard yet (a stack is Ready
/// before its recorder may be). What an operator waits out before pressing enable or reset.
pub fn checks_pending(status: &SafetyStatus, recorder_required: bool) -> bool {
    let recorder_pending =
        recorder_required && status.alarms & ipc_types::alarm_bits::RECORDER != 0;
    status.failing_checks != 0 || recorder_pending
}

/// How long an enable waits for a failing check to clear ([`Session::wait_for_checks_to_clear`]):
/// the default deadline-miss window (1 s of plant time) twice over, and a margin.
pub const CHECKS_CLEAR_LIMIT: Duration = Duration::from_secs(3);

/// What happens to a deployment's folder (configuration, logs, recordings) when it is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Folder {
    /// Removed.
    Remove,
    /// Kept, and said so on stderr (`exobench --keep`).
    KeepAndSay,
    /// Kept when the thread is panicking (a failing test's logs), and said so; else removed.
    KeepOnPanic,
    /// Kept without a word: its owner decides (the campaign keeps a failing row's logs).
    Keep,
}

/// Everything one run's deployment owns on disk, removed on drop: its iceoryx2 root, the
/// shared-memory files of its prefix, and (per [`Folder`]) its folder.
#[derive(Debug)]
pub struct Deployment {
    /// Unique name; the iceoryx2 prefix is the name and `_`.
    pub name: String,
    /// Folder of the configuration, the logs and anything else the run writes.
    pub dir: PathBuf,
    /// `ipc.root_path`: `/dev/shm/<family>-<name>/`.
    pub root_path: PathBuf,
    pub config_path: PathBuf,
    pub loaded: LoadedConfig,
    folder: Folder,
}

impl Deployment {
    /// Writes a copy of `source` to `dir/exo.toml` with prefix `<name>_`, root
    /// `/dev/shm/<family>-<name>/`, `sim.mode` lockstep or real time, lockstep as fast as the
    /// processes allow (in real time without the keys that apply in lockstep only), then
    /// `overrides` (later keys win), and loads it.
    pub fn create(
        source: &Path,
        family: &str,
        name: String,
        dir: PathBuf,
        lockstep: bool,
        overrides: &[(&str, toml::Value)],
        folder: Folder,
    ) -> Result<Deployment> {
        let mut all: Vec<(&str, toml::Value)> = vec![(
            "sim.mode",
            toml::Value::String(if lockstep { "lockstep" } else { "realtime" }.into()),
        )];
        let removals: &[&str] = if lockstep {
            // Lockstep as fast as the processes allow: plant time, not the wall clock, is what
            // every check and budget runs on.
            all.push(("sim.real_time_factor", toml::Value::Float(0.0)));
            &[]
        } else {
            &["sim.real_time_factor", "sim.lockstep_timeout_ms"]
        };
        all.extend(overrides.iter().cloned());
        Self::create_edited(source, family, name, dir, removals, &all, folder)
    }

    /// As [`Self::create`], but with the timing `source` states: only the prefix, the root and
    /// `overrides` change (a hardware-style file without `[sim]` stays without it).
    pub fn create_as_written(
        source: &Path,
        family: &str,
        name: String,
        dir: PathBuf,
        overrides: &[(&str, toml::Value)],
        folder: Folder,
    ) -> Result<Deployment> {
        Self::create_edited(source, family, name, dir, &[], overrides, folder)
    }

    fn create_edited(
        source: &Path,
        family: &str,
        name: String,
        dir: PathBuf,
        removals: &[&str],
        overrides: &[(&str, toml::Value)],
        folder: Folder,
    ) -> Result<Deployment> {
        let root_path = PathBuf::from(format!("{SHM_DIR}/{family}-{name}/"));
        let mut all: Vec<(&str, toml::Value)> = vec![
            ("ipc.prefix", toml::Value::String(format!("{name}_"))),
            (
                "ipc.root_path",
                toml::Value::String(root_path.to_string_lossy().into_owned()),
            ),
        ];
        all.extend(overrides.iter().cloned());
        let config_path =
            crate::effective_config_edited(source, &dir.join("exo.toml"), removals, &all)?;
        let loaded = StackConfig::load(&config_path)?;
        Ok(Deployment {
            name,
            dir,
            root_path,
            config_path,
            loaded,
            folder,
        })
    }

    /// The services' log folder.
    pub fn logs(&self) -> PathBuf {
        self.dir.join("logs")
    }

    /// Starts `services` (binaries in `bin_dir`, with `env`) on this deployment's
    /// configuration, logging into [`Self::logs`].
    pub fn start_stack(
        &self,
        bin_dir: &Path,
        services: &[ServiceId],
        env: &[(String, String)],
    ) -> Result<Stack> {
        Stack::start_with_env(
            bin_dir,
            &self.config_path,
            services,
            ServiceLogs::Directory(self.logs()),
            env,
        )
    }

    /// The iceoryx2 prefix: iceoryx2 0.10 names every file it makes in /dev/shm with it at the
    /// start (`<prefix><hash>_….data`, `<prefix><n>.event`, `<prefix><hash>_node….global_mgmt`).
    pub fn prefix(&self) -> String {
        format!("{}_", self.name)
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root_path);
        service_common::remove_shared_memory_of(&self.prefix());
        let keep = match self.folder {
            Folder::Remove => false,
            Folder::Keep => return,
            Folder::KeepAndSay => true,
            Folder::KeepOnPanic => std::thread::panicking(),
        };
        if keep {
            eprintln!("deployment kept for inspection: {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Samples kept while a session records.
#[derive(Debug, Default)]
pub struct Recorded {
    pub truth: Vec<GroundTruth>,
    pub raw: Vec<RawSensors>,
    pub status: Vec<SafetyStatus>,
    pub command: Vec<Command>,
}

/// A running stack in its deployment, with the link that drives it and the latest samples.
pub struct Session {
    // Field order matters for drop: the stack stops and the link closes before the deployment
    // removes their files.
    pub stack: Stack,
    pub link: Link,
    pub latest: Latest,
    /// While true, every truth, raw, status and command sample polled is kept in `recorded`.
    pub recording: bool,
    pub recorded: Recorded,
    /// Print the stack's events (exits, restarts) to stderr as they are seen.
    pub echo_events: bool,
    /// Wall-clock bound of every [`Self::wait_until`].
    pub wait_limit: Duration,
    pub deployment: Deployment,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session")
            .field("deployment", &self.deployment.name)
            .finish()
    }
}

impl Session {
    /// Starts `services` (binaries in `bin_dir`, with `env`) in `deployment`, logging into its
    /// folder, and opens the link.
    pub fn start(
        deployment: Deployment,
        bin_dir: &Path,
        services: &[ServiceId],
        env: &[(String, String)],
        wait_limit: Duration,
    ) -> Result<Session> {
        let stack = deployment.start_stack(bin_dir, services, env)?;
        let link = Link::open(&deployment.loaded.config.ipc)?;
        Ok(Session {
            stack,
            link,
            latest: Latest::default(),
            recording: false,
            recorded: Recorded::default(),
            echo_events: false,
            wait_limit,
            deployment,
        })
    }

    pub fn period_ns(&self) -> u64 {
        self.deployment.loaded.config.cycle.period_ns()
    }

    /// Takes what arrived (kept while recording) and supervises the stack.
    pub fn poll(&mut self) -> Result<()> {
        let recording = self.recording;
        let rec = &mut self.recorded;
        self.link.poll(&mut self.latest, |s| {
            if recording {
                match s {
                    Observed::Truth(t) => rec.truth.push(*t),
                    Observed::Raw(r) => rec.raw.push(*r),
                    Observed::Status(st) => rec.status.push(*st),
                    Observed::Command(c) => rec.command.push(*c),
                    Observed::Estimate(_) => {}
                }
            }
        })?;
        for event in self.stack.supervise() {
            if self.echo_events {
                eprintln!("[{}] {event}", self.deployment.name);
            }
        }
        Ok(())
    }

    /// Polls until `done` holds; an error naming `what` and the logs after
    /// [`Self::wait_limit`].
    pub fn wait_until(&mut self, what: &str, done: impl Fn(&Latest) -> bool) -> Result<()> {
        let started = Instant::now();
        loop {
            self.poll()?;
            if done(&self.latest) {
                return Ok(());
            }
            if started.elapsed() > self.wait_limit {
                bail!(
                    "timed out waiting for {what}; logs in {}",
                    self.deployment.logs().display()
                );
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    pub fn plant_time(&self) -> u64 {
        self.latest.truth.map_or(0, |t| t.header.t_ns)
    }

    /// Waits until plant time reaches `t_ns`.
    pub fn wait_plant_until(&mut self, t_ns: u64) -> Result<()> {
        self.wait_until("plant time", |l| {
            l.truth.is_some_and(|t| t.header.t_ns >= t_ns)
        })
    }

    pub fn state(&self) -> Option<SafetyState> {
        self.latest.status.and_then(|s| s.safety_state())
    }

    pub fn wait_state(&mut self, state: SafetyState) -> Result<()> {
        self.wait_until(&format!("state {state}"), |l| {
            l.status.is_some_and(|s| s.safety_state() == Some(state))
        })
    }

    /// In Off, Ready or Holding, waits (at most [`CHECKS_CLEAR_LIMIT`]) while [`checks_pending`]
    /// or the status says an enable is blocked (`enable_blocked`: a joint still settling, say),
    /// as an operator would before pressing enable: the supervisor refuses an enable meanwhile.
    /// Any other state, or a check still failing after the limit, leaves the verdict to the
    /// enable request.
    pub fn wait_for_checks_to_clear(&mut self) -> Result<()> {
        let started = Instant::now();
        let recorder_required = self.deployment.loaded.config.supervisor.require_recorder;
        loop {
            self.poll()?;
            let waiting = self.latest.status.is_some_and(|s| {
                (checks_pending(&s, recorder_required) || s.enable_blocked != 0)
                    && matches!(
                        s.safety_state(),
                        Some(SafetyState::Off | SafetyState::Ready | SafetyState::Holding)
                    )
            });
            if !waiting || started.elapsed() > CHECKS_CLEAR_LIMIT {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Presses the dead-man (a fresh edge: released first), enables, and waits for Enabled and
    /// then motor power. An error if the plant refuses the press or the supervisor the enable
    /// (with the reason and the checks failing).
    pub fn enable(&mut self) -> Result<()> {
        self.link.deadman(false)?;
        self.wait_until("dead-man released", |l| {
            l.status
                .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD == 0)
        })?;
        let r = self.link.deadman(true)?;
        if r.accepted != 1 {
            bail!("dead-man press refused");
        }
        self.wait_until("dead-man held", |l| {
            l.status
                .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
        })?;
        self.wait_for_checks_to_clear()?;
        let r = self.link.enable()?;
        if r.accepted != 1 {
            let failing = self
                .latest
                .status
                .map_or(Vec::new(), |s| failing_checks(&s));
            bail!(
                "enable refused: reason {} {} (checks failing: {failing:?})",
                r.reason,
                ipc_types::RejectReason::try_from(r.reason).map_or("?", |r| r.name())
            );
        }
        self.wait_state(SafetyState::Enabled)?;
        self.wait_until("power on", |l| l.truth.is_some_and(|t| t.powered()))
    }

    /// Starts recording (clearing what was recorded before), after taking what is pending.
    pub fn start_recording(&mut self) -> Result<()> {
        self.poll()?;
        self.recorded = Recorded::default();
        self.recording = true;
        Ok(())
    }
}
