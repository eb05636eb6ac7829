//! The sim service's Prometheus metrics and health (`dynav sim --metrics ADDR`).
//!
//! | metric | type | what |
//! |---|---|---|
//! | `dynav_sim_env_steps_total` | counter | agent steps (one per agent per decision); its rate is env steps/s |
//! | `dynav_sim_episodes_total` | counter | finished episodes, by `outcome` (`success`, `collision`, `timeout`) |
//! | `dynav_sim_success_ratio` | gauge | fraction of the finished episodes that succeeded (0 until one finishes) |
//! | `dynav_sim_policy_failures_total` | counter | decisions whose policy query failed or timed out (the agents braked) |
//! | `dynav_sim_agents` | gauge | agents simulated |
//! | `dynav_zenoh_session_open` | gauge | 1 while [`super::run`]'s Zenoh session is open |
//!
//! Health ([`SimMetrics::health`]): stepping — healthy while the service runs and its last step
//! is more recent than its stall limit (5 s, plus the policy deadline, plus one decision period
//! of wall time at the configured rate).

use crate::env::Outcome;
use dynav_metrics::{Counter, Family, FamilyOf, Gauge, GaugeF64, Labels, Registry, ServiceMetrics, SessionGauge, Unit};
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const STARTING: u8 = 0;
const RUNNING: u8 = 1;
const FINISHED: u8 = 2;
const FAILED: u8 = 3;

/// What the health check reads: the service's phase and when it last stepped.
#[derive(Debug)]
struct Pulse {
    state: AtomicU8,
    /// Since `epoch`, ms.
    last_step_ms: AtomicU64,
    stall_ms: AtomicU64,
    epoch: Instant,
}

/// The metrics of one sim service. Clones share the values; unregistered, they are simply not
/// exposed.
#[derive(Debug, Clone)]
pub struct SimMetrics {
    steps: Counter,
    episodes: FamilyOf<Counter>,
    by_outcome: [Counter; 3],
    successes: Arc<AtomicU64>,
    finished: Arc<AtomicU64>,
    success_ratio: GaugeF64,
    policy_failures: Counter,
    agents: Gauge,
    session: SessionGauge,
    pulse: Arc<Pulse>,
}

impl Default for SimMetrics {
    fn default() -> Self {
        let episodes: FamilyOf<Counter> = Family::new_with_constructor(Counter::default);
        let of = |o: Outcome| -> Counter {
            let labels: Labels = vec![("outcome", o.as_str().to_owned())];
            episodes.get_or_create_owned(&labels)
        };
        let by_outcome = [of(Outcome::Success), of(Outcome::Collision), of(Outcome::Timeout)];
        Self {
            steps: Counter::default(),
            episodes,
            by_outcome,
            successes: Arc::default(),
            finished: Arc::default(),
            success_ratio: GaugeF64::default(),
            policy_failures: Counter::default(),
            agents: Gauge::default(),
            session: SessionGauge::default(),
            pulse: Arc::new(Pulse {
                state: AtomicU8::new(STARTING),
                last_step_ms: AtomicU64::new(0),
                stall_ms: AtomicU64::new(5000),
                epoch: Instant::now(),
            }),
        }
    }
}

impl SimMetrics {
    pub(super) fn session(&self) -> &SessionGauge {
        &self.session
    }

    /// The run starts stepping `agents` agents; a step must follow the previous one within `stall`.
    pub(super) fn running(&self, agents: usize, stall: Duration) {
        self.agents.set(agents as i64);
        let p = &self.pulse;
        p.stall_ms.store(stall.as_millis() as u64, Ordering::SeqCst);
        p.last_step_ms.store(p.epoch.elapsed().as_millis() as u64, Ordering::SeqCst);
        p.state.store(RUNNING, Ordering::SeqCst);
    }

    /// One decision of `agents` agents was stepped.
    pub(super) fn stepped(&self, agents: usize) {
        self.steps.inc_by(agents as u64);
        self.pulse.last_step_ms.store(self.pulse.epoch.elapsed().as_millis() as u64, Ordering::SeqCst);
    }

    /// An episode ended with `outcome`.
    pub(super) fn episode(&self, outcome: Outcome) {
        let i = match outcome {
            Outcome::Success => 0,
            Outcome::Collision => 1,
            Outcome::Timeout => 2,
        };
        self.by_outcome[i].inc();
        let ok = if i == 0 {
            self.successes.fetch_add(1, Ordering::SeqCst) + 1
        } else {
            self.successes.load(Ordering::SeqCst)
        };
        let n = self.finished.fetch_add(1, Ordering::SeqCst) + 1;
        self.success_ratio.set(ok as f64 / n as f64);
    }

    /// A decision's policy query failed.
    pub(super) fn policy_failure(&self) {
        self.policy_failures.inc();
    }

    /// The run ended (`ok`: by its budget or a stop; else with an error).
    pub(super) fn ended(&self, ok: bool) {
        self.pulse.state.store(if ok { FINISHED } else { FAILED }, Ordering::SeqCst);
    }
}

impl ServiceMetrics for SimMetrics {
    /// Registers every metric of the table above.
    fn register(&self, r: &mut Registry) {
        r.register("sim_env_steps", "Agent steps simulated (one per agent per decision)", None, self.steps.clone());
        r.register("sim_episodes", "Finished episodes, by outcome", None, self.episodes.clone());
        r.register(
            "sim_success",
            "Fraction of the finished episodes that succeeded (0 until one finishes)",
            Some(Unit::Other("ratio".into())),
            self.success_ratio.clone(),
        );
        r.register(
            "sim_policy_failures",
            "Decisions whose policy query failed or timed out (the agents braked)",
            None,
            self.policy_failures.clone(),
        );
        r.register("sim_agents", "Agents simulated", None, self.agents.clone());
        self.session.register(r);
    }

    /// Healthy (`Ok`) while stepping; else why not.
    ///
    /// # Errors
    /// A one-line reason: not started yet, stalled (no step within the stall limit), finished or
    /// failed.
    fn health(&self) -> Result<(), String> {
        let p = &self.pulse;
        match p.state.load(Ordering::SeqCst) {
            STARTING => Err("not stepping yet: starting".into()),
            RUNNING => {
                let now = p.epoch.elapsed().as_millis() as u64;
                let since = now.saturating_sub(p.last_step_ms.load(Ordering::SeqCst));
                let limit = p.stall_ms.load(Ordering::SeqCst);
                if since <= limit {
                    Ok(())
                } else {
                    Err(format!(
                        "stalled: no env step for {:.1} s (limit {:.1} s)",
                        since as f64 / 1e3,
                        limit as f64 / 1e3
                    ))
                }
            }
            FINISHED => Err("not stepping: the run finished".into()),
            _ => Err("not stepping: the run failed".into()),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn steps_episodes_and_the_success_ratio_are_counted() {
        let m = SimMetrics::default();
        let mut r = Registry::new();
        m.register(&mut r);
        m.running(4, Duration::from_secs(5));
        m.stepped(4);
        m.stepped(4);
        m.episode(Outcome::Success);
        m.episode(Outcome::Collision);
        m.episode(Outcome::Success);
        m.episode(Outcome::Timeout);
        m.policy_failure();
        let text = r.encode(dynav_metrics::Format::OpenMetrics).unwrap();
        for line in [
            "dynav_sim_env_steps_total 8",
            "dynav_sim_episodes_total{outcome=\"success\"} 2",
            "dynav_sim_episodes_total{outcome=\"collision\"} 1",
            "dynav_sim_episodes_total{outcome=\"timeout\"} 1",
            "dynav_sim_success_ratio 0.5",
            "dynav_sim_policy_failures_total 1",
            "dynav_sim_agents 4",
        ] {
            assert!(text.lines().any(|l| l == line), "{line:?} not in\n{text}");
        }
    }

    #[test]
    fn health_is_stepping() {
        let m = SimMetrics::default();
        assert!(m.health().unwrap_err().contains("starting"));
        m.running(1, Duration::from_millis(50));
        assert_eq!(m.health(), Ok(()));
        std::thread::sleep(Duration::from_millis(120));
        assert!(m.health().unwrap_err().starts_with("stalled: no env step for"), "{:?}", m.health());
        m.stepped(1);
        assert_eq!(m.health(), Ok(()));
        m.ended(true);
        assert!(m.health().unwrap_err().contains("finished"));
        m.ended(false);
        assert!(m.health().unwrap_err().contains("failed"));
    }
}
