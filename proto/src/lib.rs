//! # dynav-proto: the wire contract between dynav services
//!
//! Everything two dynav services (simulator, policy server, learner, drone bridge, recorder)
//! need to agree on lives here, and nothing else:
//!
//! * [`msg`]: the messages, as serde structs whose field names and order are exactly those of
//!   the ROS 2 Humble definitions (`builtin_interfaces`, `std_msgs`, `geometry_msgs`,
//!   `sensor_msgs`, `nav_msgs`) plus dynav's own `dynav_msgs`, with their `.msg` schema texts
//!   (see [`msg::RosMessage`] and [`msg::schema_text`]).
//! * [`cdr`]: the payload encoding, OMG CDR little-endian with the 4-byte encapsulation header,
//!   byte-compatible with ROS 2 (rmw_zenoh, zenoh-bridge-ros2dds, rosbag2).
//! * [`keys`]: the Zenoh key space (`dynav/agent/{id}/...`, `dynav/policy/{name}/...`,
//!   `dynav/train/...`), its validation, and the map from a key to its message type.
//! * [`encoder`]: the lidar obstacle-map encoder shared by the simulator and the drone bridge.
//! * [`governor`]: the speed governor on the policy's command, shared by the simulator and the
//!   drone bridge.
//! * [`stop`]: [`stop::Stop`], the cooperative stop request every service entry point takes.
//! * [`bus`] and [`acl`]: how a service joins the bus (endpoints, TLS with mutual
//!   authentication) and who may do what on the key space (Zenoh access control by certificate
//!   common name).
//!
//! ## Conventions (DESIGN §3)
//!
//! SI units. World frame `W` is ENU, body frame `B` is FLU; the observation's horizontal frame
//! `H` has `W`'s axes centred on the drone. Timestamps are nanoseconds
//! ([`msg::builtin_interfaces::Time::from_nanos`]); simulated agents stamp with simulated time.
//!
//! ## Example
//!
//! ```
//! use dynav_proto::{cdr, keys, msg::{geometry_msgs::{Point, PointStamped}, std_msgs::Header, RosMessage}};
//!
//! let goal = PointStamped { header: Header::new(1_500_000_000, "world"), point: Point::new(4.0, -2.5, 1.2) };
//! let key = keys::agent_goal(7)?;
//! assert_eq!(key, "dynav/agent/7/goal");
//! assert_eq!(keys::Key::parse(&key)?.ros_type(), Some(PointStamped::TYPE_NAME));
//!
//! let payload = cdr::encode(&goal)?;
//! assert_eq!(&payload[..4], &[0, 1, 0, 0]);
//! let back: PointStamped = cdr::decode(&payload)?;
//! assert_eq!(back, goal);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod acl;
pub mod bus;
pub mod cdr;
pub mod encoder;
pub mod frames;
pub mod governor;
pub mod keys;
#[cfg(feature = "mavlink")]
pub mod mav;
pub mod msg;
pub mod obs;
pub mod scene;
pub mod stop;
pub mod svg;
pub mod table;

pub use cdr::CdrError;
pub use keys::KeyError;
pub use msg::RosMessage;

/// Errors of the message helpers, the encoder and the other typed parts of the contract.
///
/// Every variant describes bad *data* (from the network, a file or a caller) in words that say
/// what is wrong; none of the functions returning it panics on such data.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProtoError {
    /// A CDR payload could not be encoded or decoded.
    #[error(transparent)]
    Cdr(#[from] CdrError),
    /// A Zenoh key, name or id is not valid.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// A point cloud lacks a field that the reader needs.
    #[error("point cloud has no field named {name:?} (fields present: {present})")]
    MissingField {
        /// The field asked for.
        name: String,
        /// Comma-separated names of the fields the cloud has.
        present: String,
    },
    /// A point cloud field has a datatype the reader cannot interpret as asked.
    #[error(
        "point cloud field {name:?} has datatype {datatype} ({datatype_name}), expected FLOAT32 (7) or FLOAT64 (8)"
    )]
    FieldDatatype {
        /// The field.
        name: String,
        /// Its `sensor_msgs/PointField` datatype code.
        datatype: u8,
        /// The code's name, or `unknown`.
        datatype_name: &'static str,
    },
    /// A point cloud's geometry (steps, offsets, data length) is inconsistent.
    #[error("invalid point cloud layout: {0}")]
    PointCloudLayout(String),
    /// An image's encoding, geometry or data length is inconsistent or not what was asked for.
    #[error("invalid image: {0}")]
    Image(String),
    /// An `ActRequest` is malformed (wrong lengths, non-finite values, unknown mode ...).
    #[error("invalid ActRequest: {0}")]
    InvalidRequest(String),
    /// An `ActReply` is malformed.
    #[error("invalid ActReply: {0}")]
    InvalidReply(String),
    /// A configuration value (e.g. of the encoder) is out of range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A type name is not one of the message types this crate defines.
    #[error("unknown message type {0:?}")]
    UnknownType(String),
}
