//! The torques that decide whether a joint holds without motor power in a posture, per joint,
//! the others standing still: what is left of gravity against the spring (`residual`), what
//! friction and a brake hold before the joint breaks away (`breakaway`), and the viscous damping
//! (friction plus dynamic braking). A quasi-static check only: a joint whose residual is within
//! its breakaway torque stays put while its neighbours stay put; what a category 0 stop does to
//! the whole arm (the joints move together and load each other) is the plant's integration of the
//! coupled dynamics (`sim_plant::category0`), not this.

use crate::{JointVector, MAX_JOINTS, Robot};

/// One joint's unpowered torques in a posture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnpoweredTorques {
    /// `spring - gravity` in the posture: the torque (Nm, N) left on the joint without motors,
    /// signed in the joint's direction (it moves that way if it is not held).
    pub residual_torque: f64,
    /// Static friction plus a brake's holding torque, Nm (N).
    pub breakaway_torque: f64,
    /// Viscous friction plus dynamic braking, Nm s/rad (N s/m).
    pub damping: f64,
}

impl UnpoweredTorques {
    /// True if the residual torque is within the breakaway torque (the joint stays put while
    /// the other joints do).
    pub fn holds_alone(&self) -> bool {
        self.residual_torque.abs() <= self.breakaway_torque
    }
}

/// Per joint (the robot's joint order; `dof()` entries) the unpowered torques in posture `q`
/// (rad, m), with the brakes engaged. `robot` is the robot with the patient's arm
/// ([`Robot::with_patient`]): the patient's weight decides it.
pub fn unpowered_torques(robot: &Robot, q: &JointVector) -> Vec<UnpoweredTorques> {
    let n = robot.dof().min(MAX_JOINTS);
    let spring = robot.spring_torque(q);
    let gravity = robot.gravity_torque(q);
    (0..n)
        .map(|j| {
            let joint = &robot.joints[j];
            let a = &joint.actuator;
            UnpoweredTorques {
                residual_torque: spring[j] - gravity[j],
                breakaway_torque: joint.friction.static_nm + a.unpowered_holding_torque(),
                damping: joint.friction.viscous_nm_s_per_rad + a.unpowered_damping(),
            }
        })
        .collect()
}
