//! Forward kinematics with glam: Denavit-Hartenberg link frames in the base frame.

use glam::{DAffine3, DMat3, DVec3};

use crate::{DhConvention, JointKind, JointVector, MAX_JOINTS, Robot};

/// Transform of one joint's DH step for joint position `q`.
pub(crate) fn dh_transform(robot: &Robot, joint: usize, q: f64) -> DAffine3 {
    let j = &robot.joints[joint];
    let (theta, d) = match j.kind {
        JointKind::Revolute => (j.dh.theta_offset + q, j.dh.d),
        JointKind::Prismatic => (j.dh.theta_offset, j.dh.d + q),
    };
    let rz = DAffine3::from_mat3(DMat3::from_rotation_z(theta));
    let tz = DAffine3::from_translation(DVec3::new(0.0, 0.0, d));
    let tx = DAffine3::from_translation(DVec3::new(j.dh.a, 0.0, 0.0));
    let rx = DAffine3::from_mat3(DMat3::from_rotation_x(j.dh.alpha));
    match robot.convention {
        DhConvention::Standard => rz * tz * tx * rx,
        DhConvention::Modified => rx * tx * rz * tz,
    }
}

/// Link frames in the base frame, per joint index (identity beyond `dof`).
pub(crate) fn link_frames(robot: &Robot, q: &JointVector) -> [DAffine3; MAX_JOINTS] {
    let mut frames = [DAffine3::IDENTITY; MAX_JOINTS];
    let mut pose = robot.base;
    for &j in &robot.chain_order {
        pose *= dh_transform(robot, j, q[j]);
        frames[j] = pose;
    }
    frames
}

/// Joint axis of every joint in the base frame: (point on the axis, unit direction), per joint
/// index, together with the link frames.
pub(crate) struct ChainFrames {
    pub frames: [DAffine3; MAX_JOINTS],
    pub axis_point: [DVec3; MAX_JOINTS],
    pub axis_dir: [DVec3; MAX_JOINTS],
}

pub(crate) fn chain_frames(robot: &Robot, q: &JointVector) -> ChainFrames {
    let mut out = ChainFrames {
        frames: [DAffine3::IDENTITY; MAX_JOINTS],
        axis_point: [DVec3::ZERO; MAX_JOINTS],
        axis_dir: [DVec3::Z; MAX_JOINTS],
    };
    let mut pose = robot.base;
    for &j in &robot.chain_order {
        let parent = pose;
        pose *= dh_transform(robot, j, q[j]);
        out.frames[j] = pose;
        // Standard DH: joint i moves about z of frame i-1. Modified DH: about z of frame i
        // (whose origin lies on the axis; for a prismatic joint it slides along it).
        let axis_frame = match robot.convention {
            DhConvention::Standard => parent,
            DhConvention::Modified => pose,
        };
        out.axis_point[j] = axis_frame.translation;
        out.axis_dir[j] = axis_frame.matrix3.z_axis.normalize();
    }
    out
}
