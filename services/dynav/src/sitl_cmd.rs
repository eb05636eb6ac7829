//! `dynav sitl` (virtual drones + bridges + a policy server, flying a benchmark scenario through
//! the whole flight stack) and the virtual drone of `dynav sim --virtual-drone`. Wiring only.
//! `dynav bridge` (the bridge alone, for a real drone) is `dynav_cli::bridge_cmd`, shared with
//! the thin `dynav-bridge` binary.

use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_cli::bridge_cmd::bridge_base;
use dynav_cli::signals::{stop_on_signals, Repeat};
use dynav_learner::sitl::{self, PolicySource, SitlConfig};
use dynav_proto::bus::{self, BusConfig};
use dynav_sim::scenario::Scenario;
use dynav_sim::service::format_episodes;
use dynav_sim::virtual_drone::{self, VirtualDroneConfig};
use std::path::PathBuf;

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
    /// TLS for a `tls/` --policy-endpoint (a router with access control: the certificate's CN
    /// is the simulator's identity there).
    #[command(flatten)]
    pub tls: dynav_cli::TlsArgs,
    #[command(flatten)]
    pub foxglove: dynav_cli::FoxgloveArgs,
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
        (Some(ep), _) => {
            PolicySource::Remote { endpoint: ep.clone(), name: args.policy.clone(), tls: args.tls.to_tls() }
        }
        (None, Some(p)) => PolicySource::Serve(p.clone()),
        (None, None) => {
            std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
            let p = tmp.join("dynav-default.onnx");
            std::fs::write(&p, crate::demo_cmd::DEFAULT_MODEL).with_context(|| format!("writing {}", p.display()))?;
            PolicySource::Serve(p)
        }
    };
    let mut cfg = SitlConfig {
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
            PolicySource::Remote { endpoint, name, .. } => format!("policy {name:?} on {endpoint}"),
        }
    );
    // --foxglove: a ground session carrying the forwarder, which both the virtual drones' and
    // the bridges' sessions reach because they connect to the policy endpoint.
    let ground = match args.foxglove.foxglove {
        Some(_) => {
            let ground = rt.block_on(sitl::Ground::open(&cfg.policy)).context("--foxglove")?;
            cfg.policy = ground.policy();
            Some(ground)
        }
        None => None,
    };
    let foxglove = match &ground {
        Some(g) => args.foxglove.serve_on(&g.session, "dynav sitl", &stop)?,
        None => None,
    };
    let result = rt.block_on(sitl::run(&cfg, &stop));
    drop(foxglove);
    if let Some(g) = ground {
        rt.block_on(g.close());
    }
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
pub fn run_virtual_drone(
    vc: VirtualDroneConfig,
    bus_cfg: BusConfig,
    foxglove: &dynav_cli::FoxgloveArgs,
    rt: tokio::runtime::Runtime,
) -> Result<()> {
    let scenario = vc.scenario;
    let session = rt.block_on(bus::open(&bus_cfg))?;
    let stop = stop_on_signals("finishing", Repeat::Ignore);
    let foxglove = foxglove.serve_on(&session, "dynav sim --virtual-drone", &stop)?;
    eprintln!(
        "dynav sim --virtual-drone: scenario {scenario}, MAVLink {} -> {}, lidar on livox/lidar, odometry on Odometry",
        vc.mavlink_listen, vc.mavlink_peer
    );
    let s = virtual_drone::run(&session, &vc, &stop);
    drop(foxglove);
    let s = s?;
    rt.block_on(async {
        let _ = session.close().await;
    });
    let rows: Vec<(u32, _)> = s.episodes.into_iter().map(|m| (0, m)).collect();
    out!("{}", format_episodes(&rows));
    outln!("setpoints received {}, offboard losses {}", s.setpoints, s.offboard_losses);
    Ok(())
}
