//! The bridge against an independent MAVLink peer: pymavlink plays PX4 and checks what the
//! bridge streams — message id, type_mask 3135, LOCAL_NED frame, NED signs, the rate, and the
//! offboard handshake (stream first, then OFFBOARD and arm).

use dynav_bridge::config::BridgeConfig;
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::AgentStatus;
use dynav_proto::msg::geometry_msgs::{Point, Pose, Quaternion, Twist, Vector3};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::std_msgs::Header;
use serde_json::Value;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_autopilot_receives_ned_acceleration_setpoints_and_the_offboard_handshake() {
    let python = dynav_tests::python();
    let script = dynav_tests::workspace_root().join("tests/python/fake_px4.py");
    let port = bus::free_loopback_udp_port().expect("udp port");
    let session = bus::open(&BusConfig::peer(
        vec![format!("tcp/127.0.0.1:{}", bus::free_loopback_port().expect("port"))],
        vec![],
    ))
    .await
    .expect("session");
    let mut cfg = BridgeConfig::default();
    cfg.mavlink.listen = format!("127.0.0.1:{port}");
    cfg.policy = "no-such-policy".into();
    cfg.goal = None; // no goal: the bridge brakes to hover, a known command
    let bridge = dynav_bridge::bridge::start(&session, cfg).await.expect("bridge");
    let status = session.declare_subscriber(dynav_proto::keys::agent_status(0).expect("key")).await.expect("sub");

    // Sensors: at 1.0 m (holds 1.5 m: 2 m/s^2 up), flying east at 1 m/s (brakes at 1.5 m/s^2 west).
    let stop = Arc::new(AtomicBool::new(false));
    let feeder = {
        let (s, stop) = (session.clone(), stop.clone());
        tokio::spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                let odom = Odometry::new(
                    Header::new(1, "camera_init"),
                    "body",
                    Pose { position: Point::new(0.0, 0.0, 1.0), orientation: Quaternion::new(0.0, 0.0, 0.0, 1.0) },
                    Twist { linear: Vector3::new(1.0, 0.0, 0.0), angular: Vector3::default() },
                );
                let _ = s.put("Odometry", cdr::encode(&odom).expect("encode")).await;
                let cloud = PointCloud2::from_livox(Header::new(1, "livox_frame"), &[[3.0, 0.0, 0.0]], 0.0, 1e-5);
                let _ = s.put("livox/lidar", cdr::encode(&cloud).expect("encode")).await;
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        })
    };
    let out = tokio::task::spawn_blocking(move || {
        Command::new(python).arg(script).arg(port.to_string()).arg("4").output().expect("run fake_px4.py")
    })
    .await
    .expect("join");
    assert!(out.status.success(), "fake_px4.py: {}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    let sps = v["setpoints"].as_array().expect("setpoints");
    assert!(sps.len() > 100, "{} setpoints in 4 s", sps.len());
    for sp in sps {
        assert_eq!(sp["id"], 84, "SET_POSITION_TARGET_LOCAL_NED");
        assert_eq!(sp["type_mask"], 3135);
        assert_eq!(sp["frame"], 1, "MAV_FRAME_LOCAL_NED");
        assert_eq!(sp["target"], serde_json::json!([1, 1]));
        assert_eq!(sp["v2"], true, "MAVLink 2");
    }
    // Rate over the stream: at least 20 Hz (configured 50).
    let t = |x: &Value| x["t"].as_f64().expect("t");
    let span = t(&sps[sps.len() - 1]) - t(&sps[0]);
    let rate = (sps.len() - 1) as f64 / span;
    assert!(rate >= 20.0, "setpoint rate {rate:.1} Hz");
    // NED signs: braking west is -1.5 on NED y (east), nothing north, climbing is negative down.
    let last = &sps[sps.len() - 1];
    let f = |k: &str| last[k].as_f64().expect("f");
    assert!(f("afx").abs() < 1e-3, "{last}");
    assert!((f("afy") + 1.5).abs() < 1e-3, "{last}");
    assert!((f("afz") + 2.0).abs() < 1e-3, "{last}");
    // The handshake: OFFBOARD (176, param2 6) and arm (400, param1 1) after > 1 s of streaming.
    let cmds = v["commands"].as_array().expect("commands");
    let first_mode = cmds.iter().find(|c| c["command"] == 176).expect("DO_SET_MODE sent");
    assert_eq!(first_mode["param2"], 6.0);
    assert!(
        t(first_mode) - t(&sps[0]) >= 1.0,
        "OFFBOARD asked {:.2} s after the stream began",
        t(first_mode) - t(&sps[0])
    );
    assert!(cmds.iter().any(|c| c["command"] == 400 && c["param1"] == 1.0), "arm sent");
    assert_eq!(v["armed"], true);
    assert_eq!(v["main_mode"], 6);
    // Its state is on the bus: engaged, braking because there is no goal.
    let mut seen = None;
    while let Ok(Some(s)) = status.try_recv() {
        seen = cdr::decode::<AgentStatus>(&s.payload().to_bytes()).ok();
    }
    let s = seen.expect("a status");
    assert_eq!(s.mode, AgentStatus::MODE_FAILSAFE_HOVER, "{s:?}");
    assert!(s.detail.contains("no goal"), "{s:?}");
    stop.store(true, Ordering::Relaxed);
    let _ = feeder.await;
    bridge.shutdown().await;
    let _ = session.close().await;
}
