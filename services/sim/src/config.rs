//! Simulator configuration: every parameter of the drone, the lidar, the scenarios, the reward and
//! the domain randomisation, loadable from TOML. `config/default.toml` beside this crate documents
//! each field and is the embedded default (a test holds it equal to [`SimConfig::default`]).

use crate::reward::RewardConfig;
use crate::SimError;
use dynav_proto::encoder::EncoderConfig;
use serde::{Deserialize, Serialize};

/// The documented default configuration, embedded in the binary.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// Everything the simulator needs; `[sections]` of the TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Rates and episode limits.
    pub timing: TimingConfig,
    /// Quadrotor model and its acceleration-tracking loop.
    pub drone: DroneConfig,
    /// Lidar model.
    pub lidar: LidarConfig,
    /// Obstacle-map encoder (shared with the drone bridge).
    pub encoder: EncoderConfig,
    /// Reward weights and thresholds.
    pub reward: RewardConfig,
    /// Episode success criterion.
    pub goal: GoalConfig,
    /// The paper's training arena generator.
    pub arena: ArenaConfig,
    /// The `mix` training scenario: the paper's arena mixed with benchmark-like wandering worlds.
    pub mix: MixConfig,
    /// The benchmark scenarios' obstacle motion (Table III; Table IV varies the speed).
    pub benchmark: BenchmarkConfig,
    /// Domain randomisation ranges (sampled per episode).
    pub randomization: RandomizationConfig,
}

impl SimConfig {
    /// Parses a TOML document; unknown keys are errors so typos do not pass silently.
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let cfg: SimConfig = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and parses a TOML file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            what: format!("cannot read the sim config {}", path.display()),
            source,
        })?;
        Self::from_toml(&text)
    }

    /// Checks ranges and relations between parameters.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::Config(m));
        self.encoder.validate().map_err(SimError::Encoder)?;
        let t = &self.timing;
        if !(t.physics_hz > 0.0 && t.control_hz > 0.0 && t.physics_hz.is_finite()) {
            return bad("timing.physics_hz and timing.control_hz must be positive".into());
        }
        let ratio = t.physics_hz / t.control_hz;
        if (ratio - ratio.round()).abs() > 1e-6 || ratio < 1.0 {
            return bad(format!(
                "timing.physics_hz ({}) must be a whole multiple of timing.control_hz ({})",
                t.physics_hz, t.control_hz
            ));
        }
        if t.episode_time_s.is_nan() || t.episode_time_s <= 0.0 {
            return bad("timing.episode_time_s must be positive".into());
        }
        let d = &self.drone;
        if !(d.radius > 0.0 && d.a_max > 0.0 && d.altitude > 0.0) {
            return bad("drone.radius, drone.a_max and drone.altitude must be positive".into());
        }
        if !(d.tilt_max_deg > 0.0 && d.tilt_max_deg < 89.0) {
            return bad(format!("drone.tilt_max_deg must be in (0, 89), got {}", d.tilt_max_deg));
        }
        if !(d.speed_limit.is_finite() && d.speed_limit >= 0.0) {
            return bad(format!("drone.speed_limit must be 0 (off) or a positive speed in m/s, got {}", d.speed_limit));
        }
        let l = &self.lidar;
        if l.points_per_second == 0 || l.training_rays_per_sector == 0 {
            return bad("lidar.points_per_second and lidar.training_rays_per_sector must be > 0".into());
        }
        if !(l.fov_min_deg < l.fov_max_deg && l.range > l.blind_zone && l.blind_zone >= 0.0) {
            return bad("lidar: need fov_min_deg < fov_max_deg and range > blind_zone >= 0".into());
        }
        let a = &self.arena;
        for (name, r) in [
            ("arena.side", a.side),
            ("arena.dynamic_speed", a.dynamic_speed),
            ("arena.dynamic_size", a.dynamic_size),
            ("arena.box_half_extent", a.box_half_extent),
            ("arena.cylinder_radius", a.cylinder_radius),
        ] {
            if !(r[0] <= r[1] && r[0] >= 0.0) {
                return bad(format!("{name} must be [min, max] with 0 <= min <= max, got {r:?}"));
            }
        }
        if a.static_count[0] > a.static_count[1] {
            return bad("arena.static_count must be [min, max] with min <= max".into());
        }
        let b = &self.benchmark;
        if !(b.dynamic_speed[0] <= b.dynamic_speed[1] && b.dynamic_speed[0] >= 0.0) {
            return bad(format!(
                "benchmark.dynamic_speed must be [min, max] with 0 <= min <= max, got {:?}",
                b.dynamic_speed
            ));
        }
        let m = &self.mix;
        if !(0.0..=1.0).contains(&m.arena_probability) {
            return bad(format!("mix.arena_probability must be in [0, 1], got {}", m.arena_probability));
        }
        if !(m.dynamic_speed[0] <= m.dynamic_speed[1] && m.dynamic_speed[0] >= 0.0) {
            return bad(format!(
                "mix.dynamic_speed must be [min, max] with 0 <= min <= max, got {:?}",
                m.dynamic_speed
            ));
        }
        if m.dynamic_count[0] > m.dynamic_count[1] || m.static_count[0] > m.static_count[1] {
            return bad("mix.dynamic_count and mix.static_count must be [min, max] with min <= max".into());
        }
        if m.curriculum_dynamic_speed.is_some_and(|v| !(v >= 0.0 && v.is_finite())) {
            return bad(format!(
                "mix.curriculum_dynamic_speed must be a finite speed >= 0, got {:?}",
                m.curriculum_dynamic_speed
            ));
        }
        for (name, r) in [
            ("randomization.lag_s", self.randomization.lag_s),
            ("randomization.drag", self.randomization.drag),
            ("randomization.range_noise_m", self.randomization.range_noise_m),
        ] {
            if !(r[0] <= r[1] && r[0] >= 0.0) {
                return bad(format!("{name} must be [min, max] with 0 <= min <= max, got {r:?}"));
            }
        }
        if self.randomization.latency_ticks[0] > self.randomization.latency_ticks[1] {
            return bad("randomization.latency_ticks must be [min, max] with min <= max".into());
        }
        self.reward.validate()?;
        Ok(())
    }

    /// Physics ticks per control decision.
    pub fn substeps(&self) -> usize {
        (self.timing.physics_hz / self.timing.control_hz).round() as usize
    }

    /// Control decisions per episode (the step limit).
    pub fn max_steps(&self) -> u32 {
        (self.timing.episode_time_s * self.timing.control_hz).round() as u32
    }
}

/// Rates (DESIGN §3): physics 100 Hz, lidar sub-scan and decision 20 Hz, 40 s episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimingConfig {
    /// Physics integration rate.
    pub physics_hz: f32,
    /// Decision rate = lidar sub-scan rate.
    pub control_hz: f32,
    /// Episode time limit in seconds.
    pub episode_time_s: f32,
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self { physics_hz: 100.0, control_hz: 20.0, episode_time_s: 40.0 }
    }
}

/// The quadrotor: a 240 mm frame whose horizontal acceleration command is tracked by a PX4-like
/// loop (first-order lag, tilt limit, linear drag) at a held altitude.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DroneConfig {
    /// Collision radius (half the 240 mm frame) in metres.
    pub radius: f32,
    /// Flight altitude held by the vertical loop.
    pub altitude: f32,
    /// Acceleration that a network output of 1 maps to, m/s^2.
    pub a_max: f32,
    /// Maximum tilt of the inner loop, degrees (limits the achieved horizontal acceleration).
    pub tilt_max_deg: f32,
    /// Speed governor on the policy's command, m/s (`dynav_proto::governor`); 0 = off.
    pub speed_limit: f32,
}

impl Default for DroneConfig {
    fn default() -> Self {
        Self { radius: 0.12, altitude: 1.5, a_max: 6.0, tilt_max_deg: 35.0, speed_limit: 0.0 }
    }
}

/// Which ray pattern the simulated lidar casts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LidarPattern {
    /// Livox Mid-360-like non-repetitive pattern over the full field of view.
    Mid360,
    /// Cheap training pattern: rays in the flight band only, a few per sector.
    Training,
}

/// Livox Mid-360-like sensor: 360 deg x (-7..+52 deg), 0.1 m blind zone, 40 m range, 200k pts/s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    /// Pattern used by the environment.
    pub pattern: LidarPattern,
    /// Points per second of the full pattern.
    pub points_per_second: u32,
    /// Lowest elevation in the body frame, degrees.
    pub fov_min_deg: f32,
    /// Highest elevation in the body frame, degrees.
    pub fov_max_deg: f32,
    /// Returns closer than this are lost, metres.
    pub blind_zone: f32,
    /// Maximum range, metres.
    pub range: f32,
    /// Rays per encoder sector of the training pattern.
    pub training_rays_per_sector: u32,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            pattern: LidarPattern::Training,
            points_per_second: 200_000,
            fov_min_deg: -7.0,
            fov_max_deg: 52.0,
            blind_zone: 0.1,
            range: 40.0,
            training_rays_per_sector: 8,
        }
    }
}

/// When an episode counts as a success.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GoalConfig {
    /// Distance to the goal that counts as reached, metres.
    pub reach_radius: f32,
    /// Time the drone must stay within `reach_radius`, seconds.
    pub hold_s: f32,
}

impl Default for GoalConfig {
    fn default() -> Self {
        Self { reach_radius: 0.5, hold_s: 0.5 }
    }
}

/// The paper's training arena (Sec. III-C-3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArenaConfig {
    /// Side length range of the square arena, metres.
    pub side: [f32; 2],
    /// Static obstacle count range per 100 m^2 of arena (scaled by the drawn area).
    pub static_count: [u32; 2],
    /// Number of dynamic obstacles.
    pub dynamic_count: u32,
    /// Dynamic obstacle speed range, m/s.
    pub dynamic_speed: [f32; 2],
    /// Dynamic obstacle diameter range, metres.
    pub dynamic_size: [f32; 2],
    /// Probability that a reset dynamic obstacle is aimed at the drone.
    pub aim_probability: f32,
    /// Box half extent range (each horizontal axis), metres.
    pub box_half_extent: [f32; 2],
    /// Cylinder radius range, metres.
    pub cylinder_radius: [f32; 2],
    /// Minimum clearance of the goal (and the start) from static obstacles, metres.
    pub goal_clearance: f32,
}

impl Default for ArenaConfig {
    fn default() -> Self {
        Self {
            side: [10.0, 20.0],
            static_count: [3, 8],
            dynamic_count: 5,
            dynamic_speed: [1.0, 6.0],
            dynamic_size: [0.1, 1.0],
            aim_probability: 0.5,
            box_half_extent: [0.2, 1.0],
            cylinder_radius: [0.2, 0.8],
            goal_clearance: 1.0,
        }
    }
}

/// The `mix` training scenario (issue 10, item 5). Each episode is the paper's arena with
/// probability `arena_probability`; otherwise a wandering world like the benchmark's (20 m side,
/// start and goal at least 10 m apart, obstacles that wander and bounce), with its dynamic and
/// static counts drawn uniformly from the ranges below, so that training sees every density from
/// empty to beyond scenario 3. The shapes and sizes come from `[arena]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MixConfig {
    /// Probability that an episode is the paper's training arena.
    pub arena_probability: f32,
    /// Dynamic obstacle count range of a wandering world, inclusive.
    pub dynamic_count: [u32; 2],
    /// Static obstacle count range of a wandering world, inclusive.
    pub static_count: [u32; 2],
    /// Speed range of the wandering obstacles, m/s.
    pub dynamic_speed: [f32; 2],
    /// Curriculum (issue 10 item 5): the upper end of `dynamic_count` at difficulty 0. A
    /// training run's workers raise the difficulty from 0 to 1 over `[run]
    /// curriculum_env_steps` of the training config, and a wandering world's count range is then
    /// `[min, start + d (max - start)]` (rounded). Unset: no ramp for the count.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curriculum_dynamic_count: Option<u32>,
    /// Curriculum: the upper end of `dynamic_speed` at difficulty 0, m/s (ramped like the count).
    /// Unset: no ramp for the speed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curriculum_dynamic_speed: Option<f32>,
}

impl Default for MixConfig {
    fn default() -> Self {
        Self {
            arena_probability: 0.25,
            dynamic_count: [0, 40],
            static_count: [0, 30],
            dynamic_speed: [0.0, 4.0],
            curriculum_dynamic_count: None,
            curriculum_dynamic_speed: None,
        }
    }
}

impl MixConfig {
    /// The ranges a wandering world is drawn from at curriculum `difficulty` (clamped to [0, 1]):
    /// each ramped upper end moves linearly from its curriculum start (difficulty 0) to the
    /// configured maximum (difficulty 1, the ranges as written); the lower ends stay. A start
    /// above the maximum is capped at it, so the ramp never makes a world harder than configured.
    #[must_use]
    pub fn at(&self, difficulty: f32) -> MixConfig {
        let d = if difficulty.is_nan() { 1.0 } else { difficulty.clamp(0.0, 1.0) };
        let mut m = self.clone();
        if let Some(start) = self.curriculum_dynamic_count {
            let (lo, hi) = (self.dynamic_count[0], self.dynamic_count[1]);
            let start = start.clamp(lo, hi) as f32;
            m.dynamic_count[1] = (start + d * (hi as f32 - start)).round() as u32;
        }
        if let Some(start) = self.curriculum_dynamic_speed {
            let (lo, hi) = (self.dynamic_speed[0], self.dynamic_speed[1]);
            let start = start.clamp(lo, hi);
            m.dynamic_speed[1] = start + d * (hi - start);
        }
        m
    }
}

/// The benchmark scenarios' wandering obstacles. Their counts are Table III's and fixed; the
/// speed range may be changed for the Table IV ablation (`dynav eval --obstacle-speed MEAN`
/// sets `[0, 2 MEAN]`). The default keeps the benchmark's episodes as they are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BenchmarkConfig {
    /// Speed range of the wandering obstacles, uniform, m/s.
    pub dynamic_speed: [f32; 2],
}

impl Default for BenchmarkConfig {
    fn default() -> Self {
        Self { dynamic_speed: [0.0, 4.0] }
    }
}

impl BenchmarkConfig {
    /// The speed range `[0, 2 mean]`, whose mean is `mean` (the default range has mean 2 m/s).
    pub fn with_mean_speed(mean: f32) -> Self {
        Self { dynamic_speed: [0.0, 2.0 * mean.max(0.0)] }
    }
}

/// Per-episode domain randomisation (sim-to-real): each range is sampled uniformly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomizationConfig {
    /// Time constant of the acceleration-tracking lag, seconds.
    pub lag_s: [f32; 2],
    /// Linear drag coefficient, 1/s.
    pub drag: [f32; 2],
    /// Lidar range noise standard deviation, metres.
    pub range_noise_m: [f32; 2],
    /// Actuation latency in physics ticks.
    pub latency_ticks: [u32; 2],
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        Self { lag_s: [0.05, 0.15], drag: [0.02, 0.1], range_noise_m: [0.0, 0.02], latency_ticks: [0, 2] }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_file_is_the_code_default() {
        let parsed = SimConfig::from_toml(DEFAULT_TOML).unwrap();
        assert_eq!(parsed, SimConfig::default());
    }

    #[test]
    fn unknown_keys_and_bad_ranges_are_errors() {
        assert!(SimConfig::from_toml("[drone]\nradiuss = 0.1\n").is_err());
        assert!(SimConfig::from_toml("[timing]\nphysics_hz = 90.0\ncontrol_hz = 20.0\n").is_err());
        assert!(SimConfig::from_toml("[arena]\nside = [20.0, 10.0]\n").is_err());
        assert!(SimConfig::from_toml("[reward]\nd_s = -1.0\n").is_err());
        let cfg = SimConfig::from_toml("[drone]\na_max = 4.0\n").unwrap();
        assert_eq!(cfg.drone.a_max, 4.0);
        assert_eq!(cfg.substeps(), 5);
        assert_eq!(cfg.max_steps(), 800);
    }
}
