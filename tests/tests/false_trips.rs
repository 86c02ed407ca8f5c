//! Normal therapy must never trip: ten minutes of plant time of the real binaries in lockstep —
//! minimum-jerk reaches at the controller's speed limits, impedance moves, transparent mode with
//! the virtual patient pushing within therapy limits, sensor noise and quantisation as the plant
//! models them — with zero faults, zero stops and zero missed cycles.

use integration_tests::TestStack;
use ipc_types::requests::{SimRequest, sim_kind};
use ipc_types::{ControlMode, RejectReason, SafetyState};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Plant time of therapy, s (the issue asks for at least ten minutes).
const THERAPY_S: f64 = 600.0;

/// Reach postures inside ARMin III's soft range (deg: elevation, plane, rotation, elbow).
const POSTURES: [[f64; 4]; 5] = [
    [60.0, 0.0, 0.0, 20.0],
    [100.0, 30.0, 0.0, 60.0],
    [110.0, 60.0, 10.0, 90.0],
    [80.0, 45.0, -10.0, 40.0],
    [70.0, 10.0, 5.0, 100.0],
];

fn patient_torque(s: &TestStack, joint: u32, nm: f64) {
    let r = s
        .link
        .sim(SimRequest {
            kind: sim_kind::PATIENT_TORQUE,
            joint,
            magnitude: nm,
            ..Default::default()
        })
        .expect("plant answered");
    assert_eq!(r.accepted, 1, "patient torque refused: {}", r.reason);
}

#[test]
fn ten_minutes_of_normal_therapy_trip_nothing() {
    // Nothing is killed here: a long lockstep timeout keeps a process that the loaded CI
    // machine descheduled for a while from counting as a missed cycle.
    let mut s = TestStack::start(
        "false_trips",
        true,
        &[("sim.lockstep_timeout_ms", toml::Value::Integer(1000))],
    );
    s.wait_state(SafetyState::Ready);
    s.enable();
    s.start_recording();
    let dof = s.deployment.loaded.robot.dof();
    let start = s.plant_time();
    let end = start + (THERAPY_S * 1e9) as u64;
    let missed_at_start = s.latest.raw.map_or(0, |r| r.commands_missed);
    let mut block = 0usize;
    let mut transparent_s = 0.0;
    while s.plant_time() < end {
        match block % 4 {
            // Reaches at the speed the controller chooses from the joints' therapy limits.
            0 | 2 => {
                for p in POSTURES.iter().cycle().skip(block).take(3) {
                    let target: Vec<f64> = p.iter().take(dof).map(|d| d * DEG).collect();
                    let mode = if block % 4 == 2 {
                        ControlMode::Impedance
                    } else {
                        ControlMode::Trajectory
                    };
                    let r = s.link.move_to(&target, 0.0, mode).expect("move answered");
                    assert_eq!(
                        r.accepted, 1,
                        "move to {p:?} refused: reason {} joint {}",
                        r.reason, r.joint
                    );
                    s.wait_plant(r.duration_s + 0.3);
                }
            }
            // Transparent: the patient moves the arm, pushing this way and that within therapy
            // levels (a few Nm), the controller compensates gravity and friction.
            _ => {
                let r = s
                    .link
                    .set_mode(ControlMode::Transparent)
                    .expect("mode answered");
                assert_eq!(r.accepted, 1, "transparent refused: {}", r.reason);
                for (k, nm) in [1.5, -1.5, 2.0, -2.0, 1.0, -1.0].iter().enumerate() {
                    patient_torque(&s, 3, *nm);
                    patient_torque(&s, 0, if k % 2 == 0 { 2.0 } else { -1.0 });
                    s.wait_plant(0.5);
                }
                patient_torque(&s, 3, 0.0);
                patient_torque(&s, 0, 0.0);
                transparent_s += 3.0;
                let r = s.link.set_mode(ControlMode::Hold).expect("mode answered");
                // The request lands at whatever cycle the controller is in (wall-clock timing):
                // the patient's last push may have left a joint in the virtual wall of the soft
                // range, where the controller refuses to hold (it holds only inside). The next
                // block's reach starts from there and brings the arm back; refusing is no trip.
                assert!(
                    r.accepted == 1 || r.reason == RejectReason::OutOfRange.as_u32(),
                    "hold refused: reason {} joint {}",
                    r.reason,
                    r.joint
                );
                s.wait_plant(0.3);
            }
        }
        block += 1;
        // Nothing tripped so far (fail early with the cause).
        let status = s.latest.status.expect("status");
        assert_eq!(
            status.safety_state(),
            Some(SafetyState::Enabled),
            "tripped after {:.1} s of plant time: fault {} joint {} value {}; logs in {}",
            (s.plant_time() - start) as f64 * 1e-9,
            status.fault,
            status.fault_joint,
            status.fault_value,
            s.deployment.dir.display()
        );
        // Keep memory bounded: only what the checks below need.
        let keep_from = s.recorded.truth.len().saturating_sub(1);
        assert!(
            s.recorded.truth.iter().all(|t| t.powered()),
            "power went off during therapy"
        );
        assert!(
            s.recorded
                .status
                .iter()
                .all(|st| st.fault == 0 && st.safety_state() == Some(SafetyState::Enabled))
        );
        s.recorded.truth.drain(..keep_from);
        s.recorded.status.clear();
        s.recorded.raw.clear();
    }
    let missed = s.latest.raw.map_or(0, |r| r.commands_missed) - missed_at_start;
    assert_eq!(
        missed, 0,
        "{missed} commands missed io's deadline during therapy"
    );
    eprintln!(
        "false trips: {:.0} s of plant time ({block} blocks, {transparent_s:.0} s transparent with the patient pushing), 0 faults, 0 missed",
        (s.plant_time() - start) as f64 * 1e-9
    );
}
