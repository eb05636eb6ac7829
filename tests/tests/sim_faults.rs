//! Fault injection for `dynav sim`: a policy nobody serves, and a policy server that answers
//! garbage, errors and wrong batch sizes. The simulator must keep running, count every failed
//! decision, brake its agents on those decisions and use the good replies.

use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::cdr;
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest};
use dynav_proto::msg::std_msgs::Header;
use dynav_sim::config::SimConfig;
use dynav_sim::service::{self, ServiceConfig, Stop};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime")
}

fn config(policy: &str, endpoint: &str) -> ServiceConfig {
    let mut cfg = ServiceConfig::new(SimConfig::default());
    cfg.agents = 3;
    cfg.rate = 0.0;
    cfg.policy = Some(policy.to_string());
    cfg.policy_timeout = Duration::from_millis(40);
    cfg.bus = BusConfig::peer(vec![endpoint.to_string()], vec![]);
    cfg
}

#[test]
fn an_absent_policy_makes_every_decision_fail_safe() {
    let rt = rt();
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let stop = Stop::new();
    let s2 = stop.clone();
    let summary = rt.block_on(async move {
        let task = tokio::spawn(service::run(config("ghost", &endpoint), s2));
        tokio::time::sleep(Duration::from_millis(1500)).await;
        stop.stop();
        task.await.expect("join").expect("service")
    });
    assert!(summary.decisions >= 5, "{summary:?}");
    assert_eq!(summary.policy_failures, summary.decisions, "every decision without a policy is a failure");
    // Braking from hover keeps every drone where it started (dynamic obstacles may still hit a
    // hovering drone; that ends its episode, but it never moved).
    for (id, m) in &summary.episodes {
        assert!(m.path_length < 1e-3, "agent {id} flew {} m without a policy", m.path_length);
    }
}

#[test]
fn a_faulty_policy_server_is_survived_and_its_good_replies_used() {
    let rt = rt();
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let stop = Stop::new();
    let served = Arc::new(AtomicU64::new(0));
    let (summary, served_n) = rt.block_on(async {
        let task = tokio::spawn(service::run(config("flaky", &endpoint), stop.clone()));
        // The faulty server joins the simulator's session as a peer.
        let session = dynav_proto::bus::open(&BusConfig::peer(vec![], vec![endpoint.clone()])).await.expect("open");
        let q = session.declare_queryable("dynav/policy/flaky/act").await.expect("queryable");
        let served2 = served.clone();
        let server = tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let n = served2.fetch_add(1, Ordering::SeqCst);
                let req: ActRequest = match query.payload().map(|p| cdr::decode(&p.to_bytes())) {
                    Some(Ok(r)) => r,
                    _ => continue,
                };
                let mut ok = ActReply {
                    header: Header::new(0, "world"),
                    policy: "flaky".into(),
                    batch: req.batch,
                    agent_ids: req.agent_ids.clone(),
                    accel: vec![0.0; req.batch as usize * 2],
                    ..Default::default()
                };
                let bytes = match n % 5 {
                    0 => vec![0xde, 0xad, 0xbe, 0xef, 1, 2, 3], // not CDR at all
                    1 => cdr::encode(&ActReply::error(Header::default(), ActReply::STATUS_INTERNAL, "flaky", "boom"))
                        .expect("encode"),
                    2 => {
                        ok.batch -= 1; // wrong batch size
                        ok.agent_ids.pop();
                        ok.accel.truncate(ok.accel.len() - 2);
                        cdr::encode(&ok).expect("encode")
                    }
                    3 => continue, // no reply at all: the query times out
                    _ => cdr::encode(&ok).expect("encode"),
                };
                let _ = query.reply(query.key_expr().clone(), bytes).await;
            }
        });
        tokio::time::sleep(Duration::from_millis(2500)).await;
        stop.stop();
        let summary = task.await.expect("join").expect("service keeps running and ends cleanly");
        server.abort();
        let _ = session.close().await;
        (summary, served.load(Ordering::SeqCst))
    });
    assert!(served_n >= 10, "the faulty server was asked {served_n} times");
    assert!(summary.decisions >= 10);
    let good = summary.decisions - summary.policy_failures;
    // One in five replies is good (some early queries may precede the server's arrival).
    assert!(good >= summary.decisions / 10, "{good} good of {}", summary.decisions);
    assert!(summary.policy_failures >= summary.decisions / 2, "{summary:?}");
}
