//! The whole cycle of the pure cores in one thread, in the order of ARCHITECTURE.md, with one
//! step timed: the harness of the criterion micro-benchmarks (benches/step_functions.rs).
//! Every step sees the inputs it would see in the stack — advancing time, a moving arm — so
//! no figure comes from a repeated input taking a shortcut (a repeated hardware sample, for
//! one, is rejected by io).

use std::cell::Cell;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use exo_config::StackConfig;
use inproc::Cores;
pub use inproc::Step;
use ipc_types::requests::{ControllerRequest, SimRequest, controller_kind, sim_kind};
use ipc_types::{ControlMode, SafetyState};

use crate::exercise::{Exercise, SafetyOperator};

/// The pure cores wired together (`inproc::Cores`), with the benchmark's operator and
/// exercise.
#[derive(Debug)]
pub struct Cycle {
    cores: Cores,
    safety: SafetyOperator,
    exercise: Exercise,
    /// The mode the exercise keeps the controller in.
    mode: ControlMode,
}

impl Cycle {
    /// The cores of the deployment configuration at `config`, plant time starting at 0.
    pub fn new(config: &Path) -> Result<Cycle> {
        let loaded = StackConfig::load(config)?;
        let cores = Cores::new(&loaded, loaded.config.sim.seed);
        Ok(Cycle {
            cores,
            safety: SafetyOperator::default(),
            exercise: Exercise::new(loaded.robot.dof()),
            mode: ControlMode::Trajectory,
        })
    }

    /// Runs cycles until the supervisor is Enabled (the benchmark's operator enables).
    pub fn enable(&mut self) -> Result<()> {
        for k in 0..10_000 {
            // A press the supervisor sees: released for the first cycles, then held.
            if k == 10 {
                self.cores.sim(&SimRequest {
                    kind: sim_kind::DEADMAN,
                    magnitude: 1.0,
                    ..Default::default()
                });
            }
            self.cycle(None);
            if self.state() == Some(SafetyState::Enabled) {
                return Ok(());
            }
        }
        bail!(
            "not enabled after 10 s of plant time: {:?}",
            self.cores.status()
        )
    }

    pub fn state(&self) -> Option<SafetyState> {
        self.cores.state()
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
        let response = self.cores.controller_request(&request);
        if response.accepted != 1 {
            bail!("mode {mode} refused: reason {}", response.reason);
        }
        Ok(())
    }

    /// The controller's mode now.
    pub fn mode(&self) -> ControlMode {
        self.cores.controller.mode()
    }

    /// One cycle; returns the time spent in `timed` (zero if None).
    pub fn cycle(&mut self, timed: Option<Step>) -> Duration {
        if let Some(request) = self.safety.request(self.state(), self.cores.t_ns()) {
            self.cores.operator(&request);
        }
        // The timed step's start, shared by the two observers.
        let started = Cell::new(Instant::now());
        let mut spent = Duration::ZERO;
        let samples = self.cores.cycle_observed(
            &mut |step, _| {
                if timed == Some(step) {
                    started.set(Instant::now());
                }
            },
            &mut |step, _| {
                if timed == Some(step) {
                    spent += started.get().elapsed();
                }
            },
        );
        let Some(samples) = samples else {
            return spent;
        };
        let now = samples.raw.header.t_ns;
        let enabled = self.state() == Some(SafetyState::Enabled);
        if matches!(self.mode, ControlMode::Trajectory | ControlMode::Impedance)
            && let Some(mut request) = self.exercise.request(enabled, now)
        {
            request.mode = self.mode.as_u32();
            let response = self.cores.controller_request(&request);
            self.exercise.answered(now, &response);
        }
        spent
    }
}
