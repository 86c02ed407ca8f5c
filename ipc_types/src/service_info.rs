//! What every service says about itself once it is ready: its process, and which real-time
//! settings it asked for, which took effect, and why not (for `exoctl status`, the recorder and
//! audits: "did this session run with locked memory and SCHED_FIFO?").
//!
//! One topic for all services, history 1 per publisher: a late subscriber receives the newest
//! [`ServiceInfo`] of every running service. A service publishes it once when it is ready (and
//! again should a setting change); nothing on the control path reads it.

use crate::codes::wire_enum;
use crate::{Header, ServiceId, UnknownCode};

/// Real-time settings, as bits of [`ServiceInfo::requested`] and [`ServiceInfo::in_effect`].
pub mod rt_bits {
    /// SCHED_FIFO at the configured priority (in effect: SCHED_FIFO at any priority; the
    /// priority itself is in [`super::ServiceInfo::fifo_priority`]).
    pub const FIFO: u32 = 1 << 0;
    /// All current and future memory locked (`mlockall`).
    pub const MEMORY_LOCK: u32 = 1 << 1;
    /// The stack was touched at start, so that the cycle path takes no page fault on it.
    pub const STACK_PREFAULT: u32 = 1 << 2;
    /// The process may run on a subset of the online CPUs only (systemd `CPUAffinity=`). Never
    /// requested by the configuration: the unit file sets it.
    pub const CPU_AFFINITY: u32 = 1 << 3;
    /// The machine's CPU idle latency request (`realtime.cpu_latency_us`) is held by this
    /// process.
    pub const CPU_LATENCY: u32 = 1 << 4;
}

wire_enum! {
    /// Why a real-time setting is, or is not, in effect.
    RealtimeNote {
        /// Asked for and in effect.
        Applied = 0 => "applied",
        /// Not asked for (`[realtime]` disables it, or the process is no cycle process).
        NotRequested = 1 => "not_requested",
        /// Never in lockstep: every process runs flat out there, and real-time priority would
        /// starve the machine.
        Lockstep = 2 => "lockstep",
        /// The kernel refused: no CAP_SYS_NICE / CAP_IPC_LOCK and the resource limit
        /// (RLIMIT_RTPRIO, RLIMIT_MEMLOCK) does not allow it.
        PermissionDenied = 3 => "permission_denied",
        /// The resource limit or the machine's memory is too small (RLIMIT_MEMLOCK).
        LimitTooLow = 4 => "limit_too_low",
        /// Applied, but the kernel reports something else (e.g. another priority).
        NotAsRequested = 5 => "not_as_requested",
        /// Any other error (the service's log says which).
        Failed = 6 => "failed",
        /// The kernel interface is missing or hidden from the process (a unit without access
        /// to the device; the service's log says which).
        Unavailable = 7 => "unavailable",
    }
}

wire_enum! {
    /// How the service keeps time ([`ServiceInfo::timing`]; 0, before a service says, decodes
    /// as unknown).
    TimingMode {
        /// Real time: inputs have deadlines within the cycle period, `[realtime]` applies.
        RealTime = 1 => "realtime",
        /// Lockstep (the simulated plant only): inputs are waited for
        /// [`ServiceInfo::lockstep_timeout_ms`] of wall clock, no real-time scheduling.
        Lockstep = 2 => "lockstep",
    }
}

impl RealtimeNote {
    /// One phrase for the operator.
    pub const fn description(self) -> &'static str {
        match self {
            Self::Applied => "in effect",
            Self::NotRequested => "not requested",
            Self::Lockstep => "never in lockstep",
            Self::PermissionDenied => "refused: no privilege and the resource limit is too low",
            Self::LimitTooLow => "refused: the resource limit is too low",
            Self::NotAsRequested => "not as requested",
            Self::Failed => "failed (see the service's log)",
            Self::Unavailable => "unavailable here (see the service's log)",
        }
    }
}

/// A service's report about itself. `header.t_ns` is CLOCK_MONOTONIC at publication (this is
/// no cycle sample), `header.instance` the publisher's instance, `header.seq` counts its
/// publications.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(C)]
pub struct ServiceInfo {
    pub header: Header,
    /// [`ServiceId`] as u32.
    pub service: u32,
    /// Process id.
    pub pid: u32,
    /// [`rt_bits`] the configuration asked for.
    pub requested: u32,
    /// [`rt_bits`] in effect, as the kernel reports them after the setup.
    pub in_effect: u32,
    /// SCHED_FIFO priority the configuration asked for (0: none).
    pub fifo_priority_requested: u32,
    /// SCHED_FIFO priority in effect (0: not SCHED_FIFO).
    pub fifo_priority: u32,
    /// [`RealtimeNote`] as u32, per setting.
    pub scheduling_note: u32,
    pub memory_lock_note: u32,
    pub stack_prefault_note: u32,
    pub affinity_note: u32,
    /// Soft RLIMIT_RTPRIO (the highest SCHED_FIFO priority an unprivileged process may take).
    pub rtprio_limit: u32,
    /// [`RealtimeNote`] as u32 of the CPU idle latency request ([`rt_bits::CPU_LATENCY`]).
    pub cpu_latency_note: u32,
    /// [`TimingMode`] as u32: how the service keeps time (the deployment's
    /// `StackConfig::timing`).
    pub timing: u32,
    /// In lockstep, how long the service waits on the wall clock for an input before it takes
    /// the producer for gone, ms (`sim.lockstep_timeout_ms`); 0 in real time.
    pub lockstep_timeout_ms: u32,
    /// Soft RLIMIT_MEMLOCK in KiB (`u64::MAX`: unlimited).
    pub memlock_limit_kib: u64,
    /// Locked memory in KiB (VmLck).
    pub locked_kib: u64,
    /// CPUs the process may run on, bit per CPU (CPUs 0..63).
    pub cpus_allowed: u64,
    /// CPUs online, bit per CPU (CPUs 0..63).
    pub cpus_online: u64,
    /// Always zero: the services no longer run the wake-up probe (exoctl measures the machine
    /// before it starts a stack, `exoctl probe`). Kept so that the payload's layout, and with it
    /// the wire contract, stays as it was: wake-ups measured, how many came later than the
    /// staleness budget, how long it ran, the budget, and the median, 99th percentile and largest
    /// lateness, all ns.
    pub probe_wakeups: u64,
    pub probe_over_budget: u64,
    pub probe_duration_ns: u64,
    pub probe_budget_ns: u64,
    pub probe_p50_late_ns: u64,
    pub probe_p99_late_ns: u64,
    pub probe_max_late_ns: u64,
    /// What the service runs with: the first 16 bytes of the SHA-256 of its configuration
    /// file's text and its robot file's text (all zero: not known). Every service of one stack
    /// reads the same files, so the hashes must agree; the supervisor refuses to enable while
    /// one differs from its own.
    pub config_hash: [u8; CONFIG_HASH_BYTES],
}
crate::wire::wire_type!(ServiceInfo = "exo::ServiceInfo" {
    header,
    service,
    pid,
    requested,
    in_effect,
    fifo_priority_requested,
    fifo_priority,
    scheduling_note,
    memory_lock_note,
    stack_prefault_note,
    affinity_note,
    rtprio_limit,
    cpu_latency_note,
    timing,
    lockstep_timeout_ms,
    memlock_limit_kib,
    locked_kib,
    cpus_allowed,
    cpus_online,
    probe_wakeups,
    probe_over_budget,
    probe_duration_ns,
    probe_budget_ns,
    probe_p50_late_ns,
    probe_p99_late_ns,
    probe_max_late_ns,
    config_hash
});

/// Length of [`ServiceInfo::config_hash`].
pub const CONFIG_HASH_BYTES: usize = 16;

const _: () = assert!(
    core::mem::size_of::<ServiceInfo>()
        == crate::HEADER_BYTES + 14 * 4 + 11 * 8 + CONFIG_HASH_BYTES
);

impl ServiceInfo {
    /// A report with every field zero (service io, nothing requested, nothing in effect).
    pub const fn zeroed() -> Self {
        Self {
            header: Header {
                seq: 0,
                source_seq: 0,
                t_ns: 0,
                instance: 0,
                woke_ns: 0,
                sent_ns: 0,
            },
            service: 0,
            pid: 0,
            requested: 0,
            in_effect: 0,
            fifo_priority_requested: 0,
            fifo_priority: 0,
            scheduling_note: 0,
            memory_lock_note: 0,
            stack_prefault_note: 0,
            affinity_note: 0,
            rtprio_limit: 0,
            cpu_latency_note: 0,
            timing: 0,
            lockstep_timeout_ms: 0,
            memlock_limit_kib: 0,
            locked_kib: 0,
            cpus_allowed: 0,
            cpus_online: 0,
            probe_wakeups: 0,
            probe_over_budget: 0,
            probe_duration_ns: 0,
            probe_budget_ns: 0,
            probe_p50_late_ns: 0,
            probe_p99_late_ns: 0,
            probe_max_late_ns: 0,
            config_hash: [0; CONFIG_HASH_BYTES],
        }
    }

    /// The decoded service; `None` for a value no service has.
    pub fn service_id(&self) -> Option<ServiceId> {
        ServiceId::try_from(self.service).ok()
    }

    /// True if every bit of `bits` was requested.
    pub fn was_requested(&self, bits: u32) -> bool {
        self.requested & bits == bits
    }

    /// True if every bit of `bits` is in effect.
    pub fn is_in_effect(&self, bits: u32) -> bool {
        self.in_effect & bits == bits
    }

    /// How the service keeps time; `None` for a value no mode has (0: a service that did not
    /// say).
    pub fn timing_mode(&self) -> Option<TimingMode> {
        TimingMode::try_from(self.timing).ok()
    }

    /// The configuration hash as lowercase hex (32 digits).
    pub fn config_hash_hex(&self) -> String {
        self.config_hash
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }

    /// Decodes a note field; an unknown value reads as [`RealtimeNote::Failed`].
    pub fn note(value: u32) -> RealtimeNote {
        RealtimeNote::try_from(value).unwrap_or(RealtimeNote::Failed)
    }
}

impl Default for ServiceInfo {
    fn default() -> Self {
        Self::zeroed()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notes_decode_and_unknown_values_read_as_failed() {
        for note in RealtimeNote::ALL {
            assert_eq!(ServiceInfo::note(note.as_u32()), *note);
        }
        assert_eq!(ServiceInfo::note(999), RealtimeNote::Failed);
    }

    #[test]
    fn requested_and_in_effect_bits_are_checked_together() {
        let info = ServiceInfo {
            requested: rt_bits::FIFO | rt_bits::MEMORY_LOCK,
            in_effect: rt_bits::MEMORY_LOCK,
            ..ServiceInfo::zeroed()
        };
        assert!(info.was_requested(rt_bits::FIFO | rt_bits::MEMORY_LOCK));
        assert!(!info.is_in_effect(rt_bits::FIFO | rt_bits::MEMORY_LOCK));
        assert!(info.is_in_effect(rt_bits::MEMORY_LOCK));
    }
}
