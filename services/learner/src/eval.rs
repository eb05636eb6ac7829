//! Deterministic evaluation on the benchmark scenarios (Table III) through the policy server:
//! `episodes` episodes per scenario with a fixed seed set (episode `k` of env `i` has seed
//! `episode_seed(seed, i, k)`), mean actions, the same metrics as `dynav sim`.

use crate::train::TrainError;
use crate::worker::{act_retrying, request_for};
use dynav_policy::PolicyClient;
use dynav_proto::msg::dynav_msgs::ActRequest;
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::env::EpisodeMetrics;
use dynav_sim::planner::Pilot;
use dynav_sim::scenario::Scenario;
use dynav_sim::service::{aggregate, Aggregate};
use dynav_sim::vec_env::VecEnv;
use serde::Serialize;
use std::sync::Arc;

/// The result on one scenario: the simulator's [`Aggregate`] of its episodes (flattened into
/// the same JSON object), the scenario and the policy versions that answered.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioResult {
    /// Scenario (`s1`..`s5`).
    pub scenario: String,
    /// Success, collisions (by what was hit), timeouts, speed, `R_l` and time.
    #[serde(flatten)]
    pub summary: Aggregate,
    /// Lowest and highest policy version that answered (`[0, 0]` for a hand-written pilot).
    pub versions: [u64; 2],
}

impl ScenarioResult {
    fn new(scenario: Scenario, summary: Aggregate, versions: [u64; 2]) -> Self {
        Self { scenario: scenario.to_string(), summary, versions }
    }

    /// The 95 % Wilson score interval of the success rate.
    pub fn success_interval(&self) -> (f64, f64) {
        let s = &self.summary;
        let k = (s.success_rate * s.episodes as f64).round() as u64;
        wilson_interval(k, s.episodes as u64, 1.959964)
    }
}

/// Wilson's score interval for `successes` of `n` Bernoulli trials at `z` standard deviations
/// (1.96 for 95 %): unlike the normal approximation it stays inside [0, 1] and is not empty at
/// 0 % or 100 %. `(0, 1)` for `n = 0`.
pub fn wilson_interval(successes: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n) = (successes.min(n) as f64, n as f64);
    let p = k / n;
    let d = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / d;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((centre - half).max(0.0), (centre + half).min(1.0))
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
    stop: &Stop,
) -> Result<Option<(ScenarioResult, Vec<EpisodeMetrics>)>, TrainError> {
    let a_max = sim.drone.a_max;
    let mut versions = [u64::MAX, 0];
    let mut retries = 0;
    let run = run_episodes(sim, scenario, episodes, envs, seed, |venv| {
        let req = request_for(venv.batch(), client.name(), ActRequest::MODE_DETERMINISTIC, 0)?;
        let Some(reply) = act_retrying(client, &req, rt, stop, &mut retries) else { return Ok(None) };
        versions = [versions[0].min(reply.policy_version), versions[1].max(reply.policy_version)];
        Ok(Some(
            (0..venv.len()).map(|i| reply.accel_of(i).map_or([0.0, 0.0], |a| [a[0] / a_max, a[1] / a_max])).collect(),
        ))
    })?;
    Ok(run.map(|(agg, all)| (ScenarioResult::new(scenario, agg, versions), all)))
}

/// [`evaluate`] for a hand-written pilot instead of a served policy, on the same episodes.
///
/// # Errors
/// [`TrainError::Sim`] if the envs cannot be built.
pub fn evaluate_pilot(
    pilot: &Pilot,
    sim: Arc<SimConfig>,
    scenario: Scenario,
    episodes: usize,
    envs: usize,
    seed: u64,
    stop: &Stop,
) -> Result<Option<(ScenarioResult, Vec<EpisodeMetrics>)>, TrainError> {
    let pilot = pilot.clone().for_sim(&sim);
    let run = run_episodes(sim, scenario, episodes, envs, seed, |venv| {
        if stop.is_stopped() {
            return Ok(None);
        }
        Ok(Some((0..venv.len()).map(|i| pilot.act(venv.env(i))).collect()))
    })?;
    Ok(run.map(|(agg, all)| (ScenarioResult::new(scenario, agg, [0, 0]), all)))
}

/// The episode loop shared by policies and pilots: `act` maps the envs (their batch of
/// observations, or for a privileged pilot the envs themselves) to one action per env (in
/// [-1, 1]^2), or `None` to stop.
fn run_episodes(
    sim: Arc<SimConfig>,
    scenario: Scenario,
    episodes: usize,
    envs: usize,
    seed: u64,
    mut act: impl FnMut(&VecEnv) -> Result<Option<Vec<[f32; 2]>>, TrainError>,
) -> Result<Option<(Aggregate, Vec<EpisodeMetrics>)>, TrainError> {
    let envs = envs.clamp(1, episodes.max(1));
    // Env i runs quota[i] episodes: the first `episodes % envs` envs one more.
    let quota: Vec<usize> = (0..envs).map(|i| episodes / envs + usize::from(i < episodes % envs)).collect();
    let mut venv = VecEnv::new(sim, scenario, envs, seed, 1)?;
    let mut done = vec![Vec::new(); envs];
    while done.iter().zip(&quota).any(|(d, q)| d.len() < *q) {
        let Some(actions) = act(&venv)? else { return Ok(None) };
        let b = venv.step(&actions)?;
        for (i, m) in &b.finished {
            if done[*i].len() < quota[*i] {
                done[*i].push(m.clone());
            }
        }
    }
    let all: Vec<EpisodeMetrics> = done.into_iter().flatten().collect();
    let agg = aggregate(all.iter());
    Ok(Some((agg, all)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_by_hand() {
        // 58 of 100 at z = 1.96: centre (0.58 + 0.0192) / 1.0384, half-width 0.0950.
        let (lo, hi) = wilson_interval(58, 100, 1.959964);
        assert!((lo - 0.482065).abs() < 1e-5 && (hi - 0.672016).abs() < 1e-5, "{lo} {hi}");
        // 0 of 10 and 10 of 10 are not empty intervals.
        let (lo, hi) = wilson_interval(0, 10, 1.959964);
        assert!(lo == 0.0 && (hi - 0.277533).abs() < 1e-5, "{hi}");
        let (lo, hi) = wilson_interval(10, 10, 1.959964);
        assert!((lo - 0.722467).abs() < 1e-5 && hi <= 1.0, "{lo}");
        assert_eq!(wilson_interval(0, 0, 1.96), (0.0, 1.0));
    }
}
