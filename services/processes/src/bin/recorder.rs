//! recorder process: subscribes to every topic of the stack and writes every sample to MCAP.
//!
//! Wiring only: it opens a subscriber of every topic the topology marks recorded
//! (`ipc_topics::topology`, buffer `RECORDER_BUFFER`) and the heartbeat's publisher, loads the recording key (`recorder::recording_key`) and runs the
//! recorder's threads (`recorder::run`: receive, bounded queue, writer and files) until
//! SIGTERM/SIGINT, which finish the file. The recorder takes no publisher slot of any stack
//! topic, and no publisher of the stack ever waits for it (safe overflow).

use ipc_topics::StackService;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use exo_config::LoadedConfig;
use iceoryx2::node::Node;
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::Topic;
use ipc_topics::topology::{Recorded, RecordedVisitor, Recorder as RecorderStage, visit_recorded};
use recorder::receive::Drain;
use recorder::recording_key::load_key;
use recording::{Sample, SessionMetadata};
use service_common::{
    MonotonicClock, Presence, Receiver, SetupRefused, StagePorts, log, termination_requested,
};
use std::any::Any;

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

/// The recording's stream of payload `P`: the [`Sample`] variant that carries it (each payload
/// type has one). None for a payload the recording format has no stream for.
fn stream_of<P: 'static>() -> Option<fn(P) -> Sample> {
    let streams: [&dyn Any; 11] = [
        &(Sample::HwSensors as fn(_) -> _),
        &(Sample::Raw as fn(_) -> _),
        &(Sample::AmpOutputs as fn(_) -> _),
        &(Sample::SafetyOutputs as fn(_) -> _),
        &(Sample::Estimate as fn(_) -> _),
        &(Sample::Command as fn(_) -> _),
        &(Sample::Safety as fn(_) -> _),
        &(Sample::Clock as fn(_) -> _),
        &(Sample::Truth as fn(_) -> _),
        &(Sample::Event as fn(_) -> _),
        &(Sample::SupervisorCycle as fn(_) -> _),
    ];
    streams
        .iter()
        .find_map(|s| s.downcast_ref::<fn(P) -> Sample>().copied())
}

/// Opens a tap of every topic the topology marks recorded (`ipc_topics::topology`), with the
/// recorder's subscription (buffer `RECORDER_BUFFER`).
struct OpenTaps<'n> {
    ports: StagePorts<'n, RecorderStage>,
    taps: Result<Vec<Box<dyn Drain>>>,
}

impl RecordedVisitor for OpenTaps<'_> {
    fn recorded<T: Recorded>(&mut self) {
        let Ok(taps) = &mut self.taps else { return };
        let tap = stream_of::<T::Payload>()
            .ok_or_else(|| anyhow!("the recording has no stream for {}", T::NAME))
            .and_then(|wrap| {
                Ok(Box::new(Tap::<T> {
                    rx: self.ports.subscriber::<T>()?,
                    wrap,
                }) as Box<dyn Drain>)
            });
        match tap {
            Ok(tap) => taps.push(tap),
            Err(e) => self.taps = Err(e),
        }
    }
}

/// A tap of every recorded topic.
fn open_taps(node: &Node<StackService>) -> Result<Vec<Box<dyn Drain>>> {
    let mut open = OpenTaps {
        ports: StagePorts::new(node),
        taps: Ok(Vec::new()),
    };
    visit_recorded(&mut open);
    open.taps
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
    let taps = open_taps(node)?;
    let status = StagePorts::<RecorderStage>::new(node).publisher::<RecorderStatusTopic>()?;
    let mut shell = RecorderShell(Presence::announce(NAME, node)?);
    let setup = recorder::Setup::from_config(cfg, session, key, dir);
    recorder::run(setup, &taps, &status, MonotonicClock, &mut shell, log_line)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_topics::events::{OperatorEventTopic, SupervisorCycleTopic};
    use ipc_topics::topics::{
        AmpOutputsTopic, ClockTopic, CommandTopic, EstimateTopic, GroundTruthTopic, HwSensorsTopic,
        RawTopic, SafetyOutputsTopic, SafetyStatusTopic,
    };
    use ipc_topics::topology::TOPICS;
    use recording::Stream;

    /// The topics the recorder taps, with whether the recording has a stream for each.
    struct Tapped(Vec<(&'static str, bool)>);

    impl RecordedVisitor for Tapped {
        fn recorded<T: Recorded>(&mut self) {
            self.0.push((T::NAME, stream_of::<T::Payload>().is_some()));
        }
    }

    /// The recorder taps every topic the topology marks recorded, each into a stream of the
    /// recording, and no other.
    #[test]
    fn every_recorded_topic_has_a_stream_of_the_recording() {
        let mut tapped = Tapped(Vec::new());
        visit_recorded(&mut tapped);
        let recorded: Vec<_> = TOPICS
            .iter()
            .filter(|t| t.recorded)
            .map(|t| t.name)
            .collect();
        assert_eq!(
            tapped.0.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
            recorded
        );
        for (topic, has_stream) in &tapped.0 {
            assert!(has_stream, "the recording has no stream for {topic}");
        }
        assert!(stream_of::<ipc_types::service_info::ServiceInfo>().is_none());
    }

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
