//! `dynav policy init` and `dynav policy export`: a randomly initialised policy network, or a
//! training checkpoint, exported to the policy contract.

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
    let meta = ExportMeta::for_sim(name.clone(), args.version, sim);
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

/// `dynav policy export`: a training checkpoint as an ONNX model.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// A training run's checkpoint (`RUN_DIR/checkpoint.bin`).
    #[arg(long, value_name = "FILE")]
    pub checkpoint: PathBuf,
    /// Output ONNX file (written through a temporary file and a rename).
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    pub output: PathBuf,
    /// Policy name written to the model (`dynav serve --name` must match); default: the run's
    /// `[run] policy`.
    #[arg(long)]
    pub name: Option<String>,
    /// Model version; default: the checkpoint's policy version. A server watching the file
    /// swaps only to a newer one: promoting a model over another needs a higher version.
    #[arg(long)]
    pub version: Option<u64>,
    /// Simulator config (TOML) the run trained with (its `a_max` and encoder are the model's);
    /// default: the `sim.toml` beside the checkpoint, where `dynav train` keeps it.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
}

/// `dynav policy export`.
pub fn export(args: ExportArgs) -> Result<()> {
    let sim_path = match &args.sim_config {
        Some(p) => p.clone(),
        None => match args.checkpoint.parent().map(|d| d.join("sim.toml")).filter(|p| p.is_file()) {
            Some(p) => p,
            // The checkpoint holds neither a_max nor the encoder: a guess would export another model.
            None => bail!(
                "no sim.toml beside {}: give the run's simulator config with --sim-config",
                args.checkpoint.display()
            ),
        },
    };
    let sim = crate::load_config(&Some(sim_path.clone()))?;
    let bytes = dynav_learner::learner::checkpoint_onnx(&args.checkpoint, &sim, args.name.as_deref(), args.version)
        .with_context(|| format!("exporting {}", args.checkpoint.display()))?;
    let meta = dynav_policy::model::PolicyModel::from_bytes(&bytes, &Default::default())
        .context("the exported model does not meet the policy contract")?
        .meta()
        .clone();
    dynav_learner::write_model_file(&args.output, &bytes)?;
    outln!(
        "wrote {}: policy {:?} version {}, preset {}, from {} with {}",
        args.output.display(),
        meta.name,
        meta.version,
        meta.preset,
        args.checkpoint.display(),
        sim_path.display()
    );
    Ok(())
}

/// One network variant `dynav bench probe` compares (on top of a preset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeVariant {
    /// `[net] map_input`.
    pub map_input: dynav_learner::config::MapInput,
    /// `[net] sector_padding`.
    pub sector_padding: dynav_learner::config::SectorPadding,
    /// `[net] map_skip`.
    pub map_skip: usize,
    /// `[net] frame`.
    pub frame: dynav_learner::config::Frame,
    /// `[net] pool`.
    pub pool: dynav_learner::config::Pool,
    /// `[net] range_rate` as `(lag, neighbours, surface)`, with the sim config's column period and
    /// `d_max`.
    pub range_rate: Option<(usize, usize, usize)>,
}

/// Every probe variant, in the table's order (`dynav bench probe --frame goal` keeps the
/// goal-frame ones).
pub fn probe_variants() -> Vec<ProbeVariant> {
    use dynav_learner::config::{Frame, MapInput, Pool, SectorPadding};
    let v = |map_input, sector_padding, map_skip, frame, pool, range_rate| ProbeVariant {
        map_input,
        sector_padding,
        map_skip,
        frame,
        pool,
        range_rate,
    };
    vec![
        v(MapInput::Distance, SectorPadding::Zeros, 0, Frame::World, Pool::Both, None),
        v(MapInput::Proximity, SectorPadding::Zeros, 0, Frame::World, Pool::Both, None),
        v(MapInput::Proximity, SectorPadding::Circular, 0, Frame::World, Pool::Both, None),
        v(MapInput::Proximity, SectorPadding::Zeros, 4, Frame::World, Pool::Both, None),
        v(MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both, None),
        v(MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both, Some((3, 0, 0))),
        v(MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both, Some((1, 1, 0))),
        v(MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both, Some((1, 0, 2))),
        v(MapInput::Proximity, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both, None),
        v(MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Time, None),
        v(MapInput::Proximity, SectorPadding::Zeros, 0, Frame::Goal, Pool::Time, None),
    ]
}

/// What `dynav bench probe` runs.
#[derive(Debug, Clone)]
pub struct ProbeRun<'a> {
    /// Network presets.
    pub presets: &'a [Preset],
    /// Network variants, each on every preset.
    pub variants: &'a [ProbeVariant],
    /// Training observations (the held-out set is a quarter of it, from other seeds).
    pub samples: usize,
    /// Passes over the training observations.
    pub epochs: usize,
    /// Benchmark scenario the observations come from.
    pub scenario: u8,
    /// The probes trained; the others print "-".
    pub probes: &'a [dynav_learner::probe::Probe],
    /// Score only the hand-written readers (no network is trained).
    pub hand_only: bool,
}

/// `dynav bench probe`: records observations, scores the hand-written radial-speed readers,
/// then trains and scores each network variant on the four probes (nearest obstacle, blocked
/// path, time to contact, obstacle velocity).
pub fn probe(sim: &SimConfig, run: &ProbeRun<'_>) -> Result<()> {
    let ProbeRun { presets, variants, samples, epochs, scenario, probes, hand_only } = *run;
    use dynav_learner::probe::{self, Probe};
    if !(1..=5).contains(&scenario) {
        bail!("--scenario {scenario}: expected a benchmark scenario 1..5");
    }
    let rate = |(lag, neighbours, surface): (usize, usize, usize)| dynav_learner::config::RangeRate {
        lag,
        column_s: 1.0 / sim.timing.control_hz,
        d_max: sim.encoder.d_max,
        neighbours,
        surface,
    };
    let sim = std::sync::Arc::new(sim.clone());
    let sc = dynav_sim::scenario::Scenario::Benchmark(scenario);
    // --hand-only scores the held-out observations alone: no training set.
    let samples = if hand_only { 0 } else { samples };
    eprintln!("probe: recording {samples} + {} observations of scenario {scenario} ...", (run.samples / 4).max(1));
    let train = probe::record(&sim, sc, samples, 1)?;
    let test = probe::record(&sim, sc, (run.samples / 4).max(1), 7_777)?;
    let share = |v: &[f32]| v.iter().filter(|&&b| b > 0.5).count() as f32 / test.len().max(1) as f32 * 100.0;
    let moving = (0..test.len()).filter(|&i| test.obstacle_vel[2 * i].hypot(test.obstacle_vel[2 * i + 1]) > 0.1).count()
        as f32
        / test.len().max(1) as f32
        * 100.0;
    let sets = if hand_only {
        format!("{} held-out observations of scenario {scenario} (the hand-written readers only)", test.len())
    } else {
        format!(
            "{} training / {} held-out observations of scenario {scenario}, {epochs} epochs",
            train.len(),
            test.len()
        )
    };
    outln!(
        "probe: {sets}; of the held-out ones {:.0} % blocked within {} m, {:.0} % with an obstacle within d_max, \
         {moving:.0} % with a moving one nearest",
        share(&test.blocked),
        probe::BLOCKED_RANGE_M,
        share(&test.obstacle_near),
    );
    for (lag, nb) in [(1, 0), (1, 1), (probe::HAND_LAG, 0), (probe::HAND_LAG, 1), (6, 1)] {
        let h = probe::hand_radial_error(&test, lag, nb, rate((1, 0, 0)).d_max, rate((1, 0, 0)).column_s);
        outln!(
            "hand-written reader (the range-rate channel at lag {lag}, {nb} neighbour(s), in the nearest sector): the moving ones' \
             radial speed within {:.2} m/s (answering 0: {:.2} m/s), {:.0} % of them within 0.5 m/s; static ones read \
             {:.2} m/s",
            h.mae_ms,
            h.zero_ms,
            h.within_half * 100.0,
            h.static_mae_ms
        );
    }
    let (d_max, column_s) = (rate((1, 0, 0)).d_max, rate((1, 0, 0)).column_s);
    outln!(
        "hand-written reader following the nearest surface (the least-squares slope of the nearest range among the \
         nearest sector +- w over the newest K columns, the drone's velocity and bearing at the fit's mean age added back): \
         the moving ones' radial speed error / share within 0.5 m/s / static ones' reading, m/s"
    );
    let ks = [2usize, 3, 5, 8, 12];
    outln!("w \\ K  {}", ks.map(|k| format!("{k:<20}")).join(""));
    for w in [0usize, 1, 2] {
        let cells = ks.map(|k| {
            let h = probe::hand_reader_error(&test, |m, st| probe::hand_radial_fit(m, st, d_max, column_s, k, w));
            format!("{:<20}", format!("{:.2} / {:.0} % / {:.2}", h.mae_ms, h.within_half * 100.0, h.static_mae_ms))
        });
        outln!("{w:<7}{}", cells.join(""));
    }
    if hand_only {
        return Ok(());
    }
    outln!(
        "errors (the mean's or majority's in brackets): range MAE, bearing error, blocked accuracy, time-to-contact MAE \
         (capped at {} s), nearest obstacle's velocity error (all; moving ones, against answering 0) and its radial \
         speed's error (moving ones, against answering 0)",
        probe::CONTACT_HORIZON_S
    );
    outln!(
        "preset  map_input  sectors   skip  frame  pool  rate (lag/nb)   range (mean)     bearing   blocked (majority)  contact (mean)   velocity (mean)    moving (zero)      radial (zero)      samples/s"
    );
    for &p in presets {
        for v in variants {
            let cfg = NetConfig {
                map_input: v.map_input,
                sector_padding: v.sector_padding,
                map_skip: v.map_skip,
                frame: v.frame,
                pool: v.pool,
                range_rate: v.range_rate.map(rate),
                ..NetConfig::preset(p)
            };
            eprintln!("probe: {p} {v:?} ...");
            let score = |probe: Probe| -> Result<Option<probe::ProbeScore>> {
                Ok(if probes.contains(&probe) {
                    Some(probe::run(&cfg, probe, &train, &test, epochs, 5)?)
                } else {
                    None
                })
            };
            let (a, b, c, d) =
                (score(Probe::Nearest)?, score(Probe::Blocked)?, score(Probe::Contact)?, score(Probe::Velocity)?);
            // Each probe's cells, and "-" padded to their width where it was skipped.
            let cells = |score: Option<probe::ProbeScore>, fmt: &dyn Fn(&probe::ProbeScore) -> String| match score {
                Some(s) => fmt(&s),
                None => format!("{:<w$}", "-", w = fmt(&probe::ProbeScore::default()).len()),
            };
            let nearest = cells(a, &|a| {
                format!("{:>4.2} ({:>4.2}) m  {:>5.1} deg", a.range_mae_m, a.range_mae_baseline_m, a.bearing_error_deg)
            });
            let blocked =
                cells(b, &|b| format!("{:>5.1} ({:>4.1}) %", b.blocked_accuracy * 100.0, b.blocked_baseline * 100.0));
            let contact = cells(c, &|c| format!("{:>4.2} ({:>4.2}) s", c.contact_mae_s, c.contact_mae_baseline_s));
            let velocity = cells(d, &|d| {
                format!(
                    "{:>4.2} ({:>4.2}) m/s  {:>4.2} ({:>4.2}) m/s  {:>4.2} ({:>4.2}) m/s",
                    d.velocity_error_ms,
                    d.velocity_error_baseline_ms,
                    d.velocity_error_moving_ms,
                    d.moving_speed_ms,
                    d.radial_error_moving_ms,
                    d.moving_radial_ms
                )
            });
            let rates: Vec<f32> = [a, b, c, d].iter().flatten().map(|s| s.samples_per_s).collect();
            let lower = |x: String| x.to_lowercase();
            outln!(
                "{:<6}  {:<9}  {:<8}  {:>4}  {:<5}  {:<4}  {:<13}  {nearest}  {blocked}   {contact}  {velocity}  {:>7.0}",
                p.name(),
                lower(format!("{:?}", v.map_input)),
                lower(format!("{:?}", v.sector_padding)),
                v.map_skip,
                lower(format!("{:?}", v.frame)),
                lower(format!("{:?}", v.pool)),
                v.range_rate.map_or("no".to_string(), |(lag, nb, sf)| {
                    if sf > 0 { format!("{lag}/surface {sf}") } else { format!("{lag}/{nb}") }
                }),
                rates.iter().sum::<f32>() / rates.len().max(1) as f32
            );
        }
    }
    Ok(())
}
