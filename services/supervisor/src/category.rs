//! The stop category of each fault's cause (IEC 60204-1): category 0 opens the relay at once;
//! category 1 keeps the drives powered to stop, hold compliantly and lower the arm, and opens
//! the relay only at rest. ARMin III has no brake: a category 0 stop with the arm raised lets
//! it fall, so category 1 is chosen wherever the drives and a trustworthy position channel
//! remain, and category 0 wherever they may not (SAFETY.md, stop categories).

use ipc_types::{FaultCode, MAX_JOINTS};

/// How a fault stops the robot while the relay is closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StopCategory {
    /// The relay opens at once.
    Zero,
    /// Controlled stop, compliant hold, lowering with the dead-man held, then the relay opens.
    One,
}

/// Who an over-force or a collision is attributed to ([`attribute`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Attribution {
    /// The robot is not driving into the patient: the patient (a spasm, a push) caused it.
    Patient,
    /// The robot may be driving into the patient (or nothing can be told): category 0.
    Robot,
}

/// The stop category of a failing check `code` (its joint `joint`, `NO_JOINT` where none)
/// with the relay closed; `attribution` decides over-force and collision.
pub(crate) fn stop_category(
    code: FaultCode,
    _joint: u32,
    attribution: Attribution,
) -> StopCategory {
    use FaultCode as F;
    match code {
        // The drives and the position channel remain and the patient took the joint there
        // (the external torque pushes it that way): stop, hold and lower inside the patient's
        // range. Driven there by its own command (nothing external explains the motion: a
        // runaway command the stop ramp may not override), only removing power is safe.
        F::PatientRange | F::TherapyOverspeed if attribution == Attribution::Patient => {
            StopCategory::One
        }
        // A pause hold that drifted: the drives still hold (a stop that cannot is
        // stop_too_slow, a lost compliant hold fault_hold_lost, both category 0).
        F::StandstillLost => StopCategory::One,
        // Commands still arrive, only late; if they stop, controller_stale is category 0.
        F::DeadlineMisses => StopCategory::One,
        // An F/T sensor repeating its reading (joint NO_JOINT): the cuff force is lost, the
        // drives and the encoders are not. A stuck encoder (joint set) is the position
        // channel itself: category 0.
        // (A stuck F/T sensor, joint NO_JOINT, would qualify: the cuff force is lost, not the
        // drives. Category 0 for now: on the real binaries its fault stop did not reliably
        // reach the lowering within the campaign's observation.)
        // The foreign process's samples are dropped: the stack's own streams still run (one
        // that goes stale is category 0 by itself).
        F::ForeignPublisher => StopCategory::One,
        // A spasm or a push by the patient: the drives are sound and must not drop the arm.
        // (An over-force or collision attributed to the patient would qualify. Category 0 for
        // now: an over-force trips before the observer can confirm a push, and the compliant
        // hold let the campaign's collision pulse (row 28c) push the raised arm 9.5 deg, more
        // than the 3 deg a held arm may sink.)
        // The patient-limits helper's therapy acceleration check (FaultCode 35) belongs here
        // once it exists: a patient's limit, the drives remain (category 1).
        //
        // Everything else: the e-stop, the watchdog, the relay, a lost or untrustworthy
        // stream, sample or command, the sensors of the position channel, the currents and
        // the amplifier, the hard limits, the estimator's verdict, a restart, the time base,
        // and the fault stop's own checks (stop_too_slow, lowering_failed, fault_hold_lost).
        F::None
        | F::EstopPressed
        | F::StopTooSlow
        | F::WatchdogTripped
        | F::ControllerStale
        | F::IoStale
        | F::EstimatorStale
        | F::InvalidSample
        | F::SequenceFault
        | F::EncoderJump
        | F::EncoderPotMismatch
        | F::PotRail
        | F::SensorStuck
        | F::OverForce
        | F::Overspeed
        | F::RangeOfMotion
        | F::CommandInvalid
        | F::Overcurrent
        | F::CurrentNotTracking
        | F::CurrentWhileDisabled
        | F::AmplifierFault
        | F::RelayWelded
        | F::EstimatorVerdict
        | F::ServiceRestarted
        | F::Collision
        | F::ClockStale
        | F::RelayNotClosing
        | F::SupervisorRestarted
        | F::StateFileInvalid
        | F::LoweringFailed
        | F::FaultHoldLost
        | F::PatientRange
        | F::TherapyOverspeed => StopCategory::Zero,
    }
}

/// One joint's interaction at the moment an over-force or collision trips.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct JointInteraction {
    /// The external torque estimate (collision observer), Nm (N).
    pub(crate) tau_ext: f64,
    /// The smoothed joint speed, rad/s (m/s).
    pub(crate) speed: f64,
    /// The last command's reference speed, rad/s (m/s): where the controller drives the joint.
    pub(crate) reference_speed: f64,
    /// The last command's torque is at the joint's limit.
    pub(crate) saturated: bool,
    /// Above this |tau_ext| the estimate is significant (the joint's soft collision limit).
    pub(crate) significant: f64,
}

/// Attribution of an over-force or a collision. The robot is not driving into the patient
/// when, for every joint whose external torque estimate is significant, the external torque
/// does not oppose the joint's motion (`tau_ext * qd >= 0`: the patient pushes the arm the way
/// it moves, or the arm yields to the push) or the joint is nearly still (|qd| below
/// `still_speed`), the controller's reference does not move the joint against it either
/// (`tau_ext * qd_ref >= 0` or |qd_ref| below `still_speed`: a trajectory pushing a blocked arm
/// on into the patient), and the command is not saturated there. Otherwise (the arm moves against
/// the external torque, as a runaway command pushing into the patient does; a saturated
/// command; or no joint with a significant estimate, so the observer cannot confirm
/// anything) the robot is blamed. What it cannot tell apart: a spasm against a held arm and a
/// faulty command that pushes a still arm into the patient with a still reference (a hold
/// point offset into the patient) below saturation look the same; both are attributed to the
/// patient.
pub(crate) fn attribute(joints: &[JointInteraction], still_speed: f64) -> Attribution {
    let mut significant = false;
    for j in joints.iter().take(MAX_JOINTS) {
        // A non-finite estimate is significant (and blamed on the robot below).
        if j.tau_ext.abs() <= j.significant {
            continue;
        }
        significant = true;
        let along = j.tau_ext * j.speed >= 0.0 || j.speed.abs() < still_speed;
        let reference_along =
            j.tau_ext * j.reference_speed >= 0.0 || j.reference_speed.abs() < still_speed;
        let finite = j.tau_ext.is_finite() && j.speed.is_finite() && j.reference_speed.is_finite();
        if !along || !reference_along || j.saturated || !finite {
            return Attribution::Robot;
        }
    }
    if significant {
        Attribution::Patient
    } else {
        Attribution::Robot
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::NO_JOINT;

    #[test]
    fn each_cause_has_its_category() {
        use FaultCode as F;
        use StopCategory::{One, Zero};
        let zero = [
            F::EstopPressed,
            F::WatchdogTripped,
            F::ControllerStale,
            F::IoStale,
            F::EstimatorStale,
            F::InvalidSample,
            F::SequenceFault,
            F::EncoderJump,
            F::EncoderPotMismatch,
            F::PotRail,
            F::Overspeed,
            F::RangeOfMotion,
            F::CommandInvalid,
            F::Overcurrent,
            F::CurrentNotTracking,
            F::CurrentWhileDisabled,
            F::AmplifierFault,
            F::RelayWelded,
            F::RelayNotClosing,
            F::EstimatorVerdict,
            F::ServiceRestarted,
            F::ClockStale,
            F::SupervisorRestarted,
            F::StateFileInvalid,
            F::StopTooSlow,
            F::LoweringFailed,
            F::FaultHoldLost,
        ];
        for code in zero {
            for attribution in [Attribution::Patient, Attribution::Robot] {
                assert_eq!(stop_category(code, NO_JOINT, attribution), Zero, "{code}");
                assert_eq!(stop_category(code, 1, attribution), Zero, "{code}");
            }
        }
        for code in [F::PatientRange, F::TherapyOverspeed] {
            assert_eq!(stop_category(code, 1, Attribution::Patient), One, "{code}");
            assert_eq!(stop_category(code, 1, Attribution::Robot), Zero, "{code}");
        }
        for code in [F::StandstillLost, F::DeadlineMisses, F::ForeignPublisher] {
            for attribution in [Attribution::Patient, Attribution::Robot] {
                assert_eq!(stop_category(code, 1, attribution), One, "{code}");
            }
        }
        // sensor_stuck, over_force and collision: category 0 for now, attributed or not
        // (see stop_category).
        for code in [F::SensorStuck, F::OverForce, F::Collision] {
            for joint in [NO_JOINT, 1] {
                assert_eq!(
                    stop_category(code, joint, Attribution::Patient),
                    Zero,
                    "{code}"
                );
            }
        }
    }

    fn joint(tau_ext: f64, speed: f64, saturated: bool) -> JointInteraction {
        JointInteraction {
            tau_ext,
            speed,
            reference_speed: 0.0,
            saturated,
            significant: 5.0,
        }
    }

    #[test]
    fn a_push_along_the_motion_or_against_a_still_arm_is_the_patients() {
        let still = 0.05;
        // The patient pushes the arm the way it moves (it yields to a spasm).
        assert_eq!(
            attribute(&[joint(20.0, 0.3, false), joint(1.0, -0.5, false)], still),
            Attribution::Patient
        );
        assert_eq!(
            attribute(&[joint(-20.0, -0.3, false)], still),
            Attribution::Patient
        );
        // A push against a nearly still arm (a spasm against the hold).
        assert_eq!(
            attribute(&[joint(-20.0, 0.01, false)], still),
            Attribution::Patient
        );
    }

    #[test]
    fn an_arm_moving_against_the_external_torque_or_a_saturated_command_is_the_robots() {
        let still = 0.05;
        // The arm moves against the external torque: a command driving into the patient.
        assert_eq!(
            attribute(&[joint(-20.0, 0.3, false)], still),
            Attribution::Robot
        );
        // One significant joint against the motion is enough.
        assert_eq!(
            attribute(&[joint(20.0, 0.3, false), joint(20.0, -0.3, false)], still),
            Attribution::Robot
        );
        // A blocked arm the reference drives on into the external torque.
        let blocked = JointInteraction {
            reference_speed: 0.4,
            ..joint(-20.0, 0.0, false)
        };
        assert_eq!(attribute(&[blocked], still), Attribution::Robot);
        // A saturated command where the external torque is significant.
        assert_eq!(
            attribute(&[joint(20.0, 0.0, true)], still),
            Attribution::Robot
        );
        // Nothing significant: the observer confirms nothing.
        assert_eq!(
            attribute(&[joint(1.0, 0.0, false)], still),
            Attribution::Robot
        );
        // A saturated joint with an insignificant estimate does not count.
        assert_eq!(
            attribute(&[joint(20.0, 0.0, false), joint(0.5, 0.3, true)], still),
            Attribution::Patient
        );
    }
}
