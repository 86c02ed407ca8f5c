//! The stack's `[realtime]` policy for threads of the benchmark (variant (b)'s stages, the
//! observers): applied with `service_common::realtime::apply` — the very function the services
//! call — on the spawning thread, inherited by the new thread, then undone on the spawner.

use exo_config::StackConfig;
use iceoryx2_bb_posix::process::Process;
use iceoryx2_bb_posix::scheduler::Scheduler;
use iceoryx2_bb_posix::thread::{ThreadHandle, ThreadProperties};
use service_common::realtime;

/// Runs `spawn` with the calling thread under `service`'s real-time policy and CPU placement,
/// so that the thread it starts inherits both; afterwards the caller returns to default
/// scheduling and to the CPUs it had. Returns
/// what `spawn` returned and the setup's report. Call it from the main thread (the
/// process-level call acts on the thread whose id is the pid).
pub fn with_policy_of<T>(
    service: &str,
    config: &StackConfig,
    spawn: impl FnOnce() -> T,
) -> (T, String) {
    let cpus_before = ThreadHandle::from_self().get_affinity().ok();
    let report = realtime::apply(service, config).to_string();
    let spawned = spawn();
    // Back to default scheduling (a no-op where nothing was applied or it is not permitted).
    let _ = Process::from_self().set_scheduler(Scheduler::Other);
    if let Some(cpus) = cpus_before {
        let _ = ThreadHandle::from_self().set_affinity(&cpus);
    }
    (spawned, report)
}
