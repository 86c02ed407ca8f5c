//! What /proc says about processes and threads (CPU time, scheduling policy and priority, read
//! through `service_common::procfs`) and the machine (cores, kernel, CPU model).

use serde::Serialize;
use service_common::procfs::{self, Task};

/// CPU time of every thread of process `pid`, ns (None if it is gone).
pub fn process_cpu_ns(pid: u32) -> Option<u64> {
    let threads = procfs::threads(pid).ok()?;
    Some(
        threads
            .into_iter()
            .map(|tid| procfs::cpu_ns(Task::Thread { pid, tid }).unwrap_or(0))
            .sum(),
    )
}

/// CPU time of thread `tid` of this process, ns.
pub fn thread_cpu_ns(tid: u32) -> Option<u64> {
    procfs::cpu_ns(Task::OwnTask(tid)).ok()
}

/// The calling thread's id.
pub fn current_tid() -> Option<u32> {
    procfs::own_thread_id().ok()
}

/// Policy of process `pid` (its main thread): e.g. "SCHED_FIFO 90" or "SCHED_OTHER".
pub fn process_policy(pid: u32) -> String {
    procfs::stat(Task::Pid(pid)).map_or_else(|_| "unknown".into(), |s| s.policy_text())
}

/// Policy of the calling thread.
pub fn current_thread_policy() -> String {
    procfs::stat(Task::OwnThread).map_or_else(|_| "unknown".into(), |s| s.policy_text())
}

/// The machine-wide CPU counters of /proc/stat (ticks): busy (user, nice, system, irq,
/// softirq), idle (idle, iowait) and steal (time the hypervisor gave to others).
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuTicks {
    pub busy: u64,
    pub idle: u64,
    pub steal: u64,
}

pub fn cpu_ticks() -> CpuTicks {
    let v = procfs::cpu_ticks().unwrap_or_default();
    let at = |i: usize| v.get(i).copied().unwrap_or(0);
    CpuTicks {
        busy: at(0) + at(1) + at(2) + at(5) + at(6),
        idle: at(3) + at(4),
        steal: at(7),
    }
}

impl CpuTicks {
    /// Busy and steal shares (percent of all CPU time) between `self` and `later`.
    pub fn shares(&self, later: &CpuTicks) -> (f64, f64) {
        let busy = later.busy.saturating_sub(self.busy) as f64;
        let idle = later.idle.saturating_sub(self.idle) as f64;
        let steal = later.steal.saturating_sub(self.steal) as f64;
        let total = busy + idle + steal;
        if total == 0.0 {
            return (0.0, 0.0);
        }
        (busy / total * 100.0, steal / total * 100.0)
    }
}

/// The machine the figures come from.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cores: usize,
    pub kernel: String,
    pub cpu_model: String,
    /// /proc/loadavg when the benchmark started: other work on the machine.
    pub loadavg_at_start: String,
}

pub fn machine() -> Machine {
    let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default();
    let cpuinfo = read("/proc/cpuinfo");
    let cpu_model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|m| m.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    let version = read("/proc/version");
    let release = read("/proc/sys/kernel/osrelease").trim().to_string();
    let kernel_version = read("/proc/sys/kernel/version").trim().to_string();
    Machine {
        cores: std::thread::available_parallelism().map_or(0, |n| n.get()),
        kernel: if release.is_empty() {
            version.trim().to_string()
        } else {
            format!("Linux {release} {kernel_version}")
        },
        cpu_model,
        loadavg_at_start: read("/proc/loadavg").trim().to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_thread_has_a_policy_and_uses_cpu_time() {
        let tid = current_tid().expect("tid");
        let before = thread_cpu_ns(tid).expect("schedstat");
        // Spin for 20 ms of wall time (several scheduler ticks on any kernel), then sleep once:
        // the kernel folds a running task's time into schedstat only at a tick or when the
        // task is switched out, so a short spin alone can read the same figure twice.
        let start = std::time::Instant::now();
        let mut x = 0u64;
        while start.elapsed() < std::time::Duration::from_millis(20) {
            for i in 0..10_000u64 {
                x = std::hint::black_box(x.wrapping_add(i * i));
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
        let after = thread_cpu_ns(tid).expect("schedstat");
        assert!(after > before, "{before} -> {after}");
        assert!(current_thread_policy().starts_with("SCHED_"));
        assert!(process_cpu_ns(std::process::id()).expect("cpu") >= after);
        assert!(machine().cores >= 1);
    }
}
