//! The recorder's commands: `exoctl verify`, `exoctl recover`, `exoctl replay`, and the
//! recorder's lines in `exoctl status`. The first three read only the recording (it carries its
//! own configuration), so they need no configuration file and no running stack.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use exoctl::link::{Latest, Observers};
use exoctl::replay::replay;
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::CONTROL_BUFFER;
use ipc_types::recorder::{RecorderStatus, recorder_flag_bits};
use recording::Stream;
use recording::key::RecordingKey;
use recording::recover::{default_output, recover};
use recording::sessions::{FolderReport, verify_folder};
use recording::verify::{Sealing, VerifyOutcome, VerifyReport, verify};
use serde_json::{Value, json};
use service_common::Observer;

/// Exit codes of `verify` and `replay` beyond 0 (OK; for `verify`: authenticated).
pub mod code {
    /// `verify`: every segment matches and the file is complete, but its integrity is not
    /// authenticated — no key was given, or the file was sealed without one (anyone who can
    /// write it could have recomputed its chain).
    pub const NOT_AUTHENTICATED: i32 = 3;
    /// `verify`: FAILED — a segment does not match (the file was changed), the key given is not
    /// the one it was sealed with, or (a folder) a file of a session is missing or does not
    /// continue its predecessor's chain; `replay`: a divergence.
    pub const MISMATCH: i32 = 4;
    /// `verify`: what is there matches, but the recorder did not seal the file's end (a killed
    /// recorder's file, or one whose tail `exoctl recover` sealed).
    pub const INCOMPLETE: i32 = 5;
    pub const UNREADABLE: i32 = 1;

    /// How bad a code is, for the verdict over many files (the worst wins).
    pub fn severity(code: i32) -> u8 {
        match code {
            0 => 0,
            NOT_AUTHENTICATED => 1,
            INCOMPLETE => 2,
            UNREADABLE => 3,
            _ => 4,
        }
    }
}

/// The finished recordings (`*.mcap`) in `dir`, oldest first (names sort by start time).
pub fn finished_recordings(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

fn counts_json(report: &VerifyReport) -> Value {
    json!(
        report
            .streams
            .iter()
            .map(|s| {
                let recorder = report.recorder_counts.iter().find(|c| c.topic == s.topic);
                json!({
                    "topic": s.topic,
                    "messages": s.messages,
                    "sequence_gaps": s.sequence_gaps,
                    "publisher_instances": s.instances,
                    "recorder_received": recorder.map(|c| c.received),
                    "recorder_gaps": recorder.map(|c| c.gaps),
                    "recorder_dropped": recorder.map(|c| c.dropped),
                })
            })
            .collect::<Vec<_>>()
    )
}

fn print_counts(report: &VerifyReport) {
    for s in &report.streams {
        exoctl::outln!(
            "  {:<24} {:>9} messages  {:>3} gaps",
            s.topic,
            s.messages,
            s.sequence_gaps
        );
    }
}

/// `exoctl verify PATH [--key KEYFILE]`: a file, or a folder session by session. Exit codes in
/// [`code`]: 0 OK and authenticated, 3 OK but not authenticated, 5 incomplete, 4 failed, 1
/// unreadable.
pub fn verify_cmd(path: &Path, key_file: Option<&Path>, as_json: bool) -> i32 {
    let key = match key_file.map(RecordingKey::load).transpose() {
        Ok(k) => k,
        Err(e) => {
            eprintln!("verify: {e}");
            return code::UNREADABLE;
        }
    };
    if path.is_dir() {
        return verify_folder_cmd(path, key.as_ref(), as_json);
    }
    let outcome = match verify(path, key.as_ref()) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("verify: {e}");
            return code::UNREADABLE;
        }
    };
    let (v, exit) = file_json(path, &outcome);
    if as_json {
        exoctl::outln!("{v}");
    } else {
        print_file(path, &outcome, key.as_ref());
    }
    exit
}

/// The verdict word and exit code of one file.
fn verdict(outcome: &VerifyOutcome) -> (&'static str, i32) {
    match outcome {
        VerifyOutcome::Ok(r) if r.authenticated() => ("ok", 0),
        VerifyOutcome::Ok(_) => ("not_authenticated", code::NOT_AUTHENTICATED),
        VerifyOutcome::Incomplete { .. } => ("incomplete", code::INCOMPLETE),
        VerifyOutcome::Mismatch { .. } => ("mismatch", code::MISMATCH),
    }
}

fn report_of(outcome: &VerifyOutcome) -> &VerifyReport {
    match outcome {
        VerifyOutcome::Ok(r) => r,
        VerifyOutcome::Incomplete { report, .. } | VerifyOutcome::Mismatch { report, .. } => report,
    }
}

fn sealing_name(s: &Sealing) -> &'static str {
    match s {
        Sealing::Authenticated { .. } => "authenticated",
        Sealing::KeyNotGiven { .. } => "key_not_given",
        Sealing::Unkeyed => "unkeyed",
        Sealing::Legacy => "legacy_unkeyed",
    }
}

/// Who sealed the file, in words.
fn sealing_text(s: &Sealing) -> String {
    match s {
        Sealing::Authenticated { key_id } => {
            format!("sealed by the recorder with key {key_id}, checked with the key given")
        }
        Sealing::KeyNotGiven { key_id } => format!(
            "integrity not authenticated: sealed with key {key_id}, but no key was given \
             (--key KEYFILE)"
        ),
        Sealing::Unkeyed => "integrity not authenticated: the recorder had no key (an unkeyed \
                             file; anyone who can write it could have recomputed its chain)"
            .to_string(),
        Sealing::Legacy => "integrity not authenticated: a format-1 file, written before \
                            recordings were keyed"
            .to_string(),
    }
}

fn file_json(path: &Path, outcome: &VerifyOutcome) -> (Value, i32) {
    let (word, exit) = verdict(outcome);
    let report = report_of(outcome);
    let detail = match outcome {
        VerifyOutcome::Ok(_) => Value::Null,
        VerifyOutcome::Incomplete { unsealed, .. } => json!({ "unsealed_messages": unsealed }),
        VerifyOutcome::Mismatch { mismatch, .. } => json!({
            "segment": mismatch.segment,
            "first_sequence": mismatch.first_sequence,
            "last_sequence": mismatch.last_sequence,
            "what": mismatch.what,
            "text": mismatch.to_string(),
        }),
    };
    let v = json!({
        "verdict": word,
        "file": path.to_string_lossy(),
        "authenticated": report.authenticated(),
        "sealing": sealing_name(&report.sealing),
        "key_id": report.sealing.key_id(),
        "segments": report.segments,
        "recovered_segments": report.recovered_segments,
        "recovered_messages": report.recovered_messages,
        "messages": report.messages,
        "chain_head": report.chain_head,
        "session": report.session.as_ref().map(|s| json!({
            "recorder_instance": s.recorder_instance,
            "start_time_utc": s.start_time_utc,
            "file_index": s.file_index,
            "continues_in_next_file": report.continues_in_next_file,
        })),
        "streams": counts_json(report),
        "detail": detail,
    });
    (v, exit)
}

fn print_file(path: &Path, outcome: &VerifyOutcome, key: Option<&RecordingKey>) {
    match outcome {
        VerifyOutcome::Ok(r) => {
            let head = if r.authenticated() {
                "OK"
            } else {
                "OK, INTEGRITY NOT AUTHENTICATED"
            };
            exoctl::outln!(
                "{head}: {} segments, {} messages, chain head {}",
                r.segments,
                r.messages,
                r.chain_head
            );
            exoctl::outln!("  {}", sealing_text(&r.sealing));
            if key.is_some() && !r.authenticated() {
                exoctl::outln!("  (a key was given, but this file is not sealed with one)");
            }
            print_counts(r);
        }
        VerifyOutcome::Incomplete { report, unsealed } => {
            if report.recovered_segments > 0 {
                exoctl::outln!(
                    "INCOMPLETE: {} segments ({} messages) match; the recorder did not seal the \
                     end: the last segment ({} messages) was added by `exoctl recover`, and a \
                     file cut after any sealed segment would look the same.",
                    report.segments,
                    report.messages,
                    report.recovered_messages
                );
            } else {
                exoctl::outln!(
                    "INCOMPLETE: {} segments ({} messages) match; the file was not finished \
                     ({unsealed} messages after the last seal). `exoctl recover {}` makes it \
                     readable by indexed readers; its end stays unsealed by the recorder.",
                    report.segments,
                    report.messages,
                    path.display()
                );
            }
            exoctl::outln!("  {}", sealing_text(&report.sealing));
            print_counts(report);
        }
        VerifyOutcome::Mismatch { report, mismatch } => {
            exoctl::outln!("FAILED: {mismatch}");
            exoctl::outln!(
                "  {} segments ({} messages) before it match",
                report.segments,
                report.messages
            );
        }
    }
}

/// `exoctl verify DIR`: every file, then every session across its files.
fn verify_folder_cmd(dir: &Path, key: Option<&RecordingKey>, as_json: bool) -> i32 {
    let folder: FolderReport = match verify_folder(dir, key) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("verify: {e}");
            return code::UNREADABLE;
        }
    };
    let mut worst = 0;
    let mut note = |c: i32| {
        if code::severity(c) > code::severity(worst) {
            worst = c;
        }
    };
    let mut files_json = Vec::new();
    for f in &folder.files {
        match &f.outcome {
            Ok(o) => {
                let (v, c) = file_json(&f.path, o);
                note(c);
                if !as_json {
                    let (word, _) = verdict(o);
                    let r = report_of(o);
                    let extra = match o {
                        VerifyOutcome::Mismatch { mismatch, .. } => format!(": {mismatch}"),
                        _ => format!(
                            " ({}; {} segments, {} messages)",
                            sealing_name(&r.sealing),
                            r.segments,
                            r.messages
                        ),
                    };
                    exoctl::outln!("{}: {}{extra}", f.path.display(), word.to_uppercase());
                }
                files_json.push(v);
            }
            Err(e) => {
                note(code::UNREADABLE);
                if !as_json {
                    exoctl::outln!("{}: UNREADABLE: {e}", f.path.display());
                }
                files_json.push(json!({
                    "verdict": "unreadable",
                    "file": f.path.to_string_lossy(),
                    "error": e.to_string(),
                }));
            }
        }
    }
    for (part, finished) in &folder.superseded {
        if !as_json {
            exoctl::outln!(
                "{}: left out (recovered into {})",
                part.display(),
                finished.display()
            );
        }
    }
    let mut sessions_json = Vec::new();
    for s in &folder.sessions {
        if !s.problems.is_empty() {
            note(code::MISMATCH);
        }
        if !as_json {
            let state = if s.problems.is_empty() {
                "no file missing, every file continues the chain of the one before".to_string()
            } else {
                let texts: Vec<String> = s.problems.iter().map(ToString::to_string).collect();
                format!("FAILED: {}", texts.join("; "))
            };
            exoctl::outln!(
                "session of recorder {} started {}: {} file(s): {state}",
                s.recorder_instance,
                s.start_time_utc,
                s.files.len()
            );
        }
        sessions_json.push(json!({
            "recorder_instance": s.recorder_instance,
            "start_time_utc": s.start_time_utc,
            "files": s.files.iter().map(|(i, p)| json!({"file_index": i, "file": p.to_string_lossy()})).collect::<Vec<_>>(),
            "problems": s.problems.iter().map(ToString::to_string).collect::<Vec<_>>(),
        }));
    }
    let word = match worst {
        0 => "ok",
        code::NOT_AUTHENTICATED => "not_authenticated",
        code::INCOMPLETE => "incomplete",
        code::UNREADABLE => "unreadable",
        _ => "mismatch",
    };
    if folder.files.is_empty() {
        eprintln!(
            "verify: no recordings (*.mcap, *.mcap.part) in {}",
            dir.display()
        );
        return code::UNREADABLE;
    }
    if as_json {
        exoctl::outln!(
            "{}",
            json!({
                "verdict": word,
                "folder": dir.to_string_lossy(),
                "files": files_json,
                "sessions": sessions_json,
            })
        );
    } else {
        exoctl::outln!("verdict: {}", word.to_uppercase().replace('_', " "));
    }
    worst
}

/// `exoctl recover FILE [--output OUT]`.
pub fn recover_cmd(file: &Path, output: Option<&Path>) -> i32 {
    let out = output.map_or_else(|| default_output(file), Path::to_path_buf);
    match recover(file, &out) {
        Ok(r) => {
            exoctl::outln!(
                "recovered {} messages in {} sealed segments{} into {}",
                r.messages,
                r.segments,
                if r.unsealed > 0 {
                    format!(
                        " and {} unsealed messages (a recovered segment)",
                        r.unsealed
                    )
                } else {
                    String::new()
                },
                r.output.display()
            );
            0
        }
        Err(e) => {
            eprintln!("recover: {e}");
            code::UNREADABLE
        }
    }
}

/// `exoctl replay FILE`: 0 identical decisions, 4 a divergence (printed), 1 cannot replay.
pub fn replay_cmd(file: &Path, as_json: bool) -> i32 {
    let rec = match recording::read_recording(file) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("replay: {e}");
            return code::UNREADABLE;
        }
    };
    let report = match replay(&rec) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("replay: {e}");
            return code::UNREADABLE;
        }
    };
    let identical = report.divergence.is_none();
    if as_json {
        let v = json!({
            "identical": identical,
            "supervisor_steps": report.supervisor_steps,
            "supervisor_instances": report.supervisor_instances,
            "requests": report.requests,
            "facts": report.facts,
            "steps_not_compared": report.steps_not_compared,
            "estimates": report.estimates,
            "estimator_instances": report.estimator_instances,
            "divergence": report.divergence.as_ref().map(|d| json!({
                "what": d.what, "instance": d.instance, "seq": d.seq, "t_ns": d.t_ns,
                "field": d.field, "recorded": d.recorded, "replayed": d.replayed,
                "text": d.to_string(),
            })),
        });
        exoctl::outln!("{v}");
    } else {
        match &report.divergence {
            None => exoctl::outln!(
                "identical: {} supervisor steps ({} instance(s)), {} operator requests and {} \
                 observed facts reach the recorded decisions; {} estimates ({} instance(s)) match",
                report.supervisor_steps,
                report.supervisor_instances,
                report.requests,
                report.facts,
                report.estimates,
                report.estimator_instances
            ),
            Some(d) => exoctl::outln!("DIVERGES: {d}"),
        }
    }
    if identical { 0 } else { code::MISMATCH }
}

/// The recorder's heartbeat, if a recorder of this deployment publishes one.
fn latest_heartbeat(link: &Observers, wait: Duration) -> Option<RecorderStatus> {
    let rx = Observer::<RecorderStatusTopic>::open(link.node(), CONTROL_BUFFER).ok()?;
    let started = Instant::now();
    loop {
        if let Ok(Some(s)) = rx.latest() {
            return Some(s);
        }
        if started.elapsed() > wait {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The recorder's part of `exoctl status`: attached, recording, lag behind the stack, counts.
pub fn status_json(link: &Observers, latest: &Latest, recorder_pid: Option<i32>) -> Value {
    let beat = recorder_pid.and(latest_heartbeat(link, Duration::from_millis(300)));
    let Some(s) = beat else {
        return json!({ "attached": false, "pid": recorder_pid });
    };
    let newest_t = latest
        .truth
        .map(|t| t.header.t_ns)
        .or(latest.raw.map(|r| r.header.t_ns));
    let lag_ms = newest_t
        .filter(|_| s.header.t_ns > 0)
        .map(|t| t.saturating_sub(s.header.t_ns) as f64 * 1e-6);
    let n = (s.n_streams as usize).min(Stream::RECEIVED);
    let streams: Vec<Value> = Stream::ALL[..n]
        .iter()
        .enumerate()
        .map(|(i, st)| json!({ "topic": st.topic(), "received": s.received[i], "gaps": s.gaps[i] }))
        .collect();
    json!({
        "attached": true,
        "pid": recorder_pid,
        "recording": s.flags & recorder_flag_bits::RECORDING != 0,
        "write_error": s.flags & recorder_flag_bits::WRITE_ERROR != 0,
        "queue_overflow": s.flags & recorder_flag_bits::QUEUE_OVERFLOW != 0,
        "lag_ms": lag_ms,
        "received": s.received[..n].iter().sum::<u64>(),
        "gaps": s.gaps[..n].iter().sum::<u64>(),
        "dropped": s.dropped,
        "bytes_written": s.bytes_written,
        "streams": streams,
    })
}

/// The recorder's lines of the text status.
pub fn print_status(r: &Value) {
    if r["attached"] != true {
        exoctl::outln!("recorder: not attached");
        return;
    }
    let state = if r["write_error"] == true {
        "WRITE ERROR"
    } else if r["recording"] == true {
        "recording"
    } else {
        "not recording"
    };
    exoctl::outln!(
        "recorder: {state}  pid {}  {:.1} MB in the current file  lag {} ms",
        r["pid"],
        r["bytes_written"].as_f64().unwrap_or(0.0) / 1e6,
        r["lag_ms"]
            .as_f64()
            .map_or("-".into(), |l| format!("{l:.0}"))
    );
    exoctl::outln!(
        "  received {} samples, {} sequence gaps, {} dropped{}",
        r["received"],
        r["gaps"],
        r["dropped"],
        if r["queue_overflow"] == true {
            " (queue overflowing now)"
        } else {
            ""
        }
    );
    if let Value::Array(streams) = &r["streams"] {
        for st in streams
            .iter()
            .filter(|st| st["gaps"].as_u64().unwrap_or(0) > 0)
        {
            exoctl::outln!(
                "  gaps on {}: {} of {}",
                st["topic"].as_str().unwrap_or("?"),
                st["gaps"],
                st["received"]
            );
        }
    }
}
