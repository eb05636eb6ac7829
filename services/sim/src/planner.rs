//! Hand-written pilots, the baselines of `dynav eval --planner` and candidate teachers:
//!
//! * [`Pilot::Hover`]: zero acceleration, the floor.
//! * [`Pilot::Straight`]: the [`GoalSeeker`], straight at the goal, blind to obstacles.
//! * [`Pilot::Sensor`]: a [`SensorPlanner`], a velocity-obstacle planner on the observation a
//!   learned policy gets (the map, the state and the command, in frame H), nothing else.
//! * [`Pilot::Privileged`]: a [`PrivilegedPlanner`], a sampling planner on the simulator's true
//!   world (every obstacle's shape, position, velocity and turn rate): the ceiling.
//! * [`Pilot::Fapp`]: a [`FappPlanner`], the same sampling on obstacles estimated from the lidar
//!   point cloud (clusters tracked by Kalman filters), like FAPP.
//!
//! Every pilot but the FAPP-like one is a pure function of the current state (the observation,
//! or for the privileged one the world), so it can label any state (DAgger); the FAPP-like one
//! carries its tracks from decision to decision. Every evaluation is as reproducible as the
//! simulator.

use crate::config::SimConfig;
use crate::controller::{track_velocity, GoalSeeker};
use crate::env::Env;
use crate::tracker::{cluster_labels, Track, Tracker};
use std::fmt;
use std::str::FromStr;

/// A sensor-only velocity-obstacle planner on the obstacle map.
///
/// Each sector's newest range (column 0) is an obstacle point at the sector's edges and centre.
/// Its radial speed is the range rate from column 0 to column `rate_lag`, corrected for the
/// drone's own motion (the map is ENU-aligned and not motion-compensated, so a static obstacle's
/// range changes by `-v . u_s`). A point that recedes is taken as static. Candidate velocities
/// (`headings` directions x `speeds`, plus a stop) are scored on the closest approach to every
/// point over `horizon_s`, in closed form for constant velocities. The drone's lag is modelled
/// by starting the straight path `lag_s * (v - u)` away. The cost has four terms: a collision
/// term (closest approach under `collision_m`, larger the sooner it happens), a clearance term
/// (squared shortfall under `clearance_m`), progress towards the goal, and a small heading-change
/// term. Progress counts only up to the speed from which the drone can still stop at the goal
/// (`braking`), and speed above it costs `w_overspeed`. The best candidate is tracked with
/// gain `gain`.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorPlanner {
    /// Number of map sectors (rows).
    pub sectors: usize,
    /// Map columns (history length).
    pub history: usize,
    /// Range of a map value of 1, metres.
    pub d_max: f32,
    /// Seconds between two map columns (the decision period).
    pub dt: f32,
    /// Columns between the two ranges of a range rate.
    pub rate_lag: usize,
    /// Candidate headings over the full circle.
    pub headings: usize,
    /// Candidate speeds, m/s.
    pub speeds: Vec<f32>,
    /// Look-ahead, seconds.
    pub horizon_s: f32,
    /// Closest approach that counts as a collision, metres (drone radius plus margin).
    pub collision_m: f32,
    /// Closest approach under which the clearance term grows, metres.
    pub clearance_m: f32,
    /// Velocity-tracking lag assumed for the path's start, seconds.
    pub lag_s: f32,
    /// Velocity-error gain, 1/s.
    pub gain: f32,
    /// Deceleration planned for stopping at the goal, m/s^2.
    pub braking: f32,
    /// Weight of the collision term.
    pub w_collision: f32,
    /// Weight of the clearance term.
    pub w_clearance: f32,
    /// Weight of the heading change from the current velocity (per radian).
    pub w_turn: f32,
    /// Cost per m/s above the speed that can still stop at the goal.
    pub w_overspeed: f32,
}

/// The tuning of `dynav eval --planner sensor`, chosen on the seeds from 5000 (100 episodes per
/// scenario) and confirmed on the seeds from 6000 (200), never the benchmark's: a 0.8 s look-ahead
/// (2 s saw every wandering obstacle's straight extrapolation as a threat and made it crawl),
/// 0.8 m clearance, a 0.05 s lag and gain 4 (it tracks its choice harder), the range rate over 2
/// columns. Sum of success over s1..s5 on the seeds from 5000: 304 against 163 for the first
/// tuning (2 s, 1.2 m, 0.25 s, gain 2.5, 3 columns); see models/experiments/README.md.
impl Default for SensorPlanner {
    fn default() -> Self {
        Self {
            sectors: 36,
            history: 36,
            d_max: 10.0,
            dt: 0.05,
            rate_lag: 2,
            headings: 48,
            speeds: vec![1.0, 2.0, 3.0, 4.0],
            horizon_s: 0.8,
            collision_m: 0.45,
            clearance_m: 0.8,
            lag_s: 0.05,
            gain: 4.0,
            braking: 2.0,
            w_collision: 40.0,
            w_clearance: 6.0,
            w_turn: 0.3,
            w_overspeed: 1.5,
        }
    }
}

/// One obstacle point of the map: position and velocity in H, metres and m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Point {
    p: [f32; 2],
    w: [f32; 2],
}

impl SensorPlanner {
    /// This planner, tuning kept, with `sim`'s encoder geometry and decision rate.
    pub fn fitted_to(self, sim: &SimConfig) -> Self {
        Self {
            sectors: sim.encoder.sectors,
            history: sim.encoder.history,
            d_max: sim.encoder.d_max,
            dt: 1.0 / sim.timing.control_hz,
            ..self
        }
    }

    fn points(&self, map: &[f32], v: [f32; 2]) -> Vec<Point> {
        let n = self.sectors;
        let width = std::f32::consts::TAU / n as f32;
        let mut out = Vec::new();
        for s in 0..n {
            let row = &map[s * self.history..(s + 1) * self.history];
            let now = row[0];
            if now >= 1.0 {
                continue;
            }
            let range = now * self.d_max;
            let centre = (s as f32 + 0.5) * width;
            let u = [centre.cos(), centre.sin()];
            let lag = self.rate_lag.min(self.history - 1);
            let before = row[lag];
            // Radial speed of the obstacle itself: range rate plus the drone's own closing speed.
            let mut radial = 0.0;
            if lag > 0 && before < 1.0 {
                let rate = (range - before * self.d_max) / (lag as f32 * self.dt);
                let own = rate + (v[0] * u[0] + v[1] * u[1]);
                if own < 0.0 && own > -8.0 {
                    radial = own;
                }
            }
            for a in [centre - 0.4 * width, centre, centre + 0.4 * width] {
                let (c, si) = (a.cos(), a.sin());
                out.push(Point { p: [range * c, range * si], w: [radial * u[0], radial * u[1]] });
            }
        }
        out
    }

    /// Cost of flying at `u` among `points` (lower is better), without the goal term.
    fn hazard(&self, u: [f32; 2], v: [f32; 2], points: &[Point]) -> f32 {
        let start = [self.lag_s * (v[0] - u[0]), self.lag_s * (v[1] - u[1])];
        let mut cost = 0.0;
        for pt in points {
            // Relative position and velocity of the point seen from the drone's path.
            let r = [pt.p[0] - start[0], pt.p[1] - start[1]];
            let dv = [pt.w[0] - u[0], pt.w[1] - u[1]];
            let dv2 = dv[0] * dv[0] + dv[1] * dv[1];
            let t = if dv2 > 1e-9 { (-(r[0] * dv[0] + r[1] * dv[1]) / dv2).clamp(0.0, self.horizon_s) } else { 0.0 };
            let c = [r[0] + dv[0] * t, r[1] + dv[1] * t];
            let d = (c[0] * c[0] + c[1] * c[1]).sqrt();
            if d < self.collision_m {
                cost += self.w_collision * (1.0 + (self.horizon_s - t) / self.horizon_s);
            }
            if d < self.clearance_m {
                let short = (self.clearance_m - d) / self.clearance_m;
                cost += self.w_clearance * short * short;
            }
        }
        cost
    }

    /// The velocity the planner chooses, m/s in H.
    pub fn choose(&self, map: &[f32], state: &[f32], command: &[f32]) -> [f32; 2] {
        let v = [state[0], state[1]];
        let goal = GoalTerms::new([command[0], command[1]], self.braking);
        let points = self.points(map, v);
        let vnorm = (v[0] * v[0] + v[1] * v[1]).sqrt();
        // A stop (no heading change), then the goal-seeking candidates.
        let mut best = ([0.0, 0.0], self.hazard([0.0, 0.0], v, &points));
        for (dir, s) in goal.candidates(self.headings, &self.speeds) {
            let u = [dir[0] * s, dir[1] * s];
            let progress = goal.progress(u, s, self.w_overspeed);
            let turn = if vnorm > 0.5 {
                let cos = ((dir[0] * v[0] + dir[1] * v[1]) / vnorm).clamp(-1.0, 1.0);
                cos.acos()
            } else {
                0.0
            };
            let cost = self.hazard(u, v, &points) - progress + self.w_turn * turn;
            if cost < best.1 {
                best = (u, cost);
            }
        }
        best.0
    }

    /// Action in [-1, 1]^2 (acceleration / `a_max`) for one observation.
    pub fn act(&self, map: &[f32], state: &[f32], command: &[f32], a_max: f32) -> [f32; 2] {
        let u = self.choose(map, state, command);
        let a = track_velocity(u, [state[0], state[1]], self.gain, a_max);
        [a[0] / a_max, a[1] / a_max]
    }
}

/// A sampling planner with the simulator's ground truth (the ceiling of the benchmark).
///
/// Candidate velocities (`headings` x `speeds`, a stop, and straight at the goal) are each rolled
/// out for `horizon_s` in steps of `step_s` with the pilot's own tracking law (`gain`, clipped at
/// `a_max`). The dynamic obstacles move with their true velocity and turn rate; the static ones
/// and the walls are exact distance fields. A rollout whose clearance falls to `margin_m` costs
/// `w_collision` (more the sooner); clearance under `clearance_m` costs `w_clearance` (squared
/// shortfall, averaged over the horizon); progress and overspeed are scored as in
/// [`SensorPlanner`].
#[derive(Debug, Clone, PartialEq)]
pub struct PrivilegedPlanner {
    /// Candidate headings over the full circle.
    pub headings: usize,
    /// Candidate speeds, m/s.
    pub speeds: Vec<f32>,
    /// Look-ahead, seconds.
    pub horizon_s: f32,
    /// Rollout step, seconds.
    pub step_s: f32,
    /// Velocity-error gain, 1/s.
    pub gain: f32,
    /// Clearance (beyond the drone's radius) that counts as a collision, metres.
    pub margin_m: f32,
    /// Clearance under which the clearance term grows, metres.
    pub clearance_m: f32,
    /// Deceleration planned for stopping at the goal, m/s^2.
    pub braking: f32,
    /// Weight of the collision term.
    pub w_collision: f32,
    /// Weight of the clearance term.
    pub w_clearance: f32,
    /// Cost per m/s above the speed that can still stop at the goal.
    pub w_overspeed: f32,
    /// Softmin temperature, in cost units: 0 chooses the cheapest candidate; above 0 the chosen
    /// velocity is the average of the candidates weighted by `exp(-(cost - best) / temperature)`
    /// (smooth labels for imitation; the baselines use 0).
    pub temperature: f32,
    /// Cost per m/s of a candidate's distance from the previous decision's velocity (a planner
    /// that keeps state, the FAPP-like one, commits to a side of an obstacle instead of
    /// flipping; 0 in the baselines).
    pub w_commit: f32,
}

impl Default for PrivilegedPlanner {
    fn default() -> Self {
        Self {
            headings: 36,
            speeds: vec![1.0, 2.0, 3.0, 4.0, 5.0],
            horizon_s: 2.0,
            step_s: 0.1,
            gain: 2.5,
            margin_m: 0.1,
            clearance_m: 0.8,
            braking: 2.0,
            w_collision: 40.0,
            w_clearance: 6.0,
            w_overspeed: 1.5,
            temperature: 0.0,
            w_commit: 0.0,
        }
    }
}

impl PrivilegedPlanner {
    /// The velocity the planner chooses for `env`'s drone, m/s in H.
    pub fn choose(&self, env: &Env) -> [f32; 2] {
        let d = env.drone();
        let (p0, v0, z) = ([d.pos[0], d.pos[1]], [d.vel[0], d.vel[1]], d.pos[2]);
        let world = env.world();
        let cfg = env.config();
        let steps = self.steps();
        // The dynamic obstacles' predicted centres, step by step.
        let mut tracks: Vec<Vec<[f32; 2]>> = Vec::with_capacity(world.dynamics.len());
        for o in &world.dynamics {
            let (mut p, mut v) = (o.pos, o.vel);
            let (s, c) = (o.turn_rate * self.step_s).sin_cos();
            tracks.push(
                (0..steps)
                    .map(|_| {
                        v = [c * v[0] - s * v[1], s * v[0] + c * v[1]];
                        p = [p[0] + v[0] * self.step_s, p[1] + v[1] * self.step_s];
                        p
                    })
                    .collect(),
            );
        }
        let target = env.goal();
        let clearance = |p: [f32; 2], k: usize| {
            let mut clear = world.static_distance(p);
            for (o, track) in world.dynamics.iter().zip(&tracks) {
                let q = track[k];
                let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], z - o.z);
                clear = clear.min((dx * dx + dy * dy + dz * dz).sqrt() - o.radius);
            }
            clear
        };
        let goal = [target[0] - p0[0], target[1] - p0[1]];
        self.sample(p0, v0, goal, cfg.drone.radius, cfg.drone.a_max, None, clearance)
    }

    /// Rollout steps over the horizon.
    fn steps(&self) -> usize {
        (self.horizon_s / self.step_s).round().max(1.0) as usize
    }

    /// The sampling itself, on any obstacle model: `clearance(p, k)` is the distance from `p`
    /// to the nearest obstacle surface at rollout step `k` (0-based, time `(k + 1) step_s`).
    /// `goal` is relative to `p0`; `prev` is the previous decision's velocity, for
    /// [`Self::w_commit`].
    #[allow(clippy::too_many_arguments)]
    fn sample(
        &self,
        p0: [f32; 2],
        v0: [f32; 2],
        goal: [f32; 2],
        radius: f32,
        a_max: f32,
        prev: Option<[f32; 2]>,
        clearance: impl Fn([f32; 2], usize) -> f32,
    ) -> [f32; 2] {
        let steps = self.steps();
        let goal = GoalTerms::new(goal, self.braking);
        let rollout = |u: [f32; 2]| -> f32 {
            let (mut p, mut v) = (p0, v0);
            let mut cost = 0.0;
            for (k, t) in (1..=steps).map(|k| (k, k as f32 * self.step_s)) {
                let a = track_velocity(u, v, self.gain, a_max);
                v = [v[0] + a[0] * self.step_s, v[1] + a[1] * self.step_s];
                p = [p[0] + v[0] * self.step_s, p[1] + v[1] * self.step_s];
                let clear = clearance(p, k - 1) - radius;
                if clear <= self.margin_m {
                    return cost + self.w_collision * (1.0 + (self.horizon_s - t) / self.horizon_s);
                }
                if clear < self.clearance_m {
                    let short = (self.clearance_m - clear) / self.clearance_m;
                    cost += self.w_clearance * short * short / steps as f32;
                }
            }
            cost
        };
        let commit = |u: [f32; 2]| match prev {
            Some(p) if self.w_commit > 0.0 => self.w_commit * ((u[0] - p[0]).powi(2) + (u[1] - p[1]).powi(2)).sqrt(),
            _ => 0.0,
        };
        // A stop, then the goal-seeking candidates.
        let scored: Vec<([f32; 2], f32)> = std::iter::once(([0.0, 0.0], rollout([0.0, 0.0]) + commit([0.0, 0.0])))
            .chain(goal.candidates(self.headings, &self.speeds).map(|(dir, s)| {
                let u = [dir[0] * s, dir[1] * s];
                (u, rollout(u) - goal.progress(u, s, self.w_overspeed) + commit(u))
            }))
            .collect();
        softmin(&scored, self.temperature)
    }

    /// Action in [-1, 1]^2 (acceleration / `a_max`) for `env`'s drone.
    pub fn act(&self, env: &Env) -> [f32; 2] {
        let u = self.choose(env);
        let d = env.drone();
        let a_max = env.config().drone.a_max;
        let a = track_velocity(u, [d.vel[0], d.vel[1]], self.gain, a_max);
        [a[0] / a_max, a[1] / a_max]
    }
}

/// A FAPP-like sensor-only planner (issue 12's baseline): perception from the lidar point cloud,
/// then the [`PrivilegedPlanner`]'s sampling on the estimated obstacles instead of the true ones.
///
/// Each decision it takes the newest sub-scan's points within `band_m` of the drone's altitude
/// (in H), clusters them (`eps_m`, single linkage) and tracks the clusters with constant-velocity
/// Kalman filters ([`crate::tracker`]). A track with at least `min_hits` updates and a speed over
/// `moving_mps` is a dynamic obstacle, predicted along its estimated velocity; every other point
/// goes into a static occupancy grid of `cell_m` cells that forgets a cell not seen for
/// `memory` decisions. The grid and the tracks are the sampling planner's world. Unlike the other
/// pilots it keeps state between decisions, and it starts afresh when the env begins a new
/// episode. Its processing time is that of all of this, measured by the harness.
#[derive(Debug, Clone, PartialEq)]
pub struct FappPlanner {
    /// The sampling planner and its weights.
    pub sampler: PrivilegedPlanner,
    /// The cluster tracker.
    pub tracker: Tracker,
    /// Clustering distance, m.
    pub eps_m: f32,
    /// Half-height of the band of points used around the drone's altitude, m.
    pub band_m: f32,
    /// Speed above which a track is a dynamic obstacle, m/s.
    pub moving_mps: f32,
    /// Updates before a track may count as dynamic.
    pub min_hits: u32,
    /// Margin added to a dynamic track's cluster radius, m.
    pub track_margin_m: f32,
    /// Static grid cell, m.
    pub cell_m: f32,
    /// Decisions a static cell is remembered without being seen again.
    pub memory: u32,
    grid: std::collections::HashMap<(i32, i32), u32>,
    transient: Vec<[f32; 2]>,
    frame: u32,
    last: Option<(u64, u32)>,
    /// The previous decision's velocity (for the sampler's `w_commit`), this episode.
    last_u: Option<[f32; 2]>,
}

impl Default for FappPlanner {
    fn default() -> Self {
        Self {
            sampler: PrivilegedPlanner::default(),
            tracker: Tracker::default(),
            eps_m: 0.5,
            band_m: 0.4,
            moving_mps: 0.6,
            min_hits: 3,
            track_margin_m: 0.1,
            cell_m: 0.2,
            memory: 100,
            grid: std::collections::HashMap::new(),
            transient: Vec::new(),
            frame: 0,
            last: None,
            last_u: None,
        }
    }
}

/// Returns this close to the arena's walls are taken as the walls, m.
const WALL_BAND_M: f32 = 0.3;

impl FappPlanner {
    /// The dynamic tracks it currently believes in: (position, velocity, radius).
    pub fn dynamic_tracks(&self) -> impl Iterator<Item = ([f32; 2], [f32; 2], f32)> + '_ {
        self.tracker
            .tracks
            .iter()
            .filter(|t| t.misses == 0 && t.hits >= self.min_hits && self.is_moving(t))
            .map(|t| (t.filter.pos, t.filter.vel, t.radius + self.track_margin_m))
    }

    fn is_moving(&self, t: &Track) -> bool {
        (t.filter.vel[0].powi(2) + t.filter.vel[1].powi(2)).sqrt() > self.moving_mps
    }

    /// Static cells currently remembered.
    pub fn static_cells(&self) -> usize {
        self.grid.len()
    }

    /// Takes in `env`'s newest sub-scan: clusters, tracks, and the static grid.
    fn perceive(&mut self, env: &Env) {
        let new_episode = self.last.is_none_or(|(seed, steps)| seed != env.seed() || env.steps() <= steps);
        if new_episode {
            self.tracker.clear();
            self.grid.clear();
            self.frame = 0;
            self.last_u = None;
        }
        self.last = Some((env.seed(), env.steps()));
        self.frame += 1;
        let d = env.drone();
        let att = d.attitude();
        let pos = nalgebra::Vector3::new(d.pos[0], d.pos[1], d.pos[2]);
        let half = env.world().half;
        let pts: Vec<[f32; 2]> = env
            .points()
            .iter()
            .map(|p| att * nalgebra::Vector3::new(p[0], p[1], p[2]) + pos)
            .filter(|w| (w.z - pos.z).abs() <= self.band_m)
            // The arena's walls are known: their returns are neither tracked nor mapped.
            .filter(|w| w.x.abs().max(w.y.abs()) < half - WALL_BAND_M)
            .map(|w| [w.x, w.y])
            .collect();
        let (clusters, labels) = cluster_labels(&pts, self.eps_m);
        let ids = self.tracker.step(&clusters, 1.0 / env.config().timing.control_hz);
        // A point of a confirmed still track goes into the grid; a point of a track too young
        // to judge is an obstacle for this decision only; a mover's points are its track.
        self.transient.clear();
        for (p, l) in pts.iter().zip(labels) {
            let Some(t) = self.tracker.tracks.iter().find(|t| t.id == ids[l]) else { continue };
            if t.hits < self.min_hits {
                self.transient.push(*p);
            } else if !self.is_moving(t) {
                let cell = ((p[0] / self.cell_m).floor() as i32, (p[1] / self.cell_m).floor() as i32);
                self.grid.insert(cell, self.frame);
            }
        }
        let (frame, memory) = (self.frame, self.memory);
        self.grid.retain(|_, seen| frame - *seen < memory);
    }

    /// The velocity it chooses for `env`'s drone, m/s in H (perceiving first).
    pub fn choose(&mut self, env: &Env) -> [f32; 2] {
        self.perceive(env);
        let d = env.drone();
        let (p0, v0) = ([d.pos[0], d.pos[1]], [d.vel[0], d.vel[1]]);
        let cfg = env.config();
        let half = env.world().half;
        let step = self.sampler.step_s;
        let cell = self.cell_m;
        // Cell centres within reach of the horizon; a cell is a point obstacle of half a cell.
        let reach = self.sampler.speeds.iter().fold(0.0f32, |a, s| a.max(*s)) * self.sampler.horizon_s + 1.0;
        let cells: Vec<[f32; 2]> = self
            .grid
            .keys()
            .map(|&(i, j)| [(i as f32 + 0.5) * cell, (j as f32 + 0.5) * cell])
            .chain(self.transient.iter().copied())
            .filter(|c| (c[0] - p0[0]).abs() <= reach && (c[1] - p0[1]).abs() <= reach)
            .collect();
        let movers: Vec<([f32; 2], [f32; 2], f32)> = self.dynamic_tracks().collect();
        let clearance = |p: [f32; 2], k: usize| {
            // The arena's walls are known (the goal and the arena are given to every method).
            let mut clear = (half - p[0].abs()).min(half - p[1].abs());
            for c in &cells {
                clear = clear.min(((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() - 0.5 * cell);
            }
            let t = (k + 1) as f32 * step;
            for (q, v, r) in &movers {
                let (x, y) = (q[0] + v[0] * t, q[1] + v[1] * t);
                clear = clear.min(((p[0] - x).powi(2) + (p[1] - y).powi(2)).sqrt() - r);
            }
            clear
        };
        let target = env.goal();
        let goal = [target[0] - p0[0], target[1] - p0[1]];
        let u = self.sampler.sample(p0, v0, goal, cfg.drone.radius, cfg.drone.a_max, self.last_u, clearance);
        self.last_u = Some(u);
        u
    }

    /// Action in [-1, 1]^2 for `env`'s drone.
    pub fn act(&mut self, env: &Env) -> [f32; 2] {
        let u = self.choose(env);
        let d = env.drone();
        let a_max = env.config().drone.a_max;
        let a = track_velocity(u, [d.vel[0], d.vel[1]], self.sampler.gain, a_max);
        [a[0] / a_max, a[1] / a_max]
    }
}

/// The cheapest of the `(velocity, cost)` candidates (the first of equals) for `temperature` 0,
/// else their average weighted by `exp(-(cost - best) / temperature)`.
fn softmin(scored: &[([f32; 2], f32)], temperature: f32) -> [f32; 2] {
    let Some(best) = scored.iter().copied().reduce(|a, b| if b.1 < a.1 { b } else { a }) else {
        return [0.0, 0.0];
    };
    if temperature <= 0.0 {
        return best.0;
    }
    let (mut sum, mut u) = (0.0f32, [0.0f32; 2]);
    for (v, c) in scored {
        let w = (-(c - best.1) / temperature).exp();
        sum += w;
        u = [u[0] + w * v[0], u[1] + w * v[1]];
    }
    [u[0] / sum, u[1] / sum]
}

/// The goal's part of both planners' scoring.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GoalTerms {
    /// Unit vector to the goal (0 on it).
    dir: [f32; 2],
    /// The speed from which the drone can still stop at the goal, m/s.
    cap: f32,
}

impl GoalTerms {
    /// For the goal vector `g` (m) and the planned deceleration `braking` (m/s^2).
    fn new(g: [f32; 2], braking: f32) -> Self {
        let dist = (g[0] * g[0] + g[1] * g[1]).sqrt();
        let dir = if dist > 1e-6 { [g[0] / dist, g[1] / dist] } else { [0.0, 0.0] };
        Self { dir, cap: (2.0 * braking * dist).sqrt() }
    }

    /// The moving candidates as (direction, speed): straight at the goal as fast as it can
    /// still stop there (at most the top speed), then `headings` directions x `speeds`.
    fn candidates<'a>(&self, headings: usize, speeds: &'a [f32]) -> impl Iterator<Item = ([f32; 2], f32)> + 'a {
        let top = speeds.iter().copied().fold(0.0, f32::max);
        let fan = (0..headings).flat_map(move |h| {
            let a = std::f32::consts::TAU * h as f32 / headings as f32;
            speeds.iter().map(move |&s| ([a.cos(), a.sin()], s))
        });
        std::iter::once((self.dir, self.cap.min(top))).chain(fan)
    }

    /// The progress credit of velocity `u` of speed `s`: it counts up to the speed that can
    /// still stop at the goal, and faster costs `w_overspeed` per m/s more than it gains, so
    /// near the goal only a hazard makes the drone move fast.
    fn progress(&self, u: [f32; 2], s: f32, w_overspeed: f32) -> f32 {
        (u[0] * self.dir[0] + u[1] * self.dir[1]).min(self.cap) - w_overspeed * (s - self.cap).max(0.0)
    }
}

/// A hand-written pilot (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub enum Pilot {
    /// Zero acceleration.
    Hover,
    /// Straight at the goal, blind.
    Straight(GoalSeeker),
    /// The sensor-only planner.
    Sensor(SensorPlanner),
    /// The ground-truth planner.
    Privileged(PrivilegedPlanner),
    /// The FAPP-like planner on the point cloud (clusters, Kalman tracks, sampling).
    Fapp(Box<FappPlanner>),
}

impl Pilot {
    /// Every pilot name, as [`FromStr`] takes it.
    pub const NAMES: [&'static str; 5] = ["hover", "straight", "sensor", "privileged", "fapp"];

    /// The pilot's name.
    pub fn name(&self) -> &'static str {
        match self {
            Pilot::Hover => "hover",
            Pilot::Straight(_) => "straight",
            Pilot::Sensor(_) => "sensor",
            Pilot::Privileged(_) => "privileged",
            Pilot::Fapp(_) => "fapp",
        }
    }

    /// True if the pilot perceives through the obstacle map (so the encoder is part of its
    /// processing time); false for pilots that read the true world or nothing.
    pub fn reads_map(&self) -> bool {
        matches!(self, Pilot::Sensor(_))
    }

    /// The sampling planners' label smoothing ([`PrivilegedPlanner::temperature`] and
    /// [`PrivilegedPlanner::w_commit`]); `None` for a pilot that does not sample.
    pub fn with_smoothing(self, temperature: f32, w_commit: f32) -> Option<Self> {
        match self {
            Pilot::Privileged(p) => Some(Pilot::Privileged(PrivilegedPlanner { temperature, w_commit, ..p })),
            Pilot::Fapp(mut f) => {
                f.sampler.temperature = temperature;
                f.sampler.w_commit = w_commit;
                Some(Pilot::Fapp(f))
            }
            _ => None,
        }
    }

    /// The same pilot set up for `sim` (the planner's encoder geometry and decision rate).
    pub fn for_sim(self, sim: &SimConfig) -> Self {
        match self {
            Pilot::Sensor(p) => Pilot::Sensor(p.fitted_to(sim)),
            other => other,
        }
    }

    /// Action in [-1, 1]^2 for `env`'s drone. The privileged pilot reads the world, the FAPP-like
    /// one the point cloud (and keeps its tracks: give each env its own pilot); the others read
    /// only the observation.
    pub fn act(&mut self, env: &Env) -> [f32; 2] {
        match self {
            Pilot::Privileged(p) => return p.act(env),
            Pilot::Fapp(p) => return p.act(env),
            _ => {}
        }
        let (mut map, mut state, mut command) = (vec![0.0; env.map().len()], [0.0; 4], [0.0; 2]);
        env.observe(&mut map, &mut state, &mut command);
        self.act_on_observation(&map, &state, &command, env.config().drone.a_max).unwrap_or([0.0, 0.0])
    }

    /// Action in [-1, 1]^2 for one observation; `None` for the privileged and FAPP-like
    /// planners, which need the world or the point cloud.
    pub fn act_on_observation(&self, map: &[f32], state: &[f32], command: &[f32], a_max: f32) -> Option<[f32; 2]> {
        match self {
            Pilot::Hover => Some([0.0, 0.0]),
            Pilot::Straight(g) => Some(g.act(state, command, a_max)),
            Pilot::Sensor(p) => Some(p.act(map, state, command, a_max)),
            Pilot::Privileged(_) | Pilot::Fapp(_) => None,
        }
    }
}

impl fmt::Display for Pilot {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown pilot name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown planner {0:?} (expected one of hover, straight, sensor, privileged, fapp)")]
pub struct UnknownPilot(pub String);

impl FromStr for Pilot {
    type Err = UnknownPilot;
    fn from_str(s: &str) -> Result<Self, UnknownPilot> {
        match s {
            "hover" => Ok(Pilot::Hover),
            // The blind flyer of the flight-quality measurements: 4 m/s cruise.
            "straight" => Ok(Pilot::Straight(GoalSeeker { cruise_speed: 4.0, ..GoalSeeker::default() })),
            "sensor" => Ok(Pilot::Sensor(SensorPlanner::default())),
            "privileged" => Ok(Pilot::Privileged(PrivilegedPlanner::default())),
            "fapp" => Ok(Pilot::Fapp(Box::default())),
            other => Err(UnknownPilot(other.to_string())),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const N: usize = 36;

    fn free() -> Vec<f32> {
        vec![1.0; N * N]
    }

    fn set(map: &mut [f32], sector: usize, age: usize, range_m: f32) {
        map[sector * N + age] = range_m / 10.0;
    }

    #[test]
    fn softmin_by_hand() {
        let c = [([1.0, 0.0], 2.0), ([0.0, 1.0], 2.0 + 2f32.ln()), ([-1.0, 0.0], 50.0)];
        assert_eq!(softmin(&c, 0.0), [1.0, 0.0], "temperature 0: the cheapest");
        // T = 1: weights 1, 1/2, e^-48.
        let u = softmin(&c, 1.0);
        assert!((u[0] - 2.0 / 3.0).abs() < 1e-5 && (u[1] - 1.0 / 3.0).abs() < 1e-5, "{u:?}");
        assert_eq!(softmin(&[], 1.0), [0.0, 0.0]);
    }

    #[test]
    fn smoothing_applies_to_the_sampling_pilots_only() {
        let f: Pilot = "fapp".parse().unwrap();
        let Some(Pilot::Fapp(f)) = f.with_smoothing(0.5, 0.2) else { panic!("fapp samples") };
        assert_eq!((f.sampler.temperature, f.sampler.w_commit), (0.5, 0.2));
        assert!("straight".parse::<Pilot>().unwrap().with_smoothing(0.5, 0.0).is_none());
        assert_eq!(PrivilegedPlanner::default().temperature, 0.0, "the baselines stay argmin");
    }

    #[test]
    fn a_tuned_sensor_planner_keeps_its_tuning_when_fitted_to_a_sim() {
        // evaluate_pilot fits every pilot to the set's sim: only the geometry may change.
        let mut sim = SimConfig::default();
        sim.timing.control_hz = 10.0;
        let tuned = SensorPlanner { speeds: vec![5.0], w_collision: 7.0, rate_lag: 1, ..SensorPlanner::default() };
        let Pilot::Sensor(p) = Pilot::Sensor(tuned).for_sim(&sim) else { panic!("still the sensor pilot") };
        assert_eq!((p.speeds.as_slice(), p.w_collision, p.rate_lag), ([5.0].as_slice(), 7.0, 1));
        assert_eq!(p.dt, 0.1);
        assert_eq!(SensorPlanner::default().fitted_to(&sim).w_collision, SensorPlanner::default().w_collision);
    }

    #[test]
    fn on_a_free_map_it_flies_at_the_goal_and_stops_on_it() {
        let p = SensorPlanner::default();
        let u = p.choose(&free(), &[0.0; 4], &[10.0, 0.0]);
        assert!(u[0] > 3.5 && u[1].abs() < 1e-3, "{u:?}");
        let u = p.choose(&free(), &[0.0; 4], &[0.0, -10.0]);
        assert!(u[1] < -3.5 && u[0].abs() < 1e-3, "{u:?}");
        // 0.1 m from the goal: at most sqrt(2 * 2 * 0.1) = 0.63 m/s.
        let u = p.choose(&free(), &[0.0; 4], &[0.1, 0.0]);
        assert!(u[0].hypot(u[1]) <= 0.64, "{u:?}");
    }

    #[test]
    fn a_wall_across_the_way_makes_it_turn_and_an_open_side_is_taken() {
        let p = SensorPlanner::default();
        // Goal 10 m east; sectors 33..=35 and 0..=2 (330-30 deg) blocked at 2 m.
        let mut m = free();
        for s in [33, 34, 35, 0, 1, 2] {
            for age in 0..N {
                set(&mut m, s, age, 2.0);
            }
        }
        let u = p.choose(&m, &[0.0; 4], &[10.0, 0.0]);
        let heading = u[1].atan2(u[0]).to_degrees();
        assert!(heading.abs() > 35.0, "flies into the wall: {u:?} ({heading} deg)");
        // The blind flyer would go straight in.
        let blind: Pilot = "straight".parse().unwrap();
        let a = blind.act_on_observation(&m, &[0.0; 4], &[10.0, 0.0], 6.0).unwrap();
        assert!(a[1].abs() < 1e-6 && a[0] > 0.5);
    }

    #[test]
    fn an_obstacle_closing_in_is_seen_by_its_range_rate() {
        // An obstacle due north (sector 9, 90-100 deg) closing at 4 m/s on the hovering drone:
        // 3.0 m now, 3.4 m two columns (0.1 s, the default rate lag) ago.
        let p = SensorPlanner::default();
        assert_eq!(p.rate_lag, 2);
        let mut m = free();
        set(&mut m, 9, 0, 3.0);
        set(&mut m, 9, 2, 3.4);
        let pts = p.points(&m, [0.0, 0.0]);
        assert_eq!(pts.len(), 3);
        let w = pts[1].w;
        assert!((w[0].hypot(w[1]) - 4.0).abs() < 1e-3 && w[1] < 0.0, "{w:?}");
        // Staying put is a collision within the horizon; the chosen velocity is not.
        assert!(p.hazard([0.0, 0.0], [0.0, 0.0], &pts) >= p.w_collision);
        let u = p.choose(&m, &[0.0; 4], &[0.0, 0.0]);
        assert!(u[0].hypot(u[1]) > 0.5, "stays in the obstacle's way: {u:?}");
        assert!(p.hazard(u, [0.0, 0.0], &pts) < p.w_collision, "{u:?}");
        // The same ranges while the drone itself flies north at 4 m/s: a static obstacle.
        let pts = p.points(&m, [0.0, 4.0]);
        assert!(pts.iter().all(|q| q.w[0].hypot(q.w[1]) < 0.1), "{pts:?}");
        // And a static obstacle at 3 m does not chase a hovering drone away.
        let mut still = free();
        set(&mut still, 9, 0, 3.0);
        set(&mut still, 9, 2, 3.0);
        assert!(p.hazard([0.0, 0.0], [0.0, 0.0], &p.points(&still, [0.0, 0.0])) < p.w_collision);
    }

    #[test]
    fn the_privileged_planner_flies_where_the_blind_flyer_crashes() {
        // Twelve episodes of scenario 1 (10 dynamic + 10 static obstacles), seeds outside the
        // benchmark's: the ground-truth planner reaches nearly every goal, the blind flyer about
        // half, and the planner never hits a static obstacle (it knows them exactly).
        let cfg = std::sync::Arc::new(SimConfig::default());
        let fly = |pilot: &Pilot, seed: u64| {
            let mut env = Env::new(cfg.clone(), crate::scenario::Scenario::Benchmark(1), seed).unwrap();
            let mut pilot = pilot.clone();
            loop {
                let a = pilot.act(&env);
                if let Some(m) = env.step(a).metrics {
                    return m;
                }
            }
        };
        let (privileged, straight): (Pilot, Pilot) = ("privileged".parse().unwrap(), "straight".parse().unwrap());
        let (mut ok_p, mut ok_s) = (0, 0);
        for seed in 90_000..90_012 {
            let m = fly(&privileged, seed);
            assert_ne!(m.hit, Some(crate::world::Surface::Static), "seed {seed}");
            ok_p += usize::from(m.outcome == crate::env::Outcome::Success);
            ok_s += usize::from(fly(&straight, seed).outcome == crate::env::Outcome::Success);
        }
        assert!(ok_p >= 10 && ok_p > ok_s, "privileged {ok_p}/12, straight {ok_s}/12");
    }

    /// The FAPP-like perception finds the movers from the point cloud alone: after a second of
    /// hovering in scenario 5 (40 dynamic obstacles, no static ones) most tracks it calls
    /// dynamic sit on a true obstacle and move with it; in scenario 1 its static grid is mostly
    /// on the true static obstacles.
    #[test]
    fn the_fapp_tracker_finds_the_movers_from_the_point_cloud() {
        let cfg = std::sync::Arc::new(SimConfig::default());
        let mut env = Env::new(cfg, crate::scenario::Scenario::Benchmark(5), 11).unwrap();
        let mut fapp = FappPlanner::default();
        for _ in 0..20 {
            fapp.perceive(&env);
            env.step([0.0, 0.0]);
        }
        fapp.perceive(&env);
        let tracks: Vec<_> = fapp.dynamic_tracks().collect();
        assert!(tracks.len() >= 3, "{} dynamic tracks", tracks.len());
        let truth = &env.world().dynamics;
        let matched = tracks
            .iter()
            .filter(|(p, v, _)| {
                truth.iter().any(|o| {
                    let dp = ((p[0] - o.pos[0]).powi(2) + (p[1] - o.pos[1]).powi(2)).sqrt();
                    let dv = ((v[0] - o.vel[0]).powi(2) + (v[1] - o.vel[1]).powi(2)).sqrt();
                    dp < o.radius + 0.5 && dv < 1.5
                })
            })
            .count();
        assert!(matched * 3 >= tracks.len() * 2, "{matched} of {} tracks match a true mover", tracks.len());
        // In scenario 1 (10 static obstacles) most remembered static cells lie on a true static
        // obstacle; the rest are slow movers (speeds start at 0 m/s) and edges of movers.
        let cfg = std::sync::Arc::new(SimConfig::default());
        let mut env = Env::new(cfg, crate::scenario::Scenario::Benchmark(1), 12).unwrap();
        let mut fapp = FappPlanner::default();
        for _ in 0..20 {
            fapp.perceive(&env);
            env.step([0.0, 0.0]);
        }
        let on_static = fapp
            .grid
            .keys()
            .filter(|&&(i, j)| {
                let c = [(i as f32 + 0.5) * fapp.cell_m, (j as f32 + 0.5) * fapp.cell_m];
                env.world().static_distance(c) < 0.3
            })
            .count();
        assert!(fapp.static_cells() > 20, "{} static cells", fapp.static_cells());
        assert!(
            on_static * 2 > fapp.static_cells(),
            "{on_static} of {} static cells on a static obstacle",
            fapp.static_cells()
        );
    }

    #[test]
    fn pilots_parse_and_act_in_the_unit_box() {
        let cfg = std::sync::Arc::new(SimConfig::default());
        let env = Env::new(cfg, crate::scenario::Scenario::Benchmark(2), 3).unwrap();
        for name in Pilot::NAMES {
            let mut pilot: Pilot = name.parse().unwrap();
            assert_eq!(pilot.name(), name);
            let a = pilot.act(&env);
            assert!(a.iter().all(|x| x.abs() <= 1.0 + 1e-6), "{name}: {a:?}");
            if let Some(a) = pilot.act_on_observation(&free(), &[1.0, -2.0, 0.0, 0.0], &[-7.0, 3.0], 6.0) {
                assert!(a.iter().all(|x| x.abs() <= 1.0 + 1e-6), "{name}: {a:?}");
            }
        }
        let hover: Pilot = "hover".parse().unwrap();
        assert_eq!(hover.act_on_observation(&free(), &[3.0; 4], &[5.0, 5.0], 6.0), Some([0.0, 0.0]));
        let e = "vfh".parse::<Pilot>().unwrap_err();
        assert!(e.to_string().contains("hover, straight, sensor, privileged"));
    }
}
