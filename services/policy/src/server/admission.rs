//! Admission: the `dynav/policy/{name}/act` queryable of one policy. Each query is decoded and
//! checked in the queryable's callback and queued for the inference thread, or answered at once
//! with an error status: `STATUS_BAD_REQUEST` (no payload, not a valid `ActRequest`, a batch
//! over `max_request_batch`, another policy's name), `STATUS_OVERLOADED` (the queue is full) or
//! `STATUS_INTERNAL` (shutting down).

use super::{error_reply, Job, Served, ServerError, Work};
use dynav_proto::cdr;
use dynav_proto::keys::{self, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest};
use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;
use std::sync::Arc;
use std::time::Instant;
use zenoh::Wait;

/// Declares the act queryable of `s` (complete), whose callback admits each query, carrying at
/// most `limit` observations, on Zenoh's own receiving task: no channel and no task between the
/// network and the inference queue. The returned task holds the queryable; aborting it
/// undeclares it.
pub(super) async fn spawn(
    session: &zenoh::Session,
    s: &Arc<Served>,
    limit: u32,
) -> Result<tokio::task::JoinHandle<()>, ServerError> {
    use dynav_proto::bus::ZenohContext;
    let key = keys::policy(&s.name, PolicyTopic::Act)?;
    let s = s.clone();
    let queryable = session
        .declare_queryable(key.clone())
        .complete(true)
        .callback(move |query| admit(&s, query, limit))
        .await
        .zenoh(|| format!("declare a queryable on {key}"))?;
    Ok(tokio::spawn(async move {
        let _queryable = queryable;
        std::future::pending::<()>().await
    }))
}

/// Decodes and checks one act query; queues it or answers the error. It runs inside Zenoh's
/// callback, so it never waits: the queue is bounded and a full one is refused.
fn admit(s: &Served, query: zenoh::query::Query, limit: u32) {
    let received = Instant::now();
    let refuse = |query: &zenoh::query::Query, status: u8, msg: String| {
        s.stats.errors.fetch_add(1, Ordering::Relaxed);
        s.metrics.error(status);
        if let Err(e) = query.reply(query.key_expr().clone(), error_reply(&s.name, status, msg)).wait() {
            tracing::debug!("error reply failed (client gone?): {e}");
        }
    };
    let request = match query.payload().map(|p| p.to_bytes()) {
        None => {
            return refuse(
                &query,
                ActReply::STATUS_BAD_REQUEST,
                "empty query: the payload must be a CDR ActRequest".into(),
            )
        }
        Some(bytes) => match check(s, &bytes, limit) {
            Ok(r) => r,
            Err(msg) => return refuse(&query, ActReply::STATUS_BAD_REQUEST, msg),
        },
    };
    // Counted as queued before it is sent, so that the inference thread never takes it out first.
    s.metrics.queue_depth.inc();
    let (status, msg, work) = match s.jobs.try_send(Work::Job(Job { query, request, received })) {
        Ok(()) => return,
        Err(TrySendError::Full(w)) => (ActReply::STATUS_OVERLOADED, "the server's queue is full; retry later", w),
        Err(TrySendError::Disconnected(w)) => (ActReply::STATUS_INTERNAL, "the server is shutting down", w),
    };
    s.metrics.queue_depth.dec();
    if let Work::Job(job) = work {
        refuse(&job.query, status, msg.into());
    }
}

/// The request in `bytes`, if it is a valid `ActRequest` for `s` of at most `limit`
/// observations; else why not.
fn check(s: &Served, bytes: &[u8], limit: u32) -> Result<ActRequest, String> {
    cdr::decode::<ActRequest>(bytes)
        .map_err(|e| format!("malformed ActRequest: {e}"))
        .and_then(|r| r.validate().map(|_| r).map_err(|e| e.to_string()))
        .and_then(|r| {
            if r.batch > limit {
                Err(format!("batch {} exceeds this server's limit of {limit} observations per request", r.batch))
            } else if !r.policy.is_empty() && r.policy != s.name {
                Err(format!("request names policy {:?} but was sent to {:?}", r.policy, s.name))
            } else {
                Ok(r)
            }
        })
}
