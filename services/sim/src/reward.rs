//! The paper's reward (Sec. III-C-2, DESIGN §6), every weight and threshold in config.
//!
//! `R = r_b - k_a|a| - k_v r_v - k_g g - k_p r_p - k_j r_j - k_o (r_o + r_d) + k_h r_h`, plus a
//! collision penalty on the step that ends the episode by collision and an optional success bonus
//! (0 reproduces the paper, which has none), and an optional collision-course term
//! `- k_c r_c` (not in the paper; `k_c = 0` leaves it out).
//!
//! `r_c` sums, over the dynamic obstacles on a collision course with the drone, `1 - t/T_c`:
//! with both moving on as they do now, `t` is when the drone's centre first comes within
//! `course_margin` of the obstacle's surface, if that is within the horizon
//! `T_c = course_horizon_s`. The proximity terms only see how near an obstacle is; this one sees
//! one coming, the way most dynamic hits happen (the eval's impact table). It is planar: it
//! takes the obstacles' centres at the drone's height, where every scenario flies them.
//!
//! Units and choices the paper leaves open, fixed here:
//! * `a` in `k_a|a|` and `r_j` is the commanded acceleration divided by `a_max` (the network
//!   output, in [-1, 1] per axis), so `exp(|a(t) - a(t-1)|)` stays bounded; set
//!   `normalized_accel = false` to use m/s^2.
//! * `d` (static) and `d_i` (dynamic) are distances from the drone's centre to the closest point
//!   of the obstacle's surface; walls count as static obstacles.
//! * `theta_i` is the angle between obstacle i's velocity and the vector from the obstacle to the
//!   drone; `c_i` the drone's distance from the line through the obstacle along its velocity.
//!   An obstacle at rest has `k_i = 1`.

use crate::SimError;
use serde::{Deserialize, Serialize};

/// How dynamic obstacles are penalised (the ablation of Table IV).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DynamicPenalty {
    /// The paper's dilated dynamic-obstacle reward `r_d` (eq. 13-15).
    Dilated,
    /// Ablation: `r_o`'s static form applied to dynamic obstacles (`k_i = 1`).
    StaticForm,
}

/// Reward weights and thresholds. Positive weights; the signs are those of the equation above.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Base reward `r_b` per step without collision.
    pub r_b: f32,
    /// Weight of the acceleration magnitude `|a|`.
    pub k_a: f32,
    /// Weight of the velocity-range term `r_v`.
    pub k_v: f32,
    /// Upper speed of `r_vmax`, m/s.
    pub v_max: f32,
    /// Lower speed of `r_vmin`, m/s.
    pub v_min: f32,
    /// Weight of the goal distance `g`.
    pub k_g: f32,
    /// Weight of the progress term `r_p`.
    pub k_p: f32,
    /// Weight of the jerk term `r_j`.
    pub k_j: f32,
    /// Weight of the obstacle terms `r_o + r_d`.
    pub k_o: f32,
    /// Safety distance `d_s`, metres.
    pub d_s: f32,
    /// Weight of the hovering term `r_h`.
    pub k_h: f32,
    /// Hovering threshold `g_h`, metres.
    pub g_h: f32,
    /// Penalty added (subtracted) on a collision.
    pub collision_penalty: f32,
    /// Bonus on success (goal reached and held); 0 = the paper.
    pub success_bonus: f32,
    /// Dynamic-obstacle term or its ablation.
    pub dynamic_penalty: DynamicPenalty,
    /// Use `a / a_max` in the acceleration and jerk terms.
    pub normalized_accel: bool,
    /// Weight of the collision-course term `r_c`; 0 = the paper (no such term).
    pub k_c: f32,
    /// Horizon `T_c` of `r_c`, seconds: courses that reach the margin later than this are not
    /// counted.
    pub course_horizon_s: f32,
    /// A course that brings the drone's centre within this distance of an obstacle's surface is
    /// a collision course, metres.
    pub course_margin: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            r_b: 0.05,
            k_a: 0.01,
            k_v: 0.1,
            v_max: 6.0,
            v_min: 0.5,
            k_g: 0.002,
            k_p: 2.0,
            k_j: 0.05,
            k_o: 0.2,
            d_s: 1.0,
            k_h: 0.2,
            g_h: 1.0,
            collision_penalty: 10.0,
            success_bonus: 5.0,
            dynamic_penalty: DynamicPenalty::Dilated,
            normalized_accel: true,
            k_c: 0.0,
            course_horizon_s: 1.5,
            course_margin: 0.5,
        }
    }
}

impl RewardConfig {
    /// The most one step can pay, whatever the drone does: `r_b + k_h (e^g_h - 1)` (the base
    /// reward and the hovering term at the goal; every other term is a penalty).
    pub fn step_reward_max(&self) -> f32 {
        self.r_b + self.k_h * (self.g_h.exp() - 1.0)
    }

    /// What an episode that never ends can pay at most, discounted by `gamma`:
    /// `step_reward_max / (1 - gamma)` (infinite for `gamma >= 1`). A policy that stays near the
    /// goal without holding it (success ends the episode with `success_bonus` and nothing after)
    /// can collect up to this much, so unless `success_bonus` exceeds it, avoiding success can
    /// pay more than reaching it: `sanity-time`'s mean learnt to circle the goal that way.
    pub fn staying_value_max(&self, gamma: f32) -> f32 {
        if gamma >= 1.0 {
            f32::INFINITY
        } else {
            self.step_reward_max() / (1.0 - gamma)
        }
    }

    /// Whether success pays more than any episode that never ends (see
    /// [`Self::staying_value_max`]).
    pub fn success_outweighs_staying(&self, gamma: f32) -> bool {
        self.success_bonus > self.staying_value_max(gamma)
    }

    /// Checks that every weight and threshold is finite and non-negative.
    pub fn validate(&self) -> Result<(), SimError> {
        let fields = [
            ("r_b", self.r_b),
            ("k_a", self.k_a),
            ("k_v", self.k_v),
            ("v_max", self.v_max),
            ("v_min", self.v_min),
            ("k_g", self.k_g),
            ("k_p", self.k_p),
            ("k_j", self.k_j),
            ("k_o", self.k_o),
            ("d_s", self.d_s),
            ("k_h", self.k_h),
            ("g_h", self.g_h),
            ("collision_penalty", self.collision_penalty),
            ("success_bonus", self.success_bonus),
            ("k_c", self.k_c),
            ("course_horizon_s", self.course_horizon_s),
            ("course_margin", self.course_margin),
        ];
        for (name, v) in fields {
            if !v.is_finite() || v < 0.0 {
                return Err(SimError::Config(format!("reward.{name} must be finite and >= 0, got {v}")));
            }
        }
        if self.course_horizon_s <= 0.0 {
            return Err(SimError::Config("reward.course_horizon_s must be > 0".into()));
        }
        if self.v_min > self.v_max {
            return Err(SimError::Config("reward.v_min must not exceed reward.v_max".into()));
        }
        Ok(())
    }
}

/// A dynamic obstacle as the reward sees it, in the horizontal plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicView {
    /// Distance from the drone to the obstacle's surface, metres.
    pub distance: f32,
    /// Vector from the obstacle's centre to the drone.
    pub to_drone: [f32; 2],
    /// Obstacle velocity.
    pub velocity: [f32; 2],
}

/// What one step of the reward needs.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardInput<'a> {
    /// Drone velocity (horizontal), m/s.
    pub velocity: [f32; 2],
    /// This step's acceleration command, m/s^2.
    pub accel: [f32; 2],
    /// Previous step's acceleration command, m/s^2.
    pub accel_prev: [f32; 2],
    /// `a_max`, for the normalised acceleration terms.
    pub a_max: f32,
    /// Goal distance now, `g(t)`.
    pub goal_distance: f32,
    /// Goal distance at the previous step, `g(t-1)`.
    pub goal_distance_prev: f32,
    /// Distance to the closest static obstacle (or wall); `f32::INFINITY` if none.
    pub static_distance: f32,
    /// Dynamic obstacles.
    pub dynamics: &'a [DynamicView],
    /// The step ended in a collision.
    pub collided: bool,
    /// The step completed the success criterion.
    pub succeeded: bool,
}

/// Every term of one step, for logging and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    /// `|a|` as used (normalised or not).
    pub accel: f32,
    /// `r_v = r_vmax + r_vmin`.
    pub r_v: f32,
    /// Goal distance `g`.
    pub g: f32,
    /// `r_p`.
    pub r_p: f32,
    /// `r_j`.
    pub r_j: f32,
    /// `r_o`.
    pub r_o: f32,
    /// `r_d`.
    pub r_d: f32,
    /// `r_h`.
    pub r_h: f32,
    /// `r_c` (computed only when `k_c > 0`, else 0).
    pub r_c: f32,
    /// The total reward `R` of the step.
    pub total: f32,
    /// What each part of the equation added to `total`, weights and signs included, in the
    /// order of [`REWARD_PARTS`]; they sum to `total`.
    pub parts: [f32; REWARD_PARTS.len()],
}

/// The parts of the reward equation as [`RewardTerms::parts`] gives them (the learner logs each
/// one's mean per step of an update as `reward_NAME`): `base` (`r_b` while not collided),
/// `accel` (`-k_a |a|`), `velocity` (`-k_v r_v`), `goal_distance` (`-k_g g`), `progress`
/// (`-k_p r_p`), `jerk` (`-k_j r_j`), `obstacles` (`-k_o (r_o + r_d)`), `reaching` (`k_h r_h`),
/// `terminal` (`-collision_penalty` or `+success_bonus`), `course` (`-k_c r_c`).
pub const REWARD_PARTS: [&str; 10] =
    ["base", "accel", "velocity", "goal_distance", "progress", "jerk", "obstacles", "reaching", "terminal", "course"];

fn norm2(v: [f32; 2]) -> f32 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// `r_v = r_vmax + r_vmin` (eq. 5-7).
pub fn velocity_term(speed: f32, v_min: f32, v_max: f32) -> f32 {
    let hi = if speed > v_max { (speed - v_max).exp() - 1.0 } else { 0.0 };
    let lo = if speed < v_min { (v_min - speed).exp() - 1.0 } else { 0.0 };
    hi + lo
}

/// `exp(d_s - d) - 1` when `d <= d_s`, else 0 (eq. 11; also eq. 14 with `d / k`).
pub fn proximity_term(d: f32, d_s: f32) -> f32 {
    if d <= d_s {
        (d_s - d).exp() - 1.0
    } else {
        0.0
    }
}

/// Dilation ratio `k_i` (eq. 13) of an obstacle moving with `velocity`, `to_drone` the vector
/// from the obstacle to the drone.
pub fn dilation(velocity: [f32; 2], to_drone: [f32; 2]) -> f32 {
    let speed = norm2(velocity);
    let dist = norm2(to_drone);
    if speed <= 0.0 || dist <= 0.0 {
        return 1.0;
    }
    let cos = ((velocity[0] * to_drone[0] + velocity[1] * to_drone[1]) / (speed * dist)).clamp(-1.0, 1.0);
    let theta = cos.acos();
    if theta > std::f32::consts::FRAC_PI_2 {
        return 1.0;
    }
    // Clearance from the drone to the line through the obstacle along its velocity.
    let clearance = (velocity[0] * to_drone[1] - velocity[1] * to_drone[0]).abs() / speed;
    1.0 + speed * (1.0 - 2.0 * theta / std::f32::consts::PI) * (1.0 / (1.0 + clearance)).exp()
}

/// One dynamic obstacle's share of `r_c`: `1 - t/horizon`, where `t` is when, both moving on as
/// they do now (the drone at `drone_velocity`), the drone's centre comes within `margin` of the
/// obstacle's surface, if that is in `[0, horizon)`; else 0. The gap must be closing: an obstacle
/// already within the margin counts at `t = 0` while it comes nearer, 0 once they move apart.
/// Planar: `o.distance` is taken as the horizontal distance to the surface, as it is while the
/// obstacle's centre is at the drone's height (every scenario's).
pub fn course_term(o: &DynamicView, drone_velocity: [f32; 2], horizon: f32, margin: f32) -> f32 {
    let r = o.to_drone;
    let centre2 = r[0] * r[0] + r[1] * r[1];
    // The obstacle's extent towards the drone (its radius for a ball): centre-to-centre distance
    // at which the drone's centre is `margin` from its surface.
    let reach = norm2(r) - o.distance + margin;
    let u = [drone_velocity[0] - o.velocity[0], drone_velocity[1] - o.velocity[1]];
    let uu = u[0] * u[0] + u[1] * u[1];
    let ru = r[0] * u[0] + r[1] * u[1]; // < 0 while the gap closes
    if uu <= 0.0 || ru >= 0.0 {
        return 0.0;
    }
    // |r + u t| = reach: uu t^2 + 2 ru t + (|r|^2 - reach^2) = 0, the earlier root.
    let c = centre2 - reach * reach;
    let t = if c <= 0.0 {
        0.0
    } else {
        let disc = ru * ru - uu * c;
        if disc < 0.0 {
            return 0.0; // the closest approach stays outside the margin
        }
        (-ru - disc.sqrt()) / uu
    };
    if t < horizon {
        1.0 - t / horizon
    } else {
        0.0
    }
}

/// Computes every term and the total for one step.
pub fn compute(cfg: &RewardConfig, input: &RewardInput<'_>) -> RewardTerms {
    let scale = if cfg.normalized_accel && input.a_max > 0.0 { 1.0 / input.a_max } else { 1.0 };
    let a = [input.accel[0] * scale, input.accel[1] * scale];
    let a_prev = [input.accel_prev[0] * scale, input.accel_prev[1] * scale];
    let accel = norm2(a);
    let r_v = velocity_term(norm2(input.velocity), cfg.v_min, cfg.v_max);
    let g = input.goal_distance;
    let r_p = (g - input.goal_distance_prev).exp() - 1.0;
    let r_j = norm2([a[0] - a_prev[0], a[1] - a_prev[1]]).exp() - 1.0;
    let r_o = proximity_term(input.static_distance, cfg.d_s);
    let r_d = input
        .dynamics
        .iter()
        .map(|o| {
            let k = match cfg.dynamic_penalty {
                DynamicPenalty::Dilated => dilation(o.velocity, o.to_drone),
                DynamicPenalty::StaticForm => 1.0,
            };
            proximity_term(o.distance / k, cfg.d_s)
        })
        .sum::<f32>();
    let r_h = if g <= cfg.g_h { (cfg.g_h - g).exp() - 1.0 } else { 0.0 };
    let r_c = if cfg.k_c > 0.0 {
        input.dynamics.iter().map(|o| course_term(o, input.velocity, cfg.course_horizon_s, cfg.course_margin)).sum()
    } else {
        0.0
    };
    let base = if input.collided { 0.0 } else { cfg.r_b };
    let terminal = if input.collided { -cfg.collision_penalty } else { 0.0 }
        + if input.succeeded { cfg.success_bonus } else { 0.0 };
    let parts = [
        base,
        -cfg.k_a * accel,
        -cfg.k_v * r_v,
        -cfg.k_g * g,
        -cfg.k_p * r_p,
        -cfg.k_j * r_j,
        -cfg.k_o * (r_o + r_d),
        cfg.k_h * r_h,
        terminal,
        -cfg.k_c * r_c,
    ];
    let mut total =
        -cfg.k_a * accel - cfg.k_v * r_v - cfg.k_g * g - cfg.k_p * r_p - cfg.k_j * r_j - cfg.k_o * (r_o + r_d)
            + cfg.k_h * r_h
            - cfg.k_c * r_c;
    if input.collided {
        total -= cfg.collision_penalty;
    } else {
        total += cfg.r_b;
    }
    if input.succeeded {
        total += cfg.success_bonus;
    }
    RewardTerms { accel, r_v, g, r_p, r_j, r_o, r_d, r_h, r_c, total, parts }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::{E, FRAC_PI_4};

    fn close(a: f32, b: f32) {
        assert!((a - b).abs() < 1e-5 * (1.0 + b.abs()), "{a} != {b}");
    }

    fn quiet() -> RewardInput<'static> {
        RewardInput {
            velocity: [2.0, 0.0],
            accel: [0.0, 0.0],
            accel_prev: [0.0, 0.0],
            a_max: 6.0,
            goal_distance: 5.0,
            goal_distance_prev: 5.0,
            static_distance: f32::INFINITY,
            dynamics: &[],
            collided: false,
            succeeded: false,
        }
    }

    #[test]
    fn the_parts_are_the_weighted_terms_and_sum_to_the_total() {
        let cfg = RewardConfig::default();
        let mut i = quiet();
        i.velocity = [7.0, 0.0];
        i.accel = [6.0, 0.0];
        i.goal_distance = 0.8;
        i.goal_distance_prev = 1.0;
        i.static_distance = 0.4;
        i.succeeded = true;
        let t = compute(&cfg, &i);
        let (ka, kv, kg, kp, kj, ko, kh) = (cfg.k_a, cfg.k_v, cfg.k_g, cfg.k_p, cfg.k_j, cfg.k_o, cfg.k_h);
        // Hand-computed: |a| = 1 (normalised), r_v = e^1 - 1, r_p = e^-0.2 - 1, r_j = e^1 - 1,
        // r_o = e^0.6 - 1, r_h = e^0.2 - 1 (g_h = 1), success bonus, base reward.
        let want = [
            cfg.r_b,
            -ka,
            -kv * (E - 1.0),
            -kg * 0.8,
            -kp * ((-0.2f32).exp() - 1.0),
            -kj * (E - 1.0),
            -ko * (0.6f32.exp() - 1.0),
            kh * (0.2f32.exp() - 1.0),
            cfg.success_bonus,
            0.0, // k_c = 0: no collision-course term
        ];
        for (k, (&got, want)) in t.parts.iter().zip(want).enumerate() {
            assert!((got - want).abs() < 1e-5, "{}: {got} != {want}", REWARD_PARTS[k]);
        }
        close(t.parts.iter().sum(), t.total);
        i.collided = true;
        i.succeeded = false;
        let t = compute(&cfg, &i);
        assert_eq!((t.parts[0], t.parts[8]), (0.0, -cfg.collision_penalty));
        close(t.parts.iter().sum(), t.total);
    }

    #[test]
    fn the_collision_course_term_by_hand() {
        // A ball of radius 0.5 at (3, 0) coming at a still drone at 2 m/s, margin 0.5: the drone's
        // centre is 1 m from the ball's centre when 3 - 2 t = 1, at t = 1 s; horizon 1.5 s: 1/3.
        let ball = |at: [f32; 2], vel: [f32; 2]| DynamicView {
            distance: norm2(at) - 0.5,
            to_drone: [-at[0], -at[1]],
            velocity: vel,
        };
        close(course_term(&ball([3.0, 0.0], [-2.0, 0.0]), [0.0, 0.0], 1.5, 0.5), 1.0 / 3.0);
        // The same closing from the drone's side (a still ball, the drone at 2 m/s): the same.
        close(course_term(&ball([3.0, 0.0], [0.0, 0.0]), [2.0, 0.0], 1.5, 0.5), 1.0 / 3.0);
        // Beyond the horizon: at 1 m/s contact is at t = 2 s.
        assert_eq!(course_term(&ball([3.0, 0.0], [-1.0, 0.0]), [0.0, 0.0], 1.5, 0.5), 0.0);
        // Moving apart, or no relative motion: none.
        assert_eq!(course_term(&ball([3.0, 0.0], [2.0, 0.0]), [0.0, 0.0], 1.5, 0.5), 0.0);
        assert_eq!(course_term(&ball([3.0, 0.0], [2.0, 0.0]), [2.0, 0.0], 1.5, 0.5), 0.0);
        // Passing by: at (3, 2) moving along -x it passes 2 m from the drone's centre, 1.5 m from
        // its surface: outside the margin.
        assert_eq!(course_term(&ball([3.0, 2.0], [-2.0, 0.0]), [0.0, 0.0], 1.5, 0.5), 0.0);
        // Passing at 0.9 m from the centre (0.4 m from the surface, inside the margin): the drone
        // is 1 m from the centre when (3 - 2 t)^2 + 0.81 = 1, t = (3 - sqrt(0.19)) / 2.
        let t = (3.0 - 0.19f32.sqrt()) / 2.0;
        close(course_term(&ball([3.0, 0.9], [-2.0, 0.0]), [0.0, 0.0], 3.0, 0.5), 1.0 - t / 3.0);
        // Already within the margin and closing: t = 0, the whole share.
        close(course_term(&ball([0.8, 0.0], [-1.0, 0.0]), [0.0, 0.0], 1.5, 0.5), 1.0);
        // In `compute`: two obstacles on a course sum, weighted by k_c, as the `course` part.
        let obstacles = [ball([3.0, 0.0], [-2.0, 0.0]), ball([0.0, -3.0], [0.0, 2.0])];
        let cfg = RewardConfig { k_c: 0.3, ..RewardConfig::default() };
        let mut i = quiet();
        i.velocity = [0.0, 0.0];
        i.dynamics = &obstacles;
        let t = compute(&cfg, &i);
        close(t.r_c, 2.0 / 3.0);
        close(t.parts[9], -0.3 * 2.0 / 3.0);
        close(t.parts.iter().sum(), t.total);
        // k_c = 0 (the default, the paper) leaves it out.
        assert_eq!(compute(&RewardConfig::default(), &i).r_c, 0.0);
        assert!(RewardConfig { course_horizon_s: 0.0, ..RewardConfig::default() }.validate().is_err());
    }

    #[test]
    fn staying_near_the_goal_can_outpay_the_default_success_bonus() {
        let cfg = RewardConfig::default();
        // 0.05 + 0.2 (e - 1) = 0.393656; over gamma 0.99: 39.3656.
        close(cfg.step_reward_max(), 0.05 + 0.2 * (E - 1.0));
        assert!((cfg.staying_value_max(0.99) - 39.3656).abs() < 1e-2, "{}", cfg.staying_value_max(0.99));
        assert!(!cfg.success_outweighs_staying(0.99), "the default bonus (5) does not");
        assert!(RewardConfig { success_bonus: 40.0, ..cfg }.success_outweighs_staying(0.99));
        // A shorter horizon needs less: gamma 0.9 -> 3.94.
        assert!(cfg.success_outweighs_staying(0.9));
        assert!(cfg.staying_value_max(1.0).is_infinite());
        // The bound is a bound: no step of a drone hovering at the goal pays more.
        let mut i = quiet();
        i.goal_distance = 0.0;
        i.goal_distance_prev = 0.0;
        assert!(compute(&cfg, &i).total <= cfg.step_reward_max() + 1e-6);
    }

    #[test]
    fn velocity_term_above_inside_and_below_the_band() {
        close(velocity_term(7.0, 0.5, 6.0), E - 1.0);
        close(velocity_term(3.0, 0.5, 6.0), 0.0);
        close(velocity_term(6.0, 0.5, 6.0), 0.0);
        close(velocity_term(0.0, 0.5, 6.0), 0.5f32.exp() - 1.0);
    }

    #[test]
    fn progress_term() {
        let cfg = RewardConfig::default();
        let mut i = quiet();
        i.goal_distance = 4.8;
        let t = compute(&cfg, &i);
        close(t.r_p, (-0.2f32).exp() - 1.0);
        i.goal_distance = 5.3;
        close(compute(&cfg, &i).r_p, 0.3f32.exp() - 1.0);
    }

    #[test]
    fn jerk_and_accel_terms_use_normalised_commands() {
        let cfg = RewardConfig::default();
        let mut i = quiet();
        i.accel = [6.0, 0.0];
        i.accel_prev = [0.0, -6.0 * 0.75];
        let t = compute(&cfg, &i);
        close(t.accel, 1.0);
        close(t.r_j, 1.25f32.exp() - 1.0); // |(1, 0.75)| = 1.25
        let raw = RewardConfig { normalized_accel: false, ..cfg };
        let t = compute(&raw, &i);
        close(t.accel, 6.0);
        close(t.r_j, 7.5f32.exp() - 1.0);
    }

    #[test]
    fn static_obstacle_term() {
        close(proximity_term(1.5, 1.0), 0.0);
        close(proximity_term(1.0, 1.0), 0.0);
        close(proximity_term(0.4, 1.0), 0.6f32.exp() - 1.0);
        close(proximity_term(0.0, 1.0), E - 1.0);
    }

    #[test]
    fn dilation_at_zero_quarter_and_right_angles() {
        // theta = 0: drone straight ahead on the velocity line, c = 0.
        close(dilation([5.0, 0.0], [3.0, 0.0]), 1.0 + 5.0 * E);
        // theta = pi/4 with the drone at (2, 2) from the obstacle: c = 2.
        let k = dilation([5.0, 0.0], [2.0, 2.0]);
        close(k, 1.0 + 5.0 * 0.5 * (1.0f32 / 3.0).exp());
        // Same angle, nearer the line (c = 0.5): larger dilation.
        let near = dilation([5.0, 0.0], [0.5, 0.5]);
        close(near, 1.0 + 5.0 * 0.5 * (1.0f32 / 1.5).exp());
        assert!(near > k);
        // theta = pi/2 exactly: (1 - 1) = 0 -> k = 1; beyond pi/2 (behind): 1.
        close(dilation([5.0, 0.0], [0.0, 2.0]), 1.0);
        close(dilation([5.0, 0.0], [-2.0, 0.1]), 1.0);
        // At rest: 1.
        close(dilation([0.0, 0.0], [1.0, 0.0]), 1.0);
        let _ = FRAC_PI_4;
    }

    #[test]
    fn dynamic_term_dilates_distance_and_the_ablation_does_not() {
        let dynamics = [DynamicView { distance: 3.0, to_drone: [3.0, 0.0], velocity: [5.0, 0.0] }];
        let mut i = quiet();
        i.dynamics = &dynamics;
        let cfg = RewardConfig::default();
        let k = 1.0 + 5.0 * E;
        let t = compute(&cfg, &i);
        close(t.r_d, (1.0 - 3.0 / k).exp() - 1.0);
        let abl = RewardConfig { dynamic_penalty: DynamicPenalty::StaticForm, ..cfg.clone() };
        close(compute(&abl, &i).r_d, 0.0); // 3 m > d_s without dilation
                                           // Two obstacles sum.
        let two = [dynamics[0], DynamicView { distance: 0.5, to_drone: [0.0, -0.5], velocity: [0.0, 0.0] }];
        i.dynamics = &two;
        close(compute(&cfg, &i).r_d, (1.0 - 3.0 / k).exp() - 1.0 + 0.5f32.exp() - 1.0);
    }

    #[test]
    fn hover_term() {
        let cfg = RewardConfig::default();
        let mut i = quiet();
        i.goal_distance = 0.25;
        i.goal_distance_prev = 0.25;
        close(compute(&cfg, &i).r_h, 0.75f32.exp() - 1.0);
        i.goal_distance = 1.5;
        i.goal_distance_prev = 1.5;
        close(compute(&cfg, &i).r_h, 0.0);
    }

    #[test]
    fn total_combines_every_weighted_term() {
        let cfg = RewardConfig::default();
        let dynamics = [DynamicView { distance: 0.8, to_drone: [0.8, 0.0], velocity: [-1.0, 0.0] }];
        let i = RewardInput {
            velocity: [0.3, 0.0],
            accel: [3.0, 0.0],
            accel_prev: [0.0, 0.0],
            a_max: 6.0,
            goal_distance: 0.9,
            goal_distance_prev: 1.0,
            static_distance: 0.6,
            dynamics: &dynamics,
            collided: false,
            succeeded: false,
        };
        let t = compute(&cfg, &i);
        let r_v = 0.2f32.exp() - 1.0;
        let r_p = (-0.1f32).exp() - 1.0;
        let r_j = 0.5f32.exp() - 1.0;
        let r_o = 0.4f32.exp() - 1.0;
        let r_d = 0.2f32.exp() - 1.0; // moving away: k = 1
        let r_h = 0.1f32.exp() - 1.0;
        let want = 0.05 - 0.01 * 0.5 - 0.1 * r_v - 0.002 * 0.9 - 2.0 * r_p - 0.05 * r_j - 0.2 * (r_o + r_d) + 0.2 * r_h;
        close(t.total, want);
        let crash = RewardInput { collided: true, ..i.clone() };
        close(compute(&cfg, &crash).total, want - 0.05 - 10.0);
        let win = RewardInput { succeeded: true, ..i };
        close(compute(&cfg, &win).total, want + 5.0);
    }
}
