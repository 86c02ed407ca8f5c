//! The port traits the stages of the threaded and the socket variant talk through, shaped like
//! `service_common`'s `Sender`/`Receiver` (send; wait, then drain), so that one stage function
//! runs unchanged over crossbeam channels, over Unix sockets, and (for the latency observer)
//! over iceoryx2.

use std::time::Duration;

use anyhow::Result;
use ipc_types::topics::Topic;

use crate::wire::Wire;

/// A sample type that can travel over every transport of the benchmark.
pub trait Payload: Copy + Send + 'static + Wire {}
impl<T: Copy + Send + 'static + Wire> Payload for T {}

/// The receiving end of one topic for one consumer.
pub trait RxPort<T: Copy> {
    /// Waits up to `timeout` for a sample; true if one is ready to drain.
    fn wait(&self, timeout: Duration) -> Result<bool>;
    /// Calls `f` with every sample received since the last call, oldest first.
    fn drain(&self, f: impl FnMut(&T)) -> Result<usize>;
    /// Drains and returns the newest sample, if any arrived.
    fn latest(&self) -> Result<Option<T>> {
        let mut newest = None;
        self.drain(|v| newest = Some(*v))?;
        Ok(newest)
    }
}

/// The sending end of one topic, delivering to every consumer. Never blocks on a slow or
/// stopped consumer (the stack's publishers never do either).
pub trait TxPort<T> {
    fn send(&self, value: &T) -> Result<()>;
}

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

    /// Samples a subscriber may hold: the control-path buffer of the real stack, and the
    /// recorder-sized buffer for the observer and the driver.
    pub fn buffer(self, subscriber: Role) -> usize {
        match subscriber {
            Role::Observer | Role::Driver => ipc_types::topics::RECORDER_BUFFER,
            _ => ipc_types::topics::CONTROL_BUFFER,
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

/// The real stack's receiver as a port, for the observer of variant (a).
#[derive(Debug)]
pub struct IceoryxRx<T: Topic>(pub service_common::Receiver<T>);

impl<T: Topic> RxPort<T::Payload> for IceoryxRx<T> {
    fn wait(&self, timeout: Duration) -> Result<bool> {
        self.0.wait(timeout)
    }
    fn drain(&self, f: impl FnMut(&T::Payload)) -> Result<usize> {
        self.0.drain(f)
    }
}
