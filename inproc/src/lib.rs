//! The five service cores wired in one process, cycle for cycle, in the order of the cycle
//! contract (ARCHITECTURE.md, "Order within cycle n"): the plant samples, io converts, the
//! estimator and the controller step, io gates the command with the supervisor's status of the
//! previous cycle, the supervisor steps on this cycle's samples, the plant applies both
//! outputs. No IPC, no threads, no clock: plant time starts at 0 and each cycle is one period,
//! so the same inputs give the same outputs cycle for cycle.
//!
//! The controller keeps its statuses as its loop does, through the same
//! [`controller::cycle::ControllerCycle`]: its step uses the newest status before it (that of
//! the previous cycle), and the supervisor's verdict on the cycle is observed after the
//! supervisor's step, so that requests between cycles are judged against the newest status (a
//! move right after the cycle that began a stop is refused; one right after the cycle that
//! enabled is not refused as "not enabled"). The loops themselves are not run here: each
//! blocks on its ports, so running them would take a thread each (as the benchmark's threads
//! variant does) and a lockstep transport between them, at the cost of determinism of the
//! interleaving, of the per-step timing the benchmarks take, and of a wake-up per hop.
//!
//! It is the one harness of the closed-loop tests, the report test and the step-function
//! benchmarks; the multi-process stack runs the same cores through each service's loop.

use controller::Controller;
use controller::cycle::ControllerCycle;
use estimator::Estimator;
use exo_config::LoadedConfig;
use io::IoCore;
use ipc_types::requests::{
    ControllerRequest, ControllerResponse, OperatorRequest, OperatorResponse, SimRequest,
    SimResponse,
};
use ipc_types::{AmpOutputs, Command, Estimate, HwSensors, RawSensors, SafetyState, SafetyStatus};
use sim_plant::Plant;
use supervisor::{Supervisor, SupervisorInputs, SupervisorOutputs};

/// The instance ids of the cores (what their headers carry): one per service, fixed, so that a
/// run is reproducible.
pub mod instance {
    pub const PLANT: u64 = 1;
    pub const IO: u64 = 2;
    pub const ESTIMATOR: u64 = 3;
    pub const CONTROLLER: u64 = 4;
    pub const SUPERVISOR: u64 = 5;
}

/// What one cycle produced, in the order it was produced.
#[derive(Debug, Clone, Copy)]
pub struct CycleSamples {
    pub hw: HwSensors,
    pub raw: RawSensors,
    pub estimate: Estimate,
    pub command: Command,
    pub amp: AmpOutputs,
    pub supervisor: SupervisorOutputs,
}

/// A step of the cycle, for a caller that times one ([`Cores::cycle_observed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    IoConvert,
    Estimator,
    Controller,
    IoOutput,
    Supervisor,
    Plant,
}

/// The five cores of one deployment configuration and what passes between cycles.
#[derive(Debug)]
pub struct Cores {
    pub plant: Plant,
    pub io: IoCore,
    pub estimator: Estimator,
    pub controller: Controller,
    pub supervisor: Supervisor,
    status: Option<SafetyStatus>,
    /// The statuses and the estimate the controller's step and requests are judged against.
    controller_order: ControllerCycle,
}

impl Cores {
    /// The cores of `loaded`, the plant's noise from `seed`, plant time starting at 0.
    pub fn new(loaded: &LoadedConfig, seed: u64) -> Cores {
        let c = &loaded.config;
        let period = c.cycle.period_ns();
        let patient = c.patient.model();
        Cores {
            plant: Plant::new(
                &loaded.robot,
                &patient,
                &c.plant,
                period,
                0,
                seed,
                instance::PLANT,
            ),
            io: IoCore::new(&loaded.robot, &c.io, period, instance::IO),
            estimator: Estimator::new(&loaded.robot, &c.estimator, period, instance::ESTIMATOR),
            controller: Controller::for_deployment(c, &loaded.robot, instance::CONTROLLER),
            supervisor: Supervisor::for_deployment(
                c,
                &loaded.robot,
                instance::SUPERVISOR,
                &supervisor::RestoredState::FirstStart,
            ),
            status: None,
            controller_order: ControllerCycle::default(),
        }
    }

    /// One cycle. None if io refused the plant's sample (the plant then steps without
    /// outputs, as when io's outputs do not arrive).
    pub fn cycle(&mut self) -> Option<CycleSamples> {
        self.cycle_observed(&mut |_, _| {}, &mut |_, _| {})
    }

    /// One cycle, with `before_step(step, t_ns)` and `after_step(step, t_ns)` called around
    /// every step (a benchmark times one), and the supervisor's requests served first.
    pub fn cycle_observed(
        &mut self,
        before_step: &mut dyn FnMut(Step, u64),
        after_step: &mut dyn FnMut(Step, u64),
    ) -> Option<CycleSamples> {
        let hw = self.plant.sensors();
        let t = hw.header.t_ns;
        before_step(Step::IoConvert, t);
        let raw = self.io.convert(&hw);
        after_step(Step::IoConvert, t);
        let Some(raw) = raw else {
            before_step(Step::Plant, t);
            self.plant.step(None, None);
            after_step(Step::Plant, t);
            return None;
        };
        before_step(Step::Estimator, t);
        let estimate = self.estimator.step(&raw);
        after_step(Step::Estimator, t);
        before_step(Step::Controller, t);
        let command = self.controller_order.step(&mut self.controller, &estimate);
        after_step(Step::Controller, t);
        before_step(Step::IoOutput, t);
        let amp = self
            .io
            .output(raw.header.t_ns, Some(&command), self.status.as_ref());
        after_step(Step::IoOutput, t);
        let inputs = SupervisorInputs {
            raw: Some(&raw),
            estimate: Some(&estimate),
            command: Some(&command),
            recorder: None,
        };
        before_step(Step::Supervisor, t);
        let out = self.supervisor.step(&inputs, raw.header.t_ns);
        after_step(Step::Supervisor, t);
        self.status = Some(out.status);
        // The supervisor's verdict on this cycle is the controller's newest status.
        self.controller_order
            .verdict_arrived(&mut self.controller, Some(out.status));
        before_step(Step::Plant, t);
        self.plant.step(Some(&amp), Some(&out.outputs));
        after_step(Step::Plant, t);
        Some(CycleSamples {
            hw,
            raw,
            estimate,
            command,
            amp,
            supervisor: out,
        })
    }

    /// Runs `cycles` cycles.
    pub fn run(&mut self, cycles: u64) {
        for _ in 0..cycles {
            self.cycle();
        }
    }

    /// The supervisor's newest status (None before the first cycle).
    pub fn status(&self) -> Option<SafetyStatus> {
        self.status
    }

    /// The supervisor's state now.
    pub fn state(&self) -> Option<SafetyState> {
        self.status.and_then(|s| s.safety_state())
    }

    /// Plant time of the newest status (0 before the first cycle).
    pub fn t_ns(&self) -> u64 {
        self.status.map_or(0, |s| s.header.t_ns)
    }

    /// The estimate the controller stepped last.
    pub fn last_estimate(&self) -> Option<&Estimate> {
        self.controller_order.last_estimate()
    }

    /// An operator request to the supervisor, at the time of the newest status.
    pub fn operator(&mut self, request: &OperatorRequest) -> OperatorResponse {
        let t = self.t_ns();
        self.supervisor.handle_request(request, t)
    }

    /// A request to the controller, judged as its loop judges one: against the estimate it
    /// stepped last and the supervisor's newest status.
    pub fn controller_request(&mut self, request: &ControllerRequest) -> ControllerResponse {
        self.controller_order.request(&mut self.controller, request)
    }

    /// A simulation request (the operator's hands) to the plant.
    pub fn sim(&mut self, request: &SimRequest) -> SimResponse {
        self.plant.apply_request(request)
    }

    /// Runs until the supervisor reports `state`, at most `max_cycles`; true if it did.
    pub fn run_until(&mut self, state: SafetyState, max_cycles: u64) -> bool {
        for _ in 0..max_cycles {
            self.cycle();
            if self.state() == Some(state) {
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests;
