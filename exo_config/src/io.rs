//! `[io]` section of the configuration file: what io drives (`backend`) and its output gating.

use robot_model::Robot;
use serde::Deserialize;

use crate::{InvalidValue, check_range_u64};

/// What io drives: the robot's electronics behind the hardware seam (`io::hardware`). It also
/// decides how the deployment keeps time ([`crate::StackConfig::timing`]): real hardware always
/// runs in real time; only the simulated plant may run in lockstep (`[sim]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IoBackend {
    /// The simulated plant's electronics over iceoryx2 (`sim_plant`, `[sim]`): test benches,
    /// the demo, the tests.
    SimPlant,
    /// The robot's electronics over EtherCAT. Accepted so that a hardware deployment's file can
    /// be written and validated, and so that every other service runs with it in real time;
    /// there is no driver yet, and io refuses to start with it (exit 78).
    Ethercat,
}

impl IoBackend {
    /// Every backend, in the configuration's spelling.
    pub const ALL: [IoBackend; 2] = [IoBackend::SimPlant, IoBackend::Ethercat];

    /// The configuration's spelling.
    pub const fn name(self) -> &'static str {
        match self {
            Self::SimPlant => "sim_plant",
            Self::Ethercat => "ethercat",
        }
    }

    /// True for the simulated plant, the one backend `[sim]` applies to.
    pub const fn is_simulated(self) -> bool {
        matches!(self, Self::SimPlant)
    }

    /// What the allowed values are, for error messages.
    pub fn allowed() -> String {
        let names: Vec<String> = Self::ALL
            .iter()
            .map(|b| format!("{:?}", b.name()))
            .collect();
        format!(
            "{} (the simulated plant over iceoryx2, or the robot's electronics over EtherCAT)",
            names.join(" or ")
        )
    }
}

/// `[io]`: settings of io.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IoConfig {
    /// What io drives. Required in every configuration file (a loaded file without it is
    /// refused, see [`crate::StackConfig::load`]): a medical device must not guess that it is
    /// driving a simulation, and the answer decides whether the stack runs in real time. The
    /// value a file without it would take here, for configurations that never come from a
    /// file (unit tests) and recordings from before the key existed (all of the simulated
    /// plant), is the simulated plant.
    pub backend: IoBackend,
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
            backend: IoBackend::SimPlant,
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
            ..IoConfig::default()
        }
        .validate(&robot, 1_000_000)
        .unwrap_err();
        assert_eq!(e.key, "io.status_max_age_cycles");
        let c: IoConfig = toml::from_str("status_max_age_cycles = 2").unwrap();
        assert_eq!(c.status_max_age_cycles, 2);
        assert!(toml::from_str::<IoConfig>("max_age = 2").is_err());
    }

    #[test]
    fn backends_are_spelled_as_in_the_file_and_only_the_plant_is_simulated() {
        for backend in IoBackend::ALL {
            let c: IoConfig = toml::from_str(&format!("backend = {:?}", backend.name())).unwrap();
            assert_eq!(c.backend, backend);
            assert!(IoBackend::allowed().contains(backend.name()));
        }
        assert!(IoBackend::SimPlant.is_simulated());
        assert!(!IoBackend::Ethercat.is_simulated());
        let e = toml::from_str::<IoConfig>("backend = \"canopen\"").unwrap_err();
        assert!(e.to_string().contains("canopen"), "{e}");
    }
}
