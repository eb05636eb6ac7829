//! The network's configuration: a named preset, optionally with its sizes overridden.
//!
//! In TOML (`[network]` of a learner config, or a file of its own):
//!
//! ```toml
//! preset = "tiny"         # paper | small | tiny; the sizes below default to the preset's
//! # channels = [8, 16, 16] # output channels of each IMPALA stack
//! # blocks = 1             # residual blocks per stack
//! # dense = 128            # width of the dense layer after the encoder
//! # mlp = [128, 128]       # hidden widths of the MLP after the concatenation
//! # init_log_std = 0.0     # initial value of the learned log-std (with init_from: resets the source's if it differs)
//! # actor_gain = 0.01      # scale of the actor head's initial weights
//! # map_input = "distance" # "proximity": the encoder sees 1 - map (obstacles high, free 0)
//! # sector_padding = "zeros" # "circular": the sector axis wraps (sector 36 borders sector 1)
//! # pool = "both"          # "time": the max-pools merge time only and keep all 36 sectors
//! # map_skip = 0           # the newest k map columns (36 k values) also go straight to the MLP
//! # frame = "world"        # "goal": the network sees the observation turned towards the goal
//! # privileged_critic = [] # e.g. [64, 64]: an asymmetric value branch on the simulator's view
//! # aux_privileged = []    # e.g. [64]: an auxiliary head that predicts the simulator's view from the trunk
//! # range_rate = { lag = 3, column_s = 0.05, d_max = 10.0 } # a second input channel: per-sector range rates
//! ```
//!
//! `privileged_critic` adds a value branch that reads `dynav_sim::privileged` (the nearest
//! obstacles' relative positions and velocities, the walls) during training; the learner then
//! computes every value itself. The actor never reads it and the exported model has no such
//! branch. A run may add it to a checkpoint without it (`init_from`).
//!
//! `aux_privileged` adds an auxiliary head that predicts that same privileged observation from
//! the trunk's features, trained by a regression loss beside PPO's (`[ppo] aux_coef`), so that
//! the shared trunk, which the actor reads, learns to carry the obstacles' positions and
//! motion. `[ppo] aux_dynamic = k` narrows its loss to the k nearest dynamic obstacles' values.
//! Neither the actor nor the critic reads the head, and the exported model has none.
//! A run may add it to a checkpoint without it (`init_from`).
//!
//! `range_rate` gives the first convolution a second channel computed from the map and the
//! velocity (see [`RangeRate`]); a run may add it to a checkpoint without it (`init_from`): the new
//! channel's weights start at zero, so the network starts as the source.
//!
//! `map_input`, `sector_padding`, `pool`, `frame` and `range_rate` change what the network computes
//! inside, not the policy contract: the ONNX model still takes the encoder's map as it is.
//!
//! A configuration whose sizes differ from its preset's is labelled `custom` (that label is
//! what the exported model's `dynav.preset` says).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Errors of a network configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// An unknown preset name.
    #[error("unknown network preset {0:?} (expected one of paper, small, tiny)")]
    UnknownPreset(String),
    /// A size or value out of range, with the key and why.
    #[error("network.{key}: {why}")]
    Invalid {
        /// The offending key.
        key: &'static str,
        /// What is wrong.
        why: String,
    },
    /// The TOML text could not be parsed.
    #[error("network config: {0}")]
    Toml(String),
}

/// What the first convolution sees of the obstacle map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapInput {
    /// The map as the encoder gives it: distance / d_max, 1 = free.
    #[default]
    Distance,
    /// `1 - map`: 0 = free, near obstacles high, so that max-pooling keeps the nearest obstacle
    /// of a region instead of its freest sector.
    Proximity,
}

/// The range-rate channel ([`NetConfig::range_rate`]): a second map, beside the first
/// convolution's input, that holds each sector's range rate corrected for the drone's own motion.
///
/// With `D` the (turned) distance map, `v` the (turned) velocity and `u_s` the unit vector of
/// sector `s`'s centre, for every column `a < 36 - lag`:
///
/// ```text
/// rate[s, a] = clamp(((D[s, a] - D[s, a + lag]) * d_max / (lag * column_s) + v . u_s) / 6 m/s, -1, 1)
/// ```
///
/// where both `D[s, a]` and `D[s, a + lag]` are returns (below 1), and 0 elsewhere (free at
/// either end, and the oldest `lag` columns). With `neighbours = k > 0` the older range is,
/// of the returns `D[j, a + lag]` of sectors `j = s - k ..= s + k` (around the wrap), the one
/// closest to `D[s, a]` (the sector itself first, then -1, +1, -2, +2, ...; 0 where all are
/// free): an obstacle that moved sideways by up to `k` sectors is still the one differenced,
/// where its own sector alone would difference it against the free space or the background
/// behind it. A still scene still reads 0 everywhere, a slanted wall included, since each
/// sector's own older range is then the closest. With `surface = w > 0` instead, both columns
/// are first reduced to their nearest range over sectors `s - w ..= s + w` (`N[s, a]`), and the
/// rate `(D[s, a] - N[s, a + lag])` is kept only where `D[s, a] = N[s, a]` (sector `s` holds the
/// nearest newer point of its neighbourhood, 0 elsewhere): the nearest point of a convex obstacle,
/// whose distance changes at the relative velocity along its own bearing, followed as it moves
/// by up to `w` sectors (`dynav bench probe --hand-only` measures how well this reads the
/// obstacles' radial speed). A static obstacle gives ~0 whatever the drone
/// does (its range shrinks at `v . u_s`), an obstacle coming at the drone a negative rate of its
/// own radial speed. The observation-only planner reads the same quantity; the network would
/// otherwise have to learn the ego-motion correction, a product of its velocity input with
/// differences of the map, through max-pooled convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeRate {
    /// Columns between the two ranges differenced (1..=35).
    pub lag: usize,
    /// Seconds between two map columns: the simulator's control period (`1 / control_hz`), one
    /// sub-scan per decision.
    pub column_s: f32,
    /// The encoder's `d_max` in metres (a map value of 1).
    pub d_max: f32,
    /// Sectors on either side whose older ranges count (0..=4; 0, the default, differences
    /// each sector with itself).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub neighbours: usize,
    /// Sectors on either side over which each column's nearest range is taken (0..=4; 0, the
    /// default, off; not with `neighbours`): rates only where a sector holds its
    /// neighbourhood's nearest newer range, against the neighbourhood's nearest older one.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub surface: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl RangeRate {
    /// Whether `other` reads rates in the same unit: the same column period and `d_max`, to
    /// the 0.1 % the learner allows against the sim config. A checkpoint's channel may then be
    /// read anew with another `lag`, `neighbours` or `surface` (`[run] init_from`).
    pub fn same_unit(&self, other: &RangeRate) -> bool {
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-3 * b.abs();
        close(self.column_s, other.column_s) && close(self.d_max, other.d_max)
    }
}

impl Default for RangeRate {
    fn default() -> Self {
        Self { lag: 3, column_s: 0.05, d_max: 10.0, neighbours: 0, surface: 0 }
    }
}

/// Padding of the sector (row) axis of every convolution and max-pool.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SectorPadding {
    /// Zeros (max-pool: ignored), as on an image.
    #[default]
    Zeros,
    /// Wrap around: the rows are azimuth sectors, and sector 36 neighbours sector 1.
    Circular,
}

/// What each IMPALA stack's max-pool merges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pool {
    /// 3x3, stride 2 over sectors and time (ML-Agents' `resnet`): each stack halves both axes,
    /// so after three stacks a feature covers about 8 sectors (80 degrees).
    #[default]
    Both,
    /// 1x3, stride 2 over time only: every stack keeps the 36 sectors, so the dense layer reads
    /// each sector's features apart (issue 10 item 1: no pooling that merges distant sectors
    /// early); the 3x3 convolutions still mix neighbouring sectors.
    Time,
}

/// The frame the network reads the observation in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    /// As the contract gives it: frame H, ENU-aligned (sector 0 starts at east).
    #[default]
    World,
    /// Goal-aligned, by whole sectors: the map's rows are rotated so that the goal's sector is
    /// the middle row, and velocity, last command and goal are rotated by the same angle; the
    /// mean action is rotated back (see `net::GoalFrame`). The network is then equivariant to
    /// rotations by whole sectors: "is the way to the goal free" is always read at the same rows.
    Goal,
}

/// What the network's head computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Head {
    /// PPO's actor-critic: a tanh-squashed Gaussian mean with a learned log-std, and a value.
    #[default]
    Gaussian,
    /// The Double-DQN baseline's: one Q-value per action of [`crate::net::DQN_ACTIONS`] (hover and
    /// eight directions at `a_max`, in the network's frame). The exported model flies the greedy
    /// action (`accel_mean`) and reports its Q-value as `value`; trained by `dynav train dqn`.
    Q,
}

/// The named network sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The paper's network: channels [16, 32, 32], 2 residual blocks, dense 256, MLP 256-256.
    Paper,
    /// channels [8, 16, 16], 1 block, dense 128, MLP 128-128.
    Small,
    /// channels [4, 8, 8], 1 block, dense 64, MLP 64-64.
    Tiny,
}

impl Preset {
    /// Every preset, largest first.
    pub const ALL: [Preset; 3] = [Preset::Paper, Preset::Small, Preset::Tiny];

    /// The preset's name as written in configs and model metadata.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Small => "small",
            Preset::Tiny => "tiny",
        }
    }

    /// `(channels, blocks, dense, mlp)` of the preset.
    fn sizes(self) -> (Vec<usize>, usize, usize, Vec<usize>) {
        match self {
            Preset::Paper => (vec![16, 32, 32], 2, 256, vec![256, 256]),
            Preset::Small => (vec![8, 16, 16], 1, 128, vec![128, 128]),
            Preset::Tiny => (vec![4, 8, 8], 1, 64, vec![64, 64]),
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| ConfigError::UnknownPreset(s.to_string()))
    }
}

/// The default preset.
///
/// `tiny`: the preset measured to meet the training-time target (90 % success on scenario 1
/// within 2 h on 2 cores; see models/dynav-default/README.md). `small` costs ~2.5x more per
/// learner sample (`dynav bench train`) and has not been trained to the target here yet, so it is
/// not the default until a run shows it.
pub const DEFAULT_PRESET: Preset = Preset::Tiny;

/// Sizes and initialisation of the policy network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawNetConfig", into = "RawNetConfig")]
pub struct NetConfig {
    /// The preset these sizes come from; `None` when they were overridden (label `custom`).
    pub preset: Option<Preset>,
    /// Output channels of each IMPALA stack (conv3x3 -> maxpool 3x3/2 -> residual blocks).
    pub channels: Vec<usize>,
    /// Residual blocks per stack.
    pub blocks: usize,
    /// Width of the dense layer after the encoder.
    pub dense: usize,
    /// Hidden widths of the MLP after the concatenation with state and command.
    pub mlp: Vec<usize>,
    /// Initial value of the learned log-std (both action components).
    pub init_log_std: f32,
    /// Scale of the actor head's initial weights (small, so the initial policy is near zero mean).
    pub actor_gain: f32,
    /// What the first convolution sees of the map.
    pub map_input: MapInput,
    /// Padding of the sector axis.
    pub sector_padding: SectorPadding,
    /// What the stacks' max-pools merge.
    pub pool: Pool,
    /// The newest `map_skip` columns of the (transformed) map, 36 values each, are concatenated
    /// to the MLP's input beside the encoder's features: a per-sector reading of the nearest
    /// obstacles that no pooling has merged (0 = off).
    pub map_skip: usize,
    /// The frame the network reads the observation in.
    pub frame: Frame,
    /// Hidden widths of the privileged critic, an asymmetric value branch that reads the
    /// simulator's privileged observation (`dynav_sim::privileged`) beside the trunk's features
    /// during training; empty = off. The actor, and the exported model, never read it.
    pub privileged_critic: Vec<usize>,
    /// Hidden widths of the auxiliary head, which predicts the simulator's privileged
    /// observation from the trunk's features during training (`[ppo] aux_coef` weighs its
    /// loss); empty = off. Nothing reads its output, and the exported model does not have it.
    pub aux_privileged: Vec<usize>,
    /// What the head computes: PPO's Gaussian actor-critic or the DQN baseline's Q-values.
    pub head: Head,
    /// The range-rate input channel ([`RangeRate`]); `None` = the map alone.
    pub range_rate: Option<RangeRate>,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self::preset(DEFAULT_PRESET)
    }
}

impl NetConfig {
    /// The configuration of a preset.
    pub fn preset(p: Preset) -> Self {
        let (channels, blocks, dense, mlp) = p.sizes();
        Self {
            preset: Some(p),
            channels,
            blocks,
            dense,
            mlp,
            init_log_std: 0.0,
            actor_gain: 0.01,
            map_input: MapInput::Distance,
            sector_padding: SectorPadding::Zeros,
            pool: Pool::Both,
            map_skip: 0,
            frame: Frame::World,
            privileged_critic: Vec::new(),
            aux_privileged: Vec::new(),
            head: Head::Gaussian,
            range_rate: None,
        }
    }

    /// The label written to the model's `dynav.preset`: the preset's name, or `custom`.
    pub fn label(&self) -> &'static str {
        self.preset.map_or("custom", Preset::name)
    }

    /// Parses a TOML table (see the module docs).
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))
    }

    /// Checks every size.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, why: &str| Err(ConfigError::Invalid { key, why: why.to_string() });
        if self.channels.is_empty() || self.channels.len() > 6 {
            return bad("channels", "needs 1 to 6 stacks");
        }
        if self.channels.iter().any(|&c| c == 0 || c > 1024) {
            return bad("channels", "each must be in 1..=1024");
        }
        if self.blocks > 16 {
            return bad("blocks", "must be at most 16");
        }
        if self.dense == 0 || self.dense > 65536 {
            return bad("dense", "must be in 1..=65536");
        }
        if self.mlp.is_empty() || self.mlp.len() > 8 || self.mlp.iter().any(|&w| w == 0 || w > 65536) {
            return bad("mlp", "needs 1 to 8 layers, each of width 1..=65536");
        }
        if !(self.init_log_std.is_finite() && (-10.0..=2.0).contains(&self.init_log_std)) {
            return bad("init_log_std", "must be in [-10, 2]");
        }
        if !(self.actor_gain.is_finite() && self.actor_gain > 0.0 && self.actor_gain <= 10.0) {
            return bad("actor_gain", "must be in (0, 10]");
        }
        if self.map_skip > 36 {
            return bad("map_skip", "must be at most the map's 36 columns");
        }
        // A branch's hidden layers: at most 4, each 1..=4096 wide.
        let branch_fits = |widths: &[usize]| widths.len() <= 4 && widths.iter().all(|&w| (1..=4096).contains(&w));
        if !branch_fits(&self.privileged_critic) {
            return bad("privileged_critic", "needs 0 to 4 layers, each of width 1..=4096");
        }
        if self.head == Head::Q && !self.privileged_critic.is_empty() {
            return bad("privileged_critic", "is a critic branch; a Q head has no critic");
        }
        if !branch_fits(&self.aux_privileged) {
            return bad("aux_privileged", "needs 0 to 4 hidden layers, each of width 1..=4096");
        }
        if self.head == Head::Q && !self.aux_privileged.is_empty() {
            return bad("aux_privileged", "is trained beside PPO; the Q head's DQN learner does not train it");
        }
        if let Some(r) = &self.range_rate {
            if !(1..=35).contains(&r.lag) {
                return bad("range_rate", "lag must be in 1..=35 (the map has 36 columns)");
            }
            if !(r.column_s.is_finite() && r.column_s > 0.0 && r.column_s <= 10.0) {
                return bad("range_rate", "column_s must be in (0, 10] seconds");
            }
            if !(r.d_max.is_finite() && r.d_max > 0.0 && r.d_max <= 1000.0) {
                return bad("range_rate", "d_max must be in (0, 1000] metres");
            }
            if r.neighbours > 4 {
                return bad("range_rate", "neighbours must be in 0..=4 sectors");
            }
            if r.surface > 4 {
                return bad("range_rate", "surface must be in 0..=4 sectors");
            }
            if r.surface > 0 && r.neighbours > 0 {
                return bad("range_rate", "surface and neighbours are two rules for the older range: set one");
            }
        }
        Ok(())
    }

    /// Side of the map after each stack's max-pool (3x3, stride 2, padding 1): 36 -> 18 -> 9 -> 5.
    pub fn spatial_sides(&self, side: usize) -> Vec<usize> {
        let mut s = side;
        self.channels
            .iter()
            .map(|_| {
                s = (s + 2 - 3) / 2 + 1;
                s
            })
            .collect()
    }

    /// Channels of the first convolution's input: the map, and the range rates when on.
    pub fn input_channels(&self) -> usize {
        1 + usize::from(self.range_rate.is_some())
    }

    /// The map's rows (sectors) after each stack: halved like [`NetConfig::spatial_sides`], or
    /// all 36 kept with [`Pool::Time`].
    pub fn spatial_rows(&self, rows: usize) -> Vec<usize> {
        match self.pool {
            Pool::Both => self.spatial_sides(rows),
            Pool::Time => vec![rows; self.channels.len()],
        }
    }
}

/// The TOML form: a preset name and optional overrides.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNetConfig {
    #[serde(default)]
    preset: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    channels: Option<Vec<usize>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    blocks: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dense: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mlp: Option<Vec<usize>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    init_log_std: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    actor_gain: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    map_input: Option<MapInput>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sector_padding: Option<SectorPadding>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pool: Option<Pool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    map_skip: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frame: Option<Frame>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    privileged_critic: Vec<usize>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    aux_privileged: Vec<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    head: Option<Head>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    range_rate: Option<RangeRate>,
}

impl TryFrom<RawNetConfig> for NetConfig {
    type Error = ConfigError;
    fn try_from(r: RawNetConfig) -> Result<Self, ConfigError> {
        let base = match r.preset.as_deref() {
            None => DEFAULT_PRESET,
            // A written-out custom config names its base preset `custom`: start from the default.
            Some("custom") => DEFAULT_PRESET,
            Some(name) => name.parse()?,
        };
        let mut c = NetConfig::preset(base);
        if let Some(v) = r.channels {
            c.channels = v;
        }
        if let Some(v) = r.blocks {
            c.blocks = v;
        }
        if let Some(v) = r.dense {
            c.dense = v;
        }
        if let Some(v) = r.mlp {
            c.mlp = v;
        }
        if let Some(v) = r.init_log_std {
            c.init_log_std = v;
        }
        if let Some(v) = r.actor_gain {
            c.actor_gain = v;
        }
        if let Some(v) = r.map_input {
            c.map_input = v;
        }
        if let Some(v) = r.sector_padding {
            c.sector_padding = v;
        }
        if let Some(v) = r.pool {
            c.pool = v;
        }
        if let Some(v) = r.map_skip {
            c.map_skip = v;
        }
        if let Some(v) = r.frame {
            c.frame = v;
        }
        c.privileged_critic = r.privileged_critic;
        c.aux_privileged = r.aux_privileged;
        if let Some(v) = r.head {
            c.head = v;
        }
        c.range_rate = r.range_rate;
        let p = NetConfig::preset(base);
        if (&c.channels, c.blocks, c.dense, &c.mlp) != (&p.channels, p.blocks, p.dense, &p.mlp)
            || r.preset.as_deref() == Some("custom")
        {
            c.preset = None;
        }
        c.validate()?;
        Ok(c)
    }
}

impl From<NetConfig> for RawNetConfig {
    fn from(c: NetConfig) -> Self {
        RawNetConfig {
            preset: Some(c.label().to_string()),
            channels: Some(c.channels),
            blocks: Some(c.blocks),
            dense: Some(c.dense),
            mlp: Some(c.mlp),
            init_log_std: Some(c.init_log_std),
            actor_gain: Some(c.actor_gain),
            map_input: Some(c.map_input),
            sector_padding: Some(c.sector_padding),
            // Written only when it is not the default, so earlier configs read as before.
            pool: (c.pool != Pool::Both).then_some(c.pool),
            map_skip: Some(c.map_skip),
            frame: Some(c.frame),
            privileged_critic: c.privileged_critic,
            aux_privileged: c.aux_privileged,
            // Written only when it is not the default, so PPO configs read as before.
            head: (c.head != Head::Gaussian).then_some(c.head),
            range_rate: c.range_rate,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_the_documented_sizes() {
        let p = NetConfig::preset(Preset::Paper);
        assert_eq!(
            (p.channels.as_slice(), p.blocks, p.dense, p.mlp.as_slice()),
            (&[16, 32, 32][..], 2, 256, &[256, 256][..])
        );
        let s = NetConfig::preset(Preset::Small);
        assert_eq!(
            (s.channels.as_slice(), s.blocks, s.dense, s.mlp.as_slice()),
            (&[8, 16, 16][..], 1, 128, &[128, 128][..])
        );
        let t = NetConfig::preset(Preset::Tiny);
        assert_eq!(
            (t.channels.as_slice(), t.blocks, t.dense, t.mlp.as_slice()),
            (&[4, 8, 8][..], 1, 64, &[64, 64][..])
        );
        assert_eq!(NetConfig::default(), t, "the default preset is tiny");
        assert_eq!(p.spatial_sides(36), vec![18, 9, 5]);
        assert_eq!(p.spatial_rows(36), vec![18, 9, 5]);
        let time = NetConfig { pool: Pool::Time, ..t.clone() };
        assert_eq!((time.spatial_rows(36), time.spatial_sides(36)), (vec![36, 36, 36], vec![18, 9, 5]));
        assert_eq!(time.label(), "tiny");
        let text = toml::to_string(&time).unwrap();
        assert!(text.contains("pool = \"time\""), "{text}");
        assert_eq!(NetConfig::from_toml(&text).unwrap(), time);
        assert!(!toml::to_string(&t).unwrap().contains("pool"), "the default is not written");
    }

    #[test]
    fn toml_presets_overrides_and_errors() {
        assert_eq!(NetConfig::from_toml("preset = \"paper\"").unwrap(), NetConfig::preset(Preset::Paper));
        assert_eq!(NetConfig::from_toml("").unwrap(), NetConfig::default());
        let c = NetConfig::from_toml("preset = \"tiny\"\nblocks = 0").unwrap();
        assert_eq!((c.label(), c.blocks, c.dense), ("custom", 0, 64));
        let same = NetConfig::from_toml("preset = \"tiny\"\ndense = 64\ninit_log_std = -0.5").unwrap();
        assert_eq!((same.label(), same.init_log_std), ("tiny", -0.5));
        assert!(matches!(NetConfig::from_toml("preset = \"huge\""), Err(ConfigError::Toml(e)) if e.contains("huge")));
        assert!(NetConfig::from_toml("presets = \"tiny\"").unwrap_err().to_string().contains("presets"));
        assert!(NetConfig::from_toml("channels = []").unwrap_err().to_string().contains("channels"));
        assert!(NetConfig::from_toml("mlp = [64, 0]").unwrap_err().to_string().contains("mlp"));
        let goal = NetConfig::from_toml("preset = \"tiny\"\nframe = \"goal\"").unwrap();
        assert_eq!((goal.label(), goal.frame), ("tiny", Frame::Goal));
        assert_eq!(NetConfig::default().frame, Frame::World);
        assert!(NetConfig::from_toml("frame = \"body\"").unwrap_err().to_string().contains("body"));
        let q = NetConfig::from_toml("preset = \"tiny\"\nhead = \"q\"").unwrap();
        assert_eq!((q.label(), q.head), ("tiny", Head::Q));
        assert_eq!(NetConfig::default().head, Head::Gaussian);
        assert!(!toml::to_string(&goal).unwrap().contains("head"), "the default head is not written");
        assert!(NetConfig::from_toml("head = \"q\"\nprivileged_critic = [64]").is_err());
        let rate =
            NetConfig::from_toml("frame = \"goal\"\nrange_rate = { lag = 2, column_s = 0.1, d_max = 8.0 }").unwrap();
        assert_eq!(rate.range_rate, Some(RangeRate { lag: 2, column_s: 0.1, d_max: 8.0, neighbours: 0, surface: 0 }));
        let wide =
            NetConfig::from_toml("range_rate = { lag = 1, column_s = 0.05, d_max = 10.0, neighbours = 1 }").unwrap();
        assert_eq!(wide.range_rate.map(|r| (r.lag, r.neighbours)), Some((1, 1)));
        assert!(toml::to_string(&wide).unwrap().contains("neighbours = 1"));
        assert!(!toml::to_string(&rate).unwrap().contains("neighbours"), "0 is not written");
        assert!(
            NetConfig::from_toml("range_rate = { lag = 1, column_s = 0.05, d_max = 10.0, neighbours = 5 }").is_err()
        );
        let surface =
            NetConfig::from_toml("range_rate = { lag = 1, column_s = 0.05, d_max = 10.0, surface = 2 }").unwrap();
        assert_eq!(surface.range_rate.map(|r| (r.lag, r.neighbours, r.surface)), Some((1, 0, 2)));
        assert!(toml::to_string(&surface).unwrap().contains("surface = 2"));
        assert!(!toml::to_string(&wide).unwrap().contains("surface"), "0 is not written");
        for bad in ["surface = 5", "surface = 1, neighbours = 1"] {
            let text = format!("range_rate = {{ lag = 1, column_s = 0.05, d_max = 10.0, {bad} }}");
            assert!(NetConfig::from_toml(&text).is_err(), "{bad} is refused");
        }
        // Another lag, neighbours or surface keeps the unit; another column period or d_max
        // does not.
        let base = RangeRate::default();
        assert!(base.same_unit(&RangeRate { lag: 1, surface: 2, ..base }));
        assert!(base.same_unit(&RangeRate { lag: 1, neighbours: 2, ..base }));
        assert!(base.same_unit(&RangeRate { column_s: 1.0 / 20.0, ..base }));
        assert!(!base.same_unit(&RangeRate { column_s: 0.1, ..base }));
        assert!(!base.same_unit(&RangeRate { d_max: 8.0, ..base }));
        assert_eq!((rate.label(), rate.input_channels(), NetConfig::default().input_channels()), ("tiny", 2, 1));
        assert!(!toml::to_string(&goal).unwrap().contains("range_rate"), "off is not written");
        assert!(NetConfig::from_toml("range_rate = { lag = 36, column_s = 0.05, d_max = 10.0 }").is_err());
        assert!(NetConfig::from_toml("range_rate = { lag = 3, column_s = 0.0, d_max = 10.0 }").is_err());
        assert!(NetConfig::from_toml("range_rate = { lag = 3 }").is_err(), "every field is named");
        for c in [NetConfig::preset(Preset::Paper), c, goal, q, rate] {
            let text = toml::to_string(&c).unwrap();
            assert_eq!(NetConfig::from_toml(&text).unwrap(), c, "{text}");
        }
    }
}
