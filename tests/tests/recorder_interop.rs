//! The recorder on a real `dynav sim` session, judged by third-party readers.
//!
//! One recording is made (once per test binary) of 4 simulated agents, plus the traffic of a
//! policy server as the recorder sees it (`ActExchange` copies of act queries on
//! `dynav/policy/{name}/exchange`, a `PolicyStatus`) and a key of unknown type. Then:
//! * Python `mcap` + `mcap-ros2-support` decode every channel into the expected field values;
//! * `rosbags` reads it as a bare ros2-profile .mcap and as a bag folder (metadata.yaml);
//! * `pymcap-cli` `info` and `doctor` find no errors or warnings;
//! * a replay into a second subscriber delivers the recorded counts and bytes per key.

use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::keys;
use dynav_proto::msg::dynav_msgs::{ActExchange, ActReply, ActRequest, PolicyStatus};
use dynav_proto::msg::std_msgs::Header;
use dynav_proto::RosMessage;
use dynav_recorder::inspect::{inspect, InspectReport};
use dynav_recorder::record::{self, RecordConfig, RecordReport};
use dynav_recorder::replay::{self, ReplayConfig};
use dynav_recorder::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::service::{self, ServiceConfig};
use dynav_tests::TempDir;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};
use zenoh::Wait;

const RAW_KEY: &str = "dynav/lab/notes";
const RAW_PAYLOAD: &[u8] = b"raw-stats-1";

struct Session {
    bag: PathBuf,
    file: PathBuf,
    report: RecordReport,
    exchange: ActExchange,
    inspected: InspectReport,
}

fn exchange() -> ActExchange {
    let mut request =
        ActRequest::new(Header::new(2_000_000_000, "world"), "testpol", ActRequest::MODE_DETERMINISTIC, 0);
    request.push(0, &[0.25; 1296], [1.0, 2.0, 0.5, -0.5], [3.0, -4.0]).expect("push");
    request.push(1, &[0.75; 1296], [-1.0, 0.0, 0.0, 0.25], [1.5, 2.5]).expect("push");
    let reply = ActReply {
        header: request.header.clone(),
        policy: "testpol".into(),
        policy_version: 3,
        batch: 2,
        agent_ids: vec![0, 1],
        accel: vec![0.5, -0.5, 1.0, 2.0],
        ..ActReply::default()
    };
    ActExchange { request, reply }
}

fn open(bus: &BusConfig) -> zenoh::Session {
    dynav_recorder::bus::open_session(bus).expect("session")
}

/// The recording's folder, `target/tmp/recorder-interop-<pid>`. The session lives in a static,
/// which is never dropped, so each run first removes the folders of test processes that have
/// ended (their pid is gone) instead of leaving one behind per run.
fn session_dir() -> PathBuf {
    let base = dynav_tests::workspace_root().join("target").join("tmp");
    if let Ok(entries) = std::fs::read_dir(&base) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(pid) = name.strip_prefix("recorder-interop-") {
                if Path::new("/proc/self").exists() && !Path::new("/proc").join(pid).exists() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
    }
    let dir = base.join(format!("recorder-interop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("session dir");
    dir
}

fn session() -> &'static Session {
    static S: OnceLock<Session> = OnceLock::new();
    S.get_or_init(|| {
        let dir = session_dir();
        let bag = dir.join("bag");
        let file = bag.join("session.mcap");
        let sim_ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
        let rec_ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));

        let mut cfg = ServiceConfig::new(SimConfig::default());
        cfg.agents = 4;
        cfg.rate = 1.0;
        cfg.bus = BusConfig::peer(vec![sim_ep.clone()], vec![]);
        let sim_stop = Stop::new();
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
        let sim = rt.spawn(service::run(cfg, sim_stop.clone()));

        let mut rc = RecordConfig::new(&file);
        rc.bus = BusConfig::peer(vec![rec_ep.clone()], vec![sim_ep]);
        rc.writer.bag_metadata = true;
        rc.writer.flush_interval = Duration::from_millis(200);
        let stop = Stop::new();
        let s2 = stop.clone();
        let recorder = std::thread::spawn(move || record::run(rc, s2));

        // The policy server's traffic, as it reaches the recorder.
        let bus = open(&BusConfig::peer(vec![], vec![rec_ep]));
        let ex_pub = bus.declare_publisher(keys::policy_exchange("testpol").expect("key")).wait().expect("pub");
        let st_pub = bus.declare_publisher(keys::policy_status("testpol").expect("key")).wait().expect("pub");
        let raw_pub = bus.declare_publisher(RAW_KEY).wait().expect("pub");
        let deadline = Instant::now() + Duration::from_secs(20);
        for p in [&ex_pub, &st_pub, &raw_pub] {
            while !p.matching_status().wait().is_ok_and(|m| m.matching()) {
                assert!(Instant::now() < deadline, "the recorder did not subscribe");
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let started = Instant::now();
        let status = PolicyStatus {
            header: Header::new(1_000_000_000, "world"),
            policy: "testpol".into(),
            event: PolicyStatus::EVENT_SERVING,
            version: 7,
            detail: "serving".into(),
        };
        st_pub.put(status.to_cdr().expect("cdr")).wait().expect("put");
        let ex = exchange();
        for _ in 0..3 {
            ex_pub.put(ex.to_cdr().expect("cdr")).wait().expect("put");
            std::thread::sleep(Duration::from_millis(100));
        }
        raw_pub.put(RAW_PAYLOAD).wait().expect("put");
        let wait = Duration::from_secs(3).saturating_sub(started.elapsed());
        std::thread::sleep(wait);
        stop.stop();
        let report = recorder.join().expect("recorder thread").expect("record");
        sim_stop.stop();
        rt.block_on(sim).expect("sim task").expect("sim");
        drop((ex_pub, st_pub, raw_pub));
        let _ = bus.close().wait();
        let inspected = inspect(&file).expect("inspect");
        Session { bag, file, report, exchange: ex, inspected }
    })
}

fn count(r: &InspectReport, topic: &str) -> u64 {
    r.channels.values().filter(|c| c.topic == topic).map(|c| c.count).sum()
}

#[test]
fn recording_of_a_sim_session_is_complete_and_inspectable() {
    let s = session();
    let r = &s.inspected;
    assert!(r.problems().is_empty(), "{:?}", r.problems());
    assert_eq!(r.messages(), s.report.messages, "every message written is in the file");
    for id in 0..4 {
        for (topic, ty, min) in [
            ("points", "sensor_msgs/msg/PointCloud2", 30),
            ("odom", "nav_msgs/msg/Odometry", 30),
            ("obs_map", "sensor_msgs/msg/Image", 30),
            ("accel_cmd", "geometry_msgs/msg/AccelStamped", 30),
            ("status", "dynav_msgs/msg/AgentStatus", 1),
        ] {
            let key = format!("dynav/agent/{id}/{topic}");
            let c = r.channels.values().find(|c| c.topic == key).unwrap_or_else(|| panic!("{key} not recorded"));
            assert_eq!(c.schema.as_deref(), Some(ty), "{key}");
            assert!(c.count >= min, "{key}: {} messages", c.count);
        }
    }
    assert_eq!(count(r, "dynav/policy/testpol/exchange"), 3);
    assert_eq!(count(r, "dynav/policy/testpol/status"), 1);
    let raw = r.channels.values().find(|c| c.topic == RAW_KEY).expect("the untyped key is recorded");
    assert_eq!((raw.schema.as_deref(), raw.count, raw.bytes), (None, 1, RAW_PAYLOAD.len() as u64));
    assert_eq!(s.report.unknown_keys.len(), 1);
    assert_eq!(s.report.unknown_keys[0].key, RAW_KEY);
    assert_eq!(s.report.policies["testpol"].iter().copied().collect::<Vec<_>>(), [3, 7]);

    let meta = r.metadata_named("dynav.session").expect("session metadata");
    assert_eq!(meta["dynav_version"], dynav_recorder::DYNAV_VERSION);
    assert_eq!(meta["hostname"], dynav_recorder::hostname());
    assert!(meta["config"].contains("keys=dynav/**") && meta["config"].contains("compression=zstd"), "{meta:?}");
    let end = r.metadata_named("dynav.session.end").expect("end metadata");
    assert_eq!(end["policies"], "testpol");
    assert_eq!(end["policy.testpol.versions"], "3,7");
    assert_eq!(end["untyped_keys"], RAW_KEY);
    let text = r.to_string();
    assert!(text.contains("dynav/agent/3/points") && text.contains("problems:   none"), "{text}");
}

fn python_report(mode: &str, path: &Path) -> Value {
    let python = dynav_tests::python();
    let script = dynav_tests::workspace_root().join("tests/python/mcap_interop.py");
    let out = Command::new(&python).arg(&script).arg(mode).arg(path).output().expect("run python");
    assert!(out.status.success(), "{mode}: {}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(report["errors"].as_array().map(Vec::len), Some(0), "{mode}: {}", report["errors"]);
    report
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn python_mcap_decodes_every_channel_into_the_expected_values() {
    let s = session();
    let rep = python_report("mcap", &s.file);
    assert_eq!(rep["profile"], "ros2");
    assert_eq!(rep["summary_messages"].as_u64(), Some(s.inspected.messages()));
    assert_eq!(rep["stamp_mismatches"], 0, "publish time = header stamp for every message");
    assert_eq!(rep["publish_after_log"], 0);
    let topics = rep["topics"].as_object().expect("topics");
    assert_eq!(topics.len(), s.inspected.channels.len(), "every channel read");
    for c in s.inspected.channels.values() {
        let t = &topics[&c.topic];
        assert_eq!(t["count"].as_u64(), Some(c.count), "{}", c.topic);
        assert_eq!(t["errors"].as_array().map(Vec::len), Some(0), "{}: {}", c.topic, t["errors"]);
        assert!(c.schema.is_none() || t["last"].is_object(), "{} was not decoded", c.topic);
    }
    for id in 0..4 {
        let odom = &topics[&format!("dynav/agent/{id}/odom")]["last"];
        assert_eq!(odom["frame_id"], "world");
        assert_eq!(odom["child_frame_id"], format!("agent{id}/body"));
        assert!((f(&odom["position"][2]) - 1.5).abs() < 1e-6, "held altitude");
        assert!((f(&odom["quat_norm"]) - 1.0).abs() < 1e-5);
        let pts = &topics[&format!("dynav/agent/{id}/points")]["last"];
        assert_eq!(pts["fields"], serde_json::json!(["x", "y", "z"]));
        assert_eq!(pts["point_step"], 12);
        assert_eq!(pts["data_len"].as_u64(), pts["width"].as_u64().map(|w| w * 12));
        assert_eq!(pts["frame_id"], format!("agent{id}/body"));
        let map = &topics[&format!("dynav/agent/{id}/obs_map")]["last"];
        assert_eq!(
            (map["height"].as_u64(), map["width"].as_u64(), map["n"].as_u64()),
            (Some(36), Some(36), Some(1296))
        );
        assert_eq!(map["encoding"], "32FC1");
        assert!(f(&map["min"]) >= 0.0 && f(&map["max"]) <= 1.0);
        let acc = &topics[&format!("dynav/agent/{id}/accel_cmd")]["last"]["accel"];
        assert!(f(&acc[0]).hypot(f(&acc[1])) <= 6.0 * std::f64::consts::SQRT_2 + 1e-6);
        let st = &topics[&format!("dynav/agent/{id}/status")]["last"];
        assert_eq!(st["agent_id"], id);
        assert_eq!(st["scenario"], "s1");
        // Simulated time: stamps 50 ms apart.
        assert_eq!(odom["stamp_ns"].as_u64().map(|t| t % 50_000_000), Some(0));
    }
    let ex = &topics["dynav/policy/testpol/exchange"];
    let want = &s.exchange;
    for which in ["first", "last"] {
        let e = &ex[which];
        assert_eq!(e["batch"], 2);
        assert_eq!(e["agent_ids"], serde_json::json!([0, 1]));
        assert_eq!(e["obstacle_map_len"], 2 * 1296);
        assert_eq!(f(&e["obstacle_map_first"]), 0.25);
        assert_eq!(e["state"], serde_json::json!(want.request.state));
        assert_eq!(e["command"], serde_json::json!(want.request.command));
        assert_eq!(e["accel"], serde_json::json!(want.reply.accel));
        assert_eq!((e["reply_policy"].as_str(), e["policy_version"].as_u64()), (Some("testpol"), Some(3)));
        assert_eq!(e["stamp_ns"], 2_000_000_000u64);
    }
    let st = &topics["dynav/policy/testpol/status"]["last"];
    assert_eq!(
        (st["version"].as_u64(), st["event"].as_u64(), st["detail"].as_str()),
        (Some(7), Some(0), Some("serving"))
    );
    let raw = &topics[RAW_KEY];
    assert_eq!(raw["schema"], "");
    let hex: String = RAW_PAYLOAD.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(raw["raw"], serde_json::json!([hex]));
    assert_eq!(rep["metadata"]["dynav.session"]["hostname"], dynav_recorder::hostname());
}

#[test]
fn rosbags_reads_the_bare_file_and_the_bag_folder() {
    let s = session();
    let mcap = python_report("mcap", &s.file);
    for path in [&s.file, &s.bag] {
        let rep = python_report("rosbags", path);
        let topics = rep["topics"].as_object().expect("topics");
        for c in s.inspected.channels.values().filter(|c| c.schema.is_some()) {
            let t =
                topics.get(&c.topic).unwrap_or_else(|| panic!("{}: rosbags returned no {}", path.display(), c.topic));
            assert_eq!(t["count"].as_u64(), Some(c.count), "{}: {}", path.display(), c.topic);
            assert_eq!(t["errors"].as_array().map(Vec::len), Some(0), "{}: {}", c.topic, t["errors"]);
            assert_eq!(t["schema"].as_str(), c.schema.as_deref());
        }
        // The same values as the mcap reader: PointCloud2, Odometry and a dynav_msgs type.
        for topic in
            ["dynav/agent/0/points", "dynav/agent/2/odom", "dynav/policy/testpol/exchange", "dynav/agent/1/status"]
        {
            assert_eq!(topics[topic]["last"], mcap["topics"][topic]["last"], "{}: {topic}", path.display());
            assert_eq!(topics[topic]["first"], mcap["topics"][topic]["first"], "{}: {topic}", path.display());
        }
        let conns = rep["connections"].as_array().expect("connections");
        let schemaless = conns.iter().filter(|c| c["msgtype"] == "__schemaless__").count();
        if path.is_dir() {
            assert_eq!(schemaless, 0, "metadata.yaml lists typed topics only");
            let typed: u64 = s.inspected.channels.values().filter(|c| c.schema.is_some()).map(|c| c.count).sum();
            assert_eq!(rep["message_count"].as_u64(), Some(typed));
        } else {
            assert_eq!(schemaless, 1, "the raw key is a schema-less connection");
        }
    }
}

fn doctor(path: &Path) -> (u64, u64, Vec<String>) {
    let python = dynav_tests::python();
    let cli = python.with_file_name("pymcap-cli");
    let out = Command::new(&cli)
        .args(["doctor", "--format", "jsonl", "--strict-message-order"])
        .arg(path)
        .output()
        .expect("run pymcap-cli doctor");
    let mut findings = Vec::new();
    let (mut errors, mut warnings) = (u64::MAX, u64::MAX);
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let v: Value = serde_json::from_str(line).unwrap_or(Value::Null);
        match v["type"].as_str() {
            Some("summary") => {
                errors = v["errors"].as_u64().unwrap_or(u64::MAX);
                warnings = v["warnings"].as_u64().unwrap_or(u64::MAX);
            }
            Some("finding") if v["severity"] != "info" => findings.push(format!("{}: {}", v["code"], v["message"])),
            _ => {}
        }
    }
    (errors, warnings, findings)
}

#[test]
fn pymcap_cli_info_and_doctor_find_no_errors() {
    let s = session();
    let cli = dynav_tests::python().with_file_name("pymcap-cli");
    let out = Command::new(&cli).arg("info").arg(&s.file).output().expect("run pymcap-cli info");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("ros2") && text.contains("dynav/agent/0/points"), "{text}");
    let (errors, warnings, findings) = doctor(&s.file);
    assert_eq!((errors, warnings), (0, 0), "{findings:?}");

    // The same judge on a crashed copy (cut mid-file) and on its recovery.
    let tmp = TempDir::new("dynav-doctor");
    let cut = tmp.path().join("cut.mcap");
    let bytes = std::fs::read(&s.file).expect("read");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let (errors, _, findings) = doctor(&cut);
    assert!(errors > 0 && errors != u64::MAX, "doctor should reject a cut file: {findings:?}");
    let rep = dynav_recorder::recover::recover(&cut, &cut, dynav_recorder::Compression::Zstd, false).expect("recover");
    assert!(rep.rewritten && rep.messages > 0);
    let (errors, warnings, findings) = doctor(&cut);
    assert_eq!((errors, warnings), (0, 0), "{findings:?}");
}

#[test]
fn replay_into_a_second_subscriber_matches_counts_and_bytes() {
    let s = session();
    let ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let sub_session = open(&BusConfig::peer(vec![ep.clone()], vec![]));
    let got: Arc<Mutex<BTreeMap<String, (u64, u64)>>> = Arc::default();
    let g = got.clone();
    let sub = sub_session
        .declare_subscriber(keys::ALL)
        .callback(move |sample| {
            if let Ok(mut m) = g.lock() {
                let e = m.entry(sample.key_expr().to_string()).or_default();
                e.0 += 1;
                e.1 += sample.payload().len() as u64;
            }
        })
        .wait()
        .expect("subscribe");
    let mut cfg = ReplayConfig::new(&s.file);
    cfg.rate = 4.0;
    cfg.bus = BusConfig::peer(vec![], vec![ep]);
    let report = replay::run(cfg, Stop::new()).expect("replay");
    let total = s.inspected.messages();
    let deadline = Instant::now() + Duration::from_secs(10);
    while got.lock().map(|m| m.values().map(|v| v.0).sum::<u64>()).unwrap_or(0) < total && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    drop(sub);
    let _ = sub_session.close().wait();
    assert_eq!(report.published, total);
    let want: BTreeMap<String, (u64, u64)> =
        s.inspected.channels.values().map(|c| (c.topic.clone(), (c.count, c.bytes))).collect();
    let got = got.lock().expect("lock").clone();
    assert_eq!(got, want, "the subscriber received what was recorded, key by key");
    assert_eq!(report.per_topic, want);
    let expected_wall = s.inspected.duration_s() / 4.0;
    assert!(report.wall_s >= expected_wall * 0.95, "{} s for {expected_wall} s", report.wall_s);
    // Every message was scheduled and its timing error measured; how small that error is, is a
    // benchmark figure (`dynav bench record`), not a timed assertion.
    assert!(report.timing.samples == total && report.timing.p99_us.is_finite(), "{:?}", report.timing);
}
