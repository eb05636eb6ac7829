//! The flight stack across an impaired link (a user-space stand-in for Wi-Fi, see
//! `dynav_tests::netem`): the policy server on the "ground" side, the bridge and the virtual drone
//! on the "drone" side, every policy query crossing the proxy.
//!
//! * The link is cut for 2 s mid-flight: the bridge misses its policy deadline, brakes, and the
//!   drone ends the cut hovering — not crashed — and flies on when the link returns.
//! * `netem_table` (ignored; run with `--ignored --nocapture`) flies benchmark scenario 1 under
//!   delays of 0/20/50/100 ms with jitter and losses of 0/5/20 % and prints success rate and
//!   failsafe engagements per setting.

use dynav_bridge::config::BridgeConfig;
use dynav_bridge::failsafe::{Mode, Reason};
use dynav_bridge::ros::RosLayout;
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::cdr;
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::scenario::Scenario;
use dynav_sim::virtual_drone::{self, VirtualDroneConfig, VirtualDroneSummary};
use dynav_tests::netem::{ImpairedLink, Impairment};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct Stack {
    link: ImpairedLink,
    ground: zenoh::Session,
    drone: zenoh::Session,
    server: dynav_policy::server::Server,
}

async fn stack(imp: Impairment) -> Stack {
    let model = dynav_tests::workspace_root().join("models/dynav-default/policy.onnx");
    let gport = bus::free_loopback_port().expect("port");
    let ground = bus::open(&BusConfig::peer(vec![format!("tcp/127.0.0.1:{gport}")], vec![])).await.expect("ground");
    let server = dynav_eval::serve_model(&ground, "dynav-default", &model).await.expect("server");
    let link = ImpairedLink::start(([127, 0, 0, 1], gport).into(), imp).await;
    let drone =
        bus::open(&BusConfig::peer(vec![], vec![format!("tcp/127.0.0.1:{}", link.port)])).await.expect("drone side");
    Stack { link, ground, drone, server }
}

/// Starts a bridge and a virtual drone (agent `k`) on the drone side.
async fn pair(
    s: &Stack,
    k: u32,
    vc: VirtualDroneConfig,
    stop: Stop,
) -> (dynav_bridge::bridge::Bridge, std::thread::JoinHandle<Result<VirtualDroneSummary, dynav_sim::SimError>>) {
    let (bport, vport) =
        (bus::free_loopback_udp_port().expect("udp port"), bus::free_loopback_udp_port().expect("udp port"));
    let mut bc = BridgeConfig { agent_id: k, ..BridgeConfig::default() };
    bc.ros.layout = RosLayout::Ros2dds { namespace: format!("uav{k}") };
    bc.mavlink.listen = format!("127.0.0.1:{bport}");
    bc.mavlink.peer = format!("127.0.0.1:{vport}");
    bc.offboard.auto_engage = true;
    let bridge = dynav_bridge::bridge::start(&s.drone, bc).await.expect("bridge");
    let mut vc = vc;
    vc.agent_id = k;
    vc.points_key = format!("uav{k}/livox/lidar");
    vc.odom_key = format!("uav{k}/Odometry");
    vc.mavlink_listen = format!("127.0.0.1:{vport}");
    vc.mavlink_peer = ([127, 0, 0, 1], bport).into();
    let session = s.drone.clone();
    let h = std::thread::spawn(move || virtual_drone::run(&session, &vc, &stop));
    (bridge, h)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_two_second_link_cut_mid_flight_ends_hovering_not_crashed() {
    let s = stack(Impairment::default()).await;
    // An open arena without dynamic obstacles: what could hit a hovering drone is not the point.
    let mut sim = SimConfig::default();
    sim.arena.dynamic_count = 0;
    sim.arena.static_count = [1, 1];
    sim.arena.side = [20.0, 20.0];
    let mut vc = VirtualDroneConfig::new(sim);
    vc.scenario = Scenario::Training;
    vc.seed = 7;
    vc.episodes = Some(1);
    let stop = Stop::new();
    let (bridge, vd) = pair(&s, 0, vc, stop.clone()).await;
    let speed = Arc::new(Mutex::new((0.0f32, Instant::now())));
    let sp = speed.clone();
    let _odom = s
        .drone
        .declare_subscriber("uav0/Odometry")
        .callback(move |smp| {
            if let Ok(o) = cdr::decode::<Odometry>(&smp.payload().to_bytes()) {
                let v = o.twist.twist.linear;
                if let Ok(mut g) = sp.lock() {
                    *g = (((v.x * v.x + v.y * v.y) as f32).sqrt(), Instant::now());
                }
            }
        })
        .await
        .expect("odometry subscriber");
    // Wait for nominal flight at speed.
    let t = Instant::now();
    loop {
        let v = speed.lock().expect("speed").0;
        let nominal = bridge.transitions().iter().any(|(_, tr)| tr.to == Mode::Nominal);
        if nominal && v > 1.5 {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "never flew: speed {v}, transitions {:?}", bridge.transitions());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let before = speed.lock().expect("speed").0;
    let cut_at = Instant::now();
    s.link.cut_for(Duration::from_secs(2));
    tokio::time::sleep(Duration::from_millis(1950)).await;
    let (at_end, stamp) = *speed.lock().expect("speed");
    assert!(stamp.elapsed() < Duration::from_millis(200), "odometry kept flowing on the drone side");
    let tr = bridge.transitions();
    let engaged = tr.iter().find(|(at, t)| *at >= cut_at && t.to == Mode::Hover(Reason::PolicyDeadline));
    let (at, _) = engaged.unwrap_or_else(|| panic!("no deadline failsafe during the cut: {tr:?}"));
    assert!(at.duration_since(cut_at) < Duration::from_millis(400), "failsafe after {:?}", at.duration_since(cut_at));
    assert!(at_end < 0.5, "still moving at {at_end:.2} m/s (from {before:.2}) at the end of the cut");
    // The link returns: nominal flight resumes, and the episode ends without a collision.
    let t = Instant::now();
    while !bridge.transitions().iter().any(|(a, t)| *a > cut_at + Duration::from_secs(2) && t.to == Mode::Nominal) {
        assert!(t.elapsed() < Duration::from_secs(10), "nominal flight did not resume");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let summary = tokio::task::spawn_blocking(move || vd.join()).await.expect("join").expect("vd thread").expect("vd");
    assert_eq!(summary.episodes.len(), 1);
    let m = &summary.episodes[0];
    assert_ne!(m.outcome, dynav_sim::env::Outcome::Collision, "{m:?}");
    stop.stop();
    bridge.shutdown().await;
    s.server.shutdown().await;
    let _ = s.drone.close().await;
    let _ = s.ground.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement (minutes): cargo test --release -p dynav-tests --test bridge_link -- --ignored --nocapture"]
async fn netem_table() {
    let episodes: usize = std::env::var("DYNAV_NETEM_EPISODES").ok().and_then(|v| v.parse().ok()).unwrap_or(12);
    let drones = 4u32;
    println!("| delay ms | jitter ms | loss % | episodes | success % | failsafe engagements | policy replies missed |");
    println!("|---|---|---|---|---|---|---|");
    for (delay, jitter, loss) in [(0, 0, 0.0), (20, 5, 0.0), (50, 10, 0.0), (100, 20, 0.0), (20, 5, 0.05), (20, 5, 0.2)]
    {
        let imp = Impairment {
            delay: Duration::from_millis(delay),
            jitter: Duration::from_millis(jitter),
            loss,
            ..Impairment::default()
        };
        let s = stack(imp).await;
        let stop = Stop::new();
        let mut pairs = Vec::new();
        for k in 0..drones {
            let mut vc = VirtualDroneConfig::new(SimConfig::default());
            vc.scenario = Scenario::Benchmark(1);
            vc.seed = 1000;
            let k_eps = episodes / drones as usize + usize::from((k as usize) < episodes % drones as usize);
            vc.episodes = Some(k_eps as u64);
            pairs.push(pair(&s, k, vc, stop.clone()).await);
        }
        let (mut ok, mut n, mut eng, mut missed) = (0, 0, 0, 0);
        for (b, h) in pairs {
            let sum = tokio::task::spawn_blocking(move || h.join()).await.expect("join").expect("thread").expect("vd");
            n += sum.episodes.len();
            ok += sum.episodes.iter().filter(|m| m.outcome == dynav_sim::env::Outcome::Success).count();
            eng += b
                .transitions()
                .iter()
                .filter(|(_, t)| {
                    t.from == Mode::Nominal
                        && matches!(t.to, Mode::Hover(Reason::PolicyDeadline | Reason::PolicyError(_)))
                })
                .count();
            missed += b.stats().policy_missed.load(Ordering::Relaxed);
            b.shutdown().await;
        }
        println!(
            "| {delay} | {jitter} | {:.0} | {n} | {:.1} | {eng} | {missed} |",
            loss * 100.0,
            100.0 * ok as f64 / n.max(1) as f64
        );
        stop.stop();
        s.server.shutdown().await;
        let _ = s.drone.close().await;
        let _ = s.ground.close().await;
    }
}
