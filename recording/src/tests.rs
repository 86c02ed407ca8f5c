//! Tests of the recording layout: CDR round trips, the Python readers, the chain.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::chain::keys;
use crate::key::RecordingKey;
use crate::sessions::{SessionProblem, verify_folder};
use crate::verify::{Sealing, VerifyOutcome, VerifyReport, verify};
use crate::write::RecordingWriter;
use crate::{Sample, SessionMetadata, Stream, read_recording};

fn temp_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("exo-recording-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn session() -> SessionMetadata {
    let config_text = "[patient]\nheight_m = 1.7\n".to_string();
    let robot_text = "name = \"test robot\"\n".to_string();
    SessionMetadata {
        robot_name: "test robot".into(),
        robot_file: "robot.toml".into(),
        robot_sha256: crate::sha256_hex(robot_text.as_bytes()),
        patient_height_m: 1.7,
        patient_mass_kg: 70.0,
        config_sha256: crate::sha256_hex(config_text.as_bytes()),
        config_file: "exo.toml".into(),
        rate_hz: 1000,
        sim_mode: "lockstep".into(),
        software_version: "0.1.0".into(),
        commit: "abc".into(),
        start_time_utc: "1970-01-01T00:00:00.000Z".into(),
        start_unix_ns: 0,
        recorder_instance: 42,
        file_index: 1,
        previous_chain_head: String::new(),
        format: crate::chain::FORMAT,
        key_id: String::new(),
        config_text,
        robot_text,
    }
}

/// The virtual environment with the PyPI readers that `run-tests.sh` sets up.
fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("EXO_PYTHON") {
        return PathBuf::from(p);
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    repo.join("target/pyenv/bin/python")
}

fn python_dump(mode: &str, file: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/py/mcap_dump.py");
    let py = python();
    let out = Command::new(&py)
        .arg(&script)
        .arg(mode)
        .arg(file)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "running {} (set up by run-tests.sh: python3 -m venv target/pyenv && \
                 target/pyenv/bin/pip install mcap mcap-ros2-support): {e}",
                py.display()
            )
        });
    let text = String::from_utf8_lossy(&out.stdout);
    let value: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "python output is not JSON ({e}): {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(
        out.status.success(),
        "python {mode} failed: {value}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    value
}

fn key(byte: u8) -> RecordingKey {
    RecordingKey::from_bytes(vec![byte; 32], "test key").unwrap()
}

/// One sample of every stream, then `per_segment` raw samples in each of `segments` segments,
/// sealed without a key.
fn write_file(dir: &Path, name: &str, segments: u64, per_segment: u64) -> PathBuf {
    write_session_file(dir, name, segments, per_segment, None, &session(), false).0
}

/// [`write_file`] sealed with `key`, as file `session.file_index` of a session; `continues`:
/// the session goes on in a next file. Returns the path and the chain head.
fn write_session_file(
    dir: &Path,
    name: &str,
    segments: u64,
    per_segment: u64,
    key: Option<&RecordingKey>,
    session: &SessionMetadata,
    continues: bool,
) -> (PathBuf, String) {
    let path = dir.join(name);
    let mut w = RecordingWriter::create(&path, session, key).unwrap();
    let mut t = 0;
    for s in Stream::ALL {
        t += 1;
        w.write(&Sample::example(s), t).unwrap();
    }
    for k in 0..segments {
        for i in 0..per_segment {
            let mut raw = ipc_types::RawSensors::zeroed();
            raw.header.seq = k * per_segment + i;
            raw.header.t_ns = t;
            raw.q_pot[0] = i as f64;
            t += 1;
            w.write(&Sample::Raw(raw), t).unwrap();
        }
        w.seal(BTreeMap::new()).unwrap();
    }
    let mut last = BTreeMap::new();
    if continues {
        last.insert(keys::NEXT_FILE.to_string(), "1".to_string());
    }
    let (done, head) = w.finish(last).unwrap();
    assert_eq!(done, path);
    (path, crate::hex(&head))
}

fn ok_report(outcome: VerifyOutcome) -> VerifyReport {
    match outcome {
        VerifyOutcome::Ok(r) => r,
        other => panic!("{other:?}"),
    }
}

#[test]
fn every_payload_is_its_packed_struct_behind_the_cdr_header() {
    for s in Stream::ALL {
        let sample = Sample::example(s);
        let mut body = Vec::new();
        sample.encode(&mut body);
        assert_eq!(&body[..4], &[0, 1, 0, 0], "{s:?}");
        assert_eq!(
            body.len(),
            4 + Sample::struct_size(s),
            "{s:?}: CDR needed padding, the fields are not ordered by alignment"
        );
        assert_eq!(Sample::decode(s, &body), Ok(sample), "{s:?}");
        assert!(Sample::decode(s, &body[..body.len() - 1]).is_err());
    }
}

#[test]
fn the_python_readers_decode_every_payload_to_the_same_values() {
    let dir = temp_dir("python");
    let path = write_file(&dir, "values.mcap", 1, 3);
    let dump = python_dump("values", &path);
    let values = dump["values"].as_array().unwrap();
    for s in Stream::ALL {
        let expected: serde_json::Value =
            serde_json::from_str(&Sample::example(s).to_json()).unwrap();
        let decoded = values
            .iter()
            .find(|v| v["topic"] == s.topic())
            .unwrap_or_else(|| panic!("{} not decoded", s.topic()));
        assert_eq!(decoded["fields"], expected, "{}", s.topic());
    }
    let names: Vec<&str> = dump["metadata"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        vec!["exo.session", "exo.segment.000001", "exo.segment.000002"]
    );
    assert_eq!(dump["statistics_messages"], 12 + 3);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_written_file_reads_back_and_verifies() {
    let dir = temp_dir("roundtrip");
    let path = write_file(&dir, "a.mcap", 3, 10);
    let rec = read_recording(&path).unwrap();
    assert!(rec.complete);
    assert_eq!(rec.messages.len(), 12 + 30);
    assert_eq!(rec.metadata.robot_name, "test robot");
    assert_eq!(rec.metadata.config_text, session().config_text);
    for (i, m) in rec.messages.iter().enumerate() {
        assert_eq!(m.sequence as usize, i + 1);
    }
    assert_eq!(rec.messages[3].sample, Sample::example(Stream::Raw));
    match verify(&path, None).unwrap() {
        VerifyOutcome::Ok(r) => {
            assert_eq!((r.segments, r.messages), (4, 42));
            let raw = r.streams.iter().find(|s| s.topic == "/exo/raw").unwrap();
            assert_eq!(raw.messages, 31);
        }
        other => panic!("{other:?}"),
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_changed_payload_byte_fails_verification_at_its_segment() {
    let dir = temp_dir("tamper");
    // Segment 1: 12 examples and 10 raw samples (messages 1..=22); 2: 23..=32; 3: 33..=42.
    let path = write_file(&dir, "a.mcap", 3, 10);
    for (sequence, segment) in [(1u32, 1u64), (5, 1), (22, 1), (23, 2), (27, 2), (42, 3)] {
        for offset in [0usize, 4, 40, 200] {
            let forged = dir.join(format!("forged-{sequence}-{offset}.mcap"));
            crate::recover::copy_with(&path, &forged, &mut |seq, data| {
                if seq == sequence {
                    let i = offset.min(data.len() - 1);
                    data[i] ^= 0x01;
                }
            })
            .unwrap();
            match verify(&forged, None).unwrap() {
                VerifyOutcome::Mismatch { mismatch, .. } => {
                    assert_eq!(mismatch.segment, segment, "message {sequence}: {mismatch}");
                    assert!(mismatch.what.contains("digest"), "{mismatch}");
                }
                other => panic!("message {sequence} changed at {offset}: {other:?}"),
            }
        }
    }
    // The unchanged copy verifies.
    let copy = dir.join("copy.mcap");
    crate::recover::copy_with(&path, &copy, &mut |_, _| {}).unwrap();
    assert!(matches!(verify(&copy, None).unwrap(), VerifyOutcome::Ok(_)));
    // A flipped byte on disk inside a chunk is caught too (CRC or decompression), at the
    // segment the chunk belongs to.
    let mut bytes = std::fs::read(&path).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    let flipped = dir.join("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();
    assert!(
        matches!(
            verify(&flipped, None).unwrap(),
            VerifyOutcome::Mismatch { .. }
        ),
        "a flipped byte went unnoticed"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_cut_off_file_reads_to_its_last_seal_and_recovers_whole() {
    let dir = temp_dir("cut");
    let path = dir.join("b.mcap");
    let mut w = RecordingWriter::create(&path, &session(), None).unwrap();
    let part = w.part_path().to_path_buf();
    let mut t = 0;
    let mut sealed_len = 0;
    for k in 0..3u64 {
        for i in 0..20u64 {
            let mut raw = ipc_types::RawSensors::zeroed();
            raw.header.seq = k * 20 + i;
            t += 1;
            raw.header.t_ns = t;
            w.write(&Sample::Raw(raw), t).unwrap();
        }
        w.seal(BTreeMap::new()).unwrap();
        sealed_len = std::fs::metadata(&part).unwrap().len();
    }
    // Written after the last seal: lost with the process (the writer buffers until a seal).
    for i in 0..5u64 {
        let mut raw = ipc_types::RawSensors::zeroed();
        raw.header.seq = 60 + i;
        w.write(&Sample::Raw(raw), t + i).unwrap();
    }
    // What a SIGKILL leaves: the file as it is on disk, never finished, plus a torn record.
    let mut bytes = std::fs::read(&part).unwrap();
    assert_eq!(
        bytes.len() as u64,
        sealed_len,
        "the writer wrote between seals"
    );
    bytes.extend_from_slice(&[0x06, 0x40, 0, 0]);
    drop(w);
    let cut = dir.join("b.mcap.part");
    std::fs::write(&cut, &bytes).unwrap();

    let stream = python_dump("stream", &cut);
    assert_eq!(stream["topics"]["/exo/raw"], 60, "{stream}");
    let rec = read_recording(&cut).unwrap();
    assert!(!rec.complete);
    assert_eq!((rec.messages.len(), rec.segments), (60, 3));
    match verify(&cut, None).unwrap() {
        VerifyOutcome::Incomplete { report, unsealed } => {
            assert_eq!((report.segments, report.messages, unsealed), (3, 60, 0))
        }
        other => panic!("{other:?}"),
    }

    let recovered = crate::recover::default_output(&cut);
    assert_eq!(recovered, path);
    let r = crate::recover::recover(&cut, &recovered).unwrap();
    assert_eq!((r.messages, r.segments, r.unsealed), (60, 3, 0));
    // Everything the recorder sealed matches, but it never sealed this end: incomplete.
    match verify(&recovered, None).unwrap() {
        VerifyOutcome::Incomplete { report, unsealed } => {
            assert_eq!((report.segments, report.messages, unsealed), (4, 60, 0));
            assert_eq!(
                (report.recovered_segments, report.recovered_messages),
                (1, 0)
            );
            assert!(!report.complete);
        }
        other => panic!("{other:?}"),
    }
    let whole = read_recording(&recovered).unwrap();
    assert!(whole.complete);
    assert_eq!(whole.metadata, rec.metadata, "recovery lost metadata");
    let dump = python_dump("summary", &recovered);
    assert_eq!(dump["topics"]["/exo/raw"], 60);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn recovery_seals_messages_written_after_the_last_seal() {
    let dir = temp_dir("tail");
    let path = dir.join("c.mcap");
    let mut w = RecordingWriter::create(&path, &session(), None).unwrap();
    let part = w.part_path().to_path_buf();
    let mut raw = ipc_types::RawSensors::zeroed();
    w.write(&Sample::Raw(raw), 1).unwrap();
    w.seal(BTreeMap::new()).unwrap();
    // More than a chunk (8 MiB) after the seal: a full chunk reaches the disk unsealed.
    // Incompressible values, so that the chunk also outgrows the write buffer.
    let n = 20_000u64;
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    for i in 1..=n {
        raw.header.seq = i;
        for v in raw.q_pot.iter_mut().chain(raw.q_encoder_rel.iter_mut()) {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *v = (x >> 11) as f64;
        }
        w.write(&Sample::Raw(raw), 1 + i).unwrap();
    }
    let bytes = std::fs::read(&part).unwrap();
    drop(w);
    let cut = dir.join("cut.mcap.part");
    std::fs::write(&cut, &bytes).unwrap();
    let unsealed = match verify(&cut, None).unwrap() {
        VerifyOutcome::Incomplete { report, unsealed } => {
            assert_eq!(report.segments, 1);
            assert!(unsealed > 0 && unsealed < n, "{unsealed}");
            unsealed
        }
        other => panic!("{other:?}"),
    };
    let out = dir.join("recovered.mcap");
    let r = crate::recover::recover(&cut, &out).unwrap();
    assert_eq!(
        (r.messages, r.segments, r.unsealed),
        (1 + unsealed, 1, unsealed)
    );
    match verify(&out, None).unwrap() {
        VerifyOutcome::Incomplete { report, .. } => {
            assert_eq!((report.segments, report.recovered_segments), (2, 1));
            assert_eq!(report.messages, 1 + unsealed);
            assert_eq!(report.recovered_messages, unsealed);
        }
        other => panic!("{other:?}"),
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_keyed_file_is_authenticated_only_with_its_key() {
    let dir = temp_dir("keyed");
    let k = key(7);
    let (path, _) = write_session_file(&dir, "k.mcap", 3, 10, Some(&k), &session(), false);
    let with_key = ok_report(verify(&path, Some(&k)).unwrap());
    assert_eq!(
        with_key.sealing,
        Sealing::Authenticated {
            key_id: k.id().to_string()
        }
    );
    assert!(with_key.authenticated() && with_key.complete);
    assert_eq!(with_key.session.unwrap().key_id, k.id());
    // Without the key: everything else checks, but the integrity is not authenticated.
    let without = ok_report(verify(&path, None).unwrap());
    assert_eq!(
        without.sealing,
        Sealing::KeyNotGiven {
            key_id: k.id().to_string()
        }
    );
    assert!(!without.authenticated());
    // Another key: refused, and the file says which key sealed it.
    match verify(&path, Some(&key(8))).unwrap() {
        VerifyOutcome::Mismatch { mismatch, .. } => {
            assert_eq!(mismatch.segment, 0);
            assert!(mismatch.what.contains(k.id()), "{mismatch}");
        }
        other => panic!("{other:?}"),
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn an_unkeyed_file_is_never_authenticated() {
    let dir = temp_dir("unkeyed");
    let path = write_file(&dir, "u.mcap", 2, 5);
    for k in [None, Some(key(1))] {
        let r = ok_report(verify(&path, k.as_ref()).unwrap());
        assert_eq!(r.sealing, Sealing::Unkeyed);
        assert!(!r.authenticated());
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_keyed_file_cut_after_any_segment_and_resealed_without_the_key_fails() {
    let dir = temp_dir("reseal");
    let k = key(3);
    let (path, _) = write_session_file(&dir, "r.mcap", 5, 4, Some(&k), &session(), false);
    // 5 segments and the final one: cut after each of the first five.
    for keep in 1..=5u64 {
        let forged = dir.join(format!("cut-{keep}.mcap"));
        crate::recover::forge_cut_and_reseal(&path, &forged, keep).unwrap();
        match verify(&forged, Some(&k)).unwrap() {
            VerifyOutcome::Mismatch { mismatch, report } => {
                assert_eq!(mismatch.segment, keep + 1, "{mismatch}");
                assert!(mismatch.what.contains("key"), "{mismatch}");
                assert_eq!(report.segments, keep);
            }
            other => panic!("cut after {keep}: {other:?}"),
        }
        // Without the key the forgery cannot be told apart, and so it is not authenticated.
        let r = ok_report(verify(&forged, None).unwrap());
        assert!(!r.authenticated());
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_changed_payload_byte_of_a_keyed_file_fails_with_and_without_the_key() {
    let dir = temp_dir("keyedbyte");
    let k = key(5);
    let (path, _) = write_session_file(&dir, "b.mcap", 3, 10, Some(&k), &session(), false);
    let forged = dir.join("forged.mcap");
    crate::recover::copy_with(&path, &forged, &mut |seq, data| {
        if seq == 27 {
            data[20] ^= 0x10;
        }
    })
    .unwrap();
    for given in [Some(&k), None] {
        match verify(&forged, given).unwrap() {
            VerifyOutcome::Mismatch { mismatch, .. } => {
                assert_eq!(mismatch.segment, 2, "{mismatch}");
                assert!(mismatch.what.contains("digest"), "{mismatch}");
            }
            other => panic!("{other:?}"),
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_killed_keyed_recording_recovers_into_an_incomplete_file_whose_sealed_part_authenticates() {
    let dir = temp_dir("keyedrecover");
    let k = key(9);
    let path = dir.join("x.mcap");
    let mut w = RecordingWriter::create(&path, &session(), Some(&k)).unwrap();
    let part = w.part_path().to_path_buf();
    for i in 0..10u64 {
        let mut raw = ipc_types::RawSensors::zeroed();
        raw.header.seq = i;
        w.write(&Sample::Raw(raw), i + 1).unwrap();
        if i % 3 == 2 {
            w.seal(BTreeMap::new()).unwrap();
        }
    }
    drop(w);
    let out = dir.join("x.recovered.mcap");
    crate::recover::recover(&part, &out).unwrap();
    match verify(&out, Some(&k)).unwrap() {
        VerifyOutcome::Incomplete { report, .. } => {
            assert_eq!(report.segments, 4);
            assert_eq!(report.recovered_segments, 1);
            assert!(report.authenticated(), "{:?}", report.sealing);
        }
        other => panic!("{other:?}"),
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_folder_is_checked_across_the_files_of_each_session() {
    let dir = temp_dir("folder");
    let k = key(4);
    let mut s = session();
    let mut names = Vec::new();
    for index in 1..=3u64 {
        s.file_index = index;
        let name = format!("s-{index}.mcap");
        let (_, head) = write_session_file(&dir, &name, 2, 3, Some(&k), &s, index < 3);
        s.previous_chain_head = head;
        names.push(name);
    }
    // A second, one-file session beside it.
    let mut other = session();
    other.recorder_instance = 43;
    write_session_file(&dir, "t-1.mcap", 1, 3, Some(&k), &other, false);
    let all = verify_folder(&dir, Some(&k)).unwrap();
    assert_eq!(all.files.len(), 4);
    assert_eq!(all.sessions.len(), 2);
    for session in &all.sessions {
        assert!(session.problems.is_empty(), "{session:?}");
    }
    assert_eq!(all.sessions[0].files.len(), 3);

    // The middle file removed: reported missing.
    let middle = dir.join(&names[1]);
    let kept = std::fs::read(&middle).unwrap();
    std::fs::remove_file(&middle).unwrap();
    let r = verify_folder(&dir, Some(&k)).unwrap();
    let problems = &r.sessions[0].problems;
    assert_eq!(problems, &[SessionProblem::MissingFile { index: 2 }]);
    std::fs::write(&middle, kept).unwrap();

    // The last file removed: the file before it says the session goes on.
    std::fs::remove_file(dir.join(&names[2])).unwrap();
    let r = verify_folder(&dir, Some(&k)).unwrap();
    assert_eq!(
        r.sessions[0].problems,
        [SessionProblem::MissingTail { last: 2 }]
    );

    // A file of another session's chain put in the middle's place: the links break.
    std::fs::remove_file(&middle).unwrap();
    let mut stranger = session();
    stranger.file_index = 2;
    stranger.previous_chain_head = "00".repeat(32);
    write_session_file(&dir, &names[1], 1, 1, Some(&k), &stranger, false);
    let r = verify_folder(&dir, Some(&k)).unwrap();
    assert_eq!(
        r.sessions[0].problems,
        [SessionProblem::BrokenLink { index: 2 }]
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// A bare MCAP writer with the exo profile, for files written by hand in an older layout.
fn mcap_writer(path: &Path) -> mcap::Writer<std::io::BufWriter<std::fs::File>> {
    let file = std::fs::File::create(path).unwrap();
    mcap::WriteOptions::new()
        .profile(crate::PROFILE)
        .create(std::io::BufWriter::new(file))
        .unwrap()
}

/// Adds `stream`'s channel with the schema `text` (today's or an older one) to `w`.
fn add_channel(
    w: &mut mcap::Writer<std::io::BufWriter<std::fs::File>>,
    stream: Stream,
    text: &str,
) -> u16 {
    let schema = w
        .add_schema(stream.schema_name(), "ros2msg", text.as_bytes())
        .unwrap();
    w.add_channel(schema, stream.topic(), "cdr", &BTreeMap::new())
        .unwrap()
}

/// A file as written before keyed recordings (format 1): no `recording_format` or `key_id` in
/// the session record, `-v1` tags.
fn write_format_1_file(path: &Path) {
    use crate::chain::{ChannelDescription, Seal, SegmentHasher};
    let mut w = mcap_writer(path);
    let stream = Stream::Raw;
    let text = stream.schema_text();
    let channel = add_channel(&mut w, stream, &text);
    let s = session();
    for (name, text) in [
        (crate::CONFIG_ATTACHMENT, &s.config_text),
        (crate::ROBOT_ATTACHMENT, &s.robot_text),
    ] {
        w.attach(&mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: name.into(),
            media_type: "application/toml".into(),
            data: text.as_bytes().into(),
        })
        .unwrap();
    }
    let mut map = s.to_map();
    map.remove("recording_format");
    map.remove("key_id");
    w.write_metadata(&mcap::records::Metadata {
        name: crate::SESSION_METADATA.into(),
        metadata: map.clone(),
    })
    .unwrap();
    let descriptions = [ChannelDescription {
        id: channel,
        topic: stream.topic(),
        message_encoding: "cdr",
        schema_name: stream.schema_name(),
        schema_data: text.as_bytes(),
    }];
    let genesis = crate::chain::genesis(1, &map, &descriptions);
    let mut hasher = SegmentHasher::new();
    let mut body = Vec::new();
    for i in 1..=3u32 {
        Sample::example(stream).encode(&mut body);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i,
            log_time: u64::from(i),
            publish_time: Sample::example(stream).header().t_ns,
        };
        w.write_to_known_channel(&header, &body).unwrap();
        hasher.add(channel, i, header.log_time, header.publish_time, &body);
    }
    let (digest, range) = hasher.take();
    let mut extra = BTreeMap::new();
    extra.insert(keys::FINAL.to_string(), "1".to_string());
    let (record, _) =
        crate::chain::segment_record(Seal::LegacyV1, 1, range, &digest, &genesis, extra);
    w.write_metadata(&mcap::records::Metadata {
        name: format!("{}{:06}", crate::SEGMENT_METADATA_PREFIX, 1),
        metadata: record,
    })
    .unwrap();
    w.finish().unwrap();
}

#[test]
fn a_file_from_before_keyed_recordings_is_recognised_and_never_authenticated() {
    let dir = temp_dir("format1");
    let path = dir.join("old.mcap");
    write_format_1_file(&path);
    for k in [None, Some(key(2))] {
        let r = ok_report(verify(&path, k.as_ref()).unwrap());
        assert_eq!(r.sealing, Sealing::Legacy);
        assert!(!r.authenticated());
        assert_eq!((r.segments, r.messages), (1, 3));
        assert_eq!(r.session.unwrap().format, 1);
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A recording made before the headers carried timing stamps (`woke_ns`, `sent_ns`): its
/// schemas' `exo/Header` has four fields and every message body is 16 bytes shorter. It is
/// still read, field for field, with the stamps 0.
#[test]
fn a_recording_from_before_the_timing_stamps_reads_with_the_stamps_zero() {
    let dir = temp_dir("untimed");
    let path = dir.join("untimed.mcap");
    let mut w = mcap_writer(&path);
    w.write_metadata(&mcap::records::Metadata {
        name: crate::SESSION_METADATA.into(),
        metadata: session().to_map(),
    })
    .unwrap();
    let streams = [Stream::Raw, Stream::Command, Stream::Safety];
    for (i, stream) in streams.into_iter().enumerate() {
        let text = stream
            .schema_text()
            .replace("uint64 woke_ns\nuint64 sent_ns\n", "");
        assert!(!crate::cdr::schema_has_timing(&text));
        assert!(crate::cdr::schema_has_timing(&stream.schema_text()));
        let channel = add_channel(&mut w, stream, &text);
        let mut body = Vec::new();
        Sample::example(stream).encode(&mut body);
        // The old layout: the header ended after `instance`.
        body.drain(4 + 32..4 + 48);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i as u32 + 1,
            log_time: i as u64 + 1,
            publish_time: Sample::example(stream).header().t_ns,
        };
        w.write_to_known_channel(&header, &body).unwrap();
    }
    w.finish().unwrap();

    let rec = read_recording(&path).unwrap();
    assert_eq!(rec.messages.len(), streams.len());
    for (m, stream) in rec.messages.iter().zip(streams) {
        let mut expected = Sample::example(stream);
        let header = expected.header_mut();
        *header = header.without_timing();
        assert_eq!(m.sample, expected, "{stream:?}");
    }
    let _ = std::fs::remove_dir_all(dir);
}
