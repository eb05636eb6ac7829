//! The drone-side Zenoh settings (`deploy/zenoh/drone-client.json5`, `--zenoh-config`): a session
//! opened with them sends each key class with its priority and congestion control, whatever the
//! publishing code asked for, and an overlay that tries to set what dynav's flags own is refused.

use dynav_proto::bus::{self, BusConfig, OpenError};
use std::time::Duration;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime")
}

fn drone_config() -> std::path::PathBuf {
    dynav_tests::workspace_root().join("deploy/zenoh/drone-client.json5")
}

#[test]
fn the_drone_config_gives_each_key_class_its_priority() {
    let rt = runtime();
    let port = bus::free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let ground = rt.block_on(bus::open(&BusConfig::peer(vec![endpoint.clone()], vec![]))).expect("ground");
    let drone = BusConfig { zenoh_config: Some(drone_config()), ..BusConfig::peer(vec![], vec![endpoint]) };
    let drone = rt.block_on(bus::open(&drone)).expect("the drone session opens with the overlay");
    let (tx, rx) = std::sync::mpsc::channel();
    let _sub = ground
        .declare_subscriber("dynav/agent/7/*")
        .callback(move |s| {
            let _ = tx.send((s.key_expr().to_string(), s.priority(), s.congestion_control(), s.express()));
        })
        .wait()
        .expect("subscriber");
    let expected = [
        ("status", Priority::InteractiveHigh, CongestionControl::Drop, true),
        ("accel_cmd", Priority::InteractiveHigh, CongestionControl::Drop, true),
        ("odom", Priority::DataHigh, CongestionControl::Drop, false),
        ("flight", Priority::DataLow, CongestionControl::Drop, false),
        ("scene", Priority::DataLow, CongestionControl::Drop, false),
        ("points", Priority::Background, CongestionControl::Drop, false),
    ];
    // The ground's subscription reaches the drone first.
    std::thread::sleep(Duration::from_millis(500));
    for (topic, ..) in &expected {
        // Published as the services do: Zenoh's defaults (Data priority, block), no QoS of its own.
        drone.put(format!("dynav/agent/7/{topic}"), vec![1u8, 2, 3]).wait().expect("put");
    }
    let mut got = std::collections::BTreeMap::new();
    while got.len() < expected.len() {
        let (key, p, cc, express) = rx.recv_timeout(Duration::from_secs(5)).expect("every key arrives");
        got.insert(key, (p, cc, express));
    }
    for (topic, p, cc, express) in expected {
        assert_eq!(got[&format!("dynav/agent/7/{topic}")], (p, cc, express), "{topic}");
    }
    // Without the overlay the same put keeps Zenoh's defaults: the overlay did the above.
    ground.put("dynav/agent/7/flight", vec![4u8]).wait().expect("put");
    let (_, p, cc, express) = rx.recv_timeout(Duration::from_secs(5)).expect("the plain put arrives");
    assert_eq!((p, cc, express), (Priority::Data, CongestionControl::Drop, false), "Zenoh 1.10's put defaults");
    rt.block_on(async {
        let _ = drone.close().await;
        let _ = ground.close().await;
    });
}

#[test]
fn an_overlay_may_not_set_what_the_flags_own() {
    let dir = dynav_tests::TempDir::new("zenoh-overlay");
    let cases = [
        ("mode.json5", "{ mode: \"router\" }", "`mode`"),
        ("connect.json5", "{ connect: { endpoints: [\"tcp/10.0.0.1:7447\"] } }", "`connect`"),
        ("list.json5", "[1, 2]", "not a JSON5 object"),
        ("broken.json5", "{ qos: ", "not JSON5"),
        (
            "unknown.json5",
            "{ qos: { publication: [{ key_exprs: [\"a\"], config: { priority: \"urgent\" } }] } }",
            "zenoh refuses `qos`",
        ),
    ];
    for (name, text, why) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, text).expect("write");
        let bus = BusConfig { zenoh_config: Some(path), ..BusConfig::loopback_peer() };
        match bus::zenoh_config(&bus) {
            Err(e @ OpenError::ConfigFile { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains(name) && msg.contains(why), "{name}: {msg}");
            }
            other => panic!("{name}: {:?}", other.map(|_| "accepted")),
        }
    }
    let missing = BusConfig { zenoh_config: Some(dir.path().join("none.json5")), ..BusConfig::loopback_peer() };
    assert!(matches!(bus::zenoh_config(&missing), Err(OpenError::ConfigFile { .. })));
}
