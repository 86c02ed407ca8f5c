//! What the supervisor's process keeps around its core, over the `cycle` port traits and the
//! file system, with no IPC of its own: the audit records it publishes (every handled request,
//! every fact it observed, every step and which samples it judged, every transition), the
//! newest configuration report of every service, and the state file. The binary
//! (`services/processes/src/bin/supervisor.rs`) opens the ports and wires these to them.

use std::path::{Path, PathBuf};

use cycle::TxPort;
use ipc_types::events::{EventStamp, OperatorEvent, SupervisorCycle};
use ipc_types::requests::{OperatorRequest, OperatorResponse};
use ipc_types::service_info::ServiceInfo;
use ipc_types::{Header, ServiceId};

use crate::{
    PersistedState, RestoredState, ShellFact, StateFileContent, Supervisor, SupervisorOutputs,
};

/// The service a request came over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RequestPath {
    /// The operator service (enable, disable, rest, reset).
    Operator,
    /// The stop service or the stop socket ([`StopSocket`]): disable and rest only, recorded
    /// alike (replay hands both to [`Supervisor::handle_stop_request`]).
    Stop,
}

/// What the recorder and `exoctl replay` need beyond the status: every handled request, every
/// fact that changed what the core knows, every transition, and which samples each step
/// judged. Published after the status and outputs and never waited for; a record that cannot
/// be sent is no reason to stop the safety process (the recorder sees its missing seq as a
/// gap).
pub struct Audit<'a> {
    events: &'a dyn TxPort<OperatorEvent>,
    cycles: &'a dyn TxPort<SupervisorCycle>,
    stamp: EventStamp,
    instance: u64,
    /// Requests handled since the last step.
    requests: u32,
}

impl std::fmt::Debug for Audit<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Audit")
            .field("instance", &self.instance)
            .field("requests", &self.requests)
            .finish_non_exhaustive()
    }
}

impl<'a> Audit<'a> {
    /// The audit of supervisor `instance`, publishing events and step records on these ports.
    pub fn new(
        events: &'a dyn TxPort<OperatorEvent>,
        cycles: &'a dyn TxPort<SupervisorCycle>,
        instance: u64,
    ) -> Self {
        Self {
            events,
            cycles,
            stamp: EventStamp::new(instance),
            instance,
            requests: 0,
        }
    }

    /// Hands `req` to `core` (over `path`) at cycle time `t_ns` and records it with its answer.
    pub fn request(
        &mut self,
        core: &mut Supervisor,
        req: &OperatorRequest,
        t_ns: u64,
        path: RequestPath,
    ) -> OperatorResponse {
        let (resp, event) = match path {
            RequestPath::Operator => {
                let resp = core.handle_request(req, t_ns);
                (
                    resp,
                    OperatorEvent::operator_request(req, &resp, t_ns, core.next_step_seq()),
                )
            }
            RequestPath::Stop => {
                let resp = core.handle_stop_request(req, t_ns);
                (
                    resp,
                    OperatorEvent::operator_stop_request(req, &resp, t_ns, core.next_step_seq()),
                )
            }
        };
        let _ = self.events.send(&self.stamp.stamp(event));
        self.requests += 1;
        resp
    }

    /// Hands `fact` to `core` and records it if it changed what the core knows; true then.
    /// The record names the step it comes before and the last step's time, as the core has
    /// them (a fact observed after a step, such as a failed state write, comes before the
    /// next one).
    pub fn observe(&mut self, core: &mut Supervisor, fact: &ShellFact) -> bool {
        if !core.observe(fact) {
            return false;
        }
        let event = OperatorEvent::supervisor_input(
            fact.to_input(),
            core.last_step_t_ns(),
            core.next_step_seq(),
        );
        let _ = self.events.send(&self.stamp.stamp(event));
        true
    }

    /// Records the step that produced `out` at `now_ns` from the samples with these headers
    /// (raw, estimate, command, recorder), and its transition.
    pub fn step(&mut self, out: &SupervisorOutputs, now_ns: u64, inputs: [Option<&Header>; 4]) {
        let seq = out.status.header.seq;
        let cycle = SupervisorCycle::new(seq, now_ns, self.instance, inputs, self.requests);
        let _ = self.cycles.send(&cycle);
        if let Some(t) = &out.transition {
            let _ = self.events.send(&self.stamp.stamp(t.event(now_ns, seq)));
        }
        self.requests = 0;
    }
}

/// The newest [`ServiceInfo`] of every service but the supervisor itself (by publication
/// time), from which the process tells the core what configuration each live service runs.
#[derive(Debug, Clone, Default)]
pub struct ConfigReports {
    newest: Vec<ServiceInfo>,
}

impl ConfigReports {
    /// Takes a report (an older one than what is known of its service is ignored; the
    /// supervisor's own is not a report about another service).
    pub fn take(&mut self, info: &ServiceInfo) {
        if info.service == ServiceId::Supervisor.as_u32() || info.service_id().is_none() {
            return;
        }
        match self.newest.iter_mut().find(|n| n.service == info.service) {
            Some(n) if n.header.t_ns <= info.header.t_ns => *n = *info,
            Some(_) => {}
            None => self.newest.push(*info),
        }
    }

    /// Forgets the reports whose process `is_live` says is gone (a killed service's last word
    /// is no reason to refuse forever).
    pub fn retain_live(&mut self, is_live: impl Fn(&ServiceInfo) -> bool) {
        self.newest.retain(is_live);
    }

    /// The newest report of `service`.
    pub fn of(&self, service: ServiceId) -> Option<&ServiceInfo> {
        self.newest.iter().find(|n| n.service == service.as_u32())
    }

    /// One [`ShellFact::ConfigurationReport`] per service but the supervisor: what it reports
    /// now, or none.
    pub fn facts(&self) -> impl Iterator<Item = ShellFact> + '_ {
        ServiceId::ALL
            .iter()
            .copied()
            .filter(|s| *s != ServiceId::Supervisor)
            .map(|service| ShellFact::ConfigurationReport {
                service,
                hash: self.of(service).map(|i| i.config_hash),
            })
    }
}

/// The boot id to use when the kernel's cannot be read: no file written with it is ever of
/// "this boot", so every later start judges its state file untrusted (Fault).
const UNKNOWN_BOOT: &str = "00000000-0000-0000-0000-000000000000";

/// The largest state file or boot marker read (both are a few lines).
const MAX_FILE_BYTES: u64 = 4096;

/// This boot's id (`/proc/sys/kernel/random/boot_id`), None if it cannot be read or is not one.
pub fn boot_id() -> Option<String> {
    let text = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").ok()?;
    let id = text.trim();
    crate::persist::valid_boot_id(id).then(|| id.to_owned())
}

/// The process's effective user id (from `/proc/self/status`: std has no call for it, and this
/// crate uses no `libc`).
pub fn effective_uid() -> std::io::Result<u32> {
    let status = std::fs::read_to_string("/proc/self/status")?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|ids| ids.split_whitespace().nth(1))
        .and_then(|euid| euid.parse().ok())
        .ok_or_else(|| std::io::Error::other("no effective uid in /proc/self/status"))
}

/// Checks the folder the supervisor keeps its state file, boot marker and stop socket in:
/// created (mode 0700) if missing; refused, naming the path and what is wrong, unless it is a
/// directory itself (not a symlink to one), owned by `uid` and not writable by group or others
/// (who could otherwise replace the files, or the folder's entries, under the supervisor).
pub fn check_folder(dir: &Path, uid: u32) -> Result<(), String> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let meta = match std::fs::symlink_metadata(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            // The parent is the deployment's shared iceoryx2 root (every service's user and
            // the operator's reach it): created as the other services create it; only the
            // supervisor's own folder is 0700.
            if let Some(parent) = dir.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| format!("{}: cannot be created: {e}", parent.display()))?;
            }
            std::fs::DirBuilder::new()
                .mode(0o700)
                .create(dir)
                .map_err(|e| format!("{}: cannot be created: {e}", dir.display()))?;
            std::fs::symlink_metadata(dir)
                .map_err(|e| format!("{}: cannot be read: {e}", dir.display()))?
        }
        Err(e) => return Err(format!("{}: cannot be read: {e}", dir.display())),
        Ok(meta) => meta,
    };
    if meta.file_type().is_symlink() {
        return Err(format!(
            "{}: is a symlink; the supervisor's folder must be a directory itself",
            dir.display()
        ));
    }
    if !meta.is_dir() {
        return Err(format!("{}: is not a directory", dir.display()));
    }
    if meta.uid() != uid {
        return Err(format!(
            "{}: owned by uid {}, not by the supervisor's user (uid {uid})",
            dir.display(),
            meta.uid()
        ));
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Err(format!(
            "{}: mode {mode:04o} lets group or others write in it; allowed: no group or other \
             write permission (e.g. 0700 or 0750)",
            dir.display()
        ));
    }
    Ok(())
}

/// The supervisor's folder of a deployment: its own folder `<prefix>supervisor` inside
/// iceoryx2's root path (`ipc.root_path`), which every service's user shares and so may be
/// group-writable; the supervisor's folder is checked to be its own (`check_folder`).
pub fn folder_of_deployment(ipc: &exo_config::IpcConfig) -> PathBuf {
    // Without a trailing slash: a symlink at its end must be seen, not followed.
    let root: PathBuf = ipc.root_path.components().collect();
    root.join(format!("{}supervisor", ipc.prefix))
}

/// What is at `path`, read without following a symlink: a symlink, a device or anything else
/// that is not a regular file is unreadable; so is a file swapped between look and open.
fn read_no_follow(path: &Path) -> StateFileContent {
    use std::io::Read;
    use std::os::unix::fs::MetadataExt;
    let link = match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return StateFileContent::Missing,
        Err(_) => return StateFileContent::Unreadable,
        Ok(m) => m,
    };
    if !link.file_type().is_file() {
        return StateFileContent::Unreadable;
    }
    let Ok(file) = std::fs::File::open(path) else {
        return StateFileContent::Unreadable;
    };
    match file.metadata() {
        Ok(m) if m.dev() == link.dev() && m.ino() == link.ino() => {}
        _ => return StateFileContent::Unreadable,
    }
    let mut bytes = Vec::new();
    match file.take(MAX_FILE_BYTES).read_to_end(&mut bytes) {
        Ok(_) => StateFileContent::Bytes(bytes),
        Err(_) => StateFileContent::Unreadable,
    }
}

/// Replaces `path` by `text` so that a kill at any moment leaves the old or the new text,
/// never a partial one, and no symlink redirects it: a fresh temporary file in the same folder
/// (created exclusively: `O_CREAT | O_EXCL` never follows a symlink; a stale one is removed
/// first), written and fsynced, renamed over `path` (a rename replaces a symlink there, never
/// its target), and the folder fsynced.
fn replace_file(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    match std::fs::remove_file(&tmp) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
        _ => {}
    }
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)?;
    file.write_all(text.as_bytes())?;
    file.sync_all()?;
    drop(file);
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent() {
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
}

/// The supervisor's state file and boot marker: in the deployment's runtime directory
/// (iceoryx2's root path, whose folder [`check_folder`] vouches for), one each per deployment
/// prefix. The state file records the boot it was written in (see the `persist` module's
/// documentation for how a start judges them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StateFile {
    path: PathBuf,
    marker: PathBuf,
    /// This boot's id (None: unknown).
    boot_id: Option<String>,
}

impl StateFile {
    /// The state file of the deployment whose iceoryx2 settings are `ipc`, in boot `boot_id`.
    pub fn of_deployment(ipc: &exo_config::IpcConfig, boot_id: Option<String>) -> Self {
        Self::in_folder(&folder_of_deployment(ipc), &ipc.prefix, boot_id)
    }

    /// The state file of prefix `prefix` in `dir`, in boot `boot_id`.
    pub fn in_folder(dir: &Path, prefix: &str, boot_id: Option<String>) -> Self {
        Self {
            path: dir.join(format!("{prefix}supervisor.state")),
            marker: dir.join(format!("{prefix}supervisor.boot")),
            boot_id,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The boot marker's path.
    pub fn marker(&self) -> &Path {
        &self.marker
    }

    /// True if a supervisor already ran in this boot (its marker names this boot), or this
    /// boot is unknown.
    fn ran_this_boot(&self) -> bool {
        let Some(boot) = &self.boot_id else {
            return true;
        };
        match read_no_follow(&self.marker) {
            StateFileContent::Missing => false,
            StateFileContent::Bytes(bytes) => std::str::from_utf8(&bytes)
                .ok()
                .and_then(crate::persist::parse_boot_marker)
                .is_none_or(|id| id == boot),
            // Something there that is not a marker of another boot: not a first start.
            StateFileContent::Unreadable => true,
        }
    }

    /// What the previous supervisor left: nothing on the first start after boot, its state,
    /// or a state file that cannot be trusted (never taken as "no fault").
    pub fn read(&self) -> RestoredState {
        crate::persist::judge(
            &read_no_follow(&self.path),
            self.boot_id.as_deref(),
            self.ran_this_boot(),
        )
    }

    /// Marks this boot as one in which a supervisor ran (after [`Self::read`], before the
    /// first [`Self::write`]): from now on a missing state file means Fault.
    pub fn mark_boot(&self) -> std::io::Result<()> {
        let boot = self.boot_id.as_deref().unwrap_or(UNKNOWN_BOOT);
        replace_file(&self.marker, &crate::persist::encode_boot_marker(boot))
    }

    /// Writes the state, bound to this boot ([`replace_file`]: a kill at any moment leaves the
    /// old or the new state). On tmpfs (the runtime directory) the fsyncs cost no disk wait.
    pub fn write(&self, state: &PersistedState) -> std::io::Result<()> {
        let boot = self.boot_id.as_deref().unwrap_or(UNKNOWN_BOOT);
        replace_file(&self.path, &state.encode(boot))
    }
}

/// Stop datagrams the supervisor takes from its stop socket per cycle, at most: each is one
/// non-blocking receive, a core call and one non-blocking send, so the cycle's budget bounds
/// them; more wait for the next cycle in the socket's queue.
pub const STOP_DATAGRAMS_PER_CYCLE: usize = 4;

/// The stop socket's path in a deployment: beside the state file in the supervisor's folder.
pub fn stop_socket_of_deployment(ipc: &exo_config::IpcConfig) -> PathBuf {
    folder_of_deployment(ipc).join(format!("{}supervisor.stop", ipc.prefix))
}

/// The supervisor's stop socket: a Unix datagram socket (mode 0600, in the folder
/// [`check_folder`] vouches for) taking stop requests only
/// ([`Supervisor::handle_stop_request`]), one datagram each
/// (`ipc_types::requests::stop_datagram`), answered to the sender's address. It has no client
/// slots: however many processes hold the iceoryx2 services' clients, a stop still arrives.
#[derive(Debug)]
pub struct StopSocket {
    socket: std::os::unix::net::UnixDatagram,
    path: PathBuf,
}

impl StopSocket {
    /// Binds the socket at `path`: a socket left there by a killed supervisor is replaced
    /// (only the deployment's one supervisor gets here: its ports are open), anything else
    /// there is refused.
    pub fn bind(path: &Path) -> std::io::Result<StopSocket> {
        use std::os::unix::fs::{FileTypeExt, PermissionsExt};
        match std::fs::symlink_metadata(path) {
            Ok(m) if m.file_type().is_socket() => std::fs::remove_file(path)?,
            Ok(_) => {
                return Err(std::io::Error::other(format!(
                    "{}: exists and is not a socket",
                    path.display()
                )));
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let socket = std::os::unix::net::UnixDatagram::bind(path)?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))?;
        socket.set_nonblocking(true)?;
        Ok(StopSocket {
            socket,
            path: path.to_owned(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Answers up to [`STOP_DATAGRAMS_PER_CYCLE`] pending stop datagrams with `f`; one that is
    /// not a stop datagram is dropped unanswered (it never reaches `f`). Returns how many
    /// requests were handled.
    pub fn serve(
        &self,
        mut f: impl FnMut(&OperatorRequest) -> OperatorResponse,
    ) -> std::io::Result<usize> {
        use ipc_types::requests::stop_datagram;
        let mut handled = 0;
        let mut buf = [0u8; 64];
        for _ in 0..STOP_DATAGRAMS_PER_CYCLE {
            let (n, from) = match self.socket.recv_from(&mut buf) {
                Ok(got) => got,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => return Err(e),
            };
            let Some(req) = buf.get(..n).and_then(stop_datagram::decode_request) else {
                continue;
            };
            let resp = f(&req);
            handled += 1;
            // A sender without an address, or one that is gone or full, gets no answer; its
            // stop was applied all the same.
            if let Some(to) = from.as_pathname() {
                let _ = self
                    .socket
                    .send_to(&stop_datagram::encode_response(&resp), to);
            }
        }
        Ok(handled)
    }
}

/// Keeps the state file equal to what the outputs show: after each step, before any output
/// shows it, a changed state is written (only on a change, never every cycle). A write that
/// fails is a fact for the core ([`ShellFact::StateWrite`]).
#[derive(Debug)]
pub struct StateKeeper {
    file: StateFile,
    /// What the state file says now.
    persisted: PersistedState,
}

impl StateKeeper {
    /// Keeps `file`, which says `persisted` now.
    pub fn new(file: StateFile, persisted: PersistedState) -> Self {
        Self { file, persisted }
    }

    pub fn file(&self) -> &StateFile {
        &self.file
    }

    /// Writes `core`'s state if it changed; a failure goes to the core through `audit` and
    /// is returned for the log.
    pub fn after_step(
        &mut self,
        core: &mut Supervisor,
        audit: &mut Audit<'_>,
    ) -> Result<(), std::io::Error> {
        let now = core.persisted();
        if now == self.persisted {
            return Ok(());
        }
        self.persisted = now;
        let written = self.file.write(&now);
        audit.observe(
            core,
            &ShellFact::StateWrite {
                ok: written.is_ok(),
            },
        );
        written
    }
}

/// What the previous supervisor left, for the log.
pub fn describe(restored: &RestoredState) -> String {
    match restored {
        RestoredState::FirstStart => "no previous state (first start after boot)".into(),
        RestoredState::Invalid(problem) => {
            format!("state file {}: starting in fault", problem.text())
        }
        RestoredState::Persisted(p) if p.fault != ipc_types::FaultCode::None => {
            format!("previous state {} (fault {})", p.state, p.fault)
        }
        RestoredState::Persisted(p) => format!("previous state {}", p.state),
    }
}
