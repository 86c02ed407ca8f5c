//! `exoctl model`: what the configuration's robot file says about the robot, read without a
//! stack. Today: per joint what holds it without power, and what a category 0 stop (motor power
//! off at once) does to the raised arm (100 deg elevation, 70 deg elbow) with the
//! configuration's patient: the simulated plant's own model stepped from that posture with the
//! relay open (`sim_plant::category0`: coupled dynamics, spring, friction, brakes or dynamic
//! braking, end stops), so it says what the plant, and the robot as far as the plant models it,
//! does.

use anyhow::Result;
use exo_config::LoadedConfig;
use robot_model::{
    JointKind, JointVector, MAX_JOINTS, Robot, UnpoweredHold, UnpoweredTorques, unpowered_torques,
};
use serde_json::{Value, json};
use sim_plant::category0::{
    Category0Descent, HELD_TRAVEL_DEG, JointDescent, MAX_WATCH_S, REST_HOLD_S, REST_SPEED_DEG_S,
    Verdict, after_category0,
};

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

/// The category 0 stop from the raised arm with the configuration's patient and plant.
pub fn descent(loaded: &LoadedConfig) -> Category0Descent {
    let cfg = &loaded.config;
    after_category0(
        &loaded.robot,
        &cfg.patient.model(),
        &cfg.plant,
        cfg.cycle.period_ns(),
        &raised_posture(&loaded.robot),
    )
}

/// True if the joint ends within half a degree (half a millimetre) of one of its end stops.
pub fn rests_on_end_stop(robot: &Robot, j: usize, d: &JointDescent) -> bool {
    let joint = &robot.joints[j];
    let near = to_si(joint.kind, 0.5);
    (d.end - joint.limits.stop_min).abs() <= near || (d.end - joint.limits.stop_max).abs() <= near
}

/// What a category 0 stop does to the joint, in words. `torques`: the quasi-static check in the
/// posture, stated only for a held joint (where it explains the outcome; for a joint that moves
/// the coupled motion does, not the torques in the posture).
pub fn outcome_text(
    robot: &Robot,
    j: usize,
    d: &JointDescent,
    torques: &UnpoweredTorques,
) -> String {
    let joint = &robot.joints[j];
    let (pos, torque) = units(joint.kind);
    let h = |v: f64| to_human(joint.kind, v);
    let onto = if d.still_moving {
        "still moving after the watch, at"
    } else if rests_on_end_stop(robot, j, d) {
        "onto its end stop at"
    } else {
        "to"
    };
    let moved = format!(
        "{onto} {:.1} {pos} (largest travel {:.1} {pos}, peak {:.0} {pos}/s{})",
        h(d.end),
        h(d.largest_travel),
        h(d.peak_speed),
        match d.end_stop_impact_speed {
            Some(s) => format!(", hits its end stop at {:.0} {pos}/s", h(s)),
            None => String::new(),
        }
    );
    match d.verdict {
        Verdict::Held if torques.holds_alone() => format!(
            "held (travel {:.2} {pos}; residual {:.1} {torque} < breakaway {:.1} {torque})",
            h(d.largest_travel),
            torques.residual_torque.abs(),
            torques.breakaway_torque
        ),
        Verdict::Held => format!("held (travel {:.2} {pos})", h(d.largest_travel)),
        Verdict::Sinks => format!("sinks {moved}"),
        Verdict::Falls => format!("falls {moved}"),
    }
}

/// The whole prediction as JSON: robot, patient, posture, per joint hold and outcome (positions
/// and speeds in the joint's human unit, `unit`).
pub fn report(loaded: &LoadedConfig) -> Value {
    let robot = &loaded.robot;
    let patient = loaded.config.patient.model();
    let q = raised_posture(robot);
    let torques = unpowered_torques(&robot.with_patient(&patient), &q);
    let d = descent(loaded);
    let joints: Vec<Value> = robot
        .joints
        .iter()
        .zip(d.joints.iter().zip(&torques))
        .enumerate()
        .map(|(j, (joint, (a, t)))| {
            let h = |v: f64| to_human(joint.kind, v);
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
                "start": h(a.start),
                "end": h(a.end),
                "largest_travel": h(a.largest_travel),
                "peak_speed": h(a.peak_speed),
                "end_stop_impact_speed": a.end_stop_impact_speed.map(h),
                "onto_end_stop": rests_on_end_stop(robot, j, a),
                "still_moving": a.still_moving,
                "category0": a.verdict.as_str(),
                "residual_torque": t.residual_torque,
                "breakaway_torque": t.breakaway_torque,
                "damping": t.damping,
                "text": outcome_text(robot, j, a, t),
            })
        })
        .collect();
    json!({
        "robot": robot.name,
        "robot_file": loaded.robot_path.display().to_string(),
        "patient": {"height_m": patient.height_m, "mass_kg": patient.mass_kg},
        "watched_s": d.watched_s,
        "at_rest": d.at_rest,
        "joints": joints,
    })
}

/// `exoctl model [--json]`.
pub fn run(loaded: &LoadedConfig, json: bool) -> Result<i32> {
    if json {
        exoctl::outln!("{}", serde_json::to_string(&report(loaded))?);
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
    let torques = unpowered_torques(&robot.with_patient(&patient), &q);
    let d = descent(loaded);
    for (j, (joint, (a, t))) in robot
        .joints
        .iter()
        .zip(d.joints.iter().zip(&torques))
        .enumerate()
    {
        let (pos, _) = units(joint.kind);
        exoctl::outln!(
            "  {:<20} at {:>6.1} {pos}: without power {}: {}",
            joint.name,
            to_human(joint.kind, q[j]),
            hold_text(robot, j),
            outcome_text(robot, j, a, t)
        );
    }
    exoctl::outln!(
        "  {} after {:.2} s of the simulated plant's unpowered dynamics (sim_plant::category0: \
         coupled joints, spring, friction, holds, end stops; at rest = every joint under {} \
         deg/s for {:.0} ms, watched at most {:.0} s); held = travel within {} deg, sinks = never \
         faster than the joint's therapy speed, falls = faster",
        if d.at_rest { "at rest" } else { "STILL MOVING" },
        d.watched_s,
        REST_SPEED_DEG_S,
        REST_HOLD_S * 1e3,
        MAX_WATCH_S,
        HELD_TRAVEL_DEG
    );
    Ok(0)
}
