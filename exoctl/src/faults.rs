//! Naming and injecting faults: the plant's (sensor, amplifier, relay, watchdog, external
//! torque, e-stop, dead-man) and message faults in a service's shell, for `exoctl inject` and
//! the fault campaign.

use anyhow::{Result, anyhow, bail};
use ipc_types::requests::sim_kind;
use ipc_types::tamper::{TamperRequest, tamper_kind, tamper_stream};
use ipc_types::{NO_JOINT, PlantFault, RejectReason, ServiceId};

use crate::link::Link;

/// A fault that can be injected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultSpec {
    /// A fault of the simulated robot or its electronics.
    Plant(PlantFault),
    /// The e-stop is pressed.
    Estop,
    /// The therapist lets go of the dead-man button.
    DeadmanRelease,
    /// A message fault in a service's shell ([`tamper_kind`]) on one of its output streams.
    Message {
        service: ServiceId,
        stream: u32,
        kind: u32,
    },
}

/// Services that take message faults, with the command-line name of each of their streams.
const MESSAGE_TARGETS: &[(&str, ServiceId, u32)] = &[
    ("io", ServiceId::Io, tamper_stream::PRIMARY),
    ("io_amp", ServiceId::Io, tamper_stream::SECONDARY),
    ("estimator", ServiceId::Estimator, tamper_stream::PRIMARY),
    ("controller", ServiceId::Controller, tamper_stream::PRIMARY),
    ("supervisor", ServiceId::Supervisor, tamper_stream::PRIMARY),
    (
        "supervisor_out",
        ServiceId::Supervisor,
        tamper_stream::SECONDARY,
    ),
];

impl FaultSpec {
    /// Parses `encoder_jump`, `estop`, `deadman_release`, or `<stream>:<kind>` such as
    /// `controller:freeze` or `io_amp:nan`.
    pub fn parse(text: &str) -> Result<FaultSpec> {
        if let Some((target, kind)) = text.split_once(':') {
            let (_, service, stream) = MESSAGE_TARGETS
                .iter()
                .find(|(n, _, _)| *n == target)
                .ok_or_else(|| {
                    let names: Vec<&str> = MESSAGE_TARGETS.iter().map(|t| t.0).collect();
                    anyhow!(
                        "unknown stream {target:?} in {text:?}; one of: {}",
                        names.join(", ")
                    )
                })?;
            let kind = tamper_kind::from_name(kind).ok_or_else(|| {
                let names: Vec<&str> = tamper_kind::NAMES.iter().map(|k| k.1).collect();
                anyhow!(
                    "unknown message fault {kind:?} in {text:?}; one of: {}",
                    names.join(", ")
                )
            })?;
            return Ok(FaultSpec::Message {
                service: *service,
                stream: *stream,
                kind,
            });
        }
        match text {
            "estop" => return Ok(FaultSpec::Estop),
            "deadman_release" => return Ok(FaultSpec::DeadmanRelease),
            _ => {}
        }
        match PlantFault::from_name(text) {
            Some(PlantFault::None) | None => {
                let names: Vec<&str> = PlantFault::ALL
                    .iter()
                    .filter(|f| **f != PlantFault::None)
                    .map(|f| f.name())
                    .collect();
                bail!(
                    "unknown fault {text:?}; one of: {}, estop, deadman_release, or <stream>:<kind> with stream one of {} (e.g. controller:freeze)",
                    names.join(", "),
                    MESSAGE_TARGETS
                        .iter()
                        .map(|t| t.0)
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
            Some(f) => Ok(FaultSpec::Plant(f)),
        }
    }

    /// The name [`FaultSpec::parse`] reads.
    pub fn name(&self) -> String {
        match self {
            FaultSpec::Plant(f) => f.name().to_string(),
            FaultSpec::Estop => "estop".into(),
            FaultSpec::DeadmanRelease => "deadman_release".into(),
            FaultSpec::Message {
                service,
                stream,
                kind,
            } => {
                let target = MESSAGE_TARGETS
                    .iter()
                    .find(|(_, s, st)| s == service && st == stream)
                    .map_or("?", |t| t.0);
                format!("{target}:{}", tamper_kind::name(*kind).unwrap_or("?"))
            }
        }
    }
}

/// One injection: what, where, how much, from when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    pub fault: FaultSpec,
    /// Joint (or F/T sensor) index; ignored by faults of the whole plant.
    pub joint: u32,
    /// Size (unit depends on the fault; see `PlantFault` and `tamper_kind`).
    pub magnitude: f64,
    /// Plant time (ns) at which it starts.
    pub at_ns: u64,
    /// How long a plant fault lasts (0 = until cleared).
    pub duration_ns: u64,
    /// Samples a message fault affects (0 = until cleared).
    pub count: u32,
}

/// Sends the injection to the plant or the service; an error if it is refused or unanswered.
pub fn inject(link: &Link, injection: &Injection) -> Result<()> {
    let refused = |reason: u32| {
        let text =
            RejectReason::try_from(reason).map_or_else(|e| e.to_string(), |r| r.name().into());
        anyhow!("{} refused: {text}", injection.fault.name())
    };
    match injection.fault {
        FaultSpec::Plant(fault) => {
            let r = link.inject(
                fault,
                injection.joint,
                injection.magnitude,
                injection.at_ns,
                injection.duration_ns,
            )?;
            if r.accepted != 1 {
                return Err(refused(r.reason));
            }
        }
        FaultSpec::Estop | FaultSpec::DeadmanRelease => {
            let (kind, magnitude) = if injection.fault == FaultSpec::Estop {
                (sim_kind::ESTOP, 1.0)
            } else {
                (sim_kind::DEADMAN, 0.0)
            };
            let r = link.sim(ipc_types::requests::SimRequest {
                kind,
                joint: NO_JOINT,
                magnitude,
                at_ns: injection.at_ns,
                ..Default::default()
            })?;
            if r.accepted != 1 {
                return Err(refused(r.reason));
            }
        }
        FaultSpec::Message {
            service,
            stream,
            kind,
        } => {
            let r = link
                .tamper(
                    service,
                    TamperRequest {
                        kind,
                        stream,
                        joint: injection.joint,
                        count: injection.count,
                        magnitude: injection.magnitude,
                        at_ns: injection.at_ns,
                    },
                )
                .map_err(|e| {
                    e.context(format!(
                        "{service} did not answer: message faults need `sim.fault_injection = true` in the deployment"
                    ))
                })?;
            if r.accepted != 1 {
                return Err(refused(r.reason));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_fault_name_parses_back_to_itself() {
        for f in PlantFault::ALL.iter().filter(|f| **f != PlantFault::None) {
            let spec = FaultSpec::parse(f.name()).unwrap();
            assert_eq!(spec, FaultSpec::Plant(*f));
            assert_eq!(spec.name(), f.name());
        }
        for text in [
            "estop",
            "deadman_release",
            "controller:freeze",
            "io_amp:nan",
            "supervisor_out:pulse_fast",
        ] {
            assert_eq!(FaultSpec::parse(text).unwrap().name(), text);
        }
    }

    #[test]
    fn unknown_names_are_refused_with_the_choices() {
        let e = FaultSpec::parse("encoder_jmp").unwrap_err().to_string();
        assert!(e.contains("encoder_jump") && e.contains("estop"), "{e}");
        let e = FaultSpec::parse("plant:nan").unwrap_err().to_string();
        assert!(e.contains("io_amp"), "{e}");
        let e = FaultSpec::parse("io:melt").unwrap_err().to_string();
        assert!(e.contains("freeze"), "{e}");
        assert!(FaultSpec::parse("none").is_err());
    }
}
