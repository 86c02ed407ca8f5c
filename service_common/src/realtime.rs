//! Real-time setup of a cycle process: locked memory, SCHED_FIFO at the configured priority, a
//! pre-faulted stack and (io) the machine's CPU idle latency request, applied where
//! the process is permitted to, never in lockstep; then what
//! the kernel reports as in effect, for the log (once) and for `exoctl status` (as
//! [`ServiceInfo`]).
//!
//! The kernel's word is what counts: after the setup the process reads its own policy,
//! priority, locked memory, limits and CPUs back from `/proc/self` (std file reads, no unsafe),
//! so a unit file's `CPUSchedulingPolicy=` or `CPUAffinity=` shows up as it really is.

use std::io::Write;
use std::sync::Mutex;

use exo_config::{RealtimeConfig, StackConfig, Timing};
use iceoryx2_bb_posix::memory_lock::{LockMode, MemoryLock, MemoryLockAllError};
use iceoryx2_bb_posix::process::{Process, ProcessGetSchedulerError, ProcessSetSchedulerError};
use iceoryx2_bb_posix::scheduler::Scheduler;
use iceoryx2_bb_posix::thread::{ThreadHandle, ThreadProperties};
use ipc_types::ServiceId;
use ipc_types::service_info::{RealtimeNote, ServiceInfo, TimingMode, rt_bits};

/// Bytes of stack touched at start: far more than any cycle path uses (the cores keep their
/// state in fixed-size arrays), far less than the 8 MiB default stack.
pub const STACK_PREFAULT_BYTES: usize = 256 * 1024;

/// The kernel's PM QoS CPU latency interface: a request holds while its file stays open.
pub const CPU_LATENCY_DEVICE: &str = "/dev/cpu_dma_latency";

/// This process's CPU latency request, open for as long as the process runs (or until
/// [`release_cpu_latency`]).
static CPU_LATENCY_REQUEST: Mutex<Option<std::fs::File>> = Mutex::new(None);

use crate::procfs::policy::SCHED_FIFO;
/// Capability bits in `/proc/<pid>/status` `CapEff:`.
const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// What the process looks like to the kernel, read from `/proc/self`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProcessState {
    /// Scheduling policy number (0 SCHED_OTHER, 1 SCHED_FIFO, 2 SCHED_RR, ...).
    pub policy: u32,
    /// Real-time priority (1..99), 0 under a non-real-time policy.
    pub rt_priority: u32,
    /// Locked memory, KiB (VmLck).
    pub locked_kib: u64,
    /// Effective capabilities (CapEff).
    pub capabilities: u64,
    /// CPUs the process may run on (Cpus_allowed_list), bit per CPU 0..63.
    pub cpus_allowed: u64,
    /// Soft RLIMIT_RTPRIO.
    pub rtprio_limit: u64,
    /// Soft RLIMIT_MEMLOCK in KiB, `None` for unlimited.
    pub memlock_limit_kib: Option<u64>,
}

impl ProcessState {
    /// Reads this process's state. Fields that cannot be read stay 0 (a report that claims
    /// less than is true is the safe direction).
    pub fn of_self() -> Self {
        use crate::procfs::{self, Limit, Task};
        let mut state = Self::default();
        if let Ok(stat) = procfs::stat(Task::Own) {
            state.policy = stat.policy;
            state.rt_priority = stat.rt_priority;
        }
        if let Ok(status) = procfs::status(Task::Own) {
            state.locked_kib = status.locked_kib().unwrap_or(0);
            state.capabilities = status.effective_capabilities().unwrap_or(0);
            state.cpus_allowed = status.cpus_allowed().unwrap_or(0);
        }
        if let Ok(limits) = procfs::limits(Task::Own) {
            state.rtprio_limit = match limits.soft("Max realtime priority") {
                Some(Limit::Value(v)) => v,
                _ => 0,
            };
            state.memlock_limit_kib = match limits.soft("Max locked memory") {
                Some(Limit::Value(bytes)) => Some(bytes / 1024),
                Some(Limit::Unlimited) => None,
                None => Some(0),
            };
        }
        state
    }

    fn has_capability(&self, bit: u32) -> bool {
        self.capabilities & (1 << bit) != 0
    }

    /// True if SCHED_FIFO is the policy in effect.
    pub fn is_fifo(&self) -> bool {
        self.policy == SCHED_FIFO
    }
}

/// The CPUs online (`/sys/devices/system/cpu/online`), bit per CPU 0..63; 0 if unknown.
pub fn cpus_online() -> u64 {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .map(|s| cpu_list_mask(&s))
        .unwrap_or(0)
}

pub use crate::procfs::cpu_list_mask;

/// A bit mask of CPUs as a list (`0-1,3`).
pub fn cpu_mask_list(mask: u64) -> String {
    let mut parts = Vec::new();
    let mut cpu = 0;
    while cpu < 64 {
        if mask & (1 << cpu) == 0 {
            cpu += 1;
            continue;
        }
        let start = cpu;
        while cpu < 64 && mask & (1 << cpu) != 0 {
            cpu += 1;
        }
        parts.push(if cpu - 1 == start {
            format!("{start}")
        } else {
            format!("{start}-{}", cpu - 1)
        });
    }
    parts.join(",")
}

/// What the real-time setup asked for and achieved, as the kernel reports it afterwards.
#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeReport {
    /// [`rt_bits`] the configuration asked for.
    pub requested: u32,
    /// [`rt_bits`] in effect.
    pub in_effect: u32,
    pub fifo_priority_requested: u32,
    pub state: ProcessState,
    pub cpus_online: u64,
    pub scheduling: RealtimeNote,
    pub memory_lock: RealtimeNote,
    pub stack_prefault: RealtimeNote,
    pub affinity: RealtimeNote,
    /// The CPU idle latency request, and the latency asked for (µs).
    pub cpu_latency: RealtimeNote,
    pub cpu_latency_us: Option<u64>,
    /// Why something was refused, in the kernel's words (for the log).
    pub details: Vec<String>,
    /// How the deployment keeps time (`StackConfig::timing`): what decided whether any of
    /// this was applied.
    pub timing: Timing,
}

impl RealtimeReport {
    /// True if everything requested is in effect.
    pub fn complete(&self) -> bool {
        self.in_effect & self.requested == self.requested
    }

    /// The report as the [`ServiceInfo`] payload of `service` (header left to the publisher).
    pub fn service_info(&self, service: ServiceId) -> ServiceInfo {
        ServiceInfo {
            service: service.as_u32(),
            pid: std::process::id(),
            requested: self.requested,
            in_effect: self.in_effect,
            fifo_priority_requested: self.fifo_priority_requested,
            fifo_priority: if self.state.is_fifo() {
                self.state.rt_priority
            } else {
                0
            },
            scheduling_note: self.scheduling.as_u32(),
            memory_lock_note: self.memory_lock.as_u32(),
            stack_prefault_note: self.stack_prefault.as_u32(),
            affinity_note: self.affinity.as_u32(),
            cpu_latency_note: self.cpu_latency.as_u32(),
            rtprio_limit: self.state.rtprio_limit.min(u64::from(u32::MAX)) as u32,
            memlock_limit_kib: self.state.memlock_limit_kib.unwrap_or(u64::MAX),
            locked_kib: self.state.locked_kib,
            cpus_allowed: self.state.cpus_allowed,
            cpus_online: self.cpus_online,
            timing: match self.timing {
                Timing::RealTime => TimingMode::RealTime,
                Timing::Lockstep { .. } => TimingMode::Lockstep,
            }
            .as_u32(),
            lockstep_timeout_ms: self
                .timing
                .lockstep_timeout_ns()
                .map_or(0, |ns| u32::try_from(ns / 1_000_000).unwrap_or(u32::MAX)),
            ..ServiceInfo::zeroed()
        }
    }
}

impl std::fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.state.is_fifo() {
            write!(f, "SCHED_FIFO priority {}", self.state.rt_priority)?;
        } else {
            write!(f, "default scheduling")?;
        }
        if self.requested & rt_bits::FIFO != 0 && self.scheduling != RealtimeNote::Applied {
            write!(
                f,
                " (asked SCHED_FIFO {}: {})",
                self.fifo_priority_requested,
                self.scheduling.description()
            )?;
        }
        if self.in_effect & rt_bits::MEMORY_LOCK != 0 {
            write!(f, ", memory locked ({} KiB)", self.state.locked_kib)?;
        } else {
            write!(f, ", memory not locked")?;
            if self.requested & rt_bits::MEMORY_LOCK != 0 {
                write!(f, " ({})", self.memory_lock.description())?;
            }
        }
        if self.in_effect & rt_bits::STACK_PREFAULT != 0 {
            write!(f, ", stack pre-faulted")?;
        }
        write!(f, ", CPUs {}", cpu_mask_list(self.state.cpus_allowed))?;
        if self.in_effect & rt_bits::CPU_AFFINITY != 0 {
            write!(f, " of {}", cpu_mask_list(self.cpus_online))?;
        }
        if let Some(us) = self.cpu_latency_us {
            if self.in_effect & rt_bits::CPU_LATENCY != 0 {
                write!(f, ", CPU idle latency held at {us} us")?;
            } else if self.requested & rt_bits::CPU_LATENCY != 0 {
                write!(
                    f,
                    ", CPU idle latency not held (asked {us} us: {})",
                    self.cpu_latency.description()
                )?;
            }
        }
        if !self.details.is_empty() {
            write!(f, " [{}]", self.details.join("; "))?;
        }
        Ok(())
    }
}

/// Touches [`STACK_PREFAULT_BYTES`] of stack below the caller, so that those pages are mapped
/// (and, with memory locked, stay resident) before the first cycle.
#[inline(never)]
pub fn prefault_stack() {
    let mut block = [0u8; STACK_PREFAULT_BYTES];
    // One write per page is enough; black_box keeps the compiler from dropping the block.
    for i in (0..STACK_PREFAULT_BYTES).step_by(4096) {
        block[i] = 1;
    }
    std::hint::black_box(&mut block);
}

/// The iceoryx2-bb-posix priority (0..255 over the policy's range) that lands on Linux
/// priority `priority` (1..99), and its neighbours: the library's integer arithmetic rounds, so
/// the setup tries them in turn and keeps the one the kernel reports as `priority`.
fn posix_candidates(priority: u32) -> [u8; 3] {
    let k = f64::from(priority.clamp(1, 99) - 1);
    let s = (k * 255.0 / 98.0).ceil().clamp(0.0, 255.0) as u8;
    [s, s.saturating_add(1), s.saturating_sub(1)]
}

/// Why a scheduling call failed, as a note and a text.
fn set_error(e: ProcessSetSchedulerError) -> (RealtimeNote, String) {
    let note = match e {
        ProcessSetSchedulerError::InsufficientPermissions => RealtimeNote::PermissionDenied,
        _ => RealtimeNote::Failed,
    };
    (note, format!("SCHED_FIFO refused: {e:?}"))
}

fn priority_error(e: ProcessGetSchedulerError) -> (RealtimeNote, String) {
    let note = match e {
        ProcessGetSchedulerError::InsufficientPermissions => RealtimeNote::PermissionDenied,
        _ => RealtimeNote::Failed,
    };
    (note, format!("priority refused: {e:?}"))
}

/// Puts this process under SCHED_FIFO `priority`. Returns the note and, on failure, a text.
fn apply_fifo(priority: u32, before: &ProcessState) -> (RealtimeNote, Option<String>) {
    let mut me = Process::from_self();
    if before.is_fifo() && before.rt_priority == priority {
        return (RealtimeNote::Applied, None);
    }
    // Switching the policy starts at the lowest FIFO priority; a process already under
    // SCHED_FIFO (a unit's CPUSchedulingPolicy=) only changes the priority, so a refused raise
    // leaves the unit's priority in place rather than the lowest one.
    let switched = !before.is_fifo();
    if switched && let Err(e) = me.set_scheduler(Scheduler::Fifo) {
        let (note, text) = set_error(e);
        return (note, Some(text));
    }
    let mut last_error = None;
    for candidate in posix_candidates(priority) {
        match me.set_priority(candidate) {
            Ok(()) => {
                let now = ProcessState::of_self();
                if now.is_fifo() && now.rt_priority == priority {
                    return (RealtimeNote::Applied, None);
                }
            }
            Err(e) => {
                last_error = Some(priority_error(e));
                break;
            }
        }
    }
    match last_error {
        Some((note, text)) => {
            if switched {
                // Half-way (SCHED_FIFO at its lowest priority) is not what anyone configured.
                let _ = me.set_scheduler(Scheduler::Other);
            } else if let Some(c) = posix_candidates(before.rt_priority).first() {
                let _ = me.set_priority(*c);
            }
            (note, Some(text))
        }
        None => (
            RealtimeNote::NotAsRequested,
            Some(format!(
                "asked SCHED_FIFO {priority}, the kernel reports {}",
                ProcessState::of_self().rt_priority
            )),
        ),
    }
}

/// Locks all current and future memory. Only where locking is unlimited for this process
/// (CAP_IPC_LOCK or RLIMIT_MEMLOCK unlimited): with a finite limit every later mapping — the
/// shared memory of the ports, opened after this — would count against it and could fail.
fn apply_memory_lock(before: &ProcessState) -> (RealtimeNote, Option<String>) {
    if !before.has_capability(CAP_IPC_LOCK)
        && let Some(limit) = before.memlock_limit_kib
    {
        return (
            RealtimeNote::LimitTooLow,
            Some(format!(
                "memory not locked: RLIMIT_MEMLOCK is {limit} KiB and there is no CAP_IPC_LOCK \
                 (set LimitMEMLOCK=infinity)"
            )),
        );
    }
    let note = |e: MemoryLockAllError| match e {
        MemoryLockAllError::InsufficientPermissions => RealtimeNote::PermissionDenied,
        MemoryLockAllError::UnableToLock | MemoryLockAllError::WouldExceedMainMemory => {
            RealtimeNote::LimitTooLow
        }
        _ => RealtimeNote::Failed,
    };
    if let Err(e) = MemoryLock::lock_all(LockMode::LockAllPagesCurrentlyMapped) {
        return (note(e), Some(format!("memory lock refused: {e:?}")));
    }
    if let Err(e) = MemoryLock::lock_all(LockMode::LockAllPagesThatBecomeMapped) {
        MemoryLock::unlock_all();
        return (note(e), Some(format!("memory lock refused: {e:?}")));
    }
    (RealtimeNote::Applied, None)
}

/// Holds the machine's CPU idle latency at `us` for as long as this process runs: the
/// kernel keeps every CPU out of idle states that take longer to leave, while the request's
/// file is open. Needs write access to [`CPU_LATENCY_DEVICE`] (root, or the group the
/// deployment's udev rule gives it).
fn hold_cpu_latency(us: u64) -> (RealtimeNote, Option<String>) {
    let value = i32::try_from(us).unwrap_or(i32::MAX);
    let opened = std::fs::OpenOptions::new()
        .write(true)
        .open(CPU_LATENCY_DEVICE)
        .and_then(|mut file| file.write_all(&value.to_ne_bytes()).map(|()| file));
    match opened {
        Ok(file) => {
            *held_cpu_latency() = Some(file);
            (RealtimeNote::Applied, None)
        }
        Err(e) => {
            let note = match e.kind() {
                std::io::ErrorKind::PermissionDenied => RealtimeNote::PermissionDenied,
                std::io::ErrorKind::NotFound => RealtimeNote::Unavailable,
                _ => RealtimeNote::Failed,
            };
            (
                note,
                Some(format!(
                    "CPU idle latency not held at {us} us: {CPU_LATENCY_DEVICE}: {e} (the \
                     deployment's udev rule gives the exo group write access)"
                )),
            )
        }
    }
}

/// True if this process may make a CPU idle latency request (write access to
/// [`CPU_LATENCY_DEVICE`]).
pub fn can_request_cpu_latency() -> bool {
    std::fs::OpenOptions::new()
        .write(true)
        .open(CPU_LATENCY_DEVICE)
        .is_ok()
}

/// Ends this process's CPU idle latency request, if it holds one (the benchmark's in-process
/// stages, between runs; a service holds it until it exits).
pub fn release_cpu_latency() {
    *held_cpu_latency() = None;
}

/// This process's request, also after a panic while it was locked (the lock guards nothing
/// but the file's presence).
fn held_cpu_latency() -> std::sync::MutexGuard<'static, Option<std::fs::File>> {
    CPU_LATENCY_REQUEST
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Restricts this thread (and so every thread it starts) to `cpus`.
fn apply_placement(cpus: &[u32]) -> (RealtimeNote, Option<String>) {
    let ids: Vec<usize> = cpus.iter().map(|c| *c as usize).collect();
    match ThreadHandle::from_self().set_affinity(&ids) {
        Ok(()) => (RealtimeNote::Applied, None),
        Err(e) => (
            RealtimeNote::Failed,
            Some(format!("placement on CPUs {cpus:?} refused: {e:?}")),
        ),
    }
}

/// Applies `[realtime]` to this process (service `name`): in real-time operation
/// (`StackConfig::timing`: every hardware deployment, the simulated plant in `sim.mode =
/// "realtime"`), where permitted; in lockstep or where disabled, it leaves (or puts) the process under default
/// scheduling. Never fails: what could not be applied is in the report.
pub fn apply(name: &str, config: &StackConfig) -> RealtimeReport {
    let rt = &config.realtime;
    let priority = rt.priority_of(name).map(|p| p.min(99) as u32);
    let mut requested = 0;
    // Only the cycle processes (those with a priority) ask for anything: the recorder and
    // exoctl are off the control path.
    if rt.enabled && priority.is_some() {
        requested |= rt_bits::FIFO | rt_bits::STACK_PREFAULT;
        if rt.lock_memory {
            requested |= rt_bits::MEMORY_LOCK;
        }
    }
    let placement = rt.cpus.of(name).filter(|_| rt.enabled);
    if placement.is_some() {
        requested |= rt_bits::CPU_AFFINITY;
    }
    let cpu_latency_us = rt
        .cpu_latency_us
        .filter(|_| rt.enabled && priority.is_some() && RealtimeConfig::holds_cpu_latency(name));
    if cpu_latency_us.is_some() {
        requested |= rt_bits::CPU_LATENCY;
    }
    let timing = config.timing();
    let lockstep = !timing.is_real_time();
    let before = ProcessState::of_self();
    let mut details = Vec::new();
    let skipped = |bit: u32| {
        if lockstep && requested & bit != 0 {
            RealtimeNote::Lockstep
        } else {
            RealtimeNote::NotRequested
        }
    };
    let mut scheduling = skipped(rt_bits::FIFO);
    let mut memory_lock = skipped(rt_bits::MEMORY_LOCK);
    let mut stack_prefault = skipped(rt_bits::STACK_PREFAULT);
    let mut placed = skipped(rt_bits::CPU_AFFINITY);
    let mut cpu_latency = skipped(rt_bits::CPU_LATENCY);
    // First, before any other thread exists: every thread the process starts later inherits
    // the placement.
    if !lockstep && let Some(cpus) = placement {
        let (note, text) = apply_placement(cpus);
        placed = note;
        details.extend(text);
    }

    if lockstep || requested & rt_bits::FIFO == 0 {
        // A unit's CPUSchedulingPolicy=fifo must not survive into lockstep (flat-out processes
        // at real-time priority starve the machine) or a configuration that turned it off.
        if before.policy != 0 {
            let _ = Process::from_self().set_scheduler(Scheduler::Other);
        }
    } else if let Some(p) = priority {
        let (note, text) = apply_fifo(p, &before);
        scheduling = note;
        details.extend(text);
    }
    if !lockstep && requested & rt_bits::MEMORY_LOCK != 0 {
        let (note, text) = apply_memory_lock(&before);
        memory_lock = note;
        details.extend(text);
    }
    if !lockstep && requested & rt_bits::STACK_PREFAULT != 0 {
        prefault_stack();
        stack_prefault = RealtimeNote::Applied;
    }
    if !lockstep && let Some(us) = cpu_latency_us {
        let (note, text) = hold_cpu_latency(us);
        cpu_latency = note;
        details.extend(text);
    }

    let state = ProcessState::of_self();
    let online = cpus_online();
    if scheduling == RealtimeNote::PermissionDenied && !state.has_capability(CAP_SYS_NICE) {
        details.push(format!(
            "no CAP_SYS_NICE and RLIMIT_RTPRIO is {} (set LimitRTPRIO=)",
            state.rtprio_limit
        ));
    }
    let mut in_effect = 0;
    if state.is_fifo() {
        in_effect |= rt_bits::FIFO;
    }
    if memory_lock == RealtimeNote::Applied && state.locked_kib > 0 {
        in_effect |= rt_bits::MEMORY_LOCK;
    }
    if stack_prefault == RealtimeNote::Applied {
        in_effect |= rt_bits::STACK_PREFAULT;
    }
    if cpu_latency == RealtimeNote::Applied {
        in_effect |= rt_bits::CPU_LATENCY;
    }
    let restricted = online != 0 && state.cpus_allowed != 0 && state.cpus_allowed != online;
    if restricted {
        in_effect |= rt_bits::CPU_AFFINITY;
    }
    // Placed by the configuration, or restricted from outside (a unit's CPUAffinity=, taskset).
    let affinity = match placed {
        RealtimeNote::NotRequested if restricted => RealtimeNote::Applied,
        note => note,
    };
    RealtimeReport {
        requested,
        in_effect,
        fifo_priority_requested: if requested & rt_bits::FIFO != 0 {
            priority.unwrap_or(0)
        } else {
            0
        },
        state,
        cpus_online: online,
        scheduling,
        memory_lock,
        stack_prefault,
        affinity,
        cpu_latency,
        cpu_latency_us,
        details,
        timing,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_latency_request_holds_the_machine_at_most_at_its_value_until_released() {
        let (note, text) = hold_cpu_latency(7);
        if !can_request_cpu_latency() {
            // Not root here: refused, and the log line says what would give access.
            assert_eq!(note, RealtimeNote::PermissionDenied, "{text:?}");
            assert!(text.is_some_and(|t| t.contains(CPU_LATENCY_DEVICE)));
            return;
        }
        assert_eq!((note, text), (RealtimeNote::Applied, None));
        // Reading the device gives the machine's target: the smallest request held (another
        // test's stack may hold a smaller one).
        let mut bytes = [0u8; 4];
        std::io::Read::read_exact(
            &mut std::fs::File::open(CPU_LATENCY_DEVICE).expect("open"),
            &mut bytes,
        )
        .expect("read");
        assert!(i32::from_ne_bytes(bytes) <= 7);
        assert!(held_cpu_latency().is_some());
        release_cpu_latency();
        assert!(held_cpu_latency().is_none());
    }

    #[test]
    fn cpu_lists_and_masks_convert_both_ways() {
        assert_eq!(cpu_list_mask("0-3,6\n"), 0b100_1111);
        assert_eq!(cpu_list_mask("1"), 0b10);
        assert_eq!(cpu_list_mask(""), 0);
        assert_eq!(cpu_mask_list(0b100_1111), "0-3,6");
        assert_eq!(cpu_mask_list(0b10), "1");
        assert_eq!(cpu_mask_list(0), "");
    }

    #[test]
    fn the_own_state_comes_from_proc() {
        let own = ProcessState::of_self();
        assert_ne!(own.cpus_allowed, 0, "this process runs on some CPU");
    }

    #[test]
    fn the_priority_candidates_start_where_the_library_lands_on_the_linux_priority() {
        // iceoryx2-bb-posix maps 0..255 onto 1..99 as trunc(s * 98 / 255) + 1 (in f32).
        let lands = |s: u8| ((s as f32 / 255.0) * 98.0) as u32 + 1;
        for p in 1..=99 {
            assert_eq!(lands(posix_candidates(p)[0]), p, "priority {p}");
        }
    }

    #[test]
    fn lockstep_applies_nothing_and_says_why() {
        let mut config = StackConfig::default();
        config.sim.mode = exo_config::SimMode::Lockstep;
        config.sim.lockstep_timeout_ms = 40;
        let report = apply("io", &config);
        assert_eq!(
            report.requested,
            rt_bits::FIFO | rt_bits::MEMORY_LOCK | rt_bits::STACK_PREFAULT
        );
        assert_eq!(report.in_effect & !rt_bits::CPU_AFFINITY, 0);
        assert_eq!(report.scheduling, RealtimeNote::Lockstep);
        assert_eq!(report.memory_lock, RealtimeNote::Lockstep);
        assert!(!report.complete());
        let info = report.service_info(ServiceId::Io);
        assert_eq!(info.fifo_priority, 0);
        assert_eq!(info.fifo_priority_requested, 85);
        assert_eq!(
            ServiceInfo::note(info.scheduling_note),
            RealtimeNote::Lockstep
        );
        assert_eq!(info.timing_mode(), Some(TimingMode::Lockstep));
        assert_eq!(info.lockstep_timeout_ms, 40);
    }

    #[test]
    fn a_hardware_deployment_asks_for_real_time_whatever_sim_says() {
        // [sim]'s defaults say lockstep; the backend decides.
        let mut config = StackConfig::default();
        config.io.backend = exo_config::IoBackend::Ethercat;
        assert_eq!(config.sim.mode, exo_config::SimMode::Lockstep);
        let report = apply("estimator", &config);
        assert_eq!(report.timing, Timing::RealTime);
        assert_ne!(
            report.scheduling,
            RealtimeNote::Lockstep,
            "SCHED_FIFO was attempted"
        );
        assert_ne!(report.memory_lock, RealtimeNote::Lockstep);
        assert_eq!(report.stack_prefault, RealtimeNote::Applied);
        let info = report.service_info(ServiceId::Estimator);
        assert!(info.was_requested(rt_bits::FIFO | rt_bits::MEMORY_LOCK));
        assert_eq!(info.fifo_priority_requested, 80);
        assert_eq!(info.timing_mode(), Some(TimingMode::RealTime));
        assert_eq!(info.lockstep_timeout_ms, 0);
    }

    #[test]
    fn a_process_off_the_control_path_requests_nothing() {
        let report = apply("recorder", &StackConfig::default());
        assert_eq!(report.requested, 0);
        assert_eq!(report.scheduling, RealtimeNote::NotRequested);
    }

    #[test]
    fn a_disabled_section_requests_nothing() {
        let mut config = StackConfig::default();
        config.realtime.enabled = false;
        let report = apply("controller", &config);
        assert_eq!(report.requested, 0);
        assert!(report.complete());
        assert_eq!(report.scheduling, RealtimeNote::NotRequested);
        assert!(report.to_string().starts_with("default scheduling"));
    }
}
