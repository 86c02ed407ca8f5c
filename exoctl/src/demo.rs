//! `exoctl demo`: brings the simulated ARMin III up, runs an ADL-like reach with minimum-jerk
//! trajectories, and shuts down, reporting tracking, cycles, misses and faults.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use exo_config::LoadedConfig;
use exoctl::link::{Latest, Link, Observed};
use exoctl::stack::{ServiceLogs, Stack};
use ipc_types::{ControlMode, FaultCode, MAX_JOINTS, SafetyState, command_flag_bits};
use serde_json::json;

use crate::{run_dir, start_sim_stack};

/// The reach, in degrees for the first four joints (ARMin III: elevation, plane of elevation,
/// internal rotation, elbow): raise the arm, swing it forward, bend the elbow, and back.
const REACH_DEG: [[f64; 4]; 6] = [
    [60.0, 0.0, 0.0, 20.0],
    [110.0, 0.0, 0.0, 20.0],
    [110.0, 60.0, 0.0, 20.0],
    [110.0, 60.0, 0.0, 90.0],
    [110.0, 0.0, 0.0, 20.0],
    [60.0, 0.0, 0.0, 20.0],
];
/// Holding time at the end of each move, s of plant time.
const SETTLE_S: f64 = 0.5;
/// Hold at the far posture, s.
const HOLD_S: f64 = 1.0;
/// Wall-clock bound for the stack to come up.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);

#[derive(Debug, Default)]
struct Tracking {
    n: [u64; MAX_JOINTS],
    sum_sq: [f64; MAX_JOINTS],
    max_abs: [f64; MAX_JOINTS],
    sum_sq_true: [f64; MAX_JOINTS],
}

#[derive(Debug, Default)]
struct Stats {
    estimates: VecDeque<(u64, [f64; MAX_JOINTS])>,
    truths: VecDeque<(u64, [f64; MAX_JOINTS])>,
    tracking: Tracking,
    first_cycle: Option<u64>,
    last_cycle: u64,
    faults: Vec<serde_json::Value>,
    last_fault: u32,
    missed_at_start: Option<u64>,
    missed_now: u64,
}

impl Stats {
    fn observe(&mut self, sample: Observed<'_>, dof: usize) {
        const KEEP: usize = 4096;
        match sample {
            Observed::Truth(t) => {
                self.first_cycle.get_or_insert(t.header.seq);
                self.last_cycle = t.header.seq;
                push_bounded(&mut self.truths, (t.header.t_ns, t.q), KEEP);
            }
            Observed::Estimate(e) => push_bounded(&mut self.estimates, (e.header.t_ns, e.q), KEEP),
            Observed::Raw(r) => {
                self.missed_at_start.get_or_insert(r.commands_missed);
                self.missed_now = r.commands_missed;
            }
            Observed::Command(c) => {
                if c.flags & command_flag_bits::TRAJECTORY_ACTIVE == 0 {
                    return;
                }
                let t = c.header.t_ns;
                let Some((_, q)) = self.estimates.iter().rev().find(|(te, _)| *te == t) else {
                    return;
                };
                let q_true = self
                    .truths
                    .iter()
                    .rev()
                    .find(|(tt, _)| *tt == t)
                    .map(|(_, q)| *q);
                let tr = &mut self.tracking;
                for j in 0..dof {
                    let e = c.q_ref[j] - q[j];
                    tr.n[j] += 1;
                    tr.sum_sq[j] += e * e;
                    tr.max_abs[j] = tr.max_abs[j].max(e.abs());
                    let et = q_true.map_or(e, |qt| c.q_ref[j] - qt[j]);
                    tr.sum_sq_true[j] += et * et;
                }
            }
            Observed::Status(s) => {
                if s.fault != self.last_fault && s.fault != 0 {
                    let name = FaultCode::try_from(s.fault).map_or("unknown", |f| f.name());
                    self.faults.push(json!({ "code": s.fault, "name": name, "joint": s.fault_joint, "t_s": s.fault_t_ns as f64 * 1e-9 }));
                }
                self.last_fault = s.fault;
            }
        }
    }
}

impl Stats {
    /// Counts cycles and misses from now on: start-up, while services come up one by one, is
    /// not part of the exercise.
    fn mark_start(&mut self) {
        self.first_cycle = Some(self.last_cycle);
        self.missed_at_start = Some(self.missed_now);
    }
}

fn push_bounded<T>(q: &mut VecDeque<T>, v: T, keep: usize) {
    if q.len() == keep {
        q.pop_front();
    }
    q.push_back(v);
}

struct Demo<'a> {
    stack: Stack,
    link: Link,
    latest: Latest,
    stats: Stats,
    loaded: &'a LoadedConfig,
}

impl Demo<'_> {
    fn poll(&mut self) -> Result<()> {
        let dof = self.loaded.robot.dof();
        let stats = &mut self.stats;
        self.link
            .poll(&mut self.latest, |s| stats.observe(s, dof))?;
        for event in self.stack.supervise() {
            eprintln!("demo: {event}");
        }
        Ok(())
    }

    /// Polls until `done` or the wall-clock `timeout`.
    fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        done: impl Fn(&Latest) -> bool,
    ) -> Result<()> {
        let started = std::time::Instant::now();
        loop {
            self.poll()?;
            if done(&self.latest) {
                return Ok(());
            }
            if started.elapsed() > timeout || service_common::termination_requested() {
                bail!("timed out waiting for {what}");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn plant_time(&self) -> u64 {
        self.latest.truth.map_or(0, |t| t.header.t_ns)
    }

    /// Waits `seconds` of plant time.
    fn wait_plant(&mut self, seconds: f64) -> Result<()> {
        let until = self.plant_time() + (seconds * 1e9) as u64;
        let wall = Duration::from_secs_f64(seconds * 4.0 + 10.0);
        self.wait_for("plant time", wall, |l| {
            l.truth.is_some_and(|t| t.header.t_ns >= until)
        })?;
        if let Some(s) = self.latest.status
            && s.safety_state() != Some(SafetyState::Enabled)
        {
            let fault = FaultCode::try_from(s.fault).map_or("unknown", |f| f.name());
            bail!("the robot left the enabled state (fault {fault})");
        }
        Ok(())
    }

    fn state_is(&self, state: SafetyState) -> bool {
        self.latest
            .status
            .is_some_and(|s| s.safety_state() == Some(state))
    }

    fn exercise(&mut self) -> Result<()> {
        eprintln!("demo: waiting for all services");
        self.wait_for("all services ready", STARTUP_TIMEOUT, |l| {
            l.status
                .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
                && l.truth.is_some()
        })?;
        self.stats.mark_start();
        eprintln!("demo: all services alive; pressing the dead-man and enabling");
        let r = self.link.deadman(true)?;
        if r.accepted != 1 {
            bail!("the simulated dead-man was refused");
        }
        self.wait_for("the dead-man input", Duration::from_secs(5), |l| {
            l.status
                .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
        })?;
        let r = self.link.enable()?;
        if r.accepted != 1 {
            bail!(
                "enable refused: {}",
                ipc_types::RejectReason::try_from(r.reason).map_or("unknown", |x| x.name())
            );
        }
        self.wait_for("enabled", Duration::from_secs(5), |l| {
            l.status
                .is_some_and(|s| s.safety_state() == Some(SafetyState::Enabled))
        })?;
        let dof = self.loaded.robot.dof();
        let start = self
            .latest
            .estimate
            .map(|e| e.q)
            .ok_or_else(|| anyhow!("no estimate"))?;
        for (i, posture) in REACH_DEG.iter().enumerate() {
            let mut target = start;
            for (j, deg) in posture.iter().enumerate().take(dof) {
                target[j] = deg.to_radians();
            }
            let shown: Vec<String> = target[..dof]
                .iter()
                .map(|q| format!("{:.0}", q.to_degrees()))
                .collect();
            let r = self
                .link
                .move_to(&target[..dof], 0.0, ControlMode::Trajectory)?;
            if r.accepted != 1 {
                bail!(
                    "move to [{}] deg refused: {}",
                    shown.join(", "),
                    ipc_types::RejectReason::try_from(r.reason).map_or("unknown", |x| x.name())
                );
            }
            eprintln!(
                "demo: move {}/{} to [{}] deg over {:.2} s",
                i + 1,
                REACH_DEG.len(),
                shown.join(", "),
                r.duration_s
            );
            self.wait_plant(r.duration_s + SETTLE_S)?;
            if i == 3 {
                eprintln!("demo: holding for {HOLD_S} s");
                self.wait_plant(HOLD_S)?;
            }
        }
        Ok(())
    }

    fn shut_down(&mut self) {
        eprintln!("demo: disabling");
        if self.link.disable().is_ok() {
            let _ = self.wait_for("disabled", Duration::from_secs(5), |l| {
                !l.status.is_some_and(|s| {
                    matches!(
                        s.safety_state(),
                        Some(SafetyState::Enabled | SafetyState::Stopping)
                    )
                })
            });
        }
        let _ = self.link.deadman(false);
        let _ = self.poll();
        eprintln!("demo: stopping the stack");
        self.stack.stop(Duration::from_secs(3));
    }
}

pub fn run(
    config_path: &Path,
    loaded: &LoadedConfig,
    as_json: bool,
    lockstep: bool,
    bin_dir: Option<&Path>,
) -> Result<i32> {
    let dir = run_dir("demo");
    let logs = dir.join("logs");
    // The demo records by default, into its own folder beside its logs.
    let recordings = dir.join("recordings");
    let stack = start_sim_stack(
        config_path,
        loaded,
        lockstep,
        bin_dir,
        ServiceLogs::Directory(logs.clone()),
        &dir,
        Some(&recordings),
    )?;
    let processes = stack.processes();
    let link = Link::open(&loaded.config.ipc)?;
    let mut demo = Demo {
        stack,
        link,
        latest: Latest::default(),
        stats: Stats::default(),
        loaded,
    };
    let outcome = demo.exercise();
    let was_enabled_to_end = outcome.is_ok() && demo.state_is(SafetyState::Enabled);
    demo.shut_down();
    // The recorder finished its file on SIGTERM (renamed from .part); the newest is the last.
    let recording_files = crate::recorder_cmds::finished_recordings(&recordings);
    let recording = recording_files.last().cloned();

    let dof = loaded.robot.dof();
    let tr = &demo.stats.tracking;
    let rms = |sum: &[f64; MAX_JOINTS]| -> Vec<f64> {
        (0..dof)
            .map(|j| {
                if tr.n[j] == 0 {
                    f64::NAN
                } else {
                    (sum[j] / tr.n[j] as f64).sqrt().to_degrees()
                }
            })
            .collect()
    };
    let rms_deg = rms(&tr.sum_sq);
    let rms_true_deg = rms(&tr.sum_sq_true);
    let max_deg: Vec<f64> = (0..dof).map(|j| tr.max_abs[j].to_degrees()).collect();
    let cycles = demo
        .stats
        .last_cycle
        .saturating_sub(demo.stats.first_cycle.unwrap_or(0));
    let missed = demo
        .stats
        .missed_now
        .saturating_sub(demo.stats.missed_at_start.unwrap_or(0));
    let tracking_ok = rms_deg.iter().all(|e| e.is_finite() && *e <= 0.5);
    let ok = outcome.is_ok() && was_enabled_to_end && demo.stats.faults.is_empty() && tracking_ok;
    let error = outcome.as_ref().err().map(|e| format!("{e:#}"));
    let summary = json!({
        "ok": ok,
        "error": error,
        "mode": if lockstep { "lockstep" } else { "realtime" },
        "cycles": cycles,
        "missed_cycles": missed,
        "rms_tracking_error_deg": rms_deg,
        "rms_tracking_error_true_deg": rms_true_deg,
        "max_tracking_error_deg": max_deg,
        "faults": demo.stats.faults,
        "processes": processes.iter().map(|(n, p)| json!({"name": n, "pid": p})).collect::<Vec<_>>(),
        "recording": recording.as_ref().map(|p| p.to_string_lossy().into_owned()),
        "recording_files": recording_files.iter().map(|p| p.to_string_lossy().into_owned()).collect::<Vec<_>>(),
        "logs": logs.to_string_lossy(),
    });
    if as_json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        eprintln!("demo: {}", if ok { "completed" } else { "FAILED" });
        if let Some(e) = &error {
            eprintln!("demo: {e}");
        }
        println!("cycles: {cycles}, missed: {missed}");
        let joints: Vec<&str> = loaded
            .robot
            .joints
            .iter()
            .map(|j| j.name.as_str())
            .collect();
        for j in 0..dof {
            println!(
                "  {:<22} rms {:.3} deg  max {:.3} deg",
                joints[j], rms_deg[j], max_deg[j]
            );
        }
        println!("faults: {}", demo.stats.faults.len());
        println!("service logs: {}", logs.display());
        match &recording {
            Some(r) => println!("recording: {}", r.display()),
            None => println!("recording: none"),
        }
    }
    Ok(if ok { 0 } else { 1 })
}
