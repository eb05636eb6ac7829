//! Rollout workers, SEED-style (DESIGN §1, §7): a worker steps a [`VecEnv`], asks the policy
//! server's `act` queryable for the whole batch of actions each step (stochastic mode, with a
//! per-request seed so a rollout can be reproduced), and publishes a [`RolloutChunk`] of
//! `time_horizon` steps on `dynav/train/rollout/{worker}`.
//!
//! The reply to the observation after a chunk's last step gives the chunk's bootstrap values
//! and the first actions of the next chunk, so no observation is asked about twice. A worker
//! that loses the server keeps retrying (and says so) until it is stopped; the learner sees a
//! silent worker as one that left.

use crate::train::TrainError;
use dynav_eval::ask::{act_retrying, request_for};
use dynav_policy::PolicyClient;
use dynav_proto::bus::ZenohContext;
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest, RolloutChunk, TrainStats};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use dynav_proto::stop::Stop;
use dynav_proto::{cdr, keys};
use dynav_sim::config::SimConfig;
use dynav_sim::env::{EpisodeMetrics, Outcome};
use dynav_sim::privileged::PRIVILEGED_LEN;
use dynav_sim::reward::REWARD_PARTS;
use dynav_sim::scenario::Scenario;
use dynav_sim::vec_env::{episode_seed, VecEnv};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// What one worker runs.
#[derive(Debug, Clone)]
pub struct WorkerSpec {
    /// Worker name (the `{worker}` of its key).
    pub name: String,
    /// Policy to ask.
    pub policy: String,
    /// Envs.
    pub envs: usize,
    /// Threads stepping the envs.
    pub env_threads: usize,
    /// Seed of the envs and of the sampling.
    pub seed: u64,
    /// Steps per chunk.
    pub time_horizon: usize,
    /// Deadline of one act query.
    pub act_timeout: Duration,
    /// Scenario the envs run.
    pub scenario: Scenario,
    /// Stop after this many chunks (`None` = until stopped).
    pub max_chunks: Option<u64>,
    /// Flow control: after this many chunks from one policy version, wait (up to
    /// [`version_wait_limit`]) for the learner's `TrainStats` to announce a newer version. The learner
    /// is the slow part on a small machine; without this the workers' excess chunks go stale
    /// and are dropped, and their CPU time is taken from the learner. `None` = never wait.
    pub chunks_per_version: Option<u64>,
    /// Curriculum: the envs' difficulty rises from 0 to 1 over this many policy versions
    /// ([`curriculum_difficulty`]); `None` = always 1, the worlds as configured.
    pub curriculum_versions: Option<u64>,
    /// Its Prometheus metrics (exposed only where a command registers them).
    pub metrics: crate::metrics::WorkerMetrics,
}

/// The curriculum difficulty of the episodes a worker starts while it flies policy `version`:
/// `version / ramp_versions`, at most 1 (1 without a curriculum).
#[must_use]
pub fn curriculum_difficulty(version: u64, ramp_versions: Option<u64>) -> f32 {
    match ramp_versions {
        Some(n) if n > 0 => (version as f64 / n as f64).min(1.0) as f32,
        _ => 1.0,
    }
}

/// Wait for a newer policy version under [`WorkerSpec::chunks_per_version`] until the worker has
/// seen two versions arrive (so knows nothing of the learner's cycle); after it the worker goes
/// on (a learner that publishes no stats does not stall it for good). Three minutes: the first
/// updates of the `pool = "time"` encoder on 2 cores take over one, and a resumed run's first
/// cycle is as long as any.
pub const VERSION_WAIT: Duration = Duration::from_secs(180);

/// Shortest wait for a newer policy version (see [`version_wait_limit`]).
pub const VERSION_WAIT_MIN: Duration = Duration::from_secs(2);

/// Longest wait for a newer policy version once the learner's cycle is known (see
/// [`version_wait_limit`]).
pub const VERSION_WAIT_MAX: Duration = Duration::from_secs(600);

/// How long a worker that has sent its share of chunks for one version waits for the next
/// version before it goes on: three times the shortest cycle of the learner seen so far (the
/// time between two versions' arrivals: filling a buffer plus one update), within
/// [`VERSION_WAIT_MIN`]..[`VERSION_WAIT_MAX`]; [`VERSION_WAIT`] while no cycle is known.
///
/// When no version comes within a few cycles, a worker is missing (killed, cut off, not yet
/// rescheduled) and the learner waits for chunks that will not come: going on fills its buffer
/// with this worker's chunks instead. The cycle is measured where versions arrive, not by this
/// worker's own waits, and the shortest one is kept. An earlier rule (four shares plus three of
/// the worker's last wait, at most a minute) fed on itself: a worker that went on produced
/// chunks during the update, so it began its next wait late, so its wait was short, so its next
/// limit was short; and an update slower than a minute (the `pool = "time"` encoder on 2 cores:
/// 60-70 s) was never waited for at all. The sanity run then dropped as many chunks as it used,
/// and their rollouts took the learner's CPU. A missing worker lengthens the cycles it is
/// missing from, which the minimum ignores.
pub fn version_wait_limit(shortest_cycle: Option<Duration>) -> Duration {
    match shortest_cycle {
        None => VERSION_WAIT,
        Some(c) => c.saturating_mul(3).clamp(VERSION_WAIT_MIN, VERSION_WAIT_MAX),
    }
}

/// The learner's versions as a worker sees them arrive (in its `TrainStats`): the newest, and
/// the shortest cycle seen: between two successive arrivals, or the learner's own mean.
#[derive(Debug, Default)]
pub struct VersionClock {
    newest: u64,
    arrived: Option<Instant>,
    shortest: Option<Duration>,
}

impl VersionClock {
    /// Notes that the learner announced `version` at `now`, with its mean cycle so far (its
    /// wall time over its updates, when it has made one), so that a worker that joins a running
    /// learner knows its cycle from the first announcement.
    pub fn announce(&mut self, version: u64, now: Instant, mean_cycle: Option<Duration>) {
        if version <= self.newest {
            return;
        }
        let mut keep = |cycle: Duration| self.shortest = Some(self.shortest.map_or(cycle, |s| s.min(cycle)));
        if let Some(c) = mean_cycle {
            keep(c);
        }
        if let Some(before) = self.arrived {
            keep(now.saturating_duration_since(before));
        }
        self.newest = version;
        self.arrived = Some(now);
    }

    /// The newest version announced (0 before any).
    pub fn newest(&self) -> u64 {
        self.newest
    }

    /// The shortest cycle seen, once two versions have arrived.
    pub fn shortest_cycle(&self) -> Option<Duration> {
        self.shortest
    }
}

/// What a worker did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WorkerSummary {
    /// Chunks published.
    pub chunks: u64,
    /// Env steps taken.
    pub env_steps: u64,
    /// Act queries that failed and were retried.
    pub act_retries: u64,
}

/// Appends every env's privileged observation of the current step (for a learner whose critic
/// reads them; ~4 % of a chunk's bytes, so every chunk carries them).
fn push_privileged(venv: &VecEnv, out: &mut Vec<f32>) {
    let mut one = [0.0; PRIVILEGED_LEN];
    for i in 0..venv.len() {
        venv.env(i).privileged(&mut one);
        out.extend_from_slice(&one);
    }
}

fn outcome_code(m: &EpisodeMetrics) -> u8 {
    match m.outcome {
        Outcome::Success => RolloutChunk::OUTCOME_SUCCESS,
        Outcome::Collision => RolloutChunk::OUTCOME_COLLISION,
        Outcome::Timeout => RolloutChunk::OUTCOME_TIMEOUT,
    }
}

/// Runs a worker on `session` until `stop` is set or `max_chunks` chunks are out. Blocking:
/// call it from its own thread; `rt` runs the Zenoh queries.
///
/// # Errors
/// [`TrainError`] if the envs cannot be built or the bus refuses the key.
pub fn run_worker(
    session: &zenoh::Session,
    spec: &WorkerSpec,
    sim: Arc<SimConfig>,
    stop: &Stop,
    rt: &tokio::runtime::Handle,
) -> Result<WorkerSummary, TrainError> {
    let client = PolicyClient::new(session, &spec.policy, spec.act_timeout)?;
    let key = keys::train_rollout(&spec.name)?;
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .priority(Priority::DataLow)
        .wait()
        .zenoh(|| format!("declare a publisher on {key}"))?;
    let a_max = sim.drone.a_max;
    let mut venv = VecEnv::new(sim, spec.scenario, spec.envs, spec.seed, spec.env_threads)?;
    // The first episodes were drawn at difficulty 1; with a curriculum they end at their first
    // collision, success or step limit like any other, and every later episode is drawn at the
    // difficulty of the version the worker flies.
    let mut difficulty = f32::NAN;
    let n = venv.len();
    let t_len = spec.time_horizon.max(1);
    let mut summary = WorkerSummary::default();
    let mut requests = 0u64;
    let mut next_request_seed = || {
        requests += 1;
        episode_seed(spec.seed ^ 0x005E_ED0F_AC75, 0, requests)
    };
    let mut pending: Option<ActReply> = None;
    // The versions the learner announced, and when (flow control).
    let clock = Arc::new(Mutex::new(VersionClock::default()));
    let newest = |c: &Mutex<VersionClock>| c.lock().map(|c| c.newest()).unwrap_or(0);
    let _stats_sub = match spec.chunks_per_version {
        Some(_) => {
            let c = clock.clone();
            Some(
                session
                    .declare_subscriber(keys::TRAIN_STATS)
                    .callback(move |sample| {
                        if let Ok(s) = cdr::decode::<TrainStats>(&sample.payload().to_bytes()) {
                            let mean = (s.updates > 0 && s.wall_time.is_finite() && s.wall_time > 0.0)
                                .then(|| Duration::from_secs_f64(s.wall_time / s.updates as f64));
                            if let Ok(mut c) = c.lock() {
                                c.announce(s.policy_version, Instant::now(), mean);
                            }
                        }
                    })
                    .wait()
                    .zenoh(|| format!("subscribe to {}", keys::TRAIN_STATS))?,
            )
        }
        None => None,
    };
    let (mut version, mut at_version) = (0u64, 0u64);
    tracing::info!(worker = %spec.name, envs = n, scenario = %spec.scenario, "rollout worker started");
    let _running = spec.metrics.running();
    while !stop.is_stopped() && spec.max_chunks.is_none_or(|m| summary.chunks < m) {
        if let Some(cap) = spec.chunks_per_version {
            if at_version >= cap {
                let cycle = clock.lock().ok().and_then(|c| c.shortest_cycle());
                let limit = version_wait_limit(cycle);
                let since = Instant::now();
                while newest(&clock) <= version && since.elapsed() < limit && !stop.is_stopped() {
                    spec.metrics.waiting();
                    std::thread::sleep(Duration::from_millis(5));
                }
                if newest(&clock) <= version && !stop.is_stopped() {
                    tracing::warn!(
                        worker = %spec.name,
                        version,
                        "no newer policy version within {limit:?} (the learner's shortest cycle: {cycle:?}): going \
                         on, another worker may be missing"
                    );
                }
                at_version = 0;
                version = version.max(newest(&clock));
            }
        }
        if spec.curriculum_versions.is_some() {
            let d = curriculum_difficulty(version, spec.curriculum_versions);
            if d != difficulty {
                venv.set_difficulty(d);
                difficulty = d;
                tracing::debug!(worker = %spec.name, version, difficulty = d, "curriculum");
            }
        }
        let map_len = venv.batch().maps.len() / n;
        let (mut successes, retries_before) = (0u64, summary.act_retries);
        let mut c = RolloutChunk {
            worker: spec.name.clone(),
            seq: summary.chunks,
            policy: spec.policy.clone(),
            n_envs: n as u32,
            steps: t_len as u32,
            obstacle_map: Vec::with_capacity(t_len * n * map_len),
            privileged_len: PRIVILEGED_LEN as u32,
            privileged: Vec::with_capacity(t_len * n * PRIVILEGED_LEN),
            ..RolloutChunk::default()
        };
        let mut reward_parts = [0.0f64; REWARD_PARTS.len()];
        for _ in 0..t_len {
            let reply = match pending.take() {
                Some(r) => r,
                None => {
                    let req =
                        request_for(venv.batch(), &spec.policy, ActRequest::MODE_STOCHASTIC, next_request_seed())?;
                    match act_retrying(&client, &req, rt, stop, &mut summary.act_retries) {
                        Some(r) => r,
                        None => return Ok(summary),
                    }
                }
            };
            let b = venv.batch();
            c.obstacle_map.extend_from_slice(&b.maps);
            c.state.extend_from_slice(&b.states);
            c.command.extend_from_slice(&b.commands);
            push_privileged(&venv, &mut c.privileged);
            let actions: Vec<[f32; 2]> = (0..n)
                .map(|i| {
                    let a = reply.accel_of(i).unwrap_or([0.0, 0.0]);
                    [(a[0] / a_max).clamp(-1.0, 1.0), (a[1] / a_max).clamp(-1.0, 1.0)]
                })
                .collect();
            c.action.extend(actions.iter().flatten());
            c.log_prob.extend_from_slice(&reply.log_prob);
            c.value.extend_from_slice(&reply.value);
            c.policy_version.push(reply.policy_version);
            let b = venv.step(&actions)?;
            c.reward.extend_from_slice(&b.rewards);
            for (sum, p) in reward_parts.iter_mut().zip(b.reward_parts) {
                *sum += p;
            }
            c.terminated.extend(b.terminated.iter().map(|&x| x as u8));
            c.truncated.extend(b.truncated.iter().map(|&x| x as u8));
            for (_, m) in &b.finished {
                successes += u64::from(m.outcome == Outcome::Success);
                c.episode_outcome.push(outcome_code(m));
                c.episode_return.push(m.episode_return);
                c.episode_steps.push(m.steps);
                c.episode_speed.push(m.average_speed);
            }
            summary.env_steps += n as u64;
        }
        let req = request_for(venv.batch(), &spec.policy, ActRequest::MODE_STOCHASTIC, next_request_seed())?;
        let Some(reply) = act_retrying(&client, &req, rt, stop, &mut summary.act_retries) else { return Ok(summary) };
        c.bootstrap_value = reply.value.clone();
        c.reward_parts = reward_parts.iter().map(|&p| p as f32).collect();
        let b = venv.batch();
        c.bootstrap_obstacle_map = b.maps.clone();
        c.bootstrap_state = b.states.clone();
        c.bootstrap_command = b.commands.clone();
        push_privileged(&venv, &mut c.bootstrap_privileged);
        pending = Some(reply);
        let oldest = c.policy_version.iter().copied().min().unwrap_or(0);
        if oldest > version {
            (version, at_version) = (oldest, 0);
        }
        at_version += 1;
        c.header = Header::new(now_ns(), spec.name.clone());
        let bytes = cdr::encode(&c).map_err(|source| TrainError::Encode { what: "rollout chunk", source })?;
        publisher.put(bytes).wait().zenoh(|| format!("put a rollout chunk on {key}"))?;
        summary.chunks += 1;
        spec.metrics.chunk((t_len * n) as u64, c.episode_outcome.len() as u64, successes);
        spec.metrics.act_retries(summary.act_retries - retries_before);
    }
    tracing::info!(worker = %spec.name, chunks = summary.chunks, steps = summary.env_steps, "rollout worker stopped");
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curriculum_difficulty_is_the_version_over_the_ramp_capped_at_one() {
        assert_eq!(curriculum_difficulty(0, Some(50)), 0.0);
        assert_eq!(curriculum_difficulty(10, Some(50)), 0.2);
        assert_eq!(curriculum_difficulty(50, Some(50)), 1.0);
        assert_eq!(curriculum_difficulty(400, Some(50)), 1.0);
        assert_eq!(curriculum_difficulty(0, None), 1.0);
        assert_eq!(curriculum_difficulty(0, Some(0)), 1.0);
    }

    #[test]
    fn a_worker_waits_three_of_the_learners_shortest_cycles_within_bounds() {
        let ms = Duration::from_millis;
        // Until two versions have arrived: three minutes.
        assert_eq!(version_wait_limit(None), VERSION_WAIT);
        // A 1.5 s fill and a 0.4 s update: 3 x 1.9 s.
        assert_eq!(version_wait_limit(Some(ms(1900))), ms(5700));
        // The time-pool encoder in one process on 2 cores: 5 s fills, 60 s updates: 195 s, where
        // the old rule's minute cut every update short.
        assert_eq!(version_wait_limit(Some(ms(65_000))), ms(195_000));
        // Fast cycles still wait the floor of 2 s, slow ones at most 10 minutes.
        assert_eq!(version_wait_limit(Some(ms(100))), VERSION_WAIT_MIN);
        assert_eq!(version_wait_limit(Some(Duration::from_secs(400))), VERSION_WAIT_MAX);
        assert_eq!(version_wait_limit(Some(Duration::MAX)), VERSION_WAIT_MAX);
    }

    #[test]
    fn the_version_clock_keeps_the_shortest_cycle_between_new_versions() {
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        let secs = Duration::from_secs;
        let mut c = VersionClock::default();
        assert_eq!((c.newest(), c.shortest_cycle()), (0, None));
        c.announce(1, at(0), None);
        assert_eq!((c.newest(), c.shortest_cycle()), (1, None));
        // Stats repeated for the same version, or an old one arriving late, are no new cycle.
        c.announce(1, at(5), None);
        c.announce(0, at(6), Some(secs(1)));
        c.announce(2, at(65), None);
        assert_eq!((c.newest(), c.shortest_cycle()), (2, Some(secs(65))));
        c.announce(3, at(125), None);
        assert_eq!(c.shortest_cycle(), Some(secs(60)));
        // A cycle a missing worker stretched does not lengthen the limit.
        c.announce(4, at(400), None);
        assert_eq!((c.newest(), c.shortest_cycle()), (4, Some(secs(60))));
        // A version skipped (stats lost) still counts as one cycle.
        c.announce(6, at(450), None);
        assert_eq!((c.newest(), c.shortest_cycle()), (6, Some(secs(50))));
        // A worker joining a running learner knows its cycle from the first announcement: the
        // learner's wall time over its updates.
        let mut late = VersionClock::default();
        late.announce(40, at(0), Some(secs(62)));
        assert_eq!((late.newest(), late.shortest_cycle()), (40, Some(secs(62))));
        late.announce(41, at(70), Some(secs(62)));
        assert_eq!(late.shortest_cycle(), Some(secs(62)));
    }
}
