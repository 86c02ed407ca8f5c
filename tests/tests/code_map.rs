//! Claims of ARCHITECTURE.md's code map that can be checked on the source: each service's core
//! crate holds its loop, and each process binary is wiring that calls it — no binary runs a
//! cycle, a receive loop or a writer loop of its own (the logic a binary held could not be
//! unit-tested without shared memory, nor run by the benchmark's variants).

use std::path::PathBuf;

fn repo() -> PathBuf {
    integration_tests::repo_root()
}

fn read(path: &str) -> String {
    std::fs::read_to_string(repo().join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// (binary, the core crate's file that defines its loop, the call the binary makes).
const LOOPS: [(&str, &str, &str); 6] = [
    ("io", "services/io/src/cycle.rs", "io::cycle::run("),
    (
        "estimator",
        "services/estimator/src/cycle.rs",
        "estimator::cycle::run(",
    ),
    (
        "controller",
        "services/controller/src/cycle.rs",
        "controller::cycle::run(",
    ),
    (
        "supervisor",
        "services/supervisor/src/cycle.rs",
        "supervisor::cycle::run(",
    ),
    (
        "sim_plant",
        "services/sim_plant/src/cycle.rs",
        "sim_plant::cycle::run(",
    ),
    (
        "recorder",
        "services/recorder/src/threads.rs",
        "recorder::run(",
    ),
];

#[test]
fn every_service_core_crate_holds_its_loop_and_its_binary_only_calls_it() {
    let bins: Vec<String> = std::fs::read_dir(repo().join("services/processes/src/bin"))
        .expect("the binaries' folder")
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().map(str::to_owned))
        .filter_map(|n| n.strip_suffix(".rs").map(str::to_owned))
        .collect();
    for (bin, core_file, call) in LOOPS {
        assert!(bins.iter().any(|b| b == bin), "no binary {bin}");
        assert!(
            read(core_file).contains("pub fn run"),
            "{core_file} no longer defines {bin}'s loop"
        );
        let text = read(&format!("services/processes/src/bin/{bin}.rs"));
        assert!(
            text.contains(call),
            "the {bin} binary does not call {call}..)"
        );
        for (line_no, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("").trim_start();
            let code_only = !code.starts_with('"') && !line.trim_start().starts_with("//");
            assert!(
                !(code_only && (code.starts_with("loop {") || code.starts_with("while "))),
                "the {bin} binary runs a loop of its own at line {}: {line}",
                line_no + 1
            );
        }
    }
    assert_eq!(
        bins.len(),
        LOOPS.len(),
        "a binary without a core loop listed here: {bins:?}"
    );
}
