//! `dynav router` as a user runs it on a ground station: `deploy/zenoh/router-tls.json5` (TLS
//! with mutual authentication and the ACL of `deploy/zenoh/acl.toml`), only its certificate
//! paths pointed at certificates made by the test, `--listen` on a free loopback port and
//! `--metrics`. Clients with certificates of the CA connect through it: a simulator's odometry
//! reaches the recorder, a drone's bridge publishes its own drone's keys; another drone's bridge
//! is refused on drone 100's keys, and the router's metrics count that refusal. A client without
//! a certificate gets no link. A peer config is refused by name. SIGTERM stops the router, which
//! must exit 0.

use dynav_proto::bus::{self, free_loopback_port};
use dynav_tests::pki::TestCa;
use dynav_tests::prometheus::{http_get, sample, scrape, Daemon};
use std::net::SocketAddr;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const DYNAV: &str = env!("CARGO_BIN_EXE_dynav");

#[test]
fn the_router_routes_the_acls_identities_and_counts_its_refusals() {
    let root = dynav_tests::workspace_root();
    let ca = TestCa::new("router-cmd");
    let dir = ca.dir();
    let router_tls = ca.leaf("router");
    let example = std::fs::read_to_string(root.join("deploy/zenoh/router-tls.json5")).expect("router-tls.json5");
    let config = example
        .replace("/etc/dynav/tls/ca.pem", &router_tls.ca.display().to_string())
        .replace("/etc/dynav/tls/router.pem", &router_tls.cert.display().to_string())
        .replace("/etc/dynav/tls/router.key", &router_tls.key.display().to_string());
    assert_ne!(config, example, "router-tls.json5 no longer names /etc/dynav/tls/{{ca.pem,router.pem,router.key}}");
    let config_file = dir.join("router.json5");
    std::fs::write(&config_file, config).expect("write router.json5");

    // A peer's config is not a router's.
    let peer = dir.join("peer.json5");
    std::fs::write(&peer, "{ mode: \"peer\" }").expect("write peer.json5");
    let out = Command::new(DYNAV).args(["router", "--config"]).arg(&peer).output().expect("run dynav router");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is not a router's config"), "{err}");

    let endpoint = format!("tls/127.0.0.1:{}", free_loopback_port().expect("port"));
    let metrics = SocketAddr::from(([127, 0, 0, 1], free_loopback_port().expect("port")));
    let mut router = Daemon::start(
        "router",
        Command::new(DYNAV).args(["router", "--config"]).arg(&config_file).args([
            "--listen",
            &endpoint,
            "--metrics",
            &metrics.to_string(),
        ]),
        dir,
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    while !matches!(http_get(metrics, "/healthz"), Ok((200, _))) {
        router.assert_running();
        assert!(Instant::now() < deadline, "dynav router never became healthy:\n{}", router.log());
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(sample(&scrape(metrics), "dynav_zenoh_session_open"), Some(1.0));

    let refused = "dynav_zenoh_acl_denied_total{action=\"put\",flow=\"ingress\"}";
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    rt.block_on(async {
        let client = |cn: &str| ca.client(&endpoint, cn);
        let recorder = bus::open(&client("recorder")).await.expect("the recorder connects");
        let got: Arc<Mutex<Vec<(String, String)>>> = Arc::default();
        let g = got.clone();
        let _sub = recorder
            .declare_subscriber("dynav/agent/**")
            .callback(move |s| {
                let who = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                g.lock().expect("lock").push((s.key_expr().to_string(), who));
            })
            .await
            .expect("subscriber");
        let sim = bus::open(&client("sim-0")).await.expect("the simulator connects");
        let bridge_100 = bus::open(&client("bridge-100")).await.expect("bridge-100 connects");
        let bridge_101 = bus::open(&client("bridge-101")).await.expect("bridge-101 connects");
        let has = |key: &str, who: &str| got.lock().expect("lock").iter().any(|(k, w)| k == key && w == who);
        let deadline = Instant::now() + Duration::from_secs(20);
        // The subscription travels to the router after the session opens: put until it arrives.
        while !(has("dynav/agent/5/odom", "sim-0") && has("dynav/agent/100/odom", "bridge-100")) {
            sim.put("dynav/agent/5/odom", "sim-0").await.expect("put");
            bridge_100.put("dynav/agent/100/odom", "bridge-100").await.expect("put");
            bridge_101.put("dynav/agent/100/odom", "bridge-101").await.expect("put");
            assert!(Instant::now() < deadline, "puts through the router never arrived: {:?}", got.lock());
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(!has("dynav/agent/100/odom", "bridge-101"), "bridge-101 published drone 100's odometry");
        let deadline = Instant::now() + Duration::from_secs(10);
        while sample(&scrape(metrics), refused).unwrap_or(0.0) < 1.0 {
            assert!(Instant::now() < deadline, "no refusal counted:\n{}", scrape(metrics));
            tokio::time::sleep(Duration::from_millis(100)).await;
        }

        // No certificate: no link at all.
        let mut bare = zenoh::Config::default();
        for (k, v) in [
            ("mode", "\"client\"".to_string()),
            ("connect/endpoints", format!("[{endpoint:?}]")),
            ("scouting/multicast/enabled", "false".into()),
            ("transport/link/tls/root_ca_certificate", format!("{:?}", ca.certificate().display().to_string())),
        ] {
            bare.insert_json5(k, &v).expect("config");
        }
        assert!(zenoh::open(bare).await.is_err(), "a client without a certificate connected");
        for s in [bridge_101, bridge_100, sim, recorder] {
            s.close().await.expect("close");
        }
    });
    let status = router.stop("TERM", Duration::from_secs(20));
    assert_eq!(status.map(|s| s.code()), Some(Some(0)), "{}", router.log());
    assert!(router.log().contains("dynav router listening on"), "{}", router.log());
}
