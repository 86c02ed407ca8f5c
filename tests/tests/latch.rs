//! The latch lives where the stack's user cannot undo it (real binaries, lockstep): a latched
//! fault survives a supervisor killed after its state file was rewritten to a valid "ready",
//! deleted, or deleted together with its boot marker (the hardware latch, the boot binding);
//! and a process holding every client slot of the supervisor's stop service keeps neither
//! `exoctl rest` nor `exoctl disable` from the supervisor (the stop socket), and raises an alarm.

use std::process::Command;
use std::time::{Duration, Instant};

use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{TestStack, run_bounded};
use ipc_topics::requests::{RequestService, SupervisorStopService};
use ipc_types::{FaultCode, NO_JOINT, RejectReason, SafetyState, alarm_bits};
use service_common::{Client, create_node, iceoryx_config};
use supervisor::PersistedState;
use supervisor::process::{StateFile, boot_id};

/// Runs `exoctl ARGS` against the stack; (exit code, stdout and stderr).
fn exoctl_cmd(s: &TestStack, args: &[&str]) -> (Option<i32>, String) {
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.arg("--config")
        .arg(&s.deployment.config_path)
        .args(args);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(30));
    (code, format!("{stdout}{stderr}"))
}

fn state_file(s: &TestStack) -> StateFile {
    StateFile::of_deployment(&s.deployment.loaded.config.ipc, boot_id())
}

fn fault_of(s: &TestStack) -> Option<FaultCode> {
    s.latest
        .status
        .and_then(|st| FaultCode::try_from(st.fault).ok())
}

/// Kills the supervisor (held down, so it is not restarted at once), lets `tamper` change its
/// files, brings it back, and waits for the restarted one's first status.
fn kill_tamper_restart(s: &mut TestStack, tamper: impl FnOnce(&StateFile)) {
    let old = s.stack.pid("supervisor").expect("supervisor running");
    let old_instance = s.latest.status.map(|st| st.header.instance);
    s.stack.hold_down("supervisor").expect("service");
    s.stack
        .signal("supervisor", ProcessSignal::Kill)
        .expect("SIGKILL");
    // Gone: /proc/<pid> no longer there (reaped by the session) or a zombie.
    let started = Instant::now();
    while std::fs::read_to_string(format!("/proc/{old}/stat"))
        .is_ok_and(|stat| !stat.contains(") Z "))
    {
        assert!(started.elapsed() < Duration::from_secs(10), "still alive");
        std::thread::sleep(Duration::from_millis(10));
    }
    tamper(&state_file(s));
    s.stack.release("supervisor").expect("service");
    s.wait_until("the restarted supervisor's status", |l| {
        l.status
            .is_some_and(|st| Some(st.header.instance) != old_instance && st.header.seq > 50)
    });
}

/// The supervisor that runs now is in Fault `expected` and refuses a plain enable.
fn assert_in_fault_refusing_enable(s: &mut TestStack, expected: FaultCode, when: &str) {
    s.wait_until(&format!("fault {expected} {when}"), |l| {
        l.status.is_some_and(|st| {
            st.safety_state() == Some(SafetyState::Fault) && st.fault == expected.as_u32()
        })
    });
    s.link.deadman(true).expect("dead-man");
    let r = s.link.enable().expect("enable answered");
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::FaultLatched.as_u32()),
        "enable {when}"
    );
    s.wait_plant(0.1);
    assert_eq!(fault_of(s), Some(expected), "{when}");
    assert!(
        s.latest.truth.is_some_and(|t| !t.powered()),
        "power off {when}"
    );
}

#[test]
fn a_rewritten_or_deleted_state_file_after_a_latched_fault_leaves_the_restarted_supervisor_in_fault()
 {
    let mut s = TestStack::start("latch-file", true, &[]);
    s.wait_state(SafetyState::Ready);
    // A latched fault: the e-stop pressed and released again (the fault stays latched).
    s.link.estop(true).expect("e-stop");
    s.wait_state(SafetyState::Fault);
    s.link.estop(false).expect("e-stop released");
    s.wait_plant(0.1);
    assert_eq!(fault_of(&s), Some(FaultCode::EstopPressed));

    // 1. Rewritten by hand to "ready": the checksum fails: state_file_invalid.
    kill_tamper_restart(&mut s, |f| {
        std::fs::write(f.path(), "exo-supervisor-state 2\nstate ready\n").expect("rewrite");
    });
    assert_in_fault_refusing_enable(&mut s, FaultCode::StateFileInvalid, "after a hand edit");

    // 2. Forged: a well-formed "ready" of this boot with its checksum. The file is believed
    // (Off), but the safety relay kept the latch: watchdog_tripped.
    kill_tamper_restart(&mut s, |f| {
        let ready = PersistedState {
            state: SafetyState::Ready,
            fault: FaultCode::None,
            fault_joint: NO_JOINT,
            fault_value: 0.0,
            fault_t_ns: 0,
        };
        let boot = boot_id().expect("this machine's boot id");
        std::fs::write(f.path(), ready.encode(&boot)).expect("forge");
    });
    assert_in_fault_refusing_enable(&mut s, FaultCode::WatchdogTripped, "after a forged file");

    // 3. Deleted (the boot marker stays): state_file_invalid.
    kill_tamper_restart(&mut s, |f| {
        std::fs::remove_file(f.path()).expect("delete");
    });
    assert_in_fault_refusing_enable(&mut s, FaultCode::StateFileInvalid, "after a deletion");
    assert_eq!(s.latest.status.map(|st| st.fault_value), Some(1.0));

    // 4. Deleted with the boot marker: a first start as far as files go; the hardware latch
    // still holds.
    kill_tamper_restart(&mut s, |f| {
        std::fs::remove_file(f.path()).expect("delete");
        std::fs::remove_file(f.marker()).expect("delete the marker");
    });
    assert_in_fault_refusing_enable(
        &mut s,
        FaultCode::WatchdogTripped,
        "after deleting the file and the marker",
    );

    // The operator's way out still works: reset (the reset line clears the latch), enable.
    let started = Instant::now();
    loop {
        let r = s.link.reset().expect("reset answered");
        if r.accepted == 1 {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "reset refused: {}",
            r.reason
        );
        s.wait_plant(0.05);
    }
    s.wait_state(SafetyState::Ready);
    s.wait_plant(0.1);
    s.enable();
    s.wait_until("power on after reset and enable", |l| {
        l.truth.is_some_and(|t| t.powered())
    });
}

#[test]
fn a_process_holding_every_stop_client_keeps_neither_rest_nor_disable_from_the_supervisor() {
    let mut s = TestStack::start("latch-clients", true, &[]);
    s.wait_state(SafetyState::Ready);
    // A local process (this test) takes every client slot of the stop service.
    let iox = iceoryx_config(&s.deployment.loaded.config.ipc).expect("iceoryx2 config");
    let node = create_node("hog", &iox).expect("node");
    let mut hogs = Vec::new();
    for _ in 0..SupervisorStopService::MAX_CLIENTS {
        match Client::<SupervisorStopService>::open_within(&node, Duration::from_millis(100)) {
            Ok(c) => hogs.push(c),
            Err(_) => break,
        }
    }
    // (A stop client of the session itself may hold one slot for a moment.)
    assert!(
        hogs.len() >= SupervisorStopService::MAX_CLIENTS - 1,
        "took {} stop clients",
        hogs.len()
    );
    while hogs.len() < SupervisorStopService::MAX_CLIENTS {
        hogs.push(Client::<SupervisorStopService>::open(&node).expect("the last stop client slot"));
    }
    assert!(
        Client::<SupervisorStopService>::open_within(&node, Duration::from_millis(100)).is_err(),
        "every stop client slot is taken"
    );
    // The supervisor sees it and raises the alarm; exoctl status shows it.
    s.wait_until("the clients-exhausted alarm", |l| {
        l.status
            .is_some_and(|st| st.alarms & alarm_bits::OPERATOR_CLIENTS_EXHAUSTED != 0)
    });
    let (code, text) = exoctl_cmd(&s, &["status"]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("operator_clients_exhausted"), "{text}");

    // rest and disable still reach the supervisor.
    for command in ["rest", "disable"] {
        s.enable();
        s.wait_until("relay closed", |l| {
            l.status.is_some_and(|st| st.relay_closed == 1)
        });
        let (code, text) = exoctl_cmd(&s, &[command]);
        assert_eq!(code, Some(0), "{command}: {text}");
        assert!(text.contains(&format!("{command}: accepted")), "{text}");
        s.wait_state(SafetyState::Ready);
        s.wait_until("power off after the lowering", |l| {
            l.truth.is_some_and(|t| !t.powered())
        });
    }

    // Free again: the alarm clears.
    drop(hogs);
    s.wait_until("the alarm cleared", |l| {
        l.status
            .is_some_and(|st| st.alarms & alarm_bits::OPERATOR_CLIENTS_EXHAUSTED == 0)
    });
}
