//! The futex event through iceoryx2's own ports, between two processes: this test binary and
//! a copy of itself started as the notifier (the futex word is mapped at different addresses
//! in the two, so only a shared futex wakes the listener).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::prelude::{NodeBuilder, PortFactory, ServiceName};
use iceoryx2_bb_container::semantic_string::SemanticString;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_bb_system_types::path::Path as IoxPath;

/// Set in the child: the root path to use, and that it is the notifier.
const CHILD_ROOT: &str = "EXO_IPC_SERVICE_TEST_NOTIFIER_ROOT";
const SERVICE: &str = "exo-test/futex-event";
/// Notifications the child sends, each after the parent acknowledged the previous one.
const ROUNDS: usize = 200;

fn config(root: &str) -> Config {
    let mut config = Config::default();
    config.global.prefix = FileName::new(b"exo_futex_test_").expect("prefix");
    config
        .global
        .set_root_path(&IoxPath::new(root.as_bytes()).expect("root path"));
    config
}

fn node(config: &Config) -> iceoryx2::node::Node<ipc_service::Service> {
    NodeBuilder::new()
        .config(config)
        .create::<ipc_service::Service>()
        .expect("node")
}

type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc_service::Service>;

/// The two event services: `ping` from the child to the parent, `pong` back.
fn ping_pong(node: &iceoryx2::node::Node<ipc_service::Service>) -> (EventFactory, EventFactory) {
    let open = |which: &str| {
        node.service_builder(&ServiceName::new(&format!("{SERVICE}/{which}")).expect("name"))
            .event()
            .open_or_create()
            .expect("event service")
    };
    (open("ping"), open("pong"))
}

/// The child: waits for the parent's listener, then notifies on `ping`; after each
/// notification it waits for the parent's `pong` before the next one.
fn run_notifier(root: &str) {
    let node = node(&config(root));
    let (ping, pong) = ping_pong(&node);
    let notifier = ping.notifier_builder().create().expect("notifier");
    let listener = pong.listener_builder().create().expect("listener");
    let give_up = Instant::now() + Duration::from_secs(30);
    while ping.dynamic_config().number_of_listeners() == 0 && Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(5));
    }
    for _ in 0..ROUNDS {
        notifier.notify().expect("notify");
        loop {
            let woke = listener
                .timed_wait(|_| {}, Duration::from_secs(5))
                .expect("wait for pong");
            if woke > 0 {
                break;
            }
            if Instant::now() > give_up {
                std::process::exit(3);
            }
        }
    }
}

#[test]
fn a_notifier_in_another_process_wakes_every_timed_wait() {
    if let Ok(root) = std::env::var(CHILD_ROOT) {
        run_notifier(&root);
        return;
    }
    let root = format!(
        "{}/exo-futex-test-{}/",
        std::env::temp_dir().display(),
        std::process::id()
    );
    std::fs::create_dir_all(&root).expect("root dir");
    let config = config(&root);
    let node = node(&config);
    let (ping, pong) = ping_pong(&node);
    let listener = ping.listener_builder().create().expect("listener");
    let answer = pong.notifier_builder().create().expect("notifier");

    // Before the child exists: a wait without notification ends at its (sub-millisecond)
    // timeout with nothing, neither at once nor after a scheduler tick's worth of sleep only
    // (not a performance bound: this checks that the timeout is honoured at all).
    let started = Instant::now();
    let nothing = listener
        .timed_wait(|_| {}, Duration::from_micros(300))
        .expect("timed wait");
    assert_eq!(nothing, 0);
    assert!(started.elapsed() >= Duration::from_micros(300));

    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "--exact",
            "a_notifier_in_another_process_wakes_every_timed_wait",
        ])
        .env(CHILD_ROOT, &root)
        .stdout(Stdio::null())
        .spawn()
        .expect("start the notifier process");
    let give_up = Instant::now() + Duration::from_secs(60);
    let mut woken = 0;
    while woken < ROUNDS && Instant::now() < give_up {
        if listener
            .timed_wait(|_| {}, Duration::from_millis(500))
            .expect("timed wait")
            > 0
        {
            woken += 1;
            while pong.dynamic_config().number_of_listeners() == 0 && Instant::now() < give_up {
                std::thread::sleep(Duration::from_millis(1));
            }
            answer.notify().expect("answer");
        }
    }
    let status = loop {
        if let Some(status) = child.try_wait().expect("child status") {
            break Some(status);
        }
        if Instant::now() > give_up {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    drop((listener, answer, ping, pong, node));
    let _ = std::fs::remove_dir_all(&root);
    // iceoryx2 keeps its global management segment in /dev/shm under the prefix.
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name()
                .to_string_lossy()
                .starts_with("exo_futex_test_")
            {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    assert_eq!(
        woken, ROUNDS,
        "notifications from the other process were lost"
    );
    assert!(status.is_some_and(|s| s.success()), "notifier: {status:?}");
}
