//! Message types: ROS 2 Humble standard messages and dynav's own `dynav_msgs`.
//!
//! Each Rust struct has exactly the fields of its ROS 2 definition, with the same names, in the
//! same order, of the matching width: that order *is* the CDR wire layout, so never reorder
//! fields. The `.msg` texts live in `proto/msg/<pkg>/<Type>.msg` and are embedded in the crate;
//! [`schema_text`] assembles the full definition rosbag2 and Foxglove expect in an MCAP schema.
//!
//! | ROS type | Rust type |
//! |---|---|
//! | `builtin_interfaces/msg/Time`, `Duration` | [`builtin_interfaces::Time`], [`builtin_interfaces::Duration`] |
//! | `std_msgs/msg/Header`, `ColorRGBA` | [`std_msgs::Header`], [`std_msgs::ColorRGBA`] |
//! | `geometry_msgs/msg/*` | [`geometry_msgs`] |
//! | `sensor_msgs/msg/PointField`, `PointCloud2`, `Image`, `CompressedImage` | [`sensor_msgs`] |
//! | `visualization_msgs/msg/Marker`, `MarkerArray`, `UVCoordinate`, `MeshFile` | [`visualization_msgs`] |
//! | `nav_msgs/msg/Odometry` | [`nav_msgs::Odometry`] |
//! | `tf2_msgs/msg/TFMessage` | [`tf2_msgs::TFMessage`] |
//! | `dynav_msgs/msg/AgentStatus`, `ActRequest`, `ActReply`, `ActExchange`, `PolicyUpdate`, `PolicyInfo`, `PolicyStatus`, `RolloutChunk`, `TrainStats`, `FlightState` | [`dynav_msgs`] |

pub mod builtin_interfaces;
pub mod dynav_msgs;
pub mod geometry_msgs;
pub mod nav_msgs;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod tf2_msgs;
pub mod visualization_msgs;

use crate::{cdr, CdrError, ProtoError};
use serde::{de::DeserializeOwned, Serialize};

/// A message type with a ROS 2 name and `.msg` schema.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// Full ROS 2 type name, e.g. `"sensor_msgs/msg/PointCloud2"` (MCAP schema name).
    const TYPE_NAME: &'static str;

    /// The type's own `.msg` text, as in `proto/msg/<pkg>/<Type>.msg`.
    fn msg_text() -> &'static str {
        // Every implementor is registered in DEFINITIONS; a unit test checks it.
        definition(Self::TYPE_NAME).unwrap_or_default()
    }

    /// The full schema text in rosbag2's form: the type's `.msg` text, then for every
    /// dependency (depth first, in field order, each once) a line of 80 `=`, a line
    /// `MSG: pkg/Type` and that type's `.msg` text.
    fn schema_text() -> String {
        // All dependencies of the crate's own types are embedded; a unit test checks it.
        schema_text(Self::TYPE_NAME).unwrap_or_else(|_| Self::msg_text().to_owned())
    }

    /// Encodes the message as a little-endian CDR payload (see [`cdr::encode`]).
    ///
    /// # Errors
    /// See [`cdr::encode`].
    fn to_cdr(&self) -> Result<Vec<u8>, CdrError> {
        cdr::encode(self)
    }

    /// Decodes a CDR payload (see [`cdr::decode`]).
    ///
    /// # Errors
    /// See [`cdr::decode`].
    fn from_cdr(payload: &[u8]) -> Result<Self, CdrError> {
        cdr::decode(payload)
    }
}

macro_rules! ros_message {
    ($($ty:ty => $name:literal),* $(,)?) => {
        $(impl RosMessage for $ty { const TYPE_NAME: &'static str = $name; })*
    };
}

ros_message! {
    builtin_interfaces::Time => "builtin_interfaces/msg/Time",
    builtin_interfaces::Duration => "builtin_interfaces/msg/Duration",
    std_msgs::Header => "std_msgs/msg/Header",
    std_msgs::ColorRGBA => "std_msgs/msg/ColorRGBA",
    geometry_msgs::Point => "geometry_msgs/msg/Point",
    geometry_msgs::Vector3 => "geometry_msgs/msg/Vector3",
    geometry_msgs::Quaternion => "geometry_msgs/msg/Quaternion",
    geometry_msgs::Pose => "geometry_msgs/msg/Pose",
    geometry_msgs::PoseWithCovariance => "geometry_msgs/msg/PoseWithCovariance",
    geometry_msgs::Twist => "geometry_msgs/msg/Twist",
    geometry_msgs::TwistWithCovariance => "geometry_msgs/msg/TwistWithCovariance",
    geometry_msgs::Accel => "geometry_msgs/msg/Accel",
    geometry_msgs::AccelStamped => "geometry_msgs/msg/AccelStamped",
    geometry_msgs::PointStamped => "geometry_msgs/msg/PointStamped",
    geometry_msgs::Vector3Stamped => "geometry_msgs/msg/Vector3Stamped",
    geometry_msgs::Transform => "geometry_msgs/msg/Transform",
    geometry_msgs::TransformStamped => "geometry_msgs/msg/TransformStamped",
    tf2_msgs::TFMessage => "tf2_msgs/msg/TFMessage",
    sensor_msgs::PointField => "sensor_msgs/msg/PointField",
    sensor_msgs::PointCloud2 => "sensor_msgs/msg/PointCloud2",
    sensor_msgs::Image => "sensor_msgs/msg/Image",
    sensor_msgs::CompressedImage => "sensor_msgs/msg/CompressedImage",
    visualization_msgs::UVCoordinate => "visualization_msgs/msg/UVCoordinate",
    visualization_msgs::MeshFile => "visualization_msgs/msg/MeshFile",
    visualization_msgs::Marker => "visualization_msgs/msg/Marker",
    visualization_msgs::MarkerArray => "visualization_msgs/msg/MarkerArray",
    nav_msgs::Odometry => "nav_msgs/msg/Odometry",
    dynav_msgs::AgentStatus => "dynav_msgs/msg/AgentStatus",
    dynav_msgs::ActRequest => "dynav_msgs/msg/ActRequest",
    dynav_msgs::ActReply => "dynav_msgs/msg/ActReply",
    dynav_msgs::ActExchange => "dynav_msgs/msg/ActExchange",
    dynav_msgs::PolicyUpdate => "dynav_msgs/msg/PolicyUpdate",
    dynav_msgs::PolicyInfo => "dynav_msgs/msg/PolicyInfo",
    dynav_msgs::PolicyStatus => "dynav_msgs/msg/PolicyStatus",
    dynav_msgs::RolloutChunk => "dynav_msgs/msg/RolloutChunk",
    dynav_msgs::TrainStats => "dynav_msgs/msg/TrainStats",
    dynav_msgs::FlightState => "dynav_msgs/msg/FlightState",
}

macro_rules! definitions {
    ($($pkg:literal / $ty:literal),* $(,)?) => {
        /// Every embedded `.msg` definition: (full type name, `.msg` text).
        const DEFINITIONS: &[(&str, &str)] = &[
            $((concat!($pkg, "/msg/", $ty), include_str!(concat!("../../msg/", $pkg, "/", $ty, ".msg"))),)*
        ];
    };
}

definitions! {
    "builtin_interfaces"/"Time",
    "builtin_interfaces"/"Duration",
    "std_msgs"/"Header",
    "std_msgs"/"ColorRGBA",
    "geometry_msgs"/"Point",
    "geometry_msgs"/"Vector3",
    "geometry_msgs"/"Quaternion",
    "geometry_msgs"/"Pose",
    "geometry_msgs"/"PoseWithCovariance",
    "geometry_msgs"/"Twist",
    "geometry_msgs"/"TwistWithCovariance",
    "geometry_msgs"/"Accel",
    "geometry_msgs"/"AccelStamped",
    "geometry_msgs"/"PointStamped",
    "geometry_msgs"/"Vector3Stamped",
    "geometry_msgs"/"Transform",
    "geometry_msgs"/"TransformStamped",
    "tf2_msgs"/"TFMessage",
    "sensor_msgs"/"PointField",
    "sensor_msgs"/"PointCloud2",
    "sensor_msgs"/"Image",
    "sensor_msgs"/"CompressedImage",
    "visualization_msgs"/"UVCoordinate",
    "visualization_msgs"/"MeshFile",
    "visualization_msgs"/"Marker",
    "visualization_msgs"/"MarkerArray",
    "nav_msgs"/"Odometry",
    "dynav_msgs"/"AgentStatus",
    "dynav_msgs"/"ActRequest",
    "dynav_msgs"/"ActReply",
    "dynav_msgs"/"ActExchange",
    "dynav_msgs"/"PolicyUpdate",
    "dynav_msgs"/"PolicyInfo",
    "dynav_msgs"/"PolicyStatus",
    "dynav_msgs"/"RolloutChunk",
    "dynav_msgs"/"TrainStats",
    "dynav_msgs"/"FlightState",
}

/// Line that separates the definitions in a rosbag2 / MCAP `ros2msg` schema: 80 `=`.
pub const SCHEMA_SEPARATOR: &str = "================================================================================";

/// All embedded `.msg` definitions as (full type name, `.msg` text), e.g.
/// `("nav_msgs/msg/Odometry", "std_msgs/Header header\n...")`.
pub fn definitions() -> &'static [(&'static str, &'static str)] {
    DEFINITIONS
}

/// The `.msg` text of one type, by full (`pkg/msg/Type`) or short (`pkg/Type`) name.
pub fn definition(type_name: &str) -> Option<&'static str> {
    let full = full_type_name(type_name)?;
    DEFINITIONS.iter().find(|(name, _)| *name == full).map(|(_, text)| *text)
}

/// Normalises `pkg/Type` or `pkg/msg/Type` to `pkg/msg/Type`.
fn full_type_name(type_name: &str) -> Option<String> {
    let parts: Vec<&str> = type_name.split('/').collect();
    match parts.as_slice() {
        [pkg, ty] if !pkg.is_empty() && !ty.is_empty() => Some(format!("{pkg}/msg/{ty}")),
        [pkg, "msg", ty] if !pkg.is_empty() && !ty.is_empty() => Some(type_name.to_owned()),
        _ => None,
    }
}

/// `pkg/msg/Type` -> `pkg/Type`, the form used after `MSG:` in a schema.
fn short_type_name(full: &str) -> String {
    full.replacen("/msg/", "/", 1)
}

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
    "uint64", "string", "wstring",
];

/// The message types a `.msg` text refers to, in field order, as full type names.
///
/// `package` resolves unqualified names (`Point position` in a `geometry_msgs` message);
/// a bare `Header` means `std_msgs/msg/Header`, as in rosidl.
pub fn dependencies(package: &str, msg_text: &str) -> Vec<String> {
    let mut deps: Vec<String> = Vec::new();
    for line in msg_text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let Some(ty) = line.split_whitespace().next() else {
            continue;
        };
        // Drop array suffixes (`[]`, `[36]`, `[<=5]`) and string bounds (`string<=8`).
        let base = ty.split(['[', '<']).next().unwrap_or(ty);
        if PRIMITIVES.contains(&base) {
            continue;
        }
        let full = match base.split('/').collect::<Vec<_>>().as_slice() {
            ["Header"] => "std_msgs/msg/Header".to_owned(),
            [ty] => format!("{package}/msg/{ty}"),
            [pkg, ty] => format!("{pkg}/msg/{ty}"),
            _ => base.to_owned(),
        };
        if !deps.contains(&full) {
            deps.push(full);
        }
    }
    deps
}

/// The full schema text of a type in rosbag2's `ros2msg` form (the MCAP schema data).
///
/// The type's own `.msg` text comes first; then, depth first in field order and each type
/// once, every dependency as a line of 80 `=`, a line `MSG: pkg/Type` and its `.msg` text.
///
/// # Errors
/// [`ProtoError::UnknownType`] if the type, or one of its dependencies, is not embedded.
pub fn schema_text(type_name: &str) -> Result<String, ProtoError> {
    let root = full_type_name(type_name).ok_or_else(|| ProtoError::UnknownType(type_name.into()))?;
    let text = definition(&root).ok_or_else(|| ProtoError::UnknownType(root.clone()))?;
    let mut out = String::with_capacity(1024);
    push_text(&mut out, text);
    let mut seen = vec![root.clone()];
    append_dependencies(&root, text, &mut seen, &mut out)?;
    Ok(out)
}

fn push_text(out: &mut String, text: &str) {
    out.push_str(text);
    if !text.ends_with('\n') {
        out.push('\n');
    }
}

fn append_dependencies(
    full_name: &str,
    text: &str,
    seen: &mut Vec<String>,
    out: &mut String,
) -> Result<(), ProtoError> {
    let package = full_name.split('/').next().unwrap_or_default();
    for dep in dependencies(package, text) {
        if seen.contains(&dep) {
            continue;
        }
        let dep_text = definition(&dep).ok_or_else(|| ProtoError::UnknownType(dep.clone()))?;
        seen.push(dep.clone());
        out.push_str(SCHEMA_SEPARATOR);
        out.push('\n');
        out.push_str("MSG: ");
        out.push_str(&short_type_name(&dep));
        out.push('\n');
        push_text(out, dep_text);
        append_dependencies(&dep, dep_text, seen, out)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: RosMessage>() {
        assert!(definition(T::TYPE_NAME).is_some(), "{} is not embedded", T::TYPE_NAME);
        let text = schema_text(T::TYPE_NAME).expect("all dependencies embedded");
        assert_eq!(text, T::schema_text());
        assert!(text.starts_with(T::msg_text()));
    }

    #[test]
    fn every_type_has_a_complete_schema() {
        check::<builtin_interfaces::Time>();
        check::<builtin_interfaces::Duration>();
        check::<std_msgs::Header>();
        check::<geometry_msgs::Point>();
        check::<geometry_msgs::Vector3>();
        check::<geometry_msgs::Quaternion>();
        check::<geometry_msgs::Pose>();
        check::<geometry_msgs::PoseWithCovariance>();
        check::<geometry_msgs::Twist>();
        check::<geometry_msgs::TwistWithCovariance>();
        check::<geometry_msgs::Accel>();
        check::<geometry_msgs::AccelStamped>();
        check::<geometry_msgs::PointStamped>();
        check::<geometry_msgs::Vector3Stamped>();
        check::<sensor_msgs::PointField>();
        check::<sensor_msgs::PointCloud2>();
        check::<sensor_msgs::Image>();
        check::<nav_msgs::Odometry>();
        check::<dynav_msgs::AgentStatus>();
        check::<dynav_msgs::ActRequest>();
        check::<dynav_msgs::ActReply>();
        check::<dynav_msgs::RolloutChunk>();
        check::<dynav_msgs::TrainStats>();
        for (name, _) in definitions() {
            schema_text(name).expect("every embedded definition resolves");
        }
    }

    /// Splits a schema into (`MSG:` name or "" for the root, text) sections.
    fn sections(schema: &str) -> Vec<(String, String)> {
        let mut out = vec![(String::new(), String::new())];
        let mut lines = schema.lines();
        while let Some(line) = lines.next() {
            if line == SCHEMA_SEPARATOR {
                let name = lines.next().and_then(|l| l.strip_prefix("MSG: ")).expect("MSG: line after separator");
                out.push((name.to_owned(), String::new()));
            } else if let Some(last) = out.last_mut() {
                last.1.push_str(line);
                last.1.push('\n');
            }
        }
        out
    }

    #[test]
    fn point_cloud2_schema_structure() {
        let schema = sensor_msgs::PointCloud2::schema_text();
        let secs = sections(&schema);
        let names: Vec<&str> = secs.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["", "std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/PointField"]);
        assert_eq!(secs[0].1, definition("sensor_msgs/PointCloud2").unwrap_or_default());
        assert!(secs[0].1.contains("PointField[] fields\n"));
        assert!(secs[0].1.contains("uint8[] data\n"));
        assert_eq!(secs[2].1, "int32 sec\nuint32 nanosec\n");
        assert!(secs[3].1.contains("uint8 FLOAT32 = 7\n"));
        assert_eq!(schema.matches(SCHEMA_SEPARATOR).count(), 3);
        assert!(schema.lines().all(|l| !l.starts_with('=') || l.len() == 80));
    }

    #[test]
    fn odometry_schema_structure() {
        let schema = nav_msgs::Odometry::schema_text();
        let names: Vec<String> = sections(&schema).into_iter().map(|(n, _)| n).collect();
        // Depth first in field order, each type once (the order rosbags generates too).
        assert_eq!(
            names,
            [
                "",
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "geometry_msgs/PoseWithCovariance",
                "geometry_msgs/Pose",
                "geometry_msgs/Point",
                "geometry_msgs/Quaternion",
                "geometry_msgs/TwistWithCovariance",
                "geometry_msgs/Twist",
                "geometry_msgs/Vector3",
            ]
        );
        assert!(schema.starts_with("std_msgs/Header header\n"));
        assert!(schema.contains("\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\n"));
    }

    /// (name, value) of every `uint8 NAME=VALUE` constant of a `.msg` text.
    fn msg_constants(text: &str) -> Vec<(String, u8)> {
        text.lines()
            .filter(|l| !l.trim_start().starts_with('#'))
            .filter_map(|l| l.split_once('='))
            .filter_map(|(decl, value)| {
                let mut tokens = decl.split_whitespace();
                match (tokens.next(), tokens.next()) {
                    (Some("uint8"), Some(name)) => Some((name.to_owned(), value.trim().parse().ok()?)),
                    _ => None,
                }
            })
            .collect()
    }

    #[test]
    fn rust_constants_match_the_msg_files() {
        use dynav_msgs::{ActReply as R, ActRequest as Q, AgentStatus as S};
        use sensor_msgs::PointField as F;
        let cases: [(&str, Vec<(&str, u8)>); 4] = [
            (
                F::TYPE_NAME,
                vec![
                    ("INT8", F::INT8),
                    ("UINT8", F::UINT8),
                    ("INT16", F::INT16),
                    ("UINT16", F::UINT16),
                    ("INT32", F::INT32),
                    ("UINT32", F::UINT32),
                    ("FLOAT32", F::FLOAT32),
                    ("FLOAT64", F::FLOAT64),
                ],
            ),
            (
                S::TYPE_NAME,
                vec![
                    ("EVENT_RUNNING", S::EVENT_RUNNING),
                    ("EVENT_SUCCESS", S::EVENT_SUCCESS),
                    ("EVENT_COLLISION", S::EVENT_COLLISION),
                    ("EVENT_TIMEOUT", S::EVENT_TIMEOUT),
                    ("EVENT_RESET", S::EVENT_RESET),
                    ("MODE_NOMINAL", S::MODE_NOMINAL),
                    ("MODE_FAILSAFE_HOVER", S::MODE_FAILSAFE_HOVER),
                    ("MODE_DISARMED", S::MODE_DISARMED),
                ],
            ),
            (
                Q::TYPE_NAME,
                vec![("MODE_DETERMINISTIC", Q::MODE_DETERMINISTIC), ("MODE_STOCHASTIC", Q::MODE_STOCHASTIC)],
            ),
            (
                R::TYPE_NAME,
                vec![
                    ("STATUS_OK", R::STATUS_OK),
                    ("STATUS_BAD_REQUEST", R::STATUS_BAD_REQUEST),
                    ("STATUS_UNKNOWN_POLICY", R::STATUS_UNKNOWN_POLICY),
                    ("STATUS_OVERLOADED", R::STATUS_OVERLOADED),
                    ("STATUS_INTERNAL", R::STATUS_INTERNAL),
                ],
            ),
        ];
        for (type_name, rust) in cases {
            let text = definition(type_name).unwrap_or_default();
            let rust: Vec<(String, u8)> = rust.into_iter().map(|(n, v)| (n.to_owned(), v)).collect();
            assert_eq!(msg_constants(text), rust, "{type_name}");
        }
    }

    #[test]
    fn dependency_parser() {
        let deps = dependencies(
            "pkg",
            "# c\nHeader header\nPoint[] pts\nstring<=5 s\nfloat64[36] c\nother_pkg/Thing[<=3] t\nuint8 K=1\nPoint again\n",
        );
        assert_eq!(deps, ["std_msgs/msg/Header", "pkg/msg/Point", "other_pkg/msg/Thing"]);
        assert!(matches!(schema_text("nope/msg/Nothing"), Err(ProtoError::UnknownType(_))));
        assert!(matches!(schema_text("garbage"), Err(ProtoError::UnknownType(_))));
        assert_eq!(schema_text("nav_msgs/Odometry").expect("short name"), nav_msgs::Odometry::schema_text());
    }
}
