//! Request-response payloads: operator requests to the supervisor and controller, and the
//! simulated inputs and fault injection of sim_plant (their services: `ipc_topics::requests`).

use crate::{JointArray, MAX_JOINTS};

/// Kinds of [`OperatorRequest`].
pub mod operator_kind {
    /// Close the relay (needs Ready and the dead-man held).
    pub const ENABLE: u32 = 1;
    /// Controlled stop, then the arm lowered to its rest posture, then relay open (Ready).
    pub const DISABLE: u32 = 2;
    /// Clear a latched fault whose cause is gone.
    pub const RESET: u32 = 3;
    /// End the session: as DISABLE (controlled stop, lowering to the rest posture, relay
    /// open), asked for as such by the operator; also from a hold.
    pub const REST: u32 = 4;
}

/// An operator request to the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct OperatorRequest {
    /// [`operator_kind`].
    pub kind: u32,
    pub _reserved: u32,
}
crate::wire::wire_type!(OperatorRequest = "exo::OperatorRequest" {
    kind,
    _reserved
});

impl OperatorRequest {
    /// A request that only ever takes motion away (disable): the only kind the supervisor's
    /// stop service accepts.
    pub fn is_stop(&self) -> bool {
        // Rest ends a session like disable: it must not be lockable out either.
        matches!(self.kind, operator_kind::DISABLE | operator_kind::REST)
    }
}

/// The supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct OperatorResponse {
    /// 1 if the request was accepted.
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
    /// [`crate::SafetyState`] after the request.
    pub state: u32,
    /// [`crate::FaultCode`] latched after the request.
    pub fault: u32,
    /// The joint the refusal concerns ([`crate::NO_JOINT`] where none; `joint_moving`: the
    /// joint that moves).
    pub joint: u32,
    pub _reserved: u32,
    /// The value behind the refusal (`joint_moving`: the joint's speed, rad/s or m/s; 0 where
    /// none).
    pub value: f64,
}
crate::wire::wire_type!(OperatorResponse = "exo::OperatorResponse" {
    accepted,
    reason,
    state,
    fault,
    joint,
    _reserved,
    value
});

/// The supervisor's stop socket (a Unix datagram socket beside its state file): one datagram
/// per stop request, one per answer. Unlike a request-response service it has no client slots
/// to exhaust. Fixed little-endian layouts behind a magic, so that a stray datagram is never
/// read as a request.
pub mod stop_datagram {
    use super::{OperatorRequest, OperatorResponse};

    /// The first bytes of every stop datagram (format and version).
    pub const MAGIC: [u8; 8] = *b"EXOSTOP1";
    /// Bytes of a request: magic, kind.
    pub const REQUEST_BYTES: usize = 12;
    /// Bytes of an answer: magic, accepted, reason, state, fault, joint, value (f64).
    pub const RESPONSE_BYTES: usize = 36;

    fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
        Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
    }

    pub fn encode_request(request: &OperatorRequest) -> [u8; REQUEST_BYTES] {
        let mut out = [0; REQUEST_BYTES];
        out[..8].copy_from_slice(&MAGIC);
        out[8..].copy_from_slice(&request.kind.to_le_bytes());
        out
    }

    /// None for anything but exactly [`encode_request`]'s bytes.
    pub fn decode_request(bytes: &[u8]) -> Option<OperatorRequest> {
        if bytes.len() != REQUEST_BYTES || bytes[..8] != MAGIC {
            return None;
        }
        Some(OperatorRequest {
            kind: u32_at(bytes, 8)?,
            _reserved: 0,
        })
    }

    pub fn encode_response(response: &OperatorResponse) -> [u8; RESPONSE_BYTES] {
        let mut out = [0; RESPONSE_BYTES];
        out[..8].copy_from_slice(&MAGIC);
        for (i, v) in [
            response.accepted,
            response.reason,
            response.state,
            response.fault,
            response.joint,
        ]
        .into_iter()
        .enumerate()
        {
            out[8 + 4 * i..12 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        out[28..].copy_from_slice(&response.value.to_le_bytes());
        out
    }

    /// None for anything but exactly [`encode_response`]'s bytes.
    pub fn decode_response(bytes: &[u8]) -> Option<OperatorResponse> {
        if bytes.len() != RESPONSE_BYTES || bytes[..8] != MAGIC {
            return None;
        }
        Some(OperatorResponse {
            accepted: u32_at(bytes, 8)?,
            reason: u32_at(bytes, 12)?,
            state: u32_at(bytes, 16)?,
            fault: u32_at(bytes, 20)?,
            joint: u32_at(bytes, 24)?,
            _reserved: 0,
            value: f64::from_le_bytes(bytes.get(28..36)?.try_into().ok()?),
        })
    }
}

/// Kinds of [`ControllerRequest`].
pub mod controller_kind {
    /// Switch to `mode` (passive, hold, transparent, impedance).
    pub const SET_MODE: u32 = 1;
    /// Minimum-jerk move to `target` in `duration_s` (0 = chosen from the speed limit).
    pub const MOVE_TO: u32 = 2;
    /// Stop the trajectory and hold where it is.
    pub const STOP: u32 = 3;
}

/// A request to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct ControllerRequest {
    /// [`controller_kind`].
    pub kind: u32,
    /// [`crate::ControlMode`] as u32, for SET_MODE (and the mode MOVE_TO follows in:
    /// trajectory or impedance).
    pub mode: u32,
    pub n_joints: u32,
    pub _reserved: u32,
    pub duration_s: f64,
    /// Target joint positions, rad.
    pub target: JointArray,
}
crate::wire::wire_type!(ControllerRequest = "exo::ControllerRequest" {
    kind,
    mode,
    n_joints,
    _reserved,
    duration_s,
    target
});

/// The controller's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct ControllerResponse {
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
    /// [`crate::ControlMode`] after the request.
    pub mode: u32,
    /// Joint that was out of range, where that is the reason.
    pub joint: u32,
    /// Duration of the accepted trajectory, s.
    pub duration_s: f64,
}
crate::wire::wire_type!(ControllerResponse = "exo::ControllerResponse" {
    accepted,
    reason,
    mode,
    joint,
    duration_s
});

/// Kinds of [`SimRequest`].
pub mod sim_kind {
    /// `magnitude` 1 = press/hold, 0 = release; at plant time `at_ns` if that is later than
    /// now (a test bench places it on an exact cycle), else at once.
    pub const DEADMAN: u32 = 1;
    /// `magnitude` 1 = press, 0 = release; `at_ns` as for DEADMAN.
    pub const ESTOP: u32 = 2;
    /// Inject `fault` on `joint` with `magnitude`, starting at plant time `at_ns` (0 = now).
    pub const INJECT: u32 = 3;
    /// Remove every injected fault, a welded relay included (in simulation the weld is an
    /// injected fault too; on a real robot it would need the relay replaced).
    pub const CLEAR_FAULTS: u32 = 4;
    /// The virtual patient's active torque on `joint`: `magnitude` Nm (0 = passive).
    pub const PATIENT_TORQUE: u32 = 5;
}

/// A request to the simulated plant: its physical inputs and fault injection.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct SimRequest {
    /// [`sim_kind`].
    pub kind: u32,
    /// [`crate::PlantFault`] as u32, for INJECT.
    pub fault: u32,
    pub joint: u32,
    pub _reserved: u32,
    pub magnitude: f64,
    /// Plant time at which an injected fault starts (0 = now).
    pub at_ns: u64,
    /// How long it lasts (0 = until cleared).
    pub duration_ns: u64,
}
crate::wire::wire_type!(SimRequest = "exo::SimRequest" {
    kind,
    fault,
    joint,
    _reserved,
    magnitude,
    at_ns,
    duration_ns
});

impl SimRequest {
    /// A request that only ever takes motion away (dead-man release, e-stop press): the only
    /// kinds the plant's stop service accepts.
    pub fn is_stop(&self) -> bool {
        match self.kind {
            sim_kind::DEADMAN => self.magnitude == 0.0,
            sim_kind::ESTOP => self.magnitude == 1.0,
            _ => false,
        }
    }
}

/// The plant's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct SimResponse {
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
    /// Plant time when the request was applied.
    pub t_ns: u64,
}
crate::wire::wire_type!(SimResponse = "exo::SimResponse" {
    accepted,
    reason,
    t_ns
});

const _: () = assert!(core::mem::size_of::<OperatorRequest>() == 8);
const _: () = assert!(core::mem::size_of::<OperatorResponse>() == 32);
const _: () = assert!(core::mem::size_of::<ControllerRequest>() == 24 + 8 * MAX_JOINTS);
const _: () = assert!(core::mem::size_of::<ControllerResponse>() == 24);
const _: () = assert!(core::mem::size_of::<SimRequest>() == 40);
const _: () = assert!(core::mem::size_of::<SimResponse>() == 16);

/// Decodes a joint index that came from another process.
pub fn joint_index(joint: u32, n_joints: usize) -> Option<usize> {
    let j = joint as usize;
    (j < n_joints && j < MAX_JOINTS).then_some(j)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_requests_that_take_motion_away_are_stops() {
        let op = |kind| OperatorRequest { kind, _reserved: 0 };
        assert!(op(operator_kind::DISABLE).is_stop());
        assert!(op(operator_kind::REST).is_stop());
        assert!(!op(operator_kind::ENABLE).is_stop());
        assert!(!op(operator_kind::RESET).is_stop());
        assert!(!op(99).is_stop());
        let sim = |kind, magnitude| SimRequest {
            kind,
            magnitude,
            ..Default::default()
        };
        assert!(sim(sim_kind::DEADMAN, 0.0).is_stop());
        assert!(!sim(sim_kind::DEADMAN, 1.0).is_stop(), "a press is no stop");
        assert!(sim(sim_kind::ESTOP, 1.0).is_stop());
        assert!(!sim(sim_kind::ESTOP, 0.0).is_stop(), "a release is no stop");
        assert!(!sim(sim_kind::ESTOP, f64::NAN).is_stop());
        assert!(!sim(sim_kind::INJECT, 0.0).is_stop());
        assert!(!sim(sim_kind::CLEAR_FAULTS, 0.0).is_stop());
        assert!(!sim(sim_kind::PATIENT_TORQUE, 0.0).is_stop());
    }

    #[test]
    fn stop_datagrams_survive_their_encoding_and_nothing_else_decodes() {
        use super::stop_datagram::*;
        let req = OperatorRequest {
            kind: operator_kind::REST,
            _reserved: 0,
        };
        assert_eq!(decode_request(&encode_request(&req)), Some(req));
        let resp = OperatorResponse {
            accepted: 1,
            reason: 7,
            state: 6,
            fault: 34,
            joint: 2,
            _reserved: 0,
            value: -0.25,
        };
        assert_eq!(decode_response(&encode_response(&resp)), Some(resp));
        let bytes = encode_request(&req);
        assert_eq!(decode_request(&bytes[..11]), None);
        assert_eq!(decode_request(&[bytes.as_slice(), &[0]].concat()), None);
        let mut other = bytes;
        other[0] = b'X';
        assert_eq!(decode_request(&other), None);
        assert_eq!(decode_response(&bytes), None);
    }
}
