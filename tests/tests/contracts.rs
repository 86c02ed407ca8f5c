//! Exact service contracts against the real binaries: a service that another process created
//! before the stack with other limits than exo's (room for four command, raw or relay-output
//! publishers, two controller servers) makes every process that opens it refuse to start with
//! exit code 69 and a line naming the service, the key and both values; a stack on services it
//! created itself starts, and a restarted service passes the check against the services that
//! survived it. Every service opens exactly the topic ports the stack's topology declares.

use ipc_topics::StackService;
use std::process::Command;
use std::time::{Duration, Instant};

use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{Deployment, TestStack, deployment, run_bounded};
use ipc_topics::contract::{PubSubContract, RequestResponseContract};
use ipc_topics::requests::{ControllerService, open_or_create_request_service};
use ipc_topics::service_info::ServiceInfoTopic;
use ipc_topics::topics::{
    CommandTopic, DataFactory, RawTopic, SafetyOutputsTopic, Topic, open_or_create_data,
};
use ipc_topics::topology::{self, STAGES, TOPICS, TopicVisitor};
use ipc_types::{SafetyState, ServiceId};
use service_common::{create_node, exit, iceoryx_config, publisher_pids, subscriber_pids};
use std::collections::BTreeMap;

/// Bound for one process that is expected to refuse at once.
const REFUSAL_BOUND: Duration = Duration::from_secs(30);

/// Runs `binary --config <deployment's file> [args]` and returns (exit code, stderr).
fn run(binary: &str, deployment: &Deployment, args: &[&str]) -> (Option<i32>, String) {
    let mut command = Command::new(default_bin_dir().expect("bin dir").join(binary));
    command
        .arg("--config")
        .arg(&deployment.config_path)
        .args(args);
    let (code, _, stderr) = run_bounded(command, REFUSAL_BOUND);
    (code, stderr)
}

/// Asserts that `binary` refused with 69 and a line naming `expected` (service and values).
fn assert_refused(binary: &str, deployment: &Deployment, args: &[&str], expected: &[&str]) {
    let (code, stderr) = run(binary, deployment, args);
    assert_eq!(
        code,
        Some(exit::IPC_FAILURE),
        "{binary} {args:?} did not refuse; stderr: {stderr}"
    );
    let line = stderr
        .lines()
        .find(|l| expected.iter().all(|e| l.contains(e)))
        .unwrap_or_else(|| panic!("{binary}: no line naming {expected:?}; stderr: {stderr}"));
    assert!(line.contains("refused"), "{binary}: {line}");
    eprintln!("{binary} {args:?} refused as it should: {line}");
}

/// Creates topic `T` as a foreign process could before the stack starts: exo's contract, but
/// room for four publishers (iceoryx2 would open it for anyone asking for one).
fn precreate_with_four_publishers<T: Topic>(
    node: &iceoryx2::node::Node<StackService>,
) -> DataFactory<T> {
    let contract = PubSubContract {
        max_publishers: 4,
        ..PubSubContract::of::<T>()
    };
    open_or_create_data::<T>(node, &contract)
        .unwrap_or_else(|e| panic!("pre-creating {}: {e}", T::NAME))
}

/// io's raw data and the supervisor's relay outputs, pre-created with room for four
/// publishers: their publishers and every subscriber refuse, naming the service.
#[test]
fn io_and_supervisor_outputs_created_with_four_publisher_slots_make_their_openers_refuse() {
    let _serial = integration_tests::serial();
    let deployment = deployment("contract_outputs", true, &[]);
    let iox = iceoryx_config(&deployment.loaded.config.ipc).expect("iceoryx2 config");
    let node = create_node("foreign", &iox).expect("node");
    {
        let _raw = precreate_with_four_publishers::<RawTopic>(&node);
        let expected = [
            "exo/raw (publish-subscribe)",
            "max_publishers is 4, exo's contract says 1",
        ];
        for binary in ["io", "estimator", "supervisor", "recorder"] {
            assert_refused(binary, &deployment, &[], &expected);
        }
    }
    {
        let _outputs = precreate_with_four_publishers::<SafetyOutputsTopic>(&node);
        let expected = [
            "exo/hw/safety_out (publish-subscribe)",
            "max_publishers is 4, exo's contract says 1",
        ];
        for binary in ["supervisor", "sim_plant", "recorder"] {
            assert_refused(binary, &deployment, &[], &expected);
        }
    }
    drop(node);
}

#[test]
fn a_command_topic_created_with_four_publisher_slots_makes_every_process_that_opens_it_refuse() {
    let _serial = integration_tests::serial();
    let deployment = deployment("contract_cmd", true, &[]);
    let iox = iceoryx_config(&deployment.loaded.config.ipc).expect("iceoryx2 config");
    let node = create_node("foreign", &iox).expect("node");
    let foreign = precreate_with_four_publishers::<CommandTopic>(&node);

    let expected = [
        "exo/command (publish-subscribe)",
        "max_publishers is 4, exo's contract says 1",
    ];
    // Its publisher, its subscribers, the recorder, and the operator's observers.
    for binary in ["controller", "io", "supervisor", "recorder"] {
        assert_refused(binary, &deployment, &[], &expected);
    }
    assert_refused("exoctl", &deployment, &["status"], &expected);
    drop((foreign, node));
}

#[test]
fn a_controller_request_service_created_with_two_server_slots_makes_its_openers_refuse() {
    let _serial = integration_tests::serial();
    let deployment = deployment("contract_rr", true, &[]);
    let iox = iceoryx_config(&deployment.loaded.config.ipc).expect("iceoryx2 config");
    let node = create_node("foreign", &iox).expect("node");
    let contract = RequestResponseContract {
        max_servers: 2,
        ..RequestResponseContract::of::<ControllerService>()
    };
    let foreign = open_or_create_request_service::<ControllerService>(&node, &contract)
        .expect("pre-creating exo/controller/request");

    let expected = [
        "exo/controller/request (request-response)",
        "max_servers is 2, exo's contract says 1",
    ];
    // The server, and the operator's client (opened for the request it sends).
    assert_refused("controller", &deployment, &[], &expected);
    assert_refused("exoctl", &deployment, &["mode", "hold"], &expected);
    drop((foreign, node));
}

#[test]
fn a_stack_on_its_own_services_starts_and_a_restarted_service_passes_the_check() {
    let mut s = TestStack::start("contract_ok", true, &[]);
    s.wait_state(SafetyState::Ready);
    // An observer opens every topic the stack created.
    let (code, stderr) = run("exoctl", &s.deployment, &["status", "--json"]);
    assert_eq!(code, Some(0), "exoctl status: {stderr}");

    // A restarted controller opens the services that survived it (created by itself and by
    // the others) and must find them as contracted: it publishes commands again.
    s.wait_until("a command", |l| l.command.is_some());
    let first_instance = s.latest.command.map(|c| c.header.instance);
    s.stack
        .signal(ServiceId::Controller, ProcessSignal::Kill)
        .expect("SIGKILL the controller");
    let started = Instant::now();
    while s.stack.restarts(ServiceId::Controller) == 0 {
        s.poll();
        assert!(
            started.elapsed() < integration_tests::WAIT,
            "the controller was not restarted"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    s.wait_until("commands of the restarted controller", |l| {
        l.command
            .is_some_and(|c| Some(c.header.instance) != first_instance)
    });
    assert_eq!(
        s.stack.restarts(ServiceId::Controller),
        1,
        "the restarted controller was refused and restarted again"
    );
}

/// Who publishes and who subscribes on every topic, as iceoryx2 sees the stack's processes
/// (observers of other processes, this test's own, left out).
struct Opened<'a> {
    node: &'a iceoryx2::node::Node<StackService>,
    services: &'a BTreeMap<u32, &'static str>,
    /// topic -> (publishing services, subscribing services), each sorted.
    ports: BTreeMap<&'static str, (Vec<&'static str>, Vec<&'static str>)>,
}

impl TopicVisitor for Opened<'_> {
    fn topic<T: Topic>(&mut self) {
        let named = |pids: Vec<u32>| {
            let mut names: Vec<_> = pids
                .iter()
                .filter_map(|pid| self.services.get(pid).copied())
                .collect();
            names.sort_unstable();
            names
        };
        let publishers = named(publisher_pids::<T>(self.node).expect("publishers"));
        let subscribers = named(subscriber_pids::<T>(self.node).expect("subscribers"));
        self.ports.insert(T::NAME, (publishers, subscribers));
    }
}

/// The topology (`ipc_topics::topology`) is what the binaries open: on every topic the stack's
/// processes publish and subscribe exactly as its stages declare (and every process reports
/// itself on `exo/service_info`).
#[test]
fn every_service_opens_exactly_the_topic_ports_the_topology_declares() {
    let mut s = TestStack::start("contract_topology", true, &[]);
    s.wait_state(SafetyState::Ready);
    let services: BTreeMap<u32, &'static str> = s
        .stack
        .processes()
        .into_iter()
        .map(|(service, pid)| (pid, service.name()))
        .collect();
    let mut running: Vec<_> = services.values().copied().collect();
    running.sort_unstable();
    let mut declared: Vec<_> = STAGES.iter().map(|s| s.name).collect();
    declared.sort_unstable();
    assert_eq!(
        running, declared,
        "the stack runs every stage of the topology"
    );

    let mut opened = Opened {
        node: s.link.node(),
        services: &services,
        ports: BTreeMap::new(),
    };
    topology::visit_topics(&mut opened);
    assert_eq!(opened.ports.len(), TOPICS.len());
    for topic in TOPICS {
        let (publishers, subscribers) = &opened.ports[topic.name];
        let mut expected_publishers = if topic.name == ServiceInfoTopic::NAME {
            declared.clone()
        } else {
            topology::publishers(STAGES, topic.name)
        };
        expected_publishers.sort_unstable();
        let mut expected_subscribers: Vec<_> = topology::subscribers(STAGES, topic.name)
            .iter()
            .map(|(stage, _)| *stage)
            .collect();
        expected_subscribers.sort_unstable();
        assert_eq!(
            publishers, &expected_publishers,
            "publishers of {}",
            topic.name
        );
        assert_eq!(
            subscribers, &expected_subscribers,
            "subscribers of {}",
            topic.name
        );
    }
}
