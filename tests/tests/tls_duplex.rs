//! A TLS link carrying traffic both ways at once, the load under which zenoh-link-tls 1.10.2
//! read and wrote one rustls connection from two tasks at the same time (zenoh issue #2557) and
//! aborted the process: a CI run of `security.rs` died with SIGABRT in zenoh's TX task. The
//! workspace builds the patched copy in `vendor/zenoh-link-tls` (see its `PATCHED.md`).
//!
//! * Two peers joined by one mutually authenticated TLS link publish to each other as fast as
//!   the link takes it, payloads from 16 B to 300 kB (so that batches, fragments and small
//!   messages interleave), for three rounds; between rounds the client closes its session while
//!   the other side may still be sending, and opens a new one. Every payload carries its
//!   sequence number and a pattern made from it: each side must receive every message of the
//!   round, in order, intact.
//! * The manifest patches zenoh-link-tls with the vendored copy, and that copy has no
//!   `UnsafeCell` around the stream (the patch cannot be dropped by accident).

use dynav_proto::bus::{self, free_loopback_port, BusConfig};
use dynav_tests::pki::TestCa;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const SIZES: [usize; 5] = [16, 1_000, 9_000, 65_000, 300_000];

/// Payload `seq`: the sequence number, then bytes made from it (checked on receipt).
fn payload(seq: u64) -> Vec<u8> {
    let len = SIZES[(seq % SIZES.len() as u64) as usize].max(8);
    let mut p = Vec::with_capacity(len);
    p.extend_from_slice(&seq.to_le_bytes());
    p.extend((8..len).map(|i| (seq as usize).wrapping_mul(31).wrapping_add(i) as u8));
    p
}

/// What one side received: the next sequence number it expects, or the first fault.
#[derive(Default)]
struct Received {
    next: AtomicU64,
    fault: Mutex<Option<String>>,
}

impl Received {
    fn check(&self, bytes: &[u8]) {
        let Some(seq) = bytes.get(..8).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes) else {
            self.fail(format!("a payload of {} bytes has no sequence number", bytes.len()));
            return;
        };
        let expected = self.next.load(Ordering::SeqCst);
        if seq != expected {
            self.fail(format!("received message {seq} where {expected} was next"));
        } else if bytes != payload(seq).as_slice() {
            self.fail(format!("message {seq} ({} bytes) arrived corrupted", bytes.len()));
        }
        self.next.store(seq + 1, Ordering::SeqCst);
    }

    fn fail(&self, why: String) {
        let mut fault = self.fault.lock().expect("fault");
        fault.get_or_insert(why);
    }

    fn fault(&self) -> Option<String> {
        self.fault.lock().expect("fault").clone()
    }
}

async fn subscribe(session: &zenoh::Session, key: &'static str) -> (Arc<Received>, zenoh::pubsub::Subscriber<()>) {
    let got = Arc::new(Received::default());
    let g = got.clone();
    let sub =
        session.declare_subscriber(key).callback(move |s| g.check(&s.payload().to_bytes())).await.expect("subscriber");
    (got, sub)
}

/// Publishes on `key` until `until`; returns how many it sent.
async fn flood(session: zenoh::Session, key: &'static str, until: Instant) -> u64 {
    let publisher = session
        .declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("publisher");
    let mut seq = 0;
    while Instant::now() < until {
        publisher.put(payload(seq)).await.expect("put");
        seq += 1;
    }
    seq
}

async fn wait_all(got: &Received, sent: u64, who: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while got.next.load(Ordering::SeqCst) < sent && got.fault().is_none() {
        assert!(Instant::now() < deadline, "{who} received {} of {sent} messages", got.next.load(Ordering::SeqCst));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(got.fault(), None, "{who}");
}

#[test]
fn both_directions_of_a_tls_link_at_once_deliver_every_message_intact() {
    let ca = TestCa::new("duplex");
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tls/127.0.0.1:{port}");
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    rt.block_on(async {
        let listener =
            bus::open(&BusConfig { tls: Some(ca.leaf("listener")), ..BusConfig::peer(vec![endpoint.clone()], vec![]) })
                .await
                .expect("listener");
        let mut total = 0;
        for round in 0..3 {
            let (to_listener, _sub_l) = subscribe(&listener, "duplex/to-listener").await;
            let other = bus::open(&ca.client(&endpoint, "client")).await.expect("client");
            let (to_client, _sub_c) = subscribe(&other, "duplex/to-client").await;
            // Both subscriptions are declared on both sides before the flood starts.
            tokio::time::sleep(Duration::from_millis(300)).await;
            let until = Instant::now() + Duration::from_millis(1500);
            let a = tokio::spawn(flood(listener.clone(), "duplex/to-client", until));
            let b = tokio::spawn(flood(other.clone(), "duplex/to-listener", until));
            let (sent_a, sent_b) = (a.await.expect("listener's flood"), b.await.expect("client's flood"));
            assert!(sent_a > 10 && sent_b > 10, "round {round}: sent only {sent_a} and {sent_b}");
            wait_all(&to_client, sent_a, "the client").await;
            wait_all(&to_listener, sent_b, "the listener").await;
            total += sent_a + sent_b;
            // Closed while the listener's side may still hold batches for it.
            let until = Instant::now() + Duration::from_millis(200);
            let tail = tokio::spawn(flood(listener.clone(), "duplex/tail", until));
            other.close().await.expect("close the client");
            tail.await.expect("tail");
        }
        eprintln!("{total} messages over 3 rounds");
        listener.close().await.expect("close the listener");
    });
}

#[test]
fn the_workspace_builds_the_patched_zenoh_link_tls() {
    let root = dynav_tests::workspace_root();
    let manifest: toml::Value =
        toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml")).expect("toml");
    let path =
        manifest["patch"]["crates-io"]["zenoh-link-tls"]["path"].as_str().expect("a path patch of zenoh-link-tls");
    let source = std::fs::read_to_string(root.join(path).join("src/unicast.rs")).expect("the vendored unicast.rs");
    for unsound in ["UnsafeCell<", "unsafe {", "unsafe impl"] {
        assert!(!source.contains(unsound), "the vendored zenoh-link-tls has `{unsound}` again (zenoh issue #2557)");
    }
    assert!(source.contains("tokio::io::split"), "the vendored zenoh-link-tls does not split its stream");
    // The lock file resolves zenoh-link-tls to the path (no registry checksum).
    let lock = std::fs::read_to_string(root.join("Cargo.lock")).expect("Cargo.lock");
    let entry = lock.split("[[package]]").find(|p| p.contains("name = \"zenoh-link-tls\"")).expect("in Cargo.lock");
    assert!(!entry.contains("source ="), "Cargo.lock takes zenoh-link-tls from a registry:\n{entry}");
}
