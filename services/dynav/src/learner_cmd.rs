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

/// `dynav bench probe`: records observations, then trains and scores each network variant on
/// the nearest-obstacle and blocked-path probes.
/// The network variants `dynav bench probe` compares: map input, sector padding, map skip, frame
/// and pool (`dynav bench probe --frame goal` keeps the goal-frame ones).
pub type ProbeVariant = (
    dynav_learner::config::MapInput,
    dynav_learner::config::SectorPadding,
    usize,
    dynav_learner::config::Frame,
    dynav_learner::config::Pool,
);

/// Every probe variant, in the table's order.
pub fn probe_variants() -> Vec<ProbeVariant> {
    use dynav_learner::config::{Frame, MapInput, Pool, SectorPadding};
    vec![
        (MapInput::Distance, SectorPadding::Zeros, 0, Frame::World, Pool::Both),
        (MapInput::Proximity, SectorPadding::Zeros, 0, Frame::World, Pool::Both),
        (MapInput::Proximity, SectorPadding::Circular, 0, Frame::World, Pool::Both),
        (MapInput::Proximity, SectorPadding::Zeros, 4, Frame::World, Pool::Both),
        (MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both),
        (MapInput::Proximity, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both),
        (MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Time),
        (MapInput::Proximity, SectorPadding::Zeros, 0, Frame::Goal, Pool::Time),
    ]
}

pub fn probe(
    sim: &SimConfig,
    presets: &[Preset],
    variants: &[ProbeVariant],
    samples: usize,
    epochs: usize,
    scenario: u8,
) -> Result<()> {
    use dynav_learner::probe::{self, Probe};
    if !(1..=5).contains(&scenario) {
        bail!("--scenario {scenario}: expected a benchmark scenario 1..5");
    }
    let sim = std::sync::Arc::new(sim.clone());
    let sc = dynav_sim::scenario::Scenario::Benchmark(scenario);
    eprintln!("probe: recording {samples} + {} observations of scenario {scenario} ...", samples / 4);
    let train = probe::record(&sim, sc, samples, 1)?;
    let test = probe::record(&sim, sc, (samples / 4).max(1), 7_777)?;
    let blocked = test.blocked.iter().filter(|&&b| b > 0.5).count() as f32 / test.len().max(1) as f32;
    outln!(
        "probe: {} training / {} held-out observations of scenario {scenario}, {epochs} epochs; {:.0} % of held-out ones blocked within {} m",
        train.len(),
        test.len(),
        blocked * 100.0,
        probe::BLOCKED_RANGE_M
    );
    outln!(
        "preset  map_input  sectors   skip  frame  pool  range MAE (mean-guess)  bearing err  blocked acc (majority)  samples/s"
    );
    for &p in presets {
        for &(mi, sp, skip, frame, pool) in variants {
            let cfg =
                NetConfig { map_input: mi, sector_padding: sp, map_skip: skip, frame, pool, ..NetConfig::preset(p) };
            eprintln!("probe: {p} {mi:?} {sp:?} skip {skip} {frame:?} {pool:?} ...");
            let a = probe::run(&cfg, Probe::Nearest, &train, &test, epochs, 5)?;
            let b = probe::run(&cfg, Probe::Blocked, &train, &test, epochs, 5)?;
            outln!(
                "{:<6}  {:<9}  {:<8}  {:>4}  {:<5}  {:<4}  {:>5.2} m ({:>4.2} m)        {:>6.1} deg  {:>6.1} % ({:>4.1} %)        {:>7.0}",
                p.name(),
                format!("{mi:?}").to_lowercase(),
                format!("{sp:?}").to_lowercase(),
                skip,
                format!("{frame:?}").to_lowercase(),
                format!("{pool:?}").to_lowercase(),
                a.range_mae_m,
                a.range_mae_baseline_m,
                a.bearing_error_deg,
                b.blocked_accuracy * 100.0,
                b.blocked_baseline * 100.0,
                (a.samples_per_s + b.samples_per_s) / 2.0
            );
        }
    }
    Ok(())
}
