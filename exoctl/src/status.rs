//! `exoctl status`: the safety state, the services, the joints and (in simulation) the plant.

use std::time::Duration;

use anyhow::Result;
use exo_config::LoadedConfig;
use exoctl::deg;
use exoctl::link::{Latest, Link};
use ipc_types::{FaultCode, NO_JOINT, SafetyState, ServiceId};
use serde_json::{Value, json};
use service_common::live_nodes;

/// How long status waits for the latest samples (the status topics keep one sample of history).
const GATHER: Duration = Duration::from_millis(400);
/// A status older than this (ms of cycle time) comes from a supervisor that stopped reporting.
const STALE_MS: f64 = 50.0;
/// Exit code of `status` when no supervisor of this deployment answers.
const NO_STACK: i32 = 3;

pub fn run(loaded: &LoadedConfig, as_json: bool) -> Result<i32> {
    let link = Link::open(&loaded.config.ipc)?;
    let mut latest = Latest::default();
    link.wait_until(
        &mut latest,
        GATHER,
        |_| {},
        |l| l.status.is_some() && l.estimate.is_some() && l.truth.is_some(),
    )?;
    let report = status_json(loaded, &link, &latest);
    if as_json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_text(&report);
    }
    // Scripts can tell "no stack answering" from a report.
    Ok(if report["state"].is_null() {
        NO_STACK
    } else {
        0
    })
}

/// The status report as JSON (also the model of the text output).
pub fn status_json(loaded: &LoadedConfig, link: &Link, latest: &Latest) -> Value {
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
            })
        });
    json!({
        "robot": loaded.robot.name,
        "joints": loaded.robot.joints.iter().map(|j| j.name.clone()).collect::<Vec<String>>(),
        "state": state.map(SafetyState::name),
        "status_age_ms": status_age_ms,
        "relay_closed": status.is_some_and(|s| s.relay_closed == 1),
        "fault": fault,
        "services": services,
        "q_deg": q_deg,
        "plant": plant,
    })
}

fn print_text(report: &Value) {
    let text = |v: &Value| match v {
        Value::Null => "-".to_string(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    println!("robot:  {}", text(&report["robot"]));
    println!(
        "state:  {}   relay closed: {}",
        text(&report["state"]),
        text(&report["relay_closed"])
    );
    match &report["fault"] {
        Value::Null => println!("fault:  none"),
        f => println!(
            "fault:  {}: {} (joint {}, value {})",
            text(&f["name"]),
            text(&f["text"]),
            text(&f["joint"]),
            text(&f["value"])
        ),
    }
    if let Value::Object(services) = &report["services"] {
        for (name, s) in services {
            println!(
                "  {name:<11} alive: {:<5}  pid: {:<8} last seq: {}",
                text(&s["alive"]),
                text(&s["pid"]),
                text(&s["last_seq"])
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
    println!("q (deg, estimated): {}", angles(&report["q_deg"]));
    if let Value::Object(_) = &report["plant"] {
        let p = &report["plant"];
        println!(
            "plant: powered {}  t {:.3} s  q true (deg): {}",
            text(&p["powered"]),
            p["t_s"].as_f64().unwrap_or(0.0),
            angles(&p["q_true_deg"])
        );
    }
}
