//! `dynav train` (learner + policy server + rollout workers in one process, over Zenoh on
//! loopback), `dynav train learner|worker` (the same parts as separate processes or hosts),
//! `dynav train plot`, and `dynav eval`. Wiring only: the logic is dynav-learner's.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use dynav_cli::signals::{stop_on_signals, Repeat};
use dynav_eval::plot::Trace;
use dynav_eval::serve_model;
use dynav_eval::{evaluate_model_file, evaluate_pilot, EvalSet, Evaluation, Progress, ScenarioResult};
use dynav_learner::learner::{Learner, LearnerOptions, RunDir};
use dynav_learner::local::run_local;
use dynav_learner::train::TrainConfig;
use dynav_learner::worker::{run_worker, WorkerSpec};
use dynav_proto::bus;
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::planner::Pilot;
use dynav_sim::scenario::Scenario;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Train a policy with PPO.
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct TrainArgs {
    #[command(subcommand)]
    pub part: Option<TrainPart>,
    #[command(flatten)]
    pub run: RunArgs,
    /// Rollout workers in this process (default: [workers] count of the config).
    #[arg(long)]
    pub workers: Option<usize>,
    /// The learner's Prometheus metrics and health (`dynav_learner_*`).
    #[command(flatten)]
    pub metrics: dynav_cli::MetricsArgs,
}

/// The parts of a distributed run.
#[derive(Subcommand, Debug)]
pub enum TrainPart {
    /// The learner (and, unless --no-serve, the policy server) of a run whose workers run elsewhere.
    Learner(LearnerArgs),
    /// One rollout worker, connected to a learner's bus.
    Worker(WorkerArgs),
    /// DAgger from a hand-written pilot into the network ([distill] of the config): writes a
    /// checkpoint.bin that a PPO run starts from with --init-from.
    Distill(DistillArgs),
    /// The Double-DQN baseline ([dqn] of the config, [net] head = "q"): replay buffer, target
    /// network, double-Q targets; writes policy.onnx (the greedy policy) like a PPO run.
    Dqn(DqnArgs),
    /// Draw a run's learning curve (curve.svg) from its log.jsonl.
    Plot {
        /// The run directory.
        #[arg(long, default_value = "runs/default")]
        run_dir: PathBuf,
    },
}

/// What a run is: config, directory, resume, budget.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Training config (TOML); default: the embedded services/learner/config/train.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
    /// Run directory (config, checkpoint, policy.onnx, log.jsonl, curve.svg).
    #[arg(long, default_value = "runs/default")]
    pub run_dir: PathBuf,
    /// Go on from the run directory's checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Env-step budget (overrides [run] total_env_steps, also on resume).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Fine-tune: start from this checkpoint's weights with a fresh optimiser, counters and
    /// schedules (overrides [run] init_from; the networks must match).
    #[arg(long, value_name = "CHECKPOINT", conflicts_with = "resume")]
    pub init_from: Option<PathBuf>,
    /// Network preset (overrides [net]).
    #[arg(long)]
    pub preset: Option<String>,
    /// Seed (overrides [run] seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Envs per worker (overrides [workers] envs).
    #[arg(long)]
    pub envs: Option<usize>,
    /// No progress lines on stderr.
    #[arg(long)]
    pub quiet: bool,
}

/// `dynav train distill`.
#[derive(Args, Debug)]
pub struct DistillArgs {
    /// Training config (TOML) with a [distill] section; its [net] is the student's, [run]
    /// scenario the world flown, [run] init_from the student's start, [eval] the evaluation
    /// after each iteration.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
    /// Run directory (config, checkpoint, policy.onnx, log.jsonl); must not hold a run.
    #[arg(long, default_value = "runs/distill")]
    pub run_dir: PathBuf,
    /// Start the student from this checkpoint (overrides [run] init_from; the networks must match).
    #[arg(long, value_name = "CHECKPOINT")]
    pub init_from: Option<PathBuf>,
}

/// `dynav train dqn`.
#[derive(Args, Debug)]
pub struct DqnArgs {
    /// Training config (TOML) with a [dqn] section and [net] head = "q" (required unless --resume).
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    pub config: Option<PathBuf>,
    /// Simulator config (TOML), where the baseline's reward is set; default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
    /// Run directory (config, checkpoint, policy.onnx, log.jsonl, curve.svg).
    #[arg(long, default_value = "runs/dqn")]
    pub run_dir: PathBuf,
    /// Go on from the run directory's checkpoint (the replay buffer refills).
    #[arg(long, conflicts_with_all = ["config", "sim_config"])]
    pub resume: bool,
    /// Env-step budget (overrides [run] total_env_steps; on resume, raises it).
    #[arg(long)]
    pub steps: Option<u64>,
}

/// `dynav train learner`.
#[derive(Args, Debug)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Do not start a policy server in this process (run `dynav serve --model RUN/policy.onnx`).
    #[arg(long)]
    pub no_serve: bool,
    #[command(flatten)]
    pub zenoh: dynav_cli::ZenohArgs,
    /// The learner's Prometheus metrics and health (`dynav_learner_*`).
    #[command(flatten)]
    pub metrics: dynav_cli::MetricsArgs,
}

/// `dynav train worker`.
#[derive(Args, Debug)]
pub struct WorkerArgs {
    /// Worker name (its key is dynav/train/rollout/{name}).
    #[arg(long)]
    pub name: String,
    /// Policy to ask for actions.
    #[arg(long, default_value = "dynav-default")]
    pub policy: String,
    /// Envs.
    #[arg(long, default_value_t = 16)]
    pub envs: usize,
    /// Threads stepping the envs.
    #[arg(long, default_value_t = 1)]
    pub env_threads: usize,
    /// Seed of the envs and the sampling (give each worker its own).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scenario: train, mix or 1..5.
    #[arg(long, default_value = "train")]
    pub scenario: String,
    /// Decisions per chunk (the learner's [ppo] time_horizon).
    #[arg(long, default_value_t = 64)]
    pub time_horizon: usize,
    /// Deadline of one act query, ms.
    #[arg(long, default_value_t = 5000)]
    pub act_timeout_ms: u64,
    /// Stop after this many chunks.
    #[arg(long)]
    pub max_chunks: Option<u64>,
    /// Flow control: after this many chunks of one policy version, wait for the learner's next
    /// (e.g. buffer / (envs x time_horizon x workers)); default: never wait.
    #[arg(long)]
    pub chunks_per_version: Option<u64>,
    /// Curriculum: raise the `mix` worlds' difficulty from 0 to 1 over this many policy
    /// versions (the learner's `[run] curriculum_env_steps` / `[ppo] buffer`; the sim config's
    /// `[mix] curriculum_*` give the starts); default: none.
    #[arg(long, value_name = "VERSIONS", value_parser = clap::value_parser!(u64).range(1..))]
    pub curriculum_versions: Option<u64>,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
    #[command(flatten)]
    pub zenoh: dynav_cli::ZenohArgs,
    /// The worker's Prometheus metrics and health (`dynav_worker_*`).
    #[command(flatten)]
    pub metrics: dynav_cli::MetricsArgs,
}

/// `--scenarios` items: `1`..`5`, `s1`..`s5`, `dodge-hover-V`, `dodge-fly-V`, `train`, `mix`.
fn parse_scenario(s: &str) -> Result<Scenario, String> {
    s.parse::<Scenario>().map_err(|e| e.to_string())
}

/// Evaluate a model on the benchmark scenarios (Table III).
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// ONNX model (policy contract).
    #[arg(long, value_name = "FILE", required_unless_present = "planner", conflicts_with = "planner")]
    pub model: Option<PathBuf>,
    /// A hand-written pilot instead of a model, on the same episodes: hover, straight (blind,
    /// 4 m/s), sensor (velocity-obstacle planner on the policy's own observation), privileged
    /// (sampling planner on the simulator's ground truth: the ceiling) or fapp (the same sampling on
    /// obstacles estimated from the point cloud: clusters tracked by Kalman filters).
    #[arg(long, value_name = "NAME")]
    pub planner: Option<String>,
    /// Episodes per scenario.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Scenarios, comma-separated: benchmarks 1..5 (or s1..s5), ball-dodge trials
    /// dodge-hover-V / dodge-fly-V (balls thrown at V m/s at a hovering or a flying drone; paper
    /// Sec. IV-C; success = every ball dodged), and the training worlds `train` (the paper's
    /// arena of the sim config's `[arena]`) and `mix`: a policy's deterministic success where it
    /// was trained.
    #[arg(long, default_value = "1,2,3,4,5", value_delimiter = ',', value_parser = parse_scenario)]
    pub scenarios: Vec<Scenario>,
    /// Base of the fixed seed set.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Envs per scenario.
    #[arg(long, default_value_t = 20)]
    pub envs: usize,
    /// Simulator config (TOML); default: the embedded one.
    #[arg(long, value_name = "FILE")]
    pub sim_config: Option<PathBuf>,
    /// Mean speed of the benchmark's dynamic obstacles, m/s (Table IV): speeds are drawn from
    /// [0, 2 MEAN] instead of the config's `[benchmark] dynamic_speed` (default [0, 4]).
    #[arg(long, value_name = "MEAN")]
    pub obstacle_speed: Option<f32>,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write pictures into this directory: top-down trajectory plots of a few episodes per
    /// scenario and the success-vs-obstacle-density chart beside the paper's.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Episodes per scenario drawn with --plots.
    #[arg(long, default_value_t = 3)]
    pub traces: usize,
    /// Sample the model's actions from its Gaussian (as its rollout workers did, seeded by the
    /// seed set and the step, so a rerun flies the same) instead of flying its mean: how much
    /// the deployed mean action loses against the policy that was trained.
    #[arg(long)]
    pub stochastic: bool,
    /// Do not also fly the blind straight-to-goal baseline (`--planner straight`) on the same
    /// episodes: by default a model's table ends with its success beside the blind flyer's.
    #[arg(long)]
    pub no_blind: bool,
}

/// Writes each trace as `DIR/{scenario}-{seed}.svg` and the success-vs-density chart of
/// `results` beside the paper's as `DIR/density.svg`.
fn write_plots(dir: &std::path::Path, what: &str, results: &[ScenarioResult], traces: &[Trace]) -> Result<()> {
    use dynav_eval::plot::{density_svg, trajectory_svg, Series, PAPER_SUCCESS};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: String, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    for t in traces {
        write(format!("{}-{}.svg", t.scenario, t.seed), trajectory_svg(t))?;
    }
    let ours = Series {
        name: what.to_string(),
        points: results
            .iter()
            .filter_map(|r| Some((r.scenario.trim_start_matches('s').parse().ok()?, r.summary.success_rate)))
            .collect(),
        dashed: false,
    };
    let paper =
        Series { name: "paper (Table III, ours)".into(), points: (1..=5).zip(PAPER_SUCCESS).collect(), dashed: true };
    write("density.svg".into(), density_svg(&[ours, paper], "success against obstacle density"))
}

fn load_sim(path: &Option<PathBuf>) -> Result<SimConfig> {
    crate::load_config(path)
}

fn train_config(args: &RunArgs) -> Result<TrainConfig> {
    let mut cfg = match &args.config {
        Some(p) => TrainConfig::from_file(p)?,
        None => TrainConfig::embedded()?,
    };
    if let Some(p) = &args.preset {
        cfg.net = dynav_learner::NetConfig::preset(p.parse()?);
    }
    if let Some(s) = args.seed {
        cfg.run.seed = s;
    }
    if let Some(e) = args.envs {
        cfg.workers.envs = e;
    }
    if let Some(p) = &args.init_from {
        cfg.run.init_from = Some(p.display().to_string());
    }
    cfg.validate()?;
    Ok(cfg)
}

fn prepare(args: &RunArgs) -> Result<(Learner, Arc<SimConfig>)> {
    let saved = RunDir { dir: args.run_dir.clone() }.sim();
    let sim = if args.resume && args.sim_config.is_none() && saved.exists() {
        SimConfig::from_file(&saved).context("the run's sim.toml")?
    } else {
        load_sim(&args.sim_config)?
    };
    let opts = LearnerOptions {
        run_dir: args.run_dir.clone(),
        config: train_config(args)?,
        sim: sim.clone(),
        resume: args.resume,
        total_env_steps: args.steps,
        progress: !args.quiet,
    };
    let learner = Learner::prepare(opts)?;
    Ok((learner, Arc::new(sim)))
}

/// The training commands' stop: the first signal checkpoints and stops, a second aborts.
fn stop_on_signals_checkpointing() -> Stop {
    stop_on_signals("checkpointing and stopping (again to abort)", Repeat::Abort)
}

fn print_summary(s: &dynav_learner::learner::LearnerSummary, run: &RunDir) {
    outln!(
        "{} after {} env steps, {} updates, policy version {}, {:.0} s of training ({} chunks used, {} dropped as stale)",
        if s.finished { "finished" } else { "stopped" },
        s.counters.env_steps,
        s.counters.updates,
        s.counters.version,
        s.counters.wall_time,
        s.counters.chunks_used,
        s.counters.chunks_dropped
    );
    outln!(
        "model {}  checkpoint {}  log {}  curve {}",
        run.model().display(),
        run.checkpoint().display(),
        run.log().display(),
        run.curve().display()
    );
}

/// `dynav train ...`.
pub fn run(args: TrainArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    match args.part {
        None => in_process(args.run, args.workers, &args.metrics, rt),
        Some(TrainPart::Learner(a)) => learner(a, rt),
        Some(TrainPart::Worker(a)) => worker(a, rt),
        Some(TrainPart::Distill(a)) => distill(a, rt),
        Some(TrainPart::Dqn(a)) => dqn(a, rt),
        Some(TrainPart::Plot { run_dir }) => {
            let run = RunDir { dir: run_dir };
            let name = run.dir.file_name().and_then(|s| s.to_str()).unwrap_or("run").to_string();
            dynav_learner::curve::write_svg(&run.log(), &run.curve(), &name)?;
            outln!("wrote {}", run.curve().display());
            Ok(())
        }
    }
}

fn distill(args: DistillArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    use dynav_learner::distill::{run, DistillOptions};
    let mut config = TrainConfig::from_file(&args.config)?;
    if let Some(p) = &args.init_from {
        config.run.init_from = Some(p.display().to_string());
    }
    config.validate()?;
    let sim = load_sim(&args.sim_config)?;
    let stop = stop_on_signals_checkpointing();
    let opts = DistillOptions { run_dir: args.run_dir.clone(), config, sim };
    let s = run(opts, &rt, &stop, |l| {
        let eval: Vec<String> = l.eval.iter().map(|(s, r)| format!("{s} {:.0}%", 100.0 * r)).collect();
        eprintln!(
            "dynav train distill: iteration {} ({:.0} % teacher): {} decisions, collection success {:.0} %, \
             student error on them {:.4} (label variance {:.4}; within 2 m, {:.0} % of them: {:.4} of {:.4}), \
             fitted {:.4} on {}, critic EV {:.2}; {:.0} s{}{}",
            l.iteration,
            100.0 * l.collect.teacher_share,
            l.collect.decisions,
            100.0 * l.collect.successes as f64 / l.collect.episodes.max(1) as f64,
            l.mse_new_before,
            l.label_variance_new,
            100.0 * l.near_share_new,
            l.mse_near_before,
            l.label_variance_near,
            l.fit.action_mse,
            l.aggregate,
            l.fit.value_ev,
            l.wall_s,
            if eval.is_empty() { "" } else { "; eval " },
            eval.join(" ")
        )
    })?;
    outln!(
        "{} after {} iterations, {} decisions, {:.0} s; checkpoint {} (start PPO from it with --init-from)",
        if s.finished { "finished" } else { "stopped" },
        s.iterations,
        s.decisions,
        s.wall_s,
        s.checkpoint.display()
    );
    Ok(())
}

fn dqn(args: DqnArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    use dynav_learner::dqn::{run, DqnOptions};
    let (config, sim) = match &args.config {
        Some(path) => {
            let mut config = TrainConfig::from_file(path)?;
            if let Some(s) = args.steps {
                config.run.total_env_steps = s;
            }
            config.validate()?;
            (config, load_sim(&args.sim_config)?)
        }
        // On resume both come from the run directory.
        None => (TrainConfig::embedded()?, SimConfig::default()),
    };
    let stop = stop_on_signals_checkpointing();
    let opts = DqnOptions { run_dir: args.run_dir.clone(), config, sim, resume: args.resume, steps: args.steps };
    let s = run(opts, &rt, &stop, |l| {
        eprintln!(
            "dynav train dqn: {} steps ({:.0}/s), {} updates, epsilon {:.2}, replay {}, loss {:.4}, Q {:.2} | \
             {} episodes: return {:.2}, success {:.0} %, collision {:.0} % | time: act {:.0} %, envs {:.0} %, learn {:.0} %",
            l.env_steps,
            l.env_steps_per_s,
            l.updates,
            l.epsilon,
            l.replay,
            l.loss,
            l.mean_q,
            l.episodes,
            l.mean_return,
            100.0 * l.success_rate,
            100.0 * l.collision_rate,
            100.0 * l.time_share[0],
            100.0 * l.time_share[1],
            100.0 * l.time_share[2]
        )
    })?;
    outln!(
        "{} at {} env steps, {} updates, {:.0} s in all; checkpoint {}, model {}",
        if s.finished { "finished" } else { "stopped" },
        s.env_steps,
        s.updates,
        s.wall_s,
        s.checkpoint.display(),
        RunDir { dir: args.run_dir }.model().display()
    );
    Ok(())
}

fn in_process(
    args: RunArgs,
    workers: Option<usize>,
    metrics: &dynav_cli::MetricsArgs,
    rt: tokio::runtime::Runtime,
) -> Result<()> {
    let (learner, sim) = prepare(&args)?;
    let n_workers = workers.unwrap_or(learner.config().workers.count).max(1);
    let run_dir = learner.run_dir().clone();
    let stop = stop_on_signals_checkpointing();
    let m = learner.metrics().clone();
    let _endpoint = metrics.serve_service(&m, &stop)?;
    m.session.set_open(true);
    let summary = run_local(learner, sim, n_workers, stop, &rt, |setup| {
        eprintln!("dynav train: {setup} (Ctrl-C checkpoints and stops; --resume goes on)")
    });
    m.session.set_open(false);
    print_summary(&summary?, &run_dir);
    Ok(())
}

fn learner(args: LearnerArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let (learner, _) = prepare(&args.run)?;
    let cfg = learner.config().clone();
    let session = rt.block_on(bus::open(&args.zenoh.to_bus()))?;
    let srv = if args.no_serve {
        None
    } else {
        Some(rt.block_on(serve_model(&session, &cfg.run.policy, &learner.run_dir().model()))?)
    };
    eprintln!(
        "dynav train learner: run {:?} in {}, policy {:?} version {}{}; waiting for workers (dynav train worker --connect ...)",
        cfg.run.name,
        learner.run_dir().dir.display(),
        cfg.run.policy,
        learner.version(),
        if srv.is_some() { ", serving it here" } else { "" }
    );
    if let Some(n) = cfg.curriculum_versions() {
        eprintln!(
            "dynav train learner: the run has a curriculum: start each worker with --curriculum-versions {n} (and the run's sim config)"
        );
    }
    let stop = stop_on_signals_checkpointing();
    let run_dir = learner.run_dir().clone();
    let m = learner.metrics().clone();
    let _endpoint = args.metrics.serve_service(&m, &stop)?;
    m.session.set_open(true);
    let result = learner.run(&session, &stop, rt.handle());
    rt.block_on(async {
        if let Some(s) = srv {
            s.shutdown().await;
        }
        let _ = session.close().await;
    });
    m.session.set_open(false);
    print_summary(&result?, &run_dir);
    Ok(())
}

fn worker(args: WorkerArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let sim = Arc::new(load_sim(&args.sim_config)?);
    let spec = WorkerSpec {
        name: args.name.clone(),
        policy: args.policy.clone(),
        envs: args.envs,
        env_threads: args.env_threads,
        seed: args.seed,
        time_horizon: args.time_horizon,
        act_timeout: Duration::from_millis(args.act_timeout_ms),
        scenario: args.scenario.parse()?,
        max_chunks: args.max_chunks,
        chunks_per_version: args.chunks_per_version,
        curriculum_versions: args.curriculum_versions,
        metrics: Default::default(),
    };
    if spec.envs == 0 {
        bail!("--envs must be at least 1");
    }
    let session = rt.block_on(bus::open(&args.zenoh.to_bus()))?;
    let stop = stop_on_signals_checkpointing();
    let _endpoint = args.metrics.serve_service(&spec.metrics, &stop)?;
    spec.metrics.session.set_open(true);
    eprintln!(
        "dynav train worker {}: {} envs on {}, asking policy {:?}",
        spec.name, spec.envs, spec.scenario, spec.policy
    );
    let s = run_worker(&session, &spec, sim, &stop, rt.handle());
    rt.block_on(async {
        let _ = session.close().await;
    });
    spec.metrics.session.set_open(false);
    let s = s?;
    outln!("worker {}: {} chunks, {} env steps, {} act retries", spec.name, s.chunks, s.env_steps, s.act_retries);
    Ok(())
}

/// Formats evaluation results as a Table III-like table.
/// The model's success per scenario beside the blind straight-to-goal flyer's on the same
/// episodes, both with their 95 % Wilson intervals.
pub fn format_beside_blind(model: &[ScenarioResult], blind: &[ScenarioResult]) -> String {
    let mut s = String::from(
        "beside the blind straight-to-goal flyer (--planner straight, 4 m/s) on the same episodes:\n\
         scenario  model   95% interval      blind   95% interval      difference\n",
    );
    for (m, b) in model.iter().zip(blind) {
        let pct = |r: &ScenarioResult| r.summary.success_rate * 100.0;
        let (ml, mh) = m.success_interval();
        let (bl, bh) = b.success_interval();
        s.push_str(&format!(
            "{:<8}  {:>5.1}%  [{:>5.1}, {:>5.1}]%  {:>5.1}%  [{:>5.1}, {:>5.1}]%  {:>+6.1} points\n",
            m.scenario,
            pct(m),
            ml * 100.0,
            mh * 100.0,
            pct(b),
            bl * 100.0,
            bh * 100.0,
            pct(m) - pct(b)
        ));
    }
    s
}

pub fn format_results(results: &[ScenarioResult]) -> String {
    let mut s = String::from(
        "scenario  episodes  success  95% interval    collision (static dynamic wall)  timeout  speed_m/s  R_l    time_s  t_p_ms  versions\n",
    );
    for r in results {
        let (lo, hi) = r.success_interval();
        let a = &r.summary;
        s.push_str(&format!(
            "{:<8}  {:>8}  {:>6.1}%  [{:>5.1}, {:>5.1}]%  {:>8.1}% ({:>5.1} {:>5.1} {:>5.1})%  {:>6.1}%  {:>9.2}  {:>5.2}  {:>6.2}  {:>6.3}  {}..{}\n",
            r.scenario,
            a.episodes,
            a.success_rate * 100.0,
            lo * 100.0,
            hi * 100.0,
            a.collision_rate * 100.0,
            a.static_collision_rate * 100.0,
            a.dynamic_collision_rate * 100.0,
            a.wall_collision_rate * 100.0,
            a.timeout_rate * 100.0,
            a.average_speed,
            a.path_ratio,
            a.time_s,
            r.processing.t_p_ms,
            r.versions[0],
            r.versions[1]
        ));
    }
    let with_hits: Vec<&ScenarioResult> = results.iter().filter(|r| r.summary.dynamic_hits.count > 0).collect();
    if !with_hits.is_empty() {
        s.push_str(
            "dynamic hits: closed by the drone (its approach faster than the obstacle's), where the obstacle was against the direction of flight, mean speeds at impact\n\
             scenario  hits  by drone  ahead  beside  behind  hovering  closing_m/s  drone_approach  obstacle_approach  drone_speed\n",
        );
        for r in with_hits {
            let h = &r.summary.dynamic_hits;
            s.push_str(&format!(
                "{:<8}  {:>4}  {:>7.0}%  {:>4.0}%  {:>5.0}%  {:>5.0}%  {:>7.0}%  {:>11.2}  {:>14.2}  {:>17.2}  {:>11.2}\n",
                r.scenario,
                h.count,
                h.closed_by_drone * 100.0,
                h.ahead * 100.0,
                h.beside * 100.0,
                h.behind * 100.0,
                h.hovering * 100.0,
                h.closing_speed,
                h.drone_approach,
                h.obstacle_approach,
                h.drone_speed
            ));
        }
    }
    for r in results {
        let a = &r.summary;
        let (timeouts, collisions) = (a.timeout_after_reaching_rate, a.collision_after_reaching_rate);
        if timeouts > 0.0 || collisions > 0.0 {
            s.push_str(&format!(
                "{}: after reaching the goal (within its reach radius) and before holding it, {:.1}% of the episodes timed out and {:.1}% collided",
                r.scenario,
                timeouts * 100.0,
                collisions * 100.0
            ));
            if let (Some(t), Some(v)) = (a.reach_to_collision_s, a.reach_speed_collided) {
                s.push_str(&format!(" ({t:.2} s after arriving at {v:.2} m/s)"));
            }
            s.push('\n');
        }
        if let (Some(v), Some(t)) = (a.reach_speed_success, a.reach_to_success_s) {
            s.push_str(&format!(
                "{}: the successes arrived at the goal at {v:.2} m/s and held it {t:.2} s after arriving\n",
                r.scenario
            ));
        }
    }
    s
}

/// A progress bar on stderr for an evaluation set, redrawn in place as its episodes end; `None`
/// (nothing drawn) when stderr is not a terminal, as in CI and in logs.
pub fn progress_bar(label: String) -> Option<Progress> {
    use std::io::{IsTerminal, Write};
    if !std::io::stderr().is_terminal() {
        return None;
    }
    Some(Progress(Arc::new(move |done, all| {
        let width = 30;
        let filled = (done * width).checked_div(all).unwrap_or(width).min(width);
        let mut err = std::io::stderr().lock();
        let _ =
            write!(err, "\r{label}: [{}{}] {done:>4}/{all} episodes", "#".repeat(filled), "-".repeat(width - filled));
        if done >= all {
            let _ = writeln!(err);
        }
        let _ = err.flush();
    })))
}

/// `dynav eval`.
pub fn eval(args: EvalArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let mut sim = load_sim(&args.sim_config)?;
    if let Some(mean) = args.obstacle_speed {
        if !(mean.is_finite() && mean >= 0.0) {
            bail!("--obstacle-speed must be a speed >= 0 m/s, got {mean}");
        }
        sim.benchmark = dynav_sim::config::BenchmarkConfig::with_mean_speed(mean);
    }
    let sim = Arc::new(sim);
    let traces = if args.plots.is_some() { args.traces } else { 0 };
    let set_of = |sc: Scenario| EvalSet {
        traces,
        progress: progress_bar(format!("eval {sc}")),
        stochastic: args.stochastic,
        ..EvalSet::new(sim.clone(), sc, args.episodes, args.envs, args.seed)
    };
    if args.stochastic && args.planner.is_some() {
        bail!("--stochastic samples a model's actions; a planner has none to sample");
    }
    let mut plots = Vec::new();
    let stop = Stop::new();
    let mut run_all = |f: &mut dyn FnMut(Scenario) -> Result<Option<Evaluation>>| -> Result<Vec<ScenarioResult>> {
        let mut results = Vec::new();
        for &s in &args.scenarios {
            eprintln!("eval: scenario {s}, {} episodes ...", args.episodes);
            let started = std::time::Instant::now();
            let Some(e) = f(s)? else { break };
            let rate = e.result.summary.success_rate * 100.0;
            eprintln!("eval: {s}: success {rate:.1}% ({:.1} s)", started.elapsed().as_secs_f64());
            plots.extend(e.traces);
            results.push(e.result);
        }
        Ok(results)
    };
    let (what, results, json_name) = if let Some(name) = &args.planner {
        let pilot: Pilot = name.parse()?;
        let results = run_all(&mut |sc| Ok(evaluate_pilot(&pilot, &set_of(sc), &stop)?))?;
        (format!("planner {name}"), results, serde_json::json!({ "planner": name }))
    } else {
        let Some(model_path) = &args.model else { bail!("give --model FILE or --planner NAME") };
        let sets: Vec<EvalSet> = args.scenarios.iter().map(|&s| set_of(s)).collect();
        eprintln!(
            "eval: {} episodes on each of {} ...",
            args.episodes,
            args.scenarios.iter().map(Scenario::to_string).collect::<Vec<_>>().join(", ")
        );
        let (name, evals) = evaluate_model_file(model_path, &sets, &stop, &rt, |e| {
            eprintln!("eval: {}: success {:.1}%", e.result.scenario, e.result.summary.success_rate * 100.0)
        })
        .with_context(|| format!("evaluating {}", model_path.display()))?;
        let results = evals
            .into_iter()
            .map(|e| {
                plots.extend(e.traces);
                e.result
            })
            .collect::<Vec<_>>();
        (
            format!("model {} (policy {name:?})", model_path.display()),
            results,
            serde_json::json!({ "model": model_path, "policy": name }),
        )
    };
    // The blind straight-to-goal flyer on the same episodes: what the model adds over not
    // reading the map at all (issue 10's first measurement).
    let blind = if args.planner.is_none() && !args.no_blind && !stop.is_stopped() {
        let sets: Vec<EvalSet> = results
            .iter()
            .filter_map(|r| args.scenarios.iter().find(|s| s.to_string() == r.scenario).copied())
            .map(|sc| EvalSet {
                traces: 0,
                stochastic: false,
                progress: progress_bar(format!("blind {sc}")),
                ..set_of(sc)
            })
            .collect();
        let straight: Pilot = "straight".parse()?;
        let mut blind = Vec::new();
        for set in &sets {
            let Some(e) = evaluate_pilot(&straight, set, &stop)? else { break };
            blind.push(e.result);
        }
        blind
    } else {
        Vec::new()
    };
    let [lo, hi] = sim.benchmark.dynamic_speed;
    let actions = if args.stochastic { "sampled actions (--stochastic)" } else { "deterministic actions" };
    outln!("{what}, seeds from {}, {actions}, dynamic obstacles at {lo}..{hi} m/s", args.seed);
    out!("{}", format_results(&results));
    if !blind.is_empty() {
        out!("{}", format_beside_blind(&results, &blind));
    }
    if let Some(r) = results.first() {
        let p = &r.processing;
        let decide = if args.planner.is_some() { "planning" } else { "inference on one observation, in process" };
        outln!(
            "t_p (ms per decision, this machine, {}): encoder {:.3} + {decide} {:.3}",
            r.scenario,
            p.encoder_ms,
            p.decide_ms
        );
    }
    if let Some(dir) = &args.plots {
        write_plots(dir, &what, &results, &plots)?;
        outln!("plots: {} trajectories and density.svg in {}", plots.len(), dir.display());
    }
    if let Some(p) = &args.json {
        let mut v = json_name;
        v["seed"] = serde_json::json!(args.seed);
        v["actions"] = serde_json::json!(if args.stochastic { "sampled" } else { "mean" });
        v["dynamic_speed"] = serde_json::json!(sim.benchmark.dynamic_speed);
        v["results"] = serde_json::to_value(&results)?;
        if !blind.is_empty() {
            v["blind"] = serde_json::to_value(&blind)?;
        }
        std::fs::write(p, serde_json::to_string_pretty(&v)?).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
