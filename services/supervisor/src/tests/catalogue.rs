//! Unit tests of the checks added for fault catalogue rows 16-19, 24 and 28 (and the range
//! checks of rows 9 and 20) against the synthetic sensor chain of the parent module.

// Tests loop over joints and index several per-joint lists (limits, rig state) by joint.
#![allow(clippy::needless_range_loop)]

use super::*;

const DT: f64 = PERIOD as f64 * 1e-9;
const MS_PER_CYCLE: u64 = PERIOD / 1_000_000;

fn bit(code: FaultCode) -> u64 {
    code.check_bit()
}

fn soft_alarm(out: &SupervisorOutputs) -> bool {
    out.status.alarms & alarm_bits::SOFT_LIMIT != 0
}

/// A recorder heartbeat that is recording and has written the cycle at `t_ns`.
fn recorder_at(t_ns: u64) -> RecorderStatus {
    let mut r = RecorderStatus::default();
    r.header.t_ns = t_ns;
    r.header.seq = t_ns / PERIOD;
    r.flags = ipc_types::recorder_flag_bits::RECORDING;
    r
}

// ---------------------------------------------------------------------------------------------
// Row 16: sensor stuck

#[test]
fn an_encoder_stuck_while_the_joint_moves_is_a_sensor_fault_within_60_ms() {
    let robot = robot();
    for j in 0..robot.dof() {
        // A slow guided move (a quarter of the therapy speed) is the hardest case: the
        // potentiometer needs the longest to move beyond its noise.
        let v = 0.25 * robot.joints[j].limits.therapy_speed;
        let mut rig = Rig::with_joint_at(j, robot.joints[j].limits.rom_min + 0.1);
        rig.enable();
        for _ in 0..100 {
            rig.q[j] += v * DT;
            rig.cycle();
        }
        let counts = rig.samples.raw.encoder_counts[j];
        rig.encoder_frozen[j] = Some(counts);
        let mut k = 0;
        let cycles = loop {
            rig.q[j] += v * DT;
            k += 1;
            let out = rig.cycle();
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(
                    out.status.fault,
                    FaultCode::SensorStuck.as_u32(),
                    "joint {j}"
                );
                assert_eq!(out.status.fault_joint, j as u32);
                assert_eq!(out.outputs.relay_close, 0);
                break k;
            }
            assert!(k < 200, "joint {j}: no fault");
        };
        assert!(
            cycles as u64 * MS_PER_CYCLE < 60,
            "joint {j}: {cycles} cycles"
        );
    }
}

#[test]
fn a_joint_that_stops_dead_or_rests_is_not_a_stuck_encoder() {
    let robot = robot();
    for j in 0..robot.dof() {
        // Top speed into a dead stop (an end stop): the lagging potentiometer catches up with
        // the encoder that stood still at once.
        let mut rig = Rig::with_joint_at(j, robot.joints[j].limits.rom_min + 0.1);
        rig.enable();
        for _ in 0..60 {
            rig.q[j] += joint_speed(j) * DT;
            rig.cycle();
        }
        rig.expect_no_change(500, |_| {});
        // A potentiometer that moves while the joint rests is not the encoder's fault: the
        // encoder/pot check is for that.
        rig.pot_offset[j] = 0.5 * config().enc_pot_tolerance(robot)[j];
        rig.expect_no_change(500, |_| {});
        assert_eq!(
            rig.last.unwrap().status.failing_checks & bit(FaultCode::SensorStuck),
            0
        );
    }
}

#[test]
fn an_ft_sensor_repeating_its_reading_exactly_is_stuck_in_every_state() {
    let ft_ms = config().ft_stuck_ms as usize;
    let mut rig = Rig::new();
    rig.enable();
    // A healthy sensor's noise never repeats all six channels for that long.
    rig.expect_no_change(3000, |_| {});
    rig.ft_frozen = Some(rig.samples.raw.ft);
    // The first frozen sample repeats the last healthy one: the run starts with the second.
    // With the relay closed: the cuff force is lost, the drives and encoders are not: a
    // category 1 stop.
    // (category 0 for now: `category::stop_category`).
    let k = rig.expect_fault(FaultCode::SensorStuck, 100, |_| {});
    assert_eq!(k, ft_ms + 1);
    let s = rig.last.unwrap().status;
    assert_eq!((s.fault_joint, s.fault_value), (NO_JOINT, 0.0));
    // Broken equipment latches with the relay open as well; the second cuff is told apart.
    let mut rig = Rig::new();
    rig.start();
    let mut frozen = rig.samples.raw.ft;
    rig.cycle_with(|s| s.raw.ft = frozen);
    frozen[1] = rig.samples.raw.ft[1];
    rig.expect_fault(FaultCode::SensorStuck, 100, |s| s.raw.ft[1] = frozen[1]);
    assert_eq!(rig.last.unwrap().status.fault_value, 1.0);
    // ft_stuck_ms = 0: off (a sensor that shows no noise at rest).
    let mut rig = Rig::with_config(&SupervisorConfig {
        ft_stuck_ms: 0,
        ..rig_config()
    });
    rig.enable();
    rig.ft_frozen = Some(rig.samples.raw.ft);
    rig.expect_no_change(200, |_| {});
}

// ---------------------------------------------------------------------------------------------
// Row 17: over-force at a cuff

#[test]
fn cuff_force_over_the_hard_limit_is_category_0_within_10_ms() {
    let c = config();
    for (sensor, axis, value) in [
        (0, 0, 1.05 * c.ft_hard_force_n),
        (1, 2, -1.05 * c.ft_hard_force_n),
        (0, 4, 1.1 * c.ft_hard_torque_nm),
    ] {
        let mut rig = Rig::new();
        rig.enable();
        rig.ft[sensor][axis] = value;
        let k = rig.expect_fault(FaultCode::OverForce, 10, |_| {});
        assert_eq!(k as u64, c.over_force_cycles);
        let v = rig.last.unwrap().status.fault_value;
        assert!((v - value.abs()).abs() < 1.0, "{v}");
    }
    // Forces in all three axes add up to the magnitude.
    let mut rig = Rig::new();
    rig.enable();
    let each = 0.6 * c.ft_hard_force_n;
    rig.ft[1][0] = each;
    rig.ft[1][1] = each;
    rig.ft[1][2] = each;
    rig.expect_fault(FaultCode::OverForce, 10, |_| {});
}

#[test]
fn cuff_force_over_the_soft_limit_raises_the_soft_limit_alarm_and_releases_with_hysteresis() {
    let c = config();
    let mut rig = Rig::new();
    rig.enable();
    assert!(!soft_alarm(&rig.cycle()));
    // Just below the hard limit: no fault, but the controller is told to yield at once.
    rig.ft[1][1] = 0.95 * c.ft_hard_force_n;
    let out = rig.cycle();
    assert!(soft_alarm(&out));
    assert_eq!(out.status.failing_checks, 0);
    rig.expect_no_change(100, |_| {});
    // Between the release level and the soft limit: the alarm stays.
    rig.ft[1][1] = 0.9 * c.ft_soft_force_n;
    for _ in 0..1000 {
        assert!(soft_alarm(&rig.cycle()));
    }
    // Below the release level: it clears after the hold time, not before.
    rig.ft[1][1] = 0.5 * c.ft_soft_force_n;
    let hold = c.soft_limit_hold_ms / MS_PER_CYCLE;
    for k in 0..hold {
        assert!(soft_alarm(&rig.cycle()), "cycle {k}");
    }
    assert!(!soft_alarm(&rig.cycle()));
    assert_eq!(rig.state(), SafetyState::Enabled);
    // The moment channels too.
    rig.ft[0][5] = 1.2 * c.ft_soft_torque_nm;
    assert!(soft_alarm(&rig.cycle()));
}

#[test]
fn over_force_with_the_relay_open_does_not_latch_but_refuses_enable() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.ft[0][2] = 2.0 * config().ft_hard_force_n;
    rig.expect_off_blocked(50, RejectReason::FaultPersists, |_| {});
    assert_ne!(
        rig.last.unwrap().status.failing_checks & bit(FaultCode::OverForce),
        0
    );
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
    rig.ft[0][2] = 0.0;
    rig.cycles(2);
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
}

// ---------------------------------------------------------------------------------------------
// Row 18: soft overspeed

#[test]
fn soft_overspeed_is_a_controlled_stop_then_a_hold_with_power_on() {
    let robot = robot();
    let c = config();
    for j in 0..robot.dof() {
        let mut rig = Rig::with_joint_at(j, robot.joints[j].limits.rom_min + 0.05);
        rig.enable();
        // At the robot's own top speed (allowed), then between the soft (1.05 x) and the hard
        // (1.2 x) limit.
        for _ in 0..50 {
            rig.q[j] += joint_speed(j) * DT;
            assert_eq!(rig.cycle().status.state, SafetyState::Enabled.as_u32());
        }
        let v = 0.5 * (c.soft_overspeed_factor + c.overspeed_factor) * joint_speed(j);
        let mut k = 0;
        loop {
            rig.q[j] += v * DT;
            let out = rig.cycle();
            k += 1;
            if out.status.state == SafetyState::Stopping.as_u32() {
                // The controller decelerates with power on; the status says why.
                assert_eq!(out.outputs.relay_close, 1, "joint {j}");
                assert!(soft_alarm(&out));
                assert_eq!(out.status.failing_checks, 0);
                assert_eq!(out.status.fault, 0);
                let tr = out.transition.unwrap();
                assert_eq!(
                    (tr.from, tr.to),
                    (SafetyState::Enabled, SafetyState::Stopping)
                );
                assert!(tr.text.contains("soft overspeed"), "{}", tr.text);
                break;
            }
            assert_eq!(out.status.state, SafetyState::Enabled.as_u32(), "joint {j}");
            assert!(k < 10, "joint {j}: no stop");
        }
        // Within the 5 ms budget: the potentiometer confirms, as for the hard limit.
        assert_eq!(k as u64, c.overspeed_cycles, "joint {j}");
        // The controller decelerates the joint to rest in 80 ms: then the posture is held with
        // power on (opening the relay would drop a raised arm).
        let mut speed = v;
        let mut stopping = 0;
        let out = loop {
            speed = (speed - v / 80.0).max(0.0);
            rig.q[j] += speed * DT;
            let out = rig.cycle();
            if out.status.state != SafetyState::Stopping.as_u32() {
                break out;
            }
            assert!(soft_alarm(&out));
            assert_eq!(out.outputs.relay_close, 1);
            stopping += 1;
        };
        assert!(stopping >= 60, "joint {j}: stopped after {stopping} cycles");
        assert_eq!(out.status.state, SafetyState::Holding.as_u32(), "joint {j}");
        assert_eq!(out.status.fault, 0);
        assert_eq!(out.outputs.relay_close, 1);
        // Held; only an enable resumes, once the arm has settled and with the dead-man
        // pressed anew (it was held throughout).
        rig.expect_no_change(20, |_| {});
        let r = rig.request(operator_kind::ENABLE);
        assert_eq!(r.reason, RejectReason::JointMoving.as_u32(), "joint {j}");
        rig.settle();
        let r = rig.request(operator_kind::ENABLE);
        assert_eq!(
            r.reason,
            RejectReason::DeadmanNotPressed.as_u32(),
            "joint {j}"
        );
        rig.press();
        assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
        rig.cycle();
        assert_eq!(rig.state(), SafetyState::Enabled);
        assert!(rig.relay_closed());
    }
}

#[test]
fn speed_rising_on_to_the_hard_limit_during_the_soft_stop_is_category_0() {
    let c = config();
    let mut rig = Rig::with_joint_at(3, robot().joints[3].limits.rom_min + 0.05);
    rig.enable();
    for _ in 0..50 {
        rig.q[3] += joint_speed(3) * DT;
        rig.cycle();
    }
    for _ in 0..c.overspeed_cycles {
        rig.q[3] += 1.1 * joint_speed(3) * DT;
        rig.cycle();
    }
    assert_eq!(rig.state(), SafetyState::Stopping);
    let mut k = 0;
    loop {
        rig.q[3] += 1.3 * c.overspeed_factor * joint_speed(3) * DT;
        k += 1;
        let out = rig.cycle();
        if out.status.state == SafetyState::Fault.as_u32() {
            assert_eq!(out.status.fault, FaultCode::Overspeed.as_u32());
            assert_ne!(out.status.failing_checks & bit(FaultCode::Overspeed), 0);
            assert_eq!(out.outputs.relay_close, 0);
            break;
        }
        assert_eq!(out.status.state, SafetyState::Stopping.as_u32());
        assert!(k < 4, "no category 0 fault");
    }
    assert_eq!(k as u64, c.overspeed_cycles);
}

#[test]
fn soft_overspeed_during_a_deadman_pause_ends_in_the_hold_and_refuses_enable_while_open() {
    let c = config();
    let mut rig = Rig::with_joint_at(0, robot().joints[0].limits.rom_min + 0.05);
    rig.enable();
    for _ in 0..30 {
        rig.q[0] += 0.9 * joint_speed(0) * DT;
        rig.cycle();
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Stopping);
    // The arm speeds up instead of stopping: the soft limit during the pause.
    let v = 1.1 * joint_speed(0);
    for _ in 0..3 {
        rig.q[0] += v * DT;
        rig.cycle();
    }
    assert!(soft_alarm(&rig.last.unwrap()));
    let mut speed = v;
    loop {
        speed = (speed - v / 60.0).max(0.0);
        rig.q[0] += speed * DT;
        if rig.cycle().status.state != SafetyState::Stopping.as_u32() {
            break;
        }
    }
    assert_eq!(rig.state(), SafetyState::Holding);
    assert!(rig.relay_closed());
    // With the relay open the arm may be moved by hand: no latch, but no enable either.
    let mut rig = Rig::with_joint_at(0, robot().joints[0].limits.rom_min + 0.05);
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    let v = 0.5 * (c.soft_overspeed_factor + c.overspeed_factor) * joint_speed(0);
    for _ in 0..60 {
        rig.q[0] += v * DT;
        let out = rig.cycle();
        assert_ne!(out.status.state, SafetyState::Fault.as_u32());
        assert_eq!(out.outputs.relay_close, 0);
    }
    assert_eq!(
        rig.state(),
        SafetyState::Off,
        "enable would be refused: not Ready"
    );
    assert!(soft_alarm(&rig.last.unwrap()));
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
}

// ---------------------------------------------------------------------------------------------
// Row 19: hard range of motion from the encoder as well

#[test]
fn range_of_motion_from_the_encoder_when_the_potentiometer_stands_still() {
    let robot = robot();
    let margins = config().hard_limit_margin(robot);
    for j in 0..robot.dof() {
        let l = robot.joints[j].limits;
        let start = l.rom_max - 0.01;
        let mut rig = Rig::with_joint_at(j, start);
        rig.enable();
        // The potentiometer sticks inside its range (a broken wiper): it reads `start`.
        let hard = l.rom_max + margins[j];
        let fault_at = loop {
            rig.q[j] += 0.25 * joint_speed(j) * DT;
            rig.pot_offset[j] = start - rig.q[j];
            let out = rig.cycle();
            if out.status.state == SafetyState::Fault.as_u32() {
                break out.status;
            }
            assert!(
                rig.q[j] < hard + 0.01,
                "joint {j} not tripped at {}",
                rig.q[j]
            );
        };
        assert_eq!(
            fault_at.fault,
            FaultCode::RangeOfMotion.as_u32(),
            "joint {j}"
        );
        assert_eq!(fault_at.fault_joint, j as u32);
        // The value is the encoder's position, beyond the hard limit.
        assert!(fault_at.fault_value > hard, "{}", fault_at.fault_value);
    }
}

// ---------------------------------------------------------------------------------------------
// Row 28: collision or spasm (external torque)

/// A physical rig, enabled and settled at mid-range.
fn physical_enabled() -> Rig {
    let mut rig = Rig::physical();
    rig.enable();
    rig.cycles(100);
    rig
}

/// Motor current that balances an external torque `tau` on joint `j` of a joint held still.
fn resisting_current(j: usize, tau: f64) -> f64 {
    -tau / robot().joints[j].actuator.torque_per_amp()
}

#[test]
fn therapy_motion_with_model_currents_shows_no_external_torque() {
    let robot = robot();
    let mut rig = physical_enabled();
    let centre = rig.q;
    let mut worst = [0.0f64; MAX_JOINTS];
    for k in 0..8000u64 {
        let t = k as f64 * DT;
        for (j, joint) in robot.joints.iter().enumerate() {
            // From rest, up to the therapy speed: centre .. centre + 0.3 x the range.
            let amp = 0.15 * (joint.limits.rom_max - joint.limits.rom_min);
            let omega = joint.limits.therapy_speed / amp;
            rig.q[j] = centre[j] + amp * (1.0 - (omega * t).cos());
        }
        let out = rig.cycle();
        assert_eq!(out.status.state, SafetyState::Enabled.as_u32(), "cycle {k}");
        assert_eq!(out.status.failing_checks, 0, "cycle {k}");
        assert!(!soft_alarm(&out), "cycle {k}");
        for (w, r) in worst.iter_mut().zip(rig.sup.monitor.external_torque()) {
            *w = w.max(r.abs());
        }
    }
    let soft = config().collision_soft_nm(robot);
    for j in 0..robot.dof() {
        assert!(worst[j] < 0.5 * soft[j], "joint {j}: {} Nm", worst[j]);
    }
}

#[test]
fn a_spasm_against_a_still_arm_over_the_hard_limit_opens_the_relay_within_20_ms() {
    // Category 0 for now, attributed or not (`category::stop_category`).
    let robot = robot();
    let hard = config().collision_hard_nm(robot);
    for j in 0..robot.dof() {
        let mut rig = physical_enabled();
        let tau = 1.3 * hard[j];
        rig.command_current[j] = resisting_current(j, tau);
        let mut k = 0;
        let out = loop {
            k += 1;
            let out = rig.cycle();
            if out.status.state == SafetyState::Fault.as_u32() {
                break out;
            }
            assert!(k < 40, "joint {j}: no stop");
        };
        assert_eq!(out.status.fault, FaultCode::Collision.as_u32(), "joint {j}");
        assert_eq!(out.status.fault_joint, j as u32);
        assert_eq!(out.outputs.relay_close, 0);
        // The measured current shows a cycle after the command: 20 ms from then.
        assert!(k as u64 * MS_PER_CYCLE <= 21, "joint {j}: {k} cycles");
    }
}

#[test]
fn a_robot_moving_against_the_external_torque_is_category_0() {
    let robot = robot();
    let hard = config().collision_hard_nm(robot);
    for j in 0..robot.dof() {
        let mut rig = physical_enabled();
        let v = 0.4;
        for k in 0..200 {
            rig.q[j] += v * (k as f64 / 100.0).min(1.0) * DT;
            rig.cycle();
        }
        // The arm moves on while the motor pushes it harder than the motion needs: to the
        // observer, an external torque against the motion (a runaway command pushing into the
        // patient).
        rig.command_current[j] = resisting_current(j, -1.3 * hard[j]);
        let mut k = 0;
        loop {
            rig.q[j] += v * DT;
            k += 1;
            let out = rig.cycle();
            assert_eq!(out.status.alarms & alarm_bits::FAULT_STOP, 0, "joint {j}");
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(out.status.fault, FaultCode::Collision.as_u32(), "joint {j}");
                assert_eq!(out.outputs.relay_close, 0);
                break;
            }
            assert!(k < 40, "joint {j}: no fault");
        }
    }
}

#[test]
fn external_torque_over_the_soft_limit_yields_within_20_ms_and_releases() {
    let robot = robot();
    let c = config();
    let soft = c.collision_soft_nm(robot);
    let hard = c.collision_hard_nm(robot);
    for j in 0..robot.dof() {
        // Just below the hard limit: the soft alarm comes (the filtered estimate is slower so
        // close to the soft limit), nothing latches.
        let mut rig = physical_enabled();
        rig.command_current[j] = resisting_current(j, 0.95 * hard[j]);
        let mut alarm_at = None;
        for k in 0..1000 {
            let out = rig.cycle();
            assert_eq!(
                out.status.state,
                SafetyState::Enabled.as_u32(),
                "joint {j} cycle {k}"
            );
            if alarm_at.is_none() && soft_alarm(&out) {
                alarm_at = Some(k);
            }
        }
        assert!(alarm_at.is_some_and(|k| k < 50), "joint {j}: {alarm_at:?}");
        assert!(soft_alarm(&rig.last.unwrap()));
        // Released: the alarm clears after the hold time.
        rig.command_current[j] = 0.0;
        rig.cycles((c.soft_limit_hold_ms / MS_PER_CYCLE + 50) as usize);
        assert!(!soft_alarm(&rig.last.unwrap()), "joint {j}");
        // 1.5 x the soft limit (hard limit moved out of the way): within the 20 ms budget.
        let mut rig = Rig::with_config(&SupervisorConfig {
            collision_hard_nm: Some(soft.iter().map(|s| 3.0 * s).collect()),
            ..config()
        });
        rig.dynamic_current = true;
        rig.enable();
        rig.cycles(100);
        rig.command_current[j] = resisting_current(j, 1.5 * soft[j]);
        let k = (1..=40).find(|_| soft_alarm(&rig.cycle()));
        assert!(k.is_some_and(|k| k <= 20), "joint {j}: {k:?}");
    }
    let mut rig = physical_enabled();
    // A patient's 10 Nm therapy effort on every joint raises nothing.
    for (j, joint) in robot.joints.iter().enumerate() {
        rig.command_current[j] = -10.0 / joint.actuator.torque_per_amp();
    }
    rig.expect_no_change(2000, |_| {});
    assert!(!soft_alarm(&rig.last.unwrap()));
}

#[test]
fn external_torque_is_not_judged_next_to_an_end_stop_or_with_the_relay_open() {
    let robot = robot();
    let hard = config().collision_hard_nm(robot);
    // The arm rests on the elevation end stop: the stop's reaction is no collision.
    let stop = robot.joints[0].limits.stop_min;
    let mut rig = Rig::physical();
    rig.q[0] = stop + 0.005;
    rig.q_prev[0] = rig.q[0];
    rig.q0[0] = rig.q[0];
    rig.pot_lagged[0] = rig.q[0];
    rig.enable();
    rig.command_current[0] = resisting_current(0, 1.5 * hard[0]);
    rig.expect_no_change(200, |_| {});
    // Relay open: the unpowered arm is held by whatever holds it; nothing is judged.
    let mut rig = Rig::physical();
    rig.start();
    rig.expect_no_change(500, |_| {});
    assert_eq!(
        rig.last.unwrap().status.failing_checks & bit(FaultCode::Collision),
        0
    );
    // Right after power comes on the residual still settles: no trip from the unpowered past.
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    rig.expect_no_change(500, |_| {});
}

#[test]
fn an_encoder_stopping_dead_while_moving_is_named_stuck_not_a_collision() {
    // To the momentum observer a count that stops dead looks like a joint stopped by an
    // external torque; the collision limit waits for the stuck-encoder check.
    for j in 0..robot().dof() {
        let mut rig = physical_enabled();
        let v = 0.4;
        // Accelerate smoothly (the model currents follow), then cruise.
        for k in 0..200 {
            rig.q[j] += v * (k as f64 / 100.0).min(1.0) * DT;
            assert_eq!(rig.cycle().status.state, SafetyState::Enabled.as_u32());
        }
        rig.encoder_frozen[j] = Some(rig.samples.raw.encoder_counts[j]);
        let mut k = 0;
        let out = loop {
            rig.q[j] += v * DT;
            k += 1;
            let out = rig.cycle();
            if out.status.state == SafetyState::Fault.as_u32() {
                break out;
            }
            assert!(k < 60, "joint {j}: no fault");
        };
        assert_eq!(
            out.status.fault,
            FaultCode::SensorStuck.as_u32(),
            "joint {j}"
        );
        assert_eq!(out.status.fault_joint, j as u32);
    }
}

#[test]
fn a_collision_that_stops_a_joint_dead_is_a_collision_within_20_ms() {
    let hard = config().collision_hard_nm(robot());
    for j in 0..robot().dof() {
        let mut rig = physical_enabled();
        let v = 0.4;
        for k in 0..200 {
            rig.q[j] += v * (k as f64 / 100.0).min(1.0) * DT;
            assert_eq!(rig.cycle().status.state, SafetyState::Enabled.as_u32());
        }
        // An obstacle: the joint stops dead while the controller's reference moves on and it
        // pushes on into it (the robot drives into the patient: category 0).
        rig.command_current[j] = resisting_current(j, -1.3 * hard[j]);
        let mut k = 0;
        let out = loop {
            k += 1;
            let out = rig.cycle_with(|s| s.cmd.qd_ref[j] = v);
            if out.status.state == SafetyState::Fault.as_u32() {
                break out;
            }
            assert!(k < 40, "joint {j}: no fault");
        };
        assert_eq!(out.status.fault, FaultCode::Collision.as_u32(), "joint {j}");
        assert_eq!(out.status.fault_joint, j as u32);
        assert!(k as u64 * MS_PER_CYCLE <= 20, "joint {j}: {k} cycles");
    }
}

// ---------------------------------------------------------------------------------------------
// Row 24: recorder policy

#[test]
fn a_missing_stale_or_failing_recorder_is_an_alarm_that_never_stops_the_robot() {
    let max_lag = config().recorder_max_lag_ms / MS_PER_CYCLE;
    let mut rig = Rig::new();
    rig.enable();
    // No recorder at all.
    let out = rig.cycle();
    assert_ne!(out.status.alarms & alarm_bits::RECORDER, 0);
    // A fresh one: no alarm.
    rig.recorder = Some(recorder_at(rig.t));
    let out = rig.cycle();
    assert_eq!(out.status.alarms & alarm_bits::RECORDER, 0);
    // It stops reporting: the alarm comes once its newest cycle is older than the maximum lag,
    // and the robot stays enabled.
    for k in 1..max_lag {
        let out = rig.cycle();
        assert_eq!(out.status.alarms & alarm_bits::RECORDER, 0, "cycle {k}");
    }
    rig.cycles(2);
    let out = rig.cycle();
    assert_ne!(out.status.alarms & alarm_bits::RECORDER, 0);
    assert_eq!(out.status.state, SafetyState::Enabled.as_u32());
    assert_eq!(out.outputs.relay_close, 1);
    // Disk full: a write error; or not recording.
    let mut failing = recorder_at(rig.t);
    failing.flags |= ipc_types::recorder_flag_bits::WRITE_ERROR;
    rig.recorder = Some(failing);
    assert_ne!(rig.cycle().status.alarms & alarm_bits::RECORDER, 0);
    let mut idle = recorder_at(rig.t);
    idle.flags = 0;
    rig.recorder = Some(idle);
    assert_ne!(rig.cycle().status.alarms & alarm_bits::RECORDER, 0);
    rig.expect_no_change(100, |_| {});
    assert!(rig.relay_closed());
}

#[test]
fn with_the_recording_policy_enable_needs_a_fresh_recorder() {
    let mut rig = Rig::with_config(&SupervisorConfig {
        require_recorder: true,
        ..rig_config()
    });
    // Not Ready while the recorder is missing: the status says why.
    rig.expect_off_blocked(1000, RejectReason::RecorderNotReady, |_| {});
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::RecorderNotReady.as_u32())
    );
    rig.recorder = Some(recorder_at(rig.t));
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Ready);
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    rig.cycle();
    assert!(rig.relay_closed());
    // Losing the recorder while enabled: alarm only.
    let mut failing = recorder_at(rig.t);
    failing.flags |= ipc_types::recorder_flag_bits::WRITE_ERROR;
    rig.recorder = Some(failing);
    rig.expect_no_change(100, |_| {});
    assert!(rig.relay_closed());
    // Without the policy, the same recorder does not refuse enable.
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.recorder = Some(failing);
    rig.cycle();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
}

// ---------------------------------------------------------------------------------------------
// Rows 9 and 20: range checks of estimates and commands; the status never carries NaN

#[test]
fn huge_values_in_estimates_and_commands_are_invalid() {
    type Tamper = fn(&mut Samples);
    let cases: &[(FaultCode, Tamper)] = &[
        (FaultCode::InvalidSample, |s| s.est.residual[0] = 50.0),
        (FaultCode::InvalidSample, |s| s.est.end_point[2] = 1e3),
        (FaultCode::InvalidSample, |s| s.est.humerus_head[0] = -1e6),
        (FaultCode::CommandInvalid, |s| s.cmd.torque_nm[0] = 1e3),
        (FaultCode::CommandInvalid, |s| s.cmd.q_ref[1] = 1e4),
        (FaultCode::CommandInvalid, |s| s.cmd.qd_ref[2] = -1e3),
    ];
    for (k, (code, tamper)) in cases.iter().enumerate() {
        let mut rig = Rig::new();
        rig.enable();
        assert_eq!(rig.expect_fault(*code, 1, tamper), 1, "case {k}");
    }
}

#[test]
fn a_non_finite_value_that_trips_a_check_is_reported_finite() {
    for (value, reported) in [
        (f64::NAN, f64::MAX),
        (f64::INFINITY, f64::MAX),
        (f64::NEG_INFINITY, -f64::MAX),
    ] {
        let mut rig = Rig::new();
        rig.enable();
        rig.expect_fault(FaultCode::InvalidSample, 1, |s| s.raw.q_pot[1] = value);
        let out = rig.last.unwrap();
        assert_eq!(out.status.fault_value, reported);
        assert_eq!(out.transition.unwrap().fault_value, reported);
    }
}
