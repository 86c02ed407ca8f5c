//! recorder process: subscribes to every topic of the stack and writes every sample to MCAP.
//!
//! Wiring only: it opens a subscriber of every topic (buffer `RECORDER_BUFFER`) and the
//! heartbeat's publisher, loads the recording key (`recorder::recording_key`) and runs the
//! recorder's threads (`recorder::run`: receive, bounded queue, writer and files) until
//! SIGTERM/SIGINT, which finish the file. The recorder takes no publisher slot of any stack
//! topic, and no publisher of the stack ever waits for it (safe overflow).

use ipc_topics::StackService;
use std::path::PathBuf;

use anyhow::{Context, Result};
use exo_config::LoadedConfig;
use iceoryx2::node::Node;
use ipc_topics::events::{OperatorEventTopic, SupervisorCycleTopic};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::{
    AmpOutputsTopic, ClockTopic, CommandTopic, EstimateTopic, GroundTruthTopic, HwSensorsTopic,
    RECORDER_BUFFER, RawTopic, SafetyOutputsTopic, SafetyStatusTopic, Topic,
};
use recorder::receive::Drain;
use recorder::recording_key::load_key;
use recording::{Sample, SessionMetadata};
use service_common::{
    MonotonicClock, Presence, Receiver, Sender, SetupRefused, log, termination_requested,
};

const NAME: &str = "recorder";

fn main() {
    service_common::run_service(NAME, run)
}

fn log_line(message: &str) {
    log(NAME, message)
}

/// A subscriber of one topic that hands its samples on as [`Sample`]s.
struct Tap<T: Topic> {
    rx: Receiver<T>,
    wrap: fn(T::Payload) -> Sample,
}

impl<T: Topic> Drain for Tap<T> {
    fn drain_into(&self, each: &mut dyn FnMut(Sample)) -> Result<usize> {
        self.rx.drain(|p| each((self.wrap)(*p)))
    }
}

fn tap<T: Topic + 'static>(
    node: &Node<StackService>,
    wrap: fn(T::Payload) -> Sample,
) -> Result<Box<dyn Drain>> {
    Ok(Box::new(Tap::<T> {
        rx: Receiver::open(node, RECORDER_BUFFER)?,
        wrap,
    }))
}

/// SIGTERM/SIGINT stop the recorder; every loop iteration tells systemd it is alive.
struct RecorderShell(Presence);

impl cycle::Shell for RecorderShell {
    fn stop(&self) -> bool {
        termination_requested()
    }

    fn tick(&mut self) {
        self.0.tick();
    }
}

fn run(loaded: &LoadedConfig, node: &Node<StackService>) -> Result<()> {
    let cfg = &loaded.config.recorder;
    let dir = cfg.directory_for(&loaded.path);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating the recordings folder {}", dir.display()))?;
    let robot_text = std::fs::read_to_string(&loaded.robot_path)
        .with_context(|| format!("reading {}", loaded.robot_path.display()))?;
    let credentials = std::env::var_os("CREDENTIALS_DIRECTORY").map(PathBuf::from);
    let key = load_key(loaded, credentials.as_deref(), &dir, log_line)
        .map_err(|e| SetupRefused(e.to_string()))?;
    let session = SessionMetadata::new(
        loaded,
        &robot_text,
        env!("CARGO_PKG_VERSION"),
        recorder::GIT_COMMIT,
        service_common::instance_id(),
    );

    // Subscribers only: the recorder takes no publisher slot of any stack topic.
    let taps: Vec<Box<dyn Drain>> = vec![
        tap::<HwSensorsTopic>(node, Sample::HwSensors)?,
        tap::<RawTopic>(node, Sample::Raw)?,
        tap::<AmpOutputsTopic>(node, Sample::AmpOutputs)?,
        tap::<SafetyOutputsTopic>(node, Sample::SafetyOutputs)?,
        tap::<EstimateTopic>(node, Sample::Estimate)?,
        tap::<CommandTopic>(node, Sample::Command)?,
        tap::<SafetyStatusTopic>(node, Sample::Safety)?,
        tap::<ClockTopic>(node, Sample::Clock)?,
        tap::<GroundTruthTopic>(node, Sample::Truth)?,
        tap::<OperatorEventTopic>(node, Sample::Event)?,
        tap::<SupervisorCycleTopic>(node, Sample::SupervisorCycle)?,
    ];
    let status = Sender::<RecorderStatusTopic>::open(node)?;
    let mut shell = RecorderShell(Presence::announce(NAME, node)?);
    let setup = recorder::Setup::from_config(cfg, session, key, dir);
    recorder::run(setup, &taps, &status, MonotonicClock, &mut shell, log_line)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_topics::topics::{GroundTruthTopic, Topic};
    use recording::Stream;

    /// The MCAP topic a stream's channel is named by (the recording crate's, part of the file
    /// format) is `/` and the service the receive side takes it from.
    #[test]
    fn every_stream_is_recorded_under_the_name_of_the_service_it_comes_from() {
        fn recorded<T: Topic>() -> String {
            format!("/{}", T::NAME)
        }
        let pairs = [
            (Stream::HwSensors, recorded::<HwSensorsTopic>()),
            (Stream::AmpOutputs, recorded::<AmpOutputsTopic>()),
            (Stream::SafetyOutputs, recorded::<SafetyOutputsTopic>()),
            (Stream::Raw, recorded::<RawTopic>()),
            (Stream::Estimate, recorded::<EstimateTopic>()),
            (Stream::Command, recorded::<CommandTopic>()),
            (Stream::Safety, recorded::<SafetyStatusTopic>()),
            (Stream::Clock, recorded::<ClockTopic>()),
            (Stream::Truth, recorded::<GroundTruthTopic>()),
            (Stream::Event, recorded::<OperatorEventTopic>()),
            (Stream::SupervisorCycle, recorded::<SupervisorCycleTopic>()),
            (Stream::Recorder, recorded::<RecorderStatusTopic>()),
        ];
        assert_eq!(pairs.len(), Stream::ALL.len());
        for (stream, name) in pairs {
            assert_eq!(stream.topic(), name, "{stream:?}");
        }
    }
}
