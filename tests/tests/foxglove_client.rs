//! `dynav sim --foxglove` watched by a third-party Foxglove client: Foxglove's own
//! `FoxgloveClient` (npm `@foxglove/ws-protocol`, over `ws`) in Node connects to the real
//! binary's WebSocket server, subscribes to every channel advertised, and reports what it got.
//! Every agent topic of the key space must be advertised with its ROS 2 type, `cdr` and
//! `ros2msg`, and stream; the first point cloud must decode with dynav's CDR decoder; and every
//! topic the Foxglove layout of `dashboards/foxglove/` names must be among those that streamed.
//! The same client then watches `dynav replay --foxglove` stream a recording.

use dynav_proto::bus::free_loopback_port;
use dynav_proto::cdr;
use dynav_proto::keys::{self, AgentTopic};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::RosMessage;
use dynav_tests::prometheus::Daemon;
use dynav_tests::{workspace_root, TempDir};
use serde_json::Value;
use std::collections::BTreeSet;
use std::process::Command;
use std::time::{Duration, Instant};

const AGENTS: u32 = 2;
/// How long the client listens.
const WINDOW_S: u32 = 8;

fn hex(text: &str) -> Vec<u8> {
    assert!(text.len().is_multiple_of(2), "odd hex length");
    (0..text.len()).step_by(2).map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex")).collect()
}

/// Every string in a JSON document (object keys too: panels key their settings by topic)
/// that starts with `/dynav/`, cut before a message path (`/dynav/agent/0/odom.pose...`).
fn layout_topics(v: &Value, out: &mut BTreeSet<String>) {
    fn take(s: &str, out: &mut BTreeSet<String>) {
        if s.starts_with("/dynav/") {
            out.insert(s.split(['.', '{', '[']).next().unwrap_or(s).trim().to_string());
        }
    }
    match v {
        Value::String(s) => take(s, out),
        Value::Array(a) => a.iter().for_each(|x| layout_topics(x, out)),
        Value::Object(o) => {
            for (k, x) in o {
                take(k, out);
                layout_topics(x, out);
            }
        }
        _ => {}
    }
}

#[test]
fn a_foxglove_client_sees_every_agent_topic_of_dynav_sim() {
    // The third-party client first: where it cannot be installed, this fails saying why.
    dynav_tests::foxglove_client();
    let dynav = dynav_tests::dynav_binary();
    let dir = TempDir::new("dynav-foxglove");
    let port = free_loopback_port().expect("free port");
    let zport = free_loopback_port().expect("free port");
    let url = format!("ws://127.0.0.1:{port}");
    let mut sim = Daemon::start(
        "dynav-sim",
        Command::new(&dynav).args([
            "sim",
            "--agents",
            &AGENTS.to_string(),
            "--foxglove",
            &format!("127.0.0.1:{port}"),
            "--listen",
            &format!("tcp/127.0.0.1:{zport}"),
        ]),
        dir.path(),
    );
    wait_for_line(&mut sim, &format!("Foxglove WebSocket server on {url}"));
    let report = foxglove_report(&url, WINDOW_S, &mut sim);
    sim.assert_running();
    let status = sim.stop("INT", Duration::from_secs(20));
    assert!(
        status.is_some_and(|s| s.success()),
        "dynav sim did not finish cleanly on SIGINT: {status:?}\n{}",
        sim.log()
    );
    assert_eq!(report["errors"], serde_json::json!([]), "client errors: {report:#}");
    assert_eq!(report["statuses"], serde_json::json!([]), "the server complained: {report:#}");
    let info = &report["serverInfo"];
    assert_eq!(info["name"], "dynav sim");
    assert_eq!(info["capabilities"], serde_json::json!([]));
    let topics = report["topics"].as_object().expect("topics");

    // Every agent topic of both agents, whatever the key space holds.
    for id in 0..AGENTS {
        for topic in AgentTopic::ALL {
            let name = format!("/{}", keys::agent(id, topic).expect("key"));
            let t = topics.get(&name).unwrap_or_else(|| {
                panic!("{name} not advertised; advertised: {:?}", topics.keys().collect::<Vec<_>>())
            });
            assert_eq!(t["schemaName"], topic.ros_type(), "{name}");
            assert_eq!(t["encoding"], "cdr", "{name}");
            assert_eq!(t["schemaEncoding"], "ros2msg", "{name}");
            let schema = dynav_proto::msg::schema_text(topic.ros_type()).expect("schema");
            assert_eq!(t["schemaLength"].as_u64(), Some(schema.len() as u64), "{name}: the full schema text");
            assert!(t["messages"].as_u64().unwrap_or(0) >= 1, "{name} received nothing: {t}");
        }
    }
    assert!(topics["/dynav/agent/0/points"]["messages"].as_u64().unwrap_or(0) >= 20, "points stream at 20 Hz");

    // The first point cloud, as the client got it, is a valid PointCloud2 in the body frame, and
    // its Message Data timestamp is the wall-clock time it was received (the sim's headers carry
    // simulated time, seconds from 0).
    let wall = dynav_proto::msg::std_msgs::now_ns();
    for id in 0..AGENTS {
        let t = &topics[&format!("/dynav/agent/{id}/points")];
        let bytes = hex(t["first"].as_str().expect("first payload"));
        let pc: PointCloud2 = cdr::decode(&bytes).unwrap_or_else(|e| panic!("{}: {e}", PointCloud2::TYPE_NAME));
        assert_eq!(pc.header.frame_id, format!("agent{id}/body"));
        let fields: Vec<&str> = pc.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(fields, ["x", "y", "z"]);
        assert_eq!(pc.data.len(), (pc.row_step * pc.height) as usize);
        assert_eq!(pc.row_step, pc.point_step * pc.width);
        let received: u64 = t["firstTimestamp"].as_str().and_then(|s| s.parse().ok()).expect("firstTimestamp");
        assert!(received <= wall && wall - received < 300_000_000_000, "receive time {received}, now {wall}");
        assert!(pc.header.stamp_ns() < 3_600_000_000_000, "simulated time in the header");
        let odom = &topics[&format!("/dynav/agent/{id}/odom")];
        let o: Odometry = cdr::decode(&hex(odom["first"].as_str().expect("odom"))).expect("Odometry");
        assert_eq!(
            (o.header.frame_id.as_str(), o.child_frame_id.as_str()),
            ("world", format!("agent{id}/body").as_str())
        );
    }

    // The Foxglove layout names only topics that stream.
    let layout = workspace_root().join("dashboards/foxglove/dynav-layout.json");
    if layout.exists() {
        let text = std::fs::read_to_string(&layout).expect("read the layout");
        let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", layout.display()));
        let mut named = BTreeSet::new();
        layout_topics(&v, &mut named);
        assert!(!named.is_empty(), "{} names no /dynav/ topic", layout.display());
        let streamed: BTreeSet<&str> =
            topics.iter().filter(|(_, t)| t["messages"].as_u64().unwrap_or(0) > 0).map(|(k, _)| k.as_str()).collect();
        let missing: Vec<&String> = named.iter().filter(|t| !streamed.contains(t.as_str())).collect();
        assert!(
            missing.is_empty(),
            "{} names topics that did not stream from `dynav sim --agents {AGENTS}`: {missing:?} (streamed: {streamed:?})",
            layout.display()
        );
    }
}

/// Runs the Node client against `url` for `seconds`; its JSON report.
fn foxglove_report(url: &str, seconds: u32, other: &mut Daemon) -> Value {
    let script = workspace_root().join("tests/node/foxglove_client.mjs");
    let out = Command::new("node")
        .arg(&script)
        .arg(dynav_tests::foxglove_client())
        .arg(url)
        .arg(seconds.to_string())
        .output()
        .expect("run node (Node.js 18+ is needed for the third-party Foxglove client)");
    assert!(
        out.status.success(),
        "the Foxglove client failed ({}):\n{}\n{}\nserver log:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
        other.log()
    );
    serde_json::from_slice(&out.stdout).expect("the client's JSON")
}

fn wait_for_line(d: &mut Daemon, line: &str) {
    let t0 = Instant::now();
    while !d.log().contains(line) {
        d.assert_running();
        assert!(t0.elapsed() < Duration::from_secs(60), "no line {line:?}; log:\n{}", d.log());
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `dynav replay --foxglove`: the replay's own session reaches the forwarder's, so what it
/// replays streams to Foxglove as it would live.
#[test]
fn a_foxglove_client_sees_what_dynav_replay_publishes() {
    dynav_tests::foxglove_client();
    let dynav = dynav_tests::dynav_binary();
    let dir = TempDir::new("dynav-foxglove-replay");
    let zport = free_loopback_port().expect("free port");
    let ep = format!("tcp/127.0.0.1:{zport}");
    let mut sim =
        Daemon::start("sim", Command::new(&dynav).args(["sim", "--agents", "1", "--listen", &ep]), dir.path());
    wait_for_line(&mut sim, "dynav sim running");
    let file = dir.path().join("r.mcap");
    let rec = Command::new(&dynav)
        .args(["record", "--connect", &ep, "--duration", "4s", "--out"])
        .arg(&file)
        .output()
        .expect("run dynav record");
    assert!(rec.status.success(), "dynav record: {}", String::from_utf8_lossy(&rec.stderr));
    sim.stop("INT", Duration::from_secs(20));

    let port = free_loopback_port().expect("free port");
    let url = format!("ws://127.0.0.1:{port}");
    let mut replay = Daemon::start(
        "replay",
        Command::new(&dynav).arg("replay").arg(&file).args(["--loop", "--foxglove", &format!("127.0.0.1:{port}")]),
        dir.path(),
    );
    wait_for_line(&mut replay, &format!("Foxglove WebSocket server on {url}"));
    let report = foxglove_report(&url, 5, &mut replay);
    replay.assert_running();
    let status = replay.stop("INT", Duration::from_secs(20));
    assert!(status.is_some_and(|s| s.success()), "dynav replay did not finish cleanly: {status:?}\n{}", replay.log());
    assert_eq!(report["errors"], serde_json::json!([]), "{report:#}");
    assert_eq!(report["serverInfo"]["name"], "dynav replay");
    let topics = report["topics"].as_object().expect("topics");
    // The streams (the goal is published only at an episode start, which 4 s may not hold).
    for topic in AgentTopic::ALL.into_iter().filter(|t| *t != AgentTopic::Goal) {
        let name = format!("/{}", keys::agent(0, topic).expect("key"));
        let t = topics.get(&name).unwrap_or_else(|| panic!("{name} not advertised: {report:#}"));
        assert_eq!(t["schemaName"], topic.ros_type());
        assert!(t["messages"].as_u64().unwrap_or(0) >= 1, "{name}: {t}");
    }
    let pc: PointCloud2 =
        cdr::decode(&hex(topics["/dynav/agent/0/points"]["first"].as_str().expect("first"))).expect("PointCloud2");
    assert_eq!(pc.header.frame_id, "agent0/body");
}

/// `dynav view`: a viewer's own participant, connected to a running `dynav sim` the way a ground
/// viewer connects to the router, serves what it sees; SIGTERM stops it cleanly with a summary.
#[test]
fn dynav_view_serves_another_processes_traffic() {
    dynav_tests::foxglove_client();
    let dynav = dynav_tests::dynav_binary();
    let dir = TempDir::new("dynav-foxglove-view");
    let zport = free_loopback_port().expect("free port");
    let ep = format!("tcp/127.0.0.1:{zport}");
    let mut sim =
        Daemon::start("sim", Command::new(&dynav).args(["sim", "--agents", "1", "--listen", &ep]), dir.path());
    wait_for_line(&mut sim, "dynav sim running");
    let port = free_loopback_port().expect("free port");
    let url = format!("ws://127.0.0.1:{port}");
    let mut view = Daemon::start(
        "view",
        Command::new(&dynav).args(["view", "--connect", &ep, "--foxglove", &format!("127.0.0.1:{port}")]),
        dir.path(),
    );
    wait_for_line(&mut view, &format!("Foxglove WebSocket on {url}"));
    let report = foxglove_report(&url, 5, &mut view);
    view.assert_running();
    let status = view.stop("TERM", Duration::from_secs(20));
    assert!(
        status.is_some_and(|s| s.success()),
        "dynav view did not stop cleanly on SIGTERM: {status:?}\n{}",
        view.log()
    );
    assert!(view.log().contains("samples forwarded"), "no summary: {}", view.log());
    sim.stop("INT", Duration::from_secs(20));
    assert_eq!(report["errors"], serde_json::json!([]), "{report:#}");
    assert_eq!(report["serverInfo"]["name"], "dynav view");
    let topics = report["topics"].as_object().expect("topics");
    for topic in [AgentTopic::Points, AgentTopic::Scene, AgentTopic::Flight, AgentTopic::Tf] {
        let name = format!("/{}", keys::agent(0, topic).expect("key"));
        let t = topics.get(&name).unwrap_or_else(|| panic!("{name} not advertised: {report:#}"));
        assert_eq!(t["schemaName"], topic.ros_type());
        assert!(t["messages"].as_u64().unwrap_or(0) >= 1, "{name}: {t}");
    }
}

#[test]
fn layout_topics_are_cut_before_message_paths() {
    let v = serde_json::json!({
        "configById": {
            "3D!a": {"topics": {"/dynav/agent/0/points": {"visible": true}}, "followTf": "world"},
            "Plot!b": {"paths": [{"value": "/dynav/agent/1/odom.twist.twist.linear.x"}]},
            "Indicator!c": {"path": "/dynav/agent/0/status{agent_id==0}.event"},
            "Raw!d": {"topicPath": "/dynav/agent/0/goal.point"}
        },
        "other": ["/not/dynav", 3, null]
    });
    let mut named = BTreeSet::new();
    layout_topics(&v, &mut named);
    let want: BTreeSet<String> =
        ["/dynav/agent/0/goal", "/dynav/agent/0/points", "/dynav/agent/0/status", "/dynav/agent/1/odom"]
            .into_iter()
            .map(String::from)
            .collect();
    assert_eq!(named, want);
}
