//! Replay over a real Zenoh bus (TCP loopback): counts, bytes and payloads arrive as recorded,
//! with the recorded timing scaled by the rate; key filter and time window.

use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_recorder::replay::{self, ReplayConfig};
use dynav_recorder::writer::McapSink;
use dynav_recorder::{Stop, WriterOptions};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Removes a scratch folder when the test ends, also when it fails.
struct Cleanup(std::path::PathBuf);
impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
const T0: u64 = 1_700_000_000_000_000_000;

fn recording(path: &std::path::Path) -> BTreeMap<String, Vec<Vec<u8>>> {
    let mut sink = McapSink::new(path, WriterOptions::default(), &[], BTreeMap::new()).expect("sink");
    let mut sent: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    // 1 s of log time: three keys at 50 Hz, one of them a key of unknown type.
    for i in 0..50u64 {
        for (k, len) in [("dynav/agent/0/odom", 300usize), ("dynav/agent/1/odom", 300), ("other/raw", 10_000)] {
            let mut p = vec![0u8, 1, 0, 0];
            p.extend((0..len).map(|j| (i as usize * 7 + j) as u8));
            sink.write(k, T0 + i * 20_000_000, &p, None).expect("write");
            sent.entry(k.to_owned()).or_default().push(p);
        }
    }
    sink.finish(BTreeMap::new()).expect("finish");
    sent
}

type Received = Arc<Mutex<BTreeMap<String, Vec<(Instant, Vec<u8>)>>>>;

fn subscriber(endpoint: &str) -> (zenoh::Session, zenoh::pubsub::Subscriber<()>, Received) {
    let bus = BusConfig::peer(vec![endpoint.to_owned()], vec![]);
    let session = dynav_recorder::bus::open_session(&bus).expect("session");
    let got: Received = Arc::default();
    let g = got.clone();
    let sub = session
        .declare_subscriber("**")
        .callback(move |s| {
            if let Ok(mut m) = g.lock() {
                m.entry(s.key_expr().to_string())
                    .or_default()
                    .push((Instant::now(), s.payload().to_bytes().into_owned()));
            }
        })
        .wait()
        .expect("subscribe");
    (session, sub, got)
}

fn wait_for(got: &Received, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while got.lock().map(|m| m.values().map(Vec::len).sum::<usize>()).unwrap_or(0) < n && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn replay_republishes_every_message_with_the_recorded_timing() {
    let dir = std::env::temp_dir().join(format!("dynav-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let _cleanup = Cleanup(dir.clone());
    let file = dir.join("r.mcap");
    let sent = recording(&file);
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (session, sub, got) = subscriber(&endpoint);

    // Twice as fast: 1 s of recording in ~0.5 s.
    let mut cfg = ReplayConfig::new(&file);
    cfg.rate = 2.0;
    cfg.bus = BusConfig::peer(vec![], vec![endpoint.clone()]);
    let report = replay::run(cfg, Stop::new()).expect("replay");
    wait_for(&got, 150);
    assert_eq!(report.published, 150);
    assert!(report.problems.is_empty() && !report.no_subscriber, "{report:?}");
    assert!((report.recorded_s - 0.98).abs() < 1e-9, "{}", report.recorded_s);
    {
        let m = got.lock().expect("lock");
        for (k, payloads) in &sent {
            let rx: Vec<&Vec<u8>> = m.get(k).map(|v| v.iter().map(|(_, p)| p).collect()).unwrap_or_default();
            assert_eq!(rx.len(), payloads.len(), "{k}");
            assert!(rx.iter().zip(payloads).all(|(a, b)| *a == b), "{k}: payloads differ");
            let bytes: usize = payloads.iter().map(Vec::len).sum();
            assert_eq!(report.per_topic[k], (payloads.len() as u64, bytes as u64));
        }
        // Arrival spacing follows the schedule: first to last odom of agent 0 took ~0.49 s.
        let a = &m["dynav/agent/0/odom"];
        let span = a[a.len() - 1].0 - a[0].0;
        assert!(span > Duration::from_millis(440) && span < Duration::from_millis(700), "{span:?}");
    }
    assert_eq!(report.timing.samples, 150);
    assert!(report.timing.p99_us < 20_000.0, "{:?}", report.timing);
    assert!(report.wall_s >= 0.49, "{}", report.wall_s);

    // Key filter and a time window [0.5 s, 0.8 s]: 16 messages of one key, as fast as possible.
    got.lock().expect("lock").clear();
    let mut cfg = ReplayConfig::new(&file);
    cfg.rate = 0.0;
    cfg.keys = vec!["dynav/agent/1/**".into()];
    cfg.start = Some(Duration::from_millis(500));
    cfg.end = Some(Duration::from_millis(800));
    cfg.bus = BusConfig::peer(vec![], vec![endpoint]);
    let report = replay::run(cfg, Stop::new()).expect("replay window");
    wait_for(&got, 16);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(report.published, 16, "{report:?}");
    assert_eq!(report.timing.samples, 0);
    let m = got.lock().expect("lock");
    assert_eq!(m.keys().collect::<Vec<_>>(), ["dynav/agent/1/odom"]);
    assert_eq!(m["dynav/agent/1/odom"].len(), 16);
    assert_eq!(m["dynav/agent/1/odom"][0].1, sent["dynav/agent/1/odom"][25]);
    drop(m);
    drop(sub);
    let _ = session.close().wait();
}

#[test]
fn loop_replays_the_file_again_as_one_stream_until_stopped() {
    let dir = std::env::temp_dir().join(format!("dynav-replay-loop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let _cleanup = Cleanup(dir.clone());
    let file = dir.join("r.mcap");
    recording(&file);
    let port = free_loopback_port().expect("port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (session, sub, got) = subscriber(&endpoint);
    // 0.98 s of recording at rate 10: a pass takes ~0.1 s; stop after ~0.35 s.
    let mut cfg = ReplayConfig::new(&file);
    cfg.rate = 10.0;
    cfg.looped = true;
    cfg.keys = vec!["dynav/agent/0/odom".into()];
    cfg.bus = BusConfig::peer(vec![], vec![endpoint]);
    let stop = Stop::new();
    let s2 = stop.clone();
    let t = std::thread::spawn(move || replay::run(cfg, s2));
    wait_for(&got, 50);
    std::thread::sleep(Duration::from_millis(250));
    stop.stop();
    let report = t.join().expect("thread").expect("replay");
    assert!(report.loops >= 3, "{report:?}");
    assert!(report.published >= 150 && report.published < 50 * (report.loops + 1), "{report:?}");
    // One continuous schedule: no pass waits for the previous pass's duration again.
    assert!(report.timing.p99_us < 20_000.0, "{:?}", report.timing);
    drop(sub);
    let _ = session.close().wait();
}

#[test]
fn ros_topics_go_out_without_their_slash_and_non_keys_are_reported() {
    let dir = std::env::temp_dir().join(format!("dynav-replay-ros-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let _cleanup = Cleanup(dir.clone());
    let file = dir.join("ros.mcap");
    let mut sink = McapSink::new(&file, WriterOptions::default(), &[], BTreeMap::new()).expect("sink");
    for i in 0..3u64 {
        sink.write("/ros/chatter", T0 + i, &[0, 1, 0, 0, i as u8], None).expect("write");
        sink.write("x//y", T0 + i, b"nope", None).expect("write");
    }
    sink.finish(BTreeMap::new()).expect("finish");
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().expect("port"));
    let (session, sub, got) = subscriber(&endpoint);
    let mut cfg = ReplayConfig::new(&file);
    cfg.rate = 0.0;
    cfg.bus = BusConfig::peer(vec![], vec![endpoint]);
    let report = replay::run(cfg, Stop::new()).expect("replay");
    wait_for(&got, 3);
    assert_eq!(report.published, 3);
    assert_eq!(report.unreplayable_topics, ["x//y"]);
    assert!(report.format().contains("not replayed (not a Zenoh key): x//y"));
    let m = got.lock().expect("lock");
    assert_eq!(m.keys().collect::<Vec<_>>(), ["ros/chatter"]);
    assert_eq!(m["ros/chatter"].iter().map(|(_, p)| p[4]).collect::<Vec<_>>(), [0, 1, 2]);
    drop(m);
    drop(sub);
    let _ = session.close().wait();
}

#[test]
fn bad_replay_settings_are_refused() {
    let mut cfg = ReplayConfig::new("/nonexistent/x.mcap");
    assert!(replay::run(cfg.clone(), Stop::new()).is_err());
    cfg.rate = -1.0;
    assert!(replay::run(cfg.clone(), Stop::new()).expect_err("rate").to_string().contains("rate -1"));
    cfg.rate = 1.0;
    cfg.keys = vec!["a//b".into()];
    let e = replay::run(cfg, Stop::new()).expect_err("keys");
    assert!(e.to_string().contains("keys \"a//b\""), "{e}");
    assert!(std::error::Error::source(&e).is_some(), "the key expression error is kept: {e:?}");
}
