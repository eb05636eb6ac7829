//! `record::run` on a real Zenoh bus (TCP loopback): overlapping key expressions record each
//! sample once, delete samples are counted and skipped, untyped keys are kept and reported, log
//! times never go backwards, and a burst larger than the queue loses nothing.

use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::std_msgs::Header;
use dynav_proto::RosMessage;
use dynav_recorder::inspect::inspect;
use dynav_recorder::reader::{scan, Visitor};
use dynav_recorder::record::{self, RecordConfig};
use dynav_recorder::Stop;
use mcap::records::MessageHeader;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Removes a scratch folder when the test ends, also when it fails.
struct Cleanup(std::path::PathBuf);
impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[derive(Default)]
struct LogTimes(Vec<u64>);
impl Visitor for LogTimes {
    fn message(&mut self, h: &MessageHeader, _data: &[u8]) -> ControlFlow<()> {
        self.0.push(h.log_time);
        ControlFlow::Continue(())
    }
}

#[test]
fn overlapping_keys_deletes_untyped_keys_and_a_burst() {
    let dir = std::env::temp_dir().join(format!("dynav-record-bus-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let _cleanup = Cleanup(dir.clone());
    let file = dir.join("bus.mcap");
    let ep = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let mut cfg = RecordConfig::new(&file);
    cfg.keys = vec!["dynav/**".into(), "dynav/agent/0/**".into(), "dynav/agent/*/odom".into(), "lab/*".into()];
    cfg.bus = BusConfig::peer(vec![ep.clone()], vec![]);
    cfg.queue_bytes = 1 << 20;
    let progress = cfg.progress.clone();
    let stop = Stop::new();
    let s2 = stop.clone();
    let recorder = std::thread::spawn(move || record::run(cfg, s2));

    let config = dynav_proto::bus::zenoh_config(&BusConfig::peer(vec![], vec![ep])).expect("config");
    let session = zenoh::open(config).wait().expect("session");
    let pubs: Vec<_> = ["dynav/agent/0/odom", "dynav/agent/1/odom", "lab/notes", "dynav/agent/0/points"]
        .iter()
        .map(|k| {
            session
                .declare_publisher(*k)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .expect("publisher")
        })
        .collect();
    let deadline = Instant::now() + Duration::from_secs(10);
    for p in &pubs {
        while !p.matching_status().wait().is_ok_and(|m| m.matching()) {
            assert!(Instant::now() < deadline, "no subscriber");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let odom = |i: u64| Odometry { header: Header::new(i, "world"), ..Default::default() }.to_cdr().expect("cdr");
    for i in 0..50 {
        pubs[0].put(odom(i)).wait().expect("put");
        pubs[1].put(odom(i)).wait().expect("put");
        pubs[2].put(format!("note {i}")).wait().expect("put");
    }
    pubs[0].delete().wait().expect("delete");
    // A burst of 8 MB into a 1 MiB queue, as fast as the publisher can.
    let big = vec![7u8; 100_000];
    for _ in 0..80 {
        pubs[3].put(big.clone()).wait().expect("put");
    }
    while progress.messages() < 230 {
        assert!(Instant::now() < deadline, "{} messages recorded", progress.messages());
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(200));
    stop.stop();
    let report = recorder.join().expect("recorder").expect("record");
    drop(pubs);
    let _ = session.close().wait();

    assert_eq!(report.messages, 230, "every sample exactly once: {}", report.format());
    assert_eq!(report.deletes_ignored, 1);
    let untyped: Vec<&str> = report.unknown_keys.iter().map(|u| u.key.as_str()).collect();
    assert_eq!(untyped, ["lab/notes"]);
    let r = inspect(&file).expect("inspect");
    assert!(r.problems().is_empty(), "{:?}", r.problems());
    let count = |t: &str| r.channels.values().find(|c| c.topic == t).map_or(0, |c| c.count);
    assert_eq!(
        [count("dynav/agent/0/odom"), count("dynav/agent/1/odom"), count("lab/notes"), count("dynav/agent/0/points")],
        [50, 50, 50, 80]
    );
    let mut times = LogTimes::default();
    scan(&file, &mut times).expect("scan");
    assert!(times.0.windows(2).all(|w| w[0] <= w[1]), "log times never go backwards");
}
