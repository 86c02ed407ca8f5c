//! The benchmark keeps working: a few seconds of every phase of `exobench --smoke --json`, and
//! a report with every field, finite numbers and samples from every variant. No timing
//! thresholds: the figures themselves are for BENCHMARKS.md, not for a test.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use exoctl::stack::default_bin_dir;
use serde_json::Value;

/// Wall-clock bound of the smoke run. It takes well under a minute on a quiet machine; on a
/// loaded one each real-time kill series may spend its bounded retries (4 x 30 s) waiting for a
/// stack that scheduling stalls keep stopping, correctly.
const BOUND: Duration = Duration::from_secs(900);

fn run_smoke() -> (Value, String) {
    let exe = default_bin_dir().expect("bin dir").join("exobench");
    assert!(
        exe.is_file(),
        "{} missing: cargo build --release --workspace --bins",
        exe.display()
    );
    let mut child = Command::new(&exe)
        .args(["--smoke", "--json"])
        .arg("--config")
        .arg(integration_tests::repo_root().join("deploy/exo.toml"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting exobench");
    let started = Instant::now();
    while child.try_wait().expect("waiting").is_none() {
        if started.elapsed() > BOUND {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "exobench --smoke did not finish within {BOUND:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("output");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "exobench failed: {stderr}");
    let report = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not one JSON object ({e}): {stderr}"));
    (report, stderr)
}

fn finite(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite(), "{what} = {x}");
    x
}

#[test]
fn the_smoke_run_reports_every_figure_for_every_variant() {
    let (r, stderr) = run_smoke();
    let errors = r["errors"].as_array().expect("errors");
    assert!(errors.is_empty(), "phases failed: {errors:?}\n{stderr}");

    for variant in ["iceoryx2", "threads", "uds"] {
        let l = &r["latency_us"][variant];
        for key in ["p50", "p99", "p999", "max"] {
            assert!(finite(&l[key], &format!("{variant} {key}")) > 0.0);
        }
        finite(&l["misses"], &format!("{variant} misses"));
        assert!(
            l["n"].as_u64().is_some_and(|n| n > 0),
            "{variant} produced no samples: {l}"
        );
        assert!(l["cycles"].as_u64().is_some_and(|n| n > 0), "{l}");
        let cpu = r["cpu_us_per_cycle_variants"][variant]
            .as_object()
            .unwrap_or_else(|| panic!("no CPU figures for {variant}"));
        for stage in ["sim_plant", "io", "estimator", "controller", "supervisor"] {
            finite(&cpu[stage], &format!("{variant} cpu {stage}"));
        }
        let rt = &r["realtime"][variant];
        for stage in [
            "sim_plant",
            "io",
            "estimator",
            "controller",
            "supervisor",
            "observer",
        ] {
            assert!(
                rt[stage].is_string(),
                "{variant}: no policy for {stage}: {rt}"
            );
        }
    }
    // The per-hop breakdown: every variant's tapped cycles, cut into segments whose means add
    // up to the mean latency of those cycles (nothing unattributed).
    for variant in ["iceoryx2", "threads", "uds"] {
        let h = &r["hops"][variant];
        assert!(
            h["joined"].as_u64().is_some_and(|n| n > 0),
            "{variant}: no cycle joined: {h}"
        );
        let segments = h["segments"].as_array().expect("segments");
        assert_eq!(segments.len(), 11, "{h}");
        let sum: f64 = segments
            .iter()
            .map(|seg| finite(&seg["mean"], &format!("{variant} {}", seg["segment"])))
            .sum();
        let mean = finite(&h["latency_us"]["mean"], &format!("{variant} tapped mean"));
        assert!(
            (sum - mean).abs() <= 0.1 * 12.0,
            "{variant}: segments add up to {sum} us, the latency to {mean} us: {h}"
        );
    }
    for pair in ["iceoryx2_vs_threads", "iceoryx2_vs_uds"] {
        for key in ["p50", "p99", "p999", "max"] {
            assert!(finite(&r["ratios"][pair][key], pair) > 0.0);
        }
    }
    assert!(r.get("max_rate_hz").is_some());
    if !r["max_rate_hz"].is_null() {
        finite(&r["max_rate_hz"], "max_rate_hz");
    }
    let rates = r["rates"].as_array().expect("rates");
    assert_eq!(rates.len(), 1);
    finite(&rates[0]["miss_rate"], "miss_rate");
    // A kill series runs in real time: on a loaded machine stalls may keep its stack from being
    // enabled and moving (each stop for a stale stream is correct). Then the series reports
    // that, and nothing else, instead of a figure; at least one series gives a figure.
    let mut measured = 0;
    for service in ["io", "estimator", "controller", "supervisor"] {
        let reaction = &r["reaction_ms"][service];
        if reaction["n"].as_u64().is_some_and(|n| n > 0) {
            assert!(finite(&reaction["p50"], service) >= 0.0, "{reaction}");
            assert!(finite(&reaction["max"], service) >= 0.0, "{reaction}");
            measured += 1;
        } else {
            let failures = reaction["failures"].as_array().expect("failures");
            assert!(
                !failures.is_empty()
                    && failures.iter().all(|f| f
                        .as_str()
                        .is_some_and(|f| f.contains("was not enabled and moving"))),
                "{service}: no figure and no stall reported: {reaction}"
            );
            eprintln!("{service}: no reaction figure on this loaded machine: {reaction}");
        }
    }
    assert!(
        measured > 0,
        "no kill series gave a figure: {}",
        r["reaction_ms"]
    );
    assert!(finite(&r["lockstep_rtf"], "lockstep_rtf") > 0.0);
    assert!(finite(&r["paced_rtf"], "paced_rtf") > 0.0);
    for stage in ["sim_plant", "io", "estimator", "controller", "supervisor"] {
        finite(&r["cpu_us_per_cycle"][stage], stage);
    }
    // The recorder and the floor are figures where their programs are there.
    assert!(r.get("recorder").is_some() && r["recorder_note"].is_string());
    if let Some(per_rate) = r["recorder"].as_object() {
        for (rate, m) in per_rate {
            finite(&m["cpu_percent"], &format!("recorder at {rate}"));
            finite(&m["drops"], &format!("recorder drops at {rate}"));
        }
    }
    assert!(r.get("floor_us").is_some());
    if !r["floor_us"].is_null() {
        for key in ["p50", "p99", "max"] {
            finite(&r["floor_us"][key], key);
        }
    }
    finite(&r["duration_s"], "duration_s");
    assert!(r["machine"]["cores"].as_u64().is_some_and(|n| n >= 1));
    assert!(r["machine"]["kernel"].is_string());
}
