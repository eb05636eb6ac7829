//! The training services' Prometheus metrics and health (`dynav train [learner|worker]
//! --metrics ADDR`).
//!
//! Learner ([`LearnerMetrics`], updated from every update's `TrainStats`):
//!
//! | metric | type | what |
//! |---|---|---|
//! | `dynav_learner_updates_total` | counter | PPO updates done in this process |
//! | `dynav_learner_env_steps` | gauge | env steps learned from over the run (resumed runs included) |
//! | `dynav_learner_env_steps_per_second` | gauge | the last update's env steps per second |
//! | `dynav_learner_policy_version` | gauge | version of the policy published last |
//! | `dynav_learner_success_ratio` | gauge | success of the episodes of the last update's buffer |
//! | `dynav_learner_collision_ratio` | gauge | their collisions |
//! | `dynav_learner_mean_return` | gauge | their mean return |
//! | `dynav_learner_chunks_dropped_total` | counter | rollout chunks dropped (stale, invalid, of another policy) |
//!
//! Worker ([`WorkerMetrics`]): `dynav_worker_env_steps_total`, `dynav_worker_chunks_total`
//! (published), `dynav_worker_episodes_total` and `dynav_worker_successes_total` (their ratio
//! is the success rate), `dynav_worker_act_retries_total` (failed act queries, retried).
//!
//! Health: the learner is healthy while it runs and has updated (or started) within
//! [`LearnerMetrics::STALL`]; a worker while it runs and has published a chunk (or started)
//! within [`WorkerMetrics::STALL`].

use dynav_metrics::{Counter, Gauge, GaugeF64, Registry, ServiceMetrics, SessionGauge, Unit};
use dynav_proto::msg::dynav_msgs::TrainStats;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// When a service last showed life, for its health check.
#[derive(Debug)]
struct Pulse {
    epoch: Instant,
    /// ms since `epoch`.
    last_ms: AtomicU64,
    running: AtomicBool,
}

impl Default for Pulse {
    fn default() -> Self {
        Self { epoch: Instant::now(), last_ms: AtomicU64::new(0), running: AtomicBool::new(false) }
    }
}

impl Pulse {
    fn set_running(&self, on: bool) {
        self.running.store(on, Ordering::Relaxed);
        self.beat();
    }

    fn beat(&self) {
        self.last_ms.store(self.epoch.elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    fn health(&self, what: &str, stall: Duration) -> Result<(), String> {
        if !self.running.load(Ordering::Relaxed) {
            return Err(format!("the {what} is not running"));
        }
        let idle = self.epoch.elapsed().saturating_sub(Duration::from_millis(self.last_ms.load(Ordering::Relaxed)));
        if idle > stall {
            return Err(format!("the {what} has made no progress for {:.0} s", idle.as_secs_f64()));
        }
        Ok(())
    }
}

/// The learner's metrics. Clones share the values; unregistered, they are simply not exposed.
#[derive(Debug, Clone, Default)]
pub struct LearnerMetrics {
    updates: Counter,
    env_steps: Gauge,
    steps_per_s: GaugeF64,
    version: Gauge,
    success: GaugeF64,
    collision: GaugeF64,
    mean_return: GaugeF64,
    chunks_dropped: Counter,
    dropped_seen: Arc<AtomicU64>,
    /// 1 while the learner's Zenoh session is open (set by the command that opens it).
    pub session: SessionGauge,
    pulse: Arc<Pulse>,
}

impl LearnerMetrics {
    /// Longest time between updates that still counts as healthy (an update of the default
    /// recipe takes 10-30 s on 2 cores; evaluations and checkpoints add to it).
    pub const STALL: Duration = Duration::from_secs(600);

    /// The learner runs until the returned guard is dropped.
    pub fn running(&self) -> Running {
        Running::new(&self.pulse)
    }

    /// One update's statistics.
    pub fn observe(&self, s: &TrainStats) {
        self.updates.inc();
        self.env_steps.set(s.env_steps as i64);
        self.steps_per_s.set(s.env_steps_per_s as f64);
        self.version.set(s.policy_version as i64);
        self.success.set(s.success_rate as f64);
        self.collision.set(s.collision_rate as f64);
        self.mean_return.set(s.mean_return as f64);
        let before = self.dropped_seen.swap(s.chunks_dropped, Ordering::Relaxed);
        self.chunks_dropped.inc_by(s.chunks_dropped.saturating_sub(before));
        self.pulse.beat();
    }
}

impl ServiceMetrics for LearnerMetrics {
    /// Adds every metric to `r`.
    fn register(&self, r: &mut Registry) {
        r.register("learner_updates", "PPO updates done in this process", None, self.updates.clone());
        r.register("learner_env_steps", "Env steps learned from over the run", None, self.env_steps.clone());
        r.register(
            "learner_env_steps_per_second",
            "Env steps per second of the last update",
            None,
            self.steps_per_s.clone(),
        );
        r.register("learner_policy_version", "Version of the policy published last", None, self.version.clone());
        r.register(
            "learner_success",
            "Success of the episodes in the last update's buffer",
            Some(Unit::Other("ratio".into())),
            self.success.clone(),
        );
        r.register(
            "learner_collision",
            "Collisions of the episodes in the last update's buffer",
            Some(Unit::Other("ratio".into())),
            self.collision.clone(),
        );
        r.register("learner_mean_return", "Mean return of those episodes", None, self.mean_return.clone());
        r.register(
            "learner_chunks_dropped",
            "Rollout chunks dropped (stale, invalid, of another policy)",
            None,
            self.chunks_dropped.clone(),
        );
        self.session.register(r);
    }

    /// Healthy (`Ok`) while running and updating; else why not.
    ///
    /// # Errors
    /// A one-line reason.
    fn health(&self) -> Result<(), String> {
        self.pulse.health("learner", Self::STALL)
    }
}

/// A rollout worker's metrics. Clones share the values; unregistered, they are not exposed.
#[derive(Debug, Clone, Default)]
pub struct WorkerMetrics {
    env_steps: Counter,
    chunks: Counter,
    episodes: Counter,
    successes: Counter,
    act_retries: Counter,
    /// 1 while the worker's Zenoh session is open (set by the command that opens it).
    pub session: SessionGauge,
    pulse: Arc<Pulse>,
}

impl WorkerMetrics {
    /// Longest time between two published chunks that still counts as healthy (a worker
    /// waiting within its bounded wait for the learner's next version counts as alive too: see
    /// [`WorkerMetrics::waiting`]).
    pub const STALL: Duration = Duration::from_secs(120);

    /// The worker runs until the returned guard is dropped.
    pub fn running(&self) -> Running {
        Running::new(&self.pulse)
    }

    /// A chunk of `steps` env steps was published, with `episodes` finished episodes of which
    /// `successes` reached the goal.
    pub fn chunk(&self, steps: u64, episodes: u64, successes: u64) {
        self.chunks.inc();
        self.env_steps.inc_by(steps);
        self.episodes.inc_by(episodes);
        self.successes.inc_by(successes);
        self.pulse.beat();
    }

    /// The worker is waiting, within its bounded wait, for the learner's next version: alive.
    pub fn waiting(&self) {
        self.pulse.beat();
    }

    /// `n` more act queries failed and were retried.
    pub fn act_retries(&self, n: u64) {
        self.act_retries.inc_by(n);
    }
}

impl ServiceMetrics for WorkerMetrics {
    /// Adds every metric to `r`.
    fn register(&self, r: &mut Registry) {
        r.register("worker_env_steps", "Env steps taken", None, self.env_steps.clone());
        r.register("worker_chunks", "Rollout chunks published", None, self.chunks.clone());
        r.register("worker_episodes", "Episodes finished", None, self.episodes.clone());
        r.register("worker_successes", "Episodes that reached the goal", None, self.successes.clone());
        r.register("worker_act_retries", "Act queries that failed and were retried", None, self.act_retries.clone());
        self.session.register(r);
    }

    /// Healthy (`Ok`) while running and publishing; else why not.
    ///
    /// # Errors
    /// A one-line reason.
    fn health(&self) -> Result<(), String> {
        self.pulse.health("worker", Self::STALL)
    }
}

/// Marks a service running (for its health) for as long as it lives, and stopped when dropped,
/// however the service's loop ends.
#[derive(Debug)]
pub struct Running(Arc<Pulse>);

impl Running {
    fn new(pulse: &Arc<Pulse>) -> Self {
        pulse.set_running(true);
        Self(pulse.clone())
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.0.set_running(false);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dynav_metrics::Format;
    use dynav_proto::msg::std_msgs::Header;

    fn value(text: &str, name: &str) -> f64 {
        text.lines()
            .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in\n{text}"))
    }

    #[test]
    fn the_learner_exposes_each_update() {
        let m = LearnerMetrics::default();
        let mut r = Registry::new();
        m.register(&mut r);
        assert!(m.health().unwrap_err().contains("not running"));
        let running = m.running();
        assert!(m.health().is_ok());
        let mut s = TrainStats { header: Header::new(0, "learner"), ..TrainStats::default() };
        (s.env_steps, s.policy_version, s.success_rate, s.chunks_dropped) = (20480, 3, 0.25, 2);
        m.observe(&s);
        s.chunks_dropped = 5;
        m.observe(&s);
        let text = r.encode(Format::PrometheusText).unwrap();
        assert_eq!(value(&text, "dynav_learner_updates_total"), 2.0);
        assert_eq!(value(&text, "dynav_learner_env_steps"), 20480.0);
        assert_eq!(value(&text, "dynav_learner_policy_version"), 3.0);
        assert_eq!(value(&text, "dynav_learner_success_ratio"), 0.25);
        assert_eq!(value(&text, "dynav_learner_chunks_dropped_total"), 5.0, "the run's count, not a sum of counts");
        drop(running);
        assert!(m.health().is_err());
    }

    #[test]
    fn a_worker_counts_its_chunks_and_stalls_show() {
        let m = WorkerMetrics::default();
        let mut r = Registry::new();
        m.register(&mut r);
        let _running = m.running();
        m.chunk(1024, 3, 2);
        m.chunk(1024, 1, 0);
        m.act_retries(1);
        let text = r.encode(Format::PrometheusText).unwrap();
        assert_eq!(value(&text, "dynav_worker_env_steps_total"), 2048.0);
        assert_eq!(value(&text, "dynav_worker_chunks_total"), 2.0);
        assert_eq!(value(&text, "dynav_worker_successes_total"), 2.0);
        assert_eq!(value(&text, "dynav_worker_act_retries_total"), 1.0);
        assert!(m.health().is_ok());
    }

    #[test]
    fn no_progress_for_longer_than_the_stall_limit_is_unhealthy() {
        let Some(epoch) = Instant::now().checked_sub(Duration::from_secs(10)) else { return };
        let p = Pulse { epoch, last_ms: AtomicU64::new(0), running: AtomicBool::new(true) };
        let e = p.health("worker", Duration::from_secs(5)).unwrap_err();
        assert!(e.contains("no progress for 10 s"), "{e}");
        assert!(p.health("worker", Duration::from_secs(60)).is_ok());
    }
}
