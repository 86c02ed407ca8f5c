//! Who publishes on a control topic: each publisher's process, as iceoryx2 recorded its pid,
//! judged by what the kernel says about that pid (its executable, its systemd unit, the stack
//! marker in its environment) rather than by anything the publisher sends.
//!
//! Under systemd (the judging process runs in a unit `exo-*.service`), a publisher is the
//! stack's own process of a role if it runs in the role's unit (`exo-<role>.service`, `_`
//! written `-`), read from `/proc/<pid>/cgroup`: only root (systemd) can put a process into a
//! unit's cgroup. Its `/proc/<pid>/exe`, if readable, must be the role's binary in the judging
//! process's own binary directory; it usually is not readable, because every unit runs in its
//! own user namespace (`PrivateUsers=yes`) and the kernel lets a process read another's
//! executable and environment only with CAP_SYS_PTRACE over that process's namespace.
//!
//! Started by `exoctl up` or the test harness, a publisher is the stack's own process of a
//! role if all of these hold:
//! - `/proc/<pid>/exe` is the role's binary in the directory of the judging process's own
//!   executable (the stack's binary directory: `target/release`, `/opt/exo/bin`);
//! - the publisher's [`STACK_MARKER_ENV`] (set by `exoctl up` and the test harness for every
//!   child, a random value per stack) equals the judging process's own, both unset included.
//!
//! Anything required that is unreadable counts as foreign: an unattested publisher is never
//! an input.
//! Limits (deploy/README.md, threat model): a process of the same user can still forge the
//! pid in iceoryx2's shared memory, write into a segment directly, read the marker from
//! `/proc/<pid>/environ` and copy it, or ptrace a real service; only separate users per
//! service would close those.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::procfs::{self, CgroupLine, Task};

/// Environment variable that marks every process of one stack started by `exoctl up` (or the
/// test harness): a publisher whose marker differs from the receiver's is not of its stack.
pub const STACK_MARKER_ENV: &str = "EXO_STACK_MARKER";

/// What the kernel reports about a process; [`ProcFs`] reads `/proc`, tests substitute a table.
pub trait ProcessTable {
    /// The executable (`/proc/<pid>/exe`), None if unreadable or the process is gone.
    fn exe(&self, pid: u32) -> Option<PathBuf>;
    /// The cgroup v2 path (`0::<path>` of `/proc/<pid>/cgroup`), None if unreadable.
    fn cgroup(&self, pid: u32) -> Option<String>;
    /// The value of environment variable `name` at the process's start: `Ok(None)` if unset,
    /// an error if the environment cannot be read.
    fn env_var(&self, pid: u32, name: &str) -> Result<Option<String>, EnvUnreadable>;
}

/// A process's environment could not be read (gone, or not ours to read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvUnreadable;

/// The real process table.
#[derive(Debug, Clone, Copy, Default)]
pub struct ProcFs;

impl ProcessTable for ProcFs {
    fn exe(&self, pid: u32) -> Option<PathBuf> {
        procfs::exe(Task::Pid(pid)).ok()
    }

    fn cgroup(&self, pid: u32) -> Option<String> {
        let lines = procfs::cgroup(Task::Pid(pid)).ok()?;
        Some(systemd_cgroup(&lines)?.to_owned())
    }

    fn env_var(&self, pid: u32, name: &str) -> Result<Option<String>, EnvUnreadable> {
        procfs::env_var(Task::Pid(pid), name).map_err(|_| EnvUnreadable)
    }
}

/// The cgroup path that names a process's systemd unit, from `/proc/<pid>/cgroup`: the path of
/// any hierarchy that ends in one of exo's units (on a hybrid or legacy cgroup setup systemd
/// keeps units in its `name=systemd` hierarchy and the unified `0::` line may be just `/`);
/// else the unified path; else the `name=systemd` path.
fn systemd_cgroup(lines: &[CgroupLine]) -> Option<&str> {
    lines
        .iter()
        .find(|l| exo_unit(&l.path).is_some())
        .or_else(|| {
            lines
                .iter()
                .find(|l| l.hierarchy == 0 && l.controllers.is_empty())
        })
        .or_else(|| lines.iter().find(|l| l.controllers == "name=systemd"))
        .map(|l| l.path.as_str())
}

/// True if `pid` runs in the systemd unit of `role` (e.g. `exo-supervisor.service`).
pub fn runs_in_unit_of(table: &impl ProcessTable, pid: u32, role: &str) -> bool {
    table.cgroup(pid).as_deref().and_then(exo_unit) == Some(unit_of(role).as_str())
}

/// The systemd unit a cgroup path ends in, if it is one of exo's (`exo-<name>.service`).
fn exo_unit(cgroup: &str) -> Option<&str> {
    let last = cgroup.rsplit('/').next()?;
    (last.starts_with("exo-") && last.ends_with(".service")).then_some(last)
}

/// The unit of a role's binary: `sim_plant` runs in `exo-sim-plant.service`.
pub fn unit_of(role: &str) -> String {
    format!("exo-{}.service", role.replace('_', "-"))
}

/// What the stack's own processes look like, as seen from the judging process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StackIdentity {
    /// The stack's binary directory (that of the judging process's executable).
    pub bin_dir: PathBuf,
    /// True if the judging process runs in one of exo's systemd units.
    pub under_systemd: bool,
    /// The judging process's [`STACK_MARKER_ENV`].
    pub marker: Option<String>,
}

impl StackIdentity {
    /// The identity of the stack `pid` (the judging process) belongs to; None if its own
    /// executable cannot be read (then nothing can be attested).
    pub fn of(table: &impl ProcessTable, pid: u32) -> Option<Self> {
        let exe = table.exe(pid)?;
        Some(Self {
            bin_dir: exe.parent()?.to_path_buf(),
            under_systemd: table.cgroup(pid).as_deref().and_then(exo_unit).is_some(),
            marker: table.env_var(pid, STACK_MARKER_ENV).ok().flatten(),
        })
    }

    /// The identity of this process's stack.
    pub fn own() -> Option<Self> {
        Self::of(&ProcFs, std::process::id())
    }
}

/// A process that is not the stack's own process of the role it publishes for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ForeignProcess {
    pub pid: u32,
    /// Its executable, if readable.
    pub exe: Option<PathBuf>,
    /// Which check it failed, for the log.
    pub reason: String,
}

impl std::fmt::Display for ForeignProcess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let exe = self
            .exe
            .as_deref()
            .map_or_else(|| "unreadable".to_owned(), |e| e.display().to_string());
        write!(f, "pid {} (executable {exe}): {}", self.pid, self.reason)
    }
}

/// Whether the process `pid` is the stack's own process of `role` (a binary name); the
/// reason if not.
pub fn attest(
    table: &impl ProcessTable,
    stack: Option<&StackIdentity>,
    role: &str,
    pid: u32,
) -> Result<(), ForeignProcess> {
    let exe = table.exe(pid);
    let foreign = |reason: String| ForeignProcess {
        pid,
        exe: exe.clone(),
        reason,
    };
    let Some(stack) = stack else {
        return Err(foreign(
            "the receiver cannot read its own executable".into(),
        ));
    };
    let expected = stack.bin_dir.join(role);
    if let Some(e) = exe.as_deref()
        && e != expected
    {
        return Err(foreign(format!("not {}", expected.display())));
    }
    if stack.under_systemd {
        // The unit is the identity: systemd alone puts processes into it. The executable
        // (checked above if readable) and the environment are usually hidden across the
        // units' private user namespaces.
        let unit = unit_of(role);
        let cgroup = table.cgroup(pid);
        if cgroup.as_deref().and_then(exo_unit) != Some(unit.as_str()) {
            return Err(foreign(format!(
                "not in {unit} (cgroup {})",
                cgroup.as_deref().unwrap_or("unreadable")
            )));
        }
        return Ok(());
    }
    if exe.is_none() {
        return Err(foreign("its executable cannot be read".into()));
    }
    match table.env_var(pid, STACK_MARKER_ENV) {
        Err(EnvUnreadable) => Err(foreign("its environment cannot be read".into())),
        Ok(marker) if marker != stack.marker => Err(foreign(format!(
            "not started with this stack ({STACK_MARKER_ENV} differs)"
        ))),
        Ok(_) => Ok(()),
    }
}

/// The binaries whose processes may publish on `topic`, as the stack's topology
/// (`ipc_topics::topology::STAGES`) declares them: one role for every topic of the control
/// path, each role that writes the audit trail for `exo/events`, the recorder for its
/// heartbeat (which gates enable under the recording policy). Empty for topics anyone may
/// publish on (nothing there moves the robot or is evidence: `exo/service_info`).
pub fn publisher_roles(topic: &str) -> &'static [&'static str] {
    static ROLES: std::sync::OnceLock<BTreeMap<&'static str, Vec<&'static str>>> =
        std::sync::OnceLock::new();
    let roles = ROLES.get_or_init(|| {
        let stages = ipc_topics::topology::STAGES;
        ipc_topics::topology::TOPICS
            .iter()
            .map(|t| (t.name, ipc_topics::topology::publishers(stages, t.name)))
            .collect()
    });
    roles.get(topic).map(Vec::as_slice).unwrap_or(&[])
}

/// The binary whose process is the one server of the request service `service` (the operator
/// and stop requests of the supervisor, the controller's, the plant's), as
/// [`publisher_roles`] gives them for topics; empty for others.
pub fn server_roles(service: &str) -> &'static [&'static str] {
    match service {
        "exo/supervisor/request" | "exo/supervisor/stop" => &["supervisor"],
        "exo/controller/request" => &["controller"],
        "exo/sim/request" | "exo/sim/stop" => &["sim_plant"],
        _ => &[],
    }
}

/// Whether `pid` is the stack's own process of one of `roles` (see [`attest`]); the reason
/// judged for the first role if not.
pub fn attest_roles(
    table: &impl ProcessTable,
    stack: Option<&StackIdentity>,
    roles: &[&str],
    pid: u32,
) -> Result<(), ForeignProcess> {
    let mut first: Option<ForeignProcess> = None;
    for role in roles {
        match attest(table, stack, role, pid) {
            Ok(()) => return Ok(()),
            Err(e) => {
                first.get_or_insert(e);
            }
        }
    }
    let mut foreign = first.unwrap_or_else(|| ForeignProcess {
        pid,
        exe: table.exe(pid),
        reason: String::new(),
    });
    if roles.len() != 1 {
        foreign.reason = format!(
            "not the stack's own process of any of {} ({})",
            roles.join(", "),
            foreign.reason
        );
    }
    Err(foreign)
}

/// The first foreign process among `pids` (the publishers of a topic), judged for `role`.
pub fn first_foreign(
    table: &impl ProcessTable,
    stack: Option<&StackIdentity>,
    role: &str,
    pids: impl IntoIterator<Item = u32>,
) -> Option<ForeignProcess> {
    pids.into_iter()
        .find_map(|pid| attest(table, stack, role, pid).err())
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;
    use std::path::PathBuf;

    use super::*;

    #[derive(Default)]
    struct Table {
        exe: HashMap<u32, PathBuf>,
        cgroup: HashMap<u32, String>,
        env: HashMap<u32, Option<String>>,
    }

    impl Table {
        fn add(&mut self, pid: u32, exe: &str, cgroup: &str, marker: Option<&str>) {
            self.exe.insert(pid, PathBuf::from(exe));
            self.cgroup.insert(pid, cgroup.to_owned());
            self.env.insert(pid, marker.map(str::to_owned));
        }
    }

    impl ProcessTable for Table {
        fn exe(&self, pid: u32) -> Option<PathBuf> {
            self.exe.get(&pid).cloned()
        }
        fn cgroup(&self, pid: u32) -> Option<String> {
            self.cgroup.get(&pid).cloned()
        }
        fn env_var(&self, pid: u32, _name: &str) -> Result<Option<String>, EnvUnreadable> {
            self.env.get(&pid).cloned().ok_or(EnvUnreadable)
        }
    }

    const USER: &str = "/user.slice/user-1000.slice/session-3.scope";

    fn stack_of_exoctl() -> Table {
        let mut t = Table::default();
        t.add(10, "/opt/exo/bin/io", USER, Some("m1"));
        t.add(11, "/opt/exo/bin/controller", USER, Some("m1"));
        t
    }

    #[test]
    fn the_stacks_own_controller_is_attested() {
        let t = stack_of_exoctl();
        let stack = StackIdentity::of(&t, 10);
        assert_eq!(attest(&t, stack.as_ref(), "controller", 11), Ok(()));
    }

    #[test]
    fn a_controller_binary_from_another_directory_is_foreign_and_named() {
        let mut t = stack_of_exoctl();
        t.add(20, "/tmp/copy/controller", USER, Some("m1"));
        let stack = StackIdentity::of(&t, 10);
        let foreign = attest(&t, stack.as_ref(), "controller", 20).expect_err("attested");
        assert_eq!(foreign.pid, 20);
        assert_eq!(foreign.exe, Some(PathBuf::from("/tmp/copy/controller")));
        assert!(
            foreign.to_string().contains("/tmp/copy/controller"),
            "{foreign}"
        );
    }

    #[test]
    fn another_roles_binary_is_foreign() {
        let t = stack_of_exoctl();
        let stack = StackIdentity::of(&t, 11);
        assert!(attest(&t, stack.as_ref(), "controller", 10).is_err());
    }

    #[test]
    fn the_right_binary_started_by_hand_outside_the_stack_is_foreign() {
        let mut t = stack_of_exoctl();
        t.add(21, "/opt/exo/bin/controller", USER, None);
        t.add(22, "/opt/exo/bin/controller", USER, Some("other"));
        let stack = StackIdentity::of(&t, 10);
        assert!(attest(&t, stack.as_ref(), "controller", 21).is_err());
        assert!(attest(&t, stack.as_ref(), "controller", 22).is_err());
    }

    #[test]
    fn under_systemd_only_the_roles_unit_is_attested() {
        let mut t = Table::default();
        t.add(1, "/opt/exo/bin/io", "/system.slice/exo-io.service", None);
        t.add(
            2,
            "/opt/exo/bin/sim_plant",
            "/system.slice/exo-sim-plant.service",
            None,
        );
        t.add(3, "/opt/exo/bin/sim_plant", USER, None);
        t.add(
            4,
            "/opt/exo/bin/sim_plant",
            "/system.slice/exo-controller.service",
            None,
        );
        let stack = StackIdentity::of(&t, 1);
        assert!(stack.as_ref().is_some_and(|s| s.under_systemd));
        assert_eq!(attest(&t, stack.as_ref(), "sim_plant", 2), Ok(()));
        assert!(attest(&t, stack.as_ref(), "sim_plant", 3).is_err());
        assert!(attest(&t, stack.as_ref(), "sim_plant", 4).is_err());
    }

    #[test]
    fn under_systemd_the_unit_attests_a_publisher_whose_executable_is_hidden() {
        let mut t = Table::default();
        t.add(
            1,
            "/opt/exo/bin/supervisor",
            "/system.slice/exo-supervisor.service",
            None,
        );
        // Another unit's process: cgroup readable, executable and environment not.
        t.cgroup.insert(2, "/system.slice/exo-io.service".into());
        t.cgroup.insert(3, USER.into());
        let stack = StackIdentity::of(&t, 1);
        assert_eq!(attest(&t, stack.as_ref(), "io", 2), Ok(()));
        assert!(attest(&t, stack.as_ref(), "controller", 2).is_err());
        let hand = attest(&t, stack.as_ref(), "io", 3).expect_err("outside the unit");
        assert!(hand.reason.contains("not in exo-io.service"), "{hand}");
        // A readable executable still has to be the role's binary.
        t.add(4, "/tmp/io", "/system.slice/exo-io.service", None);
        assert!(attest(&t, stack.as_ref(), "io", 4).is_err());
        assert!(runs_in_unit_of(&t, 2, "io"));
        assert!(!runs_in_unit_of(&t, 3, "io"));
    }

    #[test]
    fn the_unit_is_read_from_a_hybrid_or_a_unified_cgroup_file() {
        let unit = |text: &str| systemd_cgroup(&procfs::parse_cgroup(text)).map(String::from);
        let hybrid = "9:name=systemd:/system.slice/exo-io.service\n4:memory:/x\n0::/\n";
        assert_eq!(
            unit(hybrid).as_deref(),
            Some("/system.slice/exo-io.service")
        );
        let unified = "0::/system.slice/exo-sim-plant.service\n";
        assert_eq!(
            unit(unified).as_deref(),
            Some("/system.slice/exo-sim-plant.service")
        );
        let user = "9:name=systemd:/user.slice/session-2.scope\n0::/\n";
        assert_eq!(unit(user).as_deref(), Some("/"));
        assert_eq!(
            unit("1:name=systemd:/user.slice\n").as_deref(),
            Some("/user.slice")
        );
    }

    #[test]
    fn what_cannot_be_read_is_foreign() {
        let mut t = stack_of_exoctl();
        // A process that is gone or hidden: nothing readable.
        let stack = StackIdentity::of(&t, 10);
        assert!(attest(&t, stack.as_ref(), "controller", 99).is_err());
        // Executable readable, environment not.
        t.exe.insert(30, PathBuf::from("/opt/exo/bin/controller"));
        assert!(attest(&t, stack.as_ref(), "controller", 30).is_err());
        // A receiver that cannot read its own executable attests nobody.
        assert!(attest(&t, None, "controller", 11).is_err());
    }

    #[test]
    fn the_first_foreign_publisher_is_found_among_own_ones() {
        let mut t = stack_of_exoctl();
        t.add(40, "/usr/bin/python3", USER, Some("m1"));
        let stack = StackIdentity::of(&t, 10);
        assert_eq!(
            first_foreign(&t, stack.as_ref(), "controller", [11]).map(|f| f.pid),
            None
        );
        assert_eq!(
            first_foreign(&t, stack.as_ref(), "controller", [11, 40]).map(|f| f.pid),
            Some(40)
        );
    }

    #[test]
    fn a_topic_of_several_roles_attests_each_and_nothing_else() {
        let mut t = stack_of_exoctl();
        t.add(12, "/opt/exo/bin/supervisor", USER, Some("m1"));
        t.add(13, "/opt/exo/bin/estimator", USER, Some("m1"));
        let stack = StackIdentity::of(&t, 10);
        let roles = publisher_roles("exo/events");
        assert_eq!(attest_roles(&t, stack.as_ref(), roles, 11), Ok(()));
        assert_eq!(attest_roles(&t, stack.as_ref(), roles, 12), Ok(()));
        let foreign = attest_roles(&t, stack.as_ref(), roles, 13).expect_err("estimator");
        assert!(
            foreign.reason.contains("sim_plant, controller, supervisor"),
            "{foreign}"
        );
        assert!(attest_roles(&t, stack.as_ref(), &[], 11).is_err());
    }

    #[test]
    fn environment_blocks_are_parsed_exactly() {
        let block = b"EXO_STACK_MARKERX=no\0EXO_STACK_MARKER=abc\0PATH=/bin\0";
        assert_eq!(
            procfs::parse_env_var(block, STACK_MARKER_ENV),
            Some("abc".into())
        );
        assert_eq!(
            procfs::parse_env_var(b"PATH=/bin\0", STACK_MARKER_ENV),
            None
        );
    }

    #[test]
    fn control_topics_name_their_publishing_role() {
        assert_eq!(publisher_roles("exo/command"), ["controller"]);
        assert_eq!(publisher_roles("exo/raw"), ["io"]);
        assert_eq!(publisher_roles("exo/hw/safety_out"), ["supervisor"]);
        assert_eq!(publisher_roles("exo/recorder/status"), ["recorder"]);
        assert!(publisher_roles("exo/service_info").is_empty());
        assert_eq!(unit_of("sim_plant"), "exo-sim-plant.service");
    }

    #[test]
    fn the_real_process_table_reads_this_process() {
        let own = StackIdentity::own().expect("own identity");
        let exe = ProcFs.exe(std::process::id()).expect("own exe");
        assert_eq!(exe.parent(), Some(own.bin_dir.as_path()));
        let name = exe.file_name().and_then(|n| n.to_str()).expect("name");
        // This test binary is the one process of its own "role" in its own directory.
        assert_eq!(
            attest(&ProcFs, Some(&own), name, std::process::id()),
            Ok(())
        );
        assert!(attest(&ProcFs, Some(&own), "controller", std::process::id()).is_err());
    }
}
