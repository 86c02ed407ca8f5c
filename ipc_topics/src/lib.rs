//! Every iceoryx2 service definition of the exo stack, in one place: the transport of the
//! payloads `ipc_types` defines.
//!
//! Service names, payload types and QoS are defined once here ([`topics`], [`requests`], and
//! the topics and services of [`events`], [`recorder`], [`service_info`] and [`tamper`]), each
//! service's static configuration as one contract ([`contract`]) that builds it and that every
//! opener checks it against, so that creator and openers can never disagree; which stage
//! publishes and subscribes to what is written once too ([`topology`]). Payloads travel
//! as [`Wire`]`<T>`, which gives iceoryx2 the payload's layout and wire name; the typed ports
//! of `service_common` hide it.

pub mod contract;
pub mod requests;
pub mod topics;
pub mod topology;

pub use ipc_service::Wire;

/// The iceoryx2 service type of every exo process and tool: iceoryx2's ipc service with a
/// futex event (see the `ipc_service` crate). All of a deployment's processes must use it.
pub use ipc_service::Service as StackService;

pub mod events {
    //! The topics of what the recorder cannot see on the data topics (`ipc_types::events`).

    use ipc_types::events::{OperatorEvent, SupervisorCycle};

    use crate::topics::Topic;

    /// supervisor, controller, sim_plant -> recorder, exoctl: handled requests and
    /// transitions. Several publishers (one per server process, and room for restarted ones
    /// whose dead predecessor is not cleaned up yet); not a control topic. A subscriber
    /// connects to a new publisher only at its next receive: the history hands it what was
    /// published before, so that the recording of a session starts with its first event.
    #[derive(Debug, Clone, Copy)]
    pub struct OperatorEventTopic;

    impl Topic for OperatorEventTopic {
        type Payload = OperatorEvent;
        const NAME: &'static str = "exo/events";
        const MAX_PUBLISHERS: usize = 6;
        const HISTORY: usize = 64;
    }

    crate::topics::topic_marker!(
        /// supervisor -> recorder: which samples each step judged (for `exoctl replay`). The
        /// history (256 steps) lets the recorder's subscriber, which connects to the
        /// supervisor's publisher only at its next receive, start with step 0 (replay needs
        /// every step).
        SupervisorCycleTopic, SupervisorCycle, "exo/supervisor/cycle", history = 256
    );
}

pub mod recorder {
    //! The recorder's heartbeat topic (`ipc_types::recorder`).

    use ipc_types::RecorderStatus;

    crate::topics::topic_marker!(
        /// recorder -> supervisor, exoctl: the recorder's heartbeat.
        RecorderStatusTopic, RecorderStatus, "exo/recorder/status", history = 1
    );
}

pub mod service_info {
    //! The topic every service reports itself on (`ipc_types::service_info`).

    use ipc_types::service_info::ServiceInfo;

    use crate::topics::Topic;

    /// every service -> exoctl, recorder: the service's [`ServiceInfo`], history 1 per
    /// publisher.
    #[derive(Debug, Clone, Copy)]
    pub struct ServiceInfoTopic;

    impl Topic for ServiceInfoTopic {
        type Payload = ServiceInfo;
        const NAME: &'static str = "exo/service_info";
        /// One per service of the stack, with room for restarted ones whose dead node has not
        /// been cleaned up yet.
        const MAX_PUBLISHERS: usize = 16;
        const HISTORY: usize = 1;
    }
}

pub mod tamper {
    //! The message-fault services of test benches (`ipc_types::tamper`), served only with
    //! `sim.fault_injection`.

    use ipc_types::tamper::{TamperRequest, TamperResponse};

    crate::requests::request_service_marker!(
        /// exoctl -> io: message faults on raw samples and amplifier outputs.
        TamperIoService, TamperRequest, TamperResponse, "exo/sim/tamper/io"
    );
    crate::requests::request_service_marker!(
        /// exoctl -> estimator: message faults on estimates.
        TamperEstimatorService, TamperRequest, TamperResponse, "exo/sim/tamper/estimator"
    );
    crate::requests::request_service_marker!(
        /// exoctl -> controller: message faults on commands.
        TamperControllerService, TamperRequest, TamperResponse, "exo/sim/tamper/controller"
    );
    crate::requests::request_service_marker!(
        /// exoctl -> supervisor: message faults on the safety status and relay/watchdog
        /// outputs.
        TamperSupervisorService, TamperRequest, TamperResponse, "exo/sim/tamper/supervisor"
    );
}
