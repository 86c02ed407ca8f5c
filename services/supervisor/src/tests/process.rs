//! The supervisor process's audit records, configuration reports and state file, without IPC.
use super::*;
use crate::process::{Audit, ConfigReports, RequestPath, StateFile, StateKeeper};
use crate::{PersistedState, ShellFact, WatchedTopic};
use ::cycle::TxPort;
use ipc_types::ServiceId;
use ipc_types::events::OperatorEvent;
use ipc_types::events::{event_kind, supervisor_input_kind};
use ipc_types::requests::operator_kind;
use ipc_types::service_info::ServiceInfo;
use std::cell::RefCell;
use std::path::PathBuf;

/// A port that keeps what was sent.
#[derive(Default)]
struct Kept<T>(RefCell<Vec<T>>);

impl<T: Copy> TxPort<T> for Kept<T> {
    fn send(&self, value: &T) -> anyhow::Result<()> {
        self.0.borrow_mut().push(*value);
        Ok(())
    }
}

fn info(service: ServiceId, t_ns: u64, hash: u8) -> ServiceInfo {
    let mut i = ServiceInfo::zeroed();
    i.service = service.as_u32();
    i.header.t_ns = t_ns;
    i.config_hash = [hash; 16];
    i
}

#[test]
fn every_request_fact_and_step_is_recorded_in_the_order_the_core_saw_them() {
    let (events, cycles) = (Kept::default(), Kept::default());
    let mut audit = Audit::new(&events, &cycles, 0xabc);
    let mut rig = Rig::new();
    rig.start();
    let out = rig.cycle();
    audit.step(&out, rig.t, [None; 4]);
    let own = ShellFact::ConfigurationReport {
        service: ServiceId::Supervisor,
        hash: Some([1; 16]),
    };
    assert!(audit.observe(&mut rig.sup, &own));
    assert!(!audit.observe(&mut rig.sup, &own), "no change, no record");
    let foreign = ShellFact::ForeignPublisher {
        topic: WatchedTopic::Raw,
        pid: Some(31337),
    };
    assert!(audit.observe(&mut rig.sup, &foreign));
    let resp = audit.request(
        &mut rig.sup,
        &OperatorRequest {
            kind: operator_kind::ENABLE,
            _reserved: 0,
        },
        rig.t,
        RequestPath::Operator,
    );
    assert_eq!(resp.reason, RejectReason::ForeignPublisher.as_u32());
    let out = rig.cycle();
    assert_eq!(out.status.fault, FaultCode::ForeignPublisher.as_u32());
    audit.step(&out, rig.t, [None; 4]);

    let events = events.0.borrow();
    let kinds: Vec<u32> = events.iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds,
        [
            event_kind::SUPERVISOR_INPUT,
            event_kind::SUPERVISOR_INPUT,
            event_kind::OPERATOR_REQUEST,
            event_kind::TRANSITION
        ]
    );
    let seqs: Vec<u64> = events.iter().map(|e| e.header.seq).collect();
    assert_eq!(seqs, [0, 1, 2, 3]);
    let fact = events[1].as_supervisor_input().unwrap();
    assert_eq!(fact.kind, supervisor_input_kind::FOREIGN_PUBLISHER);
    assert_eq!(ShellFact::from_input(&fact), Some(foreign));
    // Facts and requests between two steps name the next step.
    let first_step = cycles.0.borrow()[0].header.seq;
    assert!(
        events[..3]
            .iter()
            .all(|e| e.header.source_seq == first_step + 1)
    );
    assert_eq!(cycles.0.borrow()[1].requests, 1);
}

#[test]
fn configuration_reports_keep_the_newest_of_each_live_service_but_the_supervisor() {
    let mut reports = ConfigReports::default();
    reports.take(&info(ServiceId::Supervisor, 5, 9));
    reports.take(&info(ServiceId::Io, 10, 1));
    reports.take(&info(ServiceId::Io, 5, 2));
    reports.take(&info(ServiceId::Controller, 7, 3));
    let facts: Vec<ShellFact> = reports.facts().collect();
    assert_eq!(facts.len(), ServiceId::ALL.len() - 1);
    let hash_of = |facts: &[ShellFact], s: ServiceId| {
        facts.iter().find_map(|f| match f {
            ShellFact::ConfigurationReport { service, hash } if *service == s => Some(*hash),
            _ => None,
        })
    };
    assert_eq!(
        hash_of(&facts, ServiceId::Io),
        Some(Some([1; 16])),
        "newest kept"
    );
    assert_eq!(hash_of(&facts, ServiceId::Estimator), Some(None));
    assert_eq!(hash_of(&facts, ServiceId::Supervisor), None);
    reports.retain_live(|i| i.service != ServiceId::Controller.as_u32());
    let facts: Vec<ShellFact> = reports.facts().collect();
    assert_eq!(hash_of(&facts, ServiceId::Controller), Some(None), "gone");
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("exo-sup-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn the_state_file_reads_back_what_was_written_and_never_reads_garbage_as_no_fault() {
    let dir = temp_dir("rw");
    let file = StateFile::at(dir.join("sub").join("exo_supervisor.state"));
    assert_eq!(file.read(), RestoredState::FirstStart);
    let state = PersistedState {
        state: SafetyState::Fault,
        fault: FaultCode::EncoderJump,
        fault_joint: 2,
        fault_value: 1000.0,
        fault_t_ns: 123,
    };
    file.write(&state).unwrap();
    assert_eq!(file.read(), RestoredState::Persisted(state));
    std::fs::write(file.path(), b"state = enabled\ngarbage").unwrap();
    assert_eq!(file.read(), RestoredState::Unreadable);
    std::fs::write(file.path(), [0xff, 0xfe]).unwrap();
    assert_eq!(file.read(), RestoredState::Unreadable);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_state_that_cannot_be_written_refuses_enable_and_is_recorded() {
    let dir = temp_dir("fail");
    std::fs::create_dir_all(&dir).unwrap();
    // A directory where the file should be: the rename over it fails.
    let path = dir.join("exo_supervisor.state");
    std::fs::create_dir_all(path.join("in-the-way")).unwrap();
    let (events, cycles) = (Kept::default(), Kept::default());
    let mut audit = Audit::new(&events, &cycles, 1);
    let mut rig = Rig::new();
    let mut keeper = StateKeeper::new(StateFile::at(path), rig.sup.persisted());
    assert!(
        keeper.after_step(&mut rig.sup, &mut audit).is_ok(),
        "unchanged"
    );
    rig.start();
    assert_eq!(rig.state(), SafetyState::Ready);
    assert!(keeper.after_step(&mut rig.sup, &mut audit).is_err());
    let recorded: Vec<_> = events
        .0
        .borrow()
        .iter()
        .filter_map(OperatorEvent::as_supervisor_input)
        .collect();
    assert_eq!(recorded.len(), 1);
    assert_eq!(recorded[0].kind, supervisor_input_kind::STATE_WRITE);
    assert!(!recorded[0].present);
    rig.buttons |= ipc_types::input_bits::DEADMAN_HELD;
    rig.cycle();
    let r = rig.request(operator_kind::ENABLE);
    assert_eq!(r.reason, RejectReason::ServicesNotReady.as_u32());
    std::fs::remove_dir_all(&dir).unwrap();
}
