//! `dynav replay --against`: a `dynav sim` session flown on policy A by a real policy server is
//! recorded (with the server's exchange copies); its observations are then fed to
//! * the same model as an ONNX file: the actions agree to float precision;
//! * another model B as an ONNX file, and B served by name on the bus: the same differences,
//!   both ways, with statistics, the most divergent steps and an SVG plot;
//! * a name nobody serves: a clear error.

use dynav_policy::server::{self, ModelSource, ServerConfig};
use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_recorder::against::{self, Against, AgainstConfig};
use dynav_recorder::record::{self, RecordConfig};
use dynav_recorder::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::service::{self, ServiceConfig};
use std::time::{Duration, Instant};

#[test]
fn recorded_observations_against_the_same_and_another_policy() {
    let dir = dynav_tests::TempDir::new("recorder-against");
    let obs = dynav_tests::default_obs_spec();
    dynav_tests::make_policy_models(
        dir.path(),
        &serde_json::json!([
            {"file": "a.onnx", "preset": "small", "name": "pa", "version": 1, "obs_spec": obs, "seed": 11},
            {"file": "b.onnx", "preset": "small", "name": "pb", "version": 2, "obs_spec": obs, "seed": 12},
        ]),
    );
    let (a, b) = (dir.path().join("a.onnx"), dir.path().join("b.onnx"));
    let file = dir.path().join("flight.mcap");
    let srv_ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let sim_ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let b_ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");

    // Policy A served on the bus, B on another endpoint (for the by-name comparison).
    let (srv_session, srv, b_session, b_srv) = rt.block_on(async {
        let s = dynav_proto::bus::open(&BusConfig::peer(vec![srv_ep.clone()], vec![])).await.expect("session");
        let mut c = ServerConfig::new(vec![ModelSource { name: "pa".into(), path: a.clone() }]);
        c.watch = None;
        let srv = server::start(&s, c).await.expect("serve A");
        let bs = dynav_proto::bus::open(&BusConfig::peer(vec![b_ep.clone()], vec![])).await.expect("session");
        let mut c = ServerConfig::new(vec![ModelSource { name: "pb".into(), path: b.clone() }]);
        c.watch = None;
        let bsrv = server::start(&bs, c).await.expect("serve B");
        (s, srv, bs, bsrv)
    });
    let mut cfg = ServiceConfig::new(SimConfig::default());
    cfg.agents = 4;
    cfg.rate = 4.0;
    cfg.policy = Some("pa".into());
    cfg.policy_timeout = Duration::from_secs(2);
    cfg.bus = BusConfig::peer(vec![sim_ep.clone()], vec![srv_ep.clone()]);
    let sim_stop = Stop::new();
    let sim = rt.spawn(service::run(cfg, sim_stop.clone()));

    let mut rc = RecordConfig::new(&file);
    rc.bus = BusConfig::peer(vec![], vec![srv_ep.clone(), sim_ep]);
    let progress = rc.progress.clone();
    let stop = Stop::new();
    let s2 = stop.clone();
    let recorder = std::thread::spawn(move || record::run(rc, s2));
    // The exchanges as a second listener sees them: the server publishes them once anyone
    // listens, so count only those after the recorder has its first message (its subscriptions
    // are in place by then), and stop at 40 of them. A count of all messages would not do: how
    // many other messages an exchange comes with depends on what the simulator publishes for a
    // recorder (scene, tf and flight state).
    let exchanges_seen = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let counter = exchanges_seen.clone();
    let watcher = rt.block_on(dynav_proto::bus::open(&BusConfig::peer(vec![], vec![srv_ep.clone()]))).expect("watcher");
    let _sub = zenoh::Wait::wait(watcher.declare_subscriber("dynav/policy/pa/exchange").callback(move |_| {
        counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }))
    .expect("subscriber");
    let seen = || exchanges_seen.load(std::sync::atomic::Ordering::Relaxed);
    let deadline = Instant::now() + Duration::from_secs(60);
    while progress.messages() == 0 {
        assert!(Instant::now() < deadline, "the recorder recorded nothing");
        std::thread::sleep(Duration::from_millis(10));
    }
    let from = seen();
    while seen() < from + 40 {
        assert!(Instant::now() < deadline, "only {} exchanges in 60 s", seen() - from);
        std::thread::sleep(Duration::from_millis(20));
    }
    stop.stop();
    let report = recorder.join().expect("recorder").expect("record");
    sim_stop.stop();
    let summary = rt.block_on(sim).expect("sim task").expect("sim");
    assert_eq!(summary.policy_failures, 0, "every decision came from policy A");
    let exchanges = report.channels.iter().find(|c| c.key == "dynav/policy/pa/exchange").map_or(0, |c| c.count);
    assert!(exchanges >= 20, "{exchanges} exchanges recorded");
    assert_eq!(report.policies["pa"].iter().copied().collect::<Vec<_>>(), [1]);

    // The same model as a file: the recorded actions come back.
    let mut cfg = AgainstConfig::new(&file, Against::Onnx(a.clone()));
    cfg.plot = None;
    let same = against::run(cfg, Stop::new()).expect("against A");
    assert_eq!((same.exchanges, same.skipped, same.failed), (exchanges, 0, 0), "{}", same.format());
    assert_eq!(same.compared, exchanges * 4);
    assert!(same.stats.max < 1e-5, "{}", same.format());
    assert_eq!((same.against_policy.as_str(), same.against_version), ("pa", 1));
    assert_eq!(same.recorded_policies["pa"].iter().copied().collect::<Vec<_>>(), [1]);

    // Another model, as a file and as a server by name: the same, nonzero, differences.
    let plot = dir.path().join("vs-b.svg");
    let mut cfg = AgainstConfig::new(&file, Against::parse(b.to_str().expect("utf-8")));
    cfg.plot = Some(plot.clone());
    cfg.top = 5;
    let by_file = against::run(cfg, Stop::new()).expect("against B file");
    let mut cfg = AgainstConfig::new(&file, Against::parse("pb"));
    cfg.bus = BusConfig::peer(vec![], vec![b_ep]);
    cfg.plot = None;
    cfg.top = 5;
    let by_name = against::run(cfg, Stop::new()).expect("against B by name");
    for r in [&by_file, &by_name] {
        assert_eq!((r.compared, r.failed), (exchanges * 4, 0), "{}", r.format());
        assert!(r.stats.mean > 0.01 && r.stats.max > r.stats.p50 && r.stats.p50 > 0.0, "{}", r.format());
        assert_eq!((r.against_policy.as_str(), r.against_version), ("pb", 2));
        assert_eq!(r.top.len(), 5);
        assert!(r.top.windows(2).all(|w| w[0].da >= w[1].da));
        assert!((f64::from(r.top[0].da) - r.stats.max).abs() < 1e-9);
        let t = &r.top[0];
        assert!((t.new[0] - t.recorded[0]).hypot(t.new[1] - t.recorded[1]) - t.da < 1e-6);
    }
    assert_eq!(by_file.top, by_name.top, "an ONNX file and its server give the same actions");
    assert!((by_file.stats.mean - by_name.stats.mean).abs() < 1e-9);
    let svg = std::fs::read_to_string(&plot).expect("plot written");
    assert!(svg.starts_with("<svg") && svg.contains("max-over-agents") && svg.contains("pb v2"), "{svg}");
    // Well-formed SVG, by an independent parser.
    let check = "import sys, xml.etree.ElementTree as E; r = E.parse(sys.argv[1]).getroot(); \
                 print(sum(1 for e in r if e.tag.endswith('polyline')))";
    let out =
        std::process::Command::new(dynav_tests::python()).args(["-c", check]).arg(&plot).output().expect("python");
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "2", "{}", String::from_utf8_lossy(&out.stderr));
    let text = by_file.format();
    assert!(text.contains("largest differences") && text.contains("pa v1"), "{text}");

    // Nobody serves that name.
    let mut cfg = AgainstConfig::new(&file, Against::Server("nobody".into()));
    cfg.bus = BusConfig::peer(vec![], vec![]);
    cfg.timeout = Duration::from_millis(300);
    cfg.plot = None;
    let err = against::run(cfg, Stop::new()).expect_err("no server");
    assert!(err.to_string().contains("nobody"), "{err}");

    rt.block_on(async {
        srv.shutdown().await;
        b_srv.shutdown().await;
        let _ = srv_session.close().await;
        let _ = b_session.close().await;
        let _ = watcher.close().await;
    });
}
