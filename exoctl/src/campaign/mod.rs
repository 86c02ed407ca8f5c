//! The fault campaign: every row of the fault catalogue (SAFETY.md) run against a
//! fresh simulated stack in lockstep, with the reaction, its time in plant time and the arm's
//! true motion measured from the ground truth.
//!
//! Each row starts the real binaries with their own iceoryx2 prefix and root, enables the robot
//! with the dead-man held, starts a trajectory, and places the fault on an exact cycle (plant
//! time), so the figures are deterministic. "Visible" is the first cycle whose samples carry
//! the fault (for a killed process: the first cycle its output is missing); "reaction" the
//! first cycle in which the plant has no motor power (relay open or every amplifier off), or
//! the stated soft reaction.
//!
//! The module's parts: `catalogue` (the rows: trigger, visibility, expectation), `triggers`
//! (how each fault is caused on the bench), `judging` (visibility, reaction, excursion,
//! descent, pass or fail); here the bench and the steps of a row: set up its stack, reach the
//! fault's moment, trigger, observe, judge, finish.

mod catalogue;
mod judging;
mod triggers;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use ipc_types::{ControlMode, GroundTruth, SafetyState};
use serde::Serialize;

use crate::session::{Deployment, Folder, Recorded, Session};
use crate::stack::{SIM_SERVICES, SIM_SERVICES_RECORDED};
use catalogue::{Expect, RowSpec, Trigger, Visible, catalogue, row_overrides};
use judging::{descent, final_off, sep};
use triggers::{FAKETIME_LIB, faketime_env};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Wall-clock bound of any single wait (a stack that does not come up, a plant that stalls).
const WAIT: Duration = Duration::from_secs(60);
/// Plant time from the start of the move to the fault: the arm is moving at speed then.
const FAULT_AFTER_S: f64 = 0.6;

/// The descent after power-off is observed for at most this much plant time: a few seconds is
/// long enough for an unbraked arm to reach its end stop and short enough for CI.
pub const DESCENT_MAX_NS: u64 = 3_000_000_000;
/// And for at most this much wall clock: with io or the supervisor gone the lockstep plant
/// advances only after a timeout per cycle (the descent is then reported as not at rest).
const DESCENT_MAX_WALL: Duration = Duration::from_secs(10);
/// The arm is at rest when every joint is slower than this ...
pub const REST_SPEED_DEG_S: f64 = 0.5;
/// ... for this long.
pub const REST_HOLD_NS: u64 = 200_000_000;

/// One row's outcome, as `exoctl campaign --json` prints it.
#[derive(Debug, Clone, Serialize)]
pub struct RowResult {
    /// Catalogue row and variant, e.g. "6b".
    pub row: String,
    /// What was injected.
    pub fault: String,
    /// The check that caught it, or false.
    pub detected: bool,
    /// The latched fault or the flag that showed the reaction.
    pub detection: Option<String>,
    /// What happened, in words.
    pub reaction: String,
    /// Plant time from the first cycle the fault was visible to the reaction.
    pub reaction_ms: Option<f64>,
    pub budget_ms: Option<f64>,
    /// Largest true joint motion from the fault becoming visible to the reaction (for rows
    /// without a stop: over the observation window).
    pub excursion_deg: f64,
    /// The descent after power-off (ground truth, from the cycle motor power went off until the
    /// arm is at rest or [`DESCENT_MAX_NS`] of plant time): largest travel of the worst joint;
    /// None if power stayed on.
    pub descent_deg: Option<f64>,
    /// Peak speed of the worst joint over the descent.
    pub descent_peak_deg_s: Option<f64>,
    /// Travel per joint over the descent (empty if power stayed on).
    pub descent_joint_deg: Vec<f64>,
    /// Peak speed per joint over the descent.
    pub descent_joint_peak_deg_s: Vec<f64>,
    /// Fastest speed at which a joint reached an end stop during the descent; None if none did.
    pub end_stop_impact_deg_s: Option<f64>,
    /// The arm came to rest within the observation (all joints slower than
    /// [`REST_SPEED_DEG_S`] for [`REST_HOLD_NS`]).
    pub descent_at_rest: bool,
    /// Every amplifier current in every cycle was finite and within the joint's limit.
    pub amplifier_safe: bool,
    pub pass: bool,
    /// Why it failed, or remarks.
    pub note: String,
}

impl RowResult {
    /// A row's result before anything was measured: not detected, not passed, no descent.
    fn unmeasured(spec: &RowSpec, amplifier_safe: bool, note: String) -> Self {
        Self {
            row: spec.id.into(),
            fault: spec.what.into(),
            detected: false,
            detection: None,
            reaction: String::new(),
            reaction_ms: None,
            budget_ms: spec.budget_ms,
            excursion_deg: 0.0,
            descent_deg: None,
            descent_peak_deg_s: None,
            descent_joint_deg: Vec::new(),
            descent_joint_peak_deg_s: Vec::new(),
            end_stop_impact_deg_s: None,
            descent_at_rest: false,
            amplifier_safe,
            pass: false,
            note,
        }
    }
}

/// Ids of every row (for `--only` and its error message).
pub fn row_ids() -> Vec<&'static str> {
    catalogue().iter().map(|r| r.id).collect()
}

/// A stack of the real binaries for one row: a [`Session`] in the row's deployment.
struct Bench {
    session: Session,
    bin_dir: PathBuf,
}

impl std::ops::Deref for Bench {
    type Target = Session;
    fn deref(&self) -> &Session {
        &self.session
    }
}

impl std::ops::DerefMut for Bench {
    fn deref_mut(&mut self) -> &mut Session {
        &mut self.session
    }
}

impl Bench {
    /// The bench for `spec`: the stack with the row's configuration, a faked wall clock for the
    /// clock-jump row, and the recorder (and the recording policy) for the recorder row.
    fn for_row(config: &Path, bin_dir: &Path, spec: &RowSpec, work: &Path) -> Result<Bench> {
        let faked_clock = matches!(spec.trigger, Trigger::ClockJump);
        let recorded = matches!(spec.trigger, Trigger::RecorderKilled);
        let extra = row_overrides(config, spec)?;
        Bench::start(
            config,
            bin_dir,
            spec.id,
            work,
            faked_clock,
            recorded,
            &extra,
        )
    }

    fn start(
        source: &Path,
        bin_dir: &Path,
        id: &str,
        work: &Path,
        faked_clock: bool,
        recorded: bool,
        extra: &[(&str, toml::Value)],
    ) -> Result<Bench> {
        let name = format!("campaign{}_{}", std::process::id(), id);
        let dir = work.join(&name);
        let mut overrides = vec![
            ("sim.fault_injection", toml::Value::Boolean(true)),
            // A gone io or supervisor costs the lockstep plant two of these per cycle; short,
            // so the rows of dead processes take seconds, not minutes.
            ("sim.lockstep_timeout_ms", toml::Value::Integer(20)),
        ];
        overrides.extend(extra.iter().cloned());
        if recorded {
            overrides.push(("supervisor.require_recorder", toml::Value::Boolean(true)));
            overrides.push((
                "recorder.directory",
                toml::Value::String(dir.join("recordings").to_string_lossy().into_owned()),
            ));
        }
        // The folder stays: a failing row's logs are named in its note, a passing row's
        // folder is removed by `run_row`.
        let deployment =
            Deployment::create(source, "exo", name, dir, true, &overrides, Folder::Keep)?;
        let mut env = Vec::new();
        if faked_clock {
            if !Path::new(FAKETIME_LIB).is_file() {
                bail!("{FAKETIME_LIB} is missing: install the Debian package faketime");
            }
            std::fs::write(deployment.dir.join("faketime"), "+0\n")?;
            env = faketime_env(&deployment.dir);
        }
        let services: &[ipc_types::ServiceId] = if recorded {
            &SIM_SERVICES_RECORDED
        } else {
            &SIM_SERVICES
        };
        let session = Session::start(deployment, bin_dir, services, &env, WAIT + DESCENT_MAX_WALL)?;
        Ok(Bench {
            session,
            bin_dir: bin_dir.to_path_buf(),
        })
    }

    /// Enabled and powered, and then a few plant cycles more: the controller takes the state
    /// from the status of the previous cycle, so a move sent the instant exoctl sees Enabled
    /// can reach it first and be refused as not enabled (seen on a loaded machine). A few
    /// plant cycles later every service has read it.
    fn enable(&mut self) -> Result<()> {
        self.session.enable()?;
        let settled = self.plant_time() + 5 * self.period_ns();
        self.wait_plant_until(settled)
    }

    /// Enabled, moving along a trajectory (or transparent); returns the plant time at which
    /// the fault is placed.
    fn prepare(&mut self, mode: ControlMode) -> Result<u64> {
        self.wait_until("all services ready", |l| {
            l.status
                .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
        })?;
        self.enable()?;
        let dof = self.deployment.loaded.robot.dof();
        if mode == ControlMode::Transparent {
            let r = self.link.set_mode(ControlMode::Transparent)?;
            if r.accepted != 1 {
                bail!("transparent mode refused: reason {}", r.reason);
            }
        } else {
            let q = self
                .latest
                .estimate
                .ok_or_else(|| anyhow!("no estimate"))?
                .q;
            let mut target: Vec<f64> = q[..dof].to_vec();
            for (j, deg) in [100.0, 30.0, 0.0, 60.0].iter().enumerate().take(dof) {
                if j != 2 {
                    target[j] = deg * DEG;
                }
            }
            let asked_at = self.plant_time();
            self.recording = true;
            self.recorded = Recorded::default();
            let r = self.link.move_to(&target, 2.0, ControlMode::Trajectory)?;
            if r.accepted != 1 {
                bail!("move refused: reason {} joint {}", r.reason, r.joint);
            }
            // The fault is placed in the trajectory's own time: its first moving cycle, from
            // the controller's commands. The plant time read after the answer depends on how
            // fast this process was scheduled, and the arm's state at the fault (which decides
            // the marginal rows, e.g. 28c) would move with it.
            let started = Instant::now();
            let first_moving = loop {
                self.poll()?;
                if let Some(c) = self
                    .recorded
                    .command
                    .iter()
                    .find(|c| c.header.t_ns >= asked_at && c.qd_ref.iter().any(|v| *v != 0.0))
                {
                    break c.header.t_ns;
                }
                if started.elapsed() > self.wait_limit {
                    bail!("the accepted move never started in the controller's commands");
                }
                std::thread::sleep(Duration::from_millis(1));
            };
            self.wait_plant_until(first_moving + 100_000_000)?;
            self.recorded = Recorded::default();
            return Ok(first_moving + (FAULT_AFTER_S * 1e9) as u64);
        }
        let start = self.plant_time();
        self.wait_plant_until(start + 100_000_000)?;
        self.recording = true;
        self.recorded = Recorded::default();
        Ok(start + (FAULT_AFTER_S * 1e9) as u64)
    }

    fn motor_powered(t: &GroundTruth) -> bool {
        t.powered() && t.amp_enabled != 0
    }

    /// The joints' end stops (rad or m), for the descent.
    fn end_stops(&self) -> Vec<(f64, f64)> {
        self.deployment
            .loaded
            .robot
            .joints
            .iter()
            .map(|j| (j.limits.stop_min, j.limits.stop_max))
            .collect()
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        self.stack.stop(Duration::from_secs(3));
    }
}

/// Runs the rows (all, or those whose id starts with `only`), each on a fresh stack, calling
/// `progress` after each. Work files go under `work`; a passing row's are removed.
pub fn run(
    config: &Path,
    bin_dir: &Path,
    only: Option<&str>,
    work: &Path,
    mut progress: impl FnMut(&RowResult),
) -> Result<Vec<RowResult>> {
    let rows: Vec<RowSpec> = catalogue()
        .into_iter()
        .filter(|r| {
            only.is_none_or(|o| {
                r.id == o
                    || (r.id.starts_with(o)
                        && r.id[o.len()..].chars().all(|c| c.is_ascii_alphabetic()))
            })
        })
        .collect();
    if rows.is_empty() {
        bail!(
            "no catalogue row {:?}; rows: {}",
            only.unwrap_or(""),
            row_ids().join(", ")
        );
    }
    let mut results = Vec::new();
    for spec in rows {
        let result = match run_row(config, bin_dir, &spec, work) {
            Ok(r) => r,
            Err(e) => RowResult {
                reaction: "the row could not be run".into(),
                ..RowResult::unmeasured(&spec, true, format!("{e:#}"))
            },
        };
        progress(&result);
        results.push(result);
    }
    Ok(results)
}

/// One row on a fresh bench, step by step.
fn run_row(config: &Path, bin_dir: &Path, spec: &RowSpec, work: &Path) -> Result<RowResult> {
    let mut b = Bench::for_row(config, bin_dir, spec, work)?;
    let at_ns = b.prepare(spec.mode)?;
    let triggered = triggers::trigger(&mut b, spec, at_ns)?;
    observe(&mut b, spec, triggered.at_ns)?;
    triggers::release(&mut b, spec)?;
    let (mut result, off) = judging::judge(&b, spec, triggered)?;
    judging::epilogue(&mut b, spec, off, &mut result)?;
    Ok(finish(&b, result))
}

/// Plant time to observe from the fault on: long enough for the slowest budget, the soft
/// reactions and the no-stop rows.
fn observation_window_ns(spec: &RowSpec) -> u64 {
    match (spec.expect, spec.visible) {
        (_, Visible::MissesInWindow(_)) => 1_500_000_000,
        (
            _,
            Visible::SpeedAbove(_)
            | Visible::TherapySpeedAbove
            | Visible::SoftRomCrossed(_)
            | Visible::PatientRomCrossed(_),
        ) => 1_500_000_000,
        (Expect::NoStop, _) => 500_000_000,
        (Expect::Alarm, _) => 1_500_000_000,
        _ => ((spec.budget_ms.unwrap_or(50.0) * 4.0 + 300.0) * 1e6) as u64,
    }
}

/// Records the row from the fault at `at_ns` over its observation window, or less once motor
/// power has been off for a while; with power off, until the arm is at rest (bounded).
fn observe(b: &mut Bench, spec: &RowSpec, at_ns: u64) -> Result<()> {
    let until = at_ns + observation_window_ns(spec);
    // Stop early once motor power has been off for a while: with io or the supervisor gone the
    // lockstep plant advances only after a timeout per cycle.
    const OFF_LONG_ENOUGH_NS: u64 = 40_000_000;
    let stops = b.end_stops();
    let mut off_wall: Option<Instant> = None;
    let started = Instant::now();
    loop {
        b.poll()?;
        let now = b.plant_time();
        let off_since = final_off(&b.recorded.truth, at_ns);
        // With power off, observe the descent until the arm is at rest (bounded).
        let descended = off_since.is_none_or(|o| {
            now >= o + DESCENT_MAX_NS
                || off_wall.is_some_and(|w: Instant| w.elapsed() > DESCENT_MAX_WALL)
                || descent(&b.recorded.truth, o, &stops).at_rest
        });
        if off_since.is_some() && off_wall.is_none() {
            off_wall = Some(Instant::now());
        }
        if descended && (now >= until || off_since.is_some_and(|o| now >= o + OFF_LONG_ENOUGH_NS)) {
            return Ok(());
        }
        if started.elapsed() > WAIT {
            bail!(
                "timed out waiting for the observation window (plant time {} ns of {until}); logs in {}",
                now,
                b.deployment.dir.join("logs").display()
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The last word on a judged row: a current beyond the limit fails it whatever else held; a
/// passing row's folder is removed, a failing row's logs are named in its note.
fn finish(b: &Bench, mut result: RowResult) -> RowResult {
    if !result.amplifier_safe {
        result.pass = false;
        result.note = format!(
            "{}a current beyond the limit or not finite reached the motors",
            sep(&result.note)
        );
    }
    if result.pass {
        let _ = std::fs::remove_dir_all(&b.deployment.dir);
    } else {
        result.note = format!(
            "{}logs in {}",
            sep(&result.note),
            b.deployment.dir.join("logs").display()
        );
    }
    result
}

#[cfg(test)]
mod tests {
    use super::judging::descent;
    use super::*;

    fn sample(t_ms: u64, q_deg: f64, qd_deg_s: f64) -> GroundTruth {
        let mut g = GroundTruth::zeroed();
        g.header.t_ns = t_ms * 1_000_000;
        g.q[0] = q_deg * DEG;
        g.qd[0] = qd_deg_s * DEG;
        g
    }

    #[test]
    fn descent_reports_travel_peak_speed_stop_impact_and_rest() {
        // Power off at 10 ms; the joint falls from 100 to 46 deg, hits the stop at 80 deg/s and
        // rests there for longer than the rest hold.
        let mut truth = vec![sample(0, 101.0, 0.0)];
        truth.extend((0..=54).map(|i| sample(10 + i, 100.0 - i as f64, 80.0 * i as f64 / 54.0)));
        truth.extend((0..300).map(|i| sample(70 + i, 45.9, 0.0)));
        let d = descent(&truth, 10_000_000, &[(46.0 * DEG, 140.0 * DEG)]);
        assert!((d.joint_deg[0] - 54.1).abs() < 1e-6, "{d:?}");
        assert!((d.joint_peak_deg_s[0] - 80.0).abs() < 1e-6, "{d:?}");
        assert!(
            d.end_stop_impact_deg_s
                .is_some_and(|v| (v - 80.0).abs() < 1e-6)
        );
        assert!(d.at_rest);
        // Still moving at the end: not at rest, no stop reached.
        let d = descent(&truth[..30], 10_000_000, &[(46.0 * DEG, 140.0 * DEG)]);
        assert!(!d.at_rest && d.end_stop_impact_deg_s.is_none(), "{d:?}");
    }
}
