//! Deterministic evaluation on the benchmark scenarios (Table III) through the policy server:
//! `episodes` episodes per scenario with a fixed seed set (episode `k` of env `i` has seed
//! `episode_seed(seed, i, k)`), mean actions, the same metrics as `dynav sim`.

use crate::train::TrainError;
use crate::worker::{act_retrying, request_for};
use dynav_policy::PolicyClient;
use dynav_proto::msg::dynav_msgs::ActRequest;
use dynav_sim::config::SimConfig;
use dynav_sim::env::EpisodeMetrics;
use dynav_sim::scenario::Scenario;
use dynav_sim::service::{aggregate, Aggregate};
use dynav_sim::vec_env::VecEnv;
use serde::Serialize;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The result on one scenario.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioResult {
    /// Scenario (`s1`..`s5`).
    pub scenario: String,
    /// Episodes run.
    pub episodes: usize,
    /// Fraction that reached the goal.
    pub success_rate: f64,
    /// Fraction that collided.
    pub collision_rate: f64,
    /// Mean average speed of the successful episodes, m/s.
    pub average_speed: f64,
    /// Mean path ratio `R_l` of the successful episodes.
    pub path_ratio: f64,
    /// Mean flight time of the successful episodes, s.
    pub time_s: f64,
    /// Lowest and highest policy version that answered.
    pub versions: [u64; 2],
}

impl ScenarioResult {
    fn new(scenario: Scenario, a: &Aggregate, versions: [u64; 2]) -> Self {
        Self {
            scenario: scenario.to_string(),
            episodes: a.episodes,
            success_rate: a.success_rate,
            collision_rate: a.collision_rate,
            average_speed: a.average_speed,
            path_ratio: a.path_ratio,
            time_s: a.time_s,
            versions,
        }
    }
}

/// Runs `episodes` deterministic episodes of `scenario` on `envs` envs (the first
/// `ceil(episodes / envs)`-or-fewer episodes of each env, so the seed set does not depend on
/// timing). Returns the result and the episodes, or `None` if stopped.
///
/// # Errors
/// [`TrainError::Sim`] if the envs cannot be built.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    client: &PolicyClient,
    rt: &tokio::runtime::Handle,
    sim: Arc<SimConfig>,
    scenario: Scenario,
    episodes: usize,
    envs: usize,
    seed: u64,
    stop: &AtomicBool,
) -> Result<Option<(ScenarioResult, Vec<EpisodeMetrics>)>, TrainError> {
    let envs = envs.clamp(1, episodes.max(1));
    // Env i runs quota[i] episodes: the first `episodes % envs` envs one more.
    let quota: Vec<usize> = (0..envs).map(|i| episodes / envs + usize::from(i < episodes % envs)).collect();
    let a_max = sim.drone.a_max;
    let mut venv = VecEnv::new(sim, scenario, envs, seed, 1)?;
    let mut done = vec![Vec::new(); envs];
    let mut versions = [u64::MAX, 0];
    let mut retries = 0;
    while done.iter().zip(&quota).any(|(d, q)| d.len() < *q) {
        let req = request_for(venv.batch(), client.name(), ActRequest::MODE_DETERMINISTIC, 0)?;
        let Some(reply) = act_retrying(client, &req, rt, stop, &mut retries) else { return Ok(None) };
        versions = [versions[0].min(reply.policy_version), versions[1].max(reply.policy_version)];
        let actions: Vec<[f32; 2]> =
            (0..envs).map(|i| reply.accel_of(i).map_or([0.0, 0.0], |a| [a[0] / a_max, a[1] / a_max])).collect();
        let b = venv.step(&actions)?;
        for (i, m) in &b.finished {
            if done[*i].len() < quota[*i] {
                done[*i].push(m.clone());
            }
        }
    }
    let all: Vec<EpisodeMetrics> = done.into_iter().flatten().collect();
    let agg = aggregate(all.iter());
    Ok(Some((ScenarioResult::new(scenario, &agg, versions), all)))
}
