//! The controller's part in fault catalogue rows 11, 17, 19 and 28: yielding while the
//! supervisor reports a soft limit, the virtual wall in impedance mode, and dropping
//! estimates that do not move their stream forward.

use super::*;
use ipc_types::alarm_bits;

/// The status of cycle i - 1 with the soft-limit alarm (a cuff force or the estimated external
/// torque over its soft limit).
fn soft_limit(i: u64) -> SafetyStatus {
    let mut s = enabled(i);
    s.alarms |= alarm_bits::SOFT_LIMIT;
    s
}

fn yielding(cmd: &Command) -> bool {
    cmd.flags & command_flag_bits::YIELDING != 0
}

/// Runs `cycles` closed-loop cycles from `from` with `external` torque and the soft-limit
/// alarm on or off; returns the last command.
fn run_with_alarm(
    ctl: &mut Controller,
    plant: &mut Plant,
    from: u64,
    cycles: u64,
    external: &JointArray,
    alarm: bool,
) -> Command {
    let mut cmd = Command::zeroed();
    for i in from..from + cycles {
        let est = plant.estimate(i);
        let status = if alarm { soft_limit(i) } else { enabled(i) };
        cmd = ctl.step(&est, Some(&status));
        plant.advance(&cmd, external);
    }
    cmd
}

#[test]
fn yielding_starts_with_the_first_alarm_in_every_mode() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let target = deg(&[90.0, 30.0, 0.0, 45.0]);
    // (Passive with power on is only accepted in the rest posture, where nothing yields.)
    for mode in ["hold", "impedance", "transparent", "trajectory"] {
        let (mut ctl, est) = enabled_controller(&robot, &config, &q);
        let req = match mode {
            "passive" => set_mode(ControlMode::Passive),
            "hold" => set_mode(ControlMode::Hold),
            "impedance" => set_mode(ControlMode::Impedance),
            "transparent" => set_mode(ControlMode::Transparent),
            _ => move_to(&target, 2.0, dof),
        };
        assert!(accepted(&ctl.handle_request(&req, Some(&est))), "{mode}");
        let cmd = ctl.step(&estimate(1, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(1)));
        assert!(!yielding(&cmd), "{mode}");
        // The alarm in the status this step uses: YIELDING in this very command.
        let cmd = ctl.step(
            &estimate(2, &q, &[0.0; MAX_JOINTS], dof),
            Some(&soft_limit(2)),
        );
        assert!(yielding(&cmd), "{mode}");
        assert_eq!(
            cmd.flags & command_flag_bits::TRAJECTORY_ACTIVE,
            0,
            "{mode}"
        );
        if mode != "passive" {
            // At rest the yielding law is gravity compensation alone: the transparent torque.
            let gravity = robot.gravity_torque(&q);
            let spring = robot.spring_torque(&q);
            for j in 0..dof {
                let expected = gravity[j] - spring[j];
                assert!(
                    (cmd.torque_nm[j] - expected).abs() < 0.05 * expected.abs().max(1.0),
                    "{mode} joint {j}: {} vs {expected}",
                    cmd.torque_nm[j]
                );
            }
            assert_eq!(
                cmd.q_ref[..dof],
                q[..dof],
                "{mode}: the reference is the arm"
            );
        }
    }
}

#[test]
fn a_yielding_arm_follows_the_force_and_is_held_where_it_is_released() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    for start_mode in [ControlMode::Trajectory, ControlMode::Impedance] {
        let (mut ctl, mut plant, i) = holding_at(&robot, &config, &home());
        let est = plant.estimate(i);
        let cmd = ctl.step(&est, Some(&enabled(i)));
        plant.advance(&cmd, &[0.0; MAX_JOINTS]);
        let req = match start_mode {
            ControlMode::Trajectory => move_to(&deg(&[90.0, 30.0, 0.0, 45.0]), 3.0, dof),
            _ => set_mode(ControlMode::Impedance),
        };
        assert!(accepted(&ctl.handle_request(&req, Some(&est))));
        run_closed_loop(&mut ctl, &mut plant, i + 1, 500, &[0.0; MAX_JOINTS]);
        // A spasm pushes the elbow with 12 Nm: the supervisor reports the soft limit.
        let mut push = [0.0; MAX_JOINTS];
        push[3] = 12.0;
        let before = plant.q;
        let cmd = run_with_alarm(&mut ctl, &mut plant, i + 501, 300, &push, true);
        assert!(yielding(&cmd));
        let moved = plant.q[3] - before[3];
        // It moves with the force, at about force / yield damping (a damper, not free).
        let b = config.resolved_yield_damping(&robot)[3];
        assert!(
            moved > 0.2 * 12.0 / b * 0.3,
            "{start_mode}: moved {moved} rad"
        );
        assert!(
            plant.qd[3].abs() < 1.5 * 12.0 / b,
            "{start_mode}: {} rad/s",
            plant.qd[3]
        );
        // The force goes, the alarm clears: the arm is decelerated at the stop rate and held
        // there; nothing springs back or resumes.
        let at_release = plant.q;
        let speed = plant.qd;
        let released = run_with_alarm(&mut ctl, &mut plant, i + 801, 1, &[0.0; MAX_JOINTS], false);
        assert!(!yielding(&released));
        let cmd = run_with_alarm(
            &mut ctl,
            &mut plant,
            i + 802,
            1500,
            &[0.0; MAX_JOINTS],
            false,
        );
        let expected_mode = match start_mode {
            ControlMode::Trajectory => ControlMode::Hold,
            m => m,
        };
        assert_eq!(ctl.mode(), expected_mode);
        assert_eq!(cmd.flags & command_flag_bits::TRAJECTORY_ACTIVE, 0);
        let decel = config.resolved_stop_deceleration(&robot);
        for j in 0..dof {
            let stopping = speed[j] * speed[j] / (2.0 * decel[j]);
            let drift = (plant.q[j] - at_release[j]).abs();
            assert!(
                drift < stopping + 1f64.to_radians(),
                "{start_mode} joint {j} moved {drift} rad after release (stopping {stopping})"
            );
            assert!(
                plant.qd[j].abs() < 0.01,
                "{start_mode} joint {j} still moving"
            );
        }
        assert!(
            plant.q[3] - before[3] > 0.5 * moved,
            "{start_mode}: sprang back"
        );
    }
}

#[test]
fn while_yielding_only_passive_transparent_and_stop_are_accepted() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))
    ));
    let est = estimate(1, &q, &[0.0; MAX_JOINTS], dof);
    ctl.step(&est, Some(&soft_limit(1)));
    for req in [
        set_mode(ControlMode::Hold),
        set_mode(ControlMode::Impedance),
        move_to(&deg(&[90.0, 30.0, 0.0, 45.0]), 2.0, dof),
    ] {
        assert_refused(&ctl.handle_request(&req, Some(&est)), RejectReason::Busy);
    }
    let stop = ControllerRequest {
        kind: controller_kind::STOP,
        ..Default::default()
    };
    assert!(accepted(&ctl.handle_request(&stop, Some(&est))));
    assert!(accepted(&ctl.handle_request(
        &set_mode(ControlMode::Transparent),
        Some(&est)
    )));
    let cmd = ctl.step(
        &estimate(2, &q, &[0.0; MAX_JOINTS], dof),
        Some(&soft_limit(2)),
    );
    assert!(yielding(&cmd));
    // Passive is refused with the arm raised (it would fall), also while yielding.
    assert_eq!(
        ctl.handle_request(&set_mode(ControlMode::Passive), Some(&est))
            .reason,
        RejectReason::NotAtRest.as_u32()
    );
    let cmd = ctl.step(
        &estimate(3, &q, &[0.0; MAX_JOINTS], dof),
        Some(&soft_limit(3)),
    );
    // The arm keeps yielding (not dropped to zero torque).
    assert!(yielding(&cmd));
}

#[test]
fn a_category_1_stop_takes_precedence_over_yielding() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    assert!(accepted(&ctl.handle_request(
        &move_to(&deg(&[90.0, 30.0, 0.0, 45.0]), 2.0, dof),
        Some(&est)
    )));
    ctl.step(
        &estimate(1, &q, &[0.0; MAX_JOINTS], dof),
        Some(&soft_limit(1)),
    );
    // A soft overspeed (or a dead-man release) while yielding: the supervisor says Stopping
    // with the soft-limit alarm still on. The stop starts from the measured state.
    let mut stopping = status(SafetyState::Stopping, at(1));
    stopping.alarms |= alarm_bits::SOFT_LIMIT;
    let mut qd = [0.0; MAX_JOINTS];
    qd[0] = 0.5;
    let cmd = ctl.step(&estimate(2, &q, &qd, dof), Some(&stopping));
    assert_ne!(cmd.flags & command_flag_bits::STOPPING, 0);
    assert!(!yielding(&cmd));
    assert_eq!(ctl.mode(), ControlMode::Hold);
    assert!(
        cmd.qd_ref[0] > 0.4 && cmd.qd_ref[0] <= 0.5,
        "{}",
        cmd.qd_ref[0]
    );
    assert!((cmd.q_ref[0] - q[0]).abs() < 1e-3);
}

#[test]
fn impedance_mode_holds_the_patient_at_the_soft_limit_with_the_wall() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let soft_max = config.resolved_soft_rom_max(&robot);
    let mut start = deg(&[80.0, 40.0, 10.0, 60.0]);
    start[3] = soft_max[3] - 0.02;
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &start);
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Impedance), Some(&est))
    ));
    // 10 Nm towards flexion: the impedance spring alone (60 Nm/rad) would give ~9 deg, far
    // beyond the soft limit; the wall holds it within about 2 deg of it.
    let mut push = [0.0; MAX_JOINTS];
    push[3] = 10.0;
    let (_, _, last) = run_closed_loop(&mut ctl, &mut plant, i + 1, 2000, &push);
    let beyond = (plant.q[3] - soft_max[3]).to_degrees();
    assert!(
        beyond > 0.0 && beyond < 2.5,
        "{beyond} deg beyond the soft limit"
    );
    assert_ne!(last.flags & command_flag_bits::AT_SOFT_LIMIT, 0);
    assert!(last.q_ref[3] <= soft_max[3]);
    assert!(plant.q[3] < robot.joints[3].limits.rom_max);
    // Released, it comes back inside and the flag goes.
    let (_, _, last) = run_closed_loop(&mut ctl, &mut plant, i + 2001, 1000, &[0.0; MAX_JOINTS]);
    assert!(plant.q[3] <= soft_max[3] + 0.2f64.to_radians());
    assert_eq!(last.flags & command_flag_bits::AT_SOFT_LIMIT, 0);
}

#[test]
fn replayed_reordered_and_stale_estimates_are_dropped_not_acted_on() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))
    ));
    let good = ctl.step(&estimate(1, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(1)));
    assert!(!zero_current(&good));
    // The same estimate again, an older one, and one whose position is off: all replays.
    let mut far = deg(&[100.0, 60.0, 30.0, 90.0]);
    far[4] = 0.0;
    for (what, e) in [
        ("same", estimate(1, &q, &[0.0; MAX_JOINTS], dof)),
        ("older", estimate(0, &q, &[0.0; MAX_JOINTS], dof)),
        ("replayed far", {
            let mut e = estimate(1, &far, &[0.0; MAX_JOINTS], dof);
            e.header.t_ns = at(1);
            e
        }),
    ] {
        let cmd = ctl.step(&e, Some(&enabled(2)));
        assert_eq!(cmd, good, "{what}: the previous command, unchanged");
        assert_eq!(ctl.mode(), ControlMode::Hold, "{what}");
    }
    // The stream goes on where it was.
    let next = ctl.step(&estimate(2, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(2)));
    assert_eq!(next.header.seq, good.header.seq + 1);
    assert!(!zero_current(&next));
    // Stale: the sequence advances but the time goes back. Dropped twice; the third is a new
    // time base (a restarted plant), and the controller goes passive.
    for k in 0..2u64 {
        let mut e = estimate(3 + k, &q, &[0.0; MAX_JOINTS], dof);
        e.header.t_ns = at(0);
        assert_eq!(ctl.step(&e, Some(&enabled(2))), next, "stale {k}");
        assert_eq!(ctl.mode(), ControlMode::Hold);
    }
    let mut e = estimate(5, &q, &[0.0; MAX_JOINTS], dof);
    e.header.t_ns = at(0);
    let cmd = ctl.step(&e, Some(&enabled(0)));
    assert!(zero_current(&cmd));
    assert_eq!(ctl.mode(), ControlMode::Passive);
    // A restarted estimator (new instance) counts from 0 again: accepted.
    let mut e = estimate(0, &q, &[0.0; MAX_JOINTS], dof);
    e.header.instance = 6;
    e.header.t_ns = at(1);
    let cmd = ctl.step(&e, Some(&enabled(1)));
    assert_eq!(cmd.header.source_seq, 0);
    assert_ne!(cmd.header.seq, next.header.seq);
}
