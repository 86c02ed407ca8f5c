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
    /// The recording key (HMAC-SHA256, at least 32 bytes) when not given as the systemd
    /// credential `recording-key` (`$CREDENTIALS_DIRECTORY/recording-key`, which is used first).
    /// A relative path is relative to the configuration file's folder; it must lie outside
    /// `directory`. Default "" (none): without a key the recorder seals with SHA-256 only and
    /// marks the files unkeyed — and refuses to start if `supervisor.require_recorder` is set.
    pub key_file: PathBuf,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            directory: PathBuf::from("/var/lib/exo/recordings"),
            flush_interval_ms: 500,
            max_file_bytes: 1 << 30,
            max_file_s: 3600,
            queue_capacity: 65_536,
            key_file: PathBuf::new(),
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
        relative_to(&self.directory, config_file)
    }

    /// `key_file`, with a relative path taken from `config_file`'s folder; `None` if unset.
    pub fn key_file_for(&self, config_file: &Path) -> Option<PathBuf> {
        (!self.key_file.as_os_str().is_empty()).then(|| relative_to(&self.key_file, config_file))
    }
}

fn relative_to(path: &Path, config_file: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        config_file
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(path)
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
        assert_eq!(c.key_file_for(Path::new("/x/exo.toml")), None);
        let c: RecorderConfig = toml::from_str("key_file = \"keys/rec.key\"").unwrap();
        assert_eq!(
            c.key_file_for(Path::new("/etc/exo/exo.toml")),
            Some(PathBuf::from("/etc/exo/keys/rec.key"))
        );
    }
}
