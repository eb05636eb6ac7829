//! Distillation of a hand-written pilot into the policy network with DAgger (issue 10 item 4),
//! the start of a PPO fine-tune (`[run] init_from` on the checkpoint it writes).
//!
//! Each iteration `k` flies the run's training scenario on `envs` envs for `samples` decisions.
//! At every decision the teacher (a [`Pilot`], by default the FAPP-like planner, which sees only
//! the lidar point cloud) labels the state with its action, and the drone flies the teacher's
//! action with probability `beta^k` and the student's deterministic action otherwise (so
//! iteration 0 is behaviour cloning on the teacher's own flights, later ones gather the
//! student's own states). The labelled decisions of all iterations are kept (the DAgger
//! aggregate) and the student is fitted to them for `epochs` passes with Adam:
//!
//! ```text
//! loss = mean |tanh(mu) - a_teacher|^2  +  value_coef * mean (V - G_norm)^2
//! ```
//!
//! `G_norm` are the discounted returns of the flown episodes (the PPO config's `gamma`), in the
//! units of the value statistics the checkpoint carries, so that the critic of the PPO fine-tune
//! starts warm. The learned log-std is left as it is (the fine-tune's `init_log_std` sets it).
//!
//! Measured per iteration, into the run's `log.jsonl` (`"kind":"distill"`): the student's error
//! on the new decisions before it is fitted to them (a held-out error on its own states), the
//! label variance (the error of answering the mean label), the fitted error on the aggregate,
//! the critic's explained variance, the success of the collection's episodes and, if `[eval]`
//! asks for it, the deterministic evaluation of the student.

use crate::checkpoint::{Checkpoint, CheckpointMeta, RunCounters};
use crate::net::{NetError, PolicyNet};
use crate::ppo::{
    explained_variance, flatten_params, gradient_step, load_params, observation_tensors, Adam, ValueNorm,
};
use crate::train::{TrainConfig, TrainError};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dynav_proto::msg::dynav_msgs::{COMMAND_LEN, OBS_MAP_COLS, OBS_MAP_LEN, OBS_MAP_ROWS, STATE_LEN};
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::env::Outcome;
use dynav_sim::planner::Pilot;
use dynav_sim::vec_env::VecEnv;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// `[distill]` of a training config: DAgger from a hand-written pilot (`dynav train distill`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistillConfig {
    /// The teacher: a `dynav eval --planner` name (`fapp`, `privileged`, `sensor`, ...).
    pub teacher: String,
    /// DAgger iterations (collect, then fit).
    pub iterations: usize,
    /// Labelled decisions collected per iteration.
    pub samples: usize,
    /// Iteration k flies the teacher's action with probability `beta^k` (k from 0), the
    /// student's otherwise.
    pub beta: f32,
    /// Passes over the aggregate per iteration.
    pub epochs: usize,
    /// Adam's learning rate.
    pub learning_rate: f32,
    /// Decisions per Adam step.
    pub minibatch: usize,
    /// Weight of the critic's warm-up loss on the flown returns (0 = leave the critic alone).
    pub value_coef: f32,
    /// Envs flown together.
    pub envs: usize,
    /// Softmin temperature of a sampling teacher's choice (0: its cheapest candidate, the
    /// baseline's behaviour; above 0: a cost-weighted average, smoother labels).
    pub teacher_temperature: f32,
    /// A FAPP-like teacher's cost per m/s of change from its previous velocity (commits to a
    /// side instead of flipping; 0 = the baseline's behaviour).
    pub teacher_commit: f32,
    /// Extra weight of a decision in the action loss when an obstacle is near: a decision's
    /// weight is `1 + near_weight * max(0, 1 - r / near_range_m)`, `r` the nearest range of the
    /// newest map column (0 = every decision counts the same).
    pub near_weight: f32,
    /// Range under which [`Self::near_weight`] starts to add, m.
    pub near_range_m: f32,
}

impl Default for DistillConfig {
    fn default() -> Self {
        Self {
            teacher: "fapp".into(),
            iterations: 4,
            samples: 60_000,
            beta: 0.5,
            epochs: 2,
            learning_rate: 3e-4,
            minibatch: 256,
            value_coef: 0.5,
            envs: 16,
            teacher_temperature: 0.0,
            teacher_commit: 0.0,
            near_weight: 0.0,
            near_range_m: 3.0,
        }
    }
}

impl DistillConfig {
    /// Checks the values and returns the teacher.
    ///
    /// # Errors
    /// [`TrainError::Config`] naming the first bad key.
    pub fn validate(&self) -> Result<Pilot, TrainError> {
        let bad = |m: String| Err(TrainError::Config(format!("[distill] {m}")));
        let mut teacher: Pilot = match self.teacher.parse() {
            Ok(p) => p,
            Err(e) => return bad(format!("teacher: {e}")),
        };
        if !(self.near_range_m > 0.0 && self.near_range_m.is_finite()) {
            return bad(format!("near_range_m must be positive, not {}", self.near_range_m));
        }
        for (k, v) in [
            ("teacher_temperature", self.teacher_temperature),
            ("teacher_commit", self.teacher_commit),
            ("near_weight", self.near_weight),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(format!("{k} must be >= 0, not {v}"));
            }
        }
        if self.teacher_temperature > 0.0 || self.teacher_commit > 0.0 {
            let name = teacher.name();
            match teacher.with_smoothing(self.teacher_temperature, self.teacher_commit) {
                Some(t) => teacher = t,
                None => {
                    return bad(format!("teacher_temperature and teacher_commit need a sampling teacher, not {name}"))
                }
            }
        }
        if self.iterations == 0 || self.samples == 0 || self.epochs == 0 || self.envs == 0 || self.minibatch == 0 {
            return bad("iterations, samples, epochs, envs and minibatch must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.beta) {
            return bad(format!("beta must be in [0, 1], not {}", self.beta));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(format!("learning_rate must be positive, not {}", self.learning_rate));
        }
        if !(self.value_coef >= 0.0 && self.value_coef.is_finite()) {
            return bad(format!("value_coef must be >= 0, not {}", self.value_coef));
        }
        Ok(teacher)
    }

    /// The action-loss weight of a decision whose nearest obstacle is `nearest_m` away.
    pub fn weight(&self, nearest_m: f32) -> f32 {
        1.0 + self.near_weight * (1.0 - nearest_m / self.near_range_m).max(0.0)
    }

    /// The teacher's share of the actions flown in iteration `k`.
    pub fn teacher_share(&self, k: usize) -> f32 {
        self.beta.powi(k as i32)
    }
}

/// The labelled decisions: observations, the teacher's actions, and the flown returns.
#[derive(Debug, Clone, Default)]
pub struct Dataset {
    /// `[S, 1296]` maps.
    pub maps: Vec<f32>,
    /// `[S, 4]` states.
    pub states: Vec<f32>,
    /// `[S, 2]` commands.
    pub commands: Vec<f32>,
    /// `[S, 2]` teacher actions in [-1, 1].
    pub labels: Vec<f32>,
    /// Discounted return from each decision (NaN while its episode is still being flown).
    pub returns: Vec<f32>,
    /// Nearest range in the newest map column, m (`d_max` when nothing is seen).
    pub nearest: Vec<f32>,
}

impl Dataset {
    /// Decisions held.
    pub fn len(&self) -> usize {
        self.returns.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }

    /// Mean squared distance of the labels of `idx` to their mean (per action, summed over
    /// its two components): the error of a student that answers the mean label.
    pub fn label_variance(&self, idx: &[usize]) -> f64 {
        let n = idx.len().max(1) as f64;
        let mean = |c: usize| idx.iter().map(|&i| self.labels[2 * i + c] as f64).sum::<f64>() / n;
        let (mx, my) = (mean(0), mean(1));
        idx.iter()
            .map(|&i| (self.labels[2 * i] as f64 - mx).powi(2) + (self.labels[2 * i + 1] as f64 - my).powi(2))
            .sum::<f64>()
            / n
    }
}

/// Discounted returns of one episode's rewards (`G_t = r_t + gamma G_{t+1}`, 0 after the last).
pub fn discounted_returns(rewards: &[f32], gamma: f32) -> Vec<f32> {
    let mut out = vec![0.0; rewards.len()];
    let mut g = 0.0f32;
    for (o, r) in out.iter_mut().zip(rewards).rev() {
        g = r + gamma * g;
        *o = g;
    }
    out
}

/// What one collection flew.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CollectStats {
    /// Decisions labelled.
    pub decisions: u64,
    /// Share of them that flew the teacher's action.
    pub teacher_share: f64,
    /// Episodes that ended.
    pub episodes: u64,
    /// Of them, reached the goal.
    pub successes: u64,
    /// Mean time per decision of the teacher, ms (perception included).
    pub teacher_ms: f64,
}

/// The envs, one teacher per env (the FAPP-like one keeps tracks), and each env's episode so far.
pub struct Collector {
    venv: VecEnv,
    teachers: Vec<Pilot>,
    /// Per env: (dataset index, reward) of each decision of the episode being flown.
    pending: Vec<Vec<(usize, f32)>>,
    rng: ChaCha8Rng,
    gamma: f32,
    d_max: f32,
}

/// The nearest range of a map's newest column (column 0 of each sector row), m.
pub fn nearest_range(map: &[f32], d_max: f32) -> f32 {
    map.iter().step_by(OBS_MAP_COLS).take(OBS_MAP_ROWS).fold(1.0f32, |a, &x| a.min(x)) * d_max
}

impl std::fmt::Debug for Collector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Collector").field("envs", &self.venv.len()).finish()
    }
}

impl Collector {
    /// `envs` envs of the run's scenario seeded from `seed`, each with its own `teacher`.
    ///
    /// # Errors
    /// [`TrainError::Sim`] if the envs cannot be built.
    pub fn new(
        sim: Arc<SimConfig>,
        scenario: dynav_sim::scenario::Scenario,
        teacher: Pilot,
        envs: usize,
        seed: u64,
        gamma: f32,
    ) -> Result<Self, TrainError> {
        let teacher = teacher.for_sim(&sim);
        let d_max = sim.encoder.d_max;
        let venv = VecEnv::new(sim, scenario, envs, seed, 0)?;
        Ok(Self {
            teachers: vec![teacher; envs],
            pending: vec![Vec::new(); envs],
            venv,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xD1_57_11),
            gamma,
            d_max,
        })
    }

    /// Labels every env's current state with its teacher, the envs split over the cores.
    fn label(&mut self) -> Vec<[f32; 2]> {
        let n = self.venv.len();
        let threads = std::thread::available_parallelism().map_or(1, |t| t.get()).clamp(1, n);
        let per = n.div_ceil(threads);
        let venv = &self.venv;
        let mut out = vec![[0.0f32; 2]; n];
        std::thread::scope(|s| {
            for (c, (teachers, labels)) in self.teachers.chunks_mut(per).zip(out.chunks_mut(per)).enumerate() {
                s.spawn(move || {
                    for (j, (t, l)) in teachers.iter_mut().zip(labels.iter_mut()).enumerate() {
                        *l = t.act(venv.env(c * per + j));
                    }
                });
            }
        });
        out
    }

    /// Flies `decisions` decisions (rounded up to whole steps of all envs) into `data`: the
    /// teacher's action with probability `teacher_share`, else `student`'s deterministic one.
    ///
    /// # Errors
    /// [`TrainError::Sim`] if an env fails, [`TrainError::Net`] if the student cannot run.
    pub fn collect(
        &mut self,
        student: &PolicyNet,
        device: &Device,
        teacher_share: f32,
        decisions: usize,
        data: &mut Dataset,
        stop: &Stop,
    ) -> Result<CollectStats, TrainError> {
        let n = self.venv.len();
        let mut stats = CollectStats::default();
        let (mut flown_by_teacher, mut teacher_time) = (0u64, std::time::Duration::ZERO);
        while (stats.decisions as usize) < decisions && !stop.is_stopped() {
            let t = std::time::Instant::now();
            let labels = self.label();
            teacher_time += t.elapsed();
            let b = self.venv.batch();
            let student_actions = if teacher_share < 1.0 {
                student.forward_host(n, &b.maps, &b.states, &b.commands, device)?.accel_mean
            } else {
                Vec::new()
            };
            let mut actions = labels.clone();
            for (i, a) in actions.iter_mut().enumerate() {
                if self.rng.random::<f32>() < teacher_share {
                    flown_by_teacher += 1;
                } else {
                    *a = [student_actions[2 * i], student_actions[2 * i + 1]];
                }
                let k = data.len();
                data.maps.extend_from_slice(&b.maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN]);
                data.states.extend_from_slice(&b.states[i * STATE_LEN..(i + 1) * STATE_LEN]);
                data.commands.extend_from_slice(&b.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN]);
                data.labels.extend_from_slice(&labels[i]);
                data.returns.push(f32::NAN);
                data.nearest.push(nearest_range(&b.maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN], self.d_max));
                self.pending[i].push((k, 0.0));
            }
            let b = self.venv.step(&actions)?;
            for (i, p) in self.pending.iter_mut().enumerate() {
                if let Some(last) = p.last_mut() {
                    last.1 = b.rewards[i];
                }
                if b.terminated[i] || b.truncated[i] {
                    let rewards: Vec<f32> = p.iter().map(|&(_, r)| r).collect();
                    for (&(k, _), g) in p.iter().zip(discounted_returns(&rewards, self.gamma)) {
                        data.returns[k] = g;
                    }
                    p.clear();
                }
            }
            for (_, m) in &b.finished {
                stats.episodes += 1;
                stats.successes += u64::from(m.outcome == Outcome::Success);
            }
            stats.decisions += n as u64;
        }
        stats.teacher_share = flown_by_teacher as f64 / stats.decisions.max(1) as f64;
        stats.teacher_ms = teacher_time.as_secs_f64() * 1e3 / stats.decisions.max(1) as f64;
        Ok(stats)
    }
}

/// Errors of one fit, measured on the decisions it was given.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FitStats {
    /// Mean squared action error over the last pass.
    pub action_mse: f64,
    /// Critic's explained variance of the normalised returns over the last pass.
    pub value_ev: f32,
    /// Adam steps taken.
    pub steps: u64,
}

/// The student's mean squared action error on `idx` of `data` (no gradients).
///
/// # Errors
/// [`TrainError::Net`] if the network cannot run.
pub fn action_mse(net: &PolicyNet, data: &Dataset, idx: &[usize], device: &Device) -> Result<f64, TrainError> {
    let mut sum = 0.0f64;
    for chunk in idx.chunks(1024) {
        let (m, s, c) = observation_tensors(&data.maps, &data.states, &data.commands, chunk, device);
        let (mu, _, _) = net.forward_heads(m, s, c);
        let mean = mu.tanh().into_data().try_into_vec::<f32>().map_err(|e| NetError::Read(format!("{e:?}")))?;
        for (j, &i) in chunk.iter().enumerate() {
            let dx = (mean[2 * j] - data.labels[2 * i]) as f64;
            let dy = (mean[2 * j + 1] - data.labels[2 * i + 1]) as f64;
            sum += dx * dx + dy * dy;
        }
    }
    Ok(sum / idx.len().max(1) as f64)
}

/// The student and its optimiser.
#[derive(Debug)]
pub struct Student {
    /// The network, on the autodiff device.
    pub net: PolicyNet,
    /// Its parameters, flattened.
    pub params: Vec<f32>,
    /// Adam's state.
    pub adam: Adam,
    /// Statistics of the value targets (saved with the checkpoint for the fine-tune).
    pub value_norm: ValueNorm,
    device: Device,
}

impl Student {
    /// A student with `net`'s weights (trainable on `device`, an autodiff device).
    pub fn new(net: PolicyNet, device: Device) -> Self {
        let params = flatten_params(&net);
        let adam = Adam::new(params.len(), 0.9, 0.999, 1e-8);
        Self { net, params, adam, value_norm: ValueNorm::default(), device }
    }

    /// The network without the autodiff graph, for collection and scoring.
    pub fn inference(&self) -> PolicyNet {
        self.net.valid()
    }

    /// Loads `params` (a checkpoint's) into the student.
    ///
    /// # Errors
    /// [`TrainError::Params`] if they do not fit the network.
    pub fn restore(&mut self, params: Vec<f32>) -> Result<(), TrainError> {
        self.net = load_params(self.net.clone(), &params, true)?;
        self.adam = Adam::new(params.len(), 0.9, 0.999, 1e-8);
        self.params = params;
        Ok(())
    }

    /// `epochs` passes of minibatch Adam over every decision of `data` whose return is known
    /// (the critic's targets; decisions of unfinished episodes train the actor only).
    ///
    /// # Errors
    /// [`TrainError::Params`] if a step cannot load the parameters back.
    pub fn fit(
        &mut self,
        data: &Dataset,
        cfg: &DistillConfig,
        rng: &mut ChaCha8Rng,
        stop: &Stop,
        mut on_pass: impl FnMut(usize, f64),
    ) -> Result<FitStats, TrainError> {
        let known: Vec<f32> = data.returns.iter().copied().filter(|g| g.is_finite()).collect();
        let mut norm = ValueNorm::default();
        norm.update(&known);
        self.value_norm = norm;
        let mut idx: Vec<usize> = (0..data.len()).collect();
        let mb = cfg.minibatch.min(idx.len().max(1));
        let mut stats = FitStats::default();
        for pass in 0..cfg.epochs {
            idx.shuffle(rng);
            let (mut se, mut count) = (0.0f64, 0usize);
            let (mut v_pred, mut v_target) = (Vec::new(), Vec::new());
            for chunk in idx.chunks_exact(mb) {
                if stop.is_stopped() {
                    return Ok(stats);
                }
                let n = chunk.len();
                let dev = &self.device;
                let (m, s, c) = observation_tensors(&data.maps, &data.states, &data.commands, chunk, dev);
                let (mu, _, value) = self.net.forward_heads(m, s, c);
                let labels: Vec<f32> =
                    chunk.iter().flat_map(|&i| [data.labels[2 * i], data.labels[2 * i + 1]]).collect();
                let diff = mu.tanh() - Tensor::<2>::from_data(TensorData::new(labels, [n, 2]), dev);
                let per_action = diff.powi_scalar(2).sum_dim(1);
                se += per_action.clone().sum().into_scalar::<f32>() as f64;
                count += n;
                let mut loss = if cfg.near_weight > 0.0 {
                    let w: Vec<f32> = chunk.iter().map(|&i| cfg.weight(data.nearest[i])).collect();
                    let total = w.iter().sum::<f32>();
                    (per_action * Tensor::<2>::from_data(TensorData::new(w, [n, 1]), dev)).sum().div_scalar(total)
                } else {
                    per_action.mean()
                };
                if cfg.value_coef > 0.0 {
                    let (targets, mask): (Vec<f32>, Vec<f32>) = chunk
                        .iter()
                        .map(|&i| {
                            let g = data.returns[i];
                            if g.is_finite() {
                                (norm.normalize(g), 1.0)
                            } else {
                                (0.0, 0.0)
                            }
                        })
                        .unzip();
                    let known_here = mask.iter().sum::<f32>();
                    if known_here > 0.0 {
                        let pred = value.clone().into_data().try_into_vec::<f32>().unwrap_or_default();
                        for ((p, t), k) in pred.iter().zip(&targets).zip(&mask) {
                            if *k > 0.0 {
                                v_pred.push(*p);
                                v_target.push(*t);
                            }
                        }
                        let t = Tensor::<2>::from_data(TensorData::new(targets, [n, 1]), dev);
                        let w = Tensor::<2>::from_data(TensorData::new(mask, [n, 1]), dev);
                        let v_loss = ((value - t).powi_scalar(2) * w).sum().div_scalar(known_here);
                        loss = loss + v_loss.mul_scalar(cfg.value_coef);
                    }
                }
                let grads = loss.backward();
                self.net =
                    gradient_step(self.net.clone(), &grads, &mut self.params, &mut self.adam, 1.0, cfg.learning_rate)?
                        .0;
                stats.steps += 1;
            }
            stats.action_mse = se / count.max(1) as f64;
            stats.value_ev = explained_variance(&v_pred, &v_target);
            on_pass(pass, stats.action_mse);
        }
        Ok(stats)
    }

    /// The checkpoint a PPO run can start from (`[run] init_from`): the weights, a fresh
    /// optimiser, the value statistics, and `cfg` as the config whose `[net]` they fit.
    pub fn checkpoint(&self, cfg: &TrainConfig, counters: RunCounters) -> Checkpoint {
        let meta = CheckpointMeta {
            config_toml: cfg.to_toml(),
            counters,
            adam_t: 0,
            rng_seed: [0; 32],
            rng_stream: 0,
            rng_word_pos: "0".into(),
            params: 0,
            value_norm: Some(self.value_norm),
        };
        let fresh = Adam::new(self.params.len(), 0.9, 0.999, 1e-8);
        Checkpoint::capture(meta, &self.params, &fresh, &ChaCha8Rng::seed_from_u64(cfg.run.seed))
    }
}

/// One iteration's line of the run's log.
#[derive(Debug, Clone, Serialize)]
pub struct IterationLog {
    /// Always `"distill"`.
    pub kind: &'static str,
    /// Iteration, from 0.
    pub iteration: usize,
    /// What the collection flew.
    pub collect: CollectStats,
    /// Decisions in the aggregate after it.
    pub aggregate: usize,
    /// The student's action error on the new decisions before fitting them.
    pub mse_new_before: f64,
    /// The new decisions' label variance (the error of answering their mean).
    pub label_variance_new: f64,
    /// Of the new decisions, the share with an obstacle within 2 m in the newest map column.
    pub near_share_new: f64,
    /// The student's action error on those before fitting them.
    pub mse_near_before: f64,
    /// Their label variance.
    pub label_variance_near: f64,
    /// The fit.
    pub fit: FitStats,
    /// Wall time of the run so far, s.
    pub wall_s: f64,
    /// The student's deterministic evaluation after the fit (scenario, success rate), if any.
    pub eval: Vec<(String, f64)>,
}

/// Builds the student for `cfg` (fresh, or from `[run] init_from`).
///
/// # Errors
/// [`TrainError`] if the network cannot be built, does not match the simulator, or the
/// checkpoint does not fit it.
pub fn student_for(cfg: &TrainConfig, sim: &SimConfig) -> Result<Student, TrainError> {
    crate::train::check_net_against_sim(&cfg.net, sim)?;
    let device = Device::flex().autodiff();
    let net = PolicyNet::new(&cfg.net, sim.drone.a_max, cfg.run.seed, &device)?;
    let mut student = Student::new(net, device);
    if let Some(from) = &cfg.run.init_from {
        let path = std::path::Path::new(from);
        let c = Checkpoint::load(path)?;
        let theirs = c.train_config(path)?;
        if theirs.net != cfg.net {
            return Err(TrainError::Checkpoint {
                path: from.clone(),
                detail: format!("its [net] {:?} differs from this run's {:?}", theirs.net, cfg.net),
            });
        }
        student.restore(c.params)?;
        tracing::info!("the student starts from {from}");
    }
    Ok(student)
}

/// What [`run`] needs.
#[derive(Debug, Clone)]
pub struct DistillOptions {
    /// Run directory (config.toml, sim.toml, checkpoint.bin, policy.onnx, log.jsonl).
    pub run_dir: std::path::PathBuf,
    /// The training config, with its `[distill]` section.
    pub config: TrainConfig,
    /// The simulator.
    pub sim: SimConfig,
}

/// An obstacle this close in the newest map column makes a decision "near" in the log, m.
pub const NEAR_M: f32 = 2.0;

/// What a distillation did.
#[derive(Debug, Clone, PartialEq)]
pub struct DistillSummary {
    /// Iterations completed.
    pub iterations: usize,
    /// Decisions labelled.
    pub decisions: u64,
    /// The checkpoint a PPO fine-tune starts from.
    pub checkpoint: std::path::PathBuf,
    /// Wall time, s.
    pub wall_s: f64,
    /// False if it was stopped before the last iteration.
    pub finished: bool,
}

/// Runs the DAgger iterations of `opts.config`'s `[distill]` into `opts.run_dir`. After every
/// iteration the student is written as `checkpoint.bin` (for `[run] init_from`) and
/// `policy.onnx`, its line appended to `log.jsonl` and handed to `on_line`; with `[eval]
/// every_updates > 0` it is evaluated on the `[eval]` episodes first. A stop ends the current
/// collection or pass and writes the student as it is.
///
/// # Errors
/// [`TrainError::Config`] without a `[distill]` section or in a directory that holds a run,
/// and any error of the envs, the network, the files or the evaluation.
pub fn run(
    opts: DistillOptions,
    rt: &tokio::runtime::Runtime,
    stop: &Stop,
    mut on_line: impl FnMut(&IterationLog),
) -> Result<DistillSummary, TrainError> {
    use crate::export::{write_onnx, ExportMeta};
    use crate::learner::RunDir;
    use dynav_eval::evaluate_model_file;
    use std::io::Write;
    let started = std::time::Instant::now();
    let cfg = &opts.config;
    let Some(d) = cfg.distill.clone() else {
        return Err(TrainError::Config("the config has no [distill] section: nothing to distil".into()));
    };
    let teacher = d.validate()?;
    let run = RunDir { dir: opts.run_dir.clone() };
    std::fs::create_dir_all(&run.dir).map_err(|e| TrainError::io(&run.dir, e))?;
    if run.checkpoint().exists() {
        return Err(TrainError::Config(format!(
            "{} already holds a run: a distillation starts afresh, so choose another --run-dir",
            run.dir.display()
        )));
    }
    let write =
        |path: std::path::PathBuf, text: String| std::fs::write(&path, text).map_err(|e| TrainError::io(&path, e));
    write(run.config(), cfg.to_toml())?;
    write(run.sim(), toml::to_string(&opts.sim).unwrap_or_default())?;
    let sim = Arc::new(opts.sim.clone());
    let mut student = student_for(cfg, &sim)?;
    let mut collector = Collector::new(sim.clone(), cfg.scenario()?, teacher, d.envs, cfg.run.seed, cfg.ppo.gamma)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.run.seed ^ 0x5EED_D157);
    let cpu = Device::flex();
    let mut data = Dataset::default();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run.log())
        .map_err(|e| TrainError::io(&run.log(), e))?;
    let mut summary =
        DistillSummary { iterations: 0, decisions: 0, checkpoint: run.checkpoint(), wall_s: 0.0, finished: false };
    for k in 0..d.iterations {
        if stop.is_stopped() {
            break;
        }
        let share = d.teacher_share(k);
        tracing::info!(iteration = k, teacher_share = share, "collecting {} decisions with {}", d.samples, d.teacher);
        let before = data.len();
        let inference = student.inference();
        let collect = collector.collect(&inference, &cpu, share, d.samples, &mut data, stop)?;
        let new: Vec<usize> = (before..data.len()).collect();
        let mse_new_before = action_mse(&inference, &data, &new, &cpu)?;
        let label_variance_new = data.label_variance(&new);
        let near: Vec<usize> = new.iter().copied().filter(|&i| data.nearest[i] < NEAR_M).collect();
        let near_share_new = near.len() as f64 / new.len().max(1) as f64;
        let mse_near_before = action_mse(&inference, &data, &near, &cpu)?;
        let label_variance_near = data.label_variance(&near);
        tracing::info!(
            iteration = k,
            success = collect.successes as f64 / collect.episodes.max(1) as f64,
            mse_new_before,
            label_variance_new,
            near_share_new,
            mse_near_before,
            teacher_ms = collect.teacher_ms,
            "collected; fitting {} decisions",
            data.len()
        );
        let fit = student.fit(&data, &d, &mut rng, stop, |pass, mse| {
            tracing::info!(iteration = k, pass, action_mse = mse, "pass done");
        })?;
        summary.decisions += collect.decisions;
        let counters = RunCounters {
            version: k as u64 + 1,
            env_steps: summary.decisions,
            updates: 0,
            chunks_used: 0,
            chunks_dropped: 0,
            wall_time: started.elapsed().as_secs_f64(),
        };
        student.checkpoint(cfg, counters).save(&run.checkpoint())?;
        let meta = ExportMeta::for_sim(cfg.run.policy.clone(), k as u64 + 1, &sim);
        write_onnx(&student.inference(), &meta, &run.model())?;
        let mut eval = Vec::new();
        if cfg.eval.every_updates > 0 && cfg.eval.episodes > 0 && !stop.is_stopped() {
            let (_, results) = evaluate_model_file(&run.model(), &cfg.eval.sets(&sim), stop, rt, |_| {})?;
            eval = results.iter().map(|e| (e.result.scenario.clone(), e.result.summary.success_rate)).collect();
        }
        let line = IterationLog {
            kind: "distill",
            iteration: k,
            collect,
            aggregate: data.len(),
            mse_new_before,
            label_variance_new,
            near_share_new,
            mse_near_before,
            label_variance_near,
            fit,
            wall_s: started.elapsed().as_secs_f64(),
            eval,
        };
        let text =
            serde_json::to_string(&line).map_err(|source| TrainError::LogLine { kind: "distill".into(), source })?;
        writeln!(log, "{text}").map_err(|e| TrainError::io(&run.log(), e))?;
        on_line(&line);
        summary.iterations = k + 1;
    }
    summary.finished = summary.iterations == d.iterations;
    summary.wall_s = started.elapsed().as_secs_f64();
    Ok(summary)
}

/// A uniformly drawn `[0, 1)` helper kept for tests of the mixing rule.
#[cfg(test)]
fn share_of(rng: &mut ChaCha8Rng, p: f32, n: usize) -> f64 {
    (0..n).filter(|_| rng.random::<f32>() < p).count() as f64 / n as f64
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dynav_sim::scenario::Scenario;

    #[test]
    fn returns_by_hand() {
        let g = discounted_returns(&[1.0, 0.0, 2.0], 0.5);
        assert_eq!(g, vec![1.0 + 0.5 * (0.0 + 0.5 * 2.0), 1.0, 2.0]);
        assert!(discounted_returns(&[], 0.9).is_empty());
    }

    #[test]
    fn teacher_share_decays_geometrically_and_the_rule_flies_it() {
        let c = DistillConfig { beta: 0.5, ..DistillConfig::default() };
        assert_eq!((c.teacher_share(0), c.teacher_share(1), c.teacher_share(3)), (1.0, 0.5, 0.125));
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert!((share_of(&mut rng, 0.25, 20_000) - 0.25).abs() < 0.02);
    }

    #[test]
    fn config_refuses_bad_values() {
        assert!(DistillConfig::default().validate().is_ok());
        for bad in [
            DistillConfig { teacher: "oracle".into(), ..DistillConfig::default() },
            DistillConfig { beta: 1.5, ..DistillConfig::default() },
            DistillConfig { samples: 0, ..DistillConfig::default() },
            DistillConfig { learning_rate: 0.0, ..DistillConfig::default() },
            DistillConfig { value_coef: f32::NAN, ..DistillConfig::default() },
            DistillConfig { teacher_temperature: -1.0, ..DistillConfig::default() },
            DistillConfig { teacher: "straight".into(), teacher_commit: 0.5, ..DistillConfig::default() },
            DistillConfig { near_weight: -1.0, ..DistillConfig::default() },
            DistillConfig { near_range_m: 0.0, ..DistillConfig::default() },
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains("[distill]"), "{e}");
        }
    }

    #[test]
    fn near_weight_and_nearest_range_by_hand() {
        let c = DistillConfig { near_weight: 4.0, near_range_m: 3.0, ..DistillConfig::default() };
        assert_eq!((c.weight(3.0), c.weight(10.0), c.weight(0.0)), (1.0, 1.0, 5.0));
        assert!((c.weight(1.5) - 3.0).abs() < 1e-6);
        assert_eq!(DistillConfig::default().weight(0.0), 1.0, "off by default");
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        assert_eq!(nearest_range(&m, 10.0), 10.0);
        m[7 * OBS_MAP_COLS + 3] = 0.05; // an older column: not the newest
        m[20 * OBS_MAP_COLS] = 0.25;
        assert_eq!(nearest_range(&m, 10.0), 2.5);
    }

    #[test]
    fn label_variance_by_hand() {
        let d = Dataset { labels: vec![1.0, 0.0, -1.0, 0.0, 0.0, 2.0], returns: vec![0.0; 3], ..Dataset::default() };
        // Mean (0, 2/3): squared distances 1 + 4/9, 1 + 4/9, 16/9.
        let want = (2.0 * (1.0 + 4.0 / 9.0) + 16.0 / 9.0) / 3.0;
        assert!((d.label_variance(&[0, 1, 2]) - want).abs() < 1e-9);
    }

    /// The collection labels every decision with the teacher's action for that state, flies the
    /// teacher when asked to, and fills the returns of every finished episode.
    #[test]
    fn collection_labels_with_the_teacher_and_fills_finished_returns() {
        let sim = Arc::new(SimConfig::default());
        let cfg = TrainConfig::embedded().unwrap();
        let student = student_for(&cfg, &sim).unwrap();
        let teacher: Pilot = "straight".parse().unwrap();
        let mut col = Collector::new(sim.clone(), Scenario::Benchmark(4), teacher.clone(), 4, 11, 0.99).unwrap();
        let mut data = Dataset::default();
        let stats = col.collect(&student.inference(), &Device::flex(), 1.0, 400, &mut data, &Stop::new()).unwrap();
        assert_eq!((stats.decisions, data.len()), (400, 400));
        assert_eq!(stats.teacher_share, 1.0);
        // The straight pilot reads only the observation, so its label is a function of it.
        let a_max = sim.drone.a_max;
        for i in (0..data.len()).step_by(37) {
            let m = &data.maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN];
            let want = teacher
                .act_on_observation(m, &data.states[4 * i..4 * i + 4], &data.commands[2 * i..2 * i + 2], a_max)
                .unwrap();
            assert_eq!([data.labels[2 * i], data.labels[2 * i + 1]], want, "decision {i}");
        }
        // Straight flights end within the 100 decisions of each env here or not at all; every
        // ended episode's returns are known, the rest are not yet.
        let known = data.returns.iter().filter(|g| g.is_finite()).count();
        assert_eq!(known > 0, stats.episodes > 0, "{stats:?}");
        // With the student flying, the teacher's share is about what was asked.
        let mut d2 = Dataset::default();
        let s2 = col.collect(&student.inference(), &Device::flex(), 0.0, 40, &mut d2, &Stop::new()).unwrap();
        assert_eq!(s2.teacher_share, 0.0);
    }

    /// Fitting lowers the action error towards labels the network can express.
    #[test]
    fn fitting_learns_the_labels() {
        let sim = SimConfig::default();
        let cfg = TrainConfig::embedded().unwrap();
        let mut student = student_for(&cfg, &sim).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // Labels that depend on the command: fly towards the goal at 0.6 of a_max; returns that
        // fall with the goal's distance (the default network reads the goal frame, so a value
        // can depend on the distance but not on the goal's bearing).
        let mut d = Dataset::default();
        for _ in 0..512 {
            let th: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let r: f32 = rng.random_range(2.0..10.0);
            d.maps.extend(std::iter::repeat_n(1.0, OBS_MAP_LEN));
            d.states.extend([0.0; 4]);
            d.commands.extend([r * th.cos(), r * th.sin()]);
            d.labels.extend([0.6 * th.cos(), 0.6 * th.sin()]);
            d.returns.push(10.0 - r);
            d.nearest.push(10.0);
        }
        let idx: Vec<usize> = (0..d.len()).collect();
        let dev = Device::flex();
        let before = action_mse(&student.inference(), &d, &idx, &dev).unwrap();
        let cfg_d = DistillConfig { epochs: 12, minibatch: 64, learning_rate: 1e-3, ..DistillConfig::default() };
        let fit = student.fit(&d, &cfg_d, &mut rng, &Stop::new(), |_, _| {}).unwrap();
        let after = action_mse(&student.inference(), &d, &idx, &dev).unwrap();
        assert!(after < 0.25 * before && after < 0.05, "before {before}, after {after}, {fit:?}");
        assert_eq!(fit.steps, 12 * 8);
        assert!(fit.value_ev > 0.5, "the critic learns the returns too: {fit:?}");
    }

    /// The whole command: every iteration writes its log line, a checkpoint that a PPO run can
    /// start from, and the model; a second run into the same directory is refused.
    #[test]
    fn a_run_writes_a_checkpoint_ppo_can_start_from() {
        let dir = std::env::temp_dir().join(format!("dynav-distill-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cfg = TrainConfig::embedded().unwrap();
        cfg.run.scenario = "4".into();
        cfg.eval.every_updates = 0;
        cfg.distill = Some(DistillConfig {
            teacher: "straight".into(),
            iterations: 2,
            samples: 64,
            epochs: 1,
            minibatch: 32,
            envs: 4,
            ..DistillConfig::default()
        });
        let rt = tokio::runtime::Runtime::new().unwrap();
        let opts = DistillOptions { run_dir: dir.clone(), config: cfg.clone(), sim: SimConfig::default() };
        let mut lines = Vec::new();
        let s = run(opts.clone(), &rt, &Stop::new(), |l| lines.push((l.iteration, l.aggregate))).unwrap();
        assert!(s.finished);
        assert_eq!((s.iterations, s.decisions), (2, 128));
        assert_eq!(lines, vec![(0, 64), (1, 128)]);
        let log = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
        assert_eq!(log.lines().filter(|l| l.contains("\"kind\":\"distill\"")).count(), 2, "{log}");
        assert!(dir.join("policy.onnx").exists());
        // A PPO run of the same [net] starts from the checkpoint.
        let mut ppo = TrainConfig::embedded().unwrap();
        ppo.run.init_from = Some(dir.join("checkpoint.bin").display().to_string());
        let c = Checkpoint::load(&dir.join("checkpoint.bin")).unwrap();
        assert!(c.meta.value_norm.is_some(), "the checkpoint carries the critic's target statistics");
        let student = student_for(&ppo, &SimConfig::default()).unwrap();
        assert_eq!(student.params, c.params, "the fine-tune starts at the distilled weights");
        let again = run(opts, &rt, &Stop::new(), |_| {}).unwrap_err().to_string();
        assert!(again.contains("already holds a run"), "{again}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_config_without_a_distill_section_is_refused() {
        let rt = tokio::runtime::Runtime::new().unwrap();
        let dir = std::env::temp_dir().join(format!("dynav-distill-none-{}", std::process::id()));
        let opts = DistillOptions { run_dir: dir, config: TrainConfig::embedded().unwrap(), sim: SimConfig::default() };
        let e = run(opts, &rt, &Stop::new(), |_| {}).unwrap_err().to_string();
        assert!(e.contains("no [distill] section"), "{e}");
    }
}
