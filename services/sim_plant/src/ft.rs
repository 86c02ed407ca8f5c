//! The cuff force/torque sensors' physics: which interaction wrench the patient's active joint
//! torques produce at each cuff, in sensor axes.
//!
//! Model: the patient's active torque on a joint reaches the robot through the nearest cuff
//! distal to that joint (in chain order): the elbow's through the forearm cuff, the shoulder's
//! through the upper-arm cuff. At that cuff it appears as the smallest wrench that produces the
//! torque about the joint axis: a force perpendicular to the lever from the axis to the sensor,
//! or, where the axis passes (nearly) through the sensor (ARMin III's internal/external rotation
//! about the upper arm), a pure moment about the axis. The passive arm's weight is not part of
//! the reading: the sensors are taken as tared with the arm strapped in (a simplification: a
//! real tare holds for one posture only).

use glam::{DMat3, DVec3};
use ipc_types::MAX_FT_SENSORS;
use robot_model::{JointVector, MAX_JOINTS, Robot};

/// Lever below which a joint torque reaches the sensor as a moment, not a force, m.
const MIN_LEVER_M: f64 = 0.02;
/// Joint displacement for the numerical joint-axis and lever estimate, rad (m).
const DIFF_STEP: f64 = 1.0e-6;

/// For each joint, the F/T sensor through which the patient's torque on it is transmitted.
pub(crate) fn torque_routes(robot: &Robot) -> [Option<usize>; MAX_JOINTS] {
    let mut chain_pos = [usize::MAX; MAX_JOINTS];
    for (pos, &j) in robot.chain_order.iter().enumerate() {
        if j < MAX_JOINTS {
            chain_pos[j] = pos;
        }
    }
    let mut routes = [None; MAX_JOINTS];
    for (j, route) in routes
        .iter_mut()
        .enumerate()
        .take(robot.dof().min(MAX_JOINTS))
    {
        let mut best: Option<(usize, usize)> = None; // (chain position of the sensor's link, sensor)
        for (s, sensor) in robot.ft_sensors.iter().enumerate().take(MAX_FT_SENSORS) {
            let Some(&link_pos) = chain_pos.get(sensor.link) else {
                continue;
            };
            if link_pos != usize::MAX
                && link_pos >= chain_pos[j]
                && best.is_none_or(|(p, _)| link_pos < p)
            {
                best = Some((link_pos, s));
            }
        }
        *route = best.map(|(_, s)| s);
    }
    routes
}

/// Pose of sensor `s` in the base frame: origin and rotation (sensor axes = link frame axes).
fn sensor_pose(robot: &Robot, q: &JointVector, s: usize) -> (DVec3, DMat3) {
    let sensor = &robot.ft_sensors[s];
    let frames = robot.link_frames(q);
    let frame = frames[sensor.link.min(MAX_JOINTS - 1)];
    (frame.transform_point3(sensor.position_m), frame.matrix3)
}

/// Interaction wrench [fx, fy, fz, tx, ty, tz] (N, Nm) the cuff torques `tau` produce at each
/// sensor, in sensor axes: the force and torque the patient applies to the robot there.
pub(crate) fn interaction_wrenches(
    robot: &Robot,
    routes: &[Option<usize>; MAX_JOINTS],
    q: &JointVector,
    tau: &JointVector,
) -> [[f64; 6]; MAX_FT_SENSORS] {
    let mut force = [DVec3::ZERO; MAX_FT_SENSORS];
    let mut moment = [DVec3::ZERO; MAX_FT_SENSORS];
    let mut poses = [(DVec3::ZERO, DMat3::IDENTITY); MAX_FT_SENSORS];
    let n_ft = robot.ft_sensors.len().min(MAX_FT_SENSORS);
    for (s, pose) in poses.iter_mut().enumerate().take(n_ft) {
        *pose = sensor_pose(robot, q, s);
    }
    for j in 0..robot.dof().min(MAX_JOINTS) {
        let (torque, Some(s)) = (tau[j], routes[j]) else {
            continue;
        };
        if torque == 0.0 || !torque.is_finite() {
            continue;
        }
        // How the sensor moves and turns per unit of joint motion: v = z x (p - o), w = z.
        let mut q_moved = *q;
        q_moved[j] += DIFF_STEP;
        let (p0, r0) = poses[s];
        let (p1, r1) = sensor_pose(robot, &q_moved, s);
        let v = (p1 - p0) / DIFF_STEP;
        let turn = r1 * r0.transpose();
        let w = DVec3::new(
            turn.y_axis.z - turn.z_axis.y,
            turn.z_axis.x - turn.x_axis.z,
            turn.x_axis.y - turn.y_axis.x,
        ) * (0.5 / DIFF_STEP);
        // The joint torque is v.F + w.M; take the force where there is a lever.
        if v.length() >= MIN_LEVER_M {
            force[s] += v * (torque / v.length_squared());
        } else if w.length_squared() > 1.0e-12 {
            moment[s] += w * (torque / w.length_squared());
        }
    }
    let mut out = [[0.0; 6]; MAX_FT_SENSORS];
    for s in 0..n_ft {
        let r_t = poses[s].1.transpose();
        let f = r_t * force[s];
        let m = r_t * moment[s];
        out[s] = [f.x, f.y, f.z, m.x, m.y, m.z];
    }
    out
}
