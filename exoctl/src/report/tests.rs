//! Tests of the session report on sessions synthesized here: what the page shows must be what
//! the samples say.

use ipc_types::{
    AmpOutputs, ClockTick, Command, ControlMode, Estimate, FaultCode, GroundTruth, Header,
    RawSensors, SafetyState, SafetyStatus, input_bits, truth_bits,
};

use super::summary::{quantile, summarize, tally};
use super::svg::{Bands, LinePlot, Series, Stroke, downsample_min_max, escape, y_axis_range};
use super::{JointLabel, ReportMeta, SessionData, StreamCount, Timed, render_html};

const PERIOD_NS: u64 = 1_000_000;
/// Cycle time of the first cycle (real-time runs stamp CLOCK_MONOTONIC: far from zero).
const T0_NS: u64 = 5_000_000_000;
const JOINTS: usize = 4;
/// Cycle at which the relay closes, the fault latches, and the estimate gap starts.
const ENABLE_CYCLE: u64 = 500;
const FAULT_CYCLE: u64 = 2000;
const GAP_CYCLE: u64 = 1500;
const GAP_LEN: u64 = 3;
/// Cycle with a one-sample current spike on joint 2.
const SPIKE_CYCLE: u64 = 1234;
const SPIKE_A: f64 = 7.5;
const FAULT_VALUE: f64 = 3.25;

/// Position of joint `j` at time `s` (rad): a slow swing, different per joint.
fn q(j: usize, s: f64) -> f64 {
    let amp = 0.2 + 0.15 * j as f64;
    0.1 * j as f64 + amp * (2.0 * std::f64::consts::PI * 0.5 * s).sin()
}

fn qd(j: usize, s: f64) -> f64 {
    let amp = 0.2 + 0.15 * j as f64;
    amp * std::f64::consts::PI * (2.0 * std::f64::consts::PI * 0.5 * s).cos()
}

/// Time of cycle `n` since the first, s.
fn secs(n: u64) -> f64 {
    n as f64 * PERIOD_NS as f64 * 1e-9
}

fn header(seq: u64, t_ns: u64) -> Header {
    Header {
        seq,
        source_seq: seq,
        t_ns,
        instance: 7,
        woke_ns: 0,
        sent_ns: 0,
    }
}

fn timed<T>(t_ns: u64, offset_us: u64, sample: T) -> Timed<T> {
    Timed {
        log_time_ns: t_ns + offset_us * 1000,
        publish_time_ns: t_ns,
        sample,
    }
}

/// A lockstep-free simulated session of `cycles` cycles: enable at ENABLE_CYCLE, an overspeed
/// fault on joint 2 at FAULT_CYCLE, three estimates missing from GAP_CYCLE on, a one-sample
/// current spike. Raw samples reach the recorder 50 µs after the cycle instant, amplifier
/// outputs 350 µs after.
fn session(cycles: u64) -> SessionData {
    let mut d = SessionData::default();
    for n in 0..cycles {
        let t = T0_NS + n * PERIOD_NS;
        let s = secs(n);
        let mut raw = RawSensors {
            header: header(n, t),
            n_joints: JOINTS as u32,
            ..RawSensors::zeroed()
        };
        let mut est = Estimate {
            header: header(n, t),
            n_joints: JOINTS as u32,
            referenced: u32::from(n >= 10),
            ..Estimate::zeroed()
        };
        let mut cmd = Command {
            header: header(n, t),
            n_joints: JOINTS as u32,
            mode: ControlMode::Trajectory.as_u32(),
            ..Command::zeroed()
        };
        let enabled = (ENABLE_CYCLE..FAULT_CYCLE).contains(&n);
        let mut amp = AmpOutputs {
            header: header(n, t),
            n_joints: JOINTS as u32,
            enable: if enabled { 0xf } else { 0 },
            ..AmpOutputs::zeroed()
        };
        for j in 0..JOINTS {
            // Before referencing the estimate is garbage that must not count.
            est.q[j] = if n >= 10 { q(j, s) } else { 100.0 };
            est.qd[j] = if n >= 10 { qd(j, s) } else { 100.0 };
            cmd.q_ref[j] = q(j, s) + 0.01;
            cmd.current_a[j] = 0.5 * (j as f64 + 1.0) * (s * 3.0).sin();
            amp.current_a[j] = if enabled { cmd.current_a[j] } else { 0.0 };
            raw.current_measured_a[j] = amp.current_a[j] * 0.98;
        }
        if n == SPIKE_CYCLE {
            raw.current_measured_a[2] = SPIKE_A;
        }
        let state = if n < 100 {
            SafetyState::Off
        } else if n < ENABLE_CYCLE {
            SafetyState::Ready
        } else if n < FAULT_CYCLE {
            SafetyState::Enabled
        } else {
            SafetyState::Fault
        };
        let mut status = SafetyStatus {
            header: header(n, t),
            state: state.as_u32(),
            relay_closed: u32::from(enabled),
            inputs: if enabled { input_bits::DEADMAN_HELD } else { 0 },
            ..SafetyStatus::zeroed()
        };
        if n >= FAULT_CYCLE {
            status.fault = FaultCode::Overspeed.as_u32();
            status.fault_joint = 1;
            status.fault_value = FAULT_VALUE;
            status.fault_t_ns = T0_NS + FAULT_CYCLE * PERIOD_NS;
        }
        d.raw.push(timed(t, 50, raw));
        if !(GAP_CYCLE..GAP_CYCLE + GAP_LEN).contains(&n) {
            d.estimate.push(timed(t, 150, est));
        }
        d.command.push(timed(t, 250, cmd));
        d.amp.push(timed(t, 350, amp));
        d.status.push(timed(t, 400, status));
        d.clock.push(timed(
            t,
            10,
            ClockTick {
                header: header(n, t),
                period_ns: PERIOD_NS,
            },
        ));
        d.truth.push(timed(
            t,
            20,
            GroundTruth {
                header: header(n, t),
                n_joints: JOINTS as u32,
                flags: if enabled { truth_bits::POWERED } else { 0 },
                ..GroundTruth::zeroed()
            },
        ));
    }
    d.recorder_counts.push(StreamCount {
        topic: "/exo/estimate".into(),
        received: cycles.saturating_sub(GAP_LEN),
        gaps: GAP_LEN,
        dropped: 0,
    });
    d
}

fn meta() -> ReportMeta {
    ReportMeta {
        title: "test-session.mcap".into(),
        joints: [
            "arm_elevation",
            "plane_of_elevation",
            "internal_rotation",
            "elbow",
        ]
        .iter()
        .map(|n| JointLabel {
            name: (*n).into(),
            prismatic: false,
        })
        .collect(),
        info: vec![("robot".into(), "ARMin III <test>".into())],
    }
}

fn count(haystack: &str, needle: &str) -> usize {
    haystack.matches(needle).count()
}

/// The lowest and highest value of joint `j` over the referenced cycles of `session(cycles)`.
fn expected_range(j: usize, cycles: u64, f: fn(usize, f64) -> f64) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for n in 10..cycles {
        if (GAP_CYCLE..GAP_CYCLE + GAP_LEN).contains(&n) {
            continue;
        }
        let v = f(j, secs(n));
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo, hi)
}

#[test]
fn page_is_one_document_with_a_plot_per_joint_and_closed_svgs() {
    let page = render_html(&session(3000), &meta());
    assert_eq!(count(&page, "<html"), 1);
    assert_eq!(count(&page, "</html>"), 1);
    assert!(page.starts_with("<!DOCTYPE html>"));
    let opened = count(&page, "<svg");
    assert_eq!(opened, count(&page, "</svg>"), "every <svg> is closed");
    // Angles and currents per joint, the state timeline and two latency histograms.
    assert_eq!(opened, 2 * JOINTS + 3);
    for j in 0..JOINTS {
        assert!(
            page.contains(&format!("<svg id=\"angle-{j}\"")),
            "angle plot {j}"
        );
        assert!(
            page.contains(&format!("<svg id=\"current-{j}\"")),
            "current plot {j}"
        );
    }
    assert!(page.contains("<svg id=\"state\""));
    assert!(page.contains("<svg id=\"latency\""));
    // Axes say their units; joint names come from the metadata, escaped.
    assert!(page.contains("time (s)"));
    assert!(page.contains("angle (°)"));
    assert!(page.contains("current (A)"));
    assert!(page.contains("joint 4 (elbow)"));
    assert!(page.contains("ARMin III &lt;test&gt;"));
    // Nothing from the network: no script, no external reference.
    assert!(!page.contains("<script"));
    assert!(!page.contains("http://") || count(&page, "http://") == opened);
    assert!(!page.contains("https://"));
}

#[test]
fn the_fault_is_listed_with_time_code_joint_value_and_description() {
    let data = session(3000);
    let page = render_html(&data, &meta());
    let summary = summarize(&data);
    assert_eq!(
        summary.faults.len(),
        1,
        "one latch, however many statuses repeat it"
    );
    let f = summary.faults[0];
    assert_eq!(f.code, FaultCode::Overspeed.as_u32());
    assert_eq!(f.t_ns, T0_NS + FAULT_CYCLE * PERIOD_NS);
    let row_start = page.find("<tr class=\"fault\">").expect("a fault row");
    let row = &page[row_start..row_start + page[row_start..].find("</tr>").expect("row end")];
    assert!(row.contains("2.000 s"), "{row}");
    assert!(row.contains("overspeed (15)"), "{row}");
    assert!(row.contains("joint 2 (plane_of_elevation)"), "{row}");
    assert!(row.contains("3.2500"), "{row}");
    assert!(
        row.contains(&escape(FaultCode::Overspeed.description())),
        "{row}"
    );
    // Marked in the plots too.
    assert!(page.contains(">F1</text>"));
}

#[test]
fn summary_numbers_are_what_the_samples_say() {
    let cycles = 3000;
    let data = session(cycles);
    let summary = summarize(&data);
    assert_eq!(summary.n_joints, JOINTS);
    assert_eq!(summary.cycles, cycles as usize);
    assert_eq!(summary.period_ns, Some(PERIOD_NS));
    assert_eq!(
        summary.span_ns,
        Some((T0_NS, T0_NS + (cycles - 1) * PERIOD_NS))
    );
    assert!((summary.relay_closed_s() - (FAULT_CYCLE - ENABLE_CYCLE) as f64 * 1e-3).abs() < 1e-9);
    assert_eq!(summary.lockstep, Some(false));
    let page = render_html(&data, &meta());
    for j in 0..JOINTS {
        let (lo, hi) = expected_range(j, cycles, q);
        let js = summary.joints[j];
        assert_eq!(js.position_range, Some((lo, hi)), "joint {j}");
        let (slo, shi) = expected_range(j, cycles, qd);
        let peak = slo.abs().max(shi.abs());
        assert_eq!(js.peak_speed.map(|p| p.0), Some(peak), "joint {j}");
        // The page shows them in degrees.
        let row_start = page
            .find(&format!("<tr id=\"joint-{j}\">"))
            .expect("joint row");
        let row = &page[row_start..row_start + page[row_start..].find("</tr>").expect("end")];
        let rom = format!("{:.1} °", (hi - lo).to_degrees());
        let speed = format!("{:.1} °/s", peak.to_degrees());
        assert!(
            row.contains(&format!("<td class=\"rom\">{rom}</td>")),
            "{row}"
        );
        assert!(
            row.contains(&format!("<td class=\"speed\">{speed}</td>")),
            "{row}"
        );
    }
    assert_eq!(summary.joints[2].peak_current_a, Some(SPIKE_A));
    // The estimate stream lost three samples; nothing else lost any.
    let est = summary
        .streams
        .iter()
        .find(|s| s.topic == "/exo/estimate")
        .expect("estimate stream");
    assert_eq!(est.seq_gaps, GAP_LEN);
    assert_eq!(est.in_file, cycles - GAP_LEN);
    assert_eq!(est.recorder_gaps, Some(GAP_LEN));
    assert_eq!(summary.total_seq_gaps(), GAP_LEN);
    assert!(page.contains("<tr class=\"stream\"><td class=\"l\">/exo/estimate</td><td>2997</td><td class=\"bad\">3</td>"));
    assert!(page.contains("<th class=\"l\">faults latched</th><td class=\"l bad\">1</td>"));
    // Latency: amplifier output received 300 µs after the raw sample in every cycle.
    assert_eq!(summary.latency.raw_to_output_us.len(), cycles as usize);
    assert_eq!(
        quantile(&summary.latency.raw_to_output_us, 0.5),
        Some(300.0)
    );
    assert!(page.contains("300 / 300 / 300 µs"));
    // Real time: cycle times and log times share a clock, so the time from the cycle instant
    // (350 µs after it) is shown as well, against io's deadline.
    assert_eq!(
        quantile(&summary.latency.cycle_to_output_us, 1.0),
        Some(350.0)
    );
    assert!(page.contains("<svg id=\"latency-cycle\""));
    assert!(page.contains("io deadline 900 µs"));
}

#[test]
fn downsampling_keeps_a_one_sample_spike() {
    let mut points: Vec<(f64, f64)> = (0..100_000)
        .map(|i| (i as f64, (i as f64 * 1e-3).sin()))
        .collect();
    points[54_321].1 = 50.0;
    points[77_777].1 = -40.0;
    let reduced = downsample_min_max(&points, (0.0, 100_000.0), 500);
    assert!(reduced.len() <= 4 * 500);
    assert!(reduced.contains(&(54_321.0, 50.0)));
    assert!(reduced.contains(&(77_777.0, -40.0)));
    // Order is kept, so the line is drawn left to right.
    assert!(reduced.windows(2).all(|w| w[0].0 < w[1].0));
    // Short series are left alone.
    assert_eq!(
        downsample_min_max(&points[..100], (0.0, 100.0), 500),
        points[..100].to_vec()
    );
}

#[test]
fn the_current_plot_reaches_the_spike() {
    let page = render_html(&session(3000), &meta());
    let start = page.find("<svg id=\"current-2\"").expect("plot");
    let plot = &page[start..start + page[start..].find("</svg>").expect("end")];
    // The y axis is scaled to the spike: a tick label at or above it exists.
    let ticks: Vec<f64> = plot
        .split("<text class=\"tick\"")
        .skip(1)
        .filter(|t| t.contains("text-anchor=\"end\""))
        .filter_map(|t| t.split('>').nth(1)?.split('<').next()?.parse().ok())
        .collect();
    let top = ticks.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!((SPIKE_A - 1.0..=SPIKE_A * 1.2).contains(&top), "{ticks:?}");
}

#[test]
fn an_empty_recording_gives_a_page_that_says_so() {
    let page = render_html(&SessionData::default(), &ReportMeta::default());
    assert_eq!(count(&page, "<html"), 1);
    assert!(page.contains("id=\"no-samples\""));
    assert!(page.contains("holds no samples"));
    assert_eq!(count(&page, "<svg"), 0);
    assert!(page.ends_with("</html>\n"));
}

#[test]
fn a_single_cycle_gives_a_page_that_says_it_is_short() {
    let page = render_html(&session(1), &meta());
    assert_eq!(count(&page, "<html"), 1);
    assert!(page.contains("id=\"short\""));
    assert_eq!(count(&page, "<svg"), count(&page, "</svg>"));
    assert!(!page.contains("NaN"), "no NaN coordinates");
    assert!(
        !page.contains("=\"inf") && !page.contains("=\"-inf"),
        "no infinite coordinates"
    );
}

#[test]
fn a_page_without_estimates_or_status_says_what_is_missing() {
    let mut data = session(200);
    data.estimate.clear();
    data.command.clear();
    data.status.clear();
    let page = render_html(&data, &meta());
    assert!(page.contains("No estimate or command samples"));
    assert!(page.contains("No safety status or command samples"));
    assert_eq!(count(&page, "<svg"), count(&page, "</svg>"));
}

#[test]
fn twenty_seconds_at_one_kilohertz_make_a_small_page() {
    let page = render_html(&session(20_000), &meta());
    assert!(page.len() < 1_500_000, "{} bytes", page.len());
}

#[test]
fn an_unknown_fault_code_is_shown_as_such() {
    let mut data = session(100);
    for s in &mut data.status {
        s.sample.fault = 999;
        s.sample.fault_t_ns = T0_NS + 50 * PERIOD_NS;
    }
    let page = render_html(&data, &meta());
    assert!(page.contains("unknown code 999"));
}

#[test]
fn stream_tally_counts_gaps_replays_and_restarts() {
    let h = |seq, instance| Header {
        seq,
        instance,
        ..Header::default()
    };
    // Instance 1: a gap of two, a replay, a reordered one; then it restarts as instance 2,
    // which interleaves with instance 3 (two publishers on one topic) and skips one.
    let headers = [
        h(0, 1),
        h(1, 1),
        h(4, 1),
        h(4, 1),
        h(3, 1),
        h(5, 1),
        h(0, 2),
        h(0, 3),
        h(1, 2),
        h(1, 3),
        h(3, 2),
    ];
    let s = tally("/x", &headers);
    assert_eq!(s.in_file, 11);
    assert_eq!(s.seq_gaps, 2 + 1);
    assert_eq!(s.out_of_order, 2);
    assert_eq!(s.instances, 3);
}

/// A scratch folder for one test, removed when dropped.
struct Scratch(std::path::PathBuf);

impl Scratch {
    fn new(test: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("exoctl-report-{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const ROBOT_TEXT: &str = "name = \"Test arm\"\n[[joints]]\nname = \"shoulder\"\nkind = \"revolute\"\n[[joints]]\nname = \"slide\"\nkind = \"prismatic\"\n";

/// Writes `data` (and one transition event) as a real recording at `path`, in log-time order.
fn write_recording(path: &std::path::Path, data: &SessionData) {
    use ipc_types::events::OperatorEvent;
    use recording::write::RecordingWriter;
    use recording::{Sample, SessionMetadata, StreamCounts};
    let session = SessionMetadata {
        robot_name: "Test arm".into(),
        robot_file: "/robots/test.toml".into(),
        rate_hz: 1000,
        sim_mode: "realtime".into(),
        software_version: "0.1.0".into(),
        commit: "abc123".into(),
        file_index: 1,
        robot_text: ROBOT_TEXT.into(),
        ..SessionMetadata::default()
    };
    let mut all: Vec<(u64, Sample)> = Vec::new();
    all.extend(
        data.raw
            .iter()
            .map(|t| (t.log_time_ns, Sample::Raw(t.sample))),
    );
    all.extend(
        data.estimate
            .iter()
            .map(|t| (t.log_time_ns, Sample::Estimate(t.sample))),
    );
    all.extend(
        data.command
            .iter()
            .map(|t| (t.log_time_ns, Sample::Command(t.sample))),
    );
    all.extend(
        data.amp
            .iter()
            .map(|t| (t.log_time_ns, Sample::AmpOutputs(t.sample))),
    );
    all.extend(
        data.status
            .iter()
            .map(|t| (t.log_time_ns, Sample::Safety(t.sample))),
    );
    all.extend(
        data.truth
            .iter()
            .map(|t| (t.log_time_ns, Sample::Truth(t.sample))),
    );
    let fault_t = T0_NS + FAULT_CYCLE * PERIOD_NS;
    let event = OperatorEvent::transition(
        SafetyState::Enabled,
        SafetyState::Fault,
        FaultCode::Overspeed,
        1,
        FAULT_VALUE,
        "joint 2 at 3.25 rad/s",
        fault_t,
        FAULT_CYCLE,
    );
    all.push((fault_t + 500_000, Sample::Event(event)));
    all.sort_by_key(|(t, _)| *t);
    let mut writer = RecordingWriter::create(path, &session, None).expect("create");
    for (t, sample) in &all {
        writer.write(sample, *t).expect("write");
    }
    let counts = [StreamCounts {
        topic: "/exo/estimate".into(),
        received: data.estimate.len() as u64,
        gaps: GAP_LEN,
        dropped: 0,
    }];
    writer
        .finish(recording::read::counts_to_fields(&counts))
        .expect("finish");
}

#[test]
fn a_recording_file_becomes_a_page_beside_it_or_in_the_out_folder() {
    use super::convert::{report_path, write_report};
    let scratch = Scratch::new("file");
    let file = scratch.0.join("session-1.mcap");
    write_recording(&file, &session(3000));

    let page_path = write_report(&file, None).expect("report");
    assert_eq!(page_path, scratch.0.join("session-1.html"));
    let page = std::fs::read_to_string(&page_path).expect("page");
    // The same content as from the samples directly: the conversion loses nothing we show.
    assert!(page.contains("<h1>exo session report: session-1.mcap</h1>"));
    assert!(page.contains("Test arm (/robots/test.toml)"));
    assert!(page.contains("finished cleanly"));
    assert!(page.contains("joint 1 (shoulder)"));
    // The robot file says joint 2 is prismatic: millimetres.
    assert!(page.contains("position (mm)"));
    assert!(page.contains("overspeed (15)"));
    assert!(page.contains(&escape(FaultCode::Overspeed.description())));
    assert!(page.contains("<tr class=\"stream\"><td class=\"l\">/exo/estimate</td><td>2997</td><td class=\"bad\">3</td>"));
    // The transition event is listed with its cycle time.
    assert!(page.contains("<td>2.000 s</td><td class=\"l\">transition</td><td class=\"l\">enabled → fault (overspeed): joint 2 at 3.25 rad/s</td>"));
    assert!(page.contains("300 / 300 / 300 µs"));

    let out = scratch.0.join("pages");
    let in_out = write_report(&file, Some(&out)).expect("report into --out");
    assert_eq!(in_out, out.join("session-1.html"));
    assert_eq!(report_path(&file, Some(&out)), in_out);
    assert_eq!(std::fs::read_to_string(in_out).expect("page"), page);
}

#[test]
fn a_file_that_is_not_a_recording_is_refused_with_its_name() {
    use super::convert::write_report;
    let scratch = Scratch::new("bad");
    let file = scratch.0.join("notes.mcap");
    std::fs::write(&file, b"not an mcap file").expect("write");
    let err = write_report(&file, None).expect_err("refused");
    assert!(err.to_string().contains("notes.mcap"), "{err}");
    assert!(!scratch.0.join("notes.html").exists());
}

/// A plot of one series with the given points, the least span and the values to include.
fn plot_of(points: Vec<(f64, f64)>, y_min_span: f64, y_include: Vec<f64>) -> LinePlot {
    LinePlot {
        id: "p".into(),
        title: "p".into(),
        x_label: "time (s)".into(),
        y_label: "angle (°)".into(),
        x_range: (0.0, 10.0),
        y_include,
        y_min_span,
        series: vec![Series {
            name: "measured".into(),
            color: "#000",
            stroke: Stroke::Solid,
            points,
        }],
        bands: Bands::default(),
        markers: Vec::new(),
        max_gap: 1.0,
        height: 200.0,
    }
}

#[test]
fn a_joint_that_did_not_move_is_drawn_on_an_axis_of_the_least_span() {
    // Internal rotation at rest: 0.0008 deg of quantisation flicker around 12 deg.
    let flicker: Vec<(f64, f64)> = (0..100)
        .map(|i| (i as f64 * 0.1, 12.0 + if i % 2 == 0 { 0.0 } else { 0.0008 }))
        .collect();
    let (lo, hi) = y_axis_range(&plot_of(flicker.clone(), 5.0, Vec::new()));
    assert!((hi - lo - 5.0).abs() < 1e-9, "{lo}..{hi}");
    assert!(
        (lo + hi) / 2.0 - 12.0004 < 1e-9,
        "centred on the data: {lo}..{hi}"
    );
    // Without a least span the flicker fills the axis (what the report did before).
    let (lo, hi) = y_axis_range(&plot_of(flicker, 0.0, Vec::new()));
    assert!(hi - lo < 0.001, "{lo}..{hi}");
    // A real movement keeps its own range.
    let reach = vec![(0.0, 10.0), (5.0, 90.0)];
    assert_eq!(y_axis_range(&plot_of(reach, 5.0, Vec::new())), (10.0, 90.0));
    // A small current keeps zero on the axis.
    let current = vec![(0.0, 0.05), (1.0, 0.06)];
    let (lo, hi) = y_axis_range(&plot_of(current, 0.2, vec![0.0]));
    assert!(lo <= 0.0 && hi >= 0.06, "{lo}..{hi}");
    assert!((hi - lo - 0.2).abs() < 1e-9, "{lo}..{hi}");
}
