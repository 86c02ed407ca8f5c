//! The recorder's commands: `exoctl verify`, `exoctl recover`, `exoctl replay`, and the
//! recorder's lines in `exoctl status`. The first three read only the recording (it carries its
//! own configuration), so they need no configuration file and no running stack.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use exoctl::link::{Latest, Observers};
use exoctl::replay::replay;
use ipc_types::recorder::{RecorderStatus, RecorderStatusTopic, recorder_flag_bits};
use ipc_types::topics::CONTROL_BUFFER;
use recording::Stream;
use recording::recover::{default_output, recover};
use recording::verify::{VerifyOutcome, VerifyReport, verify};
use serde_json::{Value, json};
use service_common::Observer;

/// Exit codes of `verify` and `replay` beyond 0 (OK) and 1 (the file cannot be read).
pub mod code {
    /// `verify`: a segment does not match (the file was changed); `replay`: a divergence.
    pub const MISMATCH: i32 = 4;
    /// `verify`: what is there matches, but the file was not finished (a killed recorder's
    /// file: run `exoctl recover`).
    pub const INCOMPLETE: i32 = 5;
    pub const UNREADABLE: i32 = 1;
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
        println!(
            "  {:<24} {:>9} messages  {:>3} gaps",
            s.topic, s.messages, s.sequence_gaps
        );
    }
}

/// `exoctl verify FILE`: 0 OK, 4 a segment does not match, 5 incomplete, 1 unreadable.
pub fn verify_cmd(file: &Path, as_json: bool) -> i32 {
    let outcome = match verify(file) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("verify: {e}");
            return code::UNREADABLE;
        }
    };
    let (verdict, report, detail, exit) = match &outcome {
        VerifyOutcome::Ok(r) => ("ok", r, Value::Null, 0),
        VerifyOutcome::Incomplete { report, unsealed } => (
            "incomplete",
            report,
            json!({ "unsealed_messages": unsealed }),
            code::INCOMPLETE,
        ),
        VerifyOutcome::Mismatch { report, mismatch } => (
            "mismatch",
            report,
            json!({
                "segment": mismatch.segment,
                "first_sequence": mismatch.first_sequence,
                "last_sequence": mismatch.last_sequence,
                "what": mismatch.what,
                "text": mismatch.to_string(),
            }),
            code::MISMATCH,
        ),
    };
    if as_json {
        let v = json!({
            "verdict": verdict,
            "file": file.to_string_lossy(),
            "segments": report.segments,
            "recovered_segments": report.recovered_segments,
            "messages": report.messages,
            "chain_head": report.chain_head,
            "streams": counts_json(report),
            "detail": detail,
        });
        println!("{v}");
        return exit;
    }
    match &outcome {
        VerifyOutcome::Ok(r) => {
            println!(
                "OK: {} segments, {} messages, chain head {}",
                r.segments, r.messages, r.chain_head
            );
            if r.recovered_segments > 0 {
                println!(
                    "  note: {} segment(s) were added by `exoctl recover` (messages the recorder \
                     wrote after its last seal; the recorder never sealed them)",
                    r.recovered_segments
                );
            }
            print_counts(r);
        }
        VerifyOutcome::Incomplete { report, unsealed } => {
            println!(
                "INCOMPLETE: {} segments ({} messages) match; the file was not finished \
                 ({unsealed} messages after the last seal). Run `exoctl recover {}`.",
                report.segments,
                report.messages,
                file.display()
            );
            print_counts(report);
        }
        VerifyOutcome::Mismatch { report, mismatch } => {
            println!("MISMATCH: {mismatch}");
            println!(
                "  {} segments ({} messages) before it match",
                report.segments, report.messages
            );
        }
    }
    exit
}

/// `exoctl recover FILE [--output OUT]`.
pub fn recover_cmd(file: &Path, output: Option<&Path>) -> i32 {
    let out = output.map_or_else(|| default_output(file), Path::to_path_buf);
    match recover(file, &out) {
        Ok(r) => {
            println!(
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
            "steps_not_compared": report.steps_not_compared,
            "estimates": report.estimates,
            "estimator_instances": report.estimator_instances,
            "divergence": report.divergence.as_ref().map(|d| json!({
                "what": d.what, "instance": d.instance, "seq": d.seq, "t_ns": d.t_ns,
                "field": d.field, "recorded": d.recorded, "replayed": d.replayed,
                "text": d.to_string(),
            })),
        });
        println!("{v}");
    } else {
        match &report.divergence {
            None => println!(
                "identical: {} supervisor steps ({} instance(s)) and {} operator requests reach \
                 the recorded decisions; {} estimates ({} instance(s)) match",
                report.supervisor_steps,
                report.supervisor_instances,
                report.requests,
                report.estimates,
                report.estimator_instances
            ),
            Some(d) => println!("DIVERGES: {d}"),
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
        println!("recorder: not attached");
        return;
    }
    let state = if r["write_error"] == true {
        "WRITE ERROR"
    } else if r["recording"] == true {
        "recording"
    } else {
        "not recording"
    };
    println!(
        "recorder: {state}  pid {}  {:.1} MB in the current file  lag {} ms",
        r["pid"],
        r["bytes_written"].as_f64().unwrap_or(0.0) / 1e6,
        r["lag_ms"]
            .as_f64()
            .map_or("-".into(), |l| format!("{l:.0}"))
    );
    println!(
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
            println!(
                "  gaps on {}: {} of {}",
                st["topic"].as_str().unwrap_or("?"),
                st["gaps"],
                st["received"]
            );
        }
    }
}
