//! Dynamics: Newton-Euler against closed forms (pendulum, planar 2-link arm, prismatic joint)
//! and against the structure every rigid-body model has (symmetric positive definite M,
//! G = -dV/dq, qd' (M' - 2C) qd = 0, forward and inverse dynamics are inverses).

use glam::DVec3;

use super::util::{Rng, TestJoint, armin3, armin3_lower_arm, build, jv};
use crate::{JointVector, MAX_JOINTS, Patient, Robot};

const G: f64 = 9.81;

/// Potential energy of the links in the gravity field.
fn potential(robot: &Robot, q: &JointVector) -> f64 {
    let frames = robot.link_frames(q);
    robot
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let c = frames[j].transform_point3(DVec3::from_array(joint.link.com_m));
            -joint.link.mass_kg * robot.gravity.dot(c)
        })
        .sum()
}

fn robots() -> Vec<Robot> {
    let patient = Patient {
        height_m: 1.80,
        mass_kg: 85.0,
    };
    vec![
        armin3(),
        armin3_lower_arm(),
        armin3().with_patient(&patient),
        armin3_lower_arm().with_patient(&patient),
    ]
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_and_identity_outside_dof() {
    let mut rng = Rng::new(1);
    for r in robots() {
        let n = r.dof();
        for _ in 0..25 {
            let q = rng.config(&r);
            let m = r.mass_matrix(&q);
            assert!((m - m.transpose()).abs().max() < 1e-12);
            let eig = m.symmetric_eigenvalues();
            assert!(eig.min() > 0.0, "{eig}");
            for i in 0..MAX_JOINTS {
                for j in 0..MAX_JOINTS {
                    if i >= n || j >= n {
                        assert_eq!(m[(i, j)], if i == j { 1.0 } else { 0.0 });
                    }
                }
            }
            // The diagonal holds at least the reflected rotor inertia.
            for (j, joint) in r.joints.iter().enumerate() {
                assert!(m[(j, j)] > joint.actuator.reflected_inertia());
            }
        }
    }
}

#[test]
fn inverse_dynamics_undoes_forward_dynamics() {
    let mut rng = Rng::new(2);
    for r in robots() {
        for _ in 0..25 {
            let q = rng.config(&r);
            let qd = rng.vector(&r, 2.0);
            let tau = rng.vector(&r, 30.0);
            let qdd = r.forward_dynamics(&q, &qd, &tau);
            let back = r.inverse_dynamics(&q, &qd, &qdd);
            for j in 0..MAX_JOINTS {
                assert!(
                    (back[j] - tau[j]).abs() < 1e-9,
                    "joint {j}: {} vs {}",
                    back[j],
                    tau[j]
                );
            }
            assert!(qdd[r.dof()..].iter().all(|x| *x == 0.0));
        }
    }
}

#[test]
fn inverse_dynamics_is_m_qdd_plus_c_plus_g() {
    let mut rng = Rng::new(3);
    for r in robots() {
        let q = rng.config(&r);
        let qd = rng.vector(&r, 2.0);
        let qdd = rng.vector(&r, 5.0);
        let m = r.mass_matrix(&q);
        let c = r.coriolis_torque(&q, &qd);
        let g = r.gravity_torque(&q);
        let tau = r.inverse_dynamics(&q, &qd, &qdd);
        let mq = m * nalgebra::SVector::<f64, MAX_JOINTS>::from_column_slice(&qdd);
        for j in 0..r.dof() {
            assert!((tau[j] - (mq[j] + c[j] + g[j])).abs() < 1e-9);
        }
    }
}

#[test]
fn gravity_torque_is_the_negative_gradient_of_potential_energy() {
    let mut rng = Rng::new(4);
    let h = 1e-6;
    for r in robots() {
        for _ in 0..10 {
            let q = rng.config(&r);
            let g = r.gravity_torque(&q);
            for j in 0..r.dof() {
                let (mut qp, mut qm) = (q, q);
                qp[j] += h;
                qm[j] -= h;
                // G is what the motor must supply to hold: +dV/dq (gravity's own torque is -dV/dq).
                let dv = (potential(&r, &qp) - potential(&r, &qm)) / (2.0 * h);
                assert!(
                    (g[j] - dv).abs() < 1e-6,
                    "joint {j}: G = {} vs dV/dq = {dv}",
                    g[j]
                );
            }
        }
    }
}

#[test]
fn coriolis_matrix_is_consistent_with_the_mass_matrix_derivative() {
    // Kinetic energy T = qd' M qd / 2; with no gravity and no torque, dT/dt = 0, which means
    // qd' (C qd) = qd' M'(q)[qd] qd / 2.
    let mut rng = Rng::new(5);
    let h = 1e-6;
    for r in robots() {
        for _ in 0..10 {
            let q = rng.config(&r);
            let qd = rng.vector(&r, 2.0);
            let c = r.coriolis_torque(&q, &qd);
            let mut qp = q;
            let mut qm = q;
            for j in 0..r.dof() {
                qp[j] += h * qd[j];
                qm[j] -= h * qd[j];
            }
            let mdot = (r.mass_matrix(&qp) - r.mass_matrix(&qm)) / (2.0 * h);
            let v = nalgebra::SVector::<f64, MAX_JOINTS>::from_column_slice(&qd);
            let lhs: f64 = (0..r.dof()).map(|j| qd[j] * c[j]).sum();
            let rhs = 0.5 * (v.transpose() * mdot * v)[(0, 0)];
            assert!(
                (lhs - rhs).abs() < 1e-6 * (1.0 + rhs.abs()),
                "{lhs} vs {rhs}"
            );
            // C qd is quadratic in qd.
            let mut qd2 = qd;
            qd2.iter_mut().for_each(|x| *x *= 2.0);
            let c2 = r.coriolis_torque(&q, &qd2);
            for j in 0..r.dof() {
                assert!((c2[j] - 4.0 * c[j]).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn one_link_pendulum_has_the_analytic_answer() {
    // Axis z (base), gravity -y; link frame at the tip (standard DH, a = l); COM half way back.
    let (m, l, izz, jr, gear) = (2.0, 0.5, 0.03, 1e-5, 50.0);
    let mut j = TestJoint::revolute(
        "pendulum",
        [l, 0.0, 0.0, 0.0],
        m,
        [-l / 2.0, 0.0, 0.0],
        [0.001, izz, izz],
    );
    j.rotor_inertia = jr;
    j.gear = gear;
    let r = build("standard", [0.0, -G, 0.0], &[j], &["pendulum"]);
    let inertia = m * (l / 2.0).powi(2) + izz + jr * gear * gear;
    for q in [-1.2, 0.0, 0.4, 1.5] {
        let g = r.gravity_torque(&jv(&[q]));
        assert!((g[0] - m * G * (l / 2.0) * q.cos()).abs() < 1e-12);
        assert!((r.mass_matrix(&jv(&[q]))[(0, 0)] - inertia).abs() < 1e-12);
        assert!(r.coriolis_torque(&jv(&[q]), &jv(&[3.0]))[0].abs() < 1e-12);
        // Released from rest: qdd = -G / I.
        let qdd = r.forward_dynamics(&jv(&[q]), &jv(&[0.0]), &jv(&[0.0]));
        assert!((qdd[0] + m * G * (l / 2.0) * q.cos() / inertia).abs() < 1e-12);
    }
}

/// Textbook planar 2R arm (e.g. Spong, Hutchinson, Vidyasagar, sec. 7.4.1).
struct Planar {
    m1: f64,
    m2: f64,
    l1: f64,
    lc1: f64,
    lc2: f64,
    i1: f64,
    i2: f64,
}

impl Planar {
    fn mass(&self, q2: f64) -> [[f64; 2]; 2] {
        let c2 = q2.cos();
        let m11 = self.m1 * self.lc1.powi(2)
            + self.m2 * (self.l1.powi(2) + self.lc2.powi(2) + 2.0 * self.l1 * self.lc2 * c2)
            + self.i1
            + self.i2;
        let m12 = self.m2 * (self.lc2.powi(2) + self.l1 * self.lc2 * c2) + self.i2;
        let m22 = self.m2 * self.lc2.powi(2) + self.i2;
        [[m11, m12], [m12, m22]]
    }

    fn coriolis(&self, q2: f64, qd: [f64; 2]) -> [f64; 2] {
        let h = -self.m2 * self.l1 * self.lc2 * q2.sin();
        [
            h * qd[1] * qd[1] + 2.0 * h * qd[0] * qd[1],
            -h * qd[0] * qd[0],
        ]
    }

    fn gravity(&self, q: [f64; 2]) -> [f64; 2] {
        let c1 = q[0].cos();
        let c12 = (q[0] + q[1]).cos();
        [
            (self.m1 * self.lc1 + self.m2 * self.l1) * G * c1 + self.m2 * self.lc2 * G * c12,
            self.m2 * self.lc2 * G * c12,
        ]
    }
}

fn check_planar(r: &Robot, p: &Planar) {
    let mut rng = Rng::new(6);
    for _ in 0..20 {
        let q = rng.config(r);
        let qd = rng.vector(r, 3.0);
        let m = r.mass_matrix(&q);
        let want = p.mass(q[1]);
        for i in 0..2 {
            for j in 0..2 {
                assert!((m[(i, j)] - want[i][j]).abs() < 1e-12, "M[{i}][{j}]");
            }
        }
        let c = r.coriolis_torque(&q, &qd);
        let want = p.coriolis(q[1], [qd[0], qd[1]]);
        assert!((c[0] - want[0]).abs() < 1e-12 && (c[1] - want[1]).abs() < 1e-12);
        let g = r.gravity_torque(&q);
        let want = p.gravity([q[0], q[1]]);
        assert!((g[0] - want[0]).abs() < 1e-12 && (g[1] - want[1]).abs() < 1e-12);
    }
}

#[test]
fn planar_two_link_arm_matches_the_textbook_in_both_dh_conventions() {
    let p = Planar {
        m1: 1.5,
        m2: 1.1,
        l1: 0.4,
        lc1: 0.22,
        lc2: 0.13,
        i1: 0.02,
        i2: 0.015,
    };
    let l2 = 0.3;
    // Plane xy, gravity -y. Inertias about the z axes (the joint axes) are i1, i2.
    let standard = build(
        "standard",
        [0.0, -G, 0.0],
        &[
            TestJoint::revolute(
                "j1",
                [p.l1, 0.0, 0.0, 0.0],
                p.m1,
                [p.lc1 - p.l1, 0.0, 0.0],
                [0.001, p.i1, p.i1],
            ),
            TestJoint::revolute(
                "j2",
                [l2, 0.0, 0.0, 0.0],
                p.m2,
                [p.lc2 - l2, 0.0, 0.0],
                [0.001, p.i2, p.i2],
            ),
        ],
        &["j1", "j2"],
    );
    check_planar(&standard, &p);
    let modified = build(
        "modified",
        [0.0, -G, 0.0],
        &[
            TestJoint::revolute(
                "j1",
                [0.0, 0.0, 0.0, 0.0],
                p.m1,
                [p.lc1, 0.0, 0.0],
                [0.001, p.i1, p.i1],
            ),
            TestJoint::revolute(
                "j2",
                [p.l1, 0.0, 0.0, 0.0],
                p.m2,
                [p.lc2, 0.0, 0.0],
                [0.001, p.i2, p.i2],
            ),
        ],
        &["j1", "j2"],
    );
    check_planar(&modified, &p);
    // The chain order, not the file order, decides what is carried by what.
    let reversed = build(
        "standard",
        [0.0, -G, 0.0],
        &[
            TestJoint::revolute(
                "j2",
                [l2, 0.0, 0.0, 0.0],
                p.m2,
                [p.lc2 - l2, 0.0, 0.0],
                [0.001, p.i2, p.i2],
            ),
            TestJoint::revolute(
                "j1",
                [p.l1, 0.0, 0.0, 0.0],
                p.m1,
                [p.lc1 - p.l1, 0.0, 0.0],
                [0.001, p.i1, p.i1],
            ),
        ],
        &["j1", "j2"],
    );
    let q = jv(&[0.3, 0.7]);
    let g = reversed.gravity_torque(&q);
    let want = p.gravity([0.7, 0.3]);
    assert!((g[1] - want[0]).abs() < 1e-12 && (g[0] - want[1]).abs() < 1e-12);
}

#[test]
fn prismatic_joint_under_gravity() {
    // A vertical slide (axis z of the base) carrying 3 kg, then a revolute joint on it.
    let m = 3.0;
    let mut slide = TestJoint::revolute(
        "slide",
        [0.0, 0.0, 0.0, 0.0],
        m,
        [0.0, 0.0, 0.0],
        [0.01, 0.01, 0.01],
    );
    slide.prismatic = true;
    slide.rotor_inertia = 1e-5;
    let r = build("standard", [0.0, 0.0, -G], &[slide.clone()], &["slide"]);
    let transmission = std::f64::consts::TAU / 0.01;
    assert!((r.joints[0].actuator.transmission() - transmission).abs() < 1e-9);
    for z in [-0.5, 0.0, 0.7] {
        let q = jv(&[z]);
        assert!((r.gravity_torque(&q)[0] - m * G).abs() < 1e-12);
        let mass = m + 1e-5 * transmission * transmission;
        assert!((r.mass_matrix(&q)[(0, 0)] - mass).abs() < 1e-9);
        // Falls with g scaled by the added rotor inertia.
        let qdd = r.forward_dynamics(&q, &jv(&[0.4]), &jv(&[0.0]));
        assert!((qdd[0] + m * G / mass).abs() < 1e-9);
        // Motor holds it with m g of force.
        assert!(r.forward_dynamics(&q, &jv(&[0.0]), &jv(&[m * G]))[0].abs() < 1e-12);
    }
    // Horizontal slide (axis tilted by the base DH alpha of a fixed first joint is not needed:
    // gravity along x): no gravity force along the slide.
    let r = build("standard", [-G, 0.0, 0.0], &[slide.clone()], &["slide"]);
    assert!(r.gravity_torque(&jv(&[0.2]))[0].abs() < 1e-12);

    // Slide then pendulum arm in modified DH: the slide feels the weight of both bodies, the arm
    // its own gravity torque; a moving slide does not torque the arm about a vertical axis.
    let arm = TestJoint::revolute(
        "arm",
        [0.0, 0.0, 0.0, 0.0],
        2.0,
        [0.3, 0.0, 0.0],
        [0.01, 0.01, 0.01],
    );
    let r = build("modified", [0.0, 0.0, -G], &[slide, arm], &["slide", "arm"]);
    let q = jv(&[0.1, 0.8]);
    let g = r.gravity_torque(&q);
    assert!((g[0] - 5.0 * G).abs() < 1e-12);
    assert!(g[1].abs() < 1e-12);
    let c = r.coriolis_torque(&q, &jv(&[0.5, 2.0]));
    // Centrifugal force of the arm is horizontal: nothing along the vertical slide.
    assert!(c[0].abs() < 1e-12 && c[1].abs() < 1e-12);
}

#[test]
fn friction_torque_follows_eq_16_with_smoothed_sign() {
    let r = armin3();
    let qd = jv(&[1.0, -1.0, 0.0, 0.2]);
    let exact = r.friction_torque(&qd, 0.0);
    assert!((exact[0] - (0.95 + 0.2091)).abs() < 1e-12);
    assert!((exact[1] + (0.95 + 0.2091)).abs() < 1e-12);
    assert_eq!(exact[2], 0.0);
    assert!((exact[3] - (1.2 + 0.8325 * 0.2)).abs() < 1e-12);
    let smooth = r.friction_torque(&qd, 0.01);
    assert!((smooth[0] - exact[0]).abs() < 1e-9);
    assert_eq!(smooth[2], 0.0);
    let slow = r.friction_torque(&jv(&[0.0, 0.0, 0.005, 0.0]), 0.01);
    assert!((slow[2] - (5.9 * 0.5_f64.tanh() + 3.963 * 0.005)).abs() < 1e-12);
    assert!(slow[4..].iter().all(|x| *x == 0.0));
}
