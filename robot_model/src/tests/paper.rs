//! Acceptance tests from the ARMin III paper (the ARMin III paper (Nef, Guidali, Riener 2009)): gravity on M1 (eq. (17)), the spring
//! compensation (eq. (18)-(20), section 3.3) and the patient fit (eq. (14)-(15), Table 4).

use super::util::{armin3, deg};
use crate::Robot;

const TAU_G1_PAPER: f64 = 27.88;

/// Eq. (17) evaluated from the robot file's data: masses from the links, levers along the
/// humerus from a1, measured in the link frames (arm elevation: -z; M3: elbow at lu, its COM
/// y proximal of it; M4: COM x along the forearm).
fn eq17_from_file(r: &Robot, r_cg1: Option<f64>) -> f64 {
    let lu = -r.joints[2].dh.d;
    let l1 = &r.joints[0].link;
    let l3 = &r.joints[2].link;
    let l4 = &r.joints[3].link;
    let r_cg1 = r_cg1.unwrap_or(-l1.com_m[2]);
    let lever3 = lu - l3.com_m[1]; // = lu - q7 + r_cg3
    let lever4 = lu + l4.com_m[0]; // = lu + r_cg4
    (r_cg1 * l1.mass_kg + lever3 * l3.mass_kg + lever4 * l4.mass_kg) * -r.gravity.z
}

#[test]
fn gravity_on_m1_at_lu_30cm_horizontal_elbow_extended_is_eq_17() {
    let r = armin3();
    let lu = -r.joints[2].dh.d;
    assert_eq!(lu, 0.30);
    let g1 = r.gravity_torque(&deg(&[90.0, 0.0, 0.0, 0.0]))[0];
    // The model is eq. (17) for the file's masses and levers ...
    let eq17 = eq17_from_file(&r, None);
    assert!((g1 - eq17).abs() < 1e-9, "model {g1} vs eq. (17) {eq17}");
    // ... the levers are Table 5's: r_cg3 = 0.02 m past lu - q7 (q7 = 9 cm), r_cg4 = 0.17 m.
    assert!((lu - r.joints[2].link.com_m[1] - (lu - 0.09 + 0.02)).abs() < 1e-12);
    assert!((r.joints[3].link.com_m[0] - 0.17).abs() < 1e-12);
    // ... and within 5 % of the paper's 27.88 Nm (26.78 Nm: note g's r_cg1 with d = 36 mm).
    assert!((g1 - TAU_G1_PAPER).abs() / TAU_G1_PAPER < 0.05, "{g1} Nm");
    assert!((g1 - 26.78).abs() < 0.01, "{g1}");
    // The paper's 27.88 Nm is eq. (17) with Table 5's r_cg1 = 0.6 (lu - d) - 0.02 m taken at d = 0.
    let paper = eq17_from_file(&r, Some(0.6 * lu - 0.02));
    assert!((paper - TAU_G1_PAPER).abs() < 0.01, "{paper}");
}

#[test]
fn gravity_on_m1_varies_with_the_sine_of_elevation_and_is_largest_with_extended_elbow() {
    let r = armin3();
    let g90 = r.gravity_torque(&deg(&[90.0, 0.0, 0.0, 0.0]))[0];
    for theta1 in [46.0_f64, 60.0, 77.0, 120.0, 140.0] {
        for theta2 in [-47.0, 0.0, 90.0, 135.0] {
            let g = r.gravity_torque(&deg(&[theta1, theta2, 0.0, 0.0]))[0];
            assert!((g - g90 * theta1.to_radians().sin()).abs() < 1e-9);
        }
        for theta4 in [30.0, 90.0, 123.0] {
            let g = r.gravity_torque(&deg(&[theta1, 0.0, 0.0, theta4]))[0];
            assert!(g < g90 * theta1.to_radians().sin());
        }
    }
    // Plane of elevation has a vertical axis: no gravity torque (section 2.7).
    assert!(r.gravity_torque(&deg(&[90.0, 40.0, 30.0, 60.0]))[1].abs() < 1e-12);
}

#[test]
fn spring_force_at_zero_elevation_is_937_n() {
    let r = armin3();
    let s = r.spring.unwrap();
    assert_eq!(s.joint, 0);
    let f0 = s.force(0.0);
    assert!((f0 - 937.0).abs() / 937.0 < 0.02, "{f0} N");
    // Deflection s_max = |DC| + |CF| - x0 = 92 mm, and the force is largest there.
    assert!((s.cable_length(0.0) - s.cable_offset_m - 0.092).abs() < 1e-12);
    for t in [10.0_f64, 46.0, 90.0, 140.0] {
        assert!(s.force(t.to_radians()) < f0);
    }
    // The holding torque is zero with the arm hanging down and positive (raising) in the ROM.
    assert!(r.spring_torque(&deg(&[0.0]))[0].abs() < 1e-12);
    for t in [46.0, 90.0, 140.0] {
        assert!(r.spring_torque(&deg(&[t]))[0] > 0.0);
    }
    assert!(
        r.spring_torque(&deg(&[90.0, 10.0, 10.0, 10.0]))[1..]
            .iter()
            .all(|x| *x == 0.0)
    );
}

#[test]
fn spring_with_65mm_cable_offset_balances_eq_17_at_77_deg() {
    let r = armin3();
    let imbalance = |t: f64| r.spring_torque(&deg(&[t]))[0] - TAU_G1_PAPER * t.to_radians().sin();
    // Over-compensating low in the range, under-compensating high: one crossing, found by bisection.
    let (mut lo, mut hi) = (46.0, 140.0);
    assert!(imbalance(lo) > 0.0 && imbalance(hi) < 0.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if imbalance(mid) > 0.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    assert!((lo - 77.0).abs() < 2.0, "equilibrium at {lo} deg");
    assert!((lo - 77.08).abs() < 0.01, "equilibrium at {lo} deg");
}

#[test]
fn spring_without_offset_is_eq_19_and_eq_20_gives_4929_n_per_m() {
    let r = armin3();
    let mut s = r.spring.unwrap();
    s.cable_offset_m = 0.0;
    for t in [0.0_f64, 30.0, 77.0, 90.0, 140.0] {
        let q = t.to_radians();
        let eq19 = s.dc_m * s.cf_m * s.stiffness_n_per_m * q.sin();
        assert!((s.torque(q) - eq19).abs() < 1e-9);
    }
    // Eq. (20) for the paper's 27.88 Nm: the stiffness for exact compensation with zero offset.
    let k_ideal = TAU_G1_PAPER / (s.dc_m * s.cf_m);
    assert!((k_ideal - 4929.0).abs() < 1.0, "{k_ideal}");
    // Maximal deflection with zero offset: |DC| + |CF| = 157 mm.
    assert!((s.cable_length(0.0) - 0.157).abs() < 1e-12);
}

/// Table 4: body height (cm), d (mm), phi (deg).
const TABLE_4: [(f64, f64, f64); 13] = [
    (150.0, 31.76, 7.06),
    (155.0, 32.82, 7.54),
    (160.0, 33.88, 8.04),
    (165.0, 34.94, 8.56),
    (170.0, 36.00, 9.09),
    (175.0, 37.06, 9.63),
    (180.0, 38.12, 10.20),
    (185.0, 39.18, 10.78),
    (190.0, 40.24, 11.38),
    (195.0, 41.29, 11.99),
    (200.0, 42.35, 12.63),
    (205.0, 43.41, 13.28),
    (210.0, 44.47, 13.94),
];

#[test]
fn patient_fit_reproduces_table_4_d_and_eq_15_phi() {
    let r = armin3();
    for (h_cm, d_mm, phi_table) in TABLE_4 {
        let fit = r.patient_fit(h_cm / 100.0).unwrap();
        assert!(
            (fit.d_m * 1000.0 - d_mm).abs() < 0.05,
            "h {h_cm}: d {} mm",
            fit.d_m * 1000.0
        );
        // Eq. (14): d = 36 mm h / 170 cm; eq. (15): phi = asin(d / q3), q3 = 228 mm.
        let d = 0.036 * h_cm / 170.0;
        assert!((fit.d_m - d).abs() < 1e-15);
        assert!((fit.phi_rad - (d / 0.228).asin()).abs() < 1e-15);
        assert!((0.228 * fit.phi_rad.sin() - fit.d_m).abs() < 1e-15);
        // Table 4's phi column is asin(d_h (h / h_ref) / q3) (h / h_ref applied twice) ...
        let slip = (d * h_cm / 170.0 / 0.228).asin().to_degrees();
        assert!(
            (slip - phi_table).abs() < 0.01,
            "h {h_cm}: {slip} vs {phi_table}"
        );
        // ... close to asin(d / q3) h / h_ref, and not eq. (15) away from 170 cm.
        assert!((fit.phi_rad.to_degrees() * h_cm / 170.0 - phi_table).abs() < 0.05);
        if (h_cm - 170.0).abs() >= 10.0 {
            assert!((fit.phi_rad.to_degrees() - phi_table).abs() > 0.5);
        }
    }
    assert!((r.patient_fit(1.70).unwrap().phi_rad.to_degrees() - 9.085).abs() < 0.001);
}

#[test]
fn patient_fit_refuses_heights_outside_table_4() {
    let r = armin3();
    assert!(r.patient_fit(1.49).is_none());
    assert!(r.patient_fit(2.11).is_none());
    assert!(r.patient_fit(f64::NAN).is_none());
    assert!(r.patient_fit(1.50).is_some() && r.patient_fit(2.10).is_some());
}
