//! `PolicyClient`: ask a policy server for actions over Zenoh, with a deadline.
//!
//! Used by the simulator, the learner's rollout workers and the drone bridge. It sends one
//! `ActRequest` (a batch of observations) to `dynav/policy/{name}/act`, takes the first reply,
//! checks it against the request and returns it, or says precisely what went wrong: nobody
//! serves that key, the deadline passed, the reply is not an `ActReply`, or the server refused
//! the request (and why).

use dynav_proto::cdr;
use dynav_proto::keys::{self, KeyError};
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest, PolicyInfo};
use dynav_proto::ProtoError;
use std::time::{Duration, Instant};
use zenoh::query::{ConsolidationMode, QueryTarget};

/// What can go wrong asking a policy.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The policy name cannot form a key.
    #[error("invalid policy name: {0}")]
    Key(#[from] KeyError),
    /// The request breaks the contract (checked before sending).
    #[error("invalid request: {0}")]
    Request(ProtoError),
    /// No queryable matched the key.
    #[error("no policy server serves {key} (is `dynav serve` running and connected?)")]
    NoServer {
        /// The key asked.
        key: String,
    },
    /// The deadline passed without a reply.
    #[error("no reply from {key} within {timeout:?}")]
    Timeout {
        /// The key asked.
        key: String,
        /// The deadline.
        timeout: Duration,
    },
    /// Zenoh failed to send the query.
    #[error("query to {key} failed: {detail}")]
    Transport {
        /// The key asked.
        key: String,
        /// Zenoh's error.
        detail: String,
    },
    /// The reply could not be decoded or does not match the request.
    #[error("bad reply from {key}: {detail}")]
    BadReply {
        /// The key asked.
        key: String,
        /// What is wrong with it.
        detail: String,
    },
    /// The server answered with a Zenoh error reply (e.g. `info` for a policy it does not serve).
    #[error("{key} answered with an error: {message}")]
    ErrorReply {
        /// The key asked.
        key: String,
        /// The server's message.
        message: String,
    },
    /// The server answered with an error status.
    #[error("{key} refused the request ({status_name}): {message}")]
    Refused {
        /// The key asked.
        key: String,
        /// `ActReply::STATUS_*`.
        status: u8,
        /// Name of the status.
        status_name: &'static str,
        /// The server's message.
        message: String,
    },
}

/// A client of one policy.
#[derive(Debug, Clone)]
pub struct PolicyClient {
    session: zenoh::Session,
    name: String,
    act_key: String,
    info_key: String,
    timeout: Duration,
}

impl PolicyClient {
    /// A client of policy `name` on `session`, with a per-request deadline.
    pub fn new(session: &zenoh::Session, name: &str, timeout: Duration) -> Result<Self, ClientError> {
        Ok(Self {
            session: session.clone(),
            name: name.to_string(),
            act_key: keys::policy_act(name)?,
            info_key: keys::policy_info(name)?,
            timeout,
        })
    }

    /// The policy's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The per-request deadline.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    async fn query(&self, key: &str, payload: Option<Vec<u8>>) -> Result<Vec<u8>, ClientError> {
        let started = Instant::now();
        let mut get = self
            .session
            .get(key)
            .target(QueryTarget::BestMatching)
            .consolidation(ConsolidationMode::None)
            .timeout(self.timeout);
        if let Some(p) = payload {
            get = get.payload(p);
        }
        let replies = get.await.map_err(|e| ClientError::Transport { key: key.to_string(), detail: e.to_string() })?;
        let Ok(reply) = replies.recv_async().await else {
            // The query ended with no reply: before the deadline means nobody serves the key.
            return Err(if started.elapsed() < self.timeout.mul_f32(0.9) {
                ClientError::NoServer { key: key.to_string() }
            } else {
                ClientError::Timeout { key: key.to_string(), timeout: self.timeout }
            });
        };
        match reply.result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(e) => Err(ClientError::ErrorReply {
                key: key.to_string(),
                message: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
            }),
        }
    }

    /// Sends `req` (its `policy` field is set to this client's policy) and returns the reply.
    pub async fn act(&self, req: &ActRequest) -> Result<ActReply, ClientError> {
        req.validate().map_err(ClientError::Request)?;
        let bytes = if req.policy == self.name {
            cdr::encode(req)
        } else {
            let mut r = req.clone();
            r.policy = self.name.clone();
            cdr::encode(&r)
        }
        .map_err(|e| ClientError::Request(ProtoError::from(e)))?;
        let payload = self.query(&self.act_key, Some(bytes)).await?;
        let bad = |detail: String| ClientError::BadReply { key: self.act_key.clone(), detail };
        let reply: ActReply = cdr::decode(&payload).map_err(|e| bad(format!("not an ActReply: {e}")))?;
        reply.validate().map_err(|e| bad(e.to_string()))?;
        if !reply.is_ok() {
            return Err(ClientError::Refused {
                key: self.act_key.clone(),
                status: reply.status,
                status_name: ActReply::status_name(reply.status),
                message: reply.error,
            });
        }
        if reply.batch != req.batch || reply.agent_ids != req.agent_ids {
            return Err(bad(format!(
                "answered {} observations for agents {:?}, asked {} for {:?}",
                reply.batch, reply.agent_ids, req.batch, req.agent_ids
            )));
        }
        Ok(reply)
    }

    /// The served model's metadata.
    pub async fn info(&self) -> Result<PolicyInfo, ClientError> {
        let payload = self.query(&self.info_key, None).await?;
        cdr::decode(&payload)
            .map_err(|e| ClientError::BadReply { key: self.info_key.clone(), detail: format!("not a PolicyInfo: {e}") })
    }
}
