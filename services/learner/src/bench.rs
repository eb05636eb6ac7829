//! `dynav bench train`: the learner's throughput per network preset, and the whole training
//! loop's (sim + policy server inference + learning, in one process over Zenoh on loopback),
//! each as a ratio against a baseline measured in the same run (the paper preset's update rate;
//! the bare VecEnv's step rate), so the table means the same on a busy or a quiet machine.

use crate::config::{Frame, NetConfig, Pool, Preset, RangeRate};
use crate::learner::{Learner, LearnerOptions};
use crate::local::run_local;
use crate::net::PolicyNet;
use crate::ppo::{PpoConfig, RolloutBuffer, Trainer};
use crate::train::{TrainConfig, TrainError};
use burn::tensor::Device;
use dynav_policy::sampling;
use dynav_proto::msg::dynav_msgs::OBS_MAP_LEN;
use dynav_proto::stop::Stop;
pub use dynav_proto::table::{format as format_table, Row};
use dynav_sim::config::SimConfig;
use dynav_sim::scenario::Scenario;
use dynav_sim::vec_env::VecEnv;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Instant;

/// What to measure.
#[derive(Debug, Clone)]
pub struct Options {
    /// Samples per update-throughput measurement (after one warm-up minibatch).
    pub samples: usize,
    /// Minibatch of the update measurement.
    pub minibatch: usize,
    /// Presets whose whole loop is run.
    pub loop_presets: Vec<Preset>,
    /// Updates per whole-loop run (of the embedded config's 10240-step buffer).
    pub loop_updates: u64,
    /// Env steps of the bare VecEnv baseline.
    pub sim_steps: u64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            samples: 2048,
            minibatch: 256,
            loop_presets: vec![Preset::Tiny, Preset::Small],
            loop_updates: 3,
            sim_steps: 20_000,
        }
    }
}

fn synthetic_buffer(n: usize, seed: u64) -> RolloutBuffer {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let mut b = RolloutBuffer::default();
    for _ in 0..n {
        b.maps.extend((0..OBS_MAP_LEN).map(|_| r.random_range(0.0..1.0f32)));
        b.states.extend((0..4).map(|_| r.random_range(-3.0..3.0f32)));
        b.commands.extend((0..2).map(|_| r.random_range(-10.0..10.0f32)));
        let a = [r.random_range(-0.9..0.9f32), r.random_range(-0.9..0.9f32)];
        b.actions.extend(a);
        b.log_probs.push(sampling::log_prob(a, [0.0, 0.0], [0.0, 0.0]));
        b.values.push(r.random_range(-1.0..1.0));
        b.advantages.push(r.random_range(-1.0..1.0));
        b.returns.push(r.random_range(-1.0..1.0));
    }
    b
}

/// Samples per second through forward + backward + Adam for `net` at `minibatch`.
///
/// # Errors
/// [`TrainError::Net`] if the network cannot be built.
pub fn update_throughput(net: &NetConfig, minibatch: usize, samples: usize) -> Result<f64, TrainError> {
    let device = Device::flex().autodiff();
    let net = PolicyNet::new(net, 6.0, 1, &device)?;
    let cfg = PpoConfig { minibatch, buffer: samples.max(minibatch), epochs: 1, ..PpoConfig::default() };
    let mut tr = Trainer::new(net, cfg, 1, device);
    let warm = synthetic_buffer(minibatch, 2);
    tr.update(&warm, 0.0);
    let buf = synthetic_buffer(samples.max(minibatch), 3);
    let t = Instant::now();
    let s = tr.update(&buf, 0.0);
    Ok((s.minibatches * minibatch) as f64 / t.elapsed().as_secs_f64())
}

/// The tiny preset as the time-pool runs train it: goal frame, `pool = "time"`.
pub fn tiny_time_pool() -> NetConfig {
    NetConfig { frame: Frame::Goal, pool: Pool::Time, ..NetConfig::preset(Preset::Tiny) }
}

/// The default's net (`models/dynav-default/train.toml`: tiny, goal frame, the range-rate channel
/// by the surface rule, lag 1 +-2 sectors) with the given pool: `Pool::Time` is `time-surface-sf`'s.
pub fn tiny_surface_rate(pool: Pool) -> NetConfig {
    let rate = RangeRate { lag: 1, column_s: 0.05, d_max: 10.0, neighbours: 0, surface: 2 };
    NetConfig { frame: Frame::Goal, pool, range_rate: Some(rate), ..NetConfig::preset(Preset::Tiny) }
}

/// Update throughput (samples/s) of [`tiny_surface_rate`] with `Pool::Both` and with
/// `Pool::Time`, measured alternately `rounds` times at minibatch 256: the allocator comparison
/// of `examples/update_bench*.rs`, whose two binaries differ only in their global allocator.
///
/// # Errors
/// [`TrainError::Net`] if a network cannot be built.
pub fn pool_rates(samples: usize, rounds: usize) -> Result<Vec<(f64, f64)>, TrainError> {
    let (both, time) = (tiny_surface_rate(Pool::Both), tiny_surface_rate(Pool::Time));
    (0..rounds)
        .map(|_| Ok((update_throughput(&both, 256, samples)?, update_throughput(&time, 256, samples)?)))
        .collect()
}

/// Env steps per second of a bare VecEnv (32 envs, one thread, fixed actions): the baseline of
/// the whole loop.
///
/// # Errors
/// [`TrainError::Sim`].
pub fn sim_throughput(sim: &SimConfig, steps: u64) -> Result<f64, TrainError> {
    let mut v = VecEnv::new(Arc::new(sim.clone()), Scenario::Training, 32, 1, 1)?;
    let actions: Vec<[f32; 2]> =
        (0..32).map(|i| [((i as f32) * 0.7).sin() * 0.5, ((i as f32) * 0.3).cos() * 0.5]).collect();
    let t = Instant::now();
    let rounds = steps.div_ceil(32);
    for _ in 0..rounds {
        v.step(&actions)?;
    }
    Ok((rounds * 32) as f64 / t.elapsed().as_secs_f64())
}

/// Runs the whole table. `progress` hears about each stage.
///
/// # Errors
/// [`TrainError`] from any stage.
pub fn run(
    sim: &SimConfig,
    opts: &Options,
    rt: &tokio::runtime::Runtime,
    mut progress: impl FnMut(&str),
) -> Result<Vec<Row>, TrainError> {
    let mut rows = Vec::new();
    let threads = rayon_threads();
    progress("learner update throughput per preset");
    let mut nets: Vec<(String, NetConfig)> =
        Preset::ALL.iter().map(|&p| (p.name().to_string(), NetConfig::preset(p))).collect();
    nets.push(("tiny, goal frame, pool time".to_string(), tiny_time_pool()));
    let mut rates = Vec::new();
    for (name, net) in &nets {
        rates.push((name, update_throughput(net, opts.minibatch, opts.samples)?));
    }
    let paper = rates.iter().find(|(name, _)| name.as_str() == Preset::Paper.name()).map_or(1.0, |r| r.1);
    for (name, r) in &rates {
        rows.push(Row::new(
            format!("update {name} (mb {}, {threads} thr)", opts.minibatch),
            *r,
            "samples/s",
            format!("fwd+bwd+Adam; {:.2}x the paper preset", r / paper),
        ));
    }
    progress("bare VecEnv baseline");
    let sim_rate = sim_throughput(sim, opts.sim_steps)?;
    rows.push(Row::new("sim only (32 envs, 1 thr)", sim_rate, "steps/s", "baseline of the whole loop"));
    for &p in &opts.loop_presets {
        progress(&format!("whole loop, {} preset, {} updates", p.name(), opts.loop_updates));
        let dir = std::env::temp_dir().join(format!("dynav-bench-train-{}-{}", std::process::id(), p.name()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut config = TrainConfig::embedded()?;
        config.net = NetConfig::preset(p);
        config.ppo.minibatch = opts.minibatch;
        config.eval.every_updates = 0;
        config.checkpoint.every_updates = 0;
        let steps = config.ppo.buffer as u64 * opts.loop_updates;
        let learner = Learner::prepare(LearnerOptions {
            run_dir: dir.clone(),
            config,
            sim: sim.clone(),
            resume: false,
            total_env_steps: Some(steps),
            progress: false,
        })?;
        let stop = Stop::new();
        let s = run_local(learner, Arc::new(sim.clone()), 2, stop, rt, |_| {})?;
        let _ = std::fs::remove_dir_all(&dir);
        let rate = s.counters.env_steps as f64 / s.counters.wall_time.max(1e-9);
        rows.push(Row::new(
            format!("whole loop {} (2 workers x 16 envs)", p.name()),
            rate,
            "steps/s",
            format!("{:.3}x sim only; 5M steps in {:.1} h", rate / sim_rate, 5e6 / rate / 3600.0),
        ));
    }
    Ok(rows)
}

fn rayon_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_allocator_bench_measures_the_default_model_s_net() {
        // `pool_rates` stands for the committed default; if the default's net changes, so must it.
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/dynav-default/train.toml");
        let default = TrainConfig::from_file(std::path::Path::new(path)).expect("the default's train.toml");
        assert_eq!(tiny_surface_rate(default.net.pool), default.net);
        assert_eq!(tiny_surface_rate(Pool::Time), NetConfig { pool: Pool::Time, ..default.net });
    }
}
