//! Episode generators: the paper's training arena and the five benchmark scenarios of Table III.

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
}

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
            other => {
                let digits = other.trim_start_matches("scenario").trim_start_matches('s');
                match digits.parse::<u8>() {
                    Ok(n @ 1..=5) => Ok(Scenario::Benchmark(n)),
                    _ => Err(SimError::Config(format!(
                        "unknown scenario {s:?}: expected train, mix, or 1..5 (also s1..s5)"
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

/// Draws an episode layout for `scenario`.
pub fn generate<R: Rng>(scenario: Scenario, cfg: &SimConfig, rng: &mut R) -> Result<Layout, SimError> {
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
                let m = &cfg.mix;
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
        return Ok(Layout { world, start, goal, motion });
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
