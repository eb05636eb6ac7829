//! One act query for a whole batch of observations, and asking until it is answered: how the
//! harness and the learner's rollout workers ask the policy server.

use crate::EvalError;
use dynav_policy::PolicyClient;
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use dynav_proto::stop::Stop;
use dynav_sim::env::{COMMAND_LEN, STATE_LEN};
use dynav_sim::vec_env::Batch;
use std::time::{Duration, Instant};

/// The act request for every observation of `batch`.
///
/// # Errors
/// [`EvalError::Request`] for a malformed batch (never produced by a VecEnv).
pub fn request_for(batch: &Batch, policy: &str, mode: u8, seed: u64) -> Result<ActRequest, EvalError> {
    let n = batch.rewards.len();
    let map_len = batch.maps.len() / n.max(1);
    let mut req = ActRequest::new(Header::new(now_ns(), "world"), policy, mode, seed);
    for i in 0..n {
        let s = &batch.states[i * STATE_LEN..(i + 1) * STATE_LEN];
        let c = &batch.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN];
        req.push(i as u32, &batch.maps[i * map_len..(i + 1) * map_len], [s[0], s[1], s[2], s[3]], [c[0], c[1]])
            .map_err(EvalError::Request)?;
    }
    Ok(req)
}

/// Asks until a reply comes or `stop` is set (`None` then); every failure is logged with its
/// reason, at most every few seconds.
pub fn act_retrying(
    client: &PolicyClient,
    req: &ActRequest,
    rt: &tokio::runtime::Handle,
    stop: &Stop,
    retries: &mut u64,
) -> Option<ActReply> {
    let mut last_log = Instant::now() - Duration::from_secs(60);
    let mut backoff = Duration::from_millis(50);
    loop {
        if stop.is_stopped() {
            return None;
        }
        match rt.block_on(client.act(req)) {
            Ok(r) if r.value.len() == r.batch as usize && r.log_prob.len() == r.batch as usize => return Some(r),
            Ok(_) => {
                tracing::warn!(policy = client.name(), "the policy server's reply lacks log_prob or value");
            }
            Err(e) => {
                if last_log.elapsed() > Duration::from_secs(5) {
                    tracing::warn!(policy = client.name(), "act failed, retrying: {e}");
                    last_log = Instant::now();
                }
            }
        }
        *retries += 1;
        std::thread::sleep(backoff);
        backoff = (backoff * 2).min(Duration::from_secs(1));
    }
}
