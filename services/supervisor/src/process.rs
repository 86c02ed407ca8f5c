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

use crate::{PersistedState, RestoredState, ShellFact, Supervisor, SupervisorOutputs};

/// The service a request came over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RequestPath {
    /// The operator service (enable, disable, rest, reset).
    Operator,
    /// The stop service (disable only).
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

/// The supervisor's state file: in the deployment's runtime directory (iceoryx2's root path,
/// on tmpfs), one per deployment prefix. Like the robot's watchdog latch after a power cycle,
/// it is gone after a reboot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StateFile {
    path: PathBuf,
}

impl StateFile {
    /// The state file of the deployment whose iceoryx2 settings are `ipc`.
    pub fn of_deployment(ipc: &exo_config::IpcConfig) -> Self {
        Self::at(
            ipc.root_path
                .join(format!("{}supervisor.state", ipc.prefix)),
        )
    }

    /// A state file at `path`.
    pub fn at(path: PathBuf) -> Self {
        Self { path }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the previous supervisor left: nothing (first start), its state, or something that
    /// cannot be read (never taken as "no fault").
    pub fn read(&self) -> RestoredState {
        match std::fs::read(&self.path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => RestoredState::FirstStart,
            Err(_) => RestoredState::Unreadable,
            Ok(bytes) => std::str::from_utf8(&bytes)
                .ok()
                .and_then(PersistedState::parse)
                .map_or(RestoredState::Unreadable, RestoredState::Persisted),
        }
    }

    /// Writes the state to a temporary file and renames it over the state file, so that a
    /// kill at any moment leaves either the old or the new state, never a partial one. No
    /// fsync: the file lives on tmpfs, and a cycle must not wait for a disk.
    pub fn write(&self, state: &PersistedState) -> std::io::Result<()> {
        if let Some(dir) = self.path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let mut tmp = self.path.as_os_str().to_owned();
        tmp.push(".tmp");
        std::fs::write(&tmp, state.encode())?;
        std::fs::rename(&tmp, &self.path)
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
        RestoredState::FirstStart => "no previous state (first start)".into(),
        RestoredState::Unreadable => "previous state unreadable: starting in fault".into(),
        RestoredState::Persisted(p) if p.fault != ipc_types::FaultCode::None => {
            format!("previous state {} (fault {})", p.state, p.fault)
        }
        RestoredState::Persisted(p) => format!("previous state {}", p.state),
    }
}
