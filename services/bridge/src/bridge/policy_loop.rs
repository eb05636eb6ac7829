//! Policy loop: one `act` query per lidar sub-scan (at least every `1 / control_hz`),
//! deterministic, with the failsafe's deadline. It needs odometry, a goal and one encoded
//! sub-scan before it asks; each finished query (its time and its answer, clipped per axis to
//! `a_max` and governed to `speed_limit` at the velocity of the query, or why there is none) goes
//! into the shared inputs for the setpoint loop's failsafe. The governor assumes that a reply is
//! held for `1 / control_hz`, as in the simulator; with sub-scans that come slower, a reply is
//! held longer and the speed can pass the limit by up to `a_max` times the extra time.

use super::{BridgeError, Inputs, Shared};
use crate::config::BridgeConfig;
use crate::failsafe::Reason;
use dynav_policy::{ClientError, PolicyClient};
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The client the loop asks with (its timeout is the failsafe's deadline), after checking that the
/// served policy sees what it was trained on: its observation spec hash must be the encoder's. A
/// policy that does not answer `info` within 3 s is not checked (a warning says so).
///
/// # Errors
/// [`BridgeError::Client`] if the policy name cannot form a key, [`BridgeError::Policy`] if the
/// spec differs.
pub(super) async fn connect(session: &zenoh::Session, cfg: &BridgeConfig) -> Result<PolicyClient, BridgeError> {
    let deadline = Duration::from_millis(cfg.failsafe.policy_deadline_ms);
    let client_error = |source| BridgeError::Client { name: cfg.policy.clone(), source };
    let client = PolicyClient::new(session, &cfg.policy, deadline).map_err(client_error)?;
    // The policy must see what it was trained on.
    match tokio::time::timeout(
        Duration::from_secs(3),
        PolicyClient::new(session, &cfg.policy, Duration::from_secs(2)).map_err(client_error)?.info(),
    )
    .await
    {
        Ok(Ok(info)) => {
            let ours = dynav_proto::obs::obs_spec(&cfg.encoder, 1.0 / cfg.control_hz);
            let ours_hash = dynav_proto::obs::fnv1a_hex(&ours);
            if !info.obs_spec_hash.is_empty() && info.obs_spec_hash != ours_hash {
                return Err(BridgeError::Policy(format!(
                    "policy {:?} expects observation spec {} ({}), the bridge's encoder at control_hz {} gives {ours_hash} ({ours})",
                    cfg.policy, info.obs_spec_hash, info.obs_spec, cfg.control_hz
                )));
            }
            tracing::info!(policy = %cfg.policy, version = info.version, "policy observation spec matches the encoder");
        }
        _ => {
            tracing::warn!(policy = %cfg.policy, "policy info not available yet: the spec is not checked; flying on when it answers")
        }
    }
    Ok(client)
}

/// Starts the policy loop as a task on the current Tokio runtime.
pub(super) fn spawn(client: PolicyClient, cfg: &BridgeConfig, shared: &Arc<Shared>) -> tokio::task::JoinHandle<()> {
    tokio::spawn(policy_loop(client, cfg.clone(), shared.clone()))
}

async fn policy_loop(client: PolicyClient, cfg: BridgeConfig, sh: Arc<Shared>) {
    let deadline = Duration::from_millis(cfg.failsafe.policy_deadline_ms);
    let period = Duration::from_secs_f32(1.0 / cfg.control_hz);
    while !sh.stop.load(Ordering::Relaxed) {
        let _ = tokio::time::timeout(period, sh.scan_ready.notified()).await;
        let req = {
            let Ok(g) = sh.inputs.lock() else { break };
            request(&g, cfg.agent_id, &cfg.policy)
        };
        let Some((req, velocity)) = req else { continue };
        let asked = Instant::now();
        if let Ok(mut g) = sh.inputs.lock() {
            g.inflight = Some(asked);
        }
        let reply = tokio::time::timeout(deadline, client.act(&req)).await;
        let governor = Governor { velocity, limit: cfg.speed_limit, dt: period.as_secs_f32(), a_max: cfg.a_max };
        let answer = answer(reply, asked, deadline, &governor);
        if answer.is_ok() {
            sh.stats.policy_ok.fetch_add(1, Ordering::Relaxed);
        } else {
            sh.stats.policy_missed.fetch_add(1, Ordering::Relaxed);
        }
        sh.metrics.policy_reply(answer.is_ok());
        if let Ok(mut g) = sh.inputs.lock() {
            if answer.is_ok() {
                g.policy_ok_at = Some(Instant::now());
            }
            g.inflight = None;
            g.policy = Some((asked, answer));
        }
    }
}

/// The query for agent `id` from the inputs, with the horizontal velocity it was asked at: none
/// until there are odometry, a goal and a scan.
fn request(g: &Inputs, id: u32, policy: &str) -> Option<(ActRequest, [f32; 2])> {
    let (Some(o), Some(goal), Some(_)) = (g.odom, g.goal, g.lidar_at) else { return None };
    let mut req = ActRequest::new(Header::new(now_ns(), "world"), policy.to_owned(), ActRequest::MODE_DETERMINISTIC, 0);
    let state = [o.vel[0], o.vel[1], g.cmd_prev[0], g.cmd_prev[1]];
    let command = [goal[0] - o.pos[0], goal[1] - o.pos[1]];
    req.push(id, g.encoder.map(), state, command).ok()?;
    Some((req, [o.vel[0], o.vel[1]]))
}

/// How a reply becomes a command: clipped per axis to `a_max`, as the simulator clips a
/// policy's action, and governed to `limit` m/s at the velocity of the query
/// (`dynav_proto::governor`, as the simulator's step does; `limit` 0 = off).
struct Governor {
    velocity: [f32; 2],
    limit: f32,
    dt: f32,
    a_max: f32,
}

impl Governor {
    fn apply(&self, a: [f32; 2]) -> [f32; 2] {
        dynav_proto::governor::govern_speed(a, self.velocity, self.limit, self.dt, self.a_max)
    }
}

/// What the failsafe gets of a query asked at `asked`: the acceleration, or why there is none.
fn answer(
    reply: Result<Result<ActReply, ClientError>, tokio::time::error::Elapsed>,
    asked: Instant,
    deadline: Duration,
    governor: &Governor,
) -> Result<[f32; 2], Reason> {
    match reply {
        Ok(Ok(r)) => match r.accel_of(0) {
            Some(a) if asked.elapsed() <= deadline => Ok(governor.apply(a)),
            Some(_) => Err(Reason::PolicyDeadline),
            None => Err(Reason::PolicyError("empty reply".into())),
        },
        Ok(Err(ClientError::Timeout { .. })) | Err(_) => Err(Reason::PolicyDeadline),
        Ok(Err(e)) => Err(Reason::PolicyError(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reply_is_clipped_and_governed_at_the_velocity_it_was_asked_at() {
        let free = Governor { velocity: [3.0, 0.0], limit: 0.0, dt: 0.05, a_max: 6.0 };
        assert_eq!(free.apply([9.0, -1.0]), [6.0, -1.0], "off: clipped per axis only");
        // At the 3 m/s limit, pushing on along the velocity adds no speed; braking passes.
        let capped = Governor { limit: 3.0, ..free };
        let a = capped.apply([6.0, 0.0]);
        assert!(a[0].abs() < 1e-5 && a[1] == 0.0, "{a:?}");
        assert_eq!(capped.apply([-6.0, 0.0]), [-6.0, 0.0]);
        // The same function as the simulator's step.
        assert_eq!(
            capped.apply([0.0, 6.0]),
            dynav_proto::governor::govern_speed([0.0, 6.0], [3.0, 0.0], 3.0, 0.05, 6.0)
        );
    }
}
