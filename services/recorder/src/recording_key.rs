//! Loading the recording key at start: from the systemd credential, else `recorder.key_file`
//! ([`crate::key_source`]), never from inside the recordings folder; without one, either the
//! files are marked unkeyed or, where the policy requires a recorder, the start is refused.

use std::path::{Path, PathBuf};

use exo_config::LoadedConfig;
use recording::key::RecordingKey;

use crate::{KEY_CREDENTIAL, KeySource, Log, key_source, refuse_without_key};

/// Why the recorder refuses to start (a setup error: exit 78), in one line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyRefused(pub String);

impl std::fmt::Display for KeyRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for KeyRefused {}

/// The recording key of the deployment `loaded`, from the credential in `credentials_dir`
/// (`$CREDENTIALS_DIRECTORY`) or `recorder.key_file`, checked to lie outside the recordings
/// folder `dir`; `None` (files marked unkeyed) only where the policy allows it.
pub fn load_key(
    loaded: &LoadedConfig,
    credentials_dir: Option<&Path>,
    dir: &Path,
    log: Log,
) -> Result<Option<RecordingKey>, KeyRefused> {
    let credential = credentials_dir.map(|d| {
        let path = PathBuf::from(d).join(KEY_CREDENTIAL);
        let present = path.is_file();
        (path, present)
    });
    let configured = loaded.config.recorder.key_file_for(&loaded.path);
    let path = match key_source(credential, configured) {
        KeySource::Credential(p) | KeySource::ConfiguredFile(p) => p,
        KeySource::None => {
            if let Some(why) = refuse_without_key(loaded.config.supervisor.require_recorder) {
                return Err(KeyRefused(format!("{}: {why}", loaded.path.display())));
            }
            log(
                "no recording key: sealing with SHA-256 only; the files are marked unkeyed and \
                 verify reports their integrity as not authenticated",
            );
            return Ok(None);
        }
    };
    // A key beside the recordings protects nothing: whoever can rewrite them can read it.
    if let (Ok(k), Ok(d)) = (path.canonicalize(), dir.canonicalize())
        && k.starts_with(&d)
    {
        return Err(KeyRefused(format!(
            "recording key {}: lies inside the recordings folder {}; allowed: a file outside it \
             (a systemd credential, or recorder.key_file elsewhere)",
            path.display(),
            d.display()
        )));
    }
    let key = RecordingKey::load(&path).map_err(|e| KeyRefused(e.to_string()))?;
    log(&format!(
        "sealing segments with recording key {} from {}",
        key.id(),
        path.display()
    ));
    Ok(Some(key))
}
