//! `dynav_learner::sitl::run`, the orchestration behind `dynav sitl`: virtual drones, each flown
//! by a bridge over MAVLink and ROS 2 topics, asking one policy server. The episodes are shared
//! out over the drones, every drone flies through the bridge (it engages OFFBOARD by itself),
//! the direct comparison runs on exactly the same seeds, and a stop ends the flights early.

use dynav_bridge::config::BridgeConfig;
use dynav_learner::sitl::{run, Ground, PolicySource, SitlConfig, SitlError};
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::scenario::Scenario;
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

fn config(episodes: usize, drones: usize) -> SitlConfig {
    SitlConfig {
        sim: SimConfig::default(),
        scenario: Scenario::Benchmark(4),
        episodes,
        drones,
        seed: 1000,
        policy: PolicySource::Serve(dynav_tests::workspace_root().join("models/dynav-default/policy.onnx")),
        bridge: BridgeConfig::default(),
        compare: true,
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime")
}

#[test]
fn episodes_are_shared_out_and_compared_on_the_same_seeds() {
    let rt = runtime();
    let s = rt.block_on(run(&config(5, 2), &Stop::new())).expect("sitl");
    assert_eq!(s.policy, "dynav-default");
    assert_eq!(s.episodes.len(), 5, "{:?}", s.episodes);
    let per_drone = |id: u32| s.episodes.iter().filter(|(d, _)| *d == id).count();
    assert_eq!((per_drone(0), per_drone(1)), (3, 2), "5 episodes over 2 drones: 3 + 2");
    assert_eq!(s.through_bridge.episodes, 5);
    assert_eq!(s.final_speeds.len(), 2);
    assert!(s.final_speeds.iter().all(|v| v.is_finite()));
    // Every episode was flown: it moved, which needs the bridge's setpoints.
    assert!(s.episodes.iter().all(|(_, m)| m.path_length > 1.0), "{:?}", s.episodes);
    let direct = s.direct.expect("the direct comparison ran");
    assert_eq!(direct.summary.episodes, 5);
    let seeds = |it: &mut dyn Iterator<Item = u64>| it.collect::<BTreeSet<u64>>();
    let bridged = seeds(&mut s.episodes.iter().map(|(_, m)| m.seed));
    assert_eq!(bridged.len(), 5, "five different episodes");
    assert_eq!(bridged, seeds(&mut direct.episodes.iter().map(|m| m.seed)), "the same seeds both ways");
}

#[test]
fn a_stop_ends_the_flights_early_and_skips_the_comparison() {
    let rt = runtime();
    let stop = Stop::new();
    let trip = stop.clone();
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(4));
        trip.stop();
    });
    let t = Instant::now();
    let s = rt.block_on(run(&config(40, 2), &stop)).expect("sitl");
    assert!(t.elapsed() < Duration::from_secs(30), "stopped in {:?}", t.elapsed());
    assert!(s.episodes.len() < 40, "{} episodes", s.episodes.len());
    assert!(s.direct.is_none(), "no comparison after a stop");
}

#[test]
fn only_benchmark_scenarios_are_flown() {
    let rt = runtime();
    let mut cfg = config(1, 1);
    cfg.scenario = Scenario::Training;
    let e = rt.block_on(run(&cfg, &Stop::new())).expect_err("the training arena is refused");
    assert!(matches!(e, SitlError::Scenario(Scenario::Training)), "{e}");
}

/// The ground session of `dynav sitl --foxglove` sees the bridges' topics, both when it serves
/// the model itself and when it routes to a policy server elsewhere.
#[test]
fn a_ground_session_sees_the_flight_and_carries_the_policy() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;
    let rt = runtime();
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    // A policy server elsewhere, for the routed case.
    let port = dynav_proto::bus::free_loopback_port().expect("port");
    let remote = format!("tcp/127.0.0.1:{port}");
    let (far, far_server) = rt.block_on(async {
        let s = dynav_proto::bus::open(&dynav_proto::bus::BusConfig::peer(vec![remote.clone()], vec![]))
            .await
            .expect("far session");
        let srv = dynav_eval::serve_model(&s, "dynav-default", &model).await.expect("far server");
        (s, srv)
    });
    for source in [
        PolicySource::Serve(model.clone()),
        PolicySource::Remote { endpoint: remote.clone(), name: "dynav-default".into(), tls: None },
    ] {
        let routed = matches!(source, PolicySource::Remote { .. });
        let ground = rt.block_on(Ground::open(&source)).expect("ground");
        let policy = ground.policy();
        match &policy {
            PolicySource::Remote { endpoint, name, .. } => {
                assert_eq!(name, "dynav-default");
                assert_ne!(endpoint, &remote, "the flight stack asks the ground session");
            }
            other => panic!("{other:?}"),
        }
        let seen = Arc::new(AtomicUsize::new(0));
        let count = seen.clone();
        let sub = zenoh::Wait::wait(ground.session.declare_subscriber("dynav/agent/*/flight").callback(move |_| {
            count.fetch_add(1, Ordering::Relaxed);
        }))
        .expect("subscriber");
        let mut cfg = config(1, 1);
        cfg.compare = false;
        cfg.policy = policy;
        let s = rt.block_on(run(&cfg, &Stop::new())).expect("sitl through the ground session");
        assert_eq!(s.episodes.len(), 1);
        assert!(s.episodes[0].1.path_length > 1.0, "flown (routed: {routed}): {:?}", s.episodes);
        assert!(seen.load(Ordering::Relaxed) > 10, "flight states seen on the ground (routed: {routed})");
        drop(sub);
        rt.block_on(ground.close());
    }
    rt.block_on(async {
        far_server.shutdown().await;
        let _ = far.close().await;
    });
}
