//! One environment: an episode of a drone among obstacles, stepped at the decision rate.
//!
//! A step is one 20 Hz decision: the action (network output in [-1, 1]^2, scaled by `a_max`) is
//! held for `physics_hz / control_hz` physics ticks, during which the obstacles move in closed
//! form, the drone is integrated by [`crate::dynamics`] and collisions are checked every tick.
//! Then the lidar takes a sub-scan, the encoder updates the map and the reward is computed.
//! Everything is driven by the env's own seeded RNG: the same seed gives the same episode bit
//! for bit, whatever thread steps it.

use crate::config::{LidarPattern, SimConfig};
use crate::dynamics::{QuadParams, Quadrotor};
use crate::impact::Impact;
use crate::lidar::Lidar;
use crate::reward::{self, DynamicView, RewardInput, RewardTerms};
use crate::scenario::{self, Motion, Scenario, Throw};
use crate::world::{Surface, World};
use crate::SimError;
use dynav_proto::encoder::ObstacleEncoder;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Number of state values: `[v_x, v_y, a_prev_x, a_prev_y]`.
pub const STATE_LEN: usize = 4;
/// Number of command values: goal minus position, `[x, y]`.
pub const COMMAND_LEN: usize = 2;

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Goal reached and held without collision.
    Success,
    /// Hit an obstacle or a wall.
    Collision,
    /// Step limit reached.
    Timeout,
}

impl Outcome {
    /// Lower-case name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Collision => "collision",
            Outcome::Timeout => "timeout",
        }
    }
}

/// Per-episode metrics, as the paper reports them (Table III).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMetrics {
    /// Scenario of the episode.
    pub scenario: Scenario,
    /// Seed the episode was drawn from.
    pub seed: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// Decisions taken.
    pub steps: u32,
    /// Flight time: until the goal was first reached (success) or the end, seconds.
    pub time_s: f32,
    /// Path length flown over that time, metres.
    pub path_length: f32,
    /// Average speed `path_length / time_s`, m/s.
    pub average_speed: f32,
    /// Straight start-goal distance, metres.
    pub straight_distance: f32,
    /// The paper's `R_l = 10 l / |P_g - P_s|`.
    pub path_ratio: f32,
    /// Smallest clearance to any obstacle surface over the episode, metres.
    pub min_clearance: f32,
    /// What the drone hit, for a collision.
    pub hit: Option<Surface>,
    /// The geometry of a dynamic hit (who closed the gap, from where).
    pub impact: Option<Impact>,
    /// Sum of rewards.
    pub episode_return: f32,
    /// When and how fast the drone first came within the goal's reach radius, if it did (a
    /// timeout or collision with it reached the goal and did not hold it).
    pub first_reach: Option<GoalReach>,
}

impl EpisodeMetrics {
    /// Whether the drone came within the goal's reach radius at any time.
    pub fn reached_goal(&self) -> bool {
        self.first_reach.is_some()
    }
}

/// The drone's first entry into the goal's reach radius in an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalReach {
    /// Episode time of the entry, seconds.
    pub time_s: f32,
    /// Horizontal speed then, m/s: how fast it arrived, which is what it must shed to hold the
    /// goal.
    pub speed: f32,
    /// Seconds from the entry to the end of the episode: for a success, `hold_s` less one
    /// physics step (the entry's step counts towards the hold) plus any time spent outside the
    /// radius and coming back; for a collision, how long the drone lasted near the goal.
    pub until_end_s: f32,
}

/// Result of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepInfo {
    /// Reward of the step.
    pub reward: f32,
    /// Every reward term.
    pub terms: RewardTerms,
    /// Ended by collision or success (no bootstrap).
    pub terminated: bool,
    /// Ended by the step limit (bootstrap from the value).
    pub truncated: bool,
    /// Metrics of the finished episode, when it ended.
    pub metrics: Option<EpisodeMetrics>,
}

impl StepInfo {
    /// The episode ended on this step.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A single environment.
#[derive(Debug)]
pub struct Env {
    cfg: Arc<SimConfig>,
    scenario: Scenario,
    rng: ChaCha8Rng,
    seed: u64,
    world: World,
    motion: Motion,
    drone: Quadrotor,
    lidar: Lidar,
    encoder: ObstacleEncoder,
    noise: f32,
    points: Vec<[f32; 3]>,
    start: [f32; 2],
    goal: [f32; 2],
    cmd_prev: [f32; 2],
    goal_prev: f32,
    steps: u32,
    time: f32,
    path: f32,
    reached_at: Option<(f32, f32)>,
    /// The first entry into the reach radius in this episode: (time, horizontal speed).
    first_reach: Option<(f32, f32)>,
    hold: f32,
    min_clearance: f32,
    hit: Option<Surface>,
    impact: Option<Impact>,
    episode_return: f32,
    dyn_views: Vec<DynamicView>,
    finished: bool,
    profile: Option<Profile>,
    /// Ball dodge: the balls still to release, by release time, and when the trial ends.
    throws: Vec<Throw>,
    next_throw: usize,
    trial_end: f32,
    /// Curriculum difficulty of the next episodes (see [`Env::set_difficulty`]).
    difficulty: f32,
}

/// Time spent in each part of [`Env::step`] while profiling is on (see [`Env::set_profiling`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Profile {
    /// Decisions profiled.
    pub steps: u64,
    /// Obstacle motion, ns.
    pub motion_ns: u64,
    /// Drone dynamics, ns.
    pub dynamics_ns: u64,
    /// Collision and goal checks, ns.
    pub collision_ns: u64,
    /// Lidar sub-scan, ns.
    pub lidar_ns: u64,
    /// Encoder, ns.
    pub encoder_ns: u64,
    /// Reward, ns.
    pub reward_ns: u64,
    /// Episode resets, ns (counted by the caller that resets).
    pub reset_ns: u64,
}

fn lap(profile: &mut Option<Profile>, t: &mut Option<std::time::Instant>, f: impl FnOnce(&mut Profile) -> &mut u64) {
    if let (Some(p), Some(t0)) = (profile.as_mut(), t.as_mut()) {
        let now = std::time::Instant::now();
        *f(p) += now.duration_since(*t0).as_nanos() as u64;
        *t0 = now;
    }
}

impl Env {
    /// An environment on `scenario`, reset to the episode of `seed`.
    pub fn new(cfg: Arc<SimConfig>, scenario: Scenario, seed: u64) -> Result<Self, SimError> {
        cfg.validate()?;
        let encoder = ObstacleEncoder::new(cfg.encoder.clone()).map_err(SimError::Encoder)?;
        let lidar = Lidar::new(&cfg.lidar, cfg.lidar.pattern, cfg.timing.control_hz, cfg.encoder.sectors);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layout = scenario::generate(scenario, &cfg, &mut rng)?;
        let drone = Quadrotor::new([0.0; 3], 0.0, QuadParams { lag: 0.1, drag: 0.0, tilt_max: 0.6, latency_ticks: 0 });
        let mut env = Self {
            cfg,
            scenario,
            rng,
            seed,
            world: layout.world,
            motion: layout.motion,
            drone,
            lidar,
            encoder,
            noise: 0.0,
            points: Vec::new(),
            start: layout.start,
            goal: layout.goal,
            cmd_prev: [0.0; 2],
            goal_prev: 0.0,
            steps: 0,
            time: 0.0,
            path: 0.0,
            reached_at: None,
            first_reach: None,
            hold: 0.0,
            min_clearance: f32::INFINITY,
            hit: None,
            impact: None,
            episode_return: 0.0,
            dyn_views: Vec::new(),
            finished: false,
            profile: None,
            throws: layout.throws,
            next_throw: 0,
            trial_end: f32::INFINITY,
            difficulty: 1.0,
        };
        env.begin_episode();
        Ok(env)
    }

    /// Sets the curriculum difficulty in [0, 1] of the episodes that [`Env::reset`] starts from
    /// now on (the `mix` scenario's wandering worlds, [`crate::config::MixConfig::at`]); a new env
    /// starts at 1, the worlds as configured. Same seed and difficulty, same episode.
    pub fn set_difficulty(&mut self, difficulty: f32) {
        self.difficulty = if difficulty.is_nan() { 1.0 } else { difficulty.clamp(0.0, 1.0) };
    }

    /// The curriculum difficulty of the next episodes.
    pub fn difficulty(&self) -> f32 {
        self.difficulty
    }

    /// Starts the episode of `seed` (same seed, same episode).
    pub fn reset(&mut self, seed: u64) -> Result<(), SimError> {
        let t0 = self.profile.is_some().then(std::time::Instant::now);
        self.seed = seed;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let layout = scenario::generate_at(self.scenario, &self.cfg, self.difficulty, &mut self.rng)?;
        self.world = layout.world;
        self.motion = layout.motion;
        self.start = layout.start;
        self.goal = layout.goal;
        self.throws = layout.throws;
        self.begin_episode();
        if let (Some(p), Some(t0)) = (self.profile.as_mut(), t0) {
            p.reset_ns += t0.elapsed().as_nanos() as u64;
        }
        Ok(())
    }

    fn begin_episode(&mut self) {
        let r = &self.cfg.randomization;
        let draw = |rng: &mut ChaCha8Rng, v: [f32; 2]| if v[1] > v[0] { rng.random_range(v[0]..v[1]) } else { v[0] };
        let params = QuadParams {
            lag: draw(&mut self.rng, r.lag_s),
            drag: draw(&mut self.rng, r.drag),
            tilt_max: self.cfg.drone.tilt_max_deg.to_radians(),
            latency_ticks: self.rng.random_range(r.latency_ticks[0]..=r.latency_ticks[1]),
        };
        self.noise = draw(&mut self.rng, r.range_noise_m);
        let yaw = self.rng.random_range(0.0..std::f32::consts::TAU);
        let phase = self.rng.random::<u32>() as u64;
        self.drone = Quadrotor::new([self.start[0], self.start[1], self.cfg.drone.altitude], yaw, params);
        self.lidar.reset(phase);
        self.encoder.reset();
        self.cmd_prev = [0.0; 2];
        self.goal_prev = self.goal_distance();
        self.steps = 0;
        self.time = 0.0;
        self.path = 0.0;
        self.reached_at = None;
        self.first_reach = None;
        self.hold = 0.0;
        self.min_clearance = f32::INFINITY;
        self.hit = None;
        self.impact = None;
        self.episode_return = 0.0;
        self.finished = false;
        self.next_throw = 0;
        self.trial_end = f32::INFINITY;
        self.sense();
    }

    fn goal_distance(&self) -> f32 {
        let p = self.drone.pos;
        ((self.goal[0] - p[0]).powi(2) + (self.goal[1] - p[1]).powi(2)).sqrt()
    }

    /// Ball dodge: releases the balls whose time has come, aimed at where the drone is going.
    fn release_due_throws(&mut self) {
        while let Some(t) = self.throws.get(self.next_throw).copied() {
            if self.time + 1e-6 < t.at_s {
                break;
            }
            let d = &self.drone;
            let (pos, vel) = t.release([d.pos[0], d.pos[1]], [d.vel[0], d.vel[1]], self.goal);
            self.world.add_dynamic(pos, d.pos[2], vel, t.radius);
            self.world.sync_colliders();
            self.next_throw += 1;
            let end = self.time + t.flight_s() + scenario::DODGE_PASS_S;
            self.trial_end = if self.trial_end.is_finite() { self.trial_end.max(end) } else { end };
        }
    }

    /// Distance from the drone's surface to the nearest obstacle surface (static or dynamic, in
    /// the flight band) now, metres; negative when they overlap.
    pub fn clearance(&self) -> f32 {
        let p = [self.drone.pos[0], self.drone.pos[1]];
        let z = self.drone.pos[2];
        let mut c = self.world.static_distance(p);
        for i in 0..self.world.dynamics.len() {
            c = c.min(self.world.dynamic_distance(i, p, z));
        }
        c - self.cfg.drone.radius
    }

    fn sense(&mut self) {
        let mut t = self.profile.is_some().then(std::time::Instant::now);
        if self.lidar.pattern() == LidarPattern::Mid360 {
            self.world.sync_colliders();
        }
        let att = self.drone.attitude();
        self.lidar.scan(&self.world, self.drone.pos, &att, self.noise, &mut self.rng, &mut self.points);
        lap(&mut self.profile, &mut t, |p| &mut p.lidar_ns);
        let pos = Vector3::new(self.drone.pos[0], self.drone.pos[1], self.drone.pos[2]);
        self.encoder.push(&self.points, &att, &pos);
        lap(&mut self.profile, &mut t, |p| &mut p.encoder_ns);
    }

    /// Takes a sub-scan of the current state with another lidar (fidelity measurements).
    pub fn scan_with<R: Rng>(&mut self, lidar: &mut Lidar, rng: &mut R, out: &mut Vec<[f32; 3]>) {
        self.world.sync_colliders();
        let att = self.drone.attitude();
        lidar.scan(&self.world, self.drone.pos, &att, self.noise, rng, out);
    }

    /// Turns per-part timing of [`Env::step`] on (zeroed) or off.
    pub fn set_profiling(&mut self, on: bool) {
        self.profile = on.then(Profile::default);
    }

    /// Per-part timing collected since profiling was turned on.
    pub fn profile(&self) -> Option<Profile> {
        self.profile
    }

    /// Applies `action` (network output, clipped to [-1, 1] per axis) for one decision.
    pub fn step(&mut self, action: [f32; 2]) -> StepInfo {
        let a_max = self.cfg.drone.a_max;
        let clip = |x: f32| if x.is_finite() { x.clamp(-1.0, 1.0) } else { 0.0 };
        let cmd = [clip(action[0]) * a_max, clip(action[1]) * a_max];
        let cmd = dynav_proto::governor::govern_speed(
            cmd,
            [self.drone.vel[0], self.drone.vel[1]],
            self.cfg.drone.speed_limit,
            1.0 / self.cfg.timing.control_hz,
            a_max,
        );
        let dt = 1.0 / self.cfg.timing.physics_hz;
        let mut collided = false;
        let mut succeeded = false;
        let mut t = self.profile.is_some().then(std::time::Instant::now);
        for _ in 0..self.cfg.substeps() {
            let before = self.drone.pos;
            self.drone.step(cmd, dt);
            lap(&mut self.profile, &mut t, |p| &mut p.dynamics_ns);
            let drone_xy = [self.drone.pos[0], self.drone.pos[1]];
            scenario::advance_dynamics(&mut self.world, &self.motion, dt, drone_xy, &mut self.rng);
            lap(&mut self.profile, &mut t, |p| &mut p.motion_ns);
            self.time += dt;
            self.release_due_throws();
            self.path += ((self.drone.pos[0] - before[0]).powi(2) + (self.drone.pos[1] - before[1]).powi(2)).sqrt();
            let clearance = self.clearance();
            self.min_clearance = self.min_clearance.min(clearance.max(0.0));
            if clearance <= 0.0 {
                collided = true;
                let (p, z) = ([self.drone.pos[0], self.drone.pos[1]], self.drone.pos[2]);
                let hit = self.world.nearest_surface(p, z);
                self.hit = Some(hit);
                if hit == Surface::Dynamic {
                    self.impact = Impact::nearest(&self.world, p, z, [self.drone.vel[0], self.drone.vel[1]]);
                }
                break;
            }
            if let Scenario::Dodge(_) = self.scenario {
                // A dodge trial succeeds when its balls have passed without a hit; reaching the
                // goal (where a hovering drone starts) ends nothing.
                if self.next_throw == self.throws.len() && self.time >= self.trial_end {
                    succeeded = true;
                    break;
                }
            } else if self.goal_distance() <= self.cfg.goal.reach_radius {
                if self.reached_at.is_none() {
                    self.reached_at = Some((self.time, self.path));
                }
                if self.first_reach.is_none() {
                    self.first_reach = Some((self.time, self.drone.vel[0].hypot(self.drone.vel[1])));
                }
                self.hold += dt;
                if self.hold + 1e-6 >= self.cfg.goal.hold_s {
                    succeeded = true;
                    break;
                }
            } else {
                self.reached_at = None;
                self.hold = 0.0;
            }
            lap(&mut self.profile, &mut t, |p| &mut p.collision_ns);
        }
        lap(&mut self.profile, &mut t, |p| &mut p.collision_ns);
        self.steps += 1;
        if !collided {
            self.sense();
        }
        let mut t = self.profile.is_some().then(std::time::Instant::now);
        let p = [self.drone.pos[0], self.drone.pos[1]];
        let z = self.drone.pos[2];
        self.dyn_views.clear();
        for (i, o) in self.world.dynamics.iter().enumerate() {
            self.dyn_views.push(DynamicView {
                distance: self.world.dynamic_distance(i, p, z),
                to_drone: [p[0] - o.pos[0], p[1] - o.pos[1]],
                velocity: o.vel,
            });
        }
        let g = self.goal_distance();
        let terms = reward::compute(
            &self.cfg.reward,
            &RewardInput {
                velocity: [self.drone.vel[0], self.drone.vel[1]],
                accel: cmd,
                accel_prev: self.cmd_prev,
                a_max,
                goal_distance: g,
                goal_distance_prev: self.goal_prev,
                static_distance: self.world.static_distance(p),
                dynamics: &self.dyn_views,
                collided,
                succeeded,
            },
        );
        self.cmd_prev = cmd;
        self.goal_prev = g;
        self.episode_return += terms.total;
        let truncated = !collided && !succeeded && self.steps >= self.cfg.max_steps();
        let terminated = collided || succeeded;
        let metrics = (terminated || truncated).then(|| {
            self.finished = true;
            let outcome = if succeeded {
                Outcome::Success
            } else if collided {
                Outcome::Collision
            } else {
                Outcome::Timeout
            };
            let (time_s, path_length) = match (outcome, self.reached_at) {
                (Outcome::Success, Some(r)) => r,
                _ => (self.time, self.path),
            };
            let straight = ((self.goal[0] - self.start[0]).powi(2) + (self.goal[1] - self.start[1]).powi(2)).sqrt();
            EpisodeMetrics {
                scenario: self.scenario,
                seed: self.seed,
                outcome,
                steps: self.steps,
                time_s,
                path_length,
                average_speed: if time_s > 0.0 { path_length / time_s } else { 0.0 },
                straight_distance: straight,
                path_ratio: if straight > 0.0 { 10.0 * path_length / straight } else { 0.0 },
                min_clearance: self.min_clearance,
                hit: if outcome == Outcome::Collision { self.hit } else { None },
                impact: if outcome == Outcome::Collision { self.impact } else { None },
                episode_return: self.episode_return,
                first_reach: self.first_reach.map(|(at, speed)| GoalReach {
                    time_s: at,
                    speed,
                    until_end_s: self.time - at,
                }),
            }
        });
        lap(&mut self.profile, &mut t, |p| &mut p.reward_ns);
        if let Some(p) = self.profile.as_mut() {
            p.steps += 1;
        }
        StepInfo { reward: terms.total, terms, terminated, truncated, metrics }
    }

    /// Writes the observation: the map (`sectors x history`), the state
    /// `[v_x, v_y, a_prev_x, a_prev_y]` (m/s, m/s^2, in H) and the command `goal - position` (m, H).
    pub fn observe(&self, map: &mut [f32], state: &mut [f32], command: &mut [f32]) {
        map.copy_from_slice(self.encoder.map());
        state.copy_from_slice(&[self.drone.vel[0], self.drone.vel[1], self.cmd_prev[0], self.cmd_prev[1]]);
        command.copy_from_slice(&[self.goal[0] - self.drone.pos[0], self.goal[1] - self.drone.pos[1]]);
    }

    /// Writes the privileged observation of the current step (what the simulator knows about
    /// the nearest obstacles and walls; layout in [`crate::privileged`]) into `out`
    /// (`PRIVILEGED_LEN` values). For an asymmetric critic; never an input of the actor.
    pub fn privileged(&self, out: &mut [f32]) {
        crate::privileged::write(&self.world, self.drone.pos, self.drone.vel, out);
    }

    /// The map of the last decision.
    pub fn map(&self) -> &[f32] {
        self.encoder.map()
    }

    /// The last lidar sub-scan, body frame.
    pub fn points(&self) -> &[[f32; 3]] {
        &self.points
    }

    /// The drone.
    /// The acceleration command the last step applied (m/s^2, H): the action clipped to
    /// `a_max` per axis and governed (`[drone] speed_limit`); zero after a reset.
    pub fn applied_command(&self) -> [f32; 2] {
        self.cmd_prev
    }

    pub fn drone(&self) -> &Quadrotor {
        &self.drone
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Goal position.
    pub fn goal(&self) -> [f32; 2] {
        self.goal
    }

    /// Start position.
    pub fn start(&self) -> [f32; 2] {
        self.start
    }

    /// Seed of the current episode.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Scenario.
    pub fn scenario(&self) -> Scenario {
        self.scenario
    }

    /// Decisions taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Simulated time in this episode, seconds.
    pub fn time(&self) -> f32 {
        self.time
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Whether the episode has ended (call [`Env::reset`]).
    pub fn finished(&self) -> bool {
        self.finished
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::controller::GoalSeeker;

    fn run(seed: u64, pattern: LidarPattern) -> (Vec<u32>, EpisodeMetrics, Vec<f32>) {
        let mut cfg = SimConfig::default();
        cfg.lidar.pattern = pattern;
        let mut env = Env::new(Arc::new(cfg), Scenario::Benchmark(3), seed).unwrap();
        let ctl = GoalSeeker::default();
        let mut trace = Vec::new();
        let (mut map, mut state, mut cmd) = (vec![0.0; 1296], [0.0; 4], [0.0; 2]);
        loop {
            env.observe(&mut map, &mut state, &mut cmd);
            let a = ctl.act(&state, &cmd, env.config().drone.a_max);
            let info = env.step(a);
            trace.push(info.reward.to_bits());
            trace.extend(env.drone().pos.iter().map(|v| v.to_bits()));
            trace.extend(env.map().iter().step_by(37).map(|v| v.to_bits()));
            if let Some(m) = info.metrics {
                return (trace, m, env.map().to_vec());
            }
        }
    }

    #[test]
    fn same_seed_same_episode_bit_for_bit() {
        for pattern in [LidarPattern::Training, LidarPattern::Mid360] {
            let (a, ma, map_a) = run(42, pattern);
            let (b, mb, map_b) = run(42, pattern);
            assert_eq!(a, b);
            assert_eq!(ma, mb);
            assert_eq!(
                map_a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                map_b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            let (c, _, _) = run(43, pattern);
            assert_ne!(a, c, "a different seed gives a different episode");
        }
    }

    #[test]
    fn metrics_follow_the_paper_definitions() {
        let cfg = Arc::new(SimConfig::default());
        // Scenario 4 has no static obstacles; find an episode the goal seeker finishes.
        let ctl = GoalSeeker::default();
        let mut found = false;
        for seed in 0..20 {
            let mut env = Env::new(cfg.clone(), Scenario::Benchmark(4), seed).unwrap();
            let (mut map, mut state, mut cmd) = (vec![0.0; 1296], [0.0; 4], [0.0; 2]);
            let m = loop {
                env.observe(&mut map, &mut state, &mut cmd);
                let info = env.step(ctl.act(&state, &cmd, 6.0));
                if let Some(m) = info.metrics {
                    break m;
                }
            };
            if m.outcome == Outcome::Success {
                assert!((m.path_ratio - 10.0 * m.path_length / m.straight_distance).abs() < 1e-4);
                assert!(m.path_ratio >= 10.0 - 0.5, "path at least (almost) the straight line: {}", m.path_ratio);
                assert!((m.average_speed - m.path_length / m.time_s).abs() < 1e-4);
                assert!(m.min_clearance > 0.0);
                found = true;
                break;
            }
            assert!(m.outcome == Outcome::Collision || m.steps == 800);
        }
        assert!(found, "the goal seeker reaches some goals in scenario 4");
    }

    #[test]
    fn the_speed_governor_holds_full_throttle_to_the_limit() {
        // Full throttle east in an empty arena: without the governor the drone passes 4 m/s
        // within 2 s; with a 2 m/s limit it stays near 2 m/s (the tracking lag overshoots a little).
        let mut empty = SimConfig::default();
        empty.arena.dynamic_count = 0;
        empty.arena.static_count = [0, 0];
        let top = |limit: f32| {
            let mut cfg = empty.clone();
            cfg.drone.speed_limit = limit;
            let mut env = Env::new(Arc::new(cfg), Scenario::Training, 1).unwrap();
            let mut fastest = 0.0f32;
            for _ in 0..40 {
                let info = env.step([1.0, 0.0]);
                fastest = fastest.max(env.drone.vel[0].hypot(env.drone.vel[1]));
                if info.metrics.is_some() {
                    break;
                }
            }
            fastest
        };
        let (free, governed) = (top(0.0), top(2.0));
        assert!(free > 4.0, "{free}");
        assert!(governed > 1.8 && governed < 2.3, "{governed}");
    }

    #[test]
    fn a_goal_reached_but_not_held_is_a_timeout_that_says_so() {
        // The goal seeker flies to the goal and hovers there in an empty arena; with a hold
        // longer than the episode it can never succeed, so the episode ends as a timeout that
        // reached the goal. With the default hold the same episode succeeds.
        let mut empty = SimConfig::default();
        empty.arena.dynamic_count = 0;
        empty.arena.static_count = [0, 0];
        let run = |cfg: SimConfig, seed: u64| {
            let mut env = Env::new(Arc::new(cfg), Scenario::Training, seed).unwrap();
            let ctl = GoalSeeker::default();
            let (mut map, mut state, mut cmd) = (vec![0.0; 1296], [0.0; 4], [0.0; 2]);
            loop {
                env.observe(&mut map, &mut state, &mut cmd);
                if let Some(m) = env.step(ctl.act(&state, &cmd, 6.0)).metrics {
                    break m;
                }
            }
        };
        let mut unholdable = empty.clone();
        unholdable.goal.hold_s = 1000.0;
        let seed = (0..20).find(|&s| run(empty.clone(), s).outcome == Outcome::Success).expect("a success");
        let success = run(empty.clone(), seed);
        let reach = success.first_reach.expect("reached");
        // A success holds the goal `hold_s` from the entry (one physics step of slack), and the
        // seeker arrives flying.
        assert!((reach.until_end_s - empty.goal.hold_s).abs() < 0.02, "{reach:?}");
        assert!(reach.speed > 0.5 && reach.time_s > 0.0 && reach.time_s <= success.time_s + 1e-3, "{reach:?}");
        let timeout = run(unholdable, seed);
        assert_eq!((timeout.outcome, timeout.reached_goal()), (Outcome::Timeout, true));
        // The same flight, so the same entry; the timeout then hovers to the step limit.
        let t_reach = timeout.first_reach.expect("reached");
        assert_eq!((t_reach.time_s, t_reach.speed), (reach.time_s, reach.speed));
        // It hovered there to the step limit (within a decision: the clock sums f32 ticks).
        let episode_s = SimConfig::default().timing.episode_time_s;
        assert!((t_reach.time_s + t_reach.until_end_s - episode_s).abs() < 0.05, "{t_reach:?}");
        // A crash on the way never reached it.
        let mut env = Env::new(Arc::new(SimConfig::default()), Scenario::Training, 3).unwrap();
        let m = loop {
            if let Some(m) = env.step([1.0, 0.0]).metrics {
                break m;
            }
        };
        assert_eq!(m.outcome, Outcome::Collision);
        assert!(!m.reached_goal());
        // The aggregate counts each kind: one timeout and one collision after reaching, of three.
        let hit_there = EpisodeMetrics { outcome: Outcome::Collision, hit: Some(Surface::Dynamic), ..timeout.clone() };
        let a = crate::service::aggregate([&timeout, &m, &hit_there]);
        assert_eq!((a.timeout_rate, a.collision_rate), (1.0 / 3.0, 2.0 / 3.0));
        assert_eq!((a.timeout_after_reaching_rate, a.collision_after_reaching_rate), (1.0 / 3.0, 1.0 / 3.0));
        // Arrival speed and survival near the goal of the collision after reaching, and of the
        // successes (none here).
        let hit_reach = hit_there.first_reach.expect("reached");
        assert_eq!(
            (a.reach_speed_collided, a.reach_to_collision_s),
            (Some(hit_reach.speed as f64), Some(hit_reach.until_end_s as f64))
        );
        assert_eq!((a.reach_speed_success, a.reach_to_success_s), (None, None));
        let b = crate::service::aggregate([&success, &hit_there]);
        assert_eq!(
            (b.reach_speed_success, b.reach_to_success_s),
            (Some(reach.speed as f64), Some(reach.until_end_s as f64))
        );
        // A success without a goal entry (a ball-dodge trial) leaves the successes' figures out.
        let dodged = EpisodeMetrics { first_reach: None, ..success.clone() };
        assert_eq!(crate::service::aggregate([&dodged]).reach_speed_success, None);
    }

    #[test]
    fn collision_ends_the_episode_with_the_penalty() {
        let cfg = Arc::new(SimConfig::default());
        let mut env = Env::new(cfg, Scenario::Training, 3).unwrap();
        // Fly flat out east until something is hit (the wall at the latest).
        let info = loop {
            let info = env.step([1.0, 0.0]);
            if info.done() {
                break info;
            }
        };
        let m = info.metrics.unwrap();
        assert_eq!(m.outcome, Outcome::Collision);
        assert!(info.terminated && !info.truncated);
        assert!(info.reward < -5.0);
        assert!(env.finished());
        assert!(m.hit.is_some());
    }

    #[test]
    fn a_collision_says_what_was_hit() {
        // Scenario 4 has no static obstacles: flat out in one direction ends on a dynamic
        // obstacle or the wall, never on a static one. Scenario 3 (30 statics) hits statics.
        let cfg = Arc::new(SimConfig::default());
        let mut seen = std::collections::HashSet::new();
        for (scenario, seed) in (0..12).map(|k| (Scenario::Benchmark(if k < 6 { 4 } else { 3 }), 40 + k)) {
            let mut env = Env::new(cfg.clone(), scenario, seed).unwrap();
            let a = if seed % 2 == 0 { [1.0, 0.3] } else { [-0.4, -1.0] };
            let m = loop {
                if let Some(m) = env.step(a).metrics {
                    break m;
                }
            };
            assert_eq!(m.outcome, Outcome::Collision, "{scenario} seed {seed}");
            let hit = m.hit.unwrap();
            if scenario == Scenario::Benchmark(4) {
                assert_ne!(hit, Surface::Static, "seed {seed}");
            }
            seen.insert((scenario == Scenario::Benchmark(3), hit));
        }
        assert!(seen.contains(&(true, Surface::Static)), "{seen:?}");
        // And an episode that does not collide names nothing.
        let mut short = SimConfig::default();
        short.timing.episode_time_s = 0.5;
        let mut env = Env::new(Arc::new(short), Scenario::Benchmark(4), 1).unwrap();
        let m = loop {
            if let Some(m) = env.step([0.0, 0.0]).metrics {
                break m;
            }
        };
        assert_eq!((m.outcome, m.hit), (Outcome::Timeout, None));
    }

    #[test]
    fn timeout_is_a_truncation() {
        let mut cfg = SimConfig::default();
        cfg.timing.episode_time_s = 1.0;
        let mut env = Env::new(Arc::new(cfg), Scenario::Benchmark(4), 1).unwrap();
        let mut last = None;
        for _ in 0..20 {
            last = Some(env.step([0.0, 0.0]));
        }
        let info = last.unwrap();
        assert!(info.truncated && !info.terminated);
        assert_eq!(info.metrics.unwrap().outcome, Outcome::Timeout);
    }

    #[test]
    fn observation_is_in_the_horizontal_frame() {
        let cfg = Arc::new(SimConfig::default());
        let mut env = Env::new(cfg, Scenario::Benchmark(1), 5).unwrap();
        env.step([0.5, -0.25]);
        let (mut map, mut state, mut cmd) = (vec![0.0; 1296], [0.0; 4], [0.0; 2]);
        env.observe(&mut map, &mut state, &mut cmd);
        assert_eq!(&state[2..], &[3.0, -1.5]);
        let d = env.drone();
        assert_eq!(cmd, [env.goal()[0] - d.pos[0], env.goal()[1] - d.pos[1]]);
        assert!(map.iter().any(|&v| v < 1.0), "the walls or obstacles show up within 10 m");
        assert!(map.iter().all(|&v| (0.0..=1.0).contains(&v)));
    }

    /// Ball dodge: a drone that holds still is hit by every throw (the aim error is smaller than
    /// any ball's radius plus the drone's); one that steps aside when a ball comes dodges it and
    /// the trial ends a moment after the ball's flight time, as a success.
    #[test]
    fn in_a_dodge_trial_a_still_drone_is_hit_and_one_that_steps_aside_is_not() {
        use crate::scenario::Dodge;
        let cfg = Arc::new(SimConfig::default());
        let sc = Scenario::Dodge(Dodge { speed: 4, flying: false });
        let (mut hit, mut dodged) = (0, 0);
        for seed in 0..20u64 {
            let mut still = Env::new(cfg.clone(), sc, seed).unwrap();
            let m = loop {
                if let Some(m) = still.step([0.0, 0.0]).metrics {
                    break m;
                }
            };
            assert_eq!((m.outcome, m.hit), (Outcome::Collision, Some(Surface::Dynamic)), "seed {seed}");
            // The ball closed the gap, and the drone that held still was hovering.
            let i = m.impact.unwrap();
            assert_eq!(i.side(), crate::impact::ImpactSide::Hovering, "seed {seed}: {i:?}");
            assert!(i.obstacle_approach() > 1.0 && !i.closed_by_drone(), "seed {seed}: {i:?}");
            hit += 1;

            let mut evader = Env::new(cfg.clone(), sc, seed).unwrap();
            let m = loop {
                // Full acceleration across the path of a ball that still comes and would pass
                // within 0.8 m; else brake.
                let (d, v) = (evader.drone().pos, evader.drone().vel);
                let coming = evader.world().dynamics.iter().find_map(|b| {
                    let (rx, ry) = (d[0] - b.pos[0], d[1] - b.pos[1]);
                    let n = b.vel[0].hypot(b.vel[1]).max(1e-6);
                    let (ux, uy) = (b.vel[0] / n, b.vel[1] / n);
                    let lateral = rx * uy - ry * ux;
                    (rx * ux + ry * uy > 0.0 && lateral.abs() < 0.8).then_some((lateral, ux, uy))
                });
                let action = match coming {
                    Some((lateral, ux, uy)) => {
                        let side = if lateral >= 0.0 { 1.0 } else { -1.0 };
                        [side * uy, -side * ux]
                    }
                    None => [(-v[0]).clamp(-1.0, 1.0), (-v[1]).clamp(-1.0, 1.0)],
                };
                if let Some(m) = evader.step(action).metrics {
                    break m;
                }
            };
            if m.outcome == Outcome::Success {
                dodged += 1;
                let last = evader.throws.iter().map(|t| t.at_s + t.flight_s()).fold(0.0f32, f32::max);
                assert!((m.time_s - (last + crate::scenario::DODGE_PASS_S)).abs() < 0.06, "seed {seed}: {}", m.time_s);
            }
        }
        assert_eq!(hit, 20);
        assert!(dodged >= 15, "the evader dodged {dodged} of 20");
    }
}
