//! Real-time setup of a cycle process: SCHED_FIFO priority and locked memory, applied where the
//! process is permitted to, and reported once either way.

use exo_config::{RealtimeConfig, SimMode, StackConfig};
use iceoryx2_bb_posix::memory_lock::{LockMode, MemoryLock};
use iceoryx2_bb_posix::process::Process;
use iceoryx2_bb_posix::scheduler::Scheduler;

/// What the real-time setup achieved, for the log (and later for `exoctl status`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeOutcome {
    /// SCHED_FIFO priority in effect (1..99), if it could be applied.
    pub fifo_priority: Option<u64>,
    pub memory_locked: bool,
    /// Why something was not applied (empty if everything was, or nothing was asked for).
    pub notes: Vec<String>,
}

impl std::fmt::Display for RealtimeOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.fifo_priority {
            Some(p) => write!(f, "SCHED_FIFO priority {p}")?,
            None => write!(f, "default scheduling")?,
        }
        write!(
            f,
            ", memory {}",
            if self.memory_locked {
                "locked"
            } else {
                "not locked"
            }
        )?;
        if !self.notes.is_empty() {
            write!(f, " ({})", self.notes.join("; "))?;
        }
        Ok(())
    }
}

/// Maps a Linux SCHED_FIFO priority (1..99) onto iceoryx2-bb-posix's 0..255 scale.
fn posix_scale(priority: u64) -> u8 {
    let p = priority.clamp(1, 99) as f64;
    ((p - 1.0) * 255.0 / 98.0).round().clamp(0.0, 255.0) as u8
}

/// Applies `[realtime]` to this process (service `name`) in real-time operation.
pub fn apply(name: &str, config: &StackConfig) -> RealtimeOutcome {
    let mut outcome = RealtimeOutcome {
        fifo_priority: None,
        memory_locked: false,
        notes: Vec::new(),
    };
    let rt: &RealtimeConfig = &config.realtime;
    if !rt.enabled {
        outcome.notes.push("disabled in the configuration".into());
        return outcome;
    }
    if config.sim.mode == SimMode::Lockstep {
        outcome.notes.push("not in lockstep".into());
        return outcome;
    }
    if rt.lock_memory {
        let current = MemoryLock::lock_all(LockMode::LockAllPagesCurrentlyMapped);
        let future = MemoryLock::lock_all(LockMode::LockAllPagesThatBecomeMapped);
        match (current, future) {
            (Ok(()), Ok(())) => outcome.memory_locked = true,
            (Err(e), _) | (_, Err(e)) => outcome.notes.push(format!("memory lock refused: {e:?}")),
        }
    }
    if let Some(priority) = rt.priority_of(name) {
        let mut me = Process::from_self();
        match me.set_scheduler(Scheduler::Fifo) {
            Ok(_) => match me.set_priority(posix_scale(priority)) {
                Ok(()) => outcome.fifo_priority = Some(priority),
                Err(e) => outcome.notes.push(format!("priority refused: {e:?}")),
            },
            Err(e) => outcome.notes.push(format!("SCHED_FIFO refused: {e:?}")),
        }
    }
    outcome
}

#[cfg(test)]
mod tests {
    use super::posix_scale;

    #[test]
    fn fifo_priorities_map_onto_the_whole_posix_scale() {
        assert_eq!(posix_scale(1), 0);
        assert_eq!(posix_scale(99), 255);
        assert_eq!(posix_scale(0), 0);
        assert_eq!(posix_scale(200), 255);
        assert!(posix_scale(85) > posix_scale(80));
    }
}
