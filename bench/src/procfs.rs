//! What /proc says about processes and threads: CPU time (schedstat, ns), scheduling policy
//! and priority (stat), and the machine (cores, kernel, CPU model).

use std::path::Path;

use serde::Serialize;

/// CPU time of one task (`/proc/.../schedstat`, first field: time on a CPU, ns).
fn task_cpu_ns(task_dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(task_dir.join("schedstat")).ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// CPU time of every thread of process `pid`, ns (None if it is gone).
pub fn process_cpu_ns(pid: u32) -> Option<u64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    let mut total = 0;
    for task in tasks.flatten() {
        total += task_cpu_ns(&task.path()).unwrap_or(0);
    }
    Some(total)
}

/// CPU time of thread `tid` of this process, ns.
pub fn thread_cpu_ns(tid: u32) -> Option<u64> {
    task_cpu_ns(Path::new(&format!("/proc/self/task/{tid}")))
}

/// The calling thread's id.
pub fn current_tid() -> Option<u32> {
    let link = std::fs::read_link("/proc/thread-self").ok()?;
    link.file_name()?.to_str()?.parse().ok()
}

/// Scheduling policy and real-time priority of a task, from its `stat`: e.g. "SCHED_FIFO 90"
/// or "SCHED_OTHER".
fn policy_of(stat_path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(stat_path).ok()?;
    // Fields after the command name in parentheses (which may contain spaces) start at
    // field 3; rt_priority is field 40 and policy field 41.
    let rest = &text[text.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let rt_priority: u32 = fields.get(40 - 3)?.parse().ok()?;
    let policy: u32 = fields.get(41 - 3)?.parse().ok()?;
    Some(match policy {
        0 => "SCHED_OTHER".to_string(),
        1 => format!("SCHED_FIFO {rt_priority}"),
        2 => format!("SCHED_RR {rt_priority}"),
        3 => "SCHED_BATCH".to_string(),
        5 => "SCHED_IDLE".to_string(),
        other => format!("policy {other}"),
    })
}

/// Policy of process `pid` (its main thread).
pub fn process_policy(pid: u32) -> String {
    policy_of(Path::new(&format!("/proc/{pid}/stat"))).unwrap_or_else(|| "unknown".into())
}

/// Policy of the calling thread.
pub fn current_thread_policy() -> String {
    policy_of(Path::new("/proc/thread-self/stat")).unwrap_or_else(|| "unknown".into())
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
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let Some(line) = text.lines().find(|l| l.starts_with("cpu ")) else {
        return CpuTicks::default();
    };
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().unwrap_or(0))
        .collect();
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
