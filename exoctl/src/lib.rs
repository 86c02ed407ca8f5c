//! exoctl library: what the command line and the integration tests share — bringing a simulated
//! stack up as child processes ([`stack`]), talking to it over iceoryx2 ([`link`]), and writing
//! the effective configuration of a run ([`effective_config`]).

pub mod campaign;
pub mod config_diff;
pub mod faults;
pub mod link;
pub mod out;
pub mod replay;
pub mod report;
pub mod session;
pub mod stack;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The configuration's keys besides `robot.file` that hold a path relative to the file's folder
/// (`exo_config::RecorderConfig::directory_for`, `key_file_for`).
const RELATIVE_PATH_KEYS: [&str; 2] = ["recorder.directory", "recorder.key_file"];

/// Writes a copy of the configuration at `source` to `dest` with `robot.file` made absolute and
/// `overrides` (dotted key, TOML value) applied, so that a run (lockstep, a test prefix) never
/// edits the operator's file. Returns `dest`.
pub fn effective_config(
    source: &Path,
    dest: &Path,
    overrides: &[(&str, toml::Value)],
) -> Result<PathBuf> {
    effective_config_edited(source, dest, &[], overrides)
}

/// As [`effective_config`], with the dotted keys `removals` taken out of the copy before the
/// overrides apply (a real-time run drops the keys that apply in lockstep only, which the
/// configuration refuses beside `sim.mode = "realtime"`). A section left empty by a removal
/// stays, empty.
pub fn effective_config_edited(
    source: &Path,
    dest: &Path,
    removals: &[&str],
    overrides: &[(&str, toml::Value)],
) -> Result<PathBuf> {
    let text =
        std::fs::read_to_string(source).with_context(|| format!("reading {}", source.display()))?;
    let mut doc: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", source.display()))?;
    let base = source.parent().unwrap_or_else(|| Path::new("."));
    let robot_file = doc
        .get("robot")
        .and_then(|r| r.get("file"))
        .and_then(|f| f.as_str())
        .map(PathBuf::from)
        .unwrap_or_else(|| exo_config::RobotSection::default().file);
    let absolute = if robot_file.is_absolute() {
        robot_file
    } else {
        base.join(robot_file)
    };
    let absolute = absolute.canonicalize().unwrap_or(absolute);
    set_key(
        &mut doc,
        "robot.file",
        toml::Value::String(absolute.to_string_lossy().into_owned()),
    );
    // The copy lives elsewhere: a relative path in it (the recordings folder, the recording
    // key) still means the source's folder, as it did when the services read the source.
    for key in RELATIVE_PATH_KEYS {
        let (section, name) = key.split_once('.').unwrap_or((key, ""));
        if let Some(path) = doc
            .get(section)
            .and_then(|r| r.get(name))
            .and_then(|d| d.as_str())
            .filter(|d| !d.is_empty())
            .map(PathBuf::from)
            .filter(|d| d.is_relative())
        {
            set_key(
                &mut doc,
                key,
                toml::Value::String(base.join(path).to_string_lossy().into_owned()),
            );
        }
    }
    for key in removals {
        remove_key(&mut doc, key);
    }
    for (key, value) in overrides {
        set_key(&mut doc, key, value.clone());
    }
    if let Some(parent) = dest.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let out = toml::to_string(&doc).context("writing the effective configuration")?;
    std::fs::write(dest, out).with_context(|| format!("writing {}", dest.display()))?;
    Ok(dest.to_path_buf())
}

fn set_key(doc: &mut toml::Table, dotted: &str, value: toml::Value) {
    let mut parts: Vec<&str> = dotted.split('.').collect();
    let last = parts.pop().unwrap_or(dotted);
    let mut table = doc;
    for part in parts {
        let entry = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if !entry.is_table() {
            *entry = toml::Value::Table(toml::Table::new());
        }
        table = match entry {
            toml::Value::Table(t) => t,
            _ => return,
        };
    }
    table.insert(last.to_string(), value);
}

fn remove_key(doc: &mut toml::Table, dotted: &str) {
    let mut parts: Vec<&str> = dotted.split('.').collect();
    let last = parts.pop().unwrap_or(dotted);
    let mut table = doc;
    for part in parts {
        table = match table.get_mut(part) {
            Some(toml::Value::Table(t)) => t,
            _ => return,
        };
    }
    table.remove(last);
}

/// Degrees from radians, for people.
pub fn deg(rad: f64) -> f64 {
    rad.to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A copy written elsewhere resolves every relative path as the source did: the services
    /// of `exoctl up` read the copy, and a recording key or folder named relative to the
    /// operator's file must not silently become one beside the temporary copy.
    #[test]
    fn the_copy_resolves_relative_paths_from_the_source_folder() {
        let dir = std::env::temp_dir().join(format!("exoctl-effective-{}", std::process::id()));
        let source_dir = dir.join("site");
        std::fs::create_dir_all(&source_dir).expect("test folder");
        let robot = source_dir.join("robot.toml");
        std::fs::write(&robot, "").expect("robot file");
        let source = source_dir.join("exo.toml");
        std::fs::write(
            &source,
            "[robot]\nfile = \"robot.toml\"\n[recorder]\ndirectory = \"rec\"\n\
             key_file = \"../keys/recording.key\"\n",
        )
        .expect("source file");
        let copy = effective_config(&source, &dir.join("elsewhere/exo.toml"), &[]).expect("copy");
        let doc: toml::Table = toml::from_str(&std::fs::read_to_string(&copy).expect("read copy"))
            .expect("parse copy");
        let get = |s: &str, k: &str| doc[s][k].as_str().expect("a string").to_string();
        let config = exo_config::RecorderConfig {
            directory: get("recorder", "directory").into(),
            key_file: get("recorder", "key_file").into(),
            ..Default::default()
        };
        assert_eq!(config.directory_for(&copy), source_dir.join("rec"));
        assert_eq!(
            config.key_file_for(&copy),
            Some(source_dir.join("../keys/recording.key"))
        );
        assert_eq!(
            PathBuf::from(get("robot", "file")),
            robot.canonicalize().expect("robot path")
        );
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
