//! What a category 0 stop does to the raised arm (100 deg elevation, 70 deg elbow) with the
//! 170 cm / 70 kg patient: ARMin III, its braked variant, and a dynamic-braking variant.

#![allow(clippy::unwrap_used)] // a panic is how a test fails

use std::path::Path;

use exo_config::PlantConfig;
use robot_model::{JointVector, MAX_JOINTS, Patient, Robot, unpowered_torques};

use super::{Category0Descent, MAX_WATCH_S, Verdict, after_category0};

const DEG: f64 = core::f64::consts::PI / 180.0;
const PERIOD: u64 = 1_000_000;
const PATIENT: Patient = Patient {
    height_m: 1.70,
    mass_kg: 70.0,
};

fn robot_file(name: &str) -> String {
    let path = format!("{}/../../robots/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(path).unwrap()
}

fn robot(text: &str) -> Robot {
    Robot::from_toml_str(text, Path::new("robots/edited.toml")).unwrap()
}

fn raised() -> JointVector {
    let mut q = [0.0; MAX_JOINTS];
    q[0] = 100.0 * DEG;
    q[3] = 70.0 * DEG;
    q
}

fn stop(r: &Robot) -> Category0Descent {
    after_category0(r, &PATIENT, &PlantConfig::default(), PERIOD, &raised())
}

#[test]
fn armin3s_raised_arm_falls_onto_the_elevation_stop_and_the_elbow_falls_with_it() {
    let r = robot(&robot_file("armin3.toml"));
    let d = stop(&r);
    assert!(d.at_rest, "{d:?}");
    assert!(d.watched_s < MAX_WATCH_S, "{d:?}");
    assert!(d.joints.iter().all(|a| !a.still_moving), "{d:?}");
    let (e, el) = (&d.joints[0], &d.joints[3]);
    assert_eq!(e.verdict, Verdict::Falls, "{d:?}");
    let stop_min = r.joints[0].limits.stop_min;
    assert!((e.end - stop_min).abs() < 0.5 * DEG, "{} deg", e.end / DEG);
    let impact = e.end_stop_impact_speed.expect("hits its stop");
    assert!(impact > 100.0 * DEG, "{} deg/s", impact / DEG);
    // The elbow held alone in the posture (the quasi-static check says so), yet falls with the
    // elevation: far below 66 deg, towards its own stop, faster than its therapy speed.
    assert!(unpowered_torques(&r.with_patient(&PATIENT), &raised())[3].holds_alone());
    assert_eq!(el.verdict, Verdict::Falls, "{d:?}");
    assert!(el.end < 20.0 * DEG, "elbow ends at {} deg", el.end / DEG);
    assert!(el.largest_travel > 50.0 * DEG, "{d:?}");
    assert!(el.peak_speed > 100.0 * DEG, "{} deg/s", el.peak_speed / DEG);
    // The plane of elevation (vertical axis) and the internal rotation (1:435 friction) are
    // held alone, but the falling elevation and elbow drag them along a few degrees (the
    // coupling the quasi-static check cannot see): about 5 and 1 deg.
    for (j, at_most) in [(1, 10.0), (2, 3.0)] {
        let a = &d.joints[j];
        assert!(a.largest_travel > 0.5 * DEG, "joint {j}: {d:?}");
        assert!(a.largest_travel < at_most * DEG, "joint {j}: {d:?}");
        assert_ne!(a.verdict, Verdict::Falls, "joint {j}: {d:?}");
    }
}

#[test]
fn the_braked_variant_holds_the_raised_arm_within_a_degree() {
    let r = robot(&robot_file("armin3_brakes.toml"));
    let d = stop(&r);
    assert!(d.at_rest, "{d:?}");
    for (j, a) in d.joints.iter().enumerate() {
        assert_eq!(a.verdict, Verdict::Held, "joint {j}: {d:?}");
        assert!(a.largest_travel < 1.0 * DEG, "joint {j}: {d:?}");
        assert_eq!(a.end_stop_impact_speed, None);
    }
    // The 20 ms engagement time is accounted for: the elevation sinks a little first.
    assert!(d.joints[0].largest_travel > 0.01 * DEG, "{d:?}");
}

#[test]
fn with_dynamic_braking_the_arm_sinks_no_faster_than_its_terminal_speed() {
    let text = robot_file("armin3.toml").replace(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"dynamic_braking\"",
    );
    let r = robot(&text);
    let loaded = r.with_patient(&PATIENT);
    let d = stop(&r);
    // Terminal speed (|spring - gravity| - breakaway) / damping, largest along the way (a grid
    // over the joints' ways from the posture to where they ended).
    for j in [0, 3] {
        let mut terminal = 0.0f64;
        for i in 0..=100 {
            let s = f64::from(i) / 100.0;
            let mut q = raised();
            for k in 0..4 {
                q[k] += s * (d.joints[k].end - d.joints[k].start);
            }
            let t = unpowered_torques(&loaded, &q)[j];
            terminal = terminal.max((t.residual_torque.abs() - t.breakaway_torque) / t.damping);
        }
        let a = &d.joints[j];
        assert!(
            a.peak_speed <= 1.05 * terminal + 0.2 * DEG,
            "joint {j}: peak {} deg/s, terminal {} deg/s",
            a.peak_speed / DEG,
            terminal / DEG
        );
    }
    let e = &d.joints[0];
    assert_eq!(e.verdict, Verdict::Sinks, "{d:?}");
    // Slowly enough that it still sinks after the watch, and says so.
    assert!(!d.at_rest && e.still_moving, "{d:?}");
    assert!(
        e.largest_travel > 10.0 * DEG,
        "it sinks, it is not held: {d:?}"
    );
    assert!(e.peak_speed < 40.0 * DEG, "{d:?}");
}

#[test]
fn the_prediction_is_the_plants_own_unpowered_motion() {
    // The same plant stepped by hand from the same posture (brakes engaged from the start: the
    // unbraked robot does not care) ends where the prediction says.
    let r = robot(&robot_file("armin3.toml"));
    let d = stop(&r);
    let config = PlantConfig {
        initial_posture_deg: Some(vec![100.0, 0.0, 0.0, 70.0]),
        ..PlantConfig::default()
    };
    let mut p = crate::Plant::new(&r, &PATIENT, &config, PERIOD, 0, 1, 0);
    let cycles = (d.watched_s / (PERIOD as f64 * 1e-9)).round() as usize;
    for _ in 0..cycles {
        p.step(None, None);
    }
    let t = p.truth();
    for j in 0..4 {
        assert!((t.q[j] - d.joints[j].end).abs() < 1e-9, "joint {j}");
    }
}
