//! What the recorder cannot see on the data topics: handled operator requests, safety state
//! transitions, and which samples each supervisor cycle judged.
//!
//! Requests travel over request-response services, which a third process cannot observe. So
//! every server (supervisor, controller, sim_plant) publishes one [`OperatorEvent`] per request
//! it handled — what was asked, the answer, the cycle time it was applied at — and the supervisor
//! one per state transition. The supervisor also publishes one [`SupervisorCycle`] per step: the
//! (instance, seq) of the raw, estimate and command samples it passed to `Supervisor::step`.
//! With both, `exoctl replay` feeds the supervisor's step and request handling exactly the
//! inputs it had, in the same order, and compares the decisions cycle for cycle.
//!
//! Neither topic is on the control path: nothing in the stack subscribes to them but the
//! recorder and exoctl, and a publisher never waits for them (safe overflow, like every topic).

use crate::requests::{
    ControllerRequest, ControllerResponse, OperatorRequest, OperatorResponse, SimRequest,
    SimResponse,
};
use crate::{FaultCode, Header, JointArray, NO_JOINT, SafetyState, ServiceId};

/// The fields of a [`event_kind::SUPERVISOR_INPUT`] event, as the supervisor's core encodes and
/// decodes its observations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SupervisorInput {
    /// [`supervisor_input_kind`].
    pub kind: u32,
    /// The service or topic it concerns.
    pub subject: u32,
    pub present: bool,
    /// A foreign publisher's pid (0 where none).
    pub pid: u32,
    /// A configuration hash (zero where none).
    pub hash: [u8; crate::service_info::CONFIG_HASH_BYTES],
}

const _: () = assert!(crate::service_info::CONFIG_HASH_BYTES <= EVENT_TEXT_LEN);

/// Kinds of [`OperatorEvent`] (values of [`OperatorEvent::kind`]).
pub mod event_kind {
    /// The supervisor handled an [`crate::requests::OperatorRequest`] (enable, disable, reset).
    pub const OPERATOR_REQUEST: u32 = 1;
    /// The controller handled a [`crate::requests::ControllerRequest`] (mode, move, stop).
    pub const CONTROLLER_REQUEST: u32 = 2;
    /// sim_plant handled a [`crate::requests::SimRequest`] (dead-man, e-stop, fault injection).
    pub const SIM_REQUEST: u32 = 3;
    /// The supervisor's safety state changed in a step (a change a request made is reported by
    /// the step after it, as `Supervisor::step` reports it).
    pub const TRANSITION: u32 = 4;
    /// The supervisor's process observed something outside the samples that the core judges
    /// (`Supervisor::observe`): a service's configuration report, a foreign publisher on a
    /// control topic, a failed write of the state file. Published when the core's knowledge
    /// changed, before the request or step that first saw it, so that replay feeds the core
    /// the same facts at the same point. [`super::supervisor_input_kind`] says which.
    pub const SUPERVISOR_INPUT: u32 = 5;
}

/// What a [`event_kind::SUPERVISOR_INPUT`] event reports (its [`OperatorEvent::request_kind`]).
/// `joint` holds the subject, `accepted` whether the thing is present (1) or gone (0).
pub mod supervisor_input_kind {
    /// A service's configuration hash: subject = the [`crate::ServiceId`], present = it
    /// reports one now (the hash in the first bytes of `text`), else it reports none (never
    /// did, or its process is gone).
    pub const CONFIGURATION_REPORT: u32 = 1;
    /// A publisher on a control topic that is not the stack's process of the topic's role:
    /// subject = the topic's index (clock, raw, estimate, command), present = one is there
    /// (its pid in `request_code`).
    pub const FOREIGN_PUBLISHER: u32 = 2;
    /// The state file's write: present = it succeeded, else it failed.
    pub const STATE_WRITE: u32 = 3;
    /// A request service of the supervisor has no free client slot: subject = 0 the operator
    /// service, 1 the stop service; present = every slot is taken, else one is free.
    pub const CLIENTS_EXHAUSTED: u32 = 4;
}

/// Length of [`OperatorEvent::text`].
pub const EVENT_TEXT_LEN: usize = 64;

/// One handled request or one safety state transition. A flat record: which fields mean what
/// depends on [`Self::kind`]; the constructors and accessors below fill and read it.
///
/// `header`: `seq` counts this publisher instance's events, `instance` is the publisher's
/// instance, `t_ns` is the cycle time the request was handled at (the `now` passed to the core)
/// or the step's time for a transition. `source_seq`: for the supervisor, the seq of the next
/// step after a request (it was applied between step `source_seq - 1` and step `source_seq`)
/// or the seq of the step that made a transition; for the controller, the seq of the estimate
/// the request was judged against; 0 for the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct OperatorEvent {
    pub header: Header,
    /// [`ServiceId`] of the publisher, as u32.
    pub source: u32,
    /// [`event_kind`].
    pub kind: u32,
    /// The request's kind (`operator_kind`, `controller_kind`, `sim_kind` of
    /// [`crate::requests`]); 0 for a transition.
    pub request_kind: u32,
    /// 1 if the request was accepted (1 for a transition).
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
    /// Controller request: joints in `target`; sim request: the joint; controller response:
    /// the joint out of range; transition: the fault's joint ([`NO_JOINT`] where none).
    pub joint: u32,
    /// Controller request: the [`crate::ControlMode`] asked for; sim request: the
    /// [`crate::PlantFault`]; operator request: 1 if it came over the stop service
    /// (`ipc_topics::requests::SupervisorStopService`), else 0; transition: the [`SafetyState`]
    /// before.
    pub request_code: u32,
    /// Operator response: [`SafetyState`] after; controller response: [`crate::ControlMode`]
    /// after; transition: the [`SafetyState`] after.
    pub result_code: u32,
    /// Operator response and transition: the latched [`FaultCode`].
    pub fault: u32,
    /// Controller request: joints in `target`; controller response: the joint out of range.
    pub n_joints: u32,
    /// Controller request: duration asked for, s; sim request: magnitude; transition: the
    /// value that tripped the fault.
    pub value: f64,
    /// Controller response: the trajectory's duration, s.
    pub result_value: f64,
    /// Sim request: start of an injected fault, ns of plant time (0 = now).
    pub at_ns: u64,
    /// Sim request: how long it lasts, ns (0 = until cleared).
    pub duration_ns: u64,
    /// Sim response: plant time at which it was applied.
    pub result_t_ns: u64,
    /// Controller request: target joint positions.
    pub target: JointArray,
    /// Transition: why, in words (UTF-8, zero-padded, cut at [`EVENT_TEXT_LEN`] bytes).
    pub text: [u8; EVENT_TEXT_LEN],
}
crate::wire::wire_type!(OperatorEvent = "exo::OperatorEvent" {
    header,
    source,
    kind,
    request_kind,
    accepted,
    reason,
    joint,
    request_code,
    result_code,
    fault,
    n_joints,
    value,
    result_value,
    at_ns,
    duration_ns,
    result_t_ns,
    target,
    text
});

const _: () =
    assert!(core::mem::size_of::<OperatorEvent>() == crate::HEADER_BYTES + 40 + 40 + 64 + 64);

impl Default for OperatorEvent {
    fn default() -> Self {
        Self {
            header: Header::default(),
            source: 0,
            kind: 0,
            request_kind: 0,
            accepted: 0,
            reason: 0,
            joint: NO_JOINT,
            request_code: 0,
            result_code: 0,
            fault: 0,
            n_joints: 0,
            value: 0.0,
            result_value: 0.0,
            at_ns: 0,
            duration_ns: 0,
            result_t_ns: 0,
            target: [0.0; crate::MAX_JOINTS],
            text: [0; EVENT_TEXT_LEN],
        }
    }
}

impl OperatorEvent {
    /// The supervisor handled `req` at time `t_ns`, before its step `next_step_seq`.
    pub fn operator_request(
        req: &OperatorRequest,
        resp: &OperatorResponse,
        t_ns: u64,
        next_step_seq: u64,
    ) -> Self {
        Self {
            header: Header {
                source_seq: next_step_seq,
                t_ns,
                ..Header::default()
            },
            source: ServiceId::Supervisor.as_u32(),
            kind: event_kind::OPERATOR_REQUEST,
            request_kind: req.kind,
            accepted: resp.accepted,
            reason: resp.reason,
            result_code: resp.state,
            fault: resp.fault,
            joint: resp.joint,
            result_value: resp.value,
            ..Self::default()
        }
    }

    /// The supervisor handled `req`, which came over its stop service.
    pub fn operator_stop_request(
        req: &OperatorRequest,
        resp: &OperatorResponse,
        t_ns: u64,
        next_step_seq: u64,
    ) -> Self {
        Self {
            request_code: 1,
            ..Self::operator_request(req, resp, t_ns, next_step_seq)
        }
    }

    /// What the supervisor's process observed, for its core (see
    /// [`event_kind::SUPERVISOR_INPUT`]): `kind` of [`supervisor_input_kind`], its `subject`,
    /// whether it is `present`, a `pid` and a configuration `hash` where the kind has them, at
    /// cycle time `t_ns`, before step `next_step_seq`.
    pub fn supervisor_input(input: SupervisorInput, t_ns: u64, next_step_seq: u64) -> Self {
        let mut text = [0u8; EVENT_TEXT_LEN];
        text[..input.hash.len()].copy_from_slice(&input.hash);
        Self {
            header: Header {
                source_seq: next_step_seq,
                t_ns,
                ..Header::default()
            },
            source: ServiceId::Supervisor.as_u32(),
            kind: event_kind::SUPERVISOR_INPUT,
            request_kind: input.kind,
            accepted: u32::from(input.present),
            joint: input.subject,
            request_code: input.pid,
            text,
            ..Self::default()
        }
    }

    /// The supervisor's observation, if this is such an event.
    pub fn as_supervisor_input(&self) -> Option<SupervisorInput> {
        if self.kind != event_kind::SUPERVISOR_INPUT {
            return None;
        }
        let mut hash = [0u8; crate::service_info::CONFIG_HASH_BYTES];
        hash.copy_from_slice(&self.text[..crate::service_info::CONFIG_HASH_BYTES]);
        Some(SupervisorInput {
            kind: self.request_kind,
            subject: self.joint,
            present: self.accepted == 1,
            pid: self.request_code,
            hash,
        })
    }

    /// True for an operator request that came over the stop service.
    pub fn came_over_stop_service(&self) -> bool {
        self.kind == event_kind::OPERATOR_REQUEST && self.request_code == 1
    }

    /// The controller handled `req`, judged against the estimate `estimate` (seq, t_ns), if any.
    pub fn controller_request(
        req: &ControllerRequest,
        resp: &ControllerResponse,
        estimate: Option<&Header>,
    ) -> Self {
        Self {
            header: Header {
                source_seq: estimate.map_or(0, |h| h.seq),
                t_ns: estimate.map_or(0, |h| h.t_ns),
                ..Header::default()
            },
            source: ServiceId::Controller.as_u32(),
            kind: event_kind::CONTROLLER_REQUEST,
            request_kind: req.kind,
            accepted: resp.accepted,
            reason: resp.reason,
            joint: resp.joint,
            request_code: req.mode,
            result_code: resp.mode,
            n_joints: req.n_joints,
            value: req.duration_s,
            result_value: resp.duration_s,
            target: req.target,
            ..Self::default()
        }
    }

    /// The plant handled `req` (its answer carries the plant time it was applied at).
    pub fn sim_request(req: &SimRequest, resp: &SimResponse) -> Self {
        Self {
            header: Header {
                t_ns: resp.t_ns,
                ..Header::default()
            },
            source: ServiceId::SimPlant.as_u32(),
            kind: event_kind::SIM_REQUEST,
            request_kind: req.kind,
            accepted: resp.accepted,
            reason: resp.reason,
            joint: req.joint,
            request_code: req.fault,
            value: req.magnitude,
            at_ns: req.at_ns,
            duration_ns: req.duration_ns,
            result_t_ns: resp.t_ns,
            ..Self::default()
        }
    }

    /// The supervisor's step `step_seq` at `t_ns` changed the state.
    #[allow(clippy::too_many_arguments)]
    pub fn transition(
        from: SafetyState,
        to: SafetyState,
        fault: FaultCode,
        fault_joint: u32,
        fault_value: f64,
        text: &str,
        t_ns: u64,
        step_seq: u64,
    ) -> Self {
        let mut bytes = [0u8; EVENT_TEXT_LEN];
        // Cut on a character boundary so that the text stays valid UTF-8.
        let mut end = text.len().min(EVENT_TEXT_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self {
            header: Header {
                source_seq: step_seq,
                t_ns,
                ..Header::default()
            },
            source: ServiceId::Supervisor.as_u32(),
            kind: event_kind::TRANSITION,
            accepted: 1,
            joint: fault_joint,
            request_code: from.as_u32(),
            result_code: to.as_u32(),
            fault: fault.as_u32(),
            value: fault_value,
            text: bytes,
            ..Self::default()
        }
    }

    /// The operator request and the supervisor's answer, if this is such an event.
    pub fn as_operator_request(&self) -> Option<(OperatorRequest, OperatorResponse)> {
        (self.kind == event_kind::OPERATOR_REQUEST).then_some((
            OperatorRequest {
                kind: self.request_kind,
                _reserved: 0,
            },
            OperatorResponse {
                accepted: self.accepted,
                reason: self.reason,
                state: self.result_code,
                fault: self.fault,
                joint: self.joint,
                _reserved: 0,
                value: self.result_value,
            },
        ))
    }

    /// The controller request and its answer, if this is such an event.
    pub fn as_controller_request(&self) -> Option<(ControllerRequest, ControllerResponse)> {
        (self.kind == event_kind::CONTROLLER_REQUEST).then_some((
            ControllerRequest {
                kind: self.request_kind,
                mode: self.request_code,
                n_joints: self.n_joints,
                _reserved: 0,
                duration_s: self.value,
                target: self.target,
            },
            ControllerResponse {
                accepted: self.accepted,
                reason: self.reason,
                mode: self.result_code,
                joint: self.joint,
                duration_s: self.result_value,
            },
        ))
    }

    /// The sim request and the plant's answer, if this is such an event.
    pub fn as_sim_request(&self) -> Option<(SimRequest, SimResponse)> {
        (self.kind == event_kind::SIM_REQUEST).then_some((
            SimRequest {
                kind: self.request_kind,
                fault: self.request_code,
                joint: self.joint,
                _reserved: 0,
                magnitude: self.value,
                at_ns: self.at_ns,
                duration_ns: self.duration_ns,
            },
            SimResponse {
                accepted: self.accepted,
                reason: self.reason,
                t_ns: self.result_t_ns,
            },
        ))
    }

    /// The transition text (up to the first zero byte; invalid UTF-8 is replaced).
    pub fn text(&self) -> String {
        let end = self
            .text
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(EVENT_TEXT_LEN);
        String::from_utf8_lossy(&self.text[..end]).into_owned()
    }
}

/// Bits of [`SupervisorCycle::present`]: which inputs the step had at all (None = never
/// received).
pub mod cycle_input_bits {
    pub const RAW: u32 = 1 << 0;
    pub const ESTIMATE: u32 = 1 << 1;
    pub const COMMAND: u32 = 1 << 2;
    pub const RECORDER: u32 = 1 << 3;
}

/// Which samples one supervisor step judged (the latest of each stream it held: raw,
/// estimate, command, recorder heartbeat). `header`: `seq` = the step's status seq, `t_ns` =
/// the step's `now`, `instance` = the supervisor's instance, `source_seq` = the raw sample's
/// seq (as in the status).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct SupervisorCycle {
    pub header: Header,
    /// [`cycle_input_bits`].
    pub present: u32,
    /// Operator requests handled since the previous step (each has its [`OperatorEvent`]).
    pub requests: u32,
    pub raw_instance: u64,
    pub raw_seq: u64,
    pub estimate_instance: u64,
    pub estimate_seq: u64,
    pub command_instance: u64,
    pub command_seq: u64,
    pub recorder_instance: u64,
    pub recorder_seq: u64,
}
crate::wire::wire_type!(SupervisorCycle = "exo::SupervisorCycle" {
    header,
    present,
    requests,
    raw_instance,
    raw_seq,
    estimate_instance,
    estimate_seq,
    command_instance,
    command_seq,
    recorder_instance,
    recorder_seq
});

const _: () = assert!(core::mem::size_of::<SupervisorCycle>() == crate::HEADER_BYTES + 8 + 64);

impl SupervisorCycle {
    /// The record of a step at `now_ns` with status seq `step_seq` by supervisor `instance`
    /// that judged these samples' headers (None: never received) after `requests` requests.
    pub fn new(
        step_seq: u64,
        now_ns: u64,
        instance: u64,
        inputs: [Option<&Header>; 4],
        requests: u32,
    ) -> Self {
        let [raw, estimate, command, recorder] = inputs;
        let bit = |h: Option<&Header>, b: u32| if h.is_some() { b } else { 0 };
        let id = |h: Option<&Header>| h.map_or((0, 0), |h| (h.instance, h.seq));
        let (raw_instance, raw_seq) = id(raw);
        let (estimate_instance, estimate_seq) = id(estimate);
        let (command_instance, command_seq) = id(command);
        let (recorder_instance, recorder_seq) = id(recorder);
        Self {
            header: Header {
                seq: step_seq,
                source_seq: raw_seq,
                t_ns: now_ns,
                instance,
                woke_ns: 0,
                sent_ns: 0,
            },
            present: bit(raw, cycle_input_bits::RAW)
                | bit(estimate, cycle_input_bits::ESTIMATE)
                | bit(command, cycle_input_bits::COMMAND)
                | bit(recorder, cycle_input_bits::RECORDER),
            requests,
            raw_instance,
            raw_seq,
            estimate_instance,
            estimate_seq,
            command_instance,
            command_seq,
            recorder_instance,
            recorder_seq,
        }
    }
}

/// Numbers the events of one publisher instance: `seq` from 0, the publisher's `instance`.
/// A send that fails still uses up its number, so the recorder counts it as a gap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventStamp {
    instance: u64,
    next_seq: u64,
}

impl EventStamp {
    pub fn new(instance: u64) -> Self {
        Self {
            instance,
            next_seq: 0,
        }
    }

    /// `event` with this publisher's next seq and its instance.
    pub fn stamp(&mut self, mut event: OperatorEvent) -> OperatorEvent {
        event.header.seq = self.next_seq;
        event.header.instance = self.instance;
        self.next_seq += 1;
        event
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::requests::{controller_kind, operator_kind, sim_kind};

    #[test]
    fn requests_survive_the_round_trip_through_an_event() {
        let op = OperatorRequest {
            kind: operator_kind::ENABLE,
            _reserved: 0,
        };
        let op_resp = OperatorResponse {
            accepted: 0,
            reason: 16,
            state: 6,
            fault: 0,
            joint: 1,
            _reserved: 0,
            value: -0.4,
        };
        let e = OperatorEvent::operator_request(&op, &op_resp, 1_000, 7);
        assert_eq!(e.as_operator_request(), Some((op, op_resp)));
        assert_eq!(e.as_controller_request(), None);
        assert_eq!((e.header.t_ns, e.header.source_seq), (1_000, 7));

        let mut ctl = ControllerRequest {
            kind: controller_kind::MOVE_TO,
            mode: 3,
            n_joints: 4,
            _reserved: 0,
            duration_s: 1.5,
            target: [0.0; crate::MAX_JOINTS],
        };
        ctl.target[2] = 0.25;
        let ctl_resp = ControllerResponse {
            accepted: 0,
            reason: 9,
            mode: 0,
            joint: 2,
            duration_s: 0.0,
        };
        let e = OperatorEvent::controller_request(&ctl, &ctl_resp, None);
        assert_eq!(e.as_controller_request(), Some((ctl, ctl_resp)));

        let sim = SimRequest {
            kind: sim_kind::INJECT,
            fault: 4,
            joint: 1,
            _reserved: 0,
            magnitude: 0.1,
            at_ns: 5,
            duration_ns: 6,
        };
        let sim_resp = SimResponse {
            accepted: 1,
            reason: 0,
            t_ns: 42,
        };
        let e = OperatorEvent::sim_request(&sim, &sim_resp);
        assert_eq!(e.as_sim_request(), Some((sim, sim_resp)));
        assert_eq!(e.header.t_ns, 42);
    }

    #[test]
    fn a_long_transition_text_is_cut_on_a_character_boundary() {
        let long = "é".repeat(EVENT_TEXT_LEN);
        let e = OperatorEvent::transition(
            SafetyState::Ready,
            SafetyState::Fault,
            FaultCode::EstopPressed,
            NO_JOINT,
            0.0,
            &long,
            10,
            3,
        );
        assert_eq!(e.text(), "é".repeat(EVENT_TEXT_LEN / 2));
        assert_eq!(e.kind, event_kind::TRANSITION);
    }
}
