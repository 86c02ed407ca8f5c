//! `[estimator]` section of the configuration file: absolute referencing, velocity filter and
//! the encoder-vs-potentiometer consistency check.

use robot_model::Robot;
use serde::Deserialize;

use crate::{InvalidValue, check_joint_list, check_range};

/// `[estimator]`: settings of the estimator.
///
/// Per-joint lists that default from the robot file are `Option`s: `None` (key absent) derives
/// the value from the robot's potentiometer data; the `resolved_*` methods give the values used.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// How long every joint must stay still at start-up while the potentiometers are averaged
    /// for absolute referencing, ms of sample time. 100 ms: at 1 kHz that averages 100 pot
    /// samples (noise down by 10x) and is short enough that nobody notices the wait.
    pub reference_window_ms: f64,
    /// Largest spread (max - min) of the relative encoder angle within the referencing window,
    /// rad, above which the joint counts as moving and the window starts again. 0.002 rad
    /// (0.11 deg) is about 30 encoder counts at the ARMin III gear ratios: well above
    /// quantisation, well below any voluntary movement.
    pub reference_max_encoder_spread_rad: f64,
    /// Largest spread (max - min) of the potentiometer angle within the referencing window, rad,
    /// per joint. `None`: 10 x the pot noise std + 4 ADC steps + 0.1 deg (a still joint's
    /// Gaussian noise spans ~5 std in 100 samples; the rest covers quantisation and the robot
    /// file's noise figure being optimistic). A larger spread means a noisy or moving pot,
    /// which would spoil the reference, so the window starts again.
    pub reference_max_pot_spread_rad: Option<Vec<f64>>,
    /// Corner of each of the two first-order stages of the low-pass on the encoder's
    /// finite-difference velocity, Hz (the pair is critically damped: -3 dB at 0.64 x this,
    /// phase lag 2 atan(f / this), about 8 ms of delay at low frequency). 40 Hz: encoder
    /// quantisation (one count is 0.063 rad/s of finite difference at 1 kHz on the 1:100 axes)
    /// then moves the commanded current by a few hundredths of an ampere rms from cycle to
    /// cycle instead of 0.3-0.4 A with a single 50 Hz stage, while the controller's derived PD
    /// gains (`controller.pd_bandwidth_hz`, 5 Hz) keep ~44 deg of phase margin. A lower corner
    /// is quieter but costs margin. The supervisor computes its own speeds from raw data, so
    /// its overspeed and stop checks do not wait for this filter.
    pub velocity_cutoff_hz: f64,
    /// A gap between samples (by header time) longer than this resets the velocity filter
    /// instead of differentiating across it, ms. 20 ms: a few skipped samples are handled with
    /// the actual time step, a longer gap means the stream stopped and the old state is stale.
    pub velocity_reset_gap_ms: f64,
    /// Base of the residual threshold per joint, rad (|encoder - pot| allowed at standstill).
    /// `None`: 0.5 deg + 6 x pot noise std + 2 ADC steps (noise alone exceeds 6 std with
    /// probability 2e-9 per sample; 0.5 deg covers wire-pot linearity error over the range,
    /// which the robot file does not model).
    pub residual_threshold_rad: Option<Vec<f64>>,
    /// Speed-dependent part of the residual threshold per joint, s (threshold grows by this
    /// times |qd|). `None`: 0.3 x the pot's lag time constant + 2 ms (the lag compensation
    /// may be off by 30 % of the lag, and pot and encoder may be sampled up to 2 ms apart).
    pub residual_speed_factor_s: Option<Vec<f64>>,
    /// How long the residual must stay above its threshold before the joint's verdict turns
    /// false, ms of sample time. 10 ms: fault catalogue row 14.
    pub residual_persistence_ms: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            reference_window_ms: 100.0,
            reference_max_encoder_spread_rad: 0.002,
            reference_max_pot_spread_rad: None,
            velocity_cutoff_hz: 40.0,
            velocity_reset_gap_ms: 20.0,
            residual_threshold_rad: None,
            residual_speed_factor_s: None,
            residual_persistence_ms: 10.0,
        }
    }
}

/// One ADC step of joint `j`'s potentiometer, rad.
fn pot_step_rad(robot: &Robot, j: usize) -> f64 {
    let joint = &robot.joints[j];
    (joint.pot_code_to_position(1.0) - joint.pot_code_to_position(0.0)).abs()
}

fn resolve(list: &Option<Vec<f64>>, robot: &Robot, derive: impl Fn(usize) -> f64) -> Vec<f64> {
    match list {
        Some(values) => values.clone(),
        None => (0..robot.dof()).map(derive).collect(),
    }
}

impl EstimatorConfig {
    /// Potentiometer spread allowed while referencing, per joint (rad).
    pub fn resolved_reference_max_pot_spread_rad(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.reference_max_pot_spread_rad, robot, |j| {
            10.0 * robot.joints[j].pot.noise_std_rad
                + 4.0 * pot_step_rad(robot, j)
                + 0.1f64.to_radians()
        })
    }

    /// Residual threshold at standstill, per joint (rad).
    pub fn resolved_residual_threshold_rad(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.residual_threshold_rad, robot, |j| {
            0.5f64.to_radians()
                + 6.0 * robot.joints[j].pot.noise_std_rad
                + 2.0 * pot_step_rad(robot, j)
        })
    }

    /// Speed factor of the residual threshold, per joint (s).
    pub fn resolved_residual_speed_factor_s(&self, robot: &Robot) -> Vec<f64> {
        resolve(&self.residual_speed_factor_s, robot, |j| {
            0.3 * robot.joints[j].pot.lag_time_constant_s + 0.002
        })
    }

    /// Checks every value against what is allowed for `robot` at cycle period `period_ns`.
    pub fn validate(&self, robot: &Robot, period_ns: u64) -> Result<(), InvalidValue> {
        let period_ms = period_ns as f64 * 1e-6;
        let rate_hz = 1e9 / period_ns.max(1) as f64;
        let n = robot.dof();
        // At least 10 samples, so that the average is worth having.
        check_range(
            "estimator.reference_window_ms",
            self.reference_window_ms,
            10.0 * period_ms,
            5000.0,
        )?;
        check_range(
            "estimator.reference_max_encoder_spread_rad",
            self.reference_max_encoder_spread_rad,
            1e-6,
            0.05,
        )?;
        if let Some(v) = &self.reference_max_pot_spread_rad {
            check_joint_list("estimator.reference_max_pot_spread_rad", v, n, 1e-6, 0.2)?;
        }
        // Below 1 Hz the velocity is too late to damp anything; above Nyquist it is meaningless.
        check_range(
            "estimator.velocity_cutoff_hz",
            self.velocity_cutoff_hz,
            1.0,
            0.5 * rate_hz,
        )?;
        check_range(
            "estimator.velocity_reset_gap_ms",
            self.velocity_reset_gap_ms,
            2.0 * period_ms,
            1000.0,
        )?;
        if let Some(v) = &self.residual_threshold_rad {
            check_joint_list("estimator.residual_threshold_rad", v, n, 1e-4, 0.35)?;
        }
        if let Some(v) = &self.residual_speed_factor_s {
            check_joint_list("estimator.residual_speed_factor_s", v, n, 0.0, 0.5)?;
        }
        check_range(
            "estimator.residual_persistence_ms",
            self.residual_persistence_ms,
            0.0,
            1000.0,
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
            EstimatorConfig::default()
                .validate(&robot, 1_000_000_000 / rate_hz)
                .unwrap();
        }
    }

    #[test]
    fn derived_thresholds_follow_the_pot_noise() {
        let robot = armin();
        let config = EstimatorConfig::default();
        let base = config.resolved_residual_threshold_rad(&robot);
        let factor = config.resolved_residual_speed_factor_s(&robot);
        assert_eq!(base.len(), robot.dof());
        for (j, joint) in robot.joints.iter().enumerate() {
            assert!(base[j] > 6.0 * joint.pot.noise_std_rad + 0.5f64.to_radians() - 1e-12);
            assert!(factor[j] >= 0.3 * joint.pot.lag_time_constant_s);
        }
    }

    #[test]
    fn bad_values_are_refused_with_their_key() {
        let robot = armin();
        let period = 1_000_000;
        let cases: Vec<(&str, EstimatorConfig)> = vec![
            (
                "estimator.reference_window_ms",
                EstimatorConfig {
                    reference_window_ms: 5.0,
                    ..Default::default()
                },
            ),
            (
                "estimator.velocity_cutoff_hz",
                EstimatorConfig {
                    velocity_cutoff_hz: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "estimator.velocity_cutoff_hz",
                EstimatorConfig {
                    velocity_cutoff_hz: 900.0,
                    ..Default::default()
                },
            ),
            (
                "estimator.velocity_reset_gap_ms",
                EstimatorConfig {
                    velocity_reset_gap_ms: 1.0,
                    ..Default::default()
                },
            ),
            (
                "estimator.residual_persistence_ms",
                EstimatorConfig {
                    residual_persistence_ms: -1.0,
                    ..Default::default()
                },
            ),
            (
                "estimator.residual_threshold_rad",
                EstimatorConfig {
                    residual_threshold_rad: Some(vec![0.02; 3]),
                    ..Default::default()
                },
            ),
            (
                "estimator.residual_threshold_rad[2]",
                EstimatorConfig {
                    residual_threshold_rad: Some(vec![0.02, 0.02, 5.0, 0.02]),
                    ..Default::default()
                },
            ),
            (
                "estimator.reference_max_pot_spread_rad[0]",
                EstimatorConfig {
                    reference_max_pot_spread_rad: Some(vec![0.0; 4]),
                    ..Default::default()
                },
            ),
        ];
        for (key, config) in cases {
            let err = config.validate(&robot, period).unwrap_err();
            assert_eq!(err.key, key);
        }
    }

    #[test]
    fn unknown_keys_are_refused() {
        assert!(toml::from_str::<EstimatorConfig>("velocity_cutof_hz = 40.0").is_err());
        let c: EstimatorConfig = toml::from_str("velocity_cutoff_hz = 40.0").unwrap();
        assert_eq!(c.velocity_cutoff_hz, 40.0);
        assert_eq!(c.reference_window_ms, 100.0);
    }
}
