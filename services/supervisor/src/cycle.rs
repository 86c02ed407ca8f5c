//! The supervisor's loop: each cycle begins with the time base's tick (the plant's clock in
//! simulation); it gathers raw, estimate and command of the cycle until the input deadline (0.7
//! period: the safety output must reach the plant before its next sample instant), steps, and
//! publishes the status first (io must see it before the next cycle) and then the relay and
//! watchdog outputs. The operator's requests are served before the wait and after gathering.
//!
//! In real time, once it has stepped a cycle, the supervisor sleeps until the next cycle's
//! command (the last of its inputs) or that cycle's input deadline, which is known one period
//! ahead; only then does it take the tick. It has nothing to judge before the command, and
//! waking at the tick as well put its run ahead of the estimator's and the controller's on the
//! cycle's critical path. Its verdicts and their times are the same either way.

use std::time::Duration;

use anyhow::Result;
use cycle::{Clock, IDLE_WAIT, InputDeadline, RxPort, Shell, TxPort, gather_until};
use ipc_types::{
    ClockTick, Command, Estimate, Header, RawSensors, RecorderStatus, SafetyOutputs, SafetyStatus,
};

use crate::{Supervisor, SupervisorInputs, SupervisorOutputs};

/// Cycles between two calls of [`SupervisorShell::housekeeping`].
pub const HOUSEKEEPING_CYCLES: u64 = 100;

/// What the supervisor receives and publishes.
#[derive(Debug, Clone, Copy)]
pub struct SupervisorPorts<'a> {
    /// The time base: one tick per cycle.
    pub clock: &'a dyn RxPort<ClockTick>,
    pub raw: &'a dyn RxPort<RawSensors>,
    pub estimate: &'a dyn RxPort<Estimate>,
    pub command: &'a dyn RxPort<Command>,
    /// The recorder's heartbeat, for the recording policy only.
    pub recorder: &'a dyn RxPort<RecorderStatus>,
    pub status: &'a dyn TxPort<SafetyStatus>,
    pub outputs: &'a dyn TxPort<SafetyOutputs>,
}

/// The input deadline of the supervisor in real time.
pub fn input_deadline(period_ns: u64) -> InputDeadline {
    InputDeadline::AfterSample {
        budget_ns: period_ns * 7 / 10,
    }
}

/// The supervisor's share of its process. Only [`SupervisorShell::serve_requests`] must be
/// written; the others are the service's bookkeeping around a step.
pub trait SupervisorShell: Shell {
    /// Serves the pending operator and stop requests with `core`, at plant time `t_ns`.
    fn serve_requests(&mut self, core: &mut Supervisor, t_ns: u64) -> Result<()>;
    /// Before the step: tells `core` who publishes its inputs (a foreign publisher latches).
    fn judge_inputs(&mut self, _core: &mut Supervisor) {}
    /// After the step, before any output shows it: persists a changed state.
    fn persist(&mut self, _core: &mut Supervisor) {}
    /// The step's outputs just before they are sent (fault injection may change them).
    fn before_send(&mut self, _out: &mut SupervisorOutputs, _now_ns: u64) {}
    /// After the outputs are sent: audit records of the step and which samples it judged
    /// (raw, estimate, command, recorder).
    fn stepped(&mut self, _out: &SupervisorOutputs, _now_ns: u64, _inputs: [Option<&Header>; 4]) {}
    /// Every [`HOUSEKEEPING_CYCLES`] cycles, off the hot path.
    fn housekeeping(&mut self, _core: &mut Supervisor) {}
}

/// The newest sample of each input stream, kept across cycles: a producer that is gone shows
/// up as an old sample, which the core judges.
#[derive(Debug, Default, Clone, Copy)]
struct Inputs {
    raw: Option<RawSensors>,
    estimate: Option<Estimate>,
    command: Option<Command>,
    recorder: Option<RecorderStatus>,
}

impl Inputs {
    /// Takes the newest of each; true once raw, estimate and command all belong to `now`.
    fn gather(&mut self, ports: &SupervisorPorts<'_>, now: u64) -> Result<bool> {
        if let Some(r) = ports.raw.latest()? {
            self.raw = Some(r);
        }
        if let Some(e) = ports.estimate.latest()? {
            self.estimate = Some(e);
        }
        if let Some(c) = ports.command.latest()? {
            self.command = Some(c);
        }
        Ok([
            self.raw.map(|r| r.header.t_ns),
            self.estimate.map(|e| e.header.t_ns),
            self.command.map(|c| c.header.t_ns),
        ]
        .iter()
        .all(|t| *t == Some(now)))
    }

    fn for_step(&self) -> SupervisorInputs<'_> {
        SupervisorInputs {
            raw: self.raw.as_ref(),
            estimate: self.estimate.as_ref(),
            command: self.command.as_ref(),
            recorder: self.recorder.as_ref(),
        }
    }

    fn headers(&self) -> [Option<&Header>; 4] {
        [
            self.raw.as_ref().map(|r| &r.header),
            self.estimate.as_ref().map(|e| &e.header),
            self.command.as_ref().map(|c| &c.header),
            self.recorder.as_ref().map(|r| &r.header),
        ]
    }
}

/// Waits for the tick of the cycle after the one sampled at `last_cycle_t` (0: none yet). Once
/// that cycle's deadline is known ([`InputDeadline::of_next_cycle`]), the wait is on the command
/// until then; past it, or in lockstep, on the tick itself.
fn next_tick(
    ports: &SupervisorPorts<'_>,
    deadline: InputDeadline,
    period_ns: u64,
    last_cycle_t: u64,
    clock: &dyn Clock,
) -> Result<Option<ClockTick>> {
    let next_deadline = (last_cycle_t > 0)
        .then(|| deadline.of_next_cycle(last_cycle_t, period_ns, clock.now_ns()))
        .flatten();
    if let Some(until) = next_deadline {
        loop {
            let now = clock.now_ns();
            if now >= until {
                break;
            }
            // Woken by a command, or a notification of one already taken: the tick is in once
            // the cycle has begun.
            ports.command.wait(Duration::from_nanos(until - now))?;
            if let Some(tick) = ports.clock.latest()? {
                return Ok(Some(tick));
            }
        }
    }
    if !ports.clock.wait(IDLE_WAIT)? {
        return Ok(None);
    }
    ports.clock.latest()
}

/// Runs the supervisor until `shell.stop()` or an error of a port; `period_ns` is the cycle's.
pub fn run(
    core: &mut Supervisor,
    ports: SupervisorPorts<'_>,
    deadline: InputDeadline,
    period_ns: u64,
    clock: &dyn Clock,
    shell: &mut dyn SupervisorShell,
) -> Result<()> {
    let mut inputs = Inputs::default();
    let mut last_cycle_t: u64 = 0;
    let mut cycles: u64 = 0;
    while !shell.stop() {
        shell.tick();
        shell.serve_requests(core, last_cycle_t)?;
        let Some(tick) = next_tick(&ports, deadline, period_ns, last_cycle_t, clock)? else {
            continue;
        };
        let mut now = tick.header.t_ns;
        gather_until(
            deadline.at(now, clock),
            clock,
            shell,
            || inputs.gather(&ports, now),
            |left| ports.command.wait(left),
        )?;
        let woke_ns = clock.now_ns();
        // If this process fell behind while gathering, the time base has moved on: judge the
        // inputs at the newest time, so that a sample is never "from the future" only because
        // the supervisor itself was late (and the gap in its own cycles shows instead).
        if let Some(newer) = ports.clock.latest()? {
            now = now.max(newer.header.t_ns);
        }
        shell.serve_requests(core, now)?;
        shell.fault_requests()?;
        if shell.hung_at(now) {
            break;
        }
        if let Some(r) = ports.recorder.latest()? {
            inputs.recorder = Some(r);
        }
        shell.judge_inputs(core);
        let mut out = core.step(&inputs.for_step(), now);
        shell.persist(core);
        shell.before_send(&mut out, now);
        let sent_ns = clock.now_ns();
        out.status.header.stamp(woke_ns, sent_ns);
        out.outputs.header.stamp(woke_ns, sent_ns);
        ports.status.send(&out.status)?;
        ports.outputs.send(&out.outputs)?;
        shell.stepped(&out, now, inputs.headers());
        last_cycle_t = now;
        cycles += 1;
        if cycles.is_multiple_of(HOUSEKEEPING_CYCLES) {
            shell.housekeeping(core);
        }
    }
    Ok(())
}
