//! The policy network (DESIGN §7): an IMPALA-style ResNet encoder on the obstacle map, a dense
//! layer, concatenation with the scaled state and command, an MLP, and the actor and critic heads.
//!
//! ```text
//! obstacle_map [N,1,36,36]
//!   per stack c in channels:  conv3x3(pad 1, c) -> maxpool 3x3 stride 2 (pad 1)
//!                             (pool = "time": maxpool 1x3 stride (1, 2), the 36 sectors kept)
//!                             -> blocks x [ x + conv3x3(relu(conv3x3(relu(x)))) ]
//!   relu -> flatten -> dense -> relu                                   = features [N, dense]
//! state [N,4] * STATE_SCALE, command [N,2] * COMMAND_SCALE             (raw SI in, ~[-1,1] out)
//! concat(features, state, command) -> mlp x [ linear -> relu ]         = z
//! accel_mean = tanh(linear(z)) [N,2];  value = linear(z) [N,1];  log_std = parameter [2]
//!
//! with [NetConfig::range_rate]: the first convolution reads [N,2,36,36], the map (as map_input
//! says) and beside it `range_rate_channel(map, velocity)` (see [`RangeRate`]).
//!
//! with [NetConfig::privileged_critic] (training only; not exported):
//! privileged [N,P] * privileged_scale, its 2-vectors turned like the state's
//! value += linear0(mlp_p x [ linear -> relu ](concat(z, privileged)))  (last layer zero at init)
//!
//! with [NetConfig::aux_privileged] (training only; not exported): an auxiliary head that
//! predicts the privileged observation from z, so that the trunk learns to carry it
//! aux = linear(mlp_a x [ linear -> relu ](z)) [N,P]  ~  privileged * privileged_scale (turned)
//! ```
//!
//! With [`Head::Q`] (the Double-DQN baseline) the actor layer has one output per action of
//! [`DQN_ACTIONS`] instead: `q = linear(z) [N,9]`, `accel_mean = DQN_ACTIONS[argmax q]` (turned
//! back from the goal frame), `value = max q`; the critic layer and the log-std are unused.
//!
//! The stacks are Unity ML-Agents' `resnet` encoder, except that the max-pool pads by 1 (as the
//! project's independent Python writer of contract models does): 36 -> 18 -> 9 -> 5.
//!
//! Initialisation is seeded and independent of burn's global RNG. Convolutions take PyTorch's
//! default (weights and biases uniform in +-1/sqrt(fan_in)), as ML-Agents' `resnet` encoder does:
//! with He-normal convolutions the unnormalised residual sums double their variance per block
//! and the paper preset's features reach ~9 at initialisation. Dense and MLP weights are He-normal
//! (std sqrt(2 / fan_in)) with biases uniform in +-1/sqrt(fan_in); the actor head's weights have
//! std `actor_gain`/sqrt(fan_in), the value head's 1/sqrt(fan_in), both with zero biases. The same
//! config, `a_max` and seed give the same weights, bit for bit.

use crate::config::{ConfigError, Frame, Head, MapInput, NetConfig, Pool, RangeRate, SectorPadding};
use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::pool::MaxPool2d;
use burn::nn::{Linear, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use dynav_proto::msg::dynav_msgs::{COMMAND_LEN, OBS_MAP_COLS, OBS_MAP_LEN, OBS_MAP_ROWS, STATE_LEN};
use dynav_sim::privileged::{privileged_scale, PRIVILEGED_LEN, PRIVILEGED_VECTORS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Velocity scale in m/s: the state's velocity is divided by it (6 m/s is the fastest obstacle
/// of the training arena and above the drone's cruise speed).
pub const VELOCITY_SCALE: f32 = 6.0;
/// Command scale in m: the goal vector is divided by it (the encoder's 10 m range `d_max`).
pub const COMMAND_SCALE: f32 = 10.0;

/// The Double-DQN baseline's discrete actions ([`Head::Q`]), as network outputs (1 = `a_max`) in
/// the network's frame: action 0 hovers (no acceleration), action `k` in 1..=8 accelerates at
/// `a_max` towards `(k - 1) * 45` degrees from the frame's x axis.
pub const DQN_ACTIONS: [[f32; 2]; 9] = {
    const H: f32 = std::f32::consts::FRAC_1_SQRT_2;
    [[0.0, 0.0], [1.0, 0.0], [H, H], [0.0, 1.0], [-H, H], [-1.0, 0.0], [-H, -H], [0.0, -1.0], [H, -H]]
};

/// [`DQN_ACTIONS`] row-major, `[9, 2]`, as the forward pass and the exported graph gather them.
pub fn dqn_action_table() -> Vec<f32> {
    DQN_ACTIONS.iter().flatten().copied().collect()
}

/// Errors of building or running the network.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NetError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// `a_max` is not a positive finite number.
    #[error("a_max = {0} must be a positive finite number (m/s^2)")]
    AMax(f32),
    /// Inputs of the wrong size.
    #[error("bad inputs: {0}")]
    Inputs(String),
    /// A tensor could not be read back.
    #[error("cannot read a tensor back: {0}")]
    Read(String),
}

/// One residual block: `x + conv2(relu(conv1(relu(x))))`.
#[derive(Module, Debug)]
pub struct ResBlock {
    /// First 3x3 convolution.
    pub conv1: Conv2d,
    /// Second 3x3 convolution.
    pub conv2: Conv2d,
}

/// One IMPALA stack: conv3x3 -> maxpool 3x3/2 -> residual blocks.
#[derive(Module, Debug)]
pub struct Stack {
    /// The stack's 3x3 convolution.
    pub conv: Conv2d,
    /// Max-pool 3x3, stride 2, padding 1.
    pub pool: MaxPool2d,
    /// Residual blocks.
    pub blocks: Vec<ResBlock>,
}

/// The privileged critic: an MLP on the trunk's features and the privileged observation whose
/// output is added to the critic head's value. Its last layer starts at zero, so a network
/// initialised from one without it starts with the same values.
#[derive(Module, Debug)]
pub struct PrivilegedCritic {
    /// Hidden layers (ReLU).
    pub hidden: Vec<Linear>,
    /// Output layer, zero at initialisation.
    pub out: Linear,
}

/// The auxiliary head: an MLP from the trunk's features `z` to the privileged observation
/// (scaled, in the network's frame), trained by a regression loss beside PPO's
/// ([`crate::ppo::PpoConfig::aux_coef`]). The actor and critic never read it.
#[derive(Module, Debug)]
pub struct AuxHead {
    /// Hidden layers (ReLU).
    pub hidden: Vec<Linear>,
    /// Output layer, `PRIVILEGED_LEN` wide.
    pub out: Linear,
}

/// The heads of one training forward pass ([`PolicyNet::forward_train`]).
#[derive(Debug, Clone)]
pub struct TrainHeads {
    /// The pre-squash mean [N,2].
    pub mu: Tensor<2>,
    /// The log-std [2].
    pub log_std: Tensor<1>,
    /// The value [N,1].
    pub value: Tensor<2>,
    /// The auxiliary head's prediction and its target, both [N, PRIVILEGED_LEN], when the
    /// network has one and the privileged observation was given.
    pub aux: Option<(Tensor<2>, Tensor<2>)>,
}

/// The policy network: actor (tanh mean, learned log-std) and critic on a shared trunk.
#[derive(Module, Debug)]
pub struct PolicyNet {
    /// Encoder stacks.
    pub stacks: Vec<Stack>,
    /// Dense layer after the encoder.
    pub dense: Linear,
    /// MLP after the concatenation.
    pub mlp: Vec<Linear>,
    /// Actor head (pre-tanh mean).
    pub actor: Linear,
    /// Critic head.
    pub critic: Linear,
    /// Learned log standard deviation of the Gaussian before the tanh, [2].
    pub log_std: Param<Tensor<1>>,
    /// The privileged critic branch ([`NetConfig::privileged_critic`]); last, so that the
    /// parameters of the same network without it are a prefix of this one's.
    pub privileged: Option<PrivilegedCritic>,
    /// The auxiliary head ([`NetConfig::aux_privileged`]); after the privileged critic, so that
    /// the parameters of the same network without it are a prefix of this one's.
    pub aux: Option<AuxHead>,
    /// The configuration the network was built from.
    #[module(skip)]
    pub config: NetConfig,
    /// Output scale in m/s^2 (an output of 1 is `a_max`); also scales the state's acceleration.
    #[module(skip)]
    pub a_max: f32,
}

/// The three outputs of a forward pass.
#[derive(Debug, Clone)]
pub struct NetOutput {
    /// `[N, 2]` tanh-squashed mean action in [-1, 1].
    pub accel_mean: Tensor<2>,
    /// `[2]` log standard deviation before the tanh.
    pub log_std: Tensor<1>,
    /// `[N, 1]` value estimate.
    pub value: Tensor<2>,
}

/// The outputs of a forward pass, read back into host memory.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HostOutput {
    /// `[N, 2]` row-major mean actions in [-1, 1].
    pub accel_mean: Vec<f32>,
    /// Log standard deviation.
    pub log_std: [f32; 2],
    /// `[N]` values.
    pub value: Vec<f32>,
}

struct Init {
    rng: ChaCha8Rng,
}

impl Init {
    fn normal(&mut self) -> f32 {
        let u1: f32 = self.rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = self.rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    fn normals(&mut self, n: usize, std: f32) -> Vec<f32> {
        (0..n).map(|_| self.normal() * std).collect()
    }

    fn uniforms(&mut self, n: usize, bound: f32) -> Vec<f32> {
        (0..n).map(|_| self.rng.random_range(-bound..=bound)).collect()
    }

    fn conv(&mut self, cin: usize, cout: usize, padding: PaddingConfig2d, device: &Device) -> Conv2d {
        let fan_in = cin * 9;
        let bound = 1.0 / (fan_in as f32).sqrt();
        let w = self.uniforms(cout * fan_in, bound);
        let b = self.uniforms(cout, bound);
        Conv2d {
            weight: Param::from_data(TensorData::new(w, [cout, cin, 3, 3]), device),
            bias: Some(Param::from_data(TensorData::new(b, [cout]), device)),
            stride: [1, 1],
            kernel_size: [3, 3],
            dilation: [1, 1],
            groups: 1,
            padding,
        }
    }

    /// A linear layer, weight stored `[in, out]` as burn does; `std` of the weights and
    /// `bias_bound` of the uniform biases (0 = zero biases).
    fn linear(&mut self, fin: usize, fout: usize, std: f32, bias_bound: f32, device: &Device) -> Linear {
        let w = self.normals(fin * fout, std);
        let b = if bias_bound > 0.0 { self.uniforms(fout, bias_bound) } else { vec![0.0; fout] };
        Linear {
            weight: Param::from_data(TensorData::new(w, [fin, fout]), device),
            bias: Some(Param::from_data(TensorData::new(b, [fout]), device)),
        }
    }

    fn hidden(&mut self, fin: usize, fout: usize, device: &Device) -> Linear {
        self.linear(fin, fout, (2.0 / fin as f32).sqrt(), 1.0 / (fin as f32).sqrt(), device)
    }

    /// Hidden layers of these widths on an input `fin` wide, and the width they end at.
    fn hidden_stack(&mut self, fin: usize, widths: &[usize], device: &Device) -> (Vec<Linear>, usize) {
        let mut w = fin;
        let layers = widths
            .iter()
            .map(|&h| {
                let l = self.hidden(w, h, device);
                w = h;
                l
            })
            .collect();
        (layers, w)
    }
}

/// `x` through each layer and a ReLU.
fn relu_stack(layers: &[Linear], mut x: Tensor<2>) -> Tensor<2> {
    for layer in layers {
        x = relu(layer.forward(x));
    }
    x
}

/// Padding of the 3x3 convolutions and max-pools: 1 on every side, or, with a circular sector
/// axis, 1 on the time axis only (the rows are wrapped by [`wrap_sectors`] before).
fn padding(sectors: SectorPadding) -> PaddingConfig2d {
    match sectors {
        SectorPadding::Zeros => PaddingConfig2d::Explicit(1, 1, 1, 1),
        SectorPadding::Circular => PaddingConfig2d::Explicit(0, 1, 0, 1),
    }
}

/// `[N, C, H, W]` -> `[N, C, H + 2, W]`: the last row above the first and the first below the
/// last, so that a 3x3 window at sector 1 sees sector 36.
pub fn wrap_sectors(x: Tensor<4>) -> Tensor<4> {
    wrap_sectors_by(x, 1)
}

fn pool(sectors: SectorPadding, merge: Pool) -> MaxPool2d {
    match merge {
        Pool::Both => MaxPool2d {
            stride: [2, 2],
            kernel_size: [3, 3],
            padding: padding(sectors),
            dilation: [1, 1],
            ceil_mode: false,
        },
        // One sector high: nothing to pad or wrap on the sector axis.
        Pool::Time => MaxPool2d {
            stride: [1, 2],
            kernel_size: [1, 3],
            padding: PaddingConfig2d::Explicit(0, 1, 0, 1),
            dilation: [1, 1],
            ceil_mode: false,
        },
    }
}

/// Row of the goal's sector in the goal-aligned frame: the middle of the map, so that the way to
/// the goal and its neighbours lie away from the zero-padded edges.
pub const GOAL_ROW: usize = OBS_MAP_ROWS / 2;

/// Unit vectors of the sector centres, `[2, 36]` row-major (the cosines, then the sines): the
/// score `command . u_s` is largest for the sector the goal lies in (DESIGN §5: sector `s` covers
/// azimuths `[2 pi s / 36, 2 pi (s + 1) / 36)`, its centre is at `2 pi (s + 1/2) / 36`).
pub fn sector_centres() -> Vec<f32> {
    let n = OBS_MAP_ROWS;
    let angle = |s: usize| std::f64::consts::TAU * (s as f64 + 0.5) / n as f64;
    let mut u: Vec<f32> = (0..n).map(|s| angle(s).cos() as f32).collect();
    u.extend((0..n).map(|s| angle(s).sin() as f32));
    u
}

/// The rotations of the goal-aligned frame, one per goal sector `k`: `[36, 2, 2]` row-major,
/// in the row-vector convention (`v_row . into[k]` is the row of `R(-alpha_k) v`, `mu_row .
/// back[k]` the row of `R(alpha_k) mu`), `alpha_k = 2 pi (k - GOAL_ROW) / 36`.
pub fn goal_frame_tables() -> (Vec<f32>, Vec<f32>) {
    let n = OBS_MAP_ROWS;
    let (mut into, mut back) = (Vec::with_capacity(4 * n), Vec::with_capacity(4 * n));
    for k in 0..n {
        let alpha = std::f64::consts::TAU * (k as f64 - GOAL_ROW as f64) / n as f64;
        let (s, c) = (alpha.sin() as f32, alpha.cos() as f32);
        into.extend([c, -s, s, c]);
        back.extend([c, s, -s, c]);
    }
    (into, back)
}

/// The goal-aligned frame of a batch ([`Frame::Goal`]). With `k` the goal's sector (the
/// argmax of [`sector_centres`] scores, lowest index on a tie) and `alpha = 2 pi (k - 18) / 36`:
/// row `j` of the turned map is sector `(j + k - 18) mod 36` of the original, so row `j` covers
/// the azimuths `[2 pi j / 36, 2 pi (j + 1) / 36)` of the turned frame and the goal lies in row
/// 18; every 2-vector of the state and the command is turned by `-alpha`; the mean action is
/// turned back by `+alpha`. The value does not depend on the frame.
#[derive(Debug, Clone)]
pub struct GoalFrame {
    rows: Tensor<4, Int>,
    into: Tensor<3>,
    back: Tensor<3>,
}

impl GoalFrame {
    /// The frame of each row of `command` `[N, 2]` (raw, in metres).
    pub fn new(command: &Tensor<2>) -> Self {
        let device = command.device();
        let [n, _] = command.dims();
        let rows_n = OBS_MAP_ROWS;
        let centres = Tensor::<2>::from_data(TensorData::new(sector_centres(), [2, rows_n]), &device);
        let k = command.clone().matmul(centres).argmax(1); // [N, 1]
        let shift = (rows_n - GOAL_ROW) as i64;
        let offsets = Tensor::<1, Int>::arange(shift..shift + rows_n as i64, &device).reshape([1, rows_n]);
        let rows = (k.clone() + offsets).remainder_scalar(rows_n as i64).reshape([n, 1, rows_n, 1]).expand([
            n,
            1,
            rows_n,
            OBS_MAP_COLS,
        ]);
        let (into, back) = goal_frame_tables();
        let k = k.reshape([n]);
        let table = |t: Vec<f32>| {
            Tensor::<2>::from_data(TensorData::new(t, [rows_n, 4]), &device).select(0, k.clone()).reshape([n, 2, 2])
        };
        Self { rows, into: table(into), back: table(back) }
    }

    /// The map `[N, 1, 36, 36]` with its sector rows turned.
    pub fn map(&self, map: Tensor<4>) -> Tensor<4> {
        map.gather(2, self.rows.clone())
    }

    /// `x` `[N, 2 m]`, m consecutive 2-vectors per row, each turned by `-alpha`.
    pub fn turn(&self, x: Tensor<2>) -> Tensor<2> {
        Self::apply(x, &self.into)
    }

    /// The mean action `[N, 2]` turned back by `+alpha`.
    pub fn turn_back(&self, mu: Tensor<2>) -> Tensor<2> {
        Self::apply(mu, &self.back)
    }

    fn apply(x: Tensor<2>, r: &Tensor<3>) -> Tensor<2> {
        let [n, w] = x.dims();
        x.reshape([n, w / 2, 2]).matmul(r.clone()).reshape([n, w])
    }
}

/// How far a free cell counts from any range when the range-rate channel picks a neighbour's
/// older return (map units; a real difference is at most 1).
pub const FREE_AWAY: f32 = 1000.0;

/// The sector offsets the range-rate channel tries after the sector itself, in order: -1, +1,
/// -2, +2, ... up to `k`.
pub fn neighbour_offsets(k: usize) -> Vec<isize> {
    (1..=k as isize).flat_map(|o| [-o, o]).collect()
}

/// `t` `[N, C, rows, W]` with its last `k` sector rows put before the first and its first `k`
/// after the last (the sector axis wrapped by `k`): row `k + j` of the result is row `j`.
fn wrap_sectors_by(t: Tensor<4>, k: usize) -> Tensor<4> {
    let [n, c, rows, w] = t.dims();
    Tensor::cat(
        vec![t.clone().slice([0..n, 0..c, rows - k..rows, 0..w]), t.clone(), t.slice([0..n, 0..c, 0..k, 0..w])],
        2,
    )
}

/// The range-rate channel `[N, 1, 36, 36]` of a distance map `[N, 1, 36, 36]` and the drone's
/// velocity `[N, 2]` (m/s), both in the same frame (see [`RangeRate`] for the formula).
pub fn range_rate_channel(map: Tensor<4>, velocity: Tensor<2>, r: &RangeRate) -> Tensor<4> {
    let device = map.device();
    let [n, c, rows, cols] = map.dims();
    let lag = r.lag.min(cols);
    let newer = map.clone().slice([0..n, 0..c, 0..rows, 0..cols - lag]);
    let older = map.slice([0..n, 0..c, 0..rows, lag..cols]);
    let k = r.neighbours.min(rows / 2);
    let w = r.surface.min(rows / 2);
    let (diff, seen) = if w > 0 {
        // Each column's nearest range over sectors s - w ..= s + w (around the wrap), kept only
        // where sector s itself holds that nearest newer range: a surface's nearest point,
        // whose range changes at the relative velocity along the sector's own centre.
        let near = |t: Tensor<4>| {
            let c2 = t.dims()[3];
            let wrapped = wrap_sectors_by(t.clone(), w);
            neighbour_offsets(w).into_iter().fold(t, |m, o| {
                let j = (w as isize + o) as usize;
                m.min_pair(wrapped.clone().slice([0..n, 0..c, j..j + rows, 0..c2]))
            })
        };
        let (newer_near, older_near) = (near(newer.clone()), near(older));
        let seen = newer.clone().lower_equal(newer_near).float()
            * newer.clone().lower_elem(1.0).float()
            * older_near.clone().lower_elem(1.0).float();
        (newer - older_near, seen)
    } else if k == 0 {
        let seen = newer.clone().lower_elem(1.0).float() * older.clone().lower_elem(1.0).float();
        (newer - older, seen)
    } else {
        // Of the older returns in sectors s - k ..= s + k (around the wrap), the one whose range
        // is closest to the newer one: the sector itself first, then -1, +1, -2, +2, ... (the
        // first wins a tie). A free cell counts as 1000 map units away, so it is never taken
        // while any of them holds a return.
        let w = older.dims()[3];
        let wrapped = wrap_sectors_by(older, k);
        let candidate = |offset: isize| {
            let j = (k as isize + offset) as usize;
            let cand = wrapped.clone().slice([0..n, 0..c, j..j + rows, 0..w]);
            let cand = cand.clone() + cand.greater_equal_elem(1.0).float().mul_scalar(FREE_AWAY);
            let d = newer.clone() - cand;
            (d.clone(), d.abs())
        };
        let (mut best, mut best_abs) = candidate(0);
        for offset in neighbour_offsets(k) {
            let (d, a) = candidate(offset);
            let closer = a.clone().lower(best_abs.clone());
            best = best.mask_where(closer.clone(), d);
            best_abs = best_abs.mask_where(closer, a);
        }
        let seen = newer.lower_elem(1.0).float() * best_abs.lower_elem(2.0).float();
        (best, seen)
    };
    let centres = Tensor::<2>::from_data(TensorData::new(sector_centres(), [2, rows]), &device);
    let own = velocity.matmul(centres).reshape([n, 1, rows, 1]);
    let rate =
        (diff.mul_scalar(r.d_max / (lag as f32 * r.column_s)) + own).div_scalar(VELOCITY_SCALE).clamp(-1.0, 1.0) * seen;
    Tensor::cat(vec![rate, Tensor::<4>::zeros([n, c, rows, lag], &device)], 3)
}

/// The parameters (in `flatten_params` order) of a network with `config`'s sizes and the
/// range-rate channel, from `params` of the same network without it: the first convolution's
/// weight `[c, 1, 3, 3]` becomes `[c, 2, 3, 3]` with zeros for the new channel, so the widened
/// network computes what the source did until training moves those weights.
///
/// # Errors
/// [`NetError::Inputs`] when `params` is too short to hold the first convolution.
pub fn add_rate_channel(params: &[f32], config: &NetConfig) -> Result<Vec<f32>, NetError> {
    const K: usize = 9;
    let c = config.channels.first().copied().unwrap_or(0);
    if params.len() < c * K {
        return Err(NetError::Inputs(format!(
            "{} parameters cannot hold a first convolution of {c} x 9",
            params.len()
        )));
    }
    let mut out = Vec::with_capacity(params.len() + c * K);
    for w in params[..c * K].chunks(K) {
        out.extend_from_slice(w);
        out.extend([0.0; K]);
    }
    out.extend_from_slice(&params[c * K..]);
    Ok(out)
}

/// The multiplicative scale of the state inputs `[v_x, v_y, a_prev_x, a_prev_y]`.
pub fn state_scale(a_max: f32) -> [f32; STATE_LEN] {
    [1.0 / VELOCITY_SCALE, 1.0 / VELOCITY_SCALE, 1.0 / a_max, 1.0 / a_max]
}

/// The multiplicative scale of the command inputs `[goal_x - x, goal_y - y]`.
pub fn command_scale() -> [f32; COMMAND_LEN] {
    [1.0 / COMMAND_SCALE; COMMAND_LEN]
}

impl PolicyNet {
    /// A seeded, randomly initialised network on `device` (use `Device::flex()` for inference,
    /// `Device::flex().autodiff()` for training).
    pub fn new(config: &NetConfig, a_max: f32, seed: u64, device: &Device) -> Result<Self, NetError> {
        config.validate()?;
        if !(a_max.is_finite() && a_max > 0.0) {
            return Err(NetError::AMax(a_max));
        }
        let mut init = Init { rng: ChaCha8Rng::seed_from_u64(seed) };
        let mut stacks = Vec::with_capacity(config.channels.len());
        let mut cin = config.input_channels();
        let pad = || padding(config.sector_padding);
        for &c in &config.channels {
            let conv = init.conv(cin, c, pad(), device);
            let blocks = (0..config.blocks)
                .map(|_| ResBlock { conv1: init.conv(c, c, pad(), device), conv2: init.conv(c, c, pad(), device) })
                .collect();
            stacks.push(Stack { conv, pool: pool(config.sector_padding, config.pool), blocks });
            cin = c;
        }
        let side = config.spatial_rows(OBS_MAP_ROWS);
        let side_w = config.spatial_sides(OBS_MAP_COLS);
        let feat = cin * side.last().copied().unwrap_or(OBS_MAP_ROWS) * side_w.last().copied().unwrap_or(OBS_MAP_COLS);
        let dense = init.hidden(feat, config.dense, device);
        let concat = config.dense + STATE_LEN + COMMAND_LEN + OBS_MAP_ROWS * config.map_skip;
        let (mlp, width) = init.hidden_stack(concat, &config.mlp, device);
        let actor = match config.head {
            Head::Gaussian => init.linear(width, 2, config.actor_gain * (1.0 / width as f32).sqrt(), 0.0, device),
            Head::Q => init.linear(width, DQN_ACTIONS.len(), (1.0 / width as f32).sqrt(), 0.0, device),
        };
        let critic = init.linear(width, 1, (1.0 / width as f32).sqrt(), 0.0, device);
        let log_std = Param::from_data(TensorData::new(vec![config.init_log_std; 2], [2]), device);
        // Drawn after everything else: the same seed gives the same trunk and heads either way.
        let privileged = (!config.privileged_critic.is_empty()).then(|| {
            let (hidden, w) = init.hidden_stack(width + PRIVILEGED_LEN, &config.privileged_critic, device);
            PrivilegedCritic { hidden, out: init.linear(w, 1, 0.0, 0.0, device) }
        });
        let aux = (!config.aux_privileged.is_empty()).then(|| {
            let (hidden, w) = init.hidden_stack(width, &config.aux_privileged, device);
            AuxHead { hidden, out: init.linear(w, PRIVILEGED_LEN, (1.0 / w as f32).sqrt(), 0.0, device) }
        });
        Ok(Self { stacks, dense, mlp, actor, critic, log_std, privileged, aux, config: config.clone(), a_max })
    }

    /// Number of trainable values (weights, biases and the log-std).
    pub fn parameter_count(&self) -> usize {
        self.num_params()
    }

    /// The forward pass on raw SI observations: `map` [N,1,36,36], `state` [N,4], `command` [N,2].
    /// A [`Head::Q`] network gives its greedy action and its Q-value (see the module docs).
    pub fn forward(&self, map: Tensor<4>, state: Tensor<2>, command: Tensor<2>) -> NetOutput {
        if self.config.head == Head::Q {
            return self.forward_greedy(map, state, command);
        }
        let (mu, log_std, value) = self.forward_heads(map, state, command);
        NetOutput { accel_mean: mu.tanh(), log_std, value }
    }

    /// The forward pass up to the heads: the pre-squash mean `mu` [N,2] (`accel_mean =
    /// tanh(mu)`), the log-std [2] and the value [N,1]. The learner evaluates log-probabilities
    /// on `mu` directly, which stays exact where `tanh(mu)` saturates.
    pub fn forward_heads(
        &self,
        map: Tensor<4>,
        state: Tensor<2>,
        command: Tensor<2>,
    ) -> (Tensor<2>, Tensor<1>, Tensor<2>) {
        self.forward_heads_privileged(map, state, command, None)
    }

    /// [`Self::forward_heads`] with the privileged observation `[N, PRIVILEGED_LEN]` (raw SI, the
    /// layout of `dynav_sim::privileged`) for the privileged critic. Without a privileged critic,
    /// or with `None`, the value is the plain critic head's (what the exported model computes).
    pub fn forward_heads_privileged(
        &self,
        map: Tensor<4>,
        state: Tensor<2>,
        command: Tensor<2>,
        privileged: Option<Tensor<2>>,
    ) -> (Tensor<2>, Tensor<1>, Tensor<2>) {
        let h = self.forward_train(map, state, command, privileged, false);
        (h.mu, h.log_std, h.value)
    }

    /// The training forward pass: [`Self::forward_heads_privileged`]'s heads and, with `aux` and
    /// an auxiliary head, its prediction beside the target it is trained towards (the privileged
    /// observation scaled by `privileged_scale` and turned into the network's frame).
    pub fn forward_train(
        &self,
        map: Tensor<4>,
        state: Tensor<2>,
        command: Tensor<2>,
        privileged: Option<Tensor<2>>,
        aux: bool,
    ) -> TrainHeads {
        let (z, frame) = self.trunk(map, state, command);
        let mu = self.actor.forward(z.clone());
        let mu = match &frame {
            Some(f) => f.turn_back(mu),
            None => mu,
        };
        let mut value = self.critic.forward(z.clone());
        let wanted = self.privileged.is_some() || (aux && self.aux.is_some());
        let x = privileged.filter(|_| wanted).map(|x| privileged_in_frame(x, &frame));
        if let (Some(pc), Some(x)) = (&self.privileged, &x) {
            let h = relu_stack(&pc.hidden, Tensor::cat(vec![z.clone(), x.clone()], 1));
            value = value + pc.out.forward(h);
        }
        let aux = match (&self.aux, x) {
            (Some(head), Some(target)) if aux => Some((head.out.forward(relu_stack(&head.hidden, z)), target)),
            _ => None,
        };
        TrainHeads { mu, log_std: self.log_std.val(), value, aux }
    }

    /// The Q-values `[N, 9]` of a [`Head::Q`] network, one per action of [`DQN_ACTIONS`] (for a
    /// Gaussian head this is the pre-tanh mean in the network's frame, `[N, 2]`).
    pub fn forward_q(&self, map: Tensor<4>, state: Tensor<2>, command: Tensor<2>) -> Tensor<2> {
        let (z, _) = self.trunk(map, state, command);
        self.actor.forward(z)
    }

    /// The accelerations (network outputs, 1 = `a_max`) of the discrete actions `index` `[N]`
    /// of [`DQN_ACTIONS`], turned back from the goal frame of `command` `[N, 2]` when the
    /// network reads the goal frame: what the drone flies for those actions.
    pub fn q_actions(&self, command: &Tensor<2>, index: Tensor<1, Int>) -> Tensor<2> {
        let device = command.device();
        let a = Tensor::<2>::from_data(TensorData::new(dqn_action_table(), [DQN_ACTIONS.len(), 2]), &device)
            .select(0, index);
        match self.config.frame {
            Frame::Goal => GoalFrame::new(command).turn_back(a),
            Frame::World => a,
        }
    }

    /// The greedy outputs of a [`Head::Q`] network: the best action's acceleration, the
    /// log-std parameter (unused) and the best Q-value as the value.
    fn forward_greedy(&self, map: Tensor<4>, state: Tensor<2>, command: Tensor<2>) -> NetOutput {
        let q = self.forward_q(map, state, command.clone());
        let [n, _] = q.dims();
        let best = q.clone().argmax(1).reshape([n]);
        NetOutput { accel_mean: self.q_actions(&command, best), log_std: self.log_std.val(), value: q.max_dim(1) }
    }

    /// The shared trunk: encoder, dense layer, scaled state and command, MLP; `z` `[N, width]`
    /// and the goal frame the inputs were turned into (if the network reads the goal frame).
    fn trunk(&self, map: Tensor<4>, state: Tensor<2>, command: Tensor<2>) -> (Tensor<2>, Option<GoalFrame>) {
        let device = state.device();
        let frame = (self.config.frame == Frame::Goal).then(|| GoalFrame::new(&command));
        let (map, state, command) = match &frame {
            Some(f) => (f.map(map), f.turn(state), f.turn(command)),
            None => (map, state, command),
        };
        let circular = self.config.sector_padding == SectorPadding::Circular;
        let wrap = |x: Tensor<4>| if circular { wrap_sectors(x) } else { x };
        // The range rates read the (turned) distance map, whatever the first convolution sees.
        let rate_map = self.config.range_rate.is_some().then(|| map.clone());
        let x_in = match self.config.map_input {
            MapInput::Distance => map,
            MapInput::Proximity => map.neg().add_scalar(1.0),
        };
        let k = self.config.map_skip;
        let skip = (k > 0).then(|| {
            let n = x_in.dims()[0];
            x_in.clone().slice([0..n, 0..1, 0..OBS_MAP_ROWS, 0..k]).reshape([n, OBS_MAP_ROWS * k])
        });
        let mut x = match (&self.config.range_rate, rate_map) {
            (Some(r), Some(map)) => {
                let n = state.dims()[0];
                let velocity = state.clone().slice([0..n, 0..2]);
                Tensor::cat(vec![x_in, range_rate_channel(map, velocity, r)], 1)
            }
            _ => x_in,
        };
        let wrap_pool = |x: Tensor<4>| if self.config.pool == Pool::Both { wrap(x) } else { x };
        for stack in &self.stacks {
            x = stack.pool.forward(wrap_pool(stack.conv.forward(wrap(x))));
            for b in &stack.blocks {
                let r = b.conv2.forward(wrap(relu(b.conv1.forward(wrap(relu(x.clone()))))));
                x = x + r;
            }
        }
        let features = relu(self.dense.forward(relu(x).flatten::<2>(1, 3)));
        let s_scale =
            Tensor::<2>::from_data(TensorData::new(state_scale(self.a_max).to_vec(), [1, STATE_LEN]), &device);
        let c_scale = Tensor::<2>::from_data(TensorData::new(command_scale().to_vec(), [1, COMMAND_LEN]), &device);
        let mut parts = vec![features, state * s_scale, command * c_scale];
        parts.extend(skip);
        (relu_stack(&self.mlp, Tensor::cat(parts, 1)), frame)
    }

    /// Runs `n` observations from host slices (`maps` n*1296, `states` n*4, `commands` n*2
    /// values, the layout of the policy contract) and reads the outputs back.
    pub fn forward_host(
        &self,
        n: usize,
        maps: &[f32],
        states: &[f32],
        commands: &[f32],
        device: &Device,
    ) -> Result<HostOutput, NetError> {
        self.forward_host_privileged(n, maps, states, commands, None, device)
    }

    /// [`Self::forward_host`] with `n * PRIVILEGED_LEN` privileged values for the privileged
    /// critic (see [`Self::forward_heads_privileged`]).
    pub fn forward_host_privileged(
        &self,
        n: usize,
        maps: &[f32],
        states: &[f32],
        commands: &[f32],
        privileged: Option<&[f32]>,
        device: &Device,
    ) -> Result<HostOutput, NetError> {
        for (name, data, per) in [
            ("obstacle_map", maps, OBS_MAP_LEN),
            ("state", states, STATE_LEN),
            ("command", commands, COMMAND_LEN),
            ("privileged", privileged.unwrap_or(&[]), if privileged.is_some() { PRIVILEGED_LEN } else { 0 }),
        ] {
            if data.len() != n * per {
                return Err(NetError::Inputs(format!("{name} has {} values, expected {n} x {per}", data.len())));
            }
        }
        if n == 0 {
            return Ok(HostOutput::default());
        }
        let map = Tensor::<4>::from_data(TensorData::new(maps.to_vec(), [n, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), device);
        let state = Tensor::<2>::from_data(TensorData::new(states.to_vec(), [n, STATE_LEN]), device);
        let command = Tensor::<2>::from_data(TensorData::new(commands.to_vec(), [n, COMMAND_LEN]), device);
        let privileged =
            privileged.map(|p| Tensor::<2>::from_data(TensorData::new(p.to_vec(), [n, PRIVILEGED_LEN]), device));
        let out = if self.config.head == Head::Q {
            self.forward_greedy(map, state, command)
        } else {
            let (mu, log_std, value) = self.forward_heads_privileged(map, state, command, privileged);
            NetOutput { accel_mean: mu.tanh(), log_std, value }
        };
        let read = |d: TensorData| d.try_into_vec::<f32>().map_err(|e| NetError::Read(format!("{e:?}")));
        let log_std = read(out.log_std.into_data())?;
        Ok(HostOutput {
            accel_mean: read(out.accel_mean.into_data())?,
            log_std: [log_std.first().copied().unwrap_or(0.0), log_std.get(1).copied().unwrap_or(0.0)],
            value: read(out.value.into_data())?,
        })
    }
}

/// The privileged observation `[N, PRIVILEGED_LEN]` (raw SI) as the privileged critic and the
/// auxiliary head read it: scaled by `privileged_scale`, its 2-vectors turned into the goal
/// frame when the network reads one.
fn privileged_in_frame(x: Tensor<2>, frame: &Option<GoalFrame>) -> Tensor<2> {
    let [n, _] = x.dims();
    let scale = Tensor::<2>::from_data(TensorData::new(privileged_scale().to_vec(), [1, PRIVILEGED_LEN]), &x.device());
    let x = x * scale;
    match frame {
        Some(f) => {
            let vectors = x.clone().slice([0..n, 0..2 * PRIVILEGED_VECTORS]);
            let scalars = x.slice([0..n, 2 * PRIVILEGED_VECTORS..PRIVILEGED_LEN]);
            Tensor::cat(vec![f.turn(vectors), scalars], 1)
        }
        None => x,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn range_rates_cancel_the_drones_own_motion_and_keep_the_obstacles() {
        // lag 3 columns of 0.05 s, d_max 10 m: a map difference of 0.015 is 1 m/s.
        let r = RangeRate::default();
        let d = Device::flex();
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        let at = |s: usize, a: usize| s * OBS_MAP_COLS + a;
        // The drone flies at (2, 0) m/s. Sector 0 (centre 5 deg): a static obstacle, its range
        // shrinking at 2 cos 5 deg m/s. Sector 9 (centre 95 deg, v . u = 2 cos 95 deg): an
        // obstacle closing at 3 m/s of its own. Sector 20: a return in the newest column only
        // (free 3 columns back). Sector 30: the sector's nearest return jumps from 9 m to 2 m
        // (another obstacle): clamped to -1.
        let closing0 = 2.0 * 5.0f32.to_radians().cos();
        let closing9 = 2.0 * 95.0f32.to_radians().cos() + 3.0;
        for a in 0..OBS_MAP_COLS {
            m[at(0, a)] = 0.5 + a as f32 * 0.05 * closing0 / 10.0;
            m[at(9, a)] = 0.4 + a as f32 * 0.05 * closing9 / 10.0;
        }
        m[at(20, 0)] = 0.3;
        m[at(30, 0)] = 0.2;
        m[at(30, 3)] = 0.9;
        let map = Tensor::<4>::from_data(TensorData::new(m, [1, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), &d);
        let v = Tensor::<2>::from_data(TensorData::new(vec![2.0f32, 0.0], [1, 2]), &d);
        let rate = range_rate_channel(map, v, &r).into_data().try_into_vec::<f32>().unwrap();
        assert_eq!(rate.len(), OBS_MAP_LEN);
        for a in 0..OBS_MAP_COLS - 3 {
            assert!(rate[at(0, a)].abs() < 1e-4, "a static obstacle has no rate of its own: {}", rate[at(0, a)]);
            assert!((rate[at(9, a)] + 0.5).abs() < 1e-4, "3 m/s closing is -0.5: {}", rate[at(9, a)]);
        }
        for a in OBS_MAP_COLS - 3..OBS_MAP_COLS {
            assert_eq!((rate[at(0, a)], rate[at(9, a)]), (0.0, 0.0), "no column {a} + 3 to difference");
        }
        assert_eq!(rate[at(20, 0)], 0.0, "free 3 columns back: no rate");
        assert_eq!(rate[at(30, 0)], -1.0, "clamped");
        let free = (0..OBS_MAP_ROWS).filter(|s| ![0, 9, 30].contains(s)).all(|s| rate[at(s, 0)] == 0.0);
        assert!(free, "free sectors have no rate");
    }

    #[test]
    fn with_neighbours_the_older_return_is_the_adjacent_one_closest_in_range() {
        // lag 1 (0.05 s), 1 neighbour, the drone still. An obstacle at 4.0 m in sector 0 now
        // was at 4.2 m in sector 35 a column ago (it crossed the wrap; sectors 0 and 1 were
        // free): closing at 4 m/s, -2/3. Sector 10 now 3.0 m, a column ago 3.1 m in sector 10
        // itself and 2.9 m in sector 12 (two sectors away: not tried): closing at 2 m/s.
        // Sector 20 now 5 m, free around it a column ago: no rate.
        let r = RangeRate { lag: 1, neighbours: 1, ..RangeRate::default() };
        let d = Device::flex();
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        let at = |s: usize, a: usize| s * OBS_MAP_COLS + a;
        m[at(0, 0)] = 0.40;
        m[at(35, 1)] = 0.42;
        m[at(10, 0)] = 0.30;
        m[at(10, 1)] = 0.31;
        m[at(12, 1)] = 0.29;
        m[at(20, 0)] = 0.5;
        let map = Tensor::<4>::from_data(TensorData::new(m, [1, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), &d);
        let v = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0], [1, 2]), &d);
        let rate = range_rate_channel(map.clone(), v.clone(), &r).into_data().try_into_vec::<f32>().unwrap();
        assert!((rate[at(0, 0)] + 4.0 / 6.0).abs() < 1e-4, "{}", rate[at(0, 0)]);
        assert!((rate[at(10, 0)] + 2.0 / 6.0).abs() < 1e-4, "{}", rate[at(10, 0)]);
        assert_eq!(rate[at(20, 0)], 0.0);
        // Sector 11 now is free: no rate, although its neighbours have older returns.
        assert_eq!(rate[at(11, 0)], 0.0);
        // Without neighbours sector 0 has nothing to difference.
        let alone = range_rate_channel(map, v, &RangeRate { lag: 1, ..RangeRate::default() })
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert_eq!(alone[at(0, 0)], 0.0);
        assert!((alone[at(10, 0)] + 2.0 / 6.0).abs() < 1e-4);
    }

    #[test]
    fn with_surface_only_each_obstacles_nearest_point_has_a_rate_and_follows_it() {
        // lag 1 (0.05 s), surface 2. An obstacle's nearest point is in sector 0 at 4.0 m now
        // (sectors 35 and 1 see it at 4.4 and 4.5 m); a column ago it was in sector 35 at 4.2 m
        // (sector 0 then at 4.6 m): closing at 4 m/s, -2/3 with the drone still. Sectors 35
        // and 1 are not their neighbourhood's nearest: no rate. A still slanted wall across
        // sectors 20-25 (3.0 ... 5.0 m in every column): only sector 20 is a nearest point, at
        // rate 0. Sector 10: a lone return now, 3.0 m, and 2.9 m in sector 12 a column ago
        // (within 2 sectors): the same point, receding at 2 m/s.
        let r = RangeRate { lag: 1, surface: 2, ..RangeRate::default() };
        let d = Device::flex();
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        let at = |s: usize, a: usize| s * OBS_MAP_COLS + a;
        m[at(0, 0)] = 0.40;
        m[at(35, 0)] = 0.44;
        m[at(1, 0)] = 0.45;
        m[at(35, 1)] = 0.42;
        m[at(0, 1)] = 0.46;
        for (i, range) in [0.30f32, 0.32, 0.36, 0.40, 0.45, 0.50].into_iter().enumerate() {
            for a in 0..OBS_MAP_COLS {
                m[at(20 + i, a)] = range;
            }
        }
        m[at(10, 0)] = 0.30;
        m[at(12, 1)] = 0.29;
        let map = Tensor::<4>::from_data(TensorData::new(m.clone(), [1, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), &d);
        let still = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0], [1, 2]), &d);
        let rate = range_rate_channel(map.clone(), still, &r).into_data().try_into_vec::<f32>().unwrap();
        assert!((rate[at(0, 0)] + 4.0 / 6.0).abs() < 1e-4, "{}", rate[at(0, 0)]);
        assert!((rate[at(10, 0)] - 2.0 / 6.0).abs() < 1e-4, "{}", rate[at(10, 0)]);
        for (s, a) in [(35, 0), (1, 0)] {
            assert_eq!(rate[at(s, a)], 0.0, "sector {s} is not its neighbourhood's nearest");
        }
        for s in 20..26 {
            for a in 0..OBS_MAP_COLS - 1 {
                assert!(rate[at(s, a)].abs() < 1e-6, "sector {s} column {a}: {}", rate[at(s, a)]);
            }
        }
        let rated = (0..OBS_MAP_LEN).filter(|&i| rate[i] != 0.0).count();
        assert_eq!(rated, 2, "only the two moving nearest points have a rate");
        // Flying at (2, 0) m/s, sector 0's nearest point is read with the drone's 2 cos 5 deg
        // m/s towards it added back.
        let v = Tensor::<2>::from_data(TensorData::new(vec![2.0f32, 0.0], [1, 2]), &d);
        let rate = range_rate_channel(map, v, &r).into_data().try_into_vec::<f32>().unwrap();
        let want = (-4.0 + 2.0 * 5f32.to_radians().cos()) / 6.0;
        assert!((rate[at(0, 0)] - want).abs() < 1e-4, "{}", rate[at(0, 0)]);
    }

    #[test]
    fn with_neighbours_a_still_slanted_wall_has_no_rate_and_a_crossing_obstacle_keeps_its_own() {
        // The drone still, lag 1, 2 neighbours. A wall seen at an angle across sectors 20-25
        // (ranges 3.0 ... 5.0 m, the same in every column): every sector differences itself
        // (0), not its nearer neighbour. Sector 5: 4.0 m now; a column ago its own cell saw the
        // background at 6 m and sector 4 saw the obstacle at 4.1 m: 2 m/s closing.
        let r = RangeRate { lag: 1, neighbours: 2, ..RangeRate::default() };
        let d = Device::flex();
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        let at = |s: usize, a: usize| s * OBS_MAP_COLS + a;
        for (i, range) in [0.30f32, 0.32, 0.36, 0.40, 0.45, 0.50].into_iter().enumerate() {
            for a in 0..OBS_MAP_COLS {
                m[at(20 + i, a)] = range;
            }
        }
        m[at(5, 0)] = 0.40;
        m[at(5, 1)] = 0.60;
        m[at(4, 1)] = 0.41;
        let map = Tensor::<4>::from_data(TensorData::new(m, [1, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), &d);
        let v = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0], [1, 2]), &d);
        let rate = range_rate_channel(map, v, &r).into_data().try_into_vec::<f32>().unwrap();
        for s in 20..26 {
            for a in 0..OBS_MAP_COLS - 1 {
                assert!(rate[at(s, a)].abs() < 1e-6, "sector {s} column {a}: {}", rate[at(s, a)]);
            }
        }
        assert!((rate[at(5, 0)] + 2.0 / 6.0).abs() < 1e-4, "{}", rate[at(5, 0)]);
    }

    #[test]
    fn the_sector_wrap_puts_the_last_row_above_and_the_first_below() {
        let d = Device::flex();
        let x = Tensor::<4>::from_data(TensorData::new((0..8).map(|v| v as f32).collect::<Vec<_>>(), [1, 1, 4, 2]), &d);
        let got = wrap_sectors(x).into_data().try_into_vec::<f32>().unwrap();
        assert_eq!(got, vec![6.0, 7.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 0.0, 1.0]);
    }

    #[test]
    fn circular_padding_makes_sector_1_see_sector_36() {
        // An obstacle only in sector 36: with circular padding the first stack's output at
        // sector 1 depends on it, with zero padding it does not.
        let d = Device::flex();
        let reading = |sectors: SectorPadding| {
            let cfg = NetConfig { sector_padding: sectors, map_input: MapInput::Proximity, ..NetConfig::default() };
            let net = PolicyNet::new(&cfg, 6.0, 3, &d).unwrap();
            let run = |obstacle: bool| {
                let mut m = vec![1.0f32; OBS_MAP_LEN];
                if obstacle {
                    m[35 * OBS_MAP_COLS] = 0.1; // sector 36, newest column
                }
                let x = Tensor::<4>::from_data(TensorData::new(m, [1, 1, OBS_MAP_ROWS, OBS_MAP_COLS]), &d);
                let x = x.neg().add_scalar(1.0);
                let x = if sectors == SectorPadding::Circular { wrap_sectors(x) } else { x };
                let y = net.stacks[0].conv.forward(x);
                y.slice([0..1, 0..1, 0..1, 0..1]).into_data().try_into_vec::<f32>().unwrap()[0]
            };
            (run(false) - run(true)).abs()
        };
        assert!(reading(SectorPadding::Circular) > 1e-4);
        assert_eq!(reading(SectorPadding::Zeros), 0.0);
    }
    use crate::config::Preset;

    fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().unwrap()
    }

    #[test]
    fn the_goal_frame_puts_the_goal_sector_in_the_middle_row_and_turns_the_vectors() {
        let d = Device::flex();
        // Goal at 95 deg, 2 m: sector 9, alpha = (9 - 18) * 10 deg = -90 deg.
        let g = 95f32.to_radians();
        let command = Tensor::<2>::from_data(TensorData::new(vec![2.0 * g.cos(), 2.0 * g.sin()], [1, 2]), &d);
        let f = GoalFrame::new(&command);
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        m[9 * OBS_MAP_COLS] = 0.1; // sector 9, newest column
        m[10 * OBS_MAP_COLS + 3] = 0.2; // sector 10, age 3
        m[35 * OBS_MAP_COLS + 1] = 0.3; // sector 35 (350-360 deg), age 1
        let turned = host(f.map(Tensor::<4>::from_data(TensorData::new(m, [1, 1, 36, 36]), &d)));
        assert_eq!(turned[18 * OBS_MAP_COLS], 0.1);
        assert_eq!(turned[19 * OBS_MAP_COLS + 3], 0.2);
        // 350-360 deg + 90 deg = 80-90 deg: row 8.
        assert_eq!(turned[8 * OBS_MAP_COLS + 1], 0.3);
        assert_eq!(turned.iter().filter(|&&v| v < 1.0).count(), 3);
        // Vectors turn by +90 deg: the goal to 185 deg, v = (1, 0) to (0, 1), a = (0, 2) to (-2, 0).
        let c = host(f.turn(command));
        let want = [2.0 * 185f32.to_radians().cos(), 2.0 * 185f32.to_radians().sin()];
        assert!((c[0] - want[0]).abs() < 1e-5 && (c[1] - want[1]).abs() < 1e-5, "{c:?}");
        let st = host(f.turn(Tensor::<2>::from_data(TensorData::new(vec![1.0, 0.0, 0.0, 2.0], [1, 4]), &d)));
        for (got, want) in st.iter().zip([0.0, 1.0, -2.0, 0.0]) {
            assert!((got - want).abs() < 1e-6, "{st:?}");
        }
        // And the mean comes back by -90 deg: (1, 0) in the turned frame is (0, -1).
        let mu = host(f.turn_back(Tensor::<2>::from_data(TensorData::new(vec![1.0, 0.0], [1, 2]), &d)));
        assert!(mu[0].abs() < 1e-6 && (mu[1] + 1.0).abs() < 1e-6, "{mu:?}");
    }

    #[test]
    fn a_goal_frame_network_turns_its_mean_with_the_world_and_keeps_its_value() {
        // The whole observation turned by 7 sectors (70 deg): map rows shifted by 7, every
        // vector turned by 70 deg. The pre-tanh mean turns by 70 deg and the value stays.
        let d = Device::flex();
        let cfg = NetConfig { frame: Frame::Goal, actor_gain: 1.0, ..NetConfig::preset(Preset::Tiny) };
        let net = PolicyNet::new(&cfg, 6.0, 4, &d).unwrap();
        let (m, s, _) = inputs(1, 8);
        let goal = 23f32.to_radians();
        let c = vec![7.0 * goal.cos(), 7.0 * goal.sin()];
        let turn = |v: &[f32], a: f32| -> Vec<f32> {
            v.chunks(2).flat_map(|p| [a.cos() * p[0] - a.sin() * p[1], a.sin() * p[0] + a.cos() * p[1]]).collect()
        };
        let heads = |m: Vec<f32>, s: Vec<f32>, c: Vec<f32>| {
            let (mu, _, v) = net.forward_heads(
                Tensor::<4>::from_data(TensorData::new(m, [1, 1, 36, 36]), &d),
                Tensor::<2>::from_data(TensorData::new(s, [1, 4]), &d),
                Tensor::<2>::from_data(TensorData::new(c, [1, 2]), &d),
            );
            (host(mu), host(v))
        };
        let (mu, v) = heads(m.clone(), s.clone(), c.clone());
        let shift = 7;
        let mut m7 = vec![0.0; OBS_MAP_LEN];
        for row in 0..OBS_MAP_ROWS {
            let to = (row + shift) % OBS_MAP_ROWS;
            m7[to * OBS_MAP_COLS..(to + 1) * OBS_MAP_COLS]
                .copy_from_slice(&m[row * OBS_MAP_COLS..(row + 1) * OBS_MAP_COLS]);
        }
        let a = (10.0 * shift as f32).to_radians();
        let (mu7, v7) = heads(m7, turn(&s, a), turn(&c, a));
        let want = turn(&mu, a);
        assert!(mu.iter().any(|x| x.abs() > 1e-2), "{mu:?}");
        for (got, want) in mu7.iter().zip(&want) {
            assert!((got - want).abs() < 1e-4, "{mu7:?} vs {want:?}");
        }
        assert!((v7[0] - v[0]).abs() < 1e-4, "{v7:?} vs {v:?}");
    }

    #[test]
    fn a_world_frame_network_has_no_such_symmetry() {
        let d = Device::flex();
        let cfg = NetConfig { actor_gain: 1.0, ..NetConfig::preset(Preset::Tiny) };
        let net = PolicyNet::new(&cfg, 6.0, 4, &d).unwrap();
        let (m, s, _) = inputs(1, 8);
        let heads = |m: Vec<f32>, s: Vec<f32>, c: Vec<f32>| {
            let (mu, _, _) = net.forward_heads(
                Tensor::<4>::from_data(TensorData::new(m, [1, 1, 36, 36]), &d),
                Tensor::<2>::from_data(TensorData::new(s, [1, 4]), &d),
                Tensor::<2>::from_data(TensorData::new(c, [1, 2]), &d),
            );
            host(mu)
        };
        // Turned by 18 sectors (180 deg): every vector negated, rows shifted by 18.
        let mut m18 = vec![0.0; OBS_MAP_LEN];
        for row in 0..OBS_MAP_ROWS {
            let to = (row + 18) % OBS_MAP_ROWS;
            m18[to * OBS_MAP_COLS..(to + 1) * OBS_MAP_COLS]
                .copy_from_slice(&m[row * OBS_MAP_COLS..(row + 1) * OBS_MAP_COLS]);
        }
        let mu = heads(m.clone(), s.clone(), vec![4.0, 3.0]);
        let neg = |v: &[f32]| v.iter().map(|x| -x).collect::<Vec<_>>();
        let mu18 = heads(m18, neg(&s), vec![-4.0, -3.0]);
        let gap = mu18.iter().zip(neg(&mu)).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(gap > 1e-3, "{mu18:?} vs {mu:?}");
    }

    fn inputs(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let maps = (0..n * OBS_MAP_LEN).map(|_| r.random_range(0.0..1.0)).collect();
        let states = (0..n * 4).map(|_| r.random_range(-6.0..6.0)).collect();
        let cmds = (0..n * 2).map(|_| r.random_range(-15.0..15.0)).collect();
        (maps, states, cmds)
    }

    #[test]
    fn same_seed_same_weights_and_outputs_other_seed_differs() {
        let dev = Device::flex();
        let cfg = NetConfig::preset(Preset::Tiny);
        let (m, s, c) = inputs(3, 1);
        let a = PolicyNet::new(&cfg, 6.0, 7, &dev).unwrap().forward_host(3, &m, &s, &c, &dev).unwrap();
        let b = PolicyNet::new(&cfg, 6.0, 7, &dev).unwrap().forward_host(3, &m, &s, &c, &dev).unwrap();
        let o = PolicyNet::new(&cfg, 6.0, 8, &dev).unwrap().forward_host(3, &m, &s, &c, &dev).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.value, o.value);
        assert_eq!(a.accel_mean.len(), 6);
        assert_eq!(a.value.len(), 3);
        assert_eq!(a.log_std, [0.0, 0.0]);
        assert!(a.accel_mean.iter().all(|v| v.abs() < 1.0));
    }

    #[test]
    fn parameter_counts_and_bad_inputs() {
        let dev = Device::flex();
        let paper = PolicyNet::new(&NetConfig::preset(Preset::Paper), 6.0, 0, &dev).unwrap();
        // 36 -> 18 -> 9 -> 5: 32*5*5 = 800 features into the dense layer.
        assert_eq!(paper.dense.weight.dims(), [800, 256]);
        assert!(paper.num_params() > 300_000, "{}", paper.num_params());
        let tiny = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 0, &dev).unwrap();
        assert!(matches!(tiny.forward_host(2, &[0.0; 10], &[0.0; 8], &[0.0; 4], &dev), Err(NetError::Inputs(_))));
        assert_eq!(tiny.forward_host(0, &[], &[], &[], &dev).unwrap(), HostOutput::default());
        assert!(matches!(PolicyNet::new(&NetConfig::default(), 0.0, 0, &dev), Err(NetError::AMax(_))));
        let mut bad = NetConfig::default();
        bad.channels.clear();
        assert!(matches!(PolicyNet::new(&bad, 6.0, 0, &dev), Err(NetError::Config(_))));
    }

    #[test]
    fn inputs_are_scaled_inside_the_network() {
        assert_eq!(state_scale(4.0), [1.0 / 6.0, 1.0 / 6.0, 0.25, 0.25]);
        assert_eq!(command_scale(), [0.1, 0.1]);
        // The previous acceleration enters as a / a_max: the same weights with a_max 6 and 3
        // give the same outputs for accelerations 6 and 3 m/s^2.
        let dev = Device::flex();
        let cfg = NetConfig::preset(Preset::Tiny);
        let (m, mut s, c) = inputs(1, 5);
        s[2..].copy_from_slice(&[6.0, -3.0]);
        let six = PolicyNet::new(&cfg, 6.0, 9, &dev).unwrap().forward_host(1, &m, &s, &c, &dev).unwrap();
        s[2..].copy_from_slice(&[3.0, -1.5]);
        let three = PolicyNet::new(&cfg, 3.0, 9, &dev).unwrap().forward_host(1, &m, &s, &c, &dev).unwrap();
        for (a, b) in six.accel_mean.iter().chain(&six.value).zip(three.accel_mean.iter().chain(&three.value)) {
            assert!((a - b).abs() < 1e-6, "{six:?} vs {three:?}");
        }
        // And the velocity and command do reach the output.
        s[0] += 3.0;
        let moved = PolicyNet::new(&cfg, 3.0, 9, &dev).unwrap().forward_host(1, &m, &s, &c, &dev).unwrap();
        assert_ne!(moved.value, three.value);
    }

    #[test]
    fn a_privileged_critic_starts_at_the_plain_value_then_reads_its_input_in_the_goal_frame() {
        use crate::ppo::{flatten_params, load_params};
        let d = Device::flex();
        let plain_cfg = NetConfig { frame: Frame::Goal, actor_gain: 1.0, ..NetConfig::preset(Preset::Tiny) };
        let cfg = NetConfig { privileged_critic: vec![32, 16], ..plain_cfg.clone() };
        let plain = PolicyNet::new(&plain_cfg, 6.0, 5, &d).unwrap();
        let net = PolicyNet::new(&cfg, 6.0, 5, &d).unwrap();
        let (pa, pb) = (flatten_params(&plain), flatten_params(&net));
        assert_eq!(pb.len() - pa.len(), (64 + PRIVILEGED_LEN) * 32 + 32 + 32 * 16 + 16 + 16 + 1);
        assert_eq!(&pb[..pa.len()], &pa[..], "the same seed draws the same trunk and heads: a prefix");
        let (m, s, c) = inputs(1, 6);
        let mut r = ChaCha8Rng::seed_from_u64(11);
        let x: Vec<f32> = (0..PRIVILEGED_LEN).map(|_| r.random_range(-8.0..8.0)).collect();
        let y: Vec<f32> = (0..PRIVILEGED_LEN).map(|_| r.random_range(-8.0..8.0)).collect();
        let at_start = net.forward_host_privileged(1, &m, &s, &c, Some(&x), &d).unwrap();
        assert_eq!(at_start, plain.forward_host(1, &m, &s, &c, &d).unwrap(), "the zero output layer adds nothing");
        // A trained branch (random output weights): the value reads the privileged input, the
        // mean does not, and without the input the value is the plain head's (the exported one).
        let mut p = pb.clone();
        for v in &mut p[pa.len()..] {
            *v = r.random_range(-0.5..0.5);
        }
        let net = load_params(net, &p, false).unwrap();
        let vx = net.forward_host_privileged(1, &m, &s, &c, Some(&x), &d).unwrap();
        let vy = net.forward_host_privileged(1, &m, &s, &c, Some(&y), &d).unwrap();
        assert!((vx.value[0] - vy.value[0]).abs() > 1e-3, "{vx:?} {vy:?}");
        assert_eq!(vx.accel_mean, vy.accel_mean);
        assert_eq!(net.forward_host(1, &m, &s, &c, &d).unwrap(), plain.forward_host(1, &m, &s, &c, &d).unwrap());
        // The world turned by 7 sectors: map rows shifted, every 2-vector of state, command and
        // the privileged head turned by 70 deg, its scalars kept. The value stays.
        let a = 70f32.to_radians();
        let turn = |v: &[f32]| -> Vec<f32> {
            v.chunks(2).flat_map(|q| [a.cos() * q[0] - a.sin() * q[1], a.sin() * q[0] + a.cos() * q[1]]).collect()
        };
        let mut m7 = vec![0.0; OBS_MAP_LEN];
        for row in 0..OBS_MAP_ROWS {
            let to = (row + 7) % OBS_MAP_ROWS;
            m7[to * OBS_MAP_COLS..(to + 1) * OBS_MAP_COLS]
                .copy_from_slice(&m[row * OBS_MAP_COLS..(row + 1) * OBS_MAP_COLS]);
        }
        let mut x7 = turn(&x[..2 * PRIVILEGED_VECTORS]);
        x7.extend_from_slice(&x[2 * PRIVILEGED_VECTORS..]);
        let v7 = net.forward_host_privileged(1, &m7, &turn(&s), &turn(&c), Some(&x7), &d).unwrap();
        assert!((v7.value[0] - vx.value[0]).abs() < 1e-4, "{v7:?} vs {vx:?}");
        assert!(net.forward_host_privileged(1, &m, &s, &c, Some(&x[1..]), &d).is_err(), "a short input is refused");
    }

    #[test]
    fn gradients_flow_on_the_autodiff_device() {
        let dev = Device::flex().autodiff();
        let net = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 3, &dev).unwrap();
        let (m, s, c) = inputs(2, 2);
        let map = Tensor::<4>::from_data(TensorData::new(m, [2, 1, 36, 36]), &dev);
        let state = Tensor::<2>::from_data(TensorData::new(s, [2, 4]), &dev);
        let cmd = Tensor::<2>::from_data(TensorData::new(c, [2, 2]), &dev);
        let out = net.forward(map, state, cmd);
        let loss = out.value.sum() + out.accel_mean.sum() + out.log_std.sum();
        let grads = loss.backward();
        let g = net.stacks[0].conv.weight.val().grad(&grads).expect("first conv has a gradient");
        assert!(g.abs().sum().into_scalar::<f32>() > 0.0);
        let valid = net.valid();
        let dev_plain = Device::flex();
        let (m, s, c) = inputs(1, 3);
        assert_eq!(valid.forward_host(1, &m, &s, &c, &dev_plain).unwrap().value.len(), 1);
    }
}
