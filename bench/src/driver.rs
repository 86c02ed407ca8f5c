//! The operator of the real stack (variant (a), the reaction and lockstep runs): the exercise
//! of [`crate::exercise`] over iceoryx2 request-response, and the safety status (plus, where a
//! run needs it, the ground truth) as an operator's display would subscribe to them.

use ipc_topics::StackService;
use std::time::Duration;

use anyhow::Result;
use exo_config::LoadedConfig;
use iceoryx2::node::Node;
use ipc_topics::requests::{ControllerService, OperatorService, SimService};
use ipc_topics::topics::{GroundTruthTopic, RECORDER_BUFFER, SafetyStatusTopic};
use ipc_types::requests::{SimRequest, sim_kind};
use ipc_types::{GroundTruth, SafetyState, SafetyStatus, input_bits};
use service_common::{Client, Receiver, create_node, iceoryx_config};

use crate::exercise::{Exercise, REQUEST_INTERVAL_NS, SafetyOperator};

/// How long the driver waits for an answer to one request.
const CALL_TIMEOUT: Duration = Duration::from_millis(1000);

/// The benchmark's operator on a running stack.
#[derive(Debug)]
pub struct Driver {
    operator: Client<OperatorService>,
    controller: Client<ControllerService>,
    sim: Client<SimService>,
    status_rx: Receiver<SafetyStatusTopic>,
    truth_rx: Option<Receiver<GroundTruthTopic>>,
    _node: Node<StackService>,
    /// The newest safety status.
    pub status: Option<SafetyStatus>,
    /// Faults latched since the driver started (transitions into Fault).
    pub faults: u32,
    pub exercise: Exercise,
    safety: SafetyOperator,
    last_deadman_t: Option<u64>,
}

impl Driver {
    /// Connects to the stack of `loaded`'s deployment; `with_truth` also subscribes to the
    /// plant's ground truth.
    pub fn open(loaded: &LoadedConfig, with_truth: bool) -> Result<Driver> {
        let iox = iceoryx_config(&loaded.config.ipc)?;
        let node = create_node("exobench", &iox)?;
        Ok(Driver {
            operator: Client::open(&node)?,
            controller: Client::open(&node)?,
            sim: Client::open(&node)?,
            status_rx: Receiver::open_instrument(&node, RECORDER_BUFFER)?,
            truth_rx: if with_truth {
                Some(Receiver::open_instrument(&node, RECORDER_BUFFER)?)
            } else {
                None
            },
            _node: node,
            status: None,
            faults: 0,
            exercise: Exercise::new(loaded.robot.dof()),
            safety: SafetyOperator::default(),
            last_deadman_t: None,
        })
    }

    /// Takes in every status that arrived.
    pub fn poll_status(&mut self) -> Result<()> {
        let mut previous = self.status.and_then(|s| s.safety_state());
        let mut newest = None;
        let mut faults = 0;
        self.status_rx.drain(|s| {
            let state = s.safety_state();
            if state == Some(SafetyState::Fault) && previous != Some(SafetyState::Fault) {
                faults += 1;
            }
            previous = state;
            newest = Some(*s);
        })?;
        self.faults += faults;
        if newest.is_some() {
            self.status = newest;
        }
        Ok(())
    }

    /// Forgets the status seen so far (after a kill: only a status from after the recovery
    /// counts).
    pub fn forget_status(&mut self) {
        self.status = None;
    }

    /// The newest state and plant time.
    pub fn state(&self) -> Option<(SafetyState, u64)> {
        self.status
            .and_then(|s| s.safety_state().map(|state| (state, s.header.t_ns)))
    }

    /// True while the robot is enabled and well inside a move.
    pub fn in_motion(&self) -> bool {
        self.state()
            .is_some_and(|(state, t)| state == SafetyState::Enabled && self.exercise.in_motion(t))
    }

    /// One step of the operator: hold the dead-man, enable or reset, and keep the arm moving.
    /// A request that is not answered is tried again later.
    pub fn operate(&mut self) -> Result<()> {
        self.poll_status()?;
        let Some(status) = self.status else {
            return Ok(());
        };
        let t = status.header.t_ns;
        let held = status.inputs & input_bits::DEADMAN_HELD != 0;
        let deadman_due = self
            .last_deadman_t
            .is_none_or(|last| t >= last + REQUEST_INTERVAL_NS || t < last);
        if !held && deadman_due {
            self.last_deadman_t = Some(t);
            let _ = self.sim.call(
                SimRequest {
                    kind: sim_kind::DEADMAN,
                    magnitude: 1.0,
                    ..Default::default()
                },
                CALL_TIMEOUT,
            );
        }
        if let Some(request) = self.safety.request(status.safety_state(), t) {
            let answer = self.operator.call(request, CALL_TIMEOUT);
            // The dead-man held since before a fault or the last enable is no press: release
            // it, and the next step presses it again.
            if let Ok(r) = answer
                && r.reason == ipc_types::RejectReason::DeadmanNotPressed.as_u32()
            {
                let _ = self.sim.call(
                    SimRequest {
                        kind: sim_kind::DEADMAN,
                        magnitude: 0.0,
                        ..Default::default()
                    },
                    CALL_TIMEOUT,
                );
            }
        }
        let enabled = status.safety_state() == Some(SafetyState::Enabled);
        if let Some(request) = self.exercise.request(enabled, t)
            && let Ok(response) = self.controller.call(request, CALL_TIMEOUT)
        {
            self.exercise.answered(t, &response);
        }
        Ok(())
    }

    /// Calls `f` with every ground-truth sample that arrived (if subscribed).
    pub fn drain_truth(&mut self, f: impl FnMut(&GroundTruth)) -> Result<()> {
        if let Some(rx) = &self.truth_rx {
            rx.drain(f)?;
        }
        Ok(())
    }
}
