//! The bridge takes ROS 2 sensors on both Zenoh key layouts — zenoh-bridge-ros2dds (key = topic)
//! and rmw_zenoh (domain/topic/type/hash, with its 33-byte attachment) — from an independent
//! publisher (Python eclipse-zenoh, messages serialised by rosbags), and builds the obstacle map
//! the simulator's encoder builds from the same points and pose.

use dynav_bridge::config::BridgeConfig;
use dynav_bridge::ros::RosLayout;
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::cdr;
use dynav_proto::encoder::{EncoderConfig, ObstacleEncoder};
use dynav_proto::msg::dynav_msgs::FlightState;
use dynav_proto::msg::sensor_msgs::Image;
use dynav_proto::msg::tf2_msgs::TFMessage;
use dynav_proto::msg::visualization_msgs::MarkerArray;
use nalgebra::{UnitQuaternion, Vector3};
use std::process::Command;
use std::time::Duration;

async fn map_through_the_bridge(layout: RosLayout, kind: &str) -> (Vec<f32>, Vec<f32>) {
    let tmp = dynav_tests::TempDir::new("dynav-bridge-layouts");
    // A tilted, turned drone among a few obstacles (lidar frame).
    let points: Vec<[f32; 3]> = (0..200)
        .map(|i| {
            let a = i as f32 * 0.0314;
            let r = 2.0 + (i % 7) as f32 * 0.9;
            [r * a.cos(), r * a.sin(), -0.3 + (i % 5) as f32 * 0.15]
        })
        .collect();
    let att = UnitQuaternion::from_euler_angles(0.08, -0.05, 0.7);
    let pos = [1.5f32, -2.0, 1.4];
    let frames = 4;
    let scene = serde_json::json!({
        "points": points,
        "position": pos,
        "orientation": [att.i, att.j, att.k, att.w],
        "velocity": [0.5, 0.0, 0.0],
        "frames": frames,
    });
    let scene_path = tmp.path().join("scene.json");
    std::fs::write(&scene_path, scene.to_string()).expect("scene");

    let port = bus::free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = bus::open(&BusConfig::peer(vec![endpoint.clone()], vec![])).await.expect("session");
    let mut cfg = BridgeConfig::default();
    cfg.ros.layout = layout;
    cfg.policy = "none-here".into();
    cfg.mavlink.listen = "127.0.0.1:0".into();
    let bridge = dynav_bridge::bridge::start(&session, cfg).await.expect("bridge");
    let maps = session.declare_subscriber(dynav_proto::keys::agent_obs_map(0).expect("key")).await.expect("sub");
    let tfs = session.declare_subscriber(dynav_proto::keys::agent_tf(0).expect("key")).await.expect("sub");
    let flights = session.declare_subscriber(dynav_proto::keys::agent_flight(0).expect("key")).await.expect("sub");
    let scenes = session.declare_subscriber(dynav_proto::keys::agent_scene(0).expect("key")).await.expect("sub");
    let python = dynav_tests::python();
    let script = dynav_tests::workspace_root().join("tests/python/ros_sensor_publisher.py");
    let kind = kind.to_string();
    let out = tokio::task::spawn_blocking(move || {
        Command::new(python).arg(script).arg(&endpoint).arg(kind).arg(&scene_path).output().expect("python")
    })
    .await
    .expect("join");
    assert!(out.status.success(), "publisher: {}", String::from_utf8_lossy(&out.stderr));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut last = None;
    while let Ok(Some(s)) = maps.try_recv() {
        last = cdr::decode::<Image>(&s.payload().to_bytes()).ok();
    }
    let got = last.expect("an obs_map").to_mono_f32().expect("32FC1");
    // What a viewer needs: the transform that places the lidar's frame at the odometry's pose,
    // the flight state and the drone in the scene.
    let newest = |sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>| {
        let mut last = None;
        while let Ok(Some(s)) = sub.try_recv() {
            last = Some(s.payload().to_bytes().to_vec());
        }
        last
    };
    let tf: TFMessage = cdr::decode(&newest(&tfs).expect("a tf")).expect("TFMessage");
    let t = &tf.transforms[0];
    assert_eq!((t.header.frame_id.as_str(), t.child_frame_id.as_str()), ("world", "livox_frame"));
    let tr = t.transform.translation;
    assert!((tr.x - f64::from(pos[0])).abs() < 1e-5 && (tr.y - f64::from(pos[1])).abs() < 1e-5, "{tr:?}");
    assert!((t.transform.rotation.w - f64::from(att.w)).abs() < 1e-5, "{:?}", t.transform.rotation);
    let flight: FlightState = cdr::decode(&newest(&flights).expect("a flight state")).expect("FlightState");
    assert!((flight.speed - 0.5).abs() < 1e-5 && flight.clearance.is_nan(), "{flight:?}");
    let scene: MarkerArray = cdr::decode(&newest(&scenes).expect("a scene")).expect("MarkerArray");
    let drone = scene.markers.iter().find(|m| m.ns == "drone").expect("the drone in the scene");
    assert!((drone.pose.position.x - f64::from(pos[0])).abs() < 1e-5);
    assert_eq!(
        bridge.stats().scans.load(std::sync::atomic::Ordering::Relaxed),
        frames as u64,
        "every cloud was encoded"
    );
    bridge.shutdown().await;
    let _ = session.close().await;
    let mut enc = ObstacleEncoder::new(EncoderConfig::default()).expect("encoder");
    for _ in 0..frames {
        enc.push(&points, &att, &Vector3::new(pos[0], pos[1], pos[2]));
    }
    (got, enc.map().to_vec())
}

async fn check(layout: RosLayout, kind: &str) {
    let (got, want) = map_through_the_bridge(layout, kind).await;
    assert_eq!(got.len(), 36 * 36);
    assert!(want.iter().any(|v| *v < 0.99), "the scene puts obstacles in the map");
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "{kind}: the bridge's map differs from the encoder's by {worst}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zenoh_bridge_ros2dds_layout_builds_the_simulators_map() {
    check(RosLayout::Ros2dds { namespace: String::new() }, "ros2dds").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rmw_zenoh_layout_with_attachment_builds_the_simulators_map() {
    check(RosLayout::RmwZenoh { domain: 0 }, "rmw_zenoh").await;
}
