//! What a category 0 stop does to a raised arm, measured side by side on the real binaries in
//! lockstep: ARMin III as its paper describes it (no brake: the arm falls onto the elevation
//! stop) and the braked variant `robots/armin3_brakes.toml` (brakes on elevation and elbow,
//! released by io only while it drives them: the arm stays where it was). The e-stop is pressed
//! with the arm raised to 100 deg elevation and 70 deg elbow; `exoctl model` says beforehand
//! what each robot will do.

use std::time::Duration;

use exoctl::stack::default_bin_dir;
use integration_tests::{TestStack, repo_root, run_bounded};
use ipc_types::{GroundTruth, MAX_JOINTS, SafetyState};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Plant time the arm is watched after the e-stop, s.
const WATCH_S: f64 = 3.0;
/// The most a braked joint may sink, deg.
const MAX_BRAKED_DESCENT_DEG: f64 = 3.0;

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
    /// Per joint: start, end (deg) and peak speed (deg/s).
    start_deg: Vec<f64>,
    end_deg: Vec<f64>,
    peak_deg_s: Vec<f64>,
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
            (truth.q[j] - t).abs() < 0.5 * DEG,
            "joint {j} did not arrive: {:.2} deg",
            truth.q[j] / DEG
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
    let from = recorded[off].q;
    let dof = 4;
    Descent {
        start_deg: (0..dof).map(|j| from[j] / DEG).collect(),
        end_deg: (0..dof)
            .map(|j| recorded.last().expect("samples").q[j] / DEG)
            .collect(),
        peak_deg_s: (0..dof)
            .map(|j| {
                recorded[off..]
                    .iter()
                    .map(|t| t.qd[j].abs())
                    .fold(0.0, f64::max)
                    / DEG
            })
            .collect(),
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
    let none = estop_from_raised(&mut s);
    drop(s);
    eprintln!("ARMin III after the e-stop: {none:?}");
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
