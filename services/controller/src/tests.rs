//! Behaviour of the controller: mode rules, request checks, output limits, and closed-loop
//! checks against the robot model integrated as a plant (no IPC).

// Tests may unwrap: a panic is a test failure with a message.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use exo_config::ControllerConfig;
use ipc_types::requests::{ControllerRequest, ControllerResponse, controller_kind};
use ipc_types::{
    Command, ControlMode, Estimate, Header, JointArray, MAX_JOINTS, NO_JOINT, RejectReason,
    SafetyState, SafetyStatus, alarm_bits, command_flag_bits,
};
use robot_model::{Patient, Robot, SplitMix64};

use super::Controller;

const PERIOD_NS: u64 = 1_000_000;
/// Plant time does not start at 0 in real time; neither do the tests.
const T0_NS: u64 = 3_000_000_017;

fn armin() -> Robot {
    Robot::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/armin3.toml")).unwrap()
}

fn armin_with_patient() -> Robot {
    armin().with_patient(&Patient {
        height_m: 1.70,
        mass_kg: 70.0,
    })
}

fn deg(values: &[f64]) -> JointArray {
    let mut out = [0.0; MAX_JOINTS];
    for (o, v) in out.iter_mut().zip(values) {
        *o = v.to_radians();
    }
    out
}

fn at(i: u64) -> u64 {
    T0_NS + i * PERIOD_NS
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

/// The supervisor's status as the controller sees it in cycle `i`: that of cycle i - 1.
fn enabled(i: u64) -> SafetyStatus {
    status(SafetyState::Enabled, at(i.saturating_sub(1)))
}

fn estimate(i: u64, q: &JointArray, qd: &JointArray, dof: usize) -> Estimate {
    let mut e = Estimate::zeroed();
    e.header = Header {
        seq: i,
        source_seq: i,
        t_ns: at(i),
        instance: 5,
        woke_ns: 0,
        sent_ns: 0,
    };
    e.n_joints = dof as u32;
    e.referenced = 1;
    e.joint_ok = ipc_types::joint_mask(dof);
    e.q = *q;
    e.qd = *qd;
    e
}

fn set_mode(mode: ControlMode) -> ControllerRequest {
    ControllerRequest {
        kind: controller_kind::SET_MODE,
        mode: mode.as_u32(),
        ..Default::default()
    }
}

fn move_to(target: &JointArray, duration_s: f64, dof: usize) -> ControllerRequest {
    ControllerRequest {
        kind: controller_kind::MOVE_TO,
        mode: ControlMode::Trajectory.as_u32(),
        n_joints: dof as u32,
        _reserved: 0,
        duration_s,
        target: *target,
    }
}

fn accepted(resp: &ControllerResponse) -> bool {
    resp.accepted == 1 && resp.reason == RejectReason::None.as_u32()
}

fn assert_refused(resp: &ControllerResponse, reason: RejectReason) {
    assert_eq!(resp.accepted, 0, "{resp:?}");
    assert_eq!(resp.reason, reason.as_u32(), "{resp:?}");
}

fn zero_current(cmd: &Command) -> bool {
    cmd.current_a.iter().all(|c| *c == 0.0) && cmd.torque_nm.iter().all(|t| *t == 0.0)
}

fn home() -> JointArray {
    deg(&[60.0, 30.0, 0.0, 45.0])
}

/// A controller that has seen one enabled cycle at `q` (so that requests may start motion).
fn enabled_controller(
    robot: &Robot,
    config: &ControllerConfig,
    q: &JointArray,
) -> (Controller, Estimate) {
    let mut ctl = Controller::new(robot, config, PERIOD_NS, 77);
    let est = estimate(0, q, &[0.0; MAX_JOINTS], robot.dof());
    let cmd = ctl.step(&est, Some(&enabled(0)));
    // Power on: the measured posture held, never passive.
    assert_eq!(ctl.mode(), ControlMode::Hold);
    assert_eq!(cmd.mode, ControlMode::Hold.as_u32());
    assert_eq!(cmd.q_ref[..robot.dof()], q[..robot.dof()]);
    (ctl, est)
}

// --- mode and safety rules ---------------------------------------------------------------------

#[test]
fn passive_after_new_with_zero_output() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let mut ctl = Controller::new(&robot, &config, PERIOD_NS, 77);
    assert_eq!(ctl.mode(), ControlMode::Passive);
    let q = home();
    let qd = deg(&[1.0, -2.0, 3.0, 0.5]);
    let cmd = ctl.step(
        &estimate(0, &q, &qd, robot.dof()),
        Some(&status(SafetyState::Ready, at(0))),
    );
    assert!(zero_current(&cmd));
    assert_eq!(cmd.mode, ControlMode::Passive.as_u32());
    assert_eq!(
        cmd.q_ref, q,
        "passive: the reference is the measured position"
    );
    assert_eq!(cmd.qd_ref, qd);
    assert_eq!(cmd.flags, 0);
}

#[test]
fn headers_follow_the_rules() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let mut ctl = Controller::new(&robot, &config, PERIOD_NS, 0x1234);
    for i in 0..5u64 {
        let mut est = estimate(i, &home(), &[0.0; MAX_JOINTS], robot.dof());
        est.header.seq = 900 + i;
        let cmd = ctl.step(&est, Some(&enabled(i)));
        assert_eq!(
            cmd.header,
            Header {
                seq: i,
                source_seq: 900 + i,
                t_ns: at(i),
                instance: 0x1234,
                woke_ns: 0,
                sent_ns: 0
            }
        );
        assert_eq!(cmd.n_joints as usize, robot.dof());
    }
}

#[test]
fn zero_output_whenever_the_status_is_missing_stale_or_not_allowing_motion() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let q = home();
    let dof = robot.dof();
    let mut not_allowing: Vec<(&str, Option<SafetyStatus>)> = vec![("missing", None)];
    for state in [SafetyState::Off, SafetyState::Ready, SafetyState::Fault] {
        not_allowing.push((state.name(), Some(status(state, at(0)))));
    }
    let mut relay_open = status(SafetyState::Enabled, at(0));
    relay_open.relay_closed = 0;
    not_allowing.push(("enabled with relay open", Some(relay_open)));
    let mut unknown = status(SafetyState::Enabled, at(0));
    unknown.state = 99;
    not_allowing.push(("unknown state code", Some(unknown)));
    // Six cycles old (the limit is 5).
    let stale = status(SafetyState::Enabled, at(0));
    not_allowing.push(("stale", Some(stale)));
    for (what, st) in not_allowing {
        let (mut ctl, est) = enabled_controller(&robot, &config, &q);
        assert!(
            accepted(&ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))),
            "{what}"
        );
        let cmd = ctl.step(&estimate(1, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(1)));
        assert_eq!(cmd.mode, ControlMode::Hold.as_u32(), "{what}");
        assert!(
            !zero_current(&cmd),
            "{what}: hold against gravity needs current"
        );
        let cmd = ctl.step(&estimate(6, &q, &[0.0; MAX_JOINTS], dof), st.as_ref());
        assert!(zero_current(&cmd), "{what}");
        assert_eq!(ctl.mode(), ControlMode::Passive, "{what}");
    }
}

#[test]
fn an_estimate_that_is_not_referenced_or_invalid_gives_zero_output_and_passive() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let q = home();
    let dof = robot.dof();
    type Corruption = (&'static str, fn(&mut Estimate));
    let corruptions: Vec<Corruption> = vec![
        ("not referenced", |e| e.referenced = 0),
        ("NaN position", |e| e.q[1] = f64::NAN),
        ("infinite velocity", |e| e.qd[3] = f64::INFINITY),
        ("wrong joint count", |e| e.n_joints = 3),
    ];
    for (what, corrupt) in corruptions {
        let (mut ctl, est) = enabled_controller(&robot, &config, &q);
        assert!(accepted(&ctl.handle_request(
            &set_mode(ControlMode::Transparent),
            Some(&est)
        )));
        let mut bad = estimate(1, &q, &[0.0; MAX_JOINTS], dof);
        corrupt(&mut bad);
        let cmd = ctl.step(&bad, Some(&enabled(1)));
        assert!(zero_current(&cmd), "{what}");
        assert!(
            cmd.q_ref.iter().chain(&cmd.qd_ref).all(|v| v.is_finite()),
            "{what}"
        );
        assert_eq!(ctl.mode(), ControlMode::Passive, "{what}");
    }
}

#[test]
fn drops_to_passive_when_motion_stops_being_allowed_and_does_not_resume() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    let target = deg(&[90.0, 30.0, 0.0, 45.0]);
    assert!(accepted(
        &ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est))
    ));
    for i in 1..100 {
        let cmd = ctl.step(&estimate(i, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(i)));
        assert_ne!(cmd.flags & command_flag_bits::TRAJECTORY_ACTIVE, 0);
    }
    // One cycle with a fault.
    let cmd = ctl.step(
        &estimate(100, &q, &[0.0; MAX_JOINTS], dof),
        Some(&status(SafetyState::Fault, at(99))),
    );
    assert!(zero_current(&cmd));
    // Enabled again (after reset and enable): the trajectory is gone; the arm is held where it
    // is measured (never passive with power on) until the operator chooses.
    for i in 101..3000 {
        let cmd = ctl.step(&estimate(i, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(i)));
        assert_eq!(
            cmd.flags & command_flag_bits::TRAJECTORY_ACTIVE,
            0,
            "cycle {i}"
        );
        assert_eq!(ctl.mode(), ControlMode::Hold);
        assert_eq!(cmd.q_ref[..dof], q[..dof], "cycle {i}");
        assert!(cmd.qd_ref[..dof].iter().all(|v| *v == 0.0));
    }
}

#[test]
fn power_coming_on_starts_by_holding_the_measured_posture_never_passive() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let mut ctl = Controller::new(&robot, &config, PERIOD_NS, 77);
    // A raised arm, still sinking a little as the relay closes.
    let q = deg(&[80.0, 60.0, 0.0, 70.0]);
    let qd = deg(&[0.0, -3.0, 0.0, -2.0]);
    let ready = ctl.step(
        &estimate(0, &q, &qd, dof),
        Some(&status(SafetyState::Ready, at(0))),
    );
    assert!(zero_current(&ready));
    let cmd = ctl.step(&estimate(1, &q, &qd, dof), Some(&enabled(1)));
    assert_eq!(ctl.mode(), ControlMode::Hold);
    assert_eq!(cmd.q_ref[..dof], q[..dof], "held where measured");
    assert!(
        cmd.qd_ref[..dof].iter().all(|v| *v == 0.0),
        "zero speed reference"
    );
    assert!(!zero_current(&cmd), "the arm is supported");
    // Still held a second later, the reference unmoved.
    let mut last = cmd;
    for i in 2..1000 {
        last = ctl.step(&estimate(i, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(i)));
    }
    assert_eq!(last.q_ref[..dof], q[..dof]);
    assert_eq!(ctl.mode(), ControlMode::Hold);
}

#[test]
fn a_gap_in_the_estimates_drops_to_passive_instead_of_jumping_along_the_trajectory() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    let target = deg(&[90.0, 30.0, 0.0, 45.0]);
    assert!(accepted(
        &ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est))
    ));
    ctl.step(&estimate(1, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(1)));
    // The estimator stalls for 500 ms.
    let cmd = ctl.step(
        &estimate(501, &q, &[0.0; MAX_JOINTS], dof),
        Some(&enabled(501)),
    );
    assert!(zero_current(&cmd));
    assert_eq!(ctl.mode(), ControlMode::Passive);
    // A new time base (time going back for good, e.g. a restarted plant) is no better: after
    // the stale samples that are dropped (see tests::safety), passive.
    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))
    ));
    for i in 1..=10 {
        ctl.step(&estimate(i, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(i)));
    }
    let mut cmd = Command::zeroed();
    for k in 0..3 {
        let mut e = estimate(11 + k, &q, &[0.0; MAX_JOINTS], dof);
        e.header.t_ns = at(5 + k);
        cmd = ctl.step(&e, Some(&enabled(5 + k)));
    }
    assert!(zero_current(&cmd));
    assert_eq!(ctl.mode(), ControlMode::Passive);
}

// --- requests -----------------------------------------------------------------------------------

#[test]
fn requests_are_checked() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let soft_max = config.resolved_soft_rom_max(&robot);
    let soft_min = config.resolved_soft_rom_min(&robot);

    // Before any step nothing may start motion, but passive is always fine.
    let mut fresh = Controller::new(&robot, &config, PERIOD_NS, 1);
    let est = estimate(0, &q, &[0.0; MAX_JOINTS], dof);
    assert_refused(
        &fresh.handle_request(&set_mode(ControlMode::Hold), Some(&est)),
        RejectReason::NotEnabled,
    );
    assert_refused(
        &fresh.handle_request(&move_to(&q, 1.0, dof), Some(&est)),
        RejectReason::NotEnabled,
    );
    assert!(accepted(
        &fresh.handle_request(&set_mode(ControlMode::Passive), None)
    ));
    // Not allowed (Ready): refused; passive accepted.
    fresh.step(&est, Some(&status(SafetyState::Ready, at(0))));
    assert_refused(
        &fresh.handle_request(&set_mode(ControlMode::Transparent), Some(&est)),
        RejectReason::NotEnabled,
    );
    assert!(accepted(
        &fresh.handle_request(&set_mode(ControlMode::Passive), Some(&est))
    ));

    let (mut ctl, est) = enabled_controller(&robot, &config, &q);
    // Outside the soft ROM, above and below, names the joint.
    for j in 0..dof {
        let mut target = q;
        target[j] = soft_max[j] + 0.01;
        let resp = ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est));
        assert_refused(&resp, RejectReason::OutOfRange);
        assert_eq!(resp.joint, j as u32);
        target[j] = soft_min[j] - 0.01;
        let resp = ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est));
        assert_refused(&resp, RejectReason::OutOfRange);
        assert_eq!(resp.joint, j as u32);
    }
    // Robot ROM itself is outside the soft ROM (margin).
    let mut target = q;
    target[0] = robot.joints[0].limits.rom_max;
    assert_refused(
        &ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est)),
        RejectReason::OutOfRange,
    );
    // Non-finite values, wrong joint count, bad durations, unknown kinds and modes.
    let mut nan_target = q;
    nan_target[2] = f64::NAN;
    assert_refused(
        &ctl.handle_request(&move_to(&nan_target, 2.0, dof), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, f64::NAN, dof), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, f64::INFINITY, dof), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, -1.0, dof), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, 0.01, dof), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, 1e6, dof), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, 2.0, dof - 1), Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, 2.0, MAX_JOINTS + 1), Some(&est)),
        RejectReason::InvalidRequest,
    );
    let mut passive_move = move_to(&q, 2.0, dof);
    passive_move.mode = ControlMode::Hold.as_u32();
    assert_refused(
        &ctl.handle_request(&passive_move, Some(&est)),
        RejectReason::InvalidRequest,
    );
    assert_refused(
        &ctl.handle_request(&set_mode(ControlMode::Trajectory), Some(&est)),
        RejectReason::InvalidRequest,
    );
    let unknown_mode = ControllerRequest {
        kind: controller_kind::SET_MODE,
        mode: 42,
        ..Default::default()
    };
    assert_refused(
        &ctl.handle_request(&unknown_mode, Some(&est)),
        RejectReason::InvalidRequest,
    );
    let unknown_kind = ControllerRequest {
        kind: 0,
        ..Default::default()
    };
    assert_refused(
        &ctl.handle_request(&unknown_kind, Some(&est)),
        RejectReason::InvalidRequest,
    );
    // Faster than the therapy speed: 90 deg in 0.5 s on the arm elevation (peak 337 deg/s).
    let mut fast = q;
    fast[0] = q[0] + 90f64.to_radians().min(soft_max[0] - q[0] - 0.01);
    let resp = ctl.handle_request(&move_to(&fast, 0.5, dof), Some(&est));
    assert_refused(&resp, RejectReason::OutOfRange);
    assert_eq!(resp.joint, 0);
    // Not referenced / no estimate yet.
    let mut unref = est;
    unref.referenced = 0;
    assert_refused(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&unref)),
        RejectReason::NotReferenced,
    );
    assert_refused(
        &ctl.handle_request(&move_to(&q, 2.0, dof), None),
        RejectReason::NotReferenced,
    );
    // None of that changed anything: still holding where power came on.
    assert_eq!(ctl.mode(), ControlMode::Hold);
    // A valid request is accepted and reports its duration and mode.
    let resp = ctl.handle_request(
        &move_to(&deg(&[70.0, 30.0, 0.0, 45.0]), 2.0, dof),
        Some(&est),
    );
    assert!(accepted(&resp));
    assert_eq!(resp.duration_s, 2.0);
    assert_eq!(resp.mode, ControlMode::Trajectory.as_u32());
    assert_eq!(resp.joint, NO_JOINT);
    // Passive with power on and the arm raised would drop it: refused, mid-move too.
    let resp = ctl.handle_request(&set_mode(ControlMode::Passive), Some(&est));
    assert_eq!(resp.reason, RejectReason::NotAtRest.as_u32());
    assert_eq!(ctl.mode(), ControlMode::Trajectory);
}

fn rest_posture(robot: &Robot) -> JointArray {
    let mut q = [0.0; MAX_JOINTS];
    for (j, joint) in robot.joints.iter().enumerate() {
        q[j] = joint.limits.rest;
    }
    q
}

#[test]
fn passive_with_power_on_is_accepted_only_at_rest_in_the_rest_posture() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    // Raised (100 deg elevation, 70 deg elbow): refused with a reason.
    let (mut ctl, est) = enabled_controller(&robot, &config, &deg(&[100.0, 0.0, 0.0, 70.0]));
    let resp = ctl.handle_request(&set_mode(ControlMode::Passive), Some(&est));
    assert_eq!(
        (resp.accepted, resp.reason),
        (0, RejectReason::NotAtRest.as_u32())
    );
    // In the rest posture but moving: refused.
    let rest = rest_posture(&robot);
    let (mut ctl, _) = enabled_controller(&robot, &config, &rest);
    let moving = estimate(0, &rest, &[0.5; MAX_JOINTS], dof);
    let resp = ctl.handle_request(&set_mode(ControlMode::Passive), Some(&moving));
    assert_eq!(resp.reason, RejectReason::NotAtRest.as_u32());
    // At rest in the rest posture: accepted.
    let (mut ctl, est) = enabled_controller(&robot, &config, &rest);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Passive), Some(&est))
    ));
    // With the relay open passive is always accepted (nothing is driven anyway).
    let mut ctl = Controller::new(&robot, &config, PERIOD_NS, 77);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Passive), None)
    ));
}

#[test]
fn lowering_moves_to_the_rest_posture_within_the_therapy_speed_and_a_hold_resumes() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let raised = deg(&[100.0, 0.0, 0.0, 70.0]);
    let (mut ctl, est) = enabled_controller(&robot, &config, &raised);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))
    ));
    // A pause: Stopping, then Holding; the hold keeps the posture, and Enabled resumes it.
    for (i, state) in [
        (1, SafetyState::Stopping),
        (2, SafetyState::Holding),
        (3, SafetyState::Enabled),
    ] {
        let cmd = ctl.step(
            &estimate(i, &raised, &[0.0; MAX_JOINTS], dof),
            Some(&status(state, at(i - 1))),
        );
        assert_eq!(cmd.mode, ControlMode::Hold.as_u32(), "{state}");
        for j in 0..dof {
            assert!((cmd.q_ref[j] - raised[j]).abs() < 1e-6, "{state} joint {j}");
        }
        assert!(
            !zero_current(&cmd),
            "{state}: the held arm keeps its current"
        );
    }
    // Lowering: the reference runs to the rest posture, never faster than therapy speed.
    let rest = rest_posture(&robot);
    let mut peak = [0.0f64; MAX_JOINTS];
    let mut last = None;
    for i in 4..40_000u64 {
        let cmd = ctl.step(
            &estimate(i, &raised, &[0.0; MAX_JOINTS], dof),
            Some(&status(SafetyState::Lowering, at(i - 1))),
        );
        assert_eq!(cmd.mode, ControlMode::Trajectory.as_u32());
        for j in 0..dof {
            peak[j] = peak[j].max(cmd.qd_ref[j].abs());
        }
        last = Some(cmd);
    }
    let last = last.unwrap();
    for j in 0..dof {
        assert!(
            (last.q_ref[j] - rest[j]).abs() < 1e-6,
            "joint {j} not at rest"
        );
        assert!(peak[j] <= robot.joints[j].limits.therapy_speed * (1.0 + 1e-9));
    }
    assert!(peak[0] > 0.0);
}

#[test]
fn a_lowering_paused_by_the_supervisor_stops_and_holds_instead_of_running_on() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let raised = deg(&[100.0, 0.0, 0.0, 70.0]);
    let (mut ctl, _) = enabled_controller(&robot, &config, &raised);
    let mut i = 1;
    let mut q_ref = [0.0; MAX_JOINTS];
    // Two seconds of lowering, the estimate following the reference.
    let mut est = estimate(i, &raised, &[0.0; MAX_JOINTS], dof);
    while i < 2000 {
        let cmd = ctl.step(&est, Some(&status(SafetyState::Lowering, at(i - 1))));
        q_ref = cmd.q_ref;
        i += 1;
        est = estimate(i, &cmd.q_ref, &cmd.qd_ref, dof);
    }
    assert!(raised[0] - q_ref[0] > 0.1, "the lowering moved");
    // The dead-man let go: Stopping, then Holding. The reference decelerates and stays.
    let mut held = None;
    while i < 4000 {
        let state = if i < 2150 {
            SafetyState::Stopping
        } else {
            SafetyState::Holding
        };
        let cmd = ctl.step(&est, Some(&status(state, at(i - 1))));
        assert_eq!(cmd.mode, ControlMode::Hold.as_u32(), "cycle {i}");
        assert!(
            !zero_current(&cmd),
            "cycle {i}: the paused arm keeps its current"
        );
        if i >= 2500 {
            let h = *held.get_or_insert(cmd.q_ref);
            for j in 0..dof {
                assert!(
                    (cmd.q_ref[j] - h[j]).abs() < 1e-9,
                    "cycle {i} joint {j} moves"
                );
            }
        }
        i += 1;
        est = estimate(i, &cmd.q_ref, &cmd.qd_ref, dof);
    }
    let h = held.expect("held");
    assert!(
        (h[0] - q_ref[0]).abs() < 5.0 * std::f64::consts::PI / 180.0,
        "the stop ends within a few degrees of where the lowering was paused"
    );
}

#[test]
fn automatic_duration_keeps_every_joint_within_the_speed_fraction() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let targets = [
        deg(&[110.0, 30.0, 0.0, 45.0]),
        deg(&[70.0, 100.0, 60.0, 100.0]),
        deg(&[61.0, 30.0, 0.0, 45.0]),
    ];
    for target in targets {
        let (mut ctl, est) = enabled_controller(&robot, &config, &q);
        let resp = ctl.handle_request(&move_to(&target, 0.0, dof), Some(&est));
        assert!(accepted(&resp));
        let t = resp.duration_s;
        let mut limiting = 0.0f64;
        for j in 0..dof {
            let peak = 1.875 * (target[j] - q[j]).abs() / t;
            let limit = config.trajectory_speed_fraction * robot.joints[j].limits.therapy_speed;
            assert!(peak <= limit * (1.0 + 1e-9), "joint {j}: {peak} > {limit}");
            limiting = limiting.max(peak / limit);
        }
        // The duration is the shortest that fits (or the minimum duration).
        assert!(
            (limiting - 1.0).abs() < 1e-9 || (t - config.trajectory_min_duration_s).abs() < 1e-12,
            "duration {t} s is longer than needed ({limiting})"
        );
        // Follow the reference and check the speed limit on it.
        let mut peak_seen = [0.0f64; MAX_JOINTS];
        let mut i = 1;
        loop {
            let cmd = ctl.step(&estimate(i, &q, &[0.0; MAX_JOINTS], dof), Some(&enabled(i)));
            for j in 0..dof {
                peak_seen[j] = peak_seen[j].max(cmd.qd_ref[j].abs());
            }
            if cmd.flags & command_flag_bits::TRAJECTORY_ACTIVE == 0 {
                assert!(
                    i as f64 * 1e-3 >= t - 2e-3,
                    "ended at {i} ms, duration {t} s"
                );
                for j in 0..dof {
                    assert!((cmd.q_ref[j] - target[j]).abs() < 1e-12);
                    assert_eq!(cmd.qd_ref[j], 0.0);
                }
                break;
            }
            i += 1;
        }
        for j in 0..dof {
            let limit = config.trajectory_speed_fraction * robot.joints[j].limits.therapy_speed;
            assert!(peak_seen[j] <= limit * (1.0 + 1e-6), "joint {j}");
        }
        // The trajectory ends holding the target, still in trajectory mode.
        assert_eq!(ctl.mode(), ControlMode::Trajectory);
    }
}

// --- output limits -------------------------------------------------------------------------------

/// Deterministic random inputs (splitmix64).
struct Rng(SplitMix64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    fn uniform(&mut self) -> f64 {
        self.0.uniform()
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }
    /// A usually ordinary, sometimes absurd value.
    fn wild(&mut self, lo: f64, hi: f64) -> f64 {
        const ABSURD: [f64; 6] = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e300,
            -1e300,
            0.0,
        ];
        if self.chance(0.03) {
            ABSURD[(self.next_u64() % 6) as usize]
        } else {
            self.range(lo, hi)
        }
    }
}

#[test]
fn outputs_stay_finite_and_within_the_limits_for_random_inputs() {
    let robot = armin_with_patient();
    let mut config = ControllerConfig::default();
    // A lower torque limit on one joint, to check that it is the one applied.
    let mut max_torque = config.resolved_max_torque(&robot);
    max_torque[1] = 5.0;
    config.max_torque_nm = Some(max_torque.clone());
    let dof = robot.dof();
    let mut ctl = Controller::new(&robot, &config, PERIOD_NS, 1);
    let mut rng = Rng(SplitMix64::new(2024));
    let mut latest: Option<Estimate> = None;
    let mut moving_cycles = 0;
    let mut i = 0u64;
    // The arm wanders through (and a little beyond) its range; now and then a value is absurd.
    let mut walk = home();
    for _ in 0..30_000 {
        i += if rng.chance(0.002) {
            rng.next_u64() % 20
        } else {
            1
        };
        let mut q = [0.0; MAX_JOINTS];
        let mut qd = [0.0; MAX_JOINTS];
        for j in 0..dof {
            let l = &robot.joints[j].limits;
            walk[j] = (walk[j] + rng.range(-0.01, 0.01)).clamp(l.rom_min - 0.1, l.rom_max + 0.1);
            q[j] = if rng.chance(0.005) {
                rng.wild(-1e3, 1e3)
            } else {
                walk[j]
            };
            qd[j] = if rng.chance(0.005) {
                rng.wild(-1e3, 1e3)
            } else {
                rng.range(-3.0, 3.0)
            };
        }
        let mut est = estimate(i, &q, &qd, dof);
        if rng.chance(0.002) {
            est.referenced = 0;
        }
        if rng.chance(0.002) {
            est.n_joints = (rng.next_u64() % 10) as u32;
        }
        if rng.chance(0.02) {
            let mut req = ControllerRequest {
                kind: if rng.chance(0.95) {
                    1 + (rng.next_u64() % 3) as u32
                } else {
                    (rng.next_u64() % 9) as u32
                },
                mode: if rng.chance(0.95) {
                    (rng.next_u64() % 5) as u32
                } else {
                    rng.next_u64() as u32
                },
                n_joints: if rng.chance(0.95) {
                    dof as u32
                } else {
                    (rng.next_u64() % 10) as u32
                },
                _reserved: 0,
                duration_s: if rng.chance(0.5) {
                    0.0
                } else {
                    rng.wild(0.0, 5.0)
                },
                target: [0.0; MAX_JOINTS],
            };
            for j in 0..dof {
                let l = &robot.joints[j].limits;
                req.target[j] = rng.wild(l.rom_min, l.rom_max);
            }
            let resp = ctl.handle_request(&req, latest.as_ref());
            assert!(resp.duration_s.is_finite());
        }
        let st = if rng.chance(0.003) {
            None
        } else {
            let mut s = status(SafetyState::Enabled, at(i.saturating_sub(1)));
            if rng.chance(0.003) {
                s.state = (rng.next_u64() % 7) as u32;
            }
            if rng.chance(0.002) {
                s.relay_closed = 0;
            }
            Some(s)
        };
        let cmd = ctl.step(&est, st.as_ref());
        latest = Some(est);
        let allows = st.is_some_and(|s| s.allows_motion());
        for j in 0..MAX_JOINTS {
            for v in [
                cmd.current_a[j],
                cmd.torque_nm[j],
                cmd.q_ref[j],
                cmd.qd_ref[j],
            ] {
                assert!(v.is_finite(), "cycle {i}: {cmd:?}");
            }
            if j >= dof {
                assert_eq!(cmd.current_a[j], 0.0);
                continue;
            }
            let limit = robot.joints[j].actuator.current_limit_a;
            assert!(
                cmd.current_a[j].abs() <= limit,
                "cycle {i} joint {j}: {} A",
                cmd.current_a[j]
            );
            assert!(
                cmd.torque_nm[j].abs() <= max_torque[j] + 1e-9,
                "cycle {i} joint {j}"
            );
        }
        if !allows {
            assert!(
                zero_current(&cmd),
                "cycle {i}: current without a status allowing motion"
            );
        }
        if !zero_current(&cmd) {
            moving_cycles += 1;
        }
    }
    // The random walk must actually have driven the arm for the test to mean anything.
    assert!(
        moving_cycles > 3_000,
        "only {moving_cycles} cycles with current"
    );
}

// --- closed loop against the model -----------------------------------------------------------

/// The robot model integrated as a plant: rigid body + spring + friction, a one-cycle
/// transport delay on the current, quantised encoders and the estimator's velocity filter.
struct Plant {
    robot: Robot,
    q: JointArray,
    qd: JointArray,
    /// Current commanded in the previous cycle (applied in this one).
    pending_current: JointArray,
    /// Estimator-like velocity: filtered difference of the quantised position.
    q_meas_prev: JointArray,
    /// First and second stage of the velocity filter.
    qd_stage1: JointArray,
    qd_filtered: JointArray,
}

impl Plant {
    fn new(robot: &Robot, q: &JointArray) -> Self {
        let q_meas = Self::quantise(robot, q);
        Self {
            robot: robot.clone(),
            q: *q,
            qd: [0.0; MAX_JOINTS],
            pending_current: [0.0; MAX_JOINTS],
            q_meas_prev: q_meas,
            qd_stage1: [0.0; MAX_JOINTS],
            qd_filtered: [0.0; MAX_JOINTS],
        }
    }

    fn quantise(robot: &Robot, q: &JointArray) -> JointArray {
        let mut out = [0.0; MAX_JOINTS];
        for (j, joint) in robot.joints.iter().enumerate() {
            let step = joint.rad_per_count();
            out[j] = (q[j] / step).round() * step;
        }
        out
    }

    /// What the estimator would report at sample `i`.
    fn estimate(&mut self, i: u64) -> Estimate {
        let dof = self.robot.dof();
        let q_meas = Self::quantise(&self.robot, &self.q);
        // Two 40 Hz first-order stages, as the estimator's default.
        let alpha = 1.0 - (-2.0 * core::f64::consts::PI * 40.0 * 1e-3f64).exp();
        for j in 0..dof {
            let raw = (q_meas[j] - self.q_meas_prev[j]) / 1e-3;
            self.qd_stage1[j] += alpha * (raw - self.qd_stage1[j]);
            self.qd_filtered[j] += alpha * (self.qd_stage1[j] - self.qd_filtered[j]);
        }
        self.q_meas_prev = q_meas;
        estimate(i, &q_meas, &self.qd_filtered, dof)
    }

    /// Advances 1 ms with the current of the previous command and an external torque.
    fn advance(&mut self, cmd: &Command, external: &JointArray) {
        let dof = self.robot.dof();
        let current = self.pending_current;
        self.pending_current = cmd.current_a;
        // 0.25 ms steps: the plant's friction (smoothed over 0.01 rad/s) and the stiffest
        // joint stay well inside the stability of semi-implicit Euler.
        const SUBSTEPS: usize = 4;
        let dt = 1e-3 / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            let spring = self.robot.spring_torque(&self.q);
            let friction = self.robot.friction_torque(&self.qd, 0.01);
            let mut tau = [0.0; MAX_JOINTS];
            for j in 0..dof {
                let motor = current[j] * self.robot.joints[j].actuator.torque_per_amp();
                tau[j] = motor + spring[j] - friction[j] + external[j];
            }
            let qdd = self.robot.forward_dynamics(&self.q, &self.qd, &tau);
            for j in 0..dof {
                self.qd[j] += qdd[j] * dt;
                self.q[j] += self.qd[j] * dt;
            }
        }
    }
}

/// Runs `ctl` in closed loop from cycle `from` for `cycles`, with `external` torque; returns
/// the per-joint RMS and maximum of q_ref - q_true over the run (rad) and the last command.
fn run_closed_loop(
    ctl: &mut Controller,
    plant: &mut Plant,
    from: u64,
    cycles: u64,
    external: &JointArray,
) -> (JointArray, JointArray, Command) {
    let dof = plant.robot.dof();
    let mut sum_sq = [0.0; MAX_JOINTS];
    let mut max_err = [0.0f64; MAX_JOINTS];
    let mut cmd = Command::zeroed();
    for i in from..from + cycles {
        let est = plant.estimate(i);
        cmd = ctl.step(&est, Some(&enabled(i)));
        for j in 0..dof {
            let e = cmd.q_ref[j] - plant.q[j];
            sum_sq[j] += e * e;
            max_err[j] = max_err[j].max(e.abs());
        }
        plant.advance(&cmd, external);
    }
    let mut rms = [0.0; MAX_JOINTS];
    for j in 0..dof {
        rms[j] = (sum_sq[j] / cycles as f64).sqrt();
    }
    (rms, max_err, cmd)
}

/// Controller and plant at rest at `q`, holding, after 500 cycles.
fn holding_at(
    robot: &Robot,
    config: &ControllerConfig,
    q: &JointArray,
) -> (Controller, Plant, u64) {
    holding_at_with_plant(robot, robot, config, q)
}

/// As [`holding_at`], with a plant that differs from the controller's model.
fn holding_at_with_plant(
    robot: &Robot,
    plant_robot: &Robot,
    config: &ControllerConfig,
    q: &JointArray,
) -> (Controller, Plant, u64) {
    let mut ctl = Controller::new(robot, config, PERIOD_NS, 1);
    let mut plant = Plant::new(plant_robot, q);
    let est = plant.estimate(0);
    let cmd = ctl.step(&est, Some(&enabled(0)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))
    ));
    let (_, max_err, _) = run_closed_loop(&mut ctl, &mut plant, 1, 500, &[0.0; MAX_JOINTS]);
    for (j, e) in max_err.iter().enumerate().take(robot.dof()) {
        assert!(
            *e < 0.5f64.to_radians(),
            "joint {j} sagged {e} rad when hold began"
        );
    }
    (ctl, plant, 501)
}

fn assert_tracks(
    robot: &Robot,
    plant_robot: &Robot,
    config: &ControllerConfig,
    start: &JointArray,
    target: &JointArray,
    duration_s: f64,
) -> JointArray {
    let dof = robot.dof();
    let (mut ctl, mut plant, i) = holding_at_with_plant(robot, plant_robot, config, start);
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    let resp = ctl.handle_request(&move_to(target, duration_s, dof), Some(&est));
    assert!(accepted(&resp), "{resp:?}");
    let cycles = (duration_s * 1000.0) as u64 + 500;
    let (rms, max_err, last) =
        run_closed_loop(&mut ctl, &mut plant, i + 1, cycles, &[0.0; MAX_JOINTS]);
    let rms_deg: Vec<f64> = rms[..dof].iter().map(|r| r.to_degrees()).collect();
    let max_deg: Vec<f64> = max_err[..dof].iter().map(|r| r.to_degrees()).collect();
    let start_deg: Vec<f64> = start[..dof].iter().map(|r| r.to_degrees()).collect();
    let target_deg: Vec<f64> = target[..dof].iter().map(|r| r.to_degrees()).collect();
    println!(
        "tracking {start_deg:.0?} -> {target_deg:.0?} deg in {duration_s} s: \
         RMS {rms_deg:.4?} deg, max {max_deg:.4?} deg"
    );
    for j in 0..dof {
        assert!(
            rms_deg[j] <= 0.5,
            "joint {j}: RMS tracking error {} deg",
            rms_deg[j]
        );
        assert!(
            (plant.q[j] - target[j]).abs() < 0.2f64.to_radians(),
            "joint {j} did not arrive"
        );
        let limit = robot.joints[j].actuator.current_limit_a;
        assert!(last.current_a[j].abs() <= limit);
    }
    assert_eq!(last.flags & command_flag_bits::TRAJECTORY_ACTIVE, 0);
    rms
}

#[test]
fn closed_loop_arm_elevation_move_tracks_within_half_a_degree_rms() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    assert_tracks(
        &robot,
        &robot,
        &config,
        &deg(&[60.0, 30.0, 0.0, 45.0]),
        &deg(&[110.0, 30.0, 0.0, 45.0]),
        2.5,
    );
}

#[test]
fn closed_loop_all_joint_move_tracks_within_half_a_degree_rms() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    // Every joint at once, near its therapy speed: the hardest case for the feedforward.
    assert_tracks(
        &robot,
        &robot,
        &config,
        &deg(&[60.0, 0.0, -40.0, 20.0]),
        &deg(&[110.0, 70.0, 60.0, 100.0]),
        2.5,
    );
}

#[test]
fn closed_loop_tracking_survives_a_plant_that_differs_from_the_model() {
    // The controller models a 1.70 m, 70 kg patient; the arm in the robot belongs to a 1.95 m,
    // 110 kg one, and the drives have 30 % more friction than identified.
    let robot = armin_with_patient();
    let mut plant_robot = armin().with_patient(&Patient {
        height_m: 1.95,
        mass_kg: 110.0,
    });
    for joint in &mut plant_robot.joints {
        joint.friction.static_nm *= 1.3;
        joint.friction.viscous_nm_s_per_rad *= 1.3;
    }
    let config = ControllerConfig::default();
    let rms = assert_tracks(
        &robot,
        &plant_robot,
        &config,
        &deg(&[60.0, 0.0, -40.0, 20.0]),
        &deg(&[110.0, 70.0, 60.0, 100.0]),
        2.5,
    );
    // The PD has work to do now, so the error is no longer at the quantisation level.
    assert!(rms[..4].iter().any(|r| r.to_degrees() > 0.01), "{rms:?}");
}

#[test]
fn transparent_mode_holds_still_without_external_torque_and_yields_to_a_small_one() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let start = deg(&[80.0, 40.0, 10.0, 60.0]);
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &start);
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    let at_switch = plant.q;
    assert!(accepted(&ctl.handle_request(
        &set_mode(ControlMode::Transparent),
        Some(&est)
    )));
    // 3 s without any external torque: gravity is compensated, friction keeps it still.
    let (_, _, last) = run_closed_loop(&mut ctl, &mut plant, i + 1, 3000, &[0.0; MAX_JOINTS]);
    assert_eq!(last.mode, ControlMode::Transparent.as_u32());
    for j in 0..dof {
        let drift = (plant.q[j] - at_switch[j]).abs().to_degrees();
        assert!(drift < 0.5, "joint {j} drifted {drift} deg");
    }
    // A small push (1 Nm, about the size of the joint friction) on the elbow and on the arm
    // elevation moves them noticeably in its direction.
    let before = plant.q;
    let mut push = [0.0; MAX_JOINTS];
    push[0] = 1.0;
    push[3] = -1.0;
    run_closed_loop(&mut ctl, &mut plant, i + 3001, 500, &push);
    let moved_0 = (plant.q[0] - before[0]).to_degrees();
    let moved_3 = (plant.q[3] - before[3]).to_degrees();
    println!(
        "transparent: 1 Nm for 0.5 s moved joint 0 by {moved_0:.2} deg, joint 3 by {moved_3:.2} deg"
    );
    assert!(moved_0 > 2.0, "arm elevation moved {moved_0} deg");
    assert!(moved_3 < -2.0, "elbow moved {moved_3} deg");
    // Once the push stops, the arm comes to rest again (no drift, no runaway).
    run_closed_loop(&mut ctl, &mut plant, i + 3501, 1000, &[0.0; MAX_JOINTS]);
    let settled = plant.q;
    run_closed_loop(&mut ctl, &mut plant, i + 4501, 1000, &[0.0; MAX_JOINTS]);
    for j in 0..dof {
        let drift = (plant.q[j] - settled[j]).abs().to_degrees();
        assert!(drift < 0.5, "joint {j} drifted {drift} deg after the push");
    }
}

#[test]
fn transparent_mode_holds_the_patient_at_the_soft_limit() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let soft_max = config.resolved_soft_rom_max(&robot);
    let mut start = deg(&[80.0, 40.0, 10.0, 60.0]);
    start[3] = soft_max[3] - 0.05;
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &start);
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    assert!(accepted(&ctl.handle_request(
        &set_mode(ControlMode::Transparent),
        Some(&est)
    )));
    // The patient pushes the elbow towards flexion with 5 Nm for 2 s.
    let mut push = [0.0; MAX_JOINTS];
    push[3] = 5.0;
    let (_, _, last) = run_closed_loop(&mut ctl, &mut plant, i + 1, 2000, &push);
    let beyond = (plant.q[3] - soft_max[3]).to_degrees();
    println!("transparent wall: 5 Nm holds the elbow {beyond:.2} deg beyond the soft limit");
    assert!(
        beyond > 0.0 && beyond < 2.0,
        "{beyond} deg beyond the soft limit"
    );
    assert_ne!(last.flags & command_flag_bits::AT_SOFT_LIMIT, 0);
    assert_eq!(last.q_ref[3], soft_max[3]);
    // It stays inside the robot's ROM, so the supervisor's hard check is never needed.
    assert!(plant.q[3] < robot.joints[3].limits.rom_max);
}

#[test]
fn category_1_stop_decelerates_to_rest_and_holds() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &deg(&[60.0, 30.0, 0.0, 45.0]));
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    let target = deg(&[110.0, 30.0, 0.0, 45.0]);
    assert!(accepted(
        &ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est))
    ));
    // Half way, at peak speed, the dead-man is released: the supervisor says Stopping.
    let (_, _, mid) = run_closed_loop(&mut ctl, &mut plant, i + 1, 1000, &[0.0; MAX_JOINTS]);
    assert!(mid.qd_ref[0] > 0.5);
    let decel = config.resolved_stop_deceleration(&robot)[0];
    let v0 = mid.qd_ref[0];
    let mut stopped_at = None;
    let mut last_speed = v0;
    for k in 0..300u64 {
        let n = i + 1001 + k;
        let est = plant.estimate(n);
        let cmd = ctl.step(&est, Some(&status(SafetyState::Stopping, at(n - 1))));
        assert_ne!(cmd.flags & command_flag_bits::STOPPING, 0);
        assert_eq!(cmd.flags & command_flag_bits::TRAJECTORY_ACTIVE, 0);
        assert_eq!(ctl.mode(), ControlMode::Hold);
        // The reference speed falls at the configured rate, never rises.
        assert!(cmd.qd_ref[0] <= last_speed + 1e-12);
        assert!(cmd.qd_ref[0] >= v0 - decel * (k as f64 + 1.0) * 1e-3 - 1e-9);
        last_speed = cmd.qd_ref[0];
        if cmd.qd_ref[0] == 0.0 && stopped_at.is_none() {
            stopped_at = Some(k);
        }
        plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    }
    let k = stopped_at.unwrap();
    let expected = (v0 / decel * 1000.0).ceil() as u64;
    assert!(
        k <= expected + 1,
        "reference at rest after {k} ms, expected ~{expected}"
    );
    assert!(
        plant.qd[0].abs() < 0.01,
        "the arm itself is at rest: {} rad/s",
        plant.qd[0]
    );
    // During Stopping nothing new may start; passive is still accepted.
    let est = plant.estimate(i + 1400);
    assert_refused(
        &ctl.handle_request(&move_to(&target, 2.0, dof), Some(&est)),
        RejectReason::NotEnabled,
    );
    // Relay opens at the end of the stop: zero and passive.
    let cmd = ctl.step(&est, Some(&status(SafetyState::Ready, at(i + 1399))));
    assert!(zero_current(&cmd));
    assert_eq!(ctl.mode(), ControlMode::Passive);
}

#[test]
fn stop_request_decelerates_a_move_and_holds() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &deg(&[60.0, 30.0, 0.0, 45.0]));
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    assert!(accepted(&ctl.handle_request(
        &move_to(&deg(&[110.0, 30.0, 0.0, 45.0]), 2.0, dof),
        Some(&est)
    )));
    run_closed_loop(&mut ctl, &mut plant, i + 1, 800, &[0.0; MAX_JOINTS]);
    let est = plant.estimate(i + 801);
    let stop = ControllerRequest {
        kind: controller_kind::STOP,
        ..Default::default()
    };
    assert!(accepted(&ctl.handle_request(&stop, Some(&est))));
    assert_eq!(ctl.mode(), ControlMode::Hold);
    let (rms, _, last) = run_closed_loop(&mut ctl, &mut plant, i + 802, 1000, &[0.0; MAX_JOINTS]);
    assert_eq!(last.qd_ref[0], 0.0);
    assert_eq!(
        last.flags & command_flag_bits::STOPPING,
        0,
        "STOPPING is for the category 1 stop"
    );
    assert!(rms[0] < 0.5f64.to_radians());
    assert!(plant.qd[0].abs() < 0.01);
}

#[test]
fn impedance_mode_yields_to_the_patient_in_proportion_to_its_stiffness() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let start = deg(&[80.0, 40.0, 10.0, 60.0]);
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &start);
    let est = plant.estimate(i);
    let cmd = ctl.step(&est, Some(&enabled(i)));
    plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Impedance), Some(&est))
    ));
    let hold_point = plant.q;
    let mut push = [0.0; MAX_JOINTS];
    push[3] = 3.0;
    let (_, _, last) = run_closed_loop(&mut ctl, &mut plant, i + 1, 2000, &push);
    assert_eq!(last.mode, ControlMode::Impedance.as_u32());
    let k = config.resolved_impedance_stiffness(&robot)[3];
    let deflection = plant.q[3] - hold_point[3];
    // Static deflection = push / K, give or take the friction the spring must overcome.
    let friction = robot.joints[3].friction.static_nm;
    assert!(
        deflection > (3.0 - friction) / k && deflection < (3.0 + friction) / k,
        "deflection {deflection}"
    );
}

#[test]
fn a_status_from_far_ahead_of_the_estimate_does_not_allow_motion() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let (mut ctl, _) = enabled_controller(&robot, &config, &home());
    // The time base went back (a restarted plant) while an old Enabled status lingers.
    let est = estimate(1, &home(), &[0.0; MAX_JOINTS], dof);
    let cmd = ctl.step(&est, Some(&status(SafetyState::Enabled, at(10_000))));
    assert!(zero_current(&cmd));
    assert_eq!(ctl.mode(), ControlMode::Passive);
    assert_refused(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est)),
        RejectReason::NotEnabled,
    );
}

#[test]
fn enabled_straight_after_a_stop_holds_the_measured_posture_instead_of_resuming() {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let (mut ctl, est) = enabled_controller(&robot, &config, &home());
    assert!(accepted(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est))
    ));
    let est = estimate(1, &home(), &[0.0; MAX_JOINTS], dof);
    let cmd = ctl.step(&est, Some(&status(SafetyState::Stopping, at(0))));
    assert_ne!(cmd.flags & command_flag_bits::STOPPING, 0);
    // The statuses in between were missed (the arm moved meanwhile); the next one says
    // Enabled with the relay closed. Zero torque would drop the raised arm, the old reference
    // would pull it back: the controller holds where the arm is now.
    let moved = deg(&[95.0, 30.0, 0.0, 70.0]);
    let est = estimate(2, &moved, &[0.0; MAX_JOINTS], dof);
    let cmd = ctl.step(&est, Some(&status(SafetyState::Enabled, at(1))));
    assert_eq!(ctl.mode(), ControlMode::Hold);
    assert!(
        !zero_current(&cmd),
        "a raised arm must not be left without torque"
    );
    assert_eq!(cmd.flags & command_flag_bits::STOPPING, 0);
    // The same current as a controller told to hold that posture.
    let (mut fresh, est0) = enabled_controller(&robot, &config, &moved);
    assert!(accepted(
        &fresh.handle_request(&set_mode(ControlMode::Hold), Some(&est0))
    ));
    let reference = fresh.step(&est, Some(&status(SafetyState::Enabled, at(1))));
    for j in 0..dof {
        assert!(
            (cmd.current_a[j] - reference.current_a[j]).abs() < 1e-6,
            "joint {j}: {} A against {} A holding the measured posture",
            cmd.current_a[j],
            reference.current_a[j]
        );
    }
}

mod safety;

#[test]
fn requests_are_judged_against_a_status_that_arrived_after_the_step() {
    // The supervisor steps on the controller's command, so its verdict for a cycle (an enable
    // accepted, a stop begun) is published after the controller's step of that cycle, and an
    // operator who saw it asks at once.
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let dof = robot.dof();
    let q = home();
    let target = deg(&[70.0, 30.0, 0.0, 45.0]);
    let mut ctl = Controller::new(&robot, &config, PERIOD_NS, 77);
    let est = estimate(0, &q, &[0.0; MAX_JOINTS], dof);
    ctl.step(&est, Some(&status(SafetyState::Ready, at(0))));
    assert_refused(
        &ctl.handle_request(&move_to(&target, 0.0, dof), Some(&est)),
        RejectReason::NotEnabled,
    );
    // Enabled for cycle 0, seen after the step of cycle 0: the move starts.
    ctl.observe_status(&status(SafetyState::Enabled, at(0)));
    let resp = ctl.handle_request(&move_to(&target, 0.0, dof), Some(&est));
    assert!(accepted(&resp), "{resp:?}");
    let cmd = ctl.step(
        &estimate(1, &q, &[0.0; MAX_JOINTS], dof),
        Some(&status(SafetyState::Enabled, at(0))),
    );
    assert_eq!(
        cmd.mode,
        ControlMode::Trajectory.as_u32(),
        "the move runs on"
    );
    // A stop begun after the step of cycle 1 refuses new motion at once.
    ctl.observe_status(&status(SafetyState::Stopping, at(1)));
    assert_refused(
        &ctl.handle_request(&set_mode(ControlMode::Hold), Some(&est)),
        RejectReason::NotEnabled,
    );

    // A status too old for the estimate stepped allows nothing, however it says Enabled.
    let mut late = Controller::new(&robot, &config, PERIOD_NS, 78);
    let est = estimate(10, &q, &[0.0; MAX_JOINTS], dof);
    late.step(&est, Some(&status(SafetyState::Ready, at(10))));
    late.observe_status(&status(SafetyState::Enabled, at(0)));
    assert_refused(
        &late.handle_request(&move_to(&target, 0.0, dof), Some(&est)),
        RejectReason::NotEnabled,
    );
    // Nor does a status seen before any step.
    let mut fresh = Controller::new(&robot, &config, PERIOD_NS, 79);
    fresh.observe_status(&status(SafetyState::Enabled, at(0)));
    assert_refused(
        &fresh.handle_request(&move_to(&target, 0.0, dof), Some(&est)),
        RejectReason::NotEnabled,
    );
}

// --- the loop (`cycle::run`) over in-memory ports ----------------------------------------------

mod controller_loop {
    use super::*;
    use crate::cycle::{ControllerPorts, ControllerShell, run};
    use ::cycle::Shell;
    use ::cycle::memory::{RecordingTx, ScriptedRx, SimClock, StopAt};
    use std::rc::Rc;

    /// Asks for hold mode once an enabled status has been seen, and keeps what it saw.
    struct Operator {
        stop: StopAt,
        asked: bool,
        answers: Vec<(u64, ControllerResponse)>,
        modes: Vec<ControlMode>,
    }

    impl Shell for Operator {
        fn stop(&self) -> bool {
            self.stop.stop()
        }
    }

    impl ControllerShell for Operator {
        fn serve_requests(
            &mut self,
            core: &mut Controller,
            last_estimate: Option<&Estimate>,
            status: Option<&SafetyStatus>,
        ) -> anyhow::Result<()> {
            let enabled = status.is_some_and(|s| s.safety_state() == Some(SafetyState::Enabled));
            if enabled && !self.asked {
                self.asked = true;
                let resp = core.handle_request(&set_mode(ControlMode::Hold), last_estimate);
                self.answers
                    .push((last_estimate.map_or(0, |e| e.header.t_ns), resp));
            }
            Ok(())
        }

        fn mode_changed(&mut self, mode: ControlMode) {
            self.modes.push(mode);
        }
    }

    /// Runs a fresh controller over the ports until `stop_at`; returns what the operator saw.
    fn run_until(
        robot: &Robot,
        clock: &Rc<SimClock>,
        ports: ControllerPorts<'_>,
        stop_at: u64,
    ) -> Operator {
        let mut core = Controller::new(robot, &ControllerConfig::default(), PERIOD_NS, 77);
        let mut operator = Operator {
            stop: StopAt::new(clock, stop_at),
            asked: false,
            answers: Vec::new(),
            modes: Vec::new(),
        };
        run(&mut core, ports, clock.as_ref(), &mut operator).unwrap();
        operator
    }

    /// The supervisor: each command it receives is answered by its status for that cycle,
    /// published before the controller serves requests (as on the machine: the supervisor
    /// steps on the command while the controller still runs).
    struct SupervisorOnCommand<'a> {
        sent: RecordingTx<Command>,
        statuses: &'a ScriptedRx<SafetyStatus>,
        enabled_from: u64,
    }

    impl ::cycle::TxPort<Command> for SupervisorOnCommand<'_> {
        fn send(&self, value: &Command) -> anyhow::Result<()> {
            self.sent.send(value)?;
            let t = value.header.t_ns;
            let state = if t >= self.enabled_from {
                SafetyState::Enabled
            } else {
                SafetyState::Ready
            };
            self.statuses.arrive_at(t + 100_000, status(state, t));
            Ok(())
        }
    }

    #[test]
    fn an_enable_published_after_the_step_is_not_refused_as_not_enabled() {
        let robot = armin_with_patient();
        let clock = SimClock::starting_at(at(0) - PERIOD_NS);
        let estimates = ScriptedRx::new(&clock);
        let statuses = ScriptedRx::new(&clock);
        for i in 0..4 {
            estimates.arrive_at(
                at(i) + 100_000,
                estimate(i, &home(), &[0.0; MAX_JOINTS], robot.dof()),
            );
        }
        let commands = SupervisorOnCommand {
            sent: RecordingTx::new(&clock),
            statuses: &statuses,
            enabled_from: at(1),
        };
        let ports = ControllerPorts {
            estimate: &estimates,
            status: &statuses,
            command: &commands,
        };
        let operator = run_until(&robot, &clock, ports, at(4));
        // The operator saw Enabled for cycle 1 right after the controller's step of cycle 1,
        // whose own status (cycle 0's) said Ready.
        assert_eq!(operator.answers.len(), 1);
        let (judged_at, resp) = operator.answers[0];
        assert_eq!(judged_at, at(1));
        assert!(accepted(&resp), "{resp:?}");
        let sent = commands.sent.sent();
        assert_eq!(sent[1].1.mode, ControlMode::Passive.as_u32());
        // Every command says when the controller had its estimate, and when it was sent.
        for (i, (published_at, command)) in sent.iter().enumerate() {
            assert_eq!(command.header.woke_ns, at(i as u64) + 100_000);
            assert_eq!(command.header.sent_ns, *published_at);
        }
        assert_eq!(
            sent[2].1.mode,
            ControlMode::Hold.as_u32(),
            "held from cycle 2"
        );
    }

    #[test]
    fn one_command_per_estimate_then_requests_judged_against_that_estimate() {
        let robot = armin_with_patient();
        let clock = SimClock::starting_at(at(0) - PERIOD_NS);
        let estimates = ScriptedRx::new(&clock);
        let statuses = ScriptedRx::new(&clock);
        let commands = RecordingTx::new(&clock);
        for i in 0..4 {
            // The estimate of cycle i 100 us after its sample; the status of cycle i - 1 before.
            estimates.arrive_at(
                at(i) + 100_000,
                estimate(i, &home(), &[0.0; MAX_JOINTS], robot.dof()),
            );
            statuses.arrive_at(at(i), enabled(i));
        }
        // Cycle 4's two estimates arrive together (a descheduled controller): only the newer is
        // stepped.
        for i in 4..6 {
            estimates.arrive_at(
                at(5) + 100_000,
                estimate(i, &home(), &[0.0; MAX_JOINTS], robot.dof()),
            );
        }
        let ports = ControllerPorts {
            estimate: &estimates,
            status: &statuses,
            command: &commands,
        };
        let operator = run_until(&robot, &clock, ports, at(6));
        let sent = commands.sent();
        let stamps: Vec<u64> = sent.iter().map(|(_, c)| c.header.t_ns).collect();
        assert_eq!(stamps, [at(0), at(1), at(2), at(3), at(5)]);
        assert!(
            sent.iter()
                .all(|(when, c)| *when == c.header.t_ns + 100_000),
            "each command goes out the moment its estimate arrives"
        );
        assert_eq!(operator.answers.len(), 1);
        let (judged_at, resp) = operator.answers[0];
        assert!(accepted(&resp), "{resp:?}");
        assert_eq!(judged_at, at(0), "judged against the estimate just stepped");
        assert_eq!(operator.modes, [ControlMode::Hold]);
        assert_eq!(sent[1].1.mode, ControlMode::Hold.as_u32());
    }
}

/// A hold at `q` after a stop, with status `hold` (Holding, with or without FAULT_STOP), for
/// 3 s of plant time with `external` torque from 1 s on; returns the largest deflection per
/// joint from the hold posture before and after the push begins, and the last command.
fn hold_after_stop(hold: SafetyStatus, external: &JointArray) -> (JointArray, JointArray, Command) {
    let robot = armin_with_patient();
    let config = ControllerConfig::default();
    let q = deg(&[100.0, 30.0, 0.0, 70.0]);
    let (mut ctl, mut plant, i) = holding_at(&robot, &config, &q);
    for k in 0..50u64 {
        let est = plant.estimate(i + k);
        let cmd = ctl.step(&est, Some(&status(SafetyState::Stopping, at(i + k - 1))));
        plant.advance(&cmd, &[0.0; MAX_JOINTS]);
    }
    let start = i + 50;
    let q0 = plant.q;
    let (mut before, mut after) = ([0.0f64; MAX_JOINTS], [0.0f64; MAX_JOINTS]);
    let mut last = None;
    for k in 0..3000u64 {
        let n = start + k;
        let est = plant.estimate(n);
        let mut s = hold;
        s.header.t_ns = at(n - 1);
        let cmd = ctl.step(&est, Some(&s));
        let pushing = k >= 1000;
        plant.advance(
            &cmd,
            if pushing {
                external
            } else {
                &[0.0; MAX_JOINTS]
            },
        );
        let worst = if pushing { &mut after } else { &mut before };
        for j in 0..robot.dof() {
            worst[j] = worst[j].max((plant.q[j] - q0[j]).abs());
        }
        last = Some(cmd);
    }
    (before, after, last.unwrap())
}

#[test]
fn the_hold_of_a_fault_stop_is_compliant_and_still_supports_the_arm() {
    let mut fault_hold = status(SafetyState::Holding, 0);
    fault_hold.alarms |= alarm_bits::FAULT_STOP;
    let pause = status(SafetyState::Holding, 0);
    // A spasm: 15 Nm on the elevation, 5 Nm on the elbow.
    let mut spasm = [0.0; MAX_JOINTS];
    spasm[0] = 15.0;
    spasm[3] = 5.0;
    let (still_c, pushed_c, cmd_c) = hold_after_stop(fault_hold, &spasm);
    let (_, pushed_p, cmd_p) = hold_after_stop(pause, &spasm);
    assert_ne!(cmd_c.flags & command_flag_bits::COMPLIANT_HOLD, 0);
    assert_eq!(cmd_p.flags & command_flag_bits::COMPLIANT_HOLD, 0);
    assert_eq!(ControlMode::try_from(cmd_c.mode), Ok(ControlMode::Hold));
    // Without a push the raised arm stays where it came to rest (gravity compensated).
    for (j, d) in still_c.iter().enumerate().take(4) {
        assert!(
            d.to_degrees() < 1.0,
            "joint {j} sagged {} deg",
            d.to_degrees()
        );
    }
    // The spasm is not fought at full stiffness: it moves the compliant hold further than the
    // pause's hold, by a few degrees, within the supervisor's band.
    for j in [0, 3] {
        assert!(
            pushed_c[j] > 2.0 * pushed_p[j],
            "joint {j}: {} vs {} deg",
            pushed_c[j].to_degrees(),
            pushed_p[j].to_degrees()
        );
        assert!(
            pushed_c[j].to_degrees() < 5.0,
            "joint {j}: {} deg",
            pushed_c[j].to_degrees()
        );
    }
}
