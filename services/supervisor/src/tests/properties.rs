//! Property tests of the invariants of the fault catalogue (SAFETY.md), on
//! [`Supervisor::step`] and [`Supervisor::handle_request`] over random sequences of samples,
//! sensor and equipment faults, stream faults, buttons and operator requests:
//!
//! - (a) relay closed implies every check passed in that cycle (`failing_checks == 0`, no
//!   fault) and either the state is Enabled with the dead-man held, or the state is Stopping
//!   (a category 1 stop: the dead-man may have been released, that is how the stop began) for
//!   at most `max_stop_ms`, Holding or Lowering; or a category 1 fault stop is under way
//!   (`alarm_bits::FAULT_STOP`): its cause latched in the status, the state Stopping, Holding
//!   or Lowering, and no check of category 0 failing (one opens the relay in the same output);
//! - (b) after any fault the relay stays open until an accepted reset and then an accepted
//!   enable following a fresh press with the dead-man held; more generally the relay never
//!   goes from open to closed without an accepted enable in between, and no enable is
//!   accepted without a press of the dead-man (seen released, then held) since the last
//!   enable, the last fault and the start;
//! - (c) the outputs never carry NaN, infinity or a value out of its range (relay and
//!   watchdog lines 0 or 1).
//!
//! The rig is the physical one (currents from the model), so the collision check takes part.
//! On failure proptest prints the shrunk event sequence.

use super::*;
use proptest::prelude::*;

const DT: f64 = PERIOD as f64 * 1e-9;

/// Which of the three input streams an event concerns.
#[derive(Debug, Clone, Copy)]
enum Stream {
    Raw,
    Estimate,
    Command,
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Normal,
    /// The producer publishes nothing new.
    Silent(Stream),
    /// The stream was never received (passed as None).
    Absent(Stream),
    Nan(Stream),
    Infinite(Stream),
    Huge(Stream),
    /// An old sample again.
    Replayed(Stream),
    /// Sequence number behind the last one.
    Reordered(Stream),
    /// Stamped ten cycles ahead.
    Future(Stream),
    /// Stamped fifty cycles back.
    TimeBack(Stream),
    EstopPress,
    EstopRelease,
    DeadmanPress,
    DeadmanRelease,
    Enable,
    Disable,
    Reset,
    /// Target speed as a fraction of the joint's robot-file speed (0 = come to rest).
    Speed(f64),
    AmpFault,
    RelayWelded,
    RelayDead,
    RelayHealthy,
    PotRail,
    PotOffset,
    EncoderJump,
    EncoderStuck,
    FtStuck,
    /// Force at the forearm cuff, N.
    CuffForce(f64),
    /// External torque on joint 0 (balanced by the motor), Nm.
    ExternalTorque(f64),
    CurrentOffset,
    DeadlineMiss,
    RecorderFresh,
    RecorderGone,
}

fn stream() -> impl Strategy<Value = Stream> {
    prop_oneof![
        Just(Stream::Raw),
        Just(Stream::Estimate),
        Just(Stream::Command)
    ]
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        60 => Just(Event::Normal),
        2 => stream().prop_map(Event::Silent),
        1 => stream().prop_map(Event::Absent),
        1 => stream().prop_map(Event::Nan),
        1 => stream().prop_map(Event::Infinite),
        1 => stream().prop_map(Event::Huge),
        1 => stream().prop_map(Event::Replayed),
        1 => stream().prop_map(Event::Reordered),
        1 => stream().prop_map(Event::Future),
        1 => stream().prop_map(Event::TimeBack),
        1 => Just(Event::EstopPress),
        3 => Just(Event::EstopRelease),
        5 => Just(Event::DeadmanPress),
        2 => Just(Event::DeadmanRelease),
        14 => Just(Event::Enable),
        2 => Just(Event::Disable),
        10 => Just(Event::Reset),
        6 => prop_oneof![Just(0.0), Just(0.3), Just(-0.3), Just(1.1), Just(1.5)].prop_map(Event::Speed),
        1 => Just(Event::AmpFault),
        1 => Just(Event::RelayWelded),
        1 => Just(Event::RelayDead),
        3 => Just(Event::RelayHealthy),
        1 => Just(Event::PotRail),
        1 => Just(Event::PotOffset),
        1 => Just(Event::EncoderJump),
        1 => Just(Event::EncoderStuck),
        1 => Just(Event::FtStuck),
        2 => prop_oneof![Just(0.0), Just(100.0), Just(200.0)].prop_map(Event::CuffForce),
        2 => prop_oneof![Just(0.0), Just(15.0), Just(30.0)].prop_map(Event::ExternalTorque),
        1 => Just(Event::CurrentOffset),
        1 => Just(Event::DeadlineMiss),
        1 => Just(Event::RecorderFresh),
        1 => Just(Event::RecorderGone),
    ]
}

/// Sets one value of `stream`'s sample to `v`.
fn corrupt(s: &mut Samples, stream: Stream, v: f64) {
    match stream {
        Stream::Raw => s.raw.current_measured_a[1] = v,
        Stream::Estimate => s.est.qd[2] = v,
        Stream::Command => s.cmd.current_a[0] = v,
    }
}

fn header(s: &mut Samples, stream: Stream) -> &mut Header {
    match stream {
        Stream::Raw => &mut s.raw.header,
        Stream::Estimate => &mut s.est.header,
        Stream::Command => &mut s.cmd.header,
    }
}

/// What the invariant checker remembers between cycles.
#[derive(Debug, Default)]
struct History {
    /// A fault was latched since the last accepted reset.
    fault_since_reset: bool,
    /// A reset was accepted since the last fault, and an enable since that reset.
    reset_since_fault: bool,
    enable_since_reset: bool,
    /// An enable was accepted since the relay was last open.
    enable_since_open: bool,
    /// First cycle of the current Stopping state.
    stopping_since: Option<u64>,
    /// The dead-man was seen released in a status since it was last held, and a press (held
    /// after such a release) since the last enable and the last fault.
    deadman_release_seen: bool,
    pressed: bool,
    /// The state of the previous status.
    last_state: Option<SafetyState>,
}

fn check(out: &SupervisorOutputs, h: &mut History, t: u64) -> Result<(), TestCaseError> {
    let s = &out.status;
    // (c) Nothing non-finite or out of range.
    prop_assert!(s.fault_value.is_finite(), "fault value {}", s.fault_value);
    if let Some(tr) = &out.transition {
        prop_assert!(tr.fault_value.is_finite());
    }
    prop_assert!(out.outputs.relay_close <= 1 && out.outputs.watchdog_level <= 1);
    prop_assert_eq!(out.outputs.relay_close, s.relay_closed);
    prop_assert!(s.safety_state().is_some(), "state {}", s.state);
    let state = s.safety_state();
    if state == Some(SafetyState::Fault) && h.last_state != Some(SafetyState::Fault) {
        h.pressed = false;
    }
    h.last_state = state;
    if s.inputs & input_bits::DEADMAN_HELD != 0 {
        h.pressed |= h.deadman_release_seen;
        h.deadman_release_seen = false;
    } else {
        h.deadman_release_seen = true;
        h.pressed = false;
    }
    if state == Some(SafetyState::Fault) {
        h.fault_since_reset = true;
        h.reset_since_fault = false;
        h.enable_since_reset = false;
        prop_assert_eq!(out.outputs.relay_close, 0);
        prop_assert_ne!(s.fault, 0);
    }
    if state == Some(SafetyState::Stopping) {
        h.stopping_since.get_or_insert(t);
    } else {
        h.stopping_since = None;
    }
    let fault_stop = s.alarms & alarm_bits::FAULT_STOP != 0;
    if fault_stop {
        prop_assert_eq!(
            out.outputs.relay_close,
            1,
            "a fault stop with the relay open"
        );
        prop_assert_ne!(s.fault, 0);
        prop_assert!(
            matches!(
                state,
                Some(SafetyState::Stopping | SafetyState::Holding | SafetyState::Lowering)
            ),
            "a fault stop in {:?}",
            state
        );
    }
    if out.outputs.relay_close == 1 && fault_stop {
        // (a) Only checks of category 1 fail (the cause, or its consequences).
        let category_1 = CATEGORY_1_CHECKS
            .iter()
            .fold(0, |bits, code| bits | code.check_bit());
        prop_assert_eq!(
            s.failing_checks & !category_1,
            0,
            "relay closed with a category 0 check failing: {:?}",
            s
        );
    } else if out.outputs.relay_close == 1 {
        // (a) Every check passed in this cycle.
        prop_assert_eq!(
            s.failing_checks,
            0,
            "relay closed with failing checks: {:?}",
            s
        );
        prop_assert_eq!(s.fault, 0);
        let deadman = s.inputs & input_bits::DEADMAN_HELD != 0;
        match state {
            Some(SafetyState::Enabled) => prop_assert!(deadman, "enabled without the dead-man"),
            Some(SafetyState::Stopping) => {
                let since = h.stopping_since.unwrap_or(t);
                prop_assert!(
                    t - since <= config().max_stop_ms * 1_000_000,
                    "stopping for {} ns",
                    t - since
                );
            }
            // A pause holds and a session's end lowers with power on; the standstill monitor
            // and the lowering deadline bound them (unit tests).
            Some(SafetyState::Holding | SafetyState::Lowering) => {}
            other => prop_assert!(false, "relay closed in {:?}", other),
        }
        // (b) Only an enable closes the relay, and after a fault only reset + enable.
        prop_assert!(h.enable_since_open, "relay closed without an enable");
        prop_assert!(
            !h.fault_since_reset || (h.reset_since_fault && h.enable_since_reset),
            "relay closed after a fault without reset and enable"
        );
    } else {
        h.enable_since_open = false;
    }
    Ok(())
}

/// Runs one random sequence; every cycle's output is checked.
fn run(events: &[(Event, usize)]) -> Result<(), TestCaseError> {
    let robot = robot();
    // A short settle time, so that random sequences of a few hundred cycles reach Enabled.
    let mut rig = Rig::with_config(&SupervisorConfig {
        settle_ms: 50,
        ..config()
    });
    rig.dynamic_current = true;
    let centre = rig.q;
    let mut h = History::default();
    let mut speed = [0.0f64; MAX_JOINTS];
    let mut target = [0.0f64; MAX_JOINTS];
    let mut external = 0.0;
    let mut old: Option<Samples> = None;
    // The services come up and reference first (about 20 cycles), the arm settles, and the
    // dead-man is pressed, so that the sequence starts where enabling is possible.
    let warm_up = [(Event::DeadmanRelease, 80), (Event::DeadmanPress, 1)];
    for &(ev, repeat) in warm_up.iter().chain(events) {
        for _ in 0..repeat {
            rig.produce_raw = !matches!(ev, Event::Silent(Stream::Raw));
            rig.produce_est = !matches!(ev, Event::Silent(Stream::Estimate));
            rig.produce_cmd = !matches!(ev, Event::Silent(Stream::Command));
            rig.absent = [
                matches!(ev, Event::Absent(Stream::Raw)),
                matches!(ev, Event::Absent(Stream::Estimate)),
                matches!(ev, Event::Absent(Stream::Command)),
            ];
            match ev {
                Event::EstopPress => rig.buttons |= input_bits::ESTOP_PRESSED,
                Event::EstopRelease => rig.buttons &= !input_bits::ESTOP_PRESSED,
                Event::DeadmanPress => rig.buttons |= input_bits::DEADMAN_HELD,
                Event::DeadmanRelease => rig.buttons &= !input_bits::DEADMAN_HELD,
                Event::Speed(f) => {
                    for (j, t) in target.iter_mut().enumerate().take(rig.n) {
                        *t = f * joint_speed(j);
                    }
                }
                Event::RelayWelded => rig.relay_feedback_forced = Some(true),
                Event::RelayDead => rig.relay_feedback_forced = Some(false),
                Event::RelayHealthy => rig.relay_feedback_forced = None,
                Event::PotOffset => rig.pot_offset[1] = 0.2,
                Event::EncoderJump => rig.count_offset[2] += 50_000,
                Event::EncoderStuck => {
                    rig.encoder_frozen[3] = match rig.encoder_frozen[3] {
                        Some(_) => None,
                        None => Some(rig.samples.raw.encoder_counts[3]),
                    }
                }
                Event::FtStuck => {
                    rig.ft_frozen = match rig.ft_frozen {
                        Some(_) => None,
                        None => Some(rig.samples.raw.ft),
                    }
                }
                Event::CuffForce(f) => rig.ft[1][1] = f,
                Event::ExternalTorque(tau) => external = tau,
                Event::CurrentOffset => rig.current_offset[0] = 6.0,
                Event::RecorderFresh => rig.recorder = Some(RecorderStatus::default()),
                Event::RecorderGone => rig.recorder = None,
                _ => {}
            }
            if let (Event::RecorderFresh, Some(r)) = (ev, rig.recorder.as_mut()) {
                r.header.t_ns = rig.t;
                r.flags = ipc_types::recorder_flag_bits::RECORDING;
            }
            // Joint motion: acceleration-limited towards the target speed, turning back before
            // the end of the range.
            for j in 0..rig.n {
                let l = robot.joints[j].limits;
                let half = 0.35 * (l.rom_max - l.rom_min);
                if (rig.q[j] - centre[j]).abs() > half && speed[j] * (rig.q[j] - centre[j]) > 0.0 {
                    target[j] = -target[j];
                }
                let step = 20.0 * DT;
                speed[j] += (target[j] - speed[j]).clamp(-step, step);
                rig.q[j] += speed[j] * DT;
            }
            // The motor balances the external torque on joint 0 (the joint holds its path).
            rig.command_current[0] = -external / robot.joints[0].actuator.torque_per_amp();
            for (kind, is_ev) in [
                (operator_kind::ENABLE, matches!(ev, Event::Enable)),
                (operator_kind::DISABLE, matches!(ev, Event::Disable)),
                (operator_kind::RESET, matches!(ev, Event::Reset)),
            ] {
                if !is_ev {
                    continue;
                }
                let deadman = rig.sup.monitor.inputs() & input_bits::DEADMAN_HELD != 0;
                let r = rig.request(kind);
                prop_assert!(r.reason == 0 || r.accepted == 0);
                if r.accepted == 1 && kind == operator_kind::ENABLE {
                    prop_assert!(deadman, "enable accepted without the dead-man");
                    prop_assert!(h.pressed, "enable accepted without a fresh press");
                    h.pressed = false;
                    h.enable_since_open = true;
                    h.enable_since_reset = h.reset_since_fault;
                }
                if r.accepted == 1 && kind == operator_kind::RESET {
                    h.reset_since_fault = true;
                    h.enable_since_reset = false;
                }
            }
            let previous = old.take();
            let out = rig.cycle_with(|s| match ev {
                Event::Nan(st) => corrupt(s, st, f64::NAN),
                Event::Infinite(st) => corrupt(s, st, f64::NEG_INFINITY),
                Event::Huge(st) => corrupt(s, st, 1e12),
                Event::Replayed(st) => {
                    if let Some(p) = &previous {
                        match st {
                            Stream::Raw => s.raw = p.raw,
                            Stream::Estimate => s.est = p.est,
                            Stream::Command => s.cmd = p.cmd,
                        }
                    }
                }
                Event::Reordered(st) => {
                    let h = header(s, st);
                    h.seq = h.seq.saturating_sub(2);
                }
                Event::Future(st) => header(s, st).t_ns += 10 * PERIOD,
                Event::TimeBack(st) => header(s, st).t_ns -= 50 * PERIOD,
                Event::PotRail => set_pot_code(&mut s.raw, 2, 0),
                Event::AmpFault => s.raw.amp_fault = 0b1,
                Event::DeadlineMiss => s.raw.io_flags = io_flag_bits::COMMAND_MISSED,
                _ => {}
            });
            // An old sample to replay later, taken every 50 cycles.
            if rig.t.is_multiple_of(50 * PERIOD) || previous.is_none() {
                old = Some(Samples {
                    raw: rig.samples.raw,
                    est: rig.samples.est,
                    cmd: rig.samples.cmd,
                });
            } else {
                old = previous;
            }
            check(&out, &mut h, rig.t)?;
            // Faults that stay until repaired: repaired once latched, so that sequences go on.
            if out.status.state == SafetyState::Fault.as_u32() {
                rig.pot_offset = [0.0; MAX_JOINTS];
                rig.current_offset = [0.0; MAX_JOINTS];
                rig.count_offset = [0; MAX_JOINTS];
                rig.q0 = rig.q;
                rig.encoder_frozen = [None; MAX_JOINTS];
                rig.ft_frozen = None;
            }
        }
    }
    Ok(())
}

/// 256 sequences of about 200 cycles each: under a second in release (what CI runs); a debug
/// build (ten times slower with the dynamics in every cycle) runs a quarter of them.
const CASES: u32 = if cfg!(debug_assertions) { 64 } else { 256 };

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, ..ProptestConfig::default() })]

    #[test]
    fn relay_and_output_invariants_hold_for_random_sequences(
        events in prop::collection::vec((event(), 1usize..20), 1..40)
    ) {
        run(&events)?;
    }
}

/// The invariants also hold for a sequence that spends most of its time enabled and moving
/// (the random ones fault often): a regression case for Stopping's exception.
#[test]
fn invariants_hold_for_a_long_therapy_with_pauses_and_a_soft_stop() {
    let mut events = vec![
        (Event::Normal, 40),
        (Event::Enable, 1),
        (Event::Speed(0.3), 300),
    ];
    for _ in 0..3 {
        events.extend([
            (Event::DeadmanRelease, 200),
            (Event::DeadmanPress, 5),
            (Event::Enable, 1),
            (Event::Speed(0.3), 300),
            (Event::CuffForce(100.0), 100),
            (Event::CuffForce(0.0), 300),
            (Event::Speed(1.1), 200),
            (Event::Speed(0.0), 200),
            (Event::Reset, 1),
            (Event::Normal, 10),
        ]);
    }
    if let Err(e) = run(&events) {
        panic!("{e}");
    }
}
