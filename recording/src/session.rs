//! The session's metadata: what was recorded, with which robot, patient, configuration and
//! software. Written once per file as the `exo.session` metadata record; the configuration and
//! robot files themselves are attached, and their SHA-256 is in here (and so in the chain).

use std::collections::BTreeMap;
use std::time::{SystemTime, UNIX_EPOCH};

use exo_config::LoadedConfig;

/// The session, as a recording describes it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionMetadata {
    /// `name` from the robot file.
    pub robot_name: String,
    /// The robot file's path as the recorder loaded it.
    pub robot_file: String,
    /// SHA-256 of the robot file's bytes (hex).
    pub robot_sha256: String,
    /// Patient body height, m, and mass, kg (`[patient]`).
    pub patient_height_m: f64,
    pub patient_mass_kg: f64,
    /// SHA-256 of the configuration file's bytes (hex).
    pub config_sha256: String,
    /// The configuration file's path as the recorder loaded it.
    pub config_file: String,
    /// Cycle rate, Hz.
    pub rate_hz: u64,
    /// `realtime` or `lockstep`: how the deployment kept time (`StackConfig::timing`; a
    /// hardware deployment is always `realtime`). The name is the recording format's.
    pub sim_mode: String,
    /// Version of the recorder binary (the workspace version).
    pub software_version: String,
    /// Git commit the recorder was built from ("unknown" outside a checkout).
    pub commit: String,
    /// Wall-clock start of the recording (UTC, RFC 3339), for people only: no logic uses it.
    pub start_time_utc: String,
    /// The same as nanoseconds since the Unix epoch.
    pub start_unix_ns: u64,
    /// Header instance of the recorder that wrote the file.
    pub recorder_instance: u64,
    /// Number of this file within the recorder's session (1 for the first; a new file starts at
    /// the configured size or duration).
    pub file_index: u64,
    /// Chain head of the previous file of this session ("" for the first file): the files of
    /// one session form one chain.
    pub previous_chain_head: String,
    /// Layout version (`recording_format`; [`crate::chain::FORMAT`] when written now, 1 for a
    /// file written before keyed recordings, which has no such key).
    pub format: u64,
    /// Id of the key the recorder sealed the file's segments with ([`crate::key`]); "" for a
    /// file sealed without a key (its integrity cannot be authenticated).
    pub key_id: String,
    /// The configuration file's text (from the `exo.toml` attachment).
    pub config_text: String,
    /// The robot file's text (from the `robot.toml` attachment).
    pub robot_text: String,
}

/// Metadata that cannot be read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SessionParseError {
    /// A key is missing.
    Missing(&'static str),
    /// A value is not a number where one is needed.
    NotANumber { key: &'static str, value: String },
}

impl std::fmt::Display for SessionParseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Missing(k) => write!(f, "session metadata lacks `{k}`"),
            Self::NotANumber { key, value } => {
                write!(f, "session metadata `{key}` = {value:?} is not a number")
            }
        }
    }
}

impl std::error::Error for SessionParseError {}

impl SessionMetadata {
    /// The metadata of a session of the stack configured by `loaded`, started now.
    pub fn new(
        loaded: &LoadedConfig,
        robot_text: &str,
        software_version: &str,
        commit: &str,
        recorder_instance: u64,
    ) -> SessionMetadata {
        let start_unix_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        SessionMetadata {
            robot_name: loaded.robot.name.clone(),
            robot_file: loaded.robot_path.display().to_string(),
            robot_sha256: crate::sha256_hex(robot_text.as_bytes()),
            patient_height_m: loaded.config.patient.height_m,
            patient_mass_kg: loaded.config.patient.mass_kg,
            config_sha256: crate::sha256_hex(loaded.text.as_bytes()),
            config_file: loaded.path.display().to_string(),
            rate_hz: loaded.config.cycle.rate_hz,
            sim_mode: loaded.config.timing().name().to_string(),
            software_version: software_version.to_string(),
            commit: commit.to_string(),
            start_time_utc: rfc3339_utc(start_unix_ns),
            start_unix_ns,
            recorder_instance,
            file_index: 1,
            previous_chain_head: String::new(),
            format: crate::chain::FORMAT,
            key_id: String::new(),
            config_text: loaded.text.clone(),
            robot_text: robot_text.to_string(),
        }
    }

    /// The `exo.session` record's map (everything but the two texts, which are attachments).
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_string(), v);
        };
        put("robot_name", self.robot_name.clone());
        put("robot_file", self.robot_file.clone());
        put("robot_sha256", self.robot_sha256.clone());
        put("patient_height_m", self.patient_height_m.to_string());
        put("patient_mass_kg", self.patient_mass_kg.to_string());
        put("config_sha256", self.config_sha256.clone());
        put("config_file", self.config_file.clone());
        put("rate_hz", self.rate_hz.to_string());
        put("sim_mode", self.sim_mode.clone());
        put("software_version", self.software_version.clone());
        put("commit", self.commit.clone());
        put("start_time_utc", self.start_time_utc.clone());
        put("start_unix_ns", self.start_unix_ns.to_string());
        put("recorder_instance", self.recorder_instance.to_string());
        put("file_index", self.file_index.to_string());
        put("previous_chain_head", self.previous_chain_head.clone());
        put("recording_format", self.format.to_string());
        put("key_id", self.key_id.clone());
        m
    }

    /// Reads an `exo.session` record's map back (texts empty: they come from attachments).
    pub fn from_map(m: &BTreeMap<String, String>) -> Result<SessionMetadata, SessionParseError> {
        let text = |k: &'static str| m.get(k).cloned().ok_or(SessionParseError::Missing(k));
        fn number<T: std::str::FromStr>(
            m: &BTreeMap<String, String>,
            k: &'static str,
        ) -> Result<T, SessionParseError> {
            let v = m.get(k).ok_or(SessionParseError::Missing(k))?;
            v.parse().map_err(|_| SessionParseError::NotANumber {
                key: k,
                value: v.clone(),
            })
        }
        Ok(SessionMetadata {
            robot_name: text("robot_name")?,
            robot_file: text("robot_file")?,
            robot_sha256: text("robot_sha256")?,
            patient_height_m: number(m, "patient_height_m")?,
            patient_mass_kg: number(m, "patient_mass_kg")?,
            config_sha256: text("config_sha256")?,
            config_file: text("config_file")?,
            rate_hz: number(m, "rate_hz")?,
            sim_mode: text("sim_mode")?,
            software_version: text("software_version")?,
            commit: text("commit")?,
            start_time_utc: text("start_time_utc")?,
            start_unix_ns: number(m, "start_unix_ns")?,
            recorder_instance: number(m, "recorder_instance")?,
            file_index: number(m, "file_index")?,
            previous_chain_head: text("previous_chain_head")?,
            // Absent in files written before keyed recordings: format 1, no key.
            format: match m.get("recording_format") {
                None => crate::chain::LEGACY_FORMAT,
                Some(_) => number(m, "recording_format")?,
            },
            key_id: m.get("key_id").cloned().unwrap_or_default(),
            config_text: String::new(),
            robot_text: String::new(),
        })
    }
}

/// `ns` since the Unix epoch as `YYYY-MM-DDTHH:MM:SS.mmmZ`.
pub fn rfc3339_utc(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let millis = (ns / 1_000_000) % 1000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let (y, mo, d) = civil_from_days(days);
    format!(
        "{y:04}-{mo:02}-{d:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// `YYYYMMDDTHHMMSSZ` (for file names).
pub fn compact_utc(ns: u64) -> String {
    let full = rfc3339_utc(ns);
    let mut out: String = full
        .chars()
        .take(19)
        .filter(|c| *c != '-' && *c != ':')
        .collect();
    out.push('Z');
    out
}

/// Gregorian (year, month, day) of a day count since 1970-01-01 (Howard Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    #[test]
    fn utc_formatting() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00.000Z");
        // 2024-02-29T12:34:56.789Z
        assert_eq!(
            rfc3339_utc(1_709_210_096_789_000_000),
            "2024-02-29T12:34:56.789Z"
        );
        assert_eq!(compact_utc(1_709_210_096_789_000_000), "20240229T123456Z");
    }

    #[test]
    fn the_map_round_trips() {
        let s = SessionMetadata {
            robot_name: "ARMin III".into(),
            patient_height_m: 1.7,
            patient_mass_kg: 70.0,
            rate_hz: 1000,
            start_unix_ns: 5,
            recorder_instance: 9,
            file_index: 2,
            format: 2,
            key_id: "0123456789abcdef".into(),
            ..Default::default()
        };
        assert_eq!(SessionMetadata::from_map(&s.to_map()), Ok(s.clone()));
        // A file written before keyed recordings has neither key: format 1, unkeyed.
        let mut old = s.to_map();
        old.remove("recording_format");
        old.remove("key_id");
        let read = SessionMetadata::from_map(&old).unwrap();
        assert_eq!((read.format, read.key_id.as_str()), (1, ""));
    }
}
