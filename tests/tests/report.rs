//! `exoctl report` on a real recording file of a real closed loop: the pure cores of the stack
//! wired in one process (as in closed_loop.rs) run a reach with the simulated ARMin III until
//! the e-stop is pressed; every sample is written with the recording crate's writer, as the
//! recorder writes it; then the page is made, by the library and by the `exoctl` binary, and
//! its numbers are checked against the samples.

use std::path::{Path, PathBuf};
use std::time::Instant;

use exo_config::StackConfig;
use inproc::Cores;
use ipc_types::events::OperatorEvent;
use ipc_types::requests::{
    ControllerRequest, OperatorRequest, SimRequest, controller_kind, operator_kind, sim_kind,
};
use ipc_types::{ControlMode, Estimate, FaultCode, SafetyState};
use recording::write::RecordingWriter;
use recording::{Sample, SessionMetadata};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// The stack's cores in one process, writing every sample to a recording.
struct RecordedLoop {
    cores: Cores,
    writer: RecordingWriter,
    /// Log times are this process's monotonic time, as the recorder stamps its own.
    started: Instant,
    estimates: Vec<Estimate>,
    /// Next event sequence number per publishing service.
    event_seq: [u64; 8],
}

impl RecordedLoop {
    fn new(file: &Path) -> RecordedLoop {
        let root = integration_tests::repo_root();
        let config_path = root.join("deploy/exo.toml");
        let robot_path = root.join("robots/armin3.toml");
        let text = std::fs::read_to_string(&config_path).expect("deploy/exo.toml");
        let text = text.replace(
            "file = \"../robots/armin3.toml\"",
            &format!("file = {robot_path:?}"),
        );
        let loaded = StackConfig::load_from_str(&text, &config_path).expect("valid configuration");
        let robot_text = std::fs::read_to_string(&robot_path).expect("robot file");
        let mut session = SessionMetadata::new(&loaded, &robot_text, "test", "none", 9);
        session.sim_mode = "lockstep".into();
        RecordedLoop {
            cores: Cores::new(&loaded, 1),
            writer: RecordingWriter::create(file, &session, None).expect("creating the recording"),
            started: Instant::now(),
            estimates: Vec::new(),
            event_seq: [0; 8],
        }
    }

    /// Writes an event as its server would publish it: with the server's instance and its own
    /// sequence number.
    fn event(&mut self, mut event: OperatorEvent) {
        event.header.instance = u64::from(event.source) + 100;
        event.header.seq = self.event_seq[event.source as usize % 8];
        self.event_seq[event.source as usize % 8] += 1;
        self.write(Sample::Event(event));
    }

    fn write(&mut self, sample: Sample) {
        let log_time = self.started.elapsed().as_nanos() as u64;
        self.writer.write(&sample, log_time).expect("writing");
    }

    fn cycle(&mut self) {
        let tick = self.cores.plant.tick();
        let truth = self.cores.plant.truth();
        let c = self.cores.cycle().expect("the plant's samples are valid");
        self.write(Sample::HwSensors(c.hw));
        self.write(Sample::Clock(tick));
        self.write(Sample::Truth(truth));
        self.write(Sample::Raw(c.raw));
        self.write(Sample::Estimate(c.estimate));
        self.write(Sample::Command(c.command));
        self.write(Sample::AmpOutputs(c.amp));
        self.write(Sample::Safety(c.supervisor.status));
        self.write(Sample::SafetyOutputs(c.supervisor.outputs));
        if let Some(t) = c.supervisor.transition {
            self.event(t.event(c.raw.header.t_ns, c.supervisor.status.header.seq));
        }
        self.estimates.push(c.estimate);
    }

    fn run(&mut self, seconds: f64) {
        for _ in 0..(seconds * 1000.0) as usize {
            self.cycle();
        }
    }

    fn state(&self) -> Option<SafetyState> {
        self.cores.state()
    }

    fn sim(&mut self, kind: u32, magnitude: f64) {
        let req = SimRequest {
            kind,
            magnitude,
            ..Default::default()
        };
        let resp = self.cores.sim(&req);
        assert_eq!(resp.accepted, 1);
        self.event(OperatorEvent::sim_request(&req, &resp));
    }

    fn enable(&mut self) {
        self.sim(sim_kind::DEADMAN, 1.0);
        for _ in 0..2000 {
            self.cycle();
            if self.state() == Some(SafetyState::Ready) {
                break;
            }
        }
        assert_eq!(
            self.state(),
            Some(SafetyState::Ready),
            "{:?}",
            self.cores.status()
        );
        let t = self.cores.t_ns();
        let req = OperatorRequest {
            kind: operator_kind::ENABLE,
            _reserved: 0,
        };
        let resp = self.cores.operator(&req);
        assert_eq!(resp.accepted, 1, "enable refused: {}", resp.reason);
        let seq = self.cores.status().map_or(0, |s| s.header.seq + 1);
        self.event(OperatorEvent::operator_request(&req, &resp, t, seq));
        self.run(0.05);
        assert_eq!(self.state(), Some(SafetyState::Enabled));
    }

    /// A minimum-jerk move of the four joints; returns its duration, s.
    fn move_to(&mut self, target_deg: [f64; 4]) -> f64 {
        let mut req = ControllerRequest {
            kind: controller_kind::MOVE_TO,
            mode: ControlMode::Trajectory.as_u32(),
            n_joints: 4,
            ..Default::default()
        };
        for (j, d) in target_deg.iter().enumerate() {
            req.target[j] = d * DEG;
        }
        let resp = self.cores.controller_request(&req);
        assert_eq!(resp.accepted, 1, "move refused: {}", resp.reason);
        let estimate = self.cores.last_estimate().map(|e| e.header);
        self.event(OperatorEvent::controller_request(
            &req,
            &resp,
            estimate.as_ref(),
        ));
        resp.duration_s
    }

    fn finish(self) -> (PathBuf, Vec<Estimate>) {
        let (path, _) = self
            .writer
            .finish(Default::default())
            .expect("finishing the recording");
        (path, self.estimates)
    }
}

struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The text of the table row that starts with `start` (up to its `</tr>`).
fn row<'a>(page: &'a str, start: &str) -> &'a str {
    let i = page.find(start).unwrap_or_else(|| panic!("no row {start}"));
    let end = page[i..].find("</tr>").expect("row end");
    &page[i..i + end]
}

#[test]
fn a_recorded_reach_stopped_by_the_estop_makes_a_page_that_shows_it() {
    let dir = std::env::temp_dir().join(format!("exo-report-it-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    let scratch = Scratch(dir);
    let file = scratch.0.join("reach.mcap");

    let mut l = RecordedLoop::new(&file);
    l.run(0.3);
    l.enable();
    let d = l.move_to([60.0, 0.0, 0.0, 20.0]);
    l.run(d + 0.3);
    let d = l.move_to([90.0, 40.0, 0.0, 70.0]);
    // The e-stop in the middle of the second move.
    l.run(d / 2.0);
    l.sim(sim_kind::ESTOP, 1.0);
    l.run(0.5);
    assert_eq!(l.state(), Some(SafetyState::Fault));
    let (file, estimates) = l.finish();

    let page_path = exoctl::report::convert::write_report(&file, None).expect("report");
    assert_eq!(page_path, scratch.0.join("reach.html"));
    let page = std::fs::read_to_string(&page_path).expect("page");

    assert_eq!(page.matches("<html").count(), 1);
    assert_eq!(page.matches("<svg").count(), page.matches("</svg>").count());
    for j in 0..4 {
        assert!(page.contains(&format!("<svg id=\"angle-{j}\"")));
        assert!(page.contains(&format!("<svg id=\"current-{j}\"")));
    }
    assert!(page.contains("<svg id=\"state\""));
    assert!(page.contains("joint 1 (arm_elevation)"));

    // The e-stop is the fault, listed once, with its description.
    let fault = row(&page, "<tr class=\"fault\">");
    assert!(fault.contains("estop_pressed"), "{fault}");
    assert!(
        fault.contains(FaultCode::EstopPressed.description()),
        "{fault}"
    );
    assert_eq!(page.matches("<tr class=\"fault\">").count(), 1);
    assert!(page.contains("<th class=\"l\">faults latched</th><td class=\"l bad\">1</td>"));
    // Operator actions and transitions are in the event table.
    assert!(page.contains("enable: accepted"));
    assert!(page.contains("e-stop press: accepted"));
    assert!(page.contains("→ fault (estop_pressed)"));

    // The range of motion the page shows is the one the estimates say.
    for j in 0..4 {
        let referenced = estimates.iter().filter(|e| e.referenced == 1);
        let (lo, hi) = referenced.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), e| {
            (lo.min(e.q[j]), hi.max(e.q[j]))
        });
        let rom = format!("<td class=\"rom\">{:.1} °</td>", (hi - lo).to_degrees());
        let r = row(&page, &format!("<tr id=\"joint-{j}\">"));
        assert!(r.contains(&rom), "joint {j}: {r} lacks {rom}");
    }
    // The elbow moved from 20° towards 70°: its range is tens of degrees, not noise.
    let elbow = estimates
        .iter()
        .filter(|e| e.referenced == 1)
        .map(|e| e.q[3]);
    let (lo, hi) = elbow.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
        (lo.min(q), hi.max(q))
    });
    assert!((hi - lo).to_degrees() > 10.0);
    // Nothing was lost: every sample was written.
    assert!(
        page.contains("samples missing (sequence gaps, all streams)</th><td class=\"l\">0</td>")
    );
    assert!(
        !page.contains("<td class=\"bad\">"),
        "no stream lost or replayed anything"
    );
    assert!(page.len() < 2_000_000, "{} bytes", page.len());
    // Lockstep, as the session says: no latency from the cycle instant (plant time is not the
    // recorder's clock).
    assert!(page.contains("<td class=\"l\">lockstep, simulated plant</td>"));
    assert!(!page.contains("<svg id=\"latency-cycle\""));

    // The command line: --out puts it into a folder and prints the path.
    let out_dir = scratch.0.join("pages");
    let bin = exoctl::stack::default_bin_dir().expect("binary folder");
    let output = std::process::Command::new(bin.join("exoctl"))
        .arg("report")
        .arg(&file)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .expect("running exoctl (build the binaries first: cargo build --release)");
    assert!(output.status.success(), "{output:?}");
    let printed = String::from_utf8_lossy(&output.stdout);
    assert_eq!(
        printed.trim(),
        out_dir.join("reach.html").display().to_string()
    );
    assert_eq!(
        std::fs::read_to_string(out_dir.join("reach.html")).expect("page in --out"),
        page
    );
}
