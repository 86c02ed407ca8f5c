//! The dependency rules of ARCHITECTURE.md, checked over `cargo metadata`.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

fn workspace_metadata() -> serde_json::Value {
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
    serde_json::from_slice(&out.stdout).expect("metadata is JSON")
}

fn workspace_dependencies() -> BTreeMap<String, BTreeSet<String>> {
    let v = workspace_metadata();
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
    dependency.starts_with("iceoryx2")
        || dependency == "service_common"
        || dependency == "ipc_service"
}

#[test]
fn ipc_types_depends_on_nothing_but_iceoryx2_and_the_service_type() {
    let deps = workspace_dependencies();
    let ipc = &deps["ipc_types"];
    assert_eq!(
        ipc.iter().collect::<Vec<_>>(),
        vec!["iceoryx2", "ipc_service"],
        "ipc_types depends on {ipc:?}"
    );
    let service = &deps["ipc_service"];
    assert!(
        service
            .iter()
            .all(|d| d.starts_with("iceoryx2") || d == "libc"),
        "ipc_service depends on {service:?}"
    );
}

#[test]
fn unsafe_code_is_forbidden_everywhere_but_in_the_futex_event() {
    // Every crate takes the workspace's lints (`unsafe_code = "forbid"`); only ipc_service
    // has its own, which deny it outside the blocks that carry a `// SAFETY:` comment.
    let v = workspace_metadata();
    for p in v["packages"].as_array().expect("packages") {
        let name = p["name"].as_str().expect("name");
        let manifest = p["manifest_path"].as_str().expect("manifest_path");
        let text = std::fs::read_to_string(manifest).expect("manifest readable");
        let table: toml::Table = text.parse().expect("manifest is TOML");
        let lints = table.get("lints");
        if name == "ipc_service" {
            let unsafe_level = lints
                .and_then(|l| l.get("rust"))
                .and_then(|r| r.get("unsafe_code"))
                .and_then(|u| u.as_str());
            assert_eq!(unsafe_level, Some("deny"), "{manifest}");
            let undocumented = lints
                .and_then(|l| l.get("clippy"))
                .and_then(|c| c.get("undocumented_unsafe_blocks"))
                .and_then(|u| u.as_str());
            assert_eq!(undocumented, Some("deny"), "{manifest}");
        } else {
            let workspace = lints
                .and_then(|l| l.get("workspace"))
                .and_then(|w| w.as_bool());
            assert_eq!(
                workspace,
                Some(true),
                "{name} does not take the workspace lints"
            );
        }
    }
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
