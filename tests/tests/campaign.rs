//! The fault campaign as a test engineer runs it: `exoctl campaign --json` against the real
//! binaries in lockstep, one fresh stack per catalogue row, each from the raised arm; every row
//! must pass within its budget with the stop category it expects, every row reports its
//! category and the arm's descent, the summary counts them, and no current that is not finite
//! or over a limit may reach the motors in any row.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use exoctl::stack::default_bin_dir;
use integration_tests::repo_root;

#[test]
fn every_catalogue_row_is_detected_and_reacted_to_within_its_budget() {
    let _serial = integration_tests::serial();
    let exoctl = default_bin_dir().expect("bin dir").join("exoctl");
    let mut child = Command::new(&exoctl)
        .arg("--config")
        .arg(repo_root().join("deploy/exo.toml"))
        .args(["campaign", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting exoctl campaign");
    // The campaign bounds each row's waits itself; this bounds the whole.
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("waiting") {
            break s;
        }
        if started.elapsed() > Duration::from_secs(900) {
            let _ = child.kill();
            panic!("the campaign did not finish within 15 minutes");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let out = child.wait_with_output().expect("output");
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(&text).expect("one JSON object");
    let rows = v["rows"].as_array().expect("rows");
    let failed: Vec<String> = rows
        .iter()
        .filter(|r| r["pass"] != true)
        .map(|r| {
            format!(
                "{} {}: {} [{}]",
                r["row"], r["fault"], r["reaction"], r["note"]
            )
        })
        .collect();
    assert!(failed.is_empty(), "rows failed:\n{}", failed.join("\n"));
    assert_eq!(v["failed"], 0);
    assert_eq!(v["passed"].as_u64(), Some(rows.len() as u64));
    assert_eq!(status.code(), Some(0), "exit status with every row passing");
    // Every catalogue row (SAFETY.md) has at least one campaign row.
    for n in 1..=28 {
        assert!(
            rows.iter().any(|r| {
                let id = r["row"].as_str().unwrap_or("");
                id.trim_end_matches(|c: char| c.is_ascii_alphabetic()) == n.to_string()
            }),
            "catalogue row {n} has no campaign row"
        );
    }
    for r in rows {
        for key in [
            "row",
            "fault",
            "detected",
            "reaction",
            "reaction_ms",
            "budget_ms",
            "excursion_deg",
            "category_expected",
            "category_observed",
            "descent_deg",
            "descent_peak_deg_s",
            "descent_joint_deg",
            "held_descent_deg",
            "end_stop_impact_deg_s",
            "pass",
        ] {
            assert!(r.get(key).is_some(), "row {} lacks {key}", r["row"]);
        }
        assert_eq!(
            r["amplifier_safe"], true,
            "row {}: an unsafe current reached the motors",
            r["row"]
        );
        assert_eq!(
            r["category_observed"], r["category_expected"],
            "row {}: stop category",
            r["row"]
        );
        assert!(
            r["descent_deg"].as_f64().is_some_and(|d| d >= 0.0),
            "row {}: no descent measured",
            r["row"]
        );
        if r["category_expected"] == "1" {
            assert!(
                r["held_descent_deg"].as_f64().is_some_and(|d| d <= 3.0),
                "row {}: a category 1 stop sank {} deg before its lowering",
                r["row"],
                r["held_descent_deg"]
            );
        }
        if let (Some(ms), Some(budget)) = (r["reaction_ms"].as_f64(), r["budget_ms"].as_f64()) {
            assert!(
                ms <= budget,
                "row {}: {ms} ms over its {budget} ms budget",
                r["row"]
            );
        }
    }
    // The summary counts the rows per observed category and lists the category 0 rows.
    let summary = &v["summary"];
    for (key, category) in [
        ("category_0", "0"),
        ("category_1", "1"),
        ("category_2", "2"),
        ("no_stop", "none"),
    ] {
        let n = rows
            .iter()
            .filter(|r| r["category_observed"] == category)
            .count();
        assert_eq!(summary[key].as_u64(), Some(n as u64), "summary {key}");
    }
    let cat0: Vec<&str> = rows
        .iter()
        .filter(|r| r["category_observed"] == "0")
        .filter_map(|r| r["row"].as_str())
        .collect();
    let listed: Vec<&str> = summary["category_0_rows"]
        .as_array()
        .expect("category_0_rows")
        .iter()
        .filter_map(|r| r.as_str())
        .collect();
    assert_eq!(listed, cat0, "the summary's category 0 rows");
}
