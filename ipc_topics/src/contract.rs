//! Exact service contracts: the one static configuration every iceoryx2 service of the stack
//! has, used both to create the service and to check it after opening.
//!
//! iceoryx2 opens an existing service whose limits are *at least* what the opener asks for.
//! Without a check, a process that created `exo/command` with room for four publishers before
//! the stack started would let a second controller publish beside the first, and the
//! one-publisher rule would be void. So [`crate::topics::open_topic`] and
//! [`crate::requests::open_request_service`] build every service from its contract here and,
//! once it is open, compare every field of its static configuration with that contract
//! ([`check`]); any difference refuses the service with a [`ContractMismatch`] naming the
//! service, the key and both values.

use core::fmt;
use core::time::Duration;

use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::header;
use iceoryx2::service::static_config::message_type_details::{
    MessageTypeDetails, TypeDetail, TypeVariant,
};
use iceoryx2::service::static_config::{event, publish_subscribe, request_response};

use crate::Wire;
use crate::requests::RequestService;
use crate::topics::{MAX_NODES, MAX_SUBSCRIBERS, RECORDER_BUFFER, Topic};

/// Samples a subscriber of any topic may hold at once while it reads them.
pub const SUBSCRIBER_BORROWED_SAMPLES: usize = 2;
/// Notifiers an event service beside a topic admits: one per publisher, and at least 4 so that
/// restarted publishers whose dead node is not cleaned up yet still get one.
pub const MIN_NOTIFIERS: usize = 4;
/// The largest event id a notifier may send (the stack sends only the default id 0).
pub const EVENT_ID_MAX_VALUE: usize = 255;
/// Requests a client may have in flight at once.
pub const ACTIVE_REQUESTS_PER_CLIENT: usize = 4;
/// Responses buffered per pending request.
pub const RESPONSE_BUFFER: usize = 4;
/// Requests a client may loan at once.
pub const LOANED_REQUESTS: usize = 2;
/// Responses a client may hold at once per pending request.
pub const BORROWED_RESPONSES: usize = 2;

/// The messaging pattern of a service (iceoryx2 keeps one service per name and pattern).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    PublishSubscribe,
    Event,
    RequestResponse,
}

impl fmt::Display for Pattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::PublishSubscribe => "publish-subscribe",
            Self::Event => "event",
            Self::RequestResponse => "request-response",
        })
    }
}

/// The value of one key of a static configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Setting {
    Count(usize),
    Flag(bool),
    Text(String),
    /// An event id the service sends by itself, or none.
    EventId(Option<usize>),
    /// A deadline, or none.
    Deadline(Option<Duration>),
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Count(n) => write!(f, "{n}"),
            Self::Flag(b) => write!(f, "{b}"),
            Self::Text(s) => write!(f, "{s:?}"),
            Self::EventId(Some(id)) => write!(f, "{id}"),
            Self::Deadline(Some(d)) => write!(f, "{d:?}"),
            Self::EventId(None) | Self::Deadline(None) => f.write_str("none"),
        }
    }
}

/// A type as iceoryx2 records it in a service's static configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeShape {
    pub name: String,
    pub size: usize,
    pub alignment: usize,
    /// False for a slice of the type (iceoryx2's dynamic variant); the stack sends single
    /// fixed-size values.
    pub fixed_size: bool,
}

impl TypeShape {
    /// The shape of `T` sent as a single value.
    pub fn of<T: ZeroCopySend>() -> Self {
        Self::from_detail(&TypeDetail::new::<T>(TypeVariant::FixedSize))
    }

    /// The shape recorded in a static configuration.
    pub fn from_detail(detail: &TypeDetail) -> Self {
        Self {
            name: detail.type_name().to_string(),
            size: detail.size(),
            alignment: detail.alignment(),
            fixed_size: detail.variant() == TypeVariant::FixedSize,
        }
    }

    fn settings(&self, keys: [&'static str; 4], out: &mut Vec<(&'static str, Setting)>) {
        let [name, size, alignment, fixed_size] = keys;
        out.push((name, Setting::Text(self.name.clone())));
        out.push((size, Setting::Count(self.size)));
        out.push((alignment, Setting::Count(self.alignment)));
        out.push((fixed_size, Setting::Flag(self.fixed_size)));
    }
}

/// The three types of one message: iceoryx2's header, the user header and the payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageShape {
    pub header: TypeShape,
    pub user_header: TypeShape,
    pub payload: TypeShape,
}

impl MessageShape {
    /// A message of payload `P` without user header, behind iceoryx2's header `H`.
    pub fn of<H: ZeroCopySend, P: ZeroCopySend>() -> Self {
        Self {
            header: TypeShape::of::<H>(),
            user_header: TypeShape::of::<()>(),
            payload: TypeShape::of::<P>(),
        }
    }

    /// The message recorded in a static configuration.
    pub fn from_details(details: &MessageTypeDetails) -> Self {
        Self {
            header: TypeShape::from_detail(&details.header),
            user_header: TypeShape::from_detail(&details.user_header),
            payload: TypeShape::from_detail(&details.payload),
        }
    }

    fn settings(&self, keys: [[&'static str; 4]; 3], out: &mut Vec<(&'static str, Setting)>) {
        let [header, user_header, payload] = keys;
        self.payload.settings(payload, out);
        self.user_header.settings(user_header, out);
        self.header.settings(header, out);
    }
}

/// A static configuration as a list of keys and values, the same keys in the same order for
/// the contract and for what an opened service has.
pub trait Contract {
    const PATTERN: Pattern;
    fn settings(&self) -> Vec<(&'static str, Setting)>;
}

/// The publish-subscribe service of a topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PubSubContract {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    pub subscriber_max_buffer_size: usize,
    pub history_size: usize,
    pub subscriber_max_borrowed_samples: usize,
    pub safe_overflow: bool,
    pub message: MessageShape,
    /// Service attributes (the stack sets none).
    pub attributes: usize,
}

impl PubSubContract {
    /// exo's definition of topic `T`'s publish-subscribe service.
    pub fn of<T: Topic>() -> Self {
        Self {
            max_publishers: T::MAX_PUBLISHERS,
            max_subscribers: MAX_SUBSCRIBERS,
            max_nodes: MAX_NODES,
            // The largest buffer any subscriber asks for (the recorder's).
            subscriber_max_buffer_size: RECORDER_BUFFER,
            history_size: T::HISTORY,
            subscriber_max_borrowed_samples: SUBSCRIBER_BORROWED_SAMPLES,
            // Publishers never block on a slow or dead subscriber.
            safe_overflow: true,
            message: MessageShape::of::<header::publish_subscribe::Header, Wire<T::Payload>>(),
            attributes: 0,
        }
    }

    /// What an opened service has.
    pub fn found(config: &publish_subscribe::StaticConfig, attributes: usize) -> Self {
        Self {
            max_publishers: config.max_publishers(),
            max_subscribers: config.max_subscribers(),
            max_nodes: config.max_nodes(),
            subscriber_max_buffer_size: config.subscriber_max_buffer_size(),
            history_size: config.history_size(),
            subscriber_max_borrowed_samples: config.subscriber_max_borrowed_samples(),
            safe_overflow: config.has_safe_overflow(),
            message: MessageShape::from_details(config.message_type_details()),
            attributes,
        }
    }
}

impl Contract for PubSubContract {
    const PATTERN: Pattern = Pattern::PublishSubscribe;
    fn settings(&self) -> Vec<(&'static str, Setting)> {
        let mut out = vec![
            ("max_publishers", Setting::Count(self.max_publishers)),
            ("max_subscribers", Setting::Count(self.max_subscribers)),
            ("max_nodes", Setting::Count(self.max_nodes)),
            (
                "subscriber_max_buffer_size",
                Setting::Count(self.subscriber_max_buffer_size),
            ),
            ("history_size", Setting::Count(self.history_size)),
            (
                "subscriber_max_borrowed_samples",
                Setting::Count(self.subscriber_max_borrowed_samples),
            ),
            ("safe_overflow", Setting::Flag(self.safe_overflow)),
            ("attributes", Setting::Count(self.attributes)),
        ];
        self.message.settings(
            [
                HEADER_KEYS,
                USER_HEADER_KEYS,
                [
                    "payload_type_name",
                    "payload_size",
                    "payload_alignment",
                    "payload_fixed_size",
                ],
            ],
            &mut out,
        );
        out
    }
}

const HEADER_KEYS: [&str; 4] = [
    "header_type_name",
    "header_size",
    "header_alignment",
    "header_fixed_size",
];
const USER_HEADER_KEYS: [&str; 4] = [
    "user_header_type_name",
    "user_header_size",
    "user_header_alignment",
    "user_header_fixed_size",
];

/// The event service beside a topic (same name), which wakes its consumers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EventContract {
    pub max_notifiers: usize,
    pub max_listeners: usize,
    pub max_nodes: usize,
    pub event_id_max_value: usize,
    pub deadline: Option<Duration>,
    pub notifier_created_event: Option<usize>,
    pub notifier_dropped_event: Option<usize>,
    pub notifier_dead_event: Option<usize>,
    /// Service attributes (the stack sets none).
    pub attributes: usize,
}

impl EventContract {
    /// exo's definition of topic `T`'s event service.
    pub fn of<T: Topic>() -> Self {
        Self {
            max_notifiers: T::MAX_PUBLISHERS.max(MIN_NOTIFIERS),
            max_listeners: MAX_SUBSCRIBERS,
            max_nodes: MAX_NODES,
            event_id_max_value: EVENT_ID_MAX_VALUE,
            // Freshness is judged from sample headers, never by an iceoryx2 deadline; and no
            // event is sent on the notifiers' behalf.
            deadline: None,
            notifier_created_event: None,
            notifier_dropped_event: None,
            notifier_dead_event: None,
            attributes: 0,
        }
    }

    /// What an opened service has.
    pub fn found(config: &event::StaticConfig, attributes: usize) -> Self {
        Self {
            max_notifiers: config.max_notifiers(),
            max_listeners: config.max_listeners(),
            max_nodes: config.max_nodes(),
            event_id_max_value: config.event_id_max_value(),
            deadline: config.deadline(),
            notifier_created_event: config.notifier_created_event().map(|id| id.as_value()),
            notifier_dropped_event: config.notifier_dropped_event().map(|id| id.as_value()),
            notifier_dead_event: config.notifier_dead_event().map(|id| id.as_value()),
            attributes,
        }
    }
}

impl Contract for EventContract {
    const PATTERN: Pattern = Pattern::Event;
    fn settings(&self) -> Vec<(&'static str, Setting)> {
        vec![
            ("max_notifiers", Setting::Count(self.max_notifiers)),
            ("max_listeners", Setting::Count(self.max_listeners)),
            ("max_nodes", Setting::Count(self.max_nodes)),
            (
                "event_id_max_value",
                Setting::Count(self.event_id_max_value),
            ),
            ("deadline", Setting::Deadline(self.deadline)),
            (
                "notifier_created_event",
                Setting::EventId(self.notifier_created_event),
            ),
            (
                "notifier_dropped_event",
                Setting::EventId(self.notifier_dropped_event),
            ),
            (
                "notifier_dead_event",
                Setting::EventId(self.notifier_dead_event),
            ),
            ("attributes", Setting::Count(self.attributes)),
        ]
    }
}

/// A request-response service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RequestResponseContract {
    pub max_servers: usize,
    pub max_clients: usize,
    pub max_nodes: usize,
    pub max_active_requests_per_client: usize,
    pub max_response_buffer_size: usize,
    pub max_loaned_requests: usize,
    pub max_borrowed_responses_per_pending_response: usize,
    pub safe_overflow_for_requests: bool,
    pub safe_overflow_for_responses: bool,
    pub fire_and_forget_requests: bool,
    pub request: MessageShape,
    pub response: MessageShape,
    /// Service attributes (the stack sets none).
    pub attributes: usize,
}

impl RequestResponseContract {
    /// exo's definition of request service `S`.
    pub fn of<S: RequestService>() -> Self {
        Self {
            // One server: a second server of the same service is refused.
            max_servers: 1,
            max_clients: S::MAX_CLIENTS,
            max_nodes: MAX_NODES,
            max_active_requests_per_client: ACTIVE_REQUESTS_PER_CLIENT,
            max_response_buffer_size: RESPONSE_BUFFER,
            max_loaned_requests: LOANED_REQUESTS,
            max_borrowed_responses_per_pending_response: BORROWED_RESPONSES,
            safe_overflow_for_requests: true,
            safe_overflow_for_responses: true,
            // iceoryx2's default, kept explicit so that no configuration file changes it.
            fire_and_forget_requests: true,
            request: MessageShape::of::<header::request_response::RequestHeader, Wire<S::Request>>(
            ),
            response: MessageShape::of::<header::request_response::ResponseHeader, Wire<S::Response>>(
            ),
            attributes: 0,
        }
    }

    /// What an opened service has.
    pub fn found(config: &request_response::StaticConfig, attributes: usize) -> Self {
        Self {
            max_servers: config.max_servers(),
            max_clients: config.max_clients(),
            max_nodes: config.max_nodes(),
            max_active_requests_per_client: config.max_active_requests_per_client(),
            max_response_buffer_size: config.max_response_buffer_size(),
            max_loaned_requests: config.max_loaned_requests(),
            max_borrowed_responses_per_pending_response: config
                .max_borrowed_responses_per_pending_response(),
            safe_overflow_for_requests: config.has_safe_overflow_for_requests(),
            safe_overflow_for_responses: config.has_safe_overflow_for_responses(),
            fire_and_forget_requests: config.does_support_fire_and_forget_requests(),
            request: MessageShape::from_details(config.request_message_type_details()),
            response: MessageShape::from_details(config.response_message_type_details()),
            attributes,
        }
    }
}

impl Contract for RequestResponseContract {
    const PATTERN: Pattern = Pattern::RequestResponse;
    fn settings(&self) -> Vec<(&'static str, Setting)> {
        let mut out = vec![
            ("max_servers", Setting::Count(self.max_servers)),
            ("max_clients", Setting::Count(self.max_clients)),
            ("max_nodes", Setting::Count(self.max_nodes)),
            (
                "max_active_requests_per_client",
                Setting::Count(self.max_active_requests_per_client),
            ),
            (
                "max_response_buffer_size",
                Setting::Count(self.max_response_buffer_size),
            ),
            (
                "max_loaned_requests",
                Setting::Count(self.max_loaned_requests),
            ),
            (
                "max_borrowed_responses_per_pending_response",
                Setting::Count(self.max_borrowed_responses_per_pending_response),
            ),
            (
                "safe_overflow_for_requests",
                Setting::Flag(self.safe_overflow_for_requests),
            ),
            (
                "safe_overflow_for_responses",
                Setting::Flag(self.safe_overflow_for_responses),
            ),
            (
                "fire_and_forget_requests",
                Setting::Flag(self.fire_and_forget_requests),
            ),
            ("attributes", Setting::Count(self.attributes)),
        ];
        self.request.settings(
            [
                [
                    "request_header_type_name",
                    "request_header_size",
                    "request_header_alignment",
                    "request_header_fixed_size",
                ],
                [
                    "request_user_header_type_name",
                    "request_user_header_size",
                    "request_user_header_alignment",
                    "request_user_header_fixed_size",
                ],
                [
                    "request_type_name",
                    "request_size",
                    "request_alignment",
                    "request_fixed_size",
                ],
            ],
            &mut out,
        );
        self.response.settings(
            [
                [
                    "response_header_type_name",
                    "response_header_size",
                    "response_header_alignment",
                    "response_header_fixed_size",
                ],
                [
                    "response_user_header_type_name",
                    "response_user_header_size",
                    "response_user_header_alignment",
                    "response_user_header_fixed_size",
                ],
                [
                    "response_type_name",
                    "response_size",
                    "response_alignment",
                    "response_fixed_size",
                ],
            ],
            &mut out,
        );
        out
    }
}

/// One key on which an opened service differs from its contract.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    pub key: &'static str,
    pub expected: Setting,
    pub found: Setting,
}

/// An opened service differs from exo's contract for it: some process (not a service of this
/// deployment built from the same source) created it with other limits or types.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ContractMismatch {
    pub service: &'static str,
    pub pattern: Pattern,
    /// Every key that differs, in the contract's order.
    pub differences: Vec<Difference>,
}

impl fmt::Display for ContractMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ({}) differs from exo's contract:",
            self.service, self.pattern
        )?;
        for (i, d) in self.differences.iter().enumerate() {
            let sep = if i == 0 { "" } else { ";" };
            write!(
                f,
                "{sep} {} is {}, exo's contract says {}",
                d.key, d.found, d.expected
            )?;
        }
        write!(
            f,
            " (another process created it; stop it and remove the service before starting \
             the stack)"
        )
    }
}

impl std::error::Error for ContractMismatch {}

/// Compares what service `service` has (`found`) with its contract (`expected`): every key
/// must be equal, none "at least". Pure: no shared memory involved.
pub fn check<C: Contract>(
    service: &'static str,
    expected: &C,
    found: &C,
) -> Result<(), ContractMismatch> {
    let differences: Vec<Difference> = expected
        .settings()
        .into_iter()
        .zip(found.settings())
        .filter(|((_, e), (_, f))| e != f)
        .map(|((key, expected), (_, found))| Difference {
            key,
            expected,
            found,
        })
        .collect();
    if differences.is_empty() {
        Ok(())
    } else {
        Err(ContractMismatch {
            service,
            pattern: C::PATTERN,
            differences,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::requests::{ControllerService, SupervisorStopService};
    use crate::topics::{CommandTopic, RawTopic};

    #[test]
    fn a_service_exactly_as_contracted_passes() {
        let c = PubSubContract::of::<CommandTopic>();
        assert_eq!(check("exo/command", &c, &c.clone()), Ok(()));
        let e = EventContract::of::<CommandTopic>();
        assert_eq!(check("exo/command", &e, &e.clone()), Ok(()));
        let r = RequestResponseContract::of::<ControllerService>();
        assert_eq!(check("exo/controller/request", &r, &r.clone()), Ok(()));
    }

    #[test]
    fn more_publishers_than_contracted_is_refused_with_both_values() {
        let expected = PubSubContract::of::<CommandTopic>();
        let found = PubSubContract {
            max_publishers: 4,
            ..expected.clone()
        };
        let err = check("exo/command", &expected, &found).expect_err("4 publishers accepted");
        assert_eq!(
            err.differences,
            vec![Difference {
                key: "max_publishers",
                expected: Setting::Count(1),
                found: Setting::Count(4),
            }]
        );
        let text = err.to_string();
        assert!(
            text.contains("exo/command (publish-subscribe)")
                && text.contains("max_publishers is 4, exo's contract says 1"),
            "{text}"
        );
    }

    #[test]
    fn a_smaller_limit_is_refused_too_not_only_a_larger_one() {
        let expected = PubSubContract::of::<RawTopic>();
        let found = PubSubContract {
            subscriber_max_buffer_size: 2,
            history_size: 0,
            ..expected.clone()
        };
        let err = check("exo/raw", &expected, &found).expect_err("accepted");
        let keys: Vec<_> = err.differences.iter().map(|d| d.key).collect();
        assert_eq!(keys, ["subscriber_max_buffer_size", "history_size"]);
        assert!(err.to_string().contains("; history_size is 0"), "{err}");
    }

    #[test]
    fn every_difference_of_a_request_service_is_named() {
        let expected = RequestResponseContract::of::<ControllerService>();
        let mut found = RequestResponseContract {
            max_servers: 2,
            fire_and_forget_requests: false,
            attributes: 1,
            ..expected.clone()
        };
        found.response.payload.alignment = 64;
        let err = check("exo/controller/request", &expected, &found).expect_err("accepted");
        assert_eq!(err.pattern, Pattern::RequestResponse);
        let keys: Vec<_> = err.differences.iter().map(|d| d.key).collect();
        assert_eq!(
            keys,
            [
                "max_servers",
                "fire_and_forget_requests",
                "attributes",
                "response_alignment"
            ]
        );
        assert!(
            err.to_string()
                .contains("max_servers is 2, exo's contract says 1"),
            "{err}"
        );
    }

    #[test]
    fn another_payload_type_is_refused_by_name() {
        let expected = PubSubContract::of::<CommandTopic>();
        let found = PubSubContract {
            message: MessageShape::of::<header::publish_subscribe::Header, Wire<ipc_types::Estimate>>(
            ),
            ..expected.clone()
        };
        let err = check("exo/command", &expected, &found).expect_err("accepted");
        let payload_name = err
            .differences
            .iter()
            .find(|d| d.key == "payload_type_name")
            .expect("payload type name named");
        assert_eq!(
            payload_name.expected,
            Setting::Text("exo::Command".to_string())
        );
        assert_eq!(
            payload_name.found,
            Setting::Text("exo::Estimate".to_string())
        );
        assert!(err.differences.iter().any(|d| d.key == "payload_size"));
    }

    #[test]
    fn an_event_service_with_a_deadline_or_more_notifiers_is_refused() {
        let expected = EventContract::of::<CommandTopic>();
        let found = EventContract {
            max_notifiers: 16,
            deadline: Some(Duration::from_millis(5)),
            notifier_dead_event: Some(3),
            ..expected.clone()
        };
        let err = check("exo/command", &expected, &found).expect_err("accepted");
        let text = err.to_string();
        assert!(text.contains("exo/command (event)"), "{text}");
        assert!(
            text.contains("max_notifiers is 16, exo's contract says 4"),
            "{text}"
        );
        assert!(
            text.contains("deadline is 5ms, exo's contract says none"),
            "{text}"
        );
        assert!(text.contains("notifier_dead_event is 3"), "{text}");
    }

    #[test]
    fn stop_services_have_their_own_client_limit() {
        assert_eq!(
            RequestResponseContract::of::<SupervisorStopService>().max_clients,
            crate::requests::STOP_CLIENTS
        );
        assert_eq!(
            RequestResponseContract::of::<ControllerService>().max_clients,
            crate::requests::REQUEST_CLIENTS
        );
    }
}
