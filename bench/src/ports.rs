//! The transports of the threaded and the socket variant: each is a set of port types that
//! implement the services' own port traits (`cycle::RxPort`, `cycle::TxPort`), so that the
//! services' loops run over in-process queues and Unix sockets as they run over iceoryx2.
//!
//! Their graph is the stack's topology (`ipc_topics::topology`): the cycle stages and the
//! topics between them, who subscribes with which buffer; a stage's port that the topology
//! does not declare is refused when it is opened ([`Net::rx`], [`Net::tx`]).

use anyhow::{Result, bail};
use ipc_topics::topology::{self, STAGES, Subscription, TopicEntry};
use ipc_types::WireType;

pub use cycle::{RxPort, TxPort};

use crate::wire::Wire;

/// A sample type that can travel over every transport of the benchmark.
pub trait Payload: Copy + Send + 'static + Wire + WireType {}
impl<T: Copy + Send + 'static + Wire + WireType> Payload for T {}

/// A transport: the port types of one variant.
pub trait Transport: std::fmt::Debug {
    type Tx<T: Payload>: TxPort<T> + Send + std::fmt::Debug;
    type Rx<T: Payload>: RxPort<T> + Send + std::fmt::Debug;
}

/// The topics of the cycle, as the stages of the in-house variants use them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TopicId {
    Hw,
    Clock,
    Raw,
    Estimate,
    Command,
    Status,
    SafetyOut,
    Amp,
}

/// The parts of a variant that own ports: the five stages, the latency observer (standing in
/// for the amplifier's receipt of io's write) and the driver (the operator's status display).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    SimPlant,
    Io,
    Estimator,
    Controller,
    Supervisor,
    Observer,
    Driver,
}

impl Role {
    /// The topology's cycle stages ([`topology::Stage::cycle`]), in the order the variants
    /// start them.
    pub const STAGES: [Role; 5] = [
        Role::SimPlant,
        Role::Supervisor,
        Role::Io,
        Role::Estimator,
        Role::Controller,
    ];

    /// The service name (`[realtime]` priorities and reports use it).
    pub fn name(self) -> &'static str {
        match self {
            Role::SimPlant => "sim_plant",
            Role::Io => "io",
            Role::Estimator => "estimator",
            Role::Controller => "controller",
            Role::Supervisor => "supervisor",
            Role::Observer => "observer",
            Role::Driver => "driver",
        }
    }

    pub fn from_name(name: &str) -> Option<Role> {
        [
            Role::SimPlant,
            Role::Io,
            Role::Estimator,
            Role::Controller,
            Role::Supervisor,
            Role::Observer,
            Role::Driver,
        ]
        .into_iter()
        .find(|r| r.name() == name)
    }
}

impl TopicId {
    pub fn name(self) -> &'static str {
        match self {
            TopicId::Hw => "hw",
            TopicId::Clock => "clock",
            TopicId::Raw => "raw",
            TopicId::Estimate => "estimate",
            TopicId::Command => "command",
            TopicId::Status => "status",
            TopicId::SafetyOut => "safety_out",
            TopicId::Amp => "amp",
        }
    }

    /// Every topic of the graph.
    pub const ALL: [TopicId; 8] = [
        TopicId::Hw,
        TopicId::Clock,
        TopicId::Raw,
        TopicId::Estimate,
        TopicId::Command,
        TopicId::Status,
        TopicId::SafetyOut,
        TopicId::Amp,
    ];

    /// The topic of the stack this is.
    pub fn topic(self) -> TopicEntry {
        use ipc_topics::topics::*;
        let name = match self {
            TopicId::Hw => HwSensorsTopic::NAME,
            TopicId::Clock => ClockTopic::NAME,
            TopicId::Raw => RawTopic::NAME,
            TopicId::Estimate => EstimateTopic::NAME,
            TopicId::Command => CommandTopic::NAME,
            TopicId::Status => SafetyStatusTopic::NAME,
            TopicId::SafetyOut => SafetyOutputsTopic::NAME,
            TopicId::Amp => AmpOutputsTopic::NAME,
        };
        *topology::TOPICS
            .iter()
            .find(|t| t.name == name)
            .expect("every topic of the graph is in the topology")
    }

    /// The cycle stages' subscriptions to the topic, as the topology declares them.
    fn stage_subscriptions(self) -> Vec<(Role, Subscription)> {
        topology::subscribers(STAGES, self.topic().name)
            .into_iter()
            .filter_map(|(name, sub)| {
                Role::from_name(name)
                    .filter(|r| Role::STAGES.contains(r))
                    .map(|r| (r, sub))
            })
            .collect()
    }

    /// Who subscribes: the cycle stages the topology names, plus the observer on io's
    /// amplifier output and the driver on the safety status (the real stack's benchmark run
    /// has the same two extra subscribers).
    pub fn subscribers(self) -> Vec<Role> {
        let mut roles: Vec<Role> = self.stage_subscriptions().iter().map(|(r, _)| *r).collect();
        match self {
            TopicId::Amp => roles.push(Role::Observer),
            TopicId::Status => roles.push(Role::Driver),
            _ => {}
        }
        roles
    }

    /// The topics of the chain before io's output, which the observer taps for the per-hop
    /// breakdown.
    pub const CHAIN: [TopicId; 4] = [
        TopicId::Hw,
        TopicId::Raw,
        TopicId::Estimate,
        TopicId::Command,
    ];

    /// [`Self::subscribers`], and with `taps` the observer on every topic of [`Self::CHAIN`]
    /// (last: the stages are delivered to first).
    pub fn subscribers_with(self, taps: bool) -> Vec<Role> {
        let mut roles = self.subscribers();
        if taps && Self::CHAIN.contains(&self) {
            roles.push(Role::Observer);
        }
        roles
    }

    /// Samples a subscriber may hold: the topology's buffer for a stage, the recorder-sized
    /// buffer for the observer and the driver.
    pub fn buffer(self, subscriber: Role) -> usize {
        self.stage_subscriptions()
            .iter()
            .find(|(r, _)| *r == subscriber)
            .map_or(ipc_topics::topics::RECORDER_BUFFER, |(_, sub)| sub.buffer)
    }

    /// Refuses payload `T` on a topic of another wire type.
    fn check_payload<T: Payload>(self) -> Result<()> {
        let wire = self.topic().wire;
        if T::TYPE_NAME != wire {
            bail!("{} carries {wire}, not {}", self.topic().name, T::TYPE_NAME);
        }
        Ok(())
    }
}

/// Creates the ports of a variant.
pub trait Net {
    type X: Transport;

    /// `role`'s subscriber of `topic`: refused unless the topology (or, for the observer and
    /// the driver, [`TopicId::subscribers_with`]) has it subscribe, with `topic`'s payload.
    fn rx<T: Payload>(
        &mut self,
        topic: TopicId,
        role: Role,
    ) -> Result<<Self::X as Transport>::Rx<T>> {
        topic.check_payload::<T>()?;
        if !topic.subscribers_with(true).contains(&role) {
            bail!(
                "{} does not subscribe to {}",
                role.name(),
                topic.topic().name
            );
        }
        self.open_rx(topic, role)
    }

    /// `role`'s publisher of `topic`: refused unless the topology has it publish there.
    fn tx<T: Payload>(
        &mut self,
        topic: TopicId,
        role: Role,
    ) -> Result<<Self::X as Transport>::Tx<T>> {
        topic.check_payload::<T>()?;
        let declared = topology::stage(STAGES, role.name())
            .is_some_and(|s| s.publishes_topic(topic.topic().name));
        if !declared {
            bail!("{} does not publish on {}", role.name(), topic.topic().name);
        }
        self.open_tx(topic)
    }

    /// The transport's subscriber, unchecked.
    fn open_rx<T: Payload>(
        &mut self,
        topic: TopicId,
        role: Role,
    ) -> Result<<Self::X as Transport>::Rx<T>>;
    /// The transport's publisher, unchecked.
    fn open_tx<T: Payload>(&mut self, topic: TopicId) -> Result<<Self::X as Transport>::Tx<T>>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_graph_is_the_topologys_cycle_stages_and_the_topics_between_them() {
        let mut stages: Vec<_> = Role::STAGES.iter().map(|r| r.name()).collect();
        let mut declared: Vec<_> = STAGES.iter().filter(|s| s.cycle).map(|s| s.name).collect();
        stages.sort_unstable();
        declared.sort_unstable();
        assert_eq!(stages, declared);
        let mut topics: Vec<_> = TopicId::ALL.iter().map(|t| t.topic().name).collect();
        let mut between: Vec<_> = topology::cycle_topics(STAGES)
            .iter()
            .map(|t| t.name)
            .collect();
        topics.sort_unstable();
        between.sort_unstable();
        assert_eq!(topics, between);
    }

    #[test]
    fn subscribers_and_buffers_are_the_topologys() {
        assert_eq!(TopicId::Command.subscribers(), [Role::Io, Role::Supervisor]);
        assert_eq!(
            TopicId::Status.subscribers(),
            [Role::Io, Role::Controller, Role::Driver]
        );
        assert_eq!(TopicId::Amp.subscribers(), [Role::SimPlant, Role::Observer]);
        assert_eq!(
            TopicId::Raw.buffer(Role::Estimator),
            ipc_topics::topics::CONTROL_BUFFER
        );
        assert_eq!(
            TopicId::Raw.buffer(Role::Observer),
            ipc_topics::topics::RECORDER_BUFFER
        );
    }
}
