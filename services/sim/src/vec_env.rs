//! Vectorised environment: N envs stepped in parallel on a thread pool, with automatic reset.
//!
//! [`VecEnv::step`] takes one action per env and fills a [`Batch`]: observation arrays laid out
//! as the policy contract wants them (`maps` [N, 1, sectors, history], `states` [N, 4],
//! `commands` [N, 2]), rewards, termination and truncation flags, and the metrics of every
//! episode that ended. An env whose episode ended is reset in the same call with its next seed,
//! and the batch holds the first observation of the new episode (the EnvPool / gym "same-step"
//! autoreset convention); the reward and flags belong to the step that ended the old one.
//! Seeds are derived from (base seed, env index, episode index), so results do not depend on the
//! number of threads.

use crate::config::SimConfig;
use crate::env::{Env, EpisodeMetrics, Profile, COMMAND_LEN, STATE_LEN};
use crate::scenario::Scenario;
use crate::SimError;
use rayon::prelude::*;
use std::sync::Arc;

/// SplitMix64 step: the seed of episode `episode` of env `index` under `base`.
pub fn episode_seed(base: u64, index: u64, episode: u64) -> u64 {
    dynav_policy::sampling::mix64(
        base ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ episode.wrapping_mul(0xD1B5_4A32_D192_ED03),
    )
}

/// The batched output of [`VecEnv::step`] and [`VecEnv::observe_all`].
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Obstacle maps, `[N, 1, sectors, history]` row-major.
    pub maps: Vec<f32>,
    /// States `[v_x, v_y, a_prev_x, a_prev_y]`, `[N, 4]`.
    pub states: Vec<f32>,
    /// Commands `goal - position`, `[N, 2]`.
    pub commands: Vec<f32>,
    /// Rewards of the last step.
    pub rewards: Vec<f32>,
    /// Episode ended by collision or success.
    pub terminated: Vec<bool>,
    /// Episode ended by the step limit.
    pub truncated: Vec<bool>,
    /// Metrics of the episodes that ended on the last step.
    pub finished: Vec<(usize, EpisodeMetrics)>,
    /// The last step's reward parts ([`crate::reward::REWARD_PARTS`]) summed over the envs.
    pub reward_parts: [f64; crate::reward::REWARD_PARTS.len()],
}

struct Slot {
    env: Env,
    episode: u64,
}

/// N environments and the pool that steps them.
pub struct VecEnv {
    slots: Vec<Slot>,
    pool: rayon::ThreadPool,
    base_seed: u64,
    map_len: usize,
    batch: Batch,
}

impl std::fmt::Debug for VecEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VecEnv")
            .field("envs", &self.slots.len())
            .field("threads", &self.pool.current_num_threads())
            .finish()
    }
}

impl VecEnv {
    /// `n` envs on `scenario`, seeded from `seed`, stepped on `threads` threads (0 = all cores).
    pub fn new(cfg: Arc<SimConfig>, scenario: Scenario, n: usize, seed: u64, threads: usize) -> Result<Self, SimError> {
        if n == 0 {
            return Err(SimError::Config("a VecEnv needs at least one env".into()));
        }
        let pool =
            rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("dynav-env-{i}")).build()?;
        let map_len = cfg.encoder.map_len();
        let slots = pool.install(|| {
            (0..n)
                .into_par_iter()
                .map(|i| {
                    Env::new(cfg.clone(), scenario, episode_seed(seed, i as u64, 0)).map(|env| Slot { env, episode: 0 })
                })
                .collect::<Result<Vec<_>, _>>()
        })?;
        let batch = Batch {
            maps: vec![0.0; n * map_len],
            states: vec![0.0; n * STATE_LEN],
            commands: vec![0.0; n * COMMAND_LEN],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            finished: Vec::new(),
            reward_parts: [0.0; crate::reward::REWARD_PARTS.len()],
        };
        let mut v = Self { slots, pool, base_seed: seed, map_len, batch };
        v.observe_all();
        Ok(v)
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Always false: a VecEnv has at least one env.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Threads in the pool.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// The env at `i`.
    pub fn env(&self, i: usize) -> &Env {
        &self.slots[i].env
    }

    /// Sets the curriculum difficulty of every env's next episodes (see [`Env::set_difficulty`]).
    pub fn set_difficulty(&mut self, difficulty: f32) {
        for s in &mut self.slots {
            s.env.set_difficulty(difficulty);
        }
    }

    /// Turns per-part timing on or off in every env (see [`Env::set_profiling`]).
    pub fn set_profiling(&mut self, on: bool) {
        for s in &mut self.slots {
            s.env.set_profiling(on);
        }
    }

    /// The per-part timing of every env, summed (zero while profiling is off).
    pub fn profile(&self) -> Profile {
        self.slots.iter().filter_map(|s| s.env.profile()).fold(Profile::default(), |a, p| Profile {
            steps: a.steps + p.steps,
            motion_ns: a.motion_ns + p.motion_ns,
            dynamics_ns: a.dynamics_ns + p.dynamics_ns,
            collision_ns: a.collision_ns + p.collision_ns,
            lidar_ns: a.lidar_ns + p.lidar_ns,
            encoder_ns: a.encoder_ns + p.encoder_ns,
            reward_ns: a.reward_ns + p.reward_ns,
            reset_ns: a.reset_ns + p.reset_ns,
        })
    }

    /// The current batch (observations of the current step).
    pub fn batch(&self) -> &Batch {
        &self.batch
    }

    /// Refreshes the observation arrays from the envs.
    pub fn observe_all(&mut self) -> &Batch {
        let m = self.map_len;
        for (i, s) in self.slots.iter().enumerate() {
            s.env.observe(
                &mut self.batch.maps[i * m..(i + 1) * m],
                &mut self.batch.states[i * STATE_LEN..(i + 1) * STATE_LEN],
                &mut self.batch.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN],
            );
        }
        &self.batch
    }

    /// Steps every env with its action (network outputs in [-1, 1]); resets finished episodes.
    pub fn step(&mut self, actions: &[[f32; 2]]) -> Result<&Batch, SimError> {
        if actions.len() != self.slots.len() {
            return Err(SimError::Config(format!("{} actions for {} envs", actions.len(), self.slots.len())));
        }
        let m = self.map_len;
        let base = self.base_seed;
        let b = &mut self.batch;
        type Stepped = (Option<EpisodeMetrics>, [f32; crate::reward::REWARD_PARTS.len()]);
        let results: Vec<Result<Stepped, SimError>> = self.pool.install(|| {
            self.slots
                .par_iter_mut()
                .enumerate()
                .zip(actions.par_iter())
                .zip(b.maps.par_chunks_mut(m))
                .zip(b.states.par_chunks_mut(STATE_LEN))
                .zip(b.commands.par_chunks_mut(COMMAND_LEN))
                .zip(b.rewards.par_iter_mut())
                .zip(b.terminated.par_iter_mut().zip(b.truncated.par_iter_mut()))
                .map(|(((((((i, slot), a), map), state), cmd), rew), (term, trunc))| {
                    let info = slot.env.step(*a);
                    *rew = info.reward;
                    *term = info.terminated;
                    *trunc = info.truncated;
                    if info.done() {
                        slot.episode += 1;
                        slot.env.reset(episode_seed(base, i as u64, slot.episode))?;
                    }
                    slot.env.observe(map, state, cmd);
                    Ok((info.metrics, info.terms.parts))
                })
                .collect()
        });
        b.finished.clear();
        b.reward_parts = [0.0; crate::reward::REWARD_PARTS.len()];
        for (i, r) in results.into_iter().enumerate() {
            let (metrics, parts) = r?;
            for (sum, p) in b.reward_parts.iter_mut().zip(parts) {
                *sum += f64::from(p);
            }
            if let Some(m) = metrics {
                b.finished.push((i, m));
            }
        }
        Ok(&self.batch)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn roll(threads: usize) -> (Vec<u32>, usize) {
        let cfg = Arc::new(SimConfig::default());
        let mut v = VecEnv::new(cfg, Scenario::Training, 6, 99, threads).unwrap();
        let mut trace = Vec::new();
        let mut episodes = 0;
        for t in 0..150 {
            let actions: Vec<[f32; 2]> =
                (0..6).map(|i| [((t + i) as f32 * 0.37).sin(), ((t * i) as f32 * 0.11).cos()]).collect();
            let b = v.step(&actions).unwrap();
            trace.extend(b.rewards.iter().map(|r| r.to_bits()));
            trace.extend(b.maps.iter().step_by(101).map(|r| r.to_bits()));
            trace.extend(b.states.iter().map(|r| r.to_bits()));
            episodes += b.finished.len();
        }
        (trace, episodes)
    }

    #[test]
    fn the_reward_parts_of_a_step_add_up_to_its_rewards() {
        let mut v = VecEnv::new(Arc::new(SimConfig::default()), Scenario::Training, 4, 3, 1).unwrap();
        for t in 0..200 {
            let actions: Vec<[f32; 2]> = (0..4).map(|i| [((t + i) as f32 * 0.3).sin(), 0.8]).collect();
            let b = v.step(&actions).unwrap();
            let rewards: f64 = b.rewards.iter().map(|&r| f64::from(r)).sum();
            let parts: f64 = b.reward_parts.iter().sum();
            assert!((rewards - parts).abs() < 1e-4 * (1.0 + rewards.abs()), "step {t}: {rewards} != {parts}");
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let (a, ea) = roll(1);
        let (b, eb) = roll(2);
        assert_eq!(a, b);
        assert_eq!(ea, eb);
        assert!(ea > 0, "random actions end some episodes within 150 steps");
    }

    #[test]
    fn batch_shapes_and_autoreset() {
        let cfg = Arc::new(SimConfig::default());
        let mut v = VecEnv::new(cfg, Scenario::Benchmark(1), 3, 1, 1).unwrap();
        assert_eq!(v.batch().maps.len(), 3 * 36 * 36);
        assert!(v.step(&[[0.0, 0.0]]).is_err(), "wrong action count");
        // Fly everyone into a wall; after the collision the env starts a new episode.
        let mut ended = [false; 3];
        for _ in 0..400 {
            let finished = v.step(&[[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]).unwrap().finished.clone();
            for (i, m) in &finished {
                ended[*i] = true;
                assert_eq!(v.env(*i).steps(), 0, "reset in the same step");
                assert!(m.steps > 0);
            }
            if ended.iter().all(|&e| e) {
                break;
            }
        }
        assert!(ended.iter().all(|&e| e));
    }
}
