//! The recorder against the real binaries: the demo's recording read by the standard Python
//! readers (CRC-checked, every message of every channel decoded), verified, replayed and
//! forged; a SIGKILLed recorder that disturbs nothing and leaves a recoverable file; rotated
//! files keyed with the stack's key and verified as one session (without the key, cut and
//! re-sealed, a file removed); a minute in real time with both CPUs loaded and no sequence
//! gap; a broken `[recorder]` refused, and a recorder without a key where one is required.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use exoctl::stack::{ProcessSignal, default_bin_dir};
use integration_tests::{TestStack, run_bounded};
use ipc_topics::recorder::RecorderStatusTopic;
use ipc_topics::topics::RECORDER_BUFFER;
use ipc_types::{SafetyState, ServiceId};
use recording::verify::{VerifyOutcome, verify};
use serde_json::Value;
use service_common::Observer;

fn exoctl(args: &[&str]) -> (Option<i32>, String, String) {
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("exoctl"));
    cmd.args(args);
    run_bounded(cmd, Duration::from_secs(300))
}

/// The PyPI readers' view of a file (`tests/py/mcap_dump.py`, in the virtual environment
/// run-tests.sh sets up).
fn python(mode: &str, file: &Path) -> Value {
    let py = std::env::var_os("EXO_PYTHON").map_or_else(
        || integration_tests::repo_root().join("target/pyenv/bin/python"),
        PathBuf::from,
    );
    let script = integration_tests::repo_root().join("tests/py/mcap_dump.py");
    let mut cmd = Command::new(&py);
    cmd.arg(&script).arg(mode).arg(file);
    let (code, stdout, stderr) = run_bounded(cmd, Duration::from_secs(300));
    let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "{} {mode} ({e}; run-tests.sh sets the readers up): {stdout}\n{stderr}",
            py.display()
        )
    });
    assert_eq!(
        code,
        Some(0),
        "python {mode} {}: {v}\n{stderr}",
        file.display()
    );
    v
}

fn files_in(dir: &Path, suffix: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| p.to_string_lossy().ends_with(suffix))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Every channel of the stack is in the file and every message on it decodes.
fn assert_every_channel_decodes(file: &Path) -> Value {
    let v = python("summary", file);
    let topics = v["topics"].as_object().expect("topics");
    for stream in recording::Stream::ALL {
        let n = topics
            .get(stream.topic())
            .and_then(Value::as_u64)
            .unwrap_or(0);
        assert!(n > 0, "no decoded message on {}: {v}", stream.topic());
    }
    let total: u64 = topics.values().filter_map(Value::as_u64).sum();
    assert_eq!(v["statistics_messages"].as_u64(), Some(total), "{v}");
    v
}

#[test]
fn the_demo_records_every_sample_and_its_recording_verifies_and_replays() {
    let _serial = integration_tests::serial();
    let deployment = integration_tests::deployment("recdemo", true, &[]);
    let config = deployment.config_path.to_string_lossy().into_owned();
    let (code, stdout, stderr) = exoctl(&["--config", &config, "demo", "--json", "--lockstep"]);
    let v: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("demo JSON ({e}): {stdout}\n{stderr}"));
    assert_eq!(code, Some(0), "demo failed: {v}\n{stderr}");
    let file = PathBuf::from(
        v["recording"]
            .as_str()
            .expect("the demo names its recording"),
    );
    let demo_dir = file
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .expect("the demo's folder");
    assert!(file.extension().is_some_and(|e| e == "mcap"), "{v}");

    // The standard readers, CRCs validated: every message on every channel decodes.
    let py = assert_every_channel_decodes(&file);
    let names: Vec<&str> = py["metadata"]
        .as_array()
        .expect("metadata")
        .iter()
        .filter_map(|m| m["name"].as_str())
        .collect();
    assert_eq!(names.first(), Some(&"exo.session"));
    let session = &py["metadata"][0]["metadata"];
    assert_eq!(session["robot_name"], "ARMin III", "{session}");
    assert_eq!(session["patient_height_m"], "1.7");
    assert_eq!(session["config_sha256"].as_str().map(str::len), Some(64));

    // Chain, continuity, and no sequence gap on any topic over the session; sealed with the
    // demo stack's key.
    let key = v["recording_key"]
        .as_str()
        .expect("the demo names its recording key")
        .to_string();
    let (code, out, err) = exoctl(&["verify", "--json", &file.to_string_lossy(), "--key", &key]);
    let report: Value = serde_json::from_str(out.trim()).unwrap_or_else(|_| panic!("{out}{err}"));
    assert_eq!(
        (code, report["verdict"].as_str()),
        (Some(0), Some("ok")),
        "{report}"
    );
    for s in report["streams"].as_array().expect("streams") {
        assert_eq!(s["sequence_gaps"], 0, "{s}");
        assert_eq!(s["recorder_dropped"].as_u64().unwrap_or(0), 0, "{s}");
        assert_eq!(s["recorder_gaps"].as_u64().unwrap_or(0), 0, "{s}");
    }

    // The same estimator and supervisor reach the recorded decisions, cycle for cycle.
    let (code, out, err) = exoctl(&["replay", "--json", &file.to_string_lossy()]);
    let replay: Value = serde_json::from_str(out.trim()).unwrap_or_else(|_| panic!("{out}{err}"));
    assert_eq!(code, Some(0), "{replay}");
    assert_eq!(replay["identical"], true, "{replay}");
    let steps = replay["supervisor_steps"].as_u64().expect("steps");
    assert!(steps > 5000, "{replay}");
    assert!(
        replay["requests"].as_u64().expect("requests") >= 2,
        "{replay}"
    );
    assert!(
        replay["estimates"].as_u64().expect("estimates") > 5000,
        "{replay}"
    );

    // Any changed payload byte is caught, and the segment named.
    let rec = recording::read_recording(&file).expect("readable");
    let total = rec.messages.len() as u32;
    for sequence in [1, total / 3, total / 2, total] {
        let forged = demo_dir.join(format!("forged-{sequence}.mcap"));
        recording::recover::copy_with(&file, &forged, &mut |seq, data| {
            if seq == sequence {
                let i = data.len() / 2;
                data[i] = data[i].wrapping_add(1);
            }
        })
        .expect("forging a copy");
        let (code, out, _) = exoctl(&["verify", "--json", &forged.to_string_lossy()]);
        let v: Value = serde_json::from_str(out.trim()).expect("JSON");
        assert_eq!(code, Some(4), "message {sequence} changed unnoticed: {v}");
        let first = v["detail"]["first_sequence"].as_u64().expect("range");
        let last = v["detail"]["last_sequence"].as_u64().expect("range");
        assert!(
            (first..=last).contains(&u64::from(sequence)),
            "message {sequence} is not in the named segment: {v}"
        );
        let _ = std::fs::remove_file(&forged);
    }
    let _ = std::fs::remove_dir_all(&demo_dir);
}

#[test]
fn a_killed_recorder_disturbs_nothing_and_leaves_a_file_that_recovers_whole() {
    let mut s = TestStack::start("reckill", true, &[]);
    let recordings = s.deployment.dir.join("recordings");
    s.wait_state(SafetyState::Ready);
    s.enable();
    s.wait_plant(1.0);

    // `exoctl status` reports the recorder.
    let config = s.deployment.config_path.to_string_lossy().into_owned();
    let (code, out, err) = exoctl(&["--config", &config, "status", "--json"]);
    assert_eq!(code, Some(0), "{out}{err}");
    let status: Value = serde_json::from_str(out.trim()).expect("status JSON");
    let rec = &status["recorder"];
    assert_eq!(
        (rec["attached"].clone(), rec["recording"].clone()),
        (true.into(), true.into()),
        "{rec}"
    );
    assert_eq!(rec["gaps"], 0, "{rec}");
    assert_eq!(rec["dropped"], 0, "{rec}");

    // What the recorder sealed before the kill must stay authenticated: wait for its first
    // sealed segment (its heartbeat's byte count is updated at every seal). In lockstep the
    // stack can reach this point before the first flush interval has passed.
    let heartbeat = Observer::<RecorderStatusTopic>::open(s.link.node(), RECORDER_BUFFER)
        .expect("heartbeat observer");
    let started = Instant::now();
    loop {
        if heartbeat
            .latest()
            .expect("observe")
            .is_some_and(|h| h.bytes_written > 0)
        {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the recorder sealed no segment"
        );
        s.poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    let truth = s.latest.truth.expect("truth");
    let raw = s.latest.raw.expect("raw");
    let killed_at = service_common::monotonic_ns();
    s.stack
        .signal(ServiceId::Recorder, ProcessSignal::Kill)
        .expect("SIGKILL");
    // The stack restarts it (like systemd would); meanwhile the loop runs on.
    let started = Instant::now();
    while s.stack.restarts(ServiceId::Recorder) == 0 {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "recorder not restarted"
        );
        s.poll();
        std::thread::sleep(Duration::from_millis(5));
    }
    s.wait_plant(1.0);
    assert_eq!(
        s.state(),
        Some(SafetyState::Enabled),
        "the kill disturbed the loop"
    );
    let after = s.latest.truth.expect("truth");
    assert_eq!(after.io_missing_cycles, truth.io_missing_cycles);
    assert_eq!(
        after.supervisor_missing_cycles,
        truth.supervisor_missing_cycles
    );
    assert_eq!(
        s.latest.raw.expect("raw").commands_missed,
        raw.commands_missed,
        "io missed commands"
    );
    for other in exoctl::stack::SIM_SERVICES {
        assert_eq!(s.stack.restarts(other), 0, "{other} restarted");
    }
    s.link.disable().expect("disable");
    s.wait_state(SafetyState::Ready);
    s.stack.stop(Duration::from_secs(10));

    // The killed recorder's file: read up to its last flush by the streaming readers.
    let parts = files_in(&recordings, ".mcap.part");
    assert_eq!(parts.len(), 1, "{parts:?}");
    let part = &parts[0];
    let streamed = python("stream", part);
    let streamed_n = streamed["messages"].as_u64().expect("messages");
    assert!(streamed_n > 1000, "{streamed}");
    let partial = recording::read_recording(part).expect("partial read");
    assert!(!partial.complete);
    assert_eq!(partial.messages.len() as u64, streamed_n);
    let last_log = partial
        .messages
        .iter()
        .map(|m| m.log_time_ns)
        .max()
        .unwrap_or(0);
    eprintln!(
        "SIGKILL lost the samples of the last {:.0} ms before the kill ({} messages kept)",
        killed_at.saturating_sub(last_log) as f64 * 1e-6,
        streamed_n
    );
    let key_path = s.stack.recording_key().expect("the stack's recording key");
    let key = recording::key::RecordingKey::load(&key_path).expect("the key");
    assert!(matches!(
        verify(part, Some(&key)).expect("verify"),
        VerifyOutcome::Incomplete { .. }
    ));
    // `exoctl recover` makes it whole, without losing the metadata. The recorder never sealed
    // its end, so it stays incomplete; what the recorder sealed is still authenticated.
    let (code, out, err) = exoctl(&["recover", &part.to_string_lossy()]);
    assert_eq!(code, Some(0), "{out}{err}");
    let whole = recording::recover::default_output(part);
    let key_arg = key_path.to_string_lossy().into_owned();
    let (code, out, _) = exoctl(&["verify", &whole.to_string_lossy(), "--key", &key_arg]);
    assert_eq!(code, Some(5), "{out}");
    assert!(out.contains("exoctl recover"), "{out}");
    match verify(&whole, Some(&key)).expect("verify") {
        VerifyOutcome::Incomplete { report, .. } => {
            assert!(report.authenticated(), "{:?}", report.sealing);
            assert!(report.segments > 1, "{report:?}");
        }
        other => panic!("{other:?}"),
    }
    let recovered = recording::read_recording(&whole).expect("recovered");
    assert!(recovered.complete);
    assert_eq!(recovered.messages.len() as u64, streamed_n);
    assert_eq!(recovered.metadata, partial.metadata);
    assert_every_channel_decodes(&whole);

    // The restarted recorder wrote a new file, finished on SIGTERM.
    let finished: Vec<PathBuf> = files_in(&recordings, ".mcap")
        .into_iter()
        .filter(|f| *f != whole)
        .collect();
    assert_eq!(finished.len(), 1, "{finished:?}");
    let second = recording::read_recording(&finished[0]).expect("second file");
    assert!(second.complete);
    assert_ne!(
        second.metadata.recorder_instance,
        partial.metadata.recorder_instance
    );
    match verify(&finished[0], Some(&key)).expect("verify") {
        VerifyOutcome::Ok(r) => assert!(r.authenticated(), "{:?}", r.sealing),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_new_file_starts_at_the_configured_age_and_the_files_chain_without_a_seam() {
    let mut s = TestStack::start(
        "recrotate",
        true,
        &[("recorder.max_file_s", toml::Value::Integer(1))],
    );
    let recordings = s.deployment.dir.join("recordings");
    s.wait_state(SafetyState::Ready);
    let started = Instant::now();
    while started.elapsed() < Duration::from_millis(3500) {
        s.wait_plant(0.2);
    }
    s.stack.stop(Duration::from_secs(10));
    let files = files_in(&recordings, ".mcap");
    assert!(files.len() >= 2, "{files:?}");
    let mut previous_head = String::new();
    let mut raw_seqs = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let rec = recording::read_recording(f).expect("readable");
        assert_eq!(rec.metadata.file_index, i as u64 + 1, "{}", f.display());
        assert_eq!(
            rec.metadata.previous_chain_head,
            previous_head,
            "{}",
            f.display()
        );
        previous_head = match verify(f, None).expect("verify") {
            VerifyOutcome::Ok(r) => r.chain_head,
            other => panic!("{}: {other:?}", f.display()),
        };
        raw_seqs.extend(rec.messages.iter().filter_map(|m| match m.sample {
            recording::Sample::Raw(r) => Some(r.header.seq),
            _ => None,
        }));
    }
    // Not a sample lost or doubled where one file ends and the next begins.
    assert!(raw_seqs.len() > 1000);
    for w in raw_seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "raw samples {} -> {}", w[0], w[1]);
    }
}

#[test]
fn a_keyed_session_verifies_across_its_files_and_a_cut_or_a_missing_file_is_reported() {
    let mut s = TestStack::start(
        "reckeyed",
        true,
        &[("recorder.max_file_s", toml::Value::Integer(1))],
    );
    let recordings = s.deployment.dir.join("recordings");
    let key = s
        .stack
        .recording_key()
        .expect("a stack with a recorder has a key");
    let key_arg = key.to_string_lossy().into_owned();
    // The key lies in the stack's runtime directory, not beside the recordings.
    assert!(
        key.starts_with(&s.deployment.root_path),
        "{}",
        key.display()
    );
    s.wait_state(SafetyState::Ready);
    let started = Instant::now();
    while started.elapsed() < Duration::from_millis(4500) {
        s.wait_plant(0.2);
    }
    s.stack.stop(Duration::from_secs(10));
    let files = files_in(&recordings, ".mcap");
    assert!(files.len() >= 3, "{files:?}");
    let dir = recordings.to_string_lossy().into_owned();

    // With the key: every file authenticated, the session whole.
    let (code, out, err) = exoctl(&["verify", &dir, "--key", &key_arg, "--json"]);
    let v: Value = serde_json::from_str(out.trim()).unwrap_or_else(|_| panic!("{out}{err}"));
    assert_eq!((code, v["verdict"].as_str()), (Some(0), Some("ok")), "{v}");
    assert_eq!(v["sessions"].as_array().map(Vec::len), Some(1), "{v}");
    let id = recording::key::RecordingKey::load(&key)
        .expect("key")
        .id()
        .to_string();
    for f in v["files"].as_array().expect("files") {
        assert_eq!(f["key_id"].as_str(), Some(id.as_str()), "{f}");
        assert_eq!(f["authenticated"], true, "{f}");
    }
    // Without it: never plain OK.
    let first = files[0].to_string_lossy().into_owned();
    let (code, out, _) = exoctl(&["verify", &first]);
    assert_eq!(code, Some(3), "{out}");
    assert!(out.contains("integrity not authenticated"), "{out}");
    assert!(
        out.contains(&id),
        "the file does not say who sealed it: {out}"
    );
    let (code, out, _) = exoctl(&["verify", &dir]);
    assert_eq!(code, Some(3), "{out}");

    // A file cut after a segment and re-sealed without the key fails with the key.
    let forged_dir = s.deployment.dir.join("forged");
    std::fs::create_dir_all(&forged_dir).expect("folder");
    let forged = forged_dir.join("cut.mcap");
    recording::recover::forge_cut_and_reseal(&files[0], &forged, 1).expect("forging");
    let forged_arg = forged.to_string_lossy().into_owned();
    let (code, out, _) = exoctl(&["verify", &forged_arg, "--key", &key_arg]);
    assert_eq!(code, Some(4), "a cut and re-sealed file passed: {out}");
    assert!(out.contains("FAILED"), "{out}");
    // A changed payload byte still fails.
    let changed = forged_dir.join("changed.mcap");
    recording::recover::copy_with(&files[1], &changed, &mut |seq, data| {
        if seq == 100 {
            data[12] ^= 1;
        }
    })
    .expect("forging");
    let (code, out, _) = exoctl(&["verify", &changed.to_string_lossy(), "--key", &key_arg]);
    assert_eq!(code, Some(4), "{out}");

    // A file of the session removed: reported, and the folder fails.
    std::fs::remove_file(&files[1]).expect("removing a file");
    let (code, out, _) = exoctl(&["verify", &dir, "--key", &key_arg]);
    assert_eq!(code, Some(4), "{out}");
    assert!(out.contains("file 2 of the session is missing"), "{out}");
    // The last file removed: the one before it says the session went on.
    let last = files.last().expect("files");
    std::fs::remove_file(last).expect("removing the last file");
    let (code, out, _) = exoctl(&["verify", &dir, "--key", &key_arg]);
    assert_eq!(code, Some(4), "{out}");
    assert!(out.contains("missing tail"), "{out}");
}

#[test]
fn a_recorder_without_a_key_refuses_to_start_where_recording_is_required() {
    let deployment = integration_tests::deployment(
        "recnokey",
        true,
        &[("supervisor.require_recorder", toml::Value::Boolean(true))],
    );
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("recorder"));
    cmd.arg("--config")
        .arg(&deployment.config_path)
        .env_remove("CREDENTIALS_DIRECTORY");
    let (code, _, stderr) = run_bounded(cmd, Duration::from_secs(30));
    assert_eq!(code, Some(service_common::exit::CONFIG_INVALID), "{stderr}");
    assert!(stderr.contains("require_recorder"), "{stderr}");
    assert!(stderr.contains("recording-key"), "{stderr}");
}

/// A process that keeps one CPU busy until killed.
fn cpu_hog() -> Child {
    Command::new("sh")
        .args(["-c", "while :; do :; done"])
        .stdin(Stdio::null())
        .spawn()
        .expect("starting a CPU hog")
}

#[test]
fn a_minute_in_real_time_with_both_cpus_loaded_has_no_sequence_gap() {
    let mut s = TestStack::start("recload", false, &[]);
    let mut hogs = vec![cpu_hog(), cpu_hog()];
    let recordings = s.deployment.dir.join("recordings");
    s.wait_state(SafetyState::Ready);
    s.enable();
    let start = s.plant_time();
    let io_missing = |s: &TestStack| s.latest.truth.map_or(0, |t| t.io_missing_cycles);
    let io_missing_at_start = io_missing(&s);
    // wait_plant bounds each wait: a minute in twelve steps.
    while s.plant_time() < start + 60_000_000_000 {
        s.wait_plant(5.0);
    }
    // In real time io reads the newest sensors: a cycle it woke too late for has no raw sample
    // (and no output at the plant, which counts it). That is the machine, not a recording gap.
    let io_skipped = io_missing(&s) - io_missing_at_start;
    s.stack.stop(Duration::from_secs(10));
    for h in &mut hogs {
        let _ = h.kill();
        let _ = h.wait();
    }
    let files = files_in(&recordings, ".mcap");
    assert_eq!(files.len(), 1, "{files:?}");
    let report = match verify(&files[0], None).expect("verify") {
        VerifyOutcome::Ok(r) => r,
        other => panic!("{other:?}"),
    };
    for c in &report.recorder_counts {
        assert_eq!(c.dropped, 0, "{c:?}");
    }
    for st in &report.streams {
        eprintln!(
            "{}: {} messages, {} gaps",
            st.topic, st.messages, st.sequence_gaps
        );
        assert_eq!(st.sequence_gaps, 0, "{st:?}");
    }
    for c in &report.recorder_counts {
        assert_eq!(c.gaps, 0, "{c:?}");
    }
    let raw = report
        .streams
        .iter()
        .find(|st| st.topic == "/exo/raw")
        .expect("raw");
    assert!(
        raw.messages + io_skipped >= 60_000,
        "{raw:?}, {io_skipped} cycles without io's output"
    );
}

#[test]
fn the_recorder_refuses_a_broken_recorder_section() {
    let dir = std::env::temp_dir().join(format!("exo-recorder-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("folder");
    let robot = integration_tests::repo_root().join("robots/armin3.toml");
    let config = dir.join("bad.toml");
    std::fs::write(
        &config,
        format!("[robot]\nfile = {robot:?}\n[recorder]\nflush_interval_ms = 5000\n"),
    )
    .expect("writing");
    let mut cmd = Command::new(default_bin_dir().expect("bin dir").join("recorder"));
    cmd.arg("--config").arg(&config);
    let (code, _, stderr) = run_bounded(cmd, Duration::from_secs(30));
    assert_eq!(code, Some(service_common::exit::CONFIG_INVALID), "{stderr}");
    assert!(stderr.contains("recorder.flush_interval_ms"), "{stderr}");
    assert!(stderr.contains("bad.toml"), "{stderr}");
    let _ = std::fs::remove_dir_all(dir);
}
