//! `exoctl demo`: brings the simulated ARMin III up, runs an ADL-like reach with minimum-jerk
//! trajectories, and shuts down, reporting tracking, cycles, misses and faults.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use exo_config::LoadedConfig;
use exoctl::link::{Latest, Link, Observed};
use exoctl::stack::{ServiceLogs, Stack};
use ipc_types::{
    Command, ControlMode, FaultCode, MAX_JOINTS, NO_JOINT, SafetyState, command_flag_bits,
};
use serde_json::json;

use crate::{Pacing, pacing_text, run_dir, start_sim_stack};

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
    /// Cycle-to-cycle change of the commanded current (see `report::summary`): the previous
    /// command, pairs counted, and the sum of squares per joint.
    last_command: Option<Command>,
    chatter_n: u64,
    chatter_sum_sq: [f64; MAX_JOINTS],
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
    /// (plant time, wall time) of the first truth sample of the exercise and of the newest.
    pace_start: Option<(u64, u64)>,
    pace_now: (u64, u64),
    stalls: StallWatch,
    /// The first fault latched during the run: code, joint, plant time.
    first_fault: Option<(FaultCode, u32, u64)>,
}

impl Stats {
    fn observe(&mut self, sample: Observed<'_>, dof: usize) {
        const KEEP: usize = 4096;
        match sample {
            Observed::Truth(t) => {
                self.first_cycle.get_or_insert(t.header.seq);
                self.last_cycle = t.header.seq;
                self.pace_now = (t.header.t_ns, t.wall_ns);
                self.stalls.observe_truth(t);
                push_bounded(&mut self.truths, (t.header.t_ns, t.q), KEEP);
            }
            Observed::Estimate(e) => push_bounded(&mut self.estimates, (e.header.t_ns, e.q), KEEP),
            Observed::Raw(r) => {
                self.missed_at_start.get_or_insert(r.commands_missed);
                self.missed_now = r.commands_missed;
                self.stalls
                    .observe_commands_missed(r.header.t_ns, r.commands_missed);
            }
            Observed::Command(c) => {
                let tr = &mut self.tracking;
                let driving = |c: &Command| c.mode != ControlMode::Passive.as_u32();
                if let Some(p) = tr.last_command
                    && p.header.instance == c.header.instance
                    && p.header.seq.wrapping_add(1) == c.header.seq
                    && driving(&p)
                    && driving(c)
                {
                    tr.chatter_n += 1;
                    for j in 0..dof {
                        tr.chatter_sum_sq[j] += (c.current_a[j] - p.current_a[j]).powi(2);
                    }
                }
                tr.last_command = Some(*c);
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
                    if self.first_fault.is_none()
                        && let Ok(code) = FaultCode::try_from(s.fault)
                    {
                        self.first_fault = Some((code, s.fault_joint, s.fault_t_ns));
                    }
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
        self.pace_start = Some(self.pace_now);
        // The run's worst lateness, set beside the probe, is the exercise's too: at start-up
        // io and the supervisor miss cycles while the other stages come up, which says nothing
        // about the machine.
        self.stalls.forget_worst();
        // A fault latched before the exercise (and reset by the demo, which says so) is not
        // one of the run's.
        self.faults.clear();
        self.first_fault = None;
    }

    /// Simulated seconds per wall second over the exercise (`None` before a second passed).
    fn achieved_factor(&self) -> Option<f64> {
        let (p0, w0) = self.pace_start?;
        let (p1, w1) = self.pace_now;
        let wall = w1.checked_sub(w0).filter(|w| *w >= 1_000_000_000)?;
        Some(p1.saturating_sub(p0) as f64 / wall as f64)
    }
}

/// A gap in the stack's own cycle timing: how long one part of the cycle did not keep up.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Gap {
    /// Plant time at which the gap ended (or was seen), ns.
    t_ns: u64,
    /// Which part of the cycle: the plant's own wake-up, or whose output the cycle missed.
    source: &'static str,
    gap_ns: u64,
}

/// Gaps in the cycle timing as the stack itself records it: the plant's lateness on the wall
/// clock (real time), the cycles in which io's or the supervisor's output did not reach the
/// plant, and the cycles in which io had no command by its deadline (estimator or controller
/// late). A scheduling stall of the machine shows here; a fault of the stack mostly does not.
#[derive(Debug, Default)]
struct StallWatch {
    period_ns: u64,
    real_time: bool,
    last: Option<(u64, u64, u64)>,
    io_run: u64,
    supervisor_run: u64,
    commands_missed: Option<u64>,
    command_run: u64,
    gaps: VecDeque<Gap>,
    /// The latest the plant woke over the whole run (real time), ns: set beside the probe.
    plant_late_max_ns: u64,
    /// The largest gap of the whole run (the bounded `gaps` may have let it go).
    largest: Option<Gap>,
}

impl StallWatch {
    fn new(period_ns: u64, real_time: bool) -> Self {
        Self {
            period_ns,
            real_time,
            ..Self::default()
        }
    }

    fn push(&mut self, gap: Gap) {
        if self.largest.is_none_or(|l| gap.gap_ns > l.gap_ns) {
            self.largest = Some(gap);
        }
        push_bounded(&mut self.gaps, gap, 512);
    }

    /// The runs of missed cycles still open, as gaps at plant time `now`.
    fn open_runs(&self, now: u64) -> impl Iterator<Item = Gap> + '_ {
        [
            (self.io_run, "io's output to the amplifiers"),
            (
                self.supervisor_run,
                "the supervisor's relay and watchdog output",
            ),
            (
                self.command_run,
                "the estimator's and controller's command at io's deadline",
            ),
        ]
        .into_iter()
        .filter(|(run, _)| *run > 0)
        .map(move |(run, source)| Gap {
            t_ns: now,
            source,
            gap_ns: run * self.period_ns,
        })
    }

    /// Starts the run's worst lateness afresh (the gaps stay, for telling a stop's cause).
    fn forget_worst(&mut self) {
        self.plant_late_max_ns = 0;
        self.largest = None;
    }

    /// The worst lateness of the run and where it showed: the plant's latest wake-up or the
    /// largest gap, runs still open included (`None`: nothing was late at all).
    fn worst(&self) -> Option<(u64, &'static str)> {
        let now = self.last.map_or(0, |l| l.0);
        let open = self.open_runs(now).max_by_key(|g| g.gap_ns);
        let plant = (self.plant_late_max_ns > 0).then_some(Gap {
            t_ns: now,
            source: "the plant's own wake-up (the cycle's clock)",
            gap_ns: self.plant_late_max_ns,
        });
        [self.largest, open, plant]
            .into_iter()
            .flatten()
            .max_by_key(|g| g.gap_ns)
            .map(|g| (g.gap_ns, g.source))
    }

    /// A run of `run` missed cycles that ended at `t_ns` becomes a gap.
    fn end_run(&mut self, run: &mut u64, t_ns: u64, source: &'static str) {
        if *run > 0 {
            let gap_ns = *run * self.period_ns;
            *run = 0;
            self.push(Gap {
                t_ns,
                source,
                gap_ns,
            });
        }
    }

    fn observe_truth(&mut self, t: &ipc_types::GroundTruth) {
        let now = t.header.t_ns;
        if self.real_time {
            let late = t.wall_ns.saturating_sub(now);
            self.plant_late_max_ns = self.plant_late_max_ns.max(late);
            if late > self.period_ns {
                self.push(Gap {
                    t_ns: now,
                    source: "the plant's own wake-up (the cycle's clock)",
                    gap_ns: late,
                });
            }
        }
        if let Some((_, io_before, sup_before)) = self.last {
            let mut io_run = self.io_run;
            if t.io_missing_cycles > io_before {
                io_run += t.io_missing_cycles - io_before;
            } else {
                self.end_run(&mut io_run, now, "io's output to the amplifiers");
            }
            self.io_run = io_run;
            let mut sup_run = self.supervisor_run;
            if t.supervisor_missing_cycles > sup_before {
                sup_run += t.supervisor_missing_cycles - sup_before;
            } else {
                self.end_run(
                    &mut sup_run,
                    now,
                    "the supervisor's relay and watchdog output",
                );
            }
            self.supervisor_run = sup_run;
        }
        self.last = Some((now, t.io_missing_cycles, t.supervisor_missing_cycles));
    }

    fn observe_commands_missed(&mut self, t_ns: u64, missed: u64) {
        if let Some(before) = self.commands_missed {
            let mut run = self.command_run;
            if missed > before {
                run += missed - before;
            } else {
                self.end_run(
                    &mut run,
                    t_ns,
                    "the estimator's and controller's command at io's deadline",
                );
            }
            self.command_run = run;
        }
        self.commands_missed = Some(missed);
    }

    /// The largest gap seen from `before_ns` before plant time `t_ns` to `after_ns` after it,
    /// runs still open included.
    fn largest_near(&self, t_ns: u64, before_ns: u64, after_ns: u64) -> Option<Gap> {
        let now = self.last.map_or(t_ns, |l| l.0);
        let open = self.open_runs(now);
        self.gaps
            .iter()
            .copied()
            .chain(open)
            .filter(|g| g.t_ns + before_ns >= t_ns && g.t_ns <= t_ns + after_ns)
            .max_by_key(|g| g.gap_ns)
    }
}

/// What stopped a run, told apart for the operator: a scheduling stall of the machine, or a fault
/// of the stack.
#[derive(Debug, Clone, PartialEq)]
struct StopCause {
    /// `machine_stall` or `stack_fault`.
    kind: &'static str,
    fault: FaultCode,
    /// The stream the fault is about, where it is a timing fault.
    stream: Option<&'static str>,
    gap: Option<Gap>,
    text: String,
}

/// The stream a timing fault is about (`None`: the fault is no timing fault).
fn timing_stream(fault: FaultCode) -> Option<&'static str> {
    match fault {
        FaultCode::IoStale => Some("io's raw sensor data (exo/raw)"),
        FaultCode::EstimatorStale => Some("the estimator's estimates (exo/estimate)"),
        FaultCode::ControllerStale => Some("the controller's commands (exo/command)"),
        FaultCode::DeadlineMisses => Some("the commands at io's output deadline"),
        FaultCode::SequenceFault => Some("a stream's sample times (stale samples)"),
        FaultCode::ClockStale => Some("the plant's clock (exo/sim/clock)"),
        FaultCode::WatchdogTripped => Some("the supervisor's watchdog pulses"),
        _ => None,
    }
}

/// Tells a stall of the machine from a fault of the stack: a timing fault with a gap in the
/// cycle timing at least as long as the staleness budget is the machine; anything else is the
/// stack.
fn stop_cause(
    fault: FaultCode,
    joint: u32,
    fault_t_ns: u64,
    gap: Option<Gap>,
    budget_ns: u64,
) -> StopCause {
    let ms = |ns: u64| ns as f64 * 1e-6;
    let at = format!("plant time {:.3} s", fault_t_ns as f64 * 1e-9);
    let stream = timing_stream(fault);
    let joint_text = if joint == NO_JOINT {
        String::new()
    } else {
        format!(", joint {}", joint + 1)
    };
    match (stream, gap) {
        (Some(stream), Some(g)) if g.gap_ns >= budget_ns => StopCause {
            kind: "machine_stall",
            fault,
            stream: Some(stream),
            gap,
            text: format!(
                "a scheduling stall of this machine stopped the robot, correctly: {stream} went \
                 stale ({}, at {at}) while the stack's own cycle timing saw a gap of {:.1} ms in \
                 {} (streams are judged stale after {:.1} ms). Nothing is wrong with the stack; \
                 on a busy or virtual machine run without --realtime (simulated time)",
                fault.name(),
                ms(g.gap_ns),
                g.source,
                ms(budget_ns)
            ),
        },
        (Some(stream), _) => StopCause {
            kind: "stack_fault",
            fault,
            stream: Some(stream),
            gap,
            text: format!(
                "a fault of the stack: {stream} went stale ({}, at {at}) with no gap as long as \
                 the staleness budget ({:.1} ms) in the cycle timing{}",
                fault.name(),
                ms(budget_ns),
                gap.map_or(String::new(), |g| format!(
                    " (largest {:.1} ms in {})",
                    ms(g.gap_ns),
                    g.source
                ))
            ),
        },
        (None, _) => StopCause {
            kind: "stack_fault",
            fault,
            stream: None,
            gap,
            text: format!(
                "a fault of the stack: {} ({}{joint_text}, at {at})",
                fault.description(),
                fault.name()
            ),
        },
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
        // Bounded by progress, not by a total: on a busy machine paced simulated time runs
        // slower than configured (that is the point of it), but a stack whose plant time stops
        // advancing for this long has stopped.
        const NO_PROGRESS: Duration = Duration::from_secs(10);
        let mut last = (self.plant_time(), std::time::Instant::now());
        loop {
            self.poll()?;
            let now = self.plant_time();
            if now >= until {
                break;
            }
            if now != last.0 {
                last = (now, std::time::Instant::now());
            } else if last.1.elapsed() > NO_PROGRESS {
                bail!(
                    "plant time stopped at {:.3} s: no progress for {NO_PROGRESS:?}",
                    now as f64 * 1e-9
                );
            }
            if service_common::termination_requested() {
                bail!("interrupted");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if let Some(s) = self.latest.status
            && s.safety_state() != Some(SafetyState::Enabled)
        {
            let fault = FaultCode::try_from(s.fault).map_or("unknown", |f| f.name());
            bail!("the robot left the enabled state (fault {fault})");
        }
        Ok(())
    }

    /// Waits (at most `CHECKS_CLEAR_LIMIT`) while `session::checks_pending`; after that, the
    /// supervisor's answer to the request says why.
    fn wait_for_checks_to_clear(&mut self) {
        let recorder_required = self.loaded.config.supervisor.require_recorder;
        let _ = self.wait_for(
            "the checks to clear",
            exoctl::session::CHECKS_CLEAR_LIMIT,
            |l| {
                l.status
                    .is_some_and(|s| !exoctl::session::checks_pending(&s, recorder_required))
            },
        );
    }

    fn state_is(&self, state: SafetyState) -> bool {
        self.latest
            .status
            .is_some_and(|s| s.safety_state() == Some(state))
    }

    fn exercise(&mut self) -> Result<()> {
        eprintln!("demo: waiting for all services");
        let ready_or_fault = |l: &Latest| {
            l.truth.is_some()
                && l.status.is_some_and(|s| {
                    matches!(
                        s.safety_state(),
                        Some(SafetyState::Ready | SafetyState::Fault)
                    )
                })
        };
        self.wait_for("all services ready", STARTUP_TIMEOUT, ready_or_fault)?;
        if let Some(s) = self.latest.status
            && s.safety_state() == Some(SafetyState::Fault)
        {
            // A fault latched before this run (a stack stopped while powered leaves the
            // supervisor's persisted state, the watchdog its latch): the demo is the operator
            // here, and says so before it resets.
            let fault = FaultCode::try_from(s.fault).unwrap_or(FaultCode::None);
            eprintln!(
                "demo: the stack starts in Fault ({}: {}); resetting it as the operator",
                fault.name(),
                fault.description()
            );
            // The start-up's deadline misses fail a check for a while (see below): wait for
            // the checks to clear, as before enabling, or the reset is refused.
            self.wait_for_checks_to_clear();
            // Power returns only to an arm at rest: the supervisor refuses the reset until it
            // has seen the arm still for its settle time (it has just started watching).
            let started = std::time::Instant::now();
            let mut r = self.link.reset()?;
            while r.reason == ipc_types::RejectReason::JointMoving.as_u32()
                && started.elapsed() < exoctl::session::CHECKS_CLEAR_LIMIT
            {
                std::thread::sleep(Duration::from_millis(20));
                self.poll()?;
                r = self.link.reset()?;
            }
            if r.accepted != 1 {
                bail!(
                    "reset of the latched fault {} refused: {}",
                    fault.name(),
                    ipc_types::RejectReason::try_from(r.reason).map_or("unknown", |x| x.name())
                );
            }
            self.wait_for("ready after the reset", STARTUP_TIMEOUT, |l| {
                l.status
                    .is_some_and(|s| s.safety_state() == Some(SafetyState::Ready))
            })?;
        }
        // As an operator would, and as the test harness does (Session::enable): the start-up's
        // deadline misses stay in the supervisor's miss window for a while after Ready.
        self.wait_for_checks_to_clear();
        self.stats.mark_start();
        eprintln!("demo: all services alive; pressing the dead-man and enabling");
        // A press is a release seen by the supervisor, then the dead-man held: an enable
        // refuses a level held throughout.
        let r = self.link.deadman(false)?;
        if r.accepted != 1 {
            bail!("the simulated dead-man release was refused");
        }
        self.wait_for("the dead-man released", Duration::from_secs(5), |l| {
            l.status
                .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD == 0)
        })?;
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
            let failing = self
                .latest
                .status
                .map_or(Vec::new(), |s| exoctl::session::failing_checks(&s));
            bail!(
                "enable refused: {} (checks failing: {failing:?})",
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
        eprintln!("demo: disabling: the arm is lowered to its rest posture, then the relay opens");
        if self.link.disable().is_ok() {
            // The dead-man stays held until the lowering is done: letting go of it earlier
            // would pause the lowering (the arm held where it is).
            let sup = &self.loaded.config.supervisor;
            let budget_s = sup.max_stop_ms as f64 * 1e-3 + sup.max_lowering_s;
            let waited = self.wait_for(
                "the arm lowered to its rest posture",
                Duration::from_secs_f64(budget_s + 10.0),
                |l| {
                    !l.status.is_some_and(|s| {
                        matches!(
                            s.safety_state(),
                            Some(
                                SafetyState::Enabled
                                    | SafetyState::Stopping
                                    | SafetyState::Holding
                                    | SafetyState::Lowering
                            )
                        )
                    })
                },
            );
            // The relay opened at the rest posture; the state reads Off while the arm settles
            // (Ready means an enable would be accepted, which waits for the arm still).
            let lowered = waited.and_then(|()| {
                let settle = Duration::from_millis(sup.settle_ms) + Duration::from_secs(2);
                self.wait_for("the arm settled at rest", settle, |l| {
                    l.status.is_some_and(|s| {
                        s.safety_state() != Some(SafetyState::Off)
                            || s.enable_blocked != ipc_types::RejectReason::JointMoving.as_u32()
                    })
                })
            });
            match (lowered, self.latest.status.and_then(|s| s.safety_state())) {
                (Ok(()), Some(SafetyState::Ready)) => {
                    eprintln!("demo: lowered to the rest posture, relay open");
                }
                (Ok(()), state) => eprintln!("demo: the session ended in {state:?}"),
                (Err(e), _) => eprintln!("demo: {e}"),
            }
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
    pacing: &Pacing,
    bin_dir: Option<&Path>,
) -> Result<i32> {
    let dir = run_dir("demo");
    let logs = dir.join("logs");
    // The demo records by default, into its own folder beside its logs.
    let recordings = dir.join("recordings");
    let (stack, effective, machine) = start_sim_stack(
        config_path,
        loaded,
        pacing,
        bin_dir,
        ServiceLogs::Directory(logs.clone()),
        &dir,
        Some(&recordings),
    )?;
    let timing = effective.config.timing();
    let real_time = timing.is_real_time();
    eprintln!("demo: {}", pacing_text(&effective));
    let processes = stack.processes();
    let link = Link::open(&effective.config.ipc)?;
    let period_ns = effective.config.cycle.period_ns();
    let budget_ns = effective.config.supervisor.max_stale_cycles * period_ns;
    let mut demo = Demo {
        stack,
        link,
        latest: Latest::default(),
        stats: Stats {
            stalls: StallWatch::new(period_ns, real_time),
            ..Stats::default()
        },
        loaded: &effective,
    };
    let outcome = demo.exercise();
    let was_enabled_to_end = outcome.is_ok() && demo.state_is(SafetyState::Enabled);
    demo.shut_down();
    // The recorder finished its file on SIGTERM (renamed from .part); the newest is the last.
    let recording_files = crate::recorder_cmds::finished_recordings(&recordings);
    let recording = recording_files.last().cloned();
    let recording_key = demo.stack.recording_key();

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
    let chatter_a: Vec<f64> = (0..dof)
        .map(|j| (tr.chatter_sum_sq[j] / tr.chatter_n as f64).sqrt())
        .collect();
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
    let cause = demo.stats.first_fault.map(|(fault, joint, t_ns)| {
        let gap = demo
            .stats
            .stalls
            .largest_near(t_ns, 500_000_000, 50_000_000);
        stop_cause(fault, joint, t_ns, gap, budget_ns)
    });
    let achieved = demo.stats.achieved_factor();
    // The probe (before the stack started) beside the worst the run itself showed.
    let beside_run = machine.as_ref().map(|m| {
        let (late_ns, place) = demo
            .stats
            .stalls
            .worst()
            .map_or((0, None), |(l, w)| (l, Some(w)));
        crate::probe::compare(&m.figures(), late_ns, place)
    });
    let probe = machine.as_ref().map_or(serde_json::Value::Null, |m| {
        let mut v = m.to_json();
        v["run"] = beside_run
            .as_ref()
            .map_or(serde_json::Value::Null, |c| c.to_json());
        v
    });
    let summary = json!({
        "ok": ok,
        "error": error,
        "mode": timing.name(),
        "real_time_factor": achieved,
        "real_time_factor_configured": timing.paced(),
        "cycles": cycles,
        "missed_cycles": missed,
        "rms_tracking_error_deg": rms_deg,
        "rms_tracking_error_true_deg": rms_true_deg,
        "max_tracking_error_deg": max_deg,
        "current_chatter_a_rms": chatter_a,
        "faults": demo.stats.faults,
        "stop_cause": cause.as_ref().map(|c| json!({
            "kind": c.kind,
            "fault": c.fault.name(),
            "stream": c.stream,
            "gap_ms": c.gap.map(|g| g.gap_ns as f64 * 1e-6),
            "gap_in": c.gap.map(|g| g.source),
            "text": c.text,
        })),
        "wake_up_probe": probe,
        "processes": processes.iter().map(|(n, p)| json!({"name": n.name(), "pid": p})).collect::<Vec<_>>(),
        "recording": recording.as_ref().map(|p| p.to_string_lossy().into_owned()),
        "recording_files": recording_files.iter().map(|p| p.to_string_lossy().into_owned()).collect::<Vec<_>>(),
        "recording_key": recording_key.as_ref().map(|p| p.to_string_lossy().into_owned()),
        "logs": logs.to_string_lossy(),
    });
    if let Some(c) = &cause {
        eprintln!("demo: stopped: {}", c.text);
    }
    if let Some(c) = &beside_run {
        eprintln!("demo: {}", c.text);
    }
    if as_json {
        exoctl::outln!("{}", serde_json::to_string(&summary)?);
    } else {
        eprintln!("demo: {}", if ok { "completed" } else { "FAILED" });
        if let Some(e) = &error {
            eprintln!("demo: {e}");
        }
        exoctl::outln!("cycles: {cycles}, missed: {missed}");
        match achieved {
            Some(f) => exoctl::outln!("simulated time ran at {f:.3} x the wall clock"),
            None => exoctl::outln!("simulated time: too short a run to measure its pace"),
        }
        let joints: Vec<&str> = loaded
            .robot
            .joints
            .iter()
            .map(|j| j.name.as_str())
            .collect();
        for j in 0..dof {
            exoctl::outln!(
                "  {:<22} rms {:.3} deg  max {:.3} deg  current chatter {:.3} A rms",
                joints[j],
                rms_deg[j],
                max_deg[j],
                chatter_a[j]
            );
        }
        exoctl::outln!("faults: {}", demo.stats.faults.len());
        exoctl::outln!("service logs: {}", logs.display());
        match &recording {
            Some(r) => exoctl::outln!("recording: {}", r.display()),
            None => exoctl::outln!("recording: none"),
        }
        if let Some(k) = &recording_key {
            exoctl::outln!(
                "recording key: {} (`exoctl verify {} --key {}`)",
                k.display(),
                recordings.display(),
                k.display()
            );
        }
    }
    Ok(if ok { 0 } else { 1 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::GroundTruth;

    const MS: u64 = 1_000_000;

    fn truth(t_ms: u64, wall_ms: u64, io_missing: u64) -> GroundTruth {
        let mut t = GroundTruth::zeroed();
        t.header.t_ns = t_ms * MS;
        t.wall_ns = wall_ms * MS;
        t.io_missing_cycles = io_missing;
        t
    }

    #[test]
    fn a_stale_stream_during_a_gap_in_the_cycle_timing_is_a_stall_of_the_machine() {
        let mut watch = StallWatch::new(MS, true);
        // The plant keeps its clock, but io's output misses 5 cycles in a row (io descheduled).
        for (i, t) in (100..=110).enumerate() {
            let missing = (i as u64).saturating_sub(3).min(5);
            watch.observe_truth(&truth(t, t, missing));
        }
        let gap = watch.largest_near(106 * MS, 500 * MS, 50 * MS);
        assert_eq!(
            gap.map(|g| (g.gap_ns, g.source)),
            Some((5 * MS, "io's output to the amplifiers"))
        );
        let cause = stop_cause(FaultCode::IoStale, NO_JOINT, 106 * MS, gap, 3 * MS);
        assert_eq!(cause.kind, "machine_stall");
        assert!(
            cause
                .text
                .contains("io's raw sensor data (exo/raw) went stale (io_stale"),
            "{}",
            cause.text
        );
        assert!(cause.text.contains("a gap of 5.0 ms"), "{}", cause.text);
    }

    #[test]
    fn the_plant_waking_late_is_a_gap_in_real_time_only() {
        let mut rt = StallWatch::new(MS, true);
        rt.observe_truth(&truth(200, 204, 0));
        assert_eq!(
            rt.largest_near(200 * MS, 10 * MS, 10 * MS)
                .map(|g| g.gap_ns),
            Some(4 * MS)
        );
        let mut lockstep = StallWatch::new(MS, false);
        lockstep.observe_truth(&truth(200, 90_000, 0));
        assert_eq!(lockstep.largest_near(200 * MS, 10 * MS, 10 * MS), None);
    }

    #[test]
    fn the_worst_of_a_run_is_its_largest_lateness_wherever_it_showed() {
        let mut watch = StallWatch::new(MS, true);
        assert_eq!(watch.worst(), None, "nothing observed");
        // The plant wakes a little late (under a period: no gap), then io misses 5 cycles.
        watch.observe_truth(&truth(100, 100, 0));
        assert_eq!(watch.worst(), None, "on time");
        watch.observe_truth(&truth(101, 101, 0));
        let mut late = truth(102, 102, 0);
        late.wall_ns += MS / 2;
        watch.observe_truth(&late);
        assert_eq!(
            watch.worst(),
            Some((MS / 2, "the plant's own wake-up (the cycle's clock)"))
        );
        watch.observe_truth(&truth(103, 103, 5));
        assert_eq!(
            watch.worst(),
            Some((5 * MS, "io's output to the amplifiers")),
            "a run still open counts"
        );
        watch.observe_truth(&truth(104, 104, 5));
        // Hundreds of small gaps later the largest is still the one of the run.
        for i in 0..600 {
            watch.observe_truth(&truth(200 + 2 * i, 200 + 2 * i + 2, 5));
        }
        assert_eq!(watch.worst().map(|w| w.0), Some(5 * MS));
        // From the exercise's start on, what start-up showed is no longer the run's.
        watch.forget_worst();
        assert_eq!(watch.worst(), None);
        watch.observe_truth(&truth(1500, 1501, 5));
        assert_eq!(watch.worst().map(|w| w.0), Some(MS));
    }

    #[test]
    fn a_stale_stream_without_a_gap_and_any_other_fault_are_faults_of_the_stack() {
        let small = Some(Gap {
            t_ns: 10 * MS,
            source: "io's output to the amplifiers",
            gap_ns: MS,
        });
        let stale = stop_cause(FaultCode::ControllerStale, NO_JOINT, 10 * MS, small, 3 * MS);
        assert_eq!(stale.kind, "stack_fault");
        assert!(
            stale
                .text
                .contains("the controller's commands (exo/command)")
        );
        assert!(stale.text.contains("largest 1.0 ms"), "{}", stale.text);
        let other = stop_cause(FaultCode::EncoderJump, 1, 10 * MS, None, 3 * MS);
        assert_eq!(other.kind, "stack_fault");
        assert_eq!(other.stream, None);
        assert!(
            other.text.contains("encoder_jump, joint 2"),
            "{}",
            other.text
        );
    }

    #[test]
    fn missed_commands_in_a_row_are_one_gap() {
        let mut watch = StallWatch::new(MS, false);
        for (t, missed) in [(1, 0), (2, 1), (3, 2), (4, 3), (5, 4), (6, 4)] {
            watch.observe_commands_missed(t * MS, missed);
        }
        let gap = watch.largest_near(6 * MS, 10 * MS, 0).expect("a gap");
        assert_eq!(gap.gap_ns, 4 * MS);
        assert_eq!(
            gap.source,
            "the estimator's and controller's command at io's deadline"
        );
    }
}
