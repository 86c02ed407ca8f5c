//! Behaviour of the estimator against a simulated ARMin III sensor set: quantised relative
//! encoders and noisy, lagging, quantised potentiometers.

// Tests may unwrap: a panic is a test failure with a message.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use exo_config::EstimatorConfig;
use ipc_types::{Estimate, Header, JointArray, MAX_JOINTS, RawSensors};
use robot_model::{Robot, SplitMix64};

use super::Estimator;

const PERIOD_NS: u64 = 1_000_000;
/// Plant time does not start at 0 in real time; neither do the tests.
const T0_NS: u64 = 7_000_000_123;

fn armin() -> Robot {
    Robot::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/armin3.toml")).unwrap()
}

/// The sensors of a simulated robot: what io would publish for a true joint trajectory.
struct Sensors {
    robot: Robot,
    /// True joint angle at power-up (the encoders count from there).
    q_power_up: JointArray,
    /// Potentiometer lag state.
    pot_lagged: JointArray,
    last_t_ns: Option<u64>,
    seq: u64,
    /// Deterministic Gaussian noise for the simulated potentiometers.
    noise: SplitMix64,
    /// Added to the potentiometer angle of each joint (fault injection).
    pot_offset: JointArray,
}

impl Sensors {
    fn new(robot: &Robot, q_power_up: JointArray) -> Self {
        Self {
            robot: robot.clone(),
            q_power_up,
            pot_lagged: q_power_up,
            last_t_ns: None,
            seq: 0,
            noise: SplitMix64::new(42),
            pot_offset: [0.0; MAX_JOINTS],
        }
    }

    fn sample(&mut self, t_ns: u64, q_true: &JointArray) -> RawSensors {
        let n = self.robot.dof();
        let dt = self
            .last_t_ns
            .map_or(0.0, |last| t_ns.saturating_sub(last) as f64 * 1e-9);
        self.last_t_ns = Some(t_ns);
        let mut raw = RawSensors::zeroed();
        raw.header = Header {
            seq: self.seq,
            source_seq: self.seq,
            t_ns,
            instance: 9,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.seq += 1;
        raw.n_joints = n as u32;
        for (j, joint) in self.robot.joints.iter().enumerate() {
            let counts = ((q_true[j] - self.q_power_up[j]) / joint.rad_per_count()).round();
            raw.encoder_counts[j] = counts as i64;
            raw.q_encoder_rel[j] = counts * joint.rad_per_count();
            let tau = joint.pot.lag_time_constant_s;
            let alpha = if tau > 0.0 {
                1.0 - (-dt / tau).exp()
            } else {
                1.0
            };
            self.pot_lagged[j] += alpha * (q_true[j] - self.pot_lagged[j]);
            let noisy = self.pot_lagged[j]
                + joint.pot.noise_std_rad * self.noise.gaussian()
                + self.pot_offset[j];
            let code = joint
                .position_to_pot_code(noisy)
                .round()
                .clamp(0.0, joint.pot.adc_max_code as f64);
            raw.pot_adc[j] = code as u32;
            raw.q_pot[j] = joint.pot_code_to_position(code);
        }
        raw
    }
}

fn deg(values: &[f64]) -> JointArray {
    let mut out = [0.0; MAX_JOINTS];
    for (o, v) in out.iter_mut().zip(values) {
        *o = v.to_radians();
    }
    out
}

/// A still arm at mid-range, away from the power-up position (the encoders are relative).
fn still_pose() -> JointArray {
    deg(&[80.0, 30.0, 10.0, 60.0])
}

fn power_up_pose() -> JointArray {
    deg(&[75.0, 20.0, 0.0, 45.0])
}

fn at(i: u64) -> u64 {
    T0_NS + i * PERIOD_NS
}

/// Runs the estimator on a still arm until referenced; returns the estimator, the sensors and
/// the index of the next sample.
fn referenced_estimator(
    robot: &Robot,
    config: &EstimatorConfig,
    pose: &JointArray,
) -> (Estimator, Sensors, u64) {
    let mut est = Estimator::new(robot, config, PERIOD_NS, 3);
    let mut sensors = Sensors::new(robot, power_up_pose());
    let mut i = 0;
    // Let the pot lag settle at the pose first, as it would have while the stack started.
    sensors.pot_lagged = *pose;
    while est.step(&sensors.sample(at(i), pose)).referenced == 0 {
        i += 1;
        assert!(i < 1000, "never referenced");
    }
    (est, sensors, i + 1)
}

fn all_ok(robot: &Robot) -> u32 {
    ipc_types::joint_mask(robot.dof())
}

#[test]
fn referencing_gives_the_true_absolute_angle_within_the_pot_noise() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let mut est = Estimator::new(&robot, &config, PERIOD_NS, 3);
    let mut sensors = Sensors::new(&robot, power_up_pose());
    sensors.pot_lagged = pose;
    let mut first_referenced = None;
    for i in 0..200 {
        let e = est.step(&sensors.sample(at(i), &pose));
        if e.referenced == 0 {
            assert_eq!(e.joint_ok, 0, "no verdict before referencing");
            // Until then q is the raw pot angle.
            for j in 0..robot.dof() {
                assert!((e.q[j] - pose[j]).abs() < 10.0 * robot.joints[j].pot.noise_std_rad + 0.01);
            }
        } else if first_referenced.is_none() {
            first_referenced = Some(i);
        }
        if first_referenced.is_some() {
            assert_eq!(e.referenced, 1, "referenced never turns back");
        }
    }
    let first = first_referenced.unwrap();
    // 100 ms window by header time: samples 0..=100.
    assert_eq!(first, 100);
    let e = est.step(&sensors.sample(at(200), &pose));
    for (j, joint) in robot.joints.iter().enumerate() {
        let pot_step = (joint.pot_code_to_position(1.0) - joint.pot_code_to_position(0.0)).abs();
        let error = (e.q[j] - pose[j]).abs();
        // Averaging 101 samples shrinks the noise 10x; allow 1 noise std + ADC step + count.
        assert!(
            error <= joint.pot.noise_std_rad + pot_step + joint.rad_per_count(),
            "joint {j}: error {error} rad"
        );
        assert!(e.residual[j].is_finite());
    }
    assert_eq!(e.joint_ok, all_ok(&robot));
}

#[test]
fn movement_during_referencing_restarts_the_window() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let mut est = Estimator::new(&robot, &config, PERIOD_NS, 3);
    let start = still_pose();
    let mut sensors = Sensors::new(&robot, power_up_pose());
    sensors.pot_lagged = start;
    let mut referenced_at = None;
    for i in 0..400u64 {
        // The arm moves at 20 deg/s for the first 150 ms, then stays still.
        let mut q = start;
        q[0] += (20f64.to_radians()) * (i.min(150) as f64 * 1e-3);
        let e = est.step(&sensors.sample(at(i), &q));
        if e.referenced == 1 && referenced_at.is_none() {
            referenced_at = Some(i);
        }
    }
    let i = referenced_at.unwrap();
    assert!(
        i >= 250,
        "referenced at sample {i}, before 100 ms of stillness"
    );
    // The pot lag still settles after the motion, so allow some slack at the end.
    assert!(i <= 320, "referenced at sample {i}");
}

#[test]
fn velocity_of_a_ramp_converges_to_the_slope() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let slope = [0.5, -0.8, 1.2, 0.3];
    let mut errors = Vec::new();
    for k in 0..400u64 {
        let t = k as f64 * 1e-3;
        let mut q = pose;
        for j in 0..4 {
            q[j] += slope[j] * t;
        }
        let e = est.step(&sensors.sample(at(i0 + k), &q));
        if k >= 100 {
            for j in 0..4 {
                errors.push((j, e.qd[j] - slope[j]));
            }
        }
    }
    for j in 0..4 {
        let e: Vec<f64> = errors
            .iter()
            .filter(|(jj, _)| *jj == j)
            .map(|(_, e)| *e)
            .collect();
        let mean = e.iter().sum::<f64>() / e.len() as f64;
        let worst = e.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        assert!(mean.abs() < 2e-3, "joint {j}: mean error {mean} rad/s");
        // Quantisation noise of the difference, filtered: well below 0.05 rad/s.
        assert!(worst < 0.05, "joint {j}: worst error {worst} rad/s");
    }
}

#[test]
fn velocity_uses_the_actual_time_step_across_a_skipped_sample() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let slope = 0.7;
    let mut worst: f64 = 0.0;
    for k in 0..300u64 {
        // Samples 150 and 151 never arrive.
        if k == 150 || k == 151 {
            continue;
        }
        let mut q = pose;
        q[1] += slope * k as f64 * 1e-3;
        let e = est.step(&sensors.sample(at(i0 + k), &q));
        if k > 100 {
            worst = worst.max((e.qd[1] - slope).abs());
        }
    }
    assert!(
        worst < 0.05,
        "a skipped sample disturbed the velocity by {worst} rad/s"
    );
}

#[test]
fn bad_time_steps_reset_the_velocity_filter_instead_of_producing_garbage() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let slope = 0.5;
    let q_at = |k: u64| {
        let mut q = pose;
        q[0] += slope * k as f64 * 1e-3;
        q
    };
    let mut last = Estimate::zeroed();
    for k in 0..100 {
        last = est.step(&sensors.sample(at(i0 + k), &q_at(k)));
    }
    assert!((last.qd[0] - slope).abs() < 0.05);
    // The same time stamp again (dt = 0), with a moved encoder: no division by zero.
    let e = est.step(&sensors.sample(at(i0 + 99), &q_at(101)));
    assert!(
        e.qd[0].is_finite() && (e.qd[0] - slope).abs() < 0.05,
        "qd {}",
        e.qd[0]
    );
    // Time going backwards.
    let e = est.step(&sensors.sample(at(i0 + 50), &q_at(102)));
    assert!(e.qd[0].is_finite() && e.qd[0].abs() < 1.0, "qd {}", e.qd[0]);
    // A gap of 2 s: the difference across it is not a velocity; the filter restarts at 0.
    let mut sensors2 = Sensors::new(&robot, power_up_pose());
    sensors2.pot_lagged = q_at(2200);
    // The same io instance: its sequence numbers continue.
    sensors2.seq = sensors.seq;
    let e = est.step(&sensors2.sample(at(i0 + 2200), &q_at(2200)));
    assert_eq!(e.qd[0], 0.0);
    let mut e = e;
    for k in 2201..2300 {
        e = est.step(&sensors2.sample(at(i0 + k), &q_at(k)));
    }
    assert!(
        (e.qd[0] - slope).abs() < 0.05,
        "recovered velocity {}",
        e.qd[0]
    );
}

#[test]
fn residual_at_therapy_speed_stays_under_the_threshold_with_lag_compensation() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = deg(&[60.0, 0.0, -60.0, 20.0]);
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let base = config.resolved_residual_threshold_rad(&robot);
    let factor = config.resolved_residual_speed_factor_s(&robot);
    let speed: Vec<f64> = robot
        .joints
        .iter()
        .map(|j| j.limits.therapy_speed)
        .collect();
    let mut worst = [0.0f64; MAX_JOINTS];
    // Accelerate to therapy speed within 50 ms, then move at it for 500 ms.
    for k in 0..550u64 {
        let t = k as f64 * 1e-3;
        let mut q = pose;
        for j in 0..robot.dof() {
            let ramp_t = 0.05;
            q[j] += if t < ramp_t {
                0.5 * speed[j] / ramp_t * t * t
            } else {
                speed[j] * (t - 0.5 * ramp_t)
            };
        }
        let e = est.step(&sensors.sample(at(i0 + k), &q));
        assert_eq!(
            e.joint_ok,
            all_ok(&robot),
            "sample {k}: residual {:?}",
            e.residual
        );
        for j in 0..robot.dof() {
            let threshold = base[j] + factor[j] * e.qd[j].abs();
            assert!(e.residual[j].abs() <= threshold, "joint {j} sample {k}");
            if k > 100 {
                worst[j] = worst[j].max(e.residual[j].abs());
            }
        }
    }
    for (j, joint) in robot.joints.iter().enumerate() {
        let uncompensated = speed[j] * joint.pot.lag_time_constant_s;
        // At constant speed the compensated residual is noise, not lag.
        assert!(
            worst[j]
                < 6.0 * joint.pot.noise_std_rad
                    + 3.0 * joint.rad_per_count()
                    + 0.1 * uncompensated
                    + 2e-3,
            "joint {j}: worst residual {} rad (lag alone would give {uncompensated})",
            worst[j]
        );
    }
}

#[test]
fn a_pot_offset_clears_joint_ok_after_the_persistence_time_and_not_before() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    for k in 0..20 {
        assert_eq!(
            est.step(&sensors.sample(at(i0 + k), &pose)).joint_ok,
            all_ok(&robot)
        );
    }
    let joint = 2;
    let threshold = config.resolved_residual_threshold_rad(&robot)[joint];
    sensors.pot_offset[joint] = 2.5 * threshold;
    let fault_start = i0 + 20;
    for k in 0..=30u64 {
        let e = est.step(&sensors.sample(at(fault_start + k), &pose));
        // The residual is visible at once; the verdict waits for > 10 ms of it.
        assert!(
            e.residual[joint].abs() > 2.0 * threshold,
            "residual {}",
            e.residual[joint]
        );
        let ok = e.joint_ok & (1 << joint) != 0;
        if k <= 10 {
            assert!(
                ok,
                "{k} ms after the fault: still within the persistence time"
            );
        } else {
            assert!(!ok, "{k} ms after the fault: must be cleared");
        }
        assert_eq!(
            e.joint_ok | (1 << joint),
            all_ok(&robot),
            "other joints unaffected"
        );
    }
    // Fault gone: the verdict follows (the supervisor is the one that latches).
    sensors.pot_offset[joint] = 0.0;
    let e = est.step(&sensors.sample(at(fault_start + 31), &pose));
    assert_eq!(e.joint_ok, all_ok(&robot));
    // Referencing did not silently happen again: q is still the encoder-based angle.
    assert!((e.q[joint] - pose[joint]).abs() < 0.01);
}

#[test]
fn lost_encoder_counts_are_detected_after_the_lag_and_the_persistence_time() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    // Counts are lost: the encoder suddenly reads 5 deg more (a step the pot does not see).
    sensors.q_power_up[0] -= 5f64.to_radians();
    let mut cleared_at = None;
    for k in 0..50u64 {
        let e = est.step(&sensors.sample(at(i0 + k), &pose));
        if e.joint_ok & 1 == 0 && cleared_at.is_none() {
            cleared_at = Some(k);
        }
    }
    // The lag model lets the step into the residual with the pot's 5 ms time constant (the
    // residual crosses the threshold within ~2 ms), then the 10 ms persistence runs. The
    // velocity spike of the step must not widen the threshold (it is capped at max speed).
    let k = cleared_at.unwrap();
    assert!((11..=14).contains(&k), "cleared {k} ms after the step");
}

#[test]
fn non_finite_inputs_never_produce_non_finite_outputs() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e308, -1e308];
    let mut noise = SplitMix64::new(7);
    for k in 0..2000u64 {
        let mut raw = sensors.sample(at(i0 + k), &pose);
        let mut corrupted = 0u32;
        for j in 0..robot.dof() {
            if noise.uniform_open() < 0.2 {
                raw.q_encoder_rel[j] = bad[(noise.next_u64() % 5) as usize];
                corrupted |= 1 << j;
            }
            if noise.uniform_open() < 0.2 {
                raw.q_pot[j] = bad[(noise.next_u64() % 5) as usize];
                corrupted |= 1 << j;
            }
        }
        let e = est.step(&raw);
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        assert!(
            finite(&e.q) && finite(&e.qd) && finite(&e.residual),
            "sample {k}: {e:?}"
        );
        assert!(finite(&e.end_point) && finite(&e.humerus_head));
        for j in 0..robot.dof() {
            if corrupted & (1 << j) != 0
                && (!raw.q_encoder_rel[j].is_finite() || !raw.q_pot[j].is_finite())
            {
                assert_eq!(
                    e.joint_ok & (1 << j),
                    0,
                    "joint {j} with a non-finite input is not ok"
                );
            }
            // Held values stay close to the truth.
            assert!((e.q[j] - pose[j]).abs() < 0.05, "joint {j}: q {}", e.q[j]);
        }
    }
}

#[test]
fn non_finite_inputs_before_referencing_neither_reference_nor_propagate() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let mut est = Estimator::new(&robot, &config, PERIOD_NS, 3);
    let pose = still_pose();
    let mut sensors = Sensors::new(&robot, power_up_pose());
    sensors.pot_lagged = pose;
    for k in 0..300u64 {
        let mut raw = sensors.sample(at(k), &pose);
        // Every 50th sample has a NaN pot: referencing restarts each time.
        if k % 50 == 0 {
            raw.q_pot[1] = f64::NAN;
        }
        let e = est.step(&raw);
        assert!(e.q.iter().chain(&e.qd).all(|v| v.is_finite()));
        assert_eq!(
            e.referenced, 0,
            "a window of 100 ms never completed at sample {k}"
        );
    }
}

#[test]
fn headers_follow_the_rules() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let mut est = Estimator::new(&robot, &config, PERIOD_NS, 0xABCD);
    let mut sensors = Sensors::new(&robot, power_up_pose());
    sensors.seq = 500;
    for i in 0..5u64 {
        let raw = sensors.sample(at(i * 2), &still_pose());
        let e = est.step(&raw);
        assert_eq!(
            e.header,
            Header {
                seq: i,
                source_seq: raw.header.seq,
                t_ns: raw.header.t_ns,
                instance: 0xABCD,
                woke_ns: 0,
                sent_ns: 0
            }
        );
        assert_eq!(e.n_joints as usize, robot.dof());
    }
}

#[test]
fn a_sample_with_the_wrong_joint_count_clears_every_verdict_and_holds_the_outputs() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let good = est.step(&sensors.sample(at(i0), &pose));
    let mut raw = sensors.sample(at(i0 + 1), &deg(&[100.0, 100.0, 50.0, 100.0]));
    raw.n_joints = 3;
    let e = est.step(&raw);
    assert_eq!(e.joint_ok, 0);
    assert_eq!(e.referenced, 1);
    assert_eq!(e.q, good.q);
}

#[test]
fn forward_kinematics_follows_the_robot_model() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i0) = referenced_estimator(&robot, &config, &pose);
    let e = est.step(&sensors.sample(at(i0), &pose));
    let expected = robot.end_point(&e.q).to_array();
    assert_eq!(e.end_point, expected);
    assert_eq!(e.humerus_head, robot.humerus_head(&e.q).to_array());
    // And it is near the true pose's end point (within millimetres).
    let truth = robot.end_point(&pose);
    assert!((robot.end_point(&e.q) - truth).length() < 0.005);
}

#[test]
fn restarted_electronics_are_referenced_again_and_only_then() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, mut i) = referenced_estimator(&robot, &config, &pose);
    // The electronics power-cycle with the arm at `pose`: the counters start again from zero.
    sensors.q_power_up = pose;
    let mut raw = sensors.sample(at(i), &pose);
    raw.io_flags |= ipc_types::io_flag_bits::HW_RESTARTED;
    let e = est.step(&raw);
    assert_eq!(e.referenced, 0, "the old offset is void after a restart");
    assert_eq!(e.joint_ok, 0);
    i += 1;
    let mut referenced_again = None;
    for k in 0..300 {
        let e = est.step(&sensors.sample(at(i + k), &pose));
        if e.referenced == 1 {
            referenced_again = Some(e);
            break;
        }
    }
    let e = referenced_again.expect("referenced again after the restart");
    for (j, joint) in robot.joints.iter().enumerate() {
        let error = (e.q[j] - pose[j]).abs();
        assert!(
            error < 3.0 * joint.pot.noise_std_rad + 0.002,
            "joint {j}: {error} rad"
        );
    }
    assert_eq!(e.joint_ok, all_ok(&robot));
}

#[test]
fn replayed_reordered_and_stale_samples_are_dropped_not_acted_on() {
    let robot = armin();
    let config = EstimatorConfig::default();
    let pose = still_pose();
    let (mut est, mut sensors, i) = referenced_estimator(&robot, &config, &pose);
    let old = sensors.sample(at(i), &pose);
    let good = est.step(&old);
    let mut moved = pose;
    moved[0] += 0.3;
    // The same sample again, and one with an older sequence number (reordered) that says the
    // arm is elsewhere: the previous estimate comes back unchanged, header and all.
    let mut reordered = sensors.sample(at(i + 1), &moved);
    reordered.header.seq = old.header.seq - 1;
    for (what, raw) in [("replayed", old), ("reordered", reordered)] {
        assert_eq!(est.step(&raw), good, "{what}");
    }
    // The stream goes on where it was, with nothing of the dropped samples in it.
    let next = est.step(&sensors.sample(at(i + 2), &pose));
    assert_eq!(next.header.seq, good.header.seq + 1);
    assert!((next.q[0] - pose[0]).abs() < 0.01);
    assert_eq!(next.joint_ok, all_ok(&robot));
    // Stale (sequence advancing, time going back): dropped twice, the third is a new time base.
    for k in 0..2 {
        let stale = sensors.sample(at(i), &pose);
        assert_eq!(est.step(&stale), next, "stale {k}");
    }
    let rebased = est.step(&sensors.sample(at(i), &pose));
    assert_eq!(rebased.header.t_ns, at(i));
    assert_eq!(rebased.header.seq, next.header.seq + 1);
    assert!(rebased.q.iter().chain(&rebased.qd).all(|v| v.is_finite()));
    // Restarted electronics announce themselves: time going back is accepted at once.
    let (mut est, mut sensors, i) = referenced_estimator(&robot, &config, &pose);
    let before = est.step(&sensors.sample(at(i), &pose));
    let mut raw = sensors.sample(at(3), &pose);
    raw.io_flags |= ipc_types::io_flag_bits::HW_RESTARTED;
    let e = est.step(&raw);
    assert_eq!(e.header.t_ns, at(3));
    assert_eq!(e.header.seq, before.header.seq + 1);
    assert_eq!(e.referenced, 0);
    // A restarted io (new instance) counts from 0: accepted.
    let (mut est, mut sensors, i) = referenced_estimator(&robot, &config, &pose);
    let before = est.step(&sensors.sample(at(i), &pose));
    sensors.seq = 0;
    let mut raw = sensors.sample(at(i + 1), &pose);
    raw.header.instance = 10;
    let e = est.step(&raw);
    assert_eq!(e.header.source_seq, 0);
    assert_eq!(e.header.seq, before.header.seq + 1);
}

/// The loop (`cycle::run`) over in-memory ports: every raw sample is filtered and published in
/// order, also when several arrive at once.
#[test]
fn the_loop_publishes_an_estimate_for_every_raw_sample_in_order() {
    use crate::cycle::{EstimatorPorts, run};
    use cycle::memory::{RecordingTx, ScriptedRx, SimClock, StopAt};

    let robot = armin();
    let clock = SimClock::starting_at(T0_NS - PERIOD_NS);
    let raw = ScriptedRx::new(&clock);
    let estimates = RecordingTx::new(&clock);
    let mut sensors = Sensors::new(&robot, [0.1; MAX_JOINTS]);
    for i in 0..6u64 {
        let t = T0_NS + i * PERIOD_NS;
        // Samples 3 and 4 are queued while the estimator is descheduled.
        let arrival = if i == 3 { t + PERIOD_NS } else { t };
        raw.arrive_at(arrival, sensors.sample(t, &[0.1; MAX_JOINTS]));
    }
    let mut core = Estimator::new(&robot, &EstimatorConfig::default(), PERIOD_NS, 9);
    let mut stop = StopAt::new(&clock, T0_NS + 10 * PERIOD_NS);
    let ports = EstimatorPorts {
        raw: &raw,
        estimate: &estimates,
    };
    run(&mut core, ports, clock.as_ref(), &mut stop).unwrap();
    let sent = estimates.sent();
    let stamps: Vec<u64> = sent.iter().map(|(_, e)| e.header.t_ns).collect();
    let expected: Vec<u64> = (0..6).map(|i| T0_NS + i * PERIOD_NS).collect();
    assert_eq!(stamps, expected);
    assert_eq!(sent[3].0, sent[4].0, "the queued pair goes out together");
    // The timing stamps: each estimate says when the estimator woke for its raw sample (the
    // queued pair at once, one period late) and when it was published.
    let woke: Vec<u64> = sent.iter().map(|(_, e)| e.header.woke_ns).collect();
    let t = |i: u64| T0_NS + i * PERIOD_NS;
    assert_eq!(woke, vec![t(0), t(1), t(2), t(4), t(4), t(5)]);
    for (published_at, e) in &sent {
        assert_eq!(e.header.sent_ns, *published_at);
    }
    assert!(stop.ticks > 0);
}
