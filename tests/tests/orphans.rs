//! Nothing of a stack outlives the exoctl that started it: a SIGKILLed `exoctl up` (which runs
//! no clean-up code) leaves no service running, a stack started from a thread that then ends
//! lives on, the units under systemd never end with a parent, and the key folders of ended
//! stacks stay bounded.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use exoctl::link::{Latest, Link};
use exoctl::stack::{
    KEPT_KEY_FOLDERS, KEY_FOLDER_PREFIX, ProcessSignal, SIM_SERVICES_RECORDED, StackEvent,
    default_bin_dir, send_signal,
};
use integration_tests::{WAIT, deployment, repo_root, serial};
use ipc_types::SafetyState;
use service_common::live_nodes;
use service_common::parent::END_WITH_PARENT_FLAG;

/// How long the kernel may take to end every service of a stack whose exoctl was SIGKILLed:
/// the signal is sent as exoctl exits; what remains is the services' own exit.
const ORPHAN_LIMIT: Duration = Duration::from_secs(2);

/// A child exoctl, killed and reaped if the test ends early.
struct Exoctl(Child);

impl Drop for Exoctl {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn exoctl_up(config: &Path, stderr: &Path) -> Exoctl {
    let log = std::fs::File::create(stderr).expect("exoctl's log");
    Exoctl(
        Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
            .arg("--config")
            .arg(config)
            .args(["up", "--sim", "--lockstep"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(log))
            .spawn()
            .expect("exoctl up starts"),
    )
}

fn wait_ready(link: &Link, log: &Path) {
    let mut latest = Latest::default();
    let started = Instant::now();
    loop {
        link.poll(&mut latest, |_| {}).expect("poll");
        if latest.status.and_then(|s| s.safety_state()) == Some(SafetyState::Ready) {
            return;
        }
        assert!(
            started.elapsed() < WAIT,
            "the stack did not get ready; exoctl: {}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// True if `pid` is a process that has not exited (a zombie waiting for its reaper has).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            stat.rsplit_once(')')
                .map(|(_, rest)| !matches!(rest.trim_start().chars().next(), Some('Z' | 'X')))
        })
        .unwrap_or(false)
}

/// Every running process whose command line says it ends with `parent`: the processes of the
/// stack that exoctl `parent` started (with a configuration of its own making, so the flag
/// and pid are what tells them).
fn stack_processes(parent: u32) -> Vec<u32> {
    let parent = parent.to_string();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
                return false;
            };
            let args: Vec<String> = cmdline
                .split(|b| *b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            args.windows(2)
                .any(|w| w[0] == END_WITH_PARENT_FLAG && w[1] == parent)
        })
        .filter(|pid| running(*pid))
        .collect()
}

/// The key folders under `root`, sorted by name.
fn key_folders(root: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter(|e| {
                    e.file_name()
                        .to_string_lossy()
                        .starts_with(KEY_FOLDER_PREFIX)
                })
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    dirs
}

#[test]
fn a_sigkilled_exoctl_up_leaves_no_service_and_its_key_folder_stays_bounded() {
    let _serial = serial();
    let d = deployment("orphan_up", true, &[]);
    std::fs::create_dir_all(&d.dir).expect("deployment folder");
    // Key folders of one stack more than are kept, all ended long ago, the oldest first.
    std::fs::create_dir_all(&d.root_path).expect("runtime root");
    let old: Vec<PathBuf> = (0..=KEPT_KEY_FOLDERS as u64)
        .map(|i| {
            let dir = d
                .root_path
                .join(format!("{KEY_FOLDER_PREFIX}{}-0", 4_000_000 + i));
            std::fs::create_dir(&dir).expect("an old key folder");
            std::fs::File::open(&dir)
                .and_then(|f| {
                    f.set_modified(SystemTime::now() - Duration::from_secs(7200 - 60 * i))
                })
                .expect("its time");
            dir
        })
        .collect();

    let log = d.dir.join("exoctl-up-1.log");
    let mut up = exoctl_up(&d.config_path, &log);
    let up_pid = up.0.id();
    let link = Link::open(&d.loaded.config.ipc).expect("link");
    wait_ready(&link, &log);

    // Every service of the stack runs, each told to end with this exoctl.
    let nodes = live_nodes(&link.iox);
    let mut pids: Vec<u32> = SIM_SERVICES_RECORDED
        .iter()
        .map(|s| {
            let node = nodes.iter().find(|n| n.name == s.name());
            let pid = node.unwrap_or_else(|| panic!("{s} running: {nodes:?}")).pid;
            u32::try_from(pid).expect("a pid")
        })
        .collect();
    pids.sort_unstable();
    let mut by_command_line = stack_processes(up_pid);
    by_command_line.sort_unstable();
    assert_eq!(
        by_command_line, pids,
        "the stack's processes by their command line"
    );
    let folders = key_folders(&d.root_path);
    let own = d.root_path.join(format!("{KEY_FOLDER_PREFIX}{up_pid}-0"));
    assert!(folders.contains(&own), "{folders:?}");
    // The new stack removed the old folders beyond the bound (ended stacks' folders kept:
    // KEPT_KEY_FOLDERS; its own is in use and not counted).
    assert_eq!(folders.len(), KEPT_KEY_FOLDERS + 1, "{folders:?}");
    assert!(!old[0].exists(), "the oldest key folder was removed");
    assert!(old[1..].iter().all(|dir| dir.exists()));

    // SIGKILL: exoctl runs no code at all, and every service ends within the bound.
    send_signal(up_pid, ProcessSignal::Kill).expect("SIGKILL exoctl");
    let _ = up.0.wait();
    let killed = Instant::now();
    loop {
        let left: Vec<u32> = pids.iter().copied().filter(|p| running(*p)).collect();
        let by_command_line = stack_processes(up_pid);
        if left.is_empty() && by_command_line.is_empty() {
            break;
        }
        assert!(
            killed.elapsed() < ORPHAN_LIMIT,
            "still running {ORPHAN_LIMIT:?} after exoctl was SIGKILLed: {left:?} {by_command_line:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(link);

    // The next stack of the deployment starts (nothing of the first one is in its way) and
    // keeps the bound: the killed stack's folder is the newest ended one and stays (its
    // recordings are verified with it); the next oldest old one goes.
    let log = d.dir.join("exoctl-up-2.log");
    let mut up2 = exoctl_up(&d.config_path, &log);
    let link = Link::open(&d.loaded.config.ipc).expect("link");
    wait_ready(&link, &log);
    let folders = key_folders(&d.root_path);
    assert_eq!(folders.len(), 1 + KEPT_KEY_FOLDERS, "{folders:?}");
    assert!(
        own.is_dir(),
        "the SIGKILLed stack's key folder is kept: {folders:?}"
    );
    assert!(!old[1].exists(), "the second oldest key folder was removed");
    assert!(old[2..].iter().all(|dir| dir.exists()));

    // An orderly end still stops the stack by SIGTERM, first.
    send_signal(up2.0.id(), ProcessSignal::Terminate).expect("SIGTERM exoctl");
    let started = Instant::now();
    let status = loop {
        if let Some(s) = up2.0.try_wait().expect("wait") {
            break s;
        }
        assert!(started.elapsed() < WAIT, "exoctl up did not end");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "exoctl up exited with {status}");
}

#[test]
fn a_stack_started_from_a_thread_that_ends_lives_on() {
    // The kernel's parent-death signal fires when the thread that forked the process exits:
    // a stack started (or restarted) from a thread that ends must not die with that thread.
    let _serial = serial();
    let d = deployment("orphan_thread", true, &[]);
    let bin_dir = default_bin_dir().expect("bin dir");
    let mut stack = std::thread::scope(|scope| {
        scope
            .spawn(|| d.start_stack(&bin_dir, &SIM_SERVICES_RECORDED, &[]))
            .join()
            .expect("the starting thread ran")
            .expect("the stack starts")
    });
    let pids: Vec<u32> = stack.processes().iter().map(|(_, pid)| *pid).collect();
    assert_eq!(pids.len(), SIM_SERVICES_RECORDED.len());
    // Long enough for a SIGKILL to have been delivered and reaped.
    let started = Instant::now();
    while started.elapsed() < Duration::from_millis(500) {
        let exits: Vec<StackEvent> = stack
            .supervise()
            .into_iter()
            .filter(|e| matches!(e, StackEvent::Exited { .. }))
            .collect();
        assert!(exits.is_empty(), "{exits:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(pids.iter().all(|p| running(*p)), "{pids:?}");
    stack.stop(Duration::from_secs(3));
}

#[test]
fn no_unit_makes_its_service_end_with_a_parent() {
    // Under systemd the services are the manager's, not exoctl's: nothing must end them but
    // the manager.
    let dir = repo_root().join("deploy/systemd");
    let mut units = 0;
    for entry in std::fs::read_dir(&dir).expect("deploy/systemd") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "service") {
            units += 1;
            let text = std::fs::read_to_string(&path).expect("unit readable");
            assert!(
                !text.contains(END_WITH_PARENT_FLAG),
                "{} passes {END_WITH_PARENT_FLAG}",
                path.display()
            );
        }
    }
    assert!(units >= 6, "{units} units in {}", dir.display());
}
