//! The patient's arm segments on the robot's links (Winter's anthropometric data).

use glam::DVec3;

use super::util::{armin3, armin3_lower_arm, deg};
use crate::Patient;

#[test]
fn patient_adds_five_percent_of_body_mass_to_the_attachment_links() {
    let r = armin3();
    let p = Patient {
        height_m: 1.70,
        mass_kg: 70.0,
    };
    let with = r.with_patient(&p);
    assert!((r.added_patient_mass(&p) - 3.5).abs() < 1e-12);
    // Upper arm 2.8 % on M3's link; forearm 1.6 % and hand 0.6 % on the elbow link.
    assert!((with.joints[2].link.mass_kg - (3.61 + 1.96)).abs() < 1e-12);
    assert!((with.joints[3].link.mass_kg - (2.315 + 1.12 + 0.42)).abs() < 1e-12);
    assert_eq!(with.joints[0].link, r.joints[0].link);
    assert_eq!(with.joints[1].link, r.joints[1].link);
    let total = |r: &crate::Robot| r.joints.iter().map(|j| j.link.mass_kg).sum::<f64>();
    assert!((total(&with) - total(&r) - 3.5).abs() < 1e-12);
    // Forearm and hand centres of mass along the forearm (Winter: 0.430 of 0.146 h; the hand's
    // 0.506 of 0.108 h beyond the wrist).
    let (fa, hand) = (0.146 * 1.70, 0.108 * 1.70);
    let com = (2.315 * 0.17 + 1.12 * 0.430 * fa + 0.42 * (fa + 0.506 * hand)) / (2.315 + 1.54);
    assert!((with.joints[3].link.com_m[0] - com).abs() < 1e-12);
    assert_eq!(with.joints[3].link.com_m[1], 0.0);
}

#[test]
fn patient_weight_adds_to_the_gravity_torque_on_m1() {
    let r = armin3();
    let p = Patient {
        height_m: 1.80,
        mass_kg: 80.0,
    };
    let with = r.with_patient(&p);
    let q = deg(&[90.0, 0.0, 0.0, 0.0]);
    let added = with.gravity_torque(&q)[0] - r.gravity_torque(&q)[0];
    // Levers from a1: humerus head at d = 36 mm, elbow at lu = 0.30 m.
    let (ua, fa, hand) = (0.186 * 1.8, 0.146 * 1.8, 0.108 * 1.8);
    let moment = 0.028 * 80.0 * (0.036 + 0.436 * ua)
        + 0.016 * 80.0 * (0.30 + 0.430 * fa)
        + 0.006 * 80.0 * (0.30 + fa + 0.506 * hand);
    assert!(
        (added - moment * 9.81).abs() < 1e-9,
        "{added} vs {}",
        moment * 9.81
    );
}

#[test]
fn patient_inertia_is_about_the_segment_axis() {
    let r = armin3();
    let p = Patient {
        height_m: 1.70,
        mass_kg: 70.0,
    };
    let with = r.with_patient(&p);
    // The upper arm lies along -y of M3's link: its share of iyy (axial) is small, of ixx large.
    let ua: f64 = 0.186 * 1.70;
    let m = 1.96;
    let transverse = m * (0.322 * ua).powi(2);
    let base = &r.joints[2].link;
    let got = &with.joints[2].link;
    assert!(
        got.inertia_kgm2[1] - base.inertia_kgm2[1] < got.inertia_kgm2[0] - base.inertia_kgm2[0]
    );
    assert!(got.inertia_kgm2[0] - base.inertia_kgm2[0] > transverse);
    // Products stay consistent with a tensor (positive definite mass matrix is tested elsewhere).
    assert!(got.inertia_products_kgm2.iter().all(|x| x.is_finite()));
}

#[test]
fn lower_arm_variant_carries_forearm_and_hand_on_the_module() {
    let r = armin3_lower_arm();
    let p = Patient {
        height_m: 1.60,
        mass_kg: 60.0,
    };
    let with = r.with_patient(&p);
    assert!((r.added_patient_mass(&p) - 3.0).abs() < 1e-12);
    assert!((with.joints[4].link.mass_kg - r.joints[4].link.mass_kg - 0.96).abs() < 1e-12);
    assert!((with.joints[5].link.mass_kg - r.joints[5].link.mass_kg - 0.36).abs() < 1e-12);
    // The hand's centre of mass is 0.506 of its length beyond the wrist, along the hand.
    let q = deg(&[0.0; 6]);
    let frames = r.link_frames(&q);
    let hand_com = frames[5].transform_point3(DVec3::new(0.506 * 0.108 * 1.6, 0.0, 0.0));
    let combined = frames[5].transform_point3(DVec3::from_array(with.joints[5].link.com_m));
    let own = frames[5].transform_point3(DVec3::from_array(r.joints[5].link.com_m));
    let want = (own * 0.35 + hand_com * 0.36) / 0.71;
    assert!((combined - want).length() < 1e-12);
}

#[test]
fn an_invalid_patient_adds_nothing() {
    let r = armin3();
    for p in [
        Patient {
            height_m: f64::NAN,
            mass_kg: 70.0,
        },
        Patient {
            height_m: 1.7,
            mass_kg: -1.0,
        },
        Patient {
            height_m: 0.0,
            mass_kg: 70.0,
        },
    ] {
        assert_eq!(r.with_patient(&p), r);
        assert_eq!(r.added_patient_mass(&p), 0.0);
    }
}
