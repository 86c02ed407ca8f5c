//! Rigid-body dynamics with nalgebra, allocation-free: recursive Newton-Euler for inverse
//! dynamics, gravity and Coriolis torques from it, the mass matrix by the column method (plus
//! reflected rotor inertia), forward dynamics by Cholesky factorisation.
//!
//! Newton-Euler runs in the base frame (an inertial frame): the kinematics pass gives every
//! joint's axis (a point on it and its direction), every link frame's origin, centre of mass and
//! inertia tensor in base coordinates; velocities and accelerations are propagated from the base
//! outwards in chain order, forces and moments back inwards. Gravity enters as an upward
//! acceleration of the base. This works the same for revolute and prismatic joints and for
//! standard and modified DH (only where the joint axis sits differs, see
//! [`crate::kinematics::chain_frames`]).

use nalgebra::{Matrix3, Vector3};

use crate::description::link_tensor;
use crate::kinematics::chain_frames;
use crate::{JointKind, JointVector, MAX_JOINTS, MassMatrix, Robot};

type V3 = Vector3<f64>;

fn v3(v: glam::DVec3) -> V3 {
    V3::new(v.x, v.y, v.z)
}

/// Everything Newton-Euler needs about the chain at one configuration, per chain position
/// (index 0 = the joint next to the base).
struct Chain {
    n: usize,
    joint: [usize; MAX_JOINTS],
    prismatic: [bool; MAX_JOINTS],
    /// Unit joint axis.
    axis: [V3; MAX_JOINTS],
    /// A point on the joint axis (fixed on the parent link).
    axis_point: [V3; MAX_JOINTS],
    /// Origin of the link frame.
    origin: [V3; MAX_JOINTS],
    /// Centre of mass.
    com: [V3; MAX_JOINTS],
    mass: [f64; MAX_JOINTS],
    /// Inertia tensor about the centre of mass, base-frame axes.
    inertia: [Matrix3<f64>; MAX_JOINTS],
    /// Origin of the base frame (the parent of the first link).
    base_origin: V3,
}

fn chain(robot: &Robot, q: &JointVector) -> Chain {
    let cf = chain_frames(robot, q);
    let mut ch = Chain {
        n: robot.chain_order.len(),
        joint: [0; MAX_JOINTS],
        prismatic: [false; MAX_JOINTS],
        axis: [V3::zeros(); MAX_JOINTS],
        axis_point: [V3::zeros(); MAX_JOINTS],
        origin: [V3::zeros(); MAX_JOINTS],
        com: [V3::zeros(); MAX_JOINTS],
        mass: [0.0; MAX_JOINTS],
        inertia: [Matrix3::zeros(); MAX_JOINTS],
        base_origin: v3(robot.base.translation),
    };
    for (k, &j) in robot.chain_order.iter().enumerate() {
        let joint = &robot.joints[j];
        let frame = cf.frames[j];
        ch.joint[k] = j;
        ch.prismatic[k] = joint.kind == JointKind::Prismatic;
        ch.axis[k] = v3(cf.axis_dir[j]);
        ch.axis_point[k] = v3(cf.axis_point[j]);
        ch.origin[k] = v3(frame.translation);
        ch.com[k] = v3(frame.transform_point3(glam::DVec3::from_array(joint.link.com_m)));
        ch.mass[k] = joint.link.mass_kg;
        let r = Matrix3::from_column_slice(&frame.matrix3.to_cols_array());
        ch.inertia[k] = r * link_tensor(&joint.link) * r.transpose();
    }
    ch
}

/// Joint torques (forces) of the rigid bodies alone for motion (qd, qdd); with gravity if
/// `gravity` is set. No rotor inertia, friction or spring.
fn rnea(
    robot: &Robot,
    ch: &Chain,
    qd: &JointVector,
    qdd: &JointVector,
    gravity: bool,
) -> JointVector {
    let n = ch.n;
    let mut force = [V3::zeros(); MAX_JOINTS];
    let mut moment = [V3::zeros(); MAX_JOINTS];

    // Outwards: angular velocity/acceleration of each link, acceleration of its frame origin.
    let mut w_prev = V3::zeros();
    let mut dw_prev = V3::zeros();
    let mut a_prev = if gravity {
        -v3(robot.gravity)
    } else {
        V3::zeros()
    };
    let mut o_prev = ch.base_origin;
    for k in 0..n {
        let j = ch.joint[k];
        let z = ch.axis[k];
        let o = ch.origin[k];
        let (w, dw, a_o);
        if ch.prismatic[k] {
            w = w_prev;
            dw = dw_prev;
            let r = o - o_prev;
            // Point of the parent coincident with o, plus sliding and Coriolis terms.
            a_o = a_prev
                + dw_prev.cross(&r)
                + w_prev.cross(&w_prev.cross(&r))
                + w_prev.cross(&z) * (2.0 * qd[j])
                + z * qdd[j];
        } else {
            w = w_prev + z * qd[j];
            dw = dw_prev + z * qdd[j] + w_prev.cross(&z) * qd[j];
            // The axis point moves with the parent and the child alike.
            let rp = ch.axis_point[k] - o_prev;
            let a_p = a_prev + dw_prev.cross(&rp) + w_prev.cross(&w_prev.cross(&rp));
            let r = o - ch.axis_point[k];
            a_o = a_p + dw.cross(&r) + w.cross(&w.cross(&r));
        }
        let rc = ch.com[k] - o;
        let a_c = a_o + dw.cross(&rc) + w.cross(&w.cross(&rc));
        let inertia = &ch.inertia[k];
        force[k] = a_c * ch.mass[k];
        // Net moment about the centre of mass (Euler's equation).
        moment[k] = inertia * dw + w.cross(&(inertia * w));
        w_prev = w;
        dw_prev = dw;
        a_prev = a_o;
        o_prev = o;
    }

    // Inwards: wrench each joint transmits to its link, moment taken about the joint's axis point.
    let mut tau = [0.0; MAX_JOINTS];
    let mut f_child = V3::zeros();
    let mut n_child = V3::zeros();
    let mut p_child = V3::zeros();
    for k in (0..n).rev() {
        let p = ch.axis_point[k];
        let f = force[k] + f_child;
        let m =
            moment[k] + (ch.com[k] - p).cross(&force[k]) + n_child + (p_child - p).cross(&f_child);
        tau[ch.joint[k]] = if ch.prismatic[k] {
            f.dot(&ch.axis[k])
        } else {
            m.dot(&ch.axis[k])
        };
        f_child = f;
        n_child = m;
        p_child = p;
    }
    tau
}

const ZERO: JointVector = [0.0; MAX_JOINTS];

pub(crate) fn gravity_torque(robot: &Robot, q: &JointVector) -> JointVector {
    rnea(robot, &chain(robot, q), &ZERO, &ZERO, true)
}

pub(crate) fn coriolis_torque(robot: &Robot, q: &JointVector, qd: &JointVector) -> JointVector {
    rnea(robot, &chain(robot, q), qd, &ZERO, false)
}

fn mass_matrix_of(robot: &Robot, ch: &Chain) -> MassMatrix {
    let mut m = MassMatrix::identity();
    for (j, joint) in robot.joints.iter().enumerate() {
        let mut unit = ZERO;
        unit[j] = 1.0;
        let column = rnea(robot, ch, &ZERO, &unit, false);
        for (i, value) in column.iter().enumerate().take(robot.dof()) {
            m[(i, j)] = *value;
        }
        m[(j, j)] += joint.actuator.reflected_inertia();
    }
    // Newton-Euler's columns agree with the symmetric matrix to rounding; make it exactly
    // symmetric so that the Cholesky factorisation sees what the physics says.
    (m + m.transpose()) * 0.5
}

pub(crate) fn mass_matrix(robot: &Robot, q: &JointVector) -> MassMatrix {
    mass_matrix_of(robot, &chain(robot, q))
}

pub(crate) fn inverse_dynamics(
    robot: &Robot,
    q: &JointVector,
    qd: &JointVector,
    qdd: &JointVector,
) -> JointVector {
    let mut tau = rnea(robot, &chain(robot, q), qd, qdd, true);
    for (j, joint) in robot.joints.iter().enumerate() {
        tau[j] += joint.actuator.reflected_inertia() * qdd[j];
    }
    tau
}

pub(crate) fn forward_dynamics(
    robot: &Robot,
    q: &JointVector,
    qd: &JointVector,
    tau: &JointVector,
) -> JointVector {
    let ch = chain(robot, q);
    let bias = rnea(robot, &ch, qd, &ZERO, true);
    let mut rhs = nalgebra::SVector::<f64, MAX_JOINTS>::zeros();
    for j in 0..robot.dof() {
        rhs[j] = tau[j] - bias[j];
    }
    let m = mass_matrix_of(robot, &ch);
    let mut qdd = ZERO;
    // A validated robot's mass matrix is positive definite; should it not be (a degenerate
    // description), report no acceleration rather than NaN.
    if let Some(chol) = nalgebra::Cholesky::new(m) {
        let x = chol.solve(&rhs);
        for j in 0..robot.dof() {
            qdd[j] = if x[j].is_finite() { x[j] } else { 0.0 };
        }
    }
    qdd
}
