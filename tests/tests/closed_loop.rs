//! The whole cycle of the pure cores wired together in one process, exactly as the processes
//! wire them over iceoryx2 (the cycle contract, ARCHITECTURE.md), without shared memory: tracking accuracy of the
//! demo reach, determinism, and no false trips in normal motion.

use exo_config::StackConfig;
use inproc::Cores;
use ipc_types::requests::{
    ControllerRequest, OperatorRequest, SimRequest, controller_kind, operator_kind, sim_kind,
};
use ipc_types::{
    Command, ControlMode, FaultCode, GroundTruth, MAX_JOINTS, SafetyState, SafetyStatus,
    command_flag_bits,
};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// The in-process cores with what these tests keep of each cycle.
struct Loop {
    cores: Cores,
    last_command: Option<Command>,
    trace: Vec<(SafetyStatus, Command, GroundTruth)>,
    keep_trace: bool,
}

impl std::ops::Deref for Loop {
    type Target = Cores;
    fn deref(&self) -> &Cores {
        &self.cores
    }
}

impl std::ops::DerefMut for Loop {
    fn deref_mut(&mut self) -> &mut Cores {
        &mut self.cores
    }
}

impl Loop {
    fn new(seed: u64) -> Loop {
        Loop::with_robot(seed, "robots/armin3.toml")
    }

    /// The loop with the deployment configuration and the robot file `robot` (from the
    /// repository root).
    fn with_robot(seed: u64, robot: &str) -> Loop {
        let root = integration_tests::repo_root();
        let text = std::fs::read_to_string(root.join("deploy/exo.toml")).expect("deploy/exo.toml");
        let text = text.replace(
            "file = \"../robots/armin3.toml\"",
            &format!("file = {:?}", root.join(robot)),
        );
        let loaded = StackConfig::load_from_str(&text, &root.join("deploy/exo.toml"))
            .expect("the configuration is valid for this robot");
        Loop {
            cores: Cores::new(&loaded, seed),
            last_command: None,
            trace: Vec::new(),
            keep_trace: false,
        }
    }

    fn cycle(&mut self) {
        let samples = self.cores.cycle().expect("the plant's samples are valid");
        if self.keep_trace {
            self.trace.push((
                samples.supervisor.status,
                samples.command,
                self.cores.plant.truth(),
            ));
        }
        self.last_command = Some(samples.command);
    }

    fn run(&mut self, seconds: f64) {
        for _ in 0..(seconds * 1000.0) as usize {
            self.cycle();
        }
    }

    /// Waits for Ready with the dead-man released, then presses it (a fresh press: the
    /// supervisor has seen it released) and enables.
    fn enable(&mut self) {
        for _ in 0..2000 {
            self.cycle();
            if self.state() == Some(SafetyState::Ready) {
                break;
            }
        }
        assert_eq!(
            self.state(),
            Some(SafetyState::Ready),
            "status {:?}",
            self.status()
        );
        let r = self.plant.apply_request(&SimRequest {
            kind: sim_kind::DEADMAN,
            magnitude: 1.0,
            ..Default::default()
        });
        assert_eq!(r.accepted, 1);
        self.run(0.01);
        let r = self.operator(&OperatorRequest {
            kind: operator_kind::ENABLE,
            _reserved: 0,
        });
        assert_eq!(r.accepted, 1, "enable refused: {}", r.reason);
        self.run(0.05);
        assert_eq!(self.state(), Some(SafetyState::Enabled));
    }

    fn move_to(&mut self, target_deg: [f64; 4]) -> f64 {
        self.move_to_all(&target_deg)
    }

    /// A move of every joint of the robot (degrees, robot joint order).
    fn move_to_all(&mut self, target_deg: &[f64]) -> f64 {
        let mut req = ControllerRequest {
            kind: controller_kind::MOVE_TO,
            mode: ControlMode::Trajectory.as_u32(),
            n_joints: target_deg.len() as u32,
            ..Default::default()
        };
        for (j, d) in target_deg.iter().enumerate() {
            req.target[j] = d * DEG;
        }
        let r = self.controller_request(&req);
        assert_eq!(
            r.accepted, 1,
            "move refused: reason {} joint {}",
            r.reason, r.joint
        );
        r.duration_s
    }
}

#[derive(Default)]
struct Errors {
    n: u64,
    sum_sq: [f64; MAX_JOINTS],
    max: [f64; MAX_JOINTS],
}

#[test]
fn the_reach_exercise_tracks_within_half_a_degree_rms() {
    let mut l = Loop::new(7);
    l.enable();
    let reach = [
        [60.0, 0.0, 0.0, 20.0],
        [110.0, 0.0, 0.0, 20.0],
        [110.0, 60.0, 0.0, 20.0],
        [110.0, 60.0, 0.0, 90.0],
        [110.0, 0.0, 0.0, 20.0],
        [60.0, 0.0, 0.0, 20.0],
    ];
    let mut errors = Errors::default();
    for target in reach {
        let duration = l.move_to(target);
        for _ in 0..((duration + 0.5) * 1000.0) as usize {
            l.cycle();
            let (c, truth) = (l.last_command.expect("command"), l.plant.truth());
            if c.flags & command_flag_bits::TRAJECTORY_ACTIVE != 0 {
                errors.n += 1;
                for j in 0..4 {
                    let e = (c.q_ref[j] - truth.q[j]).abs();
                    errors.sum_sq[j] += e * e;
                    errors.max[j] = errors.max[j].max(e);
                }
            }
        }
        let truth = l.plant.truth();
        for j in 0..4 {
            assert!(
                (truth.q[j] - target[j] * DEG).abs() < 0.5 * DEG,
                "joint {j} missed {target:?}: {:?}",
                truth.q
            );
        }
    }
    assert!(errors.n > 3000);
    for j in 0..4 {
        let rms = (errors.sum_sq[j] / errors.n as f64).sqrt() / DEG;
        eprintln!(
            "joint {j}: rms {rms:.4} deg, max {:.4} deg",
            errors.max[j] / DEG
        );
        assert!(rms <= 0.5, "joint {j} rms {rms} deg");
    }
    assert_eq!(l.state(), Some(SafetyState::Enabled));
    assert_eq!(l.status().map(|s| s.fault), Some(FaultCode::None.as_u32()));
}

/// Rms of the cycle-to-cycle change of the commanded current per joint, over consecutive
/// commands that both drive the motors (not passive): the vibration a patient feels.
#[derive(Default)]
struct Chatter {
    last: Option<Command>,
    n: u64,
    sum_sq: [f64; MAX_JOINTS],
}

impl Chatter {
    fn observe(&mut self, c: &Command) {
        let driving = |c: &Command| c.mode != ControlMode::Passive.as_u32();
        if let Some(prev) = self.last
            && driving(&prev)
            && driving(c)
        {
            self.n += 1;
            for j in 0..MAX_JOINTS {
                let d = c.current_a[j] - prev.current_a[j];
                self.sum_sq[j] += d * d;
            }
        }
        self.last = Some(*c);
    }

    fn rms(&self, j: usize) -> f64 {
        (self.sum_sq[j] / self.n.max(1) as f64).sqrt()
    }

    /// Every joint's chatter beyond `limit_a` (or too few pairs `min_cycles`), as messages.
    fn excess(&self, what: &str, dof: usize, limit_a: f64, min_cycles: u64) -> Vec<String> {
        let mut out = Vec::new();
        if self.n < min_cycles {
            out.push(format!("{what}: only {} cycles", self.n));
        }
        for j in 0..dof {
            let rms = self.rms(j);
            eprintln!("{what}: joint {j} current chatter {rms:.4} A rms");
            if rms > limit_a {
                out.push(format!("{what}: joint {j} chatter {rms:.4} A rms"));
            }
        }
        out
    }
}

impl Loop {
    fn set_mode(&mut self, mode: ControlMode) {
        let req = ControllerRequest {
            kind: controller_kind::SET_MODE,
            mode: mode.as_u32(),
            ..Default::default()
        };
        let r = self.controller_request(&req);
        assert_eq!(r.accepted, 1, "mode {mode:?} refused: reason {}", r.reason);
    }

    /// Runs `seconds`, feeding every command to `chatter`.
    fn run_observed(&mut self, seconds: f64, chatter: &mut Chatter) {
        for _ in 0..(seconds * 1000.0) as usize {
            self.cycle();
            chatter.observe(&self.last_command.expect("command"));
        }
    }
}

/// Encoder quantisation must not become torque noise: the commanded current changes from one
/// cycle to the next by at most 0.05 A rms per joint (about 0.26 Nm at the joint on ARMin III)
/// while holding and during the reach, and the reach still tracks within half a degree rms.
#[test]
fn the_drive_is_quiet_while_holding_and_reaching() {
    let mut l = Loop::new(13);
    l.enable();
    let mut reach = Chatter::default();
    let mut errors = Errors::default();
    let mut hold = Chatter::default();
    for (i, target) in [
        [60.0, 0.0, 0.0, 20.0],
        [110.0, 60.0, 0.0, 90.0],
        [60.0, 0.0, 0.0, 20.0],
    ]
    .into_iter()
    .enumerate()
    {
        let duration = l.move_to(target);
        for _ in 0..((duration + 0.5) * 1000.0) as usize {
            l.cycle();
            let (c, truth) = (l.last_command.expect("command"), l.plant.truth());
            reach.observe(&c);
            if c.flags & command_flag_bits::TRAJECTORY_ACTIVE != 0 {
                errors.n += 1;
                for j in 0..4 {
                    let e = c.q_ref[j] - truth.q[j];
                    errors.sum_sq[j] += e * e;
                }
            }
        }
        if i == 1 {
            // Hold at the raised posture (the start lies on the elevation end stop, outside the
            // soft range, where hold is refused); its deceleration and settling count too.
            l.set_mode(ControlMode::Hold);
            l.run_observed(2.0, &mut hold);
        }
    }
    let mut failures = hold.excess("hold", 4, 0.05, 1900);
    failures.extend(reach.excess("reach", 4, 0.05, 3000));
    for j in 0..4 {
        let rms = (errors.sum_sq[j] / errors.n.max(1) as f64).sqrt() / DEG;
        eprintln!("reach: joint {j} tracking {rms:.4} deg rms");
        if rms > 0.5 {
            failures.push(format!("reach: joint {j} tracking {rms:.4} deg rms"));
        }
    }

    // Impedance (guiding a move) and transparent mode (the patient moving the arm) feed the
    // same velocity back: quiet there too.
    let mut impedance = Chatter::default();
    let mut req = ControllerRequest {
        kind: controller_kind::MOVE_TO,
        mode: ControlMode::Impedance.as_u32(),
        n_joints: 4,
        ..Default::default()
    };
    for (j, d) in [100.0, 40.0, 10.0, 60.0].iter().enumerate() {
        req.target[j] = d * DEG;
    }
    let r = l.controller_request(&req);
    assert_eq!(r.accepted, 1, "impedance move refused: reason {}", r.reason);
    l.run_observed(r.duration_s + 0.5, &mut impedance);
    failures.extend(impedance.excess("impedance", 4, 0.05, 2000));
    let mut transparent = Chatter::default();
    l.set_mode(ControlMode::Transparent);
    let push = |l: &mut Loop, nm: f64| {
        let r = l.plant.apply_request(&SimRequest {
            kind: sim_kind::PATIENT_TORQUE,
            joint: 1,
            magnitude: nm,
            ..Default::default()
        });
        assert_eq!(r.accepted, 1);
    };
    // The patient turns the plane of elevation by a few degrees and lets go.
    push(&mut l, 0.6);
    l.run_observed(0.5, &mut transparent);
    push(&mut l, 0.0);
    l.run_observed(1.0, &mut transparent);
    failures.extend(transparent.excess("transparent", 4, 0.05, 1400));
    assert!(failures.is_empty(), "{failures:#?}");
    assert_eq!(l.state(), Some(SafetyState::Enabled));
}

#[test]
fn the_same_inputs_give_the_same_cycle_for_cycle_outputs() {
    let run = || {
        let mut l = Loop::new(11);
        l.keep_trace = true;
        l.enable();
        l.move_to([100.0, 30.0, 10.0, 60.0]);
        l.run(1.5);
        // A dead-man release mid-motion: the category 1 stop path too.
        l.plant.apply_request(&SimRequest {
            kind: sim_kind::DEADMAN,
            magnitude: 0.0,
            ..Default::default()
        });
        l.run(0.5);
        l.trace
    };
    let a = run();
    let b = run();
    assert_eq!(a.len(), b.len());
    let first_difference = a.iter().zip(&b).position(|(x, y)| x != y);
    assert_eq!(
        first_difference, None,
        "runs diverge at cycle {first_difference:?}"
    );
}

#[test]
fn a_minute_of_reaching_with_noise_never_trips() {
    let mut l = Loop::new(3);
    l.enable();
    let postures = [
        [70.0, 10.0, -20.0, 30.0],
        [120.0, 40.0, 30.0, 100.0],
        [90.0, 90.0, 0.0, 60.0],
        [60.0, -20.0, 40.0, 15.0],
    ];
    let mut elapsed = 0.0;
    let mut i = 0;
    while elapsed < 60.0 {
        let duration = l.move_to(postures[i % postures.len()]);
        l.run(duration + 0.2);
        elapsed += duration + 0.2;
        i += 1;
        assert_eq!(
            l.state(),
            Some(SafetyState::Enabled),
            "tripped after {elapsed:.1} s: {:?}",
            l.status()
        );
    }
}

#[test]
fn the_six_joint_lower_arm_variant_runs_the_same_cycle_from_its_robot_file() {
    let mut l = Loop::with_robot(5, "robots/armin3_lower_arm.toml");
    l.enable();
    let target = [90.0, 30.0, 10.0, 70.0, 30.0, 20.0];
    let duration = l.move_to_all(&target);
    l.run(duration + 0.5);
    let truth = l.plant.truth();
    assert_eq!(truth.n_joints, 6);
    for (j, t) in target.iter().enumerate() {
        assert!(
            (truth.q[j] - t * DEG).abs() < 0.5 * DEG,
            "joint {j}: {:?}",
            &truth.q[..6]
        );
    }
    assert_eq!(l.state(), Some(SafetyState::Enabled), "{:?}", l.status());
}
