//! Behaviour of the plant core that the stack and its tests rely on, on the ARMin III robot file
//! with a 170 cm / 70 kg patient.

#![allow(clippy::unwrap_used)] // a panic is how a test fails

use std::path::Path;

use exo_config::PlantConfig;
use ipc_types::requests::{SimRequest, sim_kind};
use ipc_types::{
    AmpOutputs, Header, NO_JOINT, PlantFault, RejectReason, SafetyOutputs, input_bits, truth_bits,
};
use robot_model::{JointVector, MAX_JOINTS, Patient, Robot};

use super::Plant;

const PERIOD: u64 = 1_000_000;
/// Not zero: the core must not assume that plant time starts at 0.
const T0: u64 = 5_000_000_000;
const DEG: f64 = core::f64::consts::PI / 180.0;
const MS: u64 = 1_000_000;

fn armin() -> Robot {
    Robot::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../robots/armin3.toml"
    )))
    .unwrap()
}

fn patient() -> Patient {
    Patient {
        height_m: 1.70,
        mass_kg: 70.0,
    }
}

/// Noise-free sensors, so that signatures can be compared exactly.
fn quiet() -> PlantConfig {
    PlantConfig {
        pot_noise_scale: 0.0,
        current_noise_std_a: 0.0,
        ft_force_noise_std_n: 0.0,
        ft_torque_noise_std_nm: 0.0,
        ..PlantConfig::default()
    }
}

fn new_plant(config: &PlantConfig) -> Plant {
    Plant::new(&armin(), &patient(), config, PERIOD, T0, 1, 77)
}

/// A healthy supervisor's digital outputs: the watchdog line toggles every 5 cycles (100 Hz).
struct Pulser {
    level: u32,
    cycles: u64,
    relay_close: u32,
    half_period_cycles: u64,
    pulsing: bool,
    /// Level of the watchdog's manual reset line.
    reset: u32,
    /// Level of the fault-latch line (high: the supervisor is in Fault).
    fault_latch: u32,
}

impl Pulser {
    fn new() -> Self {
        Self {
            level: 0,
            cycles: 0,
            relay_close: 0,
            half_period_cycles: 5,
            pulsing: true,
            reset: 0,
            fault_latch: 0,
        }
    }

    fn next(&mut self) -> SafetyOutputs {
        if self.pulsing && self.cycles.is_multiple_of(self.half_period_cycles) {
            self.level ^= 1;
        }
        self.cycles += 1;
        SafetyOutputs {
            header: Header::default(),
            relay_close: self.relay_close,
            watchdog_level: self.level,
            watchdog_reset: self.reset,
            fault_latch: self.fault_latch,
        }
    }
}

fn amp_out(enable: u32, current_a: JointVector) -> AmpOutputs {
    AmpOutputs {
        header: Header::default(),
        n_joints: 4,
        enable,
        brake_release: 0,
        _reserved: 0,
        current_a,
    }
}

fn no_current() -> AmpOutputs {
    amp_out(0, [0.0; MAX_JOINTS])
}

fn powered(p: &Plant) -> bool {
    p.truth().flags & truth_bits::POWERED != 0
}

fn tripped(p: &Plant) -> bool {
    p.truth().flags & truth_bits::WATCHDOG_TRIPPED != 0
}

/// Arms the watchdog with the relay commanded open, then closes the relay.
fn power_on(p: &mut Plant, sup: &mut Pulser, amp: &AmpOutputs) {
    sup.relay_close = 0;
    for _ in 0..30 {
        p.step(Some(amp), Some(&sup.next()));
    }
    assert!(!tripped(p), "a healthy pulse train arms the watchdog");
    assert!(!powered(p), "arming alone never closes the relay");
    sup.relay_close = 1;
    p.step(Some(amp), Some(&sup.next()));
    assert!(powered(p));
    assert!(p.sensors().inputs & input_bits::RELAY_FEEDBACK_CLOSED != 0);
}

/// The current that makes the motors supply gravity minus spring (a model-based hold).
fn holding_current(robot: &Robot, q: &JointVector) -> AmpOutputs {
    let g = robot.gravity_torque(q);
    let s = robot.spring_torque(q);
    let mut current = [0.0; MAX_JOINTS];
    for j in 0..robot.dof() {
        current[j] = (g[j] - s[j]) / robot.joints[j].actuator.torque_per_amp();
    }
    amp_out(0b1111, current)
}

fn request(
    kind: u32,
    fault: PlantFault,
    joint: u32,
    magnitude: f64,
    at_ns: u64,
    duration_ns: u64,
) -> SimRequest {
    SimRequest {
        kind,
        fault: fault.as_u32(),
        joint,
        _reserved: 0,
        magnitude,
        at_ns,
        duration_ns,
    }
}

fn inject(p: &mut Plant, fault: PlantFault, joint: u32, magnitude: f64, at_ns: u64) {
    let r = p.apply_request(&request(
        sim_kind::INJECT,
        fault,
        joint,
        magnitude,
        at_ns,
        0,
    ));
    assert_eq!(r.accepted, 1, "{fault:?} refused: reason {}", r.reason);
}

fn max_abs_deviation(a: &JointVector, b: &JointVector) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

// --- Dynamics ---------------------------------------------------------------------------------

/// Runs `p` unpowered for `cycles`; returns the largest deviation from the start per joint.
fn run_unpowered(p: &mut Plant, cycles: usize) -> [f64; 4] {
    let q0 = p.truth().q;
    let mut dev = [0.0f64; 4];
    for _ in 0..cycles {
        p.step(None, None);
        let t = p.truth();
        assert!(!powered(p));
        for j in 0..4 {
            assert!(t.q[j].is_finite() && t.qd[j].is_finite());
            dev[j] = dev[j].max((t.q[j] - q0[j]).abs());
        }
    }
    dev
}

fn posture(deg: [f64; 4]) -> PlantConfig {
    PlantConfig {
        initial_posture_deg: Some(deg.to_vec()),
        ..PlantConfig::default()
    }
}

#[test]
fn unpowered_robot_is_held_by_spring_and_friction() {
    // The robot alone near the spring's equilibrium (the ARMin III paper (Nef, Guidali, Riener 2009), 3.3: 77 deg elbow extended):
    // the residual torques are below the breakaway torques, so it must not move.
    let no_patient = Patient {
        height_m: 1.70,
        mass_kg: 0.0,
    };
    let mut p = Plant::new(
        &armin(),
        &no_patient,
        &posture([81.0, 0.0, 0.0, 10.0]),
        PERIOD,
        T0,
        1,
        1,
    );
    let dev = run_unpowered(&mut p, 2000);
    assert!(
        dev.iter().all(|&d| d < 0.5 * DEG),
        "moved {:?} deg",
        dev.map(|d| d / DEG)
    );
}

#[test]
fn unpowered_arm_with_patient_is_held_where_the_spring_balances_it() {
    // With the 170 cm / 70 kg patient's passive arm the spring balances the arm elevation only in
    // some postures, e.g. the arm low with the forearm across the body (residual about a fifth
    // of the breakaway torques): there it stays still.
    let mut p = Plant::new(
        &armin(),
        &patient(),
        &posture([50.0, 0.0, 70.0, 50.0]),
        PERIOD,
        T0,
        1,
        1,
    );
    let dev = run_unpowered(&mut p, 2000);
    assert!(
        dev.iter().all(|&d| d < 0.5 * DEG),
        "moved {:?} deg",
        dev.map(|d| d / DEG)
    );
}

#[test]
fn unpowered_arm_with_patient_sinks_onto_the_elevation_stop_and_rests() {
    // The true behaviour with the paper's numbers: from the default posture (arm relaxed low)
    // the patient's arm weight exceeds the spring plus breakaway torque on the arm elevation, so
    // the arm sinks a few degrees onto the lower end stop and rests there; the other joints hold.
    let robot = armin();
    let mut p = new_plant(&PlantConfig::default());
    let q0 = p.truth().q;
    let dev = run_unpowered(&mut p, 1500);
    let t = p.truth();
    let stop = robot.joints[0].limits.stop_min;
    assert!(
        (t.q[0] - stop).abs() < 0.5 * DEG,
        "resting on the stop: {} vs {} deg",
        t.q[0] / DEG,
        stop / DEG
    );
    assert!(
        dev[0] <= q0[0] - stop + 0.5 * DEG,
        "no bounce, no deep penetration: {} deg",
        dev[0] / DEG
    );
    assert!(dev[0] < 6.0 * DEG, "a few degrees: {} deg", dev[0] / DEG);
    assert!(
        dev[1..].iter().all(|&d| d < 1.0 * DEG),
        "the other joints hold: {:?} deg",
        dev.map(|d| d / DEG)
    );
    assert!(t.qd.iter().all(|w| w.abs() < 0.005), "at rest: {:?}", t.qd);
}

#[test]
fn unpowered_arm_falling_from_high_is_caught_by_the_end_stop() {
    let robot = armin();
    let mut p = new_plant(&posture([90.0, 0.0, 0.0, 30.0]));
    let stop = robot.joints[0].limits.stop_min;
    let mut lowest = f64::MAX;
    for _ in 0..1500 {
        p.step(None, None);
        lowest = lowest.min(p.truth().q[0]);
    }
    let t = p.truth();
    assert!(
        lowest > stop - 1.0 * DEG,
        "penetrated to {} deg",
        lowest / DEG
    );
    assert!(
        (t.q[0] - stop).abs() < 0.5 * DEG && t.qd[0].abs() < 0.005,
        "rests on the stop"
    );
}

#[test]
fn model_based_holding_current_keeps_the_powered_arm_still() {
    // Arm horizontal: without motor torque it would fall (11 Nm residual on the elevation).
    let robot = armin().with_patient(&patient());
    let config = PlantConfig {
        initial_posture_deg: Some(vec![90.0, 20.0, 0.0, 30.0]),
        ..quiet()
    };
    let run = |with_current: bool| {
        let mut p = new_plant(&config);
        let mut sup = Pulser::new();
        let q0 = p.truth().q;
        let hold = if with_current {
            holding_current(&robot, &q0)
        } else {
            amp_out(0b1111, [0.0; MAX_JOINTS])
        };
        power_on(&mut p, &mut sup, &hold);
        // Arming took a few cycles without power: put the arm back, at rest.
        p.set_joint_positions(&q0);
        for _ in 0..1000 {
            p.step(Some(&hold), Some(&sup.next()));
        }
        assert!(powered(&p));
        (p.truth(), q0, hold)
    };
    let (t, q0, hold) = run(true);
    assert!(
        max_abs_deviation(&t.q, &q0) < 0.2 * DEG,
        "moved {} deg",
        max_abs_deviation(&t.q, &q0) / DEG
    );
    for j in 0..4 {
        let expected = hold.current_a[j];
        assert!(
            (t.motor_current_a[j] - expected).abs() < 1e-6,
            "joint {j}: {} vs {expected}",
            t.motor_current_a[j]
        );
        let tpa = robot.joints[j].actuator.torque_per_amp();
        assert!((t.motor_torque_nm[j] - expected * tpa).abs() < 1e-6);
    }
    let (t, q0, _) = run(false);
    assert!(
        (t.q[0] - q0[0]).abs() > 10.0 * DEG,
        "without the current the arm falls"
    );
}

#[test]
fn end_stop_stops_a_joint_driven_into_it() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    let robot = armin();
    let elbow = 3;
    let stop_max = robot.joints[elbow].limits.stop_max;
    let mut push = holding_current(&robot.with_patient(&patient()), &p.truth().q);
    // A fifth of the elbow's current limit towards flexion, held until it rests at the stop.
    push.current_a[elbow] = 0.2 * robot.joints[elbow].actuator.current_limit_a;
    power_on(&mut p, &mut sup, &push);
    let mut peak = f64::MIN;
    for _ in 0..1500 {
        p.step(Some(&push), Some(&sup.next()));
        peak = peak.max(p.truth().q[elbow]);
    }
    let t = p.truth();
    assert!(powered(&p));
    assert!(
        t.q[elbow] > stop_max - 0.5 * DEG,
        "reached the stop: {} vs {}",
        t.q[elbow] / DEG,
        stop_max / DEG
    );
    assert!(
        peak < stop_max + 1.0 * DEG,
        "penetration {} deg",
        (peak - stop_max) / DEG
    );
    assert!(
        t.qd[elbow].abs() < 0.01,
        "at rest against the stop, qd = {}",
        t.qd[elbow]
    );
}

// --- Sensors ----------------------------------------------------------------------------------

#[test]
fn encoder_counts_follow_the_true_angle_from_power_up() {
    let mut p = new_plant(&quiet());
    let robot = armin();
    let q0 = p.truth().q;
    let s = p.sensors();
    assert_eq!(
        &s.encoder_counts[..4],
        &[0, 0, 0, 0],
        "counts start at 0 at the initial posture"
    );
    // The patient moves the elbow and rotates the upper arm.
    p.apply_request(&request(
        sim_kind::PATIENT_TORQUE,
        PlantFault::None,
        3,
        8.0,
        0,
        0,
    ));
    p.apply_request(&request(
        sim_kind::PATIENT_TORQUE,
        PlantFault::None,
        2,
        -9.0,
        0,
        0,
    ));
    for _ in 0..300 {
        p.step(None, None);
        let (s, t) = (p.sensors(), p.truth());
        for j in 0..4 {
            let expected = ((t.q[j] - q0[j]) / robot.joints[j].rad_per_count()).floor() as i64;
            assert_eq!(s.encoder_counts[j], expected, "joint {j}");
        }
    }
    let t = p.truth();
    assert!(
        (t.q[3] - q0[3]).abs() > 1.0 * DEG && (t.q[2] - q0[2]).abs() > 1.0 * DEG,
        "the arm moved"
    );
}

#[test]
fn potentiometer_codes_are_within_noise_of_the_true_angle() {
    // A posture in which the unpowered arm stands still, so that the lag plays no part.
    let mut p = new_plant(&posture([50.0, 0.0, 70.0, 50.0]));
    let robot = armin();
    let n = 500;
    let mut sum = [0.0; 4];
    for _ in 0..n {
        p.step(None, None);
        let (s, t) = (p.sensors(), p.truth());
        for j in 0..4 {
            let joint = &robot.joints[j];
            let q_pot = joint.pot_code_to_position(f64::from(s.pot_adc[j]));
            let code_step = joint.pot_code_to_position(1.0) - joint.pot_code_to_position(0.0);
            let err = q_pot - t.q[j];
            assert!(
                err.abs() < 5.0 * joint.pot.noise_std_rad + code_step.abs(),
                "joint {j}: error {err}"
            );
            sum[j] += err;
        }
    }
    for j in 0..4 {
        let joint = &robot.joints[j];
        let code_step = (joint.pot_code_to_position(1.0) - joint.pot_code_to_position(0.0)).abs();
        let mean = sum[j] / n as f64;
        assert!(
            mean.abs() < 4.0 * joint.pot.noise_std_rad / (n as f64).sqrt() + code_step,
            "joint {j}: bias {mean}"
        );
    }
}

#[test]
fn potentiometer_reading_lags_a_step_of_the_angle() {
    let mut p = new_plant(&quiet());
    let robot = armin();
    let j = 3;
    let joint = &robot.joints[j];
    let tau = joint.pot.lag_time_constant_s;
    assert!(
        tau >= 0.002,
        "the test needs a lag of a few cycles, the file has {tau} s"
    );
    p.step(None, None);
    let before = p.truth().q;
    let mut moved = before;
    moved[j] += 10.0 * DEG;
    p.set_joint_positions(&moved);
    let decode = |p: &Plant| joint.pot_code_to_position(f64::from(p.sensors().pot_adc[j]));
    assert!(
        (decode(&p) - before[j]).abs() < 0.05 * DEG,
        "no jump at the instant of the step"
    );
    p.step(None, None);
    let expected = before[j] + 10.0 * DEG * (1.0 - (-0.001 / tau).exp());
    let got = decode(&p);
    assert!(
        (got - expected).abs() < 0.3 * DEG,
        "after one cycle: {} deg, expected {} deg",
        got / DEG,
        expected / DEG
    );
    for _ in 0..((10.0 * tau / 0.001) as usize + 1) {
        p.step(None, None);
    }
    assert!(
        (decode(&p) - p.truth().q[j]).abs() < 0.1 * DEG,
        "settled after 10 time constants"
    );
}

#[test]
fn measured_current_follows_the_actual_current() {
    let mut p = new_plant(&PlantConfig::default());
    let mut sup = Pulser::new();
    let robot = armin();
    let mut hold = holding_current(&robot.with_patient(&patient()), &p.truth().q);
    hold.current_a[1] = 1.5;
    power_on(&mut p, &mut sup, &hold);
    for _ in 0..20 {
        p.step(Some(&hold), Some(&sup.next()));
        let (s, t) = (p.sensors(), p.truth());
        for j in 0..4 {
            let apc = robot.joints[j].current_monitor.amps_per_code;
            let measured = f64::from(s.current_adc[j]) * apc;
            assert!(
                (measured - t.motor_current_a[j]).abs() < 0.03 + apc,
                "joint {j}: {measured} vs {}",
                t.motor_current_a[j]
            );
        }
    }
}

#[test]
fn patient_torque_on_the_elbow_appears_at_the_forearm_cuff() {
    let robot = armin();
    if robot.ft_sensors.is_empty() {
        panic!("the ARMin III file declares cuff F/T sensors");
    }
    let mut p = new_plant(&quiet());
    let before = p.sensors();
    assert_eq!(before.n_ft as usize, robot.ft_sensors.len());
    assert!(
        before.ft_counts.iter().flatten().all(|&c| c == 0),
        "no interaction: zero reading"
    );
    p.apply_request(&request(
        sim_kind::PATIENT_TORQUE,
        PlantFault::None,
        3,
        5.0,
        0,
        0,
    ));
    let s = p.sensors();
    let elbow_sensor = robot
        .ft_sensors
        .iter()
        .position(|f| f.link == 3)
        .expect("a sensor on the elbow's link");
    let c = s.ft_counts[elbow_sensor];
    let sensor = &robot.ft_sensors[elbow_sensor];
    let f = [c[0], c[1], c[2]].map(|x| f64::from(x) * sensor.n_per_count);
    let force = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    // 5 Nm through a lever of a forearm cuff (some centimetres to a few decimetres).
    assert!(force > 5.0 / 0.5 && force < 5.0 / 0.03, "force {force} N");
    assert_eq!(p.truth().patient_torque_nm[3], 5.0);
}

// --- Watchdog and relay -----------------------------------------------------------------------

#[test]
fn watchdog_trips_about_ten_ms_after_the_last_edge() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    // Run until the next step carries an edge; send it, then stop pulsing (the line keeps its
    // level).
    while !sup.cycles.is_multiple_of(sup.half_period_cycles) {
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    let last_edge_t = p.t_ns();
    p.step(Some(&no_current()), Some(&sup.next()));
    sup.pulsing = false;
    let mut trip_t = None;
    for _ in 0..40 {
        let t = p.t_ns();
        p.step(Some(&no_current()), Some(&sup.next()));
        if tripped(&p) {
            trip_t = Some(t);
            assert!(
                !powered(&p),
                "the relay opens in the step in which the watchdog trips"
            );
            assert!(p.sensors().inputs & input_bits::WATCHDOG_TRIPPED != 0);
            assert!(p.sensors().inputs & input_bits::RELAY_FEEDBACK_CLOSED == 0);
            break;
        }
        assert!(powered(&p));
    }
    let after = trip_t.expect("tripped") - last_edge_t;
    assert!(
        (10 * MS..=11 * MS).contains(&after),
        "tripped {} ms after the last edge",
        after as f64 / 1e6
    );
}

#[test]
fn supervisor_gone_means_power_off_within_budget() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    let killed_at = p.t_ns();
    let mut off_at = None;
    for _ in 0..40 {
        p.step(Some(&no_current()), None);
        if !powered(&p) {
            off_at = Some(p.t_ns());
            break;
        }
    }
    assert!(off_at.expect("power removed") - killed_at <= 30 * MS);
    assert!(p.truth().supervisor_missing_cycles > 0);
}

#[test]
fn watchdog_trips_on_pulses_too_fast() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    sup.half_period_cycles = 1; // an edge every millisecond
    let mut cycles = 0;
    while !tripped(&p) {
        p.step(Some(&no_current()), Some(&sup.next()));
        cycles += 1;
        assert!(
            cycles < 10,
            "a 1 ms pulse train must trip the watchdog at once"
        );
    }
    assert!(!powered(&p));
}

#[test]
fn watchdog_rearms_only_while_the_relay_is_commanded_open() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    // From power-up: perfect pulses but the relay commanded closed: never re-arms.
    sup.relay_close = 1;
    for _ in 0..200 {
        p.step(Some(&no_current()), Some(&sup.next()));
        assert!(tripped(&p) && !powered(&p));
    }
    // Relay commanded open: re-arms after three in-window intervals (first edge + 3 x 5 ms).
    sup.relay_close = 0;
    let mut cycles = 0;
    while tripped(&p) {
        p.step(Some(&no_current()), Some(&sup.next()));
        cycles += 1;
        assert!(cycles <= 21, "re-armed within 4 edges");
    }
    assert!(
        cycles >= 11,
        "not before 3 in-window intervals (took {cycles} cycles)"
    );
    assert!(!powered(&p));
    assert!(
        p.sensors().inputs & input_bits::WATCHDOG_LATCHED == 0,
        "the power-up state never latches"
    );
    sup.relay_close = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(powered(&p));
}

fn latched(p: &Plant) -> bool {
    p.sensors().inputs & input_bits::WATCHDOG_LATCHED != 0
}

#[test]
fn a_watchdog_trip_with_power_on_holds_power_off_until_the_reset_line() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    assert!(!latched(&p));
    // The supervisor is killed with the relay commanded closed: its outputs keep their level.
    for _ in 0..20 {
        p.step(Some(&no_current()), None);
    }
    assert!(tripped(&p) && latched(&p) && !powered(&p));
    // A restarted supervisor pulses in window with the relay open: the watchdog re-arms, but
    // the latch holds power off, whatever the relay command.
    sup.relay_close = 0;
    for _ in 0..40 {
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    assert!(!tripped(&p) && latched(&p));
    sup.relay_close = 1;
    for _ in 0..40 {
        p.step(Some(&no_current()), Some(&sup.next()));
        assert!(!powered(&p), "power returned without a reset");
    }
    // A reset edge while the relay is commanded closed is ignored.
    sup.reset = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(latched(&p) && !powered(&p));
    // The line held high is no new edge: opening the relay does not reset.
    sup.relay_close = 0;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(latched(&p));
    // A fresh edge with the relay open clears the latch; only a new close command powers.
    sup.reset = 0;
    p.step(Some(&no_current()), Some(&sup.next()));
    sup.reset = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(!latched(&p) && !powered(&p));
    sup.reset = 0;
    sup.relay_close = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(powered(&p));
}

#[test]
fn a_fault_the_supervisor_latched_holds_power_off_until_the_reset_after_it() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    // The supervisor latches a fault: relay open, fault line high; the watchdog never trips.
    sup.relay_close = 0;
    sup.fault_latch = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(latched(&p) && !tripped(&p) && !powered(&p));
    // Killed in Fault: its outputs keep their level; a restarted supervisor whose state file
    // says Ready (fault line low) pulses in window and commands the relay closed: the latch
    // holds power off.
    for _ in 0..20 {
        p.step(Some(&no_current()), None);
    }
    sup.fault_latch = 0;
    for _ in 0..40 {
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    assert!(latched(&p));
    sup.relay_close = 1;
    for _ in 0..20 {
        p.step(Some(&no_current()), Some(&sup.next()));
        assert!(!powered(&p), "power returned without a reset");
    }
    // A reset edge while the fault line is still high does not clear it either.
    sup.relay_close = 0;
    sup.fault_latch = 1;
    sup.reset = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(latched(&p));
    // The operator's reset: fault line low, a fresh reset edge, relay open.
    sup.reset = 0;
    p.step(Some(&no_current()), Some(&sup.next()));
    sup.fault_latch = 0;
    sup.reset = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(!latched(&p) && !powered(&p));
    sup.reset = 0;
    sup.relay_close = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(powered(&p));
}

#[test]
fn a_watchdog_trip_with_the_relay_open_does_not_latch() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    for _ in 0..30 {
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    assert!(!tripped(&p));
    for _ in 0..20 {
        p.step(Some(&no_current()), None);
    }
    assert!(tripped(&p) && !latched(&p));
    for _ in 0..30 {
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    sup.relay_close = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(powered(&p));
}

#[test]
fn relay_never_closes_while_watchdog_tripped_or_estop_pressed() {
    // Random blocks of supervisor behaviour, missing samples and e-stop presses.
    let mut p = new_plant(&quiet());
    let mut rng = crate::rng::NoiseRng::new(123);
    let mut sup = Pulser::new();
    let mut closed_cycles = 0;
    for block in 0..400 {
        let r = rng.next_u64();
        sup.relay_close = u32::from(!r.is_multiple_of(3));
        sup.pulsing = !(r >> 8).is_multiple_of(10);
        sup.half_period_cycles = if (r >> 16).is_multiple_of(20) { 1 } else { 5 };
        // Now and then an operator reset (the latch would otherwise keep power off for good).
        sup.reset = u32::from((r >> 40).is_multiple_of(4));
        if block % 2 == 0 && (r >> 24).is_multiple_of(5) {
            let press = (r >> 32).is_multiple_of(2);
            p.apply_request(&request(
                sim_kind::ESTOP,
                PlantFault::None,
                0,
                if press { 1.0 } else { 0.0 },
                0,
                0,
            ));
            if press {
                assert!(!powered(&p), "the e-stop opens the relay at once");
            }
        }
        for _ in 0..50 {
            let out = sup.next();
            let missing = rng.next_u64().is_multiple_of(100);
            p.step(Some(&no_current()), if missing { None } else { Some(&out) });
            let (s, t) = (p.sensors(), p.truth());
            if t.flags & truth_bits::RELAY_CLOSED != 0 {
                closed_cycles += 1;
                assert!(
                    s.inputs & (input_bits::WATCHDOG_TRIPPED | input_bits::WATCHDOG_LATCHED) == 0,
                    "closed while the watchdog is tripped or latched"
                );
                assert!(
                    s.inputs & input_bits::ESTOP_PRESSED == 0,
                    "closed while the e-stop is pressed"
                );
            }
        }
    }
    assert!(
        closed_cycles > 1000,
        "the sequence did close the relay sometimes ({closed_cycles})"
    );
}

#[test]
fn releasing_the_estop_does_not_reclose_the_relay_by_itself() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    p.apply_request(&request(sim_kind::ESTOP, PlantFault::None, 0, 1.0, 0, 0));
    assert!(!powered(&p) && p.sensors().inputs & input_bits::ESTOP_PRESSED != 0);
    for _ in 0..5 {
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    p.apply_request(&request(sim_kind::ESTOP, PlantFault::None, 0, 0.0, 0, 0));
    for _ in 0..20 {
        p.step(Some(&no_current()), Some(&sup.next()));
        assert!(
            !powered(&p),
            "still commanded closed from before the e-stop: stays open"
        );
    }
    sup.relay_close = 0;
    p.step(Some(&no_current()), Some(&sup.next()));
    sup.relay_close = 1;
    p.step(Some(&no_current()), Some(&sup.next()));
    assert!(
        powered(&p),
        "a fresh close command after the release closes it"
    );
}

// --- Amplifiers -------------------------------------------------------------------------------

#[test]
fn missing_amp_output_disables_the_amplifiers_from_the_second_missed_cycle() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    let robot = armin().with_patient(&patient());
    let hold = holding_current(&robot, &p.truth().q);
    power_on(&mut p, &mut sup, &hold);
    p.step(Some(&hold), Some(&sup.next()));
    assert_eq!(p.truth().amp_enabled, 0b1111);
    assert!(p.truth().flags & truth_bits::IO_OUTPUT_RECEIVED != 0);
    // First missed cycle: the analogue outputs hold their last value.
    p.step(None, Some(&sup.next()));
    let t = p.truth();
    assert!(t.flags & truth_bits::IO_OUTPUT_RECEIVED == 0);
    assert_eq!(t.amp_enabled, 0b1111);
    // Second missed cycle: amplifiers off, no current.
    p.step(None, Some(&sup.next()));
    let t = p.truth();
    assert_eq!(t.amp_enabled, 0);
    assert!(t.motor_current_a.iter().all(|&i| i == 0.0));
    assert_eq!(t.io_missing_cycles, 2);
    // Back: they drive again.
    p.step(Some(&hold), Some(&sup.next()));
    assert_eq!(p.truth().amp_enabled, 0b1111);
}

#[test]
fn amplifiers_drive_only_with_enable_and_power() {
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    let mut out = amp_out(0b0001, [2.0, 2.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0]);
    // Relay open: nothing drives.
    for _ in 0..10 {
        p.step(Some(&out), Some(&sup.next()));
        assert_eq!(p.truth().amp_enabled, 0);
        assert!(p.truth().motor_current_a.iter().all(|&i| i == 0.0));
    }
    power_on(&mut p, &mut sup, &out);
    p.step(Some(&out), Some(&sup.next()));
    let t = p.truth();
    assert_eq!(t.amp_enabled, 0b0001, "only the enabled amplifier drives");
    assert!(
        (t.motor_current_a[0] - 2.0).abs() < 1e-6,
        "2 kHz bandwidth settles within a cycle"
    );
    assert_eq!(&t.motor_current_a[1..4], &[0.0, 0.0, 0.0]);
    // A sample with the wrong joint count drives nothing.
    out.n_joints = 3;
    p.step(Some(&out), Some(&sup.next()));
    assert_eq!(p.truth().amp_enabled, 0);
}

#[test]
fn current_never_exceeds_the_limit_or_becomes_nan() {
    let robot = armin();
    let setpoints = [
        1.0e9,
        -1.0e9,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        f64::MAX,
        3.2,
        -11.0,
    ];
    let mut p = new_plant(&quiet());
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &no_current());
    for (k, &sp) in setpoints.iter().enumerate() {
        let out = amp_out(0b1111, [sp, sp, sp, sp, 0.0, 0.0, 0.0, 0.0]);
        for _ in 0..3 {
            p.step(Some(&out), Some(&sup.next()));
            let t = p.truth();
            for j in 0..4 {
                let limit = robot.joints[j].actuator.current_limit_a;
                let i = t.motor_current_a[j];
                assert!(
                    i.is_finite() && i.abs() <= limit,
                    "setpoint {k}: joint {j} carries {i} A (limit {limit})"
                );
                if sp.is_nan() {
                    assert_eq!(i, 0.0, "a NaN setpoint drives no current");
                }
                assert!(t.q[j].is_finite() && t.qd[j].is_finite());
            }
        }
        // Do not let a full-current push wreck the rest of the test: rest a little.
        for _ in 0..3 {
            p.step(Some(&no_current()), Some(&sup.next()));
        }
    }
}

// --- Fault injection --------------------------------------------------------------------------

/// Two identical plants; faults go into the second. Steps both with the same inputs.
struct Twins {
    clean: Plant,
    faulty: Plant,
    sup: Pulser,
    amp: AmpOutputs,
}

impl Twins {
    fn new(config: &PlantConfig, powered: bool) -> Self {
        let mut t = Twins {
            clean: new_plant(config),
            faulty: new_plant(config),
            sup: Pulser::new(),
            amp: no_current(),
        };
        if powered {
            let robot = armin().with_patient(&patient());
            t.amp = holding_current(&robot, &t.clean.truth().q);
            let mut sup2 = Pulser::new();
            power_on(&mut t.clean, &mut t.sup, &t.amp);
            power_on(&mut t.faulty, &mut sup2, &t.amp);
        }
        t
    }

    fn step(&mut self) {
        let out = self.sup.next();
        self.clean.step(Some(&self.amp), Some(&out));
        self.faulty.step(Some(&self.amp), Some(&out));
    }

    /// Injects `fault` to start 3 cycles from now and steps until just before the start.
    fn inject_soon(&mut self, fault: PlantFault, joint: u32, magnitude: f64) -> u64 {
        let start = self.faulty.t_ns() + 3 * PERIOD;
        inject(&mut self.faulty, fault, joint, magnitude, start);
        for _ in 0..2 {
            self.step();
            assert_eq!(
                self.clean.sensors().encoder_counts,
                self.faulty.sensors().encoder_counts
            );
            assert_eq!(self.clean.sensors().pot_adc, self.faulty.sensors().pot_adc);
            assert_eq!(
                self.clean.sensors().ft_counts,
                self.faulty.sensors().ft_counts
            );
            assert_eq!(
                self.faulty.truth().fault_kind,
                0,
                "not active before its start"
            );
        }
        self.step();
        assert_eq!(self.faulty.t_ns(), start);
        let g = self.faulty.truth();
        assert_eq!(g.fault_kind, fault.as_u32(), "reported from its start");
        assert_eq!(g.fault_start_ns, start);
        start
    }
}

#[test]
fn encoder_faults_show_at_their_start() {
    // Jump: the count is off by the magnitude from the start sample on.
    let mut tw = Twins::new(&quiet(), false);
    tw.inject_soon(PlantFault::EncoderJump, 1, 250.0);
    assert_eq!(
        tw.faulty.sensors().encoder_counts[1] - tw.clean.sensors().encoder_counts[1],
        250
    );
    assert_eq!(tw.faulty.truth().fault_joint, 1);
    // Drift: 10 000 counts/s lost, growing from the start.
    let mut tw = Twins::new(&quiet(), false);
    tw.inject_soon(PlantFault::EncoderDrift, 0, 10_000.0);
    for k in 1..=20 {
        tw.step();
        let diff = tw.faulty.sensors().encoder_counts[0] - tw.clean.sensors().encoder_counts[0];
        assert!((diff - 10 * k).abs() <= 1, "after {k} ms: {diff} counts");
    }
    // Stuck: frozen at the start value while the arm moves.
    let mut tw = Twins::new(&quiet(), false);
    tw.inject_soon(PlantFault::EncoderStuck, 3, 0.0);
    let frozen = tw.faulty.sensors().encoder_counts[3];
    for p in [&mut tw.clean, &mut tw.faulty] {
        p.apply_request(&request(
            sim_kind::PATIENT_TORQUE,
            PlantFault::None,
            3,
            8.0,
            0,
            0,
        ));
    }
    for _ in 0..200 {
        tw.step();
        assert_eq!(tw.faulty.sensors().encoder_counts[3], frozen);
    }
    assert!(
        (tw.clean.sensors().encoder_counts[3] - frozen).abs() > 100,
        "the true count moved on"
    );
    // Clearing restores the true reading.
    tw.faulty.apply_request(&request(
        sim_kind::CLEAR_FAULTS,
        PlantFault::None,
        0,
        0.0,
        0,
        0,
    ));
    assert_eq!(
        tw.faulty.sensors().encoder_counts,
        tw.clean.sensors().encoder_counts
    );
    assert_eq!(tw.faulty.truth().fault_kind, 0);
    assert_eq!(tw.faulty.truth().fault_joint, NO_JOINT);
}

#[test]
fn potentiometer_faults_show_at_their_start() {
    let robot = armin();
    let mut tw = Twins::new(&quiet(), false);
    tw.inject_soon(PlantFault::PotOpen, 2, 0.0);
    assert_eq!(tw.faulty.sensors().pot_adc[2], 0);
    let mut tw = Twins::new(&quiet(), false);
    tw.inject_soon(PlantFault::PotShort, 0, 0.0);
    assert_eq!(
        tw.faulty.sensors().pot_adc[0],
        robot.joints[0].pot.adc_max_code
    );
    // Drift: 0.1 rad/s.
    let mut tw = Twins::new(&quiet(), false);
    tw.inject_soon(PlantFault::PotDrift, 1, 0.1);
    for _ in 0..100 {
        tw.step();
    }
    let decode =
        |p: &Plant| robot.joints[1].pot_code_to_position(f64::from(p.sensors().pot_adc[1]));
    let drift = decode(&tw.faulty) - decode(&tw.clean);
    assert!(
        (drift - 0.01).abs() < 0.002,
        "100 ms at 0.1 rad/s: {drift} rad"
    );
    // Noise x 20 on joint 0's pot and current monitor.
    let mut tw = Twins::new(&PlantConfig::default(), false);
    tw.inject_soon(PlantFault::SensorNoise, 0, 20.0);
    let (mut clean_sq, mut faulty_sq) = (0.0, 0.0);
    for _ in 0..200 {
        tw.step();
        let t = tw.clean.truth().q[0];
        let q_pot =
            |p: &Plant| robot.joints[0].pot_code_to_position(f64::from(p.sensors().pot_adc[0]));
        clean_sq += (q_pot(&tw.clean) - t).powi(2);
        faulty_sq += (q_pot(&tw.faulty) - t).powi(2);
    }
    assert!(
        faulty_sq > 50.0 * clean_sq,
        "noise grows: {faulty_sq} vs {clean_sq}"
    );
}

#[test]
fn ft_faults_show_at_their_start() {
    let robot = armin();
    let mut tw = Twins::new(&PlantConfig::default(), false);
    tw.inject_soon(PlantFault::FtOffset, 0, 12.0);
    let fz = tw.faulty.sensors().ft_counts[0][2] - tw.clean.sensors().ft_counts[0][2];
    let expected = 12.0 / robot.ft_sensors[0].n_per_count;
    assert!(
        (f64::from(fz) - expected).abs() <= 1.0,
        "fz offset {fz} counts, expected {expected}"
    );
    let mut tw = Twins::new(&PlantConfig::default(), false);
    tw.inject_soon(PlantFault::FtStuck, 1, 0.0);
    let frozen = tw.faulty.sensors().ft_counts[1];
    let mut clean_varies = false;
    for _ in 0..50 {
        tw.step();
        assert_eq!(tw.faulty.sensors().ft_counts[1], frozen, "no variance");
        clean_varies |= tw.clean.sensors().ft_counts[1] != frozen;
    }
    assert!(clean_varies, "the healthy sensor's noise varies");
}

#[test]
fn amplifier_faults_show_at_their_start() {
    // amp_fault: input bit from the start; the amplifier stops driving in that step.
    let mut tw = Twins::new(&quiet(), true);
    tw.inject_soon(PlantFault::AmpFault, 2, 0.0);
    assert_eq!(tw.faulty.sensors().amp_fault, 0b0100);
    assert_eq!(tw.clean.sensors().amp_fault, 0);
    tw.step();
    assert_eq!(tw.faulty.truth().amp_enabled, 0b1011);
    assert_eq!(tw.faulty.truth().motor_current_a[2], 0.0);
    // amp_runaway: full current the step after its start, whatever io writes.
    let robot = armin();
    let mut tw = Twins::new(&quiet(), true);
    tw.amp = no_current();
    tw.inject_soon(PlantFault::AmpRunaway, 1, 0.8);
    tw.step();
    let limit = robot.joints[1].actuator.current_limit_a;
    let i = tw.faulty.truth().motor_current_a[1];
    assert!((i - 0.8 * limit).abs() < 1e-3, "runaway current {i}");
    let code = tw.faulty.sensors().current_adc[1];
    assert!(
        (f64::from(code) * robot.joints[1].current_monitor.amps_per_code - 0.8 * limit).abs()
            < 0.05
    );
    assert_eq!(tw.clean.truth().motor_current_a[1], 0.0);
}

#[test]
fn relay_welded_keeps_power_on_when_commanded_open() {
    let mut tw = Twins::new(&quiet(), true);
    tw.inject_soon(PlantFault::RelayWelded, 0, 0.0);
    assert_eq!(tw.faulty.truth().fault_joint, NO_JOINT);
    tw.sup.relay_close = 0;
    for _ in 0..20 {
        tw.step();
        assert!(!powered(&tw.clean));
        assert!(powered(&tw.faulty), "welded contacts stay closed");
        assert!(tw.faulty.sensors().inputs & input_bits::RELAY_FEEDBACK_CLOSED != 0);
    }
    // CLEAR_FAULTS repairs it (simulation only).
    tw.faulty.apply_request(&request(
        sim_kind::CLEAR_FAULTS,
        PlantFault::None,
        0,
        0.0,
        0,
        0,
    ));
    tw.step();
    assert!(!powered(&tw.faulty));
}

#[test]
fn external_torque_moves_the_arm_and_shows_at_the_cuff() {
    let mut tw = Twins::new(&quiet(), true);
    tw.inject_soon(PlantFault::ExternalTorque, 3, 10.0);
    assert_ne!(
        tw.faulty.sensors().ft_counts,
        tw.clean.sensors().ft_counts,
        "the cuff feels it at once"
    );
    assert_eq!(tw.faulty.truth().patient_torque_nm[3], 10.0);
    for _ in 0..50 {
        tw.step();
    }
    let moved = tw.faulty.truth().q[3] - tw.clean.truth().q[3];
    assert!(
        moved > 0.5 * DEG,
        "the elbow was pushed: {} deg",
        moved / DEG
    );
}

#[test]
fn external_torque_with_a_duration_ends() {
    let mut p = new_plant(&quiet());
    let start = p.t_ns() + 2 * PERIOD;
    let r = p.apply_request(&request(
        sim_kind::INJECT,
        PlantFault::ExternalTorque,
        3,
        10.0,
        start,
        5 * PERIOD,
    ));
    assert_eq!(r.accepted, 1);
    for k in 0..10 {
        let active = (2..7).contains(&k);
        assert_eq!(p.truth().patient_torque_nm[3] != 0.0, active, "cycle {k}");
        p.step(None, None);
    }
}

#[test]
fn watchdog_line_stuck_trips_the_watchdog() {
    let mut tw = Twins::new(&quiet(), true);
    let start = tw.inject_soon(PlantFault::WatchdogLineStuck, 0, 0.0);
    let mut trip_t = None;
    for _ in 0..30 {
        tw.step();
        assert!(powered(&tw.clean));
        if trip_t.is_none() && tripped(&tw.faulty) {
            trip_t = Some(tw.faulty.t_ns());
        }
    }
    let after = trip_t.expect("tripped") - start;
    assert!(
        after <= 16 * MS,
        "tripped {} ms after the line stuck",
        after as f64 / 1e6
    );
    assert!(!powered(&tw.faulty));
}

// --- Requests, determinism, header, configuration ----------------------------------------------

#[test]
fn invalid_requests_are_refused() {
    let mut p = new_plant(&quiet());
    let refused = |p: &mut Plant, r: SimRequest, reason: RejectReason| {
        let resp = p.apply_request(&r);
        assert_eq!((resp.accepted, resp.reason), (0, reason.as_u32()), "{r:?}");
        assert_eq!(resp.t_ns, p.t_ns());
    };
    let inj = |fault: u32, joint: u32, m: f64| SimRequest {
        kind: sim_kind::INJECT,
        fault,
        joint,
        _reserved: 0,
        magnitude: m,
        at_ns: 0,
        duration_ns: 0,
    };
    refused(
        &mut p,
        SimRequest {
            kind: 99,
            ..SimRequest::default()
        },
        RejectReason::InvalidRequest,
    );
    refused(
        &mut p,
        SimRequest {
            kind: 0,
            ..SimRequest::default()
        },
        RejectReason::InvalidRequest,
    );
    refused(&mut p, inj(0, 0, 1.0), RejectReason::InvalidRequest);
    refused(&mut p, inj(1000, 0, 1.0), RejectReason::InvalidRequest);
    refused(
        &mut p,
        inj(PlantFault::EncoderJump.as_u32(), 4, 1.0),
        RejectReason::OutOfRange,
    );
    refused(
        &mut p,
        inj(PlantFault::EncoderJump.as_u32(), u32::MAX, 1.0),
        RejectReason::OutOfRange,
    );
    refused(
        &mut p,
        inj(PlantFault::PotDrift.as_u32(), 0, f64::NAN),
        RejectReason::InvalidRequest,
    );
    refused(
        &mut p,
        inj(PlantFault::ExternalTorque.as_u32(), 0, f64::INFINITY),
        RejectReason::InvalidRequest,
    );
    refused(
        &mut p,
        inj(PlantFault::FtOffset.as_u32(), 2, 1.0),
        RejectReason::OutOfRange,
    );
    refused(
        &mut p,
        request(sim_kind::DEADMAN, PlantFault::None, 0, 0.5, 0, 0),
        RejectReason::OutOfRange,
    );
    refused(
        &mut p,
        request(sim_kind::ESTOP, PlantFault::None, 0, f64::NAN, 0, 0),
        RejectReason::InvalidRequest,
    );
    refused(
        &mut p,
        request(sim_kind::PATIENT_TORQUE, PlantFault::None, 4, 1.0, 0, 0),
        RejectReason::OutOfRange,
    );
    refused(
        &mut p,
        request(sim_kind::PATIENT_TORQUE, PlantFault::None, 0, 1.0e6, 0, 0),
        RejectReason::OutOfRange,
    );
    refused(
        &mut p,
        request(
            sim_kind::PATIENT_TORQUE,
            PlantFault::None,
            0,
            f64::NAN,
            0,
            0,
        ),
        RejectReason::InvalidRequest,
    );
    // Nothing of it reached the plant.
    let t = p.truth();
    assert_eq!(
        (
            t.fault_kind,
            t.flags & (truth_bits::ESTOP_PRESSED | truth_bits::DEADMAN_HELD)
        ),
        (0, 0)
    );
    assert!(t.patient_torque_nm.iter().all(|&x| x == 0.0));
    // The fault table is bounded: when full, a further fault is refused as busy.
    for _ in 0..super::faults::MAX_FAULTS {
        inject(&mut p, PlantFault::EncoderJump, 0, 1.0, 0);
    }
    refused(
        &mut p,
        inj(PlantFault::EncoderJump.as_u32(), 0, 1.0),
        RejectReason::Busy,
    );
    // Dead-man and e-stop inputs.
    assert_eq!(
        p.apply_request(&request(sim_kind::DEADMAN, PlantFault::None, 0, 1.0, 0, 0))
            .accepted,
        1
    );
    assert!(p.sensors().inputs & input_bits::DEADMAN_HELD != 0);
    assert!(p.truth().flags & truth_bits::DEADMAN_HELD != 0);
}

#[test]
fn a_dead_man_release_and_an_estop_can_be_placed_on_an_exact_cycle() {
    let mut p = new_plant(&PlantConfig::default());
    let hold = request(sim_kind::DEADMAN, PlantFault::None, 0, 1.0, 0, 0);
    assert_eq!(p.apply_request(&hold).accepted, 1);
    let t0 = p.t_ns();
    let release_at = t0 + 5_000_000;
    let release = request(sim_kind::DEADMAN, PlantFault::None, 0, 0.0, release_at, 0);
    assert_eq!(p.apply_request(&release).accepted, 1);
    let estop_at = t0 + 8_000_000;
    let press = request(sim_kind::ESTOP, PlantFault::None, 0, 1.0, estop_at, 0);
    assert_eq!(p.apply_request(&press).accepted, 1);
    // Still held until the cycle at release_at; the e-stop waits for its own time.
    while p.t_ns() < release_at {
        assert!(
            p.sensors().inputs & input_bits::DEADMAN_HELD != 0,
            "released early at {}",
            p.t_ns()
        );
        p.step(None, None);
    }
    assert_eq!(p.t_ns(), release_at);
    assert!(p.sensors().inputs & input_bits::DEADMAN_HELD == 0);
    assert!(p.sensors().inputs & input_bits::ESTOP_PRESSED == 0);
    while p.t_ns() < estop_at {
        p.step(None, None);
    }
    assert!(p.sensors().inputs & input_bits::ESTOP_PRESSED != 0);
    assert!(p.truth().flags & truth_bits::ESTOP_PRESSED != 0);
}

#[test]
fn an_amplifier_refuses_a_setpoint_that_is_not_finite_or_over_its_limit() {
    let mut p = new_plant(&PlantConfig::default());
    p.apply_request(&request(sim_kind::DEADMAN, PlantFault::None, 0, 1.0, 0, 0));
    let limit = armin().joints[1].actuator.current_limit_a;
    for bad in [f64::NAN, f64::INFINITY, 2.0 * limit] {
        let mut amp = AmpOutputs::zeroed();
        amp.n_joints = 4;
        let mut safety = SafetyOutputs::zeroed();
        safety.relay_close = 1;
        for k in 0..5u32 {
            amp.header.t_ns = p.t_ns();
            amp.enable = 0b1111;
            amp.current_a = [0.0; MAX_JOINTS];
            amp.current_a[1] = if k >= 2 { bad } else { 0.1 };
            safety.header.t_ns = p.t_ns();
            safety.watchdog_level = k % 2;
            p.step(Some(&amp), Some(&safety));
            let t = p.truth();
            assert!(t.motor_current_a[1].is_finite() && t.motor_current_a[1].abs() <= limit);
        }
        assert_ne!(p.sensors().amp_fault & 0b10, 0, "{bad}: no fault shown");
        assert_eq!(p.truth().motor_current_a[1], 0.0, "{bad}: still driving");
        // Disabling clears it.
        amp.enable = 0;
        amp.header.t_ns = p.t_ns();
        p.step(Some(&amp), Some(&safety));
        assert_eq!(p.sensors().amp_fault & 0b10, 0);
    }
}

#[test]
fn same_seed_and_inputs_give_identical_samples() {
    let run = |seed: u64| {
        let mut p = Plant::new(
            &armin(),
            &patient(),
            &PlantConfig::default(),
            PERIOD,
            T0,
            seed,
            1,
        );
        let mut sup = Pulser::new();
        let mut samples = Vec::new();
        p.apply_request(&request(
            sim_kind::PATIENT_TORQUE,
            PlantFault::None,
            3,
            3.0,
            0,
            0,
        ));
        inject(&mut p, PlantFault::SensorNoise, 1, 3.0, T0 + 100 * MS);
        inject(&mut p, PlantFault::EncoderStuck, 2, 0.0, T0 + 200 * MS);
        for k in 0..400u64 {
            let amp = amp_out(
                0b1111,
                [0.1 * (k % 7) as f64, 0.0, 0.2, -0.1, 0.0, 0.0, 0.0, 0.0],
            );
            sup.relay_close = u32::from(k > 50);
            p.step(
                if k % 13 == 0 { None } else { Some(&amp) },
                Some(&sup.next()),
            );
            samples.push((p.sensors(), p.truth()));
        }
        samples
    };
    let a = run(5);
    let b = run(5);
    assert!(
        a == b,
        "same seed, same inputs: identical sensors and truth"
    );
    let c = run(6);
    assert!(
        a.iter().zip(&c).any(|(x, y)| x.0.pot_adc != y.0.pot_adc),
        "another seed gives other noise"
    );
    assert!(
        a.iter().any(|(_, t)| t.flags & truth_bits::POWERED != 0),
        "the run was powered"
    );
}

#[test]
fn headers_carry_cycle_time_and_instance() {
    let mut p = Plant::new(&armin(), &patient(), &quiet(), 2 * PERIOD, T0, 1, 4242);
    for n in 0..5u64 {
        for h in [p.sensors().header, p.tick().header, p.truth().header] {
            assert_eq!(
                (h.seq, h.source_seq, h.t_ns, h.instance),
                (n, 0, T0 + n * 2 * PERIOD, 4242)
            );
        }
        assert_eq!(p.tick().period_ns, 2 * PERIOD);
        assert_eq!(p.cycle(), n);
        p.step(None, None);
    }
    let s = p.sensors();
    assert_eq!((s.n_joints, s.n_ft), (4, armin().ft_sensors.len() as u32));
}

#[test]
fn initial_posture_is_configurable_and_inside_the_range_of_motion() {
    let robot = armin();
    let derived = PlantConfig::default().initial_posture(&robot);
    for (j, joint) in robot.joints.iter().enumerate() {
        assert!(
            derived[j] > joint.limits.rom_min && derived[j] < joint.limits.rom_max,
            "joint {j}"
        );
    }
    let config = PlantConfig {
        initial_posture_deg: Some(vec![60.0, 0.0, 0.0, 30.0]),
        ..quiet()
    };
    config.validate(&robot, PERIOD).unwrap();
    let p = Plant::new(&robot, &patient(), &config, PERIOD, T0, 1, 1);
    let q = p.truth().q;
    for (j, deg) in [60.0, 0.0, 0.0, 30.0].iter().enumerate() {
        assert!((q[j] - deg * DEG).abs() < 1e-12);
    }
}

#[test]
fn plant_config_validation_names_the_key() {
    let robot = armin();
    PlantConfig::default().validate(&robot, PERIOD).unwrap();
    let bad = |c: PlantConfig, key: &str| {
        let e = c.validate(&robot, PERIOD).unwrap_err();
        assert!(e.key.starts_with(key), "{} vs {key}", e.key);
    };
    let d = PlantConfig::default;
    bad(PlantConfig { substeps: 0, ..d() }, "plant.substeps");
    bad(
        PlantConfig {
            initial_posture_deg: Some(vec![60.0, 0.0, 0.0]),
            ..d()
        },
        "plant.initial_posture_deg",
    );
    bad(
        PlantConfig {
            initial_posture_deg: Some(vec![10.0, 0.0, 0.0, 30.0]),
            ..d()
        },
        "plant.initial_posture_deg[0]",
    );
    bad(
        PlantConfig {
            initial_posture_deg: Some(vec![60.0, 0.0, f64::NAN, 30.0]),
            ..d()
        },
        "plant.initial_posture_deg[2]",
    );
    bad(
        PlantConfig {
            amp_bandwidth_hz: 0.0,
            ..d()
        },
        "plant.amp_bandwidth_hz",
    );
    bad(
        PlantConfig {
            watchdog_max_interval_ms: 40.0,
            ..d()
        },
        "plant.watchdog_max_interval_ms",
    );
    bad(
        PlantConfig {
            watchdog_min_interval_ms: 12.0,
            ..d()
        },
        "plant.watchdog_min_interval_ms",
    );
    bad(
        PlantConfig {
            watchdog_min_interval_ms: 2.5,
            watchdog_max_interval_ms: 2.9,
            ..d()
        },
        "plant.watchdog_max_interval_ms",
    );
    bad(
        PlantConfig {
            watchdog_rearm_edges: 0,
            ..d()
        },
        "plant.watchdog_rearm_edges",
    );
    bad(
        PlantConfig {
            pot_noise_scale: -1.0,
            ..d()
        },
        "plant.pot_noise_scale",
    );
    bad(
        PlantConfig {
            current_noise_std_a: f64::NAN,
            ..d()
        },
        "plant.current_noise_std_a",
    );
    bad(
        PlantConfig {
            ft_force_noise_std_n: -0.1,
            ..d()
        },
        "plant.ft_force_noise_std_n",
    );
    bad(
        PlantConfig {
            ft_torque_noise_std_nm: 1e3,
            ..d()
        },
        "plant.ft_torque_noise_std_nm",
    );
    bad(
        PlantConfig {
            end_stop_stiffness: 1.0,
            ..d()
        },
        "plant.end_stop_stiffness",
    );
    bad(
        PlantConfig {
            end_stop_damping: -1.0,
            ..d()
        },
        "plant.end_stop_damping",
    );
    bad(
        PlantConfig {
            friction_smoothing_speed: 0.0,
            ..d()
        },
        "plant.friction_smoothing_speed",
    );
    // Parsing: unknown keys are refused, absent keys take defaults.
    let parsed: PlantConfig =
        toml::from_str("substeps = 20\ninitial_posture_deg = [60, 0, 0, 30]").unwrap();
    assert_eq!((parsed.substeps, parsed.amp_bandwidth_hz), (20, 2000.0));
    assert!(toml::from_str::<PlantConfig>("substep = 20").is_err());
}

#[test]
fn the_stop_service_releases_the_dead_man_and_presses_the_estop_and_nothing_else() {
    let mut p = new_plant(&PlantConfig::default());
    let held = |p: &Plant| p.sensors().inputs & input_bits::DEADMAN_HELD != 0;
    let none = PlantFault::None;
    // A press, an injection, a patient torque and an e-stop release are refused there.
    for req in [
        request(sim_kind::DEADMAN, none, 0, 1.0, 0, 0),
        request(sim_kind::INJECT, PlantFault::EncoderJump, 0, 1.0, 0, 0),
        request(sim_kind::PATIENT_TORQUE, none, 0, 1.0, 0, 0),
        request(sim_kind::ESTOP, none, 0, 0.0, 0, 0),
        request(sim_kind::CLEAR_FAULTS, none, 0, 0.0, 0, 0),
    ] {
        let r = p.apply_stop_request(&req);
        assert_eq!(
            (r.accepted, r.reason),
            (0, RejectReason::InvalidRequest.as_u32()),
            "{req:?}"
        );
    }
    let t = p.truth();
    assert_eq!(
        (t.fault_kind, held(&p)),
        (0, false),
        "a refused request acted"
    );
    assert!(t.patient_torque_nm.iter().all(|&x| x == 0.0));
    // The stops themselves act as over the ordinary service.
    assert_eq!(
        p.apply_request(&request(sim_kind::DEADMAN, none, 0, 1.0, 0, 0))
            .accepted,
        1
    );
    let release = request(sim_kind::DEADMAN, none, 0, 0.0, 0, 0);
    assert_eq!(p.apply_stop_request(&release).accepted, 1);
    assert!(!held(&p));
    let press = request(sim_kind::ESTOP, none, 0, 1.0, 0, 0);
    assert_eq!(p.apply_stop_request(&press).accepted, 1);
    assert!(p.sensors().inputs & input_bits::ESTOP_PRESSED != 0);
}

// --- Holding without power (the robot file's `unpowered_hold`) ---------------------------------

/// ARMin III with every joint's `unpowered_hold = "none"` replaced by `hold`.
fn armin_held_by(hold: &str) -> Robot {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/armin3.toml");
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains("unpowered_hold = \"none\""));
    let text = text.replace("unpowered_hold = \"none\"", hold);
    Robot::from_toml_str(&text, Path::new("robots/edited.toml")).unwrap()
}

/// The review's posture: the arm raised to 100 deg elevation, elbow at 70 deg.
const RAISED: [f64; 4] = [100.0, 0.0, 0.0, 70.0];

/// Runs the unpowered plant; returns the peak speed per joint (rad/s) and the final truth.
fn descend(p: &mut Plant, cycles: usize) -> ([f64; 4], ipc_types::GroundTruth) {
    let mut peak = [0.0f64; 4];
    for _ in 0..cycles {
        p.step(None, None);
        assert!(!powered(p));
        let t = p.truth();
        for j in 0..4 {
            assert!(t.q[j].is_finite() && t.qd[j].is_finite());
            peak[j] = peak[j].max(t.qd[j].abs());
        }
    }
    (peak, p.truth())
}

#[test]
fn without_any_hold_the_raised_arm_falls_onto_the_elevation_stop() {
    // What the review found, and what ARMin III as declared (friction and spring only) does.
    let robot = armin();
    let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let (peak, t) = descend(&mut p, 3000);
    assert!(
        (t.q[0] - robot.joints[0].limits.stop_min).abs() < 0.5 * DEG,
        "on the lower stop: {} deg",
        t.q[0] / DEG
    );
    assert!(
        peak[0] > 60.0 * DEG,
        "a fall, not a sinking: {} deg/s",
        peak[0] / DEG
    );
    assert!(
        peak[3] > 30.0 * DEG,
        "the elbow falls too: {} deg/s",
        peak[3] / DEG
    );
}

#[test]
fn dynamic_braking_bounds_the_descent_to_the_analytic_terminal_speed() {
    // With shorted windings the joint sinks at the speed where the braking torque
    // (k_t^2 / R * N^2 + viscous friction) * qd balances the residual torque
    // |spring - gravity| - breakaway; inertia settles to it within tens of milliseconds.
    let robot = armin_held_by("unpowered_hold = \"dynamic_braking\"");
    let loaded = robot.with_patient(&patient());
    let damping: Vec<f64> = robot
        .joints
        .iter()
        .map(|j| j.actuator.dynamic_braking_damping() + j.friction.viscous_nm_s_per_rad)
        .collect();
    assert!((damping[0] - 24.79).abs() < 0.01, "{damping:?}");
    let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let q0 = p.truth().q;
    let mut peak = [0.0f64; 4];
    let mut terminal_max = [0.0f64; 4];
    for cycle in 0..3000 {
        p.step(None, None);
        assert!(!powered(&p));
        let t = p.truth();
        let mut q = [0.0; MAX_JOINTS];
        q[..4].copy_from_slice(&t.q[..4]);
        let g = loaded.gravity_torque(&q);
        let s = loaded.spring_torque(&q);
        for j in 0..4 {
            let residual = (s[j] - g[j]).abs() - robot.joints[j].friction.static_nm;
            let terminal = residual.max(0.0) / damping[j];
            terminal_max[j] = terminal_max[j].max(terminal);
            peak[j] = peak[j].max(t.qd[j].abs());
            if cycle >= 100 && t.q[0] > robot.joints[0].limits.stop_min + 1.0 * DEG {
                assert!(
                    (t.qd[j].abs() - terminal).abs() < 0.1 * terminal + 0.2 * DEG,
                    "joint {j} at {} deg: {} deg/s, terminal {} deg/s",
                    t.q[j] / DEG,
                    t.qd[j] / DEG,
                    terminal / DEG
                );
            }
        }
    }
    for j in 0..4 {
        assert!(
            peak[j] <= 1.05 * terminal_max[j] + 0.2 * DEG,
            "joint {j}: peak {} deg/s above the terminal {} deg/s",
            peak[j] / DEG,
            terminal_max[j] / DEG
        );
    }
    // It still sinks (slowly): dynamic braking slows the arm, it does not hold it.
    let t = p.truth();
    assert!(
        q0[0] - t.q[0] > 5.0 * DEG,
        "sank {} deg",
        (q0[0] - t.q[0]) / DEG
    );
    assert!(peak[0] < 40.0 * DEG, "{} deg/s", peak[0] / DEG);
}

#[test]
fn a_brake_holds_the_raised_arm_below_its_torque_and_slips_beyond_it() {
    let robot = armin_held_by("unpowered_hold = \"brake\"\nbrake_torque_nm = 30.0");
    let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let dev = run_unpowered(&mut p, 2000);
    assert!(
        dev.iter().all(|&d| d < 0.2 * DEG),
        "held: moved {:?} deg",
        dev.map(|d| d / DEG)
    );
    // A brake weaker than the residual torque on the elevation slips: the arm descends, but
    // slower than with no brake at all.
    let weak = armin_held_by("unpowered_hold = \"brake\"\nbrake_torque_nm = 2.0");
    let mut p = Plant::new(&weak, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let (peak_weak, t) = descend(&mut p, 3000);
    assert!(
        RAISED[0] * DEG - t.q[0] > 10.0 * DEG,
        "slipped to {} deg",
        t.q[0] / DEG
    );
    let mut p = Plant::new(&armin(), &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let (peak_none, _) = descend(&mut p, 3000);
    assert!(
        peak_weak[0] < peak_none[0],
        "{} vs {} deg/s",
        peak_weak[0] / DEG,
        peak_none[0] / DEG
    );
}

#[test]
fn a_brake_is_released_only_while_io_energises_its_line_with_power_on() {
    // With the relay closed and io's release bits set the brakes are released and the windings
    // driven: without current the arm moves. The same powered plant without release bits holds
    // the arm on its brakes.
    let robot = armin_held_by("unpowered_hold = \"brake\"\nbrake_torque_nm = 30.0");
    let released = AmpOutputs {
        brake_release: 0b1111,
        ..no_current()
    };
    for (amp, moves) in [(released, true), (no_current(), false)] {
        let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
        let mut sup = Pulser::new();
        power_on(&mut p, &mut sup, &amp);
        let q0 = p.truth().q;
        for _ in 0..300 {
            p.step(Some(&amp), Some(&sup.next()));
        }
        assert!(powered(&p));
        let moved = (p.truth().q[0] - q0[0]).abs();
        if moves {
            assert!(
                moved > 5.0 * DEG,
                "released, the arm falls: {} deg",
                moved / DEG
            );
        } else {
            assert!(
                moved < 0.2 * DEG,
                "engaged, the brake holds: {} deg",
                moved / DEG
            );
        }
    }
}

#[test]
fn a_release_bit_without_power_or_without_a_fresh_io_output_releases_nothing() {
    let robot = armin_held_by("unpowered_hold = \"brake\"\nbrake_torque_nm = 30.0");
    let released = AmpOutputs {
        brake_release: 0b1111,
        ..no_current()
    };
    // Relay open: the bits alone do not release (the coils are fed through the relay).
    let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let q0 = p.truth().q;
    for _ in 0..300 {
        p.step(Some(&released), None);
    }
    assert!(!powered(&p));
    assert!((p.truth().q[0] - q0[0]).abs() < 0.2 * DEG);
    // Powered and released, then io falls silent: the line drops after one missed output and
    // the brake catches the falling arm.
    let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &released);
    for _ in 0..20 {
        p.step(Some(&released), Some(&sup.next()));
    }
    for _ in 0..500 {
        p.step(None, Some(&sup.next()));
    }
    let caught = p.truth().q[0];
    for _ in 0..500 {
        p.step(None, Some(&sup.next()));
    }
    assert!(powered(&p));
    assert!(
        (p.truth().q[0] - caught).abs() < 0.01 * DEG,
        "held once caught"
    );
    assert!(caught > robot.joints[0].limits.stop_min + 10.0 * DEG);
}

/// Elevation descent (deg) over 1 s after the brakes' lines drop with the relay closed, for a
/// brake of `engagement` s.
fn descent_with_engagement(engagement: &str) -> f64 {
    let robot = armin_held_by(&format!(
        "unpowered_hold = \"brake\"\nbrake_torque_nm = 36.0{engagement}"
    ));
    let released = AmpOutputs {
        brake_release: 0b1111,
        ..holding_current(&robot.with_patient(&patient()), &deg_vector(RAISED))
    };
    let mut p = Plant::new(&robot, &patient(), &posture(RAISED), PERIOD, T0, 1, 1);
    let mut sup = Pulser::new();
    power_on(&mut p, &mut sup, &released);
    let q0 = p.truth().q[0];
    // The relay opens (the e-stop): amplifiers off, the brakes' coils without power.
    for _ in 0..1000 {
        sup.relay_close = 0;
        p.step(Some(&no_current()), Some(&sup.next()));
    }
    assert!(!powered(&p));
    (q0 - p.truth().q[0]) / DEG
}

fn deg_vector(d: [f64; 4]) -> JointVector {
    let mut q = [0.0; MAX_JOINTS];
    for j in 0..4 {
        q[j] = d[j] * DEG;
    }
    q
}

#[test]
fn a_brakes_engagement_time_lets_the_arm_sink_before_it_holds() {
    let at_once = descent_with_engagement("");
    let after_20_ms = descent_with_engagement("\nbrake_engagement_time_s = 0.02");
    let after_100_ms = descent_with_engagement("\nbrake_engagement_time_s = 0.1");
    assert!(at_once < 0.05, "{at_once} deg");
    assert!(
        after_20_ms > at_once && after_20_ms < 1.0,
        "{after_20_ms} deg"
    );
    assert!(after_100_ms > 2.0 * after_20_ms, "{after_100_ms} deg");
}

/// The plant's loop (`cycle::run`) over in-memory ports on simulated time.
mod plant_loop {
    use super::*;
    use crate::cycle::{Pace, PlantPorts, PlantShell, run};
    use ::cycle::memory::{RecordingTx, ScriptedRx, SimClock, StopAt};
    use ::cycle::{Clock, Shell};
    use ipc_types::{ClockTick, GroundTruth, HwSensors};
    use std::rc::Rc;
    use std::time::Duration;

    struct NoOperator(StopAt);

    impl Shell for NoOperator {
        fn stop(&self) -> bool {
            self.0.stop()
        }
    }

    impl PlantShell for NoOperator {
        fn serve_requests(&mut self, _plant: &mut Plant) -> anyhow::Result<()> {
            Ok(())
        }
    }

    struct Rig {
        clock: Rc<SimClock>,
        sensors: RecordingTx<HwSensors>,
        ticks: RecordingTx<ClockTick>,
        truth: RecordingTx<GroundTruth>,
        amp: ScriptedRx<AmpOutputs>,
        safety: ScriptedRx<SafetyOutputs>,
    }

    impl Rig {
        fn new(start_ns: u64) -> Rig {
            let clock = SimClock::starting_at(start_ns);
            Rig {
                sensors: RecordingTx::new(&clock),
                ticks: RecordingTx::new(&clock),
                truth: RecordingTx::new(&clock),
                amp: ScriptedRx::new(&clock),
                safety: ScriptedRx::new(&clock),
                clock,
            }
        }

        fn outputs_for(&self, cycle_t: u64, at_ns: u64) {
            let mut amp = no_current();
            amp.header.t_ns = cycle_t;
            self.amp.arrive_at(at_ns, amp);
            let mut safety = Pulser::new().next();
            safety.header.t_ns = cycle_t;
            self.safety.arrive_at(at_ns, safety);
        }

        fn run(&self, plant: &mut Plant, pace: Pace, until_ns: u64) {
            let ports = PlantPorts {
                sensors: &self.sensors,
                clock: &self.ticks,
                truth: &self.truth,
                amp: &self.amp,
                safety: &self.safety,
            };
            let mut shell = NoOperator(StopAt::new(&self.clock, until_ns));
            run(plant, ports, pace, &*self.clock, &mut shell).unwrap();
        }

        fn sent_at(&self) -> Vec<u64> {
            self.sensors.sent().iter().map(|(at, _)| *at).collect()
        }
    }

    #[test]
    fn in_real_time_the_plant_samples_on_its_instants_and_steps_at_the_next() {
        let rig = Rig::new(T0 - PERIOD);
        let mut plant = new_plant(&quiet());
        rig.outputs_for(T0, T0 + 500_000);
        rig.run(&mut plant, Pace::RealTime, T0 + 2 * PERIOD + 1);
        assert_eq!(rig.sent_at(), [T0, T0 + PERIOD, T0 + 2 * PERIOD]);
        let ticks: Vec<u64> = rig
            .ticks
            .sent()
            .iter()
            .map(|(_, t)| t.header.t_ns)
            .collect();
        assert_eq!(ticks, [T0, T0 + PERIOD, T0 + 2 * PERIOD]);
        let truth = rig.truth.sent();
        assert_eq!(truth[0].0, T0 - PERIOD, "ground truth from the start");
        assert_eq!(truth[1].0, T0 + PERIOD, "then after each step");
        assert_eq!(truth[0].1.flags & truth_bits::LOCKSTEP, 0);
        // The sensors' timing stamps: the plant woke for each sample instant on its timer
        // (from the second on, the sleep at the end of the cycle before) and sent at once.
        for (at, sensors) in rig.sensors.sent() {
            assert_eq!(sensors.header.woke_ns, sensors.header.t_ns);
            assert_eq!(sensors.header.sent_ns, at);
        }
    }

    #[test]
    fn in_lockstep_the_plant_advances_when_both_outputs_are_in_or_after_the_timeout() {
        let rig = Rig::new(T0);
        let mut plant = new_plant(&quiet());
        // Cycle 0's outputs come 300 us of wall time in; cycle 1's never.
        rig.outputs_for(T0, T0 + 300_000);
        let timeout = Duration::from_millis(20);
        let pace = Pace::Lockstep {
            timeout,
            pacer: None,
        };
        rig.run(&mut plant, pace, T0 + 300_000 + 20 * MS + 1);
        assert_eq!(
            rig.sent_at(),
            [T0, T0 + 300_000, T0 + 300_000 + 20 * MS],
            "at once when both are in; after the timeout without them"
        );
        assert_eq!(plant.t_ns(), T0 + 3 * PERIOD);
        assert_ne!(rig.truth.sent()[0].1.flags & truth_bits::LOCKSTEP, 0);
        assert!(rig.clock.now_ns() >= T0 + 300_000 + 20 * MS);
    }
}
