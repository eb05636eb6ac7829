//! The two ways ROS 2 topics appear on Zenoh, and the key expressions the bridge subscribes to.
//!
//! * **zenoh-bridge-ros2dds**: the key is the topic name without its leading `/`, optionally
//!   behind a namespace prefix (`--namespace`): `/livox/lidar` -> `livox/lidar` or
//!   `robot1/livox/lidar`. Payload: the CDR message with its 4-byte encapsulation header.
//! * **rmw_zenoh** (Humble backport and Jazzy): `<domain_id>/<topic without leading />/<DDS type
//!   name>/<type hash>`, e.g. `0/livox/lidar/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_...`
//!   (Humble publishes `TypeHashNotSupported` as the hash). Payload: the same CDR; each sample
//!   carries a 33-byte attachment (sequence number i64, source timestamp i64, a length byte 16
//!   and the publisher's 16-byte GID), which the bridge does not need.
//!
//! Both payloads decode with `dynav_proto::cdr`; only the key differs.

use serde::{Deserialize, Serialize};

/// Which layout the ROS 2 side uses.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RosLayout {
    /// zenoh-bridge-ros2dds, with an optional namespace prefix.
    Ros2dds {
        /// Prefix before the topic (empty = none).
        #[serde(default)]
        namespace: String,
    },
    /// rmw_zenoh.
    RmwZenoh {
        /// ROS_DOMAIN_ID.
        #[serde(default)]
        domain: u32,
    },
}

impl Default for RosLayout {
    fn default() -> Self {
        RosLayout::Ros2dds { namespace: String::new() }
    }
}

/// The DDS type name of a ROS 2 type: `sensor_msgs/msg/PointCloud2` ->
/// `sensor_msgs::msg::dds_::PointCloud2_`.
pub fn dds_type_name(ros_type: &str) -> String {
    let parts: Vec<&str> = ros_type.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", name] => format!("{pkg}::msg::dds_::{name}_"),
        _ => ros_type.replace('/', "::"),
    }
}

impl RosLayout {
    /// The key expression carrying `topic` (e.g. `/livox/lidar`) of `ros_type` (e.g.
    /// `sensor_msgs/msg/PointCloud2`) in this layout; for rmw_zenoh the type hash is a wildcard.
    pub fn key_expr(&self, topic: &str, ros_type: &str) -> String {
        let topic = topic.trim_matches('/');
        match self {
            RosLayout::Ros2dds { namespace } => {
                let ns = namespace.trim_matches('/');
                if ns.is_empty() {
                    topic.to_string()
                } else {
                    format!("{ns}/{topic}")
                }
            }
            RosLayout::RmwZenoh { domain } => format!("{domain}/{topic}/{}/*", dds_type_name(ros_type)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_both_layouts() {
        let pc2 = "sensor_msgs/msg/PointCloud2";
        assert_eq!(RosLayout::default().key_expr("/livox/lidar", pc2), "livox/lidar");
        assert_eq!(RosLayout::Ros2dds { namespace: "/uav1".into() }.key_expr("/Odometry", "x"), "uav1/Odometry");
        assert_eq!(
            RosLayout::RmwZenoh { domain: 0 }.key_expr("/livox/lidar", pc2),
            "0/livox/lidar/sensor_msgs::msg::dds_::PointCloud2_/*"
        );
        assert_eq!(dds_type_name("nav_msgs/msg/Odometry"), "nav_msgs::msg::dds_::Odometry_");
        let toml = "kind = \"rmw_zenoh\"\ndomain = 7\n";
        assert_eq!(toml::from_str::<RosLayout>(toml).expect("toml"), RosLayout::RmwZenoh { domain: 7 });
    }
}
