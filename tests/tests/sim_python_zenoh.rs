//! `dynav sim` with 4 agents and the straight-to-goal controller, watched by a third-party peer:
//! Python `eclipse-zenoh` subscribes to `dynav/agent/**` and decodes every sample with `rosbags`.
//! The service runs in-process through the same `run` entry point as the CLI.

use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_sim::config::SimConfig;
use dynav_sim::service::{self, ServiceConfig, Stop};
use serde_json::Value;
use std::process::Command;

#[test]
fn python_zenoh_subscriber_sees_and_decodes_every_agent_topic() {
    let python = dynav_tests::python();
    let root = dynav_tests::workspace_root();
    let port = free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let mut cfg = ServiceConfig::new(SimConfig::default());
    cfg.agents = 4;
    cfg.rate = 1.0;
    cfg.bus = BusConfig::peer(vec![endpoint.clone()], vec![]);
    let stop = Stop::new();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let sim = rt.spawn(service::run(cfg, stop.clone()));

    let out = Command::new(&python)
        .arg(root.join("tests/python/zenoh_listener.py"))
        .args([&endpoint, "dynav/agent/**", "30", root.join("proto/msg").to_str().expect("utf-8 path"), "10"])
        .output()
        .expect("run the python listener");
    stop.stop();
    let summary = rt.block_on(sim).expect("sim task").expect("sim service");
    assert!(out.status.success(), "listener failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).expect("listener JSON");
    let errors = report["errors"].as_array().expect("errors");
    assert!(errors.is_empty(), "third-party decode errors: {errors:?}");

    let keys = report["keys"].as_object().expect("keys");
    for id in 0..4 {
        for topic in ["points", "odom", "obs_map", "accel_cmd", "status", "scene", "flight", "tf"] {
            let k = format!("dynav/agent/{id}/{topic}");
            let n = keys.get(&k).and_then(|e| e["count"].as_u64()).unwrap_or(0);
            assert!(n >= 10, "{k}: {n} samples");
        }
        let odom = &keys[&format!("dynav/agent/{id}/odom")]["last"];
        assert_eq!(odom["frame_id"], "world");
        assert_eq!(odom["child_frame_id"], format!("agent{id}/body"));
        assert!((odom["position"][2].as_f64().expect("z") - 1.5).abs() < 1e-6, "held altitude");
        assert!((odom["quat_norm"].as_f64().expect("norm") - 1.0).abs() < 1e-5);
        let map = &keys[&format!("dynav/agent/{id}/obs_map")]["last"];
        assert_eq!((map["height"].as_u64(), map["width"].as_u64()), (Some(36), Some(36)));
        assert_eq!(map["encoding"], "32FC1");
        assert_eq!(map["n"], 1296);
        assert!(map["min"].as_f64().expect("min") >= 0.0 && map["max"].as_f64().expect("max") <= 1.0);
        let pts = &keys[&format!("dynav/agent/{id}/points")]["last"];
        assert_eq!(pts["fields"], serde_json::json!(["x", "y", "z"]));
        assert!(pts["width"].as_u64().expect("width") > 0);
        assert!(pts["max_range"].as_f64().expect("range") <= 40.0);
        // The 3-D scene: cleared, then walls, the benchmark's 10 static and 10 dynamic obstacles
        // (each with its velocity arrow), the drone with its arrow, the goal; all in the world frame,
        // the drone where the odometry is.
        let scene = &keys[&format!("dynav/agent/{id}/scene")]["last"];
        assert_eq!(scene["first_action"], 3, "DELETEALL first");
        assert_eq!(scene["frames"], serde_json::json!(["world"]));
        let ns = &scene["namespaces"];
        for (name, n) in
            [("walls", 1), ("static", 10), ("dynamic", 10), ("dynamic_velocity", 10), ("drone", 1), ("goal", 1)]
        {
            assert_eq!(ns[name].as_u64(), Some(n), "scene namespace {name}: {ns}");
        }
        assert!((scene["drone"][0][2].as_f64().expect("drone z") - 1.5).abs() < 1e-6);
        // The transform that places the body-frame cloud in the world.
        let tf = &keys[&format!("dynav/agent/{id}/tf")]["last"]["transforms"][0];
        assert_eq!(
            (tf["parent"].as_str(), tf["child"].as_str()),
            (Some("world"), Some(format!("agent{id}/body").as_str()))
        );
        assert!((tf["translation"][2].as_f64().expect("z") - 1.5).abs() < 1e-6);
        let flight = &keys[&format!("dynav/agent/{id}/flight")]["last"];
        assert_eq!(flight["agent_id"].as_u64(), Some(id));
        assert!(flight["speed"].as_f64().expect("speed") >= 0.0);
        let near = flight["nearest_return"].as_f64().expect("nearest");
        assert!(near > 0.0 && near <= 10.0, "nearest return {near}");
        assert!(flight["clearance"].as_f64().expect("clearance").is_finite());
        assert!(flight["goal_distance"].as_f64().expect("goal") > 0.0);
        let acc = &keys[&format!("dynav/agent/{id}/accel_cmd")]["last"]["accel"];
        let a = (acc[0].as_f64().expect("ax").powi(2) + acc[1].as_f64().expect("ay").powi(2)).sqrt();
        assert!(a <= 6.0 * std::f64::consts::SQRT_2 + 1e-6);
    }
    // Stamps are simulated time, 50 ms apart: the last odom stamp is a multiple of 50 ms.
    let stamp = keys["dynav/agent/0/odom"]["last"]["stamp_ns"].as_u64().expect("stamp");
    assert_eq!(stamp % 50_000_000, 0);
    assert!(summary.decisions >= 10 && summary.published > 0);
}
