//! The recorder's file side without a bus: what McapSink writes, what inspect reports, what
//! survives a cut or a damaged chunk and what recovery rebuilds, splitting and metadata.yaml.

use dynav_proto::msg::dynav_msgs::AgentStatus;
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::std_msgs::Header;
use dynav_proto::RosMessage;
use dynav_recorder::inspect::inspect;
use dynav_recorder::reader::{scan, ChunkInfo, Problem, Visitor};
use dynav_recorder::recover::recover;
use dynav_recorder::writer::McapSink;
use dynav_recorder::{Compression, Split, WriterOptions};
use mcap::records::MessageHeader;
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Duration;

struct Tmp(PathBuf);
impl Tmp {
    fn new(tag: &str) -> Tmp {
        let nanos =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
        let p = std::env::temp_dir().join(format!("dynav-recorder-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).expect("tmp dir");
        Tmp(p)
    }
    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}
impl Drop for Tmp {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const T0: u64 = 1_700_000_000_000_000_000;

/// 600 samples: a cloud, an odometry and a status per step (20 Hz of log time), plus a raw
/// sample on a key of unknown type every 10 steps.
fn samples() -> Vec<(String, u64, Vec<u8>)> {
    let mut out = Vec::new();
    for step in 0..200u64 {
        let log = T0 + step * 50_000_000;
        let stamp = step * 50_000_000;
        let pts: Vec<[f32; 3]> = (0..400).map(|i| [i as f32 * 0.01 + step as f32, (i % 7) as f32, 1.0]).collect();
        let cloud = PointCloud2::from_xyz(Header::new(stamp, "agent0/body"), &pts);
        out.push(("dynav/agent/0/points".to_owned(), log, cloud.to_cdr().expect("cdr")));
        let odom = Odometry {
            header: Header::new(stamp, "world"),
            child_frame_id: "agent0/body".into(),
            ..Default::default()
        };
        out.push(("dynav/agent/0/odom".to_owned(), log + 1000, odom.to_cdr().expect("cdr")));
        let status = AgentStatus { header: Header::new(stamp, "world"), steps: step as u32, ..Default::default() };
        out.push(("dynav/agent/0/status".to_owned(), log + 2000, status.to_cdr().expect("cdr")));
        if step % 10 == 0 {
            out.push(("lab/notes".to_owned(), log + 3000, format!("note {step}").into_bytes()));
        }
    }
    out
}

fn opts() -> WriterOptions {
    WriterOptions { chunk_size: 64 * 1024, ..WriterOptions::default() }
}

fn write(path: &Path, opts: WriterOptions) -> Vec<dynav_recorder::writer::FileSummary> {
    let mut session = BTreeMap::new();
    session.insert("hostname".to_owned(), "test".to_owned());
    let mut sink = McapSink::new(path, opts, &[], session).expect("sink");
    for (k, t, p) in samples() {
        sink.write(&k, t, &p, None).expect("write");
    }
    let mut end = BTreeMap::new();
    end.insert("policies".to_owned(), "".to_owned());
    sink.finish(end).expect("finish").0
}

#[derive(Default)]
struct Collect {
    messages: Vec<(MessageHeader, Vec<u8>)>,
    chunks: Vec<ChunkInfo>,
    topics: BTreeMap<u16, String>,
}
impl Visitor for Collect {
    fn channel(&mut self, c: &mcap::records::Channel) {
        self.topics.insert(c.id, c.topic.clone());
    }
    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> ControlFlow<()> {
        self.messages.push((*h, data.to_vec()));
        ControlFlow::Continue(())
    }
    fn chunk(&mut self, info: &ChunkInfo) {
        self.chunks.push(info.clone());
    }
}

fn collect(path: &Path) -> (Collect, dynav_recorder::reader::ScanOutcome) {
    let mut c = Collect::default();
    let out = scan(path, &mut c).expect("scan");
    (c, out)
}

#[test]
fn sink_writes_a_clean_ros2_file_that_inspect_describes() {
    let tmp = Tmp::new("clean");
    let path = tmp.path("s.mcap");
    let files = write(&path, opts());
    assert_eq!(files.len(), 1);
    assert_eq!(files[0].messages, 620);
    let r = inspect(&path).expect("inspect");
    assert!(r.problems().is_empty(), "{:?}", r.problems());
    assert_eq!(r.scan.profile, "ros2");
    assert_eq!(r.messages(), 620);
    assert!(r.scan.chunks >= 3, "{} chunks", r.scan.chunks);
    let by_topic: BTreeMap<&str, &dynav_recorder::inspect::ChannelReport> =
        r.channels.values().map(|c| (c.topic.as_str(), c)).collect();
    let points = by_topic["dynav/agent/0/points"];
    assert_eq!(points.schema.as_deref(), Some("sensor_msgs/msg/PointCloud2"));
    assert_eq!(points.schema_encoding, "ros2msg");
    assert_eq!(points.message_encoding, "cdr");
    assert_eq!(points.count, 200);
    assert!(points.metadata["offered_qos_profiles"].contains("reliability: 2"));
    let rate = points.rate_hz().expect("rate");
    assert!((rate - 20.0).abs() < 1e-6, "{rate}");
    let status = by_topic["dynav/agent/0/status"];
    assert!(status.metadata["offered_qos_profiles"].contains("reliability: 1"));
    let raw = by_topic["lab/notes"];
    assert_eq!(raw.schema, None);
    assert_eq!(raw.count, 20);
    assert_eq!(raw.message_encoding, "");
    assert!(raw.metadata["dynav.unknown_type"].contains("--type"));
    assert_eq!(r.metadata_named("dynav.session").expect("session")["hostname"], "test");
    assert_eq!(r.metadata_named("dynav.session.end").expect("end")["messages"], "620");
    assert!((r.duration_s() - 9.950002).abs() < 1e-6, "{}", r.duration_s());
    let text = r.to_string();
    assert!(text.contains("problems:   none"), "{text}");
    assert!(text.contains("lab/notes: "), "{text}");

    // Publish times are the header stamps, log times the receive times, sequences count up.
    let (c, _) = collect(&path);
    let id = *c.topics.iter().find(|(_, t)| *t == "dynav/agent/0/odom").expect("odom").0;
    let odom: Vec<&MessageHeader> = c.messages.iter().map(|(h, _)| h).filter(|h| h.channel_id == id).collect();
    assert_eq!((odom[3].publish_time, odom[3].log_time, odom[3].sequence), (150_000_000, T0 + 150_001_000, 4));
    let raw_id = *c.topics.iter().find(|(_, t)| *t == "lab/notes").expect("raw").0;
    let first_raw = c.messages.iter().find(|(h, _)| h.channel_id == raw_id).expect("raw msg");
    assert_eq!((first_raw.0.publish_time, first_raw.1.as_slice()), (T0 + 3000, b"note 0".as_slice()));
    // Refuses to overwrite.
    let again = McapSink::new(&path, opts(), &[], BTreeMap::new());
    assert!(again.expect_err("exists").to_string().contains("exists"));
}

fn copy_prefix(src: &Path, dst: &Path, len: u64) {
    let bytes = std::fs::read(src).expect("read");
    std::fs::write(dst, &bytes[..len as usize]).expect("write");
}

#[test]
fn every_cut_keeps_every_complete_chunk_and_recovery_rebuilds_the_index() {
    let tmp = Tmp::new("cut");
    let path = tmp.path("full.mcap");
    write(&path, opts());
    let (full, outcome) = collect(&path);
    assert!(outcome.is_clean());
    assert!(full.chunks.len() >= 4);
    let c2 = &full.chunks[2];
    let cuts = [
        ("mid-chunk", c2.offset + (c2.end - c2.offset) / 2),
        ("chunk header", c2.offset + 5),
        ("chunk boundary", c2.end),
        ("summary", outcome.good_until + 20),
        ("footer only missing", outcome.file_len - 8),
    ];
    for (what, cut) in cuts {
        let damaged = tmp.path(&format!("cut-{cut}.mcap"));
        copy_prefix(&path, &damaged, cut);
        let before = inspect(&damaged).expect("inspect damaged");
        assert!(before.needs_recovery(), "{what}: no problem reported");
        let expected: u64 = full.chunks.iter().filter(|c| c.end <= cut).map(|c| c.messages).sum();
        assert_eq!(before.messages(), expected, "{what}: readable messages");
        if cut < c2.end && cut > c2.offset {
            assert!(
                before
                    .scan
                    .problems
                    .iter()
                    .any(|p| matches!(p, Problem::Truncated { offset, .. } if *offset == c2.offset)),
                "{what}: {:?}",
                before.scan.problems
            );
        }
        if cut <= outcome.good_until {
            assert!(before.scan.problems.contains(&Problem::NoSummary), "{what}: {:?}", before.scan.problems);
        }
        let out = tmp.path(&format!("rec-{cut}.mcap"));
        let report = recover(&damaged, &out, Compression::Lz4, false).expect("recover");
        assert!(report.rewritten);
        assert_eq!(report.messages, expected, "{what}");
        let after = inspect(&out).expect("inspect recovered");
        assert!(after.problems().is_empty(), "{what}: {:?}", after.problems());
        assert_eq!(after.messages(), expected);
        assert_eq!(after.compression.keys().collect::<Vec<_>>(), ["lz4"]);
        assert!(after.metadata_named("dynav.session").is_some());
        assert!(after.metadata_named("dynav.recovery").is_some());
        // The same messages, byte for byte, with their ids, sequences and times.
        let (rec, _) = collect(&out);
        assert_eq!(rec.messages, full.messages[..expected as usize].to_vec(), "{what}");
        assert_eq!(
            rec.topics,
            full.topics.iter().filter(|(id, _)| rec.topics.contains_key(id)).map(|(a, b)| (*a, b.clone())).collect()
        );
    }
    // What a killed writer leaves: an open chunk whose header still holds the placeholder
    // length (u64::MAX) and part of its compressed data.
    let crashed = tmp.path("placeholder.mcap");
    let mut bytes = std::fs::read(&path).expect("read");
    bytes.truncate(c2.offset as usize);
    bytes.push(0x06);
    bytes.extend_from_slice(&[0xff; 8]);
    bytes.extend((0..5000u32).map(|i| (i * 31 % 251) as u8));
    std::fs::write(&crashed, &bytes).expect("write");
    let r = inspect(&crashed).expect("inspect");
    let expected: u64 = full.chunks[..2].iter().map(|c| c.messages).sum();
    assert_eq!(r.messages(), expected);
    assert!(
        matches!(r.scan.problems.first(), Some(Problem::Truncated { offset, bytes: 5009, .. }) if *offset == c2.offset),
        "{:?}",
        r.scan.problems
    );
    let report = recover(&crashed, &crashed, Compression::Zstd, false).expect("recover");
    assert_eq!((report.messages, report.bytes_dropped), (expected, 5009));
    assert!(!inspect(&crashed).expect("inspect").needs_recovery());

    // In place: the damaged file is replaced by the recovered one.
    let damaged = tmp.path("inplace.mcap");
    copy_prefix(&path, &damaged, c2.offset + 100);
    recover(&damaged, &damaged, Compression::Zstd, false).expect("in place");
    assert!(!inspect(&damaged).expect("inspect").needs_recovery());
    // A clean file is left alone.
    let report = recover(&path, &tmp.path("unused.mcap"), Compression::Zstd, false).expect("clean");
    assert!(!report.rewritten && !tmp.path("unused.mcap").exists());
}

#[test]
fn a_damaged_chunk_is_skipped_and_the_rest_kept() {
    let tmp = Tmp::new("corrupt");
    let path = tmp.path("full.mcap");
    write(&path, opts());
    let (full, _) = collect(&path);
    let victim = &full.chunks[2];
    let mut bytes = std::fs::read(&path).expect("read");
    let at = (victim.end - 100) as usize;
    bytes[at] ^= 0x5a;
    let bad = tmp.path("bad.mcap");
    std::fs::write(&bad, &bytes).expect("write");
    let r = inspect(&bad).expect("inspect");
    assert!(
        r.scan.problems.iter().any(|p| matches!(p, Problem::BadChunk { offset, .. } if *offset == victim.offset)),
        "{:?}",
        r.scan.problems
    );
    let total = full.messages.len() as u64;
    assert_eq!(r.messages(), total - victim.messages);
    let out = tmp.path("fixed.mcap");
    let rep = recover(&bad, &out, Compression::Zstd, false).expect("recover");
    assert_eq!(rep.messages, total - victim.messages);
    assert!(inspect(&out).expect("inspect").problems().is_empty());
    // Not MCAP at all: an error, not a panic.
    let junk = tmp.path("junk.mcap");
    std::fs::write(&junk, b"definitely not an mcap file").expect("write");
    assert!(inspect(&junk).is_err());
    std::fs::write(&junk, b"").expect("write");
    assert!(inspect(&junk).is_err());
}

#[test]
fn a_crash_loses_at_most_the_open_chunk() {
    // Chunks reach the OS at least every flush interval: a file read while the sink is still
    // open (as after a SIGKILL) already holds everything but the open chunk.
    let tmp = Tmp::new("tick");
    let path = tmp.path("live.mcap");
    let o = WriterOptions { flush_interval: Duration::from_millis(50), ..WriterOptions::default() };
    let mut sink = McapSink::new(&path, o, &[], BTreeMap::new()).expect("sink");
    let s = samples();
    for (k, t, p) in &s[..30] {
        sink.write(k, *t, p, None).expect("write");
    }
    assert_eq!(inspect(&path).expect("inspect").messages(), 0, "nothing flushed yet (4 MiB chunks)");
    std::thread::sleep(Duration::from_millis(60));
    sink.tick().expect("tick");
    for (k, t, p) in &s[30..35] {
        sink.write(k, *t, p, None).expect("write");
    }
    let live = inspect(&path).expect("inspect live");
    assert_eq!(live.messages(), 30);
    assert!(live.scan.problems.contains(&Problem::NoSummary));
    sink.finish(BTreeMap::new()).expect("finish");
    assert_eq!(inspect(&path).expect("inspect").messages(), 35);
}

#[test]
fn splitting_by_size_and_duration_and_the_bag_metadata() {
    let tmp = Tmp::new("split");
    let base = tmp.path("bag/session.mcap");
    let split = Split { max_bytes: Some(64 * 1024), max_duration: None };
    let files = write(&base, WriterOptions { split, bag_metadata: true, compression: Compression::None, ..opts() });
    assert!(files.len() >= 3, "{} files", files.len());
    let mut total = 0;
    for (n, f) in files.iter().enumerate() {
        assert_eq!(f.path, tmp.path(&format!("bag/session_{n}.mcap")));
        let r = inspect(&f.path).expect("inspect");
        assert!(r.problems().is_empty(), "{}: {:?}", f.path.display(), r.problems());
        assert_eq!(r.messages(), f.messages);
        assert!(r.metadata_named("dynav.session").is_some_and(|m| m["file_index"] == n.to_string()));
        total += f.messages;
    }
    assert_eq!(total, 620);
    let yaml = std::fs::read_to_string(tmp.path("bag/metadata.yaml")).expect("metadata.yaml");
    assert!(yaml.contains(&format!("  message_count: {}\n", 600)), "{yaml}");
    for n in 0..files.len() {
        assert!(yaml.contains(&format!("    - \"session_{n}.mcap\"\n")));
    }
    assert!(!yaml.contains("lab/notes"), "raw channels are not rosbag2 topics");

    let base = tmp.path("dur/session.mcap");
    let split = Split { max_bytes: None, max_duration: Some(Duration::from_secs(2)) };
    let files = write(&base, WriterOptions { split, ..opts() });
    // 10 s of log time in files of at most 2 s each.
    assert_eq!(files.len(), 5, "{:?}", files.iter().map(|f| (f.start_ns, f.end_ns)).collect::<Vec<_>>());
    assert!(files.iter().all(|f| f.end_ns - f.start_ns < 2_000_000_000));
    assert_eq!(files.iter().map(|f| f.messages).sum::<u64>(), 620);
}

#[test]
fn damage_anywhere_never_panics() {
    // Small files with small chunks, one per compression; one bit flipped at 150 places (and
    // truncations) in turn: inspect and recover return results or errors, never panic; inspect
    // notices every change; a cut file never yields more messages than were written.
    let tmp = Tmp::new("fuzz");
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let path = tmp.path(&format!("small-{compression}.mcap"));
        let o = WriterOptions { chunk_size: 2048, compression, ..opts() };
        let mut sink = McapSink::new(&path, o, &[], BTreeMap::new()).expect("sink");
        for (k, t, p) in samples().into_iter().filter(|(k, _, _)| !k.ends_with("points")).take(120) {
            sink.write(&k, t, &p, None).expect("write");
        }
        sink.finish(BTreeMap::new()).expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let total = inspect(&path).expect("inspect").messages();
        let bad = tmp.path("bad.mcap");
        let out = tmp.path("out.mcap");
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for round in 0..150 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let mut b = bytes.clone();
            let at = (state % b.len() as u64) as usize;
            if round % 5 == 4 {
                b.truncate(at);
            } else {
                b[at] ^= 1 << (round % 8);
            }
            std::fs::write(&bad, &b).expect("write");
            if let Ok(r) = inspect(&bad) {
                // Every byte is under a CRC (chunk, data section, summary) or is structure.
                assert!(r.needs_recovery(), "{compression} round {round}: damage at byte {at} went unnoticed");
                if round % 5 == 4 {
                    assert!(r.messages() <= total, "{compression} round {round}: {} > {total}", r.messages());
                }
                if let Ok(rep) = recover(&bad, &out, Compression::None, true) {
                    assert!(round % 5 != 4 || rep.messages <= total);
                    let again = inspect(&out).expect("a recovered file is readable");
                    assert!(again.problems().is_empty(), "{compression} round {round}: {:?}", again.problems());
                }
            }
        }
    }
}
