//! supervisor process: the one safety process. Owns the relay command and the watchdog pulse
//! line; evaluates every check once per cycle of the time base. Its cycle is
//! `supervisor::cycle`, and what it keeps around the core (audit records, configuration
//! reports, the state file) is `supervisor::process`; this file wires them to iceoryx2 and
//! gathers the facts only a process can see: who publishes on the control topics, which
//! services are alive.

use ipc_topics::StackService;

use anyhow::{Context, Result};
use iceoryx2::node::Node;
use ipc_topics::events::{OperatorEventTopic, SupervisorCycleTopic};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::requests::{OperatorService, RequestService, SupervisorStopService};
use ipc_topics::service_info::ServiceInfoTopic;
use ipc_topics::tamper::TamperSupervisorService;
use ipc_topics::topics::Topic;
use ipc_topics::topics::{
    ClockTopic, CommandTopic, EstimateTopic, RawTopic, SafetyOutputsTopic, SafetyStatusTopic,
};
use ipc_topics::topology::Supervisor as SupervisorStage;
use ipc_types::requests::operator_kind;
use ipc_types::service_info::ServiceInfo;
use ipc_types::{RejectReason, SafetyOutputs, SafetyStatus, ServiceId};
use service_common::identity::ForeignProcess;
use service_common::shell::ServiceShell;
use service_common::tamper::Tamper;
use service_common::{MonotonicClock, Presence, Receiver, Server, SetupRefused, StagePorts, log};
use supervisor::cycle::{SupervisorPorts, SupervisorShell};
use supervisor::process::{
    Audit, ConfigReports, RequestPath, StateFile, StateKeeper, StopSocket, boot_id, check_folder,
    describe, effective_uid, folder_of_deployment, stop_socket_of_deployment,
};
use supervisor::{RequestRoute, ShellFact, Supervisor, WatchedTopic};

const NAME: &str = "supervisor";

fn main() {
    service_common::run_service(NAME, run)
}

type Tampers = Tamper<TamperSupervisorService, SafetyStatus, SafetyOutputs>;

fn run(loaded: &exo_config::LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config;
    // In simulation the plant's clock is the time base (plant time in lockstep); a production
    // supervisor runs on its own absolute-deadline timer instead.
    let stage = StagePorts::<SupervisorStage>::new(node);
    let clock_rx = stage.subscriber::<ClockTopic>()?;
    let raw_rx = stage.subscriber::<RawTopic>()?;
    let estimate_rx = stage.subscriber::<EstimateTopic>()?;
    // Woken after io (the topology's `Follower`): the supervisor's step (priority above the
    // controller's) would otherwise run between the controller's send and io's output, on the
    // critical path.
    let command_rx = stage.subscriber::<CommandTopic>()?;
    // The recorder's heartbeat, for the recording policy (alarm; enable refused with the policy
    // on); never a reason to stop an enabled robot.
    let recorder_rx = stage.subscriber::<RecorderStatusTopic>()?;
    // What every service reports about itself, for the configuration check; never read on the
    // cycle's path.
    let infos_rx = stage.subscriber::<ServiceInfoTopic>()?;
    let status_tx = stage.publisher::<SafetyStatusTopic>()?;
    let outputs_tx = stage.publisher::<SafetyOutputsTopic>()?;
    let requests = Server::<OperatorService>::open(node)?;
    // Disable only, apart from the operator service: its clients exist only for one stop, so
    // clients hogging the operator service can never lock a stop out.
    let stop_requests = Server::<SupervisorStopService>::open(node)?;
    let events_tx = stage.publisher::<OperatorEventTopic>()?;
    let cycle_tx = stage.publisher::<SupervisorCycleTopic>()?;
    let tamper = Tampers::open(node, cfg.sim.fault_injection, loaded.robot.dof(), 2)?;

    let period_ns = cfg.cycle.period_ns();
    let deadline =
        service_common::input_deadline(cfg, supervisor::cycle::input_deadline(period_ns));
    let instance = service_common::instance_id();
    // Only now, with every port open (a second supervisor has been refused above), is this the
    // deployment's supervisor: read what the previous one left, and persist at once (a state
    // file that cannot be written is no way to run).
    // Its folder must be the service user's own: anyone else who can write in it could
    // replace the state file or the stop socket under it.
    let folder = folder_of_deployment(&cfg.ipc);
    let uid = effective_uid().context("reading the supervisor's own user id")?;
    check_folder(&folder, uid).map_err(|why| {
        SetupRefused(format!(
            "the supervisor's folder (ipc.root_path in {}): {why}",
            loaded.path.display()
        ))
    })?;
    let boot = boot_id();
    if boot.is_none() {
        log(
            NAME,
            "warning: /proc/sys/kernel/random/boot_id unreadable: no start counts as the first \
             after boot (the state file is judged untrusted)",
        );
    }
    let file = StateFile::of_deployment(&cfg.ipc, boot);
    let restored = file.read();
    log(
        NAME,
        format!("{}: {}", file.path().display(), describe(&restored)),
    );
    let mut core = Supervisor::for_deployment(cfg, &loaded.robot, instance, &restored);
    let persisted = core.persisted();
    file.mark_boot()
        .with_context(|| format!("writing the boot marker {}", file.marker().display()))?;
    file.write(&persisted)
        .with_context(|| format!("writing the supervisor state {}", file.path().display()))?;
    // The stop route no client can exhaust, in the same checked folder.
    let stop_socket_path = stop_socket_of_deployment(&cfg.ipc);
    let stop_socket = StopSocket::bind(&stop_socket_path)
        .with_context(|| format!("binding the stop socket {}", stop_socket_path.display()))?;
    let mut audit = Audit::new(&events_tx, &cycle_tx, instance);
    // The configuration every other service is judged against: the supervisor's own.
    audit.observe(
        &mut core,
        &ShellFact::ConfigurationReport {
            service: ServiceId::Supervisor,
            hash: Some(service_common::own_config_hash()),
        },
    );
    let mut shell = Shell {
        common: ServiceShell::new(NAME, Presence::announce(NAME, node)?, &tamper),
        tamper: &tamper,
        requests,
        stop_requests,
        stop_socket,
        configs: Configurations {
            rx: infos_rx,
            reports: ConfigReports::default(),
            iox: node.config().clone(),
        },
        audit,
        state: StateKeeper::new(file, persisted),
        fast_pulse_level: 0,
        watched: [
            (WatchedTopic::Clock, ClockTopic::NAME, &clock_rx),
            (WatchedTopic::Raw, RawTopic::NAME, &raw_rx),
            (WatchedTopic::Estimate, EstimateTopic::NAME, &estimate_rx),
            (WatchedTopic::Command, CommandTopic::NAME, &command_rx),
        ],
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

/// A control topic whose publishers are watched: its name for the log and its receiver, which
/// judges every publisher's identity from /proc and drops a foreign one's samples.
type Watched<'a> = (WatchedTopic, &'static str, &'a dyn ForeignPublishers);

/// What the shell asks of a receiver of a watched topic.
trait ForeignPublishers {
    fn foreign(&self) -> Option<ForeignProcess>;
    fn recheck(&self);
}

impl<T: Topic> ForeignPublishers for Receiver<T> {
    fn foreign(&self) -> Option<ForeignProcess> {
        self.foreign_publisher()
    }
    fn recheck(&self) {
        self.recheck_publishers();
    }
}

/// The supervisor's shell: the common one, the operator's and the stop requests, the
/// services' reports, the audit, the state file, and the watched topics.
struct Shell<'a> {
    common: ServiceShell<'a, TamperSupervisorService, SafetyStatus, SafetyOutputs>,
    tamper: &'a Tampers,
    requests: Server<OperatorService>,
    stop_requests: Server<SupervisorStopService>,
    stop_socket: StopSocket,
    configs: Configurations,
    audit: Audit<'a>,
    state: StateKeeper,
    fast_pulse_level: u32,
    watched: [Watched<'a>; 4],
}

service_common::delegate_shell!(Shell<'_>, common);

/// The services' configuration reports: their receiver, the newest of each, and iceoryx2's
/// view of which nodes are alive.
struct Configurations {
    rx: Receiver<ServiceInfoTopic>,
    reports: ConfigReports,
    iox: iceoryx2::config::Config,
}

impl Configurations {
    /// Takes the reports that arrived; with `prune_dead`, first forgets services whose process
    /// is gone. Hands what each service reports now to the core.
    fn report(&mut self, core: &mut Supervisor, audit: &mut Audit<'_>, prune_dead: bool) {
        let reports = &mut self.reports;
        if let Err(e) = self.rx.drain(|info| reports.take(info)) {
            log(NAME, format!("service info not received: {e:#}"));
        }
        if prune_dead {
            let live = service_common::live_nodes(&self.iox);
            self.reports.retain_live(|info| {
                live.iter().any(|n| {
                    n.pid == info.pid as i32
                        && ServiceId::from_name(&n.name).map(|id| id.as_u32()) == Some(info.service)
                })
            });
        }
        for fact in self.reports.facts() {
            audit.observe(core, &fact);
        }
    }

    /// Names the service whose configuration made the core refuse an enable.
    fn log_refusal(&self, core: &Supervisor) {
        if let Some(service) = core.configuration_mismatch()
            && let Some(info) = self.reports.of(service)
        {
            let own = ServiceInfo {
                config_hash: service_common::own_config_hash(),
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

impl Shell<'_> {
    /// Hands whether each request service has a free client slot to the core (the alarm
    /// `OPERATOR_CLIENTS_EXHAUSTED`), and logs when that changes.
    fn report_clients(&mut self, core: &mut Supervisor) {
        let counts = [
            (
                RequestRoute::Operator,
                OperatorService::NAME,
                self.requests.clients(),
                OperatorService::MAX_CLIENTS,
            ),
            (
                RequestRoute::Stop,
                SupervisorStopService::NAME,
                self.stop_requests.clients(),
                SupervisorStopService::MAX_CLIENTS,
            ),
        ];
        for (route, name, clients, max) in counts {
            let exhausted = clients >= max;
            let fact = ShellFact::ClientsExhausted { route, exhausted };
            if self.audit.observe(core, &fact) {
                log(
                    NAME,
                    if exhausted {
                        format!(
                            "alarm: every client slot of {name} is taken ({clients} of {max}); \
                             stops still arrive over {}",
                            self.stop_socket.path().display()
                        )
                    } else {
                        format!("{name} has a free client slot again ({clients} of {max})")
                    },
                );
            }
        }
    }

    /// Hands who publishes on each watched topic to the core, and logs a foreign publisher's
    /// topic, pid and executable when it appears and when it is gone.
    fn report_publishers(&mut self, core: &mut Supervisor) {
        for (topic, name, rx) in self.watched {
            let foreign = rx.foreign();
            let fact = ShellFact::ForeignPublisher {
                topic,
                pid: foreign.as_ref().map(|f| f.pid),
            };
            if self.audit.observe(core, &fact) {
                match foreign {
                    Some(f) => log(
                        NAME,
                        format!(
                            "foreign_publisher on {name}: {f}; its samples are dropped, enable \
                             and reset are refused while it is there"
                        ),
                    ),
                    None => log(NAME, format!("the foreign publisher on {name} is gone")),
                }
            }
        }
    }
}

impl SupervisorShell for Shell<'_> {
    fn serve_requests(&mut self, core: &mut Supervisor, t_ns: u64) -> Result<()> {
        let audit = &mut self.audit;
        // A receive error is logged, never the end of the safety process.
        if let Err(e) = self
            .stop_socket
            .serve(|req| audit.request(core, req, t_ns, RequestPath::Stop))
        {
            log(
                NAME,
                format!(
                    "stop socket {}: receive failed: {e}",
                    self.stop_socket.path().display()
                ),
            );
        }
        self.stop_requests
            .serve(|req| audit.request(core, req, t_ns, RequestPath::Stop))?;
        let configs = &mut self.configs;
        self.requests.serve(|req| {
            // An enable is judged against what the services report now.
            let enable = req.kind == operator_kind::ENABLE;
            if enable {
                configs.report(core, audit, true);
            }
            let resp = audit.request(core, req, t_ns, RequestPath::Operator);
            if enable && resp.reason == RejectReason::ConfigurationMismatch.as_u32() {
                configs.log_refusal(core);
            }
            resp
        })?;
        Ok(())
    }

    fn judge_inputs(&mut self, core: &mut Supervisor) {
        self.report_publishers(core);
    }

    fn persist(&mut self, core: &mut Supervisor) {
        if let Err(e) = self.state.after_step(core, &mut self.audit) {
            log(
                NAME,
                format!(
                    "error: cannot persist the state to {}: {e}; enable refused from now on",
                    self.state.file().path().display()
                ),
            );
        }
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
        self.configs.report(core, &mut self.audit, false);
        self.report_clients(core);
        // A foreign publisher that sends nothing is seen, and one that left forgotten.
        for (_, _, rx) in self.watched {
            rx.recheck();
        }
    }
}
