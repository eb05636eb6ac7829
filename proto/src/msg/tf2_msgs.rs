//! `tf2_msgs`: [`TFMessage`], the frame tree of `dynav/agent/{id}/tf` (what lets a 3-D viewer
//! place a body-frame point cloud in the world).

use super::geometry_msgs::TransformStamped;
use serde::{Deserialize, Serialize};

/// `tf2_msgs/msg/TFMessage`: a batch of transforms.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TFMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}
