//! `exoctl replay`: feeds a recording's inputs through the same estimator and supervisor step
//! functions and checks that they reach the recorded outputs, cycle for cycle.
//!
//! All logic takes time from sample headers, so this works offline. The supervisor: for each of
//! its recorded steps (`/exo/supervisor/cycle`: which raw, estimate, command and recorder
//! samples the step held, by instance and seq), the operator requests it handled and the facts
//! its process observed before that step (`/exo/events`: a service's configuration, a foreign
//! publisher, a failed state write, each with the time it was handled at) are applied in their
//! order, then the step runs on the same samples at the same time; its status and relay/watchdog outputs must
//! equal the recorded ones, and every request's answer the recorded answer. The estimator: the
//! recorded raw samples go through a fresh estimator per recorded estimator instance, and every
//! recorded estimate must equal the replayed one for the same raw sample. The configuration and
//! robot come from the recording itself.

use std::collections::HashMap;
use std::path::Path;

use estimator::Estimator;
use exo_config::StackConfig;
use ipc_types::events::{OperatorEvent, SupervisorCycle, cycle_input_bits, event_kind};
use ipc_types::{
    Command, Estimate, FaultCode, RawSensors, RecorderStatus, SafetyOutputs, SafetyState,
    SafetyStatus, ServiceId,
};
use recording::{Recording, Sample};
use robot_model::Robot;
use supervisor::{PersistedState, RestoredState, ShellFact, Supervisor, SupervisorInputs};

/// The first place where the replay does not reach what was recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// What diverged: "supervisor status", "supervisor outputs", "operator request answer",
    /// "estimate".
    pub what: String,
    /// Instance and seq of the recorded sample (the step's seq for the supervisor).
    pub instance: u64,
    pub seq: u64,
    /// Cycle time, ns.
    pub t_ns: u64,
    /// First field that differs, with the recorded and the replayed value.
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} diverges at seq {} (t = {:.3} s, instance {:x}): {} recorded {}, replayed {}",
            self.what,
            self.seq,
            self.t_ns as f64 * 1e-9,
            self.instance,
            self.field,
            self.recorded,
            self.replayed
        )
    }
}

/// What a replay compared.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplayReport {
    /// Supervisor steps replayed and compared (status and outputs).
    pub supervisor_steps: u64,
    /// Supervisor instances (a restarted supervisor is a new one).
    pub supervisor_instances: u64,
    /// Operator requests replayed and compared.
    pub requests: u64,
    /// Facts the supervisor's process observed (configuration reports, foreign publishers,
    /// state writes), fed to the core where they were recorded.
    pub facts: u64,
    /// Steps whose recorded status or outputs are missing from the recording (not compared).
    pub steps_not_compared: u64,
    /// Estimates compared.
    pub estimates: u64,
    pub estimator_instances: u64,
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
}

/// The recording cannot be replayed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReplayError {
    /// The recorded configuration or robot file does not load.
    Configuration(String),
    /// An input a step judged is not in the recording (the recorder lost it).
    MissingInput { step_seq: u64, what: String },
    /// The recording holds no supervisor steps (recorded without `/exo/supervisor/cycle`).
    NoSteps,
}

impl std::fmt::Display for ReplayError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Configuration(e) => write!(f, "the recorded configuration does not load: {e}"),
            Self::MissingInput { step_seq, what } => write!(
                f,
                "supervisor step {step_seq} judged {what}, which is not in the recording"
            ),
            Self::NoSteps => write!(f, "the recording holds no supervisor steps"),
        }
    }
}

impl std::error::Error for ReplayError {}

type Key = (u64, u64);

fn key(h: &ipc_types::Header) -> Key {
    (h.instance, h.seq)
}

/// Everything a replay looks samples up in.
#[derive(Default)]
struct Index {
    raw: HashMap<Key, RawSensors>,
    raw_in_order: Vec<RawSensors>,
    estimate: HashMap<Key, Estimate>,
    estimates_in_order: Vec<Estimate>,
    command: HashMap<Key, Command>,
    recorder: HashMap<Key, RecorderStatus>,
    status: HashMap<Key, SafetyStatus>,
    outputs: HashMap<Key, SafetyOutputs>,
    cycles: Vec<SupervisorCycle>,
    /// Supervisor request and fact events per supervisor instance, in publication order.
    requests: HashMap<u64, Vec<OperatorEvent>>,
}

impl Index {
    fn new(rec: &Recording) -> Index {
        let mut ix = Index::default();
        for m in &rec.messages {
            match &m.sample {
                Sample::Raw(r) => {
                    ix.raw.insert(key(&r.header), *r);
                    ix.raw_in_order.push(*r);
                }
                Sample::Estimate(e) => {
                    ix.estimate.insert(key(&e.header), *e);
                    ix.estimates_in_order.push(*e);
                }
                Sample::Command(c) => {
                    ix.command.insert(key(&c.header), *c);
                }
                Sample::Recorder(r) => {
                    ix.recorder.insert(key(&r.header), *r);
                }
                Sample::Safety(s) => {
                    ix.status.insert(key(&s.header), *s);
                }
                Sample::SafetyOutputs(o) => {
                    ix.outputs.insert(key(&o.header), *o);
                }
                Sample::SupervisorCycle(c) => ix.cycles.push(*c),
                Sample::Event(e)
                    if (e.kind == event_kind::OPERATOR_REQUEST
                        || e.kind == event_kind::SUPERVISOR_INPUT)
                        && e.source == ServiceId::Supervisor.as_u32() =>
                {
                    ix.requests.entry(e.header.instance).or_default().push(*e);
                }
                _ => {}
            }
        }
        for events in ix.requests.values_mut() {
            events.sort_by_key(|e| e.header.seq);
        }
        ix
    }
}

/// The configuration and robot a recording carries.
struct Setup {
    config: StackConfig,
    robot: Robot,
}

fn setup(rec: &Recording) -> Result<Setup, ReplayError> {
    let config: StackConfig = toml::from_str(&rec.metadata.config_text)
        .map_err(|e| ReplayError::Configuration(format!("exo.toml: {e}")))?;
    let robot = Robot::from_toml_str(
        &rec.metadata.robot_text,
        Path::new(&rec.metadata.robot_file),
    )
    .map_err(|e| ReplayError::Configuration(format!("robot.toml: {e}")))?;
    config.validate(&robot).map_err(|e| {
        ReplayError::Configuration(format!("{} = {}: {}", e.key, e.value, e.allowed))
    })?;
    Ok(Setup { config, robot })
}

/// The first field where two samples differ (by their recorded JSON form), if any. The
/// timing stamps (`Header::woke_ns`, `sent_ns`) are the wall clock of the run, not behaviour,
/// and are not compared.
fn first_difference(recorded: &Sample, replayed: &Sample) -> Option<(String, String, String)> {
    let (mut recorded, mut replayed) = (*recorded, *replayed);
    for sample in [&mut recorded, &mut replayed] {
        let header = sample.header_mut();
        *header = header.without_timing();
    }
    let (recorded, replayed) = (&recorded, &replayed);
    if recorded == replayed {
        return None;
    }
    let a: serde_json::Value = serde_json::from_str(&recorded.to_json()).ok()?;
    let b: serde_json::Value = serde_json::from_str(&replayed.to_json()).ok()?;
    if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
        for (k, va) in a {
            let vb = b.get(k).cloned().unwrap_or(serde_json::Value::Null);
            if *va != vb {
                return Some((k.clone(), va.to_string(), vb.to_string()));
            }
        }
    }
    // Equal in JSON but not bit for bit (e.g. a NaN): say so.
    Some((
        "(bits)".into(),
        format!("{recorded:?}"),
        format!("{replayed:?}"),
    ))
}

/// Replays `rec`.
pub fn replay(rec: &Recording) -> Result<ReplayReport, ReplayError> {
    let s = setup(rec)?;
    let ix = Index::new(rec);
    if ix.cycles.is_empty() {
        return Err(ReplayError::NoSteps);
    }
    let mut report = ReplayReport::default();
    replay_supervisor(&s, &ix, &mut report)?;
    if report.divergence.is_none() {
        replay_estimator(&s, &ix, &mut report);
    }
    Ok(report)
}

/// What a supervisor instance started with, as its first status shows it: a fault it did not
/// latch in that step (its time is not the step's) was restored from its predecessor's state.
fn restored_state(first: Option<&SafetyStatus>) -> RestoredState {
    let Some(st) = first else {
        return RestoredState::FirstStart;
    };
    match (st.safety_state(), FaultCode::try_from(st.fault)) {
        (Some(SafetyState::Fault), Ok(fault))
            if fault != FaultCode::None && st.fault_t_ns != st.header.t_ns =>
        {
            RestoredState::Persisted(PersistedState {
                state: SafetyState::Fault,
                fault,
                fault_joint: st.fault_joint,
                fault_value: st.fault_value,
                fault_t_ns: st.fault_t_ns,
            })
        }
        _ => RestoredState::FirstStart,
    }
}

fn replay_supervisor(s: &Setup, ix: &Index, report: &mut ReplayReport) -> Result<(), ReplayError> {
    let mut core: Option<(u64, Supervisor)> = None;
    let mut next_request: HashMap<u64, usize> = HashMap::new();
    for cycle in &ix.cycles {
        let instance = cycle.header.instance;
        let step_seq = cycle.header.seq;
        if core.as_ref().is_none_or(|(i, _)| *i != instance) {
            if step_seq != 0 {
                // The recording started after this supervisor did: its state before is unknown.
                continue;
            }
            let sup = Supervisor::for_deployment(
                &s.config,
                &s.robot,
                instance,
                &restored_state(ix.status.get(&(instance, 0))),
            );
            core = Some((instance, sup));
            report.supervisor_instances += 1;
        }
        let Some((_, sup)) = core.as_mut() else {
            continue;
        };
        // The requests and facts handled before this step, in the order they were handled.
        let events = ix.requests.get(&instance).map_or(&[][..], Vec::as_slice);
        let next = next_request.entry(instance).or_insert(0);
        let mut applied = 0u32;
        while let Some(e) = events
            .get(*next)
            .filter(|e| e.header.source_seq <= step_seq)
        {
            *next += 1;
            if let Some(input) = e.as_supervisor_input() {
                match ShellFact::from_input(&input) {
                    Some(fact) => {
                        sup.observe(&fact);
                        report.facts += 1;
                    }
                    None => {
                        return Err(ReplayError::MissingInput {
                            step_seq,
                            what: format!("a supervisor input of unknown kind {}", input.kind),
                        });
                    }
                }
                continue;
            }
            applied += 1;
            let Some((req, recorded)) = e.as_operator_request() else {
                continue;
            };
            let replayed = if e.came_over_stop_service() {
                sup.handle_stop_request(&req, e.header.t_ns)
            } else {
                sup.handle_request(&req, e.header.t_ns)
            };
            report.requests += 1;
            if replayed != recorded {
                report.divergence = Some(Divergence {
                    what: "operator request answer".into(),
                    instance,
                    seq: step_seq,
                    t_ns: e.header.t_ns,
                    field: "answer".into(),
                    recorded: format!("{recorded:?}"),
                    replayed: format!("{replayed:?}"),
                });
                return Ok(());
            }
        }
        if applied != cycle.requests {
            return Err(ReplayError::MissingInput {
                step_seq,
                what: format!(
                    "{} operator requests ({} are in the recording)",
                    cycle.requests, applied
                ),
            });
        }
        let lookup = |bit: u32, k: Key, map_has: bool, what: &str| -> Result<bool, ReplayError> {
            if cycle.present & bit == 0 {
                return Ok(false);
            }
            if !map_has {
                return Err(ReplayError::MissingInput {
                    step_seq,
                    what: format!("{what} (instance {:x}, seq {})", k.0, k.1),
                });
            }
            Ok(true)
        };
        let raw_k = (cycle.raw_instance, cycle.raw_seq);
        let est_k = (cycle.estimate_instance, cycle.estimate_seq);
        let cmd_k = (cycle.command_instance, cycle.command_seq);
        let rec_k = (cycle.recorder_instance, cycle.recorder_seq);
        let raw = lookup(
            cycle_input_bits::RAW,
            raw_k,
            ix.raw.contains_key(&raw_k),
            "raw sample",
        )?
        .then(|| &ix.raw[&raw_k]);
        let estimate = lookup(
            cycle_input_bits::ESTIMATE,
            est_k,
            ix.estimate.contains_key(&est_k),
            "estimate",
        )?
        .then(|| &ix.estimate[&est_k]);
        let command = lookup(
            cycle_input_bits::COMMAND,
            cmd_k,
            ix.command.contains_key(&cmd_k),
            "command",
        )?
        .then(|| &ix.command[&cmd_k]);
        let recorder = lookup(
            cycle_input_bits::RECORDER,
            rec_k,
            ix.recorder.contains_key(&rec_k),
            "recorder heartbeat",
        )?
        .then(|| &ix.recorder[&rec_k]);
        let inputs = SupervisorInputs {
            raw,
            estimate,
            command,
            recorder,
        };
        let out = sup.step(&inputs, cycle.header.t_ns);
        let k = (instance, step_seq);
        let (Some(status), Some(outputs)) = (ix.status.get(&k), ix.outputs.get(&k)) else {
            report.steps_not_compared += 1;
            continue;
        };
        report.supervisor_steps += 1;
        for (what, recorded, replayed) in [
            (
                "supervisor status",
                Sample::Safety(*status),
                Sample::Safety(out.status),
            ),
            (
                "supervisor outputs",
                Sample::SafetyOutputs(*outputs),
                Sample::SafetyOutputs(out.outputs),
            ),
        ] {
            if let Some((field, rec_v, rep_v)) = first_difference(&recorded, &replayed) {
                report.divergence = Some(Divergence {
                    what: what.into(),
                    instance,
                    seq: step_seq,
                    t_ns: cycle.header.t_ns,
                    field,
                    recorded: rec_v,
                    replayed: rep_v,
                });
                return Ok(());
            }
        }
    }
    Ok(())
}

fn replay_estimator(s: &Setup, ix: &Index, report: &mut ReplayReport) {
    let period_ns = s.config.cycle.period_ns();
    // Estimates per estimator instance, in publication order.
    let mut instances: Vec<(u64, Vec<&Estimate>)> = Vec::new();
    for e in &ix.estimates_in_order {
        match instances.iter_mut().find(|(i, _)| *i == e.header.instance) {
            Some((_, list)) => list.push(e),
            None => instances.push((e.header.instance, vec![e])),
        }
    }
    let raws = &ix.raw_in_order;
    let made_from = |e: &Estimate, r: &RawSensors| {
        r.header.seq == e.header.source_seq && r.header.t_ns == e.header.t_ns
    };
    for (instance, estimates) in instances {
        let mut core = Estimator::new(&s.robot, &s.config.estimator, period_ns, instance);
        // Index of the last raw sample fed, and the seq of the last estimate compared.
        let mut fed: Option<usize> = None;
        let mut last_seq: Option<u64> = None;
        let mut counted = false;
        for e in estimates {
            let from = fed.map_or(0, |f| f + 1);
            let Some(i) = raws[from..]
                .iter()
                .position(|r| made_from(e, r))
                .map(|p| p + from)
            else {
                // Its raw sample is not in the recording: this estimator cannot be followed.
                break;
            };
            // The estimator steps every raw sample it drains and publishes the newest estimate;
            // its seq counts accepted steps, and its 4-deep subscriber drops the oldest when it
            // falls behind. So it drained a contiguous run of at least `steps` samples ending
            // at this one: take the shortest run that reproduces the recorded estimate.
            let steps = last_seq.map_or(e.header.seq + 1, |l| e.header.seq.saturating_sub(l));
            let steps = usize::try_from(steps).unwrap_or(usize::MAX).max(1);
            let available = i + 1 - from;
            if fed.is_none() && e.header.seq != 0 && steps > available {
                // The recording started after this estimator did.
                break;
            }
            let run = |len: usize| {
                let mut c = core.clone();
                let mut out = None;
                for r in &raws[i + 1 - len..=i] {
                    out = Some(c.step(r));
                }
                (c, out)
            };
            let longest = available.min(steps + 4);
            let chosen = (steps.min(available)..=longest)
                .map(run)
                .find(|(_, out)| out.as_ref() == Some(e))
                .unwrap_or_else(|| run(steps.min(available)));
            let (next_core, replayed) = chosen;
            core = next_core;
            fed = Some(i);
            last_seq = Some(e.header.seq);
            if !counted {
                report.estimator_instances += 1;
                counted = true;
            }
            report.estimates += 1;
            let Some(replayed) = replayed else { continue };
            if let Some((field, rec_v, rep_v)) =
                first_difference(&Sample::Estimate(*e), &Sample::Estimate(replayed))
            {
                report.divergence = Some(Divergence {
                    what: "estimate".into(),
                    instance,
                    seq: e.header.seq,
                    t_ns: e.header.t_ns,
                    field,
                    recorded: rec_v,
                    replayed: rep_v,
                });
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Estimate;

    #[test]
    fn replay_compares_behaviour_not_the_wall_clock_stamps_of_the_run() {
        let mut recorded = Estimate::zeroed();
        recorded.header.t_ns = 5_000_000;
        recorded.q[1] = 0.25;
        recorded.header.stamp(123_456, 124_000);
        let mut replayed = recorded;
        replayed.header.stamp(0, 0);
        assert_eq!(
            first_difference(&Sample::Estimate(recorded), &Sample::Estimate(replayed)),
            None
        );
        replayed.q[1] = 0.5;
        let (field, _, _) =
            first_difference(&Sample::Estimate(recorded), &Sample::Estimate(replayed))
                .expect("a changed joint value is a divergence");
        assert_eq!(field, "q");
    }
}
