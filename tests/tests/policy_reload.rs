//! Hot reload under load: four clients keep asking while the model is swapped 20 times by
//! `PolicyUpdate`s and once more by rewriting its file. Every request succeeds and every reply
//! comes from one whole model version (its actions are exactly that version's actions for the
//! request's observations). Bad updates — not ONNX, a SHA-256 that does not match, another
//! observation spec, an older version, a broken input name — are refused on `status` and the
//! old model keeps serving.

use dynav_policy::model::{ModelOptions, PolicyModel};
use dynav_policy::server::{self, ModelSource, ServerConfig};
use dynav_policy::PolicyClient;
use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::{ActRequest, PolicyStatus, PolicyUpdate};
use dynav_proto::msg::std_msgs::Header;
use serde_json::json;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

async fn open(bus: BusConfig) -> zenoh::Session {
    dynav_proto::bus::open(&bus).await.expect("open a zenoh session")
}

#[test]
fn twenty_swaps_under_load_lose_nothing_and_never_mix_versions() {
    let dir = dynav_tests::TempDir::new("policy-reload");
    let obs = dynav_tests::default_obs_spec();
    let mut specs: Vec<_> = (1..=22)
        .map(|v| json!({"file": format!("v{v}.onnx"), "preset": "small", "name": "live", "version": v, "obs_spec": obs, "seed": v}))
        .collect();
    specs.push(json!({"file": "other_obs.onnx", "preset": "small", "name": "live", "version": 50, "obs_spec": obs, "seed": 50, "break": "other_obs"}));
    specs.push(json!({"file": "wrong_name.onnx", "preset": "small", "name": "live", "version": 51, "obs_spec": obs, "seed": 51, "break": "wrong_input_name"}));
    specs.push(json!({"file": "corrupt.onnx", "break": "corrupt"}));
    dynav_tests::make_policy_models(dir.path(), &serde_json::Value::Array(specs));
    let live = dir.path().join("live.onnx");
    std::fs::copy(dir.path().join("v1.onnx"), &live).expect("copy");

    // The observation every client sends, and what each version answers to it.
    let mut req = ActRequest::new(Header::default(), "live", ActRequest::MODE_DETERMINISTIC, 0);
    let map: Vec<f32> = (0..1296).map(|i| ((i * 37) % 100) as f32 / 100.0).collect();
    for a in 0..3 {
        req.push(a, &map, [0.5 * a as f32, -1.0, 0.2, 0.0], [4.0, -3.0 + a as f32]).expect("push");
    }
    let mut expected: HashMap<u64, Vec<f32>> = HashMap::new();
    for v in 1..=22u64 {
        let mut m =
            PolicyModel::from_file(&dir.path().join(format!("v{v}.onnx")), &ModelOptions::default()).expect("model");
        let out = m.run(3, &req.obstacle_map, &req.state, &req.command).expect("run");
        expected.insert(v, out.accel_mean.iter().map(|a| a * 6.0).collect());
    }
    assert_ne!(expected[&1], expected[&2], "versions must be distinguishable");

    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    rt.block_on(async {
        let ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
        let srv_session = open(BusConfig::peer(vec![ep.clone()], vec![])).await;
        let mut cfg = ServerConfig::new(vec![ModelSource { name: "live".into(), path: live.clone() }]);
        cfg.watch = Some(Duration::from_millis(50));
        // The idle inference thread polls its queue for 200 us before it sleeps: requests and
        // swaps then also arrive through that path (every other server test sleeps at once).
        cfg.idle_spin = Duration::from_micros(200);
        let srv = server::start(&srv_session, cfg).await.expect("server");
        let cli = open(BusConfig::peer(vec![], vec![ep])).await;
        let events: Arc<Mutex<Vec<PolicyStatus>>> = Arc::default();
        let sub = cli.declare_subscriber("dynav/policy/live/status").await.expect("sub");
        let ev = events.clone();
        let watcher = tokio::spawn(async move {
            while let Ok(s) = sub.recv_async().await {
                if let Ok(st) = cdr::decode::<PolicyStatus>(&s.payload().to_bytes()) {
                    ev.lock().expect("lock").push(st);
                }
            }
        });
        let client = PolicyClient::new(&cli, "live", Duration::from_secs(2)).expect("client");
        while client.act(&req).await.is_err() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let mut loaders = Vec::new();
        for _ in 0..4 {
            let (client, req, stop, expected) = (client.clone(), req.clone(), stop.clone(), expected.clone());
            loaders.push(tokio::spawn(async move {
                let (mut n, mut last) = (0u64, 0u64);
                while !stop.load(Ordering::SeqCst) {
                    let rep = client.act(&req).await.expect("no request may fail during swaps");
                    let want = &expected[&rep.policy_version];
                    for (got, want) in rep.accel.iter().zip(want) {
                        assert!(
                            (got - want).abs() < 1e-5,
                            "reply mixes versions: v{} {got} vs {want}",
                            rep.policy_version
                        );
                    }
                    assert!(rep.policy_version >= last, "versions go forward");
                    last = rep.policy_version;
                    n += 1;
                }
                (n, last)
            }));
        }
        // Block, as the learner's publisher does: under the act load a default put may be dropped.
        let publisher = cli
            .declare_publisher("dynav/policy/live/update")
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("pub");
        let update = |v: u64, bytes: Vec<u8>, sha: Option<String>| PolicyUpdate {
            header: Header::default(),
            policy: "live".into(),
            version: v,
            sha256: sha.unwrap_or_else(|| dynav_policy::runtime::sha256_bytes(&bytes)),
            onnx: bytes,
        };
        let read = |f: &str| std::fs::read(dir.path().join(f)).expect("read model");
        let wait_version = |v: u64| {
            let srv = &srv;
            async move {
                // Up to 10 s: a loaded CI machine can take seconds to load and swap a model.
                for _ in 0..1000 {
                    if srv.version("live") == Some(v) {
                        return;
                    }
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                panic!("version {v} never served (serving {:?})", srv.version("live"));
            }
        };
        for v in 2..=21u64 {
            let msg = update(v, read(&format!("v{v}.onnx")), None);
            publisher.put(cdr::encode(&msg).expect("encode")).await.expect("put");
            wait_version(v).await;
        }
        // Bad updates: each refused, v21 keeps serving.
        let bad = [
            update(30, read("corrupt.onnx"), None),
            update(31, read("v22.onnx"), Some("00".repeat(32))),
            update(50, read("other_obs.onnx"), None),
            update(51, read("wrong_name.onnx"), None),
            update(5, read("v5.onnx"), None),
            update(23, read("v22.onnx"), None),
        ];
        for msg in &bad {
            publisher.put(cdr::encode(msg).expect("encode")).await.expect("put");
        }
        publisher.put(vec![1u8, 2, 3]).await.expect("put garbage");
        tokio::time::sleep(Duration::from_millis(600)).await;
        assert_eq!(srv.version("live"), Some(21));
        // A rewritten file is picked up too.
        std::fs::copy(dir.path().join("v22.onnx"), &live).expect("rewrite");
        wait_version(22).await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        stop.store(true, Ordering::SeqCst);
        let mut total = 0;
        for l in loaders {
            let (n, last) = l.await.expect("loader");
            assert_eq!(last, 22);
            total += n;
        }
        assert!(total > 100, "{total} requests during the swaps");
        let stats = srv.stats("live").expect("stats");
        assert_eq!(stats.swaps.load(Ordering::SeqCst), 21);
        assert_eq!(stats.errors.load(Ordering::SeqCst), 0);
        let ev = events.lock().expect("lock").clone();
        let refused: Vec<&PolicyStatus> = ev.iter().filter(|e| e.event == PolicyStatus::EVENT_REFUSED).collect();
        assert_eq!(refused.len(), 7, "{:#?}", refused);
        for needle in [
            "ONNX Runtime cannot load",
            "SHA-256",
            "observation spec",
            "\"state\" is missing",
            "not newer",
            "says version",
            "not a PolicyUpdate",
        ] {
            assert!(refused.iter().any(|e| e.detail.contains(needle)), "no refusal mentions {needle:?}: {refused:#?}");
        }
        let loaded = ev.iter().filter(|e| e.event == PolicyStatus::EVENT_LOADED).count();
        assert_eq!(loaded, 21);
        watcher.abort();
        srv.shutdown().await;
    });
}

/// `info` reports a swapped-in model at once (not after the next act batch); `info` for a name
/// nobody serves gets an error reply at once (not silence until the timeout); an update that
/// claims version u64::MAX is refused, so the next legitimate update still swaps in.
#[test]
fn info_follows_a_swap_unknown_names_are_answered_and_absurd_versions_are_refused() {
    let dir = dynav_tests::TempDir::new("policy-info");
    let obs = dynav_tests::default_obs_spec();
    let specs: Vec<_> = [(1u64, "v1"), (2, "v2"), (3, "v3"), (u64::MAX, "vmax")]
        .iter()
        .map(|(v, f)| json!({"file": format!("{f}.onnx"), "preset": "small", "name": "live", "version": v, "obs_spec": obs, "seed": 7}))
        .collect();
    dynav_tests::make_policy_models(dir.path(), &serde_json::Value::Array(specs));
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    rt.block_on(async {
        let ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
        let srv_session = open(BusConfig::peer(vec![ep.clone()], vec![])).await;
        let mut cfg = ServerConfig::new(vec![ModelSource { name: "live".into(), path: dir.path().join("v1.onnx") }]);
        cfg.watch = None;
        let srv = server::start(&srv_session, cfg).await.expect("server");
        let cli = open(BusConfig::peer(vec![], vec![ep])).await;
        let client = PolicyClient::new(&cli, "live", Duration::from_secs(2)).expect("client");
        let mut first = None;
        for _ in 0..100 {
            if let Ok(i) = client.info().await {
                first = Some(i);
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert_eq!(first.expect("info").version, 1);
        let refusals = cli.declare_subscriber("dynav/policy/live/status").await.expect("sub");
        // Block, as the learner's publisher does: under the act load a default put may be dropped.
        let publisher = cli
            .declare_publisher("dynav/policy/live/update")
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("pub");
        let send = |f: &str, v: u64| {
            let bytes = std::fs::read(dir.path().join(f)).expect("read model");
            let msg = PolicyUpdate {
                header: Header::default(),
                policy: "live".into(),
                version: v,
                sha256: dynav_policy::runtime::sha256_bytes(&bytes),
                onnx: bytes,
            };
            cdr::encode(&msg).expect("encode")
        };
        // No act request is made: info alone must show the swap.
        let info_reaches = |v: u64| {
            let client = &client;
            async move {
                for _ in 0..250 {
                    if let Ok(i) = client.info().await {
                        if i.version == v {
                            return i;
                        }
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                panic!("info never reported version {v}");
            }
        };
        publisher.put(send("v2.onnx", 2)).await.expect("put");
        let i = info_reaches(2).await;
        let v2_sha = dynav_policy::runtime::sha256_bytes(&std::fs::read(dir.path().join("v2.onnx")).expect("read"));
        assert_eq!(i.onnx_sha256, v2_sha, "the SHA follows the version");

        // A name nobody serves: an answer naming what is served, well before the timeout.
        let nobody = PolicyClient::new(&cli, "nobody", Duration::from_secs(3)).expect("client");
        let asked = std::time::Instant::now();
        let e = nobody.info().await.expect_err("nobody serves it");
        assert!(asked.elapsed() < Duration::from_secs(2), "answered after {:?}", asked.elapsed());
        let text = e.to_string();
        assert!(text.contains("no policy named \"nobody\"") && text.contains("live"), "{text}");

        // u64::MAX is refused; v3 still swaps in after it.
        publisher.put(send("vmax.onnx", u64::MAX)).await.expect("put");
        let mut refused = None;
        for _ in 0..250 {
            while let Ok(Some(s)) = refusals.try_recv() {
                if let Ok(st) = cdr::decode::<PolicyStatus>(&s.payload().to_bytes()) {
                    if st.event == PolicyStatus::EVENT_REFUSED {
                        refused = Some(st);
                    }
                }
            }
            if refused.is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let refused = refused.expect("the u64::MAX update is refused");
        assert!(refused.detail.contains("jumps more than"), "{refused:?}");
        publisher.put(send("v3.onnx", 3)).await.expect("put");
        info_reaches(3).await;
        assert_eq!(srv.version("live"), Some(3));
        srv.shutdown().await;
    });
}
