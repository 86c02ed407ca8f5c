//! The supervisor's persisted state: what a restarted supervisor needs to know of the instance
//! before it (was the relay closed when it ended? which fault was latched?), as a small text
//! bound to the boot it was written in, and how a starting supervisor judges what it finds.
//!
//! Pure: encoding, parsing and the judgement only. The process (`crate::process::StateFile`)
//! writes the text to its state file (temporary file, fsync, rename) before it publishes an
//! output with a new state, writes a boot marker (this boot's id) once at start, and reads both
//! at start.
//!
//! # First start after boot
//!
//! The file records the boot id (`/proc/sys/kernel/random/boot_id`) it was written in, and every
//! supervisor writes a boot marker (this boot's id, a second file) at start. A missing state
//! file is a first start only if no supervisor ran in this boot (no marker of this boot):
//! deleting the state file alone therefore means Fault. Deleting the marker too is what the
//! stack's user can still do; the hardware keeps the latch for that case (the safety relay
//! latches every fault the supervisor latches, `SafetyOutputs::fault_latch`), so the restarted
//! supervisor finds `WATCHDOG_LATCHED` and latches `watchdog_tripped`. The checksum catches a
//! damaged or hand-edited file, not a forged one (the user can compute it): the hardware latch
//! is what a forged file cannot undo.

use ipc_types::{FaultCode, NO_JOINT, SafetyState};

/// First line of the state file's text: names the format and its version.
const HEADER: &str = "exo-supervisor-state 2";
/// First line of the boot marker's text.
const MARKER_HEADER: &str = "exo-supervisor-boot 1";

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

/// Why a state file cannot be trusted: the value of [`FaultCode::StateFileInvalid`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateFileProblem {
    /// No state file, but a supervisor already ran in this boot (its marker is there).
    Missing,
    /// It exists but cannot be read, or is not a regular file (a symlink is never followed).
    Unreadable,
    /// Not the format, or its checksum does not match: damaged or edited.
    Malformed,
    /// Well-formed but inconsistent with the boot marker: written in this boot with no
    /// supervisor of this boot before (no marker), or written in an earlier boot although a
    /// supervisor of this boot already ran (it would have rewritten it at start).
    Inconsistent,
}

impl StateFileProblem {
    /// The fault value: 1 missing, 2 unreadable, 3 malformed, 4 inconsistent.
    pub const fn value(self) -> f64 {
        match self {
            Self::Missing => 1.0,
            Self::Unreadable => 2.0,
            Self::Malformed => 3.0,
            Self::Inconsistent => 4.0,
        }
    }

    /// In words, for the log.
    pub const fn text(self) -> &'static str {
        match self {
            Self::Missing => "missing although a supervisor already ran in this boot",
            Self::Unreadable => "unreadable or not a regular file",
            Self::Malformed => "malformed or its checksum does not match",
            Self::Inconsistent => "inconsistent with this boot's marker",
        }
    }
}

/// What a starting supervisor found of its previous instance, for [`crate::Supervisor::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RestoredState {
    /// No persisted state and no supervisor before in this boot: the first start after boot.
    FirstStart,
    /// The state the previous instance persisted last (in this boot, or in an earlier one on
    /// the first start after boot: a fault survives a reboot).
    Persisted(PersistedState),
    /// A state file that cannot be trusted: it may have said anything, so the supervisor
    /// starts in Fault ([`FaultCode::StateFileInvalid`]).
    Invalid(StateFileProblem),
}

/// What the process found at the state file's path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StateFileContent {
    /// Nothing there.
    Missing,
    /// Something that cannot be read as a regular file's bytes.
    Unreadable,
    /// The file's bytes.
    Bytes(Vec<u8>),
}

/// FNV-1a, 64 bit: the checksum of the state file's text (damage and hand edits, not forgery).
fn checksum(text: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A boot id as the kernel writes it: 36 characters of lower-case hex digits and dashes.
pub fn valid_boot_id(id: &str) -> bool {
    id.len() == 36
        && id
            .bytes()
            .all(|b| b == b'-' || b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

impl PersistedState {
    /// The text of the state file, written in boot `boot_id`.
    pub fn encode(&self, boot_id: &str) -> String {
        let body = format!(
            "{HEADER}\nboot_id {boot_id}\nstate {}\nfault {}\nfault_joint {}\nfault_value {}\nfault_t_ns {}\n",
            self.state.name(),
            self.fault.name(),
            self.fault_joint,
            self.fault_value,
            self.fault_t_ns
        );
        let sum = checksum(&body);
        format!("{body}checksum {sum:016x}\n")
    }

    /// Parses [`Self::encode`]'s text into the boot id it was written in and the state; None
    /// for anything else (other keys, order, values, a checksum that does not match, a fault
    /// outside Fault or Fault without one, a non-finite value, a truncated text).
    pub fn parse(text: &str) -> Option<(String, PersistedState)> {
        let (body, sum_line) = text.strip_suffix('\n')?.rsplit_once('\n')?;
        let body = &text[..body.len() + 1];
        let sum = u64::from_str_radix(sum_line.strip_prefix("checksum ")?, 16).ok()?;
        if sum_line.len() != "checksum ".len() + 16 || sum != checksum(body) {
            return None;
        }
        let mut lines = body.lines();
        if lines.next()? != HEADER {
            return None;
        }
        let mut field = |key: &str| -> Option<String> {
            let line = lines.next()?;
            let value = line.strip_prefix(key)?.strip_prefix(' ')?;
            Some(value.to_owned())
        };
        let boot_id = field("boot_id")?;
        let state = SafetyState::from_name(&field("state")?)?;
        let fault = FaultCode::from_name(&field("fault")?)?;
        let fault_joint: u32 = field("fault_joint")?.parse().ok()?;
        let fault_value: f64 = field("fault_value")?.parse().ok()?;
        let fault_t_ns: u64 = field("fault_t_ns")?.parse().ok()?;
        if lines.next().is_some() || !fault_value.is_finite() || !valid_boot_id(&boot_id) {
            return None;
        }
        if (state == SafetyState::Fault) != (fault != FaultCode::None) {
            return None;
        }
        if fault == FaultCode::None && (fault_joint != NO_JOINT || fault_value != 0.0) {
            return None;
        }
        Some((
            boot_id,
            PersistedState {
                state,
                fault,
                fault_joint,
                fault_value,
                fault_t_ns,
            },
        ))
    }
}

/// The boot marker's text: a supervisor ran in boot `boot_id`.
pub fn encode_boot_marker(boot_id: &str) -> String {
    format!("{MARKER_HEADER}\nboot_id {boot_id}\n")
}

/// The boot a marker's text names (None: not a marker).
pub fn parse_boot_marker(text: &str) -> Option<&str> {
    let rest = text
        .strip_prefix(MARKER_HEADER)?
        .strip_prefix("\nboot_id ")?;
    let id = rest.strip_suffix('\n')?;
    valid_boot_id(id).then_some(id)
}

/// How a starting supervisor judges what it found: the state file's `content`, whether a
/// supervisor already ran in this boot (`ran_this_boot`: the marker names this boot; unknown
/// counts as yes), and this boot's id (None: unknown, then no file can be of this boot). See
/// the module documentation.
pub fn judge(
    content: &StateFileContent,
    boot_id: Option<&str>,
    ran_this_boot: bool,
) -> RestoredState {
    let bytes = match content {
        StateFileContent::Missing if ran_this_boot => {
            return RestoredState::Invalid(StateFileProblem::Missing);
        }
        StateFileContent::Missing => return RestoredState::FirstStart,
        StateFileContent::Unreadable => {
            return RestoredState::Invalid(StateFileProblem::Unreadable);
        }
        StateFileContent::Bytes(bytes) => bytes,
    };
    let Some((written_in, state)) = std::str::from_utf8(bytes)
        .ok()
        .and_then(PersistedState::parse)
    else {
        return RestoredState::Invalid(StateFileProblem::Malformed);
    };
    let this_boot = boot_id == Some(written_in.as_str());
    if this_boot == ran_this_boot {
        RestoredState::Persisted(state)
    } else {
        RestoredState::Invalid(StateFileProblem::Inconsistent)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    const BOOT: &str = "d2c3ea5f-e635-41a8-8305-9e35c309b08e";
    const EARLIER: &str = "0f1e2d3c-4b5a-6978-8796-a5b4c3d2e1f0";

    fn fault_state() -> PersistedState {
        PersistedState {
            state: SafetyState::Fault,
            fault: FaultCode::PotRail,
            fault_joint: 2,
            fault_value: 4095.0,
            fault_t_ns: 1_234_567_000,
        }
    }

    fn ready() -> PersistedState {
        PersistedState {
            state: SafetyState::Ready,
            fault: FaultCode::None,
            fault_joint: NO_JOINT,
            fault_value: 0.0,
            fault_t_ns: 0,
        }
    }

    #[test]
    fn every_state_survives_encode_and_parse_with_its_boot() {
        let mut states = vec![fault_state()];
        for state in [
            SafetyState::Off,
            SafetyState::Ready,
            SafetyState::Enabled,
            SafetyState::Stopping,
        ] {
            states.push(PersistedState { state, ..ready() });
        }
        let mut extreme = fault_state();
        extreme.fault_value = -f64::MAX;
        states.push(extreme);
        for s in states {
            assert_eq!(
                PersistedState::parse(&s.encode(BOOT)),
                Some((BOOT.into(), s))
            );
        }
    }

    #[test]
    fn a_truncated_altered_or_inconsistent_text_is_refused() {
        let text = fault_state().encode(BOOT);
        for cut in 0..text.len() {
            assert_eq!(PersistedState::parse(&text[..cut]), None, "cut at {cut}");
        }
        // Every edit breaks the checksum, even one that would parse.
        for bad in [
            text.replace("pot_rail", "encoder_jump"),
            text.replace("state fault", "state ready"),
            text.replace("fault_value 4095", "fault_value 4096"),
            text.replace(BOOT, EARLIER),
            format!("{text}extra 1\n"),
            "\u{0}\u{0}\u{0}".into(),
        ] {
            assert_eq!(PersistedState::parse(&bad), None, "{bad:?}");
        }
        // A hand-written file with a correct checksum but inconsistent content is refused too.
        let forged = |body: String| {
            let sum = checksum(&body);
            format!("{body}checksum {sum:016x}\n")
        };
        let good_body = text.rsplit_once("checksum").unwrap().0.to_owned();
        assert!(PersistedState::parse(&forged(good_body.clone())).is_some());
        for body in [
            good_body.replace("state fault", "state enabled"),
            good_body.replace("pot_rail", "no_such_fault"),
            good_body.replace("fault_value 4095", "fault_value NaN"),
            good_body.replace("exo-supervisor-state 2", "exo-supervisor-state 1"),
            good_body.replace(BOOT, "not-a-boot-id"),
        ] {
            assert_eq!(
                PersistedState::parse(&forged(body.clone())),
                None,
                "{body:?}"
            );
        }
    }

    #[test]
    fn the_boot_marker_names_one_boot() {
        assert_eq!(parse_boot_marker(&encode_boot_marker(BOOT)), Some(BOOT));
        assert_eq!(
            parse_boot_marker("exo-supervisor-boot 1\nboot_id x\n"),
            None
        );
        assert_eq!(parse_boot_marker(""), None);
    }

    fn bytes(text: String) -> StateFileContent {
        StateFileContent::Bytes(text.into_bytes())
    }

    #[test]
    fn a_missing_file_is_a_first_start_only_if_no_supervisor_ran_in_this_boot() {
        let missing = StateFileContent::Missing;
        assert_eq!(
            judge(&missing, Some(BOOT), false),
            RestoredState::FirstStart
        );
        assert_eq!(
            judge(&missing, Some(BOOT), true),
            RestoredState::Invalid(StateFileProblem::Missing)
        );
    }

    #[test]
    fn an_unreadable_or_malformed_file_is_never_taken_as_no_fault() {
        for ran in [false, true] {
            assert_eq!(
                judge(&StateFileContent::Unreadable, Some(BOOT), ran),
                RestoredState::Invalid(StateFileProblem::Unreadable)
            );
            for garbage in [b"state ready\n".to_vec(), vec![0xff, 0xfe]] {
                assert_eq!(
                    judge(&StateFileContent::Bytes(garbage), Some(BOOT), ran),
                    RestoredState::Invalid(StateFileProblem::Malformed)
                );
            }
        }
    }

    #[test]
    fn a_file_of_this_boot_counts_only_with_this_boots_marker() {
        let this_boot = bytes(ready().encode(BOOT));
        assert_eq!(
            judge(&this_boot, Some(BOOT), true),
            RestoredState::Persisted(ready())
        );
        // Written in this boot, but no supervisor of this boot ran: someone else wrote it (or
        // deleted the marker).
        assert_eq!(
            judge(&this_boot, Some(BOOT), false),
            RestoredState::Invalid(StateFileProblem::Inconsistent)
        );
        // Unknown boot id: nothing can be of this boot.
        assert_eq!(
            judge(&this_boot, None, true),
            RestoredState::Invalid(StateFileProblem::Inconsistent)
        );
    }

    #[test]
    fn a_file_of_an_earlier_boot_counts_on_the_first_start_after_boot_and_a_fault_survives() {
        let earlier = bytes(fault_state().encode(EARLIER));
        assert_eq!(
            judge(&earlier, Some(BOOT), false),
            RestoredState::Persisted(fault_state()),
            "the fault survives the reboot"
        );
        // A supervisor of this boot already ran and would have rewritten it.
        assert_eq!(
            judge(&earlier, Some(BOOT), true),
            RestoredState::Invalid(StateFileProblem::Inconsistent)
        );
    }
}
