//! Loading the robot files: values as written, conversions, and every kind of refusal naming the
//! file, the key, the value and what is allowed.

use std::path::Path;

use super::util::{armin3, armin3_lower_arm, armin3_path, armin3_text};
use crate::{DhConvention, JointKind, Robot, RobotLoadError};

fn load_modified(from: &str, to: &str) -> RobotLoadError {
    let text = armin3_text();
    assert!(text.contains(from), "robot file does not contain {from:?}");
    let text = text.replacen(from, to, 1);
    Robot::from_toml_str(&text, Path::new("robots/edited.toml")).unwrap_err()
}

fn assert_invalid(err: &RobotLoadError, want_key: &str) {
    match err {
        RobotLoadError::Invalid {
            file,
            key,
            value,
            allowed,
        } => {
            assert_eq!(file, Path::new("robots/edited.toml"));
            assert_eq!(key, want_key, "{err}");
            assert!(!value.is_empty() && !allowed.is_empty(), "{err}");
        }
        other => panic!("expected Invalid at {want_key}, got {other:?}"),
    }
    let shown = err.to_string();
    assert!(
        shown.contains("robots/edited.toml") && shown.contains(want_key),
        "{shown}"
    );
}

fn assert_parse(err: &RobotLoadError, want_key: &str) {
    match err {
        RobotLoadError::Parse { file, key, message } => {
            assert_eq!(file, Path::new("robots/edited.toml"));
            assert_eq!(key, want_key, "{message}");
        }
        other => panic!("expected Parse at {want_key}, got {other:?}"),
    }
    let shown = err.to_string();
    assert!(shown.contains("robots/edited.toml"), "{shown}");
}

#[test]
fn armin3_loads_in_paper_axis_order_with_chain_m2_m1_m3_m4() {
    let r = armin3();
    assert_eq!(r.name, "ARMin III");
    assert_eq!(r.dof(), 4);
    let names: Vec<&str> = r.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "arm_elevation",
            "plane_of_elevation",
            "internal_rotation",
            "elbow"
        ]
    );
    assert_eq!(r.chain_order, vec![1, 0, 2, 3]);
    assert_eq!(r.convention, DhConvention::Standard);
    assert_eq!(r.joint_index("elbow"), Some(3));
    assert_eq!(r.joint_index("shoulder"), None);
    assert!(r.joints.iter().all(|j| j.kind == JointKind::Revolute));
    assert_eq!(r.ft_sensors.len(), 2);
    assert_eq!(r.source, armin3_path());
}

#[test]
fn armin3_limits_are_table_5_in_radians() {
    let r = armin3();
    let rom: Vec<(f64, f64)> = r
        .joints
        .iter()
        .map(|j| (j.limits.rom_min.to_degrees(), j.limits.rom_max.to_degrees()))
        .collect();
    let want = [(46.0, 140.0), (-47.0, 135.0), (-91.0, 92.0), (0.0, 123.0)];
    for (got, want) in rom.iter().zip(want) {
        assert!(
            (got.0 - want.0).abs() < 1e-9 && (got.1 - want.1).abs() < 1e-9,
            "{got:?} vs {want:?}"
        );
    }
    for j in &r.joints {
        // Table 5's ROM is where the mechanical end stops are.
        assert!(j.limits.stop_min == j.limits.rom_min && j.limits.stop_max == j.limits.rom_max);
        assert!(j.limits.therapy_speed <= j.limits.max_speed);
    }
    let max: Vec<f64> = r
        .joints
        .iter()
        .map(|j| j.limits.max_speed.to_degrees())
        .collect();
    for (got, want) in max.iter().zip([176.0, 178.0, 102.0, 163.0]) {
        assert!((got - want).abs() < 1e-9);
    }
    let therapy: Vec<f64> = r
        .joints
        .iter()
        .map(|j| j.limits.therapy_speed.to_degrees())
        .collect();
    // Axis 3 is capped at the robot's 102 deg/s (Table 1 asks 150).
    for (got, want) in therapy.iter().zip([71.0, 60.0, 102.0, 91.0]) {
        assert!((got - want).abs() < 1e-9);
    }
}

#[test]
fn armin3_actuation_is_table_3_and_5() {
    let r = armin3();
    let ratios: Vec<f64> = r.joints.iter().map(|j| j.actuator.gear_ratio()).collect();
    assert_eq!(ratios, [100.0, 100.0, 435.0, 100.0]);
    let limits: Vec<f64> = r
        .joints
        .iter()
        .map(|j| j.actuator.current_limit_a)
        .collect();
    assert_eq!(limits, [10.0, 10.0, 3.0, 10.0]);
    for j in &r.joints {
        assert_eq!(j.actuator.torque_constant_nm_per_a, 0.052);
        assert_eq!(j.encoder.counts_per_motor_rev, 1000.0);
        let per_amp = 0.052 * j.actuator.gear_ratio() * j.actuator.efficiency;
        assert!((j.actuator.torque_per_amp() - per_amp).abs() < 1e-12);
        assert!(
            (j.actuator.max_joint_torque() - per_amp * j.actuator.current_limit_a).abs() < 1e-12
        );
    }
    // Table 5's measured maximal torques, reproduced by the efficiencies.
    for (j, want) in [(0, 37.76), (1, 33.28), (3, 32.0)] {
        let got = r.joints[j].actuator.max_joint_torque();
        assert!((got - want).abs() / want < 1e-3, "axis {}: {got} Nm", j + 1);
    }
    assert!(r.joints[2].actuator.max_joint_torque() > 38.5);
    // Encoder resolution: 2 pi / (1000 * ratio).
    let res = r.joints[2].rad_per_count();
    assert!((res - std::f64::consts::TAU / 435_000.0).abs() < 1e-15);
}

#[test]
fn pot_conversion_round_trips_and_is_linear() {
    let r = armin3();
    for j in &r.joints {
        let lo = j.position_to_pot_code(j.pot.angle_min);
        let hi = j.position_to_pot_code(j.pot.angle_max);
        assert!((lo - f64::from(j.pot.code_min)).abs() < 1e-9);
        assert!((hi - f64::from(j.pot.code_max)).abs() < 1e-9);
        let mid = 0.5 * (j.limits.rom_min + j.limits.rom_max);
        for q in [j.limits.stop_min, mid, j.limits.rom_max, j.limits.stop_max] {
            let code = j.position_to_pot_code(q);
            assert!(code >= 0.0 && code <= f64::from(j.pot.adc_max_code));
            assert!((j.pot_code_to_position(code) - q).abs() < 1e-12);
        }
        assert_eq!(j.pot.adc_max_code, 65535);
    }
}

#[test]
fn lower_arm_variant_has_six_joints_and_a_1_95_kg_module() {
    let r = armin3_lower_arm();
    assert_eq!(r.dof(), 6);
    assert_eq!(r.chain_order, vec![1, 0, 2, 3, 4, 5]);
    assert_eq!(r.joint_index("pro_supination"), Some(4));
    assert_eq!(r.joint_index("wrist"), Some(5));
    let rom5 = (
        r.joints[4].limits.rom_min.to_degrees(),
        r.joints[4].limits.rom_max.to_degrees(),
    );
    let rom6 = (
        r.joints[5].limits.rom_min.to_degrees(),
        r.joints[5].limits.rom_max.to_degrees(),
    );
    assert!((rom5.0 + 70.0).abs() < 1e-9 && (rom5.1 - 70.0).abs() < 1e-9);
    assert!((rom6.0 + 35.0).abs() < 1e-9 && (rom6.1 - 50.0).abs() < 1e-9);
    // The module: the fixed part on the elbow link (0.85 kg of its 1.75 kg) plus the two links.
    let module = 0.85 + r.joints[4].link.mass_kg + r.joints[5].link.mass_kg;
    assert!((module - 1.95).abs() < 1e-12);
    assert!((r.joints[3].link.mass_kg - 1.75).abs() < 1e-12);
    // Axes 1..3 are the same as in the 4-joint robot.
    let base = armin3();
    for j in 0..3 {
        assert_eq!(r.joints[j], base.joints[j]);
    }
}

#[test]
fn link_parts_are_combined_with_the_parallel_axis_theorem() {
    let r = armin3();
    let l = &r.joints[0].link;
    assert!((l.mass_kg - 5.77).abs() < 1e-12);
    // Table 5 note g: r_cg1 = (0.105 * 2.28 + 0.164 * 3.49) / 5.77.
    let r_cg1 = (0.105 * 2.28 + 0.164 * 3.49) / 5.77;
    assert!((l.com_m[2] + r_cg1).abs() < 1e-12);
    let dz1 = 0.105 - r_cg1;
    let dz2 = 0.164 - r_cg1;
    let ixx = 0.004 + 0.016 + 2.28 * dz1 * dz1 + 3.49 * dz2 * dz2;
    assert!((l.inertia_kgm2[0] - ixx).abs() < 1e-12);
    assert!((l.inertia_kgm2[2] - 0.012).abs() < 1e-12);
}

#[test]
fn malformed_toml_is_a_parse_error_with_line() {
    let err = Robot::from_toml_str("name = \"x\"\n[joints\n", Path::new("robots/edited.toml"))
        .unwrap_err();
    assert_parse(&err, "");
    assert!(err.to_string().contains("line 2"), "{err}");
}

#[test]
fn missing_key_names_the_full_key() {
    let err = load_modified("current_limit_a = 3.0", "");
    assert_parse(&err, "joints[2].actuator.current_limit_a");
    assert!(err.to_string().contains("missing field"), "{err}");
}

#[test]
fn wrong_type_names_key_and_value() {
    let err = load_modified("current_limit_a = 3.0", "current_limit_a = \"3 A\"");
    assert_parse(&err, "joints[2].actuator.current_limit_a");
    assert!(err.to_string().contains("3 A"), "{err}");
}

#[test]
fn unknown_key_is_refused() {
    let err = load_modified(
        "stiffness_n_per_m = 10185.0",
        "stiffness_n_per_m = 10185.0\nstiffnes = 1.0",
    );
    assert_parse(&err, "spring.stiffnes");
    assert!(err.to_string().contains("unknown field"), "{err}");
}

#[test]
fn negative_current_limit_is_refused_with_its_key() {
    let err = load_modified("current_limit_a = 3.0", "current_limit_a = -3.0");
    assert_invalid(&err, "joints[2].actuator.current_limit_a");
    assert!(err.to_string().contains("-3.0"), "{err}");
}

#[test]
fn more_than_eight_joints_are_refused() {
    let text = armin3_text();
    let start = text.find("# --- axis 3").unwrap();
    let end = text.find("# --- axis 4").unwrap();
    let extra = text[start..end].replace("name = \"internal_rotation\"", "name = \"extra_{}\"");
    let mut more = text[..end].to_string();
    for i in 0..5 {
        more.push_str(&extra.replace("{}", &i.to_string()));
    }
    more.push_str(&text[end..]);
    let err = Robot::from_toml_str(&more, Path::new("robots/edited.toml")).unwrap_err();
    assert_invalid(&err, "joints");
    assert!(err.to_string().contains("9 joints"), "{err}");
}

#[test]
fn chain_order_must_be_a_permutation() {
    let err = load_modified(
        "chain_order = [\"plane_of_elevation\", \"arm_elevation\", \"internal_rotation\", \"elbow\"]",
        "chain_order = [\"plane_of_elevation\", \"arm_elevation\", \"arm_elevation\", \"elbow\"]",
    );
    assert_invalid(&err, "chain_order[2]");
    let err = load_modified(
        "chain_order = [\"plane_of_elevation\", \"arm_elevation\", \"internal_rotation\", \"elbow\"]",
        "chain_order = [1, 0, 2]",
    );
    assert_invalid(&err, "chain_order");
    let err = load_modified(
        "chain_order = [\"plane_of_elevation\", \"arm_elevation\", \"internal_rotation\", \"elbow\"]",
        "chain_order = [1, 0, 2, 4]",
    );
    assert_invalid(&err, "chain_order[3]");
    // Indices are accepted as well as names.
    let text = armin3_text().replacen(
        "chain_order = [\"plane_of_elevation\", \"arm_elevation\", \"internal_rotation\", \"elbow\"]",
        "chain_order = [1, 0, 2, 3]",
        1,
    );
    assert_eq!(
        Robot::from_toml_str(&text, Path::new("x.toml")).unwrap(),
        Robot {
            source: "x.toml".into(),
            ..armin3()
        }
    );
}

#[test]
fn non_positive_mass_and_gear_ratio_are_refused() {
    let err = load_modified("mass_kg = 3.61", "mass_kg = 0.0");
    assert_invalid(&err, "joints[2].link.mass_kg");
    let err = load_modified("mass_kg = 2.28", "mass_kg = -2.28");
    assert_invalid(&err, "joints[0].link.parts[0].mass_kg");
    let err = load_modified("gear_stages = [30.0, 14.5]", "gear_stages = [30.0, 0.0]");
    assert_invalid(&err, "joints[2].actuator.gear_stages[1]");
    let err = load_modified("gear_stages = [30.0, 14.5]", "gear_stages = []");
    assert_invalid(&err, "joints[2].actuator.gear_stages");
}

#[test]
fn inverted_rom_and_end_stops_inside_the_rom_are_refused() {
    let err = load_modified("rom_deg = [46.0, 140.0]", "rom_deg = [140.0, 46.0]");
    assert_invalid(&err, "joints[0].limits.rom_deg");
    let err = load_modified("rom_deg = [46.0, 140.0]", "rom_deg = [46.0, 46.0]");
    assert_invalid(&err, "joints[0].limits.rom_deg");
    let err = load_modified(
        "end_stops_deg = [46.0, 140.0]",
        "end_stops_deg = [47.0, 140.0]",
    );
    assert_invalid(&err, "joints[0].limits.end_stops_deg");
    assert!(err.to_string().contains("47.0"), "{err}");
}

#[test]
fn other_physical_nonsense_is_refused() {
    let err = load_modified("therapy_speed_deg_s = 102.0", "therapy_speed_deg_s = 150.0");
    assert_invalid(&err, "joints[2].limits.therapy_speed_deg_s");
    let err = load_modified("efficiency = 0.70", "efficiency = 1.5");
    assert_invalid(&err, "joints[2].actuator.efficiency");
    let err = load_modified("rom_deg = [0.0, 123.0]", "rom_m = [0.0, 1.0]");
    assert_invalid(&err, "joints[3].limits.rom_m");
    let err = load_modified("range_deg = [35.0, 151.0]", "range_deg = [47.0, 151.0]");
    assert_invalid(&err, "joints[0].pot.range_deg");
    let err = load_modified("code_range = [1000, 64535]", "code_range = [1000, 70000]");
    assert_invalid(&err, "joints[0].pot.code_range");
    let err = load_modified(
        "inertia_kgm2 = [0.015, 0.020, 0.015]",
        "inertia_kgm2 = [0.015, 0.040, 0.015]",
    );
    assert_invalid(&err, "joints[2].link.inertia_kgm2");
    let err = load_modified(
        "link = \"arm_elevation\"\noffset_m",
        "link = \"shoulder\"\noffset_m",
    );
    assert_invalid(&err, "humerus_head.link");
    let err = load_modified("cable_offset_m = 0.065", "cable_offset_m = 0.2");
    assert_invalid(&err, "spring.cable_offset_m");
    let err = load_modified("direction = [1.0, 0.0, 0.0]", "direction = [2.0, 0.0, 0.0]");
    assert_invalid(&err, "patient_attachment[1].direction");
}

#[test]
fn at_most_two_ft_sensors() {
    let text = armin3_text();
    let start = text
        .find("[[ft_sensors]]\nname = \"forearm_cuff\"")
        .unwrap();
    let end = text.find("# --- the patient").unwrap();
    let third = text[start..end].replace("forearm_cuff", "hand_sensor");
    let more = format!("{}{third}{}", &text[..end], &text[end..]);
    let err = Robot::from_toml_str(&more, Path::new("robots/edited.toml")).unwrap_err();
    assert_invalid(&err, "ft_sensors");
}

#[test]
fn unreadable_file_names_the_file() {
    let err = Robot::load(Path::new("/nonexistent/robot.toml")).unwrap_err();
    assert!(matches!(err, RobotLoadError::Read { .. }));
    assert!(err.to_string().contains("/nonexistent/robot.toml"), "{err}");
}

/// The absurd values found in review, each refused with its key, its value and the range.
#[test]
fn absurd_physical_values_are_refused_with_key_value_and_range() {
    let cases = [
        (
            "current_limit_a = 3.0",
            "current_limit_a = 1e6",
            "joints[2].actuator.current_limit_a",
            "1000000.0",
        ),
        // Would have switched the overspeed check off.
        (
            "max_speed_deg_s = 102.0",
            "max_speed_deg_s = 1e9",
            "joints[2].limits.max_speed_deg_s",
            "1000000000.0",
        ),
        (
            "torque_constant_nm_per_a = 0.052 # printed as \"0.052 mNm/A\", meant 0.052 Nm/A (see axis 1)\ncurrent_limit_a = 3.0",
            "torque_constant_nm_per_a = 1e-9\ncurrent_limit_a = 3.0",
            "joints[2].actuator.torque_constant_nm_per_a",
            "1e-9",
        ),
        (
            "counts_per_motor_rev = 1000.0    # section 2.6",
            "counts_per_motor_rev = 1e-12    # section 2.6",
            "joints[0].encoder.counts_per_motor_rev",
            "1e-12",
        ),
        (
            "com_m = [0.17, 0.0, 0.0]",
            "com_m = [0.17, 0.0, 1e30]",
            "joints[3].link.com_m",
            "1e30",
        ),
    ];
    for (from, to, key, shown_value) in cases {
        let err = load_modified(from, to);
        assert_invalid(&err, key);
        let shown = err.to_string();
        assert!(shown.contains("plausible range"), "{shown}");
        let RobotLoadError::Invalid { value, .. } = &err else {
            unreachable!("assert_invalid checked the variant")
        };
        assert!(value.contains(shown_value), "{value} vs {to}");
    }
}

#[test]
fn non_finite_values_are_always_refused() {
    for v in ["nan", "inf", "-inf"] {
        let err = load_modified("current_limit_a = 3.0", &format!("current_limit_a = {v}"));
        assert_invalid(&err, "joints[2].actuator.current_limit_a");
        let err = load_modified(
            "stiffness_n_per_m = 10185.0",
            &format!("stiffness_n_per_m = {v}"),
        );
        assert_invalid(&err, "spring.stiffness_n_per_m");
        // Lower bounds of 0 do not let a negative infinity through either.
        let err = load_modified(
            "rotor_inertia_kgm2 = 1.0e-5",
            &format!("rotor_inertia_kgm2 = {v}"),
        );
        assert_invalid(&err, "joints[3].actuator.rotor_inertia_kgm2");
    }
}

#[test]
fn gravity_must_be_earths_in_any_direction() {
    // A slipped unit (cm/s^2 read as m/s^2 gives 981) and no gravity at all are refused.
    for bad in ["[0.0, 0.0, -981.0]", "[0.0, 0.0, 0.0]", "[0.0, 0.0, -1.0]"] {
        let err = load_modified(
            "gravity_m_s2 = [0.0, 0.0, -9.81]",
            &format!("gravity_m_s2 = {bad}"),
        );
        assert_invalid(&err, "gravity_m_s2");
    }
    // A tilted base: gravity in another direction is fine.
    let text = armin3_text().replacen(
        "gravity_m_s2 = [0.0, 0.0, -9.81]",
        "gravity_m_s2 = [0.0, -6.9367, -6.9367]",
        1,
    );
    assert!(Robot::from_toml_str(&text, Path::new("x.toml")).is_ok());
}

/// A torque no arm needs, from numbers each plausible on its own, is refused at the key that sets it.
#[test]
fn implied_gear_ratio_and_peak_torque_are_range_checked() {
    // 200 * 200 = 40000: each stage is plausible, the ratio is not.
    let err = load_modified("gear_stages = [30.0, 14.5]", "gear_stages = [200.0, 200.0]");
    assert_invalid(&err, "joints[2].actuator.gear_stages");
    assert!(err.to_string().contains("gear_ratio"), "{err}");
    // Axis 3 at 40 A: 0.052 Nm/A * 435 * 0.70 * 40 A = 633 Nm.
    let err = load_modified("current_limit_a = 3.0", "current_limit_a = 40.0");
    assert_invalid(&err, "joints[2].actuator.current_limit_a");
    assert!(err.to_string().contains("peak_joint_torque_nm"), "{err}");
    // The shipped axes stay well inside: ARMin III's axis 3 has 47.5 Nm.
    let peak = super::util::armin3().joints[2].actuator.max_joint_torque();
    assert!(peak > 40.0 && peak < 50.0, "{peak}");
}

#[test]
fn the_range_table_is_well_formed() {
    for r in crate::DERIVED_RANGES {
        assert!(r.min < r.max && !r.why.trim().is_empty(), "{r:?}");
        assert!(
            crate::plausible_range(r.key).is_none(),
            "{} is also a file key",
            r.key
        );
    }
    for (i, r) in crate::PLAUSIBLE_RANGES.iter().enumerate() {
        assert!(
            r.min.is_finite() && r.max.is_finite() && r.min < r.max,
            "{r:?}"
        );
        assert!(!r.why.trim().is_empty(), "{r:?}");
        assert!(
            crate::PLAUSIBLE_RANGES[i + 1..]
                .iter()
                .all(|o| o.key != r.key),
            "{} twice",
            r.key
        );
    }
    assert_eq!(
        crate::plausible_range("joints[2].actuator.gear_stages[1]").map(|r| r.key),
        Some("gear_stages")
    );
    assert_eq!(
        crate::plausible_range("gravity_m_s2").map(|r| r.key),
        Some("gravity_m_s2")
    );
    assert!(crate::plausible_range("joints[0].pot.code_range").is_none());
}

/// One step of a path into a TOML document.
#[derive(Debug, Clone)]
enum Step {
    Key(String),
    Index(usize),
}

/// The dotted key of a path, as errors name it (`joints[2].actuator.current_limit_a`).
fn dotted(path: &[Step]) -> String {
    let mut s = String::new();
    for step in path {
        match step {
            Step::Key(k) if s.is_empty() => s.push_str(k),
            Step::Key(k) => {
                s.push('.');
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// Every number in a TOML value with its path.
fn numeric_leaves(v: &toml::Value, path: &mut Vec<Step>, out: &mut Vec<(Vec<Step>, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, item) in t {
                path.push(Step::Key(k.clone()));
                numeric_leaves(item, path, out);
                path.pop();
            }
        }
        toml::Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                path.push(Step::Index(i));
                numeric_leaves(item, path, out);
                path.pop();
            }
        }
        toml::Value::Integer(_) | toml::Value::Float(_) => out.push((path.clone(), v.clone())),
        _ => {}
    }
}

fn leaf_mut<'a>(v: &'a mut toml::Value, path: &[Step]) -> &'a mut toml::Value {
    path.iter().fold(v, |v, step| match step {
        Step::Key(k) => &mut v[k.as_str()],
        Step::Index(i) => &mut v[*i],
    })
}

/// Codes of the potentiometer's converter are not physical quantities: they are checked against
/// the converter's bits.
const NOT_PHYSICAL: &[&str] = &["code_range"];

/// Every number in both shipped robot files has a plausible range and lies in it; set just
/// outside it (or to a non-finite value) it is refused, with its key named. This is also what
/// says which range a newly added key still lacks.
#[test]
fn every_number_of_the_shipped_robot_files_is_range_checked_on_load() {
    for file in ["armin3.toml", "armin3_lower_arm.toml", "armin3_brakes.toml"] {
        let text = std::fs::read_to_string(super::util::robots_dir().join(file)).unwrap();
        let doc: toml::Value = toml::from_str(&text).unwrap();
        let mut leaves = Vec::new();
        numeric_leaves(&doc, &mut Vec::new(), &mut leaves);
        assert!(leaves.len() > 100, "{file}: {} numbers", leaves.len());
        let mut checked = 0;
        for (path, value) in &leaves {
            let key = dotted(path);
            let Some(Step::Key(name)) = path.iter().rev().find(|s| matches!(s, Step::Key(_)))
            else {
                unreachable!("every leaf is under a key")
            };
            if NOT_PHYSICAL.contains(&name.as_str()) {
                continue;
            }
            let range = crate::plausible_range(&key)
                .unwrap_or_else(|| panic!("{file}: no plausible range for `{key}`"));
            // The array's key names the whole vector or pair (`com_m`); a list of separate
            // quantities names the element (`gear_stages[1]`).
            let vector_key = match path.last() {
                Some(Step::Index(_)) => dotted(&path[..path.len() - 1]),
                _ => key.clone(),
            };
            let as_f64 = value
                .as_float()
                .or(value.as_integer().map(|i| i as f64))
                .unwrap();
            if range.applies == crate::RangeApplies::Each {
                assert!(
                    range.contains(as_f64),
                    "{file}: `{key}` = {as_f64} outside {range:?}"
                );
            }
            let above = range.max * 2.0 + 1.0;
            let below = if range.min > 0.0 {
                range.min / 2.0
            } else {
                range.min * 2.0 - 1.0
            };
            let mut outside = vec![above];
            if range.applies == crate::RangeApplies::Each {
                outside.push(below);
            }
            let integer = value.is_integer();
            if !integer {
                outside.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY]);
            }
            for bad in outside {
                let mut edited = doc.clone();
                *leaf_mut(&mut edited, path) = if integer {
                    toml::Value::Integer(bad as i64)
                } else {
                    toml::Value::Float(bad)
                };
                let edited_text = toml::to_string(&edited).unwrap();
                let Err(err) = Robot::from_toml_str(&edited_text, Path::new("robots/edited.toml"))
                else {
                    panic!("{file}: `{key}` = {bad} was accepted");
                };
                match &err {
                    RobotLoadError::Invalid { key: got, .. } => assert!(
                        *got == key || *got == vector_key,
                        "{file}: `{key}` = {bad} refused at `{got}`: {err}"
                    ),
                    other => panic!("{file}: `{key}` = {bad}: {other}"),
                }
                checked += 1;
            }
        }
        assert!(checked > 300, "{file}: {checked} refusals checked");
    }
}

// --- how a joint is held without power ----------------------------------------------------------

#[test]
fn armin3_declares_every_joint_unbraked_with_its_winding_resistance() {
    use crate::UnpoweredHold;
    for r in [armin3(), armin3_lower_arm()] {
        for j in &r.joints {
            assert_eq!(
                j.actuator.unpowered_hold,
                UnpoweredHold::Nothing,
                "{}",
                j.name
            );
            assert_eq!(j.actuator.unpowered_damping(), 0.0);
            assert_eq!(j.actuator.unpowered_holding_torque(), 0.0);
        }
    }
    let r = armin3();
    let a = &r.joints[0].actuator;
    assert_eq!(a.winding_resistance_ohm, 1.1);
    // k_t^2 / R * N^2, as the file's comment says: 24.6 Nm s/rad if the windings were shorted.
    assert!((a.dynamic_braking_damping() - 0.052 * 0.052 / 1.1 * 1.0e4).abs() < 1e-9);
}

#[test]
fn dynamic_braking_and_a_brake_load_as_declared() {
    use crate::UnpoweredHold;
    let text = armin3_text().replacen(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"dynamic_braking\"",
        1,
    );
    let r = Robot::from_toml_str(&text, Path::new("robots/edited.toml")).unwrap();
    let a = &r.joints[0].actuator;
    assert_eq!(a.unpowered_hold, UnpoweredHold::DynamicBraking);
    assert!(
        (a.unpowered_damping() - 24.58).abs() < 0.01,
        "{}",
        a.unpowered_damping()
    );
    assert_eq!(r.joints[1].actuator.unpowered_hold, UnpoweredHold::Nothing);

    let text = armin3_text().replacen(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"brake\"\nbrake_torque_nm = 30.0",
        1,
    );
    let r = Robot::from_toml_str(&text, Path::new("robots/edited.toml")).unwrap();
    let a = &r.joints[0].actuator;
    assert_eq!(
        a.unpowered_hold,
        UnpoweredHold::Brake {
            holding_torque: 30.0,
            engagement_time_s: 0.0
        }
    );
    assert_eq!(a.unpowered_holding_torque(), 30.0);
    assert_eq!(a.unpowered_damping(), 0.0);
}

#[test]
fn how_a_joint_is_held_without_power_must_be_declared() {
    let err = load_modified("unpowered_hold = \"none\"", "");
    assert_parse(&err, "joints[0].actuator.unpowered_hold");
    assert!(err.to_string().contains("missing field"), "{err}");
    let err = load_modified("winding_resistance_ohm = 1.1\n", "");
    assert_parse(&err, "joints[0].actuator.winding_resistance_ohm");
}

#[test]
fn unknown_ways_of_holding_and_misplaced_brake_torques_are_refused() {
    let err = load_modified("unpowered_hold = \"none\"", "unpowered_hold = \"magic\"");
    assert_parse(&err, "joints[0].actuator.unpowered_hold");
    assert!(err.to_string().contains("magic"), "{err}");

    // A brake without its torque, a torque without a brake, a torque that is no torque.
    let err = load_modified("unpowered_hold = \"none\"", "unpowered_hold = \"brake\"");
    assert_invalid(&err, "joints[0].actuator.brake_torque_nm");
    assert!(err.to_string().contains("missing"), "{err}");
    let err = load_modified(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"dynamic_braking\"\nbrake_torque_nm = 20.0",
    );
    assert_invalid(&err, "joints[0].actuator.brake_torque_nm");
    for bad in ["-5.0", "0.0", "2000.0", "nan"] {
        let err = load_modified(
            "unpowered_hold = \"none\"",
            &format!("unpowered_hold = \"brake\"\nbrake_torque_nm = {bad}"),
        );
        assert_invalid(&err, "joints[0].actuator.brake_torque_nm");
    }
    // A force is for prismatic joints.
    let err = load_modified(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"brake\"\nbrake_force_n = 200.0",
    );
    assert_invalid(&err, "joints[0].actuator.brake_force_n");
    // An engagement time belongs to a brake, and is a time a brake can take.
    let err = load_modified(
        "unpowered_hold = \"none\"",
        "unpowered_hold = \"none\"\nbrake_engagement_time_s = 0.02",
    );
    assert_invalid(&err, "joints[0].actuator.brake_engagement_time_s");
    for bad in ["-0.01", "2.0", "nan"] {
        let err = load_modified(
            "unpowered_hold = \"none\"",
            &format!(
                "unpowered_hold = \"brake\"\nbrake_torque_nm = 30.0\nbrake_engagement_time_s = {bad}"
            ),
        );
        assert_invalid(&err, "joints[0].actuator.brake_engagement_time_s");
    }
}

#[test]
fn implausible_winding_resistances_are_refused_with_the_key() {
    // 1.1 mohm (a slipped unit) or a megaohm would make dynamic braking absurdly strong or nil.
    for bad in ["0.0011", "1.1e6", "-1.1", "0.0", "inf"] {
        let err = load_modified(
            "winding_resistance_ohm = 1.1\n",
            &format!("winding_resistance_ohm = {bad}\n"),
        );
        assert_invalid(&err, "joints[0].actuator.winding_resistance_ohm");
        assert!(err.to_string().contains("ohm"), "{err}");
    }
}
