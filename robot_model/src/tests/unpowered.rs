//! What a category 0 stop does to a raised arm: the pure per-joint judgement, and the braked
//! ARMin III variant.

use std::path::Path;

use super::util::{armin3, armin3_text, deg, robots_dir};
use crate::{Category0Outcome, Patient, Robot, UnpoweredHold, after_category0};

const PATIENT: Patient = Patient {
    height_m: 1.70,
    mass_kg: 70.0,
};
const DEG: f64 = std::f64::consts::PI / 180.0;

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
fn armin3s_raised_arm_falls_onto_the_elevation_stop_and_takes_the_elbow_with_it() {
    let r = armin3().with_patient(&PATIENT);
    let after = after_category0(&r, &raised());
    let stop = r.joints[0].limits.stop_min;
    match after[0].outcome {
        Category0Outcome::Falls {
            to,
            onto_end_stop: true,
            peak_speed,
        } => {
            assert_eq!(to, stop);
            // The plant measures about 139 deg/s at the stop; the bound neglects viscous friction.
            assert!(
                (130.0 * DEG..170.0 * DEG).contains(&peak_speed),
                "{} deg/s",
                peak_speed / DEG
            );
        }
        other => panic!("elevation: {other:?}"),
    }
    assert!(after[0].residual_torque < -after[0].breakaway_torque);
    // The elbow holds in the posture (1.05 Nm against 1.2 Nm) but not once the elevation drops.
    assert!(after[3].residual_torque.abs() < after[3].breakaway_torque);
    assert!(after[3].set_off_by_others, "{:?}", after[3]);
    assert!(matches!(after[3].outcome, Category0Outcome::Falls { .. }));
    // Plane of elevation (vertical axis) and internal rotation (1:435 friction) hold.
    for j in [1, 2] {
        assert_eq!(
            after[j].outcome,
            Category0Outcome::Held { sink: 0.0 },
            "{j}"
        );
    }
}

#[test]
fn the_braked_variant_holds_the_raised_arm_after_the_brakes_engagement_sink() {
    let r = armin3_brakes().with_patient(&PATIENT);
    let after = after_category0(&r, &raised());
    for (j, a) in after.iter().enumerate() {
        let Category0Outcome::Held { sink } = a.outcome else {
            panic!("joint {j}: {a:?}");
        };
        assert!(!a.set_off_by_others);
        // 20 ms of engagement: a fraction of a degree before the brake catches the arm.
        assert!(sink < 1.0 * DEG, "joint {j} sinks {} deg", sink / DEG);
        if j == 0 {
            assert!(sink > 0.01 * DEG, "the engagement time is accounted for");
        }
    }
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
fn dynamic_braking_sinks_at_its_terminal_speed_and_a_weak_brake_falls() {
    let text = armin3_text().replace(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"dynamic_braking\"",
    );
    let r = Robot::from_toml_str(&text, Path::new("robots/edited.toml"))
        .unwrap()
        .with_patient(&PATIENT);
    let after = after_category0(&r, &raised());
    match after[0].outcome {
        Category0Outcome::Sinks {
            terminal_speed, to, ..
        } => {
            // Down to (about) the stop: the spring holds it a little above it.
            assert!(to < 50.0 * DEG, "{} deg", to / DEG);
            // Residual at most 23.9 Nm minus 0.95 Nm breakaway over 24.8 Nm s/rad.
            let bound = (23.9 - 0.95) / after[0].damping;
            assert!((24.7..24.9).contains(&after[0].damping));
            assert!(
                terminal_speed > 0.0 && terminal_speed <= bound,
                "{} deg/s",
                terminal_speed / DEG
            );
            // The plant's own test: under 40 deg/s.
            assert!(
                terminal_speed < 40.0 * DEG,
                "{} deg/s",
                terminal_speed / DEG
            );
        }
        other => panic!("elevation: {other:?}"),
    }
    // A brake below the residual slips: the arm falls, slower than without it.
    let text = armin3_text().replacen(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"brake\"\nbrake_torque_nm = 5.0",
        1,
    );
    let weak = Robot::from_toml_str(&text, Path::new("robots/edited.toml"))
        .unwrap()
        .with_patient(&PATIENT);
    let (
        Category0Outcome::Falls { peak_speed: w, .. },
        Category0Outcome::Falls { peak_speed: n, .. },
    ) = (
        after_category0(&weak, &raised())[0].outcome,
        after_category0(&armin3().with_patient(&PATIENT), &raised())[0].outcome,
    )
    else {
        panic!("both fall");
    };
    assert!(w < n, "{w} vs {n}");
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
