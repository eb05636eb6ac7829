//! `dynav_msgs`: dynav's own messages ([`AgentStatus`], [`ActRequest`], [`ActReply`]).
//!
//! Their `.msg` texts are in `proto/msg/dynav_msgs/`; ROS 2 tools read them from there (e.g.
//! rosbags' `get_types_from_msg`, or a colcon package built from those files).
//!
//! The observation layout follows the policy contract (DESIGN §7): per observation an obstacle
//! map of [`OBS_MAP_ROWS`] x [`OBS_MAP_COLS`] f32 (row = azimuth sector, column = age, newest
//! first), a state `[v_x, v_y, a_prev_x, a_prev_y]` and a command `[dx, dy]` (goal - position),
//! all in the horizontal frame H; the action is a 2-D acceleration `[a_x, a_y]` in m/s^2 in H.

use super::std_msgs::Header;
use crate::ProtoError;
use serde::{Deserialize, Serialize};

/// Rows (azimuth sectors) of an obstacle map.
pub const OBS_MAP_ROWS: usize = 36;
/// Columns (frames, newest first) of an obstacle map.
pub const OBS_MAP_COLS: usize = 36;
/// Values in one obstacle map (`[1, 36, 36]` row-major).
pub const OBS_MAP_LEN: usize = OBS_MAP_ROWS * OBS_MAP_COLS;
/// Values in one state vector `[v_x, v_y, a_prev_x, a_prev_y]`.
pub const STATE_LEN: usize = 4;
/// Values in one command vector `[goal_x - x, goal_y - y]`.
pub const COMMAND_LEN: usize = 2;
/// Values in one action `[a_x, a_y]`.
pub const ACCEL_LEN: usize = 2;

/// `dynav_msgs/msg/AgentStatus`: episode and safety state of one agent, on
/// `dynav/agent/{id}/status`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AgentStatus {
    /// Stamp (simulated time for simulated agents).
    pub header: Header,
    /// Agent id, as in the key.
    pub agent_id: u32,
    /// Episode counter of this agent.
    pub episode: u32,
    /// One of the `EVENT_*` constants.
    pub event: u8,
    /// One of the `MODE_*` constants.
    pub mode: u8,
    /// Scenario name (e.g. a benchmark scenario, `"train"`, `"flight"`).
    pub scenario: String,
    /// Seed of the episode.
    pub seed: u64,
    /// Control steps taken in the episode.
    pub steps: u32,
    /// Episode time so far, s.
    pub episode_time: f32,
    /// Distance flown so far, m.
    pub path_length: f32,
    /// `path_length / episode_time`, m/s.
    pub average_speed: f32,
    /// `path_length` over the straight-line start-goal distance.
    pub path_ratio: f32,
    /// Current distance to the goal, m.
    pub goal_distance: f32,
    /// Smallest obstacle clearance seen in the episode, m.
    pub min_clearance: f32,
    /// Sum of rewards in the episode.
    pub episode_return: f32,
    /// Free text: why a failsafe triggered, what was hit, ...
    pub detail: String,
}

impl AgentStatus {
    /// The episode is under way.
    pub const EVENT_RUNNING: u8 = 0;
    /// The goal was reached.
    pub const EVENT_SUCCESS: u8 = 1;
    /// The agent collided (episode over).
    pub const EVENT_COLLISION: u8 = 2;
    /// The episode hit its time limit.
    pub const EVENT_TIMEOUT: u8 = 3;
    /// The episode was reset (a new one starts).
    pub const EVENT_RESET: u8 = 4;
    /// Flying on policy commands.
    pub const MODE_NOMINAL: u8 = 0;
    /// No fresh policy reply within the deadline: braking to hover.
    pub const MODE_FAILSAFE_HOVER: u8 = 1;
    /// Not armed / not flying.
    pub const MODE_DISARMED: u8 = 2;
}

/// A view of one observation of an [`ActRequest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<'a> {
    /// The agent it belongs to.
    pub agent_id: u32,
    /// `[36 x 36]` obstacle map, row-major.
    pub obstacle_map: &'a [f32],
    /// `[v_x, v_y, a_prev_x, a_prev_y]`.
    pub state: &'a [f32],
    /// `[dx, dy]` to the goal.
    pub command: &'a [f32],
}

/// `dynav_msgs/msg/ActRequest`: a batch of observations for `dynav/policy/{name}/act`.
///
/// `obstacle_map` holds `batch * 36 * 36` values (`[N, 1, 36, 36]` row-major), `state`
/// `batch * 4`, `command` `batch * 2`, `agent_ids` `batch`. [`ActRequest::validate`] checks it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ActRequest {
    /// Stamp of the observations (their newest sensor data).
    pub header: Header,
    /// Policy name the request is for (the `{name}` of the key).
    pub policy: String,
    /// [`ActRequest::MODE_DETERMINISTIC`] (mean action) or [`ActRequest::MODE_STOCHASTIC`]
    /// (sampled, for training).
    pub mode: u8,
    /// Seed for stochastic sampling, so that a rollout can be reproduced.
    pub seed: u64,
    /// Number of observations.
    pub batch: u32,
    /// Agent of each observation.
    pub agent_ids: Vec<u32>,
    /// `batch * 36 * 36` obstacle-map values.
    pub obstacle_map: Vec<f32>,
    /// `batch * 4` state values.
    pub state: Vec<f32>,
    /// `batch * 2` command values.
    pub command: Vec<f32>,
}

impl ActRequest {
    /// Return the mean action.
    pub const MODE_DETERMINISTIC: u8 = 0;
    /// Sample the action from the policy's distribution.
    pub const MODE_STOCHASTIC: u8 = 1;
    /// Values per obstacle map ([`OBS_MAP_LEN`]).
    pub const OBS_MAP_LEN: usize = OBS_MAP_LEN;
    /// Values per state ([`STATE_LEN`]).
    pub const STATE_LEN: usize = STATE_LEN;
    /// Values per command ([`COMMAND_LEN`]).
    pub const COMMAND_LEN: usize = COMMAND_LEN;

    /// An empty request (batch 0); add observations with [`ActRequest::push`].
    pub fn new(header: Header, policy: impl Into<String>, mode: u8, seed: u64) -> Self {
        ActRequest { header, policy: policy.into(), mode, seed, ..ActRequest::default() }
    }

    /// Appends one observation.
    ///
    /// # Errors
    /// [`ProtoError::InvalidRequest`] if `obstacle_map` does not hold 36 x 36 values or the
    /// batch is full (`u32::MAX`); the request is unchanged then.
    pub fn push(
        &mut self,
        agent_id: u32,
        obstacle_map: &[f32],
        state: [f32; STATE_LEN],
        command: [f32; COMMAND_LEN],
    ) -> Result<(), ProtoError> {
        if obstacle_map.len() != OBS_MAP_LEN {
            return Err(ProtoError::InvalidRequest(format!(
                "obstacle map of agent {agent_id} has {} values, expected {OBS_MAP_ROWS} x {OBS_MAP_COLS} = {OBS_MAP_LEN}",
                obstacle_map.len()
            )));
        }
        let batch = self.batch.checked_add(1).ok_or_else(|| ProtoError::InvalidRequest("batch is full".to_owned()))?;
        self.batch = batch;
        self.agent_ids.push(agent_id);
        self.obstacle_map.extend_from_slice(obstacle_map);
        self.state.extend_from_slice(&state);
        self.command.extend_from_slice(&command);
        Ok(())
    }

    /// Observation `i`, if the request is long enough to hold it.
    pub fn observation(&self, i: usize) -> Option<Observation<'_>> {
        Some(Observation {
            agent_id: *self.agent_ids.get(i)?,
            obstacle_map: self.obstacle_map.get(i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN)?,
            state: self.state.get(i * STATE_LEN..(i + 1) * STATE_LEN)?,
            command: self.command.get(i * COMMAND_LEN..(i + 1) * COMMAND_LEN)?,
        })
    }

    /// Checks the request against the contract: a known mode, `batch >= 1`, every array of
    /// length `batch` x its per-observation size, every value finite.
    ///
    /// # Errors
    /// [`ProtoError::InvalidRequest`] naming the first problem found, e.g.
    /// `state has 6 values, expected batch (2) x 4 = 8` or
    /// `obstacle_map[1333] is NaN (observation 1, sector 1, column 1): values must be finite`.
    pub fn validate(&self) -> Result<(), ProtoError> {
        let bad = |msg: String| Err(ProtoError::InvalidRequest(msg));
        if self.mode != Self::MODE_DETERMINISTIC && self.mode != Self::MODE_STOCHASTIC {
            return bad(format!("mode is {}, expected MODE_DETERMINISTIC (0) or MODE_STOCHASTIC (1)", self.mode));
        }
        if self.batch == 0 {
            return bad("batch is 0: a request carries at least one observation".to_owned());
        }
        let batch = self.batch as usize;
        if self.agent_ids.len() != batch {
            return bad(format!("agent_ids has {} entries, expected batch ({batch})", self.agent_ids.len()));
        }
        check_len("obstacle_map", self.obstacle_map.len(), batch, OBS_MAP_LEN, " (36 x 36)")
            .map_err(ProtoError::InvalidRequest)?;
        check_len("state", self.state.len(), batch, STATE_LEN, "").map_err(ProtoError::InvalidRequest)?;
        check_len("command", self.command.len(), batch, COMMAND_LEN, "").map_err(ProtoError::InvalidRequest)?;
        if let Some((i, v)) = first_non_finite(&self.obstacle_map) {
            let (obs, rest) = (i / OBS_MAP_LEN, i % OBS_MAP_LEN);
            return bad(format!(
                "obstacle_map[{i}] is {v} (observation {obs}, sector {}, column {}): values must be finite",
                rest / OBS_MAP_COLS,
                rest % OBS_MAP_COLS
            ));
        }
        for (name, values, per) in [("state", &self.state, STATE_LEN), ("command", &self.command, COMMAND_LEN)] {
            if let Some((i, v)) = first_non_finite(values) {
                return bad(format!(
                    "{name}[{i}] is {v} (observation {}, component {}): values must be finite",
                    i / per,
                    i % per
                ));
            }
        }
        Ok(())
    }
}

/// `"<name> has L values, expected batch (B) x <per><note> = <B*per>"` on mismatch.
fn check_len(name: &str, len: usize, batch: usize, per: usize, note: &str) -> Result<(), String> {
    let expected = batch.saturating_mul(per);
    if len == expected {
        Ok(())
    } else {
        Err(format!("{name} has {len} values, expected batch ({batch}) x {per}{note} = {expected}"))
    }
}

fn first_non_finite(values: &[f32]) -> Option<(usize, f32)> {
    values.iter().position(|v| !v.is_finite()).map(|i| (i, values[i]))
}

/// `dynav_msgs/msg/ActReply`: the reply of `dynav/policy/{name}/act`, one action per
/// observation (`accel`: `batch * 2` values, m/s^2 in H), or an error status with a message.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ActReply {
    /// Stamp: the request's stamp, so that the caller can match and age replies.
    pub header: Header,
    /// One of the `STATUS_*` constants.
    pub status: u8,
    /// What went wrong, when `status` is not [`ActReply::STATUS_OK`].
    pub error: String,
    /// Policy that answered.
    pub policy: String,
    /// Version of the policy model that produced the actions.
    pub policy_version: u64,
    /// Number of actions.
    pub batch: u32,
    /// Agent of each action, as in the request.
    pub agent_ids: Vec<u32>,
    /// `batch * 2` accelerations `[a_x, a_y]`, m/s^2, horizontal frame H.
    pub accel: Vec<f32>,
    /// `batch` log-probabilities of the actions (empty when not computed).
    pub log_prob: Vec<f32>,
    /// `batch` value estimates (empty when not computed).
    pub value: Vec<f32>,
    /// Time the request waited in the server's queue, ns.
    pub queue_ns: u64,
    /// Time of the inference itself, ns.
    pub inference_ns: u64,
}

impl ActReply {
    /// Actions computed.
    pub const STATUS_OK: u8 = 0;
    /// The request was malformed (see `error`).
    pub const STATUS_BAD_REQUEST: u8 = 1;
    /// No policy of that name is served here.
    pub const STATUS_UNKNOWN_POLICY: u8 = 2;
    /// The server is overloaded; retry later.
    pub const STATUS_OVERLOADED: u8 = 3;
    /// The server failed internally (see `error`).
    pub const STATUS_INTERNAL: u8 = 4;

    /// An error reply with no actions.
    pub fn error(header: Header, status: u8, policy: impl Into<String>, error: impl Into<String>) -> Self {
        ActReply { header, status, error: error.into(), policy: policy.into(), ..ActReply::default() }
    }

    /// True if the status is [`ActReply::STATUS_OK`].
    pub fn is_ok(&self) -> bool {
        self.status == Self::STATUS_OK
    }

    /// The action for observation `i`, if present.
    pub fn accel_of(&self, i: usize) -> Option<[f32; ACCEL_LEN]> {
        match self.accel.get(i * ACCEL_LEN..(i + 1) * ACCEL_LEN)? {
            [x, y] => Some([*x, *y]),
            _ => None,
        }
    }

    /// Name of a status code (`"OK"`, `"BAD_REQUEST"`, ...), `"UNKNOWN"` for others.
    pub fn status_name(status: u8) -> &'static str {
        match status {
            Self::STATUS_OK => "OK",
            Self::STATUS_BAD_REQUEST => "BAD_REQUEST",
            Self::STATUS_UNKNOWN_POLICY => "UNKNOWN_POLICY",
            Self::STATUS_OVERLOADED => "OVERLOADED",
            Self::STATUS_INTERNAL => "INTERNAL",
            _ => "UNKNOWN",
        }
    }

    /// Checks the reply: a known status; an error reply carries an error message; an OK reply
    /// has `batch` agent ids, `batch * 2` finite accelerations, and `log_prob` / `value` each
    /// empty or of length `batch`.
    ///
    /// # Errors
    /// [`ProtoError::InvalidReply`] naming the first problem found.
    pub fn validate(&self) -> Result<(), ProtoError> {
        let bad = |msg: String| Err(ProtoError::InvalidReply(msg));
        if self.status > Self::STATUS_INTERNAL {
            return bad(format!("status is {}, expected 0..=4", self.status));
        }
        if !self.is_ok() {
            if self.error.is_empty() {
                return bad(format!("status is {} but the error message is empty", Self::status_name(self.status)));
            }
            return Ok(());
        }
        let batch = self.batch as usize;
        if self.agent_ids.len() != batch {
            return bad(format!("agent_ids has {} entries, expected batch ({batch})", self.agent_ids.len()));
        }
        check_len("accel", self.accel.len(), batch, ACCEL_LEN, "").map_err(ProtoError::InvalidReply)?;
        for (name, values) in [("log_prob", &self.log_prob), ("value", &self.value)] {
            if !values.is_empty() && values.len() != batch {
                return bad(format!("{name} has {} values, expected 0 or batch ({batch})", values.len()));
            }
        }
        if let Some((i, v)) = first_non_finite(&self.accel) {
            return bad(format!(
                "accel[{i}] is {v} (observation {}, component {}): values must be finite",
                i / ACCEL_LEN,
                i % ACCEL_LEN
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(batch: u32) -> ActRequest {
        let mut req = ActRequest::new(Header::new(42, "world"), "paper", ActRequest::MODE_STOCHASTIC, 9);
        for i in 0..batch {
            let map = vec![1.0 - i as f32 * 0.01; OBS_MAP_LEN];
            req.push(100 + i, &map, [0.5, -0.5, 0.1, 0.0], [3.0, 4.0]).expect("push");
        }
        req
    }

    fn invalid(req: &ActRequest) -> String {
        match req.validate() {
            Err(ProtoError::InvalidRequest(msg)) => msg,
            other => panic!("expected InvalidRequest, got {other:?}"),
        }
    }

    #[test]
    fn push_builds_a_valid_request() {
        let req = request(3);
        req.validate().expect("valid");
        assert_eq!(req.batch, 3);
        assert_eq!(req.obstacle_map.len(), 3 * 1296);
        let obs = req.observation(2).expect("third observation");
        assert_eq!(obs.agent_id, 102);
        assert_eq!(obs.command, [3.0, 4.0]);
        assert_eq!(obs.obstacle_map.len(), OBS_MAP_LEN);
        assert!(req.observation(3).is_none());
        let mut r = request(1);
        assert!(r.push(1, &[0.0; 10], [0.0; 4], [0.0; 2]).is_err());
        assert_eq!(r.batch, 1, "a failed push leaves the request unchanged");
    }

    #[test]
    fn validate_says_exactly_what_is_wrong() {
        let mut r = request(2);
        r.state.truncate(6);
        assert_eq!(invalid(&r), "state has 6 values, expected batch (2) x 4 = 8");

        let mut r = request(2);
        r.obstacle_map.pop();
        assert_eq!(invalid(&r), "obstacle_map has 2591 values, expected batch (2) x 1296 (36 x 36) = 2592");

        let mut r = request(2);
        r.agent_ids.push(7);
        assert_eq!(invalid(&r), "agent_ids has 3 entries, expected batch (2)");

        let mut r = request(2);
        r.command.push(1.0);
        assert!(invalid(&r).starts_with("command has 5 values"));

        let mut r = request(2);
        r.obstacle_map[OBS_MAP_LEN + 37] = f32::NAN;
        assert_eq!(invalid(&r), "obstacle_map[1333] is NaN (observation 1, sector 1, column 1): values must be finite");

        let mut r = request(2);
        r.state[5] = f32::INFINITY;
        assert_eq!(invalid(&r), "state[5] is inf (observation 1, component 1): values must be finite");

        let mut r = request(1);
        r.mode = 2;
        assert!(invalid(&r).starts_with("mode is 2"));

        let r = ActRequest::new(Header::default(), "p", 0, 0);
        assert!(invalid(&r).starts_with("batch is 0"));
    }

    #[test]
    fn reply_validation() {
        let ok = ActReply {
            batch: 2,
            agent_ids: vec![1, 2],
            accel: vec![0.5, -0.5, 1.0, 2.0],
            log_prob: vec![-1.0, -2.0],
            ..ActReply::default()
        };
        ok.validate().expect("valid");
        assert_eq!(ok.accel_of(1), Some([1.0, 2.0]));
        assert_eq!(ok.accel_of(2), None);
        let short = ActReply { accel: vec![0.5], ..ok.clone() };
        assert!(matches!(short.validate(), Err(ProtoError::InvalidReply(m)) if m.starts_with("accel has 1 values")));
        let value = ActReply { value: vec![1.0], ..ok.clone() };
        assert!(value.validate().is_err());
        let err = ActReply::error(Header::default(), ActReply::STATUS_UNKNOWN_POLICY, "x", "no policy x");
        err.validate().expect("error replies are valid");
        assert!(!err.is_ok());
        let silent = ActReply { error: String::new(), ..err };
        assert!(silent.validate().is_err());
        assert!(ActReply { status: 9, ..ok }.validate().is_err());
    }

    /// Two steps of one env; with `p` privileged values per observation when `p > 0`.
    fn chunk(p: usize) -> RolloutChunk {
        let mut c = RolloutChunk {
            n_envs: 1,
            steps: 2,
            obstacle_map: vec![1.0; 2 * OBS_MAP_LEN],
            state: vec![0.0; 2 * STATE_LEN],
            command: vec![1.0; 2 * COMMAND_LEN],
            action: vec![0.0; 2 * ACCEL_LEN],
            log_prob: vec![-1.0; 2],
            value: vec![0.5; 2],
            reward: vec![0.1, -10.0],
            terminated: vec![0, 1],
            truncated: vec![0, 0],
            policy_version: vec![3, 3],
            bootstrap_value: vec![0.0],
            ..RolloutChunk::default()
        };
        if p > 0 {
            c.privileged_len = p as u32;
            c.privileged = vec![0.25; 2 * p];
            c.bootstrap_obstacle_map = vec![1.0; OBS_MAP_LEN];
            c.bootstrap_state = vec![0.0; STATE_LEN];
            c.bootstrap_command = vec![1.0; COMMAND_LEN];
            c.bootstrap_privileged = vec![0.5; p];
        }
        c
    }

    #[test]
    fn rollout_chunks_with_and_without_privileged_observations() {
        chunk(0).validate().expect("a chunk without privileged observations");
        chunk(5).validate().expect("a chunk with them");
        let why = |c: RolloutChunk| match c.validate() {
            Err(ProtoError::InvalidRequest(m)) => m,
            other => panic!("expected a refusal, got {other:?}"),
        };
        let short = RolloutChunk { privileged: vec![0.0; 9], ..chunk(5) };
        assert!(why(short).contains("privileged has 9 values, expected batch (2) x 5"));
        let no_boot = RolloutChunk { bootstrap_state: vec![], ..chunk(5) };
        assert!(why(no_boot).contains("bootstrap_state has 0 values"));
        let unlabelled = RolloutChunk { privileged: vec![0.0; 4], ..chunk(0) };
        assert!(why(unlabelled).contains("without privileged_len"));
        let mut nan = chunk(5);
        nan.bootstrap_privileged[2] = f32::NAN;
        assert!(why(nan).contains("bootstrap_privileged[2] is NaN"));
    }
}

/// `dynav_msgs/msg/ActExchange`: a copy of one answered act query, published by the policy
/// server on `dynav/policy/{name}/exchange` for recording and replay.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ActExchange {
    /// The request as the server received it.
    pub request: ActRequest,
    /// The reply it sent.
    pub reply: ActReply,
}

/// `dynav_msgs/msg/PolicyUpdate`: a new model (ONNX bytes) for the policy servers, on
/// `dynav/policy/{name}/update`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyUpdate {
    /// Stamp of the update.
    pub header: Header,
    /// Policy name (the `{name}` of the key).
    pub policy: String,
    /// Version of the model; servers refuse versions that are not newer than the one served.
    pub version: u64,
    /// Lower-case hex SHA-256 of `onnx`.
    pub sha256: String,
    /// The ONNX model file.
    #[serde(with = "serde_bytes")]
    pub onnx: Vec<u8>,
}

/// `dynav_msgs/msg/PolicyInfo`: metadata of a served policy, the reply of
/// `dynav/policy/{name}/info`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyInfo {
    /// Stamp of the reply.
    pub header: Header,
    /// Policy name.
    pub policy: String,
    /// Version being served.
    pub version: u64,
    /// Network preset the model was built with.
    pub preset: String,
    /// Acceleration that an output of 1 maps to, m/s^2.
    pub a_max: f32,
    /// Canonical text of the observation spec the model expects.
    pub obs_spec: String,
    /// Hash of `obs_spec` (hex).
    pub obs_spec_hash: String,
    /// SHA-256 of the ONNX file (hex).
    pub onnx_sha256: String,
    /// ONNX input names.
    pub input_names: Vec<String>,
    /// ONNX output names.
    pub output_names: Vec<String>,
    /// Largest batch the server accepts in one request.
    pub max_batch: u32,
    /// Requests answered so far.
    pub served_requests: u64,
    /// Observations answered so far.
    pub served_observations: u64,
}

/// `dynav_msgs/msg/PolicyStatus`: events of a policy server for one policy, on
/// `dynav/policy/{name}/status`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyStatus {
    /// Stamp of the event.
    pub header: Header,
    /// Policy name.
    pub policy: String,
    /// One of the `EVENT_*` constants.
    pub event: u8,
    /// Version concerned (the one now serving, or the one refused).
    pub version: u64,
    /// What happened, for people.
    pub detail: String,
}

impl PolicyStatus {
    /// The server is serving `version`.
    pub const EVENT_SERVING: u8 = 0;
    /// A new version was loaded and swapped in.
    pub const EVENT_LOADED: u8 = 1;
    /// A model (file or update) was refused; the old version keeps serving.
    pub const EVENT_REFUSED: u8 = 2;
    /// The server stopped serving the policy.
    pub const EVENT_STOPPED: u8 = 3;
}

/// `dynav_msgs/msg/RolloutChunk`: experience of one rollout worker, on
/// `dynav/train/rollout/{worker}` (worker -> learner).
///
/// `steps` (T) decisions of `n_envs` (N) environments, step-major (entry `t * N + e`). Actions
/// are in network units (`accel / a_max`, in [-1, 1]); `log_prob` and `value` are the behaviour
/// policy's (version `policy_version[t]` answered step t). `bootstrap_value` is the value of the
/// observation after the last step. Episodes that ended in the chunk are summarised in the
/// `episode_*` arrays. [`RolloutChunk::validate`] checks the lengths.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RolloutChunk {
    /// Stamp of the chunk's last step.
    pub header: Header,
    /// Worker name, as in the key.
    pub worker: String,
    /// Sequence number of the chunk within the worker's run.
    pub seq: u64,
    /// Policy the actions came from.
    pub policy: String,
    /// Environments N.
    pub n_envs: u32,
    /// Decisions T.
    pub steps: u32,
    /// `T * N * 36 * 36` obstacle-map values.
    pub obstacle_map: Vec<f32>,
    /// `T * N * 4` state values.
    pub state: Vec<f32>,
    /// `T * N * 2` command values.
    pub command: Vec<f32>,
    /// `T * N * 2` actions in network units.
    pub action: Vec<f32>,
    /// `T * N` log-probabilities of the actions under the behaviour policy.
    pub log_prob: Vec<f32>,
    /// `T * N` behaviour-policy values.
    pub value: Vec<f32>,
    /// `T * N` rewards.
    pub reward: Vec<f32>,
    /// `T * N` flags (0/1): the step ended its episode by success or collision.
    #[serde(with = "serde_bytes")]
    pub terminated: Vec<u8>,
    /// `T * N` flags (0/1): the step ended its episode by the time limit.
    #[serde(with = "serde_bytes")]
    pub truncated: Vec<u8>,
    /// `T` policy versions, one per step.
    pub policy_version: Vec<u64>,
    /// `N` values of the observations after the last step.
    pub bootstrap_value: Vec<f32>,
    /// One of the `OUTCOME_*` constants per finished episode.
    #[serde(with = "serde_bytes")]
    pub episode_outcome: Vec<u8>,
    /// Return of each finished episode.
    pub episode_return: Vec<f32>,
    /// Decisions of each finished episode.
    pub episode_steps: Vec<u32>,
    /// Average speed of each finished episode, m/s.
    pub episode_speed: Vec<f32>,
    /// Values per privileged observation P (0: the chunk carries none). The privileged
    /// observation is the simulator's own view (nearest obstacles' relative states, layout in
    /// `dynav_sim::privileged`) for an asymmetric critic; the policy never reads it.
    pub privileged_len: u32,
    /// `T * N * P` privileged observations, one per step (of the observation acted on).
    pub privileged: Vec<f32>,
    /// `N * 36 * 36` map values of the observations after the last step (with P > 0: a
    /// learner that recomputes values needs the bootstrap observation itself).
    pub bootstrap_obstacle_map: Vec<f32>,
    /// `N * 4` state values of the observations after the last step (with P > 0).
    pub bootstrap_state: Vec<f32>,
    /// `N * 2` command values of the observations after the last step (with P > 0).
    pub bootstrap_command: Vec<f32>,
    /// `N * P` privileged observations after the last step.
    pub bootstrap_privileged: Vec<f32>,
    /// The chunk's reward split by the parts of the reward equation, each summed over its
    /// `T * N` steps, in the simulator's order (`dynav_sim::reward::REWARD_PARTS`; empty: not
    /// reported). They sum to the sum of `reward`. Added after the other fields: CDR has no
    /// optional fields, so a worker and a learner must be of the same dynav version.
    pub reward_parts: Vec<f32>,
}

impl RolloutChunk {
    /// The goal was reached.
    pub const OUTCOME_SUCCESS: u8 = 0;
    /// The drone collided.
    pub const OUTCOME_COLLISION: u8 = 1;
    /// The episode hit its time limit.
    pub const OUTCOME_TIMEOUT: u8 = 2;

    /// Checks every array's length against `steps` and `n_envs`, the episode arrays against
    /// each other, and that rewards, values and log-probabilities are finite.
    ///
    /// # Errors
    /// [`ProtoError::InvalidRequest`] naming the first bad array.
    pub fn validate(&self) -> Result<(), ProtoError> {
        let bad = |m: String| Err(ProtoError::InvalidRequest(format!("rollout chunk: {m}")));
        let (t, n) = (self.steps as usize, self.n_envs as usize);
        if t == 0 || n == 0 {
            return bad(format!("{t} steps x {n} envs: a chunk holds at least one step of one env"));
        }
        let tn = t.saturating_mul(n);
        let arrays: [(&str, usize, usize); 11] = [
            ("obstacle_map", self.obstacle_map.len(), OBS_MAP_LEN),
            ("state", self.state.len(), STATE_LEN),
            ("command", self.command.len(), COMMAND_LEN),
            ("action", self.action.len(), ACCEL_LEN),
            ("log_prob", self.log_prob.len(), 1),
            ("value", self.value.len(), 1),
            ("reward", self.reward.len(), 1),
            ("terminated", self.terminated.len(), 1),
            ("truncated", self.truncated.len(), 1),
            ("policy_version", self.policy_version.len() * n, 1),
            ("bootstrap_value", self.bootstrap_value.len() * t, 1),
        ];
        for (name, len, per) in arrays {
            check_len(name, len, tn, per, "").map_err(|m| ProtoError::InvalidRequest(format!("rollout chunk: {m}")))?;
        }
        let e = self.episode_outcome.len();
        if self.episode_return.len() != e || self.episode_steps.len() != e || self.episode_speed.len() != e {
            return bad(format!(
                "episode arrays differ in length: outcome {e}, return {}, steps {}, speed {}",
                self.episode_return.len(),
                self.episode_steps.len(),
                self.episode_speed.len()
            ));
        }
        let p = self.privileged_len as usize;
        if p > 0 {
            let with_privileged: [(&str, usize, usize, usize); 5] = [
                ("privileged", self.privileged.len(), tn, p),
                ("bootstrap_obstacle_map", self.bootstrap_obstacle_map.len(), n, OBS_MAP_LEN),
                ("bootstrap_state", self.bootstrap_state.len(), n, STATE_LEN),
                ("bootstrap_command", self.bootstrap_command.len(), n, COMMAND_LEN),
                ("bootstrap_privileged", self.bootstrap_privileged.len(), n, p),
            ];
            for (name, len, batch, per) in with_privileged {
                check_len(name, len, batch, per, "")
                    .map_err(|m| ProtoError::InvalidRequest(format!("rollout chunk: {m}")))?;
            }
        } else if !(self.privileged.is_empty() && self.bootstrap_privileged.is_empty()) {
            return bad("privileged values without privileged_len".into());
        }
        for (name, values) in [
            ("obstacle_map", &self.obstacle_map),
            ("state", &self.state),
            ("command", &self.command),
            ("action", &self.action),
            ("log_prob", &self.log_prob),
            ("value", &self.value),
            ("reward", &self.reward),
            ("bootstrap_value", &self.bootstrap_value),
            ("privileged", &self.privileged),
            ("bootstrap_obstacle_map", &self.bootstrap_obstacle_map),
            ("bootstrap_state", &self.bootstrap_state),
            ("bootstrap_command", &self.bootstrap_command),
            ("bootstrap_privileged", &self.bootstrap_privileged),
            ("reward_parts", &self.reward_parts),
        ] {
            if let Some((i, v)) = first_non_finite(values) {
                return bad(format!("{name}[{i}] is {v}: values must be finite"));
            }
        }
        Ok(())
    }
}

/// `dynav_msgs/msg/TrainStats`: progress of a training run, on `dynav/train/stats`, published
/// by the learner after every update. Episode figures are over the episodes that ended since the
/// previous update.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainStats {
    /// Stamp (wall clock).
    pub header: Header,
    /// Run name.
    pub run: String,
    /// Policy name.
    pub policy: String,
    /// Version published after this update.
    pub policy_version: u64,
    /// Env steps learned from so far.
    pub env_steps: u64,
    /// The run's env-step budget.
    pub total_env_steps: u64,
    /// Updates so far.
    pub updates: u64,
    /// Wall time of the run so far (over resumes), s.
    pub wall_time: f64,
    /// Env steps per second since the previous update.
    pub env_steps_per_s: f32,
    /// Samples per second through forward + backward + Adam in the update.
    pub learner_samples_per_s: f32,
    /// Episodes that ended since the previous update.
    pub episodes: u32,
    /// Their mean return.
    pub mean_return: f32,
    /// Fraction that reached the goal.
    pub success_rate: f32,
    /// Fraction that collided.
    pub collision_rate: f32,
    /// Fraction that timed out.
    pub timeout_rate: f32,
    /// Their mean average speed, m/s.
    pub mean_speed: f32,
    /// PPO clipped surrogate loss (mean over minibatches).
    pub policy_loss: f32,
    /// Clipped value loss.
    pub value_loss: f32,
    /// Entropy of the pre-squash Gaussian.
    pub entropy: f32,
    /// Approximate KL divergence `mean((r - 1) - ln r)`.
    pub approx_kl: f32,
    /// Fraction of samples whose ratio was clipped.
    pub clip_fraction: f32,
    /// Learning rate of the update.
    pub learning_rate: f32,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f32,
    /// Chunks learned from.
    pub chunks_used: u64,
    /// Chunks dropped as too stale.
    pub chunks_dropped: u64,
    /// Workers heard from since the previous update.
    pub workers: u32,
}

/// `dynav_msgs/msg/FlightState`: what a pilot watches, for live plots; on
/// `dynav/agent/{id}/flight` at the control rate, from the simulator and the drone bridge.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FlightState {
    /// Stamp of the control step.
    pub header: Header,
    /// The agent.
    pub agent_id: u32,
    /// Horizontal speed, m/s.
    pub speed: f32,
    /// Magnitude of the horizontal acceleration command applied, m/s^2.
    pub accel_cmd: f32,
    /// Horizontal distance to the nearest lidar return the obstacle map counts (within d_max
    /// and the height band), m; d_max when the newest sub-scan has none.
    pub nearest_return: f32,
    /// Distance from the drone's surface to the nearest obstacle surface (the simulator's
    /// ground truth), m; NaN where it is not known.
    pub clearance: f32,
    /// Horizontal distance to the goal, m; NaN without a goal.
    pub goal_distance: f32,
}
