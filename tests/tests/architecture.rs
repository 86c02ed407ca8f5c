//! The dependency rules of ARCHITECTURE.md, checked over `cargo metadata`: the direct
//! dependencies of the workspace's crates, and for the pure cores everything they compile
//! (the resolved graph).

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

fn cargo_metadata(extra: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--offline"])
        .args(extra)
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

fn workspace_metadata() -> serde_json::Value {
    cargo_metadata(&["--no-deps"])
}

/// The machine's target triple, as cargo reports it (`host: ...` of `cargo -vV`).
fn host_triple() -> String {
    let out = Command::new(env!("CARGO"))
        .arg("-vV")
        .output()
        .expect("cargo -vV runs");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines()
        .find_map(|l| l.strip_prefix("host: "))
        .unwrap_or_else(|| panic!("no host in cargo -vV: {text}"))
        .to_string()
}

/// The resolved dependency graph of the workspace for this machine's target: package name ->
/// the names of what it needs to build (normal and build dependencies, not dev ones).
/// Filtered to the host's platform, so that `--offline` needs no crate of another platform.
fn resolved_build_graph() -> BTreeMap<String, BTreeSet<String>> {
    let v = cargo_metadata(&["--filter-platform", &host_triple()]);
    let names: BTreeMap<&str, &str> = v["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .map(|p| {
            (
                p["id"].as_str().expect("id"),
                p["name"].as_str().expect("name"),
            )
        })
        .collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for node in v["resolve"]["nodes"].as_array().expect("resolve nodes") {
        let name = names[node["id"].as_str().expect("node id")];
        let deps = node["deps"]
            .as_array()
            .expect("deps")
            .iter()
            .filter(|d| {
                d["dep_kinds"]
                    .as_array()
                    .expect("dep_kinds")
                    .iter()
                    .any(|k| k["kind"].is_null() || k["kind"] == "build")
            })
            .map(|d| names[d["pkg"].as_str().expect("dep pkg")].to_string());
        graph.entry(name.to_string()).or_default().extend(deps);
    }
    graph
}

/// The first crate `forbidden` says no to that `root` reaches in `graph`, with the chain of
/// dependencies that leads to it (root first).
fn forbidden_path(
    graph: &BTreeMap<String, BTreeSet<String>>,
    root: &str,
    forbidden: impl Fn(&str) -> bool,
) -> Option<Vec<String>> {
    let mut came_from: BTreeMap<&str, &str> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([root]);
    while let Some(at) = queue.pop_front() {
        for dep in graph.get(at).into_iter().flatten() {
            let dep = dep.as_str();
            if dep == root || came_from.contains_key(dep) {
                continue;
            }
            came_from.insert(dep, at);
            if forbidden(dep) {
                let mut chain = vec![dep.to_string()];
                let mut step = dep;
                while let Some(&before) = came_from.get(step) {
                    chain.push(before.to_string());
                    step = before;
                }
                chain.reverse();
                return Some(chain);
            }
            queue.push_back(dep);
        }
    }
    None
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

/// The pure crates: the service cores, the port traits, the robot model, the configuration,
/// the recording format, the in-process wiring of the cores, and the wire types they share.
/// None of them may compile iceoryx2 or anything that wires it, not even through another crate.
const PURE: [&str; 12] = [
    "io",
    "estimator",
    "controller",
    "supervisor",
    "sim_plant",
    "recorder",
    "cycle",
    "robot_model",
    "exo_config",
    "recording",
    "inproc",
    "ipc_types",
];

/// Crates that open, name or wire iceoryx2 ports: only the processes and tools may use them.
fn is_ipc_wiring(dependency: &str) -> bool {
    dependency.starts_with("iceoryx2")
        || dependency == "service_common"
        || dependency == "ipc_topics"
        || dependency == "ipc_service"
}

#[test]
fn the_wire_types_depend_on_nothing_and_the_transport_on_iceoryx2_and_them() {
    let deps = workspace_dependencies();
    let wire = &deps["ipc_types"];
    assert!(wire.is_empty(), "ipc_types depends on {wire:?}");
    let topics = &deps["ipc_topics"];
    assert_eq!(
        topics.iter().collect::<Vec<_>>(),
        vec!["iceoryx2", "ipc_service", "ipc_types"],
        "ipc_topics depends on {topics:?}"
    );
    let service = &deps["ipc_service"];
    assert!(
        service
            .iter()
            .all(|d| d.starts_with("iceoryx2") || d == "libc" || d == "ipc_types"),
        "ipc_service depends on {service:?}"
    );
}

#[test]
fn no_pure_crate_reaches_iceoryx2_through_any_dependency() {
    let graph = resolved_build_graph();
    for core in PURE {
        assert!(
            graph.contains_key(core),
            "{core} is not in the resolved graph"
        );
        if let Some(chain) = forbidden_path(&graph, core, is_ipc_wiring) {
            panic!("{core} compiles {}", chain.join(" -> "));
        }
    }
}

#[test]
fn the_transitive_check_finds_a_crate_several_dependencies_away() {
    // The check above passes on a clean tree; here it must name a dependency that only a
    // dependency of a dependency brings in, and the way there.
    let graph: BTreeMap<String, BTreeSet<String>> = [
        ("core", vec!["model", "anyhow"]),
        ("model", vec!["helper"]),
        ("helper", vec!["iceoryx2-bb-posix"]),
        ("anyhow", vec![]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.into_iter().map(str::to_string).collect()))
    .collect();
    assert_eq!(
        forbidden_path(&graph, "core", is_ipc_wiring),
        Some(vec![
            "core".to_string(),
            "model".to_string(),
            "helper".to_string(),
            "iceoryx2-bb-posix".to_string()
        ])
    );
    assert_eq!(forbidden_path(&graph, "model", |d| d == "anyhow"), None);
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
    // The cores share only ipc_types' plain payload types (no IPC at all: the transport is
    // ipc_topics'); the ports they run over are the cycle crate's traits, which iceoryx2 (in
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
