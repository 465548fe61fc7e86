//! The rosbag2 reader on bags written by third-party writers: PyPI `rosbags` (MCAP plain and
//! zstd, sqlite3, a two-file bag) generated at test time by `scripts/make_test_bags.py`, a bag
//! recorded by the simulated workcell (`scripts/record_demos.py`), an lz4 MCAP from the `mcap`
//! crate's writer, and damaged copies (truncated, corrupt chunk, unknown storage id).
//!
//! Needs the project `.venv` (rosbags, mujoco). Without it the tests are skipped with a printed
//! reason, unless `PDFACTOR_REQUIRE_BINARY` is set (CI), in which case they fail.

use std::path::{Path, PathBuf};
use std::process::Command;

use pdfactor::adapters::bag::{Bag, BagError, Location, Storage};
use pdfactor::msgs::convert::cloud_from_msg;
use pdfactor::msgs::{JointState, KeyframeAction, PointCloud2, StringMsg};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python() -> Option<PathBuf> {
    let py = root().join(".venv/bin/python");
    if py.exists() {
        return Some(py);
    }
    if std::env::var_os("PDFACTOR_REQUIRE_BINARY").is_some_and(|v| !v.is_empty()) {
        panic!(
            "PDFACTOR_REQUIRE_BINARY is set but {} is missing (run scripts/setup.sh)",
            py.display()
        );
    }
    eprintln!("SKIPPED: no {} (rosbags writes the test bags); set PDFACTOR_REQUIRE_BINARY to fail instead", py.display());
    None
}

fn run_py(py: &Path, args: &[&str]) {
    let out =
        Command::new(py).args(args).current_dir(root()).output().expect("running the venv python");
    assert!(
        out.status.success(),
        "{args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn make_bags(py: &Path) -> (tempfile::TempDir, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    run_py(py, &["scripts/make_test_bags.py", dir.path().to_str().unwrap()]);
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("expected.json")).unwrap())
            .unwrap();
    (dir, expected)
}

fn record(py: &Path, task: &str, out: &Path, extra: &[&str]) -> PathBuf {
    let mut args = vec![
        "scripts/record_demos.py",
        "--task",
        task,
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run_py(py, &args);
    out.join(format!("{task}_0"))
}

/// The whole bag, checked against what make_test_bags.py wrote.
fn check_test_bag(path: &Path, expected: &serde_json::Value, storage: Storage) {
    let bag = Bag::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(bag.storage, storage);
    for (topic, ty) in expected["types"].as_object().unwrap() {
        assert_eq!(bag.type_of(topic), Some(ty.as_str().unwrap()), "{topic} in {}", path.display());
    }
    let read = bag.read(None);
    assert!(read.errors.is_empty(), "{:?}", read.errors);
    let msgs = read.messages;
    assert_eq!(msgs.len() as u64, expected["total"].as_u64().unwrap(), "{}", path.display());
    let times: Vec<i64> = msgs.iter().map(|m| m.log_time_ns).collect();
    let want: Vec<i64> =
        expected["times"].as_array().unwrap().iter().map(|t| t.as_i64().unwrap()).collect();
    assert_eq!(times, want, "time order in {}", path.display());
    for (topic, n) in expected["counts"].as_object().unwrap() {
        assert_eq!(
            msgs.iter().filter(|m| &m.topic == topic).count() as u64,
            n.as_u64().unwrap(),
            "{topic}"
        );
    }
    // Payloads decode into the node's structs with the values written.
    let js: Vec<JointState> = msgs
        .iter()
        .filter(|m| m.topic == "/joint_states")
        .map(|m| m.decode(&bag).unwrap())
        .collect();
    for (i, s) in js.iter().enumerate() {
        assert_eq!(s.name.len(), 7);
        assert!(
            (s.position[0] - i as f64 / 100.0).abs() < 1e-12,
            "joint state {i}: {:?}",
            s.position
        );
        assert_eq!(
            s.header.stamp.to_nanos(),
            msgs.iter().filter(|m| m.topic == "/joint_states").nth(i).unwrap().log_time_ns
        );
    }
    let clouds: Vec<&pdfactor::adapters::bag::RawMessage> =
        msgs.iter().filter(|m| m.topic == "/points").collect();
    for (i, m) in clouds.iter().enumerate() {
        let c = cloud_from_msg(&m.decode::<PointCloud2>(&bag).unwrap()).unwrap();
        assert_eq!(c.frame_id, "base_link");
        assert_eq!(c.len(), 6);
        assert_eq!(c.grid.as_ref().map(|g| (g.height, g.width)), Some((2, 3)));
        assert!(
            (c.xyz[5][0] - 0.55).abs() < 1e-6 && (c.xyz[0][1] - 0.1 * i as f32).abs() < 1e-6,
            "{:?}",
            c.xyz
        );
        assert_eq!(c.rgb[2], [20, 22, 30]);
    }
    let kf: Vec<KeyframeAction> = msgs
        .iter()
        .filter(|m| m.topic == "/expert/keyframe")
        .map(|m| m.decode(&bag).unwrap())
        .collect();
    assert_eq!(
        kf.iter()
            .map(|k| (k.keyframe_index, k.gripper_open, k.collision_avoidance))
            .collect::<Vec<_>>(),
        vec![(0, true, false), (1, false, true)]
    );
    assert_eq!(kf[1].episode_id, 3);
    assert!((kf[1].pose.position.y - 0.1).abs() < 1e-12);
    let s: StringMsg =
        msgs.iter().find(|m| m.topic == "/instruction").unwrap().decode(&bag).unwrap();
    assert_eq!(s.data, "press the red button");
    // A topic filter returns only that topic.
    let pts = bag.read(Some(&["/points"])).into_result().unwrap();
    assert_eq!(pts.len(), 3);
    assert!(pts.iter().all(|m| m.topic == "/points"));
    // The wrong struct for a topic is an error naming the topic and the file, not a garbage decode.
    let e = pts[0].decode::<JointState>(&bag).unwrap_err();
    assert!(matches!(&e, BagError::WrongType { topic, .. } if topic == "/points"), "{e}");
    assert!(e.to_string().contains(path.file_name().unwrap().to_str().unwrap()), "{e}");
    assert!(bag.check_type::<JointState>("/points").is_err());
    assert!(!bag.check_type::<JointState>("/absent").unwrap());
}

#[test]
fn rosbags_written_bags_all_storages() {
    let Some(py) = python() else { return };
    let (dir, expected) = make_bags(&py);
    check_test_bag(&dir.path().join("mcap"), &expected, Storage::Mcap);
    check_test_bag(&dir.path().join("mcap_zstd"), &expected, Storage::Mcap);
    check_test_bag(&dir.path().join("sqlite3"), &expected, Storage::Sqlite3);
    // Two files with interleaved messages come out in one time order.
    check_test_bag(&dir.path().join("split"), &expected, Storage::Mcap);
    // Single files without metadata.yaml.
    check_test_bag(&dir.path().join("mcap/mcap.mcap"), &expected, Storage::Mcap);
    check_test_bag(&dir.path().join("sqlite3/sqlite3.db3"), &expected, Storage::Sqlite3);

    // Unknown storage id in metadata.yaml.
    let bad = dir.path().join("bad_storage");
    std::fs::create_dir(&bad).unwrap();
    let meta = std::fs::read_to_string(dir.path().join("mcap/metadata.yaml")).unwrap();
    std::fs::write(
        bad.join("metadata.yaml"),
        meta.replace("storage_identifier: mcap", "storage_identifier: rosbag_v1"),
    )
    .unwrap();
    let e = Bag::open(&bad).unwrap_err();
    assert!(matches!(&e, BagError::UnknownStorage { id, .. } if id == "rosbag_v1"), "{e}");
    assert!(e.to_string().contains("bad_storage"), "{e}");

    // A truncated sqlite3 file: an error naming the file, no panic.
    let db = std::fs::read(dir.path().join("sqlite3/sqlite3.db3")).unwrap();
    let cut = dir.path().join("cut.db3");
    std::fs::write(&cut, &db[..db.len() / 2]).unwrap();
    let err = match Bag::open(&cut) {
        Err(e) => e,
        Ok(bag) => {
            let r = bag.read(None);
            assert!(r.messages.len() < expected["total"].as_u64().unwrap() as usize);
            r.errors.into_iter().next().expect("a truncated db3 reads with an error")
        }
    };
    assert!(err.to_string().contains("cut.db3"), "{err}");
}

#[test]
fn sim_recording_truncated_and_corrupt() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let bag_dir = record(&py, "press_button", &dir.path().join("plain"), &[]);
    let index: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("plain/index.json")).unwrap(),
    )
    .unwrap();
    let counts = &index["episodes"][0]["counts"];
    let bag = Bag::open(&bag_dir).unwrap();
    let read = bag.read(None);
    assert!(read.errors.is_empty(), "{:?}", read.errors);
    let total = read.messages.len();
    for (topic, ty) in [
        ("/points", "sensor_msgs/msg/PointCloud2"),
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/instruction", "std_msgs/msg/String"),
        ("/expert/keyframe", "pdfactor_msgs/msg/KeyframeAction"),
    ] {
        assert_eq!(bag.type_of(topic), Some(ty));
        let n = read.messages.iter().filter(|m| m.topic == topic).count() as u64;
        assert_eq!(n, counts[topic].as_u64().unwrap(), "{topic}");
        assert_eq!(
            bag.topic(topic).and_then(|t| t.message_count),
            Some(n),
            "metadata count of {topic}"
        );
    }
    assert!(read.messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    for m in read.messages.iter().filter(|m| m.topic == "/points") {
        let c = cloud_from_msg(&m.decode::<PointCloud2>(&bag).unwrap()).unwrap();
        assert_eq!(c.frame_id, "base_link");
        assert_eq!(c.grid.as_ref().map(|g| (g.height, g.width)), Some((96, 128)));
        assert_eq!(c.stamp_ns, m.log_time_ns, "header stamp = bag time in sim bags");
    }

    // Truncated at 60%: an error naming the file and an offset; the messages before it decode.
    let file = bag.files[0].clone();
    let bytes = std::fs::read(&file).unwrap();
    let cut_dir = dir.path().join("cut");
    std::fs::create_dir(&cut_dir).unwrap();
    let cut = cut_dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let b = Bag::open(&cut).unwrap();
    let r = b.read(None);
    assert_eq!(r.errors.len(), 1);
    let e = &r.errors[0];
    assert!(
        matches!(e, BagError::Truncated { at: Location::Offset(o), .. } if *o > 0 && *o < bytes.len() as u64),
        "{e}"
    );
    assert!(e.to_string().contains("cut.mcap"), "{e}");
    assert!(
        !r.messages.is_empty() && r.messages.len() < total,
        "{} of {total} kept",
        r.messages.len()
    );
    for m in &r.messages {
        if m.topic == "/joint_states" {
            m.decode::<JointState>(&b).unwrap();
        }
    }
    // Every possible cut of the first kilobytes and a few later ones: never a panic.
    for n in (0..2000).chain((2000..bytes.len()).step_by(bytes.len() / 37)) {
        std::fs::write(&cut, &bytes[..n]).unwrap();
        if let Ok(b) = Bag::open(&cut) {
            let r = b.read(None);
            assert!(r.messages.len() < total && !r.errors.is_empty(), "cut at {n}");
        }
    }

    // zstd chunks, one corrupted in the middle: a chunk error with its offset; earlier chunks
    // kept. rosbags writes chunk CRC 0 (unchecked), so the damage must break the zstd frame
    // itself to be detectable: overwrite the frame magic of the first chunk past the middle.
    let zbag = record(&py, "press_button", &dir.path().join("zstd"), &["--compress"]);
    let zb = Bag::open(&zbag).unwrap();
    let zr = zb.read(None);
    assert!(zr.errors.is_empty(), "{:?}", zr.errors);
    assert_eq!(zr.messages.len(), total);
    let mut z = std::fs::read(&zb.files[0]).unwrap();
    let magic = [0x28u8, 0xb5, 0x2f, 0xfd];
    let mid = z.len() / 2
        + z[z.len() / 2..]
            .windows(4)
            .position(|w| w == magic)
            .expect("a zstd frame past the middle");
    for b in &mut z[mid..mid + 8] {
        *b ^= 0x5a;
    }
    let bad = cut_dir.join("corrupt.mcap");
    std::fs::write(&bad, &z).unwrap();
    let r = Bag::open(&bad).unwrap().read(None);
    assert!(!r.errors.is_empty());
    let e = &r.errors[0];
    assert!(
        matches!(e, BagError::Corrupt { at: Location::Offset(o), .. } if (*o as usize) < mid),
        "{e}"
    );
    assert!(e.to_string().contains("corrupt.mcap"), "{e}");
    assert!(!r.messages.is_empty() && r.messages.len() < total, "{} of {total}", r.messages.len());
}

#[test]
fn lz4_chunks_from_the_mcap_writer() {
    use std::collections::BTreeMap;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lz4.mcap");
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Lz4))
        .chunk_size(Some(4096))
        .create(std::io::BufWriter::new(std::fs::File::create(&path).unwrap()))
        .unwrap();
    let schema = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data").unwrap();
    let ch = w.add_channel(schema, "/instruction", "cdr", &BTreeMap::new()).unwrap();
    for i in 0..500u32 {
        let text = format!("message {i}");
        let mut cdr = vec![0u8, 1, 0, 0];
        cdr.extend_from_slice(&(text.len() as u32 + 1).to_le_bytes());
        cdr.extend_from_slice(text.as_bytes());
        cdr.push(0);
        // Written out of time order: the reader sorts.
        let t = if i % 2 == 0 { 1_000 + i as u64 } else { 100_000 - i as u64 };
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i,
                log_time: t,
                publish_time: t,
            },
            &cdr,
        )
        .unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let bag = Bag::open(&path).unwrap();
    assert_eq!(bag.type_of("/instruction"), Some("std_msgs/msg/String"));
    let msgs = bag.read(None).into_result().unwrap();
    assert_eq!(msgs.len(), 500);
    assert!(msgs.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    let first: StringMsg = msgs[0].decode(&bag).unwrap();
    assert_eq!(first.data, "message 0");
    let last: StringMsg = msgs[499].decode(&bag).unwrap();
    assert_eq!(last.data, "message 1");

    // This writer sets chunk CRCs: one flipped byte in a chunk is caught, earlier chunks stay.
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x01;
    let bad = dir.path().join("flipped.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let r = Bag::open(&bad).unwrap().read(None);
    assert_eq!(r.errors.len(), 1, "{:?}", r.errors);
    assert!(
        matches!(&r.errors[0], BagError::Corrupt { at: Location::Offset(o), .. } if (*o as usize) < mid),
        "{}",
        r.errors[0]
    );
    assert!(r.errors[0].to_string().contains("flipped.mcap"));
    assert!(!r.messages.is_empty() && r.messages.len() < 500, "{}", r.messages.len());
}

#[test]
fn crafted_lengths_and_log_times_give_errors_not_panics() {
    use std::collections::BTreeMap;
    let dir = tempfile::tempdir().unwrap();
    let write = |path: &Path, times: &[u64]| {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(std::io::BufWriter::new(std::fs::File::create(path).unwrap()))
            .unwrap();
        let schema = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data").unwrap();
        let ch = w.add_channel(schema, "/instruction", "cdr", &BTreeMap::new()).unwrap();
        for (i, &t) in times.iter().enumerate() {
            let cdr = [0u8, 1, 0, 0, 2, 0, 0, 0, b'x', 0];
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&header, &cdr).unwrap();
        }
        w.finish().unwrap();
    };
    // A log time of 2^63 ns or later (past the year 2262) is a corrupt message, named.
    let late = dir.path().join("late.mcap");
    write(&late, &[1_000, 1u64 << 63, 2_000]);
    let r = Bag::open(&late).unwrap().read(None);
    assert!(r.messages.len() <= 1, "nothing after the fault (its chunk may go with it)");
    assert!(
        matches!(&r.errors[..], [BagError::Corrupt { reason, .. }] if reason.contains("year 2262")),
        "{:?}",
        r.errors
    );
    // Summary records whose lengths overflow: the summary is skipped, the data section read.
    let ok = dir.path().join("ok.mcap");
    write(&ok, &[1_000, 2_000]);
    let mut bytes = std::fs::read(&ok).unwrap();
    let footer = bytes.len() - 8 - 37;
    let summary_start =
        u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    assert!(summary_start > 0 && summary_start < footer);
    bytes[summary_start + 1..summary_start + 9].copy_from_slice(&(u64::MAX - 4).to_le_bytes());
    let bad = dir.path().join("summary.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    // Whatever the reader makes of it, it is an answer, not a panic or a huge allocation.
    match Bag::open(&bad) {
        Err(e) => assert!(e.to_string().contains("summary.mcap"), "{e}"),
        Ok(bag) => {
            let r = bag.read(None);
            assert!(r.messages.len() == 2 || !r.errors.is_empty(), "{r:?}");
        }
    }
}
