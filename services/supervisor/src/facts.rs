//! What the supervisor's process observes outside the samples — the configuration each
//! service reports, a foreign publisher on a control topic, whether the state file could be
//! written, whether its request services have a free client slot — as facts for the core, which decides what they mean (refuse enable, latch
//! [`FaultCode::ForeignPublisher`](ipc_types::FaultCode::ForeignPublisher), no enable until a
//! restart, the `OPERATOR_CLIENTS_EXHAUSTED` alarm). The process records each fact that changed what the core knows as an event, and
//! `exoctl replay` feeds the recorded facts back at the same point, so these decisions replay
//! like every other.

use ipc_types::ServiceId;
use ipc_types::events::{SupervisorInput, supervisor_input_kind};
use ipc_types::service_info::CONFIG_HASH_BYTES;

/// A configuration hash as services report it (`ServiceInfo::config_hash`).
pub type ConfigHash = [u8; CONFIG_HASH_BYTES];

/// The control topics whose publishers the supervisor's process watches, in the order the
/// core names the first foreign one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchedTopic {
    /// The time base (the plant's clock in simulation).
    Clock,
    Raw,
    Estimate,
    Command,
}

impl WatchedTopic {
    /// Every watched topic, in order.
    pub const ALL: [WatchedTopic; 4] = [Self::Clock, Self::Raw, Self::Estimate, Self::Command];

    /// Its name in words (the log, the report).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Clock => "the time base's clock",
            Self::Raw => "raw",
            Self::Estimate => "estimate",
            Self::Command => "command",
        }
    }

    /// Its index in [`Self::ALL`] (the recorded subject).
    pub const fn index(self) -> usize {
        match self {
            Self::Clock => 0,
            Self::Raw => 1,
            Self::Estimate => 2,
            Self::Command => 3,
        }
    }
}

/// A request service of the supervisor whose clients the process counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RequestRoute {
    /// The operator service (enable, disable, rest, reset).
    Operator,
    /// The stop service (disable, rest).
    Stop,
}

impl RequestRoute {
    /// Every counted route, in order.
    pub const ALL: [RequestRoute; 2] = [Self::Operator, Self::Stop];

    /// Its index in [`Self::ALL`] (the recorded subject).
    pub const fn index(self) -> usize {
        match self {
            Self::Operator => 0,
            Self::Stop => 1,
        }
    }
}

/// One observation of the supervisor's process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShellFact {
    /// The configuration hash `service`'s live process reports (None: it reports none: it
    /// never did, or its process is gone). The supervisor reports its own at start.
    ConfigurationReport {
        service: ServiceId,
        hash: Option<ConfigHash>,
    },
    /// The pid of a process publishing on `topic` that is not the stack's own process of the
    /// topic's role (None: there is none now). Its samples are dropped before they reach the
    /// core; the identity itself is judged from /proc by the process.
    ForeignPublisher {
        topic: WatchedTopic,
        pid: Option<u32>,
    },
    /// The state file was written (`ok`) or could not be.
    StateWrite { ok: bool },
    /// Every client slot of `route`'s service is taken (`exhausted`), or one is free again.
    ClientsExhausted {
        route: RequestRoute,
        exhausted: bool,
    },
}

impl ShellFact {
    /// Its record (the fields of a `SUPERVISOR_INPUT` event).
    pub fn to_input(&self) -> SupervisorInput {
        match *self {
            Self::ConfigurationReport { service, hash } => SupervisorInput {
                kind: supervisor_input_kind::CONFIGURATION_REPORT,
                subject: service.as_u32(),
                present: hash.is_some(),
                pid: 0,
                hash: hash.unwrap_or_default(),
            },
            Self::ForeignPublisher { topic, pid } => SupervisorInput {
                kind: supervisor_input_kind::FOREIGN_PUBLISHER,
                subject: topic.index() as u32,
                present: pid.is_some(),
                pid: pid.unwrap_or(0),
                hash: [0; CONFIG_HASH_BYTES],
            },
            Self::StateWrite { ok } => SupervisorInput {
                kind: supervisor_input_kind::STATE_WRITE,
                subject: 0,
                present: ok,
                pid: 0,
                hash: [0; CONFIG_HASH_BYTES],
            },
            Self::ClientsExhausted { route, exhausted } => SupervisorInput {
                kind: supervisor_input_kind::CLIENTS_EXHAUSTED,
                subject: route.index() as u32,
                present: exhausted,
                pid: 0,
                hash: [0; CONFIG_HASH_BYTES],
            },
        }
    }

    /// The fact a record holds, if it is one this core knows.
    pub fn from_input(input: &SupervisorInput) -> Option<ShellFact> {
        match input.kind {
            supervisor_input_kind::CONFIGURATION_REPORT => Some(Self::ConfigurationReport {
                service: ServiceId::try_from(input.subject).ok()?,
                hash: input.present.then_some(input.hash),
            }),
            supervisor_input_kind::FOREIGN_PUBLISHER => Some(Self::ForeignPublisher {
                topic: *WatchedTopic::ALL.get(input.subject as usize)?,
                pid: input.present.then_some(input.pid),
            }),
            supervisor_input_kind::STATE_WRITE => Some(Self::StateWrite { ok: input.present }),
            supervisor_input_kind::CLIENTS_EXHAUSTED => Some(Self::ClientsExhausted {
                route: *RequestRoute::ALL.get(input.subject as usize)?,
                exhausted: input.present,
            }),
            _ => None,
        }
    }
}

/// What the core knows from the facts so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct ShellKnowledge {
    /// The newest configuration hash per service ([`ServiceId`] as index).
    reports: [Option<ConfigHash>; ipc_types::SERVICE_COUNT],
    /// The foreign publisher per watched topic.
    foreign: [Option<u32>; 4],
    /// A state write failed since the process started.
    state_write_failed: bool,
    /// Per [`RequestRoute`]: every client slot taken.
    clients_exhausted: [bool; 2],
}

impl ShellKnowledge {
    /// Takes `fact`; true if it changed what is known (the process records only those).
    pub(crate) fn observe(&mut self, fact: &ShellFact) -> bool {
        match *fact {
            ShellFact::ConfigurationReport { service, hash } => {
                match self.reports.get_mut(service.as_u32() as usize) {
                    Some(slot) if *slot != hash => {
                        *slot = hash;
                        true
                    }
                    _ => false,
                }
            }
            ShellFact::ForeignPublisher { topic, pid } => {
                let slot = &mut self.foreign[topic.index()];
                let changed = *slot != pid;
                *slot = pid;
                changed
            }
            // A failed write is remembered until the process restarts: after it, a restart
            // after a kill would not know that the relay was closed. A later success does not
            // undo that.
            ShellFact::StateWrite { ok } => {
                let changed = !ok && !self.state_write_failed;
                self.state_write_failed |= !ok;
                changed
            }
            ShellFact::ClientsExhausted { route, exhausted } => {
                let slot = &mut self.clients_exhausted[route.index()];
                let changed = *slot != exhausted;
                *slot = exhausted;
                changed
            }
        }
    }

    /// Some request service of the supervisor has no free client slot.
    pub(crate) fn clients_exhausted(&self) -> bool {
        self.clients_exhausted.iter().any(|e| *e)
    }

    /// The first service (in [`ServiceId`] order) whose reported configuration differs from
    /// the supervisor's own; while the supervisor's own is not known, every reporting service
    /// differs (nothing can be vouched for).
    pub(crate) fn configuration_mismatch(&self) -> Option<ServiceId> {
        let own = self.reports[ServiceId::Supervisor.as_u32() as usize];
        self.reports
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != ServiceId::Supervisor.as_u32() as usize)
            .find(|(_, hash)| hash.is_some() && (own.is_none() || **hash != own))
            .and_then(|(i, _)| ServiceId::try_from(i as u32).ok())
    }

    /// The pid of the first foreign publisher, in [`WatchedTopic::ALL`] order.
    pub(crate) fn foreign_publisher(&self) -> Option<u32> {
        self.foreign.iter().find_map(|p| *p)
    }

    /// A state write failed since the process started.
    pub(crate) fn state_write_failed(&self) -> bool {
        self.state_write_failed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OWN: ConfigHash = [1; CONFIG_HASH_BYTES];
    const OTHER: ConfigHash = [2; CONFIG_HASH_BYTES];

    fn report(service: ServiceId, hash: Option<ConfigHash>) -> ShellFact {
        ShellFact::ConfigurationReport { service, hash }
    }

    #[test]
    fn a_service_with_another_configuration_is_named_until_it_reports_the_same_or_is_gone() {
        let mut k = ShellKnowledge::default();
        assert!(k.observe(&report(ServiceId::Supervisor, Some(OWN))));
        assert!(k.observe(&report(ServiceId::Io, Some(OWN))));
        assert_eq!(k.configuration_mismatch(), None);
        assert!(k.observe(&report(ServiceId::Controller, Some(OTHER))));
        assert!(k.observe(&report(ServiceId::Estimator, Some(OTHER))));
        // The first in service order is named.
        let first = [ServiceId::Estimator, ServiceId::Controller]
            .into_iter()
            .min_by_key(|s| s.as_u32());
        assert_eq!(k.configuration_mismatch(), first);
        assert!(
            !k.observe(&report(ServiceId::Controller, Some(OTHER))),
            "no change"
        );
        k.observe(&report(ServiceId::Estimator, None));
        assert_eq!(k.configuration_mismatch(), Some(ServiceId::Controller));
        k.observe(&report(ServiceId::Controller, Some(OWN)));
        assert_eq!(k.configuration_mismatch(), None);
    }

    #[test]
    fn without_its_own_configuration_the_supervisor_vouches_for_no_service() {
        let mut k = ShellKnowledge::default();
        assert_eq!(k.configuration_mismatch(), None, "nobody reported");
        k.observe(&report(ServiceId::Io, Some(OWN)));
        assert_eq!(k.configuration_mismatch(), Some(ServiceId::Io));
    }

    #[test]
    fn the_first_foreign_publisher_counts_until_every_one_is_gone() {
        let mut k = ShellKnowledge::default();
        let foreign = |topic, pid| ShellFact::ForeignPublisher { topic, pid };
        assert!(k.observe(&foreign(WatchedTopic::Command, Some(9))));
        assert!(k.observe(&foreign(WatchedTopic::Raw, Some(7))));
        assert_eq!(k.foreign_publisher(), Some(7));
        assert!(!k.observe(&foreign(WatchedTopic::Raw, Some(7))));
        k.observe(&foreign(WatchedTopic::Raw, None));
        assert_eq!(k.foreign_publisher(), Some(9));
        k.observe(&foreign(WatchedTopic::Command, None));
        assert_eq!(k.foreign_publisher(), None);
    }

    #[test]
    fn a_failed_state_write_is_remembered_and_recorded_once() {
        let mut k = ShellKnowledge::default();
        assert!(!k.observe(&ShellFact::StateWrite { ok: true }));
        assert!(k.observe(&ShellFact::StateWrite { ok: false }));
        assert!(!k.observe(&ShellFact::StateWrite { ok: false }));
        assert!(!k.observe(&ShellFact::StateWrite { ok: true }));
        assert!(k.state_write_failed());
    }

    #[test]
    fn exhausted_clients_count_while_any_route_is_exhausted() {
        let mut k = ShellKnowledge::default();
        let fact = |route, exhausted| ShellFact::ClientsExhausted { route, exhausted };
        assert!(!k.observe(&fact(RequestRoute::Stop, false)), "no change");
        assert!(k.observe(&fact(RequestRoute::Stop, true)));
        assert!(k.observe(&fact(RequestRoute::Operator, true)));
        assert!(k.clients_exhausted());
        k.observe(&fact(RequestRoute::Stop, false));
        assert!(k.clients_exhausted());
        k.observe(&fact(RequestRoute::Operator, false));
        assert!(!k.clients_exhausted());
    }

    #[test]
    fn every_fact_survives_its_record() {
        let facts = [
            report(ServiceId::Controller, Some(OTHER)),
            report(ServiceId::Io, None),
            ShellFact::ForeignPublisher {
                topic: WatchedTopic::Clock,
                pid: Some(4242),
            },
            ShellFact::ForeignPublisher {
                topic: WatchedTopic::Command,
                pid: None,
            },
            ShellFact::StateWrite { ok: false },
            ShellFact::StateWrite { ok: true },
            ShellFact::ClientsExhausted {
                route: RequestRoute::Stop,
                exhausted: true,
            },
            ShellFact::ClientsExhausted {
                route: RequestRoute::Operator,
                exhausted: false,
            },
        ];
        for fact in facts {
            assert_eq!(ShellFact::from_input(&fact.to_input()), Some(fact));
        }
        let unknown = SupervisorInput {
            kind: 99,
            ..SupervisorInput::default()
        };
        assert_eq!(ShellFact::from_input(&unknown), None);
    }
}
