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
pub use catalogue::Category;
use catalogue::{Exercise, Expect, RowSpec, Trigger, Visible, catalogue, row_overrides};
use judging::{descent, final_off, sep};
use triggers::{FAKETIME_LIB, faketime_env};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Wall-clock bound of any single wait (a stack that does not come up, a plant that stalls).
const WAIT: Duration = Duration::from_secs(60);
/// Plant time from the start of a transparent or raised row's observation to the fault.
const FAULT_AFTER_S: f64 = 0.6;
/// The raised posture every row starts from (SAFETY.md, issue 21): arm elevation, plane of
/// elevation, elbow, deg; the internal rotation is where gravity loads it most
/// ([`raised_posture`]).
pub const RAISED_DEG: [f64; 3] = [100.0, 30.0, 70.0];
/// The swing of the trajectory rows goes this far below and above the raised posture, per
/// joint (elevation, plane of elevation, internal rotation, elbow), deg ...
const SWING_DEG: [f64; 4] = [20.0, 20.0, 0.0, 20.0];
/// ... in this long, passing the raised posture half way at its peak speed (37.5 deg/s, about
/// what the arm had at the fault when the rows started from the rest posture).
const SWING_S: f64 = 2.0;
/// The shortest move the bench asks for, and the settle after a move, s.
const MIN_MOVE_S: f64 = 1.0;
const SETTLE_S: f64 = 0.1;

/// The descent after power-off is observed for at most this much plant time: a few seconds is
/// long enough for an unbraked arm to reach its end stop and short enough for CI.
pub const DESCENT_MAX_NS: u64 = 3_000_000_000;
/// And for at most this much wall clock: with io or the supervisor gone the lockstep plant
/// advances only after a timeout per cycle (the descent is then reported as not at rest).
const DESCENT_MAX_WALL: Duration = Duration::from_secs(10);
/// A fault stop that keeps power (category 1) is observed for at most this much plant time
/// from the fault: its stop, hold and lowering from the raised posture take a few seconds.
pub const FAULT_STOP_MAX_NS: u64 = 20_000_000_000;
/// The arm is at rest when every joint is slower than this ...
pub const REST_SPEED_DEG_S: f64 = 0.5;
/// ... for this long.
pub const REST_HOLD_NS: u64 = 200_000_000;

/// The raised posture (rad), as tests/tests/pause.rs raises the arm: [`RAISED_DEG`] and the
/// internal rotation inside the controller's soft range where gravity (robot plus this
/// deployment's patient) loads that joint most.
pub fn raised_posture(loaded: &exo_config::LoadedConfig) -> Vec<f64> {
    let c = &loaded.config;
    let robot = loaded.robot.with_patient(&robot_model::Patient {
        height_m: c.patient.height_m,
        mass_kg: c.patient.mass_kg,
    });
    let mut q = [0.0; ipc_types::MAX_JOINTS];
    let dof = robot.dof();
    q[0] = RAISED_DEG[0] * DEG;
    q[1] = RAISED_DEG[1] * DEG;
    q[3] = RAISED_DEG[2] * DEG;
    if dof > 2 {
        let lo = c.controller.resolved_soft_rom_min(&robot)[2];
        let hi = c.controller.resolved_soft_rom_max(&robot)[2];
        let mut worst = (0.0, 0.0);
        for k in 0..=200 {
            q[2] = lo + (hi - lo) * f64::from(k) / 200.0;
            let g = robot.gravity_torque(&q)[2].abs();
            if g > worst.1 {
                worst = (q[2], g);
            }
        }
        q[2] = worst.0;
    }
    q[..dof].to_vec()
}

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
    /// The stop category the row must show (its one place: the row's definition).
    pub category_expected: Category,
    /// The stop category the plant's ground truth and the safety status showed: "0" power off
    /// with the arm not at rest in its rest posture, "1" power kept while the arm was stopped,
    /// held and lowered and the relay opened only at rest in the rest posture, "2" power kept
    /// and the arm held, "none" no stop.
    pub category_observed: Category,
    /// The descent (ground truth, from the fault becoming visible until the arm is at rest, its
    /// lowering begins or the observation ends, with power on and after power-off): the worst
    /// joint's largest downward travel (the way gravity, less the spring, pulls it at the
    /// fault's posture; a joint gravity does not load does not descend), deg.
    pub descent_deg: f64,
    /// Peak downward speed of the worst joint over the descent.
    pub descent_peak_deg_s: f64,
    /// Downward travel per joint over the descent.
    pub descent_joint_deg: Vec<f64>,
    /// Peak downward speed per joint over the descent.
    pub descent_joint_peak_deg_s: Vec<f64>,
    /// The part of the descent after motor power went off (worst joint); None if power stayed
    /// on.
    pub descent_after_power_off_deg: Option<f64>,
    /// The descent from the fault until the lowering begins (or power-off, or the end of the
    /// observation), at rest or not: what a held arm sank (worst joint); for rows that kept
    /// power through a stop, and rows expected to be category 1.
    pub held_descent_deg: Option<f64>,
    /// Plant time from the fault becoming visible to motor power off for good; None if it
    /// stayed on.
    pub power_off_ms: Option<f64>,
    /// Plant time from the fault becoming visible to the supervisor's Lowering; None if none.
    pub lowering_ms: Option<f64>,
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
            category_expected: spec.category,
            category_observed: Category::NoStop,
            descent_deg: 0.0,
            descent_peak_deg_s: 0.0,
            descent_joint_deg: Vec::new(),
            descent_joint_peak_deg_s: Vec::new(),
            descent_after_power_off_deg: None,
            held_descent_deg: None,
            power_off_ms: None,
            lowering_ms: None,
            end_stop_impact_deg_s: None,
            descent_at_rest: false,
            amplifier_safe,
            pass: false,
            note,
        }
    }
}

/// The campaign's summary: how many rows showed each stop category, and which rows stopped with
/// category 0 (those must be exactly the ones SAFETY.md lists with their reason).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub category_0: usize,
    pub category_1: usize,
    pub category_2: usize,
    pub no_stop: usize,
    /// Rows observed to stop with category 0, in campaign order.
    pub category_0_rows: Vec<String>,
    /// Rows whose observed category differs from the expected one.
    pub category_mismatch_rows: Vec<String>,
}

impl Summary {
    pub fn of(results: &[RowResult]) -> Summary {
        let count = |c: Category| results.iter().filter(|r| r.category_observed == c).count();
        let rows = |keep: &dyn Fn(&RowResult) -> bool| {
            results
                .iter()
                .filter(|r| keep(r))
                .map(|r| r.row.clone())
                .collect()
        };
        Summary {
            category_0: count(Category::Cat0),
            category_1: count(Category::Cat1),
            category_2: count(Category::Cat2),
            no_stop: count(Category::NoStop),
            category_0_rows: rows(&|r| r.category_observed == Category::Cat0),
            category_mismatch_rows: rows(&|r| r.category_observed != r.category_expected),
        }
    }

    /// The summary as the table's last lines.
    pub fn describe(&self) -> String {
        let list = |rows: &[String]| {
            if rows.is_empty() {
                "none".to_string()
            } else {
                rows.join(", ")
            }
        };
        format!(
            "stop categories observed: 0: {} rows, 1: {} rows, 2: {} rows, no stop: {} rows\n\
             category 0 rows: {}\n\
             rows whose category differs from the expected one: {}",
            self.category_0,
            self.category_1,
            self.category_2,
            self.no_stop,
            list(&self.category_0_rows),
            list(&self.category_mismatch_rows)
        )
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

    /// Enabled, the arm raised, and the row's exercise under way around the raised posture;
    /// returns the plant time at which the fault is placed.
    fn prepare(&mut self, spec: &RowSpec) -> Result<u64> {
        self.wait_until("all services ready", |l| {
            l.status
                .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
        })?;
        self.enable()?;
        let raised = raised_posture(&self.deployment.loaded);
        let exercise = spec.exercise();
        if exercise != Exercise::Swing {
            self.move_and_arrive(&raised, "raising the arm")?;
            if exercise == Exercise::Transparent {
                let r = self.link.set_mode(ControlMode::Transparent)?;
                if r.accepted != 1 {
                    bail!("transparent mode refused: reason {}", r.reason);
                }
            }
            let start = self.plant_time();
            self.wait_plant_until(start + 100_000_000)?;
            self.recording = true;
            self.recorded = Recorded::default();
            return Ok(start + (FAULT_AFTER_S * 1e9) as u64);
        }
        // The swing runs from below the raised posture to above it, through it at its peak
        // speed half way: the fault meets the raised arm moving.
        let swing = |sign: f64| -> Vec<f64> {
            raised
                .iter()
                .enumerate()
                .map(|(j, q)| q + sign * SWING_DEG.get(j).copied().unwrap_or(0.0) * DEG)
                .collect()
        };
        self.move_and_arrive(&swing(-1.0), "raising the arm")?;
        let asked_at = self.plant_time();
        self.recording = true;
        self.recorded = Recorded::default();
        let r = self
            .link
            .move_to(&swing(1.0), SWING_S, ControlMode::Trajectory)?;
        if r.accepted != 1 {
            bail!("swing refused: reason {} joint {}", r.reason, r.joint);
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
                bail!("the accepted swing never started in the controller's commands");
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let at_ns = first_moving + ((0.5 * SWING_S - spec.lead_s) * 1e9) as u64;
        self.wait_plant_until(at_ns.saturating_sub(100_000_000).max(first_moving))?;
        self.recorded = Recorded::default();
        Ok(at_ns)
    }

    /// Moves the arm to `target` (rad or m) as fast as the therapy speeds allow with a margin,
    /// and waits until it has arrived (plant time: the move's duration and a short settle).
    fn move_and_arrive(&mut self, target: &[f64], what: &str) -> Result<()> {
        let q = self
            .latest
            .estimate
            .ok_or_else(|| anyhow!("no estimate"))?
            .q;
        let robot = &self.deployment.loaded.robot;
        // A minimum-jerk move peaks at 1.875 times its mean speed.
        let duration = robot
            .joints
            .iter()
            .zip(target)
            .enumerate()
            .map(|(j, (joint, t))| 1.875 * (t - q[j]).abs() / (0.8 * joint.limits.therapy_speed))
            .fold(MIN_MOVE_S, f64::max);
        let r = self
            .link
            .move_to(target, duration, ControlMode::Trajectory)?;
        if r.accepted != 1 {
            bail!(
                "{what}: move refused: reason {} joint {} (from {:?} deg)",
                r.reason,
                r.joint,
                q[..robot.dof()]
                    .iter()
                    .map(|x| (x / DEG).round())
                    .collect::<Vec<_>>()
            );
        }
        let t = self.plant_time();
        self.wait_plant_until(t + ((r.duration_s.max(duration) + SETTLE_S) * 1e9) as u64)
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
    let at_ns = b.prepare(spec)?;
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
                || descent(&b.recorded.truth, o, None, true, &[], &stops).at_rest
        });
        if off_since.is_some() && off_wall.is_none() {
            off_wall = Some(Instant::now());
        }
        // A fault stop that keeps power (category 1: stop, hold, lower, then the relay opens)
        // is observed to its end, bounded.
        let fault_stop_under_way = off_since.is_none()
            && now < at_ns + FAULT_STOP_MAX_NS
            && b.latest.status.is_some_and(|s| {
                s.fault != 0
                    && matches!(
                        s.safety_state(),
                        Some(SafetyState::Stopping | SafetyState::Holding | SafetyState::Lowering)
                    )
            });
        if descended
            && !fault_stop_under_way
            && (now >= until || off_since.is_some_and(|o| now >= o + OFF_LONG_ENOUGH_NS))
        {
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
    use super::judging::{descent, observed_category};
    use super::*;
    use ipc_types::{SafetyStatus, truth_bits};

    fn sample(t_ms: u64, q_deg: f64, qd_deg_s: f64) -> GroundTruth {
        let mut g = GroundTruth::zeroed();
        g.header.t_ns = t_ms * 1_000_000;
        g.q[0] = q_deg * DEG;
        g.qd[0] = qd_deg_s * DEG;
        g
    }

    #[test]
    fn descent_reports_downward_travel_peak_speed_stop_impact_and_rest() {
        // Power off at 10 ms; the joint falls from 100 to 46 deg, hits the stop at 80 deg/s and
        // rests there for longer than the rest hold.
        let mut truth = vec![sample(0, 101.0, 0.0)];
        truth.extend((0..=54).map(|i| sample(10 + i, 100.0 - i as f64, -80.0 * i as f64 / 54.0)));
        truth.extend((0..300).map(|i| sample(70 + i, 45.9, 0.0)));
        let stops = [(46.0 * DEG, 140.0 * DEG)];
        let d = descent(&truth, 10_000_000, None, true, &[-1.0], &stops);
        assert!((d.joint_deg[0] - 54.1).abs() < 1e-6, "{d:?}");
        assert!((d.joint_peak_deg_s[0] - 80.0).abs() < 1e-6, "{d:?}");
        assert!(
            d.end_stop_impact_deg_s
                .is_some_and(|v| (v - 80.0).abs() < 1e-6)
        );
        assert!(d.at_rest);
        // From the fault at 0 ms: the travel counts from 101 deg.
        let d = descent(&truth, 0, None, true, &[-1.0], &stops);
        assert!((d.joint_deg[0] - 55.1).abs() < 1e-6, "{d:?}");
        // Still moving at the end: not at rest, no stop reached.
        let d = descent(&truth[..30], 10_000_000, None, true, &[-1.0], &stops);
        assert!(!d.at_rest && d.end_stop_impact_deg_s.is_none(), "{d:?}");
        // Upward motion is no descent, and a joint gravity does not load does not descend.
        let rising: Vec<GroundTruth> = (0..100)
            .map(|i| sample(i, 100.0 + i as f64 * 0.1, 100.0))
            .collect();
        assert_eq!(
            descent(&rising, 0, None, true, &[-1.0], &stops).joint_deg[0],
            0.0
        );
        assert_eq!(
            descent(&truth, 0, None, true, &[0.0], &stops).joint_deg[0],
            0.0
        );
        // The descent ends where the lowering begins.
        let d = descent(&truth, 0, Some(20_000_000), true, &[-1.0], &stops);
        assert!((d.joint_deg[0] - 10.0).abs() < 1e-6, "{d:?}");
    }

    fn status(t_ms: u64, state: SafetyState, fault: u32) -> SafetyStatus {
        let mut s = SafetyStatus::zeroed();
        s.header.t_ns = t_ms * 1_000_000;
        s.state = state as u32;
        s.fault = fault;
        s
    }

    /// One joint: rest posture 48 deg within 5 deg.
    fn limits() -> Vec<robot_model::JointLimits> {
        vec![robot_model::JointLimits {
            rom_min: 46.0 * DEG,
            rom_max: 140.0 * DEG,
            stop_min: 46.0 * DEG,
            stop_max: 140.0 * DEG,
            max_speed: 176.0 * DEG,
            therapy_speed: 71.0 * DEG,
            rest: 48.0 * DEG,
            rest_tolerance: 5.0 * DEG,
        }]
    }

    #[test]
    fn the_observed_category_follows_the_ground_truth_and_the_status() {
        let l = limits();
        let powered = |t: GroundTruth| {
            let mut t = t;
            t.flags |= truth_bits::RELAY_CLOSED;
            t
        };
        // Power cut at 5 ms with the arm raised and moving: 0, whatever the status said.
        let truth: Vec<GroundTruth> = (0..100)
            .map(|i| sample(i, 100.0 - i as f64 * 0.1, -50.0))
            .collect();
        let st = vec![
            status(3, SafetyState::Stopping, 1),
            status(6, SafetyState::Fault, 1),
        ];
        assert_eq!(
            observed_category(&truth, &st, 0, Some(5_000_000), &l),
            Category::Cat0
        );
        // Stopped, held and lowered under power, the relay open only at rest in the rest posture: 1.
        // (Raised until 20 ms, lowered by 50 ms.)
        let mut truth: Vec<GroundTruth> = (0..50)
            .map(|i| powered(sample(i, if i < 20 { 100.0 } else { 48.5 }, 0.0)))
            .collect();
        truth.extend((50..100).map(|i| sample(i, 48.5, 0.0)));
        let st = vec![
            status(1, SafetyState::Stopping, 1),
            status(10, SafetyState::Holding, 1),
            status(20, SafetyState::Lowering, 1),
            status(50, SafetyState::Fault, 1),
        ];
        assert_eq!(
            observed_category(&truth, &st, 0, Some(50_000_000), &l),
            Category::Cat1
        );
        // The same relay opening without a stop under power before it: 0.
        let st = vec![status(50, SafetyState::Fault, 1)];
        assert_eq!(
            observed_category(&truth, &st, 0, Some(50_000_000), &l),
            Category::Cat0
        );
        // Power kept to the end with the arm held: 2; robot enabled throughout: no stop.
        let st = vec![
            status(1, SafetyState::Stopping, 0),
            status(10, SafetyState::Holding, 0),
        ];
        assert_eq!(observed_category(&truth, &st, 0, None, &l), Category::Cat2);
        let st = vec![status(1, SafetyState::Enabled, 0)];
        assert_eq!(
            observed_category(&truth, &st, 0, None, &l),
            Category::NoStop
        );
    }

    #[test]
    fn the_summary_counts_categories_and_lists_the_category_0_rows() {
        let spec = catalogue::catalogue()[0];
        let mut a = RowResult::unmeasured(&spec, true, String::new());
        a.row = "1".into();
        a.category_observed = Category::Cat0;
        let mut b = a.clone();
        b.row = "2".into();
        b.category_expected = Category::Cat2;
        b.category_observed = Category::Cat2;
        let mut c = a.clone();
        c.row = "17b".into();
        c.category_expected = Category::Cat1;
        c.category_observed = Category::Cat0;
        let s = Summary::of(&[a, b, c]);
        assert_eq!(
            (s.category_0, s.category_1, s.category_2, s.no_stop),
            (2, 0, 1, 0)
        );
        assert_eq!(s.category_0_rows, ["1", "17b"]);
        assert_eq!(s.category_mismatch_rows, ["17b"]);
        assert!(
            s.describe().contains("category 0 rows: 1, 17b"),
            "{}",
            s.describe()
        );
    }

    #[test]
    fn every_row_has_one_expected_category_and_its_raised_posture_is_reachable() {
        let rows = catalogue::catalogue();
        assert!(rows.iter().any(|r| r.category == Category::Cat2));
        assert!(rows.iter().any(|r| r.category == Category::NoStop));
        let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/exo.toml");
        let loaded = exo_config::StackConfig::load(&config).expect("deploy/exo.toml loads");
        let q = raised_posture(&loaded);
        let rom = loaded.config.controller.patient_soft_rom(&loaded.robot);
        for (j, qj) in q.iter().enumerate() {
            let swing = SWING_DEG.get(j).copied().unwrap_or(0.0) * DEG;
            assert!(
                qj - swing >= rom.min[j] && qj + swing <= rom.max[j],
                "joint {j}: the swing around {:.1} deg leaves the soft range",
                qj / DEG
            );
        }
        assert!((q[0] / DEG - 100.0).abs() < 1e-9 && (q[3] / DEG - 70.0).abs() < 1e-9);
    }
}
