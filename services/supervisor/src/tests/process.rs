//! The supervisor process's audit records, configuration reports and state file, without IPC.
use super::*;
use crate::process::{
    Audit, ConfigReports, RequestPath, StateFile, StateKeeper, check_folder, folder_of_deployment,
};
use crate::{PersistedState, RestoredState, ShellFact, StateFileProblem, WatchedTopic};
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

const BOOT: &str = "d2c3ea5f-e635-41a8-8305-9e35c309b08e";
const NEXT_BOOT: &str = "0f1e2d3c-4b5a-6978-8796-a5b4c3d2e1f0";

/// The state file of prefix `exo_` in `dir`, in boot `boot`.
fn file_in(dir: &std::path::Path, boot: &str) -> StateFile {
    StateFile::in_folder(dir, "exo_", Some(boot.to_owned()))
}

fn fault() -> PersistedState {
    PersistedState {
        state: SafetyState::Fault,
        fault: FaultCode::EncoderJump,
        fault_joint: 2,
        fault_value: 1000.0,
        fault_t_ns: 123,
    }
}

fn ready() -> PersistedState {
    PersistedState {
        state: SafetyState::Ready,
        fault: FaultCode::None,
        fault_joint: NO_JOINT,
        fault_value: 0.0,
        fault_t_ns: 0,
    }
}

/// A start as the binary makes it: read, mark the boot, write the state it starts with.
fn start(file: &StateFile, starts_with: &PersistedState) -> RestoredState {
    let restored = file.read();
    file.mark_boot().unwrap();
    file.write(starts_with).unwrap();
    restored
}

#[test]
fn the_state_file_reads_back_what_was_written_in_this_boot_and_a_fault_survives_a_reboot() {
    let dir = temp_dir("rw");
    std::fs::create_dir_all(&dir).unwrap();
    let file = file_in(&dir, BOOT);
    assert_eq!(start(&file, &ready()), RestoredState::FirstStart);
    file.write(&fault()).unwrap();
    assert_eq!(file.read(), RestoredState::Persisted(fault()));
    // Nothing left behind but the file and the marker.
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["exo_supervisor.boot", "exo_supervisor.state"]);
    // The next boot (the marker names the earlier one): the fault is still there.
    let after_reboot = file_in(&dir, NEXT_BOOT);
    assert_eq!(
        start(&after_reboot, &fault()),
        RestoredState::Persisted(fault())
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_deleted_rewritten_or_garbage_state_file_is_never_taken_as_no_fault() {
    let dir = temp_dir("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let file = file_in(&dir, BOOT);
    start(&file, &fault());
    let invalid = |p| RestoredState::Invalid(p);
    // Deleted while a supervisor of this boot ran: not a first start.
    std::fs::remove_file(file.path()).unwrap();
    assert_eq!(file.read(), invalid(StateFileProblem::Missing));
    // Rewritten by hand.
    std::fs::write(file.path(), "exo-supervisor-state 2\nstate ready\n").unwrap();
    assert_eq!(file.read(), invalid(StateFileProblem::Malformed));
    std::fs::write(file.path(), [0xff, 0xfe]).unwrap();
    assert_eq!(file.read(), invalid(StateFileProblem::Malformed));
    // A well-formed file of another boot while this boot's marker is there.
    std::fs::write(file.path(), ready().encode(NEXT_BOOT)).unwrap();
    assert_eq!(file.read(), invalid(StateFileProblem::Inconsistent));
    // A well-formed file of this boot with the marker deleted.
    std::fs::write(file.path(), ready().encode(BOOT)).unwrap();
    assert_eq!(file.read(), RestoredState::Persisted(ready()));
    std::fs::remove_file(file.marker()).unwrap();
    assert_eq!(file.read(), invalid(StateFileProblem::Inconsistent));
    // Not a regular file.
    std::fs::remove_file(file.path()).unwrap();
    std::fs::create_dir(file.path()).unwrap();
    assert_eq!(file.read(), invalid(StateFileProblem::Unreadable));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_symlinked_state_file_is_neither_followed_on_read_nor_written_through() {
    let dir = temp_dir("link");
    std::fs::create_dir_all(&dir).unwrap();
    let file = file_in(&dir, BOOT);
    start(&file, &ready());
    // A valid state elsewhere, linked in place of the file.
    let elsewhere = dir.join("elsewhere");
    std::fs::write(&elsewhere, ready().encode(BOOT)).unwrap();
    std::fs::remove_file(file.path()).unwrap();
    std::os::unix::fs::symlink(&elsewhere, file.path()).unwrap();
    assert_eq!(
        file.read(),
        RestoredState::Invalid(StateFileProblem::Unreadable)
    );
    // A write replaces the link, never its target; a link at the temporary file's name is
    // removed, not followed.
    let target = dir.join("target");
    std::fs::write(&target, "untouched").unwrap();
    std::os::unix::fs::symlink(&target, dir.join("exo_supervisor.state.tmp")).unwrap();
    file.write(&fault()).unwrap();
    assert!(
        !std::fs::symlink_metadata(file.path())
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(
        std::fs::read_to_string(&elsewhere).unwrap(),
        ready().encode(BOOT)
    );
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "untouched");
    assert_eq!(file.read(), RestoredState::Persisted(fault()));
    // A symlinked marker does not count as this boot's.
    let marker_elsewhere = dir.join("marker-elsewhere");
    std::fs::rename(file.marker(), &marker_elsewhere).unwrap();
    std::os::unix::fs::symlink(&marker_elsewhere, file.marker()).unwrap();
    std::fs::remove_file(file.path()).unwrap();
    assert_eq!(
        file.read(),
        RestoredState::Invalid(StateFileProblem::Missing),
        "an unreadable marker is no first start"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_folder_that_could_redirect_the_files_is_refused_naming_it() {
    use std::os::unix::fs::PermissionsExt;
    let uid = crate::process::effective_uid().unwrap();
    let dir = temp_dir("folder");
    // Missing: created, owner only.
    check_folder(&dir, uid).unwrap();
    let mode = std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o700);
    let shown = dir.display().to_string();
    for (mode, what) in [(0o777, "0777"), (0o720, "0720"), (0o702, "0702")] {
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode)).unwrap();
        let e = check_folder(&dir, uid).unwrap_err();
        assert!(e.contains(&shown) && e.contains(what), "{e}");
    }
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o750)).unwrap();
    check_folder(&dir, uid).unwrap();
    // Another user's folder.
    let e = check_folder(&dir, uid + 1).unwrap_err();
    assert!(e.contains(&shown) && e.contains("owned by uid"), "{e}");
    // A symlink to a good folder.
    let link = temp_dir("folder-link");
    std::os::unix::fs::symlink(&dir, &link).unwrap();
    let e = check_folder(&link, uid).unwrap_err();
    assert!(e.contains("symlink"), "{e}");
    // Not a directory.
    let plain = dir.join("plain");
    std::fs::write(&plain, "").unwrap();
    assert!(
        check_folder(&plain, uid)
            .unwrap_err()
            .contains("not a directory")
    );
    std::fs::remove_file(&link).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_deployments_folder_is_the_supervisors_own_inside_its_root_path() {
    let ipc = exo_config::IpcConfig {
        root_path: PathBuf::from("/dev/shm/exo/"),
        ..exo_config::IpcConfig::default()
    };
    let own = PathBuf::from(format!("/dev/shm/exo/{}supervisor", ipc.prefix));
    assert_eq!(folder_of_deployment(&ipc), own);
    let file = StateFile::of_deployment(&ipc, Some(BOOT.into()));
    assert_eq!(
        file.path(),
        own.join(format!("{}supervisor.state", ipc.prefix))
    );
}

#[test]
fn a_state_that_cannot_be_written_refuses_enable_and_is_recorded() {
    let dir = temp_dir("fail");
    std::fs::create_dir_all(&dir).unwrap();
    // A directory where the file should be: the rename over it fails.
    let file = file_in(&dir, BOOT);
    std::fs::create_dir_all(file.path().join("in-the-way")).unwrap();
    let (events, cycles) = (Kept::default(), Kept::default());
    let mut audit = Audit::new(&events, &cycles, 1);
    let mut rig = Rig::new();
    let mut keeper = StateKeeper::new(file, rig.sup.persisted());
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
