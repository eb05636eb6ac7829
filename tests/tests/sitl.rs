//! `dynav_learner::sitl::run`, the orchestration behind `dynav sitl`: virtual drones, each flown
//! by a bridge over MAVLink and ROS 2 topics, asking one policy server. The episodes are shared
//! out over the drones, every drone flies through the bridge (it engages OFFBOARD by itself),
//! the direct comparison runs on exactly the same seeds, and a stop ends the flights early.

use dynav_bridge::config::BridgeConfig;
use dynav_learner::sitl::{run, PolicySource, SitlConfig, SitlError};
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
