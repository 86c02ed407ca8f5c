//! The safety state with the data each state holds: a stop's start and peaks, the held
//! posture, when a lowering began, the latched fault. An impossible combination (a hold
//! posture outside Holding, a fault without Fault, a stop that is not in progress) cannot be
//! written, so no step has to keep parallel fields consistent.

use ipc_types::{FaultCode, MAX_JOINTS, NO_JOINT, SafetyState};

use crate::finite_value;
use crate::persist::{RestoredState, StateFileProblem};

/// A latched fault: the check, its joint ([`NO_JOINT`] where none), the value that tripped it
/// and the cycle time it latched at (0: restored from the previous supervisor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Latched {
    pub(crate) code: FaultCode,
    pub(crate) joint: u32,
    pub(crate) value: f64,
    pub(crate) t_ns: u64,
}

/// What the status and the state file say outside Fault.
pub(crate) const NO_FAULT: Latched = Latched {
    code: FaultCode::None,
    joint: NO_JOINT,
    value: 0.0,
    t_ns: 0,
};

/// What follows a controlled stop once the joints are at rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AfterStop {
    /// A pause (dead-man release, soft overspeed): hold the posture with power on.
    Hold,
    /// The end of a session (disable, rest): lower the arm to the rest posture, then Ready.
    Lower,
}

/// A controlled stop in progress (state Stopping).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stop {
    pub(crate) start_ns: u64,
    /// Highest |smoothed speed| per joint since the stop began. Judged against the peak, not
    /// the speed at the stop's start: a joint still accelerating behind its reference when the
    /// stop is commanded goes on speeding up for a few milliseconds (the smoothed speed and the
    /// ramp's first cycles lag), which is not a stop that fails to slow down.
    pub(crate) peak_speed: [f64; MAX_JOINTS],
    pub(crate) then: AfterStop,
    /// A soft limit (soft overspeed) caused it: the SOFT_LIMIT alarm shows during the stop.
    pub(crate) soft: bool,
}

/// A held posture (state Holding): where and when the arm came to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Hold {
    pub(crate) start_ns: u64,
    pub(crate) q: [f64; MAX_JOINTS],
}

/// A lowering to the rest posture in progress (state Lowering). The controller plans the
/// trajectory; the supervisor only bounds how long it may take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Lowering {
    pub(crate) start_ns: u64,
}

/// Where a category 1 fault stop is: the same three steps as a stop, a hold and a lowering,
/// each with its own data, and on the wire the same states (Stopping, Holding, Lowering).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum FaultStep {
    /// The controller's stop ramp decelerates the arm (relay closed).
    Stopping(Stop),
    /// The compliant hold where the stop brought the arm to rest.
    Holding(Hold),
    /// Lowering to the rest posture, only with the dead-man held; the relay opens at rest.
    Lowering(Lowering),
}

/// A category 1 fault stop: the cause is latched (the status shows it) while the drives bring
/// the arm down under control; it ends in Fault with this cause once the arm is at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FaultStop {
    pub(crate) cause: Latched,
    pub(crate) step: FaultStep,
}

/// The supervisor's safety state, each state with its own data; [`Phase::state`] is what the
/// wire, the log and the state file call it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Phase {
    Off,
    Ready,
    Enabled,
    Stopping(Stop),
    Holding(Hold),
    Lowering(Lowering),
    /// A category 1 fault stop (on the wire Stopping, Holding or Lowering, with the cause
    /// latched and `alarm_bits::FAULT_STOP`).
    FaultStop(FaultStop),
    Fault(Latched),
}

impl Phase {
    /// The state's name on the wire.
    pub(crate) fn state(&self) -> SafetyState {
        match self {
            Self::Off => SafetyState::Off,
            Self::Ready => SafetyState::Ready,
            Self::Enabled => SafetyState::Enabled,
            Self::Stopping(_) => SafetyState::Stopping,
            Self::Holding(_) => SafetyState::Holding,
            Self::Lowering(_) => SafetyState::Lowering,
            Self::FaultStop(fs) => match fs.step {
                FaultStep::Stopping(_) => SafetyState::Stopping,
                FaultStep::Holding(_) => SafetyState::Holding,
                FaultStep::Lowering(_) => SafetyState::Lowering,
            },
            Self::Fault(_) => SafetyState::Fault,
        }
    }

    /// The latched fault: in Fault, or the cause of a category 1 fault stop ([`NO_FAULT`]
    /// otherwise).
    pub(crate) fn latched(&self) -> Latched {
        match self {
            Self::Fault(latched) => *latched,
            Self::FaultStop(fs) => fs.cause,
            _ => NO_FAULT,
        }
    }

    /// The controlled stop in progress, of a pause, a session's end or a fault stop.
    pub(crate) fn stop_mut(&mut self) -> Option<&mut Stop> {
        match self {
            Self::Stopping(stop)
            | Self::FaultStop(FaultStop {
                step: FaultStep::Stopping(stop),
                ..
            }) => Some(stop),
            _ => None,
        }
    }

    /// The lowering in progress, of a session's end or a fault stop.
    pub(crate) fn lowering(&self) -> Option<Lowering> {
        match self {
            Self::Lowering(lowering)
            | Self::FaultStop(FaultStop {
                step: FaultStep::Lowering(lowering),
                ..
            }) => Some(*lowering),
            _ => None,
        }
    }

    /// The category 1 fault stop in progress.
    pub(crate) fn fault_stop(&self) -> Option<FaultStop> {
        match self {
            Self::FaultStop(fs) => Some(*fs),
            _ => None,
        }
    }

    /// True in the states in which the relay is closed (power on): the checks that latch only
    /// with the relay closed latch in them (see the crate documentation).
    pub(crate) fn relay_closed(&self) -> bool {
        matches!(
            self,
            Self::Enabled
                | Self::Stopping(_)
                | Self::Holding(_)
                | Self::Lowering(_)
                | Self::FaultStop(_)
        )
    }

    /// The state a supervisor starts in, from what its previous instance left: Off, or Fault
    /// with the persisted fault, or [`FaultCode::SupervisorRestarted`] where the previous one
    /// ended with the relay closed, or [`FaultCode::StateFileInvalid`] where its state file
    /// cannot be trusted.
    pub(crate) fn restored(restored: &RestoredState) -> Phase {
        let fault = |code: FaultCode, value: f64| {
            Phase::Fault(Latched {
                code,
                joint: NO_JOINT,
                value,
                t_ns: 0,
            })
        };
        let restarted = |value: f64| fault(FaultCode::SupervisorRestarted, value);
        let invalid =
            |problem: StateFileProblem| fault(FaultCode::StateFileInvalid, problem.value());
        match restored {
            RestoredState::FirstStart => Phase::Off,
            RestoredState::Invalid(problem) => invalid(*problem),
            RestoredState::Persisted(p) => match p.state {
                SafetyState::Off | SafetyState::Ready => Phase::Off,
                SafetyState::Enabled
                | SafetyState::Stopping
                | SafetyState::Holding
                | SafetyState::Lowering => restarted(f64::from(p.state.as_u32())),
                SafetyState::Fault if p.fault == FaultCode::None => {
                    invalid(StateFileProblem::Malformed)
                }
                SafetyState::Fault => Phase::Fault(Latched {
                    code: p.fault,
                    joint: p.fault_joint,
                    value: finite_value(p.fault_value),
                    t_ns: p.fault_t_ns,
                }),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::persisted;

    #[test]
    fn a_fault_is_reported_only_in_fault_and_power_only_in_the_powered_states() {
        let stop = Stop {
            start_ns: 1,
            peak_speed: [0.0; MAX_JOINTS],
            then: AfterStop::Hold,
            soft: false,
        };
        let hold = Hold {
            start_ns: 1,
            q: [0.0; MAX_JOINTS],
        };
        let fault = Latched {
            code: FaultCode::EncoderJump,
            joint: 2,
            value: 1000.0,
            t_ns: 5,
        };
        let all = [
            (Phase::Off, SafetyState::Off, false),
            (Phase::Ready, SafetyState::Ready, false),
            (Phase::Enabled, SafetyState::Enabled, true),
            (Phase::Stopping(stop), SafetyState::Stopping, true),
            (Phase::Holding(hold), SafetyState::Holding, true),
            (
                Phase::Lowering(Lowering { start_ns: 1 }),
                SafetyState::Lowering,
                true,
            ),
            (Phase::Fault(fault), SafetyState::Fault, false),
        ];
        for (phase, state, powered) in all {
            assert_eq!(phase.state(), state);
            assert_eq!(phase.relay_closed(), powered, "{state}");
            let expected = if state == SafetyState::Fault {
                fault
            } else {
                NO_FAULT
            };
            assert_eq!(phase.latched(), expected, "{state}");
        }
        // A category 1 fault stop: the wire's three powered states, the cause latched in each.
        for (step, state) in [
            (FaultStep::Stopping(stop), SafetyState::Stopping),
            (FaultStep::Holding(hold), SafetyState::Holding),
            (
                FaultStep::Lowering(Lowering { start_ns: 1 }),
                SafetyState::Lowering,
            ),
        ] {
            let phase = Phase::FaultStop(FaultStop { cause: fault, step });
            assert_eq!(phase.state(), state);
            assert!(phase.relay_closed(), "{state}");
            assert_eq!(phase.latched(), fault, "{state}");
        }
    }

    #[test]
    fn a_restart_from_a_powered_state_or_an_untrusted_file_starts_in_fault() {
        assert_eq!(Phase::restored(&RestoredState::FirstStart), Phase::Off);
        assert_eq!(Phase::restored(&persisted(SafetyState::Ready)), Phase::Off);
        for state in [
            SafetyState::Enabled,
            SafetyState::Stopping,
            SafetyState::Holding,
            SafetyState::Lowering,
        ] {
            let phase = Phase::restored(&persisted(state));
            assert_eq!(phase.latched().code, FaultCode::SupervisorRestarted);
            assert_eq!(phase.latched().value, f64::from(state.as_u32()));
        }
        for (restored, value) in [
            (RestoredState::Invalid(StateFileProblem::Missing), 1.0),
            (RestoredState::Invalid(StateFileProblem::Unreadable), 2.0),
            (persisted(SafetyState::Fault), 3.0),
            (RestoredState::Invalid(StateFileProblem::Inconsistent), 4.0),
        ] {
            let phase = Phase::restored(&restored);
            assert_eq!(phase.latched().code, FaultCode::StateFileInvalid);
            assert_eq!(phase.latched().value, value);
        }
    }
}
