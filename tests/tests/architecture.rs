//! The dependency rules of ARCHITECTURE.md, checked over `cargo metadata`.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

fn workspace_dependencies() -> BTreeMap<String, BTreeSet<String>> {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(integration_tests::repo_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata is JSON");
    let mut deps = BTreeMap::new();
    for p in v["packages"].as_array().expect("packages") {
        let name = p["name"].as_str().expect("name").to_string();
        let list = p["dependencies"]
            .as_array()
            .expect("dependencies")
            .iter()
            .filter(|d| d["kind"].is_null())
            .filter_map(|d| d["name"].as_str().map(str::to_string))
            .collect();
        deps.insert(name, list);
    }
    deps
}

/// The service cores: each service's step functions and its cycle, one crate each.
const SERVICES: [&str; 6] = [
    "io",
    "estimator",
    "controller",
    "supervisor",
    "sim_plant",
    "recorder",
];

/// Crates that open, name or wire iceoryx2 ports: only the processes may use them.
fn is_ipc_wiring(dependency: &str) -> bool {
    dependency.starts_with("iceoryx2") || dependency == "service_common"
}

#[test]
fn ipc_types_depends_on_nothing_but_iceoryx2() {
    let deps = workspace_dependencies();
    let ipc = &deps["ipc_types"];
    assert_eq!(
        ipc.iter().collect::<Vec<_>>(),
        vec!["iceoryx2"],
        "ipc_types depends on {ipc:?}"
    );
}

#[test]
fn the_robot_model_does_no_ipc() {
    let deps = workspace_dependencies();
    let model = &deps["robot_model"];
    assert!(
        !model.iter().any(|d| is_ipc_wiring(d) || d == "ipc_types"),
        "{model:?}"
    );
}

#[test]
fn no_service_depends_on_another_service() {
    let deps = workspace_dependencies();
    for s in SERVICES {
        for other in SERVICES {
            assert!(!deps[s].contains(other), "{s} depends on {other}");
        }
    }
}

#[test]
fn the_service_cores_and_their_ports_do_no_ipc_only_the_processes_do() {
    // The cores reach iceoryx2 only through ipc_types' payload types (their ZeroCopySend
    // derive); the ports they run over are the cycle crate's traits, which iceoryx2 (in
    // service_common), the benchmark's transports and the unit tests' memory implement.
    let deps = workspace_dependencies();
    for s in SERVICES.iter().chain(&["cycle"]) {
        let wiring: Vec<_> = deps[*s].iter().filter(|d| is_ipc_wiring(d)).collect();
        assert!(wiring.is_empty(), "{s} depends on {wiring:?}");
    }
    assert_eq!(
        deps["cycle"].iter().collect::<Vec<_>>(),
        vec!["anyhow"],
        "the port traits depend on nothing of the stack"
    );
    let processes = &deps["processes"];
    for s in SERVICES {
        assert!(processes.contains(s), "the {s} process is not in processes");
    }
}
