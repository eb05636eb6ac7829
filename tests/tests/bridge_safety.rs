//! The bridge's safety behaviour as a drone would suffer it, against a stand-in autopilot on
//! loopback UDP (a MAVLink link that records every message with its arrival time) and sensors
//! published on the bus:
//!
//! * odometry that stops mid-flight: the stream turns into zero-velocity holds at once, never an
//!   acceleration integrated from the last velocity and altitude (the fly-away);
//! * a foreign sender (junk datagrams, a forged "armed, OFFBOARD" heartbeat) neither redirects the
//!   setpoint stream nor is believed;
//! * the autopilot's heartbeat stops: the bridge leaves nominal flight and says so on `status`;
//! * OFFBOARD and arming are asked only with every input fresh, and only after the stream has
//!   reached a heard autopilot for `stream_before_s`.

use dynav_bridge::bridge::{self, Bridge};
use dynav_bridge::config::BridgeConfig;
use dynav_bridge::failsafe::{Mode, Reason};
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::cdr;
use dynav_proto::mav::{self, Link, LinkConfig};
use dynav_proto::msg::dynav_msgs::AgentStatus;
use dynav_proto::msg::geometry_msgs::{Point, Pose, Quaternion, Twist, Vector3};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::std_msgs::Header;
use mavlink::dialects::common::{MavCmd, MavMessage};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A stand-in autopilot: sends PX4 heartbeats (5 Hz) while `heartbeat` is set and records every
/// message it receives.
struct Autopilot {
    addr: SocketAddr,
    heartbeat: Arc<AtomicBool>,
    got: Arc<Mutex<Vec<(Instant, MavMessage)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Autopilot {
    fn start(bridge: SocketAddr, heartbeat: bool) -> Autopilot {
        let port = bus::free_loopback_udp_port().expect("udp port");
        let link = Link::open(LinkConfig {
            local: format!("127.0.0.1:{port}"),
            peer: bridge,
            system_id: 1,
            component_id: 1,
            accept_from: None,
            signing: None,
        })
        .expect("autopilot link");
        let hb = Arc::new(AtomicBool::new(heartbeat));
        let got = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (hb, got, stop) = (hb.clone(), got.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut last = Instant::now() - Duration::from_secs(1);
                while !stop.load(Ordering::Relaxed) {
                    if hb.load(Ordering::Relaxed) && last.elapsed() >= Duration::from_millis(200) {
                        let _ = link.send(&mav::px4_heartbeat(mav::px4_custom_mode(mav::PX4_MAIN_AUTO, 3), false));
                        last = Instant::now();
                    }
                    if let Ok(r) = link.recv() {
                        let now = Instant::now();
                        got.lock().expect("lock").extend(r.messages.into_iter().map(|(_, m)| (now, m)));
                    }
                }
            })
        };
        Autopilot { addr: ([127, 0, 0, 1], port).into(), heartbeat: hb, got, stop, thread: Some(thread) }
    }

    fn since(&self, t: Instant) -> Vec<(Instant, MavMessage)> {
        self.got.lock().expect("lock").iter().filter(|(at, _)| *at >= t).cloned().collect()
    }
}

impl Drop for Autopilot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Odometry (1.0 m up, `vel` in W) and a lidar sub-scan on the ros2dds keys at 20 Hz while `on`.
fn feeder(session: zenoh::Session, on: Arc<AtomicBool>, vel: [f64; 2]) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        loop {
            if on.load(Ordering::Relaxed) {
                let odom = Odometry::new(
                    Header::new(1, "camera_init"),
                    "body",
                    Pose { position: Point::new(0.0, 0.0, 1.0), orientation: Quaternion::new(0.0, 0.0, 0.0, 1.0) },
                    Twist { linear: Vector3::new(vel[0], vel[1], 0.0), angular: Vector3::default() },
                );
                let _ = session.put("Odometry", cdr::encode(&odom).expect("encode")).await;
                let cloud = PointCloud2::from_livox(Header::new(1, "livox_frame"), &[[6.0, 0.0, 0.0]], 0.0, 1e-5);
                let _ = session.put("livox/lidar", cdr::encode(&cloud).expect("encode")).await;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
}

fn setpoints(
    msgs: &[(Instant, MavMessage)],
) -> Vec<(Instant, mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA)> {
    msgs.iter()
        .filter_map(|(t, m)| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => Some((*t, sp.clone())),
            _ => None,
        })
        .collect()
}

fn engage_commands(msgs: &[(Instant, MavMessage)]) -> Vec<(Instant, MavCmd)> {
    msgs.iter()
        .filter_map(|(t, m)| match m {
            MavMessage::COMMAND_LONG(c)
                if matches!(c.command, MavCmd::MAV_CMD_DO_SET_MODE | MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) =>
            {
                Some((*t, c.command))
            }
            _ => None,
        })
        .collect()
}

async fn session() -> zenoh::Session {
    let port = bus::free_loopback_port().expect("port");
    bus::open(&BusConfig::peer(vec![format!("tcp/127.0.0.1:{port}")], vec![])).await.expect("session")
}

/// A bridge whose MAVLink peer is `autopilot` (its own port chosen here).
async fn start_bridge(
    session: &zenoh::Session,
    mut cfg: BridgeConfig,
    bridge_port: u16,
    autopilot: SocketAddr,
) -> Bridge {
    cfg.mavlink.listen = format!("127.0.0.1:{bridge_port}");
    cfg.mavlink.peer = autopilot.to_string();
    bridge::start(session, cfg).await.expect("bridge")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn odometry_that_stops_mid_flight_turns_the_stream_into_zero_velocity_holds() {
    let s = session().await;
    let bport = bus::free_loopback_udp_port().expect("udp port");
    let ap = Autopilot::start(([127, 0, 0, 1], bport).into(), true);
    // No policy: the bridge brakes on fresh odometry — a known, state-dependent command.
    let cfg = BridgeConfig { policy: "no-such-policy".into(), ..BridgeConfig::default() };
    let b = start_bridge(&s, cfg, bport, ap.addr).await;
    let on = Arc::new(AtomicBool::new(true));
    let feed = feeder(s.clone(), on.clone(), [2.0, 0.0]);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // Braking from 2 m/s east at 1.0 m: -3 east (NED y) and 2 m/s^2 up (NED z -2).
    let before = setpoints(&ap.since(Instant::now() - Duration::from_millis(500)));
    assert!(!before.is_empty(), "no setpoints while the odometry was fresh");
    for (_, sp) in &before {
        assert_eq!(sp.type_mask.bits(), mav::ACCEL_ONLY);
        assert!((sp.afy + 3.0).abs() < 1e-3 && sp.afx.abs() < 1e-3 && (sp.afz + 2.0).abs() < 1e-3, "{sp:?}");
    }
    on.store(false, Ordering::Relaxed);
    let stopped = Instant::now();
    tokio::time::sleep(Duration::from_millis(3700)).await;
    // From one odometry timeout (200 ms) and a tick after the last sample on: holds only.
    let after = setpoints(&ap.since(stopped + Duration::from_millis(400)));
    assert!(after.len() > 100, "{} setpoints in 3.3 s", after.len());
    for (_, sp) in &after {
        assert_eq!(sp.type_mask.bits(), mav::VELOCITY_ONLY, "an acceleration after the odometry stopped: {sp:?}");
        assert_eq!((sp.vx, sp.vy, sp.vz), (0.0, 0.0, 0.0));
    }
    let reasons: Vec<Mode> = b.transitions().into_iter().map(|(_, t)| t.to).collect();
    assert!(reasons.contains(&Mode::Hover(Reason::StaleOdometry)), "{reasons:?}");
    feed.abort();
    b.shutdown().await;
    let _ = s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_sender_neither_redirects_the_stream_nor_is_believed() {
    let s = session().await;
    let bport = bus::free_loopback_udp_port().expect("udp port");
    let bridge_addr: SocketAddr = ([127, 0, 0, 1], bport).into();
    // The real autopilot is silent (no heartbeat), so only the forged one could make the bridge
    // think the vehicle armed and in OFFBOARD.
    let ap = Autopilot::start(bridge_addr, false);
    let b = start_bridge(&s, BridgeConfig::default(), bport, ap.addr).await;
    let status = s.declare_subscriber(dynav_proto::keys::agent_status(0).expect("key")).await.expect("sub");
    let intruder = UdpSocket::bind("127.0.0.1:0").expect("intruder");
    intruder.set_read_timeout(Some(Duration::from_millis(20))).expect("timeout");
    let mut forged = Vec::new();
    let h = mavlink::MavHeader { system_id: 1, component_id: 1, sequence: 0 };
    mavlink::write_v2_msg(&mut forged, h, &mav::px4_heartbeat(mav::px4_custom_mode(mav::PX4_MAIN_OFFBOARD, 0), true))
        .expect("encode");
    let (mut stolen, started) = (0, Instant::now());
    while started.elapsed() < Duration::from_secs(3) {
        intruder.send_to(&[0xfe], bridge_addr).expect("junk");
        intruder.send_to(&forged, bridge_addr).expect("forged heartbeat");
        let mut buf = [0u8; 512];
        while intruder.recv_from(&mut buf).is_ok() {
            stolen += 1;
        }
    }
    assert_eq!(stolen, 0, "the intruder received {stolen} datagrams");
    let got = setpoints(&ap.since(started + Duration::from_millis(100)));
    assert!(got.len() > 100, "the autopilot received {} setpoints in 2.9 s", got.len());
    let st = b.link().stats();
    assert!(st.foreign_datagrams.load(Ordering::Relaxed) >= 100, "{st:?}");
    assert_eq!(b.stats().heartbeats.load(Ordering::Relaxed), 0, "a forged heartbeat was believed");
    let mut modes = Vec::new();
    while let Ok(Some(m)) = status.try_recv() {
        if let Ok(a) = cdr::decode::<AgentStatus>(&m.payload().to_bytes()) {
            modes.push((a.mode, a.detail));
        }
    }
    assert!(!modes.is_empty());
    for (mode, detail) in &modes {
        assert_eq!(*mode, AgentStatus::MODE_DISARMED, "engaged by a forged heartbeat: {detail}");
    }
    b.shutdown().await;
    let _ = s.close().await;
}

/// The default policy served on `session`.
async fn policy_server(session: &zenoh::Session) -> dynav_policy::server::Server {
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    dynav_eval::serve_model(session, "dynav-default", &model).await.expect("policy server")
}

/// The time of the first transition to `mode` at or after `since`.
async fn wait_for(b: &Bridge, mode: &Mode, since: Instant, within: Duration) -> Instant {
    let started = Instant::now();
    loop {
        if let Some((at, _)) = b.transitions().into_iter().find(|(at, t)| &t.to == mode && *at >= since) {
            return at;
        }
        assert!(started.elapsed() < within, "no transition to {mode:?} within {within:?}: {:?}", b.transitions());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_autopilot_ends_nominal_flight() {
    let s = session().await;
    let srv = policy_server(&s).await;
    let bport = bus::free_loopback_udp_port().expect("udp port");
    let ap = Autopilot::start(([127, 0, 0, 1], bport).into(), true);
    let cfg = BridgeConfig { goal: Some([8.0, 0.0]), ..BridgeConfig::default() };
    let t0 = Instant::now();
    let b = start_bridge(&s, cfg, bport, ap.addr).await;
    let feed = feeder(s.clone(), Arc::new(AtomicBool::new(true)), [0.0, 0.0]);
    wait_for(&b, &Mode::Nominal, t0, Duration::from_secs(10)).await;
    ap.heartbeat.store(false, Ordering::Relaxed);
    let silent = Instant::now();
    let at = wait_for(&b, &Mode::Hover(Reason::AutopilotSilent), silent, Duration::from_secs(5)).await;
    let after = at.saturating_duration_since(silent);
    // Timeout 1.5 s after the last heartbeat, which came at most 0.2 s before `silent`.
    assert!(after <= Duration::from_millis(1800), "failsafe {after:?} after the heartbeats stopped");
    assert!(after >= Duration::from_millis(1100), "failsafe {after:?} after the heartbeats stopped: too early");
    // Still streaming (braking on the fresh odometry), so PX4 keeps a setpoint if it hears us.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(setpoints(&ap.since(at)).len() >= 10);
    feed.abort();
    b.shutdown().await;
    srv.shutdown().await;
    let _ = s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn offboard_and_arming_wait_for_fresh_inputs_and_a_heard_stream() {
    let s = session().await;
    let srv = policy_server(&s).await;
    let bport = bus::free_loopback_udp_port().expect("udp port");
    let ap = Autopilot::start(([127, 0, 0, 1], bport).into(), true);
    let mut cfg = BridgeConfig { goal: Some([8.0, 0.0]), ..BridgeConfig::default() };
    cfg.offboard.auto_engage = true;
    let b = start_bridge(&s, cfg, bport, ap.addr).await;
    let t0 = Instant::now();
    // A: the autopilot is heard and a goal is set, but there are no sensors: never.
    let on = Arc::new(AtomicBool::new(false));
    let feed = feeder(s.clone(), on.clone(), [0.0, 0.0]);
    tokio::time::sleep(Duration::from_millis(2500)).await;
    assert!(engage_commands(&ap.since(t0)).is_empty(), "asked to arm without sensors");
    // B: the autopilot goes silent (past its 1.5 s timeout), then sensors and policy are fresh:
    // never.
    ap.heartbeat.store(false, Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(1800)).await;
    on.store(true, Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(2000)).await;
    assert!(engage_commands(&ap.since(t0)).is_empty(), "asked to arm a silent autopilot");
    // C: heard again: asked, but only 1.5 s (stream_before_s) after the first new heartbeat.
    let heard = Instant::now();
    ap.heartbeat.store(true, Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(3500)).await;
    let cmds = engage_commands(&ap.since(t0));
    let first = cmds.first().expect("OFFBOARD and arm requested once everything is fresh");
    let wait = first.0.saturating_duration_since(heard);
    assert!(wait >= Duration::from_millis(1450), "asked {wait:?} after the autopilot was heard again");
    assert!(wait <= Duration::from_millis(3000), "asked only {wait:?} after the autopilot was heard again");
    assert!(cmds.iter().any(|(_, c)| *c == MavCmd::MAV_CMD_DO_SET_MODE));
    assert!(cmds.iter().any(|(_, c)| *c == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM));
    assert!(b.stats().engage_requests.load(Ordering::Relaxed) >= 1);
    feed.abort();
    b.shutdown().await;
    srv.shutdown().await;
    let _ = s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridge_deciding_at_another_rate_refuses_a_20_hz_policy() {
    // The map's history is a time series: at 10 Hz its columns are 0.1 s apart, and a policy
    // trained on 0.05 s columns would read every speed in it at half its size.
    let s = session().await;
    let srv = policy_server(&s).await;
    let bport = bus::free_loopback_udp_port().expect("udp port");
    let ap = Autopilot::start(([127, 0, 0, 1], bport).into(), true);
    let mut cfg = BridgeConfig { goal: Some([8.0, 0.0]), control_hz: 10.0, ..BridgeConfig::default() };
    cfg.mavlink.listen = format!("127.0.0.1:{bport}");
    cfg.mavlink.peer = ap.addr.to_string();
    let t0 = Instant::now();
    let err = match bridge::start(&s, cfg.clone()).await {
        Ok(b) => {
            b.shutdown().await;
            panic!("a 10 Hz bridge flew a 20 Hz policy");
        }
        Err(e) => e.to_string(),
    };
    assert!(err.contains("control_hz 10") && err.contains("column_us=100000"), "{err}");
    assert!(ap.since(t0).iter().all(|(_, m)| !matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))));
    // The same bridge at 20 Hz accepts it.
    cfg.control_hz = 20.0;
    let b = bridge::start(&s, cfg).await.expect("a 20 Hz bridge flies the 20 Hz policy");
    b.shutdown().await;
    srv.shutdown().await;
    let _ = s.close().await;
}
