//! `dynav sitl` (virtual drones + bridges + a policy server, flying a benchmark scenario through
//! the whole flight stack), `dynav bridge` (the bridge alone, for a real drone) and the virtual
//! drone of `dynav sim --virtual-drone`. Wiring only.

use crate::signals::{stop_on_signals, Repeat};
use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_bridge::bridge;
use dynav_bridge::config::BridgeConfig;
use dynav_learner::sitl::{self, PolicySource, SitlConfig};
use dynav_proto::bus::{self, BusConfig};
use dynav_sim::scenario::Scenario;
use dynav_sim::service::format_episodes;
use dynav_sim::virtual_drone::{self, VirtualDroneConfig};
use std::path::PathBuf;
use std::sync::atomic::Ordering;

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
    let tmp = std::env::temp_dir().join(format!("dynav-sitl-{}", std::process::id()));
    let policy = match (&args.policy_endpoint, &args.model) {
        (Some(ep), _) => PolicySource::Remote { endpoint: ep.clone(), name: args.policy.clone() },
        (None, Some(p)) => PolicySource::Serve(p.clone()),
        (None, None) => {
            std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
            let p = tmp.join("dynav-default.onnx");
            std::fs::write(&p, crate::demo_cmd::DEFAULT_MODEL).with_context(|| format!("writing {}", p.display()))?;
            PolicySource::Serve(p)
        }
    };
    let cfg = SitlConfig {
        sim,
        scenario,
        episodes: args.episodes,
        drones: args.drones,
        seed: args.seed,
        policy,
        bridge: bridge_base(&args.bridge_config)?,
        compare: args.compare,
    };
    let stop = stop_on_signals("finishing", Repeat::Ignore);
    eprintln!(
        "dynav sitl: {} episodes of scenario {scenario} on {} virtual drones, each flown by a bridge \
         (MAVLink over UDP, ROS 2 topics over Zenoh) asking {}",
        cfg.episodes,
        cfg.drones.clamp(1, cfg.episodes.max(1)),
        match &cfg.policy {
            PolicySource::Serve(p) => format!("a policy server of {}", p.display()),
            PolicySource::Remote { endpoint, name } => format!("policy {name:?} on {endpoint}"),
        }
    );
    let result = rt.block_on(sitl::run(&cfg, &stop));
    let _ = std::fs::remove_dir_all(&tmp);
    let s = result?;
    out!("{}", format_episodes(&s.episodes));
    outln!(
        "bridge failsafe engagements {} {:?}, policy replies missed {}, offboard losses {}, final speeds {:?} m/s",
        s.failsafe_engagements,
        s.hover_reasons,
        s.policy_missed,
        s.offboard_losses,
        s.final_speeds.iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>()
    );
    if let Some(d) = &s.direct {
        outln!(
            "through the bridge: success {:.1}% ({} episodes); direct evaluation, same policy and seeds: {:.1}%; difference {:+.1} points",
            s.through_bridge.success_rate * 100.0,
            s.through_bridge.episodes,
            d.summary.success_rate * 100.0,
            (s.through_bridge.success_rate - d.summary.success_rate) * 100.0
        );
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
