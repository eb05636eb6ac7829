//! `dynav sitl` (virtual drones + bridges + a policy server, flying a benchmark scenario through
//! the whole flight stack), `dynav bridge` (the bridge alone, for a real drone) and the virtual
//! drone of `dynav sim --virtual-drone`. Wiring only.

use crate::signals::{stop_on_signals, Repeat};
use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_bridge::bridge;
use dynav_bridge::config::BridgeConfig;
use dynav_bridge::ros::RosLayout;
use dynav_learner::eval::evaluate;
use dynav_policy::PolicyClient;
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::stop::Stop;
use dynav_sim::scenario::Scenario;
use dynav_sim::service::{aggregate, format_episodes};
use dynav_sim::virtual_drone::{self, VirtualDroneConfig};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// Fly a benchmark scenario through the whole flight stack: virtual drones (sim + MAVLink
/// autopilot + ROS 2 sensor topics), bridges, and a policy server.
#[derive(Args, Debug)]
pub struct SitlArgs {
    /// Benchmark scenario 1..5.
    #[arg(long, default_value = "1")]
    pub scenario: String,
    /// Episodes in all.
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Virtual drones (each with its bridge) flying at once.
    #[arg(long, default_value_t = 4)]
    pub drones: usize,
    /// Base of the seed set (the same seeds as `dynav eval --seed`).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// ONNX model to serve (default: the embedded trained policy).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Use the policy server at this Zenoh endpoint instead of starting one (e.g. across an
    /// impaired link); the policy name is then --policy.
    #[arg(long, value_name = "ENDPOINT")]
    pub policy_endpoint: Option<String>,
    /// Policy name when --policy-endpoint is given.
    #[arg(long, default_value = "dynav-default")]
    pub policy: String,
    /// Bridge config (TOML) the bridges start from (ids, keys and ports are set per drone).
    #[arg(long, value_name = "FILE")]
    pub bridge_config: Option<PathBuf>,
    /// Also evaluate the same policy directly on the same seeds and compare.
    #[arg(long)]
    pub compare: bool,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
}

/// Run the bridge for a real (or virtual) drone.
#[derive(Args, Debug)]
pub struct BridgeArgs {
    /// Bridge config (TOML); default: the embedded services/bridge/config/default.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Goal `x,y` in the world frame, e.g. `--goal 8,0` (else it waits for dynav/agent/{id}/goal).
    #[arg(long, value_name = "X,Y", value_parser = parse_xy, allow_hyphen_values = true)]
    pub goal: Option<[f32; 2]>,
    /// Request OFFBOARD and arming by itself once every input is fresh (overrides the config's
    /// `offboard.auto_engage`; off by default: an operator engages).
    #[arg(long)]
    pub auto_engage: bool,
    #[command(flatten)]
    pub zenoh: crate::ZenohArgs,
}

/// Parses `x,y` (two finite numbers, comma-separated) into a point.
///
/// # Errors
/// A message naming what is wrong.
pub fn parse_xy(text: &str) -> Result<[f32; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts[..] else {
        return Err(format!("expected two numbers x,y (e.g. 8,0), got {text:?}"));
    };
    let num = |v: &str| match v.parse::<f32>() {
        Ok(n) if n.is_finite() => Ok(n),
        _ => Err(format!("{v:?} is not a finite number")),
    };
    Ok([num(x)?, num(y)?])
}

fn bridge_base(path: &Option<PathBuf>) -> Result<BridgeConfig> {
    Ok(match path {
        Some(p) => {
            BridgeConfig::from_toml(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("loading {}", p.display()))?
        }
        None => BridgeConfig::from_toml(dynav_bridge::config::DEFAULT_TOML)?,
    })
}

/// `dynav bridge`.
pub fn run_bridge(args: BridgeArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let mut cfg = bridge_base(&args.config)?;
    if let Some(g) = args.goal {
        cfg.goal = Some(g);
    }
    if args.auto_engage {
        cfg.offboard.auto_engage = true;
    }
    cfg.validate()?;
    let stop = stop_on_signals("stopping", Repeat::Ignore);
    rt.block_on(async {
        let session = bus::open(&args.zenoh.to_bus()).await?;
        let b = bridge::start(&session, cfg).await?;
        eprintln!("dynav bridge running (Ctrl-C or SIGTERM stops)");
        stop.wait_async().await;
        let s = b.stats().clone();
        b.shutdown().await;
        let _ = session.close().await;
        outln!(
            "setpoints {}, policy answers {} ok / {} missed, failsafe engagements {}, scans {}",
            s.setpoints.load(Ordering::Relaxed),
            s.policy_ok.load(Ordering::Relaxed),
            s.policy_missed.load(Ordering::Relaxed),
            s.engagements.load(Ordering::Relaxed),
            s.scans.load(Ordering::Relaxed)
        );
        anyhow::Ok(())
    })
}

/// `dynav sitl`.
pub fn run_sitl(args: SitlArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let sim = crate::load_config(&args.sim_config)?;
    let scenario: Scenario = args.scenario.parse()?;
    if !matches!(scenario, Scenario::Benchmark(_)) {
        bail!("--scenario must be a benchmark scenario 1..5");
    }
    let drones = args.drones.clamp(1, args.episodes.max(1));
    let tmp = std::env::temp_dir().join(format!("dynav-sitl-{}", std::process::id()));
    let result = rt.block_on(sitl(&args, sim, scenario, drones, &tmp));
    let _ = std::fs::remove_dir_all(&tmp);
    result
}

async fn sitl(
    args: &SitlArgs,
    sim: dynav_sim::config::SimConfig,
    scenario: Scenario,
    drones: usize,
    tmp: &std::path::Path,
) -> Result<()> {
    let ground_port = bus::free_loopback_port()?;
    let ground = format!("tcp/127.0.0.1:{ground_port}");
    // The ground: a policy server, unless one is given.
    let (server_session, server, policy, policy_ep) = match &args.policy_endpoint {
        Some(ep) => (None, None, args.policy.clone(), ep.clone()),
        None => {
            let model = match &args.model {
                Some(p) => p.clone(),
                None => {
                    std::fs::create_dir_all(tmp)?;
                    let p = tmp.join("dynav-default.onnx");
                    std::fs::write(&p, crate::demo_cmd::DEFAULT_MODEL)?;
                    p
                }
            };
            dynav_policy::runtime::environment(None).context("loading ONNX Runtime")?;
            let name = dynav_policy::model::PolicyModel::from_file(&model, &Default::default())?.meta().name.clone();
            let s = bus::open(&BusConfig::peer(vec![ground.clone()], vec![])).await?;
            let srv = dynav_learner::local::start_server(&s, &name, &model).await?;
            (Some(s), Some(srv), name, ground.clone())
        }
    };
    // The drone side: virtual drones on one session, bridges on another, both reaching the
    // ground; the bridges also reach the drones' session (peers do not route for each other).
    let drone_port = bus::free_loopback_port()?;
    let drone_ep = format!("tcp/127.0.0.1:{drone_port}");
    let drone_session = bus::open(&BusConfig::peer(vec![drone_ep.clone()], vec![policy_ep.clone()])).await?;
    let bridge_session = bus::open(&BusConfig::peer(vec![], vec![policy_ep.clone(), drone_ep.clone()])).await?;
    let base = bridge_base(&args.bridge_config)?;
    eprintln!(
        "dynav sitl: {} episodes of scenario {} on {drones} virtual drones, each flown by a bridge \
         (MAVLink over UDP, ROS 2 topics over Zenoh) asking policy {policy:?} on {policy_ep}",
        args.episodes, scenario
    );
    let stop = stop_on_signals("finishing", Repeat::Ignore);
    let mut bridges = Vec::new();
    let mut handles = Vec::new();
    for k in 0..drones {
        let quota = args.episodes / drones + usize::from(k < args.episodes % drones);
        let (bport, vport) = (bus::free_loopback_udp_port()?, bus::free_loopback_udp_port()?);
        let mut bc = base.clone();
        bc.agent_id = k as u32;
        bc.policy = policy.clone();
        bc.goal = None;
        bc.ros.layout = RosLayout::Ros2dds { namespace: format!("uav{k}") };
        bc.mavlink.listen = format!("127.0.0.1:{bport}");
        bc.mavlink.peer = format!("127.0.0.1:{vport}");
        // The virtual drones have no operator: the bridges engage them once everything is fresh.
        bc.offboard.auto_engage = true;
        bc.a_max = sim.drone.a_max;
        bc.encoder = sim.encoder.clone();
        let signing = bc.mavlink.link()?.signing;
        bridges.push(bridge::start(&bridge_session, bc).await?);
        let mut vc = VirtualDroneConfig::new(sim.clone());
        vc.scenario = scenario;
        vc.seed = args.seed;
        vc.episodes = Some(quota as u64);
        vc.agent_id = k as u32;
        vc.points_key = format!("uav{k}/livox/lidar");
        vc.odom_key = format!("uav{k}/Odometry");
        vc.mavlink_listen = format!("127.0.0.1:{vport}");
        vc.mavlink_peer = std::net::SocketAddr::from(([127, 0, 0, 1], bport));
        vc.mavlink_signing = signing;
        let (session, stop) = (drone_session.clone(), stop.clone());
        handles.push(std::thread::spawn(move || virtual_drone::run(&session, &vc, &stop)));
    }
    let mut episodes = Vec::new();
    let (mut losses, mut final_speeds) = (0, Vec::new());
    for (k, h) in handles.into_iter().enumerate() {
        let s = tokio::task::spawn_blocking(move || h.join())
            .await?
            .map_err(|_| anyhow::anyhow!("virtual drone {k} panicked"))??;
        losses += s.offboard_losses;
        final_speeds.push(s.final_speed);
        episodes.extend(s.episodes.into_iter().map(|m| (k as u32, m)));
    }
    let mut engagements = 0;
    let mut missed = 0;
    let mut reasons: std::collections::BTreeMap<String, u64> = std::collections::BTreeMap::new();
    for b in bridges {
        for (_, t) in b.transitions() {
            if let (dynav_bridge::failsafe::Mode::Nominal, dynav_bridge::failsafe::Mode::Hover(r)) = (&t.from, &t.to) {
                *reasons.entry(r.to_string()).or_default() += 1;
            }
        }
        engagements += b.stats().engagements.load(Ordering::Relaxed);
        missed += b.stats().policy_missed.load(Ordering::Relaxed);
        b.shutdown().await;
    }
    out!("{}", format_episodes(&episodes));
    outln!(
        "bridge failsafe engagements {engagements} {reasons:?}, policy replies missed {missed}, offboard losses {losses}, final speeds {:?} m/s",
        final_speeds.iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>()
    );
    let through_bridge = aggregate(episodes.iter().map(|(_, m)| m));
    if args.compare {
        let client = PolicyClient::new(&bridge_session, &policy, Duration::from_secs(5))?;
        let (h, sim2) = (tokio::runtime::Handle::current(), Arc::new(sim.clone()));
        let (n, seed) = (args.episodes, args.seed);
        let flag = Stop::new();
        let direct = tokio::task::spawn_blocking(move || evaluate(&client, &h, sim2, scenario, n, drones, seed, &flag))
            .await??;
        if let Some((r, _)) = direct {
            outln!(
                "through the bridge: success {:.1}% ({} episodes); direct evaluation, same policy and seeds: {:.1}%; difference {:+.1} points",
                through_bridge.success_rate * 100.0,
                through_bridge.episodes,
                r.summary.success_rate * 100.0,
                (through_bridge.success_rate - r.summary.success_rate) * 100.0
            );
        }
    }
    let _ = bridge_session.close().await;
    let _ = drone_session.close().await;
    if let Some(srv) = server {
        srv.shutdown().await;
    }
    if let Some(s) = server_session {
        let _ = s.close().await;
    }
    Ok(())
}

/// The virtual drone's settings from `dynav sim --virtual-drone` arguments.
///
/// # Errors
/// If `mavlink_peer` is not an `ip:port`.
pub fn virtual_drone_config(
    sim: dynav_sim::config::SimConfig,
    scenario: Scenario,
    seed: u64,
    episodes: Option<u64>,
    mavlink_listen: String,
    mavlink_peer: &str,
) -> Result<VirtualDroneConfig> {
    let mut vc = VirtualDroneConfig::new(sim);
    vc.scenario = scenario;
    vc.seed = seed;
    vc.episodes = episodes;
    vc.mavlink_listen = mavlink_listen;
    vc.mavlink_peer = mavlink_peer.parse().with_context(|| format!("--mavlink-peer {mavlink_peer:?}"))?;
    Ok(vc)
}

/// `dynav sim --virtual-drone`.
pub fn run_virtual_drone(vc: VirtualDroneConfig, bus_cfg: BusConfig, rt: tokio::runtime::Runtime) -> Result<()> {
    let scenario = vc.scenario;
    let session = rt.block_on(bus::open(&bus_cfg))?;
    let stop = stop_on_signals("finishing", Repeat::Ignore);
    eprintln!(
        "dynav sim --virtual-drone: scenario {scenario}, MAVLink {} -> {}, lidar on livox/lidar, odometry on Odometry",
        vc.mavlink_listen, vc.mavlink_peer
    );
    let s = virtual_drone::run(&session, &vc, &stop)?;
    rt.block_on(async {
        let _ = session.close().await;
    });
    let rows: Vec<(u32, _)> = s.episodes.into_iter().map(|m| (0, m)).collect();
    out!("{}", format_episodes(&rows));
    outln!("setpoints received {}, offboard losses {}", s.setpoints, s.offboard_losses);
    Ok(())
}
