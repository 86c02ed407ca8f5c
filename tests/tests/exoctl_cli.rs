//! The operator's command line against a stack that `exoctl up --sim --lockstep` brought up:
//! every operator command over iceoryx2, restart of a service that exits (as systemd's
//! `Restart=always` would), and the whole stack ending with exoctl.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use exoctl::link::{Latest, Link};
use exoctl::stack::{ProcessSignal, default_bin_dir, send_signal};
use integration_tests::{Deployment, deployment};
use ipc_types::{ControlMode, SafetyState};
use service_common::live_nodes;

struct Up {
    child: Child,
}

impl Drop for Up {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn exoctl(d: &Deployment, args: &[&str]) -> (i32, String) {
    let out = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
        .arg("--config")
        .arg(&d.config_path)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("exoctl runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code().unwrap_or(-1), text)
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let started = Instant::now();
    while !done() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn state(link: &Link, latest: &mut Latest) -> Option<SafetyState> {
    link.poll(latest, |_| {}).expect("poll");
    latest.status.and_then(|s| s.safety_state())
}

#[test]
fn operator_commands_drive_a_stack_that_exoctl_up_supervises() {
    let d = deployment("cli", true, &[]);
    let (mut up, link) = up_ready(&d, &d.config_path);
    let mut latest = Latest::default();

    // Enabling without the dead-man is refused, and says why.
    let (code, text) = exoctl(&d, &["enable"]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("refused") && text.contains("dead"), "{text}");

    let (code, text) = exoctl(&d, &["deadman", "press"]);
    assert_eq!(code, 0, "{text}");
    wait_for("dead-man held", || {
        link.poll(&mut latest, |_| {}).expect("poll");
        latest
            .status
            .is_some_and(|s| s.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
    });
    let (code, text) = exoctl(&d, &["enable"]);
    assert_eq!(code, 0, "{text}");
    wait_for("enabled", || {
        state(&link, &mut latest) == Some(SafetyState::Enabled)
    });

    // A move outside the range of motion is refused and names the joint.
    let (code, text) = exoctl(&d, &["move", "--to", "200,0,0,20"]);
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("out of range") && text.contains("arm_elevation"),
        "{text}"
    );
    let (code, text) = exoctl(&d, &["move", "--to", "80,10,0,40", "--duration", "1.5"]);
    assert_eq!(code, 0, "{text}");
    wait_for("the arm at the target", || {
        link.poll(&mut latest, |_| {}).expect("poll");
        latest.truth.is_some_and(|t| {
            (t.q[0].to_degrees() - 80.0).abs() < 0.5 && (t.q[3].to_degrees() - 40.0).abs() < 0.5
        })
    });
    // Zero torque with power on would drop the raised arm: refused, and says why.
    let (code, text) = exoctl(&d, &["mode", "passive"]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("not at rest"), "{text}");
    let (code, text) = exoctl(&d, &["mode", "transparent"]);
    assert_eq!(code, 0, "{text}");
    wait_for("transparent mode", || {
        link.poll(&mut latest, |_| {}).expect("poll");
        latest
            .command
            .is_some_and(|c| c.mode == ControlMode::Transparent.as_u32())
    });
    let (code, text) = exoctl(&d, &["mode", "flying"]);
    assert_ne!(code, 0, "{text}");

    let (code, text) = exoctl(&d, &["status"]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("state:  enabled"), "{text}");

    // The e-stop latches a fault; reset is refused while it is pressed.
    let (code, text) = exoctl(&d, &["estop", "press"]);
    assert_eq!(code, 0, "{text}");
    wait_for("fault", || {
        state(&link, &mut latest) == Some(SafetyState::Fault)
    });
    let (code, text) = exoctl(&d, &["reset"]);
    assert_eq!(code, 2, "{text}");
    let (code, text) = exoctl(&d, &["estop", "release"]);
    assert_eq!(code, 0, "{text}");
    let mut reset_ok = false;
    wait_for("reset accepted", || {
        reset_ok = exoctl(&d, &["reset"]).0 == 0;
        reset_ok
    });
    wait_for("ready after reset", || {
        state(&link, &mut latest) == Some(SafetyState::Ready)
    });

    // A service that dies is restarted; the others stay.
    let nodes = live_nodes(&link.iox);
    let pid_of = |nodes: &[service_common::LiveNode], name: &str| {
        nodes.iter().find(|n| n.name == name).map(|n| n.pid)
    };
    let estimator = pid_of(&nodes, "estimator").expect("estimator running");
    let io_pid = pid_of(&nodes, "io").expect("io running");
    send_signal(estimator as u32, ProcessSignal::Kill).expect("kill");
    wait_for("estimator restarted", || {
        let nodes = live_nodes(&link.iox);
        pid_of(&nodes, "estimator").is_some_and(|p| p != estimator)
    });
    assert_eq!(pid_of(&live_nodes(&link.iox), "io"), Some(io_pid));

    // Ending exoctl ends the stack.
    send_signal(up.child.id(), ProcessSignal::Terminate).expect("SIGTERM");
    let started = Instant::now();
    let status = loop {
        if let Some(s) = up.child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "exoctl up did not end"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "exoctl up exited with {status}");
    wait_for("no service left", || {
        live_nodes(&link.iox).iter().all(|n| n.name == "exoctl")
    });
}

fn exoctl_bare(args: &[&str], env: &[(&str, &std::ffi::OsStr)]) -> (i32, String) {
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.args(args).stdin(Stdio::null()).env_remove("EXO_CONFIG");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("exoctl runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code().unwrap_or(-1), text)
}

#[test]
fn the_demo_and_the_campaign_explain_themselves() {
    let (code, demo) = exoctl_bare(&["demo", "--help"], &[]);
    assert_eq!(code, 0, "{demo}");
    for text in [
        "reach exercise",
        "--realtime",
        "CLOCK_MONOTONIC",
        "--fast",
        "--real-time-factor",
        "--json",
        "--bin-dir",
    ] {
        assert!(demo.contains(text), "`demo --help` lacks {text:?}:\n{demo}");
    }
    let (code, campaign) = exoctl_bare(&["campaign", "--help"], &[]);
    assert_eq!(code, 0, "{campaign}");
    assert!(campaign.contains("fault catalogue"), "{campaign}");
    assert!(
        !campaign.contains("reach exercise"),
        "the demo's text sits on the campaign:\n{campaign}"
    );
    // --realtime and --fast contradict each other.
    let (code, both) = exoctl_bare(&["demo", "--realtime", "--fast"], &[]);
    assert_eq!(code, 2, "{both}");
}

#[test]
fn exo_config_names_the_configuration_file() {
    let d = deployment("exoconfig", true, &[]);
    // No stack runs under this deployment's prefix: status answers 3 (no stack), which means it
    // read the file EXO_CONFIG named.
    let (code, text) = exoctl_bare(
        &["status", "--json"],
        &[("EXO_CONFIG", d.config_path.as_os_str())],
    );
    assert_eq!(code, 3, "{text}");
    // A file that does not exist is named in the error.
    let missing = d.dir.join("no-such.toml");
    let (code, text) = exoctl_bare(&["status"], &[("EXO_CONFIG", missing.as_os_str())]);
    assert_eq!(code, service_common::exit::CONFIG_INVALID, "{text}");
    assert!(text.contains("no-such.toml"), "{text}");
    // --config wins over EXO_CONFIG.
    let config = d.config_path.to_string_lossy().into_owned();
    let (code, text) = exoctl_bare(
        &["--config", &config, "status", "--json"],
        &[("EXO_CONFIG", missing.as_os_str())],
    );
    assert_eq!(code, 3, "{text}");
}

/// Starts `exoctl up --sim --lockstep` on `config` (of deployment `d`) and waits until the
/// stack is Ready.
fn up_ready(d: &Deployment, config: &std::path::Path) -> (Up, Link) {
    let up = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
        .arg("--config")
        .arg(config)
        .args(["up", "--sim", "--lockstep"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("exoctl up starts");
    let up = Up { child: up };
    let link = Link::open(&d.loaded.config.ipc).expect("link");
    let mut latest = Latest::default();
    wait_for("ready", || {
        state(&link, &mut latest) == Some(SafetyState::Ready)
    });
    (up, link)
}

/// Runs exoctl with its stdout a pipe whose reader goes away: after the first line, or (when
/// `first_line` is false) before exoctl writes anything. Returns the exit code and stderr.
fn exoctl_into_closed_pipe(
    config: &std::path::Path,
    args: &[&str],
    first_line: bool,
) -> (i32, String) {
    use std::io::{BufRead, BufReader, Read};
    let mut child = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
        .arg("--config")
        .arg(config)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("exoctl runs");
    let stdout = child.stdout.take().expect("stdout pipe");
    if first_line {
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("first line");
        assert!(!line.is_empty(), "exoctl {args:?} wrote nothing");
    } else {
        drop(stdout);
    }
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .expect("stderr pipe")
        .read_to_string(&mut stderr)
        .expect("stderr");
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "exoctl {args:?} did not end"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    (status.code().unwrap_or(-1), stderr)
}

#[test]
fn status_of_an_up_stack_survives_a_closed_pipe_and_raises_no_false_configuration_alarm() {
    let d = deployment("clistatus", true, &[]);
    // The operator's own file: the deployment's settings with a note of the operator's, so
    // that exoctl up's copy of it (written by `toml`, without the comment) hashes otherwise.
    let operator = d.dir.join("operator.toml");
    let text = std::fs::read_to_string(&d.config_path).expect("deployment configuration");
    std::fs::write(&operator, format!("# the operator's notes\n{text}")).expect("operator file");
    let (_up, _link) = up_ready(&d, &operator);

    // `exoctl status | head -1`: the reader leaves; exoctl ends quietly with its own code.
    for args in [&["status"][..], &["status", "--json"][..]] {
        for first_line in [true, false] {
            let (code, stderr) = exoctl_into_closed_pipe(&operator, args, first_line);
            assert_eq!(
                code, 0,
                "exoctl {args:?} (first line read: {first_line}): {stderr}"
            );
            assert!(
                !stderr.contains("panicked") && !stderr.contains("Broken pipe"),
                "exoctl {args:?}: {stderr}"
            );
        }
    }

    // The services run exoctl up's copy of the file: the same settings, no alarm.
    let out = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
        .arg("--config")
        .arg(&operator)
        .arg("status")
        .stdin(Stdio::null())
        .output()
        .expect("exoctl runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(!text.to_lowercase().contains("differs"), "{text}");
    assert!(!text.contains("MISMATCH"), "{text}");
    assert!(text.contains("the same settings as this file"), "{text}");
    let out = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
        .arg("--config")
        .arg(&operator)
        .args(["status", "--json"])
        .stdin(Stdio::null())
        .output()
        .expect("exoctl runs");
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("status --json is JSON");
    let config = &report["config"];
    assert_eq!(config["compared_with_file"], "equivalent", "{config}");
    assert_eq!(config["differences"], serde_json::json!([]), "{config}");
    assert_eq!(config["services_agree"], true, "{config}");
    let services_file = config["services_file"]
        .as_str()
        .expect("the services' file");
    assert_ne!(
        std::path::Path::new(services_file),
        operator.as_path(),
        "exoctl up runs its own copy"
    );
    assert_ne!(config["services_hash"], config["hash"], "{config}");
    for (name, s) in report["services"].as_object().expect("services") {
        assert_eq!(s["config_agrees"], true, "{name}: {s}");
        assert_eq!(
            s["config_file"].as_str(),
            Some(services_file),
            "{name}: {s}"
        );
    }
}
