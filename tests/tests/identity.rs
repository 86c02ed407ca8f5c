//! Only the stack drives the robot: the real binaries in lockstep, one service killed with
//! SIGKILL and its topic taken by a foreign publisher (this test process, publishing forged
//! samples over iceoryx2) before the real service restarts. The robot must not move, the
//! supervisor must latch `foreign_publisher` naming the pid and refuse enable and reset,
//! `exoctl status` must name pid and executable, the restarted service must wait rather than
//! be locked out, and once the foreign publisher is gone reset and enable must work again.

use std::time::{Duration, Instant};

use exoctl::link::Latest;
use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{TestStack, WAIT, run_bounded};
use ipc_types::requests::OperatorResponse;
use ipc_types::topics::{CommandTopic, RawTopic, Topic};
use ipc_types::{Command, FaultCode, RejectReason, SafetyState, ServiceId, input_bits};
use service_common::Sender;

/// The largest true joint travel from `q0`, in degrees.
fn travel_deg(q0: &[f64], latest: &Latest) -> f64 {
    latest.truth.map_or(0.0, |t| {
        q0.iter()
            .zip(t.q.iter())
            .map(|(a, b)| (b - a).abs().to_degrees())
            .fold(0.0, f64::max)
    })
}

/// What the foreign phase saw.
#[derive(Debug, Default)]
struct Watch {
    max_travel_deg: f64,
    powered: bool,
    sent: u64,
}

/// Polls the stack, sending a forged sample each round, until `done` holds (bounded).
fn drive_foreign<T: Topic>(
    s: &mut TestStack,
    foreign: &Sender<T>,
    forge: &mut impl FnMut(&Latest) -> Option<T::Payload>,
    q0: &[f64],
    watch: &mut Watch,
    what: &str,
    done: impl Fn(&Latest) -> bool,
) {
    let started = Instant::now();
    loop {
        s.poll();
        if let Some(sample) = forge(&s.latest) {
            foreign.send(&sample).expect("foreign send");
            watch.sent += 1;
        }
        watch.max_travel_deg = watch.max_travel_deg.max(travel_deg(q0, &s.latest));
        watch.powered |= s.latest.truth.is_some_and(|t| t.powered());
        if done(&s.latest) {
            return;
        }
        assert!(
            started.elapsed() < WAIT,
            "timed out waiting for {what}; latest status: {:?}; logs in {}",
            s.latest.status,
            s.deployment.dir.join("logs").display()
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Dead-man pressed with a fresh edge, then enable; the answer.
fn request_enable(s: &mut TestStack) -> OperatorResponse {
    s.link.deadman(false).expect("dead-man release");
    s.link.deadman(true).expect("dead-man press");
    s.link.enable().expect("enable answered")
}

/// Waits until `file` contains `text` (bounded).
fn wait_for_log(file: &std::path::Path, text: &str) {
    let started = Instant::now();
    loop {
        let content = std::fs::read_to_string(file).unwrap_or_default();
        if content.contains(text) {
            return;
        }
        assert!(
            started.elapsed() < WAIT,
            "{} does not say {text:?}:\n{content}",
            file.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The whole scenario for the topic `T` of `service`, with `forge` making each sample.
fn foreign_publisher_scenario<T: Topic>(
    test: &str,
    service: ServiceId,
    mut forge: impl FnMut(&Latest) -> Option<T::Payload>,
) {
    let mut s = TestStack::start(test, true, &[]);
    s.wait_state(SafetyState::Ready);
    let q0: Vec<f64> = s.latest.truth.expect("ground truth").q.to_vec();
    let name = service.name();

    s.stack.hold_down(name).expect("hold down");
    s.stack.signal(name, ProcessSignal::Kill).expect("SIGKILL");
    s.wait_until("the killed service's stream stale", |l| {
        l.status
            .is_some_and(|st| st.services_alive & (1 << service.as_u32()) == 0)
    });
    // The foreign publisher takes the slot (after the dead node is cleaned up), then the real
    // service is started again and finds the slot taken.
    let foreign = Sender::<T>::open(s.link.node()).expect("the foreign publisher's slot");
    s.stack.release(name).expect("release");
    let mut watch = Watch::default();
    let own_pid = std::process::id();
    drive_foreign(
        &mut s,
        &foreign,
        &mut forge,
        &q0,
        &mut watch,
        "the foreign_publisher fault",
        |l| {
            l.status
                .is_some_and(|st| st.fault == FaultCode::ForeignPublisher.as_u32())
        },
    );
    let status = s.latest.status.expect("status");
    assert_eq!(
        status.fault_value,
        f64::from(own_pid),
        "the fault names the pid"
    );
    assert_eq!(status.safety_state(), Some(SafetyState::Fault));

    // The operator tries what moved the arm before: reset, then enable.
    let reset = s.link.reset().expect("reset answered");
    assert_eq!(
        (reset.accepted, RejectReason::try_from(reset.reason)),
        (0, Ok(RejectReason::ForeignPublisher)),
        "reset while a foreign process publishes on {}",
        T::NAME
    );
    let enable = request_enable(&mut s);
    assert_eq!(
        enable.accepted, 0,
        "enable accepted with a foreign publisher"
    );

    // The supervisor's log and `exoctl status` name pid and executable.
    let own_exe = std::env::current_exe().expect("own executable");
    let logs = s.deployment.dir.join("logs");
    wait_for_log(
        &logs.join("supervisor.log"),
        &format!("foreign_publisher on {}: pid {own_pid}", T::NAME),
    );
    let mut exoctl = std::process::Command::new(default_bin_dir().expect("bin").join("exoctl"));
    exoctl
        .arg("--config")
        .arg(&s.deployment.config_path)
        .args(["status", "--json"]);
    let (code, out, err) = run_bounded(exoctl, WAIT);
    assert_eq!(code, Some(0), "exoctl status: {err}");
    let report: serde_json::Value = serde_json::from_str(&out).expect("status JSON");
    let listed = report["publishers"]
        .as_array()
        .expect("publishers in the status")
        .iter()
        .find(|p| p["topic"] == T::NAME && p["pid"] == own_pid)
        .unwrap_or_else(|| panic!("{} publisher pid {own_pid} not listed: {out}", T::NAME))
        .clone();
    assert_eq!(listed["foreign"], true, "{listed}");
    assert_eq!(
        listed["exe"].as_str(),
        Some(own_exe.to_string_lossy().as_ref()),
        "{listed}"
    );

    // The restarted service waits for the slot instead of exiting until a restart limit.
    let waiting_pid = s.stack.pid(name).expect("the restarted service runs");
    wait_for_log(
        &logs.join(format!("{name}.log")),
        &format!(
            "the publisher slot of {} is held by a foreign process",
            T::NAME
        ),
    );
    // Plant time runs slowly while io is missing (the plant waits out a timeout each cycle).
    let until = s.plant_time() + 50_000_000;
    drive_foreign(
        &mut s,
        &foreign,
        &mut forge,
        &q0,
        &mut watch,
        "50 ms more of plant time with the foreign publisher",
        move |l| l.truth.is_some_and(|t| t.header.t_ns >= until),
    );
    assert_eq!(s.stack.pid(name), Some(waiting_pid), "{name} was restarted");
    assert!(
        watch.sent > 100,
        "the foreign publisher sent {}",
        watch.sent
    );
    assert!(!watch.powered, "motor power with a foreign publisher");
    assert!(
        watch.max_travel_deg < 1.0,
        "the arm moved {:.3} deg",
        watch.max_travel_deg
    );

    // Gone: the real service takes the slot, the operator resets and enables.
    drop(foreign);
    s.wait_until("the real service's stream back", |l| {
        l.status
            .is_some_and(|st| st.services_alive & (1 << service.as_u32()) != 0)
    });
    assert_eq!(s.stack.pid(name), Some(waiting_pid));
    let started = Instant::now();
    loop {
        s.poll();
        let r = s.link.reset().expect("reset answered");
        if r.accepted == 1 {
            break;
        }
        assert!(
            started.elapsed() < WAIT,
            "reset refused after the foreign publisher left: reason {}",
            r.reason
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    s.wait_state(SafetyState::Ready);
    s.enable();
}

#[test]
fn a_foreign_command_publisher_never_moves_the_arm_and_the_controller_gets_its_slot_back() {
    let mut seq = 0;
    foreign_publisher_scenario::<CommandTopic>(
        "identity_command",
        ServiceId::Controller,
        move |l| {
            // Fresh, well-formed commands for the current cycle, with current on every joint.
            let truth = l.truth?;
            seq += 1;
            let mut c = Command::zeroed();
            c.header.seq = seq;
            c.header.t_ns = truth.header.t_ns;
            c.header.source_seq = l.estimate.map_or(0, |e| e.header.seq);
            c.header.instance = 0xf0e1_9000;
            c.n_joints = truth.n_joints;
            c.mode = ipc_types::ControlMode::Trajectory.as_u32();
            for a in c.current_a.iter_mut().take(truth.n_joints as usize) {
                *a = 1.0;
            }
            Some(c)
        },
    );
}

#[test]
fn a_foreign_raw_publisher_holding_the_dead_man_is_never_an_input_and_io_gets_its_slot_back() {
    let mut seq = 0;
    foreign_publisher_scenario::<RawTopic>("identity_raw", ServiceId::Io, move |l| {
        // io's last words, replayed for the current cycle with the dead-man held.
        let truth = l.truth?;
        let mut r = l.raw?;
        seq += 1;
        r.header.seq = seq;
        r.header.t_ns = truth.header.t_ns;
        r.header.instance = 0xf0e1_9001;
        r.inputs |= input_bits::DEADMAN_HELD;
        Some(r)
    });
}
