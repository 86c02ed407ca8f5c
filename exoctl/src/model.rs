//! `exoctl model`: what the configuration's robot file says about the robot, read without a
//! stack. Today: per joint what holds it without power, and what a category 0 stop (motor power
//! off at once) does to the raised arm (100 deg elevation, 70 deg elbow) with the
//! configuration's patient, as robot_model's `after_category0` computes it from gravity, the
//! spring, friction and the declared hold (not simulated: the campaign and the plant measure).

use anyhow::Result;
use exo_config::LoadedConfig;
use robot_model::{
    Category0Outcome, JointAfterCategory0, JointKind, JointVector, MAX_JOINTS, Robot,
    UnpoweredHold, after_category0,
};
use serde_json::{Value, json};

/// The raised posture the stops are judged in, degrees, by joint name (joints not named stay
/// at 0): the posture of the review, of `tests/tests/pause.rs` and of the campaign.
pub const RAISED_DEG: &[(&str, f64)] = &[("arm_elevation", 100.0), ("elbow", 70.0)];

/// The raised posture for `robot`, rad (m), clamped into each joint's range of motion.
pub fn raised_posture(robot: &Robot) -> JointVector {
    let mut q = [0.0; MAX_JOINTS];
    for (j, joint) in robot.joints.iter().enumerate().take(MAX_JOINTS) {
        let v = RAISED_DEG
            .iter()
            .find(|(name, _)| *name == joint.name)
            .map_or(0.0, |(_, d)| to_si(joint.kind, *d));
        q[j] = v.clamp(joint.limits.rom_min, joint.limits.rom_max);
    }
    q
}

fn to_si(kind: JointKind, v: f64) -> f64 {
    match kind {
        JointKind::Revolute => v.to_radians(),
        JointKind::Prismatic => v * 1e-3,
    }
}

fn to_human(kind: JointKind, v: f64) -> f64 {
    match kind {
        JointKind::Revolute => v.to_degrees(),
        JointKind::Prismatic => v * 1e3,
    }
}

/// (position unit, torque unit) of a joint kind.
fn units(kind: JointKind) -> (&'static str, &'static str) {
    match kind {
        JointKind::Revolute => ("deg", "Nm"),
        JointKind::Prismatic => ("mm", "N"),
    }
}

/// What holds a joint without power, in words.
pub fn hold_text(robot: &Robot, j: usize) -> String {
    let joint = &robot.joints[j];
    let a = &joint.actuator;
    let (pos, torque) = units(joint.kind);
    match a.unpowered_hold {
        UnpoweredHold::Nothing => "none (friction and spring only)".to_string(),
        UnpoweredHold::Brake {
            holding_torque,
            engagement_time_s,
        } if engagement_time_s > 0.0 => format!(
            "brake {holding_torque:.1} {torque} (engages {:.0} ms after its line drops)",
            engagement_time_s * 1e3
        ),
        UnpoweredHold::Brake { holding_torque, .. } => {
            format!("brake {holding_torque:.1} {torque}")
        }
        UnpoweredHold::DynamicBraking => format!(
            "dynamic braking {:.1} {torque} s/{}",
            a.dynamic_braking_damping(),
            if pos == "deg" { "rad" } else { "m" }
        ),
    }
}

/// What a category 0 stop does to the joint, in words.
pub fn outcome_text(robot: &Robot, j: usize, a: &JointAfterCategory0) -> String {
    let joint = &robot.joints[j];
    let (pos, _) = units(joint.kind);
    let h = |v: f64| to_human(joint.kind, v);
    let after = if a.set_off_by_others {
        " once the other joints have fallen"
    } else {
        ""
    };
    match a.outcome {
        Category0Outcome::Held { sink } if sink > 0.0 => {
            format!(
                "held (after sinking {:.2} {pos} while the brake engages)",
                h(sink)
            )
        }
        Category0Outcome::Held { .. } => "held".to_string(),
        Category0Outcome::Sinks {
            terminal_speed,
            to,
            onto_end_stop,
        } => format!(
            "sinks{after} at most {:.1} {pos}/s (terminal speed) {}",
            h(terminal_speed),
            if onto_end_stop {
                format!("onto its end stop at {:.1} {pos}", h(to))
            } else {
                format!("to {:.1} {pos}", h(to))
            }
        ),
        Category0Outcome::Falls {
            to,
            onto_end_stop: true,
            peak_speed,
        } => format!(
            "falls{after} onto its end stop at {:.1} {pos} (up to {:.0} {pos}/s)",
            h(to),
            h(peak_speed)
        ),
        Category0Outcome::Falls { to, peak_speed, .. } => format!(
            "falls{after} to about {:.1} {pos} (up to {:.0} {pos}/s)",
            h(to),
            h(peak_speed)
        ),
    }
}

/// The whole judgement as JSON: robot, patient, posture, per joint hold and outcome.
pub fn report(loaded: &LoadedConfig) -> Value {
    let robot = &loaded.robot;
    let patient = loaded.config.patient.model();
    let q = raised_posture(robot);
    let after = after_category0(&robot.with_patient(&patient), &q);
    let joints: Vec<Value> = robot
        .joints
        .iter()
        .zip(&after)
        .enumerate()
        .map(|(j, (joint, a))| {
            let h = |v: f64| to_human(joint.kind, v);
            let (kind, sink, terminal, to, onto_stop, peak) = match a.outcome {
                Category0Outcome::Held { sink } => ("held", Some(h(sink)), None, None, None, None),
                Category0Outcome::Sinks {
                    terminal_speed,
                    to,
                    onto_end_stop,
                } => (
                    "sinks",
                    None,
                    Some(h(terminal_speed)),
                    Some(h(to)),
                    Some(onto_end_stop),
                    None,
                ),
                Category0Outcome::Falls {
                    to,
                    onto_end_stop,
                    peak_speed,
                } => (
                    "falls",
                    None,
                    None,
                    Some(h(to)),
                    Some(onto_end_stop),
                    Some(h(peak_speed)),
                ),
            };
            let hold = match joint.actuator.unpowered_hold {
                UnpoweredHold::Nothing => json!({"kind": "none"}),
                UnpoweredHold::Brake {
                    holding_torque,
                    engagement_time_s,
                } => json!({"kind": "brake", "torque": holding_torque,
                            "engagement_time_s": engagement_time_s}),
                UnpoweredHold::DynamicBraking => json!({"kind": "dynamic_braking",
                    "damping": joint.actuator.dynamic_braking_damping()}),
            };
            json!({
                "name": joint.name,
                "unit": units(joint.kind).0,
                "hold": hold,
                "posture": h(q[j]),
                "residual_torque": a.residual_torque,
                "breakaway_torque": a.breakaway_torque,
                "damping": a.damping,
                "category0": kind,
                "set_off_by_others": a.set_off_by_others,
                "sink": sink,
                "terminal_speed": terminal,
                "to": to,
                "onto_end_stop": onto_stop,
                "peak_speed": peak,
                "text": outcome_text(robot, j, a),
            })
        })
        .collect();
    json!({
        "robot": robot.name,
        "robot_file": loaded.robot_path.display().to_string(),
        "patient": {"height_m": patient.height_m, "mass_kg": patient.mass_kg},
        "joints": joints,
    })
}

/// `exoctl model [--json]`.
pub fn run(loaded: &LoadedConfig, json: bool) -> Result<i32> {
    let report = report(loaded);
    if json {
        exoctl::outln!("{}", serde_json::to_string(&report)?);
        return Ok(0);
    }
    let robot = &loaded.robot;
    let patient = loaded.config.patient.model();
    exoctl::outln!("{} ({})", robot.name, loaded.robot_path.display());
    exoctl::outln!(
        "patient {:.0} cm / {:.0} kg; category 0 stop (power off at once) from the raised arm:",
        patient.height_m * 100.0,
        patient.mass_kg
    );
    let q = raised_posture(robot);
    let after = after_category0(&robot.with_patient(&patient), &q);
    for (j, (joint, a)) in robot.joints.iter().zip(&after).enumerate() {
        let (pos, torque) = units(joint.kind);
        exoctl::outln!(
            "  {:<20} at {:>6.1} {pos}: without power {}; residual {:.1} {torque} against {:.1}: {}",
            joint.name,
            to_human(joint.kind, q[j]),
            hold_text(robot, j),
            a.residual_torque.abs(),
            a.breakaway_torque,
            outcome_text(robot, j, a)
        );
    }
    exoctl::outln!(
        "  (quasi-static, per joint: robot_model::after_category0; the plant and the campaign measure the coupled motion)"
    );
    Ok(0)
}
