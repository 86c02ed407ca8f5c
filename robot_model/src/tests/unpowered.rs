//! The unpowered torques of a raised arm (the quasi-static check), and the braked ARMin III
//! variant.

use super::util::{armin3, armin3_text, deg, robots_dir};
use crate::{Patient, Robot, UnpoweredHold, UnpoweredTorques, unpowered_torques};

const PATIENT: Patient = Patient {
    height_m: 1.70,
    mass_kg: 70.0,
};

fn armin3_brakes() -> Robot {
    Robot::load(&robots_dir().join("armin3_brakes.toml")).unwrap()
}

/// The review's raised posture: 100 deg elevation, 70 deg elbow.
fn raised() -> crate::JointVector {
    deg(&[100.0, 0.0, 0.0, 70.0])
}

/// Largest |spring - gravity| per joint over a grid of the whole range of motion.
fn worst_residual(r: &Robot) -> [f64; 4] {
    let mut worst = [0.0f64; 4];
    for e in (46..=140).step_by(2) {
        for p in (-47..=135).step_by(8) {
            for i in (-91..=92).step_by(8) {
                for el in (0..=123).step_by(4) {
                    let q = deg(&[e as f64, p as f64, i as f64, el as f64]);
                    let g = r.gravity_torque(&q);
                    let s = r.spring_torque(&q);
                    for j in 0..4 {
                        worst[j] = worst[j].max((s[j] - g[j]).abs());
                    }
                }
            }
        }
    }
    worst
}

#[test]
fn in_the_raised_posture_the_elevation_breaks_away_and_the_elbow_holds_alone() {
    // Quasi-static only: the elbow holds while the elevation stands still (1.05 Nm against
    // 1.2 Nm); the integration (sim_plant::category0) shows it falls with the elevation.
    let t = unpowered_torques(&armin3().with_patient(&PATIENT), &raised());
    assert_eq!(t.len(), 4);
    assert!(t[0].residual_torque < -t[0].breakaway_torque, "{:?}", t[0]);
    assert!(!t[0].holds_alone());
    assert!(t[3].holds_alone(), "{:?}", t[3]);
    assert!(
        (t[3].residual_torque.abs() - 1.05).abs() < 0.05,
        "{:?}",
        t[3]
    );
    // The braked variant's brakes add to the breakaway torque.
    let b = unpowered_torques(&armin3_brakes().with_patient(&PATIENT), &raised());
    assert!((b[0].breakaway_torque - t[0].breakaway_torque - 36.0).abs() < 1e-9);
    assert!((b[3].breakaway_torque - t[3].breakaway_torque - 10.0).abs() < 1e-9);
    assert!(b.iter().all(UnpoweredTorques::holds_alone), "{b:?}");
    assert_eq!(b[0].residual_torque, t[0].residual_torque);
}

#[test]
fn the_variants_brakes_exceed_the_worst_residual_torque_over_the_range_of_motion() {
    // What the file's header states: 23.9 Nm (elevation) and 6.4 Nm (elbow) at worst, brakes
    // 1.5 times that.
    let worst = worst_residual(&armin3().with_patient(&PATIENT));
    assert!((worst[0] - 23.9).abs() < 0.1, "{worst:?}");
    assert!((worst[3] - 6.4).abs() < 0.1, "{worst:?}");
    let braked = armin3_brakes();
    for j in [0, 3] {
        let a = &braked.joints[j].actuator;
        let brake = a.unpowered_holding_torque();
        assert!(
            brake >= 1.5 * worst[j] && brake < a.max_joint_torque(),
            "joint {j}: brake {brake} Nm, worst residual {} Nm",
            worst[j]
        );
        assert_eq!(a.brake_engagement_time_s(), 0.02);
    }
}

#[test]
fn the_variant_differs_from_armin3_only_in_its_name_and_the_brake_keys() {
    let base: toml::Table = toml::from_str(&armin3_text()).unwrap();
    let text = std::fs::read_to_string(robots_dir().join("armin3_brakes.toml")).unwrap();
    let mut variant: toml::Table = toml::from_str(&text).unwrap();
    assert!(
        text.starts_with("# VARIANT, NOT THE PAPER'S ROBOT"),
        "the file says what it is on its first line"
    );
    let name = variant.remove("name").unwrap();
    assert!(name.as_str().unwrap().contains("not the paper's robot"));
    let joints = variant
        .get_mut("joints")
        .and_then(|j| j.as_array_mut())
        .unwrap();
    for (j, joint) in joints.iter_mut().enumerate() {
        let a = joint
            .get_mut("actuator")
            .and_then(|a| a.as_table_mut())
            .unwrap();
        let braked = a.remove("brake_torque_nm").is_some();
        a.remove("brake_engagement_time_s");
        assert_eq!(
            braked,
            j == 0 || j == 3,
            "brakes on elevation and elbow only"
        );
        if braked {
            assert_eq!(a["unpowered_hold"].as_str(), Some("brake"));
            a.insert("unpowered_hold".into(), "none".into());
        }
    }
    let mut base = base;
    base.remove("name");
    assert_eq!(variant, base);
    // And the loaded robots agree except in the holds.
    let (a, mut b) = (armin3(), armin3_brakes());
    assert!(matches!(
        b.joints[0].actuator.unpowered_hold,
        UnpoweredHold::Brake { .. }
    ));
    for j in &mut b.joints {
        j.actuator.unpowered_hold = UnpoweredHold::Nothing;
    }
    b.name = a.name.clone();
    b.source = a.source.clone();
    assert_eq!(a, b);
}
