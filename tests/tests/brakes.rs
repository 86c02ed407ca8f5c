//! What a category 0 stop does to a raised arm, measured side by side on the real binaries in
//! lockstep: ARMin III as its paper describes it (no brake: the arm falls onto the elevation
//! stop) and the braked variant `robots/armin3_brakes.toml` (brakes on elevation and elbow,
//! released by io only while it drives them: the arm stays where it was). The e-stop is pressed
//! with the arm raised to 100 deg elevation and 70 deg elbow; `exoctl model --json` says
//! beforehand what each robot will do, and the measured descent must agree with it per joint
//! (end, largest travel, peak speed, end-stop impact) within [`END_TOL_DEG`] and
//! [`SPEED_TOL`].

use std::time::Duration;

use exoctl::stack::default_bin_dir;
use integration_tests::{TestStack, repo_root, run_bounded};
use ipc_types::{GroundTruth, MAX_JOINTS, SafetyState};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Plant time the arm is watched after the e-stop, s.
const WATCH_S: f64 = 3.0;
/// The most a braked joint may sink, deg.
const MAX_BRAKED_DESCENT_DEG: f64 = 3.0;
/// Prediction and measurement may differ by this in end posture and largest travel, deg. Both
/// are the same plant model with the same configuration and patient; they differ only in the
/// start: the prediction starts exactly at 100/70 deg at rest, the stack's arm where the
/// controller held it when the relay opened (asserted within [`ARRIVAL_TOL_DEG`] and
/// [`HELD_SPEED_DEG_S`]), and the unpowered motion carries that offset to its end (the end
/// stops and friction take out none of it): twice the arrival tolerance, plus the 1 deg a
/// "held" joint may move.
const END_TOL_DEG: f64 = 2.0;
/// Relative difference allowed in peak and impact speeds (plus [`SPEED_TOL_DEG_S`]): a start
/// half a degree off changes the torque that drives the fall by a few percent.
const SPEED_TOL: f64 = 0.1;
const SPEED_TOL_DEG_S: f64 = 5.0;
/// How close the raised arm is to its target when the e-stop is pressed, deg.
const ARRIVAL_TOL_DEG: f64 = 0.5;
/// How fast a joint of the held arm may still move when the e-stop is pressed, deg/s.
const HELD_SPEED_DEG_S: f64 = 1.0;

/// 100 deg elevation, 70 deg elbow (the posture `exoctl model` judges).
fn raised() -> Vec<f64> {
    let mut q = [0.0; MAX_JOINTS];
    q[0] = 100.0 * DEG;
    q[3] = 70.0 * DEG;
    q[..4].to_vec()
}

/// What one robot's arm did after the e-stop.
#[derive(Debug)]
struct Descent {
    /// Per joint: start, end, largest travel (deg), peak speed and the largest speed at which it
    /// reached an end stop (deg/s; None if it did not).
    start_deg: Vec<f64>,
    end_deg: Vec<f64>,
    travel_deg: Vec<f64>,
    peak_deg_s: Vec<f64>,
    impact_deg_s: Vec<Option<f64>>,
    /// Truth samples missed after the relay opened (sequence gaps).
    missed: u64,
}

/// The measured descent agrees with `exoctl model --json`'s prediction, joint by joint.
fn agrees_with_prediction(measured: &Descent, predicted: &serde_json::Value) {
    let joints = predicted["joints"].as_array().expect("joints");
    assert!(
        predicted["at_rest"].as_bool().expect("at_rest"),
        "{predicted}"
    );
    // A missed truth sample may hide the peak: then only "no faster than predicted" is checked.
    let speed_ok = |m: f64, p: f64| {
        let tol = SPEED_TOL * p + SPEED_TOL_DEG_S;
        m <= p + tol && (measured.missed > 0 || m >= p - tol)
    };
    for (j, p) in joints.iter().enumerate().take(measured.end_deg.len()) {
        let f = |key: &str| p[key].as_f64().unwrap_or_else(|| panic!("{key}: {p}"));
        let context = format!("joint {j}: measured {measured:?}, predicted {p}");
        assert!(
            (measured.end_deg[j] - f("end")).abs() <= END_TOL_DEG,
            "end: {context}"
        );
        assert!(
            (measured.travel_deg[j] - f("largest_travel")).abs() <= END_TOL_DEG,
            "largest travel: {context}"
        );
        assert!(
            speed_ok(measured.peak_deg_s[j], f("peak_speed")),
            "peak speed: {context}"
        );
        match (
            measured.impact_deg_s[j],
            p["end_stop_impact_speed"].as_f64(),
        ) {
            (None, None) => {}
            (Some(m), Some(p)) => assert!(speed_ok(m, p), "impact speed: {context}"),
            _ => panic!("end-stop impact: {context}"),
        }
        // The verdict follows from the numbers it was made of; held means held.
        if p["category0"] == "held" {
            assert!(measured.travel_deg[j] <= 1.0 + END_TOL_DEG, "{context}");
        }
    }
}

/// `exoctl model --json` of the stack's configuration.
fn model(s: &TestStack) -> serde_json::Value {
    let mut cmd = std::process::Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.arg("--config")
        .arg(&s.deployment.config_path)
        .args(["model", "--json"]);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(30));
    assert_eq!(code, Some(0), "exoctl model: {stdout}{stderr}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("model JSON: {e}: {stdout}"))
}

/// Raises the arm, presses the e-stop and records the arm for [`WATCH_S`].
fn estop_from_raised(s: &mut TestStack) -> Descent {
    s.wait_state(SafetyState::Ready);
    s.enable();
    let target = raised();
    s.start_move(&target, 3.0, "raising the arm");
    s.wait_plant(3.5);
    let truth = s.latest.truth.expect("truth");
    for (j, t) in target.iter().enumerate() {
        assert!(
            (truth.q[j] - t).abs() < ARRIVAL_TOL_DEG * DEG,
            "joint {j} did not arrive: {:.2} deg",
            truth.q[j] / DEG
        );
        assert!(
            truth.qd[j].abs() < HELD_SPEED_DEG_S * DEG,
            "joint {j} still moves: {:.2} deg/s",
            truth.qd[j] / DEG
        );
    }
    s.start_recording();
    let pressed = s.link.estop(true).expect("e-stop answered");
    assert_eq!(pressed.accepted, 1);
    s.wait_plant(WATCH_S);
    assert_eq!(s.state(), Some(SafetyState::Fault));
    let recorded: &[GroundTruth] = &s.recorded.truth;
    let off = recorded
        .iter()
        .position(|t| !t.powered())
        .expect("the relay opened");
    assert!(recorded[off..].iter().all(|t| !t.powered()));
    let after = &recorded[off..];
    let from = recorded[off].q;
    let dof = 4;
    let robot = &s.deployment.loaded.robot;
    let in_stops = |j: usize, x: f64| {
        let l = &robot.joints[j].limits;
        x >= l.stop_min && x <= l.stop_max
    };
    let impact_deg_s = (0..dof)
        .map(|j| {
            after
                .windows(2)
                .filter(|w| in_stops(j, w[0].q[j]) && !in_stops(j, w[1].q[j]))
                .map(|w| w[0].qd[j].abs().max(w[1].qd[j].abs()) / DEG)
                .reduce(f64::max)
        })
        .collect();
    Descent {
        start_deg: (0..dof).map(|j| from[j] / DEG).collect(),
        end_deg: (0..dof)
            .map(|j| recorded.last().expect("samples").q[j] / DEG)
            .collect(),
        travel_deg: (0..dof)
            .map(|j| {
                after
                    .iter()
                    .map(|t| (t.q[j] - from[j]).abs())
                    .fold(0.0, f64::max)
                    / DEG
            })
            .collect(),
        peak_deg_s: (0..dof)
            .map(|j| after.iter().map(|t| t.qd[j].abs()).fold(0.0, f64::max) / DEG)
            .collect(),
        impact_deg_s,
        missed: after
            .windows(2)
            .map(|w| w[1].header.seq.saturating_sub(w[0].header.seq + 1))
            .sum(),
    }
}

#[test]
fn an_estop_drops_armin3s_raised_arm_onto_its_stop_and_the_braked_variant_holds_it() {
    // ARMin III as the paper describes it.
    let mut s = TestStack::start("brakes_none", true, &[]);
    let stop_deg = s.deployment.loaded.robot.joints[0].limits.stop_min / DEG;
    let predicted = model(&s);
    assert_eq!(predicted["joints"][0]["category0"], "falls", "{predicted}");
    assert_eq!(predicted["joints"][0]["onto_end_stop"], true, "{predicted}");
    // The elbow falls with the elevation, far below where a quasi-static judgement put it.
    assert_eq!(predicted["joints"][3]["category0"], "falls", "{predicted}");
    assert!(
        predicted["joints"][3]["end"].as_f64().expect("end") < 20.0,
        "{predicted}"
    );
    let none = estop_from_raised(&mut s);
    drop(s);
    eprintln!("ARMin III after the e-stop: {none:?}");
    agrees_with_prediction(&none, &predicted);
    assert!(
        (none.end_deg[0] - stop_deg).abs() < 1.0,
        "the unbraked elevation falls onto its stop at {stop_deg} deg: {none:?}"
    );
    assert!(none.peak_deg_s[0] > 60.0, "a fall, not a sinking: {none:?}");

    // The braked variant, everything else identical.
    let variant = repo_root().join("robots/armin3_brakes.toml");
    let mut s = TestStack::start(
        "brakes_variant",
        true,
        &[(
            "robot.file",
            toml::Value::String(variant.to_string_lossy().into_owned()),
        )],
    );
    assert!(
        s.deployment
            .loaded
            .robot
            .name
            .contains("not the paper's robot"),
        "{}",
        s.deployment.loaded.robot.name
    );
    let predicted = model(&s);
    for j in [0, 3] {
        assert_eq!(predicted["joints"][j]["category0"], "held", "{predicted}");
    }
    let braked = estop_from_raised(&mut s);
    eprintln!("ARMin III with brakes after the e-stop: {braked:?}");
    agrees_with_prediction(&braked, &predicted);
    for j in [0, 3] {
        let descent = braked.start_deg[j] - braked.end_deg[j];
        assert!(
            descent.abs() <= MAX_BRAKED_DESCENT_DEG,
            "joint {j} sank {descent:.2} deg with its brake: {braked:?}"
        );
    }
    // Both started from the same raised arm.
    for j in 0..4 {
        assert!((none.start_deg[j] - braked.start_deg[j]).abs() < 1.0);
    }
}
