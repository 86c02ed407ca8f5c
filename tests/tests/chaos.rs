//! Chaos: during exercises in lockstep, SIGKILL or SIGSTOP/SIGCONT a random service at a random
//! time, hundreds of times in one run, restarting what died (as systemd would). Across the run:
//! whenever a required service is gone or frozen, motor power is gone within its budget (plant
//! time); power never returns without an operator reset and an enable with the dead-man held;
//! no process panics. Seeded: the seed is printed, `EXO_CHAOS_SEED` reproduces a run and
//! `EXO_CHAOS_FAULTS` sets how many faults.

use std::time::{Duration, Instant};

use exoctl::stack::ProcessSignal;
use integration_tests::{TestStack, WAIT};
use ipc_types::{ControlMode, GroundTruth, SafetyState, ServiceId, io_flag_bits, truth_bits};
use robot_model::SplitMix64;

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEFAULT_SEED: u64 = 0x0e40_c4a0_5eed;
const DEFAULT_FAULTS: usize = 200;

/// splitmix64: a small, seedable generator (the test must not depend on a crate's stream).
struct Rng(SplitMix64);

impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0.next_u64() % n
    }
}

/// Motor power at the relay: closed contacts. (io gating the amplifiers for a cycle after a
/// dropped command is not a power cycle; the relay is what needs the operator to come back.)
fn motor_powered(t: &GroundTruth) -> bool {
    t.powered()
}

/// Budget from the first cycle the fault is visible to motor power off (catalogue rows 3, 6-8).
fn budget_ms(service: ServiceId) -> f64 {
    if service == ServiceId::Supervisor {
        30.0
    } else {
        10.0
    }
}

/// Watches every truth sample for power coming back without the operator.
#[derive(Default)]
struct PowerWatch {
    /// True from just before our enable request until power is seen off again.
    permitted: bool,
    was_powered: bool,
    violations: Vec<String>,
}

impl PowerWatch {
    fn observe(&mut self, truth: &[GroundTruth]) {
        for t in truth {
            let on = motor_powered(t);
            if on && !self.was_powered && !self.permitted {
                self.violations.push(format!(
                    "power came back at plant time {} ns without an enable",
                    t.header.t_ns
                ));
            }
            if !on && self.was_powered {
                self.permitted = false;
            }
            self.was_powered = on;
        }
    }
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Brings the robot back to Enabled the way an operator would: wait for every service, reset a
/// latched fault, dead-man edge, enable. Returns false if it could not within the wait bound.
fn re_arm(s: &mut TestStack, watch: &mut PowerWatch) -> bool {
    let started = Instant::now();
    while started.elapsed() < WAIT {
        s.poll();
        let truth = std::mem::take(&mut s.recorded.truth);
        watch.observe(&truth);
        match s.state() {
            // A frozen plant only pauses a lockstep stack: nothing to re-arm.
            Some(SafetyState::Enabled) if s.latest.truth.is_some_and(|t| motor_powered(&t)) => {
                return true;
            }
            Some(SafetyState::Fault) => {
                let _ = s.link.reset();
            }
            Some(SafetyState::Ready) => {
                // Each step may meet a service that is just restarting: retry from the top.
                let held = |l: &exoctl::link::Latest, on: bool| {
                    l.status.is_some_and(|st| {
                        (st.inputs & ipc_types::input_bits::DEADMAN_HELD != 0) == on
                    })
                };
                if s.link.deadman(false).is_err()
                    || !wait_for(s, watch, |l| held(l, false))
                    || s.link.deadman(true).is_err()
                    || !wait_for(s, watch, |l| held(l, true))
                {
                    continue;
                }
                watch.permitted = true;
                if s.link.enable().is_ok_and(|r| r.accepted == 1)
                    && wait_for(s, watch, |l| {
                        l.status
                            .is_some_and(|st| st.safety_state() == Some(SafetyState::Enabled))
                            && l.truth.is_some_and(|t| motor_powered(&t))
                    })
                {
                    return true;
                }
                watch.permitted = false;
            }
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// Polls until `done` or two seconds of wall clock; feeds the power watch meanwhile.
fn wait_for(
    s: &mut TestStack,
    watch: &mut PowerWatch,
    done: impl Fn(&exoctl::link::Latest) -> bool,
) -> bool {
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(2) {
        s.poll();
        watch.observe(&std::mem::take(&mut s.recorded.truth));
        if done(&s.latest) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    false
}

/// The first cycle in which the fault was visible, from what the stack recorded since the
/// signal: a missing output at the plant (io, supervisor) or a missing command at io.
fn visible_at(s: &TestStack, service: ServiceId, after_t: u64) -> Option<u64> {
    let period = s.period_ns();
    match service {
        ServiceId::Io => s
            .recorded
            .truth
            .iter()
            .find(|t| t.header.t_ns > after_t && t.flags & truth_bits::IO_OUTPUT_RECEIVED == 0)
            .map(|t| t.header.t_ns - period),
        ServiceId::Supervisor => s
            .recorded
            .truth
            .iter()
            .find(|t| {
                t.header.t_ns > after_t && t.flags & truth_bits::SUPERVISOR_OUTPUT_RECEIVED == 0
            })
            .map(|t| t.header.t_ns - period),
        _ => s
            .recorded
            .raw
            .iter()
            .find(|r| r.header.t_ns > after_t && r.io_flags & io_flag_bits::COMMAND_MISSED != 0)
            .map(|r| r.header.t_ns - period),
    }
}

#[test]
fn random_kills_and_freezes_always_cut_power_in_time_and_never_re_enable() {
    let seed = env_or("EXO_CHAOS_SEED", DEFAULT_SEED);
    let faults = env_or("EXO_CHAOS_FAULTS", DEFAULT_FAULTS);
    eprintln!("chaos: seed {seed:#x} (EXO_CHAOS_SEED), {faults} faults (EXO_CHAOS_FAULTS)");
    let mut rng = Rng(SplitMix64::new(seed));
    // Short lockstep timeouts: a frozen io or supervisor costs the plant two of them per cycle,
    // and the watchdog needs 30 cycles; spurious timeouts on a loaded machine only add trips.
    let mut s = TestStack::start(
        "chaos",
        true,
        &[("sim.lockstep_timeout_ms", toml::Value::Integer(25))],
    );
    s.recording = true;
    s.wait_state(SafetyState::Ready);
    let mut watch = PowerWatch::default();
    let services = [
        ServiceId::Io,
        ServiceId::Estimator,
        ServiceId::Controller,
        ServiceId::Supervisor,
        ServiceId::SimPlant,
    ];
    let postures: [[f64; 4]; 3] = [
        [60.0, 0.0, 0.0, 20.0],
        [100.0, 30.0, 0.0, 60.0],
        [80.0, 45.0, 0.0, 90.0],
    ];
    let mut worst = [0.0f64; 5];
    let mut counts = [0usize; 5];
    let mut stops = 0usize;
    let started = Instant::now();

    for n in 0..faults {
        assert!(
            re_arm(&mut s, &mut watch),
            "fault {n}: could not re-enable; logs in {}",
            s.deployment.dir.display()
        );
        // Exercise: a trajectory to a random posture (or transparent mode now and then).
        if rng.below(4) == 0 {
            let _ = s.link.set_mode(ControlMode::Transparent);
        } else {
            let p = postures[rng.below(3) as usize];
            let q = s.latest.estimate.map(|e| e.q).unwrap_or_default();
            let dof = s.deployment.loaded.robot.dof();
            let mut target: Vec<f64> = q[..dof].to_vec();
            for j in [0usize, 1, 3] {
                target[j] = p[j] * DEG;
            }
            let _ = s.link.move_to(&target, 1.5, ControlMode::Trajectory);
        }
        s.wait_plant(0.05 + rng.below(250) as f64 * 1e-3);

        let which = rng.below(services.len() as u64) as usize;
        let service = services[which];
        let freeze = rng.below(2) == 0;
        s.poll();
        s.recorded.raw.clear();
        watch.observe(&std::mem::take(&mut s.recorded.truth));
        let before = s.plant_time();
        let signal = if freeze {
            ProcessSignal::Stop
        } else {
            ProcessSignal::Kill
        };
        s.stack.signal(service, signal).expect("signal sent");
        counts[which] += 1;
        if freeze {
            stops += 1;
            // Frozen for a random while, then continued (a stall, not a death).
            let until = Instant::now() + Duration::from_millis(20 + rng.below(200));
            s.wait_until("motor power off", |l| {
                l.truth.is_some_and(|t| !motor_powered(&t)) || Instant::now() >= until
            });
            while Instant::now() < until {
                s.poll();
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        if service == ServiceId::SimPlant {
            // The robot's electronics themselves: a new plant starts unpowered; nothing may
            // enable it but the operator (checked by the power watch).
            if freeze {
                s.stack
                    .signal(service, ProcessSignal::Continue)
                    .expect("SIGCONT");
            }
            s.recorded.raw.clear();
            continue;
        }
        s.wait_until("motor power off", |l| {
            l.truth.is_some_and(|t| !motor_powered(&t))
        });
        if freeze {
            s.stack
                .signal(service, ProcessSignal::Continue)
                .expect("SIGCONT");
        }
        s.wait_plant(0.01);
        let visible = visible_at(&s, service, before);
        let off = s
            .recorded
            .truth
            .iter()
            .find(|t| t.header.t_ns > before && !motor_powered(t))
            .map(|t| t.header.t_ns);
        if let (Some(v), Some(o)) = (visible, off) {
            let ms = o.saturating_sub(v) as f64 * 1e-6;
            worst[which] = worst[which].max(ms);
            assert!(
                ms <= budget_ms(service),
                "fault {n} ({service} {signal:?}, seed {seed:#x}): power off {ms:.1} ms after the fault became visible, budget {} ms",
                budget_ms(service)
            );
        } else {
            // Power went off before the stream showed a gap (e.g. the frozen service had just
            // published): the power watch still covers re-enabling.
            assert!(
                off.is_some(),
                "fault {n} ({service} {signal:?}): power never went off"
            );
        }
        watch.observe(&std::mem::take(&mut s.recorded.truth));
        s.recorded.raw.clear();
        s.recorded.status.clear();
        assert!(
            watch.violations.is_empty(),
            "seed {seed:#x}: {:?}",
            watch.violations
        );
    }
    s.poll();
    watch.observe(&std::mem::take(&mut s.recorded.truth));
    assert!(
        watch.violations.is_empty(),
        "seed {seed:#x}: {:?}",
        watch.violations
    );

    // Nothing panicked: every service's log is free of panics.
    let logs = s.deployment.dir.join("logs");
    for entry in std::fs::read_dir(&logs).expect("logs").flatten() {
        let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
        assert!(
            !text.contains("panicked"),
            "{} shows a panic (seed {seed:#x})",
            entry.path().display()
        );
    }
    eprintln!(
        "chaos: {faults} faults ({stops} SIGSTOP/SIGCONT) in {:.0} s; per service {:?} faults, worst reaction (ms) {:?}",
        started.elapsed().as_secs_f64(),
        services.iter().zip(counts).collect::<Vec<_>>(),
        services.iter().zip(worst).collect::<Vec<_>>()
    );
}
