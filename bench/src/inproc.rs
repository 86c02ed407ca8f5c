//! The whole cycle of the pure cores in one thread, in the order of ARCHITECTURE.md, with one
//! step timed: the harness of the criterion micro-benchmarks (benches/step_functions.rs).
//! Every step sees the inputs it would see in the stack — advancing time, a moving arm — so
//! no figure comes from a repeated input taking a shortcut (a repeated hardware sample, for
//! one, is rejected by io).

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use controller::Controller;
use estimator::Estimator;
use exo_config::StackConfig;
use io::IoCore;
use ipc_types::requests::{ControllerRequest, SimRequest, controller_kind, sim_kind};
use ipc_types::{ControlMode, Estimate, SafetyState, SafetyStatus};
use robot_model::Patient;
use sim_plant::Plant;
use supervisor::{Supervisor, SupervisorInputs};

use crate::exercise::{Exercise, SafetyOperator};

/// The step function a cycle times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    IoConvert,
    IoOutput,
    Estimator,
    Controller,
    Supervisor,
    Plant,
}

/// The pure cores wired together.
#[derive(Debug)]
pub struct Cycle {
    plant: Plant,
    io: IoCore,
    estimator: Estimator,
    controller: Controller,
    supervisor: Supervisor,
    status: Option<SafetyStatus>,
    last_estimate: Option<Estimate>,
    safety: SafetyOperator,
    exercise: Exercise,
    /// The mode the exercise keeps the controller in.
    mode: ControlMode,
}

impl Cycle {
    /// The cores of the deployment configuration at `config`, plant time starting at 0.
    pub fn new(config: &Path) -> Result<Cycle> {
        let loaded = StackConfig::load(config)?;
        let c = &loaded.config;
        let period = c.cycle.period_ns();
        let patient = Patient {
            height_m: c.patient.height_m,
            mass_kg: c.patient.mass_kg,
        };
        let mut plant = Plant::new(&loaded.robot, &patient, &c.plant, period, 0, c.sim.seed, 1);
        plant.apply_request(&SimRequest {
            kind: sim_kind::DEADMAN,
            magnitude: 1.0,
            ..Default::default()
        });
        Ok(Cycle {
            plant,
            io: IoCore::new(&loaded.robot, &c.io, period, 2),
            estimator: Estimator::new(&loaded.robot, &c.estimator, period, 3),
            controller: Controller::new(
                &loaded.robot.with_patient(&patient),
                &c.controller,
                period,
                4,
            ),
            supervisor: Supervisor::new(
                &loaded.robot,
                &patient,
                &c.supervisor,
                &c.controller.patient_soft_rom(&loaded.robot),
                period,
                5,
                &supervisor::RestoredState::FirstStart,
            ),
            status: None,
            last_estimate: None,
            safety: SafetyOperator::default(),
            exercise: Exercise::new(loaded.robot.dof()),
            mode: ControlMode::Trajectory,
        })
    }

    /// Runs cycles until the supervisor is Enabled (the benchmark's operator enables).
    pub fn enable(&mut self) -> Result<()> {
        for _ in 0..10_000 {
            self.cycle(None);
            if self.state() == Some(SafetyState::Enabled) {
                return Ok(());
            }
        }
        bail!("not enabled after 10 s of plant time: {:?}", self.status)
    }

    pub fn state(&self) -> Option<SafetyState> {
        self.status.and_then(|s| s.safety_state())
    }

    /// Keeps the controller in `mode` from now on: trajectory and impedance follow the
    /// exercise's moves, the others are entered with SET_MODE.
    pub fn set_mode(&mut self, mode: ControlMode) -> Result<()> {
        self.mode = mode;
        if matches!(mode, ControlMode::Trajectory | ControlMode::Impedance) {
            return Ok(());
        }
        let request = ControllerRequest {
            kind: controller_kind::SET_MODE,
            mode: mode.as_u32(),
            ..Default::default()
        };
        let response = self
            .controller
            .handle_request(&request, self.last_estimate.as_ref());
        if response.accepted != 1 {
            bail!("mode {mode} refused: reason {}", response.reason);
        }
        Ok(())
    }

    /// The controller's mode now.
    pub fn mode(&self) -> ControlMode {
        self.controller.mode()
    }

    /// One cycle; returns the time spent in `timed` (zero if None).
    pub fn cycle(&mut self, timed: Option<Step>) -> Duration {
        let mut spent = Duration::ZERO;
        let time = |step: Step, spent: &mut Duration, started: Instant| {
            if timed == Some(step) {
                *spent += started.elapsed();
            }
        };
        let hw = self.plant.sensors();
        let t = Instant::now();
        let raw = self.io.convert(&hw);
        time(Step::IoConvert, &mut spent, t);
        let Some(raw) = raw else {
            self.plant.step(None, None);
            return spent;
        };
        let t = Instant::now();
        let estimate = self.estimator.step(&raw);
        time(Step::Estimator, &mut spent, t);
        let t = Instant::now();
        let command = self.controller.step(&estimate, self.status.as_ref());
        time(Step::Controller, &mut spent, t);
        let t = Instant::now();
        let amp = self
            .io
            .output(raw.header.t_ns, Some(&command), self.status.as_ref());
        time(Step::IoOutput, &mut spent, t);
        let now = raw.header.t_ns;
        if let Some(request) = self.safety.request(self.state(), now) {
            self.supervisor.handle_request(&request, now);
        }
        let inputs = SupervisorInputs {
            raw: Some(&raw),
            estimate: Some(&estimate),
            command: Some(&command),
            recorder: None,
        };
        let t = Instant::now();
        let out = self.supervisor.step(&inputs, now);
        time(Step::Supervisor, &mut spent, t);
        self.status = Some(out.status);
        let t = Instant::now();
        self.plant.step(Some(&amp), Some(&out.outputs));
        time(Step::Plant, &mut spent, t);
        self.last_estimate = Some(estimate);
        let enabled = self.state() == Some(SafetyState::Enabled);
        if matches!(self.mode, ControlMode::Trajectory | ControlMode::Impedance)
            && let Some(mut request) = self.exercise.request(enabled, now)
        {
            request.mode = self.mode.as_u32();
            let response = self
                .controller
                .handle_request(&request, self.last_estimate.as_ref());
            self.exercise.answered(now, &response);
        }
        spent
    }
}
