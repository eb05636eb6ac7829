//! The Double-DQN baseline of Table III (issue 12; the paper's `uavdqn` adapted to our
//! observation): the same map, velocity and goal in, one of nine discrete accelerations out
//! ([`DQN_ACTIONS`]: hover and eight directions at `a_max`), trained off-policy from a replay
//! buffer with a target network and double-Q targets (van Hasselt et al., 2016):
//!
//! ```text
//! a*  = argmax_a Q_online(s', a)          (double; plain DQN: argmax_a Q_target(s', a))
//! y   = r + gamma * (1 - terminal) * Q_target(s', a*)
//! loss = mean huber(Q_online(s, a) - y)   (quadratic within huber_delta, linear outside)
//! ```
//!
//! The network is the policy network with `head = "q"` (`net`), so it has the same encoder and
//! trunk as the PPO policy and exports to the same ONNX contract: the exported model flies the
//! greedy action, and `dynav eval --model` evaluates it like any other policy.
//!
//! **The loop** (`dynav train dqn`, one process): `[dqn] envs` envs of the run's scenario act
//! epsilon-greedily (epsilon decays linearly from `epsilon_start` to `epsilon_end` over the first
//! `epsilon_fraction` of `[run] total_env_steps`); every transition goes into the replay buffer,
//! except those cut by the step limit (their next observation is the next episode's, and a
//! timeout is not a terminal state); after `learning_starts` env steps, one gradient step of
//! `batch` transitions per `train_every` env steps; the target network copies the online one
//! every `target_update` gradient steps. The reward is the simulator config's: the baseline's
//! reward terms are set there (`models/baselines/dqn/sim.toml`).
//!
//! **The replay buffer** stores each map as bytes (`round(255 x)`, the map being in [0, 1]):
//! 2.6 kB per transition instead of 10.4 kB, an error of at most 1/510 of `d_max` (2 cm).
//!
//! **Run directory** as PPO's (`learner::RunDir`): `config.toml`, `sim.toml`, `policy.onnx`,
//! `checkpoint.bin` (weights, Adam, counters), `log.jsonl` (`"kind":"update"` lines the learning
//! curve reads, `"kind":"eval"` lines), `curve.svg`. `--resume` continues from the checkpoint
//! with an empty replay buffer (it is not saved: 100k transitions are 260 MB), refilled for
//! `learning_starts` env steps before learning goes on.

use crate::checkpoint::{Checkpoint, CheckpointMeta, RunCounters};
use crate::config::Head;
use crate::learner::RunDir;
use crate::net::NetError;
use crate::net::{PolicyNet, DQN_ACTIONS};
use crate::ppo::{batch_tensors as tensors, flatten_params, gradient_step, load_params, Adam};
use crate::train::{TrainConfig, TrainError};
use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use dynav_proto::msg::dynav_msgs::{COMMAND_LEN, OBS_MAP_LEN, STATE_LEN};
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::env::Outcome;
use dynav_sim::vec_env::VecEnv;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::sync::Arc;
use std::time::Instant;

/// `[dqn]` of a training config (`dynav train dqn`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Envs flown in parallel.
    pub envs: usize,
    /// Replay buffer capacity, transitions.
    pub buffer: usize,
    /// Transitions per gradient step.
    pub batch: usize,
    /// Adam's learning rate.
    pub learning_rate: f32,
    /// Discount.
    pub gamma: f32,
    /// Double-Q targets (the online network picks the next action, the target network values
    /// it); `false` = plain DQN (the target network does both).
    pub double: bool,
    /// Env steps before the first gradient step.
    pub learning_starts: u64,
    /// Env steps per gradient step.
    pub train_every: u64,
    /// Gradient steps between copies of the online network into the target network.
    pub target_update: u64,
    /// Exploration rate at the start.
    pub epsilon_start: f32,
    /// Exploration rate after the decay.
    pub epsilon_end: f32,
    /// Share of `[run] total_env_steps` over which epsilon decays linearly.
    pub epsilon_fraction: f32,
    /// Huber loss threshold.
    pub huber_delta: f32,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Env steps between log lines.
    pub log_every: u64,
    /// Env steps between checkpoints (and exports of `policy.onnx`).
    pub checkpoint_every: u64,
    /// Env steps between evaluations by `[eval]` (0 = only at the end; `[eval] every_updates = 0`
    /// turns them off).
    pub eval_every: u64,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            envs: 16,
            buffer: 100_000,
            batch: 64,
            learning_rate: 2.5e-4,
            gamma: 0.99,
            double: true,
            learning_starts: 10_000,
            train_every: 16,
            target_update: 500,
            epsilon_start: 1.0,
            epsilon_end: 0.05,
            epsilon_fraction: 0.2,
            huber_delta: 1.0,
            max_grad_norm: 10.0,
            log_every: 20_480,
            checkpoint_every: 204_800,
            eval_every: 1_024_000,
        }
    }
}

impl DqnConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// [`TrainError::Config`] naming the key.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: &str| Err(TrainError::Config(format!("[dqn] {m}")));
        if self.envs == 0 || self.buffer == 0 || self.batch == 0 || self.train_every == 0 || self.target_update == 0 {
            return bad("envs, buffer, batch, train_every and target_update must be at least 1");
        }
        if self.batch > self.buffer {
            return bad("batch must not exceed buffer");
        }
        if self.log_every == 0 || self.checkpoint_every == 0 {
            return bad("log_every and checkpoint_every must be at least 1");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad("learning_rate must be positive");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma must be in [0, 1]");
        }
        for (name, v) in [
            ("epsilon_start", self.epsilon_start),
            ("epsilon_end", self.epsilon_end),
            ("epsilon_fraction", self.epsilon_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(&format!("{name} must be in [0, 1], got {v}"));
            }
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return bad("huber_delta must be positive");
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return bad("max_grad_norm must be positive");
        }
        Ok(())
    }

    /// Epsilon after `env_steps` of a run of `total` env steps.
    pub fn epsilon(&self, env_steps: u64, total: u64) -> f32 {
        let span = (self.epsilon_fraction as f64 * total as f64).max(1.0);
        let t = (env_steps as f64 / span).min(1.0) as f32;
        self.epsilon_start + t * (self.epsilon_end - self.epsilon_start)
    }
}

/// The regression targets of a batch: `y_i = r_i + gamma (1 - terminal_i) Q_target(s'_i, a*_i)`
/// with `a*_i = argmax_a Q_online(s'_i, a)` when `double`, else `argmax_a Q_target(s'_i, a)`.
/// `q_next_online` and `q_next_target` are `[B, actions]` row-major (`q_next_online` is
/// read only when `double`).
pub fn td_targets(
    rewards: &[f32],
    terminal: &[bool],
    q_next_online: &[f32],
    q_next_target: &[f32],
    actions: usize,
    gamma: f32,
    double: bool,
) -> Vec<f32> {
    let argmax = |row: &[f32]| row.iter().enumerate().fold(0, |best, (a, &q)| if q > row[best] { a } else { best });
    rewards
        .iter()
        .zip(terminal)
        .enumerate()
        .map(|(i, (&r, &done))| {
            if done {
                return r;
            }
            let target = &q_next_target[i * actions..(i + 1) * actions];
            let pick = if double { argmax(&q_next_online[i * actions..(i + 1) * actions]) } else { argmax(target) };
            r + gamma * target[pick]
        })
        .collect()
}

/// The mean Huber loss of `diff` (`0.5 d^2` within `delta`, `delta (|d| - delta / 2)` outside).
pub fn huber(diff: Tensor<2>, delta: f32) -> Tensor<1> {
    let abs = diff.abs();
    let quadratic = abs.clone().clamp_max(delta);
    let linear = abs - quadratic.clone();
    (quadratic.powi_scalar(2).mul_scalar(0.5) + linear.mul_scalar(delta)).mean()
}

/// One observation in host memory: map, state, command (the policy contract's layout).
#[derive(Debug, Clone, Copy)]
pub struct ObsRef<'a> {
    /// `[1, 36, 36]` map.
    pub map: &'a [f32],
    /// `[4]` state.
    pub state: &'a [f32],
    /// `[2]` command.
    pub command: &'a [f32],
}

/// A ring buffer of transitions `(s, a, r, s', terminal)`, the maps stored as bytes.
#[derive(Debug, Clone)]
pub struct Replay {
    capacity: usize,
    len: usize,
    next: usize,
    maps: Vec<u8>,
    next_maps: Vec<u8>,
    states: Vec<f32>,
    next_states: Vec<f32>,
    commands: Vec<f32>,
    next_commands: Vec<f32>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    terminal: Vec<bool>,
}

/// A sampled minibatch, maps back in [0, 1].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sample {
    /// `[B, 1, 36, 36]` maps of `s`.
    pub maps: Vec<f32>,
    /// `[B, 4]`.
    pub states: Vec<f32>,
    /// `[B, 2]`.
    pub commands: Vec<f32>,
    /// Maps of `s'`.
    pub next_maps: Vec<f32>,
    /// States of `s'`.
    pub next_states: Vec<f32>,
    /// Commands of `s'`.
    pub next_commands: Vec<f32>,
    /// `[B]` action indices.
    pub actions: Vec<usize>,
    /// `[B]` rewards.
    pub rewards: Vec<f32>,
    /// `[B]` terminal flags.
    pub terminal: Vec<bool>,
}

fn quantize(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn dequantize(b: u8) -> f32 {
    f32::from(b) / 255.0
}

impl Replay {
    /// An empty buffer of `capacity` transitions (allocated up front).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            len: 0,
            next: 0,
            maps: vec![0; capacity * OBS_MAP_LEN],
            next_maps: vec![0; capacity * OBS_MAP_LEN],
            states: vec![0.0; capacity * STATE_LEN],
            next_states: vec![0.0; capacity * STATE_LEN],
            commands: vec![0.0; capacity * COMMAND_LEN],
            next_commands: vec![0.0; capacity * COMMAND_LEN],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminal: vec![false; capacity],
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No transition held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds a transition, overwriting the oldest when full.
    pub fn push(&mut self, s: ObsRef<'_>, action: usize, reward: f32, next: ObsRef<'_>, terminal: bool) {
        let i = self.next;
        let put = |dst: &mut [u8], src: &[f32]| {
            for (d, &x) in dst.iter_mut().zip(src) {
                *d = quantize(x);
            }
        };
        put(&mut self.maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN], s.map);
        put(&mut self.next_maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN], next.map);
        self.states[i * STATE_LEN..(i + 1) * STATE_LEN].copy_from_slice(s.state);
        self.next_states[i * STATE_LEN..(i + 1) * STATE_LEN].copy_from_slice(next.state);
        self.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN].copy_from_slice(s.command);
        self.next_commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN].copy_from_slice(next.command);
        self.actions[i] = u8::try_from(action).unwrap_or(u8::MAX);
        self.rewards[i] = reward;
        self.terminal[i] = terminal;
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The transitions at `idx` (each below [`Self::len`]).
    pub fn gather(&self, idx: &[usize]) -> Sample {
        let mut s = Sample::default();
        for &i in idx {
            let m = i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN;
            s.maps.extend(self.maps[m.clone()].iter().map(|&b| dequantize(b)));
            s.next_maps.extend(self.next_maps[m].iter().map(|&b| dequantize(b)));
            s.states.extend_from_slice(&self.states[i * STATE_LEN..(i + 1) * STATE_LEN]);
            s.next_states.extend_from_slice(&self.next_states[i * STATE_LEN..(i + 1) * STATE_LEN]);
            s.commands.extend_from_slice(&self.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN]);
            s.next_commands.extend_from_slice(&self.next_commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN]);
            s.actions.push(usize::from(self.actions[i]));
            s.rewards.push(self.rewards[i]);
            s.terminal.push(self.terminal[i]);
        }
        s
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut ChaCha8Rng) -> Sample {
        let idx: Vec<usize> = (0..n).map(|_| rng.random_range(0..self.len.max(1))).collect();
        self.gather(&idx)
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, NetError> {
    t.into_data().try_into_vec::<f32>().map_err(|e| NetError::Read(format!("{e:?}")))
}

/// What one gradient step measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// The Huber loss.
    pub loss: f32,
    /// Mean `Q(s, a)` of the batch.
    pub mean_q: f32,
}

/// The online network (trainable), its Adam, and the target network.
#[derive(Debug)]
pub struct Dqn {
    /// The online network on the autodiff device.
    pub net: PolicyNet,
    /// Its parameters, flattened.
    pub params: Vec<f32>,
    /// Adam's state.
    pub adam: Adam,
    /// The target network (inference device).
    pub target: PolicyNet,
    device: Device,
    cpu: Device,
}

impl Dqn {
    /// The online network `net` (built on the autodiff `device`) and a target network equal to it.
    ///
    /// # Errors
    /// [`TrainError::Config`] if `net` has no Q head.
    pub fn new(net: PolicyNet, device: Device) -> Result<Self, TrainError> {
        if net.config.head != Head::Q {
            return Err(TrainError::Config("DQN trains a network with [net] head = \"q\"".into()));
        }
        let params = flatten_params(&net);
        let adam = Adam::new(params.len(), 0.9, 0.999, 1e-8);
        let target = net.valid();
        Ok(Self { net, params, adam, target, device, cpu: Device::flex() })
    }

    /// Loads `params` and Adam's state (a checkpoint's) into both networks.
    ///
    /// # Errors
    /// [`TrainError::Params`] if they do not fit.
    pub fn restore(&mut self, params: Vec<f32>, adam: Adam) -> Result<(), TrainError> {
        self.net = load_params(self.net.clone(), &params, true)?;
        self.params = params;
        self.adam = adam;
        self.sync_target()
    }

    /// The online network without the autodiff graph.
    pub fn inference(&self) -> PolicyNet {
        self.net.valid()
    }

    /// Copies the online network into the target network.
    ///
    /// # Errors
    /// [`TrainError::Params`] never for a consistent state.
    pub fn sync_target(&mut self) -> Result<(), TrainError> {
        self.target = load_params(self.target.clone(), &self.params, false)?;
        Ok(())
    }

    /// Epsilon-greedy actions for `n` observations: per observation the action index and the
    /// acceleration the env flies (network output units, world frame).
    ///
    /// # Errors
    /// [`TrainError::Net`] if a tensor cannot be read back.
    pub fn act(
        &self,
        maps: &[f32],
        states: &[f32],
        commands: &[f32],
        epsilon: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Vec<usize>, Vec<[f32; 2]>), TrainError> {
        let net = self.inference();
        let (m, s, c) = tensors(maps, states, commands, &self.cpu);
        let n = s.dims()[0];
        let q = net.forward_q(m, s, c.clone());
        let greedy = q
            .argmax(1)
            .reshape([n])
            .into_data()
            .convert::<i64>()
            .try_into_vec::<i64>()
            .map_err(|e| NetError::Read(format!("{e:?}")))?;
        let idx: Vec<usize> = (0..n)
            .map(|i| {
                if rng.random::<f32>() < epsilon {
                    rng.random_range(0..DQN_ACTIONS.len())
                } else {
                    greedy.get(i).map_or(0, |&a| usize::try_from(a).unwrap_or(0))
                }
            })
            .collect();
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(idx.iter().map(|&a| a as i64).collect::<Vec<_>>(), [n]),
            &self.cpu,
        );
        let a = host(net.q_actions(&c, index))?;
        Ok((idx, a.chunks_exact(2).map(|v| [v[0], v[1]]).collect()))
    }

    /// One gradient step on `batch` (see the module docs).
    ///
    /// # Errors
    /// [`TrainError::Params`], or [`TrainError::Net`] if a tensor cannot be read back.
    pub fn train_step(&mut self, batch: &Sample, cfg: &DqnConfig) -> Result<StepStats, TrainError> {
        let n = batch.rewards.len();
        let k = DQN_ACTIONS.len();
        let online = self.inference();
        let (m2, s2, c2) = tensors(&batch.next_maps[..], &batch.next_states[..], &batch.next_commands[..], &self.cpu);
        let q_next_target = host(self.target.forward_q(m2.clone(), s2.clone(), c2.clone()))?;
        let q_next_online = if cfg.double { host(online.forward_q(m2, s2, c2))? } else { Vec::new() };
        let y = td_targets(&batch.rewards, &batch.terminal, &q_next_online, &q_next_target, k, cfg.gamma, cfg.double);
        let dev = &self.device;
        let (m, s, c) = tensors(&batch.maps[..], &batch.states[..], &batch.commands[..], dev);
        let q = self.net.forward_q(m, s, c);
        let mut mask = vec![0.0f32; n * k];
        for (i, &a) in batch.actions.iter().enumerate() {
            mask[i * k + a.min(k - 1)] = 1.0;
        }
        let q_a = (q * Tensor::<2>::from_data(TensorData::new(mask, [n, k]), dev)).sum_dim(1);
        let mean_q = host(q_a.clone().mean())?.first().copied().unwrap_or(0.0);
        let loss = huber(q_a - Tensor::<2>::from_data(TensorData::new(y, [n, 1]), dev), cfg.huber_delta);
        let loss_value = host(loss.clone())?.first().copied().unwrap_or(0.0);
        let grads = loss.backward();
        let (net, _) = gradient_step(
            self.net.clone(),
            &grads,
            &mut self.params,
            &mut self.adam,
            cfg.max_grad_norm,
            cfg.learning_rate,
        )?;
        self.net = net;
        Ok(StepStats { loss: loss_value, mean_q })
    }
}

/// How to start `dynav train dqn`.
#[derive(Debug, Clone)]
pub struct DqnOptions {
    /// Run directory.
    pub run_dir: std::path::PathBuf,
    /// The training config with a `[dqn]` section (ignored on resume: the run's own is used,
    /// except `total_env_steps`, which `steps` may raise).
    pub config: TrainConfig,
    /// The simulator config (ignored on resume: the run's `sim.toml` is used).
    pub sim: SimConfig,
    /// Continue the run in `run_dir` from its checkpoint.
    pub resume: bool,
    /// On resume: the new total env steps.
    pub steps: Option<u64>,
}

/// One log line (`"kind":"update"`, read by the learning curve).
#[derive(Debug, Clone, Serialize)]
pub struct DqnLine {
    /// `"update"`.
    pub kind: &'static str,
    /// Env steps so far.
    pub env_steps: u64,
    /// Gradient steps so far.
    pub updates: u64,
    /// Exploration rate now.
    pub epsilon: f32,
    /// Transitions in the replay buffer.
    pub replay: usize,
    /// Mean Huber loss over the window.
    pub loss: f32,
    /// Mean `Q(s, a)` over the window.
    pub mean_q: f32,
    /// Episodes finished in the window.
    pub episodes: u64,
    /// Their mean return.
    pub mean_return: f64,
    /// Their success rate.
    pub success_rate: f64,
    /// Their collision rate.
    pub collision_rate: f64,
    /// Env steps per second over the window.
    pub env_steps_per_s: f64,
    /// Shares of the window's wall time spent choosing actions (the online network's forward
    /// pass), stepping the envs and in gradient steps.
    pub time_share: [f64; 3],
    /// Wall time of the run, s (all sessions).
    pub wall_s: f64,
    /// Each part of the reward equation's mean per env step over the window, as `reward_NAME`
    /// fields (`dynav_sim::reward::REWARD_PARTS`), as PPO's log lines have them.
    #[serde(flatten)]
    pub reward_parts: std::collections::BTreeMap<String, f64>,
}

/// The end of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct DqnSummary {
    /// Env steps done (all sessions).
    pub env_steps: u64,
    /// Gradient steps done.
    pub updates: u64,
    /// The checkpoint written last.
    pub checkpoint: std::path::PathBuf,
    /// Wall time of the run (all sessions), s.
    pub wall_s: f64,
    /// The budget was reached (not stopped).
    pub finished: bool,
}

#[derive(Default)]
struct Window {
    act_s: f64,
    env_s: f64,
    train_s: f64,
    loss: f64,
    q: f64,
    steps: u64,
    episodes: u64,
    returns: f64,
    successes: u64,
    collisions: u64,
    reward_parts: [f64; dynav_sim::reward::REWARD_PARTS.len()],
    env_steps: u64,
}

fn save(
    dqn: &Dqn,
    cfg: &TrainConfig,
    sim: &SimConfig,
    run: &RunDir,
    counters: RunCounters,
    rng: &ChaCha8Rng,
) -> Result<(), TrainError> {
    let meta = CheckpointMeta {
        config_toml: cfg.to_toml(),
        counters,
        adam_t: 0,
        rng_seed: [0; 32],
        rng_stream: 0,
        rng_word_pos: "0".into(),
        params: 0,
        value_norm: None,
    };
    Checkpoint::capture(meta, &dqn.params, &dqn.adam, rng).save(&run.checkpoint())?;
    let meta = crate::ExportMeta::for_sim(cfg.run.policy.clone(), counters.version, sim);
    crate::write_onnx(&dqn.inference(), &meta, &run.model())?;
    Ok(())
}

/// Trains (or resumes) a DQN run; `on_line` sees every log line.
///
/// # Errors
/// [`TrainError`] for a bad config, an unusable run directory, a failing env or file.
pub fn run(
    opts: DqnOptions,
    rt: &tokio::runtime::Runtime,
    stop: &Stop,
    mut on_line: impl FnMut(&DqnLine),
) -> Result<DqnSummary, TrainError> {
    use dynav_eval::evaluate_model_file;
    let session = Instant::now();
    let run = RunDir { dir: opts.run_dir.clone() };
    let (cfg, sim, checkpoint) = if opts.resume {
        let c = Checkpoint::load(&run.checkpoint())?;
        let mut cfg = TrainConfig::from_toml(&c.meta.config_toml)?;
        if let Some(s) = opts.steps {
            cfg.run.total_env_steps = cfg.run.total_env_steps.max(s);
        }
        let text = std::fs::read_to_string(run.sim()).map_err(|e| TrainError::io(&run.sim(), e))?;
        let sim = SimConfig::from_toml(&text)?;
        (cfg, sim, Some(c))
    } else {
        if run.checkpoint().exists() {
            return Err(TrainError::Config(format!(
                "{} already holds a run: resume it (--resume) or choose another --run-dir",
                run.dir.display()
            )));
        }
        (opts.config.clone(), opts.sim.clone(), None)
    };
    let Some(d) = cfg.dqn.clone() else {
        return Err(TrainError::Config("the config has no [dqn] section: nothing to train with DQN".into()));
    };
    d.validate()?;
    std::fs::create_dir_all(&run.dir).map_err(|e| TrainError::io(&run.dir, e))?;
    let write =
        |path: std::path::PathBuf, text: String| std::fs::write(&path, text).map_err(|e| TrainError::io(&path, e));
    write(run.config(), cfg.to_toml())?;
    write(run.sim(), toml::to_string(&sim).unwrap_or_default())?;
    let sim = Arc::new(sim);
    crate::train::check_net_against_sim(&cfg.net, &sim)?;
    let device = Device::flex().autodiff();
    let net = PolicyNet::new(&cfg.net, sim.drone.a_max, cfg.run.seed, &device)?;
    let mut dqn = Dqn::new(net, device)?;
    let mut counters = RunCounters::default();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.run.seed ^ 0xD0_0D);
    if let Some(c) = checkpoint {
        rng = c.rng()?;
        counters = c.meta.counters;
        let fresh = Adam::new(c.params.len(), 0.9, 0.999, 1e-8);
        let adam = Adam { m: c.m, v: c.v, t: c.meta.adam_t, ..fresh };
        dqn.restore(c.params, adam)?;
        tracing::info!(
            env_steps = counters.env_steps,
            updates = counters.updates,
            "resuming; the replay buffer refills"
        );
    }
    // A resumed run flies new episodes: the envs' seeds move on with the env steps done.
    let mut venv = VecEnv::new(sim.clone(), cfg.scenario()?, d.envs, cfg.run.seed ^ counters.env_steps, 0)?;
    let mut replay = Replay::new(d.buffer);
    let (mut log, _) = run.open_log(opts.resume.then_some(counters.env_steps))?;
    let wall_before = counters.wall_time;
    let total = cfg.run.total_env_steps;
    let fill_until = counters.env_steps + d.learning_starts;
    let (mut next_log, mut next_ckpt) = (counters.env_steps + d.log_every, counters.env_steps + d.checkpoint_every);
    let mut next_eval = if d.eval_every > 0 { counters.env_steps + d.eval_every } else { u64::MAX };
    let (mut window, mut window_start, mut owed) = (Window::default(), Instant::now(), 0u64);
    let mut window_steps_start = counters.env_steps;
    let b = venv.observe_all();
    let (mut maps, mut states, mut commands) = (b.maps.clone(), b.states.clone(), b.commands.clone());
    let evaluate = |counters: &RunCounters, log: &mut std::fs::File| -> Result<(), TrainError> {
        if cfg.eval.every_updates == 0 || stop.is_stopped() {
            return Ok(());
        }
        let (_, results) = evaluate_model_file(&run.model(), &cfg.eval.sets(&sim), stop, rt, |_| {})?;
        let results: Vec<_> = results.into_iter().map(|e| e.result).collect();
        let line = cfg.eval.log_line(counters.version, counters.env_steps, &results);
        writeln!(log, "{line}").map_err(|e| TrainError::io(&run.log(), e))?;
        let summary: Vec<String> =
            results.iter().map(|r| format!("{} {:.0}%", r.scenario, r.summary.success_rate * 100.0)).collect();
        tracing::info!(env_steps = counters.env_steps, "evaluation: {}", summary.join(", "));
        Ok(())
    };
    while counters.env_steps < total && !stop.is_stopped() {
        let epsilon = d.epsilon(counters.env_steps, total);
        let t = Instant::now();
        let (idx, actions) = dqn.act(&maps, &states, &commands, epsilon, &mut rng)?;
        window.act_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let b = venv.step(&actions)?;
        window.env_s += t.elapsed().as_secs_f64();
        for (i, &a) in idx.iter().enumerate() {
            if b.truncated[i] {
                continue;
            }
            let s = ObsRef {
                map: &maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN],
                state: &states[i * STATE_LEN..(i + 1) * STATE_LEN],
                command: &commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN],
            };
            let next = ObsRef {
                map: &b.maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN],
                state: &b.states[i * STATE_LEN..(i + 1) * STATE_LEN],
                command: &b.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN],
            };
            replay.push(s, a, b.rewards[i], next, b.terminated[i]);
        }
        for (sum, p) in window.reward_parts.iter_mut().zip(b.reward_parts) {
            *sum += p;
        }
        window.env_steps += d.envs as u64;
        for (_, m) in &b.finished {
            window.episodes += 1;
            window.returns += f64::from(m.episode_return);
            window.successes += u64::from(m.outcome == Outcome::Success);
            window.collisions += u64::from(m.outcome == Outcome::Collision);
        }
        maps.copy_from_slice(&b.maps);
        states.copy_from_slice(&b.states);
        commands.copy_from_slice(&b.commands);
        counters.env_steps += d.envs as u64;
        if counters.env_steps >= fill_until && replay.len() >= d.batch {
            owed += d.envs as u64;
            let t = Instant::now();
            while owed >= d.train_every {
                owed -= d.train_every;
                let batch = replay.sample(d.batch, &mut rng);
                let s = dqn.train_step(&batch, &d)?;
                counters.updates += 1;
                window.loss += f64::from(s.loss);
                window.q += f64::from(s.mean_q);
                window.steps += 1;
                if counters.updates % d.target_update == 0 {
                    dqn.sync_target()?;
                    counters.version += 1;
                }
            }
            window.train_s += t.elapsed().as_secs_f64();
        }
        counters.wall_time = wall_before + session.elapsed().as_secs_f64();
        if counters.env_steps >= next_log {
            next_log += d.log_every;
            let per = |x: u64| x as f64 / window.episodes.max(1) as f64;
            let wall = window_start.elapsed().as_secs_f64().max(1e-9);
            let line = DqnLine {
                kind: "update",
                env_steps: counters.env_steps,
                updates: counters.updates,
                epsilon,
                replay: replay.len(),
                loss: (window.loss / window.steps.max(1) as f64) as f32,
                mean_q: (window.q / window.steps.max(1) as f64) as f32,
                episodes: window.episodes,
                mean_return: window.returns / window.episodes.max(1) as f64,
                success_rate: per(window.successes),
                collision_rate: per(window.collisions),
                env_steps_per_s: (counters.env_steps - window_steps_start) as f64 / wall,
                time_share: [window.act_s / wall, window.env_s / wall, window.train_s / wall],
                wall_s: counters.wall_time,
                reward_parts: dynav_sim::reward::REWARD_PARTS
                    .iter()
                    .zip(window.reward_parts)
                    .map(|(name, sum)| (format!("reward_{name}"), sum / window.env_steps.max(1) as f64))
                    .collect(),
            };
            let text =
                serde_json::to_string(&line).map_err(|source| TrainError::LogLine { kind: "update".into(), source })?;
            writeln!(log, "{text}").map_err(|e| TrainError::io(&run.log(), e))?;
            on_line(&line);
            (window, window_start, window_steps_start) = (Window::default(), Instant::now(), counters.env_steps);
        }
        if counters.env_steps >= next_ckpt {
            next_ckpt += d.checkpoint_every;
            save(&dqn, &cfg, &sim, &run, counters, &rng)?;
            if counters.env_steps >= next_eval {
                next_eval += d.eval_every;
                evaluate(&counters, &mut log)?;
            }
            if let Err(e) = crate::curve::write_svg(&run.log(), &run.curve(), &cfg.run.name) {
                tracing::warn!("cannot draw the learning curve: {e}");
            }
        }
    }
    counters.wall_time = wall_before + session.elapsed().as_secs_f64();
    save(&dqn, &cfg, &sim, &run, counters, &rng)?;
    let finished = counters.env_steps >= total;
    if finished {
        evaluate(&counters, &mut log)?;
    }
    if let Err(e) = crate::curve::write_svg(&run.log(), &run.curve(), &cfg.run.name) {
        tracing::warn!("cannot draw the learning curve: {e}");
    }
    Ok(DqnSummary {
        env_steps: counters.env_steps,
        updates: counters.updates,
        checkpoint: run.checkpoint(),
        wall_s: counters.wall_time,
        finished,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::{Frame, NetConfig, Preset};

    #[test]
    fn double_q_targets_by_hand() {
        // Two actions, gamma 0.5. Sample 0: online prefers action 1, target values it 4 -> 1 + 0.5 * 4.
        // Sample 1: terminal, the reward alone. Sample 2: online prefers 0 (target 10), target
        // itself prefers 1 (20): double 2 + 5, plain 2 + 10.
        let online = [0.0, 1.0, 5.0, 5.0, 3.0, 2.0];
        let target = [6.0, 4.0, 9.0, 9.0, 10.0, 20.0];
        let (r, t) = ([1.0, -10.0, 2.0], [false, true, false]);
        assert_eq!(td_targets(&r, &t, &online, &target, 2, 0.5, true), vec![3.0, -10.0, 7.0]);
        // Plain DQN: the target network picks and values: max(6, 4) = 6, max(10, 20) = 20.
        assert_eq!(td_targets(&r, &t, &[], &target, 2, 0.5, false), vec![4.0, -10.0, 12.0]);
        // gamma 0: the reward alone.
        assert_eq!(td_targets(&r, &t, &online, &target, 2, 0.0, true), vec![1.0, -10.0, 2.0]);
    }

    #[test]
    fn huber_is_quadratic_inside_and_linear_outside() {
        let d = Device::flex();
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.5f32, -2.0, 3.0, 0.0], [4, 1]), &d);
        // 0.5 * 0.25, 1 * (2 - 0.5), 1 * (3 - 0.5), 0 -> mean (0.125 + 1.5 + 2.5) / 4.
        let got = host(huber(x, 1.0)).unwrap()[0];
        assert!((got - 4.125 / 4.0).abs() < 1e-6, "{got}");
    }

    #[test]
    fn epsilon_decays_linearly_then_holds() {
        let c = DqnConfig { epsilon_start: 1.0, epsilon_end: 0.1, epsilon_fraction: 0.5, ..DqnConfig::default() };
        assert_eq!(c.epsilon(0, 1000), 1.0);
        assert!((c.epsilon(250, 1000) - 0.55).abs() < 1e-6);
        assert!((c.epsilon(500, 1000) - 0.1).abs() < 1e-6);
        assert!((c.epsilon(900, 1000) - 0.1).abs() < 1e-6);
    }

    #[test]
    fn config_refuses_bad_values() {
        assert!(DqnConfig::default().validate().is_ok());
        for bad in [
            DqnConfig { batch: 0, ..DqnConfig::default() },
            DqnConfig { batch: 200, buffer: 100, ..DqnConfig::default() },
            DqnConfig { gamma: 1.5, ..DqnConfig::default() },
            DqnConfig { epsilon_end: -0.1, ..DqnConfig::default() },
            DqnConfig { learning_rate: 0.0, ..DqnConfig::default() },
            DqnConfig { huber_delta: f32::NAN, ..DqnConfig::default() },
        ] {
            assert!(bad.validate().unwrap_err().to_string().contains("[dqn]"), "{bad:?}");
        }
    }

    fn obs(v: f32) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        (vec![v; OBS_MAP_LEN], vec![v, -v, 2.0 * v, 0.0], vec![3.0 * v, 1.0])
    }

    #[test]
    fn replay_keeps_the_newest_and_rounds_maps_to_bytes() {
        let mut r = Replay::new(3);
        for k in 0..5 {
            let (m, s, c) = obs(k as f32 / 10.0);
            let (m2, s2, c2) = obs(k as f32 / 10.0 + 0.05);
            r.push(
                ObsRef { map: &m, state: &s, command: &c },
                k,
                k as f32,
                ObsRef { map: &m2, state: &s2, command: &c2 },
                k == 4,
            );
        }
        assert_eq!(r.len(), 3);
        // Slots: 0 holds transition 3, 1 holds 4, 2 holds 2.
        let s = r.gather(&[0, 1, 2]);
        assert_eq!(s.actions, vec![3, 4, 2]);
        assert_eq!(s.rewards, vec![3.0, 4.0, 2.0]);
        assert_eq!(s.terminal, vec![false, true, false]);
        assert_eq!(&s.states[0..4], &[0.3, -0.3, 0.6, 0.0]);
        assert_eq!(&s.next_commands[2..4], &[3.0 * (4.0f32 / 10.0 + 0.05), 1.0]);
        for (got, want) in [(s.maps[0], 0.3f32), (s.next_maps[OBS_MAP_LEN], 0.45)] {
            assert!((got - want).abs() <= 0.5 / 255.0 + 1e-6, "{got} vs {want}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let b = r.sample(50, &mut rng);
        assert_eq!(b.rewards.len(), 50);
        assert!(b.rewards.iter().all(|x| [2.0, 3.0, 4.0].contains(x)));
    }

    fn q_net(frame: Frame) -> (PolicyNet, Device) {
        let cfg = NetConfig { head: Head::Q, frame, ..NetConfig::preset(Preset::Tiny) };
        let device = Device::flex().autodiff();
        (PolicyNet::new(&cfg, 6.0, 5, &device).unwrap(), device)
    }

    #[test]
    fn greedy_actions_fly_the_table_and_epsilon_one_explores() {
        let (net, device) = q_net(Frame::World);
        let dqn = Dqn::new(net, device).unwrap();
        let (m, s, c) = obs(0.5);
        let (m, s, c) = ([m.clone(), m].concat(), [s.clone(), s].concat(), [c.clone(), c].concat());
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (idx, acts) = dqn.act(&m, &s, &c, 0.0, &mut rng).unwrap();
        let (tm, ts, tc) = tensors(&m[..], &s[..], &c[..], &Device::flex());
        let q = host(dqn.inference().forward_q(tm, ts, tc)).unwrap();
        let best = (0..9).fold(0, |b, a| if q[a] > q[b] { a } else { b });
        assert_eq!(idx, vec![best, best]);
        assert_eq!(acts[0], DQN_ACTIONS[best]);
        // epsilon 1: uniform over the nine actions.
        let mut seen = [0usize; 9];
        for _ in 0..200 {
            for a in dqn.act(&m, &s, &c, 1.0, &mut rng).unwrap().0 {
                seen[a] += 1;
            }
        }
        assert!(seen.iter().all(|&k| k > 20), "{seen:?}");
    }

    #[test]
    fn goal_frame_actions_are_turned_back_to_the_world() {
        // Goal to the north: each table action is turned by the goal frame's angle, which keeps
        // its length and the 45 degrees between neighbours, and hovering stays zero.
        let (net, device) = q_net(Frame::Goal);
        let dqn = Dqn::new(net, device).unwrap();
        let cpu = Device::flex();
        let goal_north: Vec<f32> = (0..9).flat_map(|_| [0.1, 5.0]).collect();
        let c = Tensor::<2>::from_data(TensorData::new(goal_north, [9, 2]), &cpu);
        let index = Tensor::<1, Int>::from_data(TensorData::new((0..9i64).collect::<Vec<_>>(), [9]), &cpu);
        let a = host(dqn.inference().q_actions(&c, index)).unwrap();
        assert_eq!((a[0], a[1]), (0.0, 0.0));
        for k in 1..9 {
            let len = (a[2 * k].powi(2) + a[2 * k + 1].powi(2)).sqrt();
            assert!((len - 1.0).abs() < 1e-5, "action {k}: {len}");
        }
        // Consecutive actions stay 45 degrees apart, counter-clockwise.
        for k in 1..8 {
            let (x0, y0, x1, y1) = (a[2 * k], a[2 * k + 1], a[2 * k + 2], a[2 * k + 3]);
            let cross = x0 * y1 - y0 * x1;
            assert!((cross - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-5, "{k}: {cross}");
        }
    }

    #[test]
    fn gradient_steps_fit_q_to_fixed_targets() {
        // gamma 0: the targets are the rewards, so the loss must fall as Q(s, a) approaches them.
        let (net, device) = q_net(Frame::World);
        let mut dqn = Dqn::new(net, device).unwrap();
        let mut r = Replay::new(64);
        for k in 0..32 {
            let (m, s, c) = obs(k as f32 / 40.0);
            let o = ObsRef { map: &m, state: &s, command: &c };
            r.push(o, k % 9, if k % 2 == 0 { 1.0 } else { -1.0 }, o, false);
        }
        let cfg = DqnConfig { gamma: 0.0, learning_rate: 3e-3, ..DqnConfig::default() };
        let batch = r.gather(&(0..32).collect::<Vec<_>>());
        let first = dqn.train_step(&batch, &cfg).unwrap().loss;
        let mut last = first;
        for _ in 0..150 {
            last = dqn.train_step(&batch, &cfg).unwrap().loss;
        }
        assert!(last < 0.3 * first, "loss {first} -> {last}");
        // The target network moves only when synced.
        let one = || tensors(&batch.maps[..OBS_MAP_LEN], &batch.states[..4], &batch.commands[..2], &Device::flex());
        let (m, st, c) = one();
        let before = host(dqn.target.forward_q(m, st, c)).unwrap();
        dqn.sync_target().unwrap();
        let (m, st, c) = one();
        let after = host(dqn.target.forward_q(m, st, c)).unwrap();
        assert_ne!(before, after);
    }

    #[test]
    fn a_short_run_learns_logs_every_reward_part_checkpoints_and_resumes() {
        let dir = std::env::temp_dir().join(format!("dynav-dqn-run-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = TrainConfig::from_toml(
            "[run]\nname = \"dqn-test\"\ntotal_env_steps = 1024\n[net]\npreset = \"tiny\"\nhead = \"q\"\n\
             [eval]\nevery_updates = 0\n[dqn]\nenvs = 4\nbuffer = 2000\nbatch = 16\nlearning_starts = 256\n\
             train_every = 8\ntarget_update = 20\nlog_every = 256\ncheckpoint_every = 512\neval_every = 1000000\n",
        )
        .unwrap();
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let opts = |resume: bool, steps: Option<u64>| DqnOptions {
            run_dir: dir.clone(),
            config: config.clone(),
            sim: SimConfig::default(),
            resume,
            steps,
        };
        let mut lines = Vec::new();
        let summary = run(opts(false, None), &rt, &Stop::new(), |l| lines.push(l.clone())).unwrap();
        assert!(summary.finished && summary.env_steps >= 1024, "{summary:?}");
        // (1024 - 256) / 8 gradient steps after the replay buffer's warm-up.
        assert_eq!(summary.updates, 96, "{summary:?}");
        assert_eq!(lines.len(), 4, "a line per 256 env steps");
        for l in &lines {
            assert_eq!(l.reward_parts.len(), dynav_sim::reward::REWARD_PARTS.len(), "{l:?}");
            assert!(l.reward_parts.values().all(|v| v.is_finite()), "{l:?}");
            assert!(l.reward_parts["reward_goal_distance"] < 0.0, "{l:?}");
        }
        let json = serde_json::to_value(&lines[3]).unwrap();
        assert!(json["reward_base"].is_number() && json["loss"].is_number(), "flattened: {json}");
        assert!(dir.join("policy.onnx").exists() && dir.join("checkpoint.bin").exists());
        // A second run into the same directory must resume, and resuming goes on from the counters.
        assert!(run(opts(false, None), &rt, &Stop::new(), |_| {}).unwrap_err().to_string().contains("--resume"));
        let more = run(opts(true, Some(1536)), &rt, &Stop::new(), |_| {}).unwrap();
        assert!(more.env_steps >= 1536 && more.updates > summary.updates, "{more:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_gaussian_network_is_refused() {
        let device = Device::flex().autodiff();
        let net = PolicyNet::new(&NetConfig::default(), 6.0, 1, &device).unwrap();
        assert!(Dqn::new(net, device).unwrap_err().to_string().contains("head"));
    }
}
