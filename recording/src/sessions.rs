//! Verifying a folder of recordings session by session: every file on its own ([`verify`]),
//! then the files of each recorder session (same recorder instance and start) in order — file
//! 1 first, no index missing, each file's `previous_chain_head` equal to the chain head of the
//! file before it, and the last file not one after which the session goes on (a missing tail).
//!
//! The session fields and the `next_file` flag lie in the chain (the session record in the
//! genesis, the flag in the final segment), so with the key they cannot be edited to hide a
//! removed file. A whole session can still be deleted: nothing in the folder remembers it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::key::RecordingKey;
use crate::read::RecordingReadError;
use crate::verify::{VerifyOutcome, VerifyReport, verify};
use crate::write::PART_SUFFIX;

/// One file of the folder and what verifying it found.
#[derive(Debug)]
pub struct FileVerdict {
    pub path: PathBuf,
    pub outcome: Result<VerifyOutcome, RecordingReadError>,
}

impl FileVerdict {
    /// The report, for a file that could be read.
    pub fn report(&self) -> Option<&VerifyReport> {
        match self.outcome.as_ref().ok()? {
            VerifyOutcome::Ok(r) => Some(r),
            VerifyOutcome::Incomplete { report, .. } => Some(report),
            VerifyOutcome::Mismatch { report, .. } => Some(report),
        }
    }
}

/// Something wrong with a session as a whole.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SessionProblem {
    /// File `index` of the session is not in the folder, though a later one is.
    MissingFile { index: u64 },
    /// The last file here, `last`, says the session goes on in the next file: the files after
    /// it are missing.
    MissingTail { last: u64 },
    /// File `index` does not continue the chain of the file before it.
    BrokenLink { index: u64 },
    /// More than one file claims to be file `index` of the session.
    Duplicate { index: u64 },
}

impl std::fmt::Display for SessionProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::MissingFile { index } => write!(f, "file {index} of the session is missing"),
            Self::MissingTail { last } => write!(
                f,
                "the session goes on after file {last}, but no later file is here (missing tail)"
            ),
            Self::BrokenLink { index } => write!(
                f,
                "file {index} does not continue the chain of the file before it \
                 (previous_chain_head differs)"
            ),
            Self::Duplicate { index } => {
                write!(
                    f,
                    "more than one file claims to be file {index} of the session"
                )
            }
        }
    }
}

/// One recorder session found in the folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionCheck {
    pub recorder_instance: u64,
    pub start_time_utc: String,
    /// (file index, path), in index order.
    pub files: Vec<(u64, PathBuf)>,
    pub problems: Vec<SessionProblem>,
}

/// A verified folder.
#[derive(Debug)]
pub struct FolderReport {
    /// Every recording of the folder, in name order.
    pub files: Vec<FileVerdict>,
    /// `.mcap.part` files left out because the `.mcap` recovered from them is here, with it.
    pub superseded: Vec<(PathBuf, PathBuf)>,
    pub sessions: Vec<SessionCheck>,
}

/// Verifies every recording (`*.mcap`, and `*.mcap.part` not yet recovered) in `dir`, then
/// each session across its files.
pub fn verify_folder(
    dir: &Path,
    key: Option<&RecordingKey>,
) -> Result<FolderReport, RecordingReadError> {
    let entries = std::fs::read_dir(dir).map_err(|error| RecordingReadError::Io {
        path: dir.to_path_buf(),
        error,
    })?;
    let mut paths: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.to_string_lossy();
            name.ends_with(".mcap") || name.ends_with(&format!(".mcap{PART_SUFFIX}"))
        })
        .collect();
    paths.sort();
    let mut superseded = Vec::new();
    let mut files = Vec::new();
    for path in paths {
        let text = path.to_string_lossy();
        if let Some(finished) = text.strip_suffix(PART_SUFFIX).map(PathBuf::from)
            && finished.is_file()
        {
            superseded.push((path, finished));
            continue;
        }
        let outcome = verify(&path, key);
        files.push(FileVerdict { path, outcome });
    }
    let sessions = check_sessions(&files);
    Ok(FolderReport {
        files,
        superseded,
        sessions,
    })
}

/// Groups verified files by session and checks each session's order, links and tail.
pub fn check_sessions(files: &[FileVerdict]) -> Vec<SessionCheck> {
    let mut groups: BTreeMap<(u64, u64), Vec<(&FileVerdict, &VerifyReport)>> = BTreeMap::new();
    for f in files {
        let Some(report) = f.report() else { continue };
        let Some(s) = &report.session else { continue };
        groups
            .entry((s.start_unix_ns, s.recorder_instance))
            .or_default()
            .push((f, report));
    }
    let mut out = Vec::new();
    for ((_, instance), mut members) in groups {
        members.sort_by_key(|(_, r)| r.session.as_ref().map_or(0, |s| s.file_index));
        let index_of = |r: &VerifyReport| r.session.as_ref().map_or(0, |s| s.file_index);
        let mut problems = Vec::new();
        let mut expected = 1u64;
        let mut previous: Option<(&FileVerdict, &VerifyReport)> = None;
        for &(f, report) in &members {
            let index = index_of(report);
            if previous.is_some_and(|(_, p)| index_of(p) == index) {
                problems.push(SessionProblem::Duplicate { index });
                continue;
            }
            for missing in expected..index {
                problems.push(SessionProblem::MissingFile { index: missing });
            }
            let link = report
                .session
                .as_ref()
                .map_or("", |s| s.previous_chain_head.as_str());
            // The file before (if it is here and verified to its end) must end where this one
            // starts; the first file of a session starts from nothing.
            let expected_link = match previous {
                Some((pf, p)) if index_of(p) + 1 == index => {
                    let verified = !matches!(pf.outcome, Ok(VerifyOutcome::Mismatch { .. }));
                    verified.then(|| p.chain_head.clone())
                }
                Some(_) => None,
                None if index == 1 => Some(String::new()),
                None => None,
            };
            if expected_link.is_some_and(|e| e != link) {
                problems.push(SessionProblem::BrokenLink { index });
            }
            expected = index + 1;
            previous = Some((f, report));
        }
        if let Some((_, last)) = previous
            && last.continues_in_next_file
        {
            problems.push(SessionProblem::MissingTail {
                last: index_of(last),
            });
        }
        out.push(SessionCheck {
            recorder_instance: instance,
            start_time_utc: members
                .first()
                .and_then(|(_, r)| r.session.as_ref())
                .map_or_else(String::new, |s| s.start_time_utc.clone()),
            files: members
                .iter()
                .map(|(f, r)| (index_of(r), f.path.clone()))
                .collect(),
            problems,
        });
    }
    out
}
