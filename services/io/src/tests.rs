//! Unit tests of io's conversion and output gating.

use super::*;
use ipc_types::{SafetyState, input_bits};
use proptest::prelude::*;

const PERIOD: u64 = 1_000_000;
const T0: u64 = 5_000_000_000;

fn robot() -> Robot {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/armin3.toml");
    Robot::load(&path).unwrap()
}

fn core(robot: &Robot) -> IoCore {
    IoCore::new(robot, &IoConfig::default(), PERIOD, 77)
}

fn hw(robot: &Robot, seq: u64, t_ns: u64) -> HwSensors {
    let mut hw = HwSensors::zeroed();
    hw.header = Header {
        seq,
        source_seq: 0,
        t_ns,
        instance: 5,
        woke_ns: 0,
        sent_ns: 0,
    };
    hw.n_joints = robot.dof() as u32;
    hw.n_ft = robot.ft_sensors.len() as u32;
    for (j, joint) in robot.joints.iter().enumerate() {
        hw.pot_adc[j] = joint.position_to_pot_code(joint.limits.rom_min).round() as u32;
    }
    hw
}

fn status(state: SafetyState, t_ns: u64) -> SafetyStatus {
    let mut s = SafetyStatus::zeroed();
    s.header.t_ns = t_ns;
    s.state = state.as_u32();
    s.relay_closed = u32::from(matches!(
        state,
        SafetyState::Enabled | SafetyState::Stopping | SafetyState::Holding | SafetyState::Lowering
    ));
    s
}

fn command(robot: &Robot, t_ns: u64, current: f64) -> Command {
    let mut c = Command::zeroed();
    c.header = Header {
        seq: 9,
        source_seq: 0,
        t_ns,
        instance: 3,
        woke_ns: 0,
        sent_ns: 0,
    };
    c.n_joints = robot.dof() as u32;
    for j in 0..robot.dof() {
        c.current_a[j] = current;
    }
    c
}

fn assert_zero(out: &AmpOutputs) {
    assert_eq!(out.enable, 0);
    assert!(
        out.current_a.iter().all(|&i| i == 0.0),
        "{:?}",
        out.current_a
    );
}

#[test]
fn conversion_round_trips_counts_codes_and_currents() {
    let robot = robot();
    let mut io = core(&robot);
    let mut h = hw(&robot, 1, T0);
    let mut q_rel = [0.0; MAX_JOINTS];
    let mut q_abs = [0.0; MAX_JOINTS];
    let mut amps = [0.0; MAX_JOINTS];
    for (j, joint) in robot.joints.iter().enumerate() {
        q_rel[j] = 0.1 * (j as f64 + 1.0) * if j % 2 == 0 { 1.0 } else { -1.0 };
        q_abs[j] = 0.5 * (joint.limits.rom_min + joint.limits.rom_max) + 0.01 * j as f64;
        amps[j] = 1.5 - j as f64;
        h.encoder_counts[j] = (q_rel[j] / joint.rad_per_count()).round() as i64;
        h.pot_adc[j] = joint.position_to_pot_code(q_abs[j]).round() as u32;
        h.current_adc[j] = (amps[j] / joint.current_monitor.amps_per_code).round() as i32;
    }
    h.inputs = input_bits::DEADMAN_HELD | input_bits::RELAY_FEEDBACK_CLOSED;
    h.amp_fault = 0b10;
    for s in 0..robot.ft_sensors.len() {
        h.ft_counts[s] = [100, -200, 300, -4, 5, -6];
    }
    let raw = io.convert(&h).unwrap();
    assert_eq!(raw.n_joints as usize, robot.dof());
    assert_eq!(raw.n_ft as usize, robot.ft_sensors.len());
    assert_eq!(raw.inputs, h.inputs);
    assert_eq!(raw.amp_fault, 0b10);
    for (j, joint) in robot.joints.iter().enumerate() {
        assert_eq!(raw.encoder_counts[j], h.encoder_counts[j]);
        assert!((raw.q_encoder_rel[j] - q_rel[j]).abs() <= 0.5 * joint.rad_per_count() + 1e-12);
        let code_width = joint.pot_code_to_position(1.0) - joint.pot_code_to_position(0.0);
        assert!((raw.q_pot[j] - q_abs[j]).abs() <= 0.5 * code_width.abs() + 1e-12);
        assert_eq!(raw.pot_adc[j], h.pot_adc[j]);
        let a = joint.current_monitor.amps_per_code;
        assert!((raw.current_measured_a[j] - amps[j]).abs() <= 0.5 * a + 1e-12);
    }
    for (s, sensor) in robot.ft_sensors.iter().enumerate() {
        assert_eq!(raw.ft[s][0], 100.0 * sensor.n_per_count);
        assert_eq!(raw.ft[s][1], -200.0 * sensor.n_per_count);
        assert_eq!(raw.ft[s][5], -6.0 * sensor.nm_per_count);
    }
    for j in robot.dof()..MAX_JOINTS {
        assert_eq!(raw.q_encoder_rel[j], 0.0);
        assert_eq!(raw.q_pot[j], 0.0);
    }
}

#[test]
fn raw_header_has_own_seq_source_seq_time_and_instance() {
    let robot = robot();
    let mut io = core(&robot);
    let a = io.convert(&hw(&robot, 40, T0)).unwrap();
    let b = io.convert(&hw(&robot, 41, T0 + PERIOD)).unwrap();
    assert_eq!(
        a.header,
        Header {
            seq: 0,
            source_seq: 40,
            t_ns: T0,
            instance: 77,
            woke_ns: 0,
            sent_ns: 0
        }
    );
    assert_eq!(
        b.header,
        Header {
            seq: 1,
            source_seq: 41,
            t_ns: T0 + PERIOD,
            instance: 77,
            woke_ns: 0,
            sent_ns: 0
        }
    );
}

#[test]
fn invalid_hardware_samples_are_dropped_counted_and_flagged() {
    let robot = robot();
    let mut io = core(&robot);
    assert!(io.convert(&hw(&robot, 1, T0)).is_some());
    // Sequence not advancing, time not advancing, time going back.
    assert!(io.convert(&hw(&robot, 1, T0 + PERIOD)).is_none());
    assert!(io.convert(&hw(&robot, 2, T0)).is_none());
    assert!(io.convert(&hw(&robot, 3, T0 - PERIOD)).is_none());
    // Wrong joint and sensor counts.
    let mut h = hw(&robot, 4, T0 + 4 * PERIOD);
    h.n_joints += 1;
    assert!(io.convert(&h).is_none());
    let mut h = hw(&robot, 4, T0 + 4 * PERIOD);
    h.n_ft = 7;
    assert!(io.convert(&h).is_none());
    assert_eq!(io.hw_samples_dropped(), 5);
    let raw = io.convert(&hw(&robot, 4, T0 + 4 * PERIOD)).unwrap();
    assert_ne!(raw.io_flags & io_flag_bits::HW_SAMPLE_INVALID, 0);
    // The flag is reported once, for the cycle in which it happened.
    let raw = io.convert(&hw(&robot, 5, T0 + 5 * PERIOD)).unwrap();
    assert_eq!(raw.io_flags & io_flag_bits::HW_SAMPLE_INVALID, 0);
    // A restarted plant (new instance) starts a new sequence.
    let mut h = hw(&robot, 0, T0 + 6 * PERIOD);
    h.header.instance = 6;
    let raw = io.convert(&h).unwrap();
    // ... and says so once, so that the encoders are referenced again downstream.
    assert_ne!(raw.io_flags & io_flag_bits::HW_RESTARTED, 0);
    let mut h = hw(&robot, 1, T0 + 7 * PERIOD);
    h.header.instance = 6;
    let raw = io.convert(&h).unwrap();
    assert_eq!(raw.io_flags & io_flag_bits::HW_RESTARTED, 0);
}

#[test]
fn all_conditions_met_writes_the_command() {
    let robot = robot();
    let mut io = core(&robot);
    let mut c = command(&robot, T0, 0.0);
    for (j, joint) in robot.joints.iter().enumerate() {
        c.current_a[j] = if j % 2 == 0 { 1.0 } else { -1.0 } * joint.actuator.current_limit_a;
    }
    let out = io.output(
        T0,
        Some(&c),
        Some(&status(SafetyState::Enabled, T0 - PERIOD)),
    );
    assert_eq!(out.enable, joint_mask(robot.dof()));
    assert_eq!(out.current_a, c.current_a);
    assert_eq!(out.n_joints as usize, robot.dof());
    assert_eq!(
        out.header,
        Header {
            seq: 0,
            source_seq: 9,
            t_ns: T0,
            instance: 77,
            woke_ns: 0,
            sent_ns: 0
        }
    );
    let raw = io.convert(&hw(&robot, 1, T0 + PERIOD)).unwrap();
    assert_eq!(raw.io_flags, 0);
    assert_eq!(raw.amp_enabled_out, joint_mask(robot.dof()));
    assert_eq!(raw.current_out_a, c.current_a);
}

#[test]
fn stopping_holding_lowering_allow_motion_fault_ready_off_block_it() {
    // A held or lowering arm needs its current: gating it off would drop the arm.
    let robot = robot();
    let c = command(&robot, T0, 0.5);
    for (state, allowed) in [
        (SafetyState::Enabled, true),
        (SafetyState::Stopping, true),
        (SafetyState::Holding, true),
        (SafetyState::Lowering, true),
        (SafetyState::Fault, false),
        (SafetyState::Ready, false),
        (SafetyState::Off, false),
    ] {
        let mut io = core(&robot);
        let out = io.output(T0, Some(&c), Some(&status(state, T0 - PERIOD)));
        assert_eq!(out.enable != 0, allowed, "{state}");
        let raw = io.convert(&hw(&robot, 1, T0 + PERIOD)).unwrap();
        assert_eq!(
            raw.io_flags & io_flag_bits::GATED_BY_STATUS == 0,
            allowed,
            "{state}"
        );
        if !allowed {
            assert_zero(&out);
        }
    }
}

#[test]
fn enabled_without_relay_closed_or_unknown_state_blocks() {
    let robot = robot();
    let c = command(&robot, T0, 0.5);
    let mut io = core(&robot);
    let mut s = status(SafetyState::Enabled, T0 - PERIOD);
    s.relay_closed = 0;
    assert_zero(&io.output(T0, Some(&c), Some(&s)));
    let mut s = status(SafetyState::Enabled, T0 - PERIOD);
    s.state = 99;
    assert_zero(&io.output(T0, Some(&c), Some(&s)));
    assert_zero(&io.output(T0, Some(&c), None));
}

#[test]
fn status_age_limit_in_both_directions() {
    let robot = robot();
    let c = command(&robot, T0, 0.5);
    let max_age = IoConfig::default().status_max_age_cycles * PERIOD;
    let mut io = core(&robot);
    // Exactly at the limit: still fresh.
    let out = io.output(
        T0,
        Some(&c),
        Some(&status(SafetyState::Enabled, T0 - max_age)),
    );
    assert_ne!(out.enable, 0);
    // One nanosecond older: gated.
    let out = io.output(
        T0,
        Some(&c),
        Some(&status(SafetyState::Enabled, T0 - max_age - 1)),
    );
    assert_zero(&out);
    // From the future relative to the cycle: fine, up to the same distance.
    let ahead = |dt: u64| Some(status(SafetyState::Enabled, T0 + dt));
    assert_ne!(io.output(T0, Some(&c), ahead(PERIOD).as_ref()).enable, 0);
    assert_ne!(io.output(T0, Some(&c), ahead(max_age).as_ref()).enable, 0);
    // Further ahead it is from another time base (a plant clock that restarted at 0).
    assert_zero(&io.output(T0, Some(&c), ahead(max_age + 1).as_ref()));
    // Near the end of the time base: no overflow.
    let mut c2 = c;
    c2.header.t_ns = u64::MAX;
    let out = io.output(
        u64::MAX,
        Some(&c2),
        Some(&status(SafetyState::Enabled, u64::MAX - 1)),
    );
    assert_ne!(out.enable, 0);
}

#[test]
fn missing_or_previous_cycle_command_is_a_miss() {
    let robot = robot();
    let s = status(SafetyState::Enabled, T0 - PERIOD);
    let mut io = core(&robot);
    let out = io.output(T0, None, Some(&s));
    assert_zero(&out);
    assert_eq!(out.header.source_seq, 0);
    let old = command(&robot, T0 - PERIOD, 0.5);
    let out = io.output(T0, Some(&old), Some(&s));
    assert_zero(&out);
    assert_eq!(io.commands_missed(), 2);
    assert_eq!(io.commands_rejected(), 0);
    let raw = io.convert(&hw(&robot, 1, T0 + PERIOD)).unwrap();
    assert_eq!(raw.io_flags, io_flag_bits::COMMAND_MISSED);
    assert_eq!(raw.commands_missed, 2);
    assert_eq!(raw.amp_enabled_out, 0);
}

#[test]
fn future_nonfinite_overlimit_and_wrong_joint_count_commands_are_rejected() {
    let robot = robot();
    let s = status(SafetyState::Enabled, T0 - PERIOD);
    let limit0 = robot.joints[0].actuator.current_limit_a;
    let mut bad = Vec::new();
    bad.push(command(&robot, T0 + PERIOD, 0.5));
    for v in [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        limit0 * (1.0 + 1e-9),
        -limit0 - 0.01,
    ] {
        let mut c = command(&robot, T0, 0.5);
        c.current_a[0] = v;
        bad.push(c);
    }
    // The smallest limit of any joint is exceeded on that joint only.
    let (jmin, jlim) = robot
        .joints
        .iter()
        .enumerate()
        .map(|(j, x)| (j, x.actuator.current_limit_a))
        .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
    let mut c = command(&robot, T0, 0.0);
    c.current_a[jmin] = jlim + 0.001;
    bad.push(c);
    let mut c = command(&robot, T0, 0.5);
    c.n_joints = robot.dof() as u32 - 1;
    bad.push(c);
    let mut c = command(&robot, T0, 0.5);
    c.n_joints = robot.dof() as u32 + 1;
    bad.push(c);
    let mut io = core(&robot);
    for (k, c) in bad.iter().enumerate() {
        let out = io.output(T0, Some(c), Some(&s));
        assert_zero(&out);
        assert_eq!(io.commands_rejected(), k as u64 + 1, "command {k}");
        let raw = io
            .convert(&hw(&robot, k as u64 + 1, T0 + (k as u64 + 1) * PERIOD))
            .unwrap();
        assert_eq!(raw.io_flags, io_flag_bits::COMMAND_REJECTED, "command {k}");
        assert_eq!(raw.commands_rejected, k as u64 + 1);
    }
    assert_eq!(io.commands_missed(), 0);
}

#[test]
fn command_at_the_limit_and_garbage_beyond_dof_are_accepted() {
    let robot = robot();
    let s = status(SafetyState::Stopping, T0 - PERIOD);
    let mut c = command(&robot, T0, 0.0);
    for (j, joint) in robot.joints.iter().enumerate() {
        c.current_a[j] = -joint.actuator.current_limit_a;
    }
    for j in robot.dof()..MAX_JOINTS {
        c.current_a[j] = f64::NAN;
    }
    let mut io = core(&robot);
    let out = io.output(T0, Some(&c), Some(&s));
    assert_eq!(out.enable, joint_mask(robot.dof()));
    for j in robot.dof()..MAX_JOINTS {
        assert_eq!(out.current_a[j], 0.0);
    }
}

#[test]
fn output_returns_to_zero_when_gating_fails_after_motion() {
    let robot = robot();
    let mut io = core(&robot);
    let c = command(&robot, T0, 1.0);
    let out = io.output(
        T0,
        Some(&c),
        Some(&status(SafetyState::Enabled, T0 - PERIOD)),
    );
    assert_ne!(out.enable, 0);
    // The next cycle reuses the same command and status: the command is one cycle old.
    let out = io.output(
        T0 + PERIOD,
        Some(&c),
        Some(&status(SafetyState::Enabled, T0 - PERIOD)),
    );
    assert_zero(&out);
    let raw = io.convert(&hw(&robot, 1, T0 + 2 * PERIOD)).unwrap();
    assert_eq!(raw.amp_enabled_out, 0);
    assert!(raw.current_out_a.iter().all(|&i| i == 0.0));
}

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -12.0..12.0f64,
        1 => prop::num::f64::ANY,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-3.0f64),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Whatever the command and status, no output has a non-finite current, a current over the
    /// joint's limit, or a nonzero current with the enable bit off.
    #[test]
    fn no_output_is_ever_unsafe(
        cycles in prop::collection::vec(
            (
                prop::array::uniform8(any_f64()),
                0u32..10,
                0u64..4,
                0u32..6,
                0u32..3,
                0u64..6,
                any::<bool>(),
                any::<bool>(),
            ),
            1..40,
        )
    ) {
        let robot = robot();
        let mut io = core(&robot);
        let mut t = T0;
        for (k, (currents, n_joints, cmd_age, state, relay, status_age, have_cmd, have_status))
            in cycles.into_iter().enumerate()
        {
            t += PERIOD;
            let mut c = Command::zeroed();
            c.header = Header { seq: k as u64, source_seq: 0, t_ns: t - cmd_age * PERIOD / 2, instance: 1, woke_ns: 0, sent_ns: 0 };
            c.n_joints = if n_joints >= 8 { robot.dof() as u32 } else { n_joints };
            c.current_a = currents;
            let mut s = SafetyStatus::zeroed();
            s.header.t_ns = t - status_age * PERIOD;
            s.state = state;
            s.relay_closed = relay;
            let out = io.output(t, have_cmd.then_some(&c), have_status.then_some(&s));
            for (j, &i) in out.current_a.iter().enumerate() {
                prop_assert!(i.is_finite());
                if j < robot.dof() {
                    prop_assert!(i.abs() <= robot.joints[j].actuator.current_limit_a);
                    if out.enable & (1 << j) == 0 {
                        prop_assert_eq!(i, 0.0);
                    }
                } else {
                    prop_assert_eq!(i, 0.0);
                }
            }
            prop_assert_eq!(out.enable & !joint_mask(robot.dof()), 0);
            if out.enable != 0 {
                prop_assert!(have_cmd && have_status && c.header.t_ns == t);
                prop_assert!(s.allows_motion());
            }
        }
    }
}

/// io's loop (`cycle::run`) over in-memory ports on simulated time: the output deadline, the
/// status of the previous cycle, and what is written when the command is late.
mod io_loop {
    use super::*;
    use crate::cycle::{IoPorts, output_deadline, run};
    use crate::hardware::{HardwareBackend, SimBackend};
    use ::cycle::memory::{RecordingTx, ScriptedRx, SimClock, StopAt};
    use std::rc::Rc;

    const US: u64 = 1_000;

    struct Rig {
        robot: Robot,
        clock: Rc<SimClock>,
        hw: ScriptedRx<HwSensors>,
        amp: RecordingTx<AmpOutputs>,
        raw: RecordingTx<RawSensors>,
        command: ScriptedRx<Command>,
        status: ScriptedRx<SafetyStatus>,
    }

    impl Rig {
        fn new() -> Rig {
            let clock = SimClock::starting_at(T0 - PERIOD);
            Rig {
                robot: robot(),
                hw: ScriptedRx::new(&clock),
                amp: RecordingTx::new(&clock),
                raw: RecordingTx::new(&clock),
                command: ScriptedRx::new(&clock),
                status: ScriptedRx::new(&clock),
                clock,
            }
        }

        /// The plant's sample of cycle `n` (at T0 + n periods), arriving on time.
        fn sample(&self, n: u64) {
            let t = T0 + n * PERIOD;
            self.hw.arrive_at(t, hw(&self.robot, n + 1, t));
        }

        /// Runs io until `until_ns` and returns the amplifier writes.
        fn run(&self, until_ns: u64) -> (IoCore, Vec<(u64, AmpOutputs)>) {
            let mut core = core(&self.robot);
            let mut backend = SimBackend::new(&self.hw, &self.amp, PERIOD);
            let ports = IoPorts {
                raw: &self.raw,
                command: &self.command,
                status: &self.status,
            };
            let mut shell = StopAt::new(&self.clock, until_ns);
            run(
                &mut core,
                &mut backend,
                ports,
                output_deadline(PERIOD),
                &*self.clock,
                &mut shell,
            )
            .unwrap();
            (core, self.amp.sent())
        }
    }

    #[test]
    fn a_command_in_time_is_written_the_moment_it_arrives() {
        let rig = Rig::new();
        rig.status
            .arrive_at(T0 - PERIOD, status(SafetyState::Enabled, T0 - PERIOD));
        rig.sample(0);
        rig.command
            .arrive_at(T0 + 300 * US, command(&rig.robot, T0, 0.4));
        let (core, writes) = rig.run(T0 + PERIOD / 2);
        assert_eq!(rig.raw.sent().len(), 1);
        assert_eq!(
            rig.raw.sent()[0].0,
            T0,
            "raw is published when the sample is read"
        );
        assert_eq!(writes.len(), 1);
        let (at, out) = writes[0];
        assert_eq!(
            at,
            T0 + 300 * US,
            "written when the command came, not at the deadline"
        );
        assert_eq!(out.header.t_ns, T0);
        assert_eq!(out.enable, joint_mask(rig.robot.dof()));
        assert_eq!(out.current_a[0], 0.4);
        assert_eq!(core.commands_missed(), 0);
        // The timing stamps: raw says io had the sample at T0, the output that io had the
        // command 300 us later; each is sent when stamped (no time passes in a step here).
        let raw = rig.raw.sent()[0].1;
        assert_eq!((raw.header.woke_ns, raw.header.sent_ns), (T0, T0));
        assert_eq!(
            (out.header.woke_ns, out.header.sent_ns),
            (T0 + 300 * US, T0 + 300 * US)
        );
    }

    #[test]
    fn a_late_command_misses_its_cycle_at_the_output_deadline_and_never_counts_later() {
        let rig = Rig::new();
        rig.status
            .arrive_at(T0 - PERIOD, status(SafetyState::Enabled, T0 - PERIOD));
        rig.status
            .arrive_at(T0 + 100 * US, status(SafetyState::Enabled, T0));
        rig.sample(0);
        rig.sample(1);
        // Cycle 0's command comes after 0.9 period; cycle 1's never comes.
        rig.command
            .arrive_at(T0 + 950 * US, command(&rig.robot, T0, 0.4));
        let (core, writes) = rig.run(T0 + PERIOD + PERIOD / 2);
        assert_eq!(writes.len(), 2, "{writes:?}");
        assert_eq!(
            writes[0].0,
            T0 + 900 * US,
            "zero written at the output deadline"
        );
        assert_zero(&writes[0].1);
        assert_eq!(writes[1].0, T0 + PERIOD + 900 * US);
        assert_zero(&writes[1].1);
        assert_eq!(core.commands_missed(), 2);
    }

    #[test]
    fn a_status_of_the_current_cycle_gates_only_from_the_next_one() {
        let rig = Rig::new();
        // No status older than cycle 0; the one stamped with cycle 0 arrives before its
        // command. Gating with it in cycle 0 would depend on scheduling (lockstep would not
        // be deterministic): cycle 0 stays gated, cycle 1 moves.
        rig.status
            .arrive_at(T0 + 100 * US, status(SafetyState::Enabled, T0));
        rig.sample(0);
        rig.sample(1);
        rig.command
            .arrive_at(T0 + 200 * US, command(&rig.robot, T0, 0.4));
        rig.command.arrive_at(
            T0 + PERIOD + 200 * US,
            command(&rig.robot, T0 + PERIOD, 0.4),
        );
        let (_, writes) = rig.run(T0 + PERIOD + PERIOD / 2);
        assert_eq!(writes.len(), 2, "{writes:?}");
        assert_zero(&writes[0].1);
        assert_eq!(writes[1].1.enable, joint_mask(rig.robot.dof()));
    }

    #[test]
    fn without_hardware_samples_io_writes_nothing_and_keeps_ticking() {
        let rig = Rig::new();
        let mut core = core(&rig.robot);
        let mut backend = SimBackend::new(&rig.hw, &rig.amp, PERIOD);
        let ports = IoPorts {
            raw: &rig.raw,
            command: &rig.command,
            status: &rig.status,
        };
        let mut shell = StopAt::new(&rig.clock, T0 + 1_000 * PERIOD);
        run(
            &mut core,
            &mut backend,
            ports,
            output_deadline(PERIOD),
            &*rig.clock,
            &mut shell,
        )
        .unwrap();
        assert!(rig.amp.sent().is_empty());
        assert!(
            shell.ticks >= 10,
            "one tick per idle wait of 100 ms: {}",
            shell.ticks
        );
        backend.disable().unwrap();
        let off = rig.amp.sent();
        assert_eq!(off.len(), 1);
        assert_zero(&off[0].1);
    }
}

// --- holding brakes ------------------------------------------------------------------------------

fn braked_robot() -> Robot {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/armin3_brakes.toml");
    Robot::load(&path).unwrap()
}

#[test]
fn a_brake_is_released_exactly_while_its_joint_is_driven() {
    let robot = braked_robot();
    let mut io = core(&robot);
    // Elevation (0) and elbow (3) have brakes; the other joints have no release line.
    let cycle = |io: &mut IoCore, n: u64, state, command_ok: bool| {
        let t = T0 + n * PERIOD;
        let c = command(&robot, if command_ok { t } else { t - PERIOD }, 0.5);
        io.output(t, Some(&c), Some(&status(state, t)))
    };
    let out = cycle(&mut io, 0, SafetyState::Enabled, true);
    assert_eq!(out.enable, 0b1111);
    assert_eq!(out.brake_release, 0b1001);
    for state in [
        SafetyState::Stopping,
        SafetyState::Holding,
        SafetyState::Lowering,
    ] {
        assert_eq!(cycle(&mut io, 1, state, true).brake_release, 0b1001);
    }
    // Engaged in the very output that disables the amplifiers: a stale or missing command, a
    // status that does not allow motion, no status at all.
    let out = cycle(&mut io, 2, SafetyState::Enabled, false);
    assert_eq!((out.enable, out.brake_release), (0, 0));
    for state in [SafetyState::Fault, SafetyState::Ready, SafetyState::Off] {
        let out = cycle(&mut io, 3, state, true);
        assert_eq!((out.enable, out.brake_release), (0, 0), "{state:?}");
    }
    let t = T0 + 4 * PERIOD;
    let out = io.output(t, Some(&command(&robot, t, 0.5)), None);
    assert_eq!((out.enable, out.brake_release), (0, 0));
    let old = status(SafetyState::Enabled, T0);
    let t = T0 + 100 * PERIOD;
    let out = io.output(t, Some(&command(&robot, t, 0.5)), Some(&old));
    assert_eq!((out.enable, out.brake_release), (0, 0), "stale status");
    // A command over a limit: rejected, nothing driven, nothing released.
    let t = T0 + 101 * PERIOD;
    let out = io.output(
        t,
        Some(&command(&robot, t, 1.0e3)),
        Some(&status(SafetyState::Enabled, t)),
    );
    assert_eq!((out.enable, out.brake_release), (0, 0));
}

#[test]
fn a_robot_without_brakes_gets_no_release_line() {
    let robot = robot();
    let mut io = core(&robot);
    let out = io.output(
        T0,
        Some(&command(&robot, T0, 0.5)),
        Some(&status(SafetyState::Enabled, T0)),
    );
    assert_eq!(out.enable, 0b1111);
    assert_eq!(out.brake_release, 0);
}

proptest! {
    #[test]
    fn io_never_releases_a_brake_of_a_joint_it_does_not_power(
        steps in proptest::collection::vec((0u32..8, any::<bool>(), -20.0f64..20.0, -2i64..3), 1..40)
    ) {
        let robot = braked_robot();
        let mut io = core(&robot);
        for (n, (state, present, current, lag)) in steps.into_iter().enumerate() {
            let t = T0 + n as u64 * PERIOD;
            let c = command(&robot, t.saturating_add_signed(lag * PERIOD as i64), current);
            let s = status(SafetyState::try_from(state).unwrap_or(SafetyState::Fault), t);
            let out = io.output(t, present.then_some(&c), Some(&s));
            prop_assert_eq!(out.brake_release & !out.enable, 0);
            prop_assert_eq!(out.brake_release & !0b1001, 0);
        }
    }
}
