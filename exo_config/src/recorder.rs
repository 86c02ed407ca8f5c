//! `[recorder]` section of the configuration file: where and how the recorder writes.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{InvalidValue, check_range_u64};

/// `[recorder]`: settings of the recorder service.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Folder of the recordings; a relative path is relative to the configuration file's
    /// folder. Default `/var/lib/exo/recordings`. Created if missing.
    pub directory: PathBuf,
    /// The recorder seals a segment of the hash chain, flushes and syncs at least this often,
    /// ms of wall clock. What a killed recorder loses is at most this much. Default 500;
    /// 10..=1000 (at least once per second).
    pub flush_interval_ms: u64,
    /// A new file starts once the current one reaches this size, bytes. Default 1 GiB
    /// (about 20 minutes at 1 kHz: ~45 MB per minute); at least 1 MiB.
    pub max_file_bytes: u64,
    /// A new file starts once the current one is this old, s of wall clock. Default 3600.
    pub max_file_s: u64,
    /// Samples the queue between receiving and writing holds. Default 65536: about 6 s of the
    /// stack's ~11 000 samples per second at 1 kHz, so that a disk stall of that long loses
    /// nothing (the queue preallocates about 600 bytes per slot).
    pub queue_capacity: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            directory: PathBuf::from("/var/lib/exo/recordings"),
            flush_interval_ms: 500,
            max_file_bytes: 1 << 30,
            max_file_s: 3600,
            queue_capacity: 65_536,
        }
    }
}

impl RecorderConfig {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.directory.as_os_str().is_empty() {
            return Err(InvalidValue::new(
                "recorder.directory",
                &self.directory,
                "a folder (absolute, or relative to the configuration file)",
            ));
        }
        check_range_u64(
            "recorder.flush_interval_ms",
            self.flush_interval_ms,
            10,
            1000,
        )?;
        check_range_u64(
            "recorder.max_file_bytes",
            self.max_file_bytes,
            1 << 20,
            1 << 40,
        )?;
        check_range_u64("recorder.max_file_s", self.max_file_s, 1, 7 * 24 * 3600)?;
        check_range_u64(
            "recorder.queue_capacity",
            self.queue_capacity,
            1024,
            1 << 22,
        )
    }

    /// The recordings folder, with a relative path taken from `config_file`'s folder.
    pub fn directory_for(&self, config_file: &Path) -> PathBuf {
        if self.directory.is_absolute() {
            self.directory.clone()
        } else {
            config_file
                .parent()
                .unwrap_or_else(|| Path::new("."))
                .join(&self.directory)
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_each_limit_is_enforced() {
        assert_eq!(RecorderConfig::default().validate(), Ok(()));
        let c: RecorderConfig = toml::from_str("flush_interval_ms = 2000").unwrap();
        assert_eq!(c.validate().unwrap_err().key, "recorder.flush_interval_ms");
        let c: RecorderConfig = toml::from_str("max_file_bytes = 1000").unwrap();
        assert_eq!(c.validate().unwrap_err().key, "recorder.max_file_bytes");
        let c: RecorderConfig = toml::from_str("max_file_s = 0").unwrap();
        assert_eq!(c.validate().unwrap_err().key, "recorder.max_file_s");
        let c: RecorderConfig = toml::from_str("queue_capacity = 10").unwrap();
        assert_eq!(c.validate().unwrap_err().key, "recorder.queue_capacity");
        let c: RecorderConfig = toml::from_str("directory = \"\"").unwrap();
        assert_eq!(c.validate().unwrap_err().key, "recorder.directory");
        assert!(toml::from_str::<RecorderConfig>("dir = \"x\"").is_err());
    }

    #[test]
    fn a_relative_directory_is_taken_from_the_configuration_file() {
        let c: RecorderConfig = toml::from_str("directory = \"rec\"").unwrap();
        assert_eq!(
            c.directory_for(Path::new("/etc/exo/exo.toml")),
            PathBuf::from("/etc/exo/rec")
        );
        let c = RecorderConfig::default();
        assert_eq!(
            c.directory_for(Path::new("/x/exo.toml")),
            PathBuf::from("/var/lib/exo/recordings")
        );
    }
}
