//! The supervisor's persisted state: what a restarted supervisor needs to know of the instance
//! before it (was the relay closed when it ended? which fault was latched?), as a small text.
//!
//! Pure: encoding and parsing only. The process writes the text to its state file (temporary
//! file, then rename) before it publishes an output with a new state, and reads it at start.

use ipc_types::{FaultCode, NO_JOINT, SafetyState};

/// First line of the text: names the format and its version.
const HEADER: &str = "exo-supervisor-state 1";

/// The state and latched fault one supervisor instance persisted last.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersistedState {
    pub state: SafetyState,
    /// [`FaultCode::None`] unless `state` is Fault.
    pub fault: FaultCode,
    pub fault_joint: u32,
    pub fault_value: f64,
    pub fault_t_ns: u64,
}

/// What a starting supervisor found of its previous instance, for [`crate::Supervisor::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RestoredState {
    /// No persisted state: the first start in this runtime directory.
    FirstStart,
    /// The state the previous instance persisted last.
    Persisted(PersistedState),
    /// A persisted state exists but cannot be read or parsed: it may have said anything, so
    /// the supervisor starts in Fault.
    Unreadable,
}

impl PersistedState {
    /// The text of the state file.
    pub fn encode(&self) -> String {
        format!(
            "{HEADER}\nstate {}\nfault {}\nfault_joint {}\nfault_value {}\nfault_t_ns {}\n",
            self.state.name(),
            self.fault.name(),
            self.fault_joint,
            self.fault_value,
            self.fault_t_ns
        )
    }

    /// Parses [`Self::encode`]'s text; None for anything else (other keys, order, values, a
    /// fault outside Fault or Fault without one, a non-finite value, a truncated text).
    pub fn parse(text: &str) -> Option<PersistedState> {
        let mut lines = text.lines();
        if lines.next()? != HEADER {
            return None;
        }
        let mut field = |key: &str| -> Option<String> {
            let line = lines.next()?;
            let value = line.strip_prefix(key)?.strip_prefix(' ')?;
            Some(value.to_owned())
        };
        let state = SafetyState::from_name(&field("state")?)?;
        let fault = FaultCode::from_name(&field("fault")?)?;
        let fault_joint: u32 = field("fault_joint")?.parse().ok()?;
        let fault_value: f64 = field("fault_value")?.parse().ok()?;
        let fault_t_ns: u64 = field("fault_t_ns")?.parse().ok()?;
        if lines.next().is_some() || !text.ends_with('\n') || !fault_value.is_finite() {
            return None;
        }
        if (state == SafetyState::Fault) != (fault != FaultCode::None) {
            return None;
        }
        if fault == FaultCode::None && (fault_joint != NO_JOINT || fault_value != 0.0) {
            return None;
        }
        Some(PersistedState {
            state,
            fault,
            fault_joint,
            fault_value,
            fault_t_ns,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    fn fault_state() -> PersistedState {
        PersistedState {
            state: SafetyState::Fault,
            fault: FaultCode::PotRail,
            fault_joint: 2,
            fault_value: 4095.0,
            fault_t_ns: 1_234_567_000,
        }
    }

    #[test]
    fn every_state_survives_encode_and_parse() {
        let mut states = vec![fault_state()];
        for state in [
            SafetyState::Off,
            SafetyState::Ready,
            SafetyState::Enabled,
            SafetyState::Stopping,
        ] {
            states.push(PersistedState {
                state,
                fault: FaultCode::None,
                fault_joint: NO_JOINT,
                fault_value: 0.0,
                fault_t_ns: 0,
            });
        }
        let mut extreme = fault_state();
        extreme.fault_value = -f64::MAX;
        states.push(extreme);
        for s in states {
            assert_eq!(PersistedState::parse(&s.encode()), Some(s));
        }
    }

    #[test]
    fn a_truncated_altered_or_inconsistent_text_is_refused() {
        let text = fault_state().encode();
        for cut in 0..text.len() {
            assert_eq!(PersistedState::parse(&text[..cut]), None, "cut at {cut}");
        }
        for bad in [
            text.replace("pot_rail", "no_such_fault"),
            text.replace("state fault", "state enabled"),
            text.replace("fault_value 4095", "fault_value NaN"),
            text.replace("exo-supervisor-state 1", "exo-supervisor-state 2"),
            text.replace("fault_joint 2", "fault_joint -1"),
            format!("{text}extra 1\n"),
            "\u{0}\u{0}\u{0}".into(),
        ] {
            assert_eq!(PersistedState::parse(&bad), None, "{bad:?}");
        }
    }
}
