//! A service started with a broken configuration exits with the configuration exit code and a
//! message naming the file, the key, the value and what is allowed; it never comes up half-way.

use std::path::Path;
use std::process::{Command, Stdio};

use exoctl::stack::{SIM_SERVICES, default_bin_dir};
use service_common::exit;

fn robot_file() -> String {
    integration_tests::repo_root()
        .join("robots/armin3.toml")
        .to_string_lossy()
        .into_owned()
}

/// Runs `service --config <file with text>`; returns (exit code, stderr).
fn start_with(dir: &Path, service: &str, name: &str, text: &str) -> (Option<i32>, String) {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("writing the test configuration");
    let out = Command::new(default_bin_dir().expect("bin dir").join(service))
        .arg("--config")
        .arg(&path)
        .stdin(Stdio::null())
        .output()
        .expect("the service runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn every_service_refuses_a_bad_configuration_with_the_configuration_exit_code() {
    let dir = std::env::temp_dir().join(format!("exo-config-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let robot = robot_file();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "out_of_range.toml",
            format!("[robot]\nfile = {robot:?}\n[cycle]\nrate_hz = 50000\n"),
            vec!["out_of_range.toml", "cycle.rate_hz", "50000", "100 to 8000"],
        ),
        (
            "wrong_type.toml",
            format!("[robot]\nfile = {robot:?}\n[patient]\nheight_m = \"tall\"\n"),
            vec!["wrong_type.toml", "height_m", "tall"],
        ),
        (
            "unknown_key.toml",
            format!("[robot]\nfile = {robot:?}\n[supervisor]\nmax_stale_cycels = 3\n"),
            vec!["unknown_key.toml", "max_stale_cycels"],
        ),
        (
            "missing_robot.toml",
            "[robot]\nfile = \"no_such_robot.toml\"\n".to_string(),
            vec!["missing_robot.toml", "robot.file", "no_such_robot.toml"],
        ),
        (
            "per_joint_list.toml",
            format!("[controller]\nkp_nm_per_rad = [1.0, 2.0]\n[robot]\nfile = {robot:?}\n"),
            vec!["per_joint_list.toml", "controller.kp_nm_per_rad", "4"],
        ),
    ];
    for service in SIM_SERVICES {
        for (name, text, expected) in &cases {
            let (code, stderr) = start_with(&dir, service, name, text);
            assert_eq!(
                code,
                Some(exit::CONFIG_INVALID),
                "{service} with {name}: {stderr}"
            );
            for needle in expected {
                assert!(
                    stderr.contains(needle),
                    "{service} with {name}: {needle:?} missing from {stderr}"
                );
            }
        }
    }

    // A malformed robot file is named with the key that is wrong.
    let text = std::fs::read_to_string(robot_file()).expect("robot file");
    let broken = text.replacen("current_limit_a = 3.0", "current_limit_a = -3.0", 1);
    assert_ne!(broken, text, "the robot file has an axis with a 3 A limit");
    let robot_path = dir.join("broken_robot.toml");
    std::fs::write(&robot_path, broken).expect("writing the robot file");
    let (code, stderr) = start_with(
        &dir,
        "io",
        "broken_robot_config.toml",
        &format!("[robot]\nfile = {:?}\n", robot_path.to_string_lossy()),
    );
    assert_eq!(code, Some(exit::CONFIG_INVALID), "{stderr}");
    assert!(
        stderr.contains("broken_robot.toml") && stderr.contains("current_limit_a"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
