//! A service running with another configuration than the stack's: the real binaries in
//! lockstep, the stack's controller replaced by one started by hand with a file whose soft range
//! of motion is wider than the supervisor's. The supervisor must refuse to enable, naming the
//! controller, and enable again once the stack's own controller is back.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{TestStack, WAIT};
use ipc_types::{RejectReason, SafetyState, ServiceId};

/// Kills the hand-started process however the test ends.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Presses the dead-man (fresh edge) and asks for enable; returns the answer.
fn request_enable(s: &mut TestStack) -> ipc_types::requests::OperatorResponse {
    s.link.deadman(false).expect("dead-man release");
    s.wait_until("dead-man released", |l| {
        l.status
            .is_some_and(|st| st.inputs & ipc_types::input_bits::DEADMAN_HELD == 0)
    });
    s.link.deadman(true).expect("dead-man press");
    s.wait_until("dead-man held", |l| {
        l.status
            .is_some_and(|st| st.inputs & ipc_types::input_bits::DEADMAN_HELD != 0)
    });
    s.link.enable().expect("enable answered")
}

#[test]
fn a_controller_with_a_wider_soft_range_than_the_supervisors_refuses_enable() {
    let mut s = TestStack::start("config_mismatch", true, &[]);
    s.wait_state(SafetyState::Ready);

    // The same deployment with the soft range reaching the robot's whole range of motion.
    let wide = exoctl::effective_config(
        &s.deployment.config_path,
        &s.deployment.dir.join("wide.toml"),
        &[("controller.soft_rom_margin_rad", toml::Value::Float(0.0))],
    )
    .expect("writing the wider configuration");
    s.stack
        .hold_down(ServiceId::Controller)
        .expect("hold the controller");
    s.stack
        .signal(ServiceId::Controller, ProcessSignal::Kill)
        .expect("kill the controller");
    s.wait_until("the controller's stream gone", |l| {
        l.status
            .is_some_and(|st| st.safety_state() == Some(SafetyState::Off))
    });
    let bin = default_bin_dir().expect("binary folder").join("controller");
    let log =
        std::fs::File::create(s.deployment.dir.join("logs/controller-wide.log")).expect("log file");
    let hand_started = Reaped(
        Command::new(bin)
            .arg("--config")
            .arg(&wide)
            // With the stack's marker, as if copied from a service's environment: the
            // identity check passes it (tests/tests/identity.rs), the configuration check not.
            .env(exoctl::stack::STACK_MARKER_ENV, s.stack.marker())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("starting the controller by hand"),
    );
    // Its stream alive: Ready until its configuration report arrives, then Off with the
    // mismatch named (either may be seen first).
    s.wait_until("the hand-started controller alive", |l| {
        l.status.is_some_and(|st| {
            st.safety_state() == Some(SafetyState::Ready)
                || st.enable_blocked == RejectReason::ConfigurationMismatch.as_u32()
        })
    });

    // Its stream is fresh and nothing fails: only the configuration tells it apart.
    let r = request_enable(&mut s);
    assert_eq!(
        (r.accepted, RejectReason::try_from(r.reason)),
        (0, Ok(RejectReason::ConfigurationMismatch)),
        "enable with a controller on another configuration"
    );
    s.wait_plant(0.05);
    // Not ready (an enable would be refused), and the status says why.
    assert_eq!(s.state(), Some(SafetyState::Off));
    assert_eq!(
        s.latest.status.map(|st| st.enable_blocked),
        Some(RejectReason::ConfigurationMismatch.as_u32())
    );
    assert!(s.latest.truth.is_some_and(|t| !t.powered()));
    let supervisor_log = s.deployment.dir.join("logs/supervisor.log");
    let started = Instant::now();
    loop {
        let text = std::fs::read_to_string(&supervisor_log).unwrap_or_default();
        if text.contains(&format!(
            "enable refused: configuration_mismatch: {}",
            ServiceId::Controller
        )) {
            break;
        }
        assert!(
            started.elapsed() < WAIT,
            "the supervisor's log does not name the controller: {supervisor_log:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    // `exoctl status` names the controller as running another configuration.
    let out = Command::new(default_bin_dir().expect("binary folder").join("exoctl"))
        .arg("--config")
        .arg(&s.deployment.config_path)
        .args(["status", "--json"])
        .stdin(Stdio::null())
        .output()
        .expect("exoctl status runs");
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("status --json is JSON");
    let config = &report["config"];
    assert_eq!(config["services_agree"], false, "{config}");
    assert_eq!(
        config["disagreeing"],
        serde_json::json!(["controller"]),
        "{config}"
    );
    assert_eq!(report["services"]["controller"]["config_agrees"], false);
    assert_eq!(
        report["services"]["controller"]["config_file"].as_str(),
        wide.to_str(),
        "the hand-started controller's file"
    );
    // The stack's other services run the very file status was given.
    assert_eq!(config["compared_with_file"], "same", "{config}");
    let out = Command::new(default_bin_dir().expect("binary folder").join("exoctl"))
        .arg("--config")
        .arg(&s.deployment.config_path)
        .arg("status")
        .stdin(Stdio::null())
        .output()
        .expect("exoctl status runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("CONFIGURATION MISMATCH: controller"),
        "{text}"
    );

    // The stack's own controller back: enable accepted.
    drop(hand_started);
    s.wait_until("the hand-started controller gone", |l| {
        l.status
            .is_some_and(|st| st.safety_state() == Some(SafetyState::Off))
    });
    s.stack
        .release(ServiceId::Controller)
        .expect("release the controller");
    s.wait_state(SafetyState::Ready);
    let r = request_enable(&mut s);
    assert_eq!(r.accepted, 1, "enable refused: reason {}", r.reason);
    s.wait_state(SafetyState::Enabled);

    // The refusal and the acceptance replay from the recording: the configurations the
    // supervisor's process saw are inputs of its core, recorded where they changed.
    for replay in integration_tests::stop_and_replay(&mut s) {
        assert_eq!(replay["identical"], true, "{replay}");
        assert!(replay["requests"].as_u64() >= Some(2), "{replay}");
        // Its own configuration, the controller's other one, and the controller's return at
        // least.
        assert!(replay["facts"].as_u64() >= Some(3), "{replay}");
    }
}
