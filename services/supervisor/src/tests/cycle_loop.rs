//! The supervisor's loop (`cycle::run`) over in-memory ports on simulated time: it steps the
//! moment a cycle's inputs are complete, at the input deadline without them, serves requests
//! at the times it promises, and keeps house every hundred cycles.

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;

use ::cycle::memory::{RecordingTx, ScriptedRx, SimClock, StopAt};
use ::cycle::{Clock, RxPort, Shell};

use super::*;
use crate::cycle::{HOUSEKEEPING_CYCLES, SupervisorPorts, SupervisorShell, input_deadline, run};
use ipc_types::ClockTick;

const US: u64 = 1_000;

/// Records when requests were served and housekeeping was done.
struct Recorder {
    stop: StopAt,
    served_at: Vec<u64>,
    housekeeping: u32,
    stepped: Vec<(u64, Option<SafetyState>)>,
}

impl Shell for Recorder {
    fn stop(&self) -> bool {
        self.stop.stop()
    }
}

impl SupervisorShell for Recorder {
    fn serve_requests(&mut self, _core: &mut Supervisor, t_ns: u64) -> anyhow::Result<()> {
        self.served_at.push(t_ns);
        Ok(())
    }

    fn stepped(&mut self, out: &SupervisorOutputs, now_ns: u64, _inputs: [Option<&Header>; 4]) {
        self.stepped.push((now_ns, out.status.safety_state()));
    }

    fn housekeeping(&mut self, _core: &mut Supervisor) {
        self.housekeeping += 1;
    }
}

/// The time base's port, noting the simulated time of every wait on it and every tick taken.
struct TickPort {
    clock: Rc<SimClock>,
    inner: ScriptedRx<ClockTick>,
    waits: RefCell<Vec<u64>>,
    taken: RefCell<Vec<u64>>,
}

impl TickPort {
    /// The waits on the tick before `t_ns` (after the script's last cycle the loop waits on).
    fn waits_before(&self, t_ns: u64) -> Vec<u64> {
        self.waits
            .borrow()
            .iter()
            .copied()
            .filter(|w| *w < t_ns)
            .collect()
    }
}

impl RxPort<ClockTick> for TickPort {
    fn wait(&self, timeout: Duration) -> anyhow::Result<bool> {
        self.waits.borrow_mut().push(self.clock.now_ns());
        self.inner.wait(timeout)
    }

    fn drain(&self, f: &mut dyn FnMut(&ClockTick)) -> anyhow::Result<usize> {
        let n = self.inner.drain(f)?;
        if n > 0 {
            self.taken.borrow_mut().push(self.clock.now_ns());
        }
        Ok(n)
    }
}

struct Ports {
    clock: Rc<SimClock>,
    ticks: TickPort,
    raw: ScriptedRx<RawSensors>,
    estimate: ScriptedRx<Estimate>,
    command: ScriptedRx<Command>,
    recorder: ScriptedRx<RecorderStatus>,
    status: RecordingTx<SafetyStatus>,
    outputs: RecordingTx<SafetyOutputs>,
}

impl Ports {
    fn new() -> Ports {
        let clock = SimClock::starting_at(T0 - PERIOD);
        Ports {
            ticks: TickPort {
                clock: Rc::clone(&clock),
                inner: ScriptedRx::new(&clock),
                waits: RefCell::new(Vec::new()),
                taken: RefCell::new(Vec::new()),
            },
            raw: ScriptedRx::new(&clock),
            estimate: ScriptedRx::new(&clock),
            command: ScriptedRx::new(&clock),
            recorder: ScriptedRx::new(&clock),
            status: RecordingTx::new(&clock),
            outputs: RecordingTx::new(&clock),
            clock,
        }
    }

    fn tick(&self, t: u64) {
        let mut tick = ClockTick::zeroed();
        tick.header.t_ns = t;
        self.ticks.inner.arrive_at(t, tick);
    }

    fn run(&self, sup: &mut Supervisor, until_ns: u64) -> Recorder {
        let mut shell = Recorder {
            stop: StopAt::new(&self.clock, until_ns),
            served_at: Vec::new(),
            housekeeping: 0,
            stepped: Vec::new(),
        };
        let ports = SupervisorPorts {
            clock: &self.ticks,
            raw: &self.raw,
            estimate: &self.estimate,
            command: &self.command,
            recorder: &self.recorder,
            status: &self.status,
            outputs: &self.outputs,
        };
        run(
            sup,
            ports,
            input_deadline(PERIOD),
            PERIOD,
            &*self.clock,
            &mut shell,
        )
        .unwrap();
        shell
    }
}

#[test]
fn the_loop_steps_once_a_cycle_is_complete_and_at_the_input_deadline_without_it() {
    let mut rig = Rig::new();
    let ports = Ports::new();
    for i in 0..4u64 {
        rig.t += PERIOD;
        let t = rig.t;
        assert_eq!(t, T0 + i * PERIOD);
        ports.tick(t);
        ports.raw.arrive_at(t + 50 * US, rig.make_raw());
        ports.estimate.arrive_at(t + 100 * US, rig.make_estimate());
        let command = rig.make_command();
        // Cycle 2's command never comes.
        if i != 2 {
            ports.command.arrive_at(t + 200 * US, command);
        }
    }
    let Rig { mut sup, .. } = rig;
    let shell = ports.run(&mut sup, T0 + 4 * PERIOD);
    let status = ports.status.sent();
    let sent_at: Vec<u64> = status.iter().map(|(at, _)| *at).collect();
    assert_eq!(
        sent_at,
        [
            T0 + 200 * US,
            T0 + PERIOD + 200 * US,
            T0 + 2 * PERIOD + 700 * US,
            T0 + 3 * PERIOD + 200 * US
        ],
        "complete: at once; without the command: at 0.7 period"
    );
    let stamps: Vec<u64> = status.iter().map(|(_, s)| s.header.t_ns).collect();
    assert_eq!(stamps, (0..4).map(|i| T0 + i * PERIOD).collect::<Vec<_>>());
    assert_eq!(
        ports
            .outputs
            .sent()
            .iter()
            .map(|(at, _)| *at)
            .collect::<Vec<_>>(),
        sent_at,
        "the relay outputs go out with the status"
    );
    // Status and outputs say when the supervisor had its inputs (the command, or the deadline
    // without it) and when they went out.
    for ((at, status), (_, outputs)) in status.iter().zip(ports.outputs.sent()) {
        assert_eq!((status.header.woke_ns, status.header.sent_ns), (*at, *at));
        assert_eq!(outputs.header.woke_ns, status.header.woke_ns);
    }
    // Requests before each wait (at the previous cycle's time) and after each gathering (at
    // this cycle's); the first wait comes before any cycle.
    assert_eq!(&shell.served_at[..4], [0, T0, T0, T0 + PERIOD]);
    assert_eq!(shell.stepped.len(), 4);
    // Only the first cycle is waited for on the tick; from then on the supervisor sleeps until
    // the command (or the input deadline without it) and takes the tick then, off the critical
    // path of the estimator and the controller.
    assert_eq!(ports.ticks.waits_before(T0 + 4 * PERIOD), [T0 - PERIOD]);
    assert_eq!(
        *ports.ticks.taken.borrow(),
        [
            T0,
            T0 + PERIOD + 200 * US,
            T0 + 2 * PERIOD + 700 * US,
            T0 + 3 * PERIOD + 200 * US
        ]
    );
}

#[test]
fn a_time_base_that_stops_is_waited_for_on_its_tick_after_the_predicted_deadline() {
    let mut rig = Rig::new();
    let ports = Ports::new();
    // Cycle 0 complete; then nothing until a tick 5 periods later (a stalled plant).
    rig.t += PERIOD;
    let t = rig.t;
    ports.tick(t);
    ports.raw.arrive_at(t + 50 * US, rig.make_raw());
    ports.estimate.arrive_at(t + 100 * US, rig.make_estimate());
    ports.command.arrive_at(t + 200 * US, rig.make_command());
    ports.tick(t + 5 * PERIOD);
    let Rig { mut sup, .. } = rig;
    let shell = ports.run(&mut sup, t + 6 * PERIOD);
    // Past cycle 1's deadline without its tick, the wait is on the time base again, and the
    // late tick is taken the moment it comes.
    assert_eq!(
        ports.ticks.waits_before(T0 + 5 * PERIOD),
        [T0 - PERIOD, T0 + PERIOD + 700 * US]
    );
    assert_eq!(*ports.ticks.taken.borrow(), [T0, T0 + 5 * PERIOD]);
    let stepped: Vec<u64> = shell.stepped.iter().map(|(t, _)| *t).collect();
    assert_eq!(stepped, [T0, T0 + 5 * PERIOD]);
}

#[test]
fn housekeeping_comes_every_hundred_cycles_whatever_arrives() {
    let mut sup = Rig::new().sup;
    let ports = Ports::new();
    let cycles = 2 * HOUSEKEEPING_CYCLES + 10;
    for i in 0..cycles {
        ports.tick(T0 + i * PERIOD);
    }
    let shell = ports.run(&mut sup, T0 + cycles * PERIOD);
    assert_eq!(shell.stepped.len() as u64, cycles);
    assert_eq!(shell.housekeeping, 2);
    assert!(
        shell
            .stepped
            .iter()
            .all(|(_, state)| *state == Some(SafetyState::Off)),
        "no inputs: never Ready"
    );
}
