//! Stops that never drop the patient, on the real binaries in lockstep: with the arm raised
//! (100 deg elevation, 70 deg elbow, internal rotation where gravity loads it most) a dead-man
//! release and a refused `mode passive` leave every joint within 2 deg for 10 s of plant time
//! with power on; `disable` and `exoctl rest` (with the dead-man held: released, rest is
//! refused and the arm stays held) lower the arm to the robot file's rest posture, no joint
//! faster than its therapy speed, and only then does the relay open. A hold past `max_hold_s`
//! alarms and keeps holding; after an e-stop, reset and enable wait for the arm to be still;
//! an enable needs a fresh press of the dead-man.

use std::time::Duration;

use exoctl::stack::default_bin_dir;
use integration_tests::{TestStack, run_bounded};
use ipc_types::{ControlMode, GroundTruth, RejectReason, SafetyState};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Plant time the paused or refused arm is watched for, s.
const WATCH_S: f64 = 10.0;
/// The most a paused arm may move, deg.
const MAX_PAUSE_DEVIATION_DEG: f64 = 2.0;

/// 100 deg elevation, 30 deg plane of elevation, 70 deg elbow, and the internal rotation inside
/// the controller's soft range where gravity (robot plus this deployment's patient) loads that
/// joint most: the campaign's raised posture, one definition for both.
fn raised_posture(s: &TestStack) -> Vec<f64> {
    exoctl::campaign::raised_posture(&s.deployment.loaded)
}

/// Enables, moves to the raised posture and lets the arm settle there.
fn raise(s: &mut TestStack) -> Vec<f64> {
    s.wait_state(SafetyState::Ready);
    s.enable();
    let target = raised_posture(s);
    s.start_move(&target, 3.0, "raising the arm");
    s.wait_plant(3.5);
    let truth = s.latest.truth.expect("truth");
    for (j, t) in target.iter().enumerate() {
        assert!(
            (truth.q[j] - t).abs() < 0.5 * DEG,
            "joint {j} did not arrive: {:.2} deg",
            truth.q[j] / DEG
        );
    }
    target
}

/// Largest true deviation of any joint from `from` over the recorded samples, deg.
fn max_deviation_deg(truth: &[GroundTruth], from: &[f64]) -> f64 {
    truth
        .iter()
        .flat_map(|t| {
            from.iter()
                .enumerate()
                .map(move |(j, q)| (t.q[j] - q).abs())
        })
        .fold(0.0, f64::max)
        / DEG
}

/// Watches the raised arm for [`WATCH_S`] of plant time: power on throughout, every joint
/// within [`MAX_PAUSE_DEVIATION_DEG`] of where it was.
fn assert_held(s: &mut TestStack, what: &str) {
    s.start_recording();
    let from = s.latest.truth.expect("truth").q;
    let dof = s.deployment.loaded.robot.dof();
    s.wait_plant(WATCH_S);
    let truth = &s.recorded.truth;
    assert!(
        truth.len() as f64 > 0.9 * WATCH_S * 1e9 / s.period_ns() as f64,
        "{what}: only {} samples recorded",
        truth.len()
    );
    assert!(
        truth.iter().all(GroundTruth::powered),
        "{what}: power went off while the arm was raised"
    );
    let deviation = max_deviation_deg(truth, &from[..dof]);
    assert!(
        deviation <= MAX_PAUSE_DEVIATION_DEG,
        "{what}: a joint moved {deviation:.2} deg in {WATCH_S} s"
    );
}

/// Records until the relay is open, then asserts the end of the session: the arm lowered to the
/// rest posture no faster than any joint's therapy speed, and power off only there, the
/// elevation having come down at least `min_descent_deg` under power, less what a hold may drift.
fn assert_lowered_then_relay_open(s: &mut TestStack, what: &str, min_descent_deg: f64) {
    s.wait_until("the relay open", |l| {
        l.truth.is_some_and(|t| !t.powered())
            && l.status
                .is_some_and(|st| st.safety_state() == Some(SafetyState::Ready))
    });
    let robot = &s.deployment.loaded.robot;
    let truth = &s.recorded.truth;
    let off = truth
        .iter()
        .position(|t| !t.powered())
        .expect("an unpowered sample");
    for (j, joint) in robot.joints.iter().enumerate() {
        let peak = truth[..off]
            .iter()
            .map(|t| t.qd[j].abs())
            .fold(0.0, f64::max);
        assert!(
            peak <= joint.limits.therapy_speed,
            "{what}: joint {j} at {:.1} deg/s, over its therapy speed {:.1} deg/s",
            peak / DEG,
            joint.limits.therapy_speed / DEG
        );
        let at_off = truth[off].q[j];
        assert!(
            joint.limits.in_rest_posture(at_off),
            "{what}: the relay opened with joint {j} at {:.1} deg, not at its rest posture {:.1} deg",
            at_off / DEG,
            joint.limits.rest / DEG
        );
    }
    // It moved there under power: the elevation came down before the relay opened, by at least
    // `min_descent_deg` less what a held posture may drift (a hold already within the rest
    // tolerance is not lowered further, and rose at most by that drift).
    let descent = truth[0].q[0] - truth[off].q[0];
    assert!(
        descent >= (min_descent_deg - MAX_PAUSE_DEVIATION_DEG) * DEG,
        "{what}: the arm was not lowered before the relay opened (descent {:.2} deg)",
        descent / DEG
    );
}

/// Runs exoctl on the stack's deployment: exit code and output.
fn exoctl_code(s: &TestStack, args: &[&str]) -> (Option<i32>, String) {
    let mut cmd = std::process::Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.arg("--config")
        .arg(&s.deployment.config_path)
        .args(args);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(30));
    (code, format!("{stdout}{stderr}"))
}

fn exoctl(s: &TestStack, args: &[&str]) -> String {
    let mut cmd = std::process::Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.arg("--config")
        .arg(&s.deployment.config_path)
        .args(args);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(30));
    assert_eq!(code, Some(0), "exoctl {args:?}: {stdout}{stderr}");
    format!("{stdout}{stderr}")
}

#[test]
fn a_deadman_release_holds_the_raised_arm_and_rest_lowers_it_before_the_relay_opens() {
    let mut s = TestStack::start("pause_deadman", true, &[]);
    raise(&mut s);
    s.link.deadman(false).expect("dead-man release");
    s.wait_state(SafetyState::Holding);
    assert_held(&mut s, "after the dead-man release");
    assert_eq!(s.state(), Some(SafetyState::Holding));

    // Rest with the dead-man released is refused: a lowering is a motion. The arm stays held.
    let (code, text) = exoctl_code(&s, &["rest"]);
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("rest: refused (deadman not held)"), "{text}");
    assert_held(&mut s, "after rest with the dead-man released");
    assert_eq!(s.state(), Some(SafetyState::Holding));

    // The end of the session, from the hold with the dead-man pressed: lowered under control,
    // then the relay opens.
    exoctl(&s, &["deadman", "press"]);
    s.wait_until("the dead-man held", |l| {
        l.status
            .is_some_and(|st| st.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
    });
    s.start_recording();
    let text = exoctl(&s, &["rest"]);
    assert!(text.contains("rest: accepted"), "{text}");
    assert_lowered_then_relay_open(&mut s, "exoctl rest", 40.0);
}

#[test]
fn mode_passive_with_the_arm_raised_is_refused_and_disable_lowers_it_before_the_relay_opens() {
    let mut s = TestStack::start("pause_passive", true, &[]);
    raise(&mut s);
    let r = s
        .link
        .set_mode(ControlMode::Passive)
        .expect("mode answered");
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::NotAtRest.as_u32()),
        "passive with power on and the arm raised"
    );
    assert_held(&mut s, "after the refused passive request");
    assert_eq!(s.state(), Some(SafetyState::Enabled));

    // Disable from the raised arm (dead-man still held): lowered, then the relay opens.
    s.start_recording();
    let text = exoctl(&s, &["disable"]);
    assert!(text.contains("disable: accepted"), "{text}");
    assert_lowered_then_relay_open(&mut s, "disable", 40.0);

    // In the rest posture, passive with power on is what it always was. Power comes back on
    // an arm that may still be settling from the lowering (it was at the rest posture, not
    // necessarily still): the controller rightly refuses passive until it rests, as an operator
    // would see, so wait for that first.
    s.enable();
    let limits: Vec<_> = s
        .deployment
        .loaded
        .robot
        .joints
        .iter()
        .map(|joint| joint.limits)
        .collect();
    s.wait_until("the arm at rest under power", |l| {
        l.estimate.is_some_and(|e| {
            limits
                .iter()
                .enumerate()
                .all(|(j, l)| l.at_rest(e.q[j], e.qd[j]))
        })
    });
    let r = s
        .link
        .set_mode(ControlMode::Passive)
        .expect("mode answered");
    assert_eq!(
        r.accepted, 1,
        "passive at rest refused: reason {}",
        r.reason
    );
}

#[test]
fn a_stop_while_the_arm_still_accelerates_early_in_a_move_is_not_a_fault() {
    let mut s = TestStack::start("pause_early", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    let target = raised_posture(&s);
    s.start_move(&target, 3.0, "raising the arm");
    // Early in the minimum-jerk move: moving, and still speeding up for a long while.
    s.wait_moving();
    s.start_recording();
    s.link.deadman(false).expect("dead-man release");
    s.wait_until("the hold (or a fault)", |l| {
        l.status.is_some_and(|st| {
            matches!(
                st.safety_state(),
                Some(SafetyState::Holding | SafetyState::Fault)
            )
        })
    });
    assert_eq!(
        s.state(),
        Some(SafetyState::Holding),
        "fault {:?}",
        s.latest
            .status
            .and_then(|st| ipc_types::FaultCode::try_from(st.fault).ok())
    );
    assert!(s.recorded.truth.iter().all(GroundTruth::powered));
    // The session ends from there as from any hold (a lowering needs the dead-man held).
    s.link.deadman(true).expect("dead-man press");
    s.wait_until("the dead-man held", |l| {
        l.status
            .is_some_and(|st| st.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
    });
    s.start_recording();
    let r = s.link.rest().expect("rest answered");
    assert_eq!(r.accepted, 1);
    assert_lowered_then_relay_open(&mut s, "rest after an early stop", 0.0);
}

#[test]
fn a_hold_past_max_hold_s_raises_the_alarm_and_keeps_holding() {
    let mut s = TestStack::start(
        "pause_timeout",
        true,
        &[("supervisor.max_hold_s", toml::Value::Float(2.0))],
    );
    raise(&mut s);
    s.link.deadman(false).expect("dead-man release");
    s.wait_state(SafetyState::Holding);
    // 10 s of plant time, five times the longest hold: nothing moves, power stays on.
    assert_held(&mut s, "past max_hold_s");
    let st = s.latest.status.expect("status");
    assert_eq!(st.safety_state(), Some(SafetyState::Holding));
    assert_ne!(
        st.alarms & ipc_types::alarm_bits::HOLD_TIMEOUT,
        0,
        "the alarm"
    );
    let text = exoctl(&s, &["status"]);
    assert!(text.contains("HOLD TIMEOUT"), "{text}");
}

#[test]
fn reset_and_enable_during_the_fall_after_an_estop_are_refused_until_the_arm_is_still() {
    let mut s = TestStack::start("pause_estop", true, &[]);
    raise(&mut s);
    s.link.estop(true).expect("e-stop press");
    s.wait_state(SafetyState::Fault);
    s.link.estop(false).expect("e-stop release");
    // The unpowered arm sinks: a reset now is refused, naming the moving joint.
    s.wait_until("the arm falling", |l| {
        l.truth
            .is_some_and(|t| t.qd.iter().any(|v| v.abs() > 10.0 * DEG))
    });
    let r = s.link.reset().expect("reset answered");
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::JointMoving.as_u32()),
        "reset during the fall: {r:?}"
    );
    assert!(r.value.abs() > 0.035, "the speed named: {r:?}");
    let (code, text) = exoctl_code(&s, &["reset"]);
    assert!(
        code == Some(2) && text.contains("joint moving,") && text.contains("deg/s"),
        "{text}"
    );
    let r = s.link.enable().expect("enable answered");
    assert_eq!(r.accepted, 0, "enable during the fall");
    // Accepted once the arm has been still for the settle time.
    let mut accepted_at = None;
    for _ in 0..2_000 {
        s.poll();
        let r = s.link.reset().expect("reset answered");
        if r.accepted == 1 {
            accepted_at = s.latest.truth;
            break;
        }
        assert_eq!(r.reason, RejectReason::JointMoving.as_u32(), "{r:?}");
        s.wait_plant(0.02);
    }
    let truth = accepted_at.expect("reset accepted once the arm was still");
    assert!(
        truth.qd.iter().all(|v| v.abs() < 3.0 * DEG),
        "reset accepted with the arm moving: {:?}",
        truth.qd
    );
    s.enable();
    let truth = s.latest.truth.expect("truth");
    assert!(truth.qd.iter().all(|v| v.abs() < 3.0 * DEG));
}

#[test]
fn an_enable_without_a_fresh_press_of_the_deadman_is_refused() {
    let mut s = TestStack::start("pause_press", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    let r = s.link.disable().expect("disable answered");
    assert_eq!(r.accepted, 1);
    s.wait_state(SafetyState::Ready);
    // The dead-man held throughout since that enable: no new press.
    assert_ne!(
        s.latest.status.expect("status").inputs & ipc_types::input_bits::DEADMAN_HELD,
        0
    );
    let r = s.link.enable().expect("enable answered");
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::DeadmanNotPressed.as_u32())
    );
    s.wait_plant(0.2);
    assert!(
        !s.latest.truth.expect("truth").powered(),
        "the relay stays open"
    );
    // Released and pressed again: accepted.
    s.enable();
}
