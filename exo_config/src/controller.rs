//! `[controller]` section of the configuration file: gains, compensation, soft range of motion,
//! trajectory and stop limits.

use robot_model::{MAX_JOINTS, Robot};
use serde::Deserialize;

use crate::{InvalidValue, check_joint_list, check_range, check_range_u64};

/// `[controller]`: settings of the controller.
///
/// Per-joint lists are `Option`s: `None` (key absent) derives the value from the robot file (the
/// `resolved_*` methods give the values used). Gains that are derived from inertia use the
/// diagonal of the mass matrix (with the reflected rotor inertia, and the patient's arm when the
/// controller is given the robot with the patient) at the middle of the range of motion.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Position gain of hold and trajectory tracking per joint, Nm/rad. `None`: J w^2 with
    /// w = 2 pi `pd_bandwidth_hz`.
    pub kp_nm_per_rad: Option<Vec<f64>>,
    /// Velocity gain of hold and trajectory tracking per joint, Nm s/rad. `None`:
    /// 2 `pd_damping_ratio` J w.
    pub kd_nm_s_per_rad: Option<Vec<f64>>,
    /// Closed-loop bandwidth the derived PD gains aim for, Hz. `None`: 5 Hz, or the cycle rate
    /// / 50 if that is lower. 5 Hz: with the model feedforward doing the work of the move, the
    /// PD only corrects model error (a reach tracks within ~0.1 deg rms on ARMin III), and the
    /// static accuracy comes from `kp_static_nm_per_rad`. The bound is the velocity feedback:
    /// the estimator's two-stage velocity filter (`estimator.velocity_cutoff_hz`, 40 Hz) lags
    /// 2 atan(f / 40 Hz), and with ~1.5 cycles of loop delay (one cycle of transport, half a
    /// cycle of hold) 5 Hz keeps ~44 deg of phase margin and 13 dB of gain margin (crossover
    /// near 11 Hz). 8 Hz with this filter would keep only ~29 deg; 8 Hz with the former
    /// single 50 Hz stage had the margin but 1.6 x the velocity gain on a noisier velocity,
    /// and encoder quantisation came out as 0.3-0.4 A rms of cycle-to-cycle current (a
    /// vibration the patient feels).
    pub pd_bandwidth_hz: Option<f64>,
    /// Damping ratio of the derived PD gains. 1.0: critically damped, no overshoot at a hold.
    pub pd_damping_ratio: f64,
    /// Stiffness of hold and trajectory tracking against loads that change slower than
    /// `kp_static_corner_hz`, per joint, Nm/rad (at least kp: a smaller value adds nothing).
    /// The part above kp acts on the position error low-passed at that corner, so it restores
    /// the static accuracy the lower PD bandwidth gave up without raising the loop's crossover
    /// or the velocity gain. `None`: J w^2 with w = 2 pi 8 Hz, the stiffness an 8 Hz PD had
    /// (ARMin III elevation ~48 Nm/deg): a patient 40 kg heavier than modelled sags ~0.15 deg
    /// once the low-pass has settled instead of ~0.4 deg. Not an integrator: the extra torque
    /// never exceeds (this - kp) x the error, so nothing winds up against an end stop or a
    /// patient who resists.
    pub kp_static_nm_per_rad: Option<Vec<f64>>,
    /// Corner of the low-pass that the static stiffness acts through, Hz. 0.5 Hz: settles in
    /// ~0.3 s (time constant 0.32 s), within a move (>= 0.5 s) and the settling of a hold,
    /// and costs about 1 deg of phase margin at the ~11 Hz crossover of the 5 Hz PD.
    pub kp_static_corner_hz: f64,
    /// Impedance mode stiffness per joint, Nm/rad. `None`: 60 Nm/rad (about 1 Nm/deg: a
    /// patient's 10 Nm effort deviates ~10 deg from the guide, a passive arm is still led).
    pub impedance_stiffness_nm_per_rad: Option<Vec<f64>>,
    /// Impedance mode damping per joint, Nm s/rad. `None`: damping ratio 0.7 with the
    /// stiffness and the joint inertia (2 * 0.7 * sqrt(K J)).
    pub impedance_damping_nm_s_per_rad: Option<Vec<f64>>,
    /// Transparent mode viscous damping per joint, Nm s/rad. `None`: 0.3 Nm s/rad: barely felt
    /// at therapy speeds (0.3 Nm at 1 rad/s), enough to stop a compensated joint drifting.
    pub transparent_damping_nm_s_per_rad: Option<Vec<f64>>,
    /// Viscous damping per joint while the controller yields to an interaction force above
    /// the supervisor's soft limit (fault catalogue rows 17, 28), Nm s/rad: the yielding arm is
    /// a gravity-compensated damper, so it follows the force at a speed proportional to it
    /// instead of accelerating freely. `None`: 0.4 x the joint's maximum torque / its therapy
    /// speed, so that a push at the supervisor's default soft collision limit moves the joint
    /// at about its therapy speed (ARMin III: 12.2, 12.7, 10.7, 8.1 Nm s/rad).
    pub yield_damping_nm_s_per_rad: Option<Vec<f64>>,
    /// Fraction of the model friction compensated in transparent and trajectory feedforward,
    /// 0..1. 0.8: a friction model that is too high would push the arm by itself; leaving
    /// 20 % keeps the net friction dissipative even if the model is 20 % off.
    pub friction_compensation: f64,
    /// Speed at which the smoothed sign of the Coulomb friction reaches tanh(1), rad/s. 0.05
    /// rad/s (3 deg/s): above the velocity noise of the estimator, so that noise at standstill
    /// does not make the compensation chatter.
    pub friction_smoothing_rad_s: f64,
    /// Soft range of motion lower limit per joint, rad. `None`: the robot's ROM minimum plus
    /// `soft_rom_margin_rad`.
    pub soft_rom_min_rad: Option<Vec<f64>>,
    /// Soft range of motion upper limit per joint, rad. `None`: the robot's ROM maximum minus
    /// `soft_rom_margin_rad`.
    pub soft_rom_max_rad: Option<Vec<f64>>,
    /// Margin by which the derived soft ROM lies inside the robot's ROM, rad. 0.05 rad
    /// (~3 deg): the controller holds the patient this far before the supervisor's hard ROM
    /// check would open the relay.
    pub soft_rom_margin_rad: f64,
    /// Virtual wall at the soft ROM in transparent mode: stiffness per joint, Nm/rad. `None`:
    /// 300 Nm/rad (~5 Nm/deg: a patient pushing 10 Nm gets ~2 deg past the limit, and a
    /// joint that starts a few degrees inside the wall is not thrown back).
    pub wall_stiffness_nm_per_rad: Option<Vec<f64>>,
    /// Virtual wall damping per joint, Nm s/rad (acts only while moving further into the
    /// wall, so the wall does not stick). `None`: damping ratio 0.7 with the wall stiffness.
    pub wall_damping_nm_s_per_rad: Option<Vec<f64>>,
    /// MOVE_TO with duration 0: the duration is chosen so that no joint's peak speed exceeds
    /// this fraction of its therapy speed (robot file). 0.5: a comfortable, slow guided move.
    pub trajectory_speed_fraction: f64,
    /// Shortest trajectory duration, s (also for explicit durations). 0.5 s: a shorter
    /// minimum-jerk move needs accelerations a patient's arm should not get.
    pub trajectory_min_duration_s: f64,
    /// Longest trajectory duration, s. 120 s: anything longer is a mistyped request.
    pub trajectory_max_duration_s: f64,
    /// Deceleration of a category 1 stop (and of STOP) per joint, rad/s^2. `None`: the
    /// joint's therapy speed per 0.1 s, so that a joint at therapy speed stops in 100 ms
    /// (fault catalogue row 2 wants the speed falling within 50 ms and power off by 200 ms).
    pub stop_deceleration_rad_s2: Option<Vec<f64>>,
    /// Torque limit per joint, Nm (the current limit applies as well). `None`: the
    /// actuator's maximum (torque per amp x current limit): gravity and stops need it all.
    pub max_torque_nm: Option<Vec<f64>>,
    /// A safety status older than this many cycles (by header time, against the estimate)
    /// counts as missing, i.e. not allowing motion. 5: the status the controller sees is
    /// normally 1 cycle old; 5 tolerates jitter and still notices a dead supervisor at once.
    pub status_max_age_cycles: u64,
    /// A gap between consecutive estimates longer than this many cycles drops the controller to
    /// passive (a trajectory would otherwise jump ahead by the gap). 5, as above.
    pub max_estimate_gap_cycles: u64,
    /// The compliant hold of a category 1 fault stop (the supervisor's status carries
    /// `alarm_bits::FAULT_STOP` in Holding): the hold's stiffness is this fraction of the
    /// normal hold's (kp and the static stiffness against slow loads), its damping the square
    /// root of it times the normal damping (the same damping ratio), with the model's gravity
    /// compensation in full. 0.3: a spasm is not fought at full stiffness (it meets
    /// less than a third of the resistance, so neither the patient nor the hold saturates),
    /// while the arm stays supported: the model's gravity term carries the arm, and 0.3 of
    /// ARMin III's elevation hold still keeps a 5 Nm model error to about a degree.
    pub fault_hold_stiffness_fraction: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kp_nm_per_rad: None,
            kd_nm_s_per_rad: None,
            pd_bandwidth_hz: None,
            pd_damping_ratio: 1.0,
            kp_static_nm_per_rad: None,
            kp_static_corner_hz: 0.5,
            impedance_stiffness_nm_per_rad: None,
            impedance_damping_nm_s_per_rad: None,
            transparent_damping_nm_s_per_rad: None,
            yield_damping_nm_s_per_rad: None,
            friction_compensation: 0.8,
            friction_smoothing_rad_s: 0.05,
            soft_rom_min_rad: None,
            soft_rom_max_rad: None,
            soft_rom_margin_rad: 0.05,
            wall_stiffness_nm_per_rad: None,
            wall_damping_nm_s_per_rad: None,
            trajectory_speed_fraction: 0.5,
            trajectory_min_duration_s: 0.5,
            trajectory_max_duration_s: 120.0,
            stop_deceleration_rad_s2: None,
            max_torque_nm: None,
            status_max_age_cycles: 5,
            max_estimate_gap_cycles: 5,
            fault_hold_stiffness_fraction: 0.3,
        }
    }
}

/// The patient's soft range of motion, per joint (rad, m for prismatic joints).
#[derive(Debug, Clone, PartialEq)]
pub struct SoftRom {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// Bounds of the gains, so that a typo (an extra zero) is refused rather than driven.
const KP_MAX: f64 = 20_000.0;
const KD_MAX: f64 = 1_000.0;

/// A loop sampled at rate f cannot close a bandwidth anywhere near f: keep below f/50.
fn max_bandwidth_hz(period_ns: u64) -> f64 {
    (1e9 / period_ns.max(1) as f64 / 50.0).max(0.5)
}

fn resolve(list: &Option<Vec<f64>>, robot: &Robot, derive: impl Fn(usize) -> f64) -> Vec<f64> {
    match list {
        Some(values) => values.clone(),
        None => (0..robot.dof()).map(derive).collect(),
    }
}

impl ControllerConfig {
    /// Effective inertia per joint at the middle of the range of motion, kg m^2 (diagonal of the
    /// mass matrix, which includes the reflected rotor inertia).
    pub fn joint_inertia(robot: &Robot) -> Vec<f64> {
        let mut q = [0.0; MAX_JOINTS];
        for (j, joint) in robot.joints.iter().enumerate().take(MAX_JOINTS) {
            q[j] = 0.5 * (joint.limits.rom_min + joint.limits.rom_max);
        }
        let m = robot.mass_matrix(&q);
        (0..robot.dof()).map(|j| m[(j, j)].abs()).collect()
    }

    /// Bandwidth of the derived PD gains at cycle period `period_ns`, Hz.
    pub fn resolved_pd_bandwidth_hz(&self, period_ns: u64) -> f64 {
        self.pd_bandwidth_hz
            .unwrap_or_else(|| 5.0f64.min(max_bandwidth_hz(period_ns)))
    }

    fn bandwidth_rad_s(&self, period_ns: u64) -> f64 {
        2.0 * core::f64::consts::PI * self.resolved_pd_bandwidth_hz(period_ns)
    }

    /// PD position gains (Nm/rad).
    pub fn resolved_kp(&self, robot: &Robot, period_ns: u64) -> Vec<f64> {
        let inertia = Self::joint_inertia(robot);
        let w = self.bandwidth_rad_s(period_ns);
        resolve(&self.kp_nm_per_rad, robot, |j| {
            (inertia[j] * w * w).clamp(1.0, KP_MAX)
        })
    }

    /// Static stiffness of hold and trajectory tracking (Nm/rad), see `kp_static_nm_per_rad`.
    pub fn resolved_kp_static(&self, robot: &Robot, period_ns: u64) -> Vec<f64> {
        let inertia = Self::joint_inertia(robot);
        let w = 2.0 * core::f64::consts::PI * 8.0f64.min(max_bandwidth_hz(period_ns));
        resolve(&self.kp_static_nm_per_rad, robot, |j| {
            (inertia[j] * w * w).clamp(1.0, KP_MAX)
        })
    }

    /// Stiffness the controller adds through the low-pass (kp_static - kp, never negative),
    /// Nm/rad.
    pub fn resolved_kp_slow(&self, robot: &Robot, period_ns: u64) -> Vec<f64> {
        let kp = self.resolved_kp(robot, period_ns);
        self.resolved_kp_static(robot, period_ns)
            .iter()
            .zip(&kp)
            .map(|(s, k)| (s - k).max(0.0))
            .collect()
    }

    /// PD velocity gains (Nm s/rad).
    pub fn resolved_kd(&self, robot: &Robot, period_ns: u64) -> Vec<f64> {
        let inertia = Self::joint_inertia(robot);
        let w = self.bandwidth_rad_s(period_ns);
        resolve(&self.kd_nm_s_per_rad, robot, |j| {
            (2.0 * self.pd_damping_ratio * inertia[j] * w).clamp(0.01, KD_MAX)
        })
    }

    /// Impedance stiffness (Nm/rad).
    pub fn resolved_impedance_stiffness(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.impedance_stiffness_nm_per_rad, robot, |_| 60.0)
    }

    /// Impedance damping (Nm s/rad).
    pub fn resolved_impedance_damping(&self, robot: &Robot) -> Vec<f64> {
        let inertia = Self::joint_inertia(robot);
        let k = self.resolved_impedance_stiffness(robot);
        resolve(&self.impedance_damping_nm_s_per_rad, robot, |j| {
            (1.4 * (k[j] * inertia[j]).sqrt()).clamp(0.01, KD_MAX)
        })
    }

    /// Transparent mode damping (Nm s/rad).
    pub fn resolved_transparent_damping(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.transparent_damping_nm_s_per_rad, robot, |_| 0.3)
    }

    /// Damping while yielding (Nm s/rad).
    pub fn resolved_yield_damping(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.yield_damping_nm_s_per_rad, robot, |j| {
            let joint = &robot.joints[j];
            (0.4 * joint.actuator.max_joint_torque() / joint.limits.therapy_speed.max(1e-3))
                .clamp(0.01, KD_MAX)
        })
    }

    /// The patient's soft range of motion per joint: the one place it is derived from the
    /// configuration, used by the controller (references and virtual walls) and by the
    /// supervisor (its independent patient range check), so that the two cannot disagree
    /// about the same file.
    pub fn patient_soft_rom(&self, robot: &Robot) -> SoftRom {
        SoftRom {
            min: self.resolved_soft_rom_min(robot),
            max: self.resolved_soft_rom_max(robot),
        }
    }

    /// Soft ROM lower limits (rad).
    pub fn resolved_soft_rom_min(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.soft_rom_min_rad, robot, |j| {
            robot.joints[j].limits.rom_min + self.soft_rom_margin_rad
        })
    }

    /// Soft ROM upper limits (rad).
    pub fn resolved_soft_rom_max(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.soft_rom_max_rad, robot, |j| {
            robot.joints[j].limits.rom_max - self.soft_rom_margin_rad
        })
    }

    /// Virtual wall stiffness (Nm/rad).
    pub fn resolved_wall_stiffness(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.wall_stiffness_nm_per_rad, robot, |_| 300.0)
    }

    /// Virtual wall damping (Nm s/rad).
    pub fn resolved_wall_damping(&self, robot: &Robot) -> Vec<f64> {
        let inertia = Self::joint_inertia(robot);
        let k = self.resolved_wall_stiffness(robot);
        resolve(&self.wall_damping_nm_s_per_rad, robot, |j| {
            (1.4 * (k[j] * inertia[j]).sqrt()).clamp(0.01, KD_MAX)
        })
    }

    /// Category 1 stop deceleration (rad/s^2).
    pub fn resolved_stop_deceleration(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.stop_deceleration_rad_s2, robot, |j| {
            (robot.joints[j].limits.therapy_speed / 0.1).max(0.1)
        })
    }

    /// Torque limits (Nm).
    pub fn resolved_max_torque(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.max_torque_nm, robot, |j| {
            robot.joints[j].actuator.max_joint_torque()
        })
    }

    /// Checks every value against what is allowed for `robot` at cycle period `period_ns`.
    pub fn validate(&self, robot: &Robot, period_ns: u64) -> Result<(), InvalidValue> {
        let n = robot.dof();
        if let Some(v) = &self.kp_nm_per_rad {
            check_joint_list("controller.kp_nm_per_rad", v, n, 0.1, KP_MAX)?;
        }
        if let Some(v) = &self.kd_nm_s_per_rad {
            check_joint_list("controller.kd_nm_s_per_rad", v, n, 0.01, KD_MAX)?;
        }
        if let Some(bw) = self.pd_bandwidth_hz {
            check_range(
                "controller.pd_bandwidth_hz",
                bw,
                0.5,
                max_bandwidth_hz(period_ns),
            )?;
        }
        check_range(
            "controller.pd_damping_ratio",
            self.pd_damping_ratio,
            0.3,
            3.0,
        )?;
        if let Some(v) = &self.kp_static_nm_per_rad {
            check_joint_list("controller.kp_static_nm_per_rad", v, n, 0.0, KP_MAX)?;
        }
        // Well below the PD's crossover, so that it costs little phase margin.
        check_range(
            "controller.kp_static_corner_hz",
            self.kp_static_corner_hz,
            0.05,
            2.0,
        )?;
        if let Some(v) = &self.impedance_stiffness_nm_per_rad {
            check_joint_list(
                "controller.impedance_stiffness_nm_per_rad",
                v,
                n,
                0.0,
                KP_MAX,
            )?;
        }
        if let Some(v) = &self.impedance_damping_nm_s_per_rad {
            check_joint_list(
                "controller.impedance_damping_nm_s_per_rad",
                v,
                n,
                0.0,
                KD_MAX,
            )?;
        }
        if let Some(v) = &self.transparent_damping_nm_s_per_rad {
            check_joint_list(
                "controller.transparent_damping_nm_s_per_rad",
                v,
                n,
                0.0,
                50.0,
            )?;
        }
        if let Some(v) = &self.yield_damping_nm_s_per_rad {
            check_joint_list("controller.yield_damping_nm_s_per_rad", v, n, 0.0, KD_MAX)?;
        }
        check_range(
            "controller.friction_compensation",
            self.friction_compensation,
            0.0,
            1.0,
        )?;
        check_range(
            "controller.friction_smoothing_rad_s",
            self.friction_smoothing_rad_s,
            1e-3,
            1.0,
        )?;
        check_range(
            "controller.soft_rom_margin_rad",
            self.soft_rom_margin_rad,
            0.0,
            0.5,
        )?;
        for (key, list) in [
            ("controller.soft_rom_min_rad", &self.soft_rom_min_rad),
            ("controller.soft_rom_max_rad", &self.soft_rom_max_rad),
        ] {
            if let Some(v) = list {
                check_joint_list(key, v, n, -1e3, 1e3)?;
                for (j, value) in v.iter().enumerate() {
                    // An explicit soft limit may narrow the robot's ROM, never widen it.
                    let limits = &robot.joints[j].limits;
                    check_range(
                        &format!("{key}[{j}]"),
                        *value,
                        limits.rom_min,
                        limits.rom_max,
                    )?;
                }
            }
        }
        let soft_min = self.resolved_soft_rom_min(robot);
        let soft_max = self.resolved_soft_rom_max(robot);
        for j in 0..n {
            // partial_cmp: a NaN limit is refused as well.
            if soft_min[j].partial_cmp(&soft_max[j]) != Some(std::cmp::Ordering::Less) {
                let key = if self.soft_rom_max_rad.is_some() {
                    format!("controller.soft_rom_max_rad[{j}]")
                } else if self.soft_rom_min_rad.is_some() {
                    format!("controller.soft_rom_min_rad[{j}]")
                } else {
                    "controller.soft_rom_margin_rad".to_string()
                };
                return Err(InvalidValue::new(
                    key,
                    (soft_min[j], soft_max[j]),
                    format!("a soft range of motion of joint {j} with minimum < maximum"),
                ));
            }
        }
        if let Some(v) = &self.wall_stiffness_nm_per_rad {
            check_joint_list("controller.wall_stiffness_nm_per_rad", v, n, 1.0, KP_MAX)?;
        }
        if let Some(v) = &self.wall_damping_nm_s_per_rad {
            check_joint_list("controller.wall_damping_nm_s_per_rad", v, n, 0.0, KD_MAX)?;
        }
        check_range(
            "controller.trajectory_speed_fraction",
            self.trajectory_speed_fraction,
            0.05,
            1.0,
        )?;
        check_range(
            "controller.trajectory_min_duration_s",
            self.trajectory_min_duration_s,
            0.05,
            60.0,
        )?;
        check_range(
            "controller.trajectory_max_duration_s",
            self.trajectory_max_duration_s,
            self.trajectory_min_duration_s,
            3600.0,
        )?;
        if let Some(v) = &self.stop_deceleration_rad_s2 {
            check_joint_list("controller.stop_deceleration_rad_s2", v, n, 0.1, 1000.0)?;
        }
        check_range(
            "controller.fault_hold_stiffness_fraction",
            self.fault_hold_stiffness_fraction,
            0.05,
            1.0,
        )?;
        if let Some(v) = &self.max_torque_nm {
            check_joint_list("controller.max_torque_nm", v, n, 0.0, f64::MAX)?;
            for (j, t) in v.iter().enumerate() {
                let max = robot.joints[j].actuator.max_joint_torque();
                check_range(&format!("controller.max_torque_nm[{j}]"), *t, 0.0, max)?;
            }
        }
        check_range_u64(
            "controller.status_max_age_cycles",
            self.status_max_age_cycles,
            1,
            100,
        )?;
        check_range_u64(
            "controller.max_estimate_gap_cycles",
            self.max_estimate_gap_cycles,
            1,
            100,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    // Tests may unwrap: a panic is a test failure with a message.
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn armin() -> Robot {
        Robot::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../robots/armin3.toml"))
            .unwrap()
    }

    #[test]
    fn defaults_are_valid_at_every_allowed_cycle_rate() {
        let robot = armin();
        for rate_hz in [100u64, 500, 1000, 8000] {
            ControllerConfig::default()
                .validate(&robot, 1_000_000_000 / rate_hz)
                .unwrap();
        }
    }

    #[test]
    fn derived_gains_follow_the_inertia_and_bandwidth() {
        let robot = armin();
        let config = ControllerConfig::default();
        let inertia = ControllerConfig::joint_inertia(&robot);
        let kp = config.resolved_kp(&robot, 1_000_000);
        let kd = config.resolved_kd(&robot, 1_000_000);
        let w = 2.0 * core::f64::consts::PI * 5.0;
        for j in 0..robot.dof() {
            // The reflected rotor inertia alone (rotor x ratio^2) is part of it.
            let a = &robot.joints[j].actuator;
            assert!(inertia[j] >= a.rotor_inertia_kgm2 * a.gear_ratio().powi(2));
            assert!((kp[j] - inertia[j] * w * w).abs() < 1e-9 * kp[j]);
            assert!((kd[j] - 2.0 * inertia[j] * w).abs() < 1e-9 * kd[j]);
        }
        // Against slow loads the hold is as stiff as an 8 Hz PD: kp plus the low-passed part.
        let kp_slow = config.resolved_kp_slow(&robot, 1_000_000);
        let w_static = 2.0 * core::f64::consts::PI * 8.0;
        for j in 0..robot.dof() {
            let static_kp = kp[j] + kp_slow[j];
            assert!((static_kp - inertia[j] * w_static * w_static).abs() < 1e-9 * static_kp);
        }
        // A static stiffness below kp adds nothing (never a negative stiffness).
        let soft = ControllerConfig {
            kp_static_nm_per_rad: Some(vec![1.0; robot.dof()]),
            ..Default::default()
        };
        assert!(
            soft.resolved_kp_slow(&robot, 1_000_000)
                .iter()
                .all(|k| *k == 0.0)
        );
        // The yield damping lets a push of 0.4 x the maximum torque move at the therapy speed.
        let yield_d = config.resolved_yield_damping(&robot);
        for (j, joint) in robot.joints.iter().enumerate() {
            let speed = 0.4 * joint.actuator.max_joint_torque() / yield_d[j];
            assert!(
                (speed - joint.limits.therapy_speed).abs() < 1e-9,
                "joint {j}"
            );
        }
        // At 100 Hz the derived bandwidth drops to 2 Hz.
        assert_eq!(config.resolved_pd_bandwidth_hz(10_000_000), 2.0);
        let soft_min = config.resolved_soft_rom_min(&robot);
        let soft_max = config.resolved_soft_rom_max(&robot);
        for (j, joint) in robot.joints.iter().enumerate() {
            assert!((soft_min[j] - joint.limits.rom_min - 0.05).abs() < 1e-12);
            assert!((joint.limits.rom_max - soft_max[j] - 0.05).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_values_are_refused_with_their_key() {
        let robot = armin();
        let period = 1_000_000;
        let rom_max0 = robot.joints[0].limits.rom_max;
        let cases: Vec<(&str, ControllerConfig)> = vec![
            (
                "controller.kp_nm_per_rad",
                ControllerConfig {
                    kp_nm_per_rad: Some(vec![100.0; 2]),
                    ..Default::default()
                },
            ),
            (
                "controller.kp_nm_per_rad[1]",
                ControllerConfig {
                    kp_nm_per_rad: Some(vec![100.0, -1.0, 100.0, 100.0]),
                    ..Default::default()
                },
            ),
            (
                "controller.kd_nm_s_per_rad[3]",
                ControllerConfig {
                    kd_nm_s_per_rad: Some(vec![10.0, 10.0, 10.0, f64::NAN]),
                    ..Default::default()
                },
            ),
            (
                "controller.pd_bandwidth_hz",
                ControllerConfig {
                    pd_bandwidth_hz: Some(50.0),
                    ..Default::default()
                },
            ),
            (
                "controller.pd_damping_ratio",
                ControllerConfig {
                    pd_damping_ratio: 0.0,
                    ..Default::default()
                },
            ),
            (
                "controller.kp_static_nm_per_rad[1]",
                ControllerConfig {
                    kp_static_nm_per_rad: Some(vec![100.0, -1.0, 100.0, 100.0]),
                    ..Default::default()
                },
            ),
            (
                "controller.kp_static_corner_hz",
                ControllerConfig {
                    kp_static_corner_hz: 20.0,
                    ..Default::default()
                },
            ),
            (
                "controller.friction_compensation",
                ControllerConfig {
                    friction_compensation: 1.5,
                    ..Default::default()
                },
            ),
            (
                "controller.soft_rom_max_rad[0]",
                ControllerConfig {
                    soft_rom_max_rad: Some(vec![rom_max0 + 0.1, 1.0, 1.0, 1.0]),
                    ..Default::default()
                },
            ),
            (
                "controller.soft_rom_margin_rad",
                ControllerConfig {
                    soft_rom_margin_rad: 1.2,
                    ..Default::default()
                },
            ),
            (
                "controller.trajectory_max_duration_s",
                ControllerConfig {
                    trajectory_max_duration_s: 0.1,
                    ..Default::default()
                },
            ),
            (
                "controller.max_torque_nm[0]",
                ControllerConfig {
                    max_torque_nm: Some(vec![1e4, 1.0, 1.0, 1.0]),
                    ..Default::default()
                },
            ),
            (
                "controller.yield_damping_nm_s_per_rad[1]",
                ControllerConfig {
                    yield_damping_nm_s_per_rad: Some(vec![5.0, -1.0, 5.0, 5.0]),
                    ..Default::default()
                },
            ),
            (
                "controller.status_max_age_cycles",
                ControllerConfig {
                    status_max_age_cycles: 0,
                    ..Default::default()
                },
            ),
        ];
        for (key, config) in cases {
            let err = config.validate(&robot, period).unwrap_err();
            assert_eq!(err.key, key, "{err:?}");
        }
        // A soft ROM whose minimum is above its maximum.
        let mut lo = vec![0.0; 4];
        let mut hi = vec![0.0; 4];
        for (j, joint) in robot.joints.iter().enumerate() {
            lo[j] = joint.limits.rom_min + 0.1;
            hi[j] = joint.limits.rom_max - 0.1;
        }
        lo[2] = hi[2];
        let config = ControllerConfig {
            soft_rom_min_rad: Some(lo),
            soft_rom_max_rad: Some(hi),
            ..Default::default()
        };
        assert_eq!(
            config.validate(&robot, period).unwrap_err().key,
            "controller.soft_rom_max_rad[2]"
        );
    }

    #[test]
    fn unknown_keys_are_refused() {
        assert!(toml::from_str::<ControllerConfig>("kp = [1.0]").is_err());
        let c: ControllerConfig =
            toml::from_str("pd_bandwidth_hz = 6.0\nkp_nm_per_rad = [1.0, 2.0]").unwrap();
        assert_eq!(c.pd_bandwidth_hz, Some(6.0));
        assert_eq!(c.kp_nm_per_rad, Some(vec![1.0, 2.0]));
    }
}
