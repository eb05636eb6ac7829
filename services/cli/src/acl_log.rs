//! Zenoh's access-control refusals as a metric.
//!
//! Zenoh enforces the ACL (`--acl`, `deploy/zenoh/acl.toml`) inside its routing and says what it
//! refused only in its log, at trace level, under the target [`ACL_TARGET`]:
//! `"<subject> on <interface> is unauthorized to Put (ingress) on dynav/agent/7/odom"`, or, for
//! a decision it has cached, `"Using cached result: <subject> is unauthorized to ..."`. The
//! [`layer`] reads those events (and only those: its own filter enables that one target at trace
//! level, whatever `RUST_LOG` says) and counts every refused message into a process-wide
//! family, which every `--metrics` endpoint exposes as
//! `dynav_zenoh_acl_denied_total{action="put", flow="ingress"}` ([`register`]) from the first
//! refusal on (a family without members is not shown).
//!
//! A process without `--acl` has no access-control interceptor, so the layer never sees an event
//! there. With one, zenoh formats one trace event per routed message for the layer (about a
//! microsecond each); the log itself keeps `RUST_LOG`'s level.

use dynav_metrics::{Counter, Family, FamilyOf, Labels, Registry};
use std::fmt::Write as _;
use std::sync::OnceLock;
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::filter::{LevelFilter, Targets};
use tracing_subscriber::layer::{Context, Layer};

/// The tracing target of zenoh's access-control decisions.
pub const ACL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";

/// The metric's name, without the `dynav_` prefix and the `_total` suffix.
pub const DENIED_METRIC: &str = "zenoh_acl_denied";

/// The process-wide counts of refused messages by `action` and `flow` (the tracing subscriber is
/// global, so the counts are too).
fn denied() -> &'static FamilyOf<Counter> {
    static DENIED: OnceLock<FamilyOf<Counter>> = OnceLock::new();
    DENIED.get_or_init(|| Family::new_with_constructor(Counter::default))
}

/// Puts `dynav_zenoh_acl_denied_total{action, flow}` into `registry` (every `--metrics`
/// endpoint does).
pub fn register(registry: &mut Registry) {
    registry.register(
        DENIED_METRIC,
        "Messages Zenoh's access control refused, by message type and direction",
        None,
        denied().clone(),
    );
}

/// How many messages of `action` (`"put"`, `"query"`, `"declare_subscriber"`, ...) in `flow`
/// (`"ingress"`, `"egress"`) this process has refused so far.
pub fn denied_count(action: &str, flow: &str) -> u64 {
    let labels: Labels = vec![("action", action.to_string()), ("flow", flow.to_string())];
    denied().get_or_create(&labels).get()
}

/// A refusal read from one of zenoh's access-control log messages: the message type and the
/// direction, as zenoh writes them (`"Put"`, `"ingress"`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Denial {
    /// The message type, e.g. `Put`, `Query`, `DeclareSubscriber`.
    pub action: String,
    /// `ingress` or `egress`.
    pub flow: String,
}

impl Denial {
    /// The refusal a log message reports, or `None` for any other message (a permitted message,
    /// a subject that matched no rule, a configuration line).
    pub fn parse(message: &str) -> Option<Self> {
        let (_, rest) = message.split_once(" is unauthorized to ")?;
        let (what, _key) = rest.split_once(" on ")?;
        let (action, flow) = match what.split_once(" (") {
            Some((a, f)) => (a, f.strip_suffix(')')?),
            None => (what, "unknown"),
        };
        if action.is_empty() || action.contains(' ') {
            return None;
        }
        Some(Self { action: action.to_string(), flow: flow.to_string() })
    }

    /// The metric's labels: the action in snake case (`DeclareSubscriber` ->
    /// `declare_subscriber`), the flow as it is.
    pub fn labels(&self) -> Labels {
        let mut action = String::with_capacity(self.action.len() + 4);
        for (i, c) in self.action.chars().enumerate() {
            if c.is_ascii_uppercase() && i > 0 {
                action.push('_');
            }
            action.push(c.to_ascii_lowercase());
        }
        vec![("action", action), ("flow", self.flow.clone())]
    }
}

/// The `message` field of an event, formatted.
#[derive(Default)]
struct Message(String);

impl Visit for Message {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
}

/// Counts each refusal zenoh logs (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct DenialCounter;

impl<S: Subscriber> Layer<S> for DenialCounter {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let mut message = Message::default();
        event.record(&mut message);
        if let Some(denial) = Denial::parse(&message.0) {
            denied().get_or_create(&denial.labels()).inc();
        }
    }
}

/// The counting layer with its own filter: zenoh's access-control target at every level,
/// nothing else. Add it beside the log's layer: `registry().with(fmt_layer).with(acl_log::layer())`.
pub fn layer<S>() -> impl Layer<S>
where
    S: Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    DenialCounter.with_filter(Targets::new().with_target(ACL_TARGET, LevelFilter::TRACE))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn both_forms_of_zenoh_refusal_are_read() {
        // As zenoh 1.10 writes them (access_control.rs), subjects and keys made up.
        let first = "AuthSubjectId(3) on lo is unauthorized to Put (ingress) on dynav/agent/7/odom";
        assert_eq!(Denial::parse(first), Some(Denial { action: "Put".into(), flow: "ingress".into() }));
        let cached = "Using cached result: AuthSubjectId(1) is unauthorized to DeclareSubscriber (egress) on \
                      dynav/policy/pilot/update";
        let d = Denial::parse(cached).unwrap();
        assert_eq!(d, Denial { action: "DeclareSubscriber".into(), flow: "egress".into() });
        assert_eq!(d.labels(), vec![("action", "declare_subscriber".to_string()), ("flow", "egress".to_string())]);
        // A key with " on " in it still parses: the first " on " after the action ends it.
        let odd = "x is unauthorized to Query (ingress) on a/on b";
        assert_eq!(Denial::parse(odd).unwrap().action, "Query");
        // No direction written: counted, as "unknown".
        assert_eq!(Denial::parse("x is unauthorized to Reply on k").unwrap().flow, "unknown");
    }

    #[test]
    fn other_access_control_lines_are_not_refusals() {
        for line in [
            "AuthSubjectId(3) on lo is authorized to Put (ingress) on dynav/agent/7/odom",
            "Using cached result: AuthSubjectId(1) is authorized to Query (egress) on k",
            "7f3a did not match any configured ACL subject. Default permission `Deny` will be applied on all messages",
            "is unauthorized to",
            "s is unauthorized to two words (ingress) on k",
        ] {
            assert_eq!(Denial::parse(line), None, "{line}");
        }
    }

    #[test]
    fn the_layer_counts_refusals_logged_under_zenohs_target_only() {
        use tracing_subscriber::layer::SubscriberExt;
        let subscriber = tracing_subscriber::registry().with(layer());
        let before = denied_count("put", "ingress");
        let before_query = denied_count("query", "egress");
        tracing::subscriber::with_default(subscriber, || {
            tracing::trace!(target: "zenoh::net::routing::interceptor::access_control",
                "{} on {} is unauthorized to {} on {}", "AuthSubjectId(2)", "lo", "Put (ingress)", "dynav/agent/7/odom");
            tracing::trace!(target: "zenoh::net::routing::interceptor::access_control",
                "Using cached result: {} is unauthorized to {} on {}", "AuthSubjectId(2)", "Put (ingress)", "k");
            tracing::trace!(target: "zenoh::net::routing::interceptor::access_control",
                "Using cached result: {} is unauthorized to {} on {}", "AuthSubjectId(2)", "Query (egress)", "k");
            // Another target, the same words: not zenoh's decision, not counted.
            tracing::warn!(target: "dynav::elsewhere", "x is unauthorized to OtherTarget (ingress) on k");
        });
        assert_eq!(denied_count("other_target", "ingress"), 0);
        // Other tests of this process may count too, never down: at least these.
        assert!(denied_count("put", "ingress") >= before + 2);
        assert!(denied_count("query", "egress") > before_query);
        let mut registry = Registry::new();
        register(&mut registry);
        let text = registry.encode(dynav_metrics::Format::PrometheusText).unwrap();
        assert!(text.contains("dynav_zenoh_acl_denied_total{action=\"put\",flow=\"ingress\"}"), "{text}");
    }
}
