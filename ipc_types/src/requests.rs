//! Request-response services: operator requests to the supervisor and controller, and the
//! simulated inputs and fault injection of sim_plant.

use crate::StackService;
use core::fmt::Debug;

use iceoryx2::node::Node;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::builder::request_response::RequestResponseOpenOrCreateError;
use iceoryx2::service::port_factory::{PortFactory, request_response};

use crate::contract::{ContractMismatch, RequestResponseContract, check};
use crate::topics::service_name;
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("exo::OperatorRequest")]
pub struct OperatorRequest {
    /// [`operator_kind`].
    pub kind: u32,
    pub _reserved: u32,
}

impl OperatorRequest {
    /// A request that only ever takes motion away (disable): the only kind the supervisor's
    /// stop service accepts.
    pub fn is_stop(&self) -> bool {
        // Rest ends a session like disable: it must not be lockable out either.
        matches!(self.kind, operator_kind::DISABLE | operator_kind::REST)
    }
}

/// The supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("exo::OperatorResponse")]
pub struct OperatorResponse {
    /// 1 if the request was accepted.
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
    /// [`crate::SafetyState`] after the request.
    pub state: u32,
    /// [`crate::FaultCode`] latched after the request.
    pub fault: u32,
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("exo::ControllerRequest")]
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

/// The controller's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("exo::ControllerResponse")]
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("exo::SimRequest")]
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("exo::SimResponse")]
pub struct SimResponse {
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
    /// Plant time when the request was applied.
    pub t_ns: u64,
}

const _: () = assert!(core::mem::size_of::<OperatorRequest>() == 8);
const _: () = assert!(core::mem::size_of::<OperatorResponse>() == 16);
const _: () = assert!(core::mem::size_of::<ControllerRequest>() == 24 + 8 * MAX_JOINTS);
const _: () = assert!(core::mem::size_of::<ControllerResponse>() == 24);
const _: () = assert!(core::mem::size_of::<SimRequest>() == 40);
const _: () = assert!(core::mem::size_of::<SimResponse>() == 16);

/// Clients one ordinary request service may have at once. Only commands that send a request
/// open a client (observers such as `exoctl status` open none), so this bounds concurrent or
/// stalled exoctl and test processes, with headroom; stop requests never depend on it (see
/// [`STOP_CLIENTS`]).
pub const REQUEST_CLIENTS: usize = 16;
/// Clients a stop service may have at once. A stop client lives only for the one request it
/// sends, so exhausting these takes that many processes frozen inside a stop; even then the
/// stop each of them sent was delivered.
pub const STOP_CLIENTS: usize = 32;

/// One request-response service of the stack.
pub trait RequestService {
    type Request: Debug + Copy + ZeroCopySend + 'static;
    type Response: Debug + Copy + ZeroCopySend + 'static;
    const NAME: &'static str;
    /// Clients the service admits at once.
    const MAX_CLIENTS: usize = REQUEST_CLIENTS;
}

macro_rules! request_service {
    ($(#[$meta:meta])* $marker:ident, $req:ty, $resp:ty, $name:literal $(, max_clients = $c:expr)?) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy)]
        pub struct $marker;
        impl $crate::requests::RequestService for $marker {
            type Request = $req;
            type Response = $resp;
            const NAME: &'static str = $name;
            $(const MAX_CLIENTS: usize = $c;)?
        }
    };
}

pub(crate) use request_service as request_service_marker;

request_service!(
    /// exoctl -> supervisor: enable, disable, reset.
    OperatorService, OperatorRequest, OperatorResponse, "exo/supervisor/request"
);
request_service!(
    /// exoctl -> controller: mode changes and moves.
    ControllerService, ControllerRequest, ControllerResponse, "exo/controller/request"
);
request_service!(
    /// exoctl -> sim_plant: dead-man, e-stop, fault injection (simulation only).
    SimService, SimRequest, SimResponse, "exo/sim/request"
);
request_service!(
    /// exoctl -> supervisor: disable only (anything else is refused). Kept apart from
    /// [`OperatorService`] so that clients holding that service's slots (stalled or many
    /// exoctl processes) can never lock out a stop; its clients exist only for one request.
    SupervisorStopService, OperatorRequest, OperatorResponse, "exo/supervisor/stop",
    max_clients = STOP_CLIENTS
);
request_service!(
    /// exoctl -> sim_plant: dead-man release and e-stop press only (anything else is refused),
    /// apart from [`SimService`] for the same reason as [`SupervisorStopService`].
    SimStopService, SimRequest, SimResponse, "exo/sim/stop",
    max_clients = STOP_CLIENTS
);

/// Opening a request-response service failed.
#[derive(Debug)]
pub enum RequestOpenError {
    InvalidName(&'static str),
    RequestResponse(&'static str, RequestResponseOpenOrCreateError),
    /// The service exists with another static configuration than exo's contract for it.
    Contract(ContractMismatch),
}

impl core::fmt::Display for RequestOpenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::InvalidName(n) => write!(f, "invalid service name {n:?}"),
            Self::RequestResponse(n, e) => write!(f, "request-response service {n}: {e:?}"),
            // The mismatch itself is the source, printed after this.
            Self::Contract(_) => write!(f, "refused to use a service"),
        }
    }
}

impl std::error::Error for RequestOpenError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Contract(mismatch) => Some(mismatch),
            _ => None,
        }
    }
}

/// Port factory of request-response service `S`.
pub type RequestPortFactory<S> = request_response::PortFactory<
    StackService,
    <S as RequestService>::Request,
    (),
    <S as RequestService>::Response,
    (),
>;

/// Opens or creates request-response service `S`, built from its contract
/// ([`RequestResponseContract::of`]: one server — a second server of the same service is
/// refused —, up to `S::MAX_CLIENTS` clients), and refuses it ([`RequestOpenError::Contract`])
/// if what it opened differs from that contract in any key (iceoryx2 itself would accept a
/// service created with more servers).
pub fn open_request_service<S: RequestService>(
    node: &Node<StackService>,
) -> Result<RequestPortFactory<S>, RequestOpenError> {
    let contract = RequestResponseContract::of::<S>();
    let factory = open_or_create_request_service::<S>(node, &contract)?;
    check(
        S::NAME,
        &contract,
        &RequestResponseContract::found(
            factory.static_config(),
            factory.attributes().number_of_attributes(),
        ),
    )
    .map_err(RequestOpenError::Contract)?;
    Ok(factory)
}

/// The request-response service `S` built with `contract` (exo's own is
/// [`RequestResponseContract::of`]), opened if one exists with limits at least the contract's,
/// created otherwise; not checked ([`open_request_service`] checks). With another contract it
/// is what a foreign process could do, for the tests that show the stack refusing it.
pub fn open_or_create_request_service<S: RequestService>(
    node: &Node<StackService>,
    contract: &RequestResponseContract,
) -> Result<RequestPortFactory<S>, RequestOpenError> {
    let name = service_name(S::NAME).map_err(|_| RequestOpenError::InvalidName(S::NAME))?;
    node.service_builder(&name)
        .request_response::<S::Request, S::Response>()
        .max_servers(contract.max_servers)
        .max_clients(contract.max_clients)
        .max_nodes(contract.max_nodes)
        .max_active_requests_per_client(contract.max_active_requests_per_client)
        .max_response_buffer_size(contract.max_response_buffer_size)
        .max_loaned_requests(contract.max_loaned_requests)
        .max_borrowed_responses_per_pending_response(
            contract.max_borrowed_responses_per_pending_response,
        )
        .enable_safe_overflow_for_requests(contract.safe_overflow_for_requests)
        .enable_safe_overflow_for_responses(contract.safe_overflow_for_responses)
        .enable_fire_and_forget_requests(contract.fire_and_forget_requests)
        .open_or_create()
        .map_err(|e| RequestOpenError::RequestResponse(S::NAME, e))
}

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
}
