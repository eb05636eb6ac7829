//! The Zenoh key space of dynav: the one place that builds and parses keys
//! (`docs/architecture.md` lists the publisher and subscriber of each).
//!
//! ```text
//! dynav/agent/{id}/points        sensor_msgs/PointCloud2     lidar sub-scan, body frame
//! dynav/agent/{id}/odom          nav_msgs/Odometry
//! dynav/agent/{id}/goal          geometry_msgs/PointStamped
//! dynav/agent/{id}/obs_map       sensor_msgs/Image           obstacle map, for viewing
//! dynav/agent/{id}/accel_cmd     geometry_msgs/AccelStamped  the command actually applied
//! dynav/agent/{id}/status        dynav_msgs/AgentStatus      episode events, failsafe state
//! dynav/agent/{id}/scene         visualization_msgs/MarkerArray  3-D scene: drone, goal, obstacles
//! dynav/agent/{id}/flight        dynav_msgs/FlightState      speed, command, nearest obstacle
//! dynav/agent/{id}/tf            tf2_msgs/TFMessage          world -> body, for 3-D viewers
//! dynav/policy/{name}/act        queryable: ActRequest -> ActReply
//! dynav/policy/{name}/info       queryable: (no payload) -> PolicyInfo
//! dynav/policy/{name}/update     dynav_msgs/PolicyUpdate     ONNX bytes + version, learner -> servers
//! dynav/policy/{name}/status     dynav_msgs/PolicyStatus     loaded / refused / stopped, server -> anyone
//! dynav/policy/{name}/exchange   dynav_msgs/ActExchange      each answered request with its reply
//! dynav/train/rollout/{worker}   dynav_msgs/RolloutChunk
//! dynav/train/stats              dynav_msgs/TrainStats
//! ```
//!
//! Wildcards: [`ALL`] (`dynav/**`, the recorder's default), [`ALL_AGENTS`], [`ALL_POLICIES`],
//! [`ALL_ROLLOUTS`], [`agent_all`] (one agent), [`every_agent`] and [`every_policy`] (one topic of
//! all agents or policies). The bridge's sensor inputs are ROS 2 topics, not dynav keys: their
//! keys are built by `dynav_bridge::ros` for zenoh-bridge-ros2dds or rmw_zenoh.
//!
//! Agent ids, policy names and worker names are single key chunks: non-empty, without `/`,
//! without the Zenoh wildcard and reserved characters `*`, `$`, `#`, `?`, and without
//! whitespace or control characters. Builders validate them and return a [`KeyError`]
//! otherwise; [`Key::parse`] turns a concrete key (e.g. one a recorder received) back into a
//! [`Key`], whose [`Key::ros_type`] names the message type of its payload.

use crate::msg::{dynav_msgs, geometry_msgs, nav_msgs, sensor_msgs, tf2_msgs, visualization_msgs, RosMessage};
use std::fmt;
use std::str::FromStr;

/// First chunk of every dynav key.
pub const ROOT: &str = "dynav";
/// Key expression matching every dynav key (the recorder's default).
pub const ALL: &str = "dynav/**";
/// Key expression matching every agent key.
pub const ALL_AGENTS: &str = "dynav/agent/**";
/// Key expression matching every policy key.
pub const ALL_POLICIES: &str = "dynav/policy/**";
/// Key expression matching every rollout-worker key.
pub const ALL_ROLLOUTS: &str = "dynav/train/rollout/*";
/// `dynav/train/stats`.
pub const TRAIN_STATS: &str = "dynav/train/stats";

/// Errors building or parsing a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    /// An id or name is empty.
    #[error("{what} is empty")]
    Empty {
        /// What was being validated (`"agent id"`, `"policy name"`, ...).
        what: &'static str,
    },
    /// An id or name contains a character that cannot appear in a key chunk.
    #[error("{what} {value:?} contains {ch:?}, which is not allowed in a key chunk (no '/', '*', '$', '#', '?', whitespace or control characters)")]
    ForbiddenChar {
        /// What was being validated.
        what: &'static str,
        /// The offending value.
        value: String,
        /// The first forbidden character.
        ch: char,
    },
    /// A key is not one of dynav's keys.
    #[error("{key:?} is not a dynav key: {reason}")]
    NotADynavKey {
        /// The key.
        key: String,
        /// Why it was not recognised.
        reason: String,
    },
}

/// Checks that `value` can be one chunk of a concrete key; `what` names it in the error.
///
/// # Errors
/// [`KeyError::Empty`] or [`KeyError::ForbiddenChar`].
pub fn validate_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    if value.is_empty() {
        return Err(KeyError::Empty { what });
    }
    if let Some(ch) =
        value.chars().find(|c| matches!(c, '/' | '*' | '$' | '#' | '?') || c.is_whitespace() || c.is_control())
    {
        return Err(KeyError::ForbiddenChar { what, value: value.to_owned(), ch });
    }
    Ok(())
}

/// The per-agent streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum AgentTopic {
    /// `points`: lidar sub-scan in the body frame, `sensor_msgs/PointCloud2`.
    Points,
    /// `odom`: `nav_msgs/Odometry`.
    Odom,
    /// `goal`: goal position, `geometry_msgs/PointStamped`.
    Goal,
    /// `obs_map`: the obstacle map for viewing, `sensor_msgs/Image` (32FC1).
    ObsMap,
    /// `accel_cmd`: the acceleration command actually applied, `geometry_msgs/AccelStamped`.
    AccelCmd,
    /// `status`: episode events and failsafe state, `dynav_msgs/AgentStatus`.
    Status,
    /// `scene`: the 3-D scene for viewers (drone, goal and, in simulation, the obstacles),
    /// `visualization_msgs/MarkerArray`.
    Scene,
    /// `flight`: speed, command and nearest obstacle for live plots, `dynav_msgs/FlightState`.
    Flight,
    /// `tf`: the world -> body transform (the frame of `points`), `tf2_msgs/TFMessage`.
    Tf,
}

impl AgentTopic {
    /// Every agent topic.
    pub const ALL: [AgentTopic; 9] = [
        AgentTopic::Points,
        AgentTopic::Odom,
        AgentTopic::Goal,
        AgentTopic::ObsMap,
        AgentTopic::AccelCmd,
        AgentTopic::Status,
        AgentTopic::Scene,
        AgentTopic::Flight,
        AgentTopic::Tf,
    ];

    /// The key chunk (`"points"`, `"accel_cmd"`, ...).
    pub const fn as_str(self) -> &'static str {
        match self {
            AgentTopic::Points => "points",
            AgentTopic::Odom => "odom",
            AgentTopic::Goal => "goal",
            AgentTopic::ObsMap => "obs_map",
            AgentTopic::AccelCmd => "accel_cmd",
            AgentTopic::Status => "status",
            AgentTopic::Scene => "scene",
            AgentTopic::Flight => "flight",
            AgentTopic::Tf => "tf",
        }
    }

    /// The topic for a key chunk.
    pub fn from_chunk(chunk: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == chunk)
    }

    /// ROS 2 type name of the messages on this topic.
    pub const fn ros_type(self) -> &'static str {
        match self {
            AgentTopic::Points => sensor_msgs::PointCloud2::TYPE_NAME,
            AgentTopic::Odom => nav_msgs::Odometry::TYPE_NAME,
            AgentTopic::Goal => geometry_msgs::PointStamped::TYPE_NAME,
            AgentTopic::ObsMap => sensor_msgs::Image::TYPE_NAME,
            AgentTopic::AccelCmd => geometry_msgs::AccelStamped::TYPE_NAME,
            AgentTopic::Status => dynav_msgs::AgentStatus::TYPE_NAME,
            AgentTopic::Scene => visualization_msgs::MarkerArray::TYPE_NAME,
            AgentTopic::Flight => dynav_msgs::FlightState::TYPE_NAME,
            AgentTopic::Tf => tf2_msgs::TFMessage::TYPE_NAME,
        }
    }
}

impl fmt::Display for AgentTopic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The per-policy keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PolicyTopic {
    /// `act`: queryable, `ActRequest` -> `ActReply`.
    Act,
    /// `info`: queryable, model name, version, input/output spec.
    Info,
    /// `update`: new model (ONNX bytes + version), learner -> servers.
    Update,
    /// `status`: server events (loaded, refused, ...), `PolicyStatus`.
    Status,
    /// `exchange`: copies of answered act queries, `ActExchange`, for recording.
    Exchange,
}

impl PolicyTopic {
    /// Every policy topic.
    pub const ALL: [PolicyTopic; 5] =
        [PolicyTopic::Act, PolicyTopic::Info, PolicyTopic::Update, PolicyTopic::Status, PolicyTopic::Exchange];

    /// The key chunk.
    pub const fn as_str(self) -> &'static str {
        match self {
            PolicyTopic::Act => "act",
            PolicyTopic::Info => "info",
            PolicyTopic::Update => "update",
            PolicyTopic::Status => "status",
            PolicyTopic::Exchange => "exchange",
        }
    }

    /// The topic for a key chunk.
    pub fn from_chunk(chunk: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == chunk)
    }

    /// True for keys served by a queryable (`act`, `info`).
    pub const fn is_queryable(self) -> bool {
        matches!(self, PolicyTopic::Act | PolicyTopic::Info)
    }
}

impl fmt::Display for PolicyTopic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A parsed, valid dynav key.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Key {
    /// `dynav/agent/{id}/{topic}`.
    Agent {
        /// Agent id.
        id: String,
        /// Which stream.
        topic: AgentTopic,
    },
    /// `dynav/policy/{name}/{topic}`.
    Policy {
        /// Policy name.
        name: String,
        /// Which key.
        topic: PolicyTopic,
    },
    /// `dynav/train/rollout/{worker}`.
    Rollout {
        /// Rollout worker name.
        worker: String,
    },
    /// `dynav/train/stats`.
    TrainStats,
}

impl Key {
    /// `dynav/agent/{id}/{topic}`; `id` is anything that displays as a valid chunk (a number
    /// or a name).
    ///
    /// # Errors
    /// [`KeyError`] if `id` is not a valid chunk.
    pub fn agent(id: impl fmt::Display, topic: AgentTopic) -> Result<Self, KeyError> {
        let id = id.to_string();
        validate_chunk("agent id", &id)?;
        Ok(Key::Agent { id, topic })
    }

    /// `dynav/policy/{name}/{topic}`.
    ///
    /// # Errors
    /// [`KeyError`] if `name` is not a valid chunk.
    pub fn policy(name: impl Into<String>, topic: PolicyTopic) -> Result<Self, KeyError> {
        let name = name.into();
        validate_chunk("policy name", &name)?;
        Ok(Key::Policy { name, topic })
    }

    /// `dynav/train/rollout/{worker}`.
    ///
    /// # Errors
    /// [`KeyError`] if `worker` is not a valid chunk.
    pub fn rollout(worker: impl Into<String>) -> Result<Self, KeyError> {
        let worker = worker.into();
        validate_chunk("rollout worker name", &worker)?;
        Ok(Key::Rollout { worker })
    }

    /// Parses a concrete key (no wildcards).
    ///
    /// # Errors
    /// [`KeyError::NotADynavKey`] for keys outside the key space, and the chunk errors for
    /// invalid ids or names.
    pub fn parse(key: &str) -> Result<Self, KeyError> {
        let not = |reason: &str| KeyError::NotADynavKey { key: key.to_owned(), reason: reason.to_owned() };
        let chunks: Vec<&str> = key.split('/').collect();
        let rest = match chunks.split_first() {
            Some((&ROOT, rest)) => rest,
            _ => return Err(not("it does not start with \"dynav/\"")),
        };
        match rest {
            ["agent", id, topic] => {
                let topic = AgentTopic::from_chunk(topic).ok_or_else(|| {
                    not("unknown agent topic (expected points, odom, goal, obs_map, accel_cmd or status)")
                })?;
                Key::agent(id, topic)
            }
            ["policy", name, topic] => {
                let topic = PolicyTopic::from_chunk(topic)
                    .ok_or_else(|| not("unknown policy topic (expected act, info, update, status or exchange)"))?;
                Key::policy(*name, topic)
            }
            ["train", "rollout", worker] => Key::rollout(*worker),
            ["train", "stats"] => Ok(Key::TrainStats),
            ["agent", ..] => Err(not("expected dynav/agent/{id}/{topic}")),
            ["policy", ..] => Err(not("expected dynav/policy/{name}/{topic}")),
            ["train", ..] => Err(not("expected dynav/train/rollout/{worker} or dynav/train/stats")),
            _ => Err(not("unknown category (expected agent, policy or train)")),
        }
    }

    /// The key as a string (same as `to_string()`).
    pub fn to_key_expr(&self) -> String {
        self.to_string()
    }

    /// ROS 2 type name of the payload put or published on this key (for a queryable, the
    /// query's payload), or `None` where there is none (`info` queries carry nothing).
    pub fn ros_type(&self) -> Option<&'static str> {
        match self {
            Key::Agent { topic, .. } => Some(topic.ros_type()),
            Key::Policy { topic, .. } => Some(match topic {
                PolicyTopic::Act => dynav_msgs::ActRequest::TYPE_NAME,
                PolicyTopic::Info => return None,
                PolicyTopic::Update => dynav_msgs::PolicyUpdate::TYPE_NAME,
                PolicyTopic::Status => dynav_msgs::PolicyStatus::TYPE_NAME,
                PolicyTopic::Exchange => dynav_msgs::ActExchange::TYPE_NAME,
            }),
            Key::Rollout { .. } => Some(dynav_msgs::RolloutChunk::TYPE_NAME),
            Key::TrainStats => Some(dynav_msgs::TrainStats::TYPE_NAME),
        }
    }

    /// ROS 2 type name of the replies on a queryable key (`ActReply` for `act`).
    pub fn reply_ros_type(&self) -> Option<&'static str> {
        match self {
            Key::Policy { topic: PolicyTopic::Act, .. } => Some(dynav_msgs::ActReply::TYPE_NAME),
            Key::Policy { topic: PolicyTopic::Info, .. } => Some(dynav_msgs::PolicyInfo::TYPE_NAME),
            _ => None,
        }
    }

    /// True for keys served by a queryable.
    pub fn is_queryable(&self) -> bool {
        matches!(self, Key::Policy { topic, .. } if topic.is_queryable())
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Key::Agent { id, topic } => write!(f, "{ROOT}/agent/{id}/{topic}"),
            Key::Policy { name, topic } => write!(f, "{ROOT}/policy/{name}/{topic}"),
            Key::Rollout { worker } => write!(f, "{ROOT}/train/rollout/{worker}"),
            Key::TrainStats => f.write_str(TRAIN_STATS),
        }
    }
}

impl FromStr for Key {
    type Err = KeyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Key::parse(s)
    }
}

/// ROS 2 type name of the payload on a concrete key (see [`Key::ros_type`]).
///
/// # Errors
/// As [`Key::parse`].
pub fn ros_type_of(key: &str) -> Result<Option<&'static str>, KeyError> {
    Ok(Key::parse(key)?.ros_type())
}

/// `dynav/agent/{id}/{topic}`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent(id: impl fmt::Display, topic: AgentTopic) -> Result<String, KeyError> {
    Ok(Key::agent(id, topic)?.to_string())
}

/// `dynav/agent/{id}/points`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_points(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Points)
}

/// `dynav/agent/{id}/odom`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_odom(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Odom)
}

/// `dynav/agent/{id}/goal`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_goal(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Goal)
}

/// `dynav/agent/{id}/obs_map`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_obs_map(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::ObsMap)
}

/// `dynav/agent/{id}/accel_cmd`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_accel_cmd(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::AccelCmd)
}

/// `dynav/agent/{id}/status`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_status(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Status)
}

/// `dynav/agent/{id}/scene`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_scene(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Scene)
}

/// `dynav/agent/{id}/flight`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_flight(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Flight)
}

/// `dynav/agent/{id}/tf`.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_tf(id: impl fmt::Display) -> Result<String, KeyError> {
    agent(id, AgentTopic::Tf)
}

/// `dynav/agent/{id}/**`: every stream of one agent.
///
/// # Errors
/// [`KeyError`] if `id` is not a valid chunk.
pub fn agent_all(id: impl fmt::Display) -> Result<String, KeyError> {
    let id = id.to_string();
    validate_chunk("agent id", &id)?;
    Ok(format!("{ROOT}/agent/{id}/**"))
}

/// `dynav/agent/*/{topic}`: one stream of every agent.
pub fn every_agent(topic: AgentTopic) -> String {
    format!("{ROOT}/agent/*/{topic}")
}

/// `dynav/policy/*/{topic}`: one topic of every policy.
pub fn every_policy(topic: PolicyTopic) -> String {
    format!("{ROOT}/policy/*/{topic}")
}

/// `dynav/policy/{name}/{topic}`.
///
/// # Errors
/// [`KeyError`] if `name` is not a valid chunk.
pub fn policy(name: &str, topic: PolicyTopic) -> Result<String, KeyError> {
    Ok(Key::policy(name, topic)?.to_string())
}

/// `dynav/policy/{name}/act`.
///
/// # Errors
/// [`KeyError`] if `name` is not a valid chunk.
pub fn policy_act(name: &str) -> Result<String, KeyError> {
    policy(name, PolicyTopic::Act)
}

/// `dynav/policy/{name}/info`.
///
/// # Errors
/// [`KeyError`] if `name` is not a valid chunk.
pub fn policy_info(name: &str) -> Result<String, KeyError> {
    policy(name, PolicyTopic::Info)
}

/// `dynav/policy/{name}/update`.
///
/// # Errors
/// [`KeyError`] if `name` is not a valid chunk.
pub fn policy_update(name: &str) -> Result<String, KeyError> {
    policy(name, PolicyTopic::Update)
}

/// `dynav/policy/{name}/status`.
///
/// # Errors
/// [`KeyError`] if `name` is not a valid chunk.
pub fn policy_status(name: &str) -> Result<String, KeyError> {
    policy(name, PolicyTopic::Status)
}

/// `dynav/policy/{name}/exchange`.
///
/// # Errors
/// [`KeyError`] if `name` is not a valid chunk.
pub fn policy_exchange(name: &str) -> Result<String, KeyError> {
    policy(name, PolicyTopic::Exchange)
}

/// `dynav/train/rollout/{worker}`.
///
/// # Errors
/// [`KeyError`] if `worker` is not a valid chunk.
pub fn train_rollout(worker: &str) -> Result<String, KeyError> {
    Ok(Key::rollout(worker)?.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builders_produce_the_design_keys() -> Result<(), KeyError> {
        assert_eq!(agent_points(3)?, "dynav/agent/3/points");
        assert_eq!(agent_odom("drone1")?, "dynav/agent/drone1/odom");
        assert_eq!(agent_goal(0)?, "dynav/agent/0/goal");
        assert_eq!(agent_obs_map(12)?, "dynav/agent/12/obs_map");
        assert_eq!(agent_accel_cmd(12)?, "dynav/agent/12/accel_cmd");
        assert_eq!(agent_scene(12)?, "dynav/agent/12/scene");
        assert_eq!(agent_flight(12)?, "dynav/agent/12/flight");
        assert_eq!(agent_tf(12)?, "dynav/agent/12/tf");
        assert_eq!(agent_status(u32::MAX)?, "dynav/agent/4294967295/status");
        assert_eq!(policy_act("paper")?, "dynav/policy/paper/act");
        assert_eq!(policy_info("paper")?, "dynav/policy/paper/info");
        assert_eq!(policy_update("paper-v2")?, "dynav/policy/paper-v2/update");
        assert_eq!(train_rollout("worker-0")?, "dynav/train/rollout/worker-0");
        assert_eq!(Key::TrainStats.to_string(), TRAIN_STATS);
        assert_eq!(agent_all(5)?, "dynav/agent/5/**");
        assert_eq!(every_agent(AgentTopic::Status), "dynav/agent/*/status");
        assert_eq!(policy_status("paper")?, "dynav/policy/paper/status");
        assert_eq!(policy_exchange("paper")?, "dynav/policy/paper/exchange");
        assert_eq!(every_policy(PolicyTopic::Update), "dynav/policy/*/update");
        Ok(())
    }

    #[test]
    fn invalid_chunks_are_refused() {
        for bad in ["a/b", "*", "**", "x$y", "#1", "what?", "two words", "tab\t", "nul\0"] {
            let err = agent_points(bad).expect_err(bad);
            assert!(matches!(err, KeyError::ForbiddenChar { .. }), "{bad}: {err}");
            assert!(policy_act(bad).is_err(), "{bad}");
            assert!(train_rollout(bad).is_err(), "{bad}");
        }
        assert_eq!(agent_points("").expect_err("empty"), KeyError::Empty { what: "agent id" });
        assert!(policy_act("").is_err());
        let msg = policy_act("a*").expect_err("wildcard").to_string();
        assert!(msg.contains("policy name \"a*\" contains '*'"), "{msg}");
        // Unicode names are fine.
        assert!(agent_points("drohne-ä").is_ok());
    }

    #[test]
    fn parse_round_trips_every_key() -> Result<(), KeyError> {
        let mut keys: Vec<Key> = AgentTopic::ALL.into_iter().map(|t| Key::agent(7, t)).collect::<Result<_, _>>()?;
        for t in PolicyTopic::ALL {
            keys.push(Key::policy("paper", t)?);
        }
        keys.push(Key::rollout("w3")?);
        keys.push(Key::TrainStats);
        for key in keys {
            let text = key.to_string();
            assert_eq!(Key::parse(&text)?, key, "{text}");
            assert_eq!(text.parse::<Key>()?, key);
        }
        Ok(())
    }

    #[test]
    fn parse_refuses_foreign_and_malformed_keys() {
        for bad in [
            "",
            "dynav",
            "dynav/",
            "rt/dynav/agent/1/points",
            "dynav/agent/1",
            "dynav/agent/1/points/extra",
            "dynav/agent//points",
            "dynav/agent/1/lidar",
            "dynav/agent/*/points",
            "dynav/policy/paper",
            "dynav/policy/paper/act/x",
            "dynav/policy/paper/predict",
            "dynav/train/rollout",
            "dynav/train/stats/x",
            "dynav/train/other",
            "dynav/unknown/x",
            "Dynav/agent/1/points",
        ] {
            assert!(Key::parse(bad).is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn keys_map_to_ros_types() -> Result<(), KeyError> {
        let t = |k: &str| ros_type_of(k);
        assert_eq!(t("dynav/agent/1/points")?, Some("sensor_msgs/msg/PointCloud2"));
        assert_eq!(t("dynav/agent/1/odom")?, Some("nav_msgs/msg/Odometry"));
        assert_eq!(t("dynav/agent/1/goal")?, Some("geometry_msgs/msg/PointStamped"));
        assert_eq!(t("dynav/agent/1/obs_map")?, Some("sensor_msgs/msg/Image"));
        assert_eq!(t("dynav/agent/1/accel_cmd")?, Some("geometry_msgs/msg/AccelStamped"));
        assert_eq!(t("dynav/agent/1/status")?, Some("dynav_msgs/msg/AgentStatus"));
        assert_eq!(t("dynav/policy/p/act")?, Some("dynav_msgs/msg/ActRequest"));
        assert_eq!(t("dynav/policy/p/info")?, None);
        assert_eq!(t("dynav/policy/p/update")?, Some("dynav_msgs/msg/PolicyUpdate"));
        assert_eq!(t("dynav/policy/p/status")?, Some("dynav_msgs/msg/PolicyStatus"));
        assert_eq!(t("dynav/policy/p/exchange")?, Some("dynav_msgs/msg/ActExchange"));
        assert_eq!(Key::parse("dynav/policy/p/info")?.reply_ros_type(), Some("dynav_msgs/msg/PolicyInfo"));
        assert_eq!(t("dynav/train/stats")?, Some("dynav_msgs/msg/TrainStats"));
        assert_eq!(t("dynav/train/rollout/w0")?, Some("dynav_msgs/msg/RolloutChunk"));
        let act = Key::parse("dynav/policy/p/act")?;
        assert_eq!(act.reply_ros_type(), Some("dynav_msgs/msg/ActReply"));
        assert!(act.is_queryable());
        assert!(Key::parse("dynav/policy/p/info")?.is_queryable());
        assert!(!Key::parse("dynav/policy/p/update")?.is_queryable());
        assert!(!Key::parse("dynav/agent/1/odom")?.is_queryable());
        // Every type a key names has an embedded schema.
        for topic in AgentTopic::ALL {
            assert!(crate::msg::definition(topic.ros_type()).is_some(), "{topic}");
        }
        Ok(())
    }
}
