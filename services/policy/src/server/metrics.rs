//! The policy server's Prometheus metrics and health (`dynav serve --metrics ADDR`).
//!
//! Every series is labelled with the served policy's name (`policy="..."`):
//!
//! | metric | type | what |
//! |---|---|---|
//! | `dynav_policy_inference_seconds` | histogram | ONNX Runtime time of one inference batch |
//! | `dynav_policy_batch_observations` | histogram | observations per inference batch |
//! | `dynav_policy_queue_wait_seconds` | histogram | time an answered request waited for its batch |
//! | `dynav_policy_queue_depth_requests` | gauge | admitted requests not yet in a batch |
//! | `dynav_policy_requests_total` | counter | requests answered with actions |
//! | `dynav_policy_observations_total` | counter | observations answered |
//! | `dynav_policy_errors_total` | counter | requests answered with an error, by `status` (`bad_request`, `overloaded`, `internal`) |
//! | `dynav_policy_version` | gauge | model version served |
//! | `dynav_policy_model_swaps_total` | counter | new models swapped in |
//! | `dynav_policy_models_refused_total` | counter | updates and changed files refused |
//! | `dynav_zenoh_session_open` | gauge | 1 while [`super::run`]'s Zenoh session is open |
//!
//! Health ([`ServerMetrics::health`]): healthy once [`super::start`] has loaded every model and
//! serves them, until [`super::Server::shutdown`].

use dynav_metrics::{
    exponential_buckets, Counter, Family, FamilyOf, Gauge, Histogram, Labels, Registry, ServiceMetrics, Unit,
};
use dynav_proto::msg::dynav_msgs::ActReply;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

const STARTING: u8 = 0;
const SERVING: u8 = 1;
const STOPPED: u8 = 2;

/// Inference time buckets: 25 µs to ~3.3 s, doubling.
fn inference_histogram() -> Histogram {
    Histogram::new(exponential_buckets(25e-6, 2.0, 18))
}

/// Queue wait buckets: 10 µs to ~1.3 s, doubling.
fn wait_histogram() -> Histogram {
    Histogram::new(exponential_buckets(10e-6, 2.0, 18))
}

/// Batch size buckets: 1, 2, 4, ... 4096 observations.
fn batch_histogram() -> Histogram {
    Histogram::new(exponential_buckets(1.0, 2.0, 13))
}

fn counters() -> FamilyOf<Counter> {
    Family::new_with_constructor(Counter::default)
}

fn gauges() -> FamilyOf<Gauge> {
    Family::new_with_constructor(Gauge::default)
}

/// The metrics of a policy server, for all the policies it serves. Clones share the values; a
/// `ServerMetrics` that is never registered is simply not exposed.
#[derive(Debug, Clone)]
pub struct ServerMetrics {
    inference: FamilyOf<Histogram>,
    batch: FamilyOf<Histogram>,
    queue_wait: FamilyOf<Histogram>,
    queue_depth: FamilyOf<Gauge>,
    requests: FamilyOf<Counter>,
    observations: FamilyOf<Counter>,
    errors: FamilyOf<Counter>,
    version: FamilyOf<Gauge>,
    swaps: FamilyOf<Counter>,
    refused: FamilyOf<Counter>,
    session: dynav_metrics::SessionGauge,
    state: Arc<AtomicU8>,
}

impl Default for ServerMetrics {
    fn default() -> Self {
        Self {
            inference: Family::new_with_constructor(inference_histogram),
            batch: Family::new_with_constructor(batch_histogram),
            queue_wait: Family::new_with_constructor(wait_histogram),
            queue_depth: gauges(),
            requests: counters(),
            observations: counters(),
            errors: counters(),
            version: gauges(),
            swaps: counters(),
            refused: counters(),
            session: dynav_metrics::SessionGauge::default(),
            state: Arc::new(AtomicU8::new(STARTING)),
        }
    }
}

impl ServerMetrics {
    pub(super) fn set_serving(&self) {
        self.state.store(SERVING, Ordering::SeqCst);
    }

    pub(super) fn set_stopped(&self) {
        self.state.store(STOPPED, Ordering::SeqCst);
    }

    pub(super) fn session(&self) -> &dynav_metrics::SessionGauge {
        &self.session
    }

    /// The handles of policy `name`, every series created (so that each is exposed from the start).
    pub(super) fn policy(&self, name: &str) -> PolicyMetrics {
        let l = || -> Labels { vec![("policy", name.to_owned())] };
        let status = |s: &str| -> Labels { vec![("policy", name.to_owned()), ("status", s.to_owned())] };
        PolicyMetrics {
            inference: self.inference.get_or_create_owned(&l()),
            batch: self.batch.get_or_create_owned(&l()),
            queue_wait: self.queue_wait.get_or_create_owned(&l()),
            queue_depth: self.queue_depth.get_or_create_owned(&l()),
            requests: self.requests.get_or_create_owned(&l()),
            observations: self.observations.get_or_create_owned(&l()),
            bad_request: self.errors.get_or_create_owned(&status("bad_request")),
            overloaded: self.errors.get_or_create_owned(&status("overloaded")),
            internal: self.errors.get_or_create_owned(&status("internal")),
            version: self.version.get_or_create_owned(&l()),
            swaps: self.swaps.get_or_create_owned(&l()),
            refused: self.refused.get_or_create_owned(&l()),
        }
    }
}

impl ServiceMetrics for ServerMetrics {
    /// Registers every metric of the table above.
    fn register(&self, r: &mut Registry) {
        let requests = || Some(Unit::Other("requests".into()));
        let observations = || Some(Unit::Other("observations".into()));
        r.register(
            "policy_inference",
            "ONNX Runtime time of one inference batch",
            Some(Unit::Seconds),
            self.inference.clone(),
        );
        r.register("policy_batch", "Observations per inference batch", observations(), self.batch.clone());
        r.register(
            "policy_queue_wait",
            "Time an answered request waited in the queue for its batch",
            Some(Unit::Seconds),
            self.queue_wait.clone(),
        );
        r.register("policy_queue_depth", "Admitted requests not yet in a batch", requests(), self.queue_depth.clone());
        r.register("policy_requests", "Act requests answered with actions", None, self.requests.clone());
        r.register("policy_observations", "Observations answered with actions", None, self.observations.clone());
        r.register(
            "policy_errors",
            "Act requests answered with an error, by status (bad_request, overloaded, internal)",
            None,
            self.errors.clone(),
        );
        r.register("policy_version", "Model version served", None, self.version.clone());
        r.register("policy_model_swaps", "New models swapped in", None, self.swaps.clone());
        r.register(
            "policy_models_refused",
            "Policy updates and changed model files refused",
            None,
            self.refused.clone(),
        );
        self.session.register(r);
    }

    /// Healthy (`Ok`) while every model is loaded and served; else why not.
    ///
    /// # Errors
    /// A one-line reason: the models are still loading, or the server stopped.
    fn health(&self) -> Result<(), String> {
        match self.state.load(Ordering::SeqCst) {
            SERVING => Ok(()),
            STARTING => Err("not serving yet: loading the models".into()),
            _ => Err("stopped".into()),
        }
    }
}

/// The metrics of one served policy, as its jobs update them.
#[derive(Debug, Clone)]
pub(super) struct PolicyMetrics {
    pub(super) inference: Histogram,
    pub(super) batch: Histogram,
    pub(super) queue_wait: Histogram,
    pub(super) queue_depth: Gauge,
    pub(super) requests: Counter,
    pub(super) observations: Counter,
    bad_request: Counter,
    overloaded: Counter,
    internal: Counter,
    version: Gauge,
    pub(super) swaps: Counter,
    pub(super) refused: Counter,
}

impl PolicyMetrics {
    /// Counts an error reply of `status` (an `ActReply::STATUS_*`).
    pub(super) fn error(&self, status: u8) {
        match status {
            ActReply::STATUS_BAD_REQUEST => self.bad_request.inc(),
            ActReply::STATUS_OVERLOADED => self.overloaded.inc(),
            _ => self.internal.inc(),
        };
    }

    /// Records the version now served.
    pub(super) fn set_version(&self, version: u64) {
        self.version.set(i64::try_from(version).unwrap_or(i64::MAX));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_series_of_a_policy_exists_from_the_start_and_counts() {
        let m = ServerMetrics::default();
        let mut r = Registry::new();
        m.register(&mut r);
        let p = m.policy("pilot");
        p.set_version(7);
        p.error(ActReply::STATUS_OVERLOADED);
        p.error(ActReply::STATUS_INTERNAL);
        p.inference.observe(0.002);
        p.batch.observe(64.0);
        let text = r.encode(dynav_metrics::Format::OpenMetrics).unwrap();
        for line in [
            "dynav_policy_version{policy=\"pilot\"} 7",
            "dynav_policy_requests_total{policy=\"pilot\"} 0",
            "dynav_policy_queue_depth_requests{policy=\"pilot\"} 0",
            "dynav_policy_inference_seconds_count{policy=\"pilot\"} 1",
            "dynav_policy_batch_observations_bucket{le=\"64.0\",policy=\"pilot\"} 1",
            "dynav_policy_batch_observations_bucket{le=\"32.0\",policy=\"pilot\"} 0",
            "dynav_zenoh_session_open 0",
        ] {
            assert!(text.lines().any(|l| l == line), "{line:?} not in\n{text}");
        }
        // Label order within a series is the family's; check the error series by their parts.
        let errors = |status: &str| {
            text.lines()
                .find(|l| l.starts_with("dynav_policy_errors_total{") && l.contains(&format!("status=\"{status}\"")))
                .unwrap_or_else(|| panic!("no {status} series in\n{text}"))
                .rsplit(' ')
                .next()
                .unwrap()
                .to_string()
        };
        assert_eq!(
            (errors("bad_request"), errors("overloaded"), errors("internal")),
            ("0".into(), "1".into(), "1".into())
        );
    }

    #[test]
    fn health_follows_the_server() {
        let m = ServerMetrics::default();
        assert!(m.health().unwrap_err().contains("loading"));
        let clone = m.clone();
        clone.set_serving();
        assert_eq!(m.health(), Ok(()));
        clone.set_stopped();
        assert_eq!(m.health(), Err("stopped".into()));
    }
}
