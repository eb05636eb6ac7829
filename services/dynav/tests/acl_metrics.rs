//! A refused message shows in the metrics: `dynav serve` listening with TLS and `--acl`, as a
//! user starts it, with `--metrics`. A simulator's identity (allowed to ask for actions, not to
//! push policies) publishes a policy update; the server's zenoh refuses it; the server's
//! `/metrics` then counts it under `dynav_zenoh_acl_denied_total{action="put",flow="ingress"}`,
//! the policy version stays 1, and the learner's identity is not counted. SIGINT stops the
//! server, which must exit 0.

use dynav_proto::bus::{self, free_loopback_port};
use dynav_tests::pki::TestCa;
use dynav_tests::prometheus::{http_get, sample, scrape, Daemon};
use std::net::SocketAddr;
use std::process::Command;
use std::time::{Duration, Instant};

const DYNAV: &str = env!("CARGO_BIN_EXE_dynav");

#[test]
fn a_refused_policy_update_is_counted_in_the_servers_metrics() {
    let ca = TestCa::new("acl-metrics");
    let dir = ca.dir();
    let model = dir.join("pilot.onnx");
    let init = Command::new(DYNAV)
        .args(["policy", "init", "--preset", "tiny", "--seed", "3", "--name", "pilot", "-o"])
        .arg(&model)
        .output()
        .expect("run dynav policy init");
    assert!(init.status.success(), "dynav policy init: {}", String::from_utf8_lossy(&init.stderr));
    let acl = dir.join("acl.toml");
    std::fs::write(&acl, "policy_servers = [\"policy-server\"]\nlearners = [\"learner\"]\nsimulators = [\"sim-0\"]\n")
        .expect("acl.toml");
    let endpoint = format!("tls/127.0.0.1:{}", free_loopback_port().expect("port"));
    let metrics = SocketAddr::from(([127, 0, 0, 1], free_loopback_port().expect("port")));
    let server_tls = ca.leaf("policy-server");
    let mut server = Daemon::start(
        "serve",
        Command::new(DYNAV)
            .args(["serve", "--name", "pilot", "--no-watch", "--listen", &endpoint, "--acl"])
            .arg(&acl)
            .arg("--model")
            .arg(&model)
            .arg("--tls-ca")
            .arg(&server_tls.ca)
            .arg("--tls-cert")
            .arg(&server_tls.cert)
            .arg("--tls-key")
            .arg(&server_tls.key)
            .args(["--metrics", &metrics.to_string()]),
        dir,
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    while !matches!(http_get(metrics, "/healthz"), Ok((200, _))) {
        server.assert_running();
        assert!(Instant::now() < deadline, "dynav serve never became healthy:\n{}", server.log());
        std::thread::sleep(Duration::from_millis(100));
    }
    // No refusal yet: the family has no member, and the registry shows none of it.
    let page = scrape(metrics);
    assert!(!page.contains("dynav_zenoh_acl_denied"), "{page}");
    let put_refused = "dynav_zenoh_acl_denied_total{action=\"put\",flow=\"ingress\"}";
    assert_eq!(sample(&page, put_refused), None, "refusals before anyone connected:\n{page}");

    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    rt.block_on(async {
        let client = |cn: &str| ca.client(&endpoint, cn);
        let update_key = dynav_proto::keys::policy_update("pilot").expect("key");
        // The learner may publish on the update key: a put that is not a valid update is
        // dropped by the server, but the ACL lets it through and counts nothing.
        let learner = bus::open(&client("learner")).await.expect("the learner connects");
        learner.put(update_key.as_str(), vec![0u8; 4]).await.expect("put");
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(sample(&scrape(metrics), put_refused), None, "the learner's put was refused");

        let sim = bus::open(&client("sim-0")).await.expect("the simulator connects");
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut sent = 0;
        let refused = loop {
            sim.put(update_key.as_str(), vec![0u8; 4]).await.expect("put");
            sent += 1;
            tokio::time::sleep(Duration::from_millis(200)).await;
            if let Some(n) = sample(&scrape(metrics), put_refused) {
                break n;
            }
            assert!(Instant::now() < deadline, "no refusal counted after {sent} puts:\n{}", server.log());
        };
        assert!(refused >= 1.0 && refused <= f64::from(sent), "{refused} refusals counted for {sent} puts");
        for s in [sim, learner] {
            s.close().await.expect("close");
        }
    });
    let page = scrape(metrics);
    assert!(page.contains("dynav_policy_version{policy=\"pilot\"} 1"), "the served version changed:\n{page}");
    assert_eq!(server.stop("INT", Duration::from_secs(20)).map(|s| s.code()), Some(Some(0)), "{}", server.log());
}
