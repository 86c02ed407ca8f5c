//! What a category 0 stop (motor power removed at once) does to the arm in a given posture, per
//! joint: computed from gravity, the spring, friction and the robot file's `unpowered_hold`,
//! not simulated.
//!
//! Each joint is judged quasi-statically: on its own, with the other joints standing still (as
//! a held neighbour does); a joint held in the posture is judged again along the way of the
//! joints that fall (their load on it changes), and falls or sinks from where it stops
//! holding. Dynamic coupling between joints that move together is neglected: the plant and the
//! campaign measure it. Along the joint's way towards the end stop gravity pulls it to,
//! the net torque is `|spring - gravity| - breakaway` (breakaway: static friction plus a
//! brake's holding torque):
//! - a joint whose residual torque in the posture is within its breakaway torque is **held**;
//!   a brake with an engagement time lets it sink first, freely for that time and then braked
//!   by the brake's excess torque (`sink`);
//! - with dynamic braking (shorted windings) it **sinks** at most at the terminal speed
//!   `(|spring - gravity| - breakaway) / damping` (damping: viscous friction plus the windings'
//!   `k_t^2 / R * N^2`), taken as the largest along its way: the speed settles to it within
//!   `M / damping` (tens of milliseconds) and never exceeds it;
//! - otherwise it **falls**: the work of the net torque along its way is kinetic energy (viscous
//!   friction neglected, so an upper bound), `sqrt(2 E / M_jj)` its speed; it comes to rest where
//!   that work returns to zero, or on the end stop, which it hits at the speed the work reached.

use crate::{JointVector, MAX_JOINTS, Robot};

/// Step of the scan along a joint's way to its end stop, rad (m for a prismatic joint).
const SCAN_STEP: f64 = 0.25 * std::f64::consts::PI / 180.0;

/// What a category 0 stop does to one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Category0Outcome {
    /// Held in the posture (friction, spring and the hold within the breakaway torque).
    Held {
        /// How far it sinks before a brake's engagement time has passed and the brake has
        /// stopped it, rad (m); 0 without an engagement time.
        sink: f64,
    },
    /// Dynamic braking: sinks no faster than `terminal_speed` to `to`.
    Sinks {
        /// Largest terminal speed along its way, rad/s (m/s).
        terminal_speed: f64,
        /// Where it comes to rest: its end stop, or where friction holds it again.
        to: f64,
        /// True if `to` is the end stop.
        onto_end_stop: bool,
    },
    /// Nothing speed-dependent brakes it: it accelerates until the end stop or until the work of
    /// its net torque returns to zero.
    Falls {
        /// Where it comes to rest: its end stop, or where it stops on its way.
        to: f64,
        /// True if `to` is the end stop.
        onto_end_stop: bool,
        /// Largest speed on its way (on an end stop: the speed it hits it with), rad/s (m/s);
        /// an upper bound (viscous friction neglected).
        peak_speed: f64,
    },
}

/// One joint after a category 0 stop in a posture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointAfterCategory0 {
    /// `spring - gravity` in the posture: the torque (Nm, N) left on the joint without motors,
    /// signed in the joint's direction (it moves that way if it is not held).
    pub residual_torque: f64,
    /// Static friction plus a brake's holding torque, Nm (N).
    pub breakaway_torque: f64,
    /// Viscous friction plus dynamic braking, Nm s/rad (N s/m).
    pub damping: f64,
    /// What the joint does.
    pub outcome: Category0Outcome,
    /// Held in the posture, but not once the joints that fall have moved: `outcome` is judged
    /// from the first posture on their way where it no longer holds.
    pub set_off_by_others: bool,
}

/// Per joint (the robot's joint order; `dof()` entries) what a category 0 stop does to the arm
/// in posture `q` (rad, m). `robot` is the robot with the patient's arm
/// ([`Robot::with_patient`]): the patient's weight decides it. Non-finite postures give
/// non-finite numbers (callers check their inputs).
pub fn after_category0(robot: &Robot, q: &JointVector) -> Vec<JointAfterCategory0> {
    let n = robot.dof().min(MAX_JOINTS);
    let mut judged: Vec<JointAfterCategory0> = (0..n).map(|j| judge(robot, q, j, false)).collect();
    // A joint held in the posture may break away once the joints that fall have moved (the
    // elbow's load changes as the elevation drops): judge it again along their way, from the
    // first posture where it no longer holds. At most one more joint per round.
    for _ in 0..n {
        let mut goal = *q;
        for (j, a) in judged.iter().enumerate() {
            if let Some(to) = a.outcome.comes_to_rest_at() {
                goal[j] = to;
            }
        }
        let breakaway = (0..n).find_map(|j| {
            if !matches!(judged[j].outcome, Category0Outcome::Held { .. }) {
                return None;
            }
            (1..=WAY_SAMPLES).find_map(|i| {
                let s = i as f64 / WAY_SAMPLES as f64;
                let mut p = *q;
                for k in 0..n {
                    p[k] = q[k] + s * (goal[k] - q[k]);
                }
                p[j] = q[j];
                let residual = robot.spring_torque(&p)[j] - robot.gravity_torque(&p)[j];
                (residual.abs() > judged[j].breakaway_torque).then_some((j, p))
            })
        });
        let Some((j, p)) = breakaway else { break };
        let residual_in_posture = judged[j].residual_torque;
        judged[j] = JointAfterCategory0 {
            residual_torque: residual_in_posture,
            ..judge(robot, &p, j, true)
        };
    }
    judged
}

/// Samples along the other joints' way when judging a held joint again.
const WAY_SAMPLES: usize = 40;

impl Category0Outcome {
    /// Where the joint ends up if it moves, else None.
    fn comes_to_rest_at(&self) -> Option<f64> {
        match *self {
            Self::Held { .. } => None,
            Self::Sinks { to, .. } | Self::Falls { to, .. } => Some(to),
        }
    }
}

/// Joint `j` in posture `q`, the others standing still there.
fn judge(robot: &Robot, q: &JointVector, j: usize, set_off_by_others: bool) -> JointAfterCategory0 {
    let joint = &robot.joints[j];
    let residual_at = |x: f64| {
        let mut p = *q;
        p[j] = x;
        robot.spring_torque(&p)[j] - robot.gravity_torque(&p)[j]
    };
    let a = &joint.actuator;
    let residual = residual_at(q[j]);
    let breakaway = joint.friction.static_nm + a.unpowered_holding_torque();
    let dynamic = a.unpowered_damping();
    let damping = joint.friction.viscous_nm_s_per_rad + dynamic;
    let inertia = robot.mass_matrix(q)[(j, j)].max(f64::MIN_POSITIVE);
    let outcome = if residual.abs() <= breakaway {
        Category0Outcome::Held {
            sink: engagement_sink(
                residual.abs(),
                joint.friction.static_nm,
                breakaway,
                a.brake_engagement_time_s(),
                inertia,
            ),
        }
    } else {
        let dir = residual.signum();
        let stop = if dir < 0.0 {
            joint.limits.stop_min
        } else {
            joint.limits.stop_max
        };
        let along = |x: f64| residual_at(x) * dir - breakaway;
        if dynamic > 0.0 {
            sinks(q[j], stop, dir, damping, along)
        } else {
            falls(q[j], stop, dir, inertia, along)
        }
    };
    JointAfterCategory0 {
        residual_torque: residual,
        breakaway_torque: breakaway,
        damping,
        outcome,
        set_off_by_others,
    }
}

/// Travel of a joint held by a brake that engages `engagement` s after the power goes: free
/// under `residual - static_friction` for that time, then stopped by `breakaway - residual`.
fn engagement_sink(
    residual: f64,
    static_friction: f64,
    breakaway: f64,
    engagement: f64,
    inertia: f64,
) -> f64 {
    let accel = (residual - static_friction) / inertia;
    if accel <= 0.0 || engagement <= 0.0 {
        return 0.0;
    }
    let speed = accel * engagement;
    let free = 0.5 * accel * engagement * engagement;
    let decel = (breakaway - residual) / inertia;
    if decel <= 0.0 {
        return f64::INFINITY;
    }
    free + speed * speed / (2.0 * decel)
}

/// Points from `from` towards `stop` (excluded) in steps of [`SCAN_STEP`], then `stop`.
fn way(from: f64, stop: f64, dir: f64) -> impl Iterator<Item = f64> {
    let steps = ((stop - from) * dir / SCAN_STEP).max(0.0).ceil() as usize;
    (1..=steps).map(move |i| {
        if i == steps {
            stop
        } else {
            from + dir * SCAN_STEP * i as f64
        }
    })
}

fn sinks(
    from: f64,
    stop: f64,
    dir: f64,
    damping: f64,
    net: impl Fn(f64) -> f64,
) -> Category0Outcome {
    let mut terminal = net(from).max(0.0) / damping;
    for x in way(from, stop, dir) {
        let n = net(x);
        if n <= 0.0 {
            return Category0Outcome::Sinks {
                terminal_speed: terminal,
                to: x,
                onto_end_stop: false,
            };
        }
        terminal = terminal.max(n / damping);
    }
    Category0Outcome::Sinks {
        terminal_speed: terminal,
        to: stop,
        onto_end_stop: true,
    }
}

fn falls(
    from: f64,
    stop: f64,
    dir: f64,
    inertia: f64,
    net: impl Fn(f64) -> f64,
) -> Category0Outcome {
    // Trapezoidal work of the net torque along the way: the kinetic energy.
    let mut energy = 0.0f64;
    let mut peak = 0.0f64;
    let mut x0 = from;
    let mut n0 = net(from);
    for x in way(from, stop, dir) {
        let n = net(x);
        energy += 0.5 * (n0 + n) * (x - x0) * dir;
        if energy <= 0.0 {
            return Category0Outcome::Falls {
                to: x,
                onto_end_stop: false,
                peak_speed: peak,
            };
        }
        peak = peak.max((2.0 * energy / inertia).sqrt());
        (x0, n0) = (x, n);
    }
    Category0Outcome::Falls {
        to: stop,
        onto_end_stop: true,
        peak_speed: (2.0 * energy.max(0.0) / inertia).sqrt(),
    }
}
