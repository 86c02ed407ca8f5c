//! Message-fault injection for test benches: requests that make a service's shell corrupt,
//! freeze, drop, replay, reorder or delay the samples it publishes, or hang (catalogue rows 4-11,
//! 20). Served only where the deployment enables `sim.fault_injection`; never on a clinical
//! system.

/// Kinds of [`TamperRequest`].
pub mod tamper_kind {
    /// Remove the active tamper: samples pass unchanged again.
    pub const CLEAR: u32 = 0;
    /// Replace one floating-point value of the sample by NaN.
    pub const NAN: u32 = 1;
    /// Replace it by +infinity.
    pub const INF: u32 = 2;
    /// Replace it by `magnitude` (a huge, out-of-range value; codes for integer fields).
    pub const HUGE: u32 = 3;
    /// Publish the first affected sample again and again, unchanged (same sequence number).
    pub const FREEZE: u32 = 4;
    /// Keep running but publish nothing.
    pub const SILENCE: u32 = 5;
    /// Publish the previous sample instead of the current one.
    pub const REPLAY: u32 = 6;
    /// Swap pairs of samples: hold one back and publish it after the next.
    pub const REORDER: u32 = 7;
    /// Publish with a timestamp `magnitude` seconds in the past.
    pub const STALE: u32 = 8;
    /// Drop `count` samples in a row (a late publisher missing deadlines), then carry on.
    pub const SKIP: u32 = 9;
    /// Drop one sample in every `count` (deadline misses spread over a window).
    pub const SKIP_EVERY: u32 = 10;
    /// Stop completing cycles: a busy loop (a process stuck in a loop, alive but useless).
    pub const HANG: u32 = 11;
    /// Add `magnitude` to one value (a command current in A: a controller that runs away).
    pub const OFFSET: u32 = 12;
    /// Supervisor outputs only: toggle the watchdog line every cycle (pulses too fast).
    pub const PULSE_FAST: u32 = 13;

    /// Every kind with its command-line name.
    pub const NAMES: &[(u32, &str)] = &[
        (CLEAR, "clear"),
        (NAN, "nan"),
        (INF, "inf"),
        (HUGE, "huge"),
        (FREEZE, "freeze"),
        (SILENCE, "silence"),
        (REPLAY, "replay"),
        (REORDER, "reorder"),
        (STALE, "stale"),
        (SKIP, "skip"),
        (SKIP_EVERY, "skip_every"),
        (HANG, "hang"),
        (OFFSET, "offset"),
        (PULSE_FAST, "pulse_fast"),
    ];

    /// The command-line name of `kind`.
    pub fn name(kind: u32) -> Option<&'static str> {
        NAMES.iter().find(|(k, _)| *k == kind).map(|(_, n)| *n)
    }

    /// Parses a command-line name.
    pub fn from_name(name: &str) -> Option<u32> {
        NAMES.iter().find(|(_, n)| *n == name).map(|(k, _)| *k)
    }
}

/// Which stream of a service a tamper affects.
pub mod tamper_stream {
    /// The service's main output: io raw, estimator estimate, controller command, supervisor
    /// safety status.
    pub const PRIMARY: u32 = 0;
    /// The second output: io's amplifier outputs, the supervisor's relay/watchdog outputs.
    pub const SECONDARY: u32 = 1;
}

/// A message fault for one service's published samples.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct TamperRequest {
    /// [`tamper_kind`].
    pub kind: u32,
    /// [`tamper_stream`].
    pub stream: u32,
    /// Joint whose value is corrupted or offset.
    pub joint: u32,
    /// Samples affected (0 = until cleared); for SKIP the samples dropped in a row, for
    /// SKIP_EVERY the period.
    pub count: u32,
    /// Value for HUGE and OFFSET, age in s for STALE.
    pub magnitude: f64,
    /// Cycle time (stack time base, ns) from which samples are affected: the first sample with
    /// `header.t_ns >= at_ns` is the first faulty one (0 = the next one).
    pub at_ns: u64,
}
crate::wire::wire_type!(TamperRequest = "exo::TamperRequest" {
    kind,
    stream,
    joint,
    count,
    magnitude,
    at_ns
});

/// The service's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct TamperResponse {
    pub accepted: u32,
    /// [`crate::RejectReason`] as u32.
    pub reason: u32,
}
crate::wire::wire_type!(TamperResponse = "exo::TamperResponse" {
    accepted,
    reason
});

const _: () = assert!(core::mem::size_of::<TamperRequest>() == 32);
const _: () = assert!(core::mem::size_of::<TamperResponse>() == 8);
