//! The hardware seam: the robot's electronics as io sees them. The simulated robot's backend
//! is here; a backend for I/O cards (EtherCAT, say) is a further implementation of the same
//! three calls and is then the cycle's clock master (an absolute-deadline timer) instead of
//! the plant's samples.

use std::time::Duration;

use anyhow::Result;
use cycle::{RxPort, TxPort};
use exo_config::IoBackend;
use ipc_types::{AmpOutputs, HwSensors};

/// The backends io has a driver for.
pub const AVAILABLE: [IoBackend; 1] = [IoBackend::SimPlant];

/// Why io cannot drive `backend` (`io.backend`), or `None` if it has a driver for it: a text
/// naming the key, the value and what is available, for the configuration exit code. Accepted
/// by the configuration so that a hardware deployment can be written and every other service
/// runs with it in real time; io itself must not pretend to drive electronics it cannot reach.
pub fn unavailable(backend: IoBackend) -> Option<String> {
    if AVAILABLE.contains(&backend) {
        return None;
    }
    let available: Vec<String> = AVAILABLE
        .iter()
        .map(|b| format!("{:?}", b.name()))
        .collect();
    Some(format!(
        "key `io.backend` has value {:?}: io has no driver for it yet; available: {}",
        backend.name(),
        available.join(", ")
    ))
}

/// Encoder counters, ADCs and digital inputs to read, amplifier enables and analogue setpoints
/// to write. Nothing else in the stack touches them.
pub trait HardwareBackend {
    /// The newest sample of the electronics, waiting up to `timeout` for one.
    fn read(&mut self, timeout: Duration) -> Result<Option<HwSensors>>;
    /// Writes the amplifier enables and setpoints.
    fn write(&mut self, outputs: &AmpOutputs) -> Result<()>;
    /// Drops every enable line and zeroes every setpoint, whatever the cycle (on the way out).
    fn disable(&mut self) -> Result<()>;
}

/// The simulated robot's electronics: the plant's sensor samples and amplifier inputs as two
/// ports. The plant's samples set the pace, and it applies an output only in the cycle it is
/// stamped for.
#[derive(Debug)]
pub struct SimBackend<'a> {
    sensors: &'a dyn RxPort<HwSensors>,
    amplifiers: &'a dyn TxPort<AmpOutputs>,
    /// Time of the newest sample read, and the cycle period.
    last_t_ns: u64,
    period_ns: u64,
}

impl<'a> SimBackend<'a> {
    pub fn new(
        sensors: &'a dyn RxPort<HwSensors>,
        amplifiers: &'a dyn TxPort<AmpOutputs>,
        period_ns: u64,
    ) -> SimBackend<'a> {
        SimBackend {
            sensors,
            amplifiers,
            last_t_ns: 0,
            period_ns,
        }
    }
}

impl HardwareBackend for SimBackend<'_> {
    fn read(&mut self, timeout: Duration) -> Result<Option<HwSensors>> {
        let mut sample = self.sensors.latest()?;
        if sample.is_none() {
            self.sensors.wait(timeout)?;
            sample = self.sensors.latest()?;
        }
        if let Some(s) = &sample {
            self.last_t_ns = s.header.t_ns;
        }
        Ok(sample)
    }

    fn write(&mut self, outputs: &AmpOutputs) -> Result<()> {
        self.amplifiers.send(outputs)
    }

    fn disable(&mut self) -> Result<()> {
        // No joints, no enables: the plant's amplifiers drive nothing from the next cycle on
        // (and drop out by themselves once io's outputs stop).
        let mut off = AmpOutputs::zeroed();
        off.header.t_ns = self.last_t_ns.saturating_add(self.period_ns);
        self.amplifiers.send(&off)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_simulated_plant_has_a_driver_and_the_refusal_names_key_value_and_choice() {
        assert_eq!(unavailable(IoBackend::SimPlant), None);
        let Some(text) = unavailable(IoBackend::Ethercat) else {
            panic!("ethercat has no driver yet");
        };
        assert!(text.contains("io.backend"), "{text}");
        assert!(text.contains("\"ethercat\""), "{text}");
        assert!(text.contains("available: \"sim_plant\""), "{text}");
    }
}
