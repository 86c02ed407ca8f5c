//! supervisor process: the one safety process. Owns the relay command and the watchdog pulse
//! line; evaluates every check once per cycle of the time base. Its cycle is
//! `supervisor::cycle`; this file wires it to iceoryx2 and keeps what only a process has: the
//! request servers, the state file, the audit records and the configuration check.

use ipc_topics::StackService;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use iceoryx2::node::Node;
use ipc_topics::events::{OperatorEventTopic, SupervisorCycleTopic};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::requests::{OperatorService, SupervisorStopService};
use ipc_topics::service_info::ServiceInfoTopic;
use ipc_topics::tamper::TamperSupervisorService;
use ipc_topics::topics::Topic;
use ipc_topics::topics::{
    CONTROL_BUFFER, ClockTopic, CommandTopic, EstimateTopic, RECORDER_BUFFER, RawTopic,
    SafetyOutputsTopic, SafetyStatusTopic,
};
use ipc_types::events::{EventStamp, OperatorEvent, SupervisorCycle};
use ipc_types::requests::operator_kind;
use ipc_types::service_info::ServiceInfo;
use ipc_types::{SafetyOutputs, SafetyStatus, ServiceId};
use service_common::identity::ForeignProcess;
use service_common::shell::ServiceShell;
use service_common::tamper::Tamper;
use service_common::{MonotonicClock, Presence, Receiver, Sender, Server, log};
use supervisor::cycle::{SupervisorPorts, SupervisorShell};
use supervisor::{PersistedState, RestoredState, Supervisor};

const NAME: &str = "supervisor";

fn main() {
    service_common::run_service(NAME, run)
}

type Tampers = Tamper<TamperSupervisorService, SafetyStatus, SafetyOutputs>;

fn run(loaded: &exo_config::LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config;
    // In simulation the plant's clock is the time base (plant time in lockstep); a production
    // supervisor runs on its own absolute-deadline timer instead.
    let clock_rx = Receiver::<ClockTopic>::open(node, CONTROL_BUFFER)?;
    let raw_rx = Receiver::<RawTopic>::open(node, CONTROL_BUFFER)?;
    let estimate_rx = Receiver::<EstimateTopic>::open(node, CONTROL_BUFFER)?;
    // Woken after io: the supervisor's step (priority above the controller's) would otherwise
    // run between the controller's send and io's output, on the critical path.
    let command_rx = Receiver::<CommandTopic>::open_follower(node, CONTROL_BUFFER)?;
    // The recorder's heartbeat, for the recording policy (alarm; enable refused with the policy
    // on); never a reason to stop an enabled robot.
    let recorder_rx = Receiver::<RecorderStatusTopic>::open(node, CONTROL_BUFFER)?;
    // What every service reports about itself, for the configuration check (enable refused
    // while a service runs with other files); never read on the cycle's path.
    let configs = ConfigWatch {
        rx: Receiver::<ServiceInfoTopic>::open(node, RECORDER_BUFFER)?,
        own: service_common::own_config_hash(),
        iox: node.config().clone(),
        newest: Vec::new(),
    };
    let status_tx = Sender::<SafetyStatusTopic>::open(node)?;
    let outputs_tx = Sender::<SafetyOutputsTopic>::open(node)?;
    let requests = Server::<OperatorService>::open(node)?;
    // Disable only, apart from the operator service: its clients exist only for one stop, so
    // clients hogging the operator service can never lock a stop out.
    let stop_requests = Server::<SupervisorStopService>::open(node)?;
    let events_tx = Sender::<OperatorEventTopic>::open(node)?;
    let cycle_tx = Sender::<SupervisorCycleTopic>::open(node)?;
    let tamper = Tampers::open(node, cfg.sim.fault_injection, loaded.robot.dof(), 2)?;

    let period_ns = cfg.cycle.period_ns();
    let deadline =
        service_common::input_deadline(cfg, supervisor::cycle::input_deadline(period_ns));
    let instance = service_common::instance_id();
    // Only now, with every port open (a second supervisor has been refused above), is this the
    // deployment's supervisor: read what the previous one left, and persist at once (a state
    // file that cannot be written is no way to run).
    let state_path = state_file(&cfg.ipc);
    let restored = read_state(&state_path);
    log(
        NAME,
        format!("{}: {}", state_path.display(), describe(&restored)),
    );
    let mut core = Supervisor::for_deployment(cfg, &loaded.robot, instance, &restored);
    let persisted = core.persisted();
    write_state(&state_path, &persisted)
        .with_context(|| format!("writing the supervisor state {}", state_path.display()))?;
    let mut shell = Shell {
        common: ServiceShell::new(NAME, Presence::announce(NAME, node)?, &tamper),
        tamper: &tamper,
        requests,
        stop_requests,
        configs,
        audit: Audit {
            events_tx,
            cycle_tx,
            stamp: EventStamp::new(instance),
            instance,
            next_step: 0,
            requests: 0,
        },
        state_path,
        persisted,
        fast_pulse_level: 0,
        clock_rx: &clock_rx,
        raw_rx: &raw_rx,
        estimate_rx: &estimate_rx,
        command_rx: &command_rx,
    };
    log(NAME, format!("running, state {}", core.state()));
    let status = tamper.primary(&status_tx);
    let outputs = tamper.secondary(&outputs_tx);
    let ports = SupervisorPorts {
        clock: &clock_rx,
        raw: &raw_rx,
        estimate: &estimate_rx,
        command: &command_rx,
        recorder: &recorder_rx,
        status: &status,
        outputs: &outputs,
    };
    supervisor::cycle::run(
        &mut core,
        ports,
        deadline,
        period_ns,
        &MonotonicClock,
        &mut shell,
    )
}

/// The supervisor's shell: the common one, the operator's and the stop requests, the
/// configuration check, the audit records, the persisted state, and the identity of the
/// inputs' publishers.
struct Shell<'a> {
    common: ServiceShell<'a, TamperSupervisorService, SafetyStatus, SafetyOutputs>,
    tamper: &'a Tampers,
    requests: Server<OperatorService>,
    stop_requests: Server<SupervisorStopService>,
    configs: ConfigWatch,
    audit: Audit,
    state_path: PathBuf,
    /// What the state file says now.
    persisted: PersistedState,
    fast_pulse_level: u32,
    clock_rx: &'a Receiver<ClockTopic>,
    raw_rx: &'a Receiver<RawTopic>,
    estimate_rx: &'a Receiver<EstimateTopic>,
    command_rx: &'a Receiver<CommandTopic>,
}

service_common::delegate_shell!(Shell<'_>, common);

impl SupervisorShell for Shell<'_> {
    fn serve_requests(&mut self, core: &mut Supervisor, t_ns: u64) -> Result<()> {
        let audit = &mut self.audit;
        self.stop_requests
            .serve(|req| audit.request(core, req, t_ns, RequestPath::Stop))?;
        let configs = &mut self.configs;
        self.requests.serve(|req| {
            configs.before_request(core, req);
            audit.request(core, req, t_ns, RequestPath::Operator)
        })?;
        Ok(())
    }

    fn judge_inputs(&mut self, core: &mut Supervisor) {
        // Samples of a foreign publisher were dropped by the receivers; here the core learns
        // that one is there (it latches the fault).
        judge_publishers(
            core,
            [
                (ClockTopic::NAME, self.clock_rx.foreign_publisher()),
                (RawTopic::NAME, self.raw_rx.foreign_publisher()),
                (EstimateTopic::NAME, self.estimate_rx.foreign_publisher()),
                (CommandTopic::NAME, self.command_rx.foreign_publisher()),
            ],
        );
    }

    fn persist(&mut self, core: &mut Supervisor) {
        // A supervisor killed after this knows at its restart what its outputs said (only on
        // a change, never every cycle).
        let now_persisted = core.persisted();
        if now_persisted == self.persisted {
            return;
        }
        if let Err(e) = write_state(&self.state_path, &now_persisted) {
            log(
                NAME,
                format!(
                    "error: cannot persist the state to {}: {e}; enable refused from now on",
                    self.state_path.display()
                ),
            );
            core.persist_failed();
        }
        self.persisted = now_persisted;
    }

    fn before_send(&mut self, out: &mut supervisor::SupervisorOutputs, now_ns: u64) {
        if self.tamper.secondary_pulses_fast_at(now_ns) {
            self.fast_pulse_level ^= 1;
            out.outputs.watchdog_level = self.fast_pulse_level;
        }
    }

    fn stepped(
        &mut self,
        out: &supervisor::SupervisorOutputs,
        now_ns: u64,
        inputs: [Option<&ipc_types::Header>; 4],
    ) {
        self.audit.step(out, now_ns, inputs);
        if let Some(t) = &out.transition {
            log(NAME, t);
            self.common.presence.status(&t.to_string());
        }
    }

    fn housekeeping(&mut self, core: &mut Supervisor) {
        self.configs.drain(core, false);
        // A foreign publisher that sends nothing is seen, and one that left forgotten.
        self.clock_rx.recheck_publishers();
        self.raw_rx.recheck_publishers();
        self.estimate_rx.recheck_publishers();
        self.command_rx.recheck_publishers();
    }
}

/// Passes the first foreign publisher of the supervisor's inputs to the core, and logs its
/// topic, pid and executable when it appears and when it is gone.
fn judge_publishers(core: &mut Supervisor, topics: [(&str, Option<ForeignProcess>); 4]) {
    let foreign = topics
        .into_iter()
        .find_map(|(topic, f)| f.map(|f| (topic, f)));
    let pid = foreign.as_ref().map(|(_, f)| f.pid);
    if pid != core.foreign_publisher() {
        match foreign {
            Some((topic, f)) => log(
                NAME,
                format!(
                    "foreign_publisher on {topic}: {f}; its samples are dropped, enable and \
                     reset are refused while it is there"
                ),
            ),
            None => log(NAME, "the foreign publisher is gone"),
        }
    }
    core.set_foreign_publisher(pid);
}

/// The configuration check's shell: the newest `ServiceInfo` of every service, compared with
/// the supervisor's own configuration hash; the verdict goes into the core, which refuses an
/// enable while a service differs.
struct ConfigWatch {
    rx: Receiver<ServiceInfoTopic>,
    own: [u8; ipc_types::service_info::CONFIG_HASH_BYTES],
    iox: iceoryx2::config::Config,
    /// Newest info per service (by publication time).
    newest: Vec<ServiceInfo>,
}

impl ConfigWatch {
    /// Takes what arrived; with `prune_dead`, first forgets services whose process is gone
    /// (a killed service's last word is no reason to refuse forever). Passes the verdict on.
    fn drain(&mut self, core: &mut Supervisor, prune_dead: bool) {
        let newest = &mut self.newest;
        let drained =
            self.rx.drain(
                |info| match newest.iter_mut().find(|n| n.service == info.service) {
                    Some(n) if n.header.t_ns <= info.header.t_ns => *n = *info,
                    Some(_) => {}
                    None => newest.push(*info),
                },
            );
        if let Err(e) = drained {
            log(NAME, format!("service info not received: {e:#}"));
        }
        if prune_dead {
            let live = service_common::live_nodes(&self.iox);
            self.newest.retain(|info| {
                live.iter().any(|n| {
                    n.pid == info.pid as i32
                        && ServiceId::from_name(&n.name).map(|id| id.as_u32()) == Some(info.service)
                })
            });
        }
        let mismatch = self
            .newest
            .iter()
            .filter(|info| info.service != ServiceId::Supervisor.as_u32())
            .find(|info| info.config_hash != self.own);
        core.set_configuration_mismatch(mismatch.and_then(ServiceInfo::service_id));
    }

    /// Before a request is handled: an enable is judged against what the services report now,
    /// and a refusal for a mismatch names the service in the log.
    fn before_request(
        &mut self,
        core: &mut Supervisor,
        req: &ipc_types::requests::OperatorRequest,
    ) {
        if req.kind != operator_kind::ENABLE {
            return;
        }
        self.drain(core, true);
        if let Some(service) = core.configuration_mismatch()
            && let Some(info) = self.newest.iter().find(|i| i.service == service.as_u32())
        {
            let own = ServiceInfo {
                config_hash: self.own,
                ..ServiceInfo::zeroed()
            };
            log(
                NAME,
                format!(
                    "enable refused: configuration_mismatch: {service} (pid {}) runs with \
                     configuration hash {}, the supervisor with {}",
                    info.pid,
                    info.config_hash_hex(),
                    own.config_hash_hex()
                ),
            );
        }
    }
}

/// The service a request came over.
#[derive(Debug, Clone, Copy)]
enum RequestPath {
    Operator,
    Stop,
}

/// What the recorder and `exoctl replay` need beyond the status: every handled request, every
/// transition, and which samples each step judged. Published after the status and outputs and
/// never waited for; a record that cannot be sent is no reason to stop the safety process (the
/// recorder sees its missing seq as a gap).
struct Audit {
    events_tx: Sender<OperatorEventTopic>,
    cycle_tx: Sender<SupervisorCycleTopic>,
    stamp: EventStamp,
    instance: u64,
    /// Status seq of the next step.
    next_step: u64,
    /// Requests handled since the last step.
    requests: u32,
}

impl Audit {
    fn request(
        &mut self,
        core: &mut Supervisor,
        req: &ipc_types::requests::OperatorRequest,
        t_ns: u64,
        path: RequestPath,
    ) -> ipc_types::requests::OperatorResponse {
        let (resp, event) = match path {
            RequestPath::Operator => {
                let resp = core.handle_request(req, t_ns);
                let event = OperatorEvent::operator_request(req, &resp, t_ns, self.next_step);
                (resp, event)
            }
            RequestPath::Stop => {
                let resp = core.handle_stop_request(req, t_ns);
                let event = OperatorEvent::operator_stop_request(req, &resp, t_ns, self.next_step);
                (resp, event)
            }
        };
        let _ = self.events_tx.send(&self.stamp.stamp(event));
        self.requests += 1;
        resp
    }

    fn step(
        &mut self,
        out: &supervisor::SupervisorOutputs,
        now: u64,
        inputs: [Option<&ipc_types::Header>; 4],
    ) {
        let seq = out.status.header.seq;
        let cycle = SupervisorCycle::new(seq, now, self.instance, inputs, self.requests);
        let _ = self.cycle_tx.send(&cycle);
        if let Some(t) = &out.transition {
            let _ = self.events_tx.send(&self.stamp.stamp(t.event(now, seq)));
        }
        self.requests = 0;
        self.next_step = seq + 1;
    }
}

/// The supervisor's state file: in the deployment's runtime directory (iceoryx2's root path, on
/// tmpfs), one per deployment prefix. Like the robot's watchdog latch after a power cycle, it
/// is gone after a reboot.
fn state_file(ipc: &exo_config::IpcConfig) -> PathBuf {
    ipc.root_path
        .join(format!("{}supervisor.state", ipc.prefix))
}

/// What the previous supervisor left: nothing (first start), its state, or something that
/// cannot be read (never taken as "no fault").
fn read_state(path: &Path) -> RestoredState {
    match std::fs::read(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => RestoredState::FirstStart,
        Err(_) => RestoredState::Unreadable,
        Ok(bytes) => std::str::from_utf8(&bytes)
            .ok()
            .and_then(PersistedState::parse)
            .map_or(RestoredState::Unreadable, RestoredState::Persisted),
    }
}

/// Writes the state to a temporary file and renames it over the state file, so that a kill at
/// any moment leaves either the old or the new state, never a partial one. No fsync: the file
/// lives on tmpfs, and a cycle must not wait for a disk.
fn write_state(path: &Path, state: &PersistedState) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, state.encode())?;
    std::fs::rename(&tmp, path)
}

fn describe(restored: &RestoredState) -> String {
    match restored {
        RestoredState::FirstStart => "no previous state (first start)".into(),
        RestoredState::Unreadable => "previous state unreadable: starting in fault".into(),
        RestoredState::Persisted(p) if p.fault != ipc_types::FaultCode::None => {
            format!("previous state {} (fault {})", p.state, p.fault)
        }
        RestoredState::Persisted(p) => format!("previous state {}", p.state),
    }
}
