//! `dynav policy init`: a randomly initialised policy network, exported to the policy contract.

use anyhow::{bail, Context, Result};
use clap::Args;
use dynav_learner::{ExportMeta, NetConfig, PolicyNet, Preset};
use dynav_sim::config::SimConfig;
use std::path::PathBuf;

/// Write a randomly initialised model (ONNX, meeting `dynav policy contract`).
#[derive(Args, Debug)]
pub struct InitArgs {
    /// Network preset: paper, small or tiny.
    #[arg(long, default_value_t = dynav_learner::DEFAULT_PRESET.name().to_string())]
    pub preset: String,
    /// Network config (TOML, see dynav-learner's `config` docs) instead of --preset.
    #[arg(long, value_name = "FILE", conflicts_with = "preset")]
    pub net_config: Option<PathBuf>,
    /// Seed of the initial weights (the same seed gives the same file).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output ONNX file.
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    pub output: PathBuf,
    /// Policy name written to the model (`dynav serve --name` must match); default: the file stem.
    #[arg(long)]
    pub name: Option<String>,
    /// Model version.
    #[arg(long, default_value_t = 1)]
    pub version: u64,
    /// Simulator config (TOML) whose a_max and encoder the model is made for; default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// `dynav policy init`.
pub fn init(args: InitArgs, sim: &SimConfig) -> Result<()> {
    let net_cfg = match &args.net_config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            NetConfig::from_toml(&text).with_context(|| format!("loading {}", p.display()))?
        }
        None => NetConfig::preset(args.preset.parse::<Preset>()?),
    };
    let name = match &args.name {
        Some(n) => n.clone(),
        None => match args.output.file_stem().and_then(|s| s.to_str()) {
            Some(s) if !s.is_empty() => s.to_string(),
            _ => bail!("cannot take a policy name from {}: give --name", args.output.display()),
        },
    };
    let net = PolicyNet::new(&net_cfg, sim.drone.a_max, args.seed, &dynav_learner::cpu_device())?;
    let meta = ExportMeta { name: name.clone(), version: args.version, encoder: sim.encoder.clone() };
    dynav_learner::write_onnx(&net, &meta, &args.output)?;
    outln!(
        "wrote {}: policy {name:?} version {}, preset {}, {} parameters, a_max {} m/s^2, seed {}",
        args.output.display(),
        args.version,
        net_cfg.label(),
        net.parameter_count(),
        sim.drone.a_max,
        args.seed
    );
    Ok(())
}
