//! Whether two configuration files set up the same stack: what `exoctl status` compares the
//! file it was given with the file the services run (for `exoctl up`, the copy
//! [`crate::effective_config`] wrote). Bytes and hashes differ for such a copy (its robot file
//! is made absolute, its layout is `toml`'s), so the comparison is of what the services read:
//! the typed sections, with every path resolved as the services resolve it, and the robot
//! file's text. What differs is named key by key.

use std::path::{Path, PathBuf};

use exo_config::{LoadedConfig, StackConfig};

/// A path as the services use it: absolute, and canonical where it exists.
fn resolved(path: &Path) -> PathBuf {
    path.canonicalize()
        .or_else(|_| std::path::absolute(path))
        .unwrap_or_else(|_| path.to_path_buf())
}

/// `loaded`'s configuration with its file paths resolved from its own file's folder.
fn normalised(loaded: &LoadedConfig) -> StackConfig {
    let file = resolved(&loaded.path);
    let mut config = loaded.config.clone();
    config.robot.file = resolved(&loaded.robot_path);
    config.recorder.directory = resolved(&config.recorder.directory_for(&file));
    config.recorder.key_file = config
        .recorder
        .key_file_for(&file)
        .map(|k| resolved(&k))
        .unwrap_or_default();
    config
}

/// The dotted keys of `section` in which two configuration texts differ (set in one only, or
/// to different values).
fn differing_keys(a: &str, b: &str, section: &str) -> Vec<String> {
    let table = |text: &str| -> toml::Table {
        toml::from_str::<toml::Table>(text)
            .ok()
            .and_then(|t| t.get(section).and_then(|s| s.as_table()).cloned())
            .unwrap_or_default()
    };
    let (a, b) = (table(a), table(b));
    let mut keys: Vec<String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| format!("{section}.{k}"))
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

/// What differs between two loaded configurations for the services: the keys of every section
/// whose settings differ (the section's name where no key tells), and `robot file` where the
/// robot descriptions' texts differ. Empty: the same stack.
pub fn differences(a: &LoadedConfig, b: &LoadedConfig) -> Vec<String> {
    let (ca, cb) = (normalised(a), normalised(b));
    let mut out = Vec::new();
    let mut section = |name: &str, same: bool| {
        if same {
            return;
        }
        let mut keys = differing_keys(&a.text, &b.text, name);
        if name == "robot" {
            // Only the file named matters, and its text is compared below.
            keys.retain(|k| k != "robot.file");
            if keys.is_empty() {
                keys.push("robot.file".into());
            }
        }
        if keys.is_empty() {
            keys.push(name.to_string());
        }
        out.extend(keys);
    };
    section(
        "robot",
        ca.robot == cb.robot && a.robot_text == b.robot_text,
    );
    section("patient", ca.patient == cb.patient);
    section("cycle", ca.cycle == cb.cycle);
    section("ipc", ca.ipc == cb.ipc);
    section("sim", ca.sim == cb.sim);
    section("realtime", ca.realtime == cb.realtime);
    section("io", ca.io == cb.io);
    section("estimator", ca.estimator == cb.estimator);
    section("controller", ca.controller == cb.controller);
    section("supervisor", ca.supervisor == cb.supervisor);
    section("plant", ca.plant == cb.plant);
    section("recorder", ca.recorder == cb.recorder);
    if ca.robot == cb.robot && a.robot_text != b.robot_text {
        out.push("robot file".into());
    }
    out
}

/// The configuration file a service was started with, from its command line (`--config FILE`
/// or `--config=FILE`), resolved against its working directory. `None` if it is not ours to
/// read or names none.
pub fn config_file_of(pid: u32) -> Option<PathBuf> {
    use service_common::procfs::{Task, cmdline, cwd};
    let args = cmdline(Task::Pid(pid)).ok()?;
    let file = config_argument(&args)?;
    if file.is_absolute() {
        Some(file)
    } else {
        Some(cwd(Task::Pid(pid)).ok()?.join(file))
    }
}

/// The value of `--config` in a command line.
fn config_argument(args: &[String]) -> Option<PathBuf> {
    args.iter().enumerate().skip(1).find_map(|(i, a)| {
        if a == "--config" {
            args.get(i + 1).map(PathBuf::from)
        } else {
            a.strip_prefix("--config=").map(PathBuf::from)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_config() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/exo.toml")
    }

    #[test]
    fn a_copy_written_for_a_run_sets_up_the_same_stack() {
        let dir = std::env::temp_dir().join(format!("exoctl-config-diff-{}", std::process::id()));
        let source = StackConfig::load(&repo_config()).expect("repository configuration");
        let copy = crate::effective_config(&repo_config(), &dir.join("same.toml"), &[])
            .and_then(|p| Ok(StackConfig::load(&p)?))
            .expect("copy");
        assert_ne!(source.text, copy.text, "the copy is another text");
        assert_eq!(differences(&source, &copy), Vec::<String>::new());

        let other = crate::effective_config(
            &repo_config(),
            &dir.join("other.toml"),
            &[
                ("controller.soft_rom_margin_rad", toml::Value::Float(0.0)),
                ("sim.real_time_factor", toml::Value::Float(0.0)),
            ],
        )
        .and_then(|p| Ok(StackConfig::load(&p)?))
        .expect("other");
        assert_eq!(
            differences(&source, &other),
            ["sim.real_time_factor", "controller.soft_rom_margin_rad"]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_configuration_file_comes_from_the_command_line() {
        let args = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            config_argument(&args(&["/bin/io", "--config", "/tmp/x.toml"])),
            Some(PathBuf::from("/tmp/x.toml"))
        );
        assert_eq!(
            config_argument(&args(&["io", "--config=a.toml"])),
            Some(PathBuf::from("a.toml"))
        );
        assert_eq!(config_argument(&args(&["io", "--config"])), None);
        assert_eq!(config_argument(&args(&["--config"])), None);
    }
}
