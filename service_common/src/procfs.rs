//! The one reader of `/proc`: what the stack needs to know about a process or thread (its
//! scheduling and state, status fields, limits, executable, command line, working directory,
//! environment, cgroup, threads and CPU time), each read as text and parsed by a pure function
//! that the unit tests run on fixture text. Std file reads only, no `unsafe`.

use std::fmt;
use std::path::{Path, PathBuf};

/// Which process or thread a read is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    /// The calling process (`/proc/self`).
    Own,
    /// The calling thread (`/proc/thread-self`).
    OwnThread,
    /// Thread `tid` of the calling process (`/proc/self/task/<tid>`).
    OwnTask(u32),
    /// Process `pid` (`/proc/<pid>`).
    Pid(u32),
    /// Thread `tid` of process `pid` (`/proc/<pid>/task/<tid>`).
    Thread { pid: u32, tid: u32 },
}

impl Task {
    /// The task's folder under `/proc`.
    pub fn dir(self) -> PathBuf {
        match self {
            Self::Own => PathBuf::from("/proc/self"),
            Self::OwnThread => PathBuf::from("/proc/thread-self"),
            Self::OwnTask(tid) => PathBuf::from(format!("/proc/self/task/{tid}")),
            Self::Pid(pid) => PathBuf::from(format!("/proc/{pid}")),
            Self::Thread { pid, tid } => PathBuf::from(format!("/proc/{pid}/task/{tid}")),
        }
    }
}

/// A `/proc` file that could not be read (the process is gone, or not ours to look at) or did
/// not say what it should.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcError {
    pub path: PathBuf,
    pub problem: String,
}

impl fmt::Display for ProcError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.problem)
    }
}

impl std::error::Error for ProcError {}

fn path_of(task: Task, file: &str) -> PathBuf {
    task.dir().join(file)
}

fn read_text(path: &Path) -> Result<String, ProcError> {
    std::fs::read_to_string(path).map_err(|e| ProcError {
        path: path.to_path_buf(),
        problem: e.to_string(),
    })
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, ProcError> {
    std::fs::read(path).map_err(|e| ProcError {
        path: path.to_path_buf(),
        problem: e.to_string(),
    })
}

fn read_link(path: &Path) -> Result<PathBuf, ProcError> {
    std::fs::read_link(path).map_err(|e| ProcError {
        path: path.to_path_buf(),
        problem: e.to_string(),
    })
}

fn parsed<T>(path: PathBuf, result: Result<T, &'static str>) -> Result<T, ProcError> {
    result.map_err(|what| ProcError {
        path,
        problem: what.to_string(),
    })
}

/// Linux's scheduling policy numbers, as `stat` reports them.
pub mod policy {
    pub const SCHED_OTHER: u32 = 0;
    pub const SCHED_FIFO: u32 = 1;
    pub const SCHED_RR: u32 = 2;
    pub const SCHED_BATCH: u32 = 3;
    pub const SCHED_IDLE: u32 = 5;
}

/// What `stat` says about a task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stat {
    /// The state letter (`R`, `S`, `D`, `T` stopped, `t` traced, `Z`, ...).
    pub state: char,
    /// The parent's pid.
    pub ppid: u32,
    /// Real-time priority (1..99), 0 under a non-real-time policy.
    pub rt_priority: u32,
    /// Scheduling policy number ([`policy`]).
    pub policy: u32,
}

impl Stat {
    /// True if the task is stopped by a signal (`T`: SIGSTOP, SIGTSTP).
    pub fn is_stopped(&self) -> bool {
        self.state == 'T'
    }

    /// The policy and priority for people: `SCHED_FIFO 90`, `SCHED_OTHER`.
    pub fn policy_text(&self) -> String {
        match self.policy {
            policy::SCHED_OTHER => "SCHED_OTHER".to_string(),
            policy::SCHED_FIFO => format!("SCHED_FIFO {}", self.rt_priority),
            policy::SCHED_RR => format!("SCHED_RR {}", self.rt_priority),
            policy::SCHED_BATCH => "SCHED_BATCH".to_string(),
            policy::SCHED_IDLE => "SCHED_IDLE".to_string(),
            other => format!("policy {other}"),
        }
    }
}

/// Parses a `stat` line. The command name in parentheses may itself contain spaces and
/// parentheses, so fields are counted from the last `)`: the state is field 3, the parent
/// field 4, rt_priority field 40 and policy field 41.
pub fn parse_stat(text: &str) -> Result<Stat, &'static str> {
    let rest = &text[text.rfind(')').ok_or("no `)` after the command name")? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let field = |n: usize| fields.get(n - 3).copied().ok_or("fewer than 41 fields");
    let number = |n: usize| -> Result<u32, &'static str> {
        field(n)?.parse().map_err(|_| "a field is not a number")
    };
    let state = field(3)?.chars().next().ok_or("no state")?;
    Ok(Stat {
        state,
        ppid: number(4)?,
        rt_priority: number(40)?,
        policy: number(41)?,
    })
}

/// Reads `task`'s `stat`.
pub fn stat(task: Task) -> Result<Stat, ProcError> {
    let path = path_of(task, "stat");
    let text = read_text(&path)?;
    parsed(path, parse_stat(&text))
}

/// `task`'s `status`: `Key:\tvalue` lines.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Status {
    text: String,
}

impl Status {
    /// Wraps the text of a `status` file.
    pub fn parse(text: &str) -> Self {
        Self {
            text: text.to_string(),
        }
    }

    /// The value of `key` (without the colon), trimmed.
    pub fn field(&self, key: &str) -> Option<&str> {
        self.text.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k == key).then_some(v.trim())
        })
    }

    /// Locked memory (`VmLck`), KiB.
    pub fn locked_kib(&self) -> Option<u64> {
        self.field("VmLck")?
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()
    }

    /// Effective capabilities (`CapEff`, hexadecimal).
    pub fn effective_capabilities(&self) -> Option<u64> {
        u64::from_str_radix(self.field("CapEff")?, 16).ok()
    }

    /// The CPUs the task may run on (`Cpus_allowed_list`), bit per CPU 0..63.
    pub fn cpus_allowed(&self) -> Option<u64> {
        self.field("Cpus_allowed_list").map(cpu_list_mask)
    }

    /// The parent's pid (`PPid`).
    pub fn ppid(&self) -> Option<u32> {
        self.field("PPid")?.parse().ok()
    }

    /// The effective user id (second of `Uid`).
    pub fn effective_uid(&self) -> Option<u32> {
        self.field("Uid")?.split_whitespace().nth(1)?.parse().ok()
    }
}

/// Reads `task`'s `status`.
pub fn status(task: Task) -> Result<Status, ProcError> {
    read_text(&path_of(task, "status")).map(|t| Status::parse(&t))
}

/// A CPU list such as `0-3,6` as a bit mask (CPUs above 63 are left out).
pub fn cpu_list_mask(list: &str) -> u64 {
    let mut mask = 0u64;
    for part in list.trim().split(',').filter(|p| !p.is_empty()) {
        let (lo, hi) = match part.split_once('-') {
            Some((a, b)) => (a.trim().parse::<u32>(), b.trim().parse::<u32>()),
            None => (part.trim().parse::<u32>(), part.trim().parse::<u32>()),
        };
        if let (Ok(lo), Ok(hi)) = (lo, hi) {
            for cpu in lo..=hi.min(63) {
                mask |= 1 << cpu;
            }
        }
    }
    mask
}

/// One soft or hard resource limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    Unlimited,
    Value(u64),
}

/// `task`'s `limits` table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Limits {
    text: String,
}

impl Limits {
    /// Wraps the text of a `limits` file.
    pub fn parse(text: &str) -> Self {
        Self {
            text: text.to_string(),
        }
    }

    /// The soft limit of the line named `name` (e.g. `Max realtime priority`); `None` if there
    /// is no such line or its value is not a number.
    pub fn soft(&self, name: &str) -> Option<Limit> {
        let line = self.text.lines().find(|l| l.starts_with(name))?;
        let soft = line[name.len()..].split_whitespace().next()?;
        if soft == "unlimited" {
            Some(Limit::Unlimited)
        } else {
            soft.parse().ok().map(Limit::Value)
        }
    }
}

/// Reads `task`'s `limits`.
pub fn limits(task: Task) -> Result<Limits, ProcError> {
    read_text(&path_of(task, "limits")).map(|t| Limits::parse(&t))
}

/// The executable of `task` (`exe`).
pub fn exe(task: Task) -> Result<PathBuf, ProcError> {
    read_link(&path_of(task, "exe"))
}

/// The working directory of `task` (`cwd`).
pub fn cwd(task: Task) -> Result<PathBuf, ProcError> {
    read_link(&path_of(task, "cwd"))
}

/// The arguments of a NUL-separated `cmdline` (the program first).
pub fn parse_cmdline(bytes: &[u8]) -> Vec<String> {
    let bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
    if bytes.is_empty() {
        return Vec::new();
    }
    bytes
        .split(|&b| b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect()
}

/// The command line of `task` (empty for a kernel thread or a zombie).
pub fn cmdline(task: Task) -> Result<Vec<String>, ProcError> {
    read_bytes(&path_of(task, "cmdline")).map(|b| parse_cmdline(&b))
}

/// The value of `name` in a NUL-separated environment block (`environ`), if set.
pub fn parse_env_var(block: &[u8], name: &str) -> Option<String> {
    block.split(|&b| b == 0).find_map(|entry| {
        let rest = entry.strip_prefix(name.as_bytes())?.strip_prefix(b"=")?;
        Some(String::from_utf8_lossy(rest).into_owned())
    })
}

/// The value of environment variable `name` at `task`'s start: `Ok(None)` if unset.
pub fn env_var(task: Task, name: &str) -> Result<Option<String>, ProcError> {
    read_bytes(&path_of(task, "environ")).map(|b| parse_env_var(&b, name))
}

/// One line of `cgroup`: `hierarchy-id:controllers:path`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CgroupLine {
    /// 0 for the unified (v2) hierarchy.
    pub hierarchy: u32,
    /// Comma-separated controllers, or `name=systemd`; empty for v2.
    pub controllers: String,
    pub path: String,
}

/// Parses `cgroup`; lines that are not `id:controllers:path` are left out.
pub fn parse_cgroup(text: &str) -> Vec<CgroupLine> {
    text.lines()
        .filter_map(|l| {
            let mut parts = l.splitn(3, ':');
            Some(CgroupLine {
                hierarchy: parts.next()?.parse().ok()?,
                controllers: parts.next()?.to_string(),
                path: parts.next()?.to_string(),
            })
        })
        .collect()
}

/// Reads `task`'s `cgroup`.
pub fn cgroup(task: Task) -> Result<Vec<CgroupLine>, ProcError> {
    read_text(&path_of(task, "cgroup")).map(|t| parse_cgroup(&t))
}

/// Time on a CPU from a `schedstat` line (its first field), ns.
pub fn parse_schedstat_cpu_ns(text: &str) -> Result<u64, &'static str> {
    text.split_whitespace()
        .next()
        .ok_or("empty")?
        .parse()
        .map_err(|_| "not a number")
}

/// `task`'s time on a CPU (`schedstat`), ns.
pub fn cpu_ns(task: Task) -> Result<u64, ProcError> {
    let path = path_of(task, "schedstat");
    let text = read_text(&path)?;
    parsed(path, parse_schedstat_cpu_ns(&text))
}

/// The threads of process `pid` (`task/`), by thread id.
pub fn threads(pid: u32) -> Result<Vec<u32>, ProcError> {
    let path = path_of(Task::Pid(pid), "task");
    let entries = std::fs::read_dir(&path).map_err(|e| ProcError {
        path: path.clone(),
        problem: e.to_string(),
    })?;
    Ok(entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse().ok())
        .collect())
}

/// The calling thread's id (where `/proc/thread-self` points).
pub fn own_thread_id() -> Result<u32, ProcError> {
    let path = PathBuf::from("/proc/thread-self");
    let link = read_link(&path)?;
    let tid = link.file_name().and_then(|n| n.to_str()?.parse().ok());
    parsed(path, tid.ok_or("not a thread folder"))
}

/// The machine-wide CPU counters of `/proc/stat`'s `cpu` line, ticks, in the kernel's order
/// (user, nice, system, idle, iowait, irq, softirq, steal, ...).
pub fn parse_cpu_ticks(text: &str) -> Result<Vec<u64>, &'static str> {
    let line = text
        .lines()
        .find(|l| l.starts_with("cpu "))
        .ok_or("no `cpu` line")?;
    Ok(line
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().unwrap_or(0))
        .collect())
}

/// Reads `/proc/stat`'s machine-wide CPU counters ([`parse_cpu_ticks`]).
pub fn cpu_ticks() -> Result<Vec<u64>, ProcError> {
    let path = PathBuf::from("/proc/stat");
    let text = read_text(&path)?;
    parsed(path, parse_cpu_ticks(&text))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stat line of a process named `name`, SCHED_FIFO (1) priority 85, parent 77.
    fn stat_line(name: &str, state: char) -> String {
        let mut fields: Vec<String> = (5..=52).map(|i| i.to_string()).collect();
        fields[40 - 5] = "85".into();
        fields[41 - 5] = "1".into();
        format!("1234 ({name}) {state} 77 {}", fields.join(" "))
    }

    #[test]
    fn stat_fields_count_from_the_end_of_the_command_name() {
        let stat = parse_stat(&stat_line("sim (plant) x", 'S')).expect("parses");
        assert_eq!(
            stat,
            Stat {
                state: 'S',
                ppid: 77,
                rt_priority: 85,
                policy: policy::SCHED_FIFO,
            }
        );
        assert_eq!(stat.policy_text(), "SCHED_FIFO 85");
        assert!(!stat.is_stopped());
        assert!(
            parse_stat(&stat_line(") T (", 'T'))
                .expect("parses")
                .is_stopped()
        );
        assert_eq!(parse_stat("1234 (io) S 1 2"), Err("fewer than 41 fields"));
        assert!(parse_stat("no name").is_err());
        // The real thing parses too.
        assert!(super::stat(Task::Own).is_ok());
    }

    #[test]
    fn status_fields_are_typed() {
        let status = Status::parse(
            "Name:\tio\nPPid:\t41\nUid:\t1000\t0\t0\t0\nVmLck:\t    9000 kB\n\
             CapEff:\t0000000000804000\nCpus_allowed_list:\t0-1,3\n",
        );
        assert_eq!(status.field("Name"), Some("io"));
        assert_eq!(status.ppid(), Some(41));
        assert_eq!(status.effective_uid(), Some(0));
        assert_eq!(status.locked_kib(), Some(9000));
        assert_eq!(status.effective_capabilities(), Some(1 << 23 | 1 << 14));
        assert_eq!(status.cpus_allowed(), Some(0b1011));
        assert_eq!(Status::parse("Name:\tx\n").locked_kib(), None);
    }

    #[test]
    fn limits_say_unlimited_or_a_number() {
        let limits = Limits::parse(
            "Limit                     Soft Limit           Hard Limit           Units\n\
             Max locked memory         8388608              8388608              bytes\n\
             Max realtime priority     unlimited            unlimited\n",
        );
        assert_eq!(
            limits.soft("Max locked memory"),
            Some(Limit::Value(8388608))
        );
        assert_eq!(limits.soft("Max realtime priority"), Some(Limit::Unlimited));
        assert_eq!(limits.soft("Max open files"), None);
    }

    #[test]
    fn command_lines_and_environments_split_at_nul() {
        assert_eq!(
            parse_cmdline(b"/bin/io\0--config\0/etc/exo/exo.toml\0"),
            ["/bin/io", "--config", "/etc/exo/exo.toml"]
        );
        assert!(parse_cmdline(b"").is_empty());
        let env = b"A=1\0EXO_STACK_MARKER=abc\0EXO_STACK_MARKER_X=no\0";
        assert_eq!(
            parse_env_var(env, "EXO_STACK_MARKER").as_deref(),
            Some("abc")
        );
        assert_eq!(parse_env_var(env, "EXO"), None);
    }

    #[test]
    fn cgroup_lines_keep_their_hierarchy() {
        let lines = parse_cgroup(
            "12:pids:/system.slice\n1:name=systemd:/system.slice/exo-io.service\n0::/\n",
        );
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[1].controllers, "name=systemd");
        assert_eq!(lines[1].path, "/system.slice/exo-io.service");
        assert_eq!(lines[2].hierarchy, 0);
        assert_eq!(lines[2].path, "/");
    }

    #[test]
    fn cpu_time_and_machine_ticks_parse() {
        assert_eq!(parse_schedstat_cpu_ns("123456 789 10\n"), Ok(123456));
        assert!(parse_schedstat_cpu_ns("").is_err());
        assert_eq!(
            parse_cpu_ticks("cpu  1 2 3 4 5 6 7 8 0 0\ncpu0 1 1 1 1\n"),
            Ok(vec![1, 2, 3, 4, 5, 6, 7, 8, 0, 0])
        );
        assert!(parse_cpu_ticks("intr 5\n").is_err());
        assert_eq!(cpu_list_mask("0-3,6"), 0b100_1111);
    }
}
