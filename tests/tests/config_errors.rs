//! Every service started with a broken configuration — a missing key (also `io.backend`), a
//! value of the wrong type or out of range, an unknown key, a `[sim]` key that cannot apply (a
//! lockstep key beside real time, any `[sim]` beside a hardware backend), a robot file that is missing, malformed or holds a value no
//! robot of its kind can have, no file at all —
//! exits with the configuration exit code (78, which systemd's `RestartPreventExitStatus=` does
//! not restart) and a message naming the file, the key, the value and what is allowed; it never
//! comes up half-way. `--check-config` says the same without starting anything.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use exoctl::stack::{SIM_SERVICES_RECORDED, default_bin_dir};
use service_common::exit;

fn robot_file() -> PathBuf {
    integration_tests::repo_root().join("robots/armin3.toml")
}

/// Runs `service --config <path> [extra]`; returns (exit code, stderr).
fn start(service: &str, config: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(default_bin_dir().expect("bin dir").join(service))
        .arg("--config")
        .arg(config)
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .expect("the service runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// One broken configuration: file name, text, what the message must name.
struct Case {
    name: &'static str,
    text: String,
    expected: Vec<String>,
}

fn cases(dir: &Path) -> Vec<Case> {
    let robot = robot_file().to_string_lossy().into_owned();
    let robot_text = std::fs::read_to_string(robot_file()).expect("robot file");
    // A robot file with a value out of range, and one that is not TOML at all.
    let bad_limit = robot_text.replacen("current_limit_a = 3.0", "current_limit_a = -3.0", 1);
    assert_ne!(
        bad_limit, robot_text,
        "the robot file has an axis with a 3 A limit"
    );
    let bad_limit_path = dir.join("bad_limit_robot.toml");
    std::fs::write(&bad_limit_path, bad_limit).expect("writing the robot file");
    // A robot file whose value is positive but no robot of its kind can have.
    let implausible = robot_text.replacen("current_limit_a = 3.0", "current_limit_a = 1e6", 1);
    let implausible_path = dir.join("implausible_robot.toml");
    std::fs::write(&implausible_path, implausible).expect("writing the robot file");
    let garbled_path = dir.join("garbled_robot.toml");
    let cut = robot_text
        .find("[[joints]]")
        .unwrap_or(robot_text.len() / 2);
    std::fs::write(&garbled_path, format!("{}joints = [\n", &robot_text[..cut]))
        .expect("writing the robot file");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    vec![
        Case {
            name: "missing_key.toml",
            text: "[robot]\n[cycle]\nrate_hz = 1000\n".into(),
            expected: s(&["missing_key.toml", "missing field `file`", "[robot]"]),
        },
        Case {
            name: "wrong_type.toml",
            text: format!("[robot]\nfile = {robot:?}\n[patient]\nheight_m = \"tall\"\n"),
            expected: s(&["wrong_type.toml", "height_m", "tall", "invalid type"]),
        },
        Case {
            name: "out_of_range.toml",
            text: format!("[robot]\nfile = {robot:?}\n[cycle]\nrate_hz = 50000\n"),
            expected: s(&["out_of_range.toml", "cycle.rate_hz", "50000", "100 to 8000"]),
        },
        Case {
            name: "placement.toml",
            text: format!("[robot]\nfile = {robot:?}\n[realtime.cpus]\nio = [0, 0]\n"),
            expected: s(&[
                "placement.toml",
                "realtime.cpus.io",
                "[0, 0]",
                "distinct CPU numbers",
            ]),
        },
        Case {
            name: "cpu_latency.toml",
            text: format!("[robot]\nfile = {robot:?}\n[realtime]\ncpu_latency_us = 20000\n"),
            expected: s(&[
                "cpu_latency.toml",
                "realtime.cpu_latency_us",
                "20000",
                "0 to 10000",
            ]),
        },
        Case {
            name: "no_backend.toml",
            text: format!("[robot]\nfile = {robot:?}\n[cycle]\nrate_hz = 1000\n"),
            expected: s(&[
                "no_backend.toml",
                "io.backend",
                "\"sim_plant\"",
                "\"ethercat\"",
            ]),
        },
        Case {
            name: "lockstep_key_in_real_time.toml",
            text: format!(
                "[robot]\nfile = {robot:?}\n[io]\nbackend = \"sim_plant\"\n[sim]\nmode = \"realtime\"\n\
                 real_time_factor = 1.0\n"
            ),
            expected: s(&[
                "lockstep_key_in_real_time.toml",
                "sim.real_time_factor",
                "1.0",
                "sim.mode = \"realtime\"",
            ]),
        },
        Case {
            name: "lockstep_timeout_in_real_time.toml",
            text: format!(
                "[robot]\nfile = {robot:?}\n[io]\nbackend = \"sim_plant\"\n[sim]\nmode = \"realtime\"\n\
                 lockstep_timeout_ms = 100\n"
            ),
            expected: s(&[
                "lockstep_timeout_in_real_time.toml",
                "sim.lockstep_timeout_ms",
                "100",
            ]),
        },
        Case {
            name: "sim_on_hardware.toml",
            text: format!(
                "[robot]\nfile = {robot:?}\n[io]\nbackend = \"ethercat\"\n[sim]\nseed = 2\n"
            ),
            expected: s(&[
                "sim_on_hardware.toml",
                "sim.seed",
                "io.backend = \"ethercat\"",
                "real time",
            ]),
        },
        Case {
            name: "unknown_key.toml",
            text: format!("[robot]\nfile = {robot:?}\n[supervisor]\nmax_stale_cycels = 3\n"),
            expected: s(&["unknown_key.toml", "max_stale_cycels", "unknown field"]),
        },
        Case {
            name: "per_joint_list.toml",
            text: format!("[controller]\nkp_nm_per_rad = [1.0, 2.0]\n[robot]\nfile = {robot:?}\n"),
            expected: s(&["per_joint_list.toml", "controller.kp_nm_per_rad", "4"]),
        },
        Case {
            name: "unknown_robot_file.toml",
            text: "[robot]\nfile = \"no_such_robot.toml\"\n".into(),
            expected: s(&[
                "unknown_robot_file.toml",
                "robot.file",
                "no_such_robot.toml",
            ]),
        },
        Case {
            name: "robot_value_out_of_range.toml",
            text: format!("[robot]\nfile = {:?}\n", bad_limit_path.to_string_lossy()),
            expected: s(&["robot.file", "bad_limit_robot.toml", "current_limit_a"]),
        },
        Case {
            name: "robot_value_implausible.toml",
            text: format!("[robot]\nfile = {:?}\n", implausible_path.to_string_lossy()),
            expected: s(&[
                "robot.file",
                "implausible_robot.toml",
                "joints[2].actuator.current_limit_a",
                "1000000",
                "plausible range",
            ]),
        },
        Case {
            name: "robot_not_toml.toml",
            text: format!("[robot]\nfile = {:?}\n", garbled_path.to_string_lossy()),
            expected: s(&["robot.file", "garbled_robot.toml", "TOML parse error"]),
        },
    ]
}

#[test]
fn every_service_refuses_a_bad_configuration_with_the_configuration_exit_code() {
    let dir = std::env::temp_dir().join(format!("exo-config-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cases = cases(&dir);
    for case in &cases {
        std::fs::write(dir.join(case.name), &case.text).expect("writing the test configuration");
    }
    for service in SIM_SERVICES_RECORDED {
        for case in &cases {
            for extra in [&[][..], &["--check-config"][..]] {
                let (code, stderr) = start(service.name(), &dir.join(case.name), extra);
                assert_eq!(
                    code,
                    Some(exit::CONFIG_INVALID),
                    "{service} {extra:?} with {}: {stderr}",
                    case.name
                );
                assert!(
                    stderr.contains("configuration invalid"),
                    "{service} with {}: {stderr}",
                    case.name
                );
                for needle in &case.expected {
                    assert!(
                        stderr.contains(needle.as_str()),
                        "{service} with {}: {needle:?} missing from {stderr}",
                        case.name
                    );
                }
            }
        }
        // No file at all.
        let missing = dir.join("no_such_config.toml");
        let (code, stderr) = start(service.name(), &missing, &[]);
        assert_eq!(code, Some(exit::CONFIG_INVALID), "{service}: {stderr}");
        assert!(
            stderr.contains("no_such_config.toml") && stderr.contains("cannot read"),
            "{service}: {stderr}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_config_accepts_a_valid_configuration_and_opens_no_shared_memory() {
    let deployment = integration_tests::deployment("checkconfig", false, &[]);
    for service in SIM_SERVICES_RECORDED {
        let (code, stderr) = start(service.name(), &deployment.config_path, &["--check-config"]);
        assert_eq!(code, Some(exit::OK), "{service}: {stderr}");
        assert!(
            stderr.contains("configuration valid") && stderr.contains("ARMin III"),
            "{service}: {stderr}"
        );
    }
    assert!(
        !deployment.root_path.exists(),
        "--check-config created iceoryx2's root path {}",
        deployment.root_path.display()
    );
}
