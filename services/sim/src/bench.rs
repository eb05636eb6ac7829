//! `dynav bench sim`: throughput of the training world and the fidelity of the training lidar.
//!
//! Every figure is measured in the same run, and the speed-ups are ratios against baselines of
//! that run (rapier's own query pipeline for rays; one thread for scaling), so the table means
//! the same on a loaded or a quiet machine.

use crate::config::{LidarConfig, LidarPattern, SimConfig};
use crate::controller::GoalSeeker;
use crate::env::Env;
use crate::lidar::Lidar;
use crate::scenario::Scenario;
use crate::vec_env::VecEnv;
use crate::SimError;
use dynav_proto::encoder::ObstacleEncoder;
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use std::sync::Arc;
use std::time::Instant;

pub use dynav_proto::table::{format as format_table, Row};

fn row(name: impl Into<String>, value: f64, unit: &'static str, note: impl Into<String>) -> Row {
    Row::new(name, value, unit, note)
}

/// Benchmark options.
#[derive(Debug, Clone)]
pub struct Options {
    /// Decisions per single-thread throughput measurement.
    pub steps: u64,
    /// Frames of the lidar fidelity comparison.
    pub fidelity_frames: u64,
    /// Seed.
    pub seed: u64,
}

impl Default for Options {
    fn default() -> Self {
        Self { steps: 20_000, fidelity_frames: 10_000, seed: 1 }
    }
}

fn actions(t: u64, i: usize) -> [f32; 2] {
    // A deterministic, varied pilot: tracks the goal with a weave, so episodes are long enough to
    // be representative and still end now and then.
    let w = (t as f32 * 0.05 + i as f32).sin() * 0.4;
    [w, -w]
}

/// Per-decision cost of a hand-written pilot, microseconds: `pilot.act` (perception and
/// planning; the sensor planner's observation copy included) on `decisions` decisions of
/// `scenario`, the pilot flying, one thread. Returns `(us_per_decision, us_per_env_step)`: the
/// env's own step time of the same run is the baseline the table divides by.
pub fn pilot_cost(
    cfg: &SimConfig,
    scenario: Scenario,
    pilot: &str,
    decisions: u64,
    seed: u64,
) -> Result<(f64, f64), SimError> {
    let cfg = Arc::new(cfg.clone());
    let mut pilot: crate::planner::Pilot =
        pilot.parse::<crate::planner::Pilot>().map_err(|e| SimError::Config(e.to_string()))?.for_sim(&cfg);
    let fresh = pilot.clone();
    let mut env = Env::new(cfg, scenario, seed)?;
    let (mut act_ns, mut step_ns) = (0u128, 0u128);
    let mut episode = 0;
    for _ in 0..decisions {
        let t = Instant::now();
        let a = pilot.act(&env);
        act_ns += t.elapsed().as_nanos();
        let t = Instant::now();
        let info = env.step(a);
        step_ns += t.elapsed().as_nanos();
        if info.done() {
            episode += 1;
            env.reset(seed.wrapping_add(episode))?;
            pilot = fresh.clone();
        }
    }
    let n = decisions.max(1) as f64;
    Ok((act_ns as f64 / n / 1e3, step_ns as f64 / n / 1e3))
}

/// Single-thread decisions per second on `scenario` with `pattern`, and the per-part profile.
pub fn env_throughput(
    cfg: &SimConfig,
    scenario: Scenario,
    pattern: LidarPattern,
    steps: u64,
    seed: u64,
) -> Result<(f64, crate::env::Profile), SimError> {
    let mut cfg = cfg.clone();
    cfg.lidar.pattern = pattern;
    let cfg = Arc::new(cfg);
    let ctl = GoalSeeker::default();
    let (mut map, mut state, mut cmd) = (vec![0.0; cfg.encoder.map_len()], [0.0; 4], [0.0; 2]);
    let mut run = |profile: bool, steps: u64| -> Result<(f64, Option<crate::env::Profile>), SimError> {
        let mut env = Env::new(cfg.clone(), scenario, seed)?;
        env.set_profiling(profile);
        let mut episode = 0;
        let t0 = Instant::now();
        for t in 0..steps {
            env.observe(&mut map, &mut state, &mut cmd);
            let mut a = ctl.act(&state, &cmd, cfg.drone.a_max);
            let w = actions(t, 0);
            a = [(a[0] + w[0]).clamp(-1.0, 1.0), (a[1] + w[1]).clamp(-1.0, 1.0)];
            if env.step(a).done() {
                episode += 1;
                env.reset(crate::vec_env::episode_seed(seed, 0, episode))?;
            }
        }
        Ok((steps as f64 / t0.elapsed().as_secs_f64(), env.profile()))
    };
    let (rate, _) = run(false, steps)?;
    let (_, profile) = run(true, steps.min(5_000))?;
    Ok((rate, profile.unwrap_or_default()))
}

/// Encoder time for one sub-scan of `n` points (microseconds), median of `reps`.
pub fn encoder_time(n: usize, reps: usize) -> Result<f64, SimError> {
    let mut enc = ObstacleEncoder::new(Default::default()).map_err(SimError::Encoder)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            let az = rng.random_range(0.0..std::f32::consts::TAU);
            let el = rng.random_range(-7f32.to_radians()..52f32.to_radians());
            let r = rng.random_range(0.5..25.0f32);
            [r * el.cos() * az.cos(), r * el.cos() * az.sin(), r * el.sin()]
        })
        .collect();
    let att = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
    let pos = Vector3::zeros();
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t0 = Instant::now();
        std::hint::black_box(enc.push(std::hint::black_box(&pts), &att, &pos));
        times.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Rays per second through rapier's query pipeline over the scenario 3 world: the Mid-360
/// pattern as the lidar casts it, and the same number of uniformly random directions.
pub fn ray_rates(cfg: &SimConfig, seed: u64, rays: usize) -> Result<(f64, f64), SimError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut layout = crate::scenario::generate(Scenario::Benchmark(3), cfg, &mut rng)?;
    layout.world.sync_colliders();
    let origin = [layout.start[0], layout.start[1], cfg.drone.altitude];
    let att = UnitQuaternion::identity();
    let lidar_cfg =
        LidarConfig { points_per_second: (rays as f32 * cfg.timing.control_hz) as u32, ..cfg.lidar.clone() };
    let mut lidar = Lidar::new(&lidar_cfg, LidarPattern::Mid360, cfg.timing.control_hz, cfg.encoder.sectors);
    let mut out = Vec::new();
    let t0 = Instant::now();
    lidar.scan(&layout.world, origin, &att, 0.0, &mut rng, &mut out);
    let pattern = rays as f64 / t0.elapsed().as_secs_f64();
    let dirs: Vec<[f32; 3]> = (0..rays)
        .map(|_| {
            let az = rng.random_range(0.0..std::f32::consts::TAU);
            let el = rng.random_range(-7f32.to_radians()..52f32.to_radians());
            [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
        })
        .collect();
    let t0 = Instant::now();
    for d in &dirs {
        std::hint::black_box(layout.world.cast_ray(origin, *d, 40.0));
    }
    let random = rays as f64 / t0.elapsed().as_secs_f64();
    Ok((pattern, random))
}

/// VecEnv decisions per second with `threads` threads over `envs` envs.
pub fn vec_throughput(cfg: &SimConfig, envs: usize, threads: usize, steps: u64, seed: u64) -> Result<f64, SimError> {
    let mut v = VecEnv::new(Arc::new(cfg.clone()), Scenario::Benchmark(3), envs, seed, threads)?;
    let t0 = Instant::now();
    for t in 0..steps {
        let a: Vec<[f32; 2]> = (0..envs).map(|i| actions(t, i)).collect();
        v.step(&a)?;
    }
    Ok((steps * envs as u64) as f64 / t0.elapsed().as_secs_f64())
}

/// How close a training lidar's maps are to the full Mid-360 pattern's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fidelity {
    /// Rays per sector of the training pattern.
    pub rays_per_sector: u32,
    /// Frames compared.
    pub frames: u64,
    /// Mean |D_train - D_mid360| over all sectors and frames.
    pub mean_abs_diff: f64,
    /// Of the sectors where the Mid-360 map has an obstacle within 5 m, the fraction where the
    /// training map has none within 5 m.
    pub missed_within_5m: f64,
    /// Sectors with a Mid-360 obstacle within 5 m.
    pub sectors_within_5m: u64,
}

/// Flies scenario 3 with the goal seeker and encodes the full Mid-360 pattern and training
/// patterns with each of `rays_per_sector` from the same states (same window, same encoder).
pub fn lidar_fidelity(
    cfg: &SimConfig,
    frames: u64,
    seed: u64,
    rays_per_sector: &[u32],
) -> Result<Vec<Fidelity>, SimError> {
    let mut tcfg = cfg.clone();
    tcfg.lidar.pattern = LidarPattern::Training;
    let tcfg = Arc::new(tcfg);
    let ctl = GoalSeeker::default();
    let (hz, sectors) = (cfg.timing.control_hz, cfg.encoder.sectors);
    let mut full = Lidar::new(&cfg.lidar, LidarPattern::Mid360, hz, sectors);
    let mut trains: Vec<Lidar> = rays_per_sector
        .iter()
        .map(|&k| {
            Lidar::new(
                &LidarConfig { training_rays_per_sector: k, ..cfg.lidar.clone() },
                LidarPattern::Training,
                hz,
                sectors,
            )
        })
        .collect();
    let new_encoder = || ObstacleEncoder::new(cfg.encoder.clone()).map_err(SimError::Encoder);
    let mut enc_full = new_encoder()?;
    let mut encs = rays_per_sector.iter().map(|_| new_encoder()).collect::<Result<Vec<_>, _>>()?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xF1DE);
    let mut pts = Vec::new();
    let (mut map, mut state, mut cmd) = (vec![0.0; tcfg.encoder.map_len()], [0.0; 4], [0.0; 2]);
    let mut env = Env::new(tcfg.clone(), Scenario::Benchmark(3), seed)?;
    let mut stats = vec![(0.0f64, 0u64, 0u64, 0u64); rays_per_sector.len()];
    let (mut episode, mut frame, mut in_episode) = (0, 0, 0usize);
    let d_max = cfg.encoder.d_max;
    while frame < frames {
        env.observe(&mut map, &mut state, &mut cmd);
        let a = ctl.act(&state, &cmd, tcfg.drone.a_max);
        if env.step(a).done() {
            episode += 1;
            env.reset(crate::vec_env::episode_seed(seed, 0, episode))?;
            enc_full.reset();
            encs.iter_mut().for_each(|e| e.reset());
            in_episode = 0;
            continue;
        }
        let d = env.drone().clone();
        let pos = Vector3::new(d.pos[0], d.pos[1], d.pos[2]);
        let att = d.attitude();
        env.scan_with(&mut full, &mut rng, &mut pts);
        let o_full = enc_full.push(&pts, &att, &pos).to_vec();
        in_episode += 1;
        for ((lidar, enc), st) in trains.iter_mut().zip(&mut encs).zip(&mut stats) {
            env.scan_with(lidar, &mut rng, &mut pts);
            let o_train = enc.push(&pts, &att, &pos);
            // Compare once both windows hold a full window of this episode's scans.
            if in_episode < cfg.encoder.window {
                continue;
            }
            for (&dt, &df) in o_train.iter().zip(&o_full) {
                st.0 += (dt - df).abs() as f64;
                st.1 += 1;
                if df * d_max < 5.0 {
                    st.2 += 1;
                    if dt * d_max >= 5.0 {
                        st.3 += 1;
                    }
                }
            }
        }
        if in_episode >= cfg.encoder.window {
            frame += 1;
        }
    }
    Ok(rays_per_sector
        .iter()
        .zip(stats)
        .map(|(&k, (sum, count, near, missed))| Fidelity {
            rays_per_sector: k,
            frames,
            mean_abs_diff: sum / count.max(1) as f64,
            missed_within_5m: missed as f64 / near.max(1) as f64,
            sectors_within_5m: near,
        })
        .collect())
}

/// Runs the whole benchmark and returns the table.
pub fn run(cfg: &SimConfig, opts: &Options, mut progress: impl FnMut(&str)) -> Result<Vec<Row>, SimError> {
    let mut rows = Vec::new();
    progress("env throughput, training lidar");
    let (train_rate, p) = env_throughput(cfg, Scenario::Benchmark(3), LidarPattern::Training, opts.steps, opts.seed)?;
    rows.push(row("scenario 3 env steps/s, training lidar, 1 thread", train_rate, "steps/s", "target >= 10000"));
    let per = |ns: u64| ns as f64 / p.steps.max(1) as f64 / 1e3;
    for (name, ns) in [
        ("  obstacle motion (5 ticks)", p.motion_ns),
        ("  drone dynamics (5 ticks)", p.dynamics_ns),
        ("  collision + goal checks (5 ticks)", p.collision_ns),
        ("  lidar sub-scan (training)", p.lidar_ns),
        ("  encoder", p.encoder_ns),
        ("  reward", p.reward_ns),
        ("  episode resets (amortised)", p.reset_ns),
    ] {
        rows.push(row(name, per(ns), "us/step", "profiled run"));
    }
    progress("env throughput, Mid-360 pattern");
    let mid_steps = (opts.steps / 10).max(200);
    let (mid_rate, pm) = env_throughput(cfg, Scenario::Benchmark(3), LidarPattern::Mid360, mid_steps, opts.seed)?;
    rows.push(row("scenario 3 env steps/s, Mid-360 pattern, 1 thread", mid_rate, "steps/s", ""));
    rows.push(row("  real-time factor (steps/s / 20 Hz)", mid_rate / cfg.timing.control_hz as f64, "x", "target >= 5"));
    rows.push(row(
        "  lidar sub-scan (Mid-360, 10k rays)",
        pm.lidar_ns as f64 / pm.steps.max(1) as f64 / 1e3,
        "us/step",
        "profiled run",
    ));
    progress("encoder");
    rows.push(row("encoder, one 10k-point sub-scan", encoder_time(10_000, 401)?, "us", "target <= 20"));
    progress("ray casting");
    let (pattern, random) = ray_rates(cfg, opts.seed, 50_000)?;
    rows.push(row("rays/s, Mid-360 scan through rapier QueryPipeline", pattern, "rays/s", "incl. pattern + rotation"));
    rows.push(row("rays/s, bare QueryPipeline::cast_ray, random rays", random, "rays/s", "baseline"));
    progress("thread scaling");
    let vec_steps = (opts.steps / 16).max(50);
    let one = vec_throughput(cfg, 16, 1, vec_steps, opts.seed)?;
    let two = vec_throughput(cfg, 16, 2, vec_steps, opts.seed)?;
    rows.push(row("VecEnv 16 envs, 1 thread", one, "steps/s", "baseline"));
    rows.push(row("VecEnv 16 envs, 2 threads", two, "steps/s", ""));
    rows.push(row("  scaling 1 -> 2 threads", two / one, "x", "ideal 2.0"));
    progress("planners' per-decision cost");
    let decisions = (opts.steps / 10).max(200);
    for name in ["straight", "sensor", "fapp", "privileged"] {
        let (act, step) = pilot_cost(cfg, Scenario::Benchmark(3), name, decisions, opts.seed)?;
        rows.push(row(format!("planner {name}: one decision, s3"), act, "us", "perception + planning, 1 thread"));
        rows.push(row(
            format!("  {name} / one env step of the same run"),
            act / step.max(1e-9),
            "x",
            "baseline: Env::step",
        ));
    }
    progress("training lidar fidelity vs Mid-360");
    let default_k = cfg.lidar.training_rays_per_sector;
    let mut ks = vec![1, 2, 4, 8];
    if !ks.contains(&default_k) {
        ks.push(default_k);
    }
    for f in lidar_fidelity(cfg, opts.fidelity_frames, opts.seed, &ks)? {
        let tag = if f.rays_per_sector == default_k { " (configured)" } else { "" };
        rows.push(row(
            format!("fidelity, {} rays/sector{tag}: mean |dD|, {} frames s3", f.rays_per_sector, f.frames),
            f.mean_abs_diff,
            "",
            "training vs Mid-360 map",
        ));
        rows.push(row(
            format!("  obstacle within 5 m missed ({} sectors)", f.sectors_within_5m),
            f.missed_within_5m * 100.0,
            "%",
            "",
        ));
    }
    Ok(rows)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_planner_has_a_measured_cost_and_an_unknown_one_is_refused() {
        let cfg = SimConfig::default();
        for name in ["straight", "sensor", "fapp", "privileged"] {
            let (act, step) = pilot_cost(&cfg, Scenario::Benchmark(1), name, 60, 3).unwrap();
            assert!(act > 0.0 && act.is_finite() && step > 0.0, "{name}: {act} us, step {step} us");
        }
        // The sampling planners do real work per decision: more than the blind flyer's few ns.
        let (blind, _) = pilot_cost(&cfg, Scenario::Benchmark(1), "straight", 60, 3).unwrap();
        let (sampling, _) = pilot_cost(&cfg, Scenario::Benchmark(1), "privileged", 60, 3).unwrap();
        assert!(sampling > 10.0 * blind, "privileged {sampling} us vs straight {blind} us");
        assert!(pilot_cost(&cfg, Scenario::Benchmark(1), "nobody", 10, 3).is_err());
    }

    #[test]
    fn fidelity_is_measured_and_plausible() {
        let f = lidar_fidelity(&SimConfig::default(), 200, 2, &[1, 8]).unwrap();
        assert_eq!(f[0].frames, 200);
        for x in &f {
            assert!(x.sectors_within_5m > 100);
            assert!(x.mean_abs_diff > 0.0 && x.mean_abs_diff < 0.2, "{x:?}");
            assert!(x.missed_within_5m < 0.5, "{x:?}");
        }
        // More rays per sector track the full pattern at least as closely.
        assert!(f[1].mean_abs_diff <= f[0].mean_abs_diff, "{f:?}");
    }
}
