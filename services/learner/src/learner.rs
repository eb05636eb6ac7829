//! The learner service: collects [`RolloutChunk`]s from `dynav/train/rollout/*`, runs PPO
//! updates, and publishes every new model on `dynav/policy/{name}/update` (the servers hot-swap
//! it) and a [`TrainStats`] on `dynav/train/stats`.
//!
//! **Stale chunks.** Workers keep acting while the learner updates, so a chunk may come from an
//! older version than the learner's. A chunk whose oldest step is at most
//! `ppo.max_policy_lag` versions behind is learned from as it is: the PPO ratio uses the
//! behaviour policy's log-probabilities, so the clip bounds how far the update trusts it (as
//! asynchronous PPO variants do). Older chunks are dropped and counted (`chunks_dropped`).
//!
//! **Run directory.** `config.toml` (the resolved training config), `sim.toml` (the simulator
//! config), `policy.onnx` (the latest checkpointed model), `checkpoint.bin`, `log.jsonl` (one
//! JSON object per update and per evaluation) and `curve.svg` (the learning curve).

use crate::checkpoint::{Checkpoint, CheckpointMeta, RunCounters};
use crate::net::PolicyNet;
use crate::ppo::{explained_variance, gae, RolloutBuffer, Trainer, UpdateStats, ValueNorm};
use crate::train::{TrainConfig, TrainError};
use crate::{curve, export_onnx, ExportMeta};
use burn::tensor::Device;
use dynav_eval::{evaluate, ScenarioResult};
use dynav_policy::PolicyClient;
use dynav_proto::bus::{ZenohContext, ZenohError};
use dynav_proto::msg::dynav_msgs::{PolicyUpdate, RolloutChunk, TrainStats};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use dynav_proto::stop::Stop;
use dynav_proto::{cdr, keys};
use dynav_sim::config::SimConfig;
use dynav_sim::privileged::PRIVILEGED_LEN;
use dynav_sim::reward::REWARD_PARTS;
use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Files of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The directory.
    pub dir: PathBuf,
}

impl RunDir {
    /// `dir/config.toml`.
    pub fn config(&self) -> PathBuf {
        self.dir.join("config.toml")
    }
    /// `dir/sim.toml`.
    pub fn sim(&self) -> PathBuf {
        self.dir.join("sim.toml")
    }
    /// `dir/policy.onnx`.
    pub fn model(&self) -> PathBuf {
        self.dir.join("policy.onnx")
    }
    /// `dir/checkpoint.bin`.
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join("checkpoint.bin")
    }
    /// `dir/log.jsonl`.
    pub fn log(&self) -> PathBuf {
        self.dir.join("log.jsonl")
    }
    /// `dir/curve.svg`.
    pub fn curve(&self) -> PathBuf {
        self.dir.join("curve.svg")
    }

    /// Opens `log.jsonl` for appending. A fresh run (`resume_at` none) appends to what is there.
    /// A run resumed from a checkpoint at `resume_at` env steps first drops what a session that
    /// was killed (not stopped: a stop writes a checkpoint) logged after its last checkpoint:
    /// the resumed run trains those env steps again, so their lines, and a last line cut off
    /// mid-write, would count twice in the log and in the curve and windows read from it. Lines
    /// that are not JSON objects with an `env_steps` are kept as they are. The log is rewritten
    /// atomically, with a warning that says how many lines went. Returns the file and that count.
    ///
    /// # Errors
    /// [`TrainError::Io`] when the log cannot be read, rewritten or opened.
    pub fn open_log(&self, resume_at: Option<u64>) -> Result<(std::fs::File, usize), TrainError> {
        let path = self.log();
        let dropped = match (resume_at, std::fs::read(&path)) {
            (None, _) => 0,
            (Some(env_steps), Ok(bytes)) => {
                let (kept, dropped) = lines_up_to(&bytes, env_steps);
                if dropped > 0 {
                    crate::atomic::write_atomically(&path, &kept).map_err(|e| TrainError::io(&path, e))?;
                    tracing::warn!(
                        dropped,
                        env_steps,
                        log = %path.display(),
                        "dropped the log lines written after the checkpoint (a session killed before it could \
                         stop): those env steps are trained again"
                    );
                }
                dropped
            }
            (Some(_), Err(e)) if e.kind() == std::io::ErrorKind::NotFound => 0,
            (Some(_), Err(e)) => return Err(TrainError::io(&path, e)),
        };
        let file =
            std::fs::OpenOptions::new().create(true).append(true).open(&path).map_err(|e| TrainError::io(&path, e))?;
        Ok((file, dropped))
    }
}

/// The lines of a run log that a run checkpointed at `env_steps` keeps (each ending in a
/// newline), and how many it drops: those whose `env_steps` is larger, and a last line without
/// a newline unless it is a whole JSON line at or before the checkpoint (kept, its newline
/// added). Bytes that are not UTF-8 are kept on lines that are kept.
fn lines_up_to(bytes: &[u8], env_steps: u64) -> (Vec<u8>, usize) {
    let mut kept = Vec::with_capacity(bytes.len());
    let mut dropped = 0;
    for line in bytes.split_inclusive(|&b| b == b'\n') {
        let complete = line.ends_with(b"\n");
        let steps = serde_json::from_slice::<serde_json::Value>(line)
            .ok()
            .map(|v| v.get("env_steps").and_then(serde_json::Value::as_u64));
        let keep = match steps {
            Some(Some(s)) => s <= env_steps,
            // JSON without env_steps: kept whole; a fragment only when it parses.
            Some(None) => true,
            None => complete,
        };
        if keep {
            kept.extend_from_slice(line);
            if !complete {
                kept.push(b'\n');
            }
        } else {
            dropped += 1;
        }
    }
    (kept, dropped)
}

/// How to start the learner.
#[derive(Debug, Clone)]
pub struct LearnerOptions {
    /// Run directory.
    pub run_dir: PathBuf,
    /// The training config (ignored on resume: the run's own `config.toml` is used, except
    /// `total_env_steps`, which `total_env_steps` may raise).
    pub config: TrainConfig,
    /// The simulator config (for `a_max`, the encoder and the evaluation envs).
    pub sim: SimConfig,
    /// Go on from `checkpoint.bin`.
    pub resume: bool,
    /// Overrides `[run] total_env_steps` (also on resume).
    pub total_env_steps: Option<u64>,
    /// Print a progress line per update on stderr.
    pub progress: bool,
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnerSummary {
    /// The final counters (policy version, env steps, updates, chunks; wall time over all
    /// sessions of the run).
    pub counters: RunCounters,
    /// True if the budget was reached (false: stopped early).
    pub finished: bool,
}

/// A prepared learner: its network is built or restored and `policy.onnx` written, so that a
/// policy server can load it before [`Learner::run`] starts.
#[derive(Debug)]
pub struct Learner {
    opts: LearnerOptions,
    cfg: TrainConfig,
    sim: Arc<SimConfig>,
    run: RunDir,
    trainer: Trainer,
    /// The run's counters; `wall_time` is that of the earlier sessions (this session's time is
    /// added when a checkpoint or the summary is written).
    counters: RunCounters,
    value_norm: ValueNorm,
    metrics: crate::metrics::LearnerMetrics,
}

fn write_file(path: &Path, text: &str) -> Result<(), TrainError> {
    std::fs::write(path, text).map_err(|e| TrainError::io(path, e))
}

/// A chunk's privileged observations are in this build's layout. (That it holds one per step
/// of its envs, `RolloutChunk::validate` has already checked.)
fn privileged_fits(c: &RolloutChunk) -> Result<(), String> {
    if c.privileged_len as usize != PRIVILEGED_LEN {
        return Err(format!(
            "it carries {} privileged values per observation, this learner reads {PRIVILEGED_LEN} (a worker of another version?)",
            c.privileged_len
        ));
    }
    Ok(())
}

/// Loads the weights of the checkpoint at `path` into `trainer` (a fine-tuning start); returns its
/// value-target statistics when this run normalises values.
fn init_from(trainer: &mut Trainer, cfg: &TrainConfig, path: &Path) -> Result<Option<ValueNorm>, TrainError> {
    let c = Checkpoint::load(path)?;
    let bad = |detail: String| TrainError::Checkpoint { path: path.display().to_string(), detail };
    let theirs = c.train_config(path)?;
    // A run may add a privileged critic to the source's network: its parameters come last (see
    // `PolicyNet::privileged`), so the source's are a prefix, and its zero output layer keeps the
    // source's values at the start.
    let adds_critic = theirs.net.privileged_critic.is_empty() && !cfg.net.privileged_critic.is_empty();
    // Likewise the auxiliary head, which comes after it and which nothing else reads.
    let adds_aux = theirs.net.aux_privileged.is_empty() && !cfg.net.aux_privileged.is_empty();
    if adds_critic && !theirs.net.aux_privileged.is_empty() {
        return Err(bad(
            "it has an auxiliary head, whose parameters come after a privileged critic's: a run cannot add the critic to it".into(),
        ));
    }
    // Initialisation-only keys may differ: the weights come from the checkpoint, and a different
    // `init_log_std` resets the learned log-std to it (less exploration noise for a fine-tune).
    // It may add the range-rate channel: the new input channel's weights start at zero. It may
    // change how the channel is read (`lag`, `neighbours`, `surface`): the channel keeps its shape and its
    // unit (a radial speed over 6 m/s), so the weights keep their meaning.
    let adds_rate = theirs.net.range_rate.is_none() && cfg.net.range_rate.is_some();
    let rereads_rate = match (&theirs.net.range_rate, &cfg.net.range_rate) {
        (Some(a), Some(b)) => a != b && a.same_unit(b),
        _ => false,
    };
    if rereads_rate {
        tracing::info!(from = ?theirs.net.range_rate, to = ?cfg.net.range_rate, "the range-rate channel is read anew");
    }
    let comparable = crate::NetConfig {
        privileged_critic: cfg.net.privileged_critic.clone(),
        aux_privileged: cfg.net.aux_privileged.clone(),
        range_rate: if adds_rate || rereads_rate { cfg.net.range_rate } else { theirs.net.range_rate },
        init_log_std: cfg.net.init_log_std,
        actor_gain: cfg.net.actor_gain,
        ..theirs.net.clone()
    };
    if comparable != cfg.net
        || !(adds_critic || theirs.net.privileged_critic == cfg.net.privileged_critic)
        || !(adds_aux || theirs.net.aux_privileged == cfg.net.aux_privileged)
    {
        return Err(bad(format!(
            "its network differs from this run's [net], so its weights cannot start it (its [net]: {:?}; this run's: {:?})",
            theirs.net, cfg.net
        )));
    }
    let mut params = c.params;
    if adds_rate {
        params = crate::net::add_rate_channel(&params, &cfg.net)
            .map_err(|e| bad(format!("adding the range-rate channel: {e}")))?;
        tracing::info!("the range-rate channel is added, its first-layer weights at zero");
    }
    if (adds_critic || adds_aux) && params.len() < trainer.params.len() {
        params.extend_from_slice(&trainer.params[params.len()..]);
    }
    let mut adam = trainer.adam.clone();
    adam.m = vec![0.0; params.len()];
    adam.v = vec![0.0; params.len()];
    adam.t = 0;
    trainer
        .restore(params, adam)
        .map_err(|source| TrainError::CheckpointFit { path: path.display().to_string(), source })?;
    if theirs.net.init_log_std != cfg.net.init_log_std {
        trainer
            .set_log_std(cfg.net.init_log_std)
            .map_err(|source| TrainError::CheckpointFit { path: path.display().to_string(), source })?;
        tracing::info!(log_std = cfg.net.init_log_std, "the learned log-std starts at this run's init_log_std");
    }
    let RunCounters { version, env_steps, .. } = c.meta.counters;
    tracing::info!(version, env_steps, "network initialised from {}", path.display());
    Ok(if cfg.ppo.normalize_values { c.meta.value_norm } else { None })
}

/// The ONNX model of the checkpoint at `path` (its network and weights): what its run wrote as
/// `policy.onnx` at that checkpoint (byte for byte when this build's exporter wrote that file),
/// served as `name` and numbered `version` where they are given, else as the run's `[run]
/// policy` at the checkpoint's policy version. A server watching a file swaps only to a newer
/// version, so a model promoted over another needs a higher one. `sim` gives the observation
/// spec and `a_max`, which the checkpoint does not hold: the run directory's `sim.toml`.
///
/// # Errors
/// [`TrainError`] for an unreadable checkpoint, a config in it that no longer parses, weights
/// that do not fit its network or a network that does not fit `sim`, or a name that is not one
/// key chunk.
pub fn checkpoint_onnx(
    path: &Path,
    sim: &SimConfig,
    name: Option<&str>,
    version: Option<u64>,
) -> Result<Vec<u8>, TrainError> {
    let c = Checkpoint::load(path)?;
    let cfg = c.train_config(path)?;
    crate::train::check_net_against_sim(&cfg.net, sim)?;
    let device = Device::flex();
    let net = PolicyNet::new(&cfg.net, sim.drone.a_max, cfg.run.seed, &device)?;
    let net = crate::ppo::load_params(net, &c.params, false)
        .map_err(|source| TrainError::CheckpointFit { path: path.display().to_string(), source })?;
    let name = name.map_or_else(|| cfg.run.policy.clone(), str::to_string);
    let version = version.unwrap_or(c.meta.counters.version);
    Ok(export_onnx(&net, &ExportMeta::for_sim(name, version, sim))?)
}

impl Learner {
    /// Builds (or, with `resume`, restores) the learner and writes the current model to
    /// `policy.onnx`.
    ///
    /// # Errors
    /// [`TrainError`] for unreadable configs or checkpoints, or files that cannot be written.
    pub fn prepare(opts: LearnerOptions) -> Result<Self, TrainError> {
        let run = RunDir { dir: opts.run_dir.clone() };
        std::fs::create_dir_all(&run.dir).map_err(|e| TrainError::io(&run.dir, e))?;
        let ckpt = if opts.resume {
            let path = run.checkpoint();
            if !path.exists() {
                return Err(TrainError::Checkpoint {
                    path: path.display().to_string(),
                    detail: "no checkpoint to resume from (start without --resume)".into(),
                });
            }
            Some(Checkpoint::load(&path)?)
        } else {
            if run.checkpoint().exists() {
                return Err(TrainError::Config(format!(
                    "{} already holds a run: pass --resume to go on with it, or choose another --run-dir",
                    run.dir.display()
                )));
            }
            None
        };
        let mut cfg = match &ckpt {
            Some(c) => TrainConfig::from_toml(&c.meta.config_toml)?,
            None => opts.config.clone(),
        };
        if let Some(t) = opts.total_env_steps {
            cfg.run.total_env_steps = t;
        }
        let mix = &opts.sim.mix;
        if cfg.curriculum_versions().is_some()
            && mix.curriculum_dynamic_count.is_none()
            && mix.curriculum_dynamic_speed.is_none()
        {
            return Err(TrainError::Config(
                "[run] curriculum_env_steps ramps the mix worlds from the sim config's [mix] curriculum_dynamic_count \
                 and curriculum_dynamic_speed, and it sets neither: nothing would change"
                    .into(),
            ));
        }
        if cfg.ppo.aux_dynamic > 0 && cfg.net.aux_privileged.is_empty() {
            return Err(TrainError::Config(
                "[ppo] aux_dynamic narrows the auxiliary head's loss, and [net] aux_privileged adds no head: nothing \
                 would change"
                    .into(),
            ));
        }
        crate::train::check_net_against_sim(&cfg.net, &opts.sim)?;
        let reward = &opts.sim.reward;
        if !reward.success_outweighs_staying(cfg.ppo.gamma) {
            tracing::warn!(
                success_bonus = reward.success_bonus,
                staying_max = reward.staying_value_max(cfg.ppo.gamma),
                gamma = cfg.ppo.gamma,
                "the sim config's [reward] success_bonus is below what staying near the goal without holding it can \
                 pay (r_b + k_h (e^g_h - 1)) / (1 - gamma): the policy may learn to circle the goal instead of \
                 finishing (models/experiments README, sanity-time)"
            );
        }
        let device = Device::flex().autodiff();
        let net = PolicyNet::new(&cfg.net, opts.sim.drone.a_max, cfg.run.seed, &device)?;
        let mut trainer = Trainer::new(net, cfg.ppo.clone(), cfg.run.seed ^ 0xBA7C4, device);
        let mut counters = RunCounters { version: 1, ..RunCounters::default() };
        let mut value_norm = ValueNorm::default();
        if let Some(c) = &ckpt {
            match c.meta.value_norm {
                Some(n) => value_norm = n,
                None if cfg.ppo.normalize_values && c.meta.counters.updates > 0 => tracing::warn!(
                    "the checkpoint has no value-target statistics (written before value normalisation): \
                     the critic's scale is learnt again from the next update"
                ),
                None => {}
            }
            let mut adam = trainer.adam.clone();
            adam.m = c.m.clone();
            adam.v = c.v.clone();
            adam.t = c.meta.adam_t;
            trainer
                .restore(c.params.clone(), adam)
                .map_err(|source| TrainError::CheckpointFit { path: run.checkpoint().display().to_string(), source })?;
            trainer.rng = c.rng()?;
            counters = c.meta.counters;
            let RunCounters { version, env_steps, updates, .. } = counters;
            tracing::info!(version, env_steps, updates, "resumed {}", run.checkpoint().display());
        } else if let Some(from) = &cfg.run.init_from {
            value_norm = init_from(&mut trainer, &cfg, Path::new(from))?.unwrap_or_default();
        }
        write_file(&run.config(), &cfg.to_toml())?;
        write_file(&run.sim(), &toml::to_string(&opts.sim).unwrap_or_default())?;
        let mut l = Self {
            sim: Arc::new(opts.sim.clone()),
            opts,
            cfg,
            run,
            trainer,
            counters,
            value_norm,
            metrics: Default::default(),
        };
        l.write_model()?;
        Ok(l)
    }

    /// The resolved training config.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The run directory.
    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    /// Its Prometheus metrics (register them to expose them; clones share the values).
    pub fn metrics(&self) -> &crate::metrics::LearnerMetrics {
        &self.metrics
    }

    /// The current policy version.
    pub fn version(&self) -> u64 {
        self.counters.version
    }

    fn onnx(&self) -> Result<Vec<u8>, TrainError> {
        let meta = ExportMeta::for_sim(self.cfg.run.policy.clone(), self.counters.version, &self.sim);
        Ok(export_onnx(&self.trainer.inference_net(), &meta)?)
    }

    fn write_model(&mut self) -> Result<(), TrainError> {
        let bytes = self.onnx()?;
        let path = self.run.model();
        crate::atomic::write_atomically(&path, &bytes).map_err(|e| TrainError::io(&path, e))
    }

    /// Measures the critic on `buf` (explained variance of the raw returns by the behaviour
    /// values) and, with `normalize`, adds the returns to the running statistics and replaces
    /// them by their normalised form, the critic's targets.
    fn prepare_value_targets(&mut self, buf: &mut RolloutBuffer, normalize: bool) -> CriticStats {
        let raw: Vec<f32> = if normalize {
            buf.values.iter().map(|&v| self.value_norm.denormalize(v)).collect()
        } else {
            buf.values.clone()
        };
        let ev = explained_variance(&raw, &buf.returns);
        let n = buf.returns.len().max(1) as f64;
        let return_mean = buf.returns.iter().map(|&r| r as f64).sum::<f64>() / n;
        if normalize {
            self.value_norm.update(&buf.returns);
            let norm = self.value_norm;
            buf.returns.iter_mut().for_each(|r| *r = norm.normalize(*r));
        }
        CriticStats {
            explained_variance: ev,
            return_mean,
            target_mean: self.value_norm.mean,
            target_std: self.value_norm.std(),
        }
    }

    fn checkpoint(&mut self, wall: f64) -> Result<(), TrainError> {
        let meta = CheckpointMeta {
            config_toml: self.cfg.to_toml(),
            counters: RunCounters { wall_time: wall, ..self.counters },
            adam_t: 0,
            rng_seed: [0; 32],
            rng_stream: 0,
            rng_word_pos: String::new(),
            params: 0,
            value_norm: Some(self.value_norm),
        };
        Checkpoint::capture(meta, &self.trainer.params, &self.trainer.adam, &self.trainer.rng)
            .save(&self.run.checkpoint())?;
        self.write_model()?;
        tracing::info!(version = self.counters.version, env_steps = self.counters.env_steps, "checkpoint written");
        Ok(())
    }

    /// Runs until the env-step budget is reached or `stop` is set; checkpoints at the end
    /// either way. Blocking: call it from its own thread; `rt` runs evaluation queries.
    ///
    /// # Errors
    /// [`TrainError`] if the bus or the files fail.
    pub fn run(
        mut self,
        session: &zenoh::Session,
        stop: &Stop,
        rt: &tokio::runtime::Handle,
    ) -> Result<LearnerSummary, TrainError> {
        let policy = self.cfg.run.policy.clone();
        let sub = session
            .declare_subscriber(keys::ALL_ROLLOUTS)
            .wait()
            .zenoh(|| format!("subscribe to {}", keys::ALL_ROLLOUTS))?;
        let update_key = keys::policy_update(&policy)?;
        let updates_pub = session
            .declare_publisher(update_key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .zenoh(|| format!("declare a publisher on {update_key}"))?;
        // Workers pace themselves on these (chunks_per_version): one per update, never dropped.
        let stats_pub = session
            .declare_publisher(keys::TRAIN_STATS)
            .congestion_control(CongestionControl::Block)
            .wait()
            .zenoh(|| format!("declare a publisher on {}", keys::TRAIN_STATS))?;
        let log_path = self.run.log();
        let (mut log, _) = self.run.open_log(self.opts.resume.then_some(self.counters.env_steps))?;
        let started = Instant::now();
        let total = self.cfg.run.total_env_steps;
        let ppo = self.cfg.ppo.clone();
        let metrics = self.metrics.clone();
        let _running = metrics.running();
        let privileged_critic = !self.cfg.net.privileged_critic.is_empty();
        let reads_privileged = privileged_critic || !self.cfg.net.aux_privileged.is_empty();
        let mut buf = RolloutBuffer::default();
        let mut since = Instant::now();
        let mut last_heard = Instant::now();
        let mut workers: BTreeSet<String> = BTreeSet::new();
        let mut ep = EpisodeTally::default();
        let (eval_tx, eval_rx) = mpsc::channel::<(u64, u64, Vec<ScenarioResult>)>();
        let mut eval_running: Option<std::thread::JoinHandle<()>> = None;
        let eval_stop = Stop::new();
        tracing::info!(policy = %policy, version = self.counters.version, env_steps = self.counters.env_steps, total, "learner waiting for rollout chunks on {}", keys::ALL_ROLLOUTS);
        let finished = loop {
            if self.counters.env_steps >= total {
                break true;
            }
            if stop.is_stopped() {
                break false;
            }
            while let Ok((version, steps, results)) = eval_rx.try_recv() {
                self.log_eval(&mut log, version, steps, &results)?;
            }
            let sample = match sub.recv_timeout(Duration::from_millis(200)) {
                Ok(Some(s)) => s,
                Ok(None) => {
                    if last_heard.elapsed() > Duration::from_secs(15) {
                        tracing::warn!("no rollout chunk for 15 s: are workers running (dynav train worker)?");
                        last_heard = Instant::now();
                    }
                    continue;
                }
                Err(source) => {
                    return Err(ZenohError {
                        what: format!("receive on the {} subscriber", keys::ALL_ROLLOUTS),
                        source,
                    }
                    .into())
                }
            };
            last_heard = Instant::now();
            let chunk: RolloutChunk = match cdr::decode(&sample.payload().to_bytes()) {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!(key = %sample.key_expr(), "dropping a payload that is not a RolloutChunk: {e}");
                    self.counters.chunks_dropped += 1;
                    continue;
                }
            };
            if let Err(e) = chunk.validate() {
                tracing::warn!(worker = %chunk.worker, "dropping an invalid chunk: {e}");
                self.counters.chunks_dropped += 1;
                continue;
            }
            if chunk.policy != policy {
                tracing::warn!(worker = %chunk.worker, "dropping a chunk of policy {:?} (learning {policy:?})", chunk.policy);
                self.counters.chunks_dropped += 1;
                continue;
            }
            let oldest = chunk.policy_version.iter().copied().min().unwrap_or(0);
            if self.counters.version.saturating_sub(oldest) > ppo.max_policy_lag {
                tracing::debug!(worker = %chunk.worker, oldest, version = self.counters.version, "dropping a stale chunk");
                self.counters.chunks_dropped += 1;
                continue;
            }
            let mut chunk = chunk;
            if reads_privileged {
                let read = if privileged_critic { self.privileged_values(&mut chunk) } else { privileged_fits(&chunk) };
                if let Err(e) = read {
                    tracing::warn!(worker = %chunk.worker, "dropping a chunk whose privileged view this learner cannot read: {e}");
                    self.counters.chunks_dropped += 1;
                    continue;
                }
                buf.privileged.extend_from_slice(&chunk.privileged);
            }
            workers.insert(chunk.worker.clone());
            ep.add(&chunk);
            let norm = ppo.normalize_values.then_some(&self.value_norm);
            append_chunk(&mut buf, &chunk, ppo.gamma, ppo.lambda, norm);
            self.counters.chunks_used += 1;
            if buf.len() < ppo.buffer {
                continue;
            }
            // An update.
            let collected = buf.len() as u64;
            let progress = (self.counters.env_steps as f32 / total as f32).clamp(0.0, 1.0);
            let critic = self.prepare_value_targets(&mut buf, ppo.normalize_values);
            let stats = self.trainer.update(&buf, progress);
            buf.clear();
            // The update's own time is not the workers' silence.
            last_heard = Instant::now();
            self.counters.env_steps += collected;
            self.counters.updates += 1;
            self.counters.version += 1;
            let bytes = self.onnx()?;
            let update = PolicyUpdate {
                header: Header::new(now_ns(), "learner"),
                policy: policy.clone(),
                version: self.counters.version,
                sha256: String::new(),
                onnx: bytes,
            };
            let payload =
                cdr::encode(&update).map_err(|source| TrainError::Encode { what: "policy update", source })?;
            updates_pub.put(payload).wait().zenoh(|| format!("put the policy update on {update_key}"))?;
            let wall = self.counters.wall_time + started.elapsed().as_secs_f64();
            let ts = self.train_stats(&stats, &ep, collected, since.elapsed().as_secs_f32(), wall, workers.len());
            since = Instant::now();
            workers.clear();
            let ep_parts = ep.reward_fields();
            ep = EpisodeTally::default();
            if let Ok(p) = cdr::encode(&ts) {
                let _ = stats_pub.put(p).wait();
            }
            metrics.observe(&ts);
            let mut extra: Vec<(&str, f64)> = critic.fields().to_vec();
            if let (Some(aux), Some(explained)) = (stats.aux_loss, stats.aux_explained) {
                extra.push(("aux_loss", aux as f64));
                extra.push(("aux_explained", explained as f64));
            }
            extra.extend(ep_parts.iter().map(|(k, v)| (k.as_str(), *v)));
            write_json_line(&mut log, "update", &ts, &extra, &log_path)?;
            if self.opts.progress {
                eprintln!("{}, EV {:.2}", progress_line(&ts), critic.explained_variance);
            }
            if self.cfg.checkpoint.every_updates > 0
                && self.counters.updates.is_multiple_of(self.cfg.checkpoint.every_updates)
            {
                self.checkpoint(wall)?;
            }
            let eval_due =
                self.cfg.eval.every_updates > 0 && self.counters.updates.is_multiple_of(self.cfg.eval.every_updates);
            if eval_due && eval_running.as_ref().is_none_or(|h| h.is_finished()) {
                eval_running = Some(self.spawn_eval(session, rt, eval_tx.clone(), eval_stop.clone())?);
            }
        };
        if let Err(e) = sub.undeclare().wait() {
            tracing::debug!("undeclaring the rollout subscriber: {e}");
        }
        eval_stop.stop();
        if let Some(h) = eval_running.take() {
            let _ = h.join();
        }
        while let Ok((version, steps, results)) = eval_rx.try_recv() {
            self.log_eval(&mut log, version, steps, &results)?;
        }
        let wall = self.counters.wall_time + started.elapsed().as_secs_f64();
        self.checkpoint(wall)?;
        if let Err(e) = curve::write_svg(&log_path, &self.run.curve(), &self.cfg.run.name) {
            tracing::warn!("cannot draw the learning curve: {e}");
        }
        Ok(LearnerSummary { counters: RunCounters { wall_time: wall, ..self.counters }, finished })
    }

    /// With a privileged critic the chunk's values (and bootstrap values) are this learner's own,
    /// from its network with the privileged observations: the policy server runs the exported
    /// model, whose value is the plain critic head's.
    fn privileged_values(&self, c: &mut RolloutChunk) -> Result<(), String> {
        privileged_fits(c)?;
        let net = self.trainer.inference_net();
        let dev = Device::flex();
        let (tn, n) = (c.value.len(), c.n_envs as usize);
        let steps = net
            .forward_host_privileged(tn, &c.obstacle_map, &c.state, &c.command, Some(&c.privileged), &dev)
            .map_err(|e| e.to_string())?;
        let boot = net
            .forward_host_privileged(
                n,
                &c.bootstrap_obstacle_map,
                &c.bootstrap_state,
                &c.bootstrap_command,
                Some(&c.bootstrap_privileged),
                &dev,
            )
            .map_err(|e| e.to_string())?;
        c.value = steps.value;
        c.bootstrap_value = boot.value;
        Ok(())
    }

    fn spawn_eval(
        &self,
        session: &zenoh::Session,
        rt: &tokio::runtime::Handle,
        tx: mpsc::Sender<(u64, u64, Vec<ScenarioResult>)>,
        stop: Stop,
    ) -> Result<std::thread::JoinHandle<()>, TrainError> {
        let client =
            PolicyClient::new(session, &self.cfg.run.policy, Duration::from_millis(self.cfg.workers.act_timeout_ms))?;
        let (rt, sim, ecfg) = (rt.clone(), self.sim.clone(), self.cfg.eval.clone());
        let (version, steps) = (self.counters.version, self.counters.env_steps);
        std::thread::Builder::new()
            .name("dynav-eval".into())
            .spawn(move || {
                let mut results = Vec::new();
                for set in ecfg.sets(&sim) {
                    match evaluate(&client, &rt, &set, &stop, None) {
                        Ok(Some(e)) => results.push(e.result),
                        Ok(None) => return,
                        Err(e) => {
                            tracing::warn!(error = &e as &dyn std::error::Error, "evaluation failed");
                            return;
                        }
                    }
                }
                let _ = tx.send((version, steps, results));
            })
            .map_err(|source| TrainError::System { what: "cannot start the evaluation thread".into(), source })
    }

    fn log_eval(
        &self,
        log: &mut std::fs::File,
        version: u64,
        env_steps: u64,
        results: &[ScenarioResult],
    ) -> Result<(), TrainError> {
        let line = self.cfg.eval.log_line(version, env_steps, results);
        writeln!(log, "{line}").map_err(|e| TrainError::io(&self.run.log(), e))?;
        let summary: Vec<String> =
            results.iter().map(|r| format!("{} {:.0}%", r.scenario, r.summary.success_rate * 100.0)).collect();
        if self.opts.progress {
            eprintln!("eval v{version} @ {env_steps} steps: {}", summary.join("  "));
        }
        tracing::info!(version, env_steps, "evaluation: {}", summary.join(", "));
        if let Err(e) = curve::write_svg(&self.run.log(), &self.run.curve(), &self.cfg.run.name) {
            tracing::warn!("cannot draw the learning curve: {e}");
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn train_stats(
        &self,
        s: &UpdateStats,
        ep: &EpisodeTally,
        collected: u64,
        secs: f32,
        wall: f64,
        workers: usize,
    ) -> TrainStats {
        let n = ep.episodes.max(1) as f32;
        TrainStats {
            header: Header::new(now_ns(), "learner"),
            run: self.cfg.run.name.clone(),
            policy: self.cfg.run.policy.clone(),
            policy_version: self.counters.version,
            env_steps: self.counters.env_steps,
            total_env_steps: self.cfg.run.total_env_steps,
            updates: self.counters.updates,
            wall_time: wall,
            env_steps_per_s: collected as f32 / secs.max(1e-6),
            learner_samples_per_s: s.samples_per_s,
            episodes: ep.episodes,
            mean_return: ep.ret / n,
            success_rate: ep.success as f32 / n,
            collision_rate: ep.collision as f32 / n,
            timeout_rate: ep.timeout as f32 / n,
            mean_speed: ep.speed / n,
            policy_loss: s.policy_loss,
            value_loss: s.value_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            clip_fraction: s.clip_fraction,
            learning_rate: s.learning_rate,
            grad_norm: s.grad_norm,
            chunks_used: self.counters.chunks_used,
            chunks_dropped: self.counters.chunks_dropped,
            workers: workers as u32,
        }
    }
}

/// How well the critic predicted one buffer's returns, and the value-target statistics.
#[derive(Debug, Clone, Copy)]
struct CriticStats {
    explained_variance: f32,
    return_mean: f64,
    target_mean: f64,
    target_std: f64,
}

impl CriticStats {
    fn fields(&self) -> [(&'static str, f64); 4] {
        [
            ("explained_variance", self.explained_variance as f64),
            ("return_mean", self.return_mean),
            ("value_target_mean", self.target_mean),
            ("value_target_std", self.target_std),
        ]
    }
}

fn write_json_line<T: serde::Serialize>(
    log: &mut std::fs::File,
    kind: &str,
    v: &T,
    extra: &[(&str, f64)],
    path: &Path,
) -> Result<(), TrainError> {
    let mut value = serde_json::to_value(v).map_err(|source| TrainError::LogLine { kind: kind.to_string(), source })?;
    if let Some(o) = value.as_object_mut() {
        o.remove("header");
        o.insert("kind".into(), serde_json::Value::String(kind.into()));
        for (k, x) in extra {
            o.insert((*k).into(), serde_json::json!(x));
        }
    }
    writeln!(log, "{value}").map_err(|e| TrainError::io(path, e))
}

/// One progress line: steps, rate, return, success, ETA.
pub fn progress_line(s: &TrainStats) -> String {
    let frac = s.env_steps as f64 / s.total_env_steps.max(1) as f64;
    let eta = if s.env_steps_per_s > 0.0 {
        let left = s.total_env_steps.saturating_sub(s.env_steps) as f64 / s.env_steps_per_s as f64;
        format!("{}m{:02}s", (left / 60.0) as u64, (left % 60.0) as u64)
    } else {
        "?".into()
    };
    let width = 20;
    let filled = ((frac * width as f64) as usize).min(width);
    format!(
        "[{}{}] {:5.1}% {:>9}/{} steps | {:>6.0} steps/s | v{} | return {:>7.2} | success {:>3.0}% coll {:>3.0}% ({} ep) | kl {:.4} | ETA {eta}",
        "#".repeat(filled),
        "-".repeat(width - filled),
        frac * 100.0,
        s.env_steps,
        s.total_env_steps,
        s.env_steps_per_s,
        s.policy_version,
        s.mean_return,
        s.success_rate * 100.0,
        s.collision_rate * 100.0,
        s.episodes,
        s.approx_kl,
    )
}

#[derive(Debug, Default)]
struct EpisodeTally {
    episodes: u32,
    success: u32,
    collision: u32,
    timeout: u32,
    ret: f32,
    speed: f32,
    /// Reward parts ([`REWARD_PARTS`]) summed over the steps of the chunks that report them
    /// (every chunk of this version's workers; RolloutChunk's CDR has no optional fields, so
    /// workers and learner of different versions do not talk at all).
    reward_parts: [f64; REWARD_PARTS.len()],
    /// Steps of those chunks.
    part_steps: u64,
}

impl EpisodeTally {
    fn add(&mut self, c: &RolloutChunk) {
        for (i, &o) in c.episode_outcome.iter().enumerate() {
            self.episodes += 1;
            match o {
                RolloutChunk::OUTCOME_SUCCESS => self.success += 1,
                RolloutChunk::OUTCOME_COLLISION => self.collision += 1,
                _ => self.timeout += 1,
            }
            self.ret += c.episode_return.get(i).copied().unwrap_or(0.0);
            self.speed += c.episode_speed.get(i).copied().unwrap_or(0.0);
        }
        if c.reward_parts.len() == REWARD_PARTS.len() {
            for (sum, &p) in self.reward_parts.iter_mut().zip(&c.reward_parts) {
                *sum += f64::from(p);
            }
            self.part_steps += u64::from(c.steps) * u64::from(c.n_envs);
        }
    }

    /// Each reward part's mean per step, as `reward_NAME` log fields (none when no chunk
    /// carried them, e.g. a chunk from a test that leaves them empty).
    fn reward_fields(&self) -> Vec<(String, f64)> {
        if self.part_steps == 0 {
            return Vec::new();
        }
        let n = self.part_steps as f64;
        REWARD_PARTS.iter().zip(self.reward_parts).map(|(name, sum)| (format!("reward_{name}"), sum / n)).collect()
    }
}

/// Computes GAE over a (validated) chunk and appends its steps to `buf`.
pub fn append_chunk(buf: &mut RolloutBuffer, c: &RolloutChunk, gamma: f32, lambda: f32, norm: Option<&ValueNorm>) {
    let term: Vec<bool> = c.terminated.iter().map(|&x| x != 0).collect();
    let trunc: Vec<bool> = c.truncated.iter().map(|&x| x != 0).collect();
    // With value normalisation the network's values are in normalised units: GAE runs on raw ones.
    let raw = |v: &[f32]| -> Vec<f32> { v.iter().map(|&x| norm.map_or(x, |n| n.denormalize(x))).collect() };
    let (values, bootstrap) = (raw(&c.value), raw(&c.bootstrap_value));
    let (adv, ret) = gae(&c.reward, &values, &term, &trunc, &bootstrap, gamma, lambda);
    buf.maps.extend_from_slice(&c.obstacle_map);
    buf.states.extend_from_slice(&c.state);
    buf.commands.extend_from_slice(&c.command);
    buf.actions.extend_from_slice(&c.action);
    buf.log_probs.extend_from_slice(&c.log_prob);
    buf.values.extend_from_slice(&c.value);
    buf.advantages.extend(adv);
    buf.returns.extend(ret);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A session killed after update 3 but checkpointed at update 2 (env steps 20): resuming
    /// must drop update 3's line, the eval line of update 3 and the half-written line, and keep
    /// everything up to the checkpoint byte for byte: a line that is not JSON, one that is not
    /// UTF-8 and one without `env_steps` included. A fresh run appends to what is there.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn resuming_drops_the_log_lines_a_killed_session_wrote_after_its_checkpoint() {
        let up_to_ckpt: &[u8] = b"{\"kind\":\"update\",\"env_steps\":10}\n\
                                  {\"kind\":\"eval\",\"env_steps\":10,\"results\":[]}\n\
                                  not json, kept \xff\n\
                                  {\"kind\":\"note\"}\n\
                                  {\"kind\":\"update\",\"env_steps\":20}\n";
        let after: &[u8] =
            b"{\"kind\":\"update\",\"env_steps\":30}\n{\"kind\":\"eval\",\"env_steps\":30}\n{\"kind\":\"upd";
        let log = [up_to_ckpt, after].concat();
        assert_eq!(lines_up_to(&log, 20), (up_to_ckpt.to_vec(), 3));
        // Nothing after the checkpoint: nothing dropped.
        assert_eq!(lines_up_to(up_to_ckpt, 20), (up_to_ckpt.to_vec(), 0));
        // A whole last line at the checkpoint that lost only its newline is kept, mended.
        let unterminated = b"{\"kind\":\"update\",\"env_steps\":10}\n{\"kind\":\"update\",\"env_steps\":20}";
        assert_eq!(lines_up_to(unterminated, 20), ([unterminated.as_slice(), b"\n"].concat(), 0));

        let dir = std::env::temp_dir().join(format!("dynav-log-trim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunDir { dir: dir.clone() };
        // No log yet: created empty, on resume too.
        let (_, dropped) = run.open_log(Some(0)).unwrap();
        assert_eq!((dropped, std::fs::read(run.log()).unwrap()), (0, Vec::new()));
        std::fs::write(run.log(), &log).unwrap();
        // A fresh run touches nothing.
        let (_, dropped) = run.open_log(None).unwrap();
        assert_eq!((dropped, std::fs::read(run.log()).unwrap()), (0, log.clone()));
        let (mut file, dropped) = run.open_log(Some(20)).unwrap();
        assert_eq!(dropped, 3);
        writeln!(file, "{{\"kind\":\"update\",\"env_steps\":30}}").unwrap();
        drop(file);
        let text = std::fs::read(run.log()).unwrap();
        assert_eq!(text, [up_to_ckpt, b"{\"kind\":\"update\",\"env_steps\":30}\n"].concat());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "a temporary file was left");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// One env, two steps, the second terminal: with the values normalised (mean 5, std 2),
    /// GAE must see the raw values 6 and 4.
    #[test]
    fn gae_runs_on_denormalised_values() {
        let chunk = RolloutChunk {
            n_envs: 1,
            steps: 2,
            obstacle_map: vec![1.0; 2 * 1296],
            state: vec![0.0; 8],
            command: vec![0.0; 4],
            action: vec![0.0; 4],
            log_prob: vec![0.0; 2],
            value: vec![0.5, -0.5],
            reward: vec![1.0, -10.0],
            terminated: vec![0, 1],
            truncated: vec![0, 0],
            policy_version: vec![1, 1],
            bootstrap_value: vec![0.0],
            ..RolloutChunk::default()
        };
        let mut norm = ValueNorm::default();
        norm.update(&[3.0, 7.0]); // mean 5, population std 2
        let mut buf = RolloutBuffer::default();
        append_chunk(&mut buf, &chunk, 0.5, 1.0, Some(&norm));
        // delta_1 = -10 - 4 = -14; delta_0 = 1 + 0.5 * 4 - 6 = -3; A_0 = -3 + 0.5 * -14 = -10.
        assert_eq!(buf.advantages, vec![-10.0, -14.0]);
        assert_eq!(buf.returns, vec![-4.0, -10.0], "returns are raw: A + V_raw");
        assert_eq!(buf.values, vec![0.5, -0.5], "the behaviour values stay in network units for the clip");
        // Without normalisation the same numbers are taken as raw values.
        let mut raw = RolloutBuffer::default();
        append_chunk(&mut raw, &chunk, 0.5, 1.0, None);
        assert_eq!(raw.advantages, vec![1.0 + 0.5 * -0.5 - 0.5 + 0.5 * (-10.0 + 0.5), -9.5]);
    }

    fn options(dir: &Path, cfg: TrainConfig) -> LearnerOptions {
        LearnerOptions {
            run_dir: dir.to_path_buf(),
            config: cfg,
            sim: SimConfig::default(),
            resume: false,
            total_env_steps: None,
            progress: false,
        }
    }

    /// `[ppo] aux_dynamic` without an auxiliary head would change nothing: refused, by name.
    #[test]
    fn aux_dynamic_without_an_auxiliary_head_is_refused() {
        let tmp = std::env::temp_dir().join(format!("dynav-aux-dynamic-{}", std::process::id()));
        let mut cfg = TrainConfig { net: crate::NetConfig::preset(crate::config::Preset::Tiny), ..Default::default() };
        cfg.ppo.aux_dynamic = 2;
        let e = Learner::prepare(options(&tmp, cfg.clone())).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("aux_dynamic") && e.contains("nothing would change"), "{e}");
        cfg.net.aux_privileged = vec![8];
        assert!(Learner::prepare(options(&tmp, cfg)).is_ok());
        let _ = std::fs::remove_dir_all(&tmp);
    }

    /// A fine-tuning run starts from the source's weights and value statistics, with its own
    /// fresh counters and optimiser; a source with another network is refused by name.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn init_from_copies_the_weights_and_refuses_another_network() {
        let tmp = std::env::temp_dir().join(format!("dynav-init-from-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let mut cfg = TrainConfig { net: crate::NetConfig::preset(crate::config::Preset::Tiny), ..Default::default() };
        cfg.run.seed = 3;
        let mut source = Learner::prepare(options(&tmp.join("a"), cfg.clone())).unwrap();
        source.value_norm.update(&[2.0, 4.0, 9.0]);
        source.counters.env_steps = 12_345;
        source.counters.version = 7;
        source.trainer.adam.t = 99;
        source.checkpoint(1.0).unwrap();
        let ckpt = source.run.checkpoint();

        let mut fresh = cfg.clone();
        fresh.run.seed = 4;
        let other = Learner::prepare(options(&tmp.join("b"), fresh.clone())).unwrap();
        assert_ne!(other.trainer.params, source.trainer.params, "another seed draws other weights");
        fresh.run.init_from = Some(ckpt.display().to_string());
        let tuned = Learner::prepare(options(&tmp.join("c"), fresh.clone())).unwrap();
        assert_eq!(tuned.trainer.params, source.trainer.params);
        assert_eq!(tuned.value_norm, source.value_norm);
        assert_eq!((tuned.counters.version, tuned.counters.env_steps, tuned.trainer.adam.t), (1, 0, 0));
        assert!(tuned.trainer.adam.m.iter().chain(&tuned.trainer.adam.v).all(|x| *x == 0.0));
        assert!(tuned.run.config().exists());
        let written = std::fs::read_to_string(tuned.run.config()).unwrap();
        assert!(written.contains("init_from"), "the run's config.toml says where it started: {written}");

        // Another init_log_std: the same weights, the log-std (the last two plain parameters) reset.
        let mut quieter = fresh.clone();
        quieter.net.init_log_std = -1.0;
        let q = Learner::prepare(options(&tmp.join("g"), quieter)).unwrap();
        let n = q.trainer.params.len();
        assert_eq!(&q.trainer.params[..n - 2], &source.trainer.params[..n - 2]);
        assert_eq!(&q.trainer.params[n - 2..], &[-1.0, -1.0]);
        assert_eq!(q.trainer.inference_net().log_std.val().into_data().try_to_vec::<f32>().unwrap(), vec![-1.0, -1.0]);

        // Adding a privileged critic: the source's weights are the prefix, the branch is new.
        let mut critic = fresh.clone();
        critic.net.privileged_critic = vec![32];
        let mut with = Learner::prepare(options(&tmp.join("e"), critic.clone())).unwrap();
        let n = source.trainer.params.len();
        assert!(with.trainer.params.len() > n);
        assert_eq!(&with.trainer.params[..n], &source.trainer.params[..]);
        assert_eq!(with.value_norm, source.value_norm);
        // Adding an auxiliary head: the same prefix, the actor and critic unchanged.
        let mut aux = fresh.clone();
        aux.net.aux_privileged = vec![16];
        let with_aux = Learner::prepare(options(&tmp.join("k"), aux.clone())).unwrap();
        assert!(with_aux.trainer.params.len() > n);
        assert_eq!(&with_aux.trainer.params[..n], &source.trainer.params[..]);
        // ... and a checkpoint with one may not have a privileged critic added (it would come
        // before the head's parameters).
        let mut with_aux = with_aux;
        with_aux.checkpoint(1.0).unwrap();
        let mut both = aux;
        both.net.privileged_critic = vec![8];
        both.run.init_from = Some(with_aux.run.checkpoint().display().to_string());
        let e = Learner::prepare(options(&tmp.join("l"), both)).unwrap_err();
        assert!(e.to_string().contains("auxiliary head"), "{e}");
        // Adding the range-rate channel: the source's outputs, since the new channel's first-layer
        // weights start at zero (a wrong layout would mix the source's weights up).
        let mut rate = fresh.clone();
        rate.net.range_rate = Some(crate::config::RangeRate::default());
        let widened = Learner::prepare(options(&tmp.join("h"), rate)).unwrap();
        assert_eq!(widened.trainer.params.len(), source.trainer.params.len() + 4 * 9);
        let dev = crate::cpu_device();
        let k = 5;
        let maps: Vec<f32> = (0..k * 1296).map(|i| ((i * 7919) % 1000) as f32 / 999.0).collect();
        let states: Vec<f32> = (0..k * 4).map(|i| (i as f32 * 0.37).sin() * 4.0).collect();
        let commands: Vec<f32> = (0..k * 2).map(|i| (i as f32 * 1.3).cos() * 9.0).collect();
        let a = source.trainer.inference_net().forward_host(k, &maps, &states, &commands, &dev).unwrap();
        let b = widened.trainer.inference_net().forward_host(k, &maps, &states, &commands, &dev).unwrap();
        let close = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-5);
        assert!(close(&a.accel_mean, &b.accel_mean) && close(&a.value, &b.value), "{a:?} {b:?}");
        assert!(a.accel_mean.iter().any(|v| v.abs() > 1e-4), "the outputs are not all zero: {a:?}");

        // A widened checkpoint may start a run that reads the channel anew (lag, neighbours,
        // surface):
        // the same weights.
        let mut widened = widened;
        widened.checkpoint(1.0).unwrap();
        let mut reread = fresh.clone();
        reread.net.range_rate = Some(crate::config::RangeRate { lag: 1, neighbours: 1, ..Default::default() });
        reread.run.init_from = Some(widened.run.checkpoint().display().to_string());
        let r = Learner::prepare(options(&tmp.join("j"), reread.clone())).unwrap();
        assert_eq!(r.trainer.params, widened.trainer.params);

        // Rates of another column period than the simulator's are refused.
        let mut slow = fresh.clone();
        slow.net.range_rate = Some(crate::config::RangeRate { column_s: 0.1, ..Default::default() });
        let e = Learner::prepare(options(&tmp.join("i"), slow)).unwrap_err();
        assert!(e.to_string().contains("control_hz"), "{e}");

        // ... but a checkpoint with one does not start a run with another.
        with.checkpoint(1.0).unwrap();
        let mut other_critic = critic;
        other_critic.net.privileged_critic = vec![16];
        other_critic.run.init_from = Some(with.run.checkpoint().display().to_string());
        let e = Learner::prepare(options(&tmp.join("f"), other_critic)).unwrap_err();
        assert!(e.to_string().contains("network differs"), "{e}");

        let mut small = fresh;
        small.net = crate::NetConfig::preset(crate::config::Preset::Small);
        let e = Learner::prepare(options(&tmp.join("d"), small)).unwrap_err();
        assert!(e.to_string().contains("network differs"), "{e}");
        let _ = std::fs::remove_dir_all(&tmp);
    }
}
