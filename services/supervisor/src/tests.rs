//! Unit tests of the supervisor against a synthetic sensor chain built from the ARMin III robot
//! file: true joint motion, encoder quantisation, potentiometer lag and noise, io's gating and
//! the relay, so that "normal data" is what the real chain delivers.

use std::sync::OnceLock;

use super::*;
use ipc_types::requests::OperatorRequest;
use ipc_types::{ControlMode, MAX_FT_SENSORS, alarm_bits, io_flag_bits, joint_mask};
use robot_model::SplitMix64;

const PERIOD: u64 = 1_000_000;
/// Plant time of the first cycle: not zero (cores must not assume t_0 == 0).
const T0: u64 = 7_000_000_000;

fn robot() -> &'static Robot {
    static ROBOT: OnceLock<Robot> = OnceLock::new();
    ROBOT.get_or_init(|| {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/armin3.toml");
        Robot::load(&path).unwrap()
    })
}

fn patient() -> Patient {
    Patient {
        height_m: 1.70,
        mass_kg: 70.0,
    }
}

fn config() -> SupervisorConfig {
    SupervisorConfig::default()
}

/// The robot with the patient's arm (what the supervisor's dynamics use).
fn model() -> &'static Robot {
    static MODEL: OnceLock<Robot> = OnceLock::new();
    MODEL.get_or_init(|| robot().with_patient(&patient()))
}

/// The default configuration with the collision limits out of reach: the synthetic rig moves
/// the joints along prescribed paths, not by physics, so its currents only agree with the
/// motion when it computes them from the model ([`Rig::physical`]). The patient's speed limit
/// is put above the robot's hard overspeed limit on every joint too: the robot's own speed
/// limits are tested at the robot's top speeds; the patient's limit has its own tests with
/// the default factor (`tests/limits.rs`).
fn rig_config() -> SupervisorConfig {
    SupervisorConfig {
        collision_soft_nm: Some(vec![5e3; robot().dof()]),
        collision_hard_nm: Some(vec![1e4; robot().dof()]),
        therapy_speed_factor: 4.0,
        ..config()
    }
}

/// The three samples of one cycle, for tests to tamper with before the step.
struct Samples {
    raw: RawSensors,
    est: Estimate,
    cmd: Command,
}

/// Synthetic robot, sensors, io and relay around one supervisor.
struct Rig {
    robot: &'static Robot,
    sup: Supervisor,
    n: usize,
    t: u64,
    /// True joint position (set by tests before a cycle) and at power-up.
    q: [f64; MAX_JOINTS],
    q_prev: [f64; MAX_JOINTS],
    q0: [f64; MAX_JOINTS],
    pot_lagged: [f64; MAX_JOINTS],
    /// Deterministic noise for the synthetic sensors.
    noise: SplitMix64,
    /// E-stop and dead-man bits (the relay feedback is added by the rig).
    buttons: u32,
    /// Relay feedback forced to this value (a welded or dead relay).
    relay_feedback_forced: Option<bool>,
    /// Current the controller commands, A.
    command_current: [f64; MAX_JOINTS],
    /// Injected sensor faults.
    pot_offset: [f64; MAX_JOINTS],
    count_offset: [i64; MAX_JOINTS],
    current_offset: [f64; MAX_JOINTS],
    /// Encoder counts frozen at this value (a stuck encoder).
    encoder_frozen: [Option<i64>; MAX_JOINTS],
    /// True wrench at each cuff (N, Nm); the sensor adds noise and quantisation.
    ft: [[f64; 6]; MAX_FT_SENSORS],
    /// F/T reading frozen at this value (a stuck sensor).
    ft_frozen: Option<[[f64; 6]; MAX_FT_SENSORS]>,
    /// The controller commands the current the motion needs (inverse dynamics of the true path
    /// with the patient's arm, friction included) plus `command_current`; false: only
    /// `command_current`.
    dynamic_current: bool,
    /// True joint velocity of the previous cycle (for the acceleration).
    qd_prev: [f64; MAX_JOINTS],
    /// The recorder's heartbeat passed to the supervisor.
    recorder: Option<RecorderStatus>,
    /// Streams never received at all (passed as None).
    absent: [bool; 3],
    /// Which producers publish a new sample this cycle.
    produce_raw: bool,
    produce_est: bool,
    produce_cmd: bool,
    samples: Samples,
    seqs: [u64; 3],
    /// io's amplifier output of the previous cycle, and the supervisor's previous outputs.
    io_enabled: bool,
    io_current: [f64; MAX_JOINTS],
    last: Option<SupervisorOutputs>,
}

impl Rig {
    fn new() -> Rig {
        Rig::with_config(&rig_config())
    }

    /// A rig whose controller commands the currents the motion needs, with the default
    /// configuration (collision limits included).
    fn physical() -> Rig {
        let mut rig = Rig::with_config(&config());
        rig.dynamic_current = true;
        rig
    }

    /// A rig whose joint `j` is at `q` at power-up.
    fn with_joint_at(j: usize, q: f64) -> Rig {
        let mut rig = Rig::new();
        rig.q[j] = q;
        rig.q_prev[j] = q;
        rig.q0[j] = q;
        rig.pot_lagged[j] = q;
        rig
    }

    fn with_config(config: &SupervisorConfig) -> Rig {
        let soft_rom = exo_config::ControllerConfig::default().patient_soft_rom(robot());
        Rig::with_patient_rom(config, &soft_rom)
    }

    /// A rig whose supervisor judges the patient's soft range of motion `soft_rom`.
    fn with_patient_rom(config: &SupervisorConfig, soft_rom: &SoftRom) -> Rig {
        let robot = robot();
        let n = robot.dof();
        let mut q = [0.0; MAX_JOINTS];
        for (j, joint) in robot.joints.iter().enumerate() {
            q[j] = 0.5 * (joint.limits.rom_min + joint.limits.rom_max);
        }
        let mut est = Estimate::zeroed();
        est.header.instance = 2;
        let mut cmd = Command::zeroed();
        cmd.header.instance = 3;
        let mut raw = RawSensors::zeroed();
        raw.header.instance = 1;
        Rig {
            robot,
            sup: Supervisor::new(
                robot,
                &patient(),
                config,
                soft_rom,
                PERIOD,
                99,
                &RestoredState::FirstStart,
            ),
            n,
            t: T0 - PERIOD,
            q,
            q_prev: q,
            q0: q,
            pot_lagged: q,
            noise: SplitMix64::new(42),
            buttons: 0,
            relay_feedback_forced: None,
            command_current: [0.0; MAX_JOINTS],
            pot_offset: [0.0; MAX_JOINTS],
            count_offset: [0; MAX_JOINTS],
            current_offset: [0.0; MAX_JOINTS],
            encoder_frozen: [None; MAX_JOINTS],
            ft: [[0.0; 6]; MAX_FT_SENSORS],
            ft_frozen: None,
            dynamic_current: false,
            qd_prev: [0.0; MAX_JOINTS],
            recorder: None,
            absent: [false; 3],
            produce_raw: true,
            produce_est: true,
            produce_cmd: true,
            samples: Samples { raw, est, cmd },
            seqs: [0; 3],
            io_enabled: false,
            io_current: [0.0; MAX_JOINTS],
            last: None,
        }
    }

    fn relay_closed(&self) -> bool {
        self.last.is_some_and(|o| o.outputs.relay_close == 1)
    }

    fn state(&self) -> SafetyState {
        self.sup.state()
    }

    fn make_raw(&mut self) -> RawSensors {
        let mut raw = RawSensors::zeroed();
        raw.header = Header {
            seq: self.seqs[0],
            source_seq: 0,
            t_ns: self.t,
            instance: self.samples.raw.header.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.seqs[0] += 1;
        raw.n_joints = self.n as u32;
        raw.n_ft = self.robot.ft_sensors.len() as u32;
        let relay_feedback = self.relay_feedback_forced.unwrap_or(self.relay_closed());
        raw.inputs = self.buttons
            | if relay_feedback {
                input_bits::RELAY_FEEDBACK_CLOSED
            } else {
                0
            };
        let powered = self.relay_closed();
        for (j, joint) in self.robot.joints.iter().enumerate() {
            let counts = self.encoder_frozen[j].unwrap_or(
                ((self.q[j] - self.q0[j]) / joint.rad_per_count()).round() as i64
                    + self.count_offset[j],
            );
            raw.encoder_counts[j] = counts;
            raw.q_encoder_rel[j] = counts as f64 * joint.rad_per_count();
            let tau = joint.pot.lag_time_constant_s;
            let a = (-(PERIOD as f64 * 1e-9) / tau).exp();
            self.pot_lagged[j] = a * self.pot_lagged[j] + (1.0 - a) * self.q[j];
            let reading = self.pot_lagged[j]
                + joint.pot.noise_std_rad * self.noise.gaussian()
                + self.pot_offset[j];
            let code = joint
                .position_to_pot_code(reading)
                .round()
                .clamp(0.0, f64::from(joint.pot.adc_max_code));
            raw.pot_adc[j] = code as u32;
            raw.q_pot[j] = joint.pot_code_to_position(code);
            let flowing = if powered && self.io_enabled {
                self.io_current[j]
            } else {
                0.0
            };
            raw.current_measured_a[j] =
                flowing + 0.01 * self.noise.gaussian() + self.current_offset[j];
            raw.current_out_a[j] = self.io_current[j];
        }
        raw.amp_enabled_out = if self.io_enabled {
            joint_mask(self.n)
        } else {
            0
        };
        // Cuff sensors: the simulated plant's noise (0.1 N, 0.005 Nm), quantised to counts.
        for (s, sensor) in self
            .robot
            .ft_sensors
            .iter()
            .enumerate()
            .take(MAX_FT_SENSORS)
        {
            for k in 0..6 {
                let (std, per_count) = if k < 3 {
                    (0.1, sensor.n_per_count)
                } else {
                    (0.005, sensor.nm_per_count)
                };
                let reading = self.ft[s][k] + std * self.noise.gaussian();
                raw.ft[s][k] = (reading / per_count).round() * per_count;
            }
        }
        if let Some(frozen) = self.ft_frozen {
            raw.ft = frozen;
        }
        raw
    }

    /// The current the true motion needs, A (clamped to the limits): M qdd + C qd + G - spring +
    /// friction, from the true path's backward differences.
    fn dynamic_currents(&self) -> [f64; MAX_JOINTS] {
        let dt = PERIOD as f64 * 1e-9;
        let mut qd = [0.0; MAX_JOINTS];
        let mut qdd = [0.0; MAX_JOINTS];
        for j in 0..self.n {
            qd[j] = (self.q[j] - self.q_prev[j]) / dt;
            qdd[j] = (qd[j] - self.qd_prev[j]) / dt;
        }
        let m = model();
        let tau = m.inverse_dynamics(&self.q, &qd, &qdd);
        let spring = m.spring_torque(&self.q);
        let friction = m.friction_torque(&qd, 0.05);
        let mut current = [0.0; MAX_JOINTS];
        for (j, joint) in m.joints.iter().enumerate() {
            let limit = joint.actuator.current_limit_a;
            current[j] = ((tau[j] - spring[j] + friction[j]) / joint.actuator.torque_per_amp())
                .clamp(-limit, limit);
        }
        current
    }

    fn make_estimate(&mut self) -> Estimate {
        let mut est = Estimate::zeroed();
        est.header = Header {
            seq: self.seqs[1],
            source_seq: 0,
            t_ns: self.t,
            instance: self.samples.est.header.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.seqs[1] += 1;
        est.n_joints = self.n as u32;
        est.referenced = 1;
        est.joint_ok = joint_mask(self.n);
        for j in 0..self.n {
            est.q[j] = self.q[j];
            est.qd[j] = (self.q[j] - self.q_prev[j]) / (PERIOD as f64 * 1e-9);
        }
        est
    }

    fn make_command(&mut self) -> Command {
        let mut cmd = Command::zeroed();
        cmd.header = Header {
            seq: self.seqs[2],
            source_seq: 0,
            t_ns: self.t,
            instance: self.samples.cmd.header.instance,
            woke_ns: 0,
            sent_ns: 0,
        };
        self.seqs[2] += 1;
        cmd.n_joints = self.n as u32;
        cmd.mode = ControlMode::Hold.as_u32();
        cmd.current_a = self.command_current;
        if self.dynamic_current {
            let dynamic = self.dynamic_currents();
            for (c, d) in cmd.current_a.iter_mut().zip(dynamic.iter()).take(self.n) {
                *c += d;
            }
        }
        for (j, joint) in self.robot.joints.iter().enumerate() {
            let tpa = joint.actuator.torque_per_amp();
            cmd.torque_nm[j] = cmd.current_a[j] * tpa;
        }
        cmd.q_ref = self.q;
        cmd
    }

    /// One cycle: sensors sample, the producers publish (or not), `tamper` changes the samples,
    /// io writes its output with the previous status, the supervisor steps.
    fn cycle_with(&mut self, tamper: impl FnOnce(&mut Samples)) -> SupervisorOutputs {
        self.t += PERIOD;
        if self.produce_raw {
            self.samples.raw = self.make_raw();
        }
        if self.produce_est {
            self.samples.est = self.make_estimate();
        }
        if self.produce_cmd {
            self.samples.cmd = self.make_command();
        }
        for j in 0..self.n {
            self.qd_prev[j] = (self.q[j] - self.q_prev[j]) / (PERIOD as f64 * 1e-9);
        }
        self.q_prev = self.q;
        tamper(&mut self.samples);
        // io's output for this cycle uses the supervisor's status of the previous cycle.
        let cmd = self.samples.cmd;
        let status_ok = self.last.is_some_and(|o| o.status.allows_motion());
        let cmd_ok = cmd.header.t_ns == self.t
            && (0..self.n).all(|j| {
                cmd.current_a[j].is_finite()
                    && cmd.current_a[j].abs() <= self.robot.joints[j].actuator.current_limit_a
            });
        self.io_enabled = status_ok && cmd_ok;
        self.io_current = if self.io_enabled {
            cmd.current_a
        } else {
            [0.0; MAX_JOINTS]
        };
        let inputs = SupervisorInputs {
            raw: (!self.absent[0]).then_some(&self.samples.raw),
            estimate: (!self.absent[1]).then_some(&self.samples.est),
            command: (!self.absent[2]).then_some(&self.samples.cmd),
            recorder: self.recorder.as_ref(),
        };
        let out = self.sup.step(&inputs, self.t);
        check_output_invariants(&out);
        self.last = Some(out);
        out
    }

    fn cycle(&mut self) -> SupervisorOutputs {
        self.cycle_with(|_| {})
    }

    fn cycles(&mut self, n: usize) -> SupervisorOutputs {
        let mut out = self.cycle();
        for _ in 1..n {
            out = self.cycle();
        }
        out
    }

    fn request(&mut self, kind: u32) -> OperatorResponse {
        self.sup
            .handle_request(&OperatorRequest { kind, _reserved: 0 }, self.t)
    }

    /// Runs until Ready (the arm still for the settle time since the raw stream became fresh).
    fn start(&mut self) {
        for _ in 0..1000 {
            if self.cycle().status.state == SafetyState::Ready.as_u32() {
                return;
            }
        }
        panic!(
            "not Ready after 1000 cycles: {:?}",
            self.last.map(|o| o.status)
        );
    }

    /// Runs until Ready, presses the dead-man (released, then held) and enables; the relay is
    /// closed on return.
    fn enable(&mut self) {
        self.start();
        self.press();
        let r = self.request(operator_kind::ENABLE);
        assert_eq!(r.accepted, 1, "{r:?}");
        let out = self.cycle();
        assert_eq!(out.outputs.relay_close, 1);
        assert_eq!(out.status.state, SafetyState::Enabled.as_u32());
        self.cycles(5);
        assert_eq!(self.state(), SafetyState::Enabled);
    }

    /// Cycles with `tamper` until the supervisor latches a fault; returns the cycles it took
    /// (1 = the first tampered cycle) and asserts the fault and the relay opening in that very
    /// output.
    fn expect_fault(
        &mut self,
        code: FaultCode,
        max_cycles: usize,
        mut tamper: impl FnMut(&mut Samples),
    ) -> usize {
        for k in 1..=max_cycles {
            let out = self.cycle_with(&mut tamper);
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(
                    FaultCode::try_from(out.status.fault),
                    Ok(code),
                    "after {k} cycles: {:?}",
                    out.transition
                );
                assert_eq!(out.outputs.relay_close, 0);
                assert_eq!(out.status.relay_closed, 0);
                assert_ne!(out.status.failing_checks & code.check_bit(), 0);
                assert_eq!(out.status.fault_t_ns, self.t);
                let tr = out.transition.unwrap();
                assert_eq!((tr.to, tr.fault), (SafetyState::Fault, code));
                return k;
            }
        }
        panic!(
            "no {code} fault within {max_cycles} cycles: {:?}",
            self.last.map(|o| o.status)
        );
    }

    /// Cycles with `tamper` until the supervisor begins a category 1 fault stop; returns the
    /// cycles it took (1 = the first tampered cycle) and asserts the cause latched in the
    /// status, the FAULT_STOP alarm, the relay still closed and the transition's words.
    fn expect_fault_stop(
        &mut self,
        code: FaultCode,
        max_cycles: usize,
        mut tamper: impl FnMut(&mut Samples),
    ) -> usize {
        for k in 1..=max_cycles {
            let out = self.cycle_with(&mut tamper);
            assert_ne!(
                out.status.state,
                SafetyState::Fault.as_u32(),
                "category 0 after {k} cycles: {:?}",
                out.transition
            );
            if out.status.alarms & alarm_bits::FAULT_STOP != 0 {
                assert_eq!(FaultCode::try_from(out.status.fault), Ok(code), "{k}");
                assert_eq!(out.status.state, SafetyState::Stopping.as_u32());
                assert_eq!(out.outputs.relay_close, 1);
                assert_ne!(out.status.failing_checks & code.check_bit(), 0);
                assert_eq!(out.status.fault_t_ns, self.t);
                let tr = out.transition.unwrap();
                assert_eq!((tr.to, tr.fault), (SafetyState::Stopping, code));
                assert!(
                    tr.text
                        .starts_with(&format!("category 1 stop for {}", code.name())),
                    "{}",
                    tr.text
                );
                return k;
            }
        }
        panic!(
            "no category 1 stop for {code} within {max_cycles} cycles: {:?}",
            self.last.map(|o| o.status)
        );
    }

    /// Completes a category 1 fault stop for `code` under way with `tamper` going on: the
    /// arm comes to rest (the rig's arm is still), is held compliantly (the dead-man
    /// released) for longer than the shortest hold, and, with the dead-man held, lowered to
    /// the rest posture. The relay stays closed until the arm is at rest there; then Fault
    /// with `code` latched and the relay open. Enable and reset are refused throughout.
    fn complete_fault_stop(&mut self, code: FaultCode, mut tamper: impl FnMut(&mut Samples)) {
        let held = self.buttons & input_bits::DEADMAN_HELD;
        self.buttons &= !input_bits::DEADMAN_HELD;
        let min_hold = config().fault_hold_min_ms as usize;
        for k in 0..min_hold + 2_000 {
            let out = self.cycle_with(&mut tamper);
            assert_eq!(
                out.outputs.relay_close, 1,
                "cycle {k}: {:?} {:?}",
                out.transition, out.status
            );
            assert_eq!(out.status.fault, code.as_u32());
            assert_ne!(out.status.alarms & alarm_bits::FAULT_STOP, 0);
            assert_ne!(
                out.status.state,
                SafetyState::Lowering.as_u32(),
                "no motion without the dead-man"
            );
        }
        assert_eq!(self.state(), SafetyState::Holding);
        for kind in [operator_kind::ENABLE, operator_kind::RESET] {
            let r = self.request(kind);
            assert_eq!(
                (r.accepted, r.reason, r.fault),
                (0, RejectReason::FaultLatched.as_u32(), code.as_u32())
            );
        }
        self.buttons |= input_bits::DEADMAN_HELD;
        let out = self.cycle_with(&mut tamper);
        assert_eq!(out.status.state, SafetyState::Lowering.as_u32());
        let tr = out.transition.unwrap();
        assert_eq!(
            (tr.from, tr.to, tr.fault),
            (SafetyState::Holding, SafetyState::Lowering, code)
        );
        // The controller's lowering is smooth: accelerate and decelerate in about 0.2 s.
        let dt = PERIOD as f64 * 1e-9;
        let mut speed = [0.0f64; MAX_JOINTS];
        for k in 0..20_000 {
            for (j, joint) in robot().joints.iter().enumerate() {
                let v_max = joint.limits.therapy_speed * 0.5;
                let accel = v_max / 0.2;
                let d = joint.limits.rest - self.q[j];
                let v = (speed[j] + accel * dt)
                    .min(v_max)
                    .min((2.0 * accel * d.abs()).sqrt());
                speed[j] = v;
                self.q[j] += (v * dt).min(d.abs()) * d.signum();
            }
            let out = self.cycle_with(&mut tamper);
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(out.status.fault, code.as_u32());
                assert_eq!(out.outputs.relay_close, 0);
                assert_eq!(out.status.alarms & alarm_bits::FAULT_STOP, 0);
                let tr = out.transition.unwrap();
                assert_eq!(tr.from, SafetyState::Lowering);
                assert!(tr.text.contains("at rest, relay opened"), "{}", tr.text);
                assert!(self.sup.at_rest_posture(), "the relay opened before rest");
                self.buttons = (self.buttons & !input_bits::DEADMAN_HELD) | held;
                return;
            }
            assert_eq!(
                out.outputs.relay_close, 1,
                "cycle {k}: {:?} {:?}",
                out.transition, out.status
            );
            assert_eq!(
                out.status.state,
                SafetyState::Lowering.as_u32(),
                "cycle {k}"
            );
        }
        panic!("the fault lowering never ended");
    }

    /// A fresh press of the dead-man: released for a cycle, then held for a cycle.
    fn press(&mut self) {
        self.buttons &= !input_bits::DEADMAN_HELD;
        self.cycle();
        self.buttons |= input_bits::DEADMAN_HELD;
        self.cycle();
    }

    /// Cycles for the settle time and the speed window after it (whose smoothed speed lags the
    /// encoder): the arm still throughout, reset and enable accept it then.
    fn settle(&mut self) {
        self.cycles((config().settle_ms + config().speed_window_ms) as usize + 1);
    }

    /// Cycles with `tamper` with the relay open: no fault latches, the state is Off (Ready
    /// only while nothing blocks an enable), and the status names `blocked` as what blocks
    /// an enable.
    fn expect_off_blocked(
        &mut self,
        cycles: usize,
        blocked: RejectReason,
        mut tamper: impl FnMut(&mut Samples),
    ) {
        for k in 0..cycles {
            let out = self.cycle_with(&mut tamper);
            assert_eq!(out.outputs.relay_close, 0);
            assert_ne!(
                self.state(),
                SafetyState::Fault,
                "cycle {k}: {:?}",
                out.transition
            );
        }
        let status = self.last.unwrap().status;
        assert_eq!(self.state(), SafetyState::Off, "{status:?}");
        assert_eq!(status.enable_blocked, blocked.as_u32(), "{status:?}");
    }

    /// Cycles with `tamper` and asserts that the state does not change.
    fn expect_no_change(&mut self, cycles: usize, mut tamper: impl FnMut(&mut Samples)) {
        let state = self.state();
        for k in 0..cycles {
            let out = self.cycle_with(&mut tamper);
            assert_eq!(
                self.state(),
                state,
                "cycle {k}: {:?} {:?}",
                out.transition,
                out.status
            );
        }
    }
}

/// The checks that may fail with the relay closed during a category 1 fault stop: those of
/// category 1 (over-force and collision when attributed to the patient, sensor_stuck of an
/// F/T sensor); any other latches category 0 and opens the relay in the same output.
const CATEGORY_1_CHECKS: &[FaultCode] = &[
    FaultCode::PatientRange,
    FaultCode::TherapyOverspeed,
    FaultCode::StandstillLost,
    FaultCode::DeadlineMisses,
    FaultCode::SensorStuck,
    FaultCode::OverForce,
    FaultCode::Collision,
];

/// Invariants every single output must satisfy.
fn check_output_invariants(out: &SupervisorOutputs) {
    assert_eq!(out.outputs.relay_close, out.status.relay_closed);
    assert_eq!(out.outputs.header, out.status.header);
    let fault_stop = out.status.alarms & alarm_bits::FAULT_STOP != 0;
    if fault_stop {
        // A fault is pending with the relay closed only in the fault stop's states, and never
        // after a category 0 check.
        assert_eq!(
            out.outputs.relay_close, 1,
            "a fault stop with the relay open"
        );
        assert!(
            matches!(
                out.status.safety_state(),
                Some(SafetyState::Stopping | SafetyState::Holding | SafetyState::Lowering)
            ),
            "{:?}",
            out.status
        );
        assert_ne!(out.status.fault, 0);
        let category_1 = CATEGORY_1_CHECKS
            .iter()
            .fold(0, |bits, code| bits | code.check_bit());
        assert_eq!(
            out.status.failing_checks & !category_1,
            0,
            "a category 0 check failing with the relay closed: {:?}",
            out.status
        );
    } else if out.outputs.relay_close == 1 {
        assert_eq!(
            out.status.failing_checks, 0,
            "relay closed with failing checks: {:?}",
            out.status
        );
        let state = out.status.safety_state();
        let deadman = out.status.inputs & input_bits::DEADMAN_HELD != 0;
        assert!(
            (state == Some(SafetyState::Enabled) && deadman)
                || matches!(
                    state,
                    Some(SafetyState::Stopping | SafetyState::Holding | SafetyState::Lowering)
                ),
            "relay closed in {state:?}, dead-man {deadman}"
        );
        assert_eq!(out.status.fault, 0);
    }
    if out.status.safety_state() == Some(SafetyState::Fault) {
        assert_eq!(out.outputs.relay_close, 0);
        assert_ne!(out.status.fault, 0);
    }
}

fn joint_speed(j: usize) -> f64 {
    let l = &robot().joints[j].limits;
    l.max_speed.max(l.therapy_speed)
}

// ---------------------------------------------------------------------------------------------
// State machine

#[test]
fn starts_off_and_becomes_ready_once_every_service_is_alive_and_referenced() {
    let mut rig = Rig::new();
    let n_ref = config().reference_samples as usize;
    for k in 1..n_ref {
        let out = rig.cycle();
        assert_eq!(out.status.state, SafetyState::Off.as_u32(), "cycle {k}");
        assert_eq!(out.outputs.relay_close, 0);
    }
    // Referenced; Ready once the arm has been still for the settle time since the raw stream
    // became fresh (nothing is known of its motion before), with the joint named meanwhile.
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Off.as_u32());
    assert_eq!(
        out.status.enable_blocked,
        RejectReason::JointMoving.as_u32()
    );
    assert_eq!(out.status.enable_blocked_joint, 0);
    let mut k = n_ref;
    let out = loop {
        let out = rig.cycle();
        k += 1;
        if out.status.state != SafetyState::Off.as_u32() {
            break out;
        }
        assert!(
            k <= config().settle_ms as usize + 2,
            "not Ready after {k} cycles"
        );
    };
    assert!(k >= config().settle_ms as usize, "Ready after {k} cycles");
    assert_eq!(out.status.state, SafetyState::Ready.as_u32());
    assert_eq!(out.status.enable_blocked, 0);
    let tr = out.transition.unwrap();
    assert_eq!(
        (tr.from, tr.to, tr.fault),
        (SafetyState::Off, SafetyState::Ready, FaultCode::None)
    );
    assert_eq!(out.status.failing_checks, 0);
    assert_eq!(out.status.services_alive, 0b111);
    // Ready holds over noise, with the relay open.
    rig.expect_no_change(2000, |_| {});
    assert!(!rig.relay_closed());
}

#[test]
fn a_missing_stream_keeps_the_state_off_without_latching() {
    // Nothing received at all.
    let mut rig = Rig::new();
    rig.absent = [true; 3];
    rig.expect_no_change(200, |_| {});
    let out = rig.last.unwrap();
    assert_eq!(out.status.state, SafetyState::Off.as_u32());
    assert_ne!(
        out.status.failing_checks & FaultCode::IoStale.check_bit(),
        0
    );
    assert_eq!(out.status.services_alive, 0);
    // No controller yet.
    let mut rig = Rig::new();
    rig.absent[2] = true;
    rig.expect_no_change(200, |_| {});
    assert_eq!(rig.state(), SafetyState::Off);
    let out = rig.last.unwrap();
    assert_ne!(
        out.status.failing_checks & FaultCode::ControllerStale.check_bit(),
        0
    );
    assert_eq!(out.status.services_alive, 0b011);
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::ServicesNotReady.as_u32())
    );
    // The controller comes up: Ready, without a reset (the arm has been still meanwhile).
    rig.absent[2] = false;
    rig.cycles(config().settle_ms as usize);
    assert_eq!(rig.state(), SafetyState::Ready);
}

#[test]
fn off_while_referencing_refuses_enable_as_not_referenced() {
    let mut rig = Rig::new();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycles(3);
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::NotReferenced.as_u32())
    );
    // An estimator that is not referenced keeps the stack Off too.
    let mut rig = Rig::new();
    rig.expect_no_change(100, |s| s.est.referenced = 0);
    assert_eq!(rig.state(), SafetyState::Off);
}

#[test]
fn enable_needs_ready_and_the_deadman() {
    let mut rig = Rig::new();
    rig.start();
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::DeadmanNotHeld.as_u32())
    );
    assert_eq!(r.state, SafetyState::Ready.as_u32());
    assert_eq!(rig.cycle().outputs.relay_close, 0);
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason, r.state),
        (1, 0, SafetyState::Enabled.as_u32())
    );
    let out = rig.cycle();
    assert_eq!(out.outputs.relay_close, 1);
    assert_eq!(out.status.relay_closed, 1);
    // The request's state change is reported in the next step's transition.
    let tr = out.transition.unwrap();
    assert_eq!((tr.from, tr.to), (SafetyState::Ready, SafetyState::Enabled));
    assert_eq!(tr.text, "operator enable request accepted");
    assert!(out.status.allows_motion());
    // Enable while enabled is not a transition.
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::InvalidRequest.as_u32())
    );
    // Enabled holds over noise.
    rig.expect_no_change(1000, |_| {});
}

#[test]
fn deadman_released_before_the_relay_closed_returns_to_ready() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let out = rig.cycle();
    assert_eq!(out.outputs.relay_close, 0);
    assert_eq!(out.status.state, SafetyState::Ready.as_u32());
}

#[test]
fn deadman_release_is_a_controlled_stop_then_a_hold_with_power_on_until_enable() {
    let mut rig = Rig::new();
    rig.enable();
    // Move joint 0 at therapy speed, then release the dead-man and decelerate linearly in 80 ms.
    let v0 = robot().joints[0].limits.therapy_speed;
    let dt = PERIOD as f64 * 1e-9;
    for _ in 0..50 {
        rig.q[0] += v0 * dt;
        rig.cycle();
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let mut v = v0;
    let mut stopping_cycles = 0;
    let mut saw_stopping = false;
    loop {
        v = (v - v0 / 80.0).max(0.0);
        rig.q[0] += v * dt;
        let out = rig.cycle();
        match out.status.safety_state() {
            Some(SafetyState::Stopping) => {
                saw_stopping = true;
                stopping_cycles += 1;
                assert_eq!(
                    out.outputs.relay_close, 1,
                    "the relay stays closed while decelerating"
                );
                assert_ne!(
                    out.status.inputs & input_bits::DEADMAN_HELD,
                    input_bits::DEADMAN_HELD
                );
            }
            Some(SafetyState::Holding) => {
                assert_eq!(out.outputs.relay_close, 1, "a pause holds with power on");
                break;
            }
            other => panic!("unexpected state {other:?}: {:?}", out.transition),
        }
        assert!(stopping_cycles < 200);
    }
    assert!(saw_stopping);
    assert!(
        stopping_cycles >= 60,
        "stopped only after the speed fell: {stopping_cycles}"
    );
    assert!((stopping_cycles as u64) < config().max_stop_ms);
    // Pressing the dead-man again resumes nothing by itself: still held, power on.
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.expect_no_change(100, |_| {});
    assert!(rig.relay_closed());
    // Not before the arm has been still for the settle time: the joint is named.
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason, r.joint),
        (0, RejectReason::JointMoving.as_u32(), 0)
    );
    rig.settle();
    // Enable with the dead-man pressed anew resumes, the relay never having opened.
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Enabled.as_u32());
    assert_eq!(out.outputs.relay_close, 1);
}

/// Moves the rig's arm to the rest posture at therapy speed, one cycle at a time, until the
/// supervisor leaves Lowering; returns the cycles taken.
fn lower_to_rest(rig: &mut Rig) -> usize {
    let dt = PERIOD as f64 * 1e-9;
    for k in 0..20_000 {
        for (j, joint) in robot().joints.iter().enumerate() {
            let step = joint.limits.therapy_speed * 0.5 * dt;
            let d = joint.limits.rest - rig.q[j];
            rig.q[j] += d.clamp(-step, step);
        }
        let out = rig.cycle();
        assert_eq!(
            out.outputs.relay_close,
            u32::from(!matches!(
                rig.state(),
                SafetyState::Ready | SafetyState::Off | SafetyState::Fault
            ))
        );
        if rig.state() != SafetyState::Lowering {
            return k;
        }
    }
    panic!("never left Lowering");
}

#[test]
fn a_held_posture_that_drifts_is_a_category_1_stop_and_one_that_falls_ends_in_category_0() {
    let c = config();
    // Drifting slowly (below the standstill speed) beyond the drift limit.
    let mut rig = Rig::new();
    rig.enable();
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycles(2);
    assert_eq!(rig.state(), SafetyState::Holding);
    let dt = PERIOD as f64 * 1e-9;
    let v = 0.5 * c.standstill_max_speed;
    let start = rig.q[0];
    let mut k = 0;
    loop {
        rig.q[0] -= v * dt;
        let out = rig.cycle();
        k += 1;
        assert_ne!(out.status.state, SafetyState::Fault.as_u32(), "category 0");
        if out.status.alarms & alarm_bits::FAULT_STOP != 0 {
            assert_eq!(out.status.fault, FaultCode::StandstillLost.as_u32());
            assert_eq!(out.outputs.relay_close, 1);
            break;
        }
        assert_eq!(out.status.state, SafetyState::Holding.as_u32(), "cycle {k}");
        assert!(k < 2_000);
    }
    let drift = (start - rig.q[0]).abs();
    assert!(
        drift > c.standstill_max_drift_rad && drift < c.standstill_max_drift_rad + 0.01,
        "tripped at {drift} rad"
    );
    // The drives still hold it: stopped, held compliantly, lowered, then Fault.
    rig.complete_fault_stop(FaultCode::StandstillLost, |_| {});
    // Falling (faster than the standstill speed): the fault stop begins within tens of ms;
    // the arm does not slow down in it, so the stop's own check opens the relay (category 0).
    let mut rig = Rig::new();
    rig.enable();
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycles(2);
    let mut k = 0;
    let mut began = None;
    loop {
        rig.q[0] -= 3.0 * c.standstill_max_speed * dt;
        k += 1;
        let out = rig.cycle();
        if out.status.alarms & alarm_bits::FAULT_STOP != 0 {
            began.get_or_insert(k);
        }
        if out.status.state == SafetyState::Fault.as_u32() {
            assert_eq!(out.outputs.relay_close, 0);
            assert_eq!(
                out.transition.unwrap().text,
                "category 0 during the category 1 stop for standstill_lost"
            );
            break;
        }
        assert!(k < 200, "a falling arm was not caught");
    }
    assert!(began.is_some_and(|b| b < 60), "{began:?}");
    assert_eq!(rig.sup.fault(), FaultCode::StopTooSlow);
}

#[test]
fn a_resting_held_arm_with_sensor_noise_never_trips_the_standstill_monitor() {
    let mut rig = Rig::new();
    rig.enable();
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycles(2);
    assert_eq!(rig.state(), SafetyState::Holding);
    let dt = PERIOD as f64 * 1e-9;
    // A relaxed patient in the hold: a few tenths of a degree of sway at 1 Hz.
    for k in 0..10_000 {
        rig.q[0] = rig.q0[0] + 0.005 * (k as f64 * dt * std::f64::consts::TAU).sin();
        let out = rig.cycle();
        assert_eq!(out.status.state, SafetyState::Holding.as_u32(), "cycle {k}");
    }
}

#[test]
fn a_hold_longer_than_the_longest_hold_alarms_and_keeps_holding_under_standstill_monitoring() {
    let mut c = rig_config();
    c.max_hold_s = 2.0;
    let mut rig = Rig::with_config(&c);
    rig.enable();
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycles(2);
    assert_eq!(rig.state(), SafetyState::Holding);
    let timeout = |rig: &Rig| rig.last.unwrap().status.alarms & alarm_bits::HOLD_TIMEOUT != 0;
    let mut k = 0;
    while !timeout(&rig) {
        rig.cycle();
        k += 1;
        assert_eq!(rig.state(), SafetyState::Holding);
        assert!(rig.relay_closed());
        assert!(k <= 2_000);
    }
    assert_eq!(k, 2_000);
    // Nothing moves the arm by itself: still held, power on, the alarm shown.
    rig.expect_no_change(3_000, |_| {});
    assert!(timeout(&rig));
    assert!(rig.relay_closed());
    // Still standstill-monitored: an arm that starts to sink is a fault.
    let dt = PERIOD as f64 * 1e-9;
    for k in 0..100 {
        rig.q[0] -= 3.0 * c.standstill_max_speed * dt;
        if rig.cycle().status.state == SafetyState::Fault.as_u32() {
            break;
        }
        assert!(k < 99, "a sinking arm was not caught");
    }
    // The drift begins a category 1 stop (standstill_lost of a pause hold); an arm that goes on
    // sinking against it fails the stop's own check, and the relay opens (category 0).
    assert_eq!(rig.sup.fault(), FaultCode::StopTooSlow);
    assert!(!rig.relay_closed());
}

#[test]
fn lowering_that_does_not_reach_the_rest_posture_in_time_is_a_category_0_fault() {
    let mut c = rig_config();
    c.max_lowering_s = 1.0;
    let mut rig = Rig::with_config(&c);
    rig.enable();
    assert_eq!(rig.request(operator_kind::REST).accepted, 1);
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Lowering);
    // Blocked: the arm stays where it is.
    let k = rig.expect_fault(FaultCode::LoweringFailed, 1_100, |_| {});
    assert_eq!(k, 1_001);
}

#[test]
fn speed_not_falling_during_the_stop_is_a_category_0_fault() {
    let mut rig = Rig::new();
    rig.enable();
    let v0 = robot().joints[3].limits.therapy_speed * 0.5;
    let dt = PERIOD as f64 * 1e-9;
    for _ in 0..30 {
        rig.q[3] += v0 * dt;
        rig.cycle();
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let mut cycles = 0;
    loop {
        rig.q[3] += v0 * dt;
        let out = rig.cycle();
        cycles += 1;
        if out.status.state == SafetyState::Fault.as_u32() {
            assert_eq!(out.status.fault, FaultCode::StopTooSlow.as_u32());
            assert_eq!(out.status.fault_joint, 3);
            assert_eq!(out.outputs.relay_close, 0);
            break;
        }
        assert_eq!(out.status.state, SafetyState::Stopping.as_u32());
        assert!(cycles < 100);
    }
    // Entered Stopping in the first cycle; the check starts 50 ms later.
    assert_eq!(cycles as u64, config().stop_check_ms + 1);
}

#[test]
fn a_joint_still_accelerating_when_the_stop_begins_is_judged_against_its_peak() {
    let mut rig = Rig::new();
    rig.enable();
    let dt = PERIOD as f64 * 1e-9;
    // Early in a move: speeding up, and for 20 ms after the stop is commanded (the arm lags
    // its reference), then decelerating as a controlled stop does.
    let accel = 2.0;
    let mut v = 0.0;
    for _ in 0..40 {
        v += accel * dt;
        rig.q[0] += v * dt;
        rig.cycle();
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let mut k = 0;
    while rig.state() != SafetyState::Holding {
        if k < 20 {
            v += accel * dt;
        } else {
            v = (v - 1.0 * dt).max(0.0);
        }
        rig.q[0] += v * dt;
        let out = rig.cycle();
        assert_ne!(
            out.status.state,
            SafetyState::Fault.as_u32(),
            "cycle {k}: {:?}",
            out.transition
        );
        k += 1;
        assert!(k < 200, "the stop never ended");
    }
    assert!(rig.relay_closed());
}

#[test]
fn a_deadman_release_while_lowering_stops_and_holds_and_rest_lowers_again() {
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(rig.request(operator_kind::REST).accepted, 1);
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Lowering);
    // Part of the way down, the therapist lets go of the dead-man.
    let dt = PERIOD as f64 * 1e-9;
    let rest = robot().joints[0].limits.rest;
    let v = -0.5 * robot().joints[0].limits.therapy_speed * (rig.q[0] - rest).signum();
    for _ in 0..200 {
        rig.q[0] += v * dt;
        rig.cycle();
        assert_eq!(rig.state(), SafetyState::Lowering);
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Stopping.as_u32());
    assert!(rig.relay_closed(), "a pause keeps power on");
    // The arm comes to rest: held with power on, however long the dead-man stays released.
    rig.cycles(100);
    assert_eq!(rig.state(), SafetyState::Holding);
    rig.expect_no_change(1_000, |_| {});
    assert!(rig.relay_closed());
    // Rest and disable without the dead-man are refused: a lowering is a motion. The arm
    // stays held.
    for kind in [operator_kind::REST, operator_kind::DISABLE] {
        let r = rig.request(kind);
        assert_eq!(
            (r.accepted, r.reason, r.state),
            (
                0,
                RejectReason::DeadmanNotHeld.as_u32(),
                SafetyState::Holding.as_u32()
            )
        );
        rig.expect_no_change(100, |_| {});
    }
    // With the dead-man held, rest lowers again (the end of the session).
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    assert_eq!(rig.request(operator_kind::REST).accepted, 1);
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Lowering);
    lower_to_rest(&mut rig);
    assert!(!rig.relay_closed());
    rig.settle();
    assert_eq!(rig.state(), SafetyState::Ready);
}

#[test]
fn a_fault_while_holding_or_lowering_opens_the_relay_at_once() {
    for rest in [false, true] {
        let mut rig = Rig::new();
        rig.enable();
        if rest {
            assert_eq!(rig.request(operator_kind::REST).accepted, 1);
        } else {
            rig.buttons &= !input_bits::DEADMAN_HELD;
        }
        rig.cycles(2);
        let held = if rest {
            SafetyState::Lowering
        } else {
            SafetyState::Holding
        };
        assert_eq!(rig.state(), held);
        rig.buttons |= input_bits::ESTOP_PRESSED;
        let out = rig.cycle();
        assert_eq!(out.status.state, SafetyState::Fault.as_u32(), "{held}");
        assert_eq!(out.status.fault, FaultCode::EstopPressed.as_u32());
        assert_eq!(out.outputs.relay_close, 0, "{held}: category 0");
    }
}

#[test]
fn a_slow_stop_is_held_at_the_longest_stop_time_and_judged_for_standstill() {
    let mut rig = Rig::new();
    rig.enable();
    let v0 = robot().joints[1].limits.therapy_speed;
    let dt = PERIOD as f64 * 1e-9;
    for _ in 0..30 {
        rig.q[1] += v0 * dt;
        rig.cycle();
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let mut v = v0;
    let mut cycles = 0u64;
    loop {
        // Falling, but slowly: 0.5 % per cycle.
        v *= 0.995;
        rig.q[1] += v * dt;
        let out = rig.cycle();
        cycles += 1;
        if out.status.state == SafetyState::Holding.as_u32() {
            assert_eq!(out.outputs.relay_close, 1);
            assert!(out.transition.unwrap().text.contains("longest"));
            break;
        }
        assert_eq!(
            out.status.state,
            SafetyState::Stopping.as_u32(),
            "{:?}",
            out.transition
        );
    }
    assert_eq!(cycles, config().max_stop_ms + 1);
    // Still moving faster than the standstill speed: the hold is lost, a category 1 stop (the
    // arm stops now), which lowers the arm and ends in Fault.
    let k = rig.expect_fault_stop(FaultCode::StandstillLost, 50, |_| {});
    assert!(k <= 20, "{k}");
    rig.complete_fault_stop(FaultCode::StandstillLost, |_| {});
}

#[test]
fn disable_request_stops_and_is_refused_when_not_enabled() {
    let mut rig = Rig::new();
    rig.start();
    let r = rig.request(operator_kind::DISABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::NotEnabled.as_u32())
    );
    rig.enable();
    let r = rig.request(operator_kind::DISABLE);
    assert_eq!((r.accepted, r.state), (1, SafetyState::Stopping.as_u32()));
    assert_eq!(rig.request(operator_kind::DISABLE).accepted, 1);
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!((r.accepted, r.reason), (0, RejectReason::Busy.as_u32()));
    // At rest the stop is complete at once; then the arm is lowered with power on, and only in
    // the rest posture does the relay open.
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Lowering.as_u32());
    assert_eq!(out.outputs.relay_close, 1);
    assert!(lower_to_rest(&mut rig) > 100);
    rig.settle();
    assert_eq!(rig.state(), SafetyState::Ready);
    // The dead-man is still held, yet nothing re-enables by itself.
    rig.expect_no_change(50, |_| {});
}

#[test]
fn reset_refused_while_the_cause_persists_then_reset_and_a_new_enable_are_needed() {
    let mut rig = Rig::new();
    rig.enable();
    rig.buttons |= input_bits::ESTOP_PRESSED;
    assert_eq!(rig.expect_fault(FaultCode::EstopPressed, 1, |_| {}), 1);
    for _ in 0..5 {
        let r = rig.request(operator_kind::RESET);
        assert_eq!(
            (r.accepted, r.reason),
            (0, RejectReason::FaultPersists.as_u32())
        );
        assert_eq!(r.state, SafetyState::Fault.as_u32());
        assert_eq!(r.fault, FaultCode::EstopPressed.as_u32());
        assert_eq!(rig.cycle().outputs.relay_close, 0);
    }
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultLatched.as_u32())
    );
    rig.buttons &= !input_bits::ESTOP_PRESSED;
    rig.cycle();
    // Still latched until the operator resets, though the cause is gone.
    rig.expect_no_change(20, |_| {});
    assert_eq!(rig.state(), SafetyState::Fault);
    let r = rig.request(operator_kind::RESET);
    assert_eq!(
        (r.accepted, r.state, r.fault),
        (1, SafetyState::Ready.as_u32(), 0)
    );
    let tr = rig.cycle().transition.unwrap();
    assert_eq!(
        (tr.from, tr.to, tr.fault),
        (SafetyState::Fault, SafetyState::Ready, FaultCode::None)
    );
    // Ready with the dead-man held: the relay stays open until an enable, which needs the
    // dead-man pressed anew (it was held throughout the fault).
    rig.expect_no_change(50, |_| {});
    assert!(!rig.relay_closed());
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::DeadmanNotPressed.as_u32())
    );
    rig.press();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    assert_eq!(rig.cycle().outputs.relay_close, 1);
}

#[test]
fn requests_that_do_not_apply_are_refused() {
    let mut rig = Rig::new();
    rig.start();
    let r = rig.request(operator_kind::RESET);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::NotInFault.as_u32())
    );
    let r = rig.request(77);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::InvalidRequest.as_u32())
    );
    assert_eq!(rig.state(), SafetyState::Ready);
}

#[test]
fn a_raw_stream_restart_leaves_no_state_of_the_old_stream_in_any_check() {
    let robot = robot();
    let dt = PERIOD as f64 * 1e-9;
    let mut rig = Rig::with_joint_at(0, robot.joints[0].limits.rom_min + 0.05);
    rig.enable();
    // Joint 0 at its top speed, the F/T readings repeating, then one sample that starts every
    // timer and counter: overspeed, currents, encoder against potentiometer, over-force.
    let v = joint_speed(0);
    rig.ft_frozen = Some(rig.samples.raw.ft);
    for _ in 0..50 {
        rig.q[0] += v * dt;
        rig.cycle();
    }
    rig.q[0] += 1.3 * config().overspeed_factor * v * dt;
    rig.pot_offset[4] = 0.2;
    let limit = |j: usize| robot.joints[j].actuator.current_limit_a;
    rig.cycle_with(|s| {
        s.raw.current_measured_a[2] = 1.5 * limit(2);
        s.raw.amp_enabled_out &= !(1 << 3);
        s.raw.current_measured_a[3] = 0.5 * limit(3);
        s.raw.ft[1][0] = 200.0;
    });
    assert_eq!(
        rig.sup.monitor.stream_parts_in_use(),
        [
            "previous",
            "ring",
            "encoder_pot",
            "speed",
            "stuck",
            "currents",
            "force",
            "collision",
            "soft"
        ]
    );
    rig.sup.monitor.restart_stream();
    assert_eq!(
        rig.sup.monitor.stream_parts_in_use(),
        Vec::<&str>::new(),
        "state of the old stream survived its restart"
    );
    assert!(!rig.sup.monitor.referenced());
}

#[test]
fn a_restarted_io_with_reset_counters_is_judged_against_its_own_samples_only() {
    let mut rig = Rig::new();
    rig.start();
    let rpc = robot().joints[2].rad_per_count();
    // The new io's counters start elsewhere: 5000 counts are an encoder jump within one stream
    // (see `status_is_filled_from_every_stream`), not across a restart.
    rig.samples.raw.header.instance = 30;
    rig.seqs[0] = 0;
    rig.count_offset[2] = 5000;
    for _ in 0..2 * config().reference_samples {
        rig.cycle();
        assert!(
            !rig.sup.monitor.fails().has(FaultCode::EncoderJump),
            "the old stream's counts were the baseline of the new one"
        );
        assert_ne!(rig.state(), SafetyState::Fault);
    }
    // The coarse reference was taken again from the new stream: the position is the true one,
    // not 5000 counts off.
    assert!(rig.sup.monitor.referenced());
    let error = rig.sup.monitor.position()[2] - rig.q[2];
    assert!(error.abs() < 100.0 * rpc, "position off by {error} rad");
}

#[test]
fn a_restart_while_ready_never_enables_and_while_enabled_is_a_fault() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.samples.est.header.instance = 20;
    rig.seqs[1] = 0;
    rig.expect_no_change(100, |_| {});
    assert_eq!(rig.state(), SafetyState::Ready);
    assert!(!rig.relay_closed());

    for service in 0..3 {
        let mut rig = Rig::new();
        rig.enable();
        match service {
            0 => rig.samples.raw.header.instance = 30,
            1 => rig.samples.est.header.instance = 30,
            _ => rig.samples.cmd.header.instance = 30,
        }
        rig.seqs[service] = 0;
        assert_eq!(rig.expect_fault(FaultCode::ServiceRestarted, 1, |_| {}), 1);
        assert_eq!(rig.last.unwrap().status.fault_value, service as f64);
    }
}

#[test]
fn watchdog_toggles_every_5_ms_in_every_state() {
    let mut rig = Rig::new();
    let mut levels = Vec::new();
    // Off, Ready, Enabled, Fault.
    for _ in 0..30 {
        levels.push(rig.cycle().outputs.watchdog_level);
    }
    rig.enable();
    for _ in 0..30 {
        levels.push(rig.cycle().outputs.watchdog_level);
    }
    rig.buttons |= input_bits::ESTOP_PRESSED;
    for _ in 0..30 {
        levels.push(rig.cycle().outputs.watchdog_level);
    }
    assert_eq!(rig.state(), SafetyState::Fault);
    let all: Vec<u32> = levels;
    // Within each block of 30 cycles: edges exactly 5 cycles apart.
    for block in all.chunks(30) {
        let edges: Vec<usize> = (1..block.len())
            .filter(|&k| block[k] != block[k - 1])
            .collect();
        assert!(edges.len() >= 5, "{block:?}");
        for w in edges.windows(2) {
            assert_eq!(w[1] - w[0], 5, "{block:?}");
        }
        assert!(block.iter().all(|&l| l <= 1));
    }
}

#[test]
fn status_is_filled_from_every_stream() {
    let mut rig = Rig::new();
    rig.buttons = input_bits::DEADMAN_HELD;
    let out = rig.cycles(30);
    let s = out.status;
    assert_eq!(s.header.t_ns, rig.t);
    assert_eq!(s.header.instance, 99);
    assert_eq!(s.header.seq, 29);
    assert_eq!(s.header.source_seq, rig.samples.raw.header.seq);
    assert_eq!(
        s.last_seq[ServiceId::Io.as_u32() as usize],
        rig.samples.raw.header.seq
    );
    assert_eq!(
        s.last_seq[ServiceId::Estimator.as_u32() as usize],
        rig.samples.est.header.seq
    );
    assert_eq!(
        s.last_seq[ServiceId::Controller.as_u32() as usize],
        rig.samples.cmd.header.seq
    );
    assert_eq!(s.inputs, input_bits::DEADMAN_HELD);
    assert_eq!(s.fault, 0);
    assert_eq!(s.fault_joint, NO_JOINT);
    assert_eq!(s.services_alive, 0b111);
    // A fault names its joint, value and time.
    rig.count_offset[2] = 5000;
    rig.expect_fault(FaultCode::EncoderJump, 1, |_| {});
    let s = rig.last.unwrap().status;
    assert_eq!(s.fault_joint, 2);
    assert_eq!(s.fault_value, 5000.0);
    assert_eq!(s.fault_t_ns, rig.t);
    assert_eq!(s.state, SafetyState::Fault.as_u32());
    let text = rig.last.unwrap().transition.unwrap().to_string();
    assert!(
        text.contains("encoder_jump") && text.contains("joint 2"),
        "{text}"
    );
}

// ---------------------------------------------------------------------------------------------
// Each check fires on its signature (from Enabled, relay open in the same output)

#[test]
fn estop_is_category_0_in_one_cycle_in_every_state() {
    let mut rig = Rig::new();
    rig.enable();
    rig.buttons |= input_bits::ESTOP_PRESSED;
    assert_eq!(rig.expect_fault(FaultCode::EstopPressed, 1, |_| {}), 1);
    // Latches when the relay is open as well (Ready).
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::ESTOP_PRESSED;
    rig.expect_fault(FaultCode::EstopPressed, 1, |_| {});
}

#[test]
fn watchdog_tripped_is_a_fault_only_while_the_relay_is_commanded_closed() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::WATCHDOG_TRIPPED | input_bits::DEADMAN_HELD;
    rig.expect_off_blocked(50, RejectReason::ServicesNotReady, |_| {});
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::ServicesNotReady.as_u32())
    );
    rig.buttons &= !input_bits::WATCHDOG_TRIPPED;
    rig.enable();
    rig.buttons |= input_bits::WATCHDOG_TRIPPED;
    assert_eq!(rig.expect_fault(FaultCode::WatchdogTripped, 1, |_| {}), 1);
}

#[test]
fn welded_relay_latches_in_ready_and_can_never_be_reset() {
    let mut rig = Rig::new();
    rig.start();
    rig.relay_feedback_forced = Some(true);
    let k = rig.expect_fault(FaultCode::RelayWelded, 60, |_| {});
    assert_eq!(k as u64, config().relay_feedback_ms + 1);
    // The contacts open again: the fault stays (hardware must be repaired).
    rig.relay_feedback_forced = None;
    rig.cycles(100);
    let r = rig.request(operator_kind::RESET);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
    // A relay that takes a few cycles to drop out is not welded.
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(rig.request(operator_kind::DISABLE).accepted, 1);
    rig.cycle();
    lower_to_rest(&mut rig);
    rig.settle();
    assert_eq!(rig.state(), SafetyState::Ready);
    rig.relay_feedback_forced = Some(true);
    rig.cycles(10);
    rig.relay_feedback_forced = None;
    rig.expect_no_change(100, |_| {});
}

#[test]
fn relay_that_does_not_close_is_a_fault() {
    let mut rig = Rig::new();
    rig.enable();
    rig.relay_feedback_forced = Some(false);
    let k = rig.expect_fault(FaultCode::RelayNotClosing, 60, |_| {});
    assert_eq!(k as u64, config().relay_feedback_ms + 1);
}

#[test]
fn amplifier_fault_input() {
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(
        rig.expect_fault(FaultCode::AmplifierFault, 1, |s| s.raw.amp_fault = 0b100),
        1
    );
    assert_eq!(rig.last.unwrap().status.fault_joint, 2);
    // Bits beyond the robot's joints mean nothing.
    let mut rig = Rig::new();
    rig.enable();
    rig.expect_no_change(20, |s| s.raw.amp_fault = 1 << 7);
}

fn set_pot_code(raw: &mut RawSensors, j: usize, code: u32) {
    raw.pot_adc[j] = code;
    raw.q_pot[j] = robot().joints[j].pot_code_to_position(f64::from(code));
}

#[test]
fn potentiometer_at_a_rail_open_or_shorted() {
    for (j, code) in [
        (0, 0),
        (1, 3),
        (2, u32::from(u16::MAX)),
        (3, u32::from(u16::MAX) - 100),
    ] {
        let mut rig = Rig::new();
        rig.enable();
        assert_eq!(
            rig.expect_fault(FaultCode::PotRail, 1, |s| set_pot_code(&mut s.raw, j, code)),
            1
        );
        assert_eq!(rig.last.unwrap().status.fault_joint, j as u32);
    }
    // Sensor faults latch in Off too.
    let mut rig = Rig::new();
    rig.cycles(3);
    rig.expect_fault(FaultCode::PotRail, 1, |s| set_pot_code(&mut s.raw, 1, 0));
}

#[test]
fn range_of_motion_hard_limit_from_the_potentiometer() {
    let robot = robot();
    let margins = config().hard_limit_margin(robot);
    let dt = PERIOD as f64 * 1e-9;
    for (j, (joint, &margin)) in robot.joints.iter().zip(margins.iter()).enumerate() {
        let mut rig = Rig::new();
        rig.enable();
        let l = joint.limits;
        let sigma = joint.pot.noise_std_rad;
        let step = 0.5 * joint_speed(j) * dt;
        // Up to the edge of the ROM, and held there for a second: pot noise must not trip it.
        while rig.q[j] < l.rom_max {
            rig.q[j] = (rig.q[j] + step).min(l.rom_max);
            rig.cycle();
            assert_eq!(
                rig.state(),
                SafetyState::Enabled,
                "joint {j} at {}",
                rig.q[j]
            );
        }
        rig.expect_no_change(1000, |_| {});
        // On beyond it: the fault comes once the potentiometer reads beyond ROM + margin.
        let hard = l.rom_max + margin;
        loop {
            rig.q[j] += step;
            let out = rig.cycle();
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(out.status.fault, FaultCode::RangeOfMotion.as_u32());
                assert_eq!(out.outputs.relay_close, 0);
                assert!(out.status.fault_value > hard);
                assert!(
                    rig.q[j] > hard - 4.0 * sigma,
                    "joint {j} tripped early at {}",
                    rig.q[j]
                );
                break;
            }
            // Pot lag (5 ms) and noise: within a few cycles past the limit.
            assert!(
                rig.q[j] < hard + 10.0 * step + 4.0 * sigma,
                "joint {j} not tripped at {}",
                rig.q[j]
            );
        }
    }
    // Not latched while the relay is open (the unpowered arm moved by hand), but enable refused.
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    let l = robot.joints[0].limits;
    let target = l.rom_min - 2.0 * margins[0];
    while rig.q[0] > target {
        rig.q[0] = (rig.q[0] - 0.5 * joint_speed(0) * dt).max(target);
        rig.cycle();
        assert_ne!(rig.state(), SafetyState::Fault);
    }
    rig.expect_no_change(20, |_| {});
    assert_ne!(
        rig.last.unwrap().status.failing_checks & FaultCode::RangeOfMotion.check_bit(),
        0
    );
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
}

#[test]
fn overspeed_confirmed_by_the_potentiometer_within_5_ms() {
    let robot = robot();
    let dt = PERIOD as f64 * 1e-9;
    for j in 0..robot.dof() {
        let mut rig = Rig::with_joint_at(j, robot.joints[j].limits.rom_min + 0.05);
        rig.enable();
        // At the robot's own top speed for 100 ms: no fault.
        let v = joint_speed(j);
        for _ in 0..100 {
            rig.q[j] += v * dt;
            rig.cycle();
        }
        assert_eq!(
            rig.state(),
            SafetyState::Enabled,
            "joint {j} at its top speed"
        );
        // 30 % over the hard limit: Cat 0 within the 5 ms budget (4 cycles, then power off).
        let mut k = 0;
        loop {
            rig.q[j] += 1.3 * config().overspeed_factor * v * dt;
            let out = rig.cycle();
            k += 1;
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(out.status.fault, FaultCode::Overspeed.as_u32(), "joint {j}");
                assert_eq!(out.status.fault_joint, j as u32);
                assert_eq!(out.outputs.relay_close, 0);
                break;
            }
            assert!(k < 4, "joint {j}: no overspeed fault");
        }
        assert_eq!(k as u64, config().overspeed_cycles);
    }
    // The encoder alone (the potentiometer does not move): not an overspeed; the encoder/pot
    // check catches it instead.
    let mut rig = Rig::new();
    rig.enable();
    let rpc = robot.joints[0].rad_per_count();
    let per_cycle = (1.5 * joint_speed(0) * dt / rpc) as i64;
    let mut offset = 0;
    let cycles = rig.expect_fault(FaultCode::EncoderPotMismatch, 100, |s| {
        offset += per_cycle;
        s.raw.encoder_counts[0] += offset;
        s.raw.q_encoder_rel[0] = s.raw.encoder_counts[0] as f64 * rpc;
    });
    assert!(cycles > 10);
}

#[test]
fn encoder_jump() {
    let mut rig = Rig::new();
    rig.enable();
    let allowed = config().encoder_jump_speed_factor * joint_speed(0) * 1e-3
        / robot().joints[0].rad_per_count();
    rig.count_offset[0] = (allowed * 1.5) as i64;
    assert_eq!(rig.expect_fault(FaultCode::EncoderJump, 1, |_| {}), 1);
    // Latches in Ready as well.
    let mut rig = Rig::new();
    rig.start();
    rig.count_offset[3] = -(allowed * 1.5) as i64;
    rig.expect_fault(FaultCode::EncoderJump, 1, |_| {});
}

#[test]
fn encoder_pot_mismatch_after_10_ms() {
    let robot = robot();
    let tolerances = config().enc_pot_tolerance(robot);
    // A potentiometer offset of 70 % of the tolerance: no fault.
    let mut rig = Rig::new();
    rig.enable();
    rig.pot_offset[2] = 0.7 * tolerances[2];
    rig.expect_no_change(500, |_| {});
    // Twice the tolerance: fault once it has lasted 10 ms (plus the pot's lag to get there).
    let mut rig = Rig::new();
    rig.enable();
    rig.pot_offset[2] = 2.0 * tolerances[2];
    let k = rig.expect_fault(FaultCode::EncoderPotMismatch, 19, |_| {});
    assert!(k as u64 > config().enc_pot_persist_ms, "{k}");
    assert_eq!(rig.last.unwrap().status.fault_joint, 2);
    // Lost counts (slow drift of the encoder) latch as well.
    let mut rig = Rig::new();
    rig.enable();
    let step = (0.5 * tolerances[0] / robot.joints[0].rad_per_count() / 100.0) as i64;
    let mut drift = 0;
    rig.expect_fault(FaultCode::EncoderPotMismatch, 400, |s| {
        drift += step;
        s.raw.encoder_counts[0] += drift;
        s.raw.q_encoder_rel[0] = s.raw.encoder_counts[0] as f64 * robot.joints[0].rad_per_count();
    });
}

#[test]
fn estimator_verdict_and_lost_reference() {
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(
        rig.expect_fault(FaultCode::EstimatorVerdict, 1, |s| s.est.joint_ok &= !0b10),
        1
    );
    assert_eq!(rig.last.unwrap().status.fault_joint, 1);
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(
        rig.expect_fault(FaultCode::EstimatorVerdict, 1, |s| s.est.referenced = 0),
        1
    );
}

#[test]
fn overcurrent_after_5_ms_and_not_at_the_limit() {
    let mut rig = Rig::new();
    rig.enable();
    let limit = robot().joints[0].actuator.current_limit_a;
    rig.command_current[0] = limit;
    rig.expect_no_change(200, |_| {});
    rig.current_offset[0] = 0.5 * limit;
    let k = rig.expect_fault(FaultCode::Overcurrent, 19, |_| {});
    assert_eq!(k as u64, config().overcurrent_ms + 1);
}

#[test]
fn current_while_disabled_latches_in_ready() {
    let mut rig = Rig::new();
    rig.start();
    let limit = robot().joints[2].actuator.current_limit_a;
    rig.current_offset[2] = 0.5 * config().current_while_disabled_fraction * limit;
    rig.expect_no_change(200, |_| {});
    rig.current_offset[2] = 0.3 * limit;
    let k = rig.expect_fault(FaultCode::CurrentWhileDisabled, 19, |_| {});
    assert_eq!(k as u64, config().current_while_disabled_ms + 1);
}

#[test]
fn current_not_tracking_the_setpoint() {
    let mut rig = Rig::new();
    rig.enable();
    let limit = robot().joints[1].actuator.current_limit_a;
    rig.command_current[1] = 0.4 * limit;
    rig.expect_no_change(100, |_| {});
    rig.current_offset[1] = -0.5 * limit;
    let k = rig.expect_fault(FaultCode::CurrentNotTracking, 19, |_| {});
    assert_eq!(k as u64, config().tracking_error_ms + 1);
}

#[test]
fn three_deadline_misses_in_a_row() {
    let mut rig = Rig::new();
    rig.enable();
    // Two in a row, then a good cycle: no fault from the run length.
    for _ in 0..3 {
        rig.cycle_with(|s| s.raw.io_flags = io_flag_bits::COMMAND_MISSED);
        rig.cycle_with(|s| s.raw.io_flags = io_flag_bits::COMMAND_REJECTED);
        rig.cycle();
    }
    assert_eq!(rig.state(), SafetyState::Enabled);
    let mut rig = Rig::new();
    rig.enable();
    // Commands still arrive, only late: a category 1 stop (if they stop, controller_stale is
    // category 0).
    let k = rig.expect_fault_stop(FaultCode::DeadlineMisses, 5, |s| {
        s.raw.io_flags = io_flag_bits::COMMAND_MISSED
    });
    assert_eq!(k, 3);
    rig.complete_fault_stop(FaultCode::DeadlineMisses, |s| {
        s.raw.io_flags = io_flag_bits::COMMAND_MISSED
    });
    // During the stop the commands stop altogether: category 0 at once.
    let mut rig = Rig::new();
    rig.enable();
    rig.expect_fault_stop(FaultCode::DeadlineMisses, 5, |s| {
        s.raw.io_flags = io_flag_bits::COMMAND_MISSED
    });
    rig.produce_cmd = false;
    rig.expect_fault(FaultCode::ControllerStale, 50, |_| {});
    assert_eq!(
        rig.last.unwrap().transition.unwrap().text,
        "category 0 during the category 1 stop for deadline_misses"
    );
}

#[test]
fn deadline_miss_rate_over_2_percent_in_one_second() {
    // 1 % of cycles: never.
    let mut rig = Rig::new();
    rig.enable();
    let mut k = 0u64;
    rig.expect_no_change(3000, |s| {
        k += 1;
        if k.is_multiple_of(100) {
            s.raw.io_flags = io_flag_bits::COMMAND_MISSED;
        }
    });
    // 10 % of cycles: on the 21st miss within the window.
    let mut rig = Rig::new();
    rig.enable();
    let mut k = 0u64;
    let cycles = rig.expect_fault_stop(FaultCode::DeadlineMisses, 1000, |s| {
        k += 1;
        if k.is_multiple_of(10) {
            s.raw.io_flags = io_flag_bits::COMMAND_MISSED;
        }
    });
    assert_eq!(cycles, 210);
    // Misses while Ready do not latch, but refuse enable until the window is clean.
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.expect_off_blocked(10, RejectReason::FaultPersists, |s| {
        s.raw.io_flags = io_flag_bits::COMMAND_MISSED
    });
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
    // One clean cycle: the run is broken and 10 misses are 1 % of the window: enable works.
    rig.cycle();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
}

#[test]
fn invalid_values_in_any_sample() {
    type Tamper = fn(&mut Samples);
    let cases: &[(FaultCode, Tamper)] = &[
        (FaultCode::InvalidSample, |s| {
            s.raw.q_encoder_rel[0] = f64::NAN
        }),
        (FaultCode::InvalidSample, |s| s.raw.q_pot[1] = f64::INFINITY),
        (FaultCode::InvalidSample, |s| {
            s.raw.current_measured_a[2] = f64::NAN
        }),
        (FaultCode::InvalidSample, |s| {
            s.raw.current_measured_a[2] = 1e6
        }),
        (FaultCode::InvalidSample, |s| {
            s.raw.current_out_a[3] = f64::NEG_INFINITY
        }),
        (FaultCode::InvalidSample, |s| s.raw.ft[0][2] = f64::NAN),
        (FaultCode::InvalidSample, |s| s.raw.ft[1][0] = 1e9),
        (FaultCode::InvalidSample, |s| s.raw.n_joints = 3),
        (FaultCode::InvalidSample, |s| s.raw.n_ft = 0),
        (FaultCode::InvalidSample, |s| s.raw.pot_adc[0] = u32::MAX),
        // io's SI values disagree with its own counts and codes.
        (FaultCode::InvalidSample, |s| s.raw.q_pot[0] += 0.01),
        (FaultCode::InvalidSample, |s| s.raw.q_encoder_rel[3] -= 0.01),
        (FaultCode::InvalidSample, |s| s.est.q[0] = f64::NAN),
        (FaultCode::InvalidSample, |s| s.est.qd[1] = f64::INFINITY),
        (FaultCode::InvalidSample, |s| s.est.qd[1] = 1e3),
        (FaultCode::InvalidSample, |s| s.est.q[2] = 100.0),
        (FaultCode::InvalidSample, |s| s.est.end_point[1] = f64::NAN),
        (FaultCode::InvalidSample, |s| s.est.n_joints = 5),
        (FaultCode::CommandInvalid, |s| s.cmd.current_a[0] = f64::NAN),
        (FaultCode::CommandInvalid, |s| s.cmd.current_a[2] = 3.01),
        (FaultCode::CommandInvalid, |s| s.cmd.current_a[1] = -10.5),
        (FaultCode::CommandInvalid, |s| {
            s.cmd.torque_nm[3] = f64::INFINITY
        }),
        (FaultCode::CommandInvalid, |s| s.cmd.q_ref[3] = f64::NAN),
        (FaultCode::CommandInvalid, |s| s.cmd.n_joints = 8),
        (FaultCode::CommandInvalid, |s| s.cmd.mode = 42),
    ];
    for (k, (code, tamper)) in cases.iter().enumerate() {
        let mut rig = Rig::new();
        rig.enable();
        let cycles = rig.expect_fault(*code, 1, tamper);
        assert_eq!(cycles, 1, "case {k}");
    }
    // Values beyond the active joints are not looked at; an unreferenced estimate's q is not
    // either (it is declared invalid until referencing is done).
    let mut rig = Rig::new();
    rig.enable();
    rig.expect_no_change(10, |s| {
        s.cmd.current_a[7] = f64::NAN;
        s.raw.q_pot[6] = f64::NAN;
        s.est.qd[5] = f64::INFINITY;
    });
    let mut rig = Rig::new();
    rig.expect_no_change(50, |s| {
        s.est.referenced = 0;
        s.est.q = [f64::NAN; MAX_JOINTS];
    });
}

#[test]
fn stale_streams_are_detected_after_max_stale_cycles() {
    let max = config().max_stale_cycles as usize;
    for (stream, code) in [
        (0, FaultCode::IoStale),
        (1, FaultCode::EstimatorStale),
        (2, FaultCode::ControllerStale),
    ] {
        let set = |rig: &mut Rig, on: bool| match stream {
            0 => rig.produce_raw = on,
            1 => rig.produce_est = on,
            _ => rig.produce_cmd = on,
        };
        // A gap of max_stale_cycles samples is tolerated, repeatedly.
        let mut rig = Rig::new();
        rig.enable();
        for _ in 0..5 {
            set(&mut rig, false);
            rig.cycles(max);
            set(&mut rig, true);
            rig.cycles(10);
            assert_eq!(rig.state(), SafetyState::Enabled, "{code}");
        }
        // One more is a fault, in the cycle after max_stale_cycles missing samples.
        set(&mut rig, false);
        assert_eq!(rig.expect_fault(code, 10, |_| {}), max + 1);
    }
}

#[test]
fn frozen_sequence_with_advancing_time_is_stale() {
    let mut rig = Rig::new();
    rig.enable();
    let seq = rig.samples.cmd.header.seq + 1;
    let k = rig.expect_fault(FaultCode::ControllerStale, 10, |s| s.cmd.header.seq = seq);
    assert_eq!(k as u64, config().max_stale_cycles + 2);
}

#[test]
fn replayed_reordered_and_future_samples() {
    // One replayed raw sample is dropped without a fault.
    let mut rig = Rig::new();
    rig.enable();
    let old = rig.samples.raw;
    rig.cycles(5);
    rig.cycle_with(|s| s.raw = old);
    rig.expect_no_change(20, |_| {});
    // Three in a row latch a sequence fault.
    let mut rig = Rig::new();
    rig.enable();
    let mut old = rig.samples.raw;
    old.header.seq -= 5;
    let mut k = 0;
    let cycles = rig.expect_fault(FaultCode::SequenceFault, 5, |s| {
        let mut o = old;
        o.header.seq += k;
        k += 1;
        s.raw = o;
    });
    assert_eq!(cycles, 3);
    // Samples from the future (more than one cycle ahead).
    let mut rig = Rig::new();
    rig.enable();
    rig.cycle_with(|s| s.est.header.t_ns += PERIOD);
    assert_eq!(
        rig.state(),
        SafetyState::Enabled,
        "one cycle ahead is tolerated"
    );
    let cycles = rig.expect_fault(FaultCode::SequenceFault, 5, |s| {
        s.cmd.header.t_ns += 10 * PERIOD
    });
    assert_eq!(cycles, 3);
    // Time going backwards within one instance.
    let mut rig = Rig::new();
    rig.enable();
    let cycles = rig.expect_fault(FaultCode::SequenceFault, 5, |s| {
        s.est.header.t_ns -= 50 * PERIOD
    });
    assert_eq!(cycles, 3);
}

#[test]
fn supervisor_time_not_advancing_is_a_fault() {
    let mut rig = Rig::new();
    rig.enable();
    let inputs = SupervisorInputs {
        raw: Some(&rig.samples.raw),
        estimate: Some(&rig.samples.est),
        command: Some(&rig.samples.cmd),
        recorder: None,
    };
    let out = rig.sup.step(&inputs, rig.t);
    assert_eq!(out.status.fault, FaultCode::ClockStale.as_u32());
    assert_eq!(out.outputs.relay_close, 0);
}

// ---------------------------------------------------------------------------------------------
// Normal operation never trips a check

#[test]
fn therapy_speed_motion_with_noise_and_currents_never_trips() {
    let robot = robot();
    let mut rig = Rig::new();
    rig.enable();
    let dt = PERIOD as f64 * 1e-9;
    let centre = rig.q;
    let mut amp = [0.0; MAX_JOINTS];
    let mut omega = [0.0; MAX_JOINTS];
    for (j, joint) in robot.joints.iter().enumerate() {
        amp[j] = 0.4 * (joint.limits.rom_max - joint.limits.rom_min);
        omega[j] = joint.limits.therapy_speed / amp[j];
    }
    for k in 0..10_000u64 {
        let t = k as f64 * dt;
        for j in 0..robot.dof() {
            rig.q[j] = centre[j] + amp[j] * (omega[j] * t).sin();
            // A smooth controller current of up to 60 % of the limit.
            rig.command_current[j] =
                0.6 * robot.joints[j].actuator.current_limit_a * (omega[j] * t).cos();
        }
        let out = rig.cycle();
        assert_eq!(
            out.status.state,
            SafetyState::Enabled.as_u32(),
            "cycle {k}: {:?}",
            out.transition
        );
        assert_eq!(out.status.failing_checks, 0, "cycle {k}");
    }
}

#[test]
fn top_speed_reversals_never_trip_the_encoder_pot_check() {
    // Back-and-forth at the robot's own top speed with sudden reversals: the pot lag is largest.
    let robot = robot();
    let mut rig = Rig::new();
    rig.enable();
    let dt = PERIOD as f64 * 1e-9;
    for k in 0..3000u64 {
        let dir = if (k / 200) % 2 == 0 { 1.0 } else { -1.0 };
        for j in 0..robot.dof() {
            rig.q[j] += dir * robot.joints[j].limits.max_speed * dt;
        }
        let out = rig.cycle();
        assert_eq!(
            out.status.failing_checks, 0,
            "cycle {k}: {:?}",
            out.transition
        );
    }
}

#[test]
fn time_base_going_back_latches_then_recovers_after_reset() {
    let mut rig = Rig::new();
    rig.enable();
    // The simulated plant restarted its clock; every producer copies the new times.
    rig.t = 2 * PERIOD;
    let out = rig.cycle();
    assert_eq!(out.status.fault, FaultCode::ClockStale.as_u32());
    assert_eq!(out.outputs.relay_close, 0);
    rig.cycles(30);
    assert_eq!(rig.last.unwrap().status.failing_checks, 0);
    // The raw stream restarted: the arm must be seen still for the settle time first.
    let r = rig.request(operator_kind::RESET);
    assert_eq!(r.reason, RejectReason::JointMoving.as_u32(), "{r:?}");
    rig.settle();
    let r = rig.request(operator_kind::RESET);
    assert_eq!(r.accepted, 1, "{r:?}");
    rig.cycles(30);
    assert_eq!(rig.state(), SafetyState::Ready);
    assert!(!rig.relay_closed());
}

#[test]
fn cycles_the_supervisor_itself_missed_while_enabled_are_a_fault() {
    let mut rig = Rig::new();
    rig.enable();
    // Frozen (SIGSTOP) for 20 cycles: every producer kept going, so the inputs it finds on
    // waking are fresh, but nothing was checked in between.
    rig.t += 20 * PERIOD;
    let out = rig.cycle();
    assert_eq!(out.status.fault, FaultCode::ClockStale.as_u32());
    assert_eq!(out.outputs.relay_close, 0);
}

#[test]
fn a_gap_in_the_supervisors_own_cycles_while_ready_is_no_fault() {
    let mut rig = Rig::new();
    rig.start();
    assert_eq!(rig.state(), SafetyState::Ready);
    rig.t += 20 * PERIOD;
    rig.cycles(5);
    assert_eq!(rig.state(), SafetyState::Ready);
}

mod catalogue;
mod cycle_loop;
mod limits;
mod process;
mod properties;

impl Rig {
    /// A rig whose supervisor starts from `restored` (what its previous instance left).
    fn restored(restored: RestoredState) -> Rig {
        let mut rig = Rig::new();
        let soft_rom = exo_config::ControllerConfig::default().patient_soft_rom(rig.robot);
        rig.sup = Supervisor::new(
            rig.robot,
            &patient(),
            &rig_config(),
            &soft_rom,
            PERIOD,
            99,
            &restored,
        );
        rig
    }

    /// Asserts that the supervisor is in Fault with `code` and refuses a plain enable with the
    /// dead-man held; lets every stream become fresh and the arm settle.
    fn assert_fault_refusing_enable(&mut self, code: FaultCode) {
        self.buttons |= input_bits::DEADMAN_HELD;
        for _ in 0..config().settle_ms + 100 {
            let out = self.cycle();
            assert_eq!(out.status.state, SafetyState::Fault.as_u32());
            assert_eq!(out.status.fault, code.as_u32());
            assert_eq!(out.outputs.relay_close, 0);
        }
        let r = self.request(operator_kind::ENABLE);
        assert_eq!(
            (r.accepted, r.reason),
            (0, RejectReason::FaultLatched.as_u32())
        );
        assert_eq!(self.cycle().outputs.relay_close, 0);
    }

    /// An accepted reset: returns the watchdog reset line of the following cycles.
    fn reset_and_watch_the_reset_line(&mut self, cycles: usize) -> Vec<u32> {
        let r = self.request(operator_kind::RESET);
        assert_eq!(r.accepted, 1, "{r:?}");
        (0..cycles)
            .map(|_| self.cycle().outputs.watchdog_reset)
            .collect()
    }
}

/// What a previous supervisor persisted in `state`, without a fault.
pub(crate) fn persisted(state: SafetyState) -> RestoredState {
    RestoredState::Persisted(PersistedState {
        state,
        fault: FaultCode::None,
        fault_joint: NO_JOINT,
        fault_value: 0.0,
        fault_t_ns: 0,
    })
}

#[test]
fn a_supervisor_that_ended_with_the_relay_closed_restarts_in_fault() {
    // Every state with the relay closed: a hold or a lowering too (the watchdog opened the
    // relay when that supervisor ended; nothing says where the arm is now).
    for state in [
        SafetyState::Enabled,
        SafetyState::Stopping,
        SafetyState::Holding,
        SafetyState::Lowering,
    ] {
        let mut rig = Rig::restored(persisted(state));
        assert_eq!(rig.sup.state(), SafetyState::Fault);
        let first = rig.cycle();
        let tr = first.transition.expect("the restored fault is reported");
        assert_eq!(
            (tr.from, tr.to, tr.fault),
            (
                SafetyState::Off,
                SafetyState::Fault,
                FaultCode::SupervisorRestarted
            )
        );
        assert_eq!(first.status.fault_value, f64::from(state.as_u32()));
        assert_eq!(first.outputs.relay_close, 0);
        rig.assert_fault_refusing_enable(FaultCode::SupervisorRestarted);
        // Reset, then a fresh enable with the dead-man held: accepted.
        let line = rig.reset_and_watch_the_reset_line(10);
        assert_eq!(line, [1, 1, 1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(rig.state(), SafetyState::Ready);
        rig.enable();
        assert_eq!(rig.sup.persisted().state, SafetyState::Enabled);
    }
}

#[test]
fn an_untrusted_state_file_starts_in_fault_state_file_invalid_until_reset() {
    for problem in [
        StateFileProblem::Missing,
        StateFileProblem::Unreadable,
        StateFileProblem::Malformed,
        StateFileProblem::Inconsistent,
    ] {
        let mut rig = Rig::restored(RestoredState::Invalid(problem));
        let first = rig.cycle();
        assert_eq!(first.status.state, SafetyState::Fault.as_u32());
        assert_eq!(first.status.fault_value, problem.value());
        assert_eq!(first.outputs.fault_latch, 1, "the hardware latches it too");
        rig.assert_fault_refusing_enable(FaultCode::StateFileInvalid);
        rig.reset_and_watch_the_reset_line(1);
        rig.enable();
    }
}

#[test]
fn a_persisted_fault_survives_the_restart_and_a_pause_does_not() {
    let mut rig = Rig::restored(RestoredState::Persisted(PersistedState {
        state: SafetyState::Fault,
        fault: FaultCode::PotRail,
        fault_joint: 2,
        fault_value: 4095.0,
        fault_t_ns: 123,
    }));
    rig.assert_fault_refusing_enable(FaultCode::PotRail);
    let st = rig.cycle().status;
    assert_eq!(
        (st.fault_joint, st.fault_value, st.fault_t_ns),
        (2, 4095.0, 123)
    );
    // What it persists is what it restored.
    assert_eq!(rig.sup.persisted().fault, FaultCode::PotRail);
    for state in [SafetyState::Off, SafetyState::Ready] {
        let mut rig = Rig::restored(persisted(state));
        assert_eq!(rig.sup.state(), SafetyState::Off);
        rig.enable();
    }
}

#[test]
fn the_watchdog_restart_latch_at_start_latches_watchdog_tripped_until_reset() {
    // No persisted state (a lost file), but the watchdog latched a trip with power on.
    let mut rig = Rig::restored(RestoredState::FirstStart);
    rig.buttons |= input_bits::WATCHDOG_LATCHED;
    rig.expect_fault(FaultCode::WatchdogTripped, 3, |_| {});
    assert_eq!(rig.last.map(|o| o.status.fault_value), Some(2.0));
    rig.assert_fault_refusing_enable(FaultCode::WatchdogTripped);
    // The reset goes out on the reset line; the watchdog clears its latch after the edge.
    let line = rig.reset_and_watch_the_reset_line(1);
    assert_eq!(line, [1]);
    rig.buttons &= !input_bits::WATCHDOG_LATCHED;
    rig.cycles(5);
    rig.enable();
}

#[test]
fn a_watchdog_latch_that_the_reset_did_not_clear_refuses_enable_and_latches_again() {
    let mut rig = Rig::restored(persisted(SafetyState::Enabled));
    rig.buttons |= input_bits::WATCHDOG_LATCHED;
    rig.assert_fault_refusing_enable(FaultCode::SupervisorRestarted);
    rig.reset_and_watch_the_reset_line(2);
    // Not Ready: the latch still set would refuse an enable, and the status says so.
    assert_eq!(rig.state(), SafetyState::Off);
    assert_eq!(
        rig.last.unwrap().status.enable_blocked,
        RejectReason::ServicesNotReady.as_u32()
    );
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::ServicesNotReady.as_u32())
    );
    let k = rig.expect_fault(FaultCode::WatchdogTripped, 30, |_| {});
    assert_eq!(k + 2, WATCHDOG_RESET_GRACE_CYCLES as usize + 1);
}

#[test]
fn a_supervisor_that_cannot_persist_refuses_enable() {
    let mut rig = Rig::new();
    rig.start();
    assert!(rig.sup.observe(&ShellFact::StateWrite { ok: false }));
    // A later write that succeeds does not undo it: the file may have missed a state.
    rig.sup.observe(&ShellFact::StateWrite { ok: true });
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::ServicesNotReady.as_u32())
    );
}

#[test]
fn the_stop_service_disables_and_refuses_enable_and_reset_without_effect() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let over_stop = |rig: &mut Rig, kind| {
        rig.sup
            .handle_stop_request(&OperatorRequest { kind, _reserved: 0 }, rig.t)
    };
    for kind in [operator_kind::ENABLE, operator_kind::RESET, 0, 99] {
        let r = over_stop(&mut rig, kind);
        assert_eq!(
            (r.accepted, r.reason, r.state),
            (
                0,
                RejectReason::InvalidRequest.as_u32(),
                SafetyState::Ready.as_u32()
            ),
            "kind {kind}"
        );
        assert_eq!(
            rig.cycle().outputs.relay_close,
            0,
            "kind {kind} closed the relay"
        );
    }
    rig.enable();
    let r = over_stop(&mut rig, operator_kind::DISABLE);
    assert_eq!((r.accepted, r.state), (1, SafetyState::Stopping.as_u32()));
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Lowering.as_u32());
    lower_to_rest(&mut rig);
    rig.settle();
    assert_eq!(rig.state(), SafetyState::Ready);
}

// ---------------------------------------------------------------------------------------------
// Category 1 fault stop: its own checks and the dead-man

/// An enabled rig in the compliant hold of a category 1 fault stop for deadline misses (their
/// cause gone again), with the dead-man released.
fn in_fault_hold() -> Rig {
    let mut rig = Rig::new();
    rig.enable();
    rig.expect_fault_stop(FaultCode::DeadlineMisses, 5, |s| {
        s.raw.io_flags = io_flag_bits::COMMAND_MISSED
    });
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycles(10);
    assert_eq!(rig.state(), SafetyState::Holding);
    rig
}

#[test]
fn a_category_0_check_during_the_fault_stop_opens_the_relay_at_once() {
    let mut rig = in_fault_hold();
    rig.buttons |= input_bits::ESTOP_PRESSED;
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Fault.as_u32());
    assert_eq!(out.status.fault, FaultCode::EstopPressed.as_u32());
    assert_eq!(out.outputs.relay_close, 0);
    assert_eq!(
        out.transition.unwrap().text,
        "category 0 during the category 1 stop for deadline_misses"
    );
}

#[test]
fn a_compliant_hold_that_drifts_beyond_its_band_is_category_0() {
    let band = config().fault_hold_max_drift_deg.to_radians();
    let mut rig = in_fault_hold();
    let start = rig.q[1];
    // A spasm moves the compliant hold a few degrees: allowed.
    let dt = PERIOD as f64 * 1e-9;
    while rig.q[1] < start + 0.5 * band {
        rig.q[1] += 0.1 * dt;
        let out = rig.cycle();
        assert_eq!(out.status.state, SafetyState::Holding.as_u32());
    }
    // Further than the band: the hold is lost.
    let mut k = 0;
    loop {
        rig.q[1] += 0.1 * dt;
        k += 1;
        let out = rig.cycle();
        if out.status.state == SafetyState::Fault.as_u32() {
            assert_eq!(out.status.fault, FaultCode::FaultHoldLost.as_u32());
            assert_eq!(out.outputs.relay_close, 0);
            assert!((rig.q[1] - start - band).abs() < 0.01);
            break;
        }
        assert!(k < 10_000);
    }
}

#[test]
fn the_fault_lowering_needs_the_deadman_and_its_release_stops_and_holds_again() {
    let mut rig = in_fault_hold();
    // Held for longer than the shortest hold without the dead-man: no motion.
    rig.cycles(3 * config().fault_hold_min_ms as usize);
    assert_eq!(rig.state(), SafetyState::Holding);
    // Pressed: the lowering begins; let go part of the way down: stop and hold, power on.
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Lowering);
    rig.cycles(100);
    rig.buttons &= !input_bits::DEADMAN_HELD;
    let out = rig.cycle();
    assert_eq!(out.status.state, SafetyState::Stopping.as_u32());
    assert_ne!(out.status.alarms & alarm_bits::FAULT_STOP, 0);
    assert_eq!(out.status.fault, FaultCode::DeadlineMisses.as_u32());
    rig.cycles(10);
    assert_eq!(rig.state(), SafetyState::Holding);
    // A disable changes nothing: the fault stop already ends lowered, with the relay open.
    assert_eq!(rig.request(operator_kind::DISABLE).accepted, 1);
    rig.complete_fault_stop(FaultCode::DeadlineMisses, |_| {});
    // After it, as after any fault: reset (with the arm settled), then enable.
    rig.settle();
    assert_eq!(rig.request(operator_kind::RESET).accepted, 1);
}

#[test]
fn every_check_has_a_latch_priority() {
    // A failing check missing from the list would never latch (the relay would stay closed
    // with it failing): every code a check sets is in it.
    for &code in FaultCode::ALL {
        let not_a_check = matches!(
            code,
            FaultCode::None
                | FaultCode::ForeignPublisher
                | FaultCode::SupervisorRestarted
                | FaultCode::StateFileInvalid
        );
        assert_eq!(LATCH_PRIORITY.contains(&code), !not_a_check, "{code}");
    }
}

#[test]
fn the_fault_latch_line_is_high_exactly_in_fault_so_the_hardware_keeps_every_fault() {
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(rig.cycle().outputs.fault_latch, 0, "enabled: low");
    rig.expect_fault(FaultCode::PotRail, 1, |s| set_pot_code(&mut s.raw, 1, 0));
    assert_eq!(rig.last.map(|o| o.outputs.fault_latch), Some(1));
    for _ in 0..5 {
        assert_eq!(rig.cycle().outputs.fault_latch, 1, "held while in Fault");
    }
    // The reset: the line falls in the output that raises the reset line, so that the
    // safety relay sees the reset edge with the fault line low.
    let r = rig.request(operator_kind::RESET);
    assert_eq!(r.accepted, 1, "{r:?}");
    let out = rig.cycle().outputs;
    assert_eq!((out.fault_latch, out.watchdog_reset), (0, 1));
    // A supervisor restarted in a persisted fault raises it from its first output.
    let mut rig = Rig::restored(RestoredState::Persisted(PersistedState {
        state: SafetyState::Fault,
        fault: FaultCode::PotRail,
        fault_joint: 2,
        fault_value: 4095.0,
        fault_t_ns: 123,
    }));
    assert_eq!(rig.cycle().outputs.fault_latch, 1);
}

#[test]
fn reset_and_enable_are_refused_naming_the_joint_while_the_arm_falls_after_an_estop() {
    let mut rig = Rig::new();
    rig.enable();
    rig.buttons |= input_bits::ESTOP_PRESSED;
    rig.expect_fault(FaultCode::EstopPressed, 1, |_| {});
    rig.buttons &= !input_bits::ESTOP_PRESSED;
    // The unpowered elevation (joint 1) sinks at 20 deg/s for 300 ms, then lies still.
    let dt = PERIOD as f64 * 1e-9;
    let v = -20f64.to_radians();
    for k in 0..300 {
        rig.q[1] += v * dt;
        rig.cycle();
        if k > 20 {
            let r = rig.request(operator_kind::RESET);
            assert_eq!(
                (r.accepted, r.reason, r.joint, r.state),
                (
                    0,
                    RejectReason::JointMoving.as_u32(),
                    1,
                    SafetyState::Fault.as_u32()
                ),
                "cycle {k}"
            );
            assert!((r.value - v).abs() < 0.1 * v.abs(), "speed {}", r.value);
        }
    }
    // Still, but not yet for the settle time: still refused, the joint named.
    rig.cycles(config().settle_ms as usize / 2);
    let r = rig.request(operator_kind::RESET);
    assert_eq!(
        (r.accepted, r.reason, r.joint),
        (0, RejectReason::JointMoving.as_u32(), 1)
    );
    // The smoothed speed lags the encoder by its window (10 ms).
    rig.cycles(config().settle_ms as usize / 2 + 20);
    let r = rig.request(operator_kind::RESET);
    assert_eq!(r.accepted, 1, "{r:?}");
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Ready);
    // Moved again (by hand, relay open): not Ready, and the enable is refused naming it.
    for _ in 0..50 {
        rig.q[1] += v * dt;
        let out = rig.cycle();
        assert_eq!(out.outputs.relay_close, 0);
    }
    let status = rig.last.unwrap().status;
    assert_eq!(status.state, SafetyState::Off.as_u32());
    assert_eq!(
        (status.enable_blocked, status.enable_blocked_joint),
        (RejectReason::JointMoving.as_u32(), 1)
    );
    rig.press();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason, r.joint),
        (0, RejectReason::JointMoving.as_u32(), 1)
    );
    rig.settle();
    assert_eq!(rig.state(), SafetyState::Ready);
    rig.press();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    assert_eq!(rig.cycle().outputs.relay_close, 1);
}

#[test]
fn an_enable_needs_a_fresh_press_not_a_level_held_throughout() {
    // Held from the supervisor's start on: refused until released and held again.
    let mut rig = Rig::new();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.start();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::DeadmanNotPressed.as_u32())
    );
    assert_eq!(rig.cycle().outputs.relay_close, 0);
    assert_eq!(
        rig.state(),
        SafetyState::Ready,
        "the press alone blocks: still Ready"
    );
    rig.press();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    rig.cycle();
    // After a session's end the press held throughout does not enable again.
    assert_eq!(rig.request(operator_kind::REST).accepted, 1);
    rig.cycle();
    lower_to_rest(&mut rig);
    rig.settle();
    assert_eq!(rig.state(), SafetyState::Ready);
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.reason, RejectReason::DeadmanNotPressed.as_u32());
    rig.press();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    // A fault with the dead-man held throughout: reset, then the press is needed again.
    rig.cycle();
    rig.buttons |= input_bits::ESTOP_PRESSED;
    rig.expect_fault(FaultCode::EstopPressed, 1, |_| {});
    rig.buttons &= !input_bits::ESTOP_PRESSED;
    rig.settle();
    assert_eq!(rig.request(operator_kind::RESET).accepted, 1);
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.reason, RejectReason::DeadmanNotPressed.as_u32());
    rig.press();
    assert_eq!(rig.request(operator_kind::ENABLE).accepted, 1);
    assert_eq!(rig.cycle().outputs.relay_close, 1);
}

#[test]
fn a_lowering_or_a_lowering_stop_without_the_deadman_holds_and_nothing_moves() {
    // A rest asked for during a pause's stop, with the dead-man released: refused, the stop
    // ends in a hold.
    let mut rig = Rig::new();
    rig.enable();
    let dt = PERIOD as f64 * 1e-9;
    let v0 = 0.5 * robot().joints[0].limits.therapy_speed;
    for _ in 0..30 {
        rig.q[0] += v0 * dt;
        rig.cycle();
    }
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Stopping);
    let r = rig.request(operator_kind::REST);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::DeadmanNotHeld.as_u32())
    );
    let mut v = v0;
    while rig.state() == SafetyState::Stopping {
        v = (v - v0 / 60.0).max(0.0);
        rig.q[0] += v * dt;
        rig.cycle();
    }
    assert_eq!(rig.state(), SafetyState::Holding);
    // A disable from an enabled arm whose dead-man is let go at once: the stop holds.
    let mut rig = Rig::new();
    rig.enable();
    assert_eq!(rig.request(operator_kind::DISABLE).accepted, 1);
    rig.buttons &= !input_bits::DEADMAN_HELD;
    rig.cycles(5);
    assert_eq!(rig.state(), SafetyState::Holding);
    rig.expect_no_change(200, |_| {});
}
