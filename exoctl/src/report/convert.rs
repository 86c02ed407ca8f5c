//! From a recording file to the report's input: messages sorted into typed streams, the
//! session metadata into label/value rows, the robot file's joints into names and units, and
//! the page written next to the recording (or into a folder).

use std::path::{Path, PathBuf};

use ipc_types::events::{OperatorEvent, event_kind, supervisor_input_kind};
use ipc_types::requests::{controller_kind, operator_kind, sim_kind};
use ipc_types::{ControlMode, FaultCode, PlantFault, RejectReason, SafetyState, ServiceId};
use recording::{Recording, RecordingReadError, Sample, read_recording};

use super::{
    JointLabel, OtherStream, ReportMeta, SessionData, SessionEvent, StreamCount, Timed, render_html,
};

/// Writing a report failed.
#[derive(Debug)]
pub enum ReportWriteError {
    /// The recording could not be read.
    Read(RecordingReadError),
    /// The output folder could not be created or the page not written.
    Write {
        path: PathBuf,
        error: std::io::Error,
    },
}

impl std::fmt::Display for ReportWriteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Read(e) => write!(f, "reading the recording: {e}"),
            Self::Write { path, error } => write!(f, "writing {}: {error}", path.display()),
        }
    }
}

impl std::error::Error for ReportWriteError {}

/// Where the page for `recording` goes: `<stem>.html` beside the recording, or in `out_dir`.
pub fn report_path(recording: &Path, out_dir: Option<&Path>) -> PathBuf {
    let stem = recording
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let name = format!("{stem}.html");
    match out_dir {
        Some(dir) => dir.join(name),
        None => recording.with_file_name(name),
    }
}

/// Reads the recording at `file`, renders its page and writes it to [`report_path`]. Returns
/// the page's path.
pub fn write_report(file: &Path, out_dir: Option<&Path>) -> Result<PathBuf, ReportWriteError> {
    write_report_with_figures(file, out_dir).map(|(path, _)| path)
}

/// As [`write_report`], and returns the page's per-joint figures as one JSON object (what
/// `exoctl report --json` prints): `{"page": path, "joints": [{"name", "tracking_error_rms",
/// "current_chatter_a_rms", "unit"}]}`, the tracking error in degrees (mm for a prismatic
/// joint), `null` where the recording has nothing to compute it from.
pub fn write_report_with_figures(
    file: &Path,
    out_dir: Option<&Path>,
) -> Result<(PathBuf, serde_json::Value), ReportWriteError> {
    let recording = read_recording(file).map_err(ReportWriteError::Read)?;
    let title = file
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let (data, meta) = session_from_recording(recording, &title);
    let summary = super::summary::summarize(&data);
    let joints: Vec<serde_json::Value> = summary
        .joints
        .iter()
        .enumerate()
        .map(|(j, js)| {
            let (k, unit, _) = meta.unit(j);
            serde_json::json!({
                "name": meta.joints.get(j).map(|l| l.name.clone()),
                "unit": unit,
                "tracking_error_rms": js.tracking_rms.map(|e| e * k),
                "current_chatter_a_rms": js.current_chatter_a_rms,
            })
        })
        .collect();
    let page = render_html(&data, &meta);
    let path = report_path(file, out_dir);
    if let Some(dir) = out_dir {
        std::fs::create_dir_all(dir).map_err(|error| ReportWriteError::Write {
            path: dir.to_path_buf(),
            error,
        })?;
    }
    std::fs::write(&path, page).map_err(|error| ReportWriteError::Write {
        path: path.clone(),
        error,
    })?;
    let figures = serde_json::json!({
        "page": path.display().to_string(),
        "joints": joints,
    });
    Ok((path, figures))
}

/// Sorts a recording's messages into the report's streams and describes the session.
pub fn session_from_recording(recording: Recording, title: &str) -> (SessionData, ReportMeta) {
    let meta = report_meta(&recording, title);
    let mut data = SessionData {
        lockstep: match recording.metadata.sim_mode.as_str() {
            "lockstep" => Some(true),
            "realtime" => Some(false),
            _ => None,
        },
        recorder_counts: recording
            .stream_counts
            .iter()
            .map(|c| StreamCount {
                topic: c.topic.clone(),
                received: c.received,
                gaps: c.gaps,
                dropped: c.dropped,
            })
            .collect(),
        ..SessionData::default()
    };
    let mut supervisor_cycles = OtherStream {
        topic: String::new(),
        headers: Vec::new(),
    };
    let mut events = OtherStream {
        topic: String::new(),
        headers: Vec::new(),
    };
    for m in recording.messages {
        let (log_time_ns, publish_time_ns) = (m.log_time_ns, m.publish_time_ns);
        macro_rules! push {
            ($v:expr, $s:expr) => {
                $v.push(Timed {
                    log_time_ns,
                    publish_time_ns,
                    sample: $s,
                })
            };
        }
        match m.sample {
            Sample::HwSensors(s) => push!(data.hw_sensors, s),
            Sample::AmpOutputs(s) => push!(data.amp, s),
            Sample::SafetyOutputs(s) => push!(data.safety_out, s),
            Sample::Raw(s) => push!(data.raw, s),
            Sample::Estimate(s) => push!(data.estimate, s),
            Sample::Command(s) => push!(data.command, s),
            Sample::Safety(s) => push!(data.status, s),
            Sample::Clock(s) => push!(data.clock, s),
            Sample::Truth(s) => push!(data.truth, s),
            Sample::Recorder(s) => push!(data.recorder, s),
            Sample::SupervisorCycle(s) => {
                supervisor_cycles.topic = m.topic;
                supervisor_cycles.headers.push(s.header);
            }
            Sample::Event(e) => {
                events.topic = m.topic;
                events.headers.push(e.header);
                data.events.push(event_from(&e));
            }
        }
    }
    for other in [events, supervisor_cycles] {
        if !other.headers.is_empty() {
            data.other_streams.push(other);
        }
    }
    (data, meta)
}

fn report_meta(recording: &Recording, title: &str) -> ReportMeta {
    let m = &recording.metadata;
    let short = |hash: &str| hash.chars().take(16).collect::<String>();
    let mut info = vec![
        (
            "robot".to_string(),
            format!("{} ({})", m.robot_name, m.robot_file),
        ),
        ("robot file SHA-256".into(), short(&m.robot_sha256)),
        (
            "patient".into(),
            format!("{:.2} m, {:.1} kg", m.patient_height_m, m.patient_mass_kg),
        ),
        ("configuration".into(), m.config_file.clone()),
        ("configuration SHA-256".into(), short(&m.config_sha256)),
        ("cycle rate".into(), format!("{} Hz", m.rate_hz)),
        ("simulation mode".into(), m.sim_mode.clone()),
        (
            "recorded by".into(),
            format!("exo {} (commit {})", m.software_version, m.commit),
        ),
        ("recording started (UTC)".into(), m.start_time_utc.clone()),
        ("file of the session".into(), m.file_index.to_string()),
    ];
    info.push((
        "file state".into(),
        if recording.complete {
            format!("finished cleanly, {} sealed segments", recording.segments)
        } else {
            format!(
                "not finished (the recorder stopped without closing it): read up to its last complete record, {} sealed segments",
                recording.segments
            )
        },
    ));
    info.push(("messages".into(), recording.messages.len().to_string()));
    ReportMeta {
        title: title.to_string(),
        joints: joint_labels(&m.robot_text),
        info,
    }
}

/// Joint names and kinds from the robot file's text (`[[joints]]` with `name` and `kind`).
/// Only these two keys are read, so that a robot file of another version still labels its
/// joints; anything unreadable gives no labels ("joint N").
pub fn joint_labels(robot_text: &str) -> Vec<JointLabel> {
    let Ok(doc) = robot_text.parse::<toml::Table>() else {
        return Vec::new();
    };
    let Some(joints) = doc.get("joints").and_then(|j| j.as_array()) else {
        return Vec::new();
    };
    joints
        .iter()
        .enumerate()
        .map(|(i, j)| JointLabel {
            name: j
                .get("name")
                .and_then(|n| n.as_str())
                .map_or_else(|| format!("joint {}", i + 1), str::to_string),
            prismatic: j.get("kind").and_then(|k| k.as_str()) == Some("prismatic"),
        })
        .collect()
}

fn answer(e: &OperatorEvent) -> String {
    if e.accepted == 1 {
        "accepted".into()
    } else {
        let reason = RejectReason::try_from(e.reason)
            .map_or_else(|x| x.to_string(), |r| r.name().replace('_', " "));
        format!("refused ({reason})")
    }
}

fn state_name(code: u32) -> String {
    SafetyState::try_from(code).map_or_else(|e| e.to_string(), |s| s.name().into())
}

/// What the supervisor's process observed, in words.
fn supervisor_input_text(e: &OperatorEvent) -> String {
    let Some(input) = e.as_supervisor_input() else {
        return String::new();
    };
    let service =
        || ServiceId::try_from(input.subject).map_or_else(|x| x.to_string(), |s| s.name().into());
    match input.kind {
        supervisor_input_kind::CONFIGURATION_REPORT if input.present => {
            let hash: String = input.hash.iter().map(|b| format!("{b:02x}")).collect();
            format!("{} runs configuration {hash}", service())
        }
        supervisor_input_kind::CONFIGURATION_REPORT => {
            format!("{} reports no configuration (gone)", service())
        }
        supervisor_input_kind::FOREIGN_PUBLISHER => {
            let topic = supervisor::WatchedTopic::ALL
                .get(input.subject as usize)
                .map_or("an unknown topic", |t| t.name());
            if input.present {
                format!("foreign publisher on {topic}: pid {}", input.pid)
            } else {
                format!("no foreign publisher on {topic}")
            }
        }
        supervisor_input_kind::STATE_WRITE if input.present => "state file written".into(),
        supervisor_input_kind::STATE_WRITE => "state file could not be written".into(),
        other => format!("supervisor input of kind {other}"),
    }
}

/// One row of the event table.
pub fn event_from(e: &OperatorEvent) -> SessionEvent {
    let t_ns = (e.header.t_ns != 0).then_some(e.header.t_ns);
    let (kind, text) = match e.kind {
        event_kind::OPERATOR_REQUEST => {
            let what = match e.request_kind {
                operator_kind::ENABLE => "enable",
                operator_kind::DISABLE => "disable",
                operator_kind::RESET => "reset",
                _ => "unknown request",
            };
            (
                "operator",
                format!("{what}: {}, state {}", answer(e), state_name(e.result_code)),
            )
        }
        event_kind::CONTROLLER_REQUEST => {
            let mode = ControlMode::try_from(e.request_code)
                .map_or_else(|x| x.to_string(), |m| m.name().into());
            let what = match e.request_kind {
                controller_kind::SET_MODE => format!("mode {mode}"),
                controller_kind::MOVE_TO => {
                    let n = (e.n_joints as usize).min(e.target.len());
                    let target: Vec<String> =
                        e.target[..n].iter().map(|v| format!("{:.3}", v)).collect();
                    format!(
                        "move ({mode}) to [{}] (rad/m), {:.2} s asked, {:.2} s planned",
                        target.join(", "),
                        e.value,
                        e.result_value
                    )
                }
                controller_kind::STOP => "stop".into(),
                _ => "unknown request".into(),
            };
            ("controller", format!("{what}: {}", answer(e)))
        }
        event_kind::SIM_REQUEST => {
            let on = if e.value != 0.0 { "press" } else { "release" };
            let what = match e.request_kind {
                sim_kind::DEADMAN => format!("dead-man {on}"),
                sim_kind::ESTOP => format!("e-stop {on}"),
                sim_kind::INJECT => {
                    let fault = PlantFault::try_from(e.request_code)
                        .map_or_else(|x| x.to_string(), |f| f.name().into());
                    format!(
                        "inject {fault} on joint {} (magnitude {})",
                        e.joint.saturating_add(1),
                        e.value
                    )
                }
                sim_kind::CLEAR_FAULTS => "clear injected faults".into(),
                sim_kind::PATIENT_TORQUE => format!(
                    "patient torque {} Nm on joint {}",
                    e.value,
                    e.joint.saturating_add(1)
                ),
                _ => "unknown request".into(),
            };
            ("simulation", format!("{what}: {}", answer(e)))
        }
        event_kind::TRANSITION => {
            let mut text = format!(
                "{} → {}",
                state_name(e.request_code),
                state_name(e.result_code)
            );
            if let Ok(f) = FaultCode::try_from(e.fault)
                && f != FaultCode::None
            {
                text.push_str(&format!(" ({})", f.name()));
            }
            let why = e.text();
            if !why.is_empty() {
                text.push_str(": ");
                text.push_str(&why);
            }
            ("transition", text)
        }
        event_kind::SUPERVISOR_INPUT => ("supervisor input", supervisor_input_text(e)),
        _ => ("unknown", format!("event kind {}", e.kind)),
    };
    SessionEvent {
        t_ns,
        kind: kind.into(),
        text,
    }
}
