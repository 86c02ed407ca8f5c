//! Request-response services: operator requests to the supervisor and controller, and the
//! simulated inputs and fault injection of sim_plant (their payloads: `ipc_types::requests`).

use crate::{StackService, Wire};

use iceoryx2::node::Node;
use iceoryx2::service::builder::request_response::RequestResponseOpenOrCreateError;
use iceoryx2::service::port_factory::{PortFactory, request_response};
use ipc_types::WireType;
use ipc_types::requests::{
    ControllerRequest, ControllerResponse, OperatorRequest, OperatorResponse, SimRequest,
    SimResponse,
};

use crate::contract::{ContractMismatch, RequestResponseContract, check};
use crate::topics::service_name;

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
    /// What a client sends (as [`Wire`]`<Request>` on iceoryx2's side).
    type Request: WireType;
    /// What the server answers (as [`Wire`]`<Response>`).
    type Response: WireType;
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
    Wire<<S as RequestService>::Request>,
    (),
    Wire<<S as RequestService>::Response>,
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
        .request_response::<Wire<S::Request>, Wire<S::Response>>()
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
