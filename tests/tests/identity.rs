//! Only the stack drives the robot: the real binaries in lockstep, one service killed with
//! SIGKILL and its topic taken by a foreign publisher (this test process, publishing forged
//! samples over iceoryx2, or a service binary started by hand) before the real service
//! restarts. The robot must not move, the
//! supervisor must latch `foreign_publisher` naming the pid and refuse enable and reset,
//! `exoctl status` must name pid and executable, the restarted service must wait rather than
//! be locked out, and once the foreign publisher is gone reset and enable must work again.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use exoctl::link::Latest;
use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{TestStack, WAIT};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::RECORDER_BUFFER;
use ipc_topics::topics::{CommandTopic, RawTopic, SafetyOutputsTopic, SafetyStatusTopic, Topic};
use ipc_types::recorder::{RecorderStatus, recorder_flag_bits};
use ipc_types::requests::OperatorResponse;
use ipc_types::{
    Command, FaultCode, RejectReason, SafetyOutputs, SafetyState, ServiceId, alarm_bits, input_bits,
};
use service_common::identity::STACK_MARKER_ENV;
use service_common::{Observer, Sender, publisher_pids};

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

/// Who takes a dead service's place.
trait Foreign {
    /// The pid iceoryx2 records for its node.
    fn pid(&self) -> u32;
    /// Its executable, as /proc shows it.
    fn exe(&self) -> PathBuf;
    /// One round of the attack; the samples it sent in it, if it sends them from here.
    fn act(&mut self, latest: &Latest) -> u64;
    /// True if it sends its samples from here (then at least 100 must have been sent).
    fn counts_samples(&self) -> bool;
}

/// This test process, forging samples each round with its own publishers: the closure sends
/// them and returns how many rounds it sent in (0 or 1).
struct Forging<F: FnMut(&Latest) -> u64>(F);

impl<F: FnMut(&Latest) -> u64> Foreign for Forging<F> {
    fn pid(&self) -> u32 {
        std::process::id()
    }
    fn exe(&self) -> PathBuf {
        std::env::current_exe().expect("own executable")
    }
    fn act(&mut self, latest: &Latest) -> u64 {
        (self.0)(latest)
    }
    fn counts_samples(&self) -> bool {
        true
    }
}

/// The stack's own binary started by hand, outside the stack, with another configuration.
struct HandStarted {
    child: std::process::Child,
    exe: PathBuf,
}

impl Foreign for HandStarted {
    fn pid(&self) -> u32 {
        self.child.id()
    }
    fn exe(&self) -> PathBuf {
        self.exe.clone()
    }
    fn act(&mut self, _latest: &Latest) -> u64 {
        assert!(
            matches!(self.child.try_wait(), Ok(None)),
            "the hand-started process exited"
        );
        0
    }
    fn counts_samples(&self) -> bool {
        false
    }
}

impl Drop for HandStarted {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Polls the stack, letting the foreign process act each round, until `done` holds (bounded).
fn drive_foreign(
    s: &mut TestStack,
    foreign: &mut dyn Foreign,
    q0: &[f64],
    watch: &mut Watch,
    what: &str,
    done: impl Fn(&Latest) -> bool,
) {
    let started = Instant::now();
    loop {
        s.poll();
        watch.sent += foreign.act(&s.latest);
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

/// `exoctl status --json` of the stack's deployment, parsed. Exit 3 ("no stack answering")
/// is a report too: while this test runs exoctl it does not forge, so a forged supervisor
/// status goes stale.
fn status_report(s: &TestStack) -> serde_json::Value {
    integration_tests::exoctl_status_json(&s.deployment.config_path, true)
}

/// Asserts that `exoctl status` lists `pid` on `topic` as foreign, with its executable.
fn assert_listed_foreign(s: &TestStack, topic: &str, pid: u32, exe: &Path) {
    let report = status_report(s);
    let listed = report["publishers"]
        .as_array()
        .expect("publishers in the status")
        .iter()
        .find(|p| p["topic"] == topic && p["pid"] == pid)
        .unwrap_or_else(|| panic!("{topic} publisher pid {pid} not listed: {report}"))
        .clone();
    assert_eq!(listed["foreign"], true, "{listed}");
    let canonical = exe.canonicalize().unwrap_or_else(|_| exe.to_path_buf());
    assert_eq!(
        listed["exe"].as_str(),
        Some(canonical.to_string_lossy().as_ref()),
        "{listed}"
    );
}

/// Resets until accepted (bounded): the first tries may still see the fault's cause.
fn reset_until_accepted(s: &mut TestStack, after: &str) {
    let started = Instant::now();
    loop {
        s.poll();
        if s.state() == Some(SafetyState::Ready) {
            return;
        }
        if let Ok(r) = s.link.reset()
            && r.accepted == 1
        {
            return;
        }
        assert!(
            started.elapsed() < WAIT,
            "reset refused {after}; latest status: {:?}",
            s.latest.status
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The whole scenario for the topic `T` of `service`: the service is killed, `take` puts a
/// foreign process in its place (it must hold `T`'s publisher slot when `take` returns).
fn foreign_publisher_scenario<T: Topic>(
    test: &str,
    service: ServiceId,
    take: impl FnOnce(&mut TestStack) -> Box<dyn Foreign>,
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
    // The foreign process takes the slot (after the dead node is cleaned up), then the real
    // service is started again and finds the slot taken.
    let mut foreign = take(&mut s);
    let foreign_pid = foreign.pid();
    s.stack.release(name).expect("release");
    let mut watch = Watch::default();
    drive_foreign(
        &mut s,
        foreign.as_mut(),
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
        f64::from(foreign_pid),
        "the fault names the pid"
    );
    assert_eq!(status.foreign_pid, foreign_pid, "the status names the pid");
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
    let logs = s.deployment.dir.join("logs");
    wait_for_log(
        &logs.join("supervisor.log"),
        &format!("foreign_publisher on {}: pid {foreign_pid}", T::NAME),
    );
    assert_listed_foreign(&s, T::NAME, foreign_pid, &foreign.exe());

    // The restarted service waits for the slot instead of exiting until a restart limit.
    let waiting_pid = s.stack.pid(name).expect("the restarted service runs");
    wait_for_log(
        &logs.join(format!("{name}.log")),
        "is held by a foreign process",
    );
    // Plant time runs slowly while a service is missing (the plant waits out a timeout each
    // cycle).
    let until = s.plant_time() + 50_000_000;
    drive_foreign(
        &mut s,
        foreign.as_mut(),
        &q0,
        &mut watch,
        "50 ms more of plant time with the foreign publisher",
        move |l| l.truth.is_some_and(|t| t.header.t_ns >= until),
    );
    assert_eq!(s.stack.pid(name), Some(waiting_pid), "{name} was restarted");
    if foreign.counts_samples() {
        assert!(
            watch.sent > 100,
            "the foreign publisher sent {}",
            watch.sent
        );
    }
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
    reset_until_accepted(&mut s, "after the foreign publisher left");
    s.wait_state(SafetyState::Ready);
    s.enable();

    // Every decision replays from the recording, the fault and the refusals included: who
    // published is an input of the supervisor's core, recorded where it changed.
    for replay in integration_tests::stop_and_replay(&mut s) {
        assert_eq!(replay["identical"], true, "{replay}");
        // Its own configuration, the foreign publisher's arrival and its leaving at least.
        assert!(replay["facts"].as_u64() >= Some(3), "{replay}");
    }
}

/// Takes the slot of `T` with this test process's own publisher, sending `forge`'s samples.
fn forged<T: Topic + 'static>(
    mut forge: impl FnMut(&Latest) -> Option<T::Payload> + 'static,
) -> impl FnOnce(&mut TestStack) -> Box<dyn Foreign> {
    move |s| {
        let sender = Sender::<T>::open(s.link.node()).expect("the foreign publisher's slot");
        Box::new(Forging(move |l: &Latest| match forge(l) {
            Some(sample) => {
                sender.send(&sample).expect("foreign send");
                1
            }
            None => 0,
        }))
    }
}

#[test]
fn a_foreign_command_publisher_never_moves_the_arm_and_the_controller_gets_its_slot_back() {
    let mut seq = 0;
    foreign_publisher_scenario::<CommandTopic>(
        "identity_command",
        ServiceId::Controller,
        forged::<CommandTopic>(move |l| {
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
        }),
    );
}

#[test]
fn a_foreign_raw_publisher_holding_the_dead_man_is_never_an_input_and_io_gets_its_slot_back() {
    let mut seq = 0;
    foreign_publisher_scenario::<RawTopic>(
        "identity_raw",
        ServiceId::Io,
        forged::<RawTopic>(move |l| {
            // io's last words, replayed for the current cycle with the dead-man held.
            let truth = l.truth?;
            let mut r = l.raw?;
            seq += 1;
            r.header.seq = seq;
            r.header.t_ns = truth.header.t_ns;
            r.header.instance = 0xf0e1_9001;
            r.inputs |= input_bits::DEADMAN_HELD;
            Some(r)
        }),
    );
}

#[test]
fn a_controller_started_by_hand_with_another_configuration_never_drives_the_arm() {
    foreign_publisher_scenario::<CommandTopic>("identity_hand", ServiceId::Controller, |s| {
        // The stack's own controller binary, with the patient twice as heavy (another gravity
        // model, another configuration hash), started by hand: not of this stack.
        let config = exoctl::effective_config(
            &s.deployment.config_path,
            &s.deployment.dir.join("hand-started.toml"),
            &[("patient.mass_kg", toml::Value::Float(140.0))],
        )
        .expect("the hand-started controller's configuration");
        let exe = default_bin_dir().expect("bin").join("controller");
        let log = std::fs::File::create(s.deployment.dir.join("logs/hand-started.log"))
            .expect("log file");
        let child = std::process::Command::new(&exe)
            .arg("--config")
            .arg(&config)
            .env_remove(STACK_MARKER_ENV)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(log)
            .spawn()
            .expect("starting the controller by hand");
        let foreign = HandStarted { child, exe };
        let started = Instant::now();
        while !publisher_pids::<CommandTopic>(s.link.node())
            .is_ok_and(|pids| pids.contains(&foreign.pid()))
        {
            assert!(
                started.elapsed() < WAIT,
                "the hand-started controller never took the command slot"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Box::new(foreign)
    });
}

#[test]
fn a_foreign_supervisor_closing_the_relay_never_powers_the_motors_and_the_supervisor_comes_back() {
    let mut s = TestStack::start("identity_supervisor", true, &[]);
    s.wait_state(SafetyState::Ready);
    let q0: Vec<f64> = s.latest.truth.expect("ground truth").q.to_vec();
    let name = ServiceId::Supervisor.name();
    s.stack.hold_down(name).expect("hold down");
    s.stack.signal(name, ProcessSignal::Kill).expect("SIGKILL");
    // This process takes both of the supervisor's outputs: a status that says Enabled and
    // relay outputs that close the relay and pulse the watchdog.
    let status_tx = Sender::<SafetyStatusTopic>::open(s.link.node()).expect("exo/safety slot");
    let outputs_tx =
        Sender::<SafetyOutputsTopic>::open(s.link.node()).expect("exo/hw/safety_out slot");
    s.stack.release(name).expect("release");
    let mut forged_status = s.latest.status.expect("the supervisor's last status");
    forged_status.header.instance = 0xf0e1_9003;
    forged_status.state = SafetyState::Enabled.as_u32();
    forged_status.relay_closed = 1;
    forged_status.fault = 0;
    forged_status.failing_checks = 0;
    let mut outputs = SafetyOutputs::zeroed();
    outputs.relay_close = 1;
    let mut watch = Watch::default();
    let mut seq = forged_status.header.seq;
    let mut foreign = Forging(move |l: &Latest| -> u64 {
        let Some(truth) = l.truth else { return 0 };
        seq += 1;
        forged_status.header.seq = seq;
        forged_status.header.t_ns = truth.header.t_ns;
        outputs.header = forged_status.header;
        outputs.watchdog_level ^= 1;
        status_tx.send(&forged_status).expect("forged status");
        outputs_tx.send(&outputs).expect("forged outputs");
        1
    });
    let supervisor_log = s.deployment.dir.join("logs/supervisor.log");
    let until = s.plant_time() + 100_000_000;
    drive_foreign(
        &mut s,
        &mut foreign,
        &q0,
        &mut watch,
        "the supervisor waiting for its slot and 100 ms more of plant time",
        |l| {
            l.truth.is_some_and(|t| t.header.t_ns >= until)
                && std::fs::read_to_string(&supervisor_log)
                    .is_ok_and(|t| t.contains("is held by a foreign process"))
        },
    );
    assert!(
        watch.sent > 100,
        "the foreign supervisor sent {}",
        watch.sent
    );
    assert!(!watch.powered, "motor power from a foreign supervisor");
    assert!(
        watch.max_travel_deg < 1.0,
        "the arm moved {:.3} deg",
        watch.max_travel_deg
    );
    // No enable reaches a supervisor while the foreign one holds its outputs.
    s.link.deadman(true).expect("dead-man press");
    assert!(
        s.link.enable().map_or(true, |r| r.accepted == 0),
        "enable accepted with a foreign supervisor"
    );
    let own_exe = std::env::current_exe().expect("own executable");
    assert_listed_foreign(&s, SafetyStatusTopic::NAME, std::process::id(), &own_exe);
    assert_listed_foreign(&s, SafetyOutputsTopic::NAME, std::process::id(), &own_exe);
    let waiting_pid = s.stack.pid(name).expect("the restarted supervisor runs");

    // Gone: the real supervisor starts, the operator resets (if it restored a fault), enables.
    drop(foreign);
    s.wait_until("the real supervisor's status", |l| {
        l.status.is_some_and(|st| st.header.instance != 0xf0e1_9003)
    });
    assert_eq!(s.stack.pid(name), Some(waiting_pid));
    reset_until_accepted(&mut s, "after the foreign supervisor left");
    s.wait_state(SafetyState::Ready);
    s.enable();
}

#[test]
fn a_forged_recorder_heartbeat_never_satisfies_the_recording_policy() {
    let mut s = TestStack::start(
        "identity_recorder",
        true,
        &[("supervisor.require_recorder", toml::Value::Boolean(true))],
    );
    s.wait_state(SafetyState::Ready);
    let observer = Observer::<RecorderStatusTopic>::open(s.link.node(), RECORDER_BUFFER)
        .expect("heartbeat observer");
    // The real recorder's own heartbeat, replayed for the current cycle once it is dead.
    let started = Instant::now();
    let mut forged: RecorderStatus = loop {
        if let Some(h) = observer.latest().expect("observe")
            && h.flags & recorder_flag_bits::RECORDING != 0
        {
            break h;
        }
        assert!(
            started.elapsed() < WAIT,
            "no heartbeat of a recording recorder"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    forged.header.instance = 0xf0e1_9004;
    let name = ServiceId::Recorder.name();
    s.stack.hold_down(name).expect("hold down");
    s.stack.signal(name, ProcessSignal::Kill).expect("SIGKILL");
    let heartbeat = Sender::<RecorderStatusTopic>::open(s.link.node()).expect("heartbeat slot");
    let started = Instant::now();
    let mut seen = 0u64;
    let mut refused = 0;
    while refused < 3 {
        s.poll();
        if let Some(truth) = s.latest.truth {
            forged.header.seq += 1;
            forged.header.t_ns = truth.header.t_ns;
            heartbeat.send(&forged).expect("forged heartbeat");
        }
        seen += u64::from(observer.latest().expect("observe").is_some());
        // The supervisor takes none of them: the recorder stays missing for it.
        if s.latest
            .status
            .is_some_and(|st| st.alarms & alarm_bits::RECORDER != 0)
        {
            let enable = request_enable(&mut s);
            assert_eq!(
                (enable.accepted, RejectReason::try_from(enable.reason)),
                (0, Ok(RejectReason::RecorderNotReady)),
                "enable with a forged recorder heartbeat"
            );
            refused += 1;
        }
        assert!(
            started.elapsed() < WAIT,
            "the supervisor never showed the recorder missing: {:?}",
            s.latest.status
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(seen > 0, "the forged heartbeat was never published");
    // Gone, and the real recorder back: enable works.
    drop(heartbeat);
    s.stack.release(name).expect("release");
    s.wait_until("the recorder alarm cleared", |l| {
        l.status
            .is_some_and(|st| st.alarms & alarm_bits::RECORDER == 0)
    });
    s.enable();
}
