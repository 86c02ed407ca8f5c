//! `exoctl status`: the safety state, the services (with the real-time settings each one has in
//! effect), the joints and (in simulation) the plant.

use ipc_topics::StackService;
use std::collections::HashMap;
use std::time::{Duration, Instant};

use anyhow::Result;
use exo_config::LoadedConfig;
use exoctl::deg;
use exoctl::link::{Latest, Observers};
use ipc_topics::service_info::ServiceInfoTopic;
use ipc_topics::topics::RECORDER_BUFFER;
use ipc_types::service_info::{RealtimeNote, ServiceInfo, TimingMode, rt_bits};
use ipc_types::{FaultCode, NO_JOINT, SafetyState, ServiceId};
use serde_json::{Value, json};
use service_common::realtime::cpu_mask_list;
use service_common::wakeup_probe::{ProbeVerdict, WakeupProbe};
use service_common::{Observer, live_nodes};

/// How long status waits for the latest samples (the status topics keep one sample of history).
const GATHER: Duration = Duration::from_millis(400);
/// A status older than this (ms of cycle time) comes from a supervisor that stopped reporting.
const STALE_MS: f64 = 50.0;
/// Exit code of `status` when no supervisor of this deployment answers.
const NO_STACK: i32 = 3;

pub fn run(loaded: &LoadedConfig, as_json: bool) -> Result<i32> {
    // Observers only: status sends no request, so it holds no request service's client slot.
    let link = Observers::open(&loaded.config.ipc)?;
    let mut latest = Latest::default();
    link.wait_until(
        &mut latest,
        GATHER,
        |_| {},
        |l| l.status.is_some() && l.estimate.is_some() && l.truth.is_some(),
    )?;
    let infos = gather_service_info(link.node(), &link.iox, GATHER)?;
    let mut report = status_json(loaded, &link, &latest);
    add_realtime(&mut report, &infos);
    let recorder_pid = live_nodes(&link.iox)
        .into_iter()
        .find(|n| n.name == "recorder")
        .map(|n| n.pid);
    report["recorder"] = crate::recorder_cmds::status_json(&link, &latest, recorder_pid);
    add_config_hashes(&mut report, loaded, &infos);
    report["publishers"] = publishers_json(link.node());
    if as_json {
        exoctl::outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_text(&report);
        crate::recorder_cmds::print_status(&report["recorder"]);
    }
    // Scripts can tell "no stack answering" from a report.
    Ok(if report["state"].is_null() {
        NO_STACK
    } else {
        0
    })
}

/// The status report as JSON (also the model of the text output).
pub fn status_json(loaded: &LoadedConfig, link: &Observers, latest: &Latest) -> Value {
    let nodes = live_nodes(&link.iox);
    let node_pid = |name: &str| nodes.iter().find(|n| n.name == name).map(|n| n.pid);
    let dof = loaded.robot.dof();
    // The status topic keeps its last sample: a stopped or hung supervisor's status is still
    // there. Judge its age against the newest sample of the cycle (the plant's, else io's).
    let newest_t = latest
        .truth
        .map(|t| t.header.t_ns)
        .or(latest.raw.map(|r| r.header.t_ns));
    let status_age_ms = latest
        .status
        .zip(newest_t)
        .map(|(s, t)| t.saturating_sub(s.header.t_ns) as f64 * 1e-6);
    let status_stale = status_age_ms.is_some_and(|age| age > STALE_MS);
    let status = latest
        .status
        .filter(|_| node_pid("supervisor").is_some() && !status_stale);
    let state = status.and_then(|s| s.safety_state());
    let fault = status.and_then(|s| {
        let code = FaultCode::try_from(s.fault).ok()?;
        (code != FaultCode::None).then(|| {
            json!({
                "code": code.as_u32(),
                "name": code.name(),
                "text": code.description(),
                "joint": (s.fault_joint != NO_JOINT).then_some(s.fault_joint),
                "value": s.fault_value,
                "t_s": s.fault_t_ns as f64 * 1e-9,
            })
        })
    });
    // A category 1 fault stop under way: its cause in words.
    let stop = status
        .filter(|s| s.alarms & ipc_types::alarm_bits::FAULT_STOP != 0)
        .map(|s| {
            let cause = FaultCode::try_from(s.fault).map_or("an unknown fault", FaultCode::name);
            format!("category 1 stop for {cause}")
        });
    // What an enable would be refused for now (the dead-man's press aside): Ready means none.
    let enable_blocked = status.and_then(|s| {
        let reason = ipc_types::RejectReason::try_from(s.enable_blocked).ok()?;
        (reason != ipc_types::RejectReason::None).then(|| {
            let joint = loaded
                .robot
                .joints
                .get(s.enable_blocked_joint as usize)
                .map(|j| j.name.clone());
            json!({ "reason": reason.name(), "joint": joint })
        })
    });
    let hold_timeout = status.is_some_and(|s| s.alarms & ipc_types::alarm_bits::HOLD_TIMEOUT != 0);
    let mut services = serde_json::Map::new();
    for id in [
        ServiceId::Io,
        ServiceId::Estimator,
        ServiceId::Controller,
        ServiceId::Supervisor,
        ServiceId::SimPlant,
    ] {
        let pid = node_pid(id.name());
        let (stream_alive, last_seq) = match id {
            ServiceId::Supervisor => (status.is_some(), status.map(|s| s.header.seq)),
            ServiceId::SimPlant => (
                latest.truth.is_some() && pid.is_some(),
                latest.truth.map(|t| t.header.seq),
            ),
            _ => (
                status.is_some_and(|s| s.services_alive & (1 << id.as_u32()) != 0),
                status.map(|s| s.last_seq[id as usize]),
            ),
        };
        services.insert(
            id.name().to_string(),
            json!({ "alive": stream_alive && pid.is_some(), "pid": pid, "last_seq": last_seq }),
        );
    }
    let q_deg: Option<Vec<f64>> = latest
        .estimate
        .filter(|e| e.referenced == 1)
        .map(|e| e.q[..dof].iter().map(|q| deg(*q)).collect());
    let plant = latest
        .truth
        .filter(|_| node_pid("sim_plant").is_some())
        .map(|t| {
            json!({
                "powered": t.powered(),
                "q_true_deg": t.q[..dof].iter().map(|q| deg(*q)).collect::<Vec<f64>>(),
                "t_s": t.header.t_ns as f64 * 1e-9,
                "lockstep": t.flags & ipc_types::truth_bits::LOCKSTEP != 0,
                "real_time_factor": (t.real_time_factor > 0.0).then_some(t.real_time_factor),
            })
        });
    json!({
        "robot": loaded.robot.name,
        "joints": loaded.robot.joints.iter().map(|j| j.name.clone()).collect::<Vec<String>>(),
        "state": state.map(SafetyState::name),
        "status_age_ms": status_age_ms,
        "relay_closed": status.is_some_and(|s| s.relay_closed == 1),
        "alarms": status.map(|s| alarm_names(s.alarms)),
        "fault": fault,
        "stop": stop,
        "enable_blocked": enable_blocked,
        "hold_timeout": hold_timeout,
        "services": services,
        "q_deg": q_deg,
        "plant": plant,
    })
}

/// Every server of the state-changing request services and every publisher of every control
/// topic: pid, executable, and whether it is the stack's own process of the port's role
/// (`service_common::identity`, judged against exoctl's binary directory and the marker of the
/// process publishing `exo/safety`, if that one is the supervisor binary; the supervisor's own
/// verdict is its `foreign_publisher` fault).
pub fn publishers_json(node: &iceoryx2::node::Node<StackService>) -> Value {
    use ipc_topics::requests::{
        ControllerService, OperatorService, RequestService, SupervisorStopService,
    };
    use ipc_topics::topics::{
        AmpOutputsTopic, CommandTopic, EstimateTopic, HwSensorsTopic, RawTopic, SafetyOutputsTopic,
        SafetyStatusTopic, Topic,
    };
    use service_common::identity::{self, ProcFs, ProcessTable, StackIdentity};
    use service_common::{publisher_pids, server_pids};
    // (kind, service, its pids): the request servers, then the control topics' publishers.
    let ports: [(&str, &str, Result<Vec<u32>>); 10] = [
        (
            "server",
            OperatorService::NAME,
            server_pids::<OperatorService>(node),
        ),
        (
            "server",
            SupervisorStopService::NAME,
            server_pids::<SupervisorStopService>(node),
        ),
        (
            "server",
            ControllerService::NAME,
            server_pids::<ControllerService>(node),
        ),
        (
            "publisher",
            SafetyStatusTopic::NAME,
            publisher_pids::<SafetyStatusTopic>(node),
        ),
        (
            "publisher",
            SafetyOutputsTopic::NAME,
            publisher_pids::<SafetyOutputsTopic>(node),
        ),
        (
            "publisher",
            CommandTopic::NAME,
            publisher_pids::<CommandTopic>(node),
        ),
        (
            "publisher",
            RawTopic::NAME,
            publisher_pids::<RawTopic>(node),
        ),
        (
            "publisher",
            EstimateTopic::NAME,
            publisher_pids::<EstimateTopic>(node),
        ),
        (
            "publisher",
            HwSensorsTopic::NAME,
            publisher_pids::<HwSensorsTopic>(node),
        ),
        (
            "publisher",
            AmpOutputsTopic::NAME,
            publisher_pids::<AmpOutputsTopic>(node),
        ),
    ];
    let mut stack = StackIdentity::own();
    // The stack's marker is the supervisor's (exoctl status itself is started by hand); a
    // supervisor in its systemd unit means the stack runs under systemd (its units attest).
    let supervisor_pids = ports
        .iter()
        .find(|(_, service, _)| *service == SafetyStatusTopic::NAME)
        .map(|(_, _, pids)| pids);
    if let (Some(stack), Some(Ok(pids))) = (stack.as_mut(), supervisor_pids) {
        for pid in pids {
            if identity::runs_in_unit_of(&ProcFs, *pid, "supervisor") {
                stack.under_systemd = true;
            }
            let mut judge = stack.clone();
            judge.marker = ProcFs
                .env_var(*pid, identity::STACK_MARKER_ENV)
                .ok()
                .flatten();
            if identity::attest(&ProcFs, Some(&judge), "supervisor", *pid).is_ok() {
                stack.marker = judge.marker;
            }
        }
    }
    let mut out = Vec::new();
    for (kind, service, pids) in &ports {
        let roles = match *kind {
            "server" => identity::server_roles(service),
            _ => identity::publisher_roles(service),
        };
        let Ok(pids) = pids else { continue };
        if roles.is_empty() {
            continue;
        }
        for &pid in pids {
            let verdict = identity::attest_roles(&ProcFs, stack.as_ref(), roles, pid);
            out.push(json!({
                "kind": kind,
                "topic": service,
                "role": roles.join(","),
                "pid": pid,
                "exe": ProcFs.exe(pid).map(|e| e.display().to_string()),
                "foreign": verdict.is_err(),
                "why": verdict.err().map(|f| f.reason),
            }));
        }
    }
    Value::Array(out)
}

/// The names of the alarms a status reports (`ipc_types::alarm_bits`).
fn alarm_names(alarms: u32) -> Vec<&'static str> {
    use ipc_types::alarm_bits;
    [
        (alarm_bits::RECORDER, "recorder"),
        (alarm_bits::SOFT_LIMIT, "soft_limit"),
        (
            alarm_bits::OPERATOR_CLIENTS_EXHAUSTED,
            "operator_clients_exhausted",
        ),
    ]
    .into_iter()
    .filter(|(bit, _)| alarms & bit != 0)
    .map(|(_, name)| name)
    .collect()
}

fn print_text(report: &Value) {
    let text = |v: &Value| match v {
        Value::Null => "-".to_string(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    exoctl::outln!("robot:  {}", text(&report["robot"]));
    print_config(report);
    exoctl::outln!(
        "state:  {}   relay closed: {}",
        text(&report["state"]),
        text(&report["relay_closed"])
    );
    if let Some(stop) = report["stop"].as_str() {
        exoctl::outln!("stop:   {stop} (relay open once the arm is lowered to rest)");
    }
    if let Value::Array(alarms) = &report["alarms"]
        && !alarms.is_empty()
    {
        let names: Vec<String> = alarms.iter().map(text).collect();
        exoctl::outln!("alarms: {}", names.join(", "));
    }
    match &report["fault"] {
        Value::Null => exoctl::outln!("fault:  none"),
        f => exoctl::outln!(
            "fault:  {}: {} (joint {}, value {})",
            text(&f["name"]),
            text(&f["text"]),
            text(&f["joint"]),
            text(&f["value"])
        ),
    }
    if let Value::Object(b) = &report["enable_blocked"] {
        let joint = b
            .get("joint")
            .and_then(Value::as_str)
            .map_or_else(String::new, |j| format!(" ({j})"));
        exoctl::outln!(
            "enable blocked: {}{joint}",
            b.get("reason").map_or_else(|| "-".to_string(), text)
        );
    }
    if report["hold_timeout"] == Value::Bool(true) {
        exoctl::outln!(
            "HOLD TIMEOUT: held longer than supervisor.max_hold_s; the arm stays held (press the \
             dead-man, then enable to resume or rest to lower it)"
        );
    }
    if let Value::Object(services) = &report["services"] {
        for (name, s) in services {
            exoctl::outln!(
                "  {name:<11} alive: {:<5}  pid: {:<8} last seq: {}",
                text(&s["alive"]),
                text(&s["pid"]),
                text(&s["last_seq"])
            );
            if let Some(line) = realtime_text(&s["realtime"]) {
                exoctl::outln!("  {:<11} real-time: {line}", "");
            }
            if let Some(timing) = s["realtime"]["timing"]["text"].as_str() {
                exoctl::outln!("  {:<11} timing: {timing}", "");
            }
            if let Some(hash) = s["config_hash"].as_str() {
                let differs = if s["config_agrees"] == Value::Bool(false) {
                    " (DIFFERS from the supervisor's)"
                } else {
                    ""
                };
                let file = s["config_file"]
                    .as_str()
                    .map_or_else(String::new, |f| format!(" {f}"));
                exoctl::outln!("  {:<11} config: {hash}{file}{differs}", "");
            }
        }
    }
    if let Value::Array(publishers) = &report["publishers"] {
        for p in publishers
            .iter()
            .filter(|p| p["foreign"] == Value::Bool(true))
        {
            exoctl::outln!(
                "FOREIGN {} on {}: pid {} executable {} ({}; its samples are dropped, \
                 enable and reset refused)",
                text(&p["kind"]).to_uppercase(),
                text(&p["topic"]),
                text(&p["pid"]),
                text(&p["exe"]),
                text(&p["why"])
            );
        }
    }
    let joints: Vec<String> = match &report["joints"] {
        Value::Array(a) => a.iter().map(text).collect(),
        _ => vec![],
    };
    let angles = |v: &Value| -> String {
        match v {
            Value::Array(a) => a
                .iter()
                .zip(&joints)
                .map(|(q, n)| format!("{n} {:.2}", q.as_f64().unwrap_or(f64::NAN)))
                .collect::<Vec<_>>()
                .join(", "),
            _ => "-".into(),
        }
    };
    exoctl::outln!("q (deg, estimated): {}", angles(&report["q_deg"]));
    if let Value::Object(_) = &report["plant"] {
        let p = &report["plant"];
        exoctl::outln!(
            "plant: powered {}  t {:.3} s  q true (deg): {}",
            text(&p["powered"]),
            p["t_s"].as_f64().unwrap_or(0.0),
            angles(&p["q_true_deg"])
        );
        if let Some(f) = p["real_time_factor"].as_f64() {
            exoctl::outln!("plant: simulated time runs at {f:.3} x the wall clock");
        }
    }
}

/// The newest [`ServiceInfo`] of every live service of the deployment, by service name. Waits
/// up to `timeout` for services whose info has not arrived yet (a publisher hands its history
/// to a new subscriber within [`service_common::presence::INFO_REFRESH`]).
fn gather_service_info(
    node: &iceoryx2::node::Node<StackService>,
    iox: &iceoryx2::config::Config,
    timeout: Duration,
) -> Result<HashMap<String, ServiceInfo>> {
    let receiver = Observer::<ServiceInfoTopic>::open(node, RECORDER_BUFFER)?;
    let expected: HashMap<String, i32> = live_nodes(iox)
        .into_iter()
        .filter(|n| ServiceId::from_name(&n.name).is_some())
        .map(|n| (n.name, n.pid))
        .collect();
    let started = Instant::now();
    let mut infos: HashMap<String, ServiceInfo> = HashMap::new();
    loop {
        receiver.drain(|info| {
            if let Some(id) = info.service_id()
                && expected.get(id.name()) == Some(&(info.pid as i32))
            {
                infos.insert(id.name().to_string(), *info);
            }
        })?;
        if expected.keys().all(|k| infos.contains_key(k)) || started.elapsed() >= timeout {
            return Ok(infos);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// One real-time setting as JSON: requested, in effect, and the reason where they differ.
fn setting_json(info: &ServiceInfo, bit: u32, note: u32) -> Value {
    let note = ServiceInfo::note(note);
    json!({
        "requested": info.was_requested(bit),
        "in_effect": info.is_in_effect(bit),
        "note": note.name(),
        "reason": note.description(),
    })
}

/// What `info` says about the service's real-time settings.
pub fn realtime_json(info: &ServiceInfo) -> Value {
    let mut fifo = setting_json(info, rt_bits::FIFO, info.scheduling_note);
    fifo["priority"] = json!((info.fifo_priority > 0).then_some(info.fifo_priority));
    fifo["requested_priority"] =
        json!((info.fifo_priority_requested > 0).then_some(info.fifo_priority_requested));
    let mut lock = setting_json(info, rt_bits::MEMORY_LOCK, info.memory_lock_note);
    lock["locked_kib"] = json!(info.locked_kib);
    json!({
        "sched_fifo": fifo,
        "memory_lock": lock,
        "stack_prefault": setting_json(info, rt_bits::STACK_PREFAULT, info.stack_prefault_note),
        "cpu_latency": setting_json(info, rt_bits::CPU_LATENCY, info.cpu_latency_note),
        "cpus": {
            "allowed": cpu_mask_list(info.cpus_allowed),
            "online": cpu_mask_list(info.cpus_online),
            "pinned": info.is_in_effect(rt_bits::CPU_AFFINITY),
        },
        "rtprio_limit": info.rtprio_limit,
        "memlock_limit_kib": (info.memlock_limit_kib != u64::MAX).then_some(info.memlock_limit_kib),
        "timing": timing_json(info),
    })
}

/// How the service keeps time, as it says: `mode` (`realtime`, `lockstep`, null where it did
/// not say), how it waits for its inputs (`deadline`: within the cycle period;
/// `wall_clock_timeout`: `lockstep_timeout_ms` of wall clock) and the text for people.
pub fn timing_json(info: &ServiceInfo) -> Value {
    let mode = info.timing_mode();
    let (input_wait, text) = match mode {
        Some(TimingMode::RealTime) => (
            Some("deadline"),
            "real time: inputs have deadlines within the cycle period".to_string(),
        ),
        Some(TimingMode::Lockstep) => (
            Some("wall_clock_timeout"),
            format!(
                "lockstep: an input is waited for up to {} ms of wall clock",
                info.lockstep_timeout_ms
            ),
        ),
        None => (None, "not reported".to_string()),
    };
    json!({
        "mode": mode.map(TimingMode::name),
        "input_wait": input_wait,
        "lockstep_timeout_ms": (mode == Some(TimingMode::Lockstep)).then_some(info.lockstep_timeout_ms),
        "text": text,
    })
}

/// A wake-up probe's figures as JSON (milliseconds), with the sentence for the operator.
pub fn probe_json(p: &WakeupProbe) -> Value {
    let ms = |ns: u64| ns as f64 * 1e-6;
    json!({
        "wakeups": p.wakeups,
        "duration_s": p.duration_ns as f64 * 1e-9,
        "p50_late_ms": ms(p.p50_late_ns),
        "p99_late_ms": ms(p.p99_late_ns),
        "max_late_ms": ms(p.max_late_ns),
        "over_budget": p.over_budget,
        "stale_budget_ms": ms(p.budget_ns),
        "verdict": match p.verdict() {
            ProbeVerdict::WithinBudget => "within_budget",
            ProbeVerdict::CloseToBudget => "close_to_budget",
            ProbeVerdict::OverBudget => "over_budget",
        },
        "text": p.describe(),
    })
}

/// Adds `realtime` (or null where the service sent no info) to every service of the report.
fn add_realtime(report: &mut Value, infos: &HashMap<String, ServiceInfo>) {
    if let Value::Object(services) = &mut report["services"] {
        for (name, entry) in services.iter_mut() {
            entry["realtime"] = infos.get(name).map_or(Value::Null, realtime_json);
        }
    }
    if let (Value::Object(recorder), Some(info)) = (&mut report["recorder"], infos.get("recorder"))
    {
        recorder.insert("realtime".into(), realtime_json(info));
    }
}

/// The hash of a configuration as the services report it (hex).
fn hash_hex(hash: [u8; ipc_types::service_info::CONFIG_HASH_BYTES]) -> String {
    ServiceInfo {
        config_hash: hash,
        ..ServiceInfo::zeroed()
    }
    .config_hash_hex()
}

/// Adds what configuration the services run: per service `config_hash` (hex, or null where the
/// service sent no info), `config_file` (from its command line, where readable) and
/// `config_agrees` (with the supervisor's, which is what the supervisor checks before an
/// enable); at the top `config_hash` (the file status was given) and `config`: the supervisor's
/// hash and file, which services disagree with it, and how that file compares with the one
/// status was given. `exoctl up` runs the services on a copy of the file it was given (robot
/// file made absolute, pacing applied), whose hash always differs; that copy is compared
/// setting by setting ([`exoctl::config_diff`]), so only a setting that differs is named.
fn add_config_hashes(
    report: &mut Value,
    loaded: &LoadedConfig,
    infos: &HashMap<String, ServiceInfo>,
) {
    let own = service_common::config_hash(&loaded.text, &loaded.robot_text);
    report["config_hash"] = json!(hash_hex(own));
    let reference = infos
        .get(ServiceId::Supervisor.name())
        .map(|i| i.config_hash);
    let file_of = |name: &str| {
        infos
            .get(name)
            .and_then(|i| exoctl::config_diff::config_file_of(i.pid))
    };
    let mut disagreeing = Vec::new();
    let mut entry_for = |name: &str, entry: &mut serde_json::Map<String, Value>| {
        let info = infos.get(name);
        entry.insert(
            "config_hash".into(),
            info.map_or(Value::Null, |i| json!(i.config_hash_hex())),
        );
        entry.insert(
            "config_file".into(),
            json!(file_of(name).map(|f| f.display().to_string())),
        );
        let agrees = info
            .zip(reference)
            .map(|(i, reference)| i.config_hash == reference);
        if agrees == Some(false) {
            disagreeing.push(name.to_string());
        }
        entry.insert("config_agrees".into(), json!(agrees));
    };
    if let Value::Object(services) = &mut report["services"] {
        for (name, entry) in services.iter_mut() {
            if let Value::Object(entry) = entry {
                entry_for(name, entry);
            }
        }
    }
    if let (Value::Object(recorder), true) =
        (&mut report["recorder"], infos.contains_key("recorder"))
    {
        entry_for("recorder", recorder);
    }
    // The supervisor's file, if it is still what the supervisor read (same hash).
    let services_file = file_of(ServiceId::Supervisor.name());
    let services_loaded = services_file
        .as_deref()
        .and_then(|f| exo_config::StackConfig::load(f).ok())
        .filter(|l| Some(service_common::config_hash(&l.text, &l.robot_text)) == reference);
    let (compared, differences) = match (reference, &services_loaded) {
        (None, _) => ("unknown", Vec::new()),
        (Some(r), _) if r == own => ("same", Vec::new()),
        (Some(_), Some(running)) => {
            let d = exoctl::config_diff::differences(loaded, running);
            (
                if d.is_empty() {
                    "equivalent"
                } else {
                    "differs"
                },
                d,
            )
        }
        (Some(_), None) => ("unknown", Vec::new()),
    };
    report["config"] = json!({
        "file": loaded.path.display().to_string(),
        "hash": hash_hex(own),
        "services_hash": reference.map(hash_hex),
        "services_file": services_loaded.as_ref().map(|l| l.path.display().to_string()),
        "services_agree": reference.is_some().then_some(disagreeing.is_empty()),
        "disagreeing": disagreeing,
        "compared_with_file": compared,
        "differences": differences,
    });
}

/// The configuration lines of the text report.
fn print_config(report: &Value) {
    let c = &report["config"];
    let text = |v: &Value| v.as_str().unwrap_or("-").to_string();
    exoctl::outln!("config: {} ({})", text(&c["hash"]), text(&c["file"]));
    let Some(hash) = c["services_hash"].as_str() else {
        exoctl::outln!("config: no supervisor reports its configuration");
        return;
    };
    let file = c["services_file"]
        .as_str()
        .map_or_else(|| "file not known".to_string(), String::from);
    let relation = match c["compared_with_file"].as_str() {
        Some("same") => "this very file".to_string(),
        Some("equivalent") => "the same settings as this file".to_string(),
        Some("differs") => format!(
            "DIFFERS from this file in {}",
            c["differences"]
                .as_array()
                .map(|d| d.iter().map(text).collect::<Vec<_>>().join(", "))
                .unwrap_or_default()
        ),
        _ => "not comparable with this file (its file is not readable)".to_string(),
    };
    exoctl::outln!("config: the supervisor runs {hash} ({file}): {relation}");
    match c["disagreeing"].as_array() {
        Some(d) if !d.is_empty() => exoctl::outln!(
            "CONFIGURATION MISMATCH: {} run(s) another configuration than the supervisor              (enable is refused)",
            d.iter().map(text).collect::<Vec<_>>().join(", ")
        ),
        _ => exoctl::outln!("config: every service that reports one runs the supervisor's"),
    }
}

/// One line: each setting yes/no, with the reason for a requested one that is not in effect.
fn realtime_text(rt: &Value) -> Option<String> {
    if !rt.is_object() {
        return None;
    }
    let yes_no = |v: &Value, what: String| -> String {
        let in_effect = v["in_effect"].as_bool().unwrap_or(false);
        let mut text = format!("{what}: {}", if in_effect { "yes" } else { "no" });
        if v["requested"].as_bool().unwrap_or(false) && !in_effect {
            text += &format!(" ({})", v["reason"].as_str().unwrap_or("?"));
        } else if !in_effect && v["note"] == RealtimeNote::NotRequested.name() {
            text += " (not requested)";
        }
        text
    };
    let fifo = &rt["sched_fifo"];
    let fifo_name = match (
        fifo["priority"].as_u64(),
        fifo["requested_priority"].as_u64(),
    ) {
        (Some(p), Some(asked)) if p != asked => format!("SCHED_FIFO {p} (asked {asked})"),
        (Some(p), _) => format!("SCHED_FIFO {p}"),
        (None, Some(asked)) => format!("SCHED_FIFO {asked}"),
        (None, None) => "SCHED_FIFO".to_string(),
    };
    let lock = &rt["memory_lock"];
    let mut lock_text = yes_no(lock, "memory locked".into());
    if lock["in_effect"].as_bool().unwrap_or(false) {
        lock_text += &format!(" ({} KiB)", lock["locked_kib"]);
    }
    let cpus = &rt["cpus"];
    // Only io holds the CPU idle latency request: shown where it was asked for.
    let cpu_latency = &rt["cpu_latency"];
    let cpu_latency_text = if cpu_latency["requested"].as_bool().unwrap_or(false) {
        format!("; {}", yes_no(cpu_latency, "CPU idle latency held".into()))
    } else {
        String::new()
    };
    Some(format!(
        "{}; {}; {}{cpu_latency_text}; CPUs {}{}",
        yes_no(fifo, fifo_name),
        lock_text,
        yes_no(&rt["stack_prefault"], "stack pre-faulted".into()),
        cpus["allowed"].as_str().unwrap_or("?"),
        if cpus["pinned"].as_bool().unwrap_or(false) {
            format!(" of {}", cpus["online"].as_str().unwrap_or("?"))
        } else {
            String::new()
        }
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_real_time_line_says_yes_no_and_why_not() {
        let info = ServiceInfo {
            requested: rt_bits::FIFO | rt_bits::MEMORY_LOCK | rt_bits::STACK_PREFAULT,
            in_effect: rt_bits::MEMORY_LOCK | rt_bits::STACK_PREFAULT,
            fifo_priority_requested: 85,
            scheduling_note: RealtimeNote::PermissionDenied.as_u32(),
            locked_kib: 9000,
            cpus_allowed: 0b11,
            cpus_online: 0b11,
            ..ServiceInfo::zeroed()
        };
        let rt = realtime_json(&info);
        assert_eq!(rt["sched_fifo"]["in_effect"], false);
        assert_eq!(rt["sched_fifo"]["note"], "permission_denied");
        assert_eq!(rt["memory_lock"]["in_effect"], true);
        let line = realtime_text(&rt).expect("a line");
        assert!(
            line.starts_with("SCHED_FIFO 85: no (refused: no privilege"),
            "{line}"
        );
        assert!(line.contains("memory locked: yes (9000 KiB)"), "{line}");
        assert!(line.ends_with("CPUs 0-1"), "{line}");
        assert!(!line.contains("idle latency"), "not asked for: {line}");
        assert_eq!(realtime_text(&Value::Null), None);
        // io asked for the CPU idle latency request, and its unit hid the device.
        let io = ServiceInfo {
            requested: rt_bits::CPU_LATENCY,
            cpu_latency_note: RealtimeNote::Unavailable.as_u32(),
            ..info
        };
        let line = realtime_text(&realtime_json(&io)).expect("a line");
        assert!(
            line.contains("CPU idle latency held: no (unavailable here"),
            "{line}"
        );
    }

    #[test]
    fn the_timing_says_deadlines_in_real_time_and_the_timeout_in_lockstep() {
        let rt = ServiceInfo {
            timing: TimingMode::RealTime.as_u32(),
            ..ServiceInfo::zeroed()
        };
        let t = timing_json(&rt);
        assert_eq!(t["mode"], "realtime");
        assert_eq!(t["input_wait"], "deadline");
        assert_eq!(t["lockstep_timeout_ms"], Value::Null);
        let lockstep = ServiceInfo {
            timing: TimingMode::Lockstep.as_u32(),
            lockstep_timeout_ms: 100,
            ..ServiceInfo::zeroed()
        };
        let t = timing_json(&lockstep);
        assert_eq!(t["mode"], "lockstep");
        assert_eq!(t["input_wait"], "wall_clock_timeout");
        assert_eq!(t["lockstep_timeout_ms"], 100);
        assert!(t["text"].as_str().is_some_and(|x| x.contains("100 ms")));
        assert_eq!(timing_json(&ServiceInfo::zeroed())["mode"], Value::Null);
        assert_eq!(realtime_json(&lockstep)["timing"], t);
    }
}
