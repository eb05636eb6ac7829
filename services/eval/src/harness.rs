//! Deterministic evaluation on the benchmark scenarios (Table III) through the policy server:
//! `episodes` episodes per scenario with a fixed seed set (episode `k` of env `i` has seed
//! `episode_seed(seed, i, k)`), mean actions, the same metrics as `dynav sim`, and the measured
//! per-decision processing time `t_p` of Table III.

use crate::ask::{act_retrying, request_for};
use crate::plot::Trace;
use crate::EvalError;
use dynav_policy::model::PolicyModel;
use dynav_policy::PolicyClient;
use dynav_proto::msg::dynav_msgs::ActRequest;
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::env::{EpisodeMetrics, Profile, COMMAND_LEN, STATE_LEN};
use dynav_sim::planner::Pilot;
use dynav_sim::scenario::Scenario;
use dynav_sim::service::{aggregate, Aggregate};
use dynav_sim::vec_env::VecEnv;
use serde::Serialize;
use std::sync::Arc;
use std::time::{Duration, Instant};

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
    /// Measured processing time per decision.
    pub processing: Processing,
}

/// Processing time per decision, measured during the evaluation on this machine (the paper's
/// `t_p`: "the inference time for learning-based approaches or the combined perception and
/// planning duration for optimization-based methods").
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Processing {
    /// The obstacle-map encoder (one lidar sub-scan into the map), mean ms per decision.
    pub encoder_ms: f64,
    /// Deciding, mean ms per decision: a pilot's planning, or a learned policy's inference on
    /// one observation in this process (ONNX Runtime, the served model, batch 1). 0 if unmeasured.
    pub decide_ms: f64,
    /// Decisions the means are taken over (`decide` may be sampled: see [`evaluate`]).
    pub decisions: u64,
    /// `t_p`, ms: encoder + decide for methods that perceive through the map (learned
    /// policies, the sensor planner), decide alone for the privileged and blind pilots.
    pub t_p_ms: f64,
}

impl ScenarioResult {
    fn new(scenario: Scenario, summary: Aggregate, versions: [u64; 2], processing: Processing) -> Self {
        Self { scenario: scenario.to_string(), summary, versions, processing }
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

/// Which episodes an evaluation flies: `episodes` deterministic episodes of `scenario` on `envs`
/// envs (the first `ceil(episodes / envs)`-or-fewer episodes of each env, so the seed set does
/// not depend on timing), seeded from `seed`.
#[derive(Debug, Clone)]
pub struct EvalSet {
    /// The simulator.
    pub sim: Arc<SimConfig>,
    /// A benchmark scenario.
    pub scenario: Scenario,
    /// Episodes in all.
    pub episodes: usize,
    /// Envs stepped together (one batch per step).
    pub envs: usize,
    /// Base of the seed set.
    pub seed: u64,
    /// Record the first episode of each of the first `traces` envs, for trajectory plots.
    pub traces: usize,
    /// Told `(episodes finished, episodes in all)` whenever an episode of this set ends.
    pub progress: Option<Progress>,
    /// Fly actions sampled from the policy's Gaussian, as the rollout workers do (seeded by
    /// [`stochastic_seed`] of the set's seed and the step, so the same set gives the same
    /// flights), instead of its mean. A diagnostic: how much the mean action loses against the
    /// policy that was trained. Ignored by hand-written pilots.
    pub stochastic: bool,
}

/// The act request seed of step `step` of a stochastic evaluation from `seed` (splitmix64 of
/// both, so neighbouring seed sets do not share their noise).
pub fn stochastic_seed(seed: u64, step: u64) -> u64 {
    dynav_policy::sampling::mix64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step.wrapping_add(0xD1B5_4A32_D192_ED03))
}

impl EvalSet {
    /// `episodes` of `scenario` on `envs` envs from `seed`, without traces or progress.
    pub fn new(sim: Arc<SimConfig>, scenario: Scenario, episodes: usize, envs: usize, seed: u64) -> Self {
        Self { sim, scenario, episodes, envs, seed, traces: 0, progress: None, stochastic: false }
    }
}

/// A progress callback of an [`EvalSet`]: `(episodes finished, episodes in all)`.
#[derive(Clone)]
pub struct Progress(pub Arc<dyn Fn(usize, usize) + Send + Sync>);

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Progress(..)")
    }
}

/// What an evaluation measured.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The aggregate, processing time and versions.
    pub result: ScenarioResult,
    /// Every episode.
    pub episodes: Vec<EpisodeMetrics>,
    /// The recorded episodes (see [`EvalSet::traces`]), in env order.
    pub traces: Vec<Trace>,
}

/// Flies `set` with the served policy (its mean actions, or sampled ones with
/// [`EvalSet::stochastic`]). `None` if stopped.
///
/// With `timing`, the same model runs in this process on one observation (batch 1) at every
/// [`TIMING_EVERY`]-th step, for `t_p`; its actions are not used.
///
/// # Errors
/// [`EvalError::Sim`] if the envs cannot be built, [`EvalError::Model`] if the timing model
/// fails.
pub fn evaluate(
    client: &PolicyClient,
    rt: &tokio::runtime::Handle,
    set: &EvalSet,
    stop: &Stop,
    mut timing: Option<&mut PolicyModel>,
) -> Result<Option<Evaluation>, EvalError> {
    let a_max = set.sim.drone.a_max;
    let mut versions = [u64::MAX, 0];
    let mut retries = 0;
    let (mut step, mut inferred, mut infer_time) = (0u64, 0u64, Duration::ZERO);
    let run = run_episodes(set, |venv| {
        if let (Some(model), true) = (timing.as_deref_mut(), step % TIMING_EVERY == 0) {
            let (b, m) = (venv.batch(), venv.batch().maps.len() / venv.len());
            let t = Instant::now();
            model.run(1, &b.maps[..m], &b.states[..STATE_LEN], &b.commands[..COMMAND_LEN])?;
            infer_time += t.elapsed();
            inferred += 1;
        }
        let req = if set.stochastic {
            request_for(venv.batch(), client.name(), ActRequest::MODE_STOCHASTIC, stochastic_seed(set.seed, step))?
        } else {
            request_for(venv.batch(), client.name(), ActRequest::MODE_DETERMINISTIC, 0)?
        };
        step += 1;
        let Some(reply) = act_retrying(client, &req, rt, stop, &mut retries) else { return Ok(None) };
        versions = [versions[0].min(reply.policy_version), versions[1].max(reply.policy_version)];
        Ok(Some(
            (0..venv.len()).map(|i| reply.accel_of(i).map_or([0.0, 0.0], |a| [a[0] / a_max, a[1] / a_max])).collect(),
        ))
    })?;
    Ok(run.map(|r| {
        let decide_ms = if inferred > 0 { ms(infer_time) / inferred as f64 } else { 0.0 };
        let processing = r.processing(decide_ms, inferred, true);
        r.into_evaluation(set.scenario, versions, processing)
    }))
}

/// A model file evaluated on several episode sets: a policy server for it on a loopback
/// session, a client on a second one, [`evaluate`] on each set in turn (with the in-process
/// timing model), and everything shut down again. `progress` hears each set's result as it
/// comes. Returns the policy name and the evaluations (fewer than the sets if stopped).
///
/// # Errors
/// [`EvalError`] if ONNX Runtime, the model, the sessions, the server or an evaluation fail.
pub fn evaluate_model_file(
    model_path: &std::path::Path,
    sets: &[EvalSet],
    stop: &Stop,
    rt: &tokio::runtime::Runtime,
    mut progress: impl FnMut(&Evaluation),
) -> Result<(String, Vec<Evaluation>), EvalError> {
    use dynav_proto::bus;
    dynav_policy::runtime::environment(None)?;
    let mut model = PolicyModel::from_file(model_path, &Default::default())?;
    let name = model.meta().name.clone();
    let (a, b, _) = rt.block_on(bus::loopback_pair())?;
    let close = |srv: Option<dynav_policy::server::Server>| {
        rt.block_on(async {
            if let Some(srv) = srv {
                srv.shutdown().await;
            }
            let _ = b.close().await;
            let _ = a.close().await;
        })
    };
    let srv = match rt.block_on(crate::serve_model(&a, &name, model_path)) {
        Ok(srv) => srv,
        Err(e) => {
            close(None);
            return Err(e);
        }
    };
    let mut run = || -> Result<Vec<Evaluation>, EvalError> {
        let client = PolicyClient::new(&b, &name, std::time::Duration::from_secs(5))?;
        let mut out = Vec::new();
        for set in sets {
            let Some(e) = evaluate(&client, rt.handle(), set, stop, Some(&mut model))? else { break };
            progress(&e);
            out.push(e);
        }
        Ok(out)
    };
    let result = run();
    close(Some(srv));
    Ok((name, result?))
}

/// [`evaluate`] times one in-process inference every this many steps.
pub const TIMING_EVERY: u64 = 5;

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// [`evaluate`] for a hand-written pilot instead of a served policy, on the same episodes.
///
/// # Errors
/// [`EvalError::Sim`] if the envs cannot be built.
pub fn evaluate_pilot(pilot: &Pilot, set: &EvalSet, stop: &Stop) -> Result<Option<Evaluation>, EvalError> {
    let pilot = pilot.clone().for_sim(&set.sim);
    let reads_map = pilot.reads_map();
    // One pilot per env: the FAPP-like one keeps tracks between decisions.
    let mut pilots = vec![pilot; set.envs.clamp(1, set.episodes.max(1))];
    let (mut decisions, mut spent) = (0u64, Duration::ZERO);
    let run = run_episodes(set, |venv| {
        if stop.is_stopped() {
            return Ok(None);
        }
        let t = Instant::now();
        let actions = pilots.iter_mut().enumerate().map(|(i, p)| p.act(venv.env(i))).collect();
        spent += t.elapsed();
        decisions += venv.len() as u64;
        Ok(Some(actions))
    })?;
    Ok(run.map(|r| {
        let decide_ms = if decisions > 0 { ms(spent) / decisions as f64 } else { 0.0 };
        let processing = r.processing(decide_ms, decisions, reads_map);
        r.into_evaluation(set.scenario, [0, 0], processing)
    }))
}

/// What [`run_episodes`] measured.
struct Run {
    summary: Aggregate,
    episodes: Vec<EpisodeMetrics>,
    /// The envs' encoder time and decisions.
    profile: Profile,
    traces: Vec<Trace>,
}

impl Run {
    fn processing(&self, decide_ms: f64, decisions: u64, reads_map: bool) -> Processing {
        let p = &self.profile;
        let encoder_ms = if p.steps > 0 { p.encoder_ns as f64 * 1e-6 / p.steps as f64 } else { 0.0 };
        let t_p_ms = if reads_map { encoder_ms + decide_ms } else { decide_ms };
        Processing { encoder_ms, decide_ms, decisions, t_p_ms }
    }

    fn into_evaluation(self, scenario: Scenario, versions: [u64; 2], processing: Processing) -> Evaluation {
        Evaluation {
            result: ScenarioResult::new(scenario, self.summary, versions, processing),
            episodes: self.episodes,
            traces: self.traces,
        }
    }
}

/// The episode loop shared by policies and pilots: `act` maps the envs (their batch of
/// observations, or for a privileged pilot the envs themselves) to one action per env (in
/// [-1, 1]^2), or `None` to stop.
fn run_episodes(
    set: &EvalSet,
    mut act: impl FnMut(&VecEnv) -> Result<Option<Vec<[f32; 2]>>, EvalError>,
) -> Result<Option<Run>, EvalError> {
    let envs = set.envs.clamp(1, set.episodes.max(1));
    let episodes = set.episodes;
    // Env i runs quota[i] episodes: the first `episodes % envs` envs one more.
    let quota: Vec<usize> = (0..envs).map(|i| episodes / envs + usize::from(i < episodes % envs)).collect();
    let mut venv = VecEnv::new(set.sim.clone(), set.scenario, envs, set.seed, 1)?;
    venv.set_profiling(true);
    // A recorded episode ends with the state before its last step: the env is reset within
    // the step that ends it.
    let mut live: Vec<Option<Trace>> =
        (0..envs).map(|i| (i < set.traces && quota[i] > 0).then(|| Trace::begin(venv.env(i)))).collect();
    let mut traces: Vec<(usize, Trace)> = Vec::new();
    let mut done = vec![Vec::new(); envs];
    while done.iter().zip(&quota).any(|(d, q)| d.len() < *q) {
        let Some(actions) = act(&venv)? else { return Ok(None) };
        let b = venv.step(&actions)?;
        for (i, m) in &b.finished {
            if let Some(mut t) = live[*i].take() {
                t.outcome = Some(m.outcome);
                t.hit = m.hit;
                traces.push((*i, t));
            }
            if done[*i].len() < quota[*i] {
                done[*i].push(m.clone());
                if let Some(p) = &set.progress {
                    (p.0)(done.iter().map(Vec::len).sum(), episodes);
                }
            }
        }
        for (i, t) in live.iter_mut().enumerate() {
            if let Some(t) = t {
                t.record(venv.env(i));
            }
        }
    }
    traces.sort_by_key(|(i, _)| *i);
    let episodes: Vec<EpisodeMetrics> = done.into_iter().flatten().collect();
    Ok(Some(Run {
        summary: aggregate(episodes.iter()),
        episodes,
        profile: venv.profile(),
        traces: traces.into_iter().map(|(_, t)| t).collect(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The progress callback hears every episode of the set once, in order, ending at the total.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn progress_counts_every_episode_up_to_the_total() {
        let heard = Arc::new(std::sync::Mutex::new(Vec::new()));
        let h = heard.clone();
        let set = EvalSet {
            progress: Some(Progress(Arc::new(move |done, all| h.lock().unwrap().push((done, all))))),
            ..EvalSet::new(Arc::new(SimConfig::default()), Scenario::Benchmark(4), 5, 2, 1000)
        };
        evaluate_pilot(&"straight".parse().unwrap(), &set, &Stop::new()).unwrap().unwrap();
        assert_eq!(*heard.lock().unwrap(), (1..=5).map(|d| (d, 5)).collect::<Vec<_>>());
    }

    /// t_p is measured, not assumed: the envs' encoder and the pilot's planning both take time,
    /// and only a pilot that perceives through the map is charged for the encoder.
    #[test]
    #[allow(clippy::unwrap_used)]
    fn processing_time_is_measured_and_charged_by_what_the_method_reads() {
        let sim = Arc::new(SimConfig::default());
        let run = |name: &str| {
            let pilot: Pilot = name.parse().unwrap();
            let set = EvalSet::new(sim.clone(), Scenario::Benchmark(4), 2, 2, 1000);
            evaluate_pilot(&pilot, &set, &Stop::new()).unwrap().unwrap().result
        };
        let straight = run("straight");
        let p = straight.processing;
        assert!(p.decisions > 20, "{p:?}");
        assert!(p.encoder_ms > 0.0 && p.decide_ms > 0.0, "{p:?}");
        assert_eq!(p.t_p_ms, p.decide_ms, "the blind flyer does not read the map");
        let sensor = run("sensor").processing;
        assert!((sensor.t_p_ms - (sensor.encoder_ms + sensor.decide_ms)).abs() < 1e-12, "{sensor:?}");
        assert!(sensor.decide_ms > p.decide_ms, "planning costs more than flying straight: {sensor:?} vs {p:?}");
        let json = serde_json::to_value(&straight).unwrap();
        assert!(json["processing"]["t_p_ms"].as_f64().is_some(), "{json}");
    }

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
