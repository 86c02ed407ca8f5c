//! A benchmark run's own deployment (`exoctl::session::Deployment`): a configuration derived
//! from the operator's file with a unique iceoryx2 prefix and root, its folder for logs and
//! sockets, removed afterwards unless `exobench --keep`.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use anyhow::{Context, Result};
pub use exoctl::session::Deployment;
use exoctl::session::Folder;

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// Keep every run's folder (configuration, service logs) for inspection (`exobench --keep`).
pub static KEEP: AtomicBool = AtomicBool::new(false);

/// A copy of `source` with this run's prefix, root (`/dev/shm/exobench-<name>/`), `sim.mode`
/// and `overrides`.
pub fn new(
    source: &Path,
    tag: &str,
    lockstep: bool,
    overrides: &[(&str, toml::Value)],
) -> Result<Deployment> {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = format!("xb{}_{tag}_{n}", std::process::id());
    let dir = std::env::temp_dir().join(format!("exobench-{name}"));
    let folder = if KEEP.load(Ordering::Relaxed) {
        Folder::KeepAndSay
    } else {
        Folder::Remove
    };
    Deployment::create(source, "exobench", name, dir, lockstep, overrides, folder)
        .with_context(|| format!("the benchmark configuration from {}", source.display()))
}
