//! The patient's limits in the supervisor's own channel (fault catalogue rows 18 and 19): the
//! soft range of motion of the controller's configuration plus a margin, and the therapy
//! speeds times a factor, judged from the encoder and potentiometer; and the refusal to enable
//! while a service runs with another configuration.

use super::*;

const DEG: f64 = std::f64::consts::PI / 180.0;
const DT: f64 = PERIOD as f64 * 1e-9;
/// Row 19's budget at 1 kHz: 5 ms.
const ROW_19_BUDGET_CYCLES: usize = 5;
const ELBOW: usize = 3;

/// The default configuration with the collision limits out of reach (the rig moves the joints
/// along prescribed paths), the patient's limits at their defaults.
fn patient_config() -> SupervisorConfig {
    SupervisorConfig {
        therapy_speed_factor: config().therapy_speed_factor,
        ..rig_config()
    }
}

/// The default soft range of motion with the elbow narrowed to 20..90 deg: a patient whose
/// range is well inside the robot's (0..123 deg).
fn narrow_elbow() -> SoftRom {
    let mut rom = exo_config::ControllerConfig::default().patient_soft_rom(robot());
    rom.min[ELBOW] = 20.0 * DEG;
    rom.max[ELBOW] = 90.0 * DEG;
    rom
}

fn therapy_speed(j: usize) -> f64 {
    robot().joints[j].limits.therapy_speed
}

fn failing(out: &SupervisorOutputs, code: FaultCode) -> bool {
    out.status.failing_checks & code.check_bit() != 0
}

#[test]
fn a_joint_driven_past_the_patients_range_is_stopped_within_5_ms() {
    let c = patient_config();
    let limit = 90.0 * DEG + c.patient_rom_margin_deg * DEG;
    // The patient's limit lies well inside the robot's hard range: only the new check can
    // catch this.
    let hard_max = robot().joints[ELBOW].limits.rom_max + c.hard_limit_margin(robot())[ELBOW];
    assert!(limit < hard_max - 10.0 * DEG);
    let mut rig = Rig::with_patient_rom(&c, &narrow_elbow());
    rig.enable();
    // A command stream drives the elbow up at half its therapy speed (no speed limit is near):
    // up to just inside the limit and held there for a second, without a trip.
    let step = 0.5 * therapy_speed(ELBOW) * DT;
    let inside = limit - 0.5 * DEG;
    while rig.q[ELBOW] < inside {
        rig.q[ELBOW] = (rig.q[ELBOW] + step).min(inside);
        rig.cycle();
        assert_eq!(rig.state(), SafetyState::Enabled, "at {}", rig.q[ELBOW]);
    }
    rig.expect_no_change(1000, |_| {});
    // On beyond it, driven by its own command (nothing external pushes it: the rig's
    // observer sees no external torque): category 0 within the budget from the first cycle
    // the joint is beyond. A push by the patient is category 1 (catalogue tests).
    let mut beyond_since: Option<usize> = None;
    for k in 0..2000 {
        rig.q[ELBOW] += step;
        if rig.q[ELBOW] > limit {
            beyond_since.get_or_insert(k);
        }
        let out = rig.cycle();
        if out.status.state == SafetyState::Fault.as_u32() {
            assert_eq!(out.status.fault, FaultCode::PatientRange.as_u32());
            assert_eq!(out.status.fault_joint, ELBOW as u32);
            assert_eq!(out.outputs.relay_close, 0);
            let since = beyond_since.expect("tripped before the joint left the range");
            let cycles = k - since + 1;
            assert!(
                cycles <= ROW_19_BUDGET_CYCLES,
                "{cycles} cycles beyond the patient's range before the relay opened"
            );
            return;
        }
    }
    panic!("no stop with the elbow at {} deg", rig.q[ELBOW] / DEG);
}

#[test]
fn a_joint_driven_faster_than_its_therapy_speed_times_the_factor_is_a_category_0_stop() {
    let c = patient_config();
    // The joints whose patient limit lies below the robot's soft speed limit.
    for j in [0, 1] {
        let mut rig = Rig::with_patient_rom(&c, &narrow_elbow());
        rig.q[j] = robot().joints[j].limits.rom_min + 0.35;
        rig.q_prev[j] = rig.q[j];
        rig.q0[j] = rig.q[j];
        rig.pot_lagged[j] = rig.q[j];
        rig.enable();
        // At the therapy speed itself: allowed.
        for _ in 0..100 {
            rig.q[j] += therapy_speed(j) * DT;
            assert_eq!(rig.cycle().status.state, SafetyState::Enabled.as_u32());
        }
        // 20 % above the patient's limit, and still below the robot's soft limit.
        let v = 1.2 * c.therapy_speed_factor * therapy_speed(j);
        assert!(v < c.soft_overspeed_factor * joint_speed(j), "joint {j}");
        let mut cycles = 0;
        loop {
            rig.q[j] += v * DT;
            cycles += 1;
            let out = rig.cycle();
            // Driven by its own command (nothing external explains the speed): category 0.
            if out.status.state == SafetyState::Fault.as_u32() {
                assert_eq!(out.status.fault, FaultCode::TherapyOverspeed.as_u32());
                assert_eq!(out.status.fault_joint, j as u32);
                assert_eq!(out.outputs.relay_close, 0);
                // Two confirmed samples (the potentiometer moving the same way): row 18's 5 ms.
                assert!(cycles <= 5, "joint {j}: {cycles} cycles");
                break;
            }
            assert!(cycles < 5, "joint {j}: no fault after {cycles} cycles");
        }
    }
}

#[test]
fn therapy_inside_the_patients_range_and_speeds_trips_nothing() {
    let c = patient_config();
    let rom = narrow_elbow();
    let mut rig = Rig::with_patient_rom(&c, &rom);
    let n = rig.n;
    // Every joint from the middle of its soft range, out to both soft limits and back, with
    // its therapy speed as the peak speed (a sine between the soft limits).
    let mid: Vec<f64> = (0..n).map(|j| 0.5 * (rom.min[j] + rom.max[j])).collect();
    let amp: Vec<f64> = (0..n).map(|j| 0.5 * (rom.max[j] - rom.min[j])).collect();
    rig.q[..n].copy_from_slice(&mid);
    rig.q_prev[..n].copy_from_slice(&mid);
    rig.q0[..n].copy_from_slice(&mid);
    rig.pot_lagged[..n].copy_from_slice(&mid);
    rig.enable();
    let mut phase = vec![0.0; n];
    for _ in 0..6000 {
        for j in 0..n {
            phase[j] += therapy_speed(j) / amp[j] * DT;
            rig.q[j] = mid[j] + amp[j] * phase[j].sin();
        }
        let out = rig.cycle();
        assert_eq!(
            rig.state(),
            SafetyState::Enabled,
            "{:?} at {:?}",
            out.transition,
            &rig.q[..n]
        );
    }
}

#[test]
fn with_the_relay_open_the_patients_limits_only_refuse_enable() {
    let c = patient_config();
    let mut rig = Rig::with_patient_rom(&c, &narrow_elbow());
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    // The unpowered arm moved by hand beyond the patient's range: nothing latches.
    let target = (90.0 + c.patient_rom_margin_deg + 3.0) * DEG;
    while rig.q[ELBOW] < target {
        rig.q[ELBOW] = (rig.q[ELBOW] + 0.5 * therapy_speed(ELBOW) * DT).min(target);
        rig.cycle();
        assert_ne!(rig.state(), SafetyState::Fault);
    }
    let out = rig.cycles(20);
    assert_eq!(
        rig.state(),
        SafetyState::Off,
        "enable would be refused: not Ready"
    );
    assert!(failing(&out, FaultCode::PatientRange));
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
    // Moved fast by hand inside the range: nothing latches, enable refused meanwhile.
    let v = 1.3 * c.therapy_speed_factor * therapy_speed(ELBOW);
    for _ in 0..30 {
        rig.q[ELBOW] -= v * DT;
        rig.cycle();
        assert_eq!(rig.state(), SafetyState::Off);
    }
    assert!(failing(
        rig.last.as_ref().unwrap(),
        FaultCode::TherapyOverspeed
    ));
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultPersists.as_u32())
    );
    // Back at rest inside the range, and still for the settle time: enable accepted.
    rig.cycles(50);
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason, r.joint),
        (0, RejectReason::JointMoving.as_u32(), ELBOW as u32)
    );
    rig.settle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.accepted, 1, "{r:?}");
}

#[test]
fn a_service_with_another_configuration_refuses_enable_until_it_agrees() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let report = |service, hash| ShellFact::ConfigurationReport {
        service,
        hash: Some([hash; 16]),
    };
    assert!(rig.sup.observe(&report(ServiceId::Supervisor, 1)));
    assert!(rig.sup.observe(&report(ServiceId::Io, 1)));
    assert!(rig.sup.observe(&report(ServiceId::Controller, 2)));
    assert_eq!(
        rig.sup.configuration_mismatch(),
        Some(ServiceId::Controller)
    );
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::ConfigurationMismatch.as_u32())
    );
    rig.cycles(3);
    assert_eq!(
        rig.state(),
        SafetyState::Off,
        "enable would be refused: not Ready"
    );
    assert_eq!(
        rig.last.unwrap().status.enable_blocked,
        RejectReason::ConfigurationMismatch.as_u32()
    );
    assert_eq!(rig.last.unwrap().outputs.relay_close, 0);
    // The controller restarted with the stack's files.
    assert!(rig.sup.observe(&report(ServiceId::Controller, 1)));
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.accepted, 1, "{r:?}");
    assert_eq!(rig.cycle().outputs.relay_close, 1);
}

#[test]
fn a_foreign_publisher_with_the_relay_closed_is_a_category_1_stop_and_blocks_reset() {
    let mut rig = Rig::new();
    rig.start();
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.accepted, 1, "{r:?}");
    assert_eq!(rig.cycle().outputs.relay_close, 1);

    let foreign = |pid| ShellFact::ForeignPublisher {
        topic: WatchedTopic::Command,
        pid,
    };
    assert!(rig.sup.observe(&foreign(Some(4242))));
    // Its samples are dropped (the process does that), the stack's own still flow: the arm is
    // stopped, held and lowered under power, then the relay opens.
    let out = rig.cycle();
    assert_eq!(out.outputs.relay_close, 1, "the raised arm is not dropped");
    assert_ne!(out.status.alarms & alarm_bits::FAULT_STOP, 0);
    assert_eq!(out.status.fault, FaultCode::ForeignPublisher.as_u32());
    assert_eq!(out.status.fault_value, 4242.0, "the fault names the pid");
    rig.complete_fault_stop(FaultCode::ForeignPublisher, |_| {});
    assert_eq!(rig.cycle().outputs.relay_close, 0);
    let r = rig.request(operator_kind::RESET);
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::ForeignPublisher.as_u32())
    );
    rig.cycles(3);
    assert_eq!(rig.state(), SafetyState::Fault);

    assert!(rig.sup.observe(&foreign(None)));
    rig.settle();
    let r = rig.request(operator_kind::RESET);
    assert_eq!(r.accepted, 1, "{r:?}");
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Ready);
}

#[test]
fn a_foreign_publisher_latches_with_the_relay_open_too() {
    let mut rig = Rig::new();
    rig.start();
    assert_eq!(rig.state(), SafetyState::Ready);
    rig.sup.observe(&ShellFact::ForeignPublisher {
        topic: WatchedTopic::Clock,
        pid: Some(7),
    });
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Fault);
    rig.buttons |= input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.accepted, 0);
    assert_eq!(rig.cycle().outputs.relay_close, 0);
}

#[test]
fn the_patients_range_during_a_lowering_holds_and_the_fault_lowering_does_not_latch_it_again() {
    let c = patient_config();
    let rom = narrow_elbow();
    let rest = robot().joints[ELBOW].limits.rest;
    // The robot's rest posture lies outside this patient's elbow range.
    assert!(rest < rom.min[ELBOW] - c.patient_rom_margin_deg * DEG);
    let mut rig = Rig::with_patient_rom(&c, &rom);
    for q in [
        &mut rig.q,
        &mut rig.q_prev,
        &mut rig.q0,
        &mut rig.pot_lagged,
    ] {
        q[ELBOW] = 60.0 * DEG;
    }
    rig.enable();
    assert_eq!(rig.request(operator_kind::REST).accepted, 1);
    rig.cycle();
    assert_eq!(rig.state(), SafetyState::Lowering);
    // The session's lowering takes the elbow down towards the robot's rest posture, out of
    // the patient's range: instead of cutting power, a category 1 stop.
    let step = 0.5 * therapy_speed(ELBOW) * DT;
    let mut k = 0;
    loop {
        rig.q[ELBOW] -= step;
        let out = rig.cycle();
        assert_ne!(out.status.state, SafetyState::Fault.as_u32(), "category 0");
        assert_eq!(out.outputs.relay_close, 1);
        if out.status.alarms & alarm_bits::FAULT_STOP != 0 {
            assert_eq!(out.status.fault, FaultCode::PatientRange.as_u32());
            let tr = out.transition.unwrap();
            assert_eq!(
                (tr.from, tr.to),
                (SafetyState::Lowering, SafetyState::Stopping)
            );
            break;
        }
        k += 1;
        assert!(k < 5_000, "never left the patient's range");
    }
    // Stopped, held, then lowered (the check fails all the way down and latches nothing
    // again); the relay opens at rest, Fault patient_range.
    rig.complete_fault_stop(FaultCode::PatientRange, |_| {});
}
