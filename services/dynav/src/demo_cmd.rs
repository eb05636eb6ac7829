//! `dynav demo`: the trained default policy (embedded in the binary, or `--model`) served by a
//! policy server in this process, flying simulated agents on benchmark scenario 1, every message
//! over Zenoh on loopback.

use anyhow::{Context, Result};
use clap::Args;
use dynav_policy::server::{self, ModelSource, ServerConfig};
use dynav_proto::bus::{self, BusConfig};
use std::path::PathBuf;

/// The default policy, trained by `dynav train` (models/dynav-default/: config, seed, steps,
/// learning curve beside it).
pub const DEFAULT_MODEL: &[u8] = include_bytes!("../../../models/dynav-default/policy.onnx");

/// Run the demo: simulated agents on benchmark scenario 1, flown by the trained policy.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Simulated agents.
    #[arg(long, default_value_t = 4)]
    pub agents: u32,
    /// Episodes in all.
    #[arg(long, default_value_t = 8)]
    pub episodes: u64,
    /// Speed relative to real time (0 = as fast as possible).
    #[arg(long, default_value_t = 0.0)]
    pub rate: f64,
    /// Seed of the scenarios.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// ONNX model to fly instead of the embedded default policy.
    #[arg(long, value_name = "FILE", conflicts_with = "goal_seeker")]
    pub model: Option<PathBuf>,
    /// Fly the straight-to-goal controller instead of a policy (a baseline).
    #[arg(long)]
    pub goal_seeker: bool,
}

/// `dynav demo`.
pub fn run(args: DemoArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let tmp = std::env::temp_dir().join(format!("dynav-demo-{}", std::process::id()));
    let result = rt.block_on(demo(&args, &tmp));
    let _ = std::fs::remove_dir_all(&tmp);
    result
}

async fn demo(args: &DemoArgs, tmp: &std::path::Path) -> Result<()> {
    let peer = BusConfig::peer(vec![], vec![]);
    if args.goal_seeker {
        eprintln!(
            "dynav demo: {} agents on benchmark scenario 1 (10 dynamic + 10 static obstacles), straight-to-goal controller, \
             Zenoh peer on loopback; {} episodes",
            args.agents, args.episodes
        );
        let summary = dynav_sim::service::demo(peer, args.agents, args.episodes, args.seed, args.rate, None).await?;
        out!("{}", summary.format_table());
        return Ok(());
    }
    let model = match &args.model {
        Some(p) => p.clone(),
        None => {
            std::fs::create_dir_all(tmp).with_context(|| format!("creating {}", tmp.display()))?;
            let p = tmp.join("dynav-default.onnx");
            std::fs::write(&p, DEFAULT_MODEL).with_context(|| format!("writing {}", p.display()))?;
            p
        }
    };
    dynav_policy::runtime::environment(None).context("loading ONNX Runtime")?;
    let meta = dynav_policy::model::PolicyModel::from_file(&model, &Default::default())
        .with_context(|| format!("loading {}", model.display()))?
        .meta()
        .clone();
    let port = bus::free_loopback_port().context("no free loopback port")?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let server_session = bus::open(&BusConfig::peer(vec![endpoint.clone()], vec![])).await?;
    let mut cfg = ServerConfig::new(vec![ModelSource { name: meta.name.clone(), path: model.clone() }]);
    cfg.watch = None;
    let srv = server::start(&server_session, cfg).await?;
    eprintln!(
        "dynav demo: {} agents on benchmark scenario 1 (10 dynamic + 10 static obstacles), flown by policy {:?} \
         version {} ({} preset{}) served over Zenoh on {endpoint}; {} episodes",
        args.agents,
        meta.name,
        meta.version,
        meta.preset,
        if args.model.is_none() { ", embedded default" } else { "" },
        args.episodes
    );
    let sim_bus = BusConfig { connect: vec![endpoint], ..peer };
    let summary =
        dynav_sim::service::demo(sim_bus, args.agents, args.episodes, args.seed, args.rate, Some(meta.name.clone()))
            .await;
    srv.shutdown().await;
    let _ = server_session.close().await;
    let summary = summary?;
    out!("{}", summary.format_table());
    if summary.policy_failures > 0 {
        anyhow::bail!("{} policy queries failed or timed out", summary.policy_failures);
    }
    Ok(())
}
