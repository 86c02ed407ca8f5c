//! The deployment on the control PC: `deploy/install.sh --root` produces the expected tree,
//! every unit passes `systemd-analyze verify` and is no more exposed than deploy/README.md
//! records, units and configuration agree, a service tells systemd it is ready only with its
//! ports open and feeds the watchdog from its loop, and `exoctl status` shows per service
//! whether real-time scheduling and memory locking took effect.
//!
//! The systemd tools come with Debian's `systemd` package (`.ci/run` installs it where it is
//! missing). Where one is missing outside CI, the test that needs it says so and skips; in CI
//! (`CI` set) it fails.

use std::collections::BTreeMap;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use exo_config::StackConfig;
use exoctl::stack::{
    ProcessSignal, SIM_SERVICES, SIM_SERVICES_RECORDED, default_bin_dir, send_signal,
};
use integration_tests::{Deployment, TestStack, deployment, repo_root};
use ipc_topics::service_info::ServiceInfoTopic;
use ipc_topics::topics::RECORDER_BUFFER;
use ipc_types::ServiceId;
use ipc_types::service_info::ServiceInfo;
use serde_json::Value;
use service_common::{Receiver, create_node, iceoryx_config};

/// Wall-clock bound of every wait here.
const WAIT: Duration = Duration::from_secs(30);

/// The units in deploy/systemd/, by file name.
fn unit_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(repo_root().join("deploy/systemd"))
        .expect("deploy/systemd")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// The service unit of each binary.
fn unit_of(service: &str) -> String {
    format!("exo-{}.service", service.replace('_', "-"))
}

/// A unit file's `Key=value` lines, per key in file order (comments and sections dropped).
fn unit_settings(text: &str) -> BTreeMap<String, Vec<String>> {
    let mut settings: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('#') || line.starts_with('[') {
            continue;
        }
        if let Some((k, v)) = line.split_once('=') {
            settings
                .entry(k.trim().to_string())
                .or_default()
                .push(v.trim().to_string());
        }
    }
    settings
}

fn read_unit(name: &str) -> BTreeMap<String, Vec<String>> {
    let path = repo_root().join("deploy/systemd").join(name);
    unit_settings(&std::fs::read_to_string(&path).expect("unit file"))
}

/// The path of a systemd tool, or `None` (with a message) where it is missing outside CI.
fn systemd_tool(name: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|p| p.join(name))
            .find(|p| p.is_file())
    });
    match found {
        Some(p) => Some(p),
        None if std::env::var_os("CI").is_some() => {
            panic!("{name} is missing in CI: .ci/run installs Debian's systemd package")
        }
        None => {
            eprintln!("SKIPPED: {name} is not installed (apt-get install systemd); not checked");
            None
        }
    }
}

/// A temporary root with the stack installed by `deploy/install.sh --root` (removed on drop).
struct InstalledTree {
    root: PathBuf,
    output: String,
}

impl InstalledTree {
    fn install(tag: &str, sim: bool) -> InstalledTree {
        let root = std::env::temp_dir().join(format!("exo-install-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let bin_dir = default_bin_dir().expect("bin dir");
        let mut cmd = Command::new(repo_root().join("deploy/install.sh"));
        cmd.arg("--root").arg(&root).arg("--bin-dir").arg(&bin_dir);
        if sim {
            cmd.arg("--sim");
        }
        let out = cmd.stdin(Stdio::null()).output().expect("install.sh runs");
        let output = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(out.status.success(), "install.sh failed: {output}");
        InstalledTree { root, output }
    }

    fn path(&self, on_machine: &str) -> PathBuf {
        self.root.join(on_machine.trim_start_matches('/'))
    }
}

impl Drop for InstalledTree {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

fn mode(path: &Path) -> u32 {
    std::fs::metadata(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .permissions()
        .mode()
        & 0o7777
}

#[test]
fn install_into_a_root_produces_the_expected_tree() {
    if systemd_tool("systemd-sysusers").is_none() {
        return;
    }
    let tree = InstalledTree::install("tree", true);
    for b in SIM_SERVICES_RECORDED
        .iter()
        .map(|s| s.name())
        .chain(["exoctl"])
    {
        let p = tree.path(&format!("/opt/exo/bin/{b}"));
        assert_eq!(mode(&p), 0o755, "{}", p.display());
        assert!(
            tree.output.contains(&format!("/opt/exo/bin/{b}")),
            "{}",
            tree.output
        );
    }
    assert_eq!(
        std::fs::read_link(tree.path("/usr/local/bin/exoctl")).expect("exoctl link"),
        PathBuf::from("/opt/exo/bin/exoctl")
    );
    for unit in unit_names() {
        let installed = tree.path(&format!("/etc/systemd/system/{unit}"));
        assert_eq!(mode(&installed), 0o644, "{unit}");
        assert_eq!(
            std::fs::read(&installed).expect("installed unit"),
            std::fs::read(repo_root().join("deploy/systemd").join(&unit)).expect("unit"),
            "{unit} installed as shipped"
        );
    }
    assert_eq!(
        std::fs::read_link(tree.path("/etc/systemd/system/multi-user.target.wants/exo.target"))
            .expect("exo.target enabled"),
        PathBuf::from("/etc/systemd/system/exo.target")
    );
    assert_eq!(
        std::fs::read_link(tree.path("/etc/systemd/system/exo.target.wants/exo-sim-plant.service"))
            .expect("--sim enables the plant"),
        PathBuf::from("/etc/systemd/system/exo-sim-plant.service")
    );
    for robot in ["armin3.toml", "armin3_lower_arm.toml"] {
        assert!(tree.path(&format!("/etc/exo/robots/{robot}")).is_file());
    }
    assert!(tree.path("/usr/lib/sysusers.d/exo.conf").is_file());
    assert_eq!(
        std::fs::read(tree.path("/etc/udev/rules.d/60-exo-cpu-latency.rules"))
            .expect("the CPU latency udev rule"),
        std::fs::read(repo_root().join("deploy/udev/60-exo-cpu-latency.rules")).expect("rule"),
    );
    assert!(tree.path("/opt/exo/share/doc/deploy/README.md").is_file());
    let passwd = std::fs::read_to_string(tree.path("/etc/passwd")).expect("passwd");
    let exo = passwd
        .lines()
        .find(|l| l.starts_with("exo:"))
        .unwrap_or_else(|| panic!("no exo user in {passwd}"));
    assert!(exo.ends_with(":/usr/sbin/nologin"), "{exo}");
    let uid: u32 = exo
        .split(':')
        .nth(2)
        .and_then(|u| u.parse().ok())
        .expect("uid");
    assert!(uid > 0 && uid < 1000, "a system user: {exo}");

    // The installed configuration is the shipped one, and valid with the installed robot.
    let config = tree.path("/etc/exo/exo.toml");
    assert_eq!(
        std::fs::read(&config).expect("config"),
        std::fs::read(repo_root().join("deploy/etc/exo/exo.toml")).expect("shipped config")
    );
    let loaded = StackConfig::load(&config).expect("the installed configuration is valid");
    assert_eq!(loaded.robot_path, tree.path("/etc/exo/robots/armin3.toml"));
    assert!(
        tree.output.contains("configuration valid"),
        "{}",
        tree.output
    );

    // Without --sim the plant is installed but not part of the target.
    let plain = InstalledTree::install("plain", false);
    assert!(
        plain
            .path("/etc/systemd/system/exo-sim-plant.service")
            .is_file()
    );
    assert!(!plain.path("/etc/systemd/system/exo.target.wants").exists());
}

#[test]
fn a_second_install_keeps_an_edited_configuration() {
    if systemd_tool("systemd-sysusers").is_none() {
        return;
    }
    let tree = InstalledTree::install("edited", false);
    let config = tree.path("/etc/exo/exo.toml");
    let edited = std::fs::read_to_string(&config)
        .expect("config")
        .replace("height_m = 1.70", "height_m = 1.80");
    std::fs::write(&config, &edited).expect("editing the configuration");
    let bin_dir = default_bin_dir().expect("bin dir");
    let out = Command::new(repo_root().join("deploy/install.sh"))
        .arg("--root")
        .arg(&tree.root)
        .arg("--bin-dir")
        .arg(&bin_dir)
        .output()
        .expect("install.sh runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert_eq!(std::fs::read_to_string(&config).expect("config"), edited);
    assert!(tree.path("/etc/exo/exo.toml.new").is_file(), "{text}");
    assert!(
        text.contains("kept the existing /etc/exo/exo.toml"),
        "{text}"
    );
}

#[test]
fn every_unit_passes_systemd_analyze_verify() {
    let Some(analyze) = systemd_tool("systemd-analyze") else {
        return;
    };
    if systemd_tool("systemd-sysusers").is_none() {
        return;
    }
    // Verified where the units will live, with the binaries they start: the installed tree.
    let tree = InstalledTree::install("verify", true);
    for unit in unit_names() {
        let out = Command::new(&analyze)
            .arg("verify")
            // Report this unit's problems, not those of systemd's own units it is ordered
            // against (the tree has none of them).
            .arg("--recursive-errors=no")
            .arg(format!("--root={}", tree.root.display()))
            .arg(format!("/etc/systemd/system/{unit}"))
            .output()
            .expect("systemd-analyze runs");
        let report = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            out.status.success() && report.trim().is_empty(),
            "systemd-analyze verify {unit}: {report}"
        );
    }
}

/// The exposure per unit as deploy/README.md records it.
fn recorded_exposure() -> BTreeMap<String, f64> {
    let readme = std::fs::read_to_string(repo_root().join("deploy/README.md")).expect("README");
    readme
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            match cells.as_slice() {
                ["", unit, value, ""] if unit.ends_with(".service") => {
                    Some((unit.to_string(), value.parse().ok()?))
                }
                _ => None,
            }
        })
        .collect()
}

#[test]
fn no_unit_is_more_exposed_than_the_readme_records() {
    let Some(analyze) = systemd_tool("systemd-analyze") else {
        return;
    };
    if systemd_tool("systemd-sysusers").is_none() {
        return;
    }
    let recorded = recorded_exposure();
    let services: Vec<String> = unit_names()
        .into_iter()
        .filter(|u| u.ends_with(".service"))
        .collect();
    assert_eq!(
        recorded.keys().cloned().collect::<Vec<_>>(),
        services,
        "deploy/README.md records the exposure of every service unit"
    );
    let tree = InstalledTree::install("security", true);
    for unit in services {
        let out = Command::new(&analyze)
            .args(["security", "--offline=true", "--no-pager"])
            .arg(format!("--root={}", tree.root.display()))
            .arg(&unit)
            .output()
            .expect("systemd-analyze runs");
        let text = String::from_utf8_lossy(&out.stdout);
        let marker = format!("Overall exposure level for {unit}: ");
        let exposure: f64 = text
            .lines()
            .find_map(|l| l.split_once(&marker).map(|(_, rest)| rest.to_string()))
            .and_then(|rest| rest.split_whitespace().next()?.parse().ok())
            .unwrap_or_else(|| panic!("no exposure for {unit} in {text}"));
        assert!(
            exposure <= recorded[&unit],
            "{unit}: exposure {exposure} is worse than the {} deploy/README.md records",
            recorded[&unit]
        );
    }
}

#[test]
fn every_service_unit_has_what_the_safety_chain_relies_on() {
    let expect = |unit: &str, settings: &BTreeMap<String, Vec<String>>, key: &str, value: &str| {
        assert!(
            settings
                .get(key)
                .is_some_and(|v| v.iter().any(|x| x == value)),
            "{unit}: {key}={value} missing (has {:?})",
            settings.get(key)
        );
    };
    let target = read_unit("exo.target");
    for service in SIM_SERVICES_RECORDED {
        let unit = unit_of(service.name());
        let s = read_unit(&unit);
        expect(&unit, &s, "Type", "notify");
        expect(&unit, &s, "Restart", "always");
        expect(&unit, &s, "RestartPreventExitStatus", "78");
        expect(&unit, &s, "RemoveIPC", "no");
        expect(&unit, &s, "User", "exo");
        expect(&unit, &s, "RuntimeDirectory", "exo");
        expect(&unit, &s, "RuntimeDirectoryPreserve", "yes");
        expect(&unit, &s, "PartOf", "exo.target");
        expect(&unit, &s, "NoNewPrivileges", "yes");
        expect(&unit, &s, "ProtectSystem", "strict");
        expect(&unit, &s, "ProtectHome", "yes");
        expect(
            &unit,
            &s,
            "ExecStart",
            &format!("/opt/exo/bin/{service} --config /etc/exo/exo.toml"),
        );
        assert!(
            s.contains_key("WatchdogSec") && s.contains_key("RestartSec"),
            "{unit}"
        );
        for forbidden in [
            "Requires",
            "BindsTo",
            "Requisite",
            "DynamicUser",
            "RestrictRealtime",
        ] {
            assert!(
                !s.contains_key(forbidden),
                "{unit} must not set {forbidden}="
            );
        }
        if service == ServiceId::Io {
            expect(&unit, &s, "DevicePolicy", "closed");
        } else {
            expect(&unit, &s, "PrivateDevices", "yes");
        }
        if service == ServiceId::SimPlant {
            // Optional: joins the target only when enabled.
            expect(&unit, &s, "WantedBy", "exo.target");
        } else {
            assert!(
                target["Wants"][0].split_whitespace().any(|u| u == unit),
                "exo.target wants {unit}"
            );
        }
    }
    // The recorder's failure stops nothing: nobody requires it, and it is not real-time.
    let recorder = read_unit("exo-recorder.service");
    assert!(!recorder.contains_key("CPUSchedulingPolicy"));
    expect(
        "exo-recorder.service",
        &recorder,
        "StateDirectory",
        "exo exo/recordings",
    );
    assert!(!target.contains_key("Requires") && !target.contains_key("BindsTo"));
}

#[test]
fn unit_priorities_match_the_configuration_with_io_and_supervisor_highest_of_the_robot() {
    for config in ["deploy/exo.toml", "deploy/etc/exo/exo.toml"] {
        let text = std::fs::read_to_string(repo_root().join(config)).expect("config");
        let parsed: StackConfig = toml::from_str(&text).expect("config parses");
        for service in SIM_SERVICES {
            let unit = unit_of(service.name());
            let s = read_unit(&unit);
            let priority: u64 = s["CPUSchedulingPriority"][0].parse().expect("priority");
            assert_eq!(s["CPUSchedulingPolicy"], vec!["fifo"], "{unit}");
            assert_eq!(
                Some(priority),
                parsed.realtime.priority_of(service.name()),
                "{unit} and {config} [realtime] disagree"
            );
            assert_eq!(s["LimitRTPRIO"], vec![priority.to_string()], "{unit}");
            assert_eq!(s["LimitMEMLOCK"], vec!["infinity"], "{unit}");
        }
        let rt = &parsed.realtime;
        for high in [rt.io_priority, rt.supervisor_priority] {
            assert!(high > rt.estimator_priority && high > rt.controller_priority);
        }
    }
}

/// Every unit's `CPUAffinity=` is the control PC configuration's `[realtime.cpus]` for its
/// service (none where the configuration places it nowhere), so that the process starts where
/// it will run; the repository's configuration places the same way.
#[test]
fn unit_cpu_placement_matches_the_configuration() {
    for config in ["deploy/exo.toml", "deploy/etc/exo/exo.toml"] {
        let text = std::fs::read_to_string(repo_root().join(config)).expect("config");
        let parsed: StackConfig = toml::from_str(&text).expect("config parses");
        for service in SIM_SERVICES_RECORDED {
            let unit = unit_of(service.name());
            let s = read_unit(&unit);
            let expected = parsed.realtime.cpus.of(service.name()).map(|cpus| {
                cpus.iter()
                    .map(u32::to_string)
                    .collect::<Vec<_>>()
                    .join(" ")
            });
            assert_eq!(
                s.get("CPUAffinity").map(|v| v.join(" ")),
                expected,
                "{unit} and {config} [realtime.cpus] disagree"
            );
        }
    }
}

#[test]
fn the_control_pc_configuration_differs_from_the_repository_one_only_in_machine_paths() {
    let read = |p: &str| -> toml::Table {
        toml::from_str(&std::fs::read_to_string(repo_root().join(p)).expect("config"))
            .expect("TOML")
    };
    let mut pc = read("deploy/etc/exo/exo.toml");
    let mut repo = read("deploy/exo.toml");
    let take = |t: &mut toml::Table, section: &str, key: &str| -> Option<toml::Value> {
        t.get_mut(section)?.as_table_mut()?.remove(key)
    };
    assert_eq!(
        take(&mut pc, "ipc", "root_path").and_then(|v| v.as_str().map(String::from)),
        Some("/run/exo/iceoryx2/".to_string()),
        "iceoryx2's root lies in the units' RuntimeDirectory=exo"
    );
    assert_eq!(
        take(&mut pc, "recorder", "directory").and_then(|v| v.as_str().map(String::from)),
        Some("/var/lib/exo/recordings".to_string()),
        "recordings go to the recorder unit's StateDirectory=exo/recordings"
    );
    assert_eq!(
        take(&mut pc, "robot", "file").and_then(|v| v.as_str().map(String::from)),
        Some("robots/armin3.toml".to_string())
    );
    assert_eq!(
        take(&mut pc, "sim", "mode").and_then(|v| v.as_str().map(String::from)),
        Some("realtime".to_string()),
        "on the control PC the cycle runs in real time (a sim plant there is a test bench)"
    );
    assert_eq!(
        take(&mut repo, "sim", "mode").and_then(|v| v.as_str().map(String::from)),
        Some("lockstep".to_string()),
        "from the repository the simulated plant runs in paced simulated time"
    );
    assert_eq!(
        take(&mut pc, "supervisor", "require_recorder").and_then(|v| v.as_bool()),
        Some(true),
        "clinical sessions on the control PC are recorded: no enable without a recorder"
    );
    // Keys of paced lockstep, which the repository's file runs in: refused beside real time.
    for (section, key) in [
        ("ipc", "root_path"),
        ("recorder", "directory"),
        ("robot", "file"),
        ("supervisor", "require_recorder"),
        ("sim", "real_time_factor"),
        ("sim", "lockstep_timeout_ms"),
    ] {
        take(&mut repo, section, key);
    }
    // Sections left empty by the removals compare equal to absent ones.
    let prune = |t: &mut toml::Table| t.retain(|_, v| v.as_table().is_none_or(|s| !s.is_empty()));
    prune(&mut pc);
    prune(&mut repo);
    assert_eq!(
        pc, repo,
        "deploy/etc/exo/exo.toml and deploy/exo.toml differ in more than paths"
    );
}

/// A child process that is killed when the test ends, whatever happens.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Receives datagrams until `done` holds for one; returns all received, in order.
fn receive_until(
    socket: &UnixDatagram,
    what: &str,
    mut done: impl FnMut(&str) -> bool,
) -> Vec<String> {
    let started = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        assert!(
            started.elapsed() < WAIT,
            "no {what} within {WAIT:?}; got {got:?}"
        );
        if let Ok(n) = socket.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).into_owned();
            let finished = done(&text);
            got.push(text);
            if finished {
                return got;
            }
        }
    }
}

/// The service info of `pid`, received on the deployment's topic.
fn service_info_of(deployment: &Deployment, pid: u32) -> ServiceInfo {
    let iox = iceoryx_config(&deployment.loaded.config.ipc).expect("iceoryx2 config");
    let node = create_node("deploytest", &iox).expect("node");
    let rx = Receiver::<ServiceInfoTopic>::open(&node, RECORDER_BUFFER).expect("subscriber");
    let started = Instant::now();
    loop {
        let mut found = None;
        rx.drain(|i| {
            if i.pid == pid {
                found = Some(*i);
            }
        })
        .expect("receive");
        if let Some(info) = found {
            return info;
        }
        assert!(started.elapsed() < WAIT, "no service info of pid {pid}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_service_is_ready_once_its_ports_are_open_and_feeds_the_watchdog_from_its_loop() {
    let deployment = deployment("notify", true, &[]);
    std::fs::create_dir_all(&deployment.dir).expect("dir");
    let socket_path = deployment.dir.join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).expect("notify socket");
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    // The estimator alone: it has no input, so its loop only idles — and still feeds the
    // watchdog, since a service waiting for a dead producer is not hung.
    let child = Command::new(default_bin_dir().expect("bin dir").join("estimator"))
        .arg("--config")
        .arg(&deployment.config_path)
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", "400000")
        .env_remove("WATCHDOG_PID")
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("estimator starts");
    let mut child = Running(child);
    let pid = child.0.id();
    let before_ready = receive_until(&socket, "READY=1", |m| m.starts_with("READY=1"));
    assert_eq!(
        before_ready.len(),
        1,
        "READY=1 is the first message: {before_ready:?}"
    );
    assert!(
        before_ready[0].contains("\nSTATUS=running"),
        "{before_ready:?}"
    );
    // READY=1 comes after the last port: the service info, published after them, is there.
    let info = service_info_of(&deployment, pid);
    assert_eq!(info.service_id(), Some(ipc_types::ServiceId::Estimator));

    let mut keep_alives = 0;
    receive_until(&socket, "three keep-alives", |m| {
        assert_eq!(m, "WATCHDOG=1", "only keep-alives while running");
        keep_alives += 1;
        keep_alives >= 3
    });
    send_signal(pid, ProcessSignal::Terminate).expect("SIGTERM");
    receive_until(&socket, "STOPPING=1", |m| m == "STOPPING=1");
    let status = child.0.wait().expect("exit");
    assert_eq!(status.code(), Some(service_common::exit::OK));
}

#[test]
fn status_shows_that_lockstep_runs_without_real_time_settings_and_why() {
    let mut stack = TestStack::start("statusrt", true, &[]);
    stack.wait_state(ipc_types::SafetyState::Ready);
    let report = integration_tests::exoctl_status_json(&stack.deployment.config_path, false);
    for service in SIM_SERVICES {
        let rt = &report["services"][service.name()]["realtime"];
        assert!(
            rt.is_object(),
            "{service}: no real-time report in {report:#}"
        );
        for setting in ["sched_fifo", "memory_lock", "stack_prefault"] {
            assert_eq!(
                rt[setting]["requested"], true,
                "{service} {setting}: {rt:#}"
            );
            assert_eq!(
                rt[setting]["in_effect"], false,
                "{service} {setting}: {rt:#}"
            );
            assert_eq!(
                rt[setting]["note"], "lockstep",
                "{service} {setting}: {rt:#}"
            );
        }
        assert_eq!(rt["sched_fifo"]["priority"], Value::Null, "{service}");
        assert_eq!(
            rt["sched_fifo"]["requested_priority"].as_u64(),
            stack
                .deployment
                .loaded
                .config
                .realtime
                .priority_of(service.name()),
            "{service}"
        );
    }
}

/// Policy and priority of `pid`, and its locked memory in KiB, as the kernel reports them.
fn kernel_view(pid: u32) -> (u32, u32, u64) {
    use service_common::procfs::{Task, stat, status};
    let stat = stat(Task::Pid(pid)).expect("stat");
    let locked = status(Task::Pid(pid))
        .expect("status")
        .locked_kib()
        .expect("VmLck");
    (stat.policy, stat.rt_priority, locked)
}

#[test]
fn status_shows_the_real_time_settings_a_service_has_as_the_kernel_reports_them() {
    // One idle real-time service (its FIFO priority costs nothing while it waits): whether it
    // may use SCHED_FIFO and lock memory depends on this machine; what status reports must
    // match what the kernel says, either way.
    let deployment = deployment("statuskernel", false, &[]);
    let child = Command::new(default_bin_dir().expect("bin dir").join("estimator"))
        .arg("--config")
        .arg(&deployment.config_path)
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("estimator starts");
    let child = Running(child);
    let pid = child.0.id();
    service_info_of(&deployment, pid);
    let report = integration_tests::exoctl_status_json(&deployment.config_path, true);
    let entry = &report["services"]["estimator"];
    assert_eq!(entry["pid"].as_u64(), Some(u64::from(pid)), "{report:#}");
    let rt = &entry["realtime"];
    let (policy, priority, locked_kib) = kernel_view(pid);
    let fifo = policy == 1;
    assert_eq!(rt["sched_fifo"]["in_effect"], fifo, "{rt:#}");
    assert_eq!(rt["sched_fifo"]["requested"], true, "{rt:#}");
    if fifo {
        assert_eq!(
            rt["sched_fifo"]["priority"].as_u64(),
            Some(u64::from(priority))
        );
        assert_eq!(rt["sched_fifo"]["note"], "applied", "{rt:#}");
    } else {
        assert_ne!(rt["sched_fifo"]["note"], "applied", "{rt:#}");
    }
    assert_eq!(rt["memory_lock"]["in_effect"], locked_kib > 0, "{rt:#}");
    assert_eq!(rt["stack_prefault"]["in_effect"], true, "{rt:#}");
}

#[test]
fn under_systemd_the_units_start_restart_alone_catch_a_hang_and_refuse_a_bad_configuration() {
    // deploy/nspawn-check.sh boots the installed tree under a real systemd (systemd-nspawn on
    // the host's /usr with a volatile root) and checks the stack from inside; see the script.
    if systemd_tool("systemd-nspawn").is_none() || systemd_tool("systemd-sysusers").is_none() {
        return;
    }
    let root = service_common::procfs::status(service_common::procfs::Task::Own)
        .expect("own status")
        .effective_uid()
        == Some(0);
    if !root {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI runs as root: systemd-nspawn needs it"
        );
        eprintln!("SKIPPED: systemd-nspawn needs root; not checked");
        return;
    }
    let out = Command::new(repo_root().join("deploy/nspawn-check.sh"))
        .arg("--bin-dir")
        .arg(default_bin_dir().expect("bin dir"))
        .stdin(Stdio::null())
        .output()
        .expect("nspawn-check.sh runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "deploy/nspawn-check.sh failed:\n{text}"
    );
    for check in [
        "ok   exo-supervisor active",
        "ok   exoctl status shows real-time settings",
        "ok   stack ready, every publisher attested as its unit's",
        "ok   every shared-memory segment and iceoryx2 file is the user exo's alone",
        "ok   another local user reaches no port",
        "ok   a process of exo outside the units cannot read a service's environment or executable",
        "ok   recording key: not exo's file, exo reads the recorder's credential, another user reads neither it nor the recordings",
        "ok   hand-started controller holds the command slot",
        "ok   controller unit waits: ",
        "ok   supervisor latched foreign_publisher",
        "ok   controller unit took its slot once the hand-started one was gone, without a restart",
        "ok   killed controller restarted",
        "ok   io untouched by the controller's restart",
        "ok   stopped estimator caught by the watchdog and restarted",
        "ok   bad configuration: exit 78, not restarted",
        "ok   exo.target stopped",
    ] {
        assert!(text.contains(check), "{check:?} missing:\n{text}");
    }
}
