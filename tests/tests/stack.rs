//! Multi-process tests of the real binaries in lockstep: closed-loop motion, status, fail-safe
//! reaction to killed and stopped services within the fault catalogue's budgets, re-arming only
//! through the operator, and refusal of a second publisher.

use std::process::Command;
use std::time::{Duration, Instant};

use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{TestStack, exoctl_status_json, run_bounded};
use ipc_topics::topics::{CommandTopic, SafetyOutputsTopic, SafetyStatusTopic};
use ipc_types::{
    FaultCode, RejectReason, SafetyState, ServiceId, input_bits, io_flag_bits, truth_bits,
};
use service_common::Sender;

const DEG: f64 = std::f64::consts::PI / 180.0;

fn all_streams_alive(status: &ipc_types::SafetyStatus) -> bool {
    [ServiceId::Io, ServiceId::Estimator, ServiceId::Controller]
        .iter()
        .all(|id| status.services_alive & (1 << id.as_u32()) != 0)
}

/// Start posture of the plant and a target inside ARMin III's range of motion.
fn motion_target(s: &TestStack) -> Vec<f64> {
    let q = s.latest.estimate.expect("an estimate").q;
    let dof = s.deployment.loaded.robot.dof();
    let mut target: Vec<f64> = q[..dof].to_vec();
    target[0] = 100.0 * DEG;
    target[1] = 30.0 * DEG;
    target[3] = 60.0 * DEG;
    target
}

/// Asserts that every true joint is within half a degree of `target` (rad).
fn assert_arm_at(s: &TestStack, target: &[f64], when: &str) {
    let truth = s.latest.truth.expect("truth");
    for (j, t) in target.iter().enumerate() {
        let err = (truth.q[j] - t).abs() / DEG;
        assert!(
            err < 0.5,
            "{when}: joint {j} ends {err:.3} deg from the target"
        );
    }
}

/// Moves along a minimum-jerk trajectory of `duration_s`, waits half a second past its end, and
/// asserts the move was accepted and the arm arrived.
fn move_and_arrive(s: &mut TestStack, target: &[f64], duration_s: f64, when: &str) {
    s.start_move(target, duration_s, when);
    s.wait_plant(duration_s + 0.5);
    assert_arm_at(s, target, when);
}

#[test]
fn moves_the_arm_along_a_trajectory_and_reports_status() {
    let mut s = TestStack::start("motion", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    let target = motion_target(&s);
    move_and_arrive(&mut s, &target, 2.0, "after the move");
    assert_eq!(s.state(), Some(SafetyState::Enabled));

    // exoctl status --json sees the same stack.
    let v = exoctl_status_json(&s.deployment.config_path, false);
    assert_eq!(v["state"], "enabled");
    assert_eq!(v["relay_closed"], true);
    assert!(v["fault"].is_null());
    for name in ["io", "estimator", "controller", "supervisor", "sim_plant"] {
        assert_eq!(
            v["services"][name]["alive"], true,
            "{name} not alive in {v}"
        );
        assert!(
            v["services"][name]["last_seq"].as_u64().is_some(),
            "{name} has no last_seq"
        );
    }
    let q_deg = v["q_deg"].as_array().expect("q_deg");
    assert_eq!(q_deg.len(), 4);
    assert!(
        (q_deg[0].as_f64().expect("number") - 100.0).abs() < 1.0,
        "q_deg {q_deg:?}"
    );
    assert_eq!(v["plant"]["powered"], true);
    assert_eq!(v["plant"]["q_true_deg"].as_array().map(Vec::len), Some(4));

    // Disabling stops under control and opens the relay.
    let r = s.link.disable().expect("disable answered");
    assert_eq!(r.accepted, 1);
    s.wait_state(SafetyState::Ready);
    s.wait_until("power off", |l| l.truth.is_some_and(|t| !t.powered()));
}

/// How the first faulty cycle shows.
#[derive(Debug, Clone, Copy)]
enum Visible {
    /// io reports that the command for a cycle did not arrive.
    CommandMissed,
    /// The plant got no amplifier output for a cycle.
    IoOutputMissing,
    /// The plant got no relay/watchdog output for a cycle.
    SupervisorOutputMissing,
}

struct Reaction {
    reaction_ms: f64,
    /// Largest true joint motion from the first faulty cycle to power off.
    excursion_to_off_deg: f64,
    /// The same, including what the arm coasted and sank in the 50 ms after power off.
    excursion_deg: f64,
}

fn measure(s: &TestStack, visible: Visible) -> Reaction {
    let period = s.period_ns();
    let t_visible = match visible {
        Visible::CommandMissed => s
            .recorded
            .raw
            .iter()
            .find(|r| r.io_flags & io_flag_bits::COMMAND_MISSED != 0)
            .map(|r| r.header.t_ns - period),
        Visible::IoOutputMissing => s
            .recorded
            .truth
            .iter()
            .find(|t| t.flags & truth_bits::IO_OUTPUT_RECEIVED == 0)
            .map(|t| t.header.t_ns - period),
        Visible::SupervisorOutputMissing => s
            .recorded
            .truth
            .iter()
            .find(|t| t.flags & truth_bits::SUPERVISOR_OUTPUT_RECEIVED == 0)
            .map(|t| t.header.t_ns - period),
    }
    .expect("the fault became visible");
    let off = s
        .recorded
        .truth
        .iter()
        .find(|t| !t.powered())
        .expect("power went off");
    let at_visible = s
        .recorded
        .truth
        .iter()
        .find(|t| t.header.t_ns >= t_visible)
        .expect("truth at the fault");
    let dof = s.deployment.loaded.robot.dof();
    let excursion = |until: u64| {
        s.recorded
            .truth
            .iter()
            .filter(|t| t.header.t_ns >= t_visible && t.header.t_ns <= until)
            .flat_map(|t| (0..dof).map(move |j| (t.q[j] - at_visible.q[j]).abs()))
            .fold(0.0, f64::max)
    };
    Reaction {
        reaction_ms: (off.header.t_ns.saturating_sub(t_visible)) as f64 * 1e-6,
        excursion_to_off_deg: excursion(off.header.t_ns) / DEG,
        excursion_deg: excursion(u64::MAX) / DEG,
    }
}

/// `expected`: the faults that may latch first (a dead estimator also starves the controller, so
/// whichever check sees it first wins; empty: the supervisor itself is gone).
/// `expected_after_restart`: the faults the restarted or resumed service must be in (the
/// supervisor's own restart), checked together with the refusal of a plain enable.
///
/// Kills or stops `service` during motion, checks power is gone within `budget_ms` of plant
/// time, that nothing comes back by itself after the restart, and that reset + enable
/// continue the therapy.
fn fault_during_motion(
    service: &str,
    signal: ProcessSignal,
    visible: Visible,
    budget_ms: f64,
    expected: &[FaultCode],
    expected_after_restart: &[FaultCode],
) {
    let mut s = TestStack::start(service, true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    // Unpowered, the arm with the patient's weight rests on the elevation end stop; therapy
    // starts from a posture inside the soft range.
    let home: Vec<f64> = [60.0, 0.0, 0.0, 20.0].iter().map(|d| d * DEG).collect();
    let target = motion_target(&s);
    s.start_move(&target, 2.0, "before the kill");
    s.wait_plant(0.8);

    s.stack.hold_down(service).expect("service");
    s.start_recording();
    s.stack.signal(service, signal).expect("signal sent");
    s.wait_until("power off", |l| l.truth.is_some_and(|t| !t.powered()));
    s.wait_plant(0.05);
    let reaction = measure(&s, visible);
    eprintln!(
        "{service} {signal:?}: power off {:.1} ms after the fault became visible (budget {budget_ms} ms); \
         excursion {:.3} deg until power off, {:.3} deg including 50 ms after",
        reaction.reaction_ms, reaction.excursion_to_off_deg, reaction.excursion_deg
    );
    assert!(
        reaction.reaction_ms <= budget_ms,
        "{service} {signal:?}: power off after {:.1} ms, budget {budget_ms} ms",
        reaction.reaction_ms
    );
    // Until power is off the arm may keep its speed but must not run away: no joint moves
    // further than its maximum speed allows in the reaction time.
    let fastest = s
        .deployment
        .loaded
        .robot
        .joints
        .iter()
        .map(|j| j.limits.max_speed)
        .fold(0.0, f64::max);
    let allowed_deg = fastest * reaction.reaction_ms * 1e-3 / DEG;
    assert!(
        reaction.excursion_to_off_deg <= allowed_deg,
        "the arm moved {:.2} deg before power was off (at most {allowed_deg:.2})",
        reaction.excursion_to_off_deg
    );

    // Killing one service never takes another down.
    for other in exoctl::stack::SIM_SERVICES
        .iter()
        .filter(|o| o.name() != service)
    {
        assert!(
            s.stack.pid(other).is_some(),
            "{other} went down with {service}"
        );
        assert_eq!(
            s.stack.restarts(other),
            0,
            "{other} restarted after {service} was killed"
        );
    }

    if !expected.is_empty() {
        s.wait_state(SafetyState::Fault);
        let latched = s
            .latest
            .status
            .map(|st| st.fault)
            .and_then(|f| FaultCode::try_from(f).ok());
        assert!(
            latched.is_some_and(|f| expected.contains(&f)),
            "latched fault {latched:?}, expected one of {expected:?}"
        );
    }

    // Bring the service back; nothing may re-enable by itself.
    if signal == ProcessSignal::Stop {
        s.stack
            .signal(service, ProcessSignal::Continue)
            .expect("SIGCONT");
        // The resumed supervisor knows it missed cycles with the relay closed: it latches a
        // fault that needs the operator, rather than carrying on.
        let t_resume = s.plant_time();
        s.wait_until("a fault latched by the resumed supervisor", |l| {
            l.status.is_some_and(|st| {
                st.header.t_ns > t_resume && st.safety_state() == Some(SafetyState::Fault)
            })
        });
    }
    s.stack.release(service).expect("service");
    s.wait_until("all services alive again", |l| {
        l.status.is_some_and(|st| all_streams_alive(&st))
    });
    if !expected_after_restart.is_empty() {
        // The supervisor that runs now (restarted or resumed) starts from Fault with the cause,
        // and a plain enable — the dead-man still held — is refused.
        s.wait_until("the supervisor in fault with a cause", |l| {
            l.status.is_some_and(|st| {
                st.safety_state() == Some(SafetyState::Fault)
                    && FaultCode::try_from(st.fault).is_ok_and(|f| f != FaultCode::None)
            })
        });
        let st = s.latest.status.expect("status");
        let fault = FaultCode::try_from(st.fault).ok();
        assert!(
            fault.is_some_and(|f| expected_after_restart.contains(&f)),
            "after the {signal:?} the supervisor is in fault {fault:?}, expected one of \
             {expected_after_restart:?}"
        );
        assert_ne!(st.inputs & input_bits::DEADMAN_HELD, 0, "dead-man held");
        let r = s.link.enable().expect("enable answered");
        assert_eq!(
            (r.accepted, r.reason),
            (0, RejectReason::FaultLatched.as_u32()),
            "a plain enable after the {signal:?} of the supervisor"
        );
    }
    s.start_recording();
    s.wait_plant(0.3);
    assert!(
        s.recorded.truth.iter().all(|t| !t.powered()),
        "power came back without an operator"
    );
    // (A status computed before a SIGSTOP may still be delivered after SIGCONT; it carries its
    // old cycle time and io refuses it as stale. What counts is every decision made after.)
    let t_off = s.recorded.truth.first().map_or(0, |t| t.header.t_ns);
    assert!(
        s.recorded
            .status
            .iter()
            .filter(|st| st.header.t_ns >= t_off)
            .all(|st| st.relay_closed == 0),
        "the supervisor closed the relay without an operator"
    );

    // The operator resets (once the cause is gone) and enables: motion continues.
    let started = Instant::now();
    loop {
        s.poll();
        if s.state() == Some(SafetyState::Ready) {
            break;
        }
        let r = s.link.reset().expect("reset answered");
        if r.accepted == 1 {
            s.wait_state(SafetyState::Ready);
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "reset refused: reason {}",
            r.reason
        );
        s.wait_plant(0.05);
    }
    s.enable();
    move_and_arrive(&mut s, &home, 2.0, "after re-enable");
    assert_eq!(s.state(), Some(SafetyState::Enabled));
}

#[test]
fn sigkill_controller_during_motion_cuts_power_within_10ms() {
    fault_during_motion(
        "controller",
        ProcessSignal::Kill,
        Visible::CommandMissed,
        10.0,
        &[FaultCode::ControllerStale, FaultCode::DeadlineMisses],
        &[],
    );
}

#[test]
fn sigkill_estimator_during_motion_cuts_power_within_10ms() {
    fault_during_motion(
        "estimator",
        ProcessSignal::Kill,
        Visible::CommandMissed,
        10.0,
        &[
            FaultCode::EstimatorStale,
            FaultCode::ControllerStale,
            FaultCode::DeadlineMisses,
        ],
        &[],
    );
}

#[test]
fn sigkill_io_during_motion_cuts_power_within_10ms() {
    fault_during_motion(
        "io",
        ProcessSignal::Kill,
        Visible::IoOutputMissing,
        10.0,
        &[FaultCode::IoStale],
        &[],
    );
}

#[test]
fn sigkill_supervisor_watchdog_cuts_power_within_30ms() {
    fault_during_motion(
        "supervisor",
        ProcessSignal::Kill,
        Visible::SupervisorOutputMissing,
        30.0,
        &[],
        // It persisted Enabled before it was killed.
        &[FaultCode::SupervisorRestarted],
    );
}

#[test]
fn sigstop_supervisor_watchdog_cuts_power_within_30ms() {
    fault_during_motion(
        "supervisor",
        ProcessSignal::Stop,
        Visible::SupervisorOutputMissing,
        30.0,
        &[],
        // Resumed, it sees the gap in its own cycles (or the tripped watchdog) with the relay
        // closed.
        &[FaultCode::ClockStale, FaultCode::WatchdogTripped],
    );
}

#[test]
fn a_second_command_publisher_is_refused() {
    let mut s = TestStack::start("rogue", true, &[]);
    s.wait_state(SafetyState::Ready);

    // From another process: a second controller binary.
    let mut rogue = Command::new(default_bin_dir().expect("bin dir").join("controller"));
    rogue.arg("--config").arg(&s.deployment.config_path);
    let (code, _, stderr) = run_bounded(rogue, Duration::from_secs(30));
    assert_eq!(
        code,
        Some(service_common::exit::IPC_FAILURE),
        "stderr: {stderr}"
    );
    assert!(stderr.contains("refused"), "stderr: {stderr}");

    // From this process: a raw publisher on the command topic.
    let refused = Sender::<CommandTopic>::open(s.link.node());
    let err = refused.expect_err("a second command publisher must be refused");
    assert!(
        err.downcast_ref::<service_common::ports::PortRefused>()
            .is_some(),
        "{err:#}"
    );

    // Nor may anyone but the supervisor publish safety status or drive the relay.
    for refused in [
        Sender::<SafetyStatusTopic>::open(s.link.node()).err(),
        Sender::<SafetyOutputsTopic>::open(s.link.node()).err(),
    ] {
        let err = refused.expect("a second safety publisher must be refused");
        assert!(
            err.downcast_ref::<service_common::ports::PortRefused>()
                .is_some(),
            "{err:#}"
        );
    }

    // The stack is undisturbed.
    s.wait_plant(0.2);
    assert_eq!(s.state(), Some(SafetyState::Ready));
    assert_eq!(s.stack.restarts(ServiceId::Controller), 0);
}

#[test]
fn the_demo_tracks_within_half_a_degree_and_reports_json() {
    // Not a TestStack, but a stack all the same: one at a time.
    let _serial = integration_tests::serial();
    // The README's command: simulated time paced to the wall clock (the repository's default).
    // A lockstep timeout as long as the false-trips test's: on the loaded CI machine a
    // process descheduled for over 100 ms would otherwise be taken for gone for a cycle, and
    // this test asks for zero missed cycles (the README's demo only reports them).
    let deployment = integration_tests::deployment(
        "demo",
        true,
        &[
            ("sim.real_time_factor", toml::Value::Float(1.0)),
            ("sim.lockstep_timeout_ms", toml::Value::Integer(1000)),
        ],
    );
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.arg("--config")
        .arg(&deployment.config_path)
        .args(["demo", "--json"]);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(300));
    let v: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("demo JSON ({e}): {stdout}\n{stderr}"));
    assert_eq!(code, Some(0), "demo failed: {v}\n{stderr}");
    assert_eq!(v["ok"], true, "{v}");
    assert!(v["cycles"].as_u64().expect("cycles") > 5000, "{v}");
    assert_eq!(v["missed_cycles"], 0, "{v}");
    assert_eq!(v["faults"].as_array().map(Vec::len), Some(0), "{v}");
    assert!(v["stop_cause"].is_null(), "{v}");
    // The session ends with the arm lowered to its rest posture before the relay opens.
    assert!(
        stderr.contains("demo: lowered to the rest posture, relay open"),
        "{stderr}"
    );
    assert_eq!(v["mode"], "lockstep", "{v}");
    assert_eq!(v["real_time_factor_configured"], 1.0, "{v}");
    // The factor achieved is reported; paced, it is never above the configured one by more
    // than a made-up lag (its accuracy is a benchmark figure).
    let achieved = v["real_time_factor"].as_f64().expect("achieved factor");
    assert!(achieved > 0.0 && achieved <= 1.03, "{v}");
    for key in ["rms_tracking_error_deg", "max_tracking_error_deg"] {
        let errors = v[key].as_array().expect(key);
        assert_eq!(errors.len(), 4, "{key}");
    }
    for e in v["rms_tracking_error_deg"].as_array().expect("rms") {
        assert!(e.as_f64().expect("number") <= 0.5, "{v}");
    }
    let processes = v["processes"].as_array().expect("processes");
    let names: Vec<&str> = processes
        .iter()
        .filter_map(|p| p["name"].as_str())
        .collect();
    for name in ["sim_plant", "supervisor", "io", "estimator", "controller"] {
        assert!(names.contains(&name), "{name} missing from {names:?}");
    }
    assert!(processes.iter().all(|p| p["pid"].as_u64().is_some()));
    // The demo records by default (checked in recorder.rs).
    let recording = v["recording"].as_str().unwrap_or_default();
    assert!(recording.ends_with(".mcap"), "{v}");
    // A quiet drive: the session report of that recording shows, per joint, the commanded
    // current changing by at most 0.05 A rms from one cycle to the next (encoder quantisation
    // must not become a vibration the patient feels) while the tracking error stays within
    // half a degree rms.
    let mut report = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    report.args(["report", "--json", recording]);
    let (code, out, err) = run_bounded(report, Duration::from_secs(120));
    assert_eq!(code, Some(0), "report failed: {out}\n{err}");
    let figures: serde_json::Value = serde_json::from_str(out.trim())
        .unwrap_or_else(|e| panic!("report JSON ({e}): {out}\n{err}"));
    let joints = figures["joints"].as_array().expect("joints");
    assert_eq!(joints.len(), 4, "{figures}");
    for joint in joints {
        let chatter = joint["current_chatter_a_rms"].as_f64().expect("chatter");
        let tracking = joint["tracking_error_rms"].as_f64().expect("tracking");
        eprintln!(
            "{}: current chatter {chatter:.4} A rms, tracking {tracking:.4} deg rms",
            joint["name"]
        );
        assert_eq!(joint["unit"], "°", "{figures}");
        assert!(chatter <= 0.05, "{figures}");
        assert!(tracking <= 0.5, "{figures}");
    }
    // The demo's folder (logs and recordings) is this test's to remove.
    if let Some(demo_dir) = std::path::Path::new(recording)
        .parent()
        .and_then(|p| p.parent())
    {
        let _ = std::fs::remove_dir_all(demo_dir);
    }
}

#[test]
fn a_restarted_plant_is_referenced_again_and_needs_the_operator() {
    let mut s = TestStack::start("plantrestart", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    let home: Vec<f64> = [70.0, 10.0, 0.0, 30.0].iter().map(|d| d * DEG).collect();
    move_and_arrive(&mut s, &home, 1.5, "before the plant restart");

    // The robot's electronics power-cycle (the simulated plant dies and comes back): its
    // clock and encoder counters start again.
    s.stack
        .signal(ServiceId::SimPlant, ProcessSignal::Kill)
        .expect("kill");
    let old_plant_t = s.plant_time();
    s.wait_until("the new plant's clock", |l| {
        l.truth.is_some_and(|t| t.header.t_ns < old_plant_t)
    });
    s.wait_until("a latched fault", |l| {
        l.status
            .is_some_and(|st| st.safety_state() == Some(SafetyState::Fault))
    });
    s.start_recording();
    s.wait_plant(0.3);
    assert!(
        s.recorded.truth.iter().all(|t| !t.powered()),
        "power came back by itself"
    );
    // The estimator referenced the new counters again (announced by io), so a reset succeeds
    // once every stream is fresh on the new time base, and motion continues after an enable.
    s.wait_until("referenced again", |l| {
        l.estimate.is_some_and(|e| e.referenced == 1)
    });
    let started = Instant::now();
    while s.link.reset().expect("reset answered").accepted != 1 {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "reset refused after the restart"
        );
        s.wait_plant(0.05);
    }
    s.wait_state(SafetyState::Ready);
    s.enable();
    move_and_arrive(&mut s, &home, 2.0, "after the plant restart");
}

#[test]
fn a_sigterm_followed_by_sigcont_still_ends_the_service_cleanly() {
    // systemd stops a unit with SIGTERM and then SIGCONT; for a stopped (frozen) process both
    // are pending at once and the kernel delivers SIGTERM first: the stop request must survive
    // the SIGCONT that follows.
    let mut s = TestStack::start("sigterm_sigcont", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.stack
        .hold_down(ServiceId::Controller)
        .expect("controller");
    let pid = s
        .stack
        .pid(ServiceId::Controller)
        .expect("controller running");
    exoctl::stack::send_signal(pid, ProcessSignal::Stop).expect("SIGSTOP");
    std::thread::sleep(Duration::from_millis(50));
    exoctl::stack::send_signal(pid, ProcessSignal::Terminate).expect("SIGTERM");
    exoctl::stack::send_signal(pid, ProcessSignal::Continue).expect("SIGCONT");
    let started = Instant::now();
    while s.stack.last_exit(ServiceId::Controller).is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "the controller ignored SIGTERM followed by SIGCONT"
        );
        s.poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = s
        .stack
        .last_exit(ServiceId::Controller)
        .expect("exit status");
    assert_eq!(status.code(), Some(0), "not a clean exit: {status:?}");
}

/// `exoctl status` processes frozen with SIGSTOP while they hold their observers; continued and
/// killed in every outcome of the test.
struct Stalled {
    children: Vec<std::process::Child>,
}

impl Drop for Stalled {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = exoctl::stack::send_signal(child.id(), ProcessSignal::Continue);
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn is_stopped(pid: u32) -> bool {
    use service_common::procfs::{Task, stat};
    stat(Task::Pid(pid)).is_ok_and(|s| s.is_stopped())
}

/// Starts `n` `exoctl status` processes and freezes each one while it holds its ports: the last
/// observer status opens is on the service-info topic, after those of the main topics.
fn stall_status_processes(s: &TestStack, n: usize) -> Stalled {
    let subscribers = || {
        service_common::subscriber_count::<ipc_topics::service_info::ServiceInfoTopic>(
            s.link.node(),
        )
        .expect("service-info topic")
    };
    let mut stalled = Stalled {
        children: Vec::new(),
    };
    let started = Instant::now();
    while stalled.children.len() < n {
        assert!(
            started.elapsed() < integration_tests::WAIT,
            "could not freeze {n} exoctl status processes holding their ports"
        );
        let before = subscribers();
        let mut child = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
            .arg("--config")
            .arg(&s.deployment.config_path)
            .arg("status")
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("exoctl status starts");
        let pid = child.id();
        let spawned = Instant::now();
        // Caught holding its observers, or it finished first (then another one is started).
        while child.try_wait().ok().flatten().is_none()
            && subscribers() <= before
            && spawned.elapsed() < Duration::from_secs(10)
        {
            std::thread::sleep(Duration::from_micros(200));
        }
        let _ = exoctl::stack::send_signal(pid, ProcessSignal::Stop);
        let frozen = Instant::now();
        while !is_stopped(pid)
            && child.try_wait().ok().flatten().is_none()
            && frozen.elapsed() < Duration::from_secs(5)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        let holds_ports = is_stopped(pid) && subscribers() > before;
        stalled.children.push(child);
        if !holds_ports {
            // Too late: end it and try again.
            if let Some(mut late) = stalled.children.pop() {
                let _ = exoctl::stack::send_signal(pid, ProcessSignal::Continue);
                let _ = late.kill();
                let _ = late.wait();
            }
        }
    }
    stalled
}

fn request_clients<S: ipc_topics::requests::RequestService>(s: &TestStack) -> usize {
    service_common::client_count::<S>(s.link.node()).expect("request service")
}

/// Runs `exoctl ARGS` against the stack; (exit code, stdout and stderr).
fn exoctl_cmd(s: &TestStack, args: &[&str]) -> (Option<i32>, String) {
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.arg("--config")
        .arg(&s.deployment.config_path)
        .args(args);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(30));
    (code, format!("{stdout}{stderr}"))
}

/// Starts a 3 s move and waits until the arm is moving.
fn start_moving(s: &mut TestStack, target: &[f64]) {
    s.start_move(target, 3.0, "a 3 s move");
    let accepted_at = s.plant_time();
    s.wait_moving();
    // Stop near the middle of the 3 s move, where it cruises and moves fastest: the stop with
    // the most to decelerate.
    let cruising = accepted_at + 1_300_000_000;
    s.wait_until("the arm cruising", |l| {
        l.truth.is_some_and(|t| t.header.t_ns >= cruising)
    });
}

/// Plant time (ns) of the first recorded ground truth without motor power.
fn first_unpowered_ns(s: &TestStack) -> u64 {
    s.recorded
        .truth
        .iter()
        .find(|t| !t.powered())
        .map(|t| t.header.t_ns)
        .expect("a recorded unpowered sample")
}

/// Plant time (ns) printed by `exoctl deadman` / `exoctl estop`: "... done at plant time X s".
fn plant_time_of(text: &str) -> u64 {
    let seconds: f64 = text
        .split("plant time ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no plant time in {text:?}"));
    (seconds * 1e9) as u64
}

#[test]
fn stalled_status_processes_never_lock_out_disable_the_dead_man_or_the_estop() {
    use ipc_topics::requests::{
        OperatorService, SimService, SimStopService, SupervisorStopService,
    };
    let mut s = TestStack::start("lockout", true, &[]);
    s.wait_state(SafetyState::Ready);
    s.enable();
    let clients_before = [
        request_clients::<OperatorService>(&s),
        request_clients::<SupervisorStopService>(&s),
        request_clients::<SimService>(&s),
        request_clients::<SimStopService>(&s),
    ];

    let stalled = stall_status_processes(&s, 10);
    // They hold observers only: not one request client among them.
    let clients_now = [
        request_clients::<OperatorService>(&s),
        request_clients::<SupervisorStopService>(&s),
        request_clients::<SimService>(&s),
        request_clients::<SimStopService>(&s),
    ];
    assert_eq!(
        clients_now, clients_before,
        "stalled observers hold request clients"
    );
    // One more observer still gets its slots.
    let (code, text) = exoctl_cmd(&s, &["status"]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("state:  enabled"), "{text}");

    let target = motion_target(&s);
    // A second target inside the range of motion, to move back towards.
    let mut back = target.clone();
    back[0] = 70.0 * DEG;
    back[3] = 40.0 * DEG;

    // Disable while moving: a controlled stop, the arm lowered to rest, then the relay opens.
    start_moving(&mut s, &target);
    let (code, text) = exoctl_cmd(&s, &["disable"]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("disable: accepted"), "{text}");
    s.wait_state(SafetyState::Ready);
    s.wait_until("power off after disable", |l| {
        l.truth.is_some_and(|t| !t.powered())
    });

    // The dead-man released while moving: the arm held at standstill, power on, within row 2's
    // budget of plant time.
    s.enable();
    start_moving(&mut s, &back);
    s.start_recording();
    let (code, text) = exoctl_cmd(&s, &["deadman", "release"]);
    assert_eq!(code, Some(0), "{text}");
    let released_ns = plant_time_of(&text);
    s.wait_state(SafetyState::Holding);
    let held_ns = s
        .recorded
        .status
        .iter()
        .find(|st| st.safety_state() == Some(SafetyState::Holding))
        .map(|st| st.header.t_ns)
        .expect("a recorded Holding status");
    assert!(
        held_ns.saturating_sub(released_ns) <= 200_000_000,
        "held {} ms of plant time after the release",
        held_ns.saturating_sub(released_ns) as f64 * 1e-6
    );
    assert!(
        s.recorded.truth.iter().all(|t| t.powered()),
        "a pause keeps power on"
    );

    // The e-stop pressed while moving: power off at once, fault latched.
    s.enable();
    start_moving(&mut s, &target);
    s.start_recording();
    let (code, text) = exoctl_cmd(&s, &["estop", "press"]);
    assert_eq!(code, Some(0), "{text}");
    let pressed_ns = plant_time_of(&text);
    s.wait_state(SafetyState::Fault);
    s.wait_until("power off after the e-stop", |l| {
        l.truth.is_some_and(|t| !t.powered())
    });
    let off_ns = first_unpowered_ns(&s);
    assert!(
        off_ns.saturating_sub(pressed_ns) <= 10_000_000,
        "e-stop: power off {} ms of plant time after the press",
        off_ns.saturating_sub(pressed_ns) as f64 * 1e-6
    );

    // The stalled processes held their ports all along.
    for child in &stalled.children {
        assert!(is_stopped(child.id()), "a stalled status process went away");
    }
    drop(stalled);
}
