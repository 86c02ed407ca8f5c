//! A benchmark run's own deployment: a configuration derived from the operator's file with a
//! unique iceoryx2 prefix and root, its folder for logs and sockets, removed afterwards.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use anyhow::{Context, Result};
use exo_config::{LoadedConfig, StackConfig};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// Keep every run's folder (configuration, service logs) for inspection (`exobench --keep`).
pub static KEEP: AtomicBool = AtomicBool::new(false);

/// Everything one run owns on disk.
#[derive(Debug)]
pub struct Deployment {
    pub name: String,
    pub dir: PathBuf,
    pub root_path: PathBuf,
    pub config_path: PathBuf,
    pub loaded: LoadedConfig,
}

impl Deployment {
    /// A copy of `source` with this run's prefix, root, `sim.mode` and `overrides`.
    pub fn new(
        source: &Path,
        tag: &str,
        lockstep: bool,
        overrides: &[(&str, toml::Value)],
    ) -> Result<Deployment> {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let name = format!("xb{}_{tag}_{n}", std::process::id());
        let dir = std::env::temp_dir().join(format!("exobench-{name}"));
        let root_path = PathBuf::from(format!("/dev/shm/exobench-{name}/"));
        let mut all: Vec<(&str, toml::Value)> = vec![
            ("ipc.prefix", toml::Value::String(format!("{name}_"))),
            (
                "ipc.root_path",
                toml::Value::String(root_path.to_string_lossy().into_owned()),
            ),
            (
                "sim.mode",
                toml::Value::String(if lockstep { "lockstep" } else { "realtime" }.into()),
            ),
            // Lockstep as fast as the processes allow: plant time, not the wall clock, is what
            // every check and budget runs on.
            ("sim.real_time_factor", toml::Value::Float(0.0)),
        ];
        all.extend(overrides.iter().cloned());
        let config_path = exoctl::effective_config(source, &dir.join("exo.toml"), &all)?;
        let loaded = StackConfig::load(&config_path)
            .with_context(|| format!("the benchmark configuration {}", config_path.display()))?;
        Ok(Deployment {
            name,
            dir,
            root_path,
            config_path,
            loaded,
        })
    }

    pub fn logs(&self) -> PathBuf {
        self.dir.join("logs")
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root_path);
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.name) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        if KEEP.load(Ordering::Relaxed) {
            eprintln!("exobench: kept {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}
