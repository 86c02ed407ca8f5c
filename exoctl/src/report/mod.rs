//! `exoctl report`: one self-contained HTML page about a recorded session, for audits — joint
//! angles commanded and measured, motor currents, the safety state over time, the faults, the
//! loop latency and a summary table. Plots are inline SVG written here; the page loads nothing.
//!
//! [`SessionData`] is the input (typed samples with their recorder times); [`render_html`] is
//! pure: the same data gives the same page, byte for byte.

pub mod convert;
pub mod summary;
pub mod svg;

#[cfg(test)]
mod tests;

use std::fmt::Write;

use ipc_types::{
    AmpOutputs, ClockTick, Command, ControlMode, Estimate, GroundTruth, HwSensors, RawSensors,
    RecorderStatus, SafetyOutputs, SafetyState, SafetyStatus, alarm_bits, input_bits,
};

use summary::{Summary, quantile, summarize};
use svg::{
    Bands, Bin, FAULT_COLOR, Histogram, Lane, Level, LinePlot, Marker, Series, Stroke, Timeline,
    escape,
};

/// One recorded sample with the times the recording gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timed<T> {
    /// When the recorder received it (ns of the recorder's clock).
    pub log_time_ns: u64,
    /// When it was published, as the recording says (ns).
    pub publish_time_ns: u64,
    pub sample: T,
}

/// Something that happened in the session besides the samples (an operator request, a
/// recorder note), shown in a table.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionEvent {
    /// Cycle time it belongs to, if known (ns of the stack's time base).
    pub t_ns: Option<u64>,
    /// Short kind, e.g. "enable".
    pub kind: String,
    /// What happened.
    pub text: String,
}

/// The recorder's own count for one stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamCount {
    /// Recording topic name, e.g. "/exo/raw".
    pub topic: String,
    /// Samples received.
    pub received: u64,
    /// Sequence gaps seen on receipt.
    pub gaps: u64,
    /// Received but not written (queue overflow or write error).
    pub dropped: u64,
}

/// The headers of a stream the report does not plot (only counted in the stream table).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OtherStream {
    /// Recording topic name.
    pub topic: String,
    pub headers: Vec<ipc_types::Header>,
}

/// Everything a report is made from: each stream's samples in the order they were recorded.
#[derive(Debug, Clone, Default)]
pub struct SessionData {
    pub hw_sensors: Vec<Timed<HwSensors>>,
    pub amp: Vec<Timed<AmpOutputs>>,
    pub safety_out: Vec<Timed<SafetyOutputs>>,
    pub raw: Vec<Timed<RawSensors>>,
    pub estimate: Vec<Timed<Estimate>>,
    pub command: Vec<Timed<Command>>,
    pub status: Vec<Timed<SafetyStatus>>,
    pub clock: Vec<Timed<ClockTick>>,
    pub truth: Vec<Timed<GroundTruth>>,
    pub recorder: Vec<Timed<RecorderStatus>>,
    pub events: Vec<SessionEvent>,
    /// Streams counted but not plotted (operator events, supervisor cycles).
    pub other_streams: Vec<OtherStream>,
    /// The recorder's per-stream counts at the end of the session, if it wrote them.
    pub recorder_counts: Vec<StreamCount>,
    /// Lockstep (cycle time is plant time) or real time (cycle time is CLOCK_MONOTONIC), as the
    /// session metadata says; `None` if unknown (then the plant's ground truth flag is used).
    pub lockstep: Option<bool>,
}

/// A joint's name and kind, for labels and units.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JointLabel {
    pub name: String,
    /// Prismatic joints are shown in mm, revolute ones in degrees.
    pub prismatic: bool,
}

/// What the page says about the session besides the samples.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReportMeta {
    /// Page title, e.g. the recording's file name.
    pub title: String,
    /// Joint names and kinds in the robot file's order; missing ones are "joint N", revolute.
    pub joints: Vec<JointLabel>,
    /// Session facts (robot, patient, versions, hashes) as label/value rows.
    pub info: Vec<(String, String)>,
}

impl ReportMeta {
    fn joint_name(&self, j: usize) -> String {
        match self.joints.get(j) {
            Some(l) => format!("joint {} ({})", j + 1, l.name),
            None => format!("joint {}", j + 1),
        }
    }
    fn prismatic(&self, j: usize) -> bool {
        self.joints.get(j).is_some_and(|l| l.prismatic)
    }
    /// Factor from SI to the unit shown, and that unit's name (position, speed).
    fn unit(&self, j: usize) -> (f64, &'static str, &'static str) {
        if self.prismatic(j) {
            (1e3, "mm", "mm/s")
        } else {
            (180.0 / std::f64::consts::PI, "°", "°/s")
        }
    }
}

/// Height of a per-joint plot.
const JOINT_PLOT_HEIGHT: f64 = 230.0;
/// Colours: commanded dashed orange, io's output green, measured blue.
const COMMANDED: &str = "#e6700a";
const WRITTEN: &str = "#2ca02c";
const MEASURED: &str = "#1f5fbf";
/// Measured currents are noisy: a lighter blue keeps the setpoints drawn over them readable.
const MEASURED_CURRENT: &str = "#8db4e6";
const RELAY_BAND: &str = "#e9f5e1";

const STYLE: &str = "body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:20px 28px;color:#222;max-width:1500px}\
h1{font-size:22px;margin-bottom:4px}h2{font-size:18px;margin:30px 0 8px;border-bottom:1px solid #ccc;padding-bottom:3px}\
table{border-collapse:collapse;font-size:13px;margin:6px 0}td,th{border:1px solid #d5d5d5;padding:3px 9px;text-align:right;vertical-align:top}\
th{background:#f3f3f3}.l{text-align:left}.bad{color:#b00;font-weight:600}\
.grid2{display:grid;grid-template-columns:repeat(auto-fill,minmax(540px,1fr));gap:14px 18px}\
svg.plot{width:100%;height:auto;display:block}svg text{font-family:system-ui,sans-serif}\
.title{font-size:13px;font-weight:600}.legend,.tick{font-size:11px;fill:#333}.axis{font-size:12px;fill:#222}\
.seg{font-size:11px;fill:#111}.marker{font-size:10px;font-weight:700}\
.area{fill:none;stroke:#999;stroke-width:.8}.grid{stroke:#e6e6e6;stroke-width:.7}.line{fill:none;stroke-width:1.4;stroke-linejoin:round}\
.caption,.empty{font-size:13px;color:#555;max-width:980px}.empty{font-style:italic}";

/// Converts cycle times to seconds since the session's first cycle.
#[derive(Debug, Clone, Copy)]
struct Clock {
    t0_ns: u64,
}

impl Clock {
    fn s(&self, t_ns: u64) -> f64 {
        (t_ns as i128 - self.t0_ns as i128) as f64 * 1e-9
    }
}

/// Everything the plot builders share.
#[derive(Debug)]
struct Ctx<'a> {
    data: &'a SessionData,
    meta: &'a ReportMeta,
    summary: Summary,
    clock: Clock,
    x_range: (f64, f64),
    max_gap: f64,
    markers: Vec<Marker>,
    bands: Bands,
}

/// Renders the whole page.
pub fn render_html(data: &SessionData, meta: &ReportMeta) -> String {
    let summary = summarize(data);
    let clock = Clock {
        t0_ns: summary.span_ns.map_or(0, |s| s.0),
    };
    let x_range = (0.0, summary.duration_s());
    // A break of more than five cycles in a stream is drawn as a gap.
    let max_gap = summary
        .period_ns
        .map_or(f64::INFINITY, |p| 5.0 * p as f64 * 1e-9);
    let markers = summary
        .faults
        .iter()
        .enumerate()
        .map(|(i, f)| Marker {
            x: clock.s(f.t_ns),
            label: format!("F{}", i + 1),
            color: FAULT_COLOR,
        })
        .collect();
    let bands = Bands {
        name: "relay closed".into(),
        color: RELAY_BAND,
        spans: summary
            .relay_closed_spans
            .iter()
            .map(|&(a, b)| (clock.s(a), clock.s(b)))
            .collect(),
    };
    let ctx = Ctx {
        data,
        meta,
        summary,
        clock,
        x_range,
        max_gap,
        markers,
        bands,
    };

    let mut out = String::with_capacity(256 * 1024);
    let title = if meta.title.is_empty() {
        "exo session report".to_string()
    } else {
        format!("exo session report: {}", meta.title)
    };
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        escape(&title),
        escape(&title)
    );
    if ctx.summary.span_ns.is_none() {
        out.push_str(
            "<p class=\"empty\" id=\"no-samples\">This recording holds no samples of the control loop: there is nothing to plot or summarise.</p>\n",
        );
    } else if ctx.summary.cycles < 2 {
        let _ = writeln!(
            out,
            "<p class=\"empty\" id=\"short\">This recording is very short ({} raw samples): the plots and numbers below say little.</p>",
            ctx.summary.cycles
        );
    }
    session_info(&mut out, &ctx);
    if ctx.summary.span_ns.is_some() {
        summary_tables(&mut out, &ctx);
        fault_table(&mut out, &ctx);
        state_section(&mut out, &ctx);
        angle_section(&mut out, &ctx);
        current_section(&mut out, &ctx);
        latency_section(&mut out, &ctx);
    }
    stream_table(&mut out, &ctx);
    event_table(&mut out, &ctx);
    let _ = write!(
        out,
        "<p class=\"caption\">Made by exoctl {} from the recorded samples alone. Times are seconds of cycle time (the stack's time base: plant time in lockstep) since the first recorded cycle.</p>\n</body>\n</html>\n",
        env!("CARGO_PKG_VERSION")
    );
    out
}

fn session_info(out: &mut String, ctx: &Ctx<'_>) {
    if ctx.meta.info.is_empty() {
        return;
    }
    out.push_str("<h2>Session</h2>\n<table id=\"session\">\n");
    for (k, v) in &ctx.meta.info {
        let _ = writeln!(
            out,
            "<tr><th class=\"l\">{}</th><td class=\"l\">{}</td></tr>",
            escape(k),
            escape(v)
        );
    }
    out.push_str("</table>\n");
}

fn opt<T>(v: Option<T>, f: impl Fn(T) -> String) -> String {
    v.map_or_else(|| "–".to_string(), f)
}

fn summary_tables(out: &mut String, ctx: &Ctx<'_>) {
    let s = &ctx.summary;
    out.push_str("<h2>Summary</h2>\n<table id=\"summary\">\n");
    let mut row = |k: &str, v: String, bad: bool| {
        let class = if bad { "l bad" } else { "l" };
        let _ = writeln!(
            out,
            "<tr><th class=\"l\">{}</th><td class=\"{class}\">{}</td></tr>",
            escape(k),
            escape(&v)
        );
    };
    row("duration", format!("{:.3} s", s.duration_s()), false);
    row(
        "cycles (io raw samples)",
        format!(
            "{}{}",
            s.cycles,
            opt(s.period_ns, |p| format!(
                " at a period of {:.3} ms",
                p as f64 * 1e-6
            ))
        ),
        false,
    );
    let plant = if ctx.data.truth.is_empty() {
        "no simulated plant recorded"
    } else {
        "simulated plant"
    };
    let mode = match s.lockstep {
        Some(true) => "lockstep",
        Some(false) => "real time",
        None => "time base unknown",
    };
    row("run", format!("{mode}, {plant}"), false);
    row(
        "relay closed (motor power commanded on)",
        format!("{:.3} s", s.relay_closed_s()),
        false,
    );
    row(
        "faults latched",
        s.faults.len().to_string(),
        !s.faults.is_empty(),
    );
    row(
        "commands that missed io's deadline / rejected by io",
        format!(
            "{} / {}",
            opt(s.commands_missed, |v| v.to_string()),
            opt(s.commands_rejected, |v| v.to_string())
        ),
        s.commands_missed.unwrap_or(0) + s.commands_rejected.unwrap_or(0) > 0,
    );
    let gaps = s.total_seq_gaps();
    row(
        "samples missing (sequence gaps, all streams)",
        gaps.to_string(),
        gaps > 0,
    );
    row(
        "samples the recorder dropped (received, not written)",
        opt(s.recorder_dropped, |v| v.to_string()),
        s.recorder_dropped.unwrap_or(0) > 0,
    );
    row(
        "loop latency, io's raw sample to amplifier output: median / 99 % / max",
        match (
            quantile(&s.latency.raw_to_output_us, 0.5),
            quantile(&s.latency.raw_to_output_us, 0.99),
            quantile(&s.latency.raw_to_output_us, 1.0),
        ) {
            (Some(a), Some(b), Some(c)) => format!("{a:.0} / {b:.0} / {c:.0} µs"),
            _ => "–".into(),
        },
        false,
    );
    out.push_str("</table>\n");

    if s.n_joints == 0 {
        return;
    }
    out.push_str(
        "<table id=\"joints\">\n<tr><th class=\"l\">joint</th><th>lowest</th><th>highest</th><th>range of motion reached</th><th>peak speed</th><th>at</th><th>peak measured current</th><th>tracking error (rms)</th><th>current chatter (rms)</th></tr>\n",
    );
    for (j, js) in s.joints.iter().enumerate() {
        let (k, unit, speed_unit) = ctx.meta.unit(j);
        let _ = writeln!(
            out,
            "<tr id=\"joint-{j}\"><td class=\"l\">{}</td><td>{}</td><td>{}</td><td class=\"rom\">{}</td><td class=\"speed\">{}</td><td>{}</td><td>{}</td><td class=\"tracking\">{}</td><td class=\"chatter\">{}</td></tr>",
            escape(&ctx.meta.joint_name(j)),
            opt(js.position_range, |r| format!("{:.1} {unit}", r.0 * k)),
            opt(js.position_range, |r| format!("{:.1} {unit}", r.1 * k)),
            opt(js.range_of_motion(), |r| format!("{:.1} {unit}", r * k)),
            opt(js.peak_speed, |p| format!("{:.1} {speed_unit}", p.0 * k)),
            opt(js.peak_speed, |p| format!("{:.3} s", ctx.clock.s(p.1))),
            opt(js.peak_current_a, |i| format!("{i:.2} A")),
            opt(js.tracking_rms, |e| format!("{:.3} {unit}", e * k)),
            opt(js.current_chatter_a_rms, |i| format!("{i:.3} A")),
        );
    }
    out.push_str("</table>\n<p class=\"caption\">Positions and speeds are the estimator's (referenced samples only) over the whole recording; currents are io's measurement. Tracking error: the controller's reference minus the estimated position while a trajectory is active. Current chatter: the change of the commanded current from one cycle to the next while the motors are driven, a vibration the patient feels.</p>\n");
}

fn fault_table(out: &mut String, ctx: &Ctx<'_>) {
    out.push_str("<h2>Faults</h2>\n");
    if ctx.summary.faults.is_empty() {
        out.push_str(
            "<p id=\"no-faults\">The supervisor latched no fault in this recording.</p>\n",
        );
        return;
    }
    out.push_str(
        "<table id=\"faults\">\n<tr><th>#</th><th>time</th><th class=\"l\">code</th><th class=\"l\">joint</th><th>value</th><th class=\"l\">description</th></tr>\n",
    );
    for (i, f) in ctx.summary.faults.iter().enumerate() {
        let joint = f
            .joint_index()
            .map_or_else(|| "–".to_string(), |j| ctx.meta.joint_name(j));
        let _ = writeln!(
            out,
            "<tr class=\"fault\"><td>F{}</td><td>{:.3} s</td><td class=\"l\">{} ({})</td><td class=\"l\">{}</td><td>{}</td><td class=\"l\">{}</td></tr>",
            i + 1,
            ctx.clock.s(f.t_ns),
            escape(&f.name()),
            f.code,
            escape(&joint),
            format_value(f.value),
            escape(&f.description()),
        );
    }
    out.push_str("</table>\n<p class=\"caption\">Time is the cycle at which the supervisor latched the fault; the value is the measurement that tripped it, in SI units (rad, rad/s, A, N, Nm, s) as the supervisor recorded it. The red dashed lines F1, F2, … in the plots mark the same instants.</p>\n");
}

fn format_value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    if v.abs() >= 1e4 || v.abs() < 1e-3 {
        format!("{v:.4e}")
    } else {
        format!("{v:.4}")
    }
}

/// Level indices of a lane that is a yes/no condition.
fn yes_no(yes: &'static str, no: &'static str, color: &'static str) -> Vec<Level> {
    vec![
        Level {
            name: no,
            color: "#f1f1f1",
            rank: 0,
            in_legend: false,
        },
        Level {
            name: yes,
            color,
            rank: 1,
            in_legend: false,
        },
    ]
}

/// Run-length steps of `value` over the samples (only changes are kept).
fn steps<T>(
    samples: &[Timed<T>],
    clock: Clock,
    t: impl Fn(&T) -> u64,
    value: impl Fn(&T) -> usize,
) -> Vec<(f64, usize)> {
    let mut out: Vec<(f64, usize)> = Vec::new();
    for s in samples {
        let v = value(&s.sample);
        if out.last().is_none_or(|l| l.1 != v) {
            out.push((clock.s(t(&s.sample)), v));
        }
    }
    out
}

fn state_section(out: &mut String, ctx: &Ctx<'_>) {
    out.push_str("<h2>Safety state</h2>\n");
    let status = &ctx.data.status;
    if status.is_empty() && ctx.data.command.is_empty() {
        out.push_str(
            "<p class=\"empty\">No safety status or command samples in this recording.</p>\n",
        );
        return;
    }
    let end = ctx.x_range.1;
    let t = |s: &SafetyStatus| s.header.t_ns;
    // Indexed by the state's wire value (`as_u32`): every state in its order, then "unknown".
    let mut state_levels: Vec<Level> = [
        (SafetyState::Off, "#bdbdbd", 0),
        (SafetyState::Ready, "#9ecae1", 1),
        (SafetyState::Enabled, "#74c476", 2),
        (SafetyState::Stopping, "#fdae6b", 5),
        (SafetyState::Fault, FAULT_COLOR, 7),
        (SafetyState::Holding, "#fdd0a2", 3),
        (SafetyState::Lowering, "#c7e9c0", 4),
    ]
    .iter()
    .map(|&(s, color, rank)| Level {
        name: s.name(),
        color,
        rank,
        in_legend: true,
    })
    .collect();
    state_levels.push(Level {
        name: "unknown",
        color: "#636363",
        rank: 6,
        in_legend: false,
    });
    let unknown_state = state_levels.len() - 1;
    let mut lanes = Vec::new();
    if !status.is_empty() {
        lanes.push(Lane {
            name: "safety state".into(),
            levels: state_levels,
            steps: steps(status, ctx.clock, t, |s| {
                s.safety_state()
                    .map_or(unknown_state, |st| st.as_u32() as usize)
            }),
            end,
            label_segments: true,
        });
        lanes.push(Lane {
            name: "relay".into(),
            levels: yes_no("closed", "open", "#31a354"),
            steps: steps(status, ctx.clock, t, |s| usize::from(s.relay_closed == 1)),
            end,
            label_segments: true,
        });
        lanes.push(Lane {
            name: "dead-man".into(),
            levels: yes_no("held", "released", "#6baed6"),
            steps: steps(status, ctx.clock, t, |s| {
                usize::from(s.inputs & input_bits::DEADMAN_HELD != 0)
            }),
            end,
            label_segments: true,
        });
        lanes.push(Lane {
            name: "e-stop".into(),
            levels: yes_no("pressed", "released", "#e6550d"),
            steps: steps(status, ctx.clock, t, |s| {
                usize::from(s.inputs & input_bits::ESTOP_PRESSED != 0)
            }),
            end,
            label_segments: true,
        });
        if status
            .iter()
            .any(|s| s.sample.alarms & alarm_bits::RECORDER != 0)
        {
            lanes.push(Lane {
                name: "recorder alarm".into(),
                levels: yes_no("alarm", "ok", "#9467bd"),
                steps: steps(status, ctx.clock, t, |s| {
                    usize::from(s.alarms & alarm_bits::RECORDER != 0)
                }),
                end,
                label_segments: true,
            });
        }
    }
    if !ctx.data.command.is_empty() {
        let colors = ["#d9d9d9", "#c6dbef", "#c7e9c0", "#fdd0a2", "#dadaeb"];
        let mut levels: Vec<Level> = ControlMode::ALL
            .iter()
            .zip(colors)
            .map(|(m, color)| Level {
                name: m.name(),
                color,
                rank: 1,
                in_legend: false,
            })
            .collect();
        levels.push(Level {
            name: "unknown",
            color: "#636363",
            rank: 2,
            in_legend: false,
        });
        let unknown = levels.len() - 1;
        lanes.push(Lane {
            name: "control mode".into(),
            levels,
            steps: steps(
                &ctx.data.command,
                ctx.clock,
                |c: &Command| c.header.t_ns,
                |c| ControlMode::try_from(c.mode).map_or(unknown, |m| m.as_u32() as usize),
            ),
            end,
            label_segments: true,
        });
    }
    out.push_str(&svg::timeline(&Timeline {
        id: "state".into(),
        title: "Safety state, relay, operator inputs and control mode over time".into(),
        x_label: "time (s)".into(),
        x_range: ctx.x_range,
        lanes,
        markers: ctx.markers.clone(),
    }));
    out.push_str("\n<p class=\"caption\">From the supervisor's status (state, relay command, the inputs it saw) and the controller's commands (mode). Where a pixel column holds several values, the most severe is drawn, so a short fault is never hidden.</p>\n");
}

/// Points (seconds since the first cycle, value) of the samples of a stream that `keep` accepts.
fn points<T>(
    samples: &[Timed<T>],
    clock: Clock,
    keep: impl Fn(&T) -> bool,
    t: impl Fn(&T) -> u64,
    value: impl Fn(&T) -> f64,
) -> Vec<(f64, f64)> {
    samples
        .iter()
        .filter(|s| keep(&s.sample))
        .map(|s| (clock.s(t(&s.sample)), value(&s.sample)))
        .collect()
}

/// The least span of an angle plot's axis, deg: a joint that did not move (its readings
/// flicker by an encoder count, about 0.001 deg) is drawn flat, while a movement of a tenth of
/// a degree, well below what the supervisor's standstill check tolerates, still shows.
const ANGLE_MIN_SPAN_DEG: f64 = 5.0;
/// The same for a prismatic joint's position, mm.
const POSITION_MIN_SPAN_MM: f64 = 5.0;
/// The least span of a current plot's axis, A: the amplifier monitor's noise of a few mA stays
/// flat, a chatter of some tens of mA (what the joint table's chatter figure is about) shows.
const CURRENT_MIN_SPAN_A: f64 = 0.2;

fn joint_plot(
    ctx: &Ctx<'_>,
    id: String,
    title: String,
    y_label: String,
    series: Vec<Series>,
    y_include: Vec<f64>,
    y_min_span: f64,
) -> String {
    svg::line_plot(&LinePlot {
        id,
        title,
        x_label: "time (s)".into(),
        y_label,
        x_range: ctx.x_range,
        y_include,
        y_min_span,
        series,
        bands: ctx.bands.clone(),
        markers: ctx.markers.clone(),
        max_gap: ctx.max_gap,
        height: JOINT_PLOT_HEIGHT,
    })
}

fn angle_section(out: &mut String, ctx: &Ctx<'_>) {
    out.push_str("<h2>Joint angles</h2>\n");
    let n = ctx.summary.n_joints;
    if n == 0 || (ctx.data.estimate.is_empty() && ctx.data.command.is_empty()) {
        out.push_str("<p class=\"empty\">No estimate or command samples in this recording.</p>\n");
        return;
    }
    out.push_str("<div class=\"grid2\">\n");
    for j in 0..n {
        let (k, unit, _) = ctx.meta.unit(j);
        // In passive and transparent mode the reference is only a copy of the measurement
        // (unreferenced noise before referencing): the line is drawn where there is a reference.
        let commanded = points(
            &ctx.data.command,
            ctx.clock,
            |c: &Command| (c.n_joints as usize) > j,
            |c| c.header.t_ns,
            |c| {
                if has_reference(c) {
                    c.q_ref[j] * k
                } else {
                    f64::NAN
                }
            },
        );
        let measured = points(
            &ctx.data.estimate,
            ctx.clock,
            |e: &Estimate| e.referenced == 1 && (e.n_joints as usize) > j,
            |e| e.header.t_ns,
            |e| e.q[j] * k,
        );
        // Measured first, so that the commanded line is drawn on top of it.
        let series = vec![
            Series {
                name: "measured (estimator)".into(),
                color: MEASURED,
                stroke: Stroke::Solid,
                points: measured,
            },
            Series {
                name: "commanded (controller reference)".into(),
                color: COMMANDED,
                stroke: Stroke::Dashed,
                points: commanded,
            },
        ];
        let quantity = if ctx.meta.prismatic(j) {
            "position"
        } else {
            "angle"
        };
        out.push_str(&joint_plot(
            ctx,
            format!("angle-{j}"),
            format!("{}: {quantity}", ctx.meta.joint_name(j)),
            format!("{quantity} ({unit})"),
            series,
            Vec::new(),
            if ctx.meta.prismatic(j) {
                POSITION_MIN_SPAN_MM
            } else {
                ANGLE_MIN_SPAN_DEG
            },
        ));
        out.push('\n');
    }
    out.push_str("</div>\n<p class=\"caption\">Commanded: the controller's reference position, drawn while it has one of its own (hold, trajectory, impedance; in passive and transparent mode it only copies the measurement). Measured: the estimator's position, drawn once it has referenced the joints. Green background: relay commanded closed.</p>\n");
}

/// True if the command's mode follows a reference of its own.
fn has_reference(c: &Command) -> bool {
    matches!(
        ControlMode::try_from(c.mode),
        Ok(ControlMode::Hold | ControlMode::Trajectory | ControlMode::Impedance)
    )
}

fn current_section(out: &mut String, ctx: &Ctx<'_>) {
    out.push_str("<h2>Motor currents</h2>\n");
    let n = ctx.summary.n_joints;
    let d = ctx.data;
    if n == 0 || (d.command.is_empty() && d.amp.is_empty() && d.raw.is_empty()) {
        out.push_str(
            "<p class=\"empty\">No command, amplifier or raw samples in this recording.</p>\n",
        );
        return;
    }
    out.push_str("<div class=\"grid2\">\n");
    for j in 0..n {
        // Measured first and commanded last, so that the setpoints are drawn on top.
        let series = vec![
            Series {
                name: "measured".into(),
                color: MEASURED_CURRENT,
                stroke: Stroke::Solid,
                points: points(
                    &d.raw,
                    ctx.clock,
                    |r: &RawSensors| (r.n_joints as usize) > j,
                    |r| r.header.t_ns,
                    |r| r.current_measured_a[j],
                ),
            },
            Series {
                name: "written (io to amplifier)".into(),
                color: WRITTEN,
                stroke: Stroke::Solid,
                points: points(
                    &d.amp,
                    ctx.clock,
                    |a: &AmpOutputs| (a.n_joints as usize) > j,
                    |a| a.header.t_ns,
                    |a| a.current_a[j],
                ),
            },
            Series {
                name: "commanded (controller)".into(),
                color: COMMANDED,
                stroke: Stroke::Dashed,
                points: points(
                    &d.command,
                    ctx.clock,
                    |c: &Command| (c.n_joints as usize) > j,
                    |c| c.header.t_ns,
                    |c| c.current_a[j],
                ),
            },
        ];
        out.push_str(&joint_plot(
            ctx,
            format!("current-{j}"),
            format!("{}: motor current", ctx.meta.joint_name(j)),
            "current (A)".into(),
            series,
            vec![0.0],
            CURRENT_MIN_SPAN_A,
        ));
        out.push('\n');
    }
    out.push_str("</div>\n<p class=\"caption\">Commanded: the controller's current setpoint. Written: what io wrote to the amplifier after gating (zero while the supervisor does not allow motion). Measured: the amplifier's current monitor as io read it.</p>\n");
}

/// Bins of a latency histogram: `BINS` equal bins from 0 to an upper bound that holds all but
/// the rarest cycles (and the deadline, if one is drawn), and one overflow bin for the rest.
/// Returns the bins, the overflow bin and the bound.
fn latency_bins(us: &[f64], deadline_us: Option<f64>) -> (Vec<Bin>, Option<Bin>, f64) {
    const BINS: usize = 60;
    let mut sorted = us.to_vec();
    sorted.sort_by(f64::total_cmp);
    let Some(&max) = sorted.last() else {
        return (Vec::new(), None, 0.0);
    };
    let p999 = sorted[((sorted.len() as f64 * 0.999).ceil() as usize).clamp(1, sorted.len()) - 1];
    // Show everything unless a few outliers would squeeze the rest into the first bars.
    let mut hi = if max <= 3.0 * p999 { max } else { 3.0 * p999 };
    if let Some(d) = deadline_us {
        hi = hi.max(d * 1.1).min(max.max(d * 1.1));
    }
    let hi = hi.max(1.0);
    let width = hi / BINS as f64;
    let mut bins: Vec<Bin> = (0..BINS)
        .map(|i| Bin {
            lo: i as f64 * width,
            hi: (i + 1) as f64 * width,
            count: 0,
        })
        .collect();
    let mut overflow = 0;
    for &v in &sorted {
        if v > hi {
            overflow += 1;
        } else {
            let i = ((v / width) as usize).min(BINS - 1);
            bins[i].count += 1;
        }
    }
    let overflow = (overflow > 0).then_some(Bin {
        lo: hi + width,
        hi: hi + 3.0 * width,
        count: overflow,
    });
    (bins, overflow, hi)
}

/// One latency histogram with median and 99 % markers (and the deadline, if given).
fn latency_histogram(id: &str, title: &str, us: &[f64], deadline_us: Option<f64>) -> String {
    let (bins, overflow, hi) = latency_bins(us, deadline_us);
    let mut markers = Vec::new();
    if let Some(m) = quantile(us, 0.5) {
        markers.push(Marker {
            x: m,
            label: format!("median {m:.0} µs"),
            color: "#333333",
        });
    }
    if let Some(m) = quantile(us, 0.99) {
        markers.push(Marker {
            x: m,
            label: format!("99 % {m:.0} µs"),
            color: "#8c564b",
        });
    }
    if let Some(d) = deadline_us {
        markers.push(Marker {
            x: d,
            label: format!("io deadline {d:.0} µs"),
            color: FAULT_COLOR,
        });
    }
    let longest = quantile(us, 1.0).unwrap_or(0.0);
    let overflow = overflow.map(|b| {
        (
            b,
            format!("{} above {hi:.0} µs (longest {longest:.0} µs)", b.count),
        )
    });
    svg::histogram(&Histogram {
        id: id.into(),
        title: title.into(),
        x_label: "latency (µs)".into(),
        y_label: "cycles (log scale)".into(),
        bins,
        color: "#4c78a8",
        overflow,
        overflow_color: "#e45756",
        markers,
        height: 260.0,
    })
}

fn latency_section(out: &mut String, ctx: &Ctx<'_>) {
    out.push_str("<h2>Loop latency</h2>\n");
    let lat = &ctx.summary.latency;
    if lat.raw_to_output_us.is_empty() {
        out.push_str("<p class=\"empty\">No cycle has both io's raw sample and its amplifier output in this recording: no latency to show.</p>\n");
        return;
    }
    // io's output deadline is 0.9 of the period after the cycle instant (services/io).
    let deadline_us = ctx.summary.period_ns.map(|p| p as f64 * 0.9e-3);
    out.push_str("<div class=\"grid2\">\n");
    out.push_str(&latency_histogram(
        "latency",
        "io's raw sample to io's amplifier output, per cycle",
        &lat.raw_to_output_us,
        None,
    ));
    out.push('\n');
    if !lat.cycle_to_output_us.is_empty() {
        out.push_str(&latency_histogram(
            "latency-cycle",
            "Cycle instant to io's amplifier output received, per cycle",
            &lat.cycle_to_output_us,
            deadline_us,
        ));
        out.push('\n');
    }
    out.push_str("</div>\n");
    let _ = write!(
        out,
        "<p class=\"caption\">Left, what it measures: for every cycle recorded on both topics, the recorder's receive time (MCAP log time, the recorder's CLOCK_MONOTONIC) of io's amplifier output <code>/exo/hw/amp</code> minus that of io's raw sample <code>/exo/raw</code> of the same cycle (matched by the header's cycle time). It spans the estimator, the controller, io's wait for the command and its output step, and the shared-memory hand-overs between them, but not the plant's sensor read before the raw sample. Both stamps are taken by the same recorder, so its own wake-up delay largely cancels; a recorder that drains both topics in one batch shortens the value. {} cycles; {} raw samples have no amplifier output of the same cycle.",
        lat.raw_to_output_us.len(),
        lat.without_output
    );
    if lat.cycle_to_output_us.is_empty() {
        let why = if ctx.summary.lockstep == Some(true) {
            "This run was in lockstep: cycle time is plant time, the plant waits for the processes, so these are wall-clock compute and hand-over times on this machine and no deadline applies."
        } else {
            "The cycle times of this recording are not on the recorder's clock, so the time from the cycle instant cannot be shown."
        };
        let _ = writeln!(out, " {why}</p>");
    } else {
        let _ = writeln!(
            out,
            " Right: the amplifier output's log time minus the cycle instant (the header's cycle time, CLOCK_MONOTONIC like the log time in real-time runs): an upper bound of how long after the cycle instant io wrote the output, since the recorder's own receive delay is included. The red line is io's output deadline, 0.9 of the period after the cycle instant.</p>"
        );
    }
}

fn stream_table(out: &mut String, ctx: &Ctx<'_>) {
    out.push_str("<h2>Streams</h2>\n");
    let streams = &ctx.summary.streams;
    if streams.is_empty() {
        out.push_str("<p class=\"empty\">The recording holds no stream.</p>\n");
        return;
    }
    out.push_str("<table id=\"streams\">\n<tr><th class=\"l\">topic</th><th>samples in file</th><th>sequence gaps</th><th>replayed or reordered</th><th>publisher instances</th><th>recorder: received</th><th>recorder: gaps</th><th>recorder: dropped</th></tr>\n");
    for s in streams {
        let cell = |v: u64| {
            if v > 0 {
                format!("<td class=\"bad\">{v}</td>")
            } else {
                format!("<td>{v}</td>")
            }
        };
        let _ = writeln!(
            out,
            "<tr class=\"stream\"><td class=\"l\">{}</td><td>{}</td>{}{}<td>{}</td><td>{}</td>{}{}</tr>",
            escape(&s.topic),
            s.in_file,
            cell(s.seq_gaps),
            cell(s.out_of_order),
            s.instances,
            opt(s.recorder_received, |v| v.to_string()),
            s.recorder_gaps
                .map_or_else(|| "<td>–</td>".to_string(), cell),
            s.recorder_dropped
                .map_or_else(|| "<td>–</td>".to_string(), cell),
        );
    }
    out.push_str("</table>\n<p class=\"caption\">Sequence gaps: samples missing between two consecutive samples of one publisher instance, by their header sequence numbers (samples lost by the recorder or never published); each publisher instance is judged on its own, so a restart is not a gap. More than one instance on a topic with one publisher means it restarted (the events topic has one publisher per server). The recorder's columns are its own counts on receipt.</p>\n");
}

fn event_table(out: &mut String, ctx: &Ctx<'_>) {
    if ctx.data.events.is_empty() {
        return;
    }
    out.push_str("<h2>Events</h2>\n<table id=\"events\">\n<tr><th>time</th><th class=\"l\">kind</th><th class=\"l\">what</th></tr>\n");
    for e in &ctx.data.events {
        let _ = writeln!(
            out,
            "<tr><td>{}</td><td class=\"l\">{}</td><td class=\"l\">{}</td></tr>",
            opt(e.t_ns, |t| format!("{:.3} s", ctx.clock.s(t))),
            escape(&e.kind),
            escape(&e.text)
        );
    }
    out.push_str("</table>\n");
}
