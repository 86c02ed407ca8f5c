//! The stack's iceoryx2 service type: iceoryx2's `ipc::Service` in every part but the event,
//! whose wake-up is a futex word in shared memory ([`futex_event`]) instead of a Unix datagram
//! socket.
//!
//! Why: on the control path waking the next stage is the whole cost of a hop, and the socket
//! event spends four `fcntl`s, a `setsockopt` and a `recvfrom` around every wait; its
//! `SO_RCVTIMEO` timeout is kept in scheduler ticks (4 ms on a 250 Hz kernel), too coarse for
//! a 0.9-period output deadline. The futex needs one `FUTEX_WAIT` per wait and at most one
//! `FUTEX_WAKE` per notification, and its timeout is a high-resolution timer.
//!
//! What it costs: a listener of this type has no file descriptor, so it cannot be attached to
//! an iceoryx2 `WaitSet` (the stack uses none: each process waits on one input at a time).
//! Every process that opens the stack's services must use this type, the tools included: a
//! process of iceoryx2's own `ipc::Service` would not wake a listener of this one.

use std::fmt::Debug;

use iceoryx2::service::internal::ServiceInternal;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_lock_free::mpmc::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_cal::event::trigger::State;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::{
    arc_sync_policy, bag, dynamic_storage, hash, monitoring, reactor, resizable_shared_memory,
    serialize, shared_memory, static_storage, zero_copy_connection,
};

pub mod futex;
pub mod futex_event;
pub mod parent_death;
pub mod wire;

pub use wire::Wire;

use futex_event::{FutexEvent, FutexMgmt};

/// The event of the stack's services: iceoryx2's counting bit set in a POSIX shared-memory
/// segment per listener (as in `ipc::Service`), woken through a futex in that segment.
pub type Event = FutexEvent<
    RelocatableCountingBitSet,
    dynamic_storage::posix_shared_memory::Storage<State<RelocatableCountingBitSet, FutexMgmt>>,
>;

/// The iceoryx2 service type of every exo process and tool (`Node<ipc_service::Service>`).
#[derive(Debug, Clone)]
pub struct Service {}

impl iceoryx2::service::Service for Service {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = Event;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

/// iceoryx2's internal hooks (service removal) with their default implementations, as
/// `ipc::Service` has them.
impl ServiceInternal<Service> for Service {}
