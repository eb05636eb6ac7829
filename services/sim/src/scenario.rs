//! Episode generators: the paper's training arena, the five benchmark scenarios of Table III, and
//! the ball dodge of the paper's Sec. IV-C.

use crate::config::{ArenaConfig, SimConfig};
use crate::world::{StaticShape, World};
use crate::SimError;
use rand::Rng;
use std::f32::consts::{PI, TAU};

/// Which world an episode is drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scenario {
    /// The paper's training arena (Sec. III-C-3).
    Training,
    /// Benchmark scenario 1..=5 of Table III.
    Benchmark(u8),
    /// Training: the paper's arena mixed with benchmark-like wandering worlds of random density
    /// (`[mix]` of the sim config).
    Mix,
    /// Ball dodge (paper Sec. IV-C): balls thrown at the drone, which hovers at its goal or flies
    /// to it; an episode succeeds when every ball has passed without a hit.
    Dodge(Dodge),
}

/// A ball-dodge trial: one or two balls (equally likely) of radius 0.1-0.3 m, thrown from 3-10 m
/// at `speed` m/s towards where the drone will be, with an aim error of up to 0.1 m (less than
/// any ball's radius plus the drone's: a drone that does not move is hit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Dodge {
    /// Speed of the balls, m/s.
    pub speed: u8,
    /// `false`: the drone hovers at its goal (start = goal) and the balls come after 1 s;
    /// `true`: it flies to a goal 20 m away and the balls come after 2 s, aimed ahead of it.
    pub flying: bool,
}

/// One thrown ball of a dodge trial, drawn with the layout and released during the episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Throw {
    /// Release time after the episode start, s.
    pub at_s: f32,
    /// Distance from the aim point at release, m.
    pub distance: f32,
    /// Direction the ball comes from, seen from the aim point, rad.
    pub bearing: f32,
    /// Ball speed, m/s.
    pub speed: f32,
    /// Ball radius, m.
    pub radius: f32,
    /// Aim error: the aim point's offset from the drone's predicted position, m.
    pub miss: [f32; 2],
}

impl Throw {
    /// Flight time from release to the aim point, s.
    pub fn flight_s(&self) -> f32 {
        self.distance / self.speed.max(1e-3)
    }

    /// The ball at release, for a drone at `position` with horizontal `velocity` flying to
    /// `goal`: aimed (up to [`Throw::miss`]) at where the drone will be after the flight time
    /// at its current velocity, but not past its goal. Returns (position, velocity).
    pub fn release(&self, position: [f32; 2], velocity: [f32; 2], goal: [f32; 2]) -> ([f32; 2], [f32; 2]) {
        let tau = self.flight_s();
        let mut aim = [position[0] + velocity[0] * tau, position[1] + velocity[1] * tau];
        let to_goal = [goal[0] - position[0], goal[1] - position[1]];
        let beyond = [aim[0] - goal[0], aim[1] - goal[1]];
        if to_goal[0] * beyond[0] + to_goal[1] * beyond[1] > 0.0 {
            aim = goal;
        }
        let aim = [aim[0] + self.miss[0], aim[1] + self.miss[1]];
        let (sb, cb) = self.bearing.sin_cos();
        ([aim[0] + self.distance * cb, aim[1] + self.distance * sb], [-cb * self.speed, -sb * self.speed])
    }
}

/// Side of the ball-dodge arena, m (no static obstacles; balls start up to 10 m from the aim).
pub const DODGE_SIDE: f32 = 30.0;
/// Time after the last ball's flight time at which a dodge trial ends, s.
pub const DODGE_PASS_S: f32 = 1.5;

/// How the dynamic obstacles of a world move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Training: fly straight; on reaching an arena edge, respawn on an edge, aimed at the drone
    /// with probability `aim_probability`, else in a random inward direction.
    EdgeSpawn {
        /// Speed range, m/s.
        speed: [f32; 2],
        /// Probability of aiming at the drone.
        aim_probability: f32,
    },
    /// Ball dodge: straight lines at constant speed, through the walls and away.
    Thrown,
    /// Benchmark: random speeds and continually changing headings; bounce off walls and static
    /// obstacles.
    Wander {
        /// Speed range, m/s.
        speed: [f32; 2],
        /// Largest turn rate, rad/s.
        turn_rate: f32,
        /// Interval between changes of turn rate and speed, s.
        change_s: [f32; 2],
    },
}

/// Counts of one benchmark scenario: (dynamic, static), Table III.
pub const BENCHMARK_COUNTS: [(u32, u32); 5] = [(10, 10), (20, 20), (40, 30), (10, 0), (40, 0)];
/// Side of the benchmark arena, metres.
pub const BENCHMARK_SIDE: f32 = 20.0;
/// Minimum straight distance from start to goal in the benchmark, metres.
pub const BENCHMARK_MIN_GOAL_DISTANCE: f32 = 10.0;

impl std::str::FromStr for Scenario {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "train" | "training" => Ok(Scenario::Training),
            "mix" => Ok(Scenario::Mix),
            other if other.starts_with("dodge-") => {
                let bad = || {
                    SimError::Config(format!(
                        "unknown scenario {s:?}: a ball dodge is dodge-hover-V or dodge-fly-V, V the balls' speed in m/s (1..20)"
                    ))
                };
                let (mode, speed) = other["dodge-".len()..].split_once('-').ok_or_else(bad)?;
                let flying = match mode {
                    "hover" => false,
                    "fly" => true,
                    _ => return Err(bad()),
                };
                match speed.parse::<u8>() {
                    Ok(v @ 1..=20) => Ok(Scenario::Dodge(Dodge { speed: v, flying })),
                    _ => Err(bad()),
                }
            }
            other => {
                let digits = other.trim_start_matches("scenario").trim_start_matches('s');
                match digits.parse::<u8>() {
                    Ok(n @ 1..=5) => Ok(Scenario::Benchmark(n)),
                    _ => Err(SimError::Config(format!(
                        "unknown scenario {s:?}: expected train, mix, 1..5 (also s1..s5), dodge-hover-V or dodge-fly-V"
                    ))),
                }
            }
        }
    }
}

impl std::fmt::Display for Scenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scenario::Training => write!(f, "train"),
            Scenario::Mix => write!(f, "mix"),
            Scenario::Benchmark(n) => write!(f, "s{n}"),
            Scenario::Dodge(d) => write!(f, "dodge-{}-{}", if d.flying { "fly" } else { "hover" }, d.speed),
        }
    }
}

/// A generated episode layout.
#[derive(Debug)]
pub struct Layout {
    /// The world with its obstacles.
    pub world: World,
    /// Start position (horizontal).
    pub start: [f32; 2],
    /// Goal position (horizontal).
    pub goal: [f32; 2],
    /// Motion model of the dynamic obstacles.
    pub motion: Motion,
    /// Balls to throw during the episode (ball dodge only), by release time.
    pub throws: Vec<Throw>,
}

fn uniform<R: Rng>(rng: &mut R, r: [f32; 2]) -> f32 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

fn random_static<R: Rng>(world: &mut World, a: &ArenaConfig, rng: &mut R) {
    let half = world.half;
    let center = [rng.random_range(-half..half), rng.random_range(-half..half)];
    let yaw = rng.random_range(0.0..PI);
    let height = rng.random_range(2.5..4.0);
    let shape = if rng.random_bool(0.5) {
        StaticShape::Box { hx: uniform(rng, a.box_half_extent), hy: uniform(rng, a.box_half_extent) }
    } else {
        StaticShape::Cylinder { r: uniform(rng, a.cylinder_radius) }
    };
    world.add_static(shape, center, yaw, height);
}

fn free_point<R: Rng>(
    world: &World,
    clearance: f32,
    rng: &mut R,
    accept: impl Fn([f32; 2]) -> bool,
) -> Option<[f32; 2]> {
    let m = world.half - clearance;
    if m <= 0.0 {
        return None;
    }
    for _ in 0..2000 {
        let p = [rng.random_range(-m..m), rng.random_range(-m..m)];
        if world.static_distance(p) >= clearance && accept(p) {
            return Some(p);
        }
    }
    None
}

/// A point on the arena edge and an inward heading (aimed at `target` with probability `aim`).
pub fn edge_spawn<R: Rng>(half: f32, radius: f32, target: [f32; 2], aim: f32, rng: &mut R) -> ([f32; 2], [f32; 2]) {
    let e = half - radius - 0.01;
    let t = rng.random_range(-e..e);
    let pos = match rng.random_range(0..4u8) {
        0 => [e, t],
        1 => [-e, t],
        2 => [t, e],
        _ => [t, -e],
    };
    let towards = |p: [f32; 2]| {
        let d = [p[0] - pos[0], p[1] - pos[1]];
        let n = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
        [d[0] / n, d[1] / n]
    };
    let dir = if rng.random_bool(aim.clamp(0.0, 1.0) as f64) {
        towards(target)
    } else {
        towards([rng.random_range(-e..e), rng.random_range(-e..e)])
    };
    (pos, dir)
}

/// The benchmark's wandering motion at `speed`.
fn wander(speed: [f32; 2]) -> Motion {
    Motion::Wander { speed, turn_rate: 1.5, change_s: [0.5, 2.0] }
}

/// A ball-dodge layout: an empty arena, the start and goal, and the throws.
fn dodge<R: Rng>(d: Dodge, rng: &mut R) -> Layout {
    let (start, goal, at_s) = if d.flying { ([-10.0, 0.0], [10.0, 0.0], 2.0) } else { ([0.0, 0.0], [0.0, 0.0], 1.0) };
    let speed = f32::from(d.speed);
    // Flying, a ball from far away would be aimed past the goal: at most 3 s of flight.
    let far = if d.flying { (speed * 3.0).clamp(3.0, 10.0) } else { 10.0 };
    let first = rng.random_range(0.0..TAU);
    let n = if rng.random_bool(0.5) { 1 } else { 2 };
    let throws = (0..n)
        .map(|k| {
            let bearing = if k == 0 { first } else { first + rng.random_range(PI / 3.0..5.0 * PI / 3.0) };
            let (m, a) = (rng.random_range(0.0f32..0.1), rng.random_range(0.0..TAU));
            Throw {
                at_s,
                distance: rng.random_range(3.0..=far),
                bearing,
                speed,
                radius: rng.random_range(0.1..=0.3),
                miss: [m * a.cos(), m * a.sin()],
            }
        })
        .collect();
    Layout { world: World::new(DODGE_SIDE), start, goal, motion: Motion::Thrown, throws }
}

/// Draws an episode layout for `scenario` (at full curriculum difficulty, see [`generate_at`]).
pub fn generate<R: Rng>(scenario: Scenario, cfg: &SimConfig, rng: &mut R) -> Result<Layout, SimError> {
    generate_at(scenario, cfg, 1.0, rng)
}

/// Draws an episode layout for `scenario` at curriculum `difficulty` in [0, 1]: the `mix`
/// scenario's wandering worlds use [`crate::config::MixConfig::at`]; every other world, and the
/// mix's arena episodes, are the same at any difficulty.
pub fn generate_at<R: Rng>(
    scenario: Scenario,
    cfg: &SimConfig,
    difficulty: f32,
    rng: &mut R,
) -> Result<Layout, SimError> {
    let a = &cfg.arena;
    let alt = cfg.drone.altitude;
    let clearance = a.goal_clearance.max(cfg.drone.radius);
    for _attempt in 0..50 {
        let world_kind = match scenario {
            Scenario::Mix if rng.random_bool(cfg.mix.arena_probability.clamp(0.0, 1.0) as f64) => Scenario::Training,
            other => other,
        };
        let (side, n_static, n_dynamic, motion, min_goal) = match world_kind {
            Scenario::Mix => {
                let m = &cfg.mix.at(difficulty);
                let st = rng.random_range(m.static_count[0]..=m.static_count[1].max(m.static_count[0]));
                let dy = rng.random_range(m.dynamic_count[0]..=m.dynamic_count[1].max(m.dynamic_count[0]));
                (BENCHMARK_SIDE, st, dy, wander(m.dynamic_speed), BENCHMARK_MIN_GOAL_DISTANCE)
            }
            Scenario::Training => {
                let side = uniform(rng, a.side);
                let per100 = if a.static_count[1] > a.static_count[0] {
                    rng.random_range(a.static_count[0]..=a.static_count[1])
                } else {
                    a.static_count[0]
                };
                let n = (per100 as f32 * side * side / 100.0).round() as u32;
                let motion = Motion::EdgeSpawn { speed: a.dynamic_speed, aim_probability: a.aim_probability };
                (side, n, a.dynamic_count, motion, (side * 0.25).min(5.0))
            }
            Scenario::Benchmark(k) => {
                let (dy, st) = BENCHMARK_COUNTS[(k.clamp(1, 5) - 1) as usize];
                (BENCHMARK_SIDE, st, dy, wander(cfg.benchmark.dynamic_speed), BENCHMARK_MIN_GOAL_DISTANCE)
            }
            Scenario::Dodge(d) => return Ok(dodge(d, rng)),
        };
        let mut world = World::new(side);
        for _ in 0..n_static {
            random_static(&mut world, a, rng);
        }
        let Some(start) = free_point(&world, clearance, rng, |_| true) else { continue };
        let Some(goal) = free_point(&world, clearance, rng, |p| {
            ((p[0] - start[0]).powi(2) + (p[1] - start[1]).powi(2)).sqrt() >= min_goal
        }) else {
            continue;
        };
        for _ in 0..n_dynamic {
            let radius = 0.5 * uniform(rng, a.dynamic_size);
            match motion {
                Motion::Thrown => {}
                Motion::EdgeSpawn { speed, aim_probability } => {
                    let (pos, dir) = edge_spawn(world.half, radius, start, aim_probability, rng);
                    let v = uniform(rng, speed);
                    world.add_dynamic(pos, alt, [dir[0] * v, dir[1] * v], radius);
                }
                Motion::Wander { speed, change_s, .. } => {
                    let keep_off = 2.5 + radius;
                    let Some(pos) = free_point(&world, radius + 0.05, rng, |p| {
                        ((p[0] - start[0]).powi(2) + (p[1] - start[1]).powi(2)).sqrt() >= keep_off
                    }) else {
                        continue;
                    };
                    let h = rng.random_range(0.0..TAU);
                    let v = uniform(rng, speed);
                    world.add_dynamic(pos, alt, [h.cos() * v, h.sin() * v], radius);
                    if let Some(d) = world.dynamics.last_mut() {
                        d.next_change = uniform(rng, change_s);
                    }
                }
            }
        }
        world.sync_colliders();
        return Ok(Layout { world, start, goal, motion, throws: Vec::new() });
    }
    Err(SimError::Config(format!(
        "could not place start and goal in scenario {scenario} after 50 layouts: too many obstacles for the arena"
    )))
}

/// Advances every dynamic obstacle by `dt` under `motion`. `drone` is the drone's position (the
/// aim point of respawns).
pub fn advance_dynamics<R: Rng>(world: &mut World, motion: &Motion, dt: f32, drone: [f32; 2], rng: &mut R) {
    let half = world.half;
    for i in 0..world.dynamics.len() {
        let (pos, vel, r) = {
            let d = &world.dynamics[i];
            (d.pos, d.vel, d.radius)
        };
        let mut next = [pos[0] + vel[0] * dt, pos[1] + vel[1] * dt];
        let mut vel = vel;
        match *motion {
            Motion::Thrown => {}
            Motion::EdgeSpawn { speed, aim_probability } => {
                if next[0].abs() > half - r || next[1].abs() > half - r {
                    let (p, dir) = edge_spawn(half, r, drone, aim_probability, rng);
                    let v = uniform(rng, speed);
                    next = p;
                    vel = [dir[0] * v, dir[1] * v];
                }
            }
            Motion::Wander { speed, turn_rate, change_s } => {
                let d = &mut world.dynamics[i];
                d.next_change -= dt;
                if d.next_change <= 0.0 {
                    d.next_change = uniform(rng, change_s);
                    d.turn_rate = rng.random_range(-turn_rate..=turn_rate);
                    let v = uniform(rng, speed);
                    let n = (vel[0] * vel[0] + vel[1] * vel[1]).sqrt();
                    let h = if n > 1e-6 { vel[1].atan2(vel[0]) } else { rng.random_range(0.0..TAU) };
                    vel = [h.cos() * v, h.sin() * v];
                }
                let (s, c) = (d.turn_rate * dt).sin_cos();
                vel = [c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]];
                next = [pos[0] + vel[0] * dt, pos[1] + vel[1] * dt];
                for k in 0..2 {
                    if next[k].abs() > half - r {
                        vel[k] = -vel[k];
                        next[k] = pos[k];
                    }
                }
                if world.static_within(next, r) {
                    vel = [-vel[0], -vel[1]];
                    next = pos;
                }
            }
        }
        let d = &mut world.dynamics[i];
        d.pos = next;
        d.vel = vel;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::MixConfig;
    use rand::SeedableRng;

    #[test]
    fn parses_scenario_names() {
        assert_eq!("train".parse::<Scenario>().unwrap(), Scenario::Training);
        assert_eq!("3".parse::<Scenario>().unwrap(), Scenario::Benchmark(3));
        assert_eq!("s5".parse::<Scenario>().unwrap(), Scenario::Benchmark(5));
        assert!("6".parse::<Scenario>().is_err());
        assert!("fly".parse::<Scenario>().is_err());
    }

    #[test]
    fn dodge_scenarios_parse_and_print_back() {
        for (name, speed, flying) in [("dodge-hover-6", 6, false), ("dodge-fly-2", 2, true), ("DODGE-FLY-20", 20, true)]
        {
            let sc: Scenario = name.parse().unwrap();
            assert_eq!(sc, Scenario::Dodge(Dodge { speed, flying }));
            assert_eq!(sc.to_string(), name.to_ascii_lowercase());
        }
        for bad in ["dodge-hover-0", "dodge-hover-21", "dodge-run-5", "dodge-", "dodge-hover", "dodge-fly-x"] {
            let e = bad.parse::<Scenario>().unwrap_err().to_string();
            assert!(e.contains("dodge-hover-V"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_ball_is_released_towards_where_the_drone_will_be_but_not_past_its_goal() {
        let t = Throw { at_s: 1.0, distance: 4.0, bearing: 0.0, speed: 4.0, radius: 0.2, miss: [0.0, 0.0] };
        assert_eq!(t.flight_s(), 1.0);
        // Hovering at the origin: from 4 m east, flying west at 4 m/s.
        let (p, v) = t.release([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]);
        assert_eq!((p, v), ([4.0, 0.0], [-4.0, 0.0]));
        // Flying east at 2 m/s: aimed 2 m ahead (1 s of flight), with the aim error added.
        let t2 = Throw { bearing: std::f32::consts::FRAC_PI_2, miss: [0.05, 0.0], ..t };
        let (p, v) = t2.release([0.0, 0.0], [2.0, 0.0], [10.0, 0.0]);
        assert!((p[0] - 2.05).abs() < 1e-5 && (p[1] - 4.0).abs() < 1e-5, "{p:?}");
        assert!(v[0].abs() < 1e-5 && (v[1] + 4.0).abs() < 1e-5, "{v:?}");
        // So fast that it would be past the goal: aimed at the goal.
        let (p, _) = t.release([0.0, 0.0], [20.0, 0.0], [10.0, 0.0]);
        assert!((p[0] - 14.0).abs() < 1e-5 && p[1].abs() < 1e-5, "{p:?}");
    }

    #[test]
    fn dodge_layouts_throw_one_or_two_balls_from_3_to_10_m() {
        let cfg = SimConfig::default();
        let mut counts = [0usize; 3];
        for seed in 0..200u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let flying = seed % 2 == 1;
            let l = generate(Scenario::Dodge(Dodge { speed: 2, flying }), &cfg, &mut rng).unwrap();
            assert!(l.world.statics.is_empty() && l.world.dynamics.is_empty());
            assert_eq!(l.motion, Motion::Thrown);
            counts[l.throws.len()] += 1;
            for t in &l.throws {
                assert_eq!(t.speed, 2.0);
                assert!((0.1..=0.3).contains(&t.radius));
                // Flying, at most 3 s of flight: 6 m at 2 m/s.
                assert!(t.distance >= 3.0 && t.distance <= if flying { 6.0 } else { 10.0 }, "{t:?}");
                assert!(t.miss[0].hypot(t.miss[1]) < 0.1 + 1e-6);
                assert_eq!(t.at_s, if flying { 2.0 } else { 1.0 });
            }
            if let [a, b] = l.throws.as_slice() {
                let d = (b.bearing - a.bearing).rem_euclid(TAU);
                assert!((PI / 3.0 - 1e-4..=5.0 * PI / 3.0 + 1e-4).contains(&d), "two balls 60..300 degrees apart");
            }
            assert_eq!(l.goal == l.start, !flying);
        }
        assert_eq!(counts[0], 0);
        assert!(counts[1] > 70 && counts[2] > 70, "{counts:?}");
    }

    #[test]
    fn benchmark_layouts_follow_table_iii() {
        let cfg = SimConfig::default();
        for k in 1..=5u8 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(k as u64);
            let l = generate(Scenario::Benchmark(k), &cfg, &mut rng).unwrap();
            let (dy, st) = BENCHMARK_COUNTS[k as usize - 1];
            assert_eq!(l.world.statics.len() as u32, st);
            assert_eq!(l.world.dynamics.len() as u32, dy);
            assert_eq!(l.world.half, 10.0);
            let d = ((l.goal[0] - l.start[0]).powi(2) + (l.goal[1] - l.start[1]).powi(2)).sqrt();
            assert!(d >= 10.0);
            assert!(l.world.static_distance(l.goal) >= 1.0);
            assert!(l.world.static_distance(l.start) >= 1.0);
            for o in &l.world.dynamics {
                let s = (o.vel[0].powi(2) + o.vel[1].powi(2)).sqrt();
                assert!(s <= 4.0 && (0.05..=0.5).contains(&o.radius));
            }
        }
    }

    #[test]
    fn the_benchmark_speed_override_changes_only_the_speeds() {
        let cfg = SimConfig::default();
        let slow = SimConfig { benchmark: crate::config::BenchmarkConfig::with_mean_speed(1.0), ..cfg.clone() };
        assert_eq!(slow.benchmark.dynamic_speed, [0.0, 2.0]);
        let draw = |c: &SimConfig| {
            generate(Scenario::Benchmark(3), c, &mut rand_chacha::ChaCha8Rng::seed_from_u64(4)).unwrap()
        };
        let (a, b) = (draw(&cfg), draw(&slow));
        assert_eq!(a.start, b.start);
        assert_eq!(a.goal, b.goal);
        assert_eq!(a.world.statics.len(), b.world.statics.len());
        let speed = |l: &Layout| {
            l.world.dynamics.iter().map(|o| (o.vel[0].powi(2) + o.vel[1].powi(2)).sqrt()).sum::<f32>()
                / l.world.dynamics.len() as f32
        };
        // Uniform speeds: the mean of 40 draws is near the range's middle.
        assert!((speed(&a) - 2.0).abs() < 0.6 && (speed(&b) - 1.0).abs() < 0.3, "{} {}", speed(&a), speed(&b));
        assert!(b.world.dynamics.iter().all(|o| (o.vel[0].powi(2) + o.vel[1].powi(2)).sqrt() <= 2.0 + 1e-5));
    }

    #[test]
    fn training_arena_follows_the_paper() {
        let cfg = SimConfig::default();
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let l = generate(Scenario::Training, &cfg, &mut rng).unwrap();
            let side = l.world.half * 2.0;
            assert!((10.0..=20.0).contains(&side));
            assert_eq!(l.world.dynamics.len(), 5);
            assert!(l.world.static_distance(l.goal) >= 1.0);
            for o in &l.world.dynamics {
                let s = (o.vel[0].powi(2) + o.vel[1].powi(2)).sqrt();
                assert!((1.0..=6.0).contains(&s), "speed {s}");
                let on_edge = (o.pos[0].abs() - (l.world.half - o.radius)).abs() < 0.02
                    || (o.pos[1].abs() - (l.world.half - o.radius)).abs() < 0.02;
                assert!(on_edge, "spawned on an edge: {:?}", o.pos);
            }
        }
    }

    #[test]
    fn mix_draws_the_arena_and_wandering_worlds_of_every_density() {
        let cfg = SimConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut arena, mut wander, mut dense, mut empty) = (0, 0, 0, 0);
        for _ in 0..400 {
            let l = generate(Scenario::Mix, &cfg, &mut rng).unwrap();
            match l.motion {
                Motion::Thrown => panic!("mix draws no ball dodge"),
                Motion::EdgeSpawn { .. } => {
                    arena += 1;
                    assert_eq!(l.world.dynamics.len() as u32, cfg.arena.dynamic_count);
                }
                Motion::Wander { speed, .. } => {
                    wander += 1;
                    assert_eq!(speed, cfg.mix.dynamic_speed);
                    assert_eq!(l.world.half, BENCHMARK_SIDE / 2.0);
                    let (dy, st) = (l.world.dynamics.len() as u32, l.world.statics.len() as u32);
                    assert!(dy <= 40 && st <= 30, "{dy} dynamic, {st} static");
                    let d = ((l.goal[0] - l.start[0]).powi(2) + (l.goal[1] - l.start[1]).powi(2)).sqrt();
                    assert!(d >= BENCHMARK_MIN_GOAL_DISTANCE);
                    dense += u32::from(dy >= 35 && st >= 25);
                    empty += u32::from(dy <= 5 && st <= 4);
                }
            }
        }
        // 25 % arena: 100 expected, sd 8.7.
        assert!((70..=130).contains(&arena), "{arena} arena episodes of 400");
        assert_eq!(arena + wander, 400);
        assert!(dense > 0 && empty > 0, "densities from empty ({empty}) to beyond s3 ({dense})");
        let only_arena = SimConfig { mix: MixConfig { arena_probability: 1.0, ..MixConfig::default() }, ..cfg.clone() };
        let l = generate(Scenario::Mix, &only_arena, &mut rng).unwrap();
        assert!(matches!(l.motion, Motion::EdgeSpawn { .. }));
        assert_eq!("mix".parse::<Scenario>().unwrap(), Scenario::Mix);
        assert_eq!(Scenario::Mix.to_string(), "mix");
    }

    #[test]
    fn the_mix_curriculum_ramps_the_upper_ends_from_their_starts_to_the_configured_ranges() {
        let m = MixConfig {
            dynamic_count: [0, 40],
            dynamic_speed: [0.0, 4.0],
            curriculum_dynamic_count: Some(5),
            curriculum_dynamic_speed: Some(1.0),
            ..MixConfig::default()
        };
        // Hand-computed: 5 + d (40 - 5) and 1 + d (4 - 1).
        for (d, count, speed) in [(0.0, 5, 1.0), (0.5, 23, 2.5), (1.0, 40, 4.0), (-1.0, 5, 1.0), (2.0, 40, 4.0)] {
            let at = m.at(d);
            assert_eq!((at.dynamic_count, at.dynamic_speed), ([0, count], [0.0, speed]), "difficulty {d}");
            assert_eq!((at.static_count, at.arena_probability), (m.static_count, m.arena_probability));
        }
        // No curriculum: the ranges as written at every difficulty; a start above the maximum is capped.
        assert_eq!(MixConfig::default().at(0.0), MixConfig::default());
        let over = MixConfig { curriculum_dynamic_count: Some(90), ..MixConfig::default() };
        assert_eq!(over.at(0.0).dynamic_count, [0, 40]);
        // The worlds drawn at difficulty 0 hold at most the start's count and speed.
        let cfg = SimConfig { mix: MixConfig { arena_probability: 0.0, ..m }, ..SimConfig::default() };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut most = 0;
        for _ in 0..60 {
            let l = generate_at(Scenario::Mix, &cfg, 0.0, &mut rng).unwrap();
            let Motion::Wander { speed, .. } = l.motion else { panic!("a wandering world") };
            assert_eq!(speed, [0.0, 1.0]);
            most = most.max(l.world.dynamics.len());
        }
        assert!((3..=5).contains(&most), "at most 5 dynamic obstacles at difficulty 0, the most drawn {most}");
    }

    #[test]
    fn respawns_aim_at_the_drone_about_half_the_time() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let drone = [1.0, -2.0];
        let mut aimed = 0;
        let n = 4000;
        for _ in 0..n {
            let (p, d) = edge_spawn(8.0, 0.3, drone, 0.5, &mut rng);
            let to = [drone[0] - p[0], drone[1] - p[1]];
            let len = (to[0] * to[0] + to[1] * to[1]).sqrt();
            if ((to[0] * d[0] + to[1] * d[1]) / len - 1.0).abs() < 1e-4 {
                aimed += 1;
            }
        }
        let frac = aimed as f32 / n as f32;
        assert!((0.46..0.54).contains(&frac), "{frac}");
    }

    #[test]
    fn wandering_obstacles_change_direction_and_stay_inside() {
        let cfg = SimConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut l = generate(Scenario::Benchmark(5), &cfg, &mut rng).unwrap();
        let before: Vec<[f32; 2]> = l.world.dynamics.iter().map(|d| d.vel).collect();
        for _ in 0..1000 {
            advance_dynamics(&mut l.world, &l.motion, 0.01, l.start, &mut rng);
        }
        let half = l.world.half;
        let mut changed = 0;
        for (d, v0) in l.world.dynamics.iter().zip(&before) {
            assert!(d.pos[0].abs() <= half && d.pos[1].abs() <= half);
            let s = (d.vel[0].powi(2) + d.vel[1].powi(2)).sqrt();
            assert!(s <= 4.0 + 1e-4);
            if (d.vel[0] - v0[0]).abs() + (d.vel[1] - v0[1]).abs() > 1e-3 {
                changed += 1;
            }
        }
        assert!(changed >= 35, "{changed} of 40 changed velocity");
    }
}
