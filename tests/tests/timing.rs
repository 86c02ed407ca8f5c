//! Timing is a property of the backend: a hardware deployment (here `io.backend = "ethercat"`,
//! whose driver does not exist yet) without `[sim]` runs its services in real time — input
//! deadlines within the period and the real-time settings requested — as `exoctl status --json`
//! shows; io and the simulated plant refuse such a file (exit 78 naming the key and the value).
//! The estimator, controller and supervisor run without io and without a plant: there is no
//! hardware here.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use exoctl::stack::default_bin_dir;
use integration_tests::{Deployment, Folder, repo_root, serial, unique_name};
use ipc_types::ServiceId;
use serde_json::Value;
use service_common::exit;

/// Writes `deploy/exo.toml` as a hardware deployment would state it: `io.backend =
/// "ethercat"`, no `[sim]` section, the robot file by its absolute path. Returns the file.
fn hardware_file(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("deploy/exo.toml")).expect("config");
    let mut doc: toml::Table = toml::from_str(&text).expect("TOML");
    assert!(
        doc.remove("sim").is_some(),
        "the repository's file has [sim]"
    );
    doc.entry("io")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .expect("[io] is a table")
        .insert("backend".into(), toml::Value::String("ethercat".into()));
    doc.entry("robot")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .expect("[robot] is a table")
        .insert(
            "file".into(),
            toml::Value::String(
                repo_root()
                    .join("robots/armin3.toml")
                    .to_string_lossy()
                    .into_owned(),
            ),
        );
    std::fs::create_dir_all(dir).expect("folder");
    let path = dir.join("hardware.toml");
    std::fs::write(&path, toml::to_string(&doc).expect("TOML")).expect("writing");
    path
}

/// `exoctl --config <config> status --json`: its report (printed whatever the exit code: with
/// no plant there is no time base, so no safety status and exit 3, but every service's info).
fn status_json(config: &Path) -> Option<Value> {
    let out = Command::new(default_bin_dir().expect("bin dir").join("exoctl"))
        .arg("--config")
        .arg(config)
        .args(["status", "--json"])
        .stdin(Stdio::null())
        .output()
        .expect("exoctl runs");
    serde_json::from_slice(&out.stdout).ok()
}

#[test]
fn a_hardware_deployment_without_sim_runs_its_services_in_real_time() {
    let _serial = serial();
    let name = unique_name("hwtiming");
    let dir = std::env::temp_dir().join(format!("exo-test-{name}"));
    let source = hardware_file(&dir.join("source"));
    let deployment = Deployment::create_as_written(
        &source,
        "exo-test",
        name,
        dir.clone(),
        &[],
        Folder::KeepOnPanic,
    )
    .expect("a valid hardware configuration");
    assert!(
        deployment.loaded.config.timing().is_real_time(),
        "the backend decides"
    );
    let stated: toml::Table =
        toml::from_str(&std::fs::read_to_string(&deployment.config_path).expect("config"))
            .expect("TOML");
    assert!(
        !stated.contains_key("sim"),
        "the deployment's file has no [sim]"
    );
    let services = [
        ServiceId::Estimator,
        ServiceId::Controller,
        ServiceId::Supervisor,
    ];
    let bin_dir = default_bin_dir().expect("bin dir");
    let mut stack = deployment
        .start_stack(&bin_dir, &services, &[])
        .expect("starting estimator, controller and supervisor");
    let rt = &deployment.loaded.config.realtime;
    let started = Instant::now();
    let report = loop {
        let report = status_json(&deployment.config_path);
        let reported = report.as_ref().is_some_and(|r| {
            services
                .iter()
                .all(|s| !r["services"][s.name()]["realtime"].is_null())
        });
        if reported {
            break report.expect("a report");
        }
        for event in stack.supervise() {
            eprintln!("{event}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the services' info did not arrive: {report:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    for service in services {
        let s = &report["services"][service.name()];
        assert!(s["pid"].as_u64().is_some(), "{service} runs: {s}");
        let timing = &s["realtime"]["timing"];
        assert_eq!(timing["mode"], "realtime", "{service}: {timing}");
        assert_eq!(timing["input_wait"], "deadline", "{service}: {timing}");
        assert_eq!(timing["lockstep_timeout_ms"], Value::Null, "{service}");
        // Requested, whatever the kernel granted to this unprivileged test.
        let fifo = &s["realtime"]["sched_fifo"];
        assert_eq!(fifo["requested"], true, "{service}: {fifo}");
        assert_eq!(
            fifo["requested_priority"].as_u64(),
            rt.priority_of(service.name()),
            "{service}: {fifo}"
        );
        assert_ne!(fifo["note"], "lockstep", "{service}: {fifo}");
        let lock = &s["realtime"]["memory_lock"];
        assert_eq!(lock["requested"], true, "{service}: {lock}");
        assert_ne!(lock["note"], "lockstep", "{service}: {lock}");
    }
    stack.stop(Duration::from_secs(3));
}

#[test]
fn io_and_the_simulated_plant_refuse_a_hardware_backend_naming_key_and_value() {
    let dir = std::env::temp_dir().join(format!("exo-hw-refusal-{}", std::process::id()));
    let source = hardware_file(&dir);
    for service in ["io", "sim_plant"] {
        for extra in [&[][..], &["--check-config"][..]] {
            let out = Command::new(default_bin_dir().expect("bin dir").join(service))
                .arg("--config")
                .arg(&source)
                .args(extra)
                .stdin(Stdio::null())
                .output()
                .expect("the service runs");
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(
                out.status.code(),
                Some(exit::CONFIG_INVALID),
                "{service} {extra:?}: {stderr}"
            );
            for needle in [
                "configuration invalid",
                "hardware.toml",
                "io.backend",
                "\"ethercat\"",
                "\"sim_plant\"",
            ] {
                assert!(
                    stderr.contains(needle),
                    "{service} {extra:?}: {needle:?} missing from {stderr}"
                );
            }
        }
    }
    // The services that run on hardware take it.
    for service in ["estimator", "controller", "supervisor", "recorder"] {
        let out = Command::new(default_bin_dir().expect("bin dir").join(service))
            .arg("--config")
            .arg(&source)
            .arg("--check-config")
            .stdin(Stdio::null())
            .output()
            .expect("the service runs");
        assert_eq!(
            out.status.code(),
            Some(exit::OK),
            "{service}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
