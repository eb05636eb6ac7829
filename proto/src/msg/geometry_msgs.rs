//! `geometry_msgs`: points, vectors, poses, twists and accelerations.
//!
//! Conversions to and from [`nalgebra`] types are provided for the math-side code.
//! Covariances are row-major 6x6 over (x, y, z, rotation about X, Y, Z), as in ROS.

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// `geometry_msgs/msg/Point`: a position, in metres.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Point {
    /// A point from its coordinates.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Point { x, y, z }
    }
}

impl From<nalgebra::Point3<f64>> for Point {
    fn from(p: nalgebra::Point3<f64>) -> Self {
        Point::new(p.x, p.y, p.z)
    }
}

impl From<Point> for nalgebra::Point3<f64> {
    fn from(p: Point) -> Self {
        nalgebra::Point3::new(p.x, p.y, p.z)
    }
}

/// `geometry_msgs/msg/Vector3`: a free vector (velocity, acceleration, ...).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Vector3 {
    /// A vector from its components.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Vector3 { x, y, z }
    }
}

impl From<nalgebra::Vector3<f64>> for Vector3 {
    fn from(v: nalgebra::Vector3<f64>) -> Self {
        Vector3::new(v.x, v.y, v.z)
    }
}

impl From<Vector3> for nalgebra::Vector3<f64> {
    fn from(v: Vector3) -> Self {
        nalgebra::Vector3::new(v.x, v.y, v.z)
    }
}

/// `geometry_msgs/msg/Quaternion`: an orientation, `(x, y, z, w)`; defaults to identity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x (i).
    pub x: f64,
    /// y (j).
    pub y: f64,
    /// z (k).
    pub z: f64,
    /// w (real part).
    pub w: f64,
}

impl Quaternion {
    /// The identity rotation (the `.msg` default).
    pub const IDENTITY: Quaternion = Quaternion::new(0.0, 0.0, 0.0, 1.0);

    /// A quaternion from its components, in ROS order `(x, y, z, w)`.
    pub const fn new(x: f64, y: f64, z: f64, w: f64) -> Self {
        Quaternion { x, y, z, w }
    }

    /// The normalised rotation, or `None` if the quaternion is (near) zero or not finite.
    pub fn to_unit(&self) -> Option<nalgebra::UnitQuaternion<f64>> {
        let q = nalgebra::Quaternion::new(self.w, self.x, self.y, self.z);
        if !q.coords.iter().all(|c| c.is_finite()) {
            return None;
        }
        nalgebra::UnitQuaternion::try_new(q, 1e-9)
    }
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion::IDENTITY
    }
}

impl From<nalgebra::UnitQuaternion<f64>> for Quaternion {
    fn from(q: nalgebra::UnitQuaternion<f64>) -> Self {
        Quaternion::new(q.i, q.j, q.k, q.w)
    }
}

/// `geometry_msgs/msg/Pose`: position and orientation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// As an isometry, or `None` if the orientation is not a valid rotation.
    pub fn to_isometry(&self) -> Option<nalgebra::Isometry3<f64>> {
        let rotation = self.orientation.to_unit()?;
        let translation = nalgebra::Translation3::new(self.position.x, self.position.y, self.position.z);
        Some(nalgebra::Isometry3::from_parts(translation, rotation))
    }
}

impl From<nalgebra::Isometry3<f64>> for Pose {
    fn from(iso: nalgebra::Isometry3<f64>) -> Self {
        Pose {
            position: Point::new(iso.translation.x, iso.translation.y, iso.translation.z),
            orientation: iso.rotation.into(),
        }
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Row-major 6x6 covariance (x, y, z, rot X, rot Y, rot Z).
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        PoseWithCovariance { pose: Pose::default(), covariance: [0.0; 36] }
    }
}

/// `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity.
    pub linear: Vector3,
    /// Angular velocity.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Row-major 6x6 covariance (x, y, z, rot X, rot Y, rot Z).
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

impl Default for TwistWithCovariance {
    fn default() -> Self {
        TwistWithCovariance { twist: Twist::default(), covariance: [0.0; 36] }
    }
}

/// `geometry_msgs/msg/Accel`: linear (m/s^2) and angular (rad/s^2) acceleration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Accel {
    /// Linear acceleration.
    pub linear: Vector3,
    /// Angular acceleration.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/AccelStamped`; on `dynav/agent/{id}/accel_cmd` the acceleration command
/// actually applied, in the horizontal frame H (`linear.z` and `angular` zero).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AccelStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The acceleration.
    pub accel: Accel,
}

impl AccelStamped {
    /// A purely linear acceleration.
    pub fn linear(header: Header, linear: Vector3) -> Self {
        AccelStamped { header, accel: Accel { linear, angular: Vector3::default() } }
    }
}

/// `geometry_msgs/msg/PointStamped`; on `dynav/agent/{id}/goal` the goal position in W.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The point.
    pub point: Point,
}

/// `geometry_msgs/msg/Vector3Stamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3Stamped {
    /// Stamp and frame.
    pub header: Header,
    /// The vector.
    pub vector: Vector3,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nalgebra_conversions() {
        let rot = nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
        let q = Quaternion::from(rot);
        let back = q.to_unit().expect("valid rotation");
        assert!(back.angle_to(&rot) < 1e-12);
        assert!(Quaternion::new(0.0, 0.0, 0.0, 0.0).to_unit().is_none());
        assert!(Quaternion::new(f64::NAN, 0.0, 0.0, 1.0).to_unit().is_none());
        assert_eq!(Quaternion::default(), Quaternion::IDENTITY);

        let iso = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(1.0, 2.0, 3.0), rot);
        let pose = Pose::from(iso);
        assert_eq!(pose.position, Point::new(1.0, 2.0, 3.0));
        let iso2 = pose.to_isometry().expect("valid pose");
        assert!((iso2.translation.vector - iso.translation.vector).norm() < 1e-12);

        let v = nalgebra::Vector3::new(1.5, -2.0, 0.25);
        assert_eq!(nalgebra::Vector3::from(Vector3::from(v)), v);
        let p = nalgebra::Point3::new(1.5, -2.0, 0.25);
        assert_eq!(nalgebra::Point3::from(Point::from(p)), p);
    }
}

/// `geometry_msgs/msg/Transform`: a rigid transform (translation, then rotation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation, m.
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in `header.frame_id`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Parent <- child.
    pub transform: Transform,
}

impl TransformStamped {
    /// The transform placing `child` at `pose` in `header`'s frame.
    pub fn from_pose(header: Header, child: impl Into<String>, pose: &Pose) -> Self {
        let p = pose.position;
        TransformStamped {
            header,
            child_frame_id: child.into(),
            transform: Transform { translation: Vector3::new(p.x, p.y, p.z), rotation: pose.orientation },
        }
    }
}
