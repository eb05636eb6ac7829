//! dynav-metrics: what a dynav service needs to be watched by Prometheus.
//!
//! * [`Registry`]: the service's metrics, through the maintained Prometheus client crate
//!   [`prometheus_client`]. Every name gets the `dynav_` prefix, and a unit given at registration
//!   becomes the name's suffix, as OpenMetrics wants it: `registry.histogram("policy_inference",
//!   ..., Some(Unit::Seconds), ...)` is exposed as `dynav_policy_inference_seconds`; counters end
//!   in `_total` (added by the encoder, never by the caller).
//! * [`SessionGauge`]: the one metric every service has, `dynav_zenoh_session_open` (1 while its
//!   Zenoh session is open).
//! * [`http::Endpoint`]: a small HTTP/1.1 responder on [`tokio::net::TcpListener`] serving
//!   `GET /metrics` (OpenMetrics text when the scraper asks for it, as Prometheus does, else the
//!   Prometheus text format 0.0.4) and `GET /healthz` (200 `ok`, or 503 with a one-line reason
//!   from the service's health callback). It stops when the future it is given completes.
//!
//! A service library defines its metrics as a struct of handles (cheap clones of shared atomics)
//! with a `register(&self, &mut Registry)` method and updates them as it runs; unregistered
//! handles work the same and are simply never exposed. The command line builds the registry,
//! registers what the service has, binds the endpoint (`--metrics ADDR`) and runs it beside the
//! service:
//!
//! ```
//! use dynav_metrics::{http::Endpoint, Registry, Unit};
//! # async fn example() -> Result<(), dynav_metrics::http::HttpError> {
//! let mut registry = Registry::new();
//! let requests = registry.counter("example_requests", "Requests answered", None);
//! let latency = registry.histogram(
//!     "example_latency",
//!     "Time to answer one request",
//!     Some(Unit::Seconds),
//!     dynav_metrics::exponential_buckets(1e-4, 2.0, 12),
//! );
//! requests.inc();
//! latency.observe(0.003);
//! // Healthy while this returns Ok; an Err's text is the 503's one-line reason.
//! let health = || Ok(());
//! let endpoint = Endpoint::bind("127.0.0.1:0".parse().expect("addr"), registry, health).await?;
//! println!("metrics on http://{}/metrics", endpoint.local_addr());
//! // Serves until the future completes: here at once; a service passes its stop request.
//! endpoint.serve(std::future::ready(())).await;
//! # Ok(()) }
//! ```

pub mod http;

use std::sync::atomic::AtomicU64;

pub use prometheus_client;
pub use prometheus_client::metrics::counter::Counter;
pub use prometheus_client::metrics::family::Family;
pub use prometheus_client::metrics::gauge::Gauge;
pub use prometheus_client::metrics::histogram::{exponential_buckets, linear_buckets, Histogram};
pub use prometheus_client::registry::Unit;

/// The prefix of every dynav metric name (`dynav_...`).
pub const PREFIX: &str = "dynav";

/// A gauge holding an `f64` (seconds, ratios), stored in an atomic `u64`.
pub type GaugeF64 = Gauge<f64, AtomicU64>;

/// The labels of one member of a [`Family`]: `(name, value)` pairs, e.g. `[("policy", name)]`.
pub type Labels = Vec<(&'static str, String)>;

/// A family of metrics of type `M` by [`Labels`], each new member made by a plain function (so
/// that histogram families know their buckets).
pub type FamilyOf<M> = Family<Labels, M, fn() -> M>;

/// Errors of the metrics crate.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// The registry could not be written as text (a metric's encoder failed).
    #[error("cannot encode the metrics as text")]
    Encode(#[from] std::fmt::Error),
}

/// The two text formats `/metrics` answers in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// OpenMetrics 1.0.0 text (`application/openmetrics-text`), ending in `# EOF`.
    OpenMetrics,
    /// The Prometheus text format 0.0.4 (`text/plain`), for scrapers that do not ask for
    /// OpenMetrics (curl, older agents).
    PrometheusText,
}

impl Format {
    /// The `Content-Type` of a response in this format.
    pub fn content_type(self) -> &'static str {
        match self {
            Format::OpenMetrics => "application/openmetrics-text; version=1.0.0; charset=utf-8",
            Format::PrometheusText => prometheus_client::encoding::prometheus_text::CONTENT_TYPE,
        }
    }

    /// The format to answer a request with this `Accept` header in: OpenMetrics if it names
    /// `application/openmetrics-text` (with a q-value above 0), else the Prometheus text format.
    pub fn negotiate(accept: Option<&str>) -> Format {
        let wants_openmetrics = accept.is_some_and(|a| {
            a.split(',').any(|item| {
                let mut parts = item.split(';').map(str::trim);
                let media = parts.next().unwrap_or_default();
                let refused = parts
                    .any(|p| p.strip_prefix("q=").and_then(|q| q.trim().parse::<f32>().ok()).is_some_and(|q| q <= 0.0));
                media.eq_ignore_ascii_case("application/openmetrics-text") && !refused
            })
        });
        if wants_openmetrics {
            Format::OpenMetrics
        } else {
            Format::PrometheusText
        }
    }
}

/// What every service's metrics do for its endpoint: put themselves into a [`Registry`], and
/// judge the service's health for `/healthz` (`Ok`, or a one-line reason). Clones share the
/// values, so the endpoint's clone reads what the service updates.
pub trait ServiceMetrics: Clone + Send + Sync + 'static {
    /// Adds every metric to `r`.
    fn register(&self, r: &mut Registry);

    /// Healthy (`Ok`), or why not in one line.
    ///
    /// # Errors
    /// The reason the service is not healthy.
    fn health(&self) -> Result<(), String>;
}

/// A service's metrics, named `dynav_<name>[_<unit>]`.
///
/// Fill it before it is served: the endpoint takes it by value and only reads it. The metric
/// handles it returns are clones of what it holds, so updating them updates what is served.
#[derive(Debug)]
pub struct Registry {
    inner: prometheus_client::registry::Registry,
}

impl Default for Registry {
    fn default() -> Self {
        Self::new()
    }
}

impl Registry {
    /// An empty registry with the `dynav` prefix.
    pub fn new() -> Self {
        Self { inner: prometheus_client::registry::Registry::with_prefix(PREFIX) }
    }

    /// Registers any metric (a [`Family`], a metric built by hand) as `dynav_<name>[_<unit>]`.
    /// `help` is one line without a final full stop (the encoder adds it). A counter's `name`
    /// must not end in `_total`.
    pub fn register(
        &mut self,
        name: &str,
        help: &str,
        unit: Option<Unit>,
        metric: impl prometheus_client::registry::Metric,
    ) {
        match unit {
            Some(u) => self.inner.register_with_unit(name, help, u, metric),
            None => self.inner.register(name, help, metric),
        }
    }

    /// A new counter, registered as `dynav_<name>[_<unit>]_total`.
    pub fn counter(&mut self, name: &str, help: &str, unit: Option<Unit>) -> Counter {
        let c = Counter::default();
        self.register(name, help, unit, c.clone());
        c
    }

    /// A new integer gauge, registered as `dynav_<name>[_<unit>]`.
    pub fn gauge(&mut self, name: &str, help: &str, unit: Option<Unit>) -> Gauge {
        let g = Gauge::default();
        self.register(name, help, unit, g.clone());
        g
    }

    /// A new `f64` gauge, registered as `dynav_<name>[_<unit>]`.
    pub fn gauge_f64(&mut self, name: &str, help: &str, unit: Option<Unit>) -> GaugeF64 {
        let g = GaugeF64::default();
        self.register(name, help, unit, g.clone());
        g
    }

    /// A new histogram with these bucket upper bounds (`+Inf` is added), registered as
    /// `dynav_<name>[_<unit>]` (`_bucket`, `_sum`, `_count`).
    pub fn histogram(
        &mut self,
        name: &str,
        help: &str,
        unit: Option<Unit>,
        buckets: impl IntoIterator<Item = f64>,
    ) -> Histogram {
        let h = Histogram::new(buckets);
        self.register(name, help, unit, h.clone());
        h
    }

    /// The registry as text in `format`.
    ///
    /// # Errors
    /// [`MetricsError::Encode`] if a metric's encoder fails (the text writer itself cannot).
    pub fn encode(&self, format: Format) -> Result<String, MetricsError> {
        let mut out = String::new();
        match format {
            Format::OpenMetrics => prometheus_client::encoding::text::encode(&mut out, &self.inner)?,
            Format::PrometheusText => prometheus_client::encoding::prometheus_text::encode(&mut out, &self.inner)?,
        }
        Ok(out)
    }

    /// The prometheus-client registry inside, for what this wrapper does not offer (collectors,
    /// sub-registries). Names registered there get the `dynav_` prefix too.
    pub fn inner_mut(&mut self) -> &mut prometheus_client::registry::Registry {
        &mut self.inner
    }
}

/// `dynav_zenoh_session_open`: 1 while the service's Zenoh session is open, 0 before it opens
/// and once it is closed. The code that opens and closes the session sets it.
#[derive(Debug, Clone, Default)]
pub struct SessionGauge(Gauge);

impl SessionGauge {
    /// Name of the metric (without the `dynav_` prefix).
    pub const NAME: &'static str = "zenoh_session_open";

    /// Registers it.
    pub fn register(&self, registry: &mut Registry) {
        registry.register(Self::NAME, "1 while this service's Zenoh session is open, else 0", None, self.0.clone());
    }

    /// Records that the session is open (`true`) or closed.
    pub fn set_open(&self, open: bool) {
        self.0.set(i64::from(open));
    }

    /// Whether it says the session is open.
    pub fn is_open(&self) -> bool {
        self.0.get() == 1
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn counter_gauge_and_histogram_are_exposed_with_the_prefix_and_their_units() {
        let mut r = Registry::new();
        let c = r.counter("test_requests", "Requests answered", None);
        let g = r.gauge("test_queue_depth", "Requests waiting", Some(Unit::Other("requests".into())));
        let f = r.gauge_f64("test_age", "Age of the newest sample", Some(Unit::Seconds));
        let h = r.histogram("test_latency", "Time per request", Some(Unit::Seconds), [0.001, 0.01, 0.1]);
        c.inc_by(3);
        g.set(7);
        f.set(0.25);
        // Binary fractions, so that the sum is exact.
        for v in [0.0009765625, 0.0078125, 0.0078125, 4.0] {
            h.observe(v);
        }
        let om = r.encode(Format::OpenMetrics).unwrap();
        let expected = "\
# HELP dynav_test_requests Requests answered.
# TYPE dynav_test_requests counter
dynav_test_requests_total 3
# HELP dynav_test_queue_depth_requests Requests waiting.
# TYPE dynav_test_queue_depth_requests gauge
# UNIT dynav_test_queue_depth_requests requests
dynav_test_queue_depth_requests 7
# HELP dynav_test_age_seconds Age of the newest sample.
# TYPE dynav_test_age_seconds gauge
# UNIT dynav_test_age_seconds seconds
dynav_test_age_seconds 0.25
# HELP dynav_test_latency_seconds Time per request.
# TYPE dynav_test_latency_seconds histogram
# UNIT dynav_test_latency_seconds seconds
dynav_test_latency_seconds_sum 4.0166015625
dynav_test_latency_seconds_count 4
dynav_test_latency_seconds_bucket{le=\"0.001\"} 1
dynav_test_latency_seconds_bucket{le=\"0.01\"} 3
dynav_test_latency_seconds_bucket{le=\"0.1\"} 3
dynav_test_latency_seconds_bucket{le=\"+Inf\"} 4
# EOF
";
        assert_eq!(om, expected);
        // The Prometheus text format: the same samples, no UNIT lines and no EOF marker.
        let text = r.encode(Format::PrometheusText).unwrap();
        for line in [
            "# TYPE dynav_test_requests_total counter",
            "dynav_test_requests_total 3",
            "dynav_test_queue_depth_requests 7",
            "dynav_test_age_seconds 0.25",
            "# TYPE dynav_test_latency_seconds histogram",
            "dynav_test_latency_seconds_bucket{le=\"+Inf\"} 4",
            "dynav_test_latency_seconds_count 4",
        ] {
            assert!(text.lines().any(|l| l == line), "{line:?} not in\n{text}");
        }
        assert!(!text.contains("# EOF") && !text.contains("# UNIT"), "{text}");
    }

    #[test]
    fn families_expose_one_series_per_label_value() {
        let mut r = Registry::new();
        let fam: FamilyOf<Histogram> = Family::new_with_constructor(|| Histogram::new([1.0, 2.0]));
        r.register("test_batch", "Observations per batch", Some(Unit::Other("observations".into())), fam.clone());
        fam.get_or_create_owned(&vec![("policy", "a".to_string())]).observe(1.0);
        fam.get_or_create_owned(&vec![("policy", "b\"x".to_string())]).observe(3.0);
        let om = r.encode(Format::OpenMetrics).unwrap();
        assert!(om.contains("dynav_test_batch_observations_count{policy=\"a\"} 1\n"), "{om}");
        assert!(om.contains("dynav_test_batch_observations_bucket{le=\"1.0\",policy=\"a\"} 1\n"), "{om}");
        // Label values are escaped.
        assert!(om.contains("dynav_test_batch_observations_bucket{le=\"+Inf\",policy=\"b\\\"x\"} 1\n"), "{om}");
    }

    #[test]
    fn the_session_gauge_follows_the_session() {
        let mut r = Registry::new();
        let s = SessionGauge::default();
        s.register(&mut r);
        assert!(!s.is_open());
        assert!(r.encode(Format::OpenMetrics).unwrap().contains("\ndynav_zenoh_session_open 0\n"));
        s.set_open(true);
        assert!(s.is_open());
        assert!(r.encode(Format::OpenMetrics).unwrap().contains("\ndynav_zenoh_session_open 1\n"));
        s.set_open(false);
        assert!(r.encode(Format::PrometheusText).unwrap().contains("\ndynav_zenoh_session_open 0\n"));
    }

    #[test]
    fn openmetrics_is_served_to_whoever_asks_for_it() {
        // What Prometheus 2.x sends.
        let prom = "application/openmetrics-text;version=1.0.0,application/openmetrics-text;version=0.0.1;q=0.75,\
                    text/plain;version=0.0.4;q=0.5,*/*;q=0.1";
        assert_eq!(Format::negotiate(Some(prom)), Format::OpenMetrics);
        assert_eq!(Format::negotiate(Some("Application/OpenMetrics-Text")), Format::OpenMetrics);
        assert_eq!(Format::negotiate(None), Format::PrometheusText);
        assert_eq!(Format::negotiate(Some("*/*")), Format::PrometheusText);
        assert_eq!(Format::negotiate(Some("text/plain")), Format::PrometheusText);
        assert_eq!(Format::negotiate(Some("application/openmetrics-text;q=0, text/plain")), Format::PrometheusText);
        assert!(Format::OpenMetrics.content_type().starts_with("application/openmetrics-text; version=1.0.0"));
        assert!(Format::PrometheusText.content_type().starts_with("text/plain; version=0.0.4"));
    }
}
