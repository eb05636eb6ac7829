//! The bridge against an independent MAVLink peer: pymavlink plays PX4 and checks what the
//! bridge streams — message id, type_mask 3135, LOCAL_NED frame, NED signs, the rate — and the
//! offboard handshake: asked only once every input is fresh, after streaming to the heard
//! autopilot. With MAVLink 2 signing both ways, pymavlink (its own signing code) and the bridge
//! accept each other; with another key neither believes the other.

use dynav_bridge::config::BridgeConfig;
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::AgentStatus;
use dynav_proto::msg::geometry_msgs::{Point, PointStamped, Pose, Quaternion, Twist, Vector3};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::std_msgs::Header;
use serde_json::Value;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Sensors at 1.0 m (holds 1.5 m: 2 m/s^2 up), flying east at 1 m/s (brakes at 1.5 m/s^2 west).
fn feeder(s: zenoh::Session, stop: Arc<AtomicBool>) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        while !stop.load(Ordering::Relaxed) {
            let odom = Odometry::new(
                Header::new(1, "camera_init"),
                "body",
                Pose { position: Point::new(0.0, 0.0, 1.0), orientation: Quaternion::new(0.0, 0.0, 0.0, 1.0) },
                Twist { linear: Vector3::new(1.0, 0.0, 0.0), angular: Vector3::default() },
            );
            let _ = s.put("Odometry", cdr::encode(&odom).expect("encode")).await;
            let cloud = PointCloud2::from_livox(Header::new(1, "livox_frame"), &[[6.0, 0.0, 0.0]], 0.0, 1e-5);
            let _ = s.put("livox/lidar", cdr::encode(&cloud).expect("encode")).await;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
}

struct Run {
    summary: Value,
    bridge_heartbeats: u64,
    bridge_unsigned: u64,
    statuses: Vec<AgentStatus>,
}

/// The bridge (its MAVLink peer: fake_px4.py on its own port) flies for `seconds`; the goal is
/// published after `goal_after` s. `bridge_key` / `px4_key`: MAVLink signing keys (hex).
async fn fly(seconds: f32, goal_after: f32, bridge_key: Option<&str>, px4_key: Option<&str>) -> Run {
    let python = dynav_tests::python();
    let script = dynav_tests::workspace_root().join("tests/python/fake_px4.py");
    let (bport, aport) =
        (bus::free_loopback_udp_port().expect("udp port"), bus::free_loopback_udp_port().expect("udp"));
    let session = bus::open(&BusConfig::peer(
        vec![format!("tcp/127.0.0.1:{}", bus::free_loopback_port().expect("port"))],
        vec![],
    ))
    .await
    .expect("session");
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    let srv = dynav_eval::serve_model(&session, "dynav-default", &model).await.expect("policy server");
    let dir = dynav_tests::TempDir::new("bridge-mavlink");
    let mut cfg = BridgeConfig::default();
    cfg.mavlink.listen = format!("127.0.0.1:{bport}");
    cfg.mavlink.peer = format!("127.0.0.1:{aport}");
    cfg.offboard.auto_engage = true;
    if let Some(k) = bridge_key {
        let f = dir.path().join("mav.key");
        std::fs::write(&f, k).expect("key file");
        cfg.mavlink.signing_key_file = f.display().to_string();
    }
    cfg.goal = None; // no goal: the bridge brakes to hover, a known command, and must not engage
    let bridge = dynav_bridge::bridge::start(&session, cfg).await.expect("bridge");
    let status = session.declare_subscriber(dynav_proto::keys::agent_status(0).expect("key")).await.expect("sub");
    let stop = Arc::new(AtomicBool::new(false));
    let feed = feeder(session.clone(), stop.clone());
    let mut cmd = Command::new(python);
    cmd.arg(script).arg(aport.to_string()).arg(seconds.to_string());
    if let Some(k) = px4_key {
        cmd.arg(k);
    }
    let px4 = tokio::task::spawn_blocking(move || cmd.output().expect("run fake_px4.py"));
    tokio::time::sleep(Duration::from_secs_f32(goal_after)).await;
    let goal = PointStamped { header: Header::new(1, "camera_init"), point: Point::new(8.0, 0.0, 1.0) };
    session
        .put(dynav_proto::keys::agent_goal(0).expect("key"), cdr::encode(&goal).expect("encode"))
        .await
        .expect("goal");
    let out = px4.await.expect("join");
    assert!(out.status.success(), "fake_px4.py: {}", String::from_utf8_lossy(&out.stderr));
    let summary: Value = serde_json::from_slice(&out.stdout).expect("json");
    let mut statuses = Vec::new();
    while let Ok(Some(s)) = status.try_recv() {
        statuses.extend(cdr::decode::<AgentStatus>(&s.payload().to_bytes()).ok());
    }
    let run = Run {
        summary,
        bridge_heartbeats: bridge.stats().heartbeats.load(Ordering::Relaxed),
        bridge_unsigned: bridge.link().stats().unsigned_frames.load(Ordering::Relaxed),
        statuses,
    };
    stop.store(true, Ordering::Relaxed);
    let _ = feed.await;
    bridge.shutdown().await;
    srv.shutdown().await;
    let _ = session.close().await;
    run
}

fn t(x: &Value) -> f64 {
    x["t"].as_f64().expect("t")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_autopilot_receives_ned_acceleration_setpoints_and_the_offboard_handshake() {
    let run = fly(7.0, 3.5, None, None).await;
    let v = &run.summary;
    let sps = v["setpoints"].as_array().expect("setpoints");
    assert!(sps.len() > 150, "{} setpoints in 7 s", sps.len());
    for sp in sps {
        assert_eq!(sp["id"], 84, "SET_POSITION_TARGET_LOCAL_NED");
        assert_eq!(sp["type_mask"], 3135);
        assert_eq!(sp["frame"], 1, "MAV_FRAME_LOCAL_NED");
        assert_eq!(sp["target"], serde_json::json!([1, 1]));
        assert_eq!(sp["v2"], true, "MAVLink 2");
    }
    // Rate over the stream: at least 20 Hz (configured 50).
    let span = t(&sps[sps.len() - 1]) - t(&sps[0]);
    let rate = (sps.len() - 1) as f64 / span;
    assert!(rate >= 20.0, "setpoint rate {rate:.1} Hz");
    // NED signs before the goal: braking west is -1.5 on NED y (east), nothing north, climbing is
    // negative down. (The goal comes 3.5 s after fake_px4.py was started, so after its t = 1.5.)
    let early: Vec<&Value> = sps.iter().filter(|s| t(s) < 1.5).collect();
    assert!(early.len() > 20, "{} setpoints before t = 1.5 s", early.len());
    for sp in early {
        let f = |k: &str| sp[k].as_f64().expect("f");
        assert!(f("afx").abs() < 1e-3, "{sp}");
        assert!((f("afy") + 1.5).abs() < 1e-3, "{sp}");
        assert!((f("afz") + 2.0).abs() < 1e-3, "{sp}");
    }
    // The handshake: OFFBOARD (176, param2 6) and arm (400, param1 1), only once the goal made
    // every input fresh, and after > 1 s of streaming to the heard autopilot.
    let cmds = v["commands"].as_array().expect("commands");
    let first_mode = cmds.iter().find(|c| c["command"] == 176).expect("DO_SET_MODE sent");
    assert_eq!(first_mode["param2"], 6.0);
    assert!(t(first_mode) >= 1.5, "OFFBOARD asked at t = {:.2} s, before the goal was set", t(first_mode));
    assert!(t(first_mode) - t(&sps[0]) >= 1.0);
    assert!(cmds.iter().any(|c| c["command"] == 400 && c["param1"] == 1.0), "arm sent");
    assert_eq!(v["armed"], true);
    assert_eq!(v["main_mode"], 6);
    // Its state was on the bus: braking without a goal, then nominal and engaged.
    assert!(run.statuses.iter().any(|s| s.mode == AgentStatus::MODE_DISARMED && s.detail.contains("no goal")));
    assert_eq!(run.statuses.last().map(|s| s.mode), Some(AgentStatus::MODE_NOMINAL), "{:?}", run.statuses.last());
    assert!(run.bridge_heartbeats > 10);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mavlink_signing_interoperates_with_pymavlink_and_refuses_another_key() {
    let key = "8f".repeat(32);
    let other = "17".repeat(32);
    // The same key on both sides: pymavlink (which rejects unsigned frames) receives the stream
    // and the bridge believes its heartbeats, so the handshake completes.
    let run = fly(5.0, 0.5, Some(&key), Some(&key)).await;
    let sps = run.summary["setpoints"].as_array().expect("setpoints");
    assert!(sps.len() > 100, "{} signed setpoints", sps.len());
    assert!(sps.iter().all(|s| s["signed"] == true));
    assert!(run.bridge_heartbeats > 5);
    assert_eq!(run.summary["armed"], true);
    // Another key: nothing is believed either way.
    let run = fly(4.0, 0.5, Some(&key), Some(&other)).await;
    assert_eq!(run.summary["setpoints"].as_array().map(Vec::len), Some(0));
    assert_eq!(run.bridge_heartbeats, 0);
    assert!(run.bridge_unsigned > 5, "{} dropped", run.bridge_unsigned);
    assert!(run.summary["commands"].as_array().is_some_and(Vec::is_empty));
    // The bridge signs, pymavlink does not: the bridge drops its unsigned heartbeats.
    let run = fly(3.0, 0.5, Some(&key), None).await;
    assert_eq!(run.bridge_heartbeats, 0);
    assert!(run.bridge_unsigned > 5);
}
