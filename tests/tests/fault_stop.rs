//! The category 1 fault stop on the real binaries, in lockstep: with the arm raised (100 deg
//! elevation, 70 deg elbow) a short push on the elbow over the collision check's hard limit,
//! which the supervisor attributes to the patient (the arm yields to it, the command is not
//! saturated), stops, holds and lowers the arm under power: every joint stays within 3 deg
//! until the lowering begins, the relay opens only at the rest posture, and the supervisor
//! ends in Fault `collision` (reset and enable as after any fault).

use integration_tests::TestStack;
use ipc_types::{FaultCode, GroundTruth, MAX_JOINTS, PlantFault, SafetyState, alarm_bits};

const DEG: f64 = std::f64::consts::PI / 180.0;
const ELBOW: u32 = 3;
/// The most the raised arm may move before it is lowered, deg.
const MAX_DEVIATION_DEG: f64 = 3.0;

#[test]
fn a_push_attributed_to_the_patient_holds_the_raised_arm_then_lowers_it_before_the_relay_opens() {
    let mut s = TestStack::start("fault_stop_push", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    let mut target = [0.0; MAX_JOINTS];
    target[0] = 100.0 * DEG;
    target[1] = 30.0 * DEG;
    target[3] = 70.0 * DEG;
    let dof = s.deployment.loaded.robot.dof();
    s.start_move(&target[..dof], 3.0, "raising the arm");
    s.wait_plant(3.5);
    let from = s.latest.truth.expect("truth").q;

    // A spasm: 1.2 x the elbow's hard collision limit for 30 ms (at the forearm cuff that is
    // below the hard force limit, which trips before the torque observer can confirm who
    // pushed, and is then category 0).
    let loaded = &s.deployment.loaded;
    let hard = loaded.config.supervisor.collision_hard_nm(&loaded.robot)[ELBOW as usize];
    s.start_recording();
    let now = s.latest.truth.expect("truth").header.t_ns;
    let r = s
        .link
        .inject(
            PlantFault::ExternalTorque,
            ELBOW,
            1.2 * hard,
            now + 10_000_000,
            30_000_000,
        )
        .expect("inject answered");
    assert_eq!(r.accepted, 1, "{r:?}");
    s.wait_until("the category 1 stop", |l| {
        l.status.is_some_and(|st| {
            st.alarms & alarm_bits::FAULT_STOP != 0 || st.safety_state() == Some(SafetyState::Fault)
        })
    });
    let status = s.latest.status.expect("status");
    assert_eq!(
        (FaultCode::try_from(status.fault), status.relay_closed),
        (Ok(FaultCode::Collision), 1),
        "not a category 1 stop for the collision: {status:?}"
    );
    // Stopped and held compliantly with power on; with the dead-man held the lowering begins
    // after the shortest hold.
    s.wait_state(SafetyState::Lowering);
    let before_lowering = s.recorded.truth.clone();
    assert!(before_lowering.iter().all(GroundTruth::powered));
    let deviation = before_lowering
        .iter()
        .flat_map(|t| (0..dof).map(move |j| (t.q[j] - from[j]).abs()))
        .fold(0.0, f64::max)
        / DEG;
    assert!(
        deviation <= MAX_DEVIATION_DEG,
        "a joint moved {deviation:.2} deg before the lowering"
    );
    // Lowered to rest, then the relay opens: Fault with the cause.
    s.wait_until("the fault after the lowering", |l| {
        l.truth.is_some_and(|t| !t.powered())
            && l.status
                .is_some_and(|st| st.safety_state() == Some(SafetyState::Fault))
    });
    let status = s.latest.status.expect("status");
    assert_eq!(FaultCode::try_from(status.fault), Ok(FaultCode::Collision));
    assert_eq!(status.alarms & alarm_bits::FAULT_STOP, 0);
    let truth = &s.recorded.truth;
    let off = truth
        .iter()
        .position(|t| !t.powered())
        .expect("an unpowered sample");
    for (j, joint) in s.deployment.loaded.robot.joints.iter().enumerate() {
        assert!(
            joint.limits.in_rest_posture(truth[off].q[j]),
            "the relay opened with joint {j} at {:.1} deg, not at its rest posture",
            truth[off].q[j] / DEG
        );
    }
    assert!(
        truth[0].q[0] - truth[off].q[0] > 40.0 * DEG,
        "the elevation was not lowered under power"
    );
}
