//! Forward kinematics: ARMin III's joint angles mean what the paper's angles mean, the humerus
//! head travels on eq. (12)'s circle, and both DH conventions describe the same chain.

use glam::DVec3;

use super::util::{Rng, TestJoint, armin3, armin3_lower_arm, build, deg};

fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
    (a - b).length() < tol
}

#[test]
fn arm_hanging_down_at_zero() {
    let r = armin3();
    let q = deg(&[0.0, 0.0, 0.0, 0.0]);
    // a1 sits at (0, d, 0); humerus head d below it; hand lu + ll below a1.
    assert!(close(
        r.humerus_head(&q),
        DVec3::new(0.0, 0.036, -0.036),
        1e-12
    ));
    assert!(close(r.end_point(&q), DVec3::new(0.0, 0.036, -0.60), 1e-12));
}

#[test]
fn arm_elevation_raises_the_arm_laterally_in_the_frontal_plane() {
    let r = armin3();
    let q = deg(&[90.0, 0.0, 0.0, 0.0]);
    // Horizontal, pointing to the right (-y) for the right arm; humerus head on a2 at the origin.
    assert!(close(r.humerus_head(&q), DVec3::ZERO, 1e-12));
    assert!(close(
        r.end_point(&q),
        DVec3::new(0.0, 0.036 - 0.60, 0.0),
        1e-12
    ));
    let q = deg(&[140.0, 0.0, 0.0, 0.0]);
    assert!(r.end_point(&q).z > 0.4);
}

#[test]
fn plane_of_elevation_turns_about_the_vertical_towards_the_front() {
    let r = armin3();
    let q = deg(&[90.0, 90.0, 0.0, 0.0]);
    // Arm horizontal and straight forward (flexion).
    let hand = r.end_point(&q);
    assert!(close(hand, DVec3::new(0.564, 0.0, 0.0), 1e-12), "{hand}");
    // The plane-of-elevation axis is vertical: it never changes the height of a point.
    let mut rng = Rng::new(7);
    for _ in 0..20 {
        let mut q = rng.config(&r);
        let before = r.end_point(&q);
        q[1] = rng.range(-0.8, 2.3);
        assert!((r.end_point(&q).z - before.z).abs() < 1e-12);
    }
}

#[test]
fn elbow_flexion_brings_the_hand_forward_and_internal_rotation_medially() {
    let r = armin3();
    let q = deg(&[0.0, 0.0, 0.0, 90.0]);
    // Elbow at (0, d, -lu); forearm forward.
    assert!(close(
        r.end_point(&q),
        DVec3::new(0.30, 0.036, -0.30),
        1e-12
    ));
    let q = deg(&[0.0, 0.0, 90.0, 90.0]);
    // Internal rotation turns the forearm towards the body (+y for the right arm).
    assert!(close(
        r.end_point(&q),
        DVec3::new(0.0, 0.036 + 0.30, -0.30),
        1e-12
    ));
}

#[test]
fn humerus_head_travels_on_the_circle_of_eq_12() {
    let r = armin3();
    let d = 0.036;
    for theta1 in [0.0_f64, 30.0, 46.0, 77.0, 90.0, 120.0, 140.0] {
        let q = deg(&[theta1, 0.0, 0.0, 0.0]);
        let hh = r.humerus_head(&q);
        let t = theta1.to_radians();
        // Eq. (12) with centre M1 = a1 = (0, d, 0): lateral offset -d cos(theta1 - 90 deg) (to -y),
        // vertical d sin(theta1 - 90 deg).
        let want = DVec3::new(
            0.0,
            d - d * (t - std::f64::consts::FRAC_PI_2).cos(),
            d * (t - std::f64::consts::FRAC_PI_2).sin(),
        );
        assert!(close(hh, want, 1e-12), "theta1 {theta1}: {hh} vs {want}");
        // Joints 3 and 4 do not move the humerus head.
        let q2 = deg(&[theta1, 0.0, 60.0, 100.0]);
        assert!(close(r.humerus_head(&q2), hh, 1e-12));
    }
}

#[test]
fn link_frames_are_rigid_and_identity_beyond_dof() {
    let r = armin3_lower_arm();
    let mut rng = Rng::new(3);
    for _ in 0..20 {
        let q = rng.config(&r);
        let frames = r.link_frames(&q);
        for f in &frames[..r.dof()] {
            let m = f.matrix3;
            assert!((m.determinant() - 1.0).abs() < 1e-12);
            assert!(
                (m.transpose() * m - glam::DMat3::IDENTITY)
                    .to_cols_array()
                    .iter()
                    .all(|x| x.abs() < 1e-12)
            );
        }
        for f in &frames[r.dof()..] {
            assert_eq!(*f, glam::DAffine3::IDENTITY);
        }
    }
}

#[test]
fn lower_arm_module_extends_the_forearm_and_moves_the_hand() {
    let r = armin3_lower_arm();
    let q = deg(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    // Hand grip: elbow (lu = 0.30 below a1), forearm 0.25, grip 0.07.
    assert!(close(r.end_point(&q), DVec3::new(0.0, 0.036, -0.62), 1e-12));
    // Elbow at 90 deg: forearm forward; wrist flexion bends the hand towards the palm (medial).
    let q = deg(&[0.0, 0.0, 0.0, 90.0, 0.0, 90.0]);
    assert!(
        close(
            r.end_point(&q),
            DVec3::new(0.25, 0.036 + 0.07, -0.30),
            1e-12
        ),
        "{}",
        r.end_point(&q)
    );
    // Pro/supination turns about the forearm: the wrist stays, the flexed hand swings.
    let q0 = deg(&[0.0, 0.0, 0.0, 90.0, 0.0, 90.0]);
    let q1 = deg(&[0.0, 0.0, 0.0, 90.0, 90.0, 90.0]);
    let wrist = DVec3::new(0.25, 0.036, -0.30);
    assert!(((r.end_point(&q0) - wrist).length() - 0.07).abs() < 1e-12);
    assert!(((r.end_point(&q1) - wrist).length() - 0.07).abs() < 1e-12);
    // Supination of the right forearm turns the palm up: the flexed hand points up.
    assert!(
        close(r.end_point(&q1), wrist + DVec3::new(0.0, 0.0, 0.07), 1e-12),
        "{}",
        r.end_point(&q1)
    );
}

#[test]
fn standard_and_modified_dh_give_the_same_planar_arm() {
    let (l1, l2) = (0.4, 0.3);
    let std_robot = build(
        "standard",
        [0.0, 0.0, -9.81],
        &[
            TestJoint::revolute(
                "j1",
                [l1, 0.0, 0.0, 0.0],
                1.0,
                [-0.2, 0.0, 0.0],
                [0.01, 0.01, 0.01],
            ),
            TestJoint::revolute(
                "j2",
                [l2, 0.0, 0.0, 0.0],
                1.0,
                [-0.15, 0.0, 0.0],
                [0.01, 0.01, 0.01],
            ),
        ],
        &["j1", "j2"],
    );
    let mod_robot = build(
        "modified",
        [0.0, 0.0, -9.81],
        &[
            TestJoint::revolute(
                "j1",
                [0.0, 0.0, 0.0, 0.0],
                1.0,
                [0.2, 0.0, 0.0],
                [0.01, 0.01, 0.01],
            ),
            TestJoint::revolute(
                "j2",
                [l1, 0.0, 0.0, 0.0],
                1.0,
                [0.15, 0.0, 0.0],
                [0.01, 0.01, 0.01],
            ),
        ],
        &["j1", "j2"],
    );
    let mut rng = Rng::new(11);
    for _ in 0..10 {
        let q = rng.config(&std_robot);
        let (a, b) = (q[0], q[0] + q[1]);
        let elbow = DVec3::new(l1 * a.cos(), l1 * a.sin(), 0.0);
        let tip = elbow + DVec3::new(l2 * b.cos(), l2 * b.sin(), 0.0);
        // Standard: link 2's frame at the tip. Modified: link 2's frame at the elbow.
        assert!(close(std_robot.link_frames(&q)[1].translation, tip, 1e-12));
        assert!(close(
            mod_robot.link_frames(&q)[1].translation,
            elbow,
            1e-12
        ));
    }
}
