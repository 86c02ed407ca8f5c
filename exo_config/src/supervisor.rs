//! `[supervisor]` section of the configuration file: thresholds and time limits of the safety
//! checks (fault catalogue in SAFETY.md; row numbers in brackets below).
//!
//! Counts of cycles are used where the catalogue counts samples ("3 in a row"); everything the
//! catalogue states in milliseconds is configured in milliseconds and converted with the cycle
//! period, so that a different cycle rate keeps the same reaction times.

use robot_model::Robot;
use serde::Deserialize;

use crate::{InvalidValue, check_joint_list, check_range, check_range_u64};

/// `[supervisor]`: settings of the supervisor's checks and state machine.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// A stream (raw, estimate, command) is stale when its newest sample is older than this many
    /// cycles by header time, or no new sample arrived for this many cycles [6, 7, 8].
    /// Default 3: tolerates two late samples in a row, and detection (4 cycles) plus the cycle
    /// in which the relay opens stays inside the 10 ms budget at 1 kHz and at 500 Hz.
    pub max_stale_cycles: u64,
    /// A sample may be this many cycles ahead of the supervisor's time before it counts as
    /// "from the future" [11]. Default 1: in real time the shell may read its clock tick just
    /// before the next cycle's sample is published; anything further ahead is a clock fault.
    pub max_future_cycles: u64,
    /// Consecutive dropped samples (replayed, reordered, time going backwards, from the future)
    /// of one stream that latch a sequence fault [11]. Default 3, as the catalogue states.
    pub max_bad_samples_in_row: u64,
    /// Consecutive cycles in which io reports a missed or rejected command that latch a fault
    /// while enabled [10]. Default 3, as the catalogue states.
    pub deadline_miss_max_consecutive: u64,
    /// Length of the sliding window for the deadline-miss rate, ms [10]. Default 1000 (1 s).
    pub deadline_miss_window_ms: u64,
    /// Fraction of cycles in the window with a missed/rejected command above which the check
    /// fails [10]. Default 0.02 (2 %, the catalogue's value).
    pub deadline_miss_max_fraction: f64,
    /// Per joint: how far beyond the robot file's measured range of motion the potentiometer
    /// may read before the hard range-of-motion check fails [19] (rad, m for prismatic joints).
    /// `None`: the larger gap between the ROM and the mechanical end stop plus five
    /// potentiometer noise deviations, i.e. just beyond the end stop. A joint under gravity
    /// rests on its end stop whenever power is off (ARMin III's elevation axis sinks onto it
    /// with a patient's arm in the robot), and that must never look like a fault; a reading
    /// beyond the stop means a broken stop or a bad potentiometer. Patient-specific hard limits
    /// inside the ROM are a separate, narrower check.
    pub hard_limit_margin: Option<Vec<f64>>,
    /// How far beyond the patient's soft range of motion (the controller's `soft_rom_*` keys,
    /// derived by the same function the controller uses) a joint may be, by potentiometer or
    /// by encoder, before the supervisor's own patient range check fails [19], degrees (mm
    /// for a prismatic joint). Category 0 (`patient_range`) with the relay closed; with it
    /// open an enable is refused. Default 5 deg: above what normal therapy shows beyond the
    /// soft range (a patient pushing 10 Nm into the 300 Nm/rad virtual wall gets 1.9 deg past
    /// it; references are clamped to the range and the PD is critically damped), and above
    /// the derived soft range's own margin to the end stops (0.05 rad = 2.9 deg) plus stop
    /// penetration and potentiometer noise (about 1 deg), so that an arm resting on an end
    /// stop with the default range still lets the robot enable. A narrower patient range
    /// makes it the check that catches a controller driving the arm out of it.
    pub patient_rom_margin_deg: f64,
    /// Patient speed limit as a multiple of each joint's therapy speed (robot file), judged
    /// on the encoder speed confirmed by the potentiometer like the robot's overspeed limits
    /// [18]: category 0 (`therapy_overspeed`) after `overspeed_cycles` samples with the relay
    /// closed; with it open an enable is refused. Default 2.0: the controller's trajectories
    /// peak at the therapy speed at most (automatic durations at half of it), yielding to a
    /// push at the hard collision limit moves a joint at 1.25 x its therapy speed, and
    /// transparent mode has no speed limit in the controller (the patient moves the arm
    /// against 0.3 Nm s/rad of damping): a 2 Nm push swings ARMin III's elbow at 1.5 x its
    /// therapy speed (130-140 deg/s). 2.0 keeps a third above that; it is the tighter limit
    /// wherever the therapy speed is below half the robot's top speed (elevation: 142 against
    /// 185 deg/s; plane of elevation: 120 against 187 deg/s), elsewhere the robot's own limits
    /// bind first.
    pub therapy_speed_factor: f64,
    /// Width of the band at each supply rail of a potentiometer ADC, as a fraction of the ADC's
    /// full scale, in which a reading means an open or shorted potentiometer [15]. Default
    /// 0.005 (0.5 %): a broken wire or short drives the input to within a few codes of a rail,
    /// while the codes at the mechanical end stops must lie clear of the band (checked).
    pub pot_rail_margin: f64,
    /// Hard overspeed limit as a multiple of the joint's speed from the robot file [18]: the
    /// larger of its measured maximum speed and its required therapy speed, so that a patient
    /// moving at therapy speed never trips it. Default 1.2 (the catalogue's "1.2 x limit").
    pub overspeed_factor: f64,
    /// Consecutive samples over the overspeed limit (encoder speed, confirmed by the
    /// potentiometer moving the same way) before the fault latches [18]. Default 2: one sample
    /// is not trusted on its own; 2 cycles plus the reaction cycle stay inside 5 ms at 1 kHz.
    pub overspeed_cycles: u64,
    /// An encoder step between two samples is a jump when it exceeds this multiple of the
    /// distance the joint could cover at its robot-file speed in the time between the samples
    /// (plus 2 counts of quantisation) [13]. Default 2.0: twice the fastest real motion.
    pub encoder_jump_speed_factor: f64,
    /// Per joint: residual |encoder (own coarse reference) - potentiometer| allowed at rest
    /// [14] (rad, m for prismatic). `None`: the larger of 10 potentiometer noise deviations and
    /// 3 % of the stop-to-stop range (a coarse check; the estimator's verdict is the fine one).
    pub enc_pot_tolerance: Option<Vec<f64>>,
    /// Multiplier of the speed-dependent allowance for the potentiometer's lag, which is added
    /// to the tolerance [14]. The allowance is the bound on the lag error of a first-order lag
    /// with the robot file's time constant; default 1.5 covers a lag constant that is off by
    /// half.
    pub enc_pot_lag_factor: f64,
    /// The encoder/pot residual must exceed its limit for this long before the fault latches
    /// [14]. Default 10 ms (the catalogue's value; budget 20 ms).
    pub enc_pot_persist_ms: u64,
    /// Raw samples averaged for the supervisor's own coarse encoder reference after the raw
    /// stream starts or restarts [14]. Default 20 (20 ms at 1 kHz): averages potentiometer noise
    /// down by a factor of 4.5.
    pub reference_samples: u64,
    /// Window for the supervisor's smoothed encoder speed (stop detection) and for the
    /// potentiometer's confirmation of an overspeed, ms. Default 10: long enough that encoder
    /// quantisation (one count per cycle is 0.06 rad/s on ARMin III) shrinks tenfold, short
    /// enough to follow a category 1 stop.
    pub speed_window_ms: u64,
    /// Measured |current| above this multiple of the joint's current limit is an overcurrent
    /// [21]. Default 1.2: the amplifiers limit the current themselves, so a reading 20 % above
    /// the limit means an amplifier that no longer does.
    pub overcurrent_factor: f64,
    /// How long the overcurrent must last before the fault latches, ms [21]. Default 5.
    pub overcurrent_ms: u64,
    /// Measured |current| above this fraction of the joint's current limit while io's enable
    /// line for the joint is off is "current while disabled" [21]. Default 0.05 (0.5 A on a
    /// 10 A axis): well above monitor noise, far below any current that moves the arm.
    pub current_while_disabled_fraction: f64,
    /// How long current while disabled must last before the fault latches, ms [21]. Default 10:
    /// the current of the last enabled cycle has decayed long before.
    pub current_while_disabled_ms: u64,
    /// |measured - commanded| current above this fraction of the joint's current limit, while
    /// the amplifier is enabled and powered, is "current not tracking" [21]. Default 0.3.
    pub tracking_error_fraction: f64,
    /// How long the tracking error must last before the fault latches, ms [21]. Default 10.
    pub tracking_error_ms: u64,
    /// Relay feedback disagreeing with the relay command for longer than this is a welded
    /// relay (command open, contacts closed) or a relay that does not close [23], ms. Default
    /// 20: a power relay operates within 5-15 ms; budget 50 ms.
    pub relay_feedback_ms: u64,
    /// A category 1 stop is complete when every joint's smoothed encoder speed is below this,
    /// rad/s (m/s for prismatic joints) [2]. Default 0.05 (about 3 deg/s).
    pub stop_speed: f64,
    /// After this long in a category 1 stop, the speed must be falling [2], ms. Default 50, as
    /// the catalogue states.
    pub stop_check_ms: u64,
    /// "Falling" means every joint is slower than this fraction of its peak speed since the stop
    /// began (or below `stop_speed`) [2]: the peak, so that a joint still accelerating for a few
    /// milliseconds after the stop is commanded is not a stop that fails. Default 0.9.
    pub stop_falling_ratio: f64,
    /// Longest controlled stop, ms: after it the posture is held (or lowered) whatever the
    /// speed, and the standstill monitor judges it [2]. Default 150, within the 200 ms budget
    /// to standstill.
    pub max_stop_ms: u64,
    /// Standstill monitoring of a held posture (state Holding, stop category 2) [2]: a joint
    /// further than this from where the stop brought it to rest is a fault
    /// (`standstill_lost`), rad (m). Default 0.035 (2 deg): a position-controlled hold of
    /// ARMin III settles within a few tenths of a degree, a relaxed patient's arm does not push
    /// it further, and 2 deg is the most a paused arm may move.
    pub standstill_max_drift_rad: f64,
    /// A held joint faster than this (smoothed encoder speed) is a fault (`standstill_lost`),
    /// rad/s (m/s) [2]. Default 0.2 (about 11 deg/s): four times the stop speed, so the end of
    /// the deceleration and sensor noise never trip it, while an arm that starts to fall trips
    /// it within tens of milliseconds.
    pub standstill_max_speed: f64,
    /// Longest hold, s: after it the status raises `alarm_bits::HOLD_TIMEOUT` and the arm
    /// stays held under standstill monitoring (a therapist who walked away); nothing moves it
    /// without the dead-man [2]. Default 120.
    pub max_hold_s: f64,
    /// Power returns only to an arm at rest: reset and enable are refused (`joint_moving`)
    /// while any joint's smoothed encoder speed (the supervisor's own, not the estimator's) is
    /// above this, rad/s (m/s for prismatic joints). Default 0.035 (2 deg/s): five encoder
    /// counts of ARMin III within the 10 ms speed window (one count, 0.004 deg, is 0.4 deg/s
    /// there), so quantisation never refuses a still arm, while an arm sinking or falling after a power loss (tens of deg/s)
    /// or one moved by hand is. At most `standstill_max_speed`.
    pub rest_speed: f64,
    /// ... and until every joint has been below `rest_speed` for this long, ms. Default 500:
    /// an arm that fell onto its end stop rebounds and may pass through zero speed for a
    /// moment; half a second below the rest speed is an arm that has settled, and no wait an
    /// operator notices.
    pub settle_ms: u64,
    /// Longest lowering to the rest posture, s: not there (within the robot file's
    /// rest tolerance, at rest) by then is a fault (`lowering_failed`, category 0) [2]. Default
    /// 30: lowering ARMin III through its whole range at the controller's speeds takes under
    /// 10 s.
    pub max_lowering_s: f64,
    /// The compliant hold of a category 1 fault stop: a joint further than this from where the
    /// stop brought it to rest is a lost hold (`fault_hold_lost`, category 0), deg. Default 10:
    /// the compliant hold yields to a spasm by design (a few degrees), and the patient's range
    /// margin is of that order; further is an arm the reduced stiffness no longer carries.
    pub fault_hold_max_drift_deg: f64,
    /// The compliant hold of a category 1 fault stop lasts at least this long before the
    /// lowering may begin (and then only with the dead-man held), ms. Default 1000: a spasm
    /// or a push that caused the stop has a second to subside before the arm is moved, and the
    /// therapist sees the stop before the arm moves.
    pub fault_hold_min_ms: u64,
    /// Attribution of an over-force or a collision to the patient (category 1): a joint whose
    /// external torque is significant counts as "nearly still" below this smoothed speed,
    /// rad/s (m/s). Default 0.05 (the stop speed, about 3 deg/s): below it the robot is not
    /// driving the joint anywhere.
    pub attribution_still_speed: f64,
    /// Cycles between edges of the watchdog pulse line. `None`: 5 ms worth of cycles (a 100 Hz
    /// square wave, ARMin III's 100 Hz service pulses, Nef, Guidali, Riener 2009, section 2.7), in the middle of
    /// the hardware watchdog's window of 2..10 ms between edges. The resulting interval must be
    /// within 3..8 ms, keeping a margin for scheduling jitter on both sides of the window.
    pub watchdog_toggle_cycles: Option<u64>,
    /// A joint's encoder is stuck when its count stopped changing while the joint was moving
    /// (smoothed encoder speed above `stop_speed`), has not changed for at least this long, and
    /// its potentiometer moved on beyond noise and lag (`encoder_stuck_pot_sigmas`) [16], ms.
    /// (At rest a still count is normal; a potentiometer moving then is caught by the
    /// encoder/pot check. A count that stopped while moving is judged for 10 x this time.)
    /// Default 10: a joint that really moves changes its count many times within 10 ms (one
    /// count is 0.004 deg on ARMin III: at 0.4 deg/s it still changes every 10 ms), and
    /// together with the potentiometer's motion this detects a stuck encoder within about
    /// 30 ms at 30 deg/s (budget 60 ms).
    pub encoder_stuck_ms: u64,
    /// How far the potentiometer must have moved while the encoder count stood still, in
    /// noise deviations of the difference of two 4-sample potentiometer means (plus two ADC
    /// codes and the pot's lag at the moment the count stopped) [16]. Default 6: noise alone
    /// reaches it with probability 2e-9 per sample, and the condition must also hold for
    /// `sensor_stuck_persist_ms`.
    pub encoder_stuck_pot_sigmas: f64,
    /// How long a stuck-sensor condition must hold before the fault latches [16], ms.
    /// Default 3: consecutive noise excursions are independent, so three in a row never come
    /// from noise; it adds 3 ms to the 60 ms budget.
    pub sensor_stuck_persist_ms: u64,
    /// An F/T sensor is stuck when all six channels repeat the previous sample exactly for this
    /// long [16], ms; 0 turns the check off (only for a sensor that shows no noise at rest).
    /// Default 20: a healthy strain-gauge sensor shows several counts of noise per channel (the
    /// simulated one 10 counts), so six channels repeating for 20 samples in a row never
    /// happens; a frozen one repeats from the first sample (budget 60 ms).
    pub ft_stuck_ms: u64,
    /// Hard limit on the force magnitude |F| at any cuff, N [17]: category 0. Default 150 N,
    /// the quasi-static limit of ISO/TS 15066's body model for the upper arm (150 N; lower arm
    /// 160 N), below half the cuff sensors' measuring range (300 N), so the reading is never
    /// saturated when it trips.
    pub ft_hard_force_n: f64,
    /// Hard limit on the torque magnitude |M| at any cuff, Nm [17]: category 0. Default 14 Nm:
    /// a twist of the humerus cuff (internal/external rotation, which reaches the cuff as a
    /// pure moment) well above a patient's 10 Nm therapy effort, just below the sensors' 15 Nm
    /// measuring range so that the reading is not saturated when it trips.
    pub ft_hard_torque_nm: f64,
    /// Soft limit on |F| at any cuff, N [17]: the supervisor raises `alarm_bits::SOFT_LIMIT`
    /// and the controller yields (follows the force, see the controller). Default 30 N: about
    /// the 3 kg a therapist's hand applies when guiding an arm; a patient moving freely in
    /// transparent mode with a few Nm (10-20 N at ARMin III's cuffs, levers 12-17 cm) stays
    /// below it, a harder push (5 Nm at the elbow is 33 N) makes the robot give way instead of
    /// pushing back. One fifth of the hard limit: yielding comes long before a stop.
    pub ft_soft_force_n: f64,
    /// Soft limit on |M| at any cuff, Nm [17] (as `ft_soft_force_n`). Default 4 Nm: the
    /// internal/external rotation reaches the humerus cuff as a pure moment; a few Nm of
    /// patient effort stay below it (as 30 N at a 13 cm lever).
    pub ft_soft_torque_nm: f64,
    /// Consecutive samples over a hard F/T limit before the fault latches [17]. Default 2:
    /// one sample is not trusted on its own; 2 cycles plus the reaction stay inside 10 ms.
    pub over_force_cycles: u64,
    /// Soft overspeed limit as a multiple of the joint's speed from the robot file (the larger
    /// of its maximum speed and its therapy speed), confirmed by the potentiometer like the
    /// hard limit [18]: a category 1 stop, then the fault `overspeed` latches. Default 1.05:
    /// the robot never moves faster than its own measured top speed in therapy, and 5 % is
    /// more than two encoder counts per cycle at that speed on every ARMin III axis (at most
    /// 2.2 % per count), so quantisation of a joint at its top speed never trips it. Must be
    /// below `overspeed_factor`.
    pub soft_overspeed_factor: f64,
    /// Time constant of the momentum observer that estimates the external joint torque from
    /// the motor currents and the robot-plus-patient model [28], ms. Default 5: a step of
    /// 1.5 x the hard collision limit is detected in about 12 ms (budget 20 ms); the
    /// observer's noise from encoder quantisation is ~2 Nm on ARMin III's heaviest axis.
    pub collision_observer_ms: f64,
    /// Soft limit on the estimated external torque per joint, Nm [28]: `SOFT_LIMIT` alarm, the
    /// controller yields; judged on the estimate low-passed over `collision_soft_filter_ms`.
    /// `None`: 0.4 x the joint's maximum torque plus its static friction (the model cannot know
    /// stiction, so the estimate is uncertain by that much). ARMin III: 16.1, 14.3, 24.9,
    /// 14.0 Nm: a patient's 10 Nm therapy effort (the impedance design value) plus the
    /// filtered estimate's noise (about 1.5 Nm) and friction error stays below it.
    pub collision_soft_nm: Option<Vec<f64>>,
    /// Hard limit on the estimated external torque per joint, Nm [28]: category 0
    /// (`collision`). `None`: 0.5 x the joint's maximum torque plus its static friction
    /// (ARMin III: 19.8, 17.6, 29.7, 17.2 Nm): above a patient's 10 Nm effort plus the
    /// unfiltered estimate's noise (about 3 Nm) and friction error, and below what the F/T
    /// hard limit sees at the cuffs (150 N is 22-25 Nm on ARMin III's elbow and elevation), so
    /// that a collision not seen by a cuff sensor is caught as well. Must be above the soft
    /// limit.
    pub collision_hard_nm: Option<Vec<f64>>,
    /// Time constant of the low-pass on the external torque estimate for the soft limit, ms
    /// [28]. Default 10: halves the estimate's noise, and a push of 1.5 x the soft limit still
    /// makes the controller yield within 20 ms; the hard limit judges the unfiltered estimate.
    pub collision_soft_filter_ms: f64,
    /// Consecutive samples over the hard collision limit before the fault latches [28].
    /// Default 2.
    pub collision_cycles: u64,
    /// The residual of a joint closer than this to one of its mechanical end stops is not
    /// judged [28], rad (m): the stop's reaction is an external torque the model cannot know
    /// (the unpowered arm rests on the elevation stop). Default 0.02 rad (1.1 deg): the stop's
    /// compliance plus the supervisor's coarse position error; the soft range of motion keeps
    /// controlled motion 0.05 rad away from the stops.
    pub collision_stop_margin_rad: f64,
    /// A soft limit (F/T or collision) is released once every measure is below this fraction
    /// of its soft limit for `soft_limit_hold_ms` [17, 28]. Default 0.7 (hysteresis).
    pub soft_limit_release_fraction: f64,
    /// Shortest time the `SOFT_LIMIT` alarm stays set after the measures fell below the
    /// release level, ms [17, 28]. Default 200: the controller yields for at least that long,
    /// so that it does not chatter between yielding and holding.
    pub soft_limit_hold_ms: u64,
    /// Recording policy [24]: with `true`, an enable request is refused
    /// (`recorder_not_ready`) while the recorder is missing, not fresh, not recording or
    /// reports a write error. Default `false` for development; the alarm
    /// `alarm_bits::RECORDER` is shown either way, and an enabled robot is never stopped for
    /// the recorder (row 24: no stop).
    pub require_recorder: bool,
    /// The recorder is fresh while the newest cycle time it has written (its status header's
    /// `t_ns`) lags the supervisor's time by at most this much [24], ms. Default 1000 (the
    /// catalogue's 1 s budget; the recorder reports every 100 ms).
    pub recorder_max_lag_ms: u64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            max_stale_cycles: 3,
            max_future_cycles: 1,
            max_bad_samples_in_row: 3,
            deadline_miss_max_consecutive: 3,
            deadline_miss_window_ms: 1000,
            deadline_miss_max_fraction: 0.02,
            hard_limit_margin: None,
            patient_rom_margin_deg: 5.0,
            therapy_speed_factor: 2.0,
            pot_rail_margin: 0.005,
            overspeed_factor: 1.2,
            overspeed_cycles: 2,
            encoder_jump_speed_factor: 2.0,
            enc_pot_tolerance: None,
            enc_pot_lag_factor: 1.5,
            enc_pot_persist_ms: 10,
            reference_samples: 20,
            speed_window_ms: 10,
            overcurrent_factor: 1.2,
            overcurrent_ms: 5,
            current_while_disabled_fraction: 0.05,
            current_while_disabled_ms: 10,
            tracking_error_fraction: 0.3,
            tracking_error_ms: 10,
            relay_feedback_ms: 20,
            stop_speed: 0.05,
            stop_check_ms: 50,
            stop_falling_ratio: 0.9,
            max_stop_ms: 150,
            standstill_max_drift_rad: 0.035,
            standstill_max_speed: 0.2,
            max_hold_s: 120.0,
            rest_speed: 0.035,
            settle_ms: 500,
            max_lowering_s: 30.0,
            fault_hold_max_drift_deg: 10.0,
            fault_hold_min_ms: 1000,
            attribution_still_speed: 0.05,
            watchdog_toggle_cycles: None,
            encoder_stuck_ms: 10,
            encoder_stuck_pot_sigmas: 6.0,
            sensor_stuck_persist_ms: 3,
            ft_stuck_ms: 20,
            ft_hard_force_n: 150.0,
            ft_hard_torque_nm: 14.0,
            ft_soft_force_n: 30.0,
            ft_soft_torque_nm: 4.0,
            over_force_cycles: 2,
            soft_overspeed_factor: 1.05,
            collision_observer_ms: 5.0,
            collision_soft_nm: None,
            collision_hard_nm: None,
            collision_soft_filter_ms: 10.0,
            collision_cycles: 2,
            collision_stop_margin_rad: 0.02,
            soft_limit_release_fraction: 0.7,
            soft_limit_hold_ms: 200,
            require_recorder: false,
            recorder_max_lag_ms: 1000,
        }
    }
}

/// Largest speed window, in cycles (the supervisor keeps a fixed ring of this many samples).
pub const MAX_SPEED_WINDOW_CYCLES: u64 = 127;

/// Shortest and longest interval between watchdog edges the configuration may produce, ns.
pub const WATCHDOG_EDGE_MIN_NS: u64 = 3_000_000;
/// See [`WATCHDOG_EDGE_MIN_NS`].
pub const WATCHDOG_EDGE_MAX_NS: u64 = 8_000_000;

impl SupervisorConfig {
    /// Checks every value against what is allowed for `robot` at cycle period `period_ns`.
    pub fn validate(&self, robot: &Robot, period_ns: u64) -> Result<(), InvalidValue> {
        let n = robot.dof();
        check_range_u64("supervisor.max_stale_cycles", self.max_stale_cycles, 1, 10)?;
        check_range_u64("supervisor.max_future_cycles", self.max_future_cycles, 0, 3)?;
        check_range_u64(
            "supervisor.max_bad_samples_in_row",
            self.max_bad_samples_in_row,
            1,
            3,
        )?;
        check_range_u64(
            "supervisor.deadline_miss_max_consecutive",
            self.deadline_miss_max_consecutive,
            1,
            10,
        )?;
        check_range_u64(
            "supervisor.deadline_miss_window_ms",
            self.deadline_miss_window_ms,
            100,
            10_000,
        )?;
        check_range(
            "supervisor.deadline_miss_max_fraction",
            self.deadline_miss_max_fraction,
            0.0,
            0.2,
        )?;
        if let Some(m) = &self.hard_limit_margin {
            check_joint_list("supervisor.hard_limit_margin", m, n, 0.0, 0.5)?;
        }
        check_range(
            "supervisor.patient_rom_margin_deg",
            self.patient_rom_margin_deg,
            0.5,
            30.0,
        )?;
        check_range(
            "supervisor.therapy_speed_factor",
            self.therapy_speed_factor,
            1.1,
            4.0,
        )?;
        check_range("supervisor.pot_rail_margin", self.pot_rail_margin, 0.0, 0.1)?;
        for (j, joint) in robot.joints.iter().enumerate() {
            let max = f64::from(joint.pot.adc_max_code);
            let band = self.pot_rail_margin * max;
            for q in [joint.limits.stop_min, joint.limits.stop_max] {
                let code = joint.position_to_pot_code(q);
                if !(code > band && code < max - band) {
                    return Err(InvalidValue::new(
                        "supervisor.pot_rail_margin",
                        self.pot_rail_margin,
                        format!(
                            "a fraction of full scale small enough that joint {j} ({}) at its end \
                             stop {q} (ADC code {code:.0}) reads clear of the rail band",
                            joint.name
                        ),
                    ));
                }
            }
        }
        check_range(
            "supervisor.overspeed_factor",
            self.overspeed_factor,
            1.0,
            2.0,
        )?;
        check_range_u64("supervisor.overspeed_cycles", self.overspeed_cycles, 1, 5)?;
        check_range(
            "supervisor.encoder_jump_speed_factor",
            self.encoder_jump_speed_factor,
            1.0,
            10.0,
        )?;
        if let Some(t) = &self.enc_pot_tolerance {
            check_joint_list("supervisor.enc_pot_tolerance", t, n, 1e-4, 1.0)?;
        }
        check_range(
            "supervisor.enc_pot_lag_factor",
            self.enc_pot_lag_factor,
            1.0,
            5.0,
        )?;
        check_range_u64(
            "supervisor.enc_pot_persist_ms",
            self.enc_pot_persist_ms,
            1,
            15,
        )?;
        check_range_u64(
            "supervisor.reference_samples",
            self.reference_samples,
            1,
            1000,
        )?;
        let window = self.speed_window_cycles(period_ns);
        if !(2..=MAX_SPEED_WINDOW_CYCLES).contains(&window) {
            return Err(InvalidValue::new(
                "supervisor.speed_window_ms",
                self.speed_window_ms,
                format!("a duration of 2 to {MAX_SPEED_WINDOW_CYCLES} cycles of {period_ns} ns"),
            ));
        }
        check_range(
            "supervisor.overcurrent_factor",
            self.overcurrent_factor,
            1.0,
            3.0,
        )?;
        check_range_u64("supervisor.overcurrent_ms", self.overcurrent_ms, 1, 15)?;
        check_range(
            "supervisor.current_while_disabled_fraction",
            self.current_while_disabled_fraction,
            0.01,
            0.5,
        )?;
        check_range_u64(
            "supervisor.current_while_disabled_ms",
            self.current_while_disabled_ms,
            1,
            15,
        )?;
        check_range(
            "supervisor.tracking_error_fraction",
            self.tracking_error_fraction,
            0.05,
            1.0,
        )?;
        check_range_u64(
            "supervisor.tracking_error_ms",
            self.tracking_error_ms,
            1,
            15,
        )?;
        check_range_u64(
            "supervisor.relay_feedback_ms",
            self.relay_feedback_ms,
            1,
            40,
        )?;
        check_range("supervisor.stop_speed", self.stop_speed, 0.001, 1.0)?;
        check_range_u64("supervisor.stop_check_ms", self.stop_check_ms, 10, 100)?;
        check_range(
            "supervisor.stop_falling_ratio",
            self.stop_falling_ratio,
            0.1,
            1.0,
        )?;
        check_range_u64("supervisor.max_stop_ms", self.max_stop_ms, 20, 190)?;
        if self.max_stop_ms < self.stop_check_ms {
            return Err(InvalidValue::new(
                "supervisor.max_stop_ms",
                self.max_stop_ms,
                format!("at least supervisor.stop_check_ms ({})", self.stop_check_ms),
            ));
        }
        check_range(
            "supervisor.standstill_max_drift_rad",
            self.standstill_max_drift_rad,
            0.005,
            0.1,
        )?;
        check_range(
            "supervisor.standstill_max_speed",
            self.standstill_max_speed,
            self.stop_speed,
            1.0,
        )?;
        check_range("supervisor.max_hold_s", self.max_hold_s, 1.0, 3600.0)?;
        check_range(
            "supervisor.rest_speed",
            self.rest_speed,
            0.001,
            self.standstill_max_speed,
        )?;
        check_range_u64("supervisor.settle_ms", self.settle_ms, 50, 5000)?;
        check_range("supervisor.max_lowering_s", self.max_lowering_s, 1.0, 120.0)?;
        check_range(
            "supervisor.fault_hold_max_drift_deg",
            self.fault_hold_max_drift_deg,
            1.0,
            20.0,
        )?;
        check_range_u64(
            "supervisor.fault_hold_min_ms",
            self.fault_hold_min_ms,
            100,
            10_000,
        )?;
        check_range(
            "supervisor.attribution_still_speed",
            self.attribution_still_speed,
            0.001,
            0.5,
        )?;
        let toggle = self.watchdog_toggle_cycles(period_ns);
        let edge_ns = toggle.saturating_mul(period_ns);
        if !(WATCHDOG_EDGE_MIN_NS..=WATCHDOG_EDGE_MAX_NS).contains(&edge_ns) || toggle == 0 {
            return Err(InvalidValue::new(
                "supervisor.watchdog_toggle_cycles",
                toggle,
                format!(
                    "a whole number of cycles of {period_ns} ns giving {} to {} ms between \
                     watchdog edges",
                    WATCHDOG_EDGE_MIN_NS / 1_000_000,
                    WATCHDOG_EDGE_MAX_NS / 1_000_000
                ),
            ));
        }
        check_range_u64("supervisor.encoder_stuck_ms", self.encoder_stuck_ms, 2, 40)?;
        check_range(
            "supervisor.encoder_stuck_pot_sigmas",
            self.encoder_stuck_pot_sigmas,
            3.0,
            50.0,
        )?;
        check_range_u64(
            "supervisor.sensor_stuck_persist_ms",
            self.sensor_stuck_persist_ms,
            0,
            15,
        )?;
        check_range_u64("supervisor.ft_stuck_ms", self.ft_stuck_ms, 0, 50)?;
        if self.ft_stuck_ms != 0 && self.ft_stuck_ms.saturating_mul(1_000_000) < 3 * period_ns {
            return Err(InvalidValue::new(
                "supervisor.ft_stuck_ms",
                self.ft_stuck_ms,
                format!("0 (off) or at least 3 cycles of {period_ns} ns"),
            ));
        }
        let max_force = robot
            .ft_sensors
            .iter()
            .map(|s| s.max_force_n)
            .fold(f64::INFINITY, f64::min);
        let max_torque = robot
            .ft_sensors
            .iter()
            .map(|s| s.max_torque_nm)
            .fold(f64::INFINITY, f64::min);
        // A hard limit must be reachable: below the smallest measuring range (a saturated
        // sensor reads its range, never more).
        check_range(
            "supervisor.ft_hard_force_n",
            self.ft_hard_force_n,
            1.0,
            max_force.min(1e4),
        )?;
        check_range(
            "supervisor.ft_hard_torque_nm",
            self.ft_hard_torque_nm,
            0.1,
            max_torque.min(1e3),
        )?;
        check_range(
            "supervisor.ft_soft_force_n",
            self.ft_soft_force_n,
            1.0,
            self.ft_hard_force_n,
        )?;
        check_range(
            "supervisor.ft_soft_torque_nm",
            self.ft_soft_torque_nm,
            0.1,
            self.ft_hard_torque_nm,
        )?;
        check_range_u64("supervisor.over_force_cycles", self.over_force_cycles, 1, 5)?;
        check_range(
            "supervisor.soft_overspeed_factor",
            self.soft_overspeed_factor,
            0.5,
            self.overspeed_factor,
        )?;
        // The discrete observer is stable for a time constant of at least one cycle.
        check_range(
            "supervisor.collision_observer_ms",
            self.collision_observer_ms,
            (period_ns as f64 * 1e-6).max(1.0),
            15.0,
        )?;
        let soft = self.collision_soft_nm(robot);
        let hard = self.collision_hard_nm(robot);
        if let Some(v) = &self.collision_soft_nm {
            check_joint_list("supervisor.collision_soft_nm", v, n, 0.1, 1e4)?;
        }
        if let Some(v) = &self.collision_hard_nm {
            check_joint_list("supervisor.collision_hard_nm", v, n, 0.1, 1e4)?;
        }
        for j in 0..n {
            // partial_cmp: a NaN limit is refused as well.
            if soft[j].partial_cmp(&hard[j]) != Some(std::cmp::Ordering::Less) {
                let key = if self.collision_hard_nm.is_some() {
                    format!("supervisor.collision_hard_nm[{j}]")
                } else {
                    format!("supervisor.collision_soft_nm[{j}]")
                };
                return Err(InvalidValue::new(
                    key,
                    (soft[j], hard[j]),
                    format!("a soft collision limit of joint {j} below its hard limit"),
                ));
            }
        }
        check_range(
            "supervisor.collision_soft_filter_ms",
            self.collision_soft_filter_ms,
            0.0,
            20.0,
        )?;
        check_range_u64("supervisor.collision_cycles", self.collision_cycles, 1, 5)?;
        check_range(
            "supervisor.collision_stop_margin_rad",
            self.collision_stop_margin_rad,
            0.0,
            0.2,
        )?;
        check_range(
            "supervisor.soft_limit_release_fraction",
            self.soft_limit_release_fraction,
            0.1,
            1.0,
        )?;
        check_range_u64(
            "supervisor.soft_limit_hold_ms",
            self.soft_limit_hold_ms,
            0,
            5000,
        )?;
        check_range_u64(
            "supervisor.recorder_max_lag_ms",
            self.recorder_max_lag_ms,
            100,
            60_000,
        )?;
        Ok(())
    }

    /// The soft collision limit per joint ([`Self::collision_soft_nm`] resolved), Nm.
    pub fn collision_soft_nm(&self, robot: &Robot) -> Vec<f64> {
        collision_limit(&self.collision_soft_nm, robot, 0.4)
    }

    /// The hard collision limit per joint ([`Self::collision_hard_nm`] resolved), Nm.
    pub fn collision_hard_nm(&self, robot: &Robot) -> Vec<f64> {
        collision_limit(&self.collision_hard_nm, robot, 0.5)
    }

    /// The hard range-of-motion margin per joint ([`Self::hard_limit_margin`] resolved).
    pub fn hard_limit_margin(&self, robot: &Robot) -> Vec<f64> {
        match &self.hard_limit_margin {
            Some(m) => m.clone(),
            None => robot
                .joints
                .iter()
                .map(|j| {
                    let gap = (j.limits.rom_min - j.limits.stop_min)
                        .max(j.limits.stop_max - j.limits.rom_max)
                        .max(0.0);
                    gap + 5.0 * j.pot.noise_std_rad
                })
                .collect(),
        }
    }

    /// The patient range margin per joint in the joint's unit (rad, m for prismatic joints):
    /// [`Self::patient_rom_margin_deg`] converted.
    pub fn patient_rom_margin(&self, robot: &Robot) -> Vec<f64> {
        robot
            .joints
            .iter()
            .map(|j| match j.kind {
                robot_model::JointKind::Revolute => self.patient_rom_margin_deg.to_radians(),
                robot_model::JointKind::Prismatic => self.patient_rom_margin_deg * 1e-3,
            })
            .collect()
    }

    /// The coarse encoder/pot tolerance per joint ([`Self::enc_pot_tolerance`] resolved).
    pub fn enc_pot_tolerance(&self, robot: &Robot) -> Vec<f64> {
        match &self.enc_pot_tolerance {
            Some(t) => t.clone(),
            None => robot
                .joints
                .iter()
                .map(|j| {
                    (10.0 * j.pot.noise_std_rad).max(0.03 * (j.limits.stop_max - j.limits.stop_min))
                })
                .collect(),
        }
    }

    /// Cycles between watchdog edges ([`Self::watchdog_toggle_cycles`] resolved).
    pub fn watchdog_toggle_cycles(&self, period_ns: u64) -> u64 {
        match self.watchdog_toggle_cycles {
            Some(c) => c,
            None => ms_to_cycles_rounded(5, period_ns).max(1),
        }
    }

    /// The speed window in cycles.
    pub fn speed_window_cycles(&self, period_ns: u64) -> u64 {
        ms_to_cycles_rounded(self.speed_window_ms, period_ns)
    }
}

/// A collision limit per joint: the configured list, or `fraction` of the joint's maximum
/// torque plus its static friction.
fn collision_limit(list: &Option<Vec<f64>>, robot: &Robot, fraction: f64) -> Vec<f64> {
    match list {
        Some(v) => v.clone(),
        None => robot
            .joints
            .iter()
            .map(|j| fraction * j.actuator.max_joint_torque() + j.friction.static_nm.max(0.0))
            .collect(),
    }
}

/// `ms` milliseconds in whole cycles of `period_ns`, rounded to the nearest.
fn ms_to_cycles_rounded(ms: u64, period_ns: u64) -> u64 {
    let p = period_ns.max(1);
    (ms.saturating_mul(1_000_000) + p / 2) / p
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    fn robot(file: &str) -> Robot {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../robots")
            .join(file);
        Robot::load(&path).unwrap()
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn defaults_are_valid_for_every_robot_file_at_usual_rates() {
        for file in ["armin3.toml", "armin3_lower_arm.toml"] {
            let r = robot(file);
            for rate_hz in [200, 250, 300, 500, 1000, 2000, 8000] {
                let period = 1_000_000_000 / rate_hz;
                assert_eq!(
                    SupervisorConfig::default().validate(&r, period),
                    Ok(()),
                    "{file} {rate_hz} Hz"
                );
            }
        }
    }

    #[test]
    fn derived_defaults_follow_the_robot_file() {
        let r = robot("armin3.toml");
        let c = SupervisorConfig::default();
        let margins = c.hard_limit_margin(&r);
        let tolerances = c.enc_pot_tolerance(&r);
        assert_eq!(margins.len(), r.dof());
        for (j, joint) in r.joints.iter().enumerate() {
            let l = joint.limits;
            // Beyond the end stops by five deviations of pot noise.
            let beyond = 5.0 * joint.pot.noise_std_rad;
            assert!(l.rom_max + margins[j] >= l.stop_max + beyond - 1e-12);
            assert!(l.rom_min - margins[j] <= l.stop_min - beyond + 1e-12);
            assert!(tolerances[j] >= 0.03 * (l.stop_max - l.stop_min) - 1e-12);
        }
        assert_eq!(c.watchdog_toggle_cycles(MS), 5);
        assert_eq!(c.watchdog_toggle_cycles(2 * MS), 3);
        assert_eq!(c.watchdog_toggle_cycles(MS / 2), 10);
        assert_eq!(c.speed_window_cycles(MS), 10);
        // An explicit list replaces the derived one.
        let c = SupervisorConfig {
            hard_limit_margin: Some(vec![0.01; 4]),
            ..c
        };
        assert_eq!(c.hard_limit_margin(&r), vec![0.01; 4]);
    }

    #[test]
    fn collision_limits_derive_from_the_actuators_and_friction() {
        let r = robot("armin3.toml");
        let c = SupervisorConfig::default();
        let soft = c.collision_soft_nm(&r);
        let hard = c.collision_hard_nm(&r);
        let expected_soft = [16.05, 14.26, 24.90, 14.00];
        let expected_hard = [19.83, 17.59, 29.65, 17.20];
        for j in 0..r.dof() {
            assert!(
                (soft[j] - expected_soft[j]).abs() < 0.01,
                "soft {j}: {}",
                soft[j]
            );
            assert!(
                (hard[j] - expected_hard[j]).abs() < 0.01,
                "hard {j}: {}",
                hard[j]
            );
            // Above a patient's 10 Nm therapy effort on every joint.
            assert!(soft[j] > 10.0);
        }
        let explicit = SupervisorConfig {
            collision_hard_nm: Some(vec![40.0; 4]),
            ..c
        };
        assert_eq!(explicit.collision_hard_nm(&r), vec![40.0; 4]);
        assert_eq!(explicit.validate(&r, MS), Ok(()));
    }

    #[test]
    fn watchdog_edges_must_stay_inside_the_hardware_window() {
        let r = robot("armin3.toml");
        for cycles in [2, 9] {
            let c = SupervisorConfig {
                watchdog_toggle_cycles: Some(cycles),
                ..Default::default()
            };
            assert_eq!(
                c.validate(&r, MS).unwrap_err().key,
                "supervisor.watchdog_toggle_cycles"
            );
        }
        let c = SupervisorConfig {
            watchdog_toggle_cycles: Some(3),
            ..Default::default()
        };
        assert_eq!(c.validate(&r, MS), Ok(()));
        // At 100 Hz one cycle is already the watchdog's longest interval.
        let c = SupervisorConfig {
            speed_window_ms: 20,
            ..Default::default()
        };
        let e = c.validate(&r, 10 * MS).unwrap_err();
        assert_eq!(e.key, "supervisor.watchdog_toggle_cycles");
    }

    #[test]
    fn invalid_values_name_their_key() {
        let r = robot("armin3.toml");
        let d = SupervisorConfig::default;
        let cases: Vec<(SupervisorConfig, &str)> = vec![
            (
                SupervisorConfig {
                    max_stale_cycles: 0,
                    ..d()
                },
                "supervisor.max_stale_cycles",
            ),
            (
                SupervisorConfig {
                    max_bad_samples_in_row: 4,
                    ..d()
                },
                "supervisor.max_bad_samples_in_row",
            ),
            (
                SupervisorConfig {
                    deadline_miss_max_fraction: f64::NAN,
                    ..d()
                },
                "supervisor.deadline_miss_max_fraction",
            ),
            (
                SupervisorConfig {
                    hard_limit_margin: Some(vec![0.01; 3]),
                    ..d()
                },
                "supervisor.hard_limit_margin",
            ),
            (
                SupervisorConfig {
                    hard_limit_margin: Some(vec![0.01, 0.01, -1.0, 0.01]),
                    ..d()
                },
                "supervisor.hard_limit_margin[2]",
            ),
            (
                SupervisorConfig {
                    pot_rail_margin: 0.09,
                    ..d()
                },
                "supervisor.pot_rail_margin",
            ),
            (
                SupervisorConfig {
                    overspeed_factor: 0.9,
                    ..d()
                },
                "supervisor.overspeed_factor",
            ),
            (
                SupervisorConfig {
                    enc_pot_tolerance: Some(vec![0.05; 5]),
                    ..d()
                },
                "supervisor.enc_pot_tolerance",
            ),
            (
                SupervisorConfig {
                    enc_pot_persist_ms: 16,
                    ..d()
                },
                "supervisor.enc_pot_persist_ms",
            ),
            (
                SupervisorConfig {
                    speed_window_ms: 200,
                    ..d()
                },
                "supervisor.speed_window_ms",
            ),
            (
                SupervisorConfig {
                    relay_feedback_ms: 41,
                    ..d()
                },
                "supervisor.relay_feedback_ms",
            ),
            (
                SupervisorConfig {
                    max_stop_ms: 200,
                    ..d()
                },
                "supervisor.max_stop_ms",
            ),
            (
                SupervisorConfig {
                    max_stop_ms: 40,
                    ..d()
                },
                "supervisor.max_stop_ms",
            ),
            (
                SupervisorConfig {
                    encoder_stuck_pot_sigmas: 1.0,
                    ..d()
                },
                "supervisor.encoder_stuck_pot_sigmas",
            ),
            (
                SupervisorConfig {
                    ft_stuck_ms: 2,
                    ..d()
                },
                "supervisor.ft_stuck_ms",
            ),
            // A hard limit beyond the sensors' measuring range could never trip.
            (
                SupervisorConfig {
                    ft_hard_force_n: 400.0,
                    ..d()
                },
                "supervisor.ft_hard_force_n",
            ),
            (
                SupervisorConfig {
                    ft_soft_force_n: 200.0,
                    ..d()
                },
                "supervisor.ft_soft_force_n",
            ),
            (
                SupervisorConfig {
                    ft_soft_torque_nm: 14.5,
                    ..d()
                },
                "supervisor.ft_soft_torque_nm",
            ),
            (
                SupervisorConfig {
                    soft_overspeed_factor: 1.3,
                    ..d()
                },
                "supervisor.soft_overspeed_factor",
            ),
            (
                SupervisorConfig {
                    collision_observer_ms: 0.5,
                    ..d()
                },
                "supervisor.collision_observer_ms",
            ),
            (
                SupervisorConfig {
                    collision_hard_nm: Some(vec![30.0, 30.0, 30.0]),
                    ..d()
                },
                "supervisor.collision_hard_nm",
            ),
            (
                SupervisorConfig {
                    collision_hard_nm: Some(vec![40.0, 40.0, 10.0, 40.0]),
                    ..d()
                },
                "supervisor.collision_hard_nm[2]",
            ),
            (
                SupervisorConfig {
                    collision_soft_nm: Some(vec![5.0, 5.0, 5.0, 18.0]),
                    ..d()
                },
                "supervisor.collision_soft_nm[3]",
            ),
            (
                SupervisorConfig {
                    soft_limit_release_fraction: 1.5,
                    ..d()
                },
                "supervisor.soft_limit_release_fraction",
            ),
            (
                SupervisorConfig {
                    recorder_max_lag_ms: 10,
                    ..d()
                },
                "supervisor.recorder_max_lag_ms",
            ),
            (
                SupervisorConfig {
                    patient_rom_margin_deg: 0.0,
                    ..d()
                },
                "supervisor.patient_rom_margin_deg",
            ),
            // Below 1: the controller's own trajectories (peak = therapy speed) would trip it.
            (
                SupervisorConfig {
                    therapy_speed_factor: 1.0,
                    ..d()
                },
                "supervisor.therapy_speed_factor",
            ),
        ];
        for (c, key) in cases {
            assert_eq!(c.validate(&r, MS).unwrap_err().key, key);
        }
    }

    #[test]
    fn the_section_parses_with_defaults_and_refuses_unknown_keys() {
        let c: SupervisorConfig = toml::from_str("max_stale_cycles = 5\nstop_speed = 0.1").unwrap();
        assert_eq!(
            c,
            SupervisorConfig {
                max_stale_cycles: 5,
                stop_speed: 0.1,
                ..Default::default()
            }
        );
        assert!(toml::from_str::<SupervisorConfig>("max_stale = 5").is_err());
    }
}
