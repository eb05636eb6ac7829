//! What the server says about its policies: the `dynav/policy/{name}/info` queryable of each
//! served policy (its `PolicyInfo` with the counters so far), and the catch-all queryables on
//! `dynav/policy/*/act` and `dynav/policy/*/info` that answer for names this server does not
//! serve.

use super::{answer_queries, encode, error_reply, Served, ServerError, Shared};
use crate::model::PolicyModel;
use dynav_proto::keys::{self, Key, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActReply, PolicyInfo};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use std::sync::atomic::Ordering;
use std::sync::Arc;

/// What `info` reports for `m` served as `name`, taking at most `max_batch` observations per
/// request (the counters are filled in when asked).
pub(super) fn info_of(name: &str, m: &PolicyModel, max_batch: u32) -> PolicyInfo {
    let meta = m.meta();
    PolicyInfo {
        header: Header::default(),
        policy: name.to_string(),
        version: meta.version,
        preset: meta.preset.clone(),
        a_max: meta.a_max,
        obs_spec: meta.obs_spec.clone(),
        obs_spec_hash: meta.obs_spec_hash.clone(),
        onnx_sha256: m.sha256().to_string(),
        input_names: m.input_names().to_vec(),
        output_names: m.output_names().to_vec(),
        max_batch,
        served_requests: 0,
        served_observations: 0,
    }
}

/// Declares the info queryable of `s` (complete) and starts the task that answers it with the
/// served model's `PolicyInfo`, stamped now, with the requests and observations served so far.
pub(super) async fn spawn(
    session: &zenoh::Session,
    s: &Arc<Served>,
) -> Result<tokio::task::JoinHandle<()>, ServerError> {
    let key = keys::policy(&s.name, PolicyTopic::Info)?;
    let s = s.clone();
    answer_queries(session, key, true, "a queryable", move |query| {
        let mut info = s.info.lock().map(|i| i.clone()).unwrap_or_default();
        info.header = Header::new(now_ns(), "");
        info.served_requests = s.stats.requests.load(Ordering::Relaxed);
        info.served_observations = s.stats.observations.load(Ordering::Relaxed);
        async move {
            let _ = query.reply(query.key_expr().clone(), encode(&info)).await;
        }
    })
    .await
}

/// Answers `dynav/policy/*/{topic}` queries for names this server does not serve: `act` with an
/// `ActReply` of status `STATUS_UNKNOWN_POLICY`, anything else with a Zenoh error reply.
pub(super) async fn catch_all(
    session: &zenoh::Session,
    shared: &Arc<Shared>,
    topic: PolicyTopic,
) -> Result<tokio::task::JoinHandle<()>, ServerError> {
    let key = keys::every_policy(topic);
    let shared = shared.clone();
    answer_queries(session, key, false, "the catch-all queryable", move |query| {
        let shared = shared.clone();
        async move {
            let name = match Key::parse(query.key_expr().as_str()) {
                Ok(Key::Policy { name, .. }) => name,
                _ => return,
            };
            if shared.policies.contains_key(&name) {
                return; // its own queryable answers
            }
            let mut have: Vec<&String> = shared.policies.keys().collect();
            have.sort();
            let msg = format!("no policy named {name:?} is served here (this server serves {have:?})");
            let _ = if topic == PolicyTopic::Act {
                query.reply(query.key_expr().clone(), error_reply(&name, ActReply::STATUS_UNKNOWN_POLICY, msg)).await
            } else {
                query.reply_err(msg.into_bytes()).await
            };
        }
    })
    .await
}
