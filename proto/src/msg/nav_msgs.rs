//! `nav_msgs`: [`Odometry`].

use super::geometry_msgs::{Pose, PoseWithCovariance, Twist, TwistWithCovariance};
use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `nav_msgs/msg/Odometry`: an estimate of pose and velocity.
///
/// As in ROS, the pose is in `header.frame_id` (dynav: the world frame W, ENU) and the twist
/// in `child_frame_id` (the body frame B, FLU). Fast-LIO publishes this on `/Odometry`; dynav
/// agents on `dynav/agent/{id}/odom`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The twist's frame.
    pub child_frame_id: String,
    /// Pose in `header.frame_id`.
    pub pose: PoseWithCovariance,
    /// Velocity in `child_frame_id`.
    pub twist: TwistWithCovariance,
}

impl Odometry {
    /// An odometry message with zero (unknown) covariances.
    pub fn new(header: Header, child_frame_id: impl Into<String>, pose: Pose, twist: Twist) -> Self {
        Odometry {
            header,
            child_frame_id: child_frame_id.into(),
            pose: PoseWithCovariance { pose, covariance: [0.0; 36] },
            twist: TwistWithCovariance { twist, covariance: [0.0; 36] },
        }
    }
}
