//! PPO as Unity ML-Agents runs it (the paper's trainer) and CleanRL / SB3 document it:
//! GAE(lambda) advantages, the clipped surrogate, the clipped value loss, an entropy bonus,
//! advantage normalisation per minibatch, Adam with linear schedules, global gradient-norm
//! clipping, minibatches x epochs.
//!
//! * [`PpoConfig`]: every hyperparameter, TOML-friendly; the defaults are ML-Agents' PPO
//!   defaults (`batch_size` 1024 -> [`PpoConfig::minibatch`], `buffer_size` 10240 ->
//!   [`PpoConfig::buffer`], `learning_rate` 3e-4 linear, `beta` 5e-3 linear, `epsilon` 0.2
//!   linear, `lambd` 0.95, `num_epoch` 3, `gamma` 0.99, `time_horizon` 64), plus SB3's gradient
//!   clip of 0.5.
//! * [`gae`]: advantages and returns of a step-major trajectory block.
//! * [`ppo_losses`]: the loss terms on tensors (the one implementation training uses; the tests
//!   evaluate it on hand-made inputs).
//! * [`Adam`]: Adam on a flat host copy of the parameters, so that the optimiser state is plain
//!   numbers that a checkpoint can hold and the gradient clip is a true global norm.
//! * [`Trainer`]: the network on the autodiff device, the optimiser and the minibatch RNG;
//!   [`Trainer::update`] runs the epochs over a [`RolloutBuffer`].
//!
//! **Actions and log-probabilities.** Actions are stored in network units `a = tanh(u)`. The
//! learner's log-probability is the Gaussian density of `u = atanh(a)` under `N(mu, exp(log_std))`
//! minus the squash's log-Jacobian (a constant per stored action), the same definition as
//! [`dynav_policy::sampling::log_prob`] that the policy server samples with. The entropy bonus
//! is the pre-squash Gaussian's entropy, as ML-Agents and SB3 use for squashed policies.
//!
//! **Truncated episodes.** The vectorised env resets in the same step, so the observation after
//! a time-limit step is not kept; its value is approximated by the value of the step's own
//! observation: `delta = r + gamma V(s_t) - V(s_t)`. Terminal steps (success, collision)
//! bootstrap with 0.

use crate::net::PolicyNet;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use dynav_policy::sampling;
use dynav_proto::msg::dynav_msgs::{COMMAND_LEN, OBS_MAP_COLS, OBS_MAP_LEN, OBS_MAP_ROWS, STATE_LEN};
use dynav_sim::privileged::{dynamic_slots_mask, PRIVILEGED_DYNAMIC, PRIVILEGED_LEN};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How a hyperparameter changes over the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    /// Linear from the initial value at step 0 to the floor at the end of the run (ML-Agents).
    Linear,
    /// Constant.
    Constant,
}

impl Schedule {
    fn at(self, initial: f32, floor: f32, progress: f32) -> f32 {
        match self {
            Schedule::Constant => initial,
            Schedule::Linear => floor.max(initial * (1.0 - progress.clamp(0.0, 1.0))),
        }
    }
}

/// Errors in a PPO configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid PPO config: {0}")]
pub struct PpoConfigError(pub String);

/// PPO hyperparameters (the `[ppo]` table of a training config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Adam learning rate at the start (ML-Agents `learning_rate`).
    pub learning_rate: f32,
    /// Learning-rate schedule; linear decays to 1e-10 (ML-Agents).
    pub learning_rate_schedule: Schedule,
    /// Entropy coefficient at the start (ML-Agents `beta`).
    pub beta: f32,
    /// Entropy-coefficient schedule; linear decays to 1e-5 (ML-Agents).
    pub beta_schedule: Schedule,
    /// Clip range of the ratio and of the value change at the start (ML-Agents `epsilon`).
    pub epsilon: f32,
    /// Clip-range schedule; linear decays to 0.1 (ML-Agents).
    pub epsilon_schedule: Schedule,
    /// Discount.
    pub gamma: f32,
    /// GAE lambda (ML-Agents `lambd`).
    pub lambda: f32,
    /// Passes over each buffer (ML-Agents `num_epoch`).
    pub epochs: usize,
    /// Samples per gradient step (ML-Agents `batch_size`).
    pub minibatch: usize,
    /// Env steps collected per update (ML-Agents `buffer_size`).
    pub buffer: usize,
    /// Decisions per rollout chunk (ML-Agents `time_horizon`).
    pub time_horizon: usize,
    /// Weight of the value loss (ML-Agents: 0.5).
    pub value_coef: f32,
    /// Clip the value change like the ratio (ML-Agents does). With `normalize_values` the clip
    /// acts on normalised values (as CleanRL clips only after normalisation); on raw returns of
    /// -10..+25 a 0.2 clip lets the critic move 0.2 per update and it never catches up.
    pub clip_value: bool,
    /// Learn the critic on normalised targets: the returns' running mean and standard deviation
    /// ([`ValueNorm`]) map them to ~N(0, 1), and the network's `value` output is in those units
    /// (denormalised for GAE). NavRL and MAPPO do this; without it the value loss stays at ~7.
    pub normalize_values: bool,
    /// Normalise advantages per minibatch.
    pub normalize_advantages: bool,
    /// Global gradient-norm clip (0 = off).
    pub max_grad_norm: f32,
    /// Adam beta1.
    pub adam_beta1: f32,
    /// Adam beta2.
    pub adam_beta2: f32,
    /// Adam epsilon (PyTorch's default, as ML-Agents uses).
    pub adam_eps: f32,
    /// Chunks whose oldest step is more than this many policy versions behind the learner are
    /// dropped; newer ones are learned from with their behaviour log-probabilities in the ratio.
    pub max_policy_lag: u64,
    /// Weight of the auxiliary head's loss (`[net] aux_privileged`): the mean squared error of
    /// its prediction of the scaled privileged observation, added to PPO's loss. Unused without
    /// the head.
    pub aux_coef: f32,
    /// What the auxiliary head's loss reads: 0 = the whole privileged observation; k > 0 = only
    /// the k nearest dynamic obstacles' values ([`dynamic_slots_mask`]: offset, relative
    /// velocity, distance, presence), the head still predicting the whole layout.
    pub aux_dynamic: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            learning_rate_schedule: Schedule::Linear,
            beta: 5e-3,
            beta_schedule: Schedule::Linear,
            epsilon: 0.2,
            epsilon_schedule: Schedule::Linear,
            gamma: 0.99,
            lambda: 0.95,
            epochs: 3,
            minibatch: 1024,
            buffer: 10240,
            time_horizon: 64,
            value_coef: 0.5,
            clip_value: true,
            normalize_values: true,
            normalize_advantages: true,
            max_grad_norm: 0.5,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            aux_coef: 0.5,
            aux_dynamic: 0,
            max_policy_lag: 1,
        }
    }
}

/// Running mean and variance of every value target seen (Chan et al.'s parallel update of
/// Welford's sums), for [`PpoConfig::normalize_values`]. Before the first update it is the
/// identity (mean 0, standard deviation 1).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ValueNorm {
    /// Targets seen.
    pub count: f64,
    /// Their mean.
    pub mean: f64,
    /// Sum of squared deviations from the mean.
    pub m2: f64,
}

impl ValueNorm {
    /// Smallest standard deviation used (a constant return must not blow the targets up).
    pub const MIN_STD: f64 = 1e-2;

    /// Adds a batch of targets.
    pub fn update(&mut self, xs: &[f32]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().map(|&x| x as f64).sum::<f64>() / n;
        let m2 = xs.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>();
        let total = self.count + n;
        let delta = mean - self.mean;
        self.m2 += m2 + delta * delta * self.count * n / total;
        self.mean += delta * n / total;
        self.count = total;
    }

    /// The standard deviation (1 before any target, at least [`Self::MIN_STD`]).
    pub fn std(&self) -> f64 {
        if self.count < 1.0 {
            1.0
        } else {
            (self.m2 / self.count).sqrt().max(Self::MIN_STD)
        }
    }

    /// A raw value in normalised units.
    pub fn normalize(&self, x: f32) -> f32 {
        ((x as f64 - self.mean) / self.std()) as f32
    }

    /// A normalised value (the network's output) in raw units.
    pub fn denormalize(&self, y: f32) -> f32 {
        (y as f64 * self.std() + self.mean) as f32
    }
}

/// `1 - Var(target - pred) / Var(target)`: 1 for a perfect critic, 0 for one that predicts the
/// mean, negative for worse; 0 when the targets do not vary.
pub fn explained_variance(pred: &[f32], target: &[f32]) -> f32 {
    let n = pred.len().min(target.len());
    if n < 2 {
        return 0.0;
    }
    let var = |it: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = it.collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let vt = var(&mut target[..n].iter().map(|&t| t as f64));
    if vt <= 0.0 {
        return 0.0;
    }
    let vr = var(&mut pred[..n].iter().zip(&target[..n]).map(|(&p, &t)| t as f64 - p as f64));
    (1.0 - vr / vt) as f32
}

/// The scheduled values at one point of the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scheduled {
    /// Learning rate.
    pub learning_rate: f32,
    /// Entropy coefficient.
    pub beta: f32,
    /// Clip range.
    pub epsilon: f32,
}

impl PpoConfig {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`PpoConfigError`] naming the first bad value.
    pub fn validate(&self) -> Result<(), PpoConfigError> {
        let bad = |m: String| Err(PpoConfigError(m));
        let unit = |name: &str, v: f32| -> Result<(), PpoConfigError> {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(PpoConfigError(format!("{name} = {v} must be in [0, 1]")))
            }
        };
        unit("gamma", self.gamma)?;
        unit("lambda", self.lambda)?;
        unit("adam_beta1", self.adam_beta1)?;
        unit("adam_beta2", self.adam_beta2)?;
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(format!("learning_rate = {} must be positive", self.learning_rate));
        }
        if !(self.epsilon > 0.0 && self.epsilon < 1.0) {
            return bad(format!("epsilon = {} must be in (0, 1)", self.epsilon));
        }
        if !(self.beta >= 0.0 && self.value_coef >= 0.0 && self.max_grad_norm >= 0.0 && self.adam_eps > 0.0) {
            return bad("beta, value_coef and max_grad_norm must be >= 0, adam_eps > 0".into());
        }
        if !(self.aux_coef >= 0.0 && self.aux_coef.is_finite()) {
            return bad(format!("aux_coef = {} must be a weight >= 0", self.aux_coef));
        }
        if self.aux_dynamic > PRIVILEGED_DYNAMIC {
            return bad(format!(
                "aux_dynamic = {} must be 0 (the whole privileged observation) or a number of dynamic slots up to {PRIVILEGED_DYNAMIC}",
                self.aux_dynamic
            ));
        }
        if self.epochs == 0 || self.minibatch == 0 || self.time_horizon == 0 {
            return bad("epochs, minibatch and time_horizon must be at least 1".into());
        }
        if self.buffer < self.minibatch {
            return bad(format!("buffer ({}) must hold at least one minibatch ({})", self.buffer, self.minibatch));
        }
        Ok(())
    }

    /// Learning rate, entropy coefficient and clip range at `progress` (0 at the start, 1 at the
    /// end of the run).
    pub fn scheduled(&self, progress: f32) -> Scheduled {
        Scheduled {
            learning_rate: self.learning_rate_schedule.at(self.learning_rate, 1e-10, progress),
            beta: self.beta_schedule.at(self.beta, 1e-5, progress),
            epsilon: self.epsilon_schedule.at(self.epsilon, 0.1, progress),
        }
    }
}

/// GAE(lambda) over a step-major block of `values.len() / n_envs` steps of `n_envs` envs (entry
/// `t * n_envs + e`). `bootstrap[e]` is the value of env e's observation after the last step.
/// Returns `(advantages, returns)` with `returns = advantages + values`. See the module docs for
/// how terminated and truncated steps bootstrap.
///
/// # Panics
/// If the slices' lengths disagree (callers validate chunks first).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    bootstrap: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = bootstrap.len();
    assert!(n > 0 && values.len().is_multiple_of(n), "values must hold whole steps of {n} envs");
    assert!(rewards.len() == values.len() && terminated.len() == values.len() && truncated.len() == values.len());
    let t_len = values.len() / n;
    let mut adv = vec![0.0; values.len()];
    for (e, &boot) in bootstrap.iter().enumerate() {
        let mut next_adv = 0.0;
        let mut next_value = boot;
        for t in (0..t_len).rev() {
            let i = t * n + e;
            let (delta, carry) = if terminated[i] {
                (rewards[i] - values[i], 0.0)
            } else if truncated[i] {
                (rewards[i] + gamma * values[i] - values[i], 0.0)
            } else {
                (rewards[i] + gamma * next_value - values[i], gamma * lambda * next_adv)
            };
            adv[i] = delta + carry;
            next_adv = adv[i];
            next_value = values[i];
        }
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// The loss terms of one minibatch (scalar tensors, `[1]`).
#[derive(Debug, Clone)]
pub struct Losses {
    /// Clipped surrogate `-mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`.
    pub policy: Tensor<1>,
    /// `0.5 mean(max((V - R)^2, (V_clipped - R)^2))` (unclipped if `clip_value` is off).
    pub value: Tensor<1>,
    /// Entropy of the pre-squash Gaussian (per sample, summed over the two axes).
    pub entropy: Tensor<1>,
    /// `policy + value_coef * value - beta * entropy`.
    pub total: Tensor<1>,
    /// `[N]` probability ratios, for diagnostics.
    pub ratio: Tensor<1>,
}

/// Log-density `[N]` of the pre-squash actions `u` [N,2] under `N(mu, exp(log_std)^2)`; the
/// log-probability of the squashed action is this minus [`sampling::squash_log_jacobian`].
pub fn gaussian_log_prob(u: Tensor<2>, mu: Tensor<2>, log_std: Tensor<1>) -> Tensor<1> {
    let ls = log_std.unsqueeze_dim::<2>(0);
    let z = (u - mu) / ls.clone().exp();
    let per = z.clone() * z * (-0.5) - ls - sampling::HALF_LN_2PI;
    per.sum_dim(1).squeeze_dim::<1>(1)
}

/// Entropy of the diagonal Gaussian with `log_std` [2]: `sum_k (log_std_k + 0.5 ln(2 pi e))`.
pub fn gaussian_entropy(log_std: Tensor<1>) -> Tensor<1> {
    (log_std + (sampling::HALF_LN_2PI + 0.5)).sum()
}

/// Inputs of [`ppo_losses`] besides the network's outputs.
#[derive(Debug, Clone)]
pub struct LossInputs {
    /// `[N]` log-probabilities under the behaviour policy.
    pub old_log_prob: Tensor<1>,
    /// `[N]` advantages (normalised or not, as the caller chose).
    pub advantages: Tensor<1>,
    /// `[N]` behaviour values.
    pub old_value: Tensor<1>,
    /// `[N]` GAE returns.
    pub returns: Tensor<1>,
}

/// The coefficients of [`ppo_losses`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossCoefs {
    /// Clip range of the ratio (and of the value change).
    pub epsilon: f32,
    /// Clip the value change.
    pub clip_value: bool,
    /// Weight of the value loss.
    pub value_coef: f32,
    /// Entropy coefficient.
    pub beta: f32,
}

/// The PPO loss of a minibatch: `new_log_prob` [N] and `value` [N] from the current network,
/// `entropy` [1] from its log-std.
pub fn ppo_losses(
    new_log_prob: Tensor<1>,
    value: Tensor<1>,
    entropy: Tensor<1>,
    inputs: LossInputs,
    k: LossCoefs,
) -> Losses {
    let LossCoefs { epsilon, clip_value, value_coef, beta } = k;
    let ratio = (new_log_prob - inputs.old_log_prob).exp();
    let surr1 = ratio.clone() * inputs.advantages.clone();
    let surr2 = ratio.clone().clamp(1.0 - epsilon, 1.0 + epsilon) * inputs.advantages;
    let policy = surr1.min_pair(surr2).mean().neg();
    let unclipped = (value.clone() - inputs.returns.clone()).powi_scalar(2);
    let value_loss = if clip_value {
        let clipped = inputs.old_value.clone() + (value - inputs.old_value).clamp(-epsilon, epsilon);
        let clipped = (clipped - inputs.returns).powi_scalar(2);
        unclipped.max_pair(clipped).mean() * 0.5
    } else {
        unclipped.mean() * 0.5
    };
    let total = policy.clone() + value_loss.clone() * value_coef - entropy.clone() * beta;
    Losses { policy, value: value_loss, entropy, total, ratio }
}

/// Adam on a flat parameter vector (PyTorch's formulation, bias-corrected).
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
    /// beta1.
    pub beta1: f32,
    /// beta2.
    pub beta2: f32,
    /// epsilon.
    pub eps: f32,
}

impl Adam {
    /// Fresh state for `n` parameters.
    pub fn new(n: usize, beta1: f32, beta2: f32, eps: f32) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n], t: 0, beta1, beta2, eps }
    }

    /// One step: `params -= lr * m_hat / (sqrt(v_hat) + eps)`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t.min(i32::MAX as u64) as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t.min(i32::MAX as u64) as i32);
        for ((p, g), (m, v)) in params.iter_mut().zip(grads).zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            *m = self.beta1 * *m + (1.0 - self.beta1) * g;
            *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
            let m_hat = *m / bc1;
            let v_hat = *v / bc2;
            *p -= lr * m_hat / (v_hat.sqrt() + self.eps);
        }
    }
}

/// Scales `grads` to global L2 norm `max_norm` if it is larger (0 = no clip); returns the norm
/// before clipping.
pub fn clip_global_norm(grads: &mut [f32], max_norm: f32) -> f32 {
    let norm = grads.iter().map(|g| (*g as f64) * (*g as f64)).sum::<f64>().sqrt() as f32;
    if max_norm > 0.0 && norm > max_norm {
        let s = max_norm / (norm + 1e-6);
        grads.iter_mut().for_each(|g| *g *= s);
    }
    norm
}

struct FlattenParams {
    out: Vec<f32>,
}

impl ModuleVisitor for FlattenParams {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let data = param.val().into_data();
        match data.try_to_vec::<f32>() {
            Ok(v) => self.out.extend(v),
            Err(e) => tracing::error!("cannot read a parameter: {e:?}"),
        }
    }
}

struct FlattenGrads<'a> {
    grads: &'a Gradients,
    out: Vec<f32>,
}

impl ModuleVisitor for FlattenGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val();
        let n = value.shape().num_elements();
        match value.grad(self.grads).map(|g| g.into_data().try_to_vec::<f32>()) {
            Some(Ok(v)) if v.len() == n => self.out.extend(v),
            // A parameter the loss does not reach has a zero gradient.
            _ => self.out.extend(std::iter::repeat_n(0.0, n)),
        }
    }
}

struct LoadParams<'a> {
    values: &'a [f32],
    offset: usize,
    require_grad: bool,
}

impl ModuleMapper for LoadParams<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (offset, values, require_grad) = (&mut self.offset, self.values, self.require_grad);
        param.map(|t| {
            let shape = t.shape();
            let n = shape.num_elements();
            let end = (*offset + n).min(values.len());
            let slice = values.get(*offset..end).unwrap_or(&[]);
            *offset += n;
            if slice.len() != n {
                return t;
            }
            let device = t.device();
            let fresh = Tensor::<D>::from_data(TensorData::new(slice.to_vec(), shape), &device);
            if require_grad {
                fresh.require_grad()
            } else {
                fresh
            }
        })
    }
}

/// Rows `idx` of a row-major `[S, per]` array, in that order.
fn gather_rows(src: &[f32], per: usize, idx: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * per);
    for &i in idx {
        out.extend_from_slice(&src[i * per..(i + 1) * per]);
    }
    out
}

/// Rows `idx` of row-major observations (`maps` `[S, 1296]`, `states` `[S, 4]`, `commands`
/// `[S, 2]`) as the network's three input tensors on `dev`.
pub fn observation_tensors(
    maps: &[f32],
    states: &[f32],
    commands: &[f32],
    idx: &[usize],
    dev: &Device,
) -> (Tensor<4>, Tensor<2>, Tensor<2>) {
    batch_tensors(
        gather_rows(maps, OBS_MAP_LEN, idx),
        gather_rows(states, STATE_LEN, idx),
        gather_rows(commands, COMMAND_LEN, idx),
        dev,
    )
}

/// A whole batch of row-major observations (`maps` `[N, 1296]`, `states` `[N, 4]`, `commands`
/// `[N, 2]`) as tensors on `dev`.
pub fn batch_tensors(
    maps: impl Into<Vec<f32>>,
    states: impl Into<Vec<f32>>,
    commands: impl Into<Vec<f32>>,
    dev: &Device,
) -> (Tensor<4>, Tensor<2>, Tensor<2>) {
    let states = states.into();
    let n = states.len() / STATE_LEN;
    (
        Tensor::<4>::from_data(TensorData::new(maps.into(), [n, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), dev),
        Tensor::<2>::from_data(TensorData::new(states, [n, STATE_LEN]), dev),
        Tensor::<2>::from_data(TensorData::new(commands.into(), [n, COMMAND_LEN]), dev),
    )
}

/// Rows `idx` of `[S, PRIVILEGED_LEN]` privileged observations as a tensor on `dev`.
pub fn privileged_tensor(privileged: &[f32], idx: &[usize], dev: &Device) -> Tensor<2> {
    Tensor::<2>::from_data(
        TensorData::new(gather_rows(privileged, PRIVILEGED_LEN, idx), [idx.len(), PRIVILEGED_LEN]),
        dev,
    )
}

/// One optimiser step from `grads` of a loss of `net`: the gradients flattened, clipped to the
/// global norm `max_norm`, Adam on `params` at `lr`, and the parameters loaded back (trainable).
/// Returns the network and the gradient norm before the clip.
///
/// # Errors
/// [`ParamCountError`] if `params` was not flattened from `net`.
pub fn gradient_step(
    net: PolicyNet,
    grads: &Gradients,
    params: &mut [f32],
    adam: &mut Adam,
    max_norm: f32,
    lr: f32,
) -> Result<(PolicyNet, f32), ParamCountError> {
    let mut g = flatten_grads(&net, grads);
    let norm = clip_global_norm(&mut g, max_norm);
    adam.step(params, &g, lr);
    Ok((load_params(net, params, true)?, norm))
}

/// The network's parameters in traversal order (weights, biases, log-std), as one vector.
pub fn flatten_params(net: &PolicyNet) -> Vec<f32> {
    let mut v = FlattenParams { out: Vec::with_capacity(net.num_params()) };
    net.visit(&mut v);
    v.out
}

/// The gradients of the network's parameters in [`flatten_params`] order (0 where none).
pub fn flatten_grads(net: &PolicyNet, grads: &Gradients) -> Vec<f32> {
    let mut v = FlattenGrads { grads, out: Vec::with_capacity(net.num_params()) };
    net.visit(&mut v);
    v.out
}

/// Errors of loading parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("parameter vector has {got} values, the network {want}")]
pub struct ParamCountError {
    /// Values given.
    pub got: usize,
    /// Values the network has.
    pub want: usize,
}

/// Writes `values` (in [`flatten_params`] order) into the network, keeping parameter ids;
/// `require_grad` for a network on the autodiff device.
///
/// # Errors
/// [`ParamCountError`] if the count does not match (the network is dropped then: keep a clone).
pub fn load_params(net: PolicyNet, values: &[f32], require_grad: bool) -> Result<PolicyNet, ParamCountError> {
    let want = net.num_params();
    if values.len() != want {
        return Err(ParamCountError { got: values.len(), want });
    }
    let mut m = LoadParams { values, offset: 0, require_grad };
    Ok(net.map(&mut m))
}

/// Collected experience ready for an update: observations, actions and the quantities PPO
/// needs, one entry per env step.
#[derive(Debug, Clone, Default)]
pub struct RolloutBuffer {
    /// `[S, 1296]` maps.
    pub maps: Vec<f32>,
    /// `[S, 4]` states.
    pub states: Vec<f32>,
    /// `[S, 2]` commands.
    pub commands: Vec<f32>,
    /// `[S, 2]` actions in network units.
    pub actions: Vec<f32>,
    /// `[S]` behaviour log-probabilities.
    pub log_probs: Vec<f32>,
    /// `[S]` behaviour values.
    pub values: Vec<f32>,
    /// `[S]` GAE advantages.
    pub advantages: Vec<f32>,
    /// `[S]` GAE returns.
    pub returns: Vec<f32>,
    /// `[S, PRIVILEGED_LEN]` privileged observations, for a privileged critic (empty otherwise).
    pub privileged: Vec<f32>,
}

impl RolloutBuffer {
    /// Steps held.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Empties the buffer, keeping its memory.
    pub fn clear(&mut self) {
        self.maps.clear();
        self.states.clear();
        self.commands.clear();
        self.actions.clear();
        self.log_probs.clear();
        self.values.clear();
        self.advantages.clear();
        self.returns.clear();
        self.privileged.clear();
    }
}

/// What one update did (means over its minibatches).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Value loss.
    pub value_loss: f32,
    /// Entropy.
    pub entropy: f32,
    /// `mean((r - 1) - ln r)`.
    pub approx_kl: f32,
    /// Fraction of samples with `|r - 1| > epsilon`.
    pub clip_fraction: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Scheduled values used.
    pub learning_rate: f32,
    /// Minibatch steps taken.
    pub minibatches: usize,
    /// Samples through forward + backward per second.
    pub samples_per_s: f32,
    /// The auxiliary head's loss (mean squared error, before `aux_coef`); `None` without the
    /// head or without privileged observations.
    pub aux_loss: Option<f32>,
    /// The share of the privileged observation's spread that the head explains: 1 - its error
    /// over that of guessing each value's minibatch mean (0: no better than the mean).
    pub aux_explained: Option<f32>,
}

/// The learner's trainable state: network (autodiff device), flat parameters, Adam and the
/// minibatch RNG.
#[derive(Debug)]
pub struct Trainer {
    /// The network on the autodiff device.
    pub net: PolicyNet,
    /// Flat parameters (the truth; loaded into `net` after every step).
    pub params: Vec<f32>,
    /// Optimiser state.
    pub adam: Adam,
    /// Minibatch shuffling RNG.
    pub rng: ChaCha8Rng,
    /// Hyperparameters.
    pub cfg: PpoConfig,
    device: Device,
}

fn read(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

impl Trainer {
    /// A trainer for `net` (built on `device`, which must be an autodiff device), with a fresh
    /// optimiser and the shuffling RNG seeded by `seed`.
    pub fn new(net: PolicyNet, cfg: PpoConfig, seed: u64, device: Device) -> Self {
        let params = flatten_params(&net);
        let adam = Adam::new(params.len(), cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps);
        Self { net, params, adam, rng: ChaCha8Rng::seed_from_u64(seed), cfg, device }
    }

    /// The network without the autodiff graph (for export and inference).
    pub fn inference_net(&self) -> PolicyNet {
        self.net.valid()
    }

    /// Sets both components of the learned log-std to `v` (a fine-tuning start with less
    /// exploration noise than its source), keeping every other parameter.
    ///
    /// # Errors
    /// [`ParamCountError`] never in practice: the parameters are flattened from this network.
    pub fn set_log_std(&mut self, v: f32) -> Result<(), ParamCountError> {
        let mut net = self.net.clone();
        let device = net.log_std.val().device();
        net.log_std = Param::from_data(TensorData::new(vec![v; 2], [2]), &device);
        self.params = flatten_params(&net);
        self.net = load_params(net, &self.params, true)?;
        Ok(())
    }

    /// Replaces the parameters and optimiser state (resuming a checkpoint).
    ///
    /// # Errors
    /// [`ParamCountError`] if the vectors do not match the network.
    pub fn restore(&mut self, params: Vec<f32>, adam: Adam) -> Result<(), ParamCountError> {
        if adam.m.len() != params.len() || adam.v.len() != params.len() {
            return Err(ParamCountError { got: adam.m.len(), want: params.len() });
        }
        let net = self.net.clone();
        self.net = load_params(net, &params, true)?;
        self.params = params;
        self.adam = adam;
        Ok(())
    }

    /// Runs `epochs` passes of shuffled minibatches over `buf` at run `progress` in [0, 1].
    pub fn update(&mut self, buf: &RolloutBuffer, progress: f32) -> UpdateStats {
        // Decided once per update: the privileged critic and the auxiliary head read the
        // buffer's privileged observations when it holds one per sample.
        let reads_privileged = self.net.privileged.is_some() || self.net.aux.is_some();
        let with_privileged = reads_privileged && buf.privileged.len() == buf.len() * PRIVILEGED_LEN;
        if reads_privileged && !with_privileged {
            tracing::error!(
                have = buf.privileged.len(),
                want = buf.len() * PRIVILEGED_LEN,
                "the privileged critic or auxiliary head has no privileged observations for this buffer: it is not trained this update"
            );
        }
        let with_aux = with_privileged && self.net.aux.is_some();
        let (mut aux_sum, mut aux_spread) = (0.0f32, 0.0f32);
        let s = buf.len();
        let sched = self.cfg.scheduled(progress);
        let mb = self.cfg.minibatch.min(s).max(1);
        let mut idx: Vec<usize> = (0..s).collect();
        let (mut pl, mut vl, mut ent, mut kl, mut cf, mut gn, mut count) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
        let started = std::time::Instant::now();
        let mut samples = 0usize;
        let (mut u, mut jac, mut old_lp, mut adv, mut old_v, mut ret) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..self.cfg.epochs {
            idx.shuffle(&mut self.rng);
            // Whole minibatches only (the remainder waits for the next epoch's shuffle).
            for chunk in idx.chunks_exact(mb) {
                let n = chunk.len();
                u.clear();
                jac.clear();
                old_lp.clear();
                adv.clear();
                old_v.clear();
                ret.clear();
                for &i in chunk {
                    let a = [buf.actions[2 * i], buf.actions[2 * i + 1]];
                    u.extend_from_slice(&[sampling::atanh_clamped(a[0]), sampling::atanh_clamped(a[1])]);
                    jac.push(sampling::squash_log_jacobian(a));
                    old_lp.push(buf.log_probs[i]);
                    adv.push(buf.advantages[i]);
                    old_v.push(buf.values[i]);
                    ret.push(buf.returns[i]);
                }
                if self.cfg.normalize_advantages && n > 1 {
                    let mean = adv.iter().sum::<f32>() / n as f32;
                    let var = adv.iter().map(|a| (a - mean) * (a - mean)).sum::<f32>() / (n - 1) as f32;
                    let sd = var.sqrt() + 1e-8;
                    adv.iter_mut().for_each(|a| *a = (*a - mean) / sd);
                }
                let d = &self.device;
                let t1 = |v: &Vec<f32>| Tensor::<1>::from_data(TensorData::new(v.clone(), [n]), d);
                let (map, state, cmd) = observation_tensors(&buf.maps, &buf.states, &buf.commands, chunk, d);
                let privileged = with_privileged.then(|| privileged_tensor(&buf.privileged, chunk, d));
                let heads = self.net.forward_train(map, state, cmd, privileged, with_aux);
                let (mu, log_std, value) = (heads.mu, heads.log_std, heads.value);
                let u_t = Tensor::<2>::from_data(TensorData::new(u.clone(), [n, 2]), d);
                let new_lp = gaussian_log_prob(u_t, mu, log_std.clone()) - t1(&jac);
                let losses = ppo_losses(
                    new_lp,
                    value.squeeze_dim::<1>(1),
                    gaussian_entropy(log_std),
                    LossInputs {
                        old_log_prob: t1(&old_lp),
                        advantages: t1(&adv),
                        old_value: t1(&old_v),
                        returns: t1(&ret),
                    },
                    LossCoefs {
                        epsilon: sched.epsilon,
                        clip_value: self.cfg.clip_value,
                        value_coef: self.cfg.value_coef,
                        beta: sched.beta,
                    },
                );
                let ratio = read(losses.ratio.clone());
                pl += read(losses.policy.clone()).first().copied().unwrap_or(0.0);
                vl += read(losses.value.clone()).first().copied().unwrap_or(0.0);
                ent += read(losses.entropy.clone()).first().copied().unwrap_or(0.0);
                kl += ratio.iter().map(|r| (r - 1.0) - r.max(1e-12).ln()).sum::<f32>() / n as f32;
                cf += ratio.iter().filter(|r| (**r - 1.0).abs() > sched.epsilon).count() as f32 / n as f32;
                let mut total = losses.total;
                if let Some((pred, target)) = heads.aux {
                    let (mse, spread) = aux_errors(pred, target, self.cfg.aux_dynamic);
                    aux_sum += read(mse.clone()).first().copied().unwrap_or(0.0);
                    aux_spread += read(spread).first().copied().unwrap_or(0.0);
                    total = total + mse * self.cfg.aux_coef;
                }
                let grads = total.backward();
                let (max_norm, lr) = (self.cfg.max_grad_norm, sched.learning_rate);
                // The count always matches: `params` was flattened from this network.
                match gradient_step(self.net.clone(), &grads, &mut self.params, &mut self.adam, max_norm, lr) {
                    Ok((net, norm)) => {
                        self.net = net;
                        gn += norm;
                    }
                    Err(e) => tracing::error!("{e}"),
                }
                count += 1;
                samples += n;
            }
        }
        let c = count.max(1) as f32;
        UpdateStats {
            policy_loss: pl / c,
            value_loss: vl / c,
            entropy: ent / c,
            approx_kl: kl / c,
            clip_fraction: cf / c,
            grad_norm: gn / c,
            learning_rate: sched.learning_rate,
            minibatches: count,
            samples_per_s: samples as f32 / started.elapsed().as_secs_f32().max(1e-9),
            aux_loss: with_aux.then_some(aux_sum / c),
            aux_explained: with_aux.then(|| if aux_spread > 0.0 { 1.0 - aux_sum / aux_spread } else { 0.0 }),
        }
    }
}

/// The auxiliary head's mean squared error against its target and the error of the best
/// constant guess on this minibatch (each value's mean), both over the values that
/// `aux_dynamic` selects ([`PpoConfig::aux_dynamic`]; 0 = all of them).
fn aux_errors(pred: Tensor<2>, target: Tensor<2>, aux_dynamic: usize) -> (Tensor<1>, Tensor<1>) {
    let err = (pred - target.clone()).powf_scalar(2.0);
    let dev = (target.clone() - target.mean_dim(0)).powf_scalar(2.0);
    if aux_dynamic == 0 {
        return (err.mean(), dev.mean());
    }
    let mask = dynamic_slots_mask(aux_dynamic);
    let picked = mask.iter().sum::<f32>();
    let n = err.dims()[0] as f32;
    let m = Tensor::<2>::from_data(TensorData::new(mask.to_vec(), [1, PRIVILEGED_LEN]), &err.device());
    let mean = |t: Tensor<2>| (t * m.clone()).sum() / (n * picked);
    (mean(err), mean(dev))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn value_norm_by_hand() {
        let mut n = ValueNorm::default();
        assert_eq!((n.normalize(3.0), n.denormalize(3.0)), (3.0, 3.0), "identity before any target");
        // [-10, 0, 10, 20]: mean 5, population variance 125.
        n.update(&[-10.0, 0.0]);
        n.update(&[10.0, 20.0]);
        assert!((n.mean - 5.0).abs() < 1e-12 && (n.m2 / n.count - 125.0).abs() < 1e-9, "{n:?}");
        let sd = 125f32.sqrt();
        assert!((n.normalize(20.0) - 15.0 / sd).abs() < 1e-6);
        assert!((n.denormalize(n.normalize(-7.5)) + 7.5).abs() < 1e-5);
        // A constant target does not divide by zero.
        let mut c = ValueNorm::default();
        c.update(&[4.0; 10]);
        assert_eq!(c.std(), ValueNorm::MIN_STD);
        assert!((c.normalize(4.01) - 1.0).abs() < 1e-3);
    }

    #[test]
    fn explained_variance_by_hand() {
        let t = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(explained_variance(&t, &t), 1.0);
        assert_eq!(explained_variance(&[2.5; 4], &t), 0.0, "the mean explains nothing");
        // Residuals [1, 1, -1, -1] (variance 1) on targets of variance 1.25: 1 - 1/1.25 = 0.2.
        let ev = explained_variance(&[0.0, 1.0, 4.0, 5.0], &t);
        assert!((ev - 0.2).abs() < 1e-6, "{ev}");
        assert_eq!(explained_variance(&[1.0, 2.0], &[3.0, 3.0]), 0.0);
    }
    use crate::config::{NetConfig, Preset};

    fn t1(v: &[f32]) -> Tensor<1> {
        Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), &Device::flex())
    }

    fn scalar(t: Tensor<1>) -> f32 {
        read(t)[0]
    }

    #[test]
    fn the_aux_errors_read_only_the_selected_slots() {
        // Two samples. The head is off by 1 on value 0 (slot 0's offset x) of both samples and by
        // 3 on value 24 (static slot 0's offset x) of the first; the targets of value 0 are 0 and 2
        // (mean 1: each is 1 off it) and of value 24 are 4 and 4 (no spread).
        let d = Device::flex();
        let mut target = vec![0.0f32; 2 * PRIVILEGED_LEN];
        target[PRIVILEGED_LEN] = 2.0;
        target[24] = 4.0;
        target[PRIVILEGED_LEN + 24] = 4.0;
        let mut pred = target.clone();
        pred[0] += 1.0;
        pred[PRIVILEGED_LEN] += 1.0;
        pred[24] += 3.0;
        let t = |v: &Vec<f32>| Tensor::<2>::from_data(TensorData::new(v.clone(), [2, PRIVILEGED_LEN]), &d);
        let (mse, spread) = aux_errors(t(&pred), t(&target), 0);
        // All values: (1 + 1 + 9) / (2 x 56); the spread (1 + 1) / (2 x 56).
        assert!((scalar(mse) - 11.0 / 112.0).abs() < 1e-6);
        assert!((scalar(spread) - 2.0 / 112.0).abs() < 1e-6);
        // The nearest dynamic slot only: its 6 values per sample, the static slot's error unread.
        let (mse, spread) = aux_errors(t(&pred), t(&target), 1);
        assert!((scalar(mse) - 2.0 / 12.0).abs() < 1e-6);
        assert!((scalar(spread) - 2.0 / 12.0).abs() < 1e-6);
        let bad = PpoConfig { aux_dynamic: PRIVILEGED_DYNAMIC + 1, ..PpoConfig::default() };
        assert!(bad.validate().is_err());
        assert!(PpoConfig { aux_dynamic: 2, ..PpoConfig::default() }.validate().is_ok());
    }

    #[test]
    fn gae_matches_a_hand_computed_trajectory() {
        // One env, 4 steps, gamma 0.9, lambda 0.5; step 2 terminates, bootstrap V = 10.
        // values 1, 2, 3, 4; rewards 1, 1, 5, 1.
        // t=3: delta = 1 + 0.9*10 - 4 = 6;                    A3 = 6
        // t=2: terminal: delta = 5 - 3 = 2;                   A2 = 2
        // t=1: delta = 1 + 0.9*3 - 2 = 1.7; A1 = 1.7 + 0.45*2 = 2.6
        // t=0: delta = 1 + 0.9*2 - 1 = 1.8; A0 = 1.8 + 0.45*2.6 = 2.97
        let (adv, ret) = gae(
            &[1.0, 1.0, 5.0, 1.0],
            &[1.0, 2.0, 3.0, 4.0],
            &[false, false, true, false],
            &[false; 4],
            &[10.0],
            0.9,
            0.5,
        );
        let want = [2.97, 2.6, 2.0, 6.0];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-5, "{adv:?}");
        }
        assert!((ret[0] - 3.97).abs() < 1e-5 && (ret[3] - 10.0).abs() < 1e-5);

        // Two envs interleaved step-major; a truncated step bootstraps with its own value.
        // env 0: r 1, 2; v 0.5, 1; truncated at t=1: A1 = 2 + 0.9*1 - 1 = 1.9,
        //        A0 = (1 + 0.9*1 - 0.5) + 0.45*1.9 = 1.4 + 0.855 = 2.255
        // env 1: r 0, 0; v 0, 0; bootstrap 1: A1 = 0.9, A0 = 0 + 0.45*0.9 = 0.405
        let (adv, _) = gae(
            &[1.0, 0.0, 2.0, 0.0],
            &[0.5, 0.0, 1.0, 0.0],
            &[false; 4],
            &[false, false, true, false],
            &[99.0, 1.0],
            0.9,
            0.5,
        );
        let want = [2.255, 0.405, 1.9, 0.9];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-5, "{adv:?}");
        }
    }

    #[test]
    fn clipped_surrogate_inside_and_outside_the_clip() {
        let eps = 0.2;
        let loss = |ratio: f32, adv: f32| {
            let l = ppo_losses(
                t1(&[ratio.ln()]),
                t1(&[0.0]),
                t1(&[0.0]),
                LossInputs {
                    old_log_prob: t1(&[0.0]),
                    advantages: t1(&[adv]),
                    old_value: t1(&[0.0]),
                    returns: t1(&[0.0]),
                },
                LossCoefs { epsilon: eps, clip_value: true, value_coef: 0.5, beta: 0.0 },
            );
            scalar(l.policy)
        };
        // Inside the clip the surrogate is -r A.
        assert!((loss(1.1, 2.0) + 2.2).abs() < 1e-5);
        assert!((loss(0.9, -1.0) - 0.9).abs() < 1e-5);
        // Outside, the pessimistic (clipped) term is taken: A > 0 caps r at 1.2 ...
        assert!((loss(1.5, 2.0) + 2.4).abs() < 1e-5);
        // ... but a ratio that makes things worse is not clipped: A > 0 with r = 0.5 keeps -0.5 A.
        assert!((loss(0.5, 2.0) + 1.0).abs() < 1e-5);
        // A < 0: r = 0.5 is clipped to 0.8 (-0.8 * -1 = 0.8), r = 1.5 is kept (1.5).
        assert!((loss(0.5, -1.0) - 0.8).abs() < 1e-5);
        assert!((loss(1.5, -1.0) - 1.5).abs() < 1e-5);
    }

    #[test]
    fn value_loss_is_clipped_pessimistically_and_total_combines_terms() {
        // old V 0, return 1, new V 0.5: unclipped (0.5-1)^2 = 0.25; clipped V = 0.2 -> 0.64.
        let l = ppo_losses(
            t1(&[0.0]),
            t1(&[0.5]),
            t1(&[2.0]),
            LossInputs { old_log_prob: t1(&[0.0]), advantages: t1(&[1.0]), old_value: t1(&[0.0]), returns: t1(&[1.0]) },
            LossCoefs { epsilon: 0.2, clip_value: true, value_coef: 0.5, beta: 0.01 },
        );
        assert!((scalar(l.value.clone()) - 0.32).abs() < 1e-6);
        // ratio 1, A 1: policy -1; total = -1 + 0.5*0.32 - 0.01*2.
        assert!((scalar(l.total) - (-1.0 + 0.16 - 0.02)).abs() < 1e-6);
        let unclipped = ppo_losses(
            t1(&[0.0]),
            t1(&[0.5]),
            t1(&[0.0]),
            LossInputs { old_log_prob: t1(&[0.0]), advantages: t1(&[1.0]), old_value: t1(&[0.0]), returns: t1(&[1.0]) },
            LossCoefs { epsilon: 0.2, clip_value: false, value_coef: 0.5, beta: 0.0 },
        );
        assert!((scalar(unclipped.value) - 0.125).abs() < 1e-6);
    }

    #[test]
    fn tanh_gaussian_log_prob_agrees_with_the_servers_definition() {
        let d = Device::flex();
        let cases = [([0.3f32, -0.7], [0.1f32, -0.2], [-0.5f32, 0.3]), ([0.99, 0.0], [2.0, -1.0], [0.0, -1.5])];
        for (a, mu, ls) in cases {
            let u = Tensor::<2>::from_data(
                TensorData::new(vec![sampling::atanh_clamped(a[0]), sampling::atanh_clamped(a[1])], [1, 2]),
                &d,
            );
            let mu_t = Tensor::<2>::from_data(TensorData::new(mu.to_vec(), [1, 2]), &d);
            let ls_t = Tensor::<1>::from_data(TensorData::new(ls.to_vec(), [2]), &d);
            let ours = scalar(gaussian_log_prob(u, mu_t, ls_t)) - sampling::squash_log_jacobian(a);
            let server = sampling::log_prob(a, [mu[0].tanh(), mu[1].tanh()], ls);
            assert!((ours - server).abs() < 1e-4, "{ours} vs {server}");
        }
        // Hand value: a = 0, mu = 0, log_std = 0: 2 * (-0.5 ln 2 pi) - 2 ln(1 + 1e-6).
        let z = Tensor::<2>::zeros([1, 2], &d);
        let lp = scalar(gaussian_log_prob(z.clone(), z, Tensor::<1>::zeros([2], &d)));
        assert!((lp + 2.0 * 0.918_938_5).abs() < 1e-6);
        let h = scalar(gaussian_entropy(Tensor::<1>::from_data(TensorData::new(vec![0.0, -1.0], [2]), &d)));
        assert!((h - (2.0 * (0.5 + 0.918_938_5) - 1.0)).abs() < 1e-6);
    }

    #[test]
    fn adam_first_step_moves_each_parameter_by_lr_and_clip_scales_globally() {
        let mut adam = Adam::new(2, 0.9, 0.999, 1e-8);
        let mut p = [1.0f32, -1.0];
        adam.step(&mut p, &[0.5, -3.0], 0.1);
        // First bias-corrected step: m_hat = g, v_hat = g^2, so the step is lr * sign(g).
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] + 0.9).abs() < 1e-6, "{p:?}");
        let mut g = [3.0f32, 4.0];
        assert!((clip_global_norm(&mut g, 1.0) - 5.0).abs() < 1e-6);
        assert!((g[0] - 0.6).abs() < 1e-5 && (g[1] - 0.8).abs() < 1e-5);
        let mut small = [0.3f32, 0.4];
        clip_global_norm(&mut small, 1.0);
        assert_eq!(small, [0.3, 0.4]);
    }

    #[test]
    fn params_round_trip_and_schedules() {
        let d = Device::flex();
        let net = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 1, &d).unwrap();
        let p = flatten_params(&net);
        assert_eq!(p.len(), net.num_params());
        let shifted: Vec<f32> = p.iter().map(|v| v + 1.0).collect();
        let net = load_params(net, &shifted, false).unwrap();
        assert_eq!(flatten_params(&net), shifted);
        assert!(load_params(net, &[0.0; 3], false).is_err());
        let cfg = PpoConfig::default();
        cfg.validate().unwrap();
        let mid = cfg.scheduled(0.5);
        assert!((mid.learning_rate - 1.5e-4).abs() < 1e-9 && (mid.epsilon - 0.1).abs() < 1e-6);
        assert!((cfg.scheduled(1.0).learning_rate - 1e-10).abs() < 1e-12);
        assert!(PpoConfig { buffer: 10, ..PpoConfig::default() }.validate().is_err());
    }

    /// The update lowers the loss it optimises: on a fixed buffer with positive advantages for
    /// one action, the policy's log-probability of that action rises.
    #[test]
    fn an_update_moves_the_policy_towards_advantageous_actions() {
        let d = Device::flex().autodiff();
        let net = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 2, &d).unwrap();
        let cfg = PpoConfig { minibatch: 32, buffer: 64, epochs: 4, learning_rate: 3e-3, ..PpoConfig::default() };
        let mut tr = Trainer::new(net, cfg, 5, d);
        let s = 64;
        let mut buf = RolloutBuffer::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        use rand::Rng;
        for i in 0..s {
            buf.maps.extend((0..OBS_MAP_LEN).map(|_| rng.random_range(0.0..1.0f32)));
            buf.states.extend([0.0; 4]);
            buf.commands.extend([5.0, 0.0]);
            // Good action +x (advantage +1), bad -x (advantage -1).
            let a = if i % 2 == 0 { 0.5 } else { -0.5 };
            buf.actions.extend([a, 0.0]);
            buf.log_probs.push(sampling::log_prob([a, 0.0], [0.0, 0.0], [0.0, 0.0]));
            buf.values.push(0.0);
            buf.advantages.push(if i % 2 == 0 { 1.0 } else { -1.0 });
            buf.returns.push(0.0);
        }
        let before =
            tr.inference_net().forward_host(1, &buf.maps[..OBS_MAP_LEN], &[0.0; 4], &[5.0, 0.0], &Device::flex());
        let stats = tr.update(&buf, 0.0);
        let after =
            tr.inference_net().forward_host(1, &buf.maps[..OBS_MAP_LEN], &[0.0; 4], &[5.0, 0.0], &Device::flex());
        assert_eq!(stats.minibatches, 8);
        assert!(stats.grad_norm > 0.0 && stats.policy_loss.is_finite());
        assert!(after.unwrap().accel_mean[0] > before.unwrap().accel_mean[0] + 0.01, "mean x moves towards +0.5");
    }

    /// One sample of a still drone with the goal 5 m ahead, a zero action of zero advantage, this
    /// return, and a privileged observation of zeros but its first value.
    fn push_still_sample(buf: &mut RolloutBuffer, map: &[f32], ret: f32, privileged_first: f32) {
        buf.maps.extend_from_slice(map);
        buf.states.extend([0.0; 4]);
        buf.commands.extend([5.0, 0.0]);
        buf.actions.extend([0.0, 0.0]);
        buf.log_probs.push(sampling::log_prob([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]));
        buf.values.push(0.0);
        buf.advantages.push(0.0);
        buf.returns.push(ret);
        let mut p = [0.0; PRIVILEGED_LEN];
        p[0] = privileged_first;
        buf.privileged.extend(p);
    }

    /// Returns that only the privileged observation predicts (its first value): the value
    /// loss trains the privileged branch, whose output layer starts at zero.
    #[test]
    fn an_update_trains_the_privileged_critic_on_the_privileged_observation() {
        let d = Device::flex().autodiff();
        let net_cfg = NetConfig { privileged_critic: vec![16], ..NetConfig::preset(Preset::Tiny) };
        let net = PolicyNet::new(&net_cfg, 6.0, 2, &d).unwrap();
        let plain = flatten_params(&PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 2, &d).unwrap()).len();
        let cfg = PpoConfig { minibatch: 32, buffer: 64, epochs: 8, learning_rate: 3e-3, ..PpoConfig::default() };
        let mut tr = Trainer::new(net, cfg, 5, d);
        assert!(tr.params[plain..].iter().rev().take(17).all(|&w| w == 0.0), "the output layer starts at zero");
        let mut buf = RolloutBuffer::default();
        for i in 0..64 {
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            push_still_sample(&mut buf, &[1.0; OBS_MAP_LEN], sign, 5.0 * sign);
        }
        let value = |tr: &Trainer, sign: f32| {
            let mut p = [0.0; PRIVILEGED_LEN];
            p[0] = 5.0 * sign;
            let m = [1.0; OBS_MAP_LEN];
            tr.inference_net()
                .forward_host_privileged(1, &m, &[0.0; 4], &[5.0, 0.0], Some(&p), &Device::flex())
                .unwrap()
                .value[0]
        };
        assert_eq!(value(&tr, 1.0), value(&tr, -1.0), "the same map, state and command: no difference yet");
        for _ in 0..5 {
            tr.update(&buf, 0.0);
        }
        assert!(value(&tr, 1.0) > value(&tr, -1.0) + 0.2, "{} vs {}", value(&tr, 1.0), value(&tr, -1.0));
    }

    /// The auxiliary head learns what only the map tells: the nearest dynamic obstacle's offset
    /// (the privileged observation's first value) is +3 m where the map's upper half is near
    /// and -3 m where its lower half is. Its loss falls with the updates, which it reports, and
    /// the head is drawn last: the same seed gives the same actor and critic with or without it.
    #[test]
    fn an_update_trains_the_auxiliary_head_to_read_the_privileged_observation_from_the_map() {
        let d = Device::flex().autodiff();
        let net_cfg = NetConfig { aux_privileged: vec![16], ..NetConfig::preset(Preset::Tiny) };
        let net = PolicyNet::new(&net_cfg, 6.0, 2, &d).unwrap();
        let plain = flatten_params(&PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 2, &d).unwrap());
        assert_eq!(flatten_params(&net)[..plain.len()], plain[..], "the plain network's parameters are a prefix");
        let cfg = PpoConfig { minibatch: 32, buffer: 64, epochs: 4, learning_rate: 3e-3, ..PpoConfig::default() };
        let mut tr = Trainer::new(net, cfg, 5, d);
        let mut buf = RolloutBuffer::default();
        for i in 0..64 {
            let upper = i % 2 == 0;
            let mut map = [1.0; OBS_MAP_LEN];
            let rows = if upper { 0..OBS_MAP_LEN / 2 } else { OBS_MAP_LEN / 2..OBS_MAP_LEN };
            map[rows].fill(0.2);
            push_still_sample(&mut buf, &map, 0.0, if upper { 3.0 } else { -3.0 });
        }
        let first = tr.update(&buf, 0.0).aux_loss.unwrap();
        let mut last = first;
        for _ in 0..20 {
            last = tr.update(&buf, 0.0).aux_loss.unwrap();
        }
        assert!(last < 0.5 * first, "the auxiliary loss went from {first} to {last}");
        let explained = tr.update(&buf, 0.0).aux_explained.unwrap();
        assert!(explained > 0.5, "it explains {explained} of its targets' spread");
        // It reads the map: the first output (the offset / 10 m) follows the near half.
        let dev = Device::flex();
        let net = tr.inference_net();
        let predicted = |i: usize| {
            let (m, st, c) = observation_tensors(&buf.maps, &buf.states, &buf.commands, &[i], &dev);
            let p = privileged_tensor(&buf.privileged, &[i], &dev);
            let (pred, _) = net.forward_train(m, st, c, Some(p), true).aux.unwrap();
            read(pred.slice([0..1, 0..1]).reshape([1]))[0]
        };
        let (up, down) = (predicted(0), predicted(1));
        assert!(up > 0.1 && down < -0.1, "predicted {up} and {down} for +0.3 and -0.3");
        // Without privileged observations the head is not trained, and says so.
        buf.privileged.clear();
        assert_eq!(tr.update(&buf, 0.0).aux_loss, None);
    }
}
