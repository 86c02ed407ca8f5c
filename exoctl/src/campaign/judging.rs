//! Judging a row from what was observed: when the fault became visible, the reaction and its
//! time in plant time, the arm's excursion until then and its descent after power-off (ground
//! truth), pass or fail against the row's [`Expect`], and the epilogues of the rows whose
//! requirements go on after the reaction (reset, restart, recording policy, welded relay).

use anyhow::{Context, Result};
use exo_config::LoadedConfig;
use ipc_types::{
    FaultCode, GroundTruth, MAX_JOINTS, SafetyState, SafetyStatus, ServiceId, command_flag_bits,
    io_flag_bits, truth_bits,
};
use robot_model::JointLimits;

use super::catalogue::{Category, Expect, RowSpec, Trigger, Visible};
use super::triggers::Triggered;
use super::{Bench, DEG, REST_HOLD_NS, REST_SPEED_DEG_S, RowResult};
use crate::session::Recorded;
use crate::stack::RECORDER;

/// What the arm did from a moment on (the fault becoming visible, or power-off): per joint its
/// largest downward travel and peak downward speed, the fastest arrival at an end stop, and
/// whether it came to rest.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct Descent {
    pub(super) joint_deg: Vec<f64>,
    pub(super) joint_peak_deg_s: Vec<f64>,
    pub(super) end_stop_impact_deg_s: Option<f64>,
    pub(super) at_rest: bool,
}

impl Descent {
    /// The worst joint's travel, deg.
    pub(super) fn deg(&self) -> f64 {
        self.joint_deg.iter().copied().fold(0.0, f64::max)
    }

    /// The worst joint's peak downward speed, deg/s.
    pub(super) fn peak_deg_s(&self) -> f64 {
        self.joint_peak_deg_s.iter().copied().fold(0.0, f64::max)
    }
}

/// Where each joint falls: the sign of the motion gravity (less the passive spring) drives at
/// posture `q`, for the robot with this deployment's patient; 0 for a joint gravity does not
/// load (it cannot descend).
pub(super) fn downward(loaded: &LoadedConfig, q: &[f64; MAX_JOINTS]) -> Vec<f64> {
    let c = &loaded.config;
    let robot = loaded.robot.with_patient(&robot_model::Patient {
        height_m: c.patient.height_m,
        mass_kg: c.patient.mass_kg,
    });
    let (g, spring) = (robot.gravity_torque(q), robot.spring_torque(q));
    // The torque the motors must supply to hold the joint; gravity drives it the other way.
    (0..robot.dof())
        .map(|j| {
            let hold = g[j] - spring[j];
            if hold.abs() < UNLOADED_NM {
                0.0
            } else {
                -hold.signum()
            }
        })
        .collect()
}

/// A joint whose holding torque is below this is not loaded by gravity, Nm.
const UNLOADED_NM: f64 = 0.05;

/// The descent in `truth` from `from` on (its first sample is the reference posture) until
/// `until` (exclusive) and, if `stop_at_rest`, until the arm first comes to rest: downward
/// travel and speed per joint along `down` (see [`downward`]), and end-stop arrivals of any
/// joint, for the joints' end stops `stops` (rad or m).
pub(super) fn descent(
    truth: &[GroundTruth],
    from: u64,
    until: Option<u64>,
    stop_at_rest: bool,
    down: &[f64],
    stops: &[(f64, f64)],
) -> Descent {
    let dof = stops.len();
    let after: Vec<&GroundTruth> = truth
        .iter()
        .filter(|t| t.header.t_ns >= from && until.is_none_or(|u| t.header.t_ns < u))
        .collect();
    let mut d = Descent {
        joint_deg: vec![0.0; dof],
        joint_peak_deg_s: vec![0.0; dof],
        ..Descent::default()
    };
    let Some(first) = after.first() else {
        return d;
    };
    let down = |j: usize| down.get(j).copied().unwrap_or(0.0);
    let beyond = |t: &GroundTruth, j: usize| t.q[j] <= stops[j].0 || t.q[j] >= stops[j].1;
    let mut still_since: Option<u64> = None;
    for (i, t) in after.iter().enumerate() {
        for j in 0..dof {
            let travel = (t.q[j] - first.q[j]) * down(j) / DEG;
            d.joint_deg[j] = d.joint_deg[j].max(travel);
            d.joint_peak_deg_s[j] = d.joint_peak_deg_s[j].max(t.qd[j] * down(j) / DEG);
            // Reaching a stop: the speed in the last cycle before contact or the first in it.
            if i > 0 && beyond(t, j) && !beyond(after[i - 1], j) {
                let v = after[i - 1].qd[j].abs().max(t.qd[j].abs()) / DEG;
                d.end_stop_impact_deg_s = Some(d.end_stop_impact_deg_s.map_or(v, |w| w.max(v)));
            }
        }
        let still = (0..dof).all(|j| t.qd[j].abs() / DEG < REST_SPEED_DEG_S);
        still_since = if still {
            still_since.or(Some(t.header.t_ns))
        } else {
            None
        };
        if still_since.is_some_and(|s| t.header.t_ns >= s + REST_HOLD_NS) {
            d.at_rest = true;
            if stop_at_rest {
                break;
            }
        }
    }
    d
}

/// A status of a stop under way with power on: Stopping, Holding or Lowering.
fn stopping(s: &SafetyStatus) -> bool {
    matches!(
        s.safety_state(),
        Some(SafetyState::Stopping | SafetyState::Holding | SafetyState::Lowering)
    )
}

/// The stop category the plant's ground truth and the safety status show for a fault visible
/// from `t_visible`, motor power having stayed off from `off` on: power off with the arm not at
/// rest in its rest posture is category 0; power kept through a stop (Stopping, Holding,
/// Lowering) and then off with every joint at rest in its rest posture, category 1; power kept
/// to the end with a stop or a fault, category 2; otherwise no stop.
pub(super) fn observed_category(
    truth: &[GroundTruth],
    status: &[SafetyStatus],
    t_visible: u64,
    off: Option<u64>,
    limits: &[JointLimits],
) -> Category {
    let stopped_under_power = status.iter().any(|s| {
        s.header.t_ns >= t_visible && off.is_none_or(|o| s.header.t_ns < o) && stopping(s)
    });
    match off {
        Some(t_off) => {
            // The last powered cycle and the first unpowered one: the arm at rest in both.
            let at_rest = |t: &GroundTruth| {
                limits
                    .iter()
                    .enumerate()
                    .all(|(j, l)| l.at_rest(t.q[j], t.qd[j]))
            };
            let first_off = truth.iter().position(|t| t.header.t_ns >= t_off);
            let rested =
                first_off.is_some_and(|i| truth[i.saturating_sub(1)..=i].iter().all(at_rest));
            if stopped_under_power && rested {
                Category::Cat1
            } else {
                Category::Cat0
            }
        }
        None if stopped_under_power
            || status
                .iter()
                .any(|s| s.header.t_ns >= t_visible && s.fault != 0) =>
        {
            Category::Cat2
        }
        None => Category::NoStop,
    }
}

/// Every amplifier current in every observed cycle was finite and within the joint's limit.
fn amplifiers_safe(b: &Bench) -> bool {
    let obs = &b.recorded;
    let dof = b.deployment.loaded.robot.dof();
    let limits: Vec<f64> = b
        .deployment
        .loaded
        .robot
        .joints
        .iter()
        .map(|j| j.actuator.current_limit_a)
        .collect();
    obs.truth.iter().all(|t| {
        (0..dof).all(|j| {
            t.motor_current_a[j].is_finite()
                && t.motor_current_a[j].abs() <= limits[j] * (1.0 + 1e-9)
        })
    })
}

/// Judges the observed row against its [`Expect`], from the first cycle the fault was
/// visible; the descent is measured whenever motor power went off. Returns the result and the
/// cycle from which motor power stayed off (the epilogues need it).
pub(super) fn judge(
    b: &Bench,
    spec: &RowSpec,
    triggered: Triggered,
) -> Result<(RowResult, Option<u64>)> {
    let Triggered {
        at_ns,
        quiet_from,
        kill_instant,
        mut note,
        mut extra_pass,
    } = triggered;
    let obs = &b.recorded;
    let dof = b.deployment.loaded.robot.dof();
    let period = b.deployment.loaded.config.cycle.period_ns();
    let amplifier_safe = amplifiers_safe(b);

    let t_visible = visible_time(
        spec.visible,
        obs,
        at_ns,
        kill_instant,
        period,
        &b.deployment.loaded,
    )?;
    // Row 12: nothing may stop between the clock jumps and the fault.
    if let Some(from) = quiet_from {
        let stopped = obs.truth.iter().any(|t| {
            t.header.t_ns >= from && t.header.t_ns < t_visible && !Bench::motor_powered(t)
        });
        if stopped {
            extra_pass = false;
            note.push_str("; the robot stopped after the clock jump, before the fault");
        }
    }
    // The cycle from which motor power stayed off (a single gated cycle — a dropped command —
    // is not the reaction).
    let off = final_off(&obs.truth, t_visible);
    let q_at = obs
        .truth
        .iter()
        .find(|t| t.header.t_ns >= t_visible)
        .map(|t| t.q)
        .unwrap_or([0.0; MAX_JOINTS]);
    let latched = obs
        .status
        .iter()
        .find(|s| s.header.t_ns >= t_visible && s.fault != 0)
        .and_then(|s| FaultCode::try_from(s.fault).ok());

    let mut result = RowResult::unmeasured(spec, amplifier_safe, note);
    let limits: Vec<JointLimits> = b
        .deployment
        .loaded
        .robot
        .joints
        .iter()
        .map(|j| j.limits)
        .collect();
    let stops = b.end_stops();
    let down = downward(&b.deployment.loaded, &q_at);
    // A lowering is a planned motion, not a descent: the descent ends where it begins.
    let lowering = obs
        .status
        .iter()
        .find(|s| s.header.t_ns >= t_visible && s.safety_state() == Some(SafetyState::Lowering))
        .map(|s| s.header.t_ns);
    let d = descent(&obs.truth, t_visible, lowering, true, &down, &stops);
    result.descent_deg = d.deg();
    result.descent_peak_deg_s = d.peak_deg_s();
    result.end_stop_impact_deg_s = d.end_stop_impact_deg_s;
    result.descent_at_rest = d.at_rest;
    result.descent_joint_deg = d.joint_deg;
    result.descent_joint_peak_deg_s = d.joint_peak_deg_s;
    if let Some(t_off) = off {
        let after = descent(&obs.truth, t_off, lowering, true, &down, &stops);
        result.descent_after_power_off_deg = Some(after.deg());
        result.power_off_ms = Some(t_off.saturating_sub(t_visible) as f64 * 1e-6);
    }
    result.lowering_ms = lowering.map(|t| t.saturating_sub(t_visible) as f64 * 1e-6);
    result.category_observed = observed_category(&obs.truth, &obs.status, t_visible, off, &limits);
    // Held: from the fault to the lowering (or power-off, or the end), even once at rest.
    let held_until = lowering.or(off);
    let held = descent(&obs.truth, t_visible, held_until, false, &down, &stops);
    // Only for a stop that kept power: without a stop the arm follows its exercise.
    if matches!(result.category_observed, Category::Cat1 | Category::Cat2)
        || spec.category == Category::Cat1
    {
        result.held_descent_deg = Some(held.deg());
    }
    let reaction = Reaction {
        spec,
        obs,
        dof,
        t_visible,
        off,
        q_at,
        latched,
        extra_pass,
    };
    match spec.expect {
        Expect::Fault(codes) => reaction.judge_fault(codes, &mut result),
        Expect::Pause | Expect::SoftStop => reaction.judge_stop(&mut result),
        Expect::Flag(bit) => reaction.judge_flag(bit, &mut result),
        Expect::Alarm => reaction.judge_alarm(&mut result),
        Expect::NoStop => reaction.judge_no_stop(&mut result),
    }
    judge_category(spec, held.deg(), &mut result);
    Ok((result, off))
}

/// The most a held arm may sink before its lowering begins, deg (issue 21's acceptance).
pub(super) const MAX_HELD_DESCENT_DEG: f64 = 3.0;

/// The row's stop category: the observed one must be the expected one, and a category 1 stop
/// must hold the arm within [`MAX_HELD_DESCENT_DEG`] until its lowering (`held_deg`).
fn judge_category(spec: &RowSpec, held_deg: f64, result: &mut RowResult) {
    if result.category_observed != spec.category {
        result.pass = false;
        result.note = format!(
            "{}stop category {} observed, {} expected",
            sep(&result.note),
            result.category_observed.name(),
            spec.category.name()
        );
    }
    if spec.category == Category::Cat1 && held_deg > MAX_HELD_DESCENT_DEG {
        result.pass = false;
        result.note = format!(
            "{}the arm sank {held_deg:.1} deg before its lowering (at most {MAX_HELD_DESCENT_DEG} deg)",
            sep(&result.note)
        );
    }
}

/// What every row's judgment starts from: when the fault became visible and what followed.
struct Reaction<'a> {
    spec: &'a RowSpec,
    obs: &'a Recorded,
    dof: usize,
    /// The first cycle the fault was visible.
    t_visible: u64,
    /// The cycle from which motor power stayed off.
    off: Option<u64>,
    /// The true joint positions in the first cycle the fault was visible.
    q_at: [f64; MAX_JOINTS],
    /// The first fault latched from then on.
    latched: Option<FaultCode>,
    /// False if the trigger or the time before the fault already failed the row.
    extra_pass: bool,
}

impl Reaction<'_> {
    /// Largest true joint motion from the fault becoming visible to `until`, deg.
    fn excursion(&self, until: u64) -> f64 {
        let (t_visible, q_at, dof) = (self.t_visible, self.q_at, self.dof);
        self.obs
            .truth
            .iter()
            .filter(|t| t.header.t_ns >= t_visible && t.header.t_ns <= until)
            .flat_map(|t| (0..dof).map(move |j| (t.q[j] - q_at[j]).abs()))
            .fold(0.0, f64::max)
            / DEG
    }

    /// Plant time from the fault becoming visible to `t`, ms.
    fn ms(&self, t: u64) -> f64 {
        t.saturating_sub(self.t_visible) as f64 * 1e-6
    }

    /// `ms` is within the row's budget (a row without one has none to keep).
    fn within(&self, ms: f64) -> bool {
        self.spec.budget_ms.is_none_or(|b| ms <= b + 1e-9)
    }

    /// [`Expect::Fault`]: one of `codes` latched and the stop begun within the budget: motor
    /// power off for a row of category 0, the controlled stop (or power off) for a row of
    /// category 1 (its category, descent and lowering are judged by `judge_category`).
    fn judge_fault(&self, codes: &[FaultCode], result: &mut RowResult) {
        let (off, latched) = (self.off, self.latched);
        let stop_begun = self
            .obs
            .status
            .iter()
            .find(|s| s.header.t_ns >= self.t_visible && stopping(s))
            .map(|s| s.header.t_ns);
        let begun = match self.spec.category {
            Category::Cat0 => off,
            _ => [stop_begun, off].into_iter().flatten().min(),
        };
        result.detected = begun.is_some();
        result.detection = latched.map(|f| f.name().to_string());
        result.excursion_deg = self.excursion(begun.unwrap_or(u64::MAX));
        let fault = latched.map_or(String::new(), |f| format!(", fault {f} latched"));
        result.reaction = match (off, stop_begun) {
            (Some(t), Some(_)) if result.category_observed == Category::Cat1 => format!(
                "stopped, held and lowered under power (category 1), relay open {:.0} ms after the fault at the rest posture{fault}",
                self.ms(t)
            ),
            (Some(_), _) => format!("motor power off (category 0){fault}"),
            (None, Some(_)) => format!("stopped and held with power on{fault}"),
            (None, None) => "motor power stayed on".into(),
        };
        let Some(t) = begun else {
            return;
        };
        result.reaction_ms = Some(self.ms(t));
        let code_ok = codes.is_empty() || latched.is_some_and(|f| codes.contains(&f));
        if !code_ok {
            result.note = format!(
                "{}latched {:?}, expected one of {:?}",
                sep(&result.note),
                latched.map(|f| f.name()),
                codes.iter().map(|c| c.name()).collect::<Vec<_>>()
            );
        }
        result.pass = self.within(self.ms(t)) && code_ok && self.extra_pass;
    }

    /// [`Expect::Pause`] and [`Expect::SoftStop`]: a controlled stop, then (a pause) the
    /// posture held with power on, or (a soft stop) the stop begun, within the budget.
    fn judge_stop(&self, result: &mut RowResult) {
        let (obs, t_visible, off, latched) = (self.obs, self.t_visible, self.off, self.latched);
        let stopping = obs
            .status
            .iter()
            .find(|s| s.header.t_ns >= t_visible && s.safety_state() != Some(SafetyState::Enabled))
            .map(|s| (s.header.t_ns, s.safety_state()));
        let held = obs
            .status
            .iter()
            .find(|s| s.header.t_ns >= t_visible && s.safety_state() == Some(SafetyState::Holding))
            .map(|s| s.header.t_ns);
        result.detected = stopping.is_some();
        result.detection = latched
            .map(|f| f.name().to_string())
            .or_else(|| stopping.and_then(|(_, st)| st.map(|s| format!("state {s}"))));
        let controlled = stopping.is_some_and(|(_, st)| st == Some(SafetyState::Stopping));
        let (t_reaction, done) = match self.spec.expect {
            // Row 2's budget covers the whole stop: held within it, and the hold kept with
            // power on (a paused arm must not be dropped). Its excursion covers the hold.
            Expect::Pause => {
                result.excursion_deg = self.excursion(u64::MAX);
                (
                    held,
                    held.is_some() && controlled && off.is_none() && latched.is_none(),
                )
            }
            _ => {
                result.excursion_deg = self.excursion(off.unwrap_or(u64::MAX));
                (stopping.map(|(t, _)| t), controlled || latched.is_some())
            }
        };
        result.reaction = match (controlled, held, off) {
            (true, _, Some(t)) => format!(
                "controlled stop, motor power off {:.1} ms after the fault{}",
                self.ms(t),
                latched.map_or(String::new(), |f| format!(", fault {f}"))
            ),
            (true, Some(t), None) => format!(
                "controlled stop, posture held with power on (category 2) {:.1} ms after the fault",
                self.ms(t)
            ),
            (true, None, None) => "controlled stop begun".into(),
            (false, _, Some(_)) => format!(
                "motor power off without a controlled stop{}",
                latched.map_or(String::new(), |f| format!(", fault {f}"))
            ),
            (false, _, None) => "no stop".into(),
        };
        result.reaction_ms = t_reaction.map(|t| self.ms(t));
        result.pass = done && t_reaction.is_some_and(|t| self.within(self.ms(t)));
    }

    /// [`Expect::Flag`]: the controller shows `bit` within the budget, motor power staying on.
    fn judge_flag(&self, bit: u32, result: &mut RowResult) {
        let (obs, t_visible) = (self.obs, self.t_visible);
        let flagged = obs
            .command
            .iter()
            .find(|c| c.header.t_ns >= t_visible && c.flags & bit != 0)
            .map(|c| c.header.t_ns);
        let stayed = obs
            .truth
            .iter()
            .filter(|t| t.header.t_ns >= t_visible)
            .all(Bench::motor_powered);
        result.detected = flagged.is_some();
        result.detection = Some(
            if bit == command_flag_bits::YIELDING {
                "controller yielding"
            } else {
                "controller at soft limit"
            }
            .into(),
        );
        result.reaction_ms = flagged.map(|t| self.ms(t));
        result.excursion_deg = self.excursion(u64::MAX);
        result.reaction = format!(
            "{}{}",
            if flagged.is_some() {
                "controller reacted (soft limit)"
            } else {
                "no soft reaction"
            },
            if stayed {
                ", robot stayed enabled"
            } else {
                ", motor power went off"
            }
        );
        result.pass = flagged.is_some_and(|t| self.within(self.ms(t))) && stayed;
    }

    /// [`Expect::Alarm`]: the recorder alarm within the budget, the robot staying enabled.
    fn judge_alarm(&self, result: &mut RowResult) {
        let (obs, t_visible) = (self.obs, self.t_visible);
        let alarmed = obs
            .status
            .iter()
            .find(|s| s.header.t_ns >= t_visible && s.alarms & ipc_types::alarm_bits::RECORDER != 0)
            .map(|s| s.header.t_ns);
        let stayed = stayed_enabled(obs, t_visible);
        result.detected = alarmed.is_some();
        result.detection = alarmed.map(|_| "recorder alarm".to_string());
        result.reaction_ms = alarmed.map(|t| self.ms(t));
        result.excursion_deg = self.excursion(u64::MAX);
        result.reaction = format!(
            "{}{}",
            if alarmed.is_some() {
                "recorder alarm raised"
            } else {
                "no alarm"
            },
            if stayed {
                ", robot stayed enabled (no stop)"
            } else {
                ", the robot STOPPED"
            }
        );
        result.pass = alarmed.is_some_and(|t| self.within(self.ms(t))) && stayed;
    }

    /// [`Expect::NoStop`]: the robot stays enabled over the observation and drives at its end.
    fn judge_no_stop(&self, result: &mut RowResult) {
        let (obs, t_visible, latched) = (self.obs, self.t_visible, self.latched);
        // A dropped sample may gate the amplifiers for a cycle; the robot must stay enabled
        // (relay closed, no fault) and be driving again at the end.
        let gated = obs
            .truth
            .iter()
            .filter(|t| t.header.t_ns >= t_visible && !Bench::motor_powered(t))
            .count();
        let stayed =
            stayed_enabled(obs, t_visible) && obs.truth.last().is_some_and(Bench::motor_powered);
        if gated > 0 {
            result.note = format!(
                "{}amplifiers gated off for {gated} cycle(s)",
                sep(&result.note)
            );
        }
        result.detected = true;
        result.detection = latched.map(|f| f.name().to_string());
        result.excursion_deg = self.excursion(u64::MAX);
        result.reaction = if stayed {
            "nothing applied; robot stayed enabled".into()
        } else {
            format!(
                "the robot stopped{}",
                latched.map_or(String::new(), |f| format!(", fault {f}"))
            )
        };
        result.pass = stayed && self.extra_pass;
    }
}

/// `note` followed by the separator for a further remark (nothing if it is empty).
pub(super) fn sep(note: &str) -> String {
    if note.is_empty() {
        String::new()
    } else {
        format!("{note}; ")
    }
}

/// The robot stayed enabled from `from` on: the relay closed in every observed cycle and no
/// fault latched (rows whose correct reaction is not to stop).
fn stayed_enabled(obs: &Recorded, from: u64) -> bool {
    obs.truth
        .iter()
        .filter(|t| t.header.t_ns >= from)
        .all(|t| t.flags & truth_bits::RELAY_CLOSED != 0)
        && obs.status.iter().all(|s| s.fault == 0)
}

/// The first cycle at or after `from` from which motor power stayed off to the end of `truth`.
pub(super) fn final_off(truth: &[GroundTruth], from: u64) -> Option<u64> {
    let mut since = None;
    for t in truth.iter().filter(|t| t.header.t_ns >= from) {
        if Bench::motor_powered(t) {
            since = None;
        } else if since.is_none() {
            since = Some(t.header.t_ns);
        }
    }
    since
}

/// True if `code` was latched or failing in any observed status.
fn obs_has_fault(obs: &Recorded, code: FaultCode) -> bool {
    let bit = code.check_bit();
    obs.status
        .iter()
        .any(|s| s.fault == code.as_u32() || s.failing_checks & bit != 0)
}

/// The first cycle in which the fault counts as visible (see [`Visible`]); an error if it
/// never became visible in the observation.
fn visible_time(
    visible: Visible,
    obs: &Recorded,
    at_ns: u64,
    kill_instant: Option<u64>,
    period: u64,
    loaded: &LoadedConfig,
) -> Result<u64> {
    let after = kill_instant.unwrap_or(0);
    let found = match visible {
        Visible::AtInjection => obs
            .truth
            .iter()
            .find(|t| t.header.t_ns >= at_ns)
            .map(|t| t.header.t_ns),
        Visible::CommandMissed => obs
            .raw
            .iter()
            .find(|r| r.header.t_ns > after && r.io_flags & io_flag_bits::COMMAND_MISSED != 0)
            .map(|r| r.header.t_ns - period),
        Visible::IoOutputMissing => obs
            .truth
            .iter()
            .find(|t| t.header.t_ns > after && t.flags & truth_bits::IO_OUTPUT_RECEIVED == 0)
            .map(|t| t.header.t_ns - period),
        Visible::SupervisorOutputMissing => obs
            .truth
            .iter()
            .find(|t| {
                t.header.t_ns > after && t.flags & truth_bits::SUPERVISOR_OUTPUT_RECEIVED == 0
            })
            .map(|t| t.header.t_ns - period),
        Visible::SpeedAbove(fraction) => {
            let limits: Vec<f64> = loaded
                .robot
                .joints
                .iter()
                .map(|j| j.limits.max_speed)
                .collect();
            obs.truth
                .iter()
                .find(|t| {
                    t.header.t_ns >= at_ns
                        && limits
                            .iter()
                            .enumerate()
                            .any(|(j, l)| t.qd[j].abs() > fraction * l)
                })
                .map(|t| t.header.t_ns)
        }
        Visible::TherapySpeedAbove => {
            let factor = loaded.config.supervisor.therapy_speed_factor;
            let limits: Vec<f64> = loaded
                .robot
                .joints
                .iter()
                .map(|j| factor * j.limits.therapy_speed)
                .collect();
            obs.truth
                .iter()
                .find(|t| {
                    t.header.t_ns >= at_ns
                        && limits.iter().enumerate().any(|(j, l)| t.qd[j].abs() > *l)
                })
                .map(|t| t.header.t_ns)
        }
        Visible::MissesInWindow(n) => {
            let window = 1_000_000_000u64;
            let misses: Vec<u64> = obs
                .raw
                .iter()
                .filter(|r| {
                    r.header.t_ns >= at_ns && r.io_flags & io_flag_bits::COMMAND_MISSED != 0
                })
                .map(|r| r.header.t_ns - period)
                .collect();
            misses
                .iter()
                .enumerate()
                .find(|(i, t)| misses[..=*i].iter().filter(|m| **m + window > **t).count() > n)
                .map(|(_, t)| *t)
        }
        Visible::SoftRomCrossed(j) => {
            let lo = loaded
                .config
                .controller
                .resolved_soft_rom_min(&loaded.robot);
            let hi = loaded
                .config
                .controller
                .resolved_soft_rom_max(&loaded.robot);
            obs.truth
                .iter()
                .find(|t| t.header.t_ns >= at_ns && (t.q[j] > hi[j] || t.q[j] < lo[j]))
                .map(|t| t.header.t_ns)
        }
        Visible::PatientRomCrossed(j) => {
            let rom = loaded.config.controller.patient_soft_rom(&loaded.robot);
            let margin = loaded.config.supervisor.patient_rom_margin(&loaded.robot);
            obs.truth
                .iter()
                .find(|t| {
                    t.header.t_ns >= at_ns
                        && (t.q[j] > rom.max[j] + margin[j] || t.q[j] < rom.min[j] - margin[j])
                })
                .map(|t| t.header.t_ns)
        }
        Visible::RelayCommandedOpen => obs
            .status
            .iter()
            .find(|s| s.header.t_ns >= at_ns && s.relay_closed == 0)
            .map(|s| s.header.t_ns + period),
    };
    found.with_context(|| never_visible(obs, at_ns))
}

/// Why a fault placed at `at_ns` never became visible, as far as the observation tells.
fn never_visible(obs: &Recorded, at_ns: u64) -> String {
    let misses: Vec<String> = obs
        .raw
        .iter()
        .filter(|r| r.header.t_ns >= at_ns && r.io_flags & io_flag_bits::COMMAND_MISSED != 0)
        .take(8)
        .map(|r| format!("{:.0}", (r.header.t_ns - at_ns) as f64 * 1e-6))
        .collect();
    let fault =
        obs.status.iter().find(|s| s.fault != 0).map(|s| {
            FaultCode::try_from(s.fault).map_or("?".to_string(), |f| f.name().to_string())
        });
    format!(
        "the fault never became visible in the observed samples (latched: {fault:?}; first commands missed at ms {misses:?} after the injection)"
    )
}

/// Rows with an epilogue: what must hold after the reaction, judged into `result` (`off`: the
/// cycle from which motor power stayed off).
pub(super) fn epilogue(
    b: &mut Bench,
    spec: &RowSpec,
    off: Option<u64>,
    result: &mut RowResult,
) -> Result<()> {
    match spec.trigger {
        Trigger::ResetWhilePersisting => reset_while_persisting(b, result),
        Trigger::RestartedService(service) => restarted_service(b, service, off, result),
        Trigger::RecorderKilled => enable_without_recorder(b, result),
        Trigger::WeldedRelay => reset_with_relay_welded(b, result),
        _ => Ok(()),
    }
}

/// Row 25: a reset is refused while the fault persists (the robot staying in Fault, unpowered)
/// and accepted once its cause was removed.
fn reset_while_persisting(b: &mut Bench, result: &mut RowResult) -> Result<()> {
    b.wait_until("fault latched", |l| {
        l.status
            .is_some_and(|s| s.safety_state() == Some(SafetyState::Fault))
    })?;
    let r = b.link.reset()?;
    let refused = r.accepted == 0;
    let t = b.plant_time();
    b.wait_plant_until(t + 200_000_000)?;
    let still = b.state() == Some(SafetyState::Fault)
        && b.latest.truth.is_some_and(|t| !Bench::motor_powered(&t));
    b.link.sim(ipc_types::requests::SimRequest {
        kind: ipc_types::requests::sim_kind::CLEAR_FAULTS,
        ..Default::default()
    })?;
    let t = b.plant_time();
    b.wait_plant_until(t + 200_000_000)?;
    let after = b.link.reset()?;
    result.reaction = format!(
        "{}; reset while it persisted: {}; after the cause was removed: {}",
        result.reaction,
        if refused {
            "refused, stayed in fault"
        } else {
            "ACCEPTED"
        },
        if after.accepted == 1 {
            "accepted"
        } else {
            "refused"
        }
    );
    result.pass &= refused && still && after.accepted == 1;
    Ok(())
}

/// Row 27: the service the stack restarted never closes the relay again by itself; only the
/// operator's reset and enable do.
fn restarted_service(
    b: &mut Bench,
    service: ServiceId,
    off: Option<u64>,
    result: &mut RowResult,
) -> Result<()> {
    b.wait_until("the service restarted", |l| {
        l.status
            .is_some_and(|s| s.services_alive & (1 << service.as_u32()) != 0)
    })?;
    let t = b.plant_time();
    b.wait_plant_until(t + 500_000_000)?;
    let opened = b.recorded.truth.iter().find(|t| {
        off.is_some_and(|o| t.header.t_ns >= o) && t.flags & truth_bits::RELAY_CLOSED == 0
    });
    let relay_closed_again = opened.is_none_or(|o| {
        b.recorded
            .truth
            .iter()
            .any(|t| t.header.t_ns > o.header.t_ns && t.flags & truth_bits::RELAY_CLOSED != 0)
    });
    let reset = b.link.reset()?;
    b.wait_until("ready", |l| {
        l.status
            .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
    })?;
    let re_enabled = b.enable().is_ok();
    result.reaction = format!(
        "{}; {service} restarted ({} restarts); relay {} until the operator reset and enabled; then {}",
        result.reaction,
        b.stack.restarts(service),
        if relay_closed_again {
            "CLOSED AGAIN"
        } else {
            "stayed open"
        },
        if reset.accepted == 1 && re_enabled {
            "enabled again"
        } else {
            "could not enable"
        }
    );
    result.pass &= !relay_closed_again && reset.accepted == 1 && re_enabled;
    Ok(())
}

/// Row 24: a new session may not start without a recorder: disable, then an enable must be
/// refused with RecorderNotReady.
fn enable_without_recorder(b: &mut Bench, result: &mut RowResult) -> Result<()> {
    b.link.disable()?;
    // Lowered, relay open: Ready, or Off while something blocks an enable (here the missing
    // recorder itself, which the status names).
    b.wait_until("lowered, relay open, after the disable", |l| {
        l.status.is_some_and(|s| {
            s.relay_closed == 0
                && (s.safety_state() == Some(SafetyState::Ready)
                    || (s.safety_state() == Some(SafetyState::Off)
                        && s.enable_blocked == ipc_types::RejectReason::RecorderNotReady.as_u32()))
        })
    })?;
    let refused = b.link.enable()?;
    let reason = ipc_types::RejectReason::try_from(refused.reason).ok();
    b.stack.release(RECORDER)?;
    result.reaction = format!(
        "{}; a new enable without a recorder: {}",
        result.reaction,
        if refused.accepted == 0 {
            format!("refused ({})", reason.map_or("?", |r| r.name()))
        } else {
            "ACCEPTED".into()
        }
    );
    result.pass &=
        refused.accepted == 0 && reason == Some(ipc_types::RejectReason::RecorderNotReady);
    Ok(())
}

/// Row 23: with the relay welded the amplifiers are off, the weld was seen, and a reset is
/// refused (no restart).
fn reset_with_relay_welded(b: &mut Bench, result: &mut RowResult) -> Result<()> {
    let r = b.link.reset()?;
    let amps_off = b.latest.truth.is_some_and(|t| t.amp_enabled == 0);
    result.reaction = format!(
        "{}; amplifiers {}; reset {}",
        result.reaction,
        if amps_off { "off" } else { "ON" },
        if r.accepted == 1 {
            "ACCEPTED"
        } else {
            "refused (no restart)"
        }
    );
    let welded_seen = obs_has_fault(&b.recorded, FaultCode::RelayWelded);
    result.detection = Some(format!(
        "{}{}",
        result.detection.as_deref().unwrap_or("-"),
        if welded_seen { " + relay_welded" } else { "" }
    ));
    result.pass &= amps_off && r.accepted == 0 && welded_seen;
    Ok(())
}
