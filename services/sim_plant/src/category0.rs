//! What a category 0 stop (motor power off at once) does to the arm from a posture: the plant's
//! own model ([`Plant`]) stepped from that posture at rest with the relay open and no amplifier
//! output, with the patient's passive arm, so the prediction is the simulated robot's motion
//! itself: the coupled rigid-body dynamics (mass matrix, Coriolis, gravity), the spring, the
//! smoothed friction with its breakaway torque, each joint's declared hold (a brake that engages
//! its engagement time after the power goes, or the shorted windings' damping) and the end stops.
//!
//! The arm is watched for at most [`MAX_WATCH_S`] or until it is at rest: every joint slower than
//! [`REST_SPEED_DEG_S`] for [`REST_HOLD_S`] (the campaign's definition of "still").

use exo_config::PlantConfig;
use robot_model::{JointKind, JointVector, MAX_JOINTS, Patient, Robot};

use crate::Plant;

/// Longest time the arm is watched after the power goes, s.
pub const MAX_WATCH_S: f64 = 3.0;
/// A joint slower than this is still, deg/s (mm/s for a prismatic joint).
pub const REST_SPEED_DEG_S: f64 = 0.5;
/// Every joint still for this long: the arm is at rest, s.
pub const REST_HOLD_S: f64 = 0.2;
/// Largest travel of a joint that is **held**, deg (mm).
pub const HELD_TRAVEL_DEG: f64 = 1.0;

/// One joint's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Its largest travel is within [`HELD_TRAVEL_DEG`].
    Held,
    /// It moves further, but never faster than the joint's therapy speed (the robot file's
    /// `therapy_speed_deg_s`: the speed the robot moves the patient at under power) and hits no
    /// end stop faster than that.
    Sinks,
    /// It moves faster than its therapy speed.
    Falls,
}

impl Verdict {
    /// "held", "sinks" or "falls".
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Held => "held",
            Verdict::Sinks => "sinks",
            Verdict::Falls => "falls",
        }
    }
}

/// One joint after the power went, SI units (rad, rad/s; m, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointDescent {
    /// Where it started (the posture, clamped into the end stops).
    pub start: f64,
    /// Where it is at the end of the watch.
    pub end: f64,
    /// Largest distance from `start` on the way.
    pub largest_travel: f64,
    /// Largest speed on the way.
    pub peak_speed: f64,
    /// Largest speed at which it reached one of its end stops (the speed in the last sample
    /// before contact or the first in contact, whichever is larger); None if it never did.
    pub end_stop_impact_speed: Option<f64>,
    /// True if it was not still at the end of the watch (moving at [`REST_SPEED_DEG_S`] or
    /// faster): `end` is then where it was after [`MAX_WATCH_S`], not where it comes to rest.
    pub still_moving: bool,
    /// The verdict.
    pub verdict: Verdict,
}

/// What a category 0 stop does to the arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Category0Descent {
    /// Per joint, the robot's order.
    pub joints: Vec<JointDescent>,
    /// Plant time watched, s.
    pub watched_s: f64,
    /// True if the arm came to rest within [`MAX_WATCH_S`] (else it still moved at the end).
    pub at_rest: bool,
}

/// The unit factor of a joint's human unit (deg, mm) in SI.
fn unit(kind: JointKind) -> f64 {
    match kind {
        JointKind::Revolute => core::f64::consts::PI / 180.0,
        JointKind::Prismatic => 1.0e-3,
    }
}

/// The arm of `robot` (without patient; `patient`'s arm is added as the plant does) at rest in
/// posture `q` (rad, m; kept within the end stops), held by the motors until now, when the power
/// goes: the relay opens, the amplifiers stop, every brake's line drops (a brake engages after
/// its engagement time) and shorted windings brake. `config` and `period_ns` are the plant's
/// (the configuration's `[plant]` and cycle period).
pub fn after_category0(
    robot: &Robot,
    patient: &Patient,
    config: &PlantConfig,
    period_ns: u64,
    q: &JointVector,
) -> Category0Descent {
    let mut plant = Plant::new(robot, patient, config, period_ns, 0, 1, 0);
    plant.set_joint_positions(q);
    // Released until now (the motors were holding the arm): each brake's engagement time counts
    // from this instant, not from power-up (when the plant starts with its brakes engaged).
    plant.brake_unreleased_s = [0.0; MAX_JOINTS];
    plant.brake_engaged = 0;
    let n = plant.n_joints;
    let period_s = plant.period_ns as f64 * 1.0e-9;
    let max_cycles = (MAX_WATCH_S / period_s).ceil() as u64;
    let rest_cycles = (REST_HOLD_S / period_s).ceil() as u64;
    let start = plant.q;
    let mut out: Vec<JointDescent> = (0..n)
        .map(|j| JointDescent {
            start: start[j],
            end: start[j],
            largest_travel: 0.0,
            peak_speed: 0.0,
            end_stop_impact_speed: None,
            still_moving: false,
            verdict: Verdict::Held,
        })
        .collect();
    let in_stops = |p: &Plant, j: usize, x: f64| {
        let c = &p.joints[j];
        x >= c.stop_min && x <= c.stop_max
    };
    let mut still_for = 0u64;
    let mut cycles = 0u64;
    let mut at_rest = false;
    while cycles < max_cycles {
        let (q_before, qd_before) = (plant.q, plant.qd);
        plant.step(None, None);
        cycles += 1;
        let mut all_still = true;
        for (j, d) in out.iter_mut().enumerate() {
            let (x, w) = (plant.q[j], plant.qd[j]);
            d.end = x;
            d.largest_travel = d.largest_travel.max((x - d.start).abs());
            d.peak_speed = d.peak_speed.max(w.abs());
            if in_stops(&plant, j, q_before[j]) && !in_stops(&plant, j, x) {
                let impact = qd_before[j].abs().max(w.abs());
                d.end_stop_impact_speed =
                    Some(d.end_stop_impact_speed.map_or(impact, |s| s.max(impact)));
            }
            d.still_moving = w.abs() >= REST_SPEED_DEG_S * unit(robot.joints[j].kind);
            all_still &= !d.still_moving;
        }
        still_for = if all_still { still_for + 1 } else { 0 };
        if still_for >= rest_cycles {
            at_rest = true;
            break;
        }
    }
    for (j, d) in out.iter_mut().enumerate() {
        let joint = &robot.joints[j];
        let u = unit(joint.kind);
        let therapy = joint.limits.therapy_speed;
        d.verdict = if d.largest_travel <= HELD_TRAVEL_DEG * u {
            Verdict::Held
        } else if d.peak_speed <= therapy && d.end_stop_impact_speed.is_none_or(|s| s <= therapy) {
            Verdict::Sinks
        } else {
            Verdict::Falls
        };
    }
    Category0Descent {
        joints: out,
        watched_s: cycles as f64 * period_s,
        at_rest,
    }
}

#[cfg(test)]
#[path = "category0_tests.rs"]
mod tests;
