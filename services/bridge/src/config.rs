//! The bridge's configuration (TOML; every key optional, unknown keys are errors). The embedded
//! default is `services/bridge/config/default.toml`.

use crate::failsafe::{AltitudeHold, FailsafeConfig};
use crate::ros::RosLayout;
use dynav_proto::encoder::EncoderConfig;
use serde::{Deserialize, Serialize};

/// The embedded default configuration.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// Where the ROS 2 sensor topics come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosConfig {
    /// Key layout.
    pub layout: RosLayout,
    /// The lidar topic (livox_ros_driver2, xfer_format 0: PointCloud2 in the lidar frame).
    pub points_topic: String,
    /// The odometry topic (Fast-LIO's `/Odometry`).
    pub odom_topic: String,
    /// Frame of the odometry's twist: `world` (what Fast-LIO fills in, whatever its
    /// child_frame_id says) or `body` (the nav_msgs convention; rotated into W by the pose).
    pub twist_frame: String,
}

impl Default for RosConfig {
    fn default() -> Self {
        Self {
            layout: RosLayout::default(),
            points_topic: "/livox/lidar".into(),
            odom_topic: "/Odometry".into(),
            twist_frame: "world".into(),
        }
    }
}

/// The MAVLink link to the autopilot: one fixed peer; datagrams from any other address and
/// frames from any other system/component id are dropped and counted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MavlinkConfig {
    /// Local UDP address to bind (PX4 SITL's onboard link sends to 14540). Loopback by default:
    /// bind the interface that reaches the autopilot, never all of them without need.
    pub listen: String,
    /// The autopilot's UDP address `ip:port` (PX4 SITL's onboard link sends from 14580). Setpoints
    /// go there and nowhere else; the bridge never learns its peer from traffic.
    pub peer: String,
    /// Our system id.
    pub system_id: u8,
    /// Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The autopilot's system id (frames from other ids are dropped).
    pub target_system: u8,
    /// The autopilot's component id (frames from other ids are dropped).
    pub target_component: u8,
    /// Setpoint stream rate, Hz (PX4 needs > 2 Hz; the issue asks >= 20).
    pub setpoint_hz: f32,
    /// MAVLink 2 message signing: a file holding the 32-byte key shared with the autopilot as 64
    /// hex digits; empty = unsigned. With a key, every frame sent is signed and unsigned or
    /// wrongly signed frames are dropped.
    pub signing_key_file: String,
    /// Link id written into our signatures.
    pub signing_link_id: u8,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:14540".into(),
            peer: "127.0.0.1:14580".into(),
            system_id: 1,
            component_id: 191,
            target_system: 1,
            target_component: 1,
            setpoint_hz: 50.0,
            signing_key_file: String::new(),
            signing_link_id: 0,
        }
    }
}

impl MavlinkConfig {
    /// The link to open: the configured peer, the autopilot's ids, and the signing key read from
    /// its file.
    ///
    /// # Errors
    /// [`ConfigError`] if the peer is not `ip:port` or the key file cannot be read or parsed.
    pub fn link(&self) -> Result<dynav_proto::mav::LinkConfig, ConfigError> {
        let peer = self
            .peer
            .parse()
            .map_err(|e| ConfigError(format!("mavlink.peer = {:?} is not an ip:port: {e}", self.peer)))?;
        let signing = if self.signing_key_file.is_empty() {
            None
        } else {
            let text = std::fs::read_to_string(&self.signing_key_file)
                .map_err(|e| ConfigError(format!("mavlink.signing_key_file {:?}: {e}", self.signing_key_file)))?;
            Some(
                dynav_proto::mav::Signing::from_hex(&text, self.signing_link_id)
                    .map_err(|e| ConfigError(format!("mavlink.signing_key_file {:?}: {e}", self.signing_key_file)))?,
            )
        };
        Ok(dynav_proto::mav::LinkConfig {
            local: self.listen.clone(),
            peer,
            system_id: self.system_id,
            component_id: self.component_id,
            accept_from: Some((self.target_system, self.target_component)),
            signing,
        })
    }
}

/// Offboard entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OffboardConfig {
    /// Stream setpoints this long to a heard autopilot before asking for OFFBOARD (PX4 wants more
    /// than 1 s), counted from the first heartbeat heard while streaming.
    pub stream_before_s: f32,
    /// Ask for OFFBOARD and arm by itself, once odometry, lidar, goal, policy and the autopilot's
    /// heartbeat are all fresh (off by default: an operator engages, e.g. from QGroundControl).
    pub auto_engage: bool,
    /// Repeat the mode and arm commands this often until the heartbeat shows both.
    pub retry_s: f32,
}

impl Default for OffboardConfig {
    fn default() -> Self {
        Self { stream_before_s: 1.5, auto_engage: false, retry_s: 1.0 }
    }
}

/// The whole bridge configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    /// Agent id of `dynav/agent/{id}/*` (status, goal, obs_map, accel_cmd).
    pub agent_id: u32,
    /// Policy to ask.
    pub policy: String,
    /// Policy decisions per second.
    pub control_hz: f32,
    /// Largest horizontal acceleration commanded per axis, m/s^2 (the policy's a_max).
    pub a_max: f32,
    /// Speed governor on each policy reply, m/s (`dynav_proto::governor`, the simulator's
    /// `[drone] speed_limit`); 0 = off. A policy trained with a governor needs the same one here.
    pub speed_limit: f32,
    /// Initial goal `[x, y]` in W (also settable on `dynav/agent/{id}/goal`); none = wait.
    pub goal: Option<[f32; 2]>,
    /// ROS 2 inputs.
    pub ros: RosConfig,
    /// MAVLink.
    pub mavlink: MavlinkConfig,
    /// Offboard entry.
    pub offboard: OffboardConfig,
    /// Failsafe limits.
    pub failsafe: FailsafeConfig,
    /// Vertical loop.
    pub altitude: AltitudeHold,
    /// The encoder (must match the policy's observation spec; checked at start).
    pub encoder: EncoderConfig,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            agent_id: 0,
            policy: "dynav-default".into(),
            control_hz: 20.0,
            a_max: 6.0,
            speed_limit: 0.0,
            goal: None,
            ros: RosConfig::default(),
            mavlink: MavlinkConfig::default(),
            offboard: OffboardConfig::default(),
            failsafe: FailsafeConfig::default(),
            altitude: AltitudeHold::default(),
            encoder: EncoderConfig::default(),
        }
    }
}

/// Errors of the configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("bridge config: {0}")]
pub struct ConfigError(pub String);

impl BridgeConfig {
    /// Parses and checks a TOML text.
    ///
    /// # Errors
    /// [`ConfigError`] with the parser's or the check's message.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let c: BridgeConfig = toml::from_str(text).map_err(|e| ConfigError(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`ConfigError`] naming the first bad value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError(m));
        if !(self.control_hz > 0.0 && self.control_hz <= 200.0) {
            return bad(format!("control_hz = {} must be in (0, 200]", self.control_hz));
        }
        if self.mavlink.setpoint_hz < 20.0 {
            return bad(format!("mavlink.setpoint_hz = {} is below 20 Hz", self.mavlink.setpoint_hz));
        }
        if self.a_max.is_nan() || self.a_max <= 0.0 {
            return bad("a_max must be positive".into());
        }
        if !(self.speed_limit.is_finite() && self.speed_limit >= 0.0) {
            return bad(format!("speed_limit = {} must be 0 (off) or a positive speed in m/s", self.speed_limit));
        }
        let f = &self.failsafe;
        if f.fence_min[0] >= f.fence_max[0] || f.fence_min[1] >= f.fence_max[1] {
            return bad("failsafe.fence_min must be below fence_max on both axes".into());
        }
        if let Some(g) = self.goal {
            if !f.inside(g) {
                return bad(format!("goal {g:?} is outside the geofence {:?}..{:?}", f.fence_min, f.fence_max));
            }
        }
        if !(self.offboard.stream_before_s >= 1.0 && self.offboard.stream_before_s.is_finite()) {
            return bad(format!(
                "offboard.stream_before_s = {} must be at least 1 s (PX4 refuses OFFBOARD sooner)",
                self.offboard.stream_before_s
            ));
        }
        if !(self.offboard.retry_s > 0.0 && self.offboard.retry_s.is_finite()) {
            return bad(format!("offboard.retry_s = {} must be positive", self.offboard.retry_s));
        }
        if f.heartbeat_timeout_ms == 0 || f.odom_timeout_ms == 0 || f.lidar_timeout_ms == 0 {
            return bad("failsafe timeouts must be positive".into());
        }
        self.mavlink
            .peer
            .parse::<std::net::SocketAddr>()
            .map_err(|e| ConfigError(format!("mavlink.peer = {:?} is not an ip:port: {e}", self.mavlink.peer)))?;
        if !matches!(self.ros.twist_frame.as_str(), "world" | "body") {
            return bad(format!("ros.twist_frame = {:?}: expected world or body", self.ros.twist_frame));
        }
        self.encoder.validate().map_err(|e| ConfigError(e.to_string()))?;
        dynav_proto::keys::validate_chunk("policy name", &self.policy).map_err(|e| ConfigError(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_default_is_the_default() {
        assert_eq!(BridgeConfig::from_toml(DEFAULT_TOML).unwrap(), BridgeConfig::default());
    }

    #[test]
    fn bad_values_are_named() {
        let e = BridgeConfig::from_toml("goal = [100.0, 0.0]\n").unwrap_err().to_string();
        assert!(e.contains("outside the geofence"), "{e}");
        let e = BridgeConfig::from_toml("[mavlink]\nsetpoint_hz = 5.0\n").unwrap_err().to_string();
        assert!(e.contains("below 20 Hz"), "{e}");
        let e =
            BridgeConfig::from_toml("[ros]\nlayout = { kind = \"rmw_zenoh\", domain = 3 }\ntwist = 1\n").unwrap_err();
        assert!(e.to_string().contains("unknown field"), "{e}");
        let e = BridgeConfig::from_toml("[mavlink]\npeer = \"\"\n").unwrap_err().to_string();
        assert!(e.contains("mavlink.peer"), "{e}");
    }

    #[test]
    fn the_drone_config_in_deploy_parses_and_is_safe() {
        let c = BridgeConfig::from_toml(include_str!("../../../deploy/bridge/drone.toml")).unwrap();
        assert!(!c.offboard.auto_engage, "the pilot engages a real aircraft");
        assert!(c.mavlink.link().unwrap().local.starts_with("127.0.0.1:"));
        assert_eq!(c.mavlink.link().unwrap().accept_from, Some((1, 1)));
    }

    #[test]
    fn defaults_are_safe() {
        let c = BridgeConfig::default();
        assert!(!c.offboard.auto_engage, "the bridge must not arm by itself unless asked to");
        let link = c.mavlink.link().unwrap();
        assert!(link.local.starts_with("127.0.0.1:"), "{}", link.local);
        assert_eq!(link.peer, "127.0.0.1:14580".parse().unwrap());
        assert_eq!(link.accept_from, Some((1, 1)));
        assert!(link.signing.is_none());
    }

    #[test]
    fn the_signing_key_comes_from_its_file() {
        let dir = std::env::temp_dir().join(format!("dynav-bridge-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (good, bad) = (dir.join("good.key"), dir.join("bad.key"));
        std::fs::write(&good, format!("{}\n", "42".repeat(32))).unwrap();
        std::fs::write(&bad, "42").unwrap();
        let mut m = MavlinkConfig { signing_key_file: good.display().to_string(), ..MavlinkConfig::default() };
        assert_eq!(m.link().unwrap().signing.map(|s| s.key), Some([0x42; 32]));
        m.signing_key_file = bad.display().to_string();
        assert!(m.link().unwrap_err().to_string().contains("64 hex digits"));
        m.signing_key_file = dir.join("missing.key").display().to_string();
        assert!(m.link().is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
