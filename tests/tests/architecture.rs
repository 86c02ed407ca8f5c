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

const SERVICES: [&str; 5] = ["io", "estimator", "controller", "supervisor", "sim_plant"];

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
        !model
            .iter()
            .any(|d| d.starts_with("iceoryx2") || d == "ipc_types"),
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
fn the_service_libraries_do_no_ipc_only_their_binaries_do() {
    // The pure cores reach iceoryx2 only through ipc_types' payload types; the wiring lives in
    // service_common, which only main.rs uses. Checked in the sources: no lib.rs mentions it.
    for s in SERVICES {
        let lib = integration_tests::repo_root().join(format!("services/{s}/src"));
        for entry in std::fs::read_dir(&lib).expect("src folder") {
            let path = entry.expect("entry").path();
            if path.file_name().is_some_and(|n| n == "main.rs")
                || path.extension().is_none_or(|e| e != "rs")
            {
                continue;
            }
            let text = std::fs::read_to_string(&path).expect("source");
            for forbidden in [
                "service_common",
                "iceoryx2::port",
                "Receiver::<",
                "Sender::<",
            ] {
                assert!(
                    !text.contains(forbidden),
                    "{} uses {forbidden}",
                    path.display()
                );
            }
        }
    }
}
