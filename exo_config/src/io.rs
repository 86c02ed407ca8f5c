//! `[io]` section of the configuration file: io's output gating.

use robot_model::Robot;
use serde::Deserialize;

use crate::{InvalidValue, check_range_u64};

/// `[io]`: settings of io.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IoConfig {
    /// io drives the amplifiers only while the supervisor's latest status is at most this many
    /// cycles older than the cycle being output. Default 3: the status io uses in cycle n is
    /// normally the supervisor's status of cycle n-1 (1 cycle old); 3 tolerates two late statuses
    /// in a row, while a dead supervisor gates the output off within 3 ms at 1 kHz (long before
    /// the hardware watchdog's 30 ms).
    pub status_max_age_cycles: u64,
}

impl Default for IoConfig {
    fn default() -> Self {
        Self {
            status_max_age_cycles: 3,
        }
    }
}

impl IoConfig {
    /// Checks every value against what is allowed for `robot` at cycle period `period_ns`.
    pub fn validate(&self, _robot: &Robot, _period_ns: u64) -> Result<(), InvalidValue> {
        // At least 1: the status of the previous cycle is the freshest io can ever have.
        check_range_u64(
            "io.status_max_age_cycles",
            self.status_max_age_cycles,
            1,
            10,
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_a_zero_age_is_not() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../robots/armin3.toml");
        let robot = Robot::load(&path).unwrap();
        assert_eq!(IoConfig::default().validate(&robot, 1_000_000), Ok(()));
        let e = IoConfig {
            status_max_age_cycles: 0,
        }
        .validate(&robot, 1_000_000)
        .unwrap_err();
        assert_eq!(e.key, "io.status_max_age_cycles");
        let c: IoConfig = toml::from_str("status_max_age_cycles = 2").unwrap();
        assert_eq!(c.status_max_age_cycles, 2);
        assert!(toml::from_str::<IoConfig>("max_age = 2").is_err());
    }
}
