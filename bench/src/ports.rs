//! The transports of the threaded and the socket variant: each is a set of port types that
//! implement the services' own port traits (`cycle::RxPort`, `cycle::TxPort`), so that the
//! services' loops run over in-process queues and Unix sockets as they run over iceoryx2.

use anyhow::Result;

pub use cycle::{RxPort, TxPort};

use crate::wire::Wire;

/// A sample type that can travel over every transport of the benchmark.
pub trait Payload: Copy + Send + 'static + Wire {}
impl<T: Copy + Send + 'static + Wire> Payload for T {}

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
    /// The five stages, in the order the variants start them.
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

    /// Who subscribes, exactly as in the real stack (ARCHITECTURE.md's data flow), plus the
    /// observer on io's amplifier output and the driver on the safety status (the real stack's
    /// benchmark run has the same two extra subscribers).
    pub fn subscribers(self) -> &'static [Role] {
        match self {
            TopicId::Hw => &[Role::Io],
            TopicId::Clock => &[Role::Supervisor],
            TopicId::Raw => &[Role::Estimator, Role::Supervisor],
            TopicId::Estimate => &[Role::Controller, Role::Supervisor],
            TopicId::Command => &[Role::Io, Role::Supervisor],
            TopicId::Status => &[Role::Io, Role::Controller, Role::Driver],
            TopicId::SafetyOut => &[Role::SimPlant],
            TopicId::Amp => &[Role::SimPlant, Role::Observer],
        }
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
        let mut roles = self.subscribers().to_vec();
        if taps && Self::CHAIN.contains(&self) {
            roles.push(Role::Observer);
        }
        roles
    }

    /// Samples a subscriber may hold: the control-path buffer of the real stack, and the
    /// recorder-sized buffer for the observer and the driver.
    pub fn buffer(self, subscriber: Role) -> usize {
        match subscriber {
            Role::Observer | Role::Driver => ipc_topics::topics::RECORDER_BUFFER,
            _ => ipc_topics::topics::CONTROL_BUFFER,
        }
    }
}

/// Creates the ports of a variant.
pub trait Net {
    type X: Transport;
    fn rx<T: Payload>(
        &mut self,
        topic: TopicId,
        role: Role,
    ) -> Result<<Self::X as Transport>::Rx<T>>;
    fn tx<T: Payload>(&mut self, topic: TopicId) -> Result<<Self::X as Transport>::Tx<T>>;
}
