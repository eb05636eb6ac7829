//! TLS with mutual authentication and access control, with certificates made by the test (the
//! `openssl` command line, `dynav_tests::pki`): a CA, a leaf per identity, and a second CA whose
//! certificates the bus must not trust.
//!
//! * Through a zenohd-style router running `deploy/zenoh/router-tls.json5` (its own ACL, only the
//!   listen endpoint and the certificate paths replaced), with a real policy server behind it as
//!   a Zenoh client: the authorised identities work (an `act` query answered, puts received, a
//!   learner's update swapped in); a client without a certificate and one with a certificate of
//!   another CA cannot even connect; a certificate of the right CA with a CN the ACL does not
//!   name gets no answer; a bridge cannot publish another drone's keys and a simulator none of a
//!   drone's; an update from anyone but the learner changes nothing; and every refusal is in the
//!   logs (zenoh's TLS warnings and its ACL decisions, captured with tracing).
//! * A dynav process listening with `--acl` (the policy server's own session, `BusConfig::acl`)
//!   enforces the same rules on the peers that connect to it.
//! * The router example's `access_control` is the one `deploy/zenoh/acl.toml` makes.

use dynav_policy::server::{self, ModelSource, Server, ServerConfig};
use dynav_policy::PolicyClient;
use dynav_proto::acl::AclSpec;
use dynav_proto::bus::{self, free_loopback_port, BusConfig, TlsConfig};
use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::{ActRequest, PolicyUpdate};
use dynav_proto::msg::std_msgs::Header;
use dynav_tests::pki::TestCa;
use serde_json::json;
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Everything zenoh's TLS links and access control log in this process (both tests share it;
/// each looks for its own keys).
fn logs() -> Arc<Mutex<Vec<u8>>> {
    static LOGS: OnceLock<Arc<Mutex<Vec<u8>>>> = OnceLock::new();
    LOGS.get_or_init(|| {
        let buf: Arc<Mutex<Vec<u8>>> = Arc::default();
        let writer = Capture(buf.clone());
        let filter = tracing_subscriber::EnvFilter::new(
            "warn,zenoh::net::routing::interceptor::access_control=trace,zenoh_link_tls=debug",
        );
        tracing_subscriber::fmt().with_env_filter(filter).with_ansi(false).with_writer(move || writer.clone()).init();
        buf
    })
    .clone()
}

#[derive(Clone)]
struct Capture(Arc<Mutex<Vec<u8>>>);

impl Write for Capture {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().map_err(|_| std::io::Error::other("poisoned"))?.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The tests run one at a time, so that the log lines after a test's start are its own.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Where the log is now: a test reads only what comes after.
fn log_mark() -> usize {
    logs().lock().expect("logs").len()
}

fn log_since(mark: usize) -> String {
    let buf = logs();
    let buf = buf.lock().expect("logs");
    String::from_utf8_lossy(buf.get(mark..).unwrap_or_default()).into_owned()
}

/// Waits up to 10 s for a log line after `mark` containing every one of `needles`.
async fn wait_for_log(mark: usize, needles: &[&str]) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if log_since(mark).lines().any(|l| needles.iter().all(|n| l.contains(n))) {
            return;
        }
        assert!(Instant::now() < deadline, "no log line with {needles:?}; the log:\n{}", log_since(mark));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn client(endpoint: &str, tls: TlsConfig) -> BusConfig {
    BusConfig {
        mode: "client".into(),
        listen: vec![],
        connect: vec![endpoint.into()],
        tls: Some(tls),
        acl: None,
        zenoh_config: None,
    }
}

async fn open(bus: &BusConfig) -> zenoh::Session {
    bus::open(bus).await.unwrap_or_else(|e| panic!("open {:?}: {e:#?}", bus.tls.as_ref().map(|t| &t.cert)))
}

/// A client-mode TLS connection to `endpoint` that trusts `ca` and shows no certificate of its own.
async fn open_without_certificate(endpoint: &str, ca: &Path) -> Result<zenoh::Session, zenoh::Error> {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", format!("[{:?}]", endpoint)),
        ("scouting/multicast/enabled", "false".into()),
        ("transport/link/tls/root_ca_certificate", format!("{:?}", ca.display().to_string())),
        ("transport/link/tls/enable_mtls", "false".into()),
    ] {
        c.insert_json5(k, &v).expect("config");
    }
    zenoh::open(c).await
}

/// The models served: `{name}` version 1 and 2 (different weights).
fn make_models(dir: &Path, name: &str) {
    let obs = dynav_tests::default_obs_spec();
    let specs: Vec<_> = [1u64, 2]
        .iter()
        .map(|v| json!({"file": format!("{name}-v{v}.onnx"), "preset": "small", "name": name, "version": v, "obs_spec": obs, "seed": v}))
        .collect();
    dynav_tests::make_policy_models(dir, &serde_json::Value::Array(specs));
}

async fn start_server(session: &zenoh::Session, dir: &Path, name: &str) -> Server {
    let mut cfg = ServerConfig::new(vec![ModelSource { name: name.into(), path: dir.join(format!("{name}-v1.onnx")) }]);
    cfg.watch = None;
    server::start(session, cfg).await.expect("policy server")
}

fn request(name: &str) -> ActRequest {
    let mut req = ActRequest::new(Header::default(), name, ActRequest::MODE_DETERMINISTIC, 0);
    req.push(0, &[1.0; 1296], [0.0, 0.0, 0.0, 0.0], [4.0, 1.0]).expect("push");
    req
}

/// Asks until answered (the queryable's declaration travels after the session opens), for up
/// to 10 s; returns the served version.
async fn act_answered(session: &zenoh::Session, name: &str, who: &str) -> u64 {
    let client = PolicyClient::new(session, name, Duration::from_secs(2)).expect("client");
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match client.act(&request(name)).await {
            Ok(reply) => return reply.policy_version,
            Err(e) if Instant::now() > deadline => panic!("{who}'s act query on {name} was never answered: {e}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
}

/// One act query that must not be answered (the ACL drops it: the client sees no reply).
async fn act_refused(session: &zenoh::Session, name: &str, who: &str) {
    let client = PolicyClient::new(session, name, Duration::from_millis(1500)).expect("client");
    if let Ok(reply) = client.act(&request(name)).await {
        panic!("{who} got an answer from {name} (version {})", reply.policy_version);
    }
}

/// Puts on an agent key, tagged with who sent them.
async fn put(session: &zenoh::Session, key: &str, who: &str) {
    session.put(key, who.to_string()).await.expect("put");
}

fn update(name: &str, dir: &Path, version: u64) -> Vec<u8> {
    let onnx = std::fs::read(dir.join(format!("{name}-v{version}.onnx"))).expect("model");
    cdr::encode(&PolicyUpdate {
        header: Header::default(),
        policy: name.into(),
        version,
        sha256: dynav_policy::runtime::sha256_bytes(&onnx),
        onnx,
    })
    .expect("encode")
}

async fn publish_update(session: &zenoh::Session, name: &str, payload: Vec<u8>) {
    let key = dynav_proto::keys::policy_update(name).expect("key");
    let publisher = session
        .declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("publisher");
    publisher.put(payload).await.expect("put update");
}

async fn wait_version(srv: &Server, name: &str, v: u64) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while srv.version(name) != Some(v) {
        assert!(Instant::now() < deadline, "version {v} of {name} never served (serving {:?})", srv.version(name));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Collects every sample on `dynav/agent/**` as `(key, sender tag)`.
async fn collect_agents(session: &zenoh::Session) -> (Arc<Mutex<Vec<(String, String)>>>, tokio::task::JoinHandle<()>) {
    let got: Arc<Mutex<Vec<(String, String)>>> = Arc::default();
    let sub = session.declare_subscriber(dynav_proto::keys::ALL_AGENTS).await.expect("subscriber");
    let g = got.clone();
    let task = tokio::spawn(async move {
        while let Ok(s) = sub.recv_async().await {
            let who = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
            g.lock().expect("lock").push((s.key_expr().to_string(), who));
        }
    });
    (got, task)
}

async fn wait_received(got: &Mutex<Vec<(String, String)>>, key: &str, who: &str) {
    let deadline = Instant::now() + Duration::from_secs(10);
    let has = || got.lock().expect("lock").iter().any(|(k, w)| k == key && w == who);
    while !has() {
        assert!(Instant::now() < deadline, "{who}'s put on {key} never arrived: {:?}", got.lock().expect("lock"));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn received(got: &Mutex<Vec<(String, String)>>, key: &str, who: &str) -> bool {
    got.lock().expect("lock").iter().any(|(k, w)| k == key && w == who)
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime")
}

#[test]
fn through_the_tls_router_only_the_identities_of_its_acl_get_through() {
    let _serial = serial();
    let mark = log_mark();
    let ca = TestCa::new("dynav");
    let foreign = TestCa::new("foreign");
    let name = "secure";
    make_models(ca.dir(), name);

    // The router of deploy/zenoh/router-tls.json5, ACL and all; only where it listens and its
    // certificate are the test's.
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tls/127.0.0.1:{port}");
    let router_tls = ca.leaf("router");
    let mut router_config =
        zenoh::Config::from_file(dynav_tests::workspace_root().join("deploy/zenoh/router-tls.json5"))
            .expect("router-tls.json5");
    for (k, v) in [
        ("listen/endpoints", format!("[{endpoint:?}]")),
        ("transport/link/tls/root_ca_certificate", format!("{:?}", router_tls.ca.display().to_string())),
        ("transport/link/tls/listen_certificate", format!("{:?}", router_tls.cert.display().to_string())),
        ("transport/link/tls/listen_private_key", format!("{:?}", router_tls.key.display().to_string())),
    ] {
        router_config.insert_json5(k, &v).unwrap_or_else(|e| panic!("{k}: {e}"));
    }

    let rt = runtime();
    rt.block_on(async {
        let router = zenoh::open(router_config).await.expect("the router starts with the example's ACL");

        // The policy server behind it, a client like every dynav service of a cluster.
        let server_session = open(&client(&endpoint, ca.leaf("policy-server"))).await;
        let srv = start_server(&server_session, ca.dir(), name).await;
        let recorder = open(&client(&endpoint, ca.leaf("recorder"))).await;
        let (got, collector) = collect_agents(&recorder).await;

        // An authorised client: the simulator's act query is answered.
        let sim = open(&client(&endpoint, ca.leaf("sim-0"))).await;
        assert_eq!(act_answered(&sim, name, "sim-0").await, 1);
        let bridge_100 = open(&client(&endpoint, ca.leaf("bridge-100"))).await;
        let bridge_101 = open(&client(&endpoint, ca.leaf("bridge-101"))).await;
        assert_eq!(act_answered(&bridge_100, name, "bridge-100").await, 1);

        // No certificate, or one of another CA (even with an authorised CN): no link at all.
        let started = Instant::now();
        let refused = open_without_certificate(&endpoint, &router_tls.ca).await;
        assert!(refused.is_err(), "a client without a certificate connected");
        let impostor = TlsConfig { ca: router_tls.ca.clone(), ..foreign.leaf("sim-0") };
        assert!(bus::open(&client(&endpoint, impostor)).await.is_err(), "a certificate of another CA was accepted");
        assert!(started.elapsed() < Duration::from_secs(30), "refusals took {:?}", started.elapsed());
        // The router logged both refused handshakes.
        wait_for_log(mark, &["WARN", "zenoh_link_tls", "peer sent no certificates"]).await;
        wait_for_log(mark, &["WARN", "zenoh_link_tls", "invalid peer certificate"]).await;

        // The right CA, a CN the ACL does not name: connected, but nothing it sends gets through.
        let intruder = open(&client(&endpoint, ca.leaf("intruder"))).await;
        wait_for_log(mark, &["did not match any configured ACL subject"]).await;
        act_refused(&intruder, name, "intruder").await;

        // Drone keys: only the drone's own bridge; simulators any agent but the drones'.
        put(&bridge_101, "dynav/agent/100/odom", "bridge-101").await;
        put(&sim, "dynav/agent/100/goal", "sim-0").await;
        put(&intruder, "dynav/agent/5/odom", "intruder").await;
        put(&bridge_100, "dynav/agent/100/odom", "bridge-100").await;
        put(&bridge_101, "dynav/agent/101/odom", "bridge-101").await;
        put(&sim, "dynav/agent/5/odom", "sim-0").await;
        wait_received(&got, "dynav/agent/100/odom", "bridge-100").await;
        wait_received(&got, "dynav/agent/101/odom", "bridge-101").await;
        wait_received(&got, "dynav/agent/5/odom", "sim-0").await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert!(!received(&got, "dynav/agent/100/odom", "bridge-101"), "bridge-101 published drone 100's odometry");
        assert!(!received(&got, "dynav/agent/100/goal", "sim-0"), "a simulator published drone 100's goal");
        assert!(!received(&got, "dynav/agent/5/odom", "intruder"), "an unknown identity published");
        wait_for_log(mark, &["CertCommonName(bridge-101)", "unauthorized to Put (ingress) on dynav/agent/100/odom"])
            .await;
        wait_for_log(mark, &["CertCommonName(sim-0)", "unauthorized to Put (ingress) on dynav/agent/100/goal"]).await;

        // A policy update from an authorised client that is not the learner changes nothing ...
        publish_update(&sim, name, update(name, ca.dir(), 2)).await;
        publish_update(&bridge_100, name, update(name, ca.dir(), 2)).await;
        tokio::time::sleep(Duration::from_millis(1000)).await;
        assert_eq!(srv.version(name), Some(1), "an update from a non-learner was swapped in");
        wait_for_log(mark, &["CertCommonName(sim-0)", "unauthorized to Put (ingress) on dynav/policy/secure/update"])
            .await;
        wait_for_log(
            mark,
            &["CertCommonName(bridge-100)", "unauthorized to Put (ingress) on dynav/policy/secure/update"],
        )
        .await;
        assert_eq!(act_answered(&sim, name, "sim-0").await, 1);
        // ... and the same update from the learner is served.
        let learner = open(&client(&endpoint, ca.leaf("learner"))).await;
        publish_update(&learner, name, update(name, ca.dir(), 2)).await;
        wait_version(&srv, name, 2).await;
        assert_eq!(act_answered(&sim, name, "sim-0").await, 2);

        collector.abort();
        srv.shutdown().await;
        for s in [intruder, learner, sim, bridge_100, bridge_101, recorder, server_session, router] {
            s.close().await.expect("close");
        }
    });
}

#[test]
fn a_dynav_service_listening_with_an_acl_enforces_it() {
    let _serial = serial();
    let mark = log_mark();
    let ca = TestCa::new("dynav-peer");
    let name = "peer-secure";
    make_models(ca.dir(), name);
    let acl = ca.dir().join("acl.toml");
    std::fs::write(
        &acl,
        "policy_servers = [\"policy-server\"]\nlearners = [\"learner\"]\nsimulators = [\"sim-0\"]\n\
         [[drones]]\nagent = 7\nbridge = [\"bridge-7\"]\n",
    )
    .expect("acl.toml");
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tls/127.0.0.1:{port}");
    // What `dynav serve --listen tls/... --tls-ca .. --tls-cert .. --tls-key .. --acl acl.toml` opens.
    let listener = BusConfig {
        tls: Some(ca.leaf("policy-server")),
        acl: Some(acl),
        ..BusConfig::peer(vec![endpoint.clone()], vec![])
    };

    let rt = runtime();
    rt.block_on(async {
        let server_session = open(&listener).await;
        let srv = start_server(&server_session, ca.dir(), name).await;
        let (got, collector) = collect_agents(&server_session).await;

        let sim = open(&client(&endpoint, ca.leaf("sim-0"))).await;
        assert_eq!(act_answered(&sim, name, "sim-0").await, 1);
        let bridge = open(&client(&endpoint, ca.leaf("bridge-7"))).await;
        let intruder = open(&client(&endpoint, ca.leaf("bridge-8"))).await;
        act_refused(&intruder, name, "bridge-8").await;
        assert!(open_without_certificate(&endpoint, &ca.certificate()).await.is_err(), "no certificate, yet connected");
        wait_for_log(mark, &["WARN", "zenoh_link_tls", "peer sent no certificates"]).await;

        put(&sim, "dynav/agent/7/odom", "sim-0").await;
        put(&intruder, "dynav/agent/7/odom", "bridge-8").await;
        put(&bridge, "dynav/agent/7/odom", "bridge-7").await;
        wait_received(&got, "dynav/agent/7/odom", "bridge-7").await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert!(!received(&got, "dynav/agent/7/odom", "sim-0"), "a simulator published drone 7's odometry");
        assert!(!received(&got, "dynav/agent/7/odom", "bridge-8"), "an unknown identity published drone 7's odometry");

        publish_update(&sim, name, update(name, ca.dir(), 2)).await;
        tokio::time::sleep(Duration::from_millis(1000)).await;
        assert_eq!(srv.version(name), Some(1), "an update from a simulator was swapped in");
        wait_for_log(
            mark,
            &["CertCommonName(sim-0)", "unauthorized to Put (ingress) on dynav/policy/peer-secure/update"],
        )
        .await;
        wait_for_log(mark, &["did not match any configured ACL subject"]).await;
        let learner = open(&client(&endpoint, ca.leaf("learner"))).await;
        publish_update(&learner, name, update(name, ca.dir(), 2)).await;
        wait_version(&srv, name, 2).await;

        collector.abort();
        srv.shutdown().await;
        for s in [learner, intruder, bridge, sim, server_session] {
            s.close().await.expect("close");
        }
    });
}

#[test]
fn the_router_example_holds_the_acl_of_deploy_acl_toml() {
    let root = dynav_tests::workspace_root();
    let spec = AclSpec::from_file(&root.join("deploy/zenoh/acl.toml")).expect("deploy/zenoh/acl.toml");
    // Both through zenoh's parser, so that only what zenoh reads is compared.
    let mut made = zenoh::Config::default();
    made.insert_json5("access_control", &spec.to_json5().expect("a valid ACL")).expect("zenoh takes it");
    let expected = serde_json::to_value(&made).expect("config as JSON")["access_control"].clone();
    let config = zenoh::Config::from_file(root.join("deploy/zenoh/router-tls.json5")).expect("router-tls.json5");
    let json = serde_json::to_value(&config).expect("config as JSON");
    assert_eq!(expected["enabled"], true);
    assert_eq!(
        json["access_control"],
        expected,
        "deploy/zenoh/router-tls.json5's access_control is not what deploy/zenoh/acl.toml makes; regenerate it:\n{}",
        spec.to_json5().expect("json5")
    );
    assert_eq!(json["mode"], "router");
    let tls = &json["transport"]["link"]["tls"];
    assert_eq!(tls["enable_mtls"], true, "{tls}");
    let listen = json["listen"]["endpoints"].to_string();
    assert!(listen.contains("\"tls/"), "the TLS router listens on {listen}");
    assert!(!listen.contains("tcp/"), "the TLS router also listens on plain TCP: {listen}");
}
