//! Admission: the `dynav/policy/{name}/act` queryable of one policy. Each query is decoded and
//! checked on this Zenoh-facing task and queued for the inference thread, or answered at once
//! with an error status: `STATUS_BAD_REQUEST` (no payload, not a valid `ActRequest`, a batch
//! over `max_request_batch`, another policy's name), `STATUS_OVERLOADED` (the queue is full) or
//! `STATUS_INTERNAL` (shutting down).

use super::{answer_queries, error_reply, Job, Served, ServerError, Work};
use dynav_proto::cdr;
use dynav_proto::keys::{self, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest};
use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;
use std::sync::Arc;
use std::time::Instant;

/// Declares the act queryable of `s` (complete) and starts the task that admits its queries, each
/// carrying at most `limit` observations.
pub(super) async fn spawn(
    session: &zenoh::Session,
    s: &Arc<Served>,
    limit: u32,
) -> Result<tokio::task::JoinHandle<()>, ServerError> {
    let key = keys::policy(&s.name, PolicyTopic::Act)?;
    let s = s.clone();
    answer_queries(session, key, true, "a queryable", move |query| {
        let s = s.clone();
        async move { admit(&s, query, limit).await }
    })
    .await
}

/// Decodes and checks one act query; queues it or answers the error.
async fn admit(s: &Served, query: zenoh::query::Query, limit: u32) {
    let received = Instant::now();
    let refuse = |status: u8, msg: String| {
        s.stats.errors.fetch_add(1, Ordering::Relaxed);
        s.metrics.error(status);
        error_reply(&s.name, status, msg)
    };
    let bytes = match query.payload() {
        Some(p) => p.to_bytes(),
        None => {
            let r = refuse(ActReply::STATUS_BAD_REQUEST, "empty query: the payload must be a CDR ActRequest".into());
            let _ = query.reply(query.key_expr().clone(), r).await;
            return;
        }
    };
    let request = match check(s, &bytes, limit) {
        Ok(r) => r,
        Err(msg) => {
            let r = refuse(ActReply::STATUS_BAD_REQUEST, msg);
            let _ = query.reply(query.key_expr().clone(), r).await;
            return;
        }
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
        let r = refuse(status, msg.into());
        let _ = job.query.reply(job.query.key_expr().clone(), r).await;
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
