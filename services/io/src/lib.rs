//! The io service's pure core: converts the robot's counts and ADC codes to SI units, and gates
//! the amplifier outputs on the supervisor's status and the command's freshness and validity.
//!
//! io is the last software layer between a command and the motors (layer 1 of the fail-safe layers in ARCHITECTURE.md):
//! whatever arrives, [`IoCore::output`] writes a nonzero current only when the supervisor's
//! fresh status allows motion and the command belongs to this cycle, is finite and within every
//! joint's current limit. Anything else writes zero with the enables off. A command over a limit
//! is rejected as a whole, never clamped: an out-of-range command is a sign of a broken
//! controller, and a clamped one would still move the patient.
//!
//! Holding brakes (`unpowered_hold = "brake"` in the robot file) are spring-applied: engaged
//! unless their release line is energised. io energises a joint's release line exactly in the
//! cycles in which it enables that joint's amplifier (`brake_release == enable & brakes`), and
//! clears it in the same output that disables the amplifier: a brake is released only while
//! its joint is driven, never for a joint io does not power. Real drives often release a
//! little before enabling and engage a little after disabling to hand the load over smoothly;
//! that would mean a released brake on an undriven joint (or a driven joint against its
//! brake), so io does neither.

pub mod cycle;
pub mod hardware;

use exo_config::IoConfig;
use ipc_types::{
    AmpOutputs, Command, Header, HwSensors, MAX_FT_SENSORS, MAX_JOINTS, RawSensors, SafetyStatus,
    io_flag_bits, joint_mask,
};
use robot_model::{Robot, UnpoweredHold};

/// Per-joint conversion factors and limits, taken from the robot file once at start.
#[derive(Debug, Clone)]
struct JointConversion {
    rad_per_count: f64,
    amps_per_code: f64,
    current_limit_a: f64,
}

/// Joints (bit per joint) whose robot file declares a holding brake.
fn brake_mask(robot: &Robot) -> u32 {
    robot
        .joints
        .iter()
        .take(MAX_JOINTS)
        .enumerate()
        .filter(|(_, j)| matches!(j.actuator.unpowered_hold, UnpoweredHold::Brake { .. }))
        .fold(0, |mask, (i, _)| mask | (1 << i))
}

/// The io core: one per io process instance.
#[derive(Debug, Clone)]
pub struct IoCore {
    robot: Robot,
    joints: Vec<JointConversion>,
    dof: usize,
    /// Joints with a holding brake (their release line exists).
    brakes: u32,
    n_ft: usize,
    /// Force (N) and torque (Nm) per gauge count, per F/T sensor: fx fy fz tx ty tz.
    ft_scale: [[f64; 6]; MAX_FT_SENSORS],
    instance: u64,
    status_max_age_ns: u64,
    /// Next `seq` of a published raw sample and of a published amplifier output.
    raw_seq: u64,
    out_seq: u64,
    /// Header of the last hardware sample accepted (None before the first).
    last_hw: Option<Header>,
    /// What `output` did last: reported in the next raw sample.
    pending_flags: u32,
    last_enable: u32,
    last_current: [f64; MAX_JOINTS],
    commands_missed: u64,
    commands_rejected: u64,
    hw_samples_dropped: u64,
}

impl IoCore {
    /// A core for `robot` with the (validated) `config`, cycle period `period_ns`, publishing
    /// with header instance `instance`.
    pub fn new(robot: &Robot, config: &IoConfig, period_ns: u64, instance: u64) -> IoCore {
        let dof = robot.dof().min(MAX_JOINTS);
        let joints = robot
            .joints
            .iter()
            .take(dof)
            .map(|j| JointConversion {
                rad_per_count: j.rad_per_count(),
                amps_per_code: j.current_monitor.amps_per_code,
                current_limit_a: j.actuator.current_limit_a,
            })
            .collect();
        let n_ft = robot.ft_sensors.len().min(MAX_FT_SENSORS);
        let mut ft_scale = [[0.0; 6]; MAX_FT_SENSORS];
        for (scale, sensor) in ft_scale.iter_mut().zip(robot.ft_sensors.iter()) {
            for (axis, s) in scale.iter_mut().enumerate() {
                *s = if axis < 3 {
                    sensor.n_per_count
                } else {
                    sensor.nm_per_count
                };
            }
        }
        IoCore {
            robot: robot.clone(),
            joints,
            dof,
            brakes: brake_mask(robot),
            n_ft,
            ft_scale,
            instance,
            status_max_age_ns: config.status_max_age_cycles.saturating_mul(period_ns),
            raw_seq: 0,
            out_seq: 0,
            last_hw: None,
            pending_flags: 0,
            last_enable: 0,
            last_current: [0.0; MAX_JOINTS],
            commands_missed: 0,
            commands_rejected: 0,
            hw_samples_dropped: 0,
        }
    }

    /// Validate and convert one hardware sample. None (and the sample dropped, counted, flagged
    /// HW_SAMPLE_INVALID in the next raw) if n_joints/n_ft don't match the robot, or its
    /// seq/t_ns does not advance.
    /// Header: own seq, source_seq = hw.header.seq, t_ns = hw.header.t_ns, instance.
    ///
    /// A hardware sample from a new publisher instance (the plant or the hardware backend
    /// restarted) starts a new sequence and is accepted.
    pub fn convert(&mut self, hw: &HwSensors) -> Option<RawSensors> {
        if !self.hw_sample_acceptable(hw) {
            self.hw_samples_dropped += 1;
            self.pending_flags |= io_flag_bits::HW_SAMPLE_INVALID;
            return None;
        }
        if self
            .last_hw
            .is_some_and(|last| last.instance != hw.header.instance)
        {
            self.pending_flags |= io_flag_bits::HW_RESTARTED;
        }
        self.last_hw = Some(hw.header);
        let mut raw = RawSensors::zeroed();
        raw.header = Header {
            seq: self.raw_seq,
            source_seq: hw.header.seq,
            t_ns: hw.header.t_ns,
            instance: self.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.raw_seq += 1;
        raw.n_joints = self.dof as u32;
        raw.n_ft = self.n_ft as u32;
        raw.inputs = hw.inputs;
        raw.amp_fault = hw.amp_fault & joint_mask(self.dof);
        for (j, conv) in self.joints.iter().enumerate() {
            raw.encoder_counts[j] = hw.encoder_counts[j];
            // i64 -> f64 is exact below 2^53 counts, centuries of turning at any speed.
            raw.q_encoder_rel[j] = hw.encoder_counts[j] as f64 * conv.rad_per_count;
            raw.pot_adc[j] = hw.pot_adc[j];
            raw.q_pot[j] = self.robot.joints[j].pot_code_to_position(f64::from(hw.pot_adc[j]));
            raw.current_measured_a[j] = f64::from(hw.current_adc[j]) * conv.amps_per_code;
            raw.current_out_a[j] = self.last_current[j];
        }
        for s in 0..self.n_ft {
            for axis in 0..6 {
                raw.ft[s][axis] = f64::from(hw.ft_counts[s][axis]) * self.ft_scale[s][axis];
            }
        }
        raw.io_flags = self.pending_flags;
        self.pending_flags = 0;
        raw.amp_enabled_out = self.last_enable;
        raw.commands_missed = self.commands_missed;
        raw.commands_rejected = self.commands_rejected;
        Some(raw)
    }

    fn hw_sample_acceptable(&self, hw: &HwSensors) -> bool {
        if hw.n_joints as usize != self.dof || hw.n_ft as usize != self.n_ft {
            return false;
        }
        match self.last_hw {
            Some(last) if last.instance == hw.header.instance => {
                hw.header.seq > last.seq && hw.header.t_ns > last.t_ns
            }
            _ => true,
        }
    }

    /// The amplifier outputs for the cycle whose raw sample had time `cycle_t_ns`: gating per
    /// the brief's cycle step 5.
    ///
    /// A command older than the cycle (or none) is a miss: the command of this cycle did not
    /// arrive. A command from a later cycle, or one that is not finite, has the wrong joint
    /// count or a current over a joint's limit, is rejected. The status must allow motion and
    /// be at most `status_max_age_cycles` older than the cycle. A status newer than the cycle
    /// is fine up to the same distance; one further ahead belongs to another time base (a
    /// restarted plant clock) and would otherwise stay "fresh" for ever. Every failing
    /// condition sets its flag in the next raw sample.
    pub fn output(
        &mut self,
        cycle_t_ns: u64,
        command: Option<&Command>,
        status: Option<&SafetyStatus>,
    ) -> AmpOutputs {
        let mut flags = 0;
        let command_ok = match command {
            None => {
                flags |= io_flag_bits::COMMAND_MISSED;
                false
            }
            Some(c) if c.header.t_ns < cycle_t_ns => {
                flags |= io_flag_bits::COMMAND_MISSED;
                false
            }
            Some(c) => {
                let ok = c.header.t_ns == cycle_t_ns && self.command_valid(c);
                if !ok {
                    flags |= io_flag_bits::COMMAND_REJECTED;
                }
                ok
            }
        };
        if flags & io_flag_bits::COMMAND_MISSED != 0 {
            self.commands_missed += 1;
        }
        if flags & io_flag_bits::COMMAND_REJECTED != 0 {
            self.commands_rejected += 1;
        }
        let status_ok = status.is_some_and(|s| {
            s.allows_motion()
                && s.header.t_ns.saturating_add(self.status_max_age_ns) >= cycle_t_ns
                && s.header.t_ns <= cycle_t_ns.saturating_add(self.status_max_age_ns)
        });
        if !status_ok {
            flags |= io_flag_bits::GATED_BY_STATUS;
        }

        let mut out = AmpOutputs::zeroed();
        out.header = Header {
            seq: self.out_seq,
            source_seq: command.map_or(0, |c| c.header.seq),
            t_ns: cycle_t_ns,
            instance: self.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.out_seq += 1;
        out.n_joints = self.dof as u32;
        if let (true, true, Some(c)) = (command_ok, status_ok, command) {
            out.enable = joint_mask(self.dof);
            out.current_a[..self.dof].copy_from_slice(&c.current_a[..self.dof]);
        }
        // A brake is released only while its joint's amplifier drives it.
        out.brake_release = out.enable & self.brakes;
        self.pending_flags |= flags;
        self.last_enable = out.enable;
        self.last_current = out.current_a;
        out
    }

    /// True if `c` may be written to the amplifiers as it is.
    fn command_valid(&self, c: &Command) -> bool {
        c.n_joints as usize == self.dof
            && self
                .joints
                .iter()
                .zip(c.current_a.iter())
                .all(|(j, i)| i.is_finite() && i.abs() <= j.current_limit_a)
    }

    /// Commands that missed the output deadline (none, or of an earlier cycle) since start.
    pub fn commands_missed(&self) -> u64 {
        self.commands_missed
    }

    /// Commands rejected (later cycle, wrong joint count, not finite, over a limit) since start.
    pub fn commands_rejected(&self) -> u64 {
        self.commands_rejected
    }

    /// Hardware samples dropped by [`Self::convert`] since start.
    pub fn hw_samples_dropped(&self) -> u64 {
        self.hw_samples_dropped
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests;
