//! `[plant]` section of the configuration file: how the simulated plant integrates the arm, and
//! the parameters of its simulated electronics (amplifiers, watchdog, sensor noise, end stops).

use robot_model::{JointKind, JointVector, MAX_JOINTS, Robot};
use serde::Deserialize;

use crate::{InvalidValue, check_joint_list, check_range, check_range_u64};

/// Fraction of a joint's range of motion by which the derived rest posture stays inside it
/// (see [`PlantConfig::initial_posture`]).
const REST_POSTURE_MARGIN: f64 = 0.05;

/// Longest watchdog window allowed: fault catalogue rows 3-5 give 30 ms from a dead supervisor
/// to motor power off; the watchdog trips one cycle after its window, and the supervisor's last
/// edge may lie up to one window before it died, so 25 ms keeps a margin.
const WATCHDOG_MAX_INTERVAL_LIMIT_MS: f64 = 25.0;

/// `[plant]`: settings of the simulated plant (ignored with real hardware).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Integration substeps per control cycle. Default 10 (100 us at 1 kHz): the stiffest terms
    /// (friction near zero speed, end stops) are integrated linearly-implicitly and are stable
    /// at any step; 10 substeps keep the explicit terms (Coriolis, spring) accurate.
    pub substeps: u32,
    /// Joint angles at power-up, degrees (millimetres for a prismatic joint), one per joint.
    /// Absent: derived from the robot file, see [`PlantConfig::initial_posture`] (ARMin III:
    /// about [50.7, 0, 0, 6.2] degrees: the arm relaxed near the bottom of its range, close to
    /// where an unpowered arm with a passive patient comes to rest, so the start is quiet; an
    /// elevated start such as [60, 0, 0, 30] sinks onto the elevation end stop without power).
    pub initial_posture_deg: Option<Vec<f64>>,
    /// Current amplifier bandwidth (first-order), Hz. Default 2000 Hz: a typical current loop
    /// of a 4-Q-DC servo amplifier (Maxon ADS 50/50 class); well above the 1 kHz cycle so that
    /// the current follows its setpoint within a cycle.
    pub amp_bandwidth_hz: f64,
    /// Hardware watchdog: edges closer than this trip it ("pulses too fast"), ms. Default 2 ms:
    /// the supervisor toggles every 5 ms, a faster line means a runaway pulse loop.
    pub watchdog_min_interval_ms: f64,
    /// Hardware watchdog: no edge for longer than this trips it, ms. Default 10 ms: ARMin III's
    /// watchdog wants 100 Hz service pulses (the ARMin III paper (Nef, Guidali, Riener 2009), 2.7), i.e. an edge every 5 ms; 10 ms
    /// tolerates one missed toggle.
    pub watchdog_max_interval_ms: f64,
    /// Consecutive in-window edge intervals, with the relay commanded open, before a tripped
    /// watchdog re-arms. Default 3: a single lucky edge never re-arms it, and a recovering
    /// supervisor can never close the relay by merely resuming its pulses.
    pub watchdog_rearm_edges: u32,
    /// Factor on the robot file's potentiometer noise (`noise_std_rad`). Default 1 (the file's
    /// value); 0 gives noise-free potentiometers for deterministic tests.
    pub pot_noise_scale: f64,
    /// Noise of the amplifiers' current monitors, A (standard deviation). Default 0.005 A: an
    /// assumption (a few ADC codes of a 10 A monitor), small against the supervisor's
    /// current-tracking thresholds.
    pub current_noise_std_a: f64,
    /// Noise of the F/T sensors' force channels, N (standard deviation). Default 0.1 N: an
    /// assumption typical of a small 6-axis strain-gauge sensor.
    pub ft_force_noise_std_n: f64,
    /// Noise of the F/T sensors' torque channels, Nm (standard deviation). Default 0.005 Nm:
    /// an assumption typical of a small 6-axis strain-gauge sensor.
    pub ft_torque_noise_std_nm: f64,
    /// Stiffness of the mechanical end stops, Nm/rad (N/m for a prismatic joint). Default
    /// 10 000 Nm/rad: a motor at its full torque (about 38 Nm on ARMin III) pushes less than
    /// 0.25 degrees into the stop.
    pub end_stop_stiffness: f64,
    /// Damping of the mechanical end stops while in contact, Nm s/rad (N s/m). Default
    /// 250 Nm s/rad: about critical for the stiffness above and ARMin III's heaviest joint
    /// (1.6 kg m^2 with reflected rotor inertia), overdamped for the lighter ones, so that a joint
    /// hitting a stop does not bounce (the stop pushes only, so it never pulls a joint back).
    pub end_stop_damping: f64,
    /// Speed below which Coulomb friction is smoothed (`tanh(w / speed)`), rad/s (m/s).
    /// Default 0.001 rad/s (0.06 deg/s): small enough that an arm whose residual torque is below
    /// the breakaway torque creeps by well under a degree a minute (stiction holds it, as on the
    /// real robot without power), large enough to avoid chatter of the friction direction.
    pub friction_smoothing_speed: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            substeps: 10,
            initial_posture_deg: None,
            amp_bandwidth_hz: 2000.0,
            watchdog_min_interval_ms: 2.0,
            watchdog_max_interval_ms: 10.0,
            watchdog_rearm_edges: 3,
            pot_noise_scale: 1.0,
            current_noise_std_a: 0.005,
            ft_force_noise_std_n: 0.1,
            ft_torque_noise_std_nm: 0.005,
            end_stop_stiffness: 10_000.0,
            end_stop_damping: 250.0,
            friction_smoothing_speed: 0.001,
        }
    }
}

/// Conversion from the configured posture unit (degrees, millimetres) to the joint's SI unit.
fn posture_unit(kind: &JointKind) -> f64 {
    match kind {
        JointKind::Revolute => core::f64::consts::PI / 180.0,
        JointKind::Prismatic => 0.001,
    }
}

impl PlantConfig {
    /// The joint positions at power-up (rad, m), for `robot`'s joints; entries past `dof` are 0.
    ///
    /// Configured values are used where given and finite (the file has been validated); absent,
    /// each joint starts at the position nearest zero that lies at least 5 % of its range of
    /// motion inside the range: a relaxed posture that is never at a limit.
    pub fn initial_posture(&self, robot: &Robot) -> JointVector {
        let mut q = [0.0; MAX_JOINTS];
        for (j, joint) in robot.joints.iter().enumerate().take(MAX_JOINTS) {
            let lim = &joint.limits;
            let span = lim.rom_max - lim.rom_min;
            let lo = lim.rom_min + REST_POSTURE_MARGIN * span;
            let hi = lim.rom_max - REST_POSTURE_MARGIN * span;
            let derived = 0.0f64.max(lo).min(hi);
            let configured = self
                .initial_posture_deg
                .as_ref()
                .and_then(|list| list.get(j))
                .map(|v| v * posture_unit(&joint.kind))
                .filter(|v| v.is_finite());
            q[j] = configured.unwrap_or(derived);
        }
        q
    }

    /// [`Self::watchdog_min_interval_ms`] in ns.
    pub fn watchdog_min_interval_ns(&self) -> u64 {
        ms_to_ns(self.watchdog_min_interval_ms)
    }

    /// [`Self::watchdog_max_interval_ms`] in ns.
    pub fn watchdog_max_interval_ns(&self) -> u64 {
        ms_to_ns(self.watchdog_max_interval_ms)
    }

    /// Checks every value against what is allowed for `robot` at cycle period `period_ns`.
    pub fn validate(&self, robot: &Robot, period_ns: u64) -> Result<(), InvalidValue> {
        check_range_u64("plant.substeps", u64::from(self.substeps), 1, 1000)?;
        if let Some(list) = &self.initial_posture_deg {
            check_joint_list(
                "plant.initial_posture_deg",
                list,
                robot.dof(),
                f64::MIN,
                f64::MAX,
            )?;
            for (j, joint) in robot.joints.iter().enumerate() {
                // The patient is strapped in at power-up: the posture must be one the patient
                // can take, i.e. inside the measured range of motion.
                let unit = posture_unit(&joint.kind);
                check_range(
                    &format!("plant.initial_posture_deg[{j}]"),
                    list[j],
                    joint.limits.rom_min / unit,
                    joint.limits.rom_max / unit,
                )?;
            }
        }
        check_range(
            "plant.amp_bandwidth_hz",
            self.amp_bandwidth_hz,
            10.0,
            100_000.0,
        )?;
        check_range(
            "plant.watchdog_max_interval_ms",
            self.watchdog_max_interval_ms,
            0.1,
            WATCHDOG_MAX_INTERVAL_LIMIT_MS,
        )?;
        check_range(
            "plant.watchdog_min_interval_ms",
            self.watchdog_min_interval_ms,
            0.0,
            self.watchdog_max_interval_ms,
        )?;
        // Edges happen on cycle boundaries: some whole number of periods must fit the window,
        // or no supervisor could ever keep the watchdog happy.
        let period = period_ns.max(1);
        let min_ns = self.watchdog_min_interval_ns();
        let shortest_valid = min_ns.div_ceil(period).max(1) * period;
        if shortest_valid > self.watchdog_max_interval_ns() {
            return Err(InvalidValue::new(
                "plant.watchdog_max_interval_ms",
                self.watchdog_max_interval_ms,
                format!(
                    "at least {} ms: a whole number of cycles ({} ns) at or above watchdog_min_interval_ms",
                    shortest_valid as f64 / 1e6,
                    period
                ),
            ));
        }
        check_range_u64(
            "plant.watchdog_rearm_edges",
            u64::from(self.watchdog_rearm_edges),
            1,
            100,
        )?;
        check_range("plant.pot_noise_scale", self.pot_noise_scale, 0.0, 100.0)?;
        check_range(
            "plant.current_noise_std_a",
            self.current_noise_std_a,
            0.0,
            1.0,
        )?;
        check_range(
            "plant.ft_force_noise_std_n",
            self.ft_force_noise_std_n,
            0.0,
            100.0,
        )?;
        check_range(
            "plant.ft_torque_noise_std_nm",
            self.ft_torque_noise_std_nm,
            0.0,
            10.0,
        )?;
        check_range(
            "plant.end_stop_stiffness",
            self.end_stop_stiffness,
            100.0,
            1.0e7,
        )?;
        check_range("plant.end_stop_damping", self.end_stop_damping, 0.0, 1.0e5)?;
        check_range(
            "plant.friction_smoothing_speed",
            self.friction_smoothing_speed,
            1.0e-6,
            1.0,
        )?;
        Ok(())
    }
}

/// Milliseconds (validated finite, non-negative) to nanoseconds.
fn ms_to_ns(ms: f64) -> u64 {
    if ms.is_finite() && ms > 0.0 {
        (ms * 1.0e6).round() as u64
    } else {
        0
    }
}
