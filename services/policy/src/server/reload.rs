//! Reload: new models for the served policies, and the status events that report them.
//!
//! * `dynav/policy/*/update` (subscribed): a `PolicyUpdate` whose SHA-256 (if it has one)
//!   matches its ONNX bytes is loaded, on a blocking thread, as a candidate for the policy its
//!   key names.
//! * the model file of each policy is polled every `watch` interval; a file that changed and then
//!   stayed the same for one interval is loaded as a candidate.
//! * a candidate that loads and passes [`check_swap`] is queued for the inference thread, which
//!   swaps it in between batches; anything else is refused. Both are published on
//!   `dynav/policy/{name}/status` (`EVENT_LOADED`, `EVENT_REFUSED` with the reason), as are
//!   `EVENT_SERVING` at start-up and `EVENT_STOPPED` at the end.

use super::{encode, Served, ServerError, Shared, Work};
use crate::model::{ModelError, ModelOptions, PolicyModel};
use dynav_proto::bus::ZenohContext;
use dynav_proto::cdr;
use dynav_proto::keys::{self, Key, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{PolicyInfo, PolicyStatus, PolicyUpdate};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, SystemTime};
use zenoh::Wait;

/// Declares the status publisher of policy `name`.
pub(super) async fn declare_status(
    session: &zenoh::Session,
    name: &str,
) -> Result<zenoh::pubsub::Publisher<'static>, ServerError> {
    // Status events are rare and an operator (or a test) must see every one: block rather
    // than drop them when the act traffic fills the transmit queue (a put drops by default).
    let status_key = keys::policy(name, PolicyTopic::Status)?;
    Ok(session
        .declare_publisher(status_key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .zenoh(|| format!("declare a publisher on {status_key}"))?)
}

/// Logs a status event of `s` and publishes it on its status key.
pub(super) fn publish_status(s: &Served, event: u8, version: u64, detail: String) {
    match event {
        PolicyStatus::EVENT_REFUSED => tracing::warn!(policy = %s.name, version, "{detail}"),
        _ => tracing::info!(policy = %s.name, version, "{detail}"),
    }
    let msg = PolicyStatus { header: Header::new(now_ns(), ""), policy: s.name.clone(), event, version, detail };
    if let Err(e) = s.status.put(encode(&msg)).wait() {
        tracing::warn!("cannot publish status: {e}");
    }
}

/// Subscribes to `dynav/policy/*/update` and starts the task that applies each update to the
/// served policy its key names (others are ignored), one at a time.
pub(super) async fn spawn_updates(
    session: &zenoh::Session,
    shared: &Arc<Shared>,
    opts: &ModelOptions,
) -> Result<tokio::task::JoinHandle<()>, ServerError> {
    let update_keys = keys::every_policy(PolicyTopic::Update);
    let updates =
        session.declare_subscriber(update_keys.clone()).await.zenoh(|| format!("subscribe to {update_keys}"))?;
    let shared = shared.clone();
    let opts = opts.clone();
    Ok(tokio::spawn(async move {
        while let Ok(sample) = updates.recv_async().await {
            let Ok(Key::Policy { name, .. }) = Key::parse(sample.key_expr().as_str()) else { continue };
            let Some(s) = shared.policies.get(&name).cloned() else { continue };
            let bytes = sample.payload().to_bytes().into_owned();
            let opts = opts.clone();
            let _ = tokio::task::spawn_blocking(move || apply_update(&s, &bytes, &opts)).await;
        }
    }))
}

/// Starts one task per served policy that polls its model file every `every`.
pub(super) fn spawn_watchers(
    shared: &Arc<Shared>,
    every: Duration,
    opts: &ModelOptions,
) -> Vec<tokio::task::JoinHandle<()>> {
    shared.policies.values().map(|s| tokio::spawn(watch_file(shared.clone(), s.clone(), every, opts.clone()))).collect()
}

/// Polls the model file of `s` every `every` until the server stops, and applies it once it
/// changed and then stayed the same for one interval.
async fn watch_file(shared: Arc<Shared>, s: Arc<Served>, every: Duration, opts: ModelOptions) {
    let stamp = |p: &PathBuf| std::fs::metadata(p).ok().map(|m| (m.modified().ok(), m.len()));
    let mut seen = stamp(&s.path);
    let mut pending: Option<(Option<SystemTime>, u64)> = None;
    while !shared.stop.load(Ordering::SeqCst) {
        tokio::time::sleep(every).await;
        let now = stamp(&s.path);
        if now == seen || now.is_none() {
            pending = None;
            continue;
        }
        // Load only once the file stopped changing for one interval (writers finish).
        if pending != now {
            pending = now;
            continue;
        }
        seen = now;
        pending = None;
        let s = s.clone();
        let opts = opts.clone();
        let _ = tokio::task::spawn_blocking(move || apply_file(&s, &opts)).await;
    }
}

/// Checks that `new` may replace the model described by `current` (and, for updates, that it is
/// the version the update claims).
fn check_swap(
    current: &PolicyInfo,
    accepted: u64,
    max_step: u64,
    new: &PolicyModel,
    claimed: Option<u64>,
) -> Result<(), String> {
    let meta = new.meta();
    if meta.obs_spec_hash != current.obs_spec_hash {
        return Err(format!(
            "observation spec hash {} differs from the served model's {} ({} vs {})",
            meta.obs_spec_hash, current.obs_spec_hash, meta.obs_spec, current.obs_spec
        ));
    }
    if let Some(v) = claimed {
        if v != meta.version {
            return Err(format!("the update says version {v} but the model's metadata says {}", meta.version));
        }
    }
    if meta.version <= accepted {
        return Err(format!("version {} is not newer than the served version {accepted}", meta.version));
    }
    if meta.version - accepted > max_step {
        return Err(format!(
            "version {} jumps more than {max_step} versions past the served version {accepted}",
            meta.version
        ));
    }
    if (meta.a_max - current.a_max).abs() > 1e-6 {
        return Err(format!("a_max {} differs from the served model's {}", meta.a_max, current.a_max));
    }
    Ok(())
}

/// Queues `model` (a candidate described by `what`, claimed to be version `claimed` if it came
/// in an update) for swapping in if it loaded and passes [`check_swap`]; publishes
/// `EVENT_LOADED`, or `EVENT_REFUSED` with the reason.
fn apply_candidate(s: &Served, model: Result<PolicyModel, ModelError>, claimed: Option<u64>, what: &str) {
    let current = match s.info.lock() {
        Ok(i) => i.clone(),
        Err(_) => return,
    };
    let model = match model {
        Ok(m) => m,
        Err(e) => {
            s.stats.refused.fetch_add(1, Ordering::Relaxed);
            s.metrics.refused.inc();
            publish_status(
                s,
                PolicyStatus::EVENT_REFUSED,
                claimed.unwrap_or(0),
                format!("refused {what}: {e}; still serving version {}", current.version),
            );
            return;
        }
    };
    // Checked and queued under one lock, so two candidates cannot both pass against the same
    // version and swap in out of order.
    let Ok(mut accepted) = s.accepted.lock() else { return };
    if let Err(e) = check_swap(&current, *accepted, s.max_version_step, &model, claimed) {
        s.stats.refused.fetch_add(1, Ordering::Relaxed);
        s.metrics.refused.inc();
        publish_status(
            s,
            PolicyStatus::EVENT_REFUSED,
            model.meta().version,
            format!("refused {what}: {e}; still serving version {}", current.version),
        );
        return;
    }
    let version = model.meta().version;
    if s.jobs.send(Work::Swap(Box::new(model))).is_err() {
        return; // shutting down
    }
    *accepted = version;
    drop(accepted);
    publish_status(s, PolicyStatus::EVENT_LOADED, version, format!("loaded {what}: version {version}"));
}

/// Applies one `PolicyUpdate` payload: refused if it does not decode or its SHA-256 does not
/// match its ONNX bytes, else loaded and applied as a candidate.
fn apply_update(s: &Served, payload: &[u8], opts: &ModelOptions) {
    let update: PolicyUpdate = match cdr::decode(payload) {
        Ok(u) => u,
        Err(e) => {
            s.stats.refused.fetch_add(1, Ordering::Relaxed);
            s.metrics.refused.inc();
            publish_status(s, PolicyStatus::EVENT_REFUSED, 0, format!("refused an update: not a PolicyUpdate: {e}"));
            return;
        }
    };
    let what = format!("update version {}", update.version);
    let digest = crate::runtime::sha256_bytes(&update.onnx);
    if !update.sha256.is_empty() && !update.sha256.eq_ignore_ascii_case(&digest) {
        s.stats.refused.fetch_add(1, Ordering::Relaxed);
        s.metrics.refused.inc();
        publish_status(
            s,
            PolicyStatus::EVENT_REFUSED,
            update.version,
            format!("refused {what}: SHA-256 {digest} of the ONNX bytes does not match the update's {}", update.sha256),
        );
        return;
    }
    apply_candidate(s, PolicyModel::from_bytes(&update.onnx, opts), Some(update.version), &what);
}

/// Loads the model file of `s` again and applies it as a candidate.
fn apply_file(s: &Served, opts: &ModelOptions) {
    let what = format!("changed file {}", s.path.display());
    apply_candidate(s, PolicyModel::from_file(&s.path, opts), None, &what);
}
