//! What the recorder knows about a key: the ROS type of its payload, the full `ros2msg` schema,
//! whether the message starts with a `std_msgs/Header` (so that the publish time can be read from
//! its stamp without decoding the message), and the QoS profile written to
//! `offered_qos_profiles`.
//!
//! A key's type comes from, in this order:
//! 1. a user override (`--type 'lidar/**=sensor_msgs/msg/PointCloud2'`), for keys from
//!    zenoh-bridge-ros2dds whose key is just the ROS topic name;
//! 2. dynav's key space ([`dynav_proto::keys::Key::ros_type`]);
//! 3. an rmw_zenoh key, whose chunks name the DDS type
//!    (`0/lidar/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_...`).
//!
//! A type is only usable when its `.msg` definition (and every dependency) is embedded in
//! `dynav-proto`; anything else is recorded schema-less and reported.

use crate::RecorderError;
use dynav_proto::keys::{Key, PolicyTopic};
use dynav_proto::msg;
use std::collections::HashMap;
use zenoh::key_expr::KeyExpr;

/// Schema and stamp facts of one ROS message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeInfo {
    /// Full ROS 2 type name, `pkg/msg/Type` (the MCAP schema name).
    pub ros_type: String,
    /// The `ros2msg` schema text (the type's `.msg`, then its dependencies).
    pub schema_text: String,
    /// True when the message's first field is (or starts with) a `std_msgs/Header`: its stamp
    /// is then the first 8 bytes of the CDR body.
    pub leading_header: bool,
}

impl TypeInfo {
    /// The schema facts of an embedded type, by full or short name.
    ///
    /// # Errors
    /// [`RecorderError::UnknownType`] if the type (or a dependency) is not embedded.
    pub fn of(type_name: &str) -> Result<Self, RecorderError> {
        let schema_text = msg::schema_text(type_name).map_err(|_| RecorderError::UnknownType(type_name.to_owned()))?;
        let ros_type = full_name(type_name).ok_or_else(|| RecorderError::UnknownType(type_name.to_owned()))?;
        let leading_header = leading_header(&ros_type, 0);
        Ok(TypeInfo { ros_type, schema_text, leading_header })
    }
}

fn full_name(type_name: &str) -> Option<String> {
    match type_name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, ty] if !pkg.is_empty() && !ty.is_empty() => Some(format!("{pkg}/msg/{ty}")),
        [pkg, "msg", ty] if !pkg.is_empty() && !ty.is_empty() => Some(type_name.to_owned()),
        _ => None,
    }
}

/// Whether the first field of `type_name` is a `std_msgs/Header`, directly or as the first field
/// of its first (nested) field.
fn leading_header(type_name: &str, depth: usize) -> bool {
    if type_name == "std_msgs/msg/Header" {
        return true;
    }
    let Some(text) = msg::definition(type_name) else { return false };
    if depth > 16 {
        return false;
    }
    let package = type_name.split('/').next().unwrap_or_default();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or_default().trim();
        if line.is_empty() || line.contains('=') {
            continue; // comments and constants
        }
        let Some(ty) = line.split_whitespace().next() else { continue };
        if ty.contains('[') {
            return false; // an array first: no stamp at a fixed offset
        }
        let full = match ty.split('/').collect::<Vec<_>>().as_slice() {
            ["Header"] => "std_msgs/msg/Header".to_owned(),
            [pkg, t] => format!("{pkg}/msg/{t}"),
            [t] => format!("{package}/msg/{t}"),
            _ => return false,
        };
        return leading_header(&full, depth + 1);
    }
    false
}

/// The header stamp of a CDR payload whose message starts with a `std_msgs/Header`, in
/// nanoseconds; `None` for a payload too short, of an unknown encapsulation, or with a negative
/// or out-of-range stamp.
pub fn header_stamp_ns(payload: &[u8]) -> Option<u64> {
    let (sec, nanosec) = match payload {
        [0x00, 0x01, _, _, s0, s1, s2, s3, n0, n1, n2, n3, ..] => {
            (i32::from_le_bytes([*s0, *s1, *s2, *s3]), u32::from_le_bytes([*n0, *n1, *n2, *n3]))
        }
        [0x00, 0x00, _, _, s0, s1, s2, s3, n0, n1, n2, n3, ..] => {
            (i32::from_be_bytes([*s0, *s1, *s2, *s3]), u32::from_be_bytes([*n0, *n1, *n2, *n3]))
        }
        _ => return None,
    };
    if sec < 0 || nanosec >= 1_000_000_000 {
        return None;
    }
    Some(sec as u64 * 1_000_000_000 + u64::from(nanosec))
}

/// The reliability a key's publishers offer, as recorded in `offered_qos_profiles`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reliability {
    /// Commands, status, policy traffic: never dropped (DESIGN §8).
    Reliable,
    /// Sensor and viewing streams (`points`, `odom`, `obs_map`, `scene`, `flight`, `tf`): may drop
    /// under congestion.
    BestEffort,
}

impl Reliability {
    /// The class of a key: dynav's sensor streams are best effort, everything else reliable.
    pub fn of_key(key: &str) -> Self {
        use dynav_proto::keys::AgentTopic::{Flight, ObsMap, Odom, Points, Scene, Tf};
        match Key::parse(key) {
            Ok(Key::Agent { topic: Points | Odom | ObsMap | Scene | Flight | Tf, .. }) => Reliability::BestEffort,
            _ => Reliability::Reliable,
        }
    }

    /// The `offered_qos_profiles` YAML text (rosbag2's form: a list with one profile, history
    /// KEEP_LAST, volatile, automatic liveliness, infinite deadline/lifespan/lease).
    pub fn offered_qos_profiles(self) -> String {
        let (reliability, depth) = match self {
            Reliability::Reliable => (1, 10),
            Reliability::BestEffort => (2, 5),
        };
        let inf = "    sec: 9223372036\n    nsec: 854775807\n";
        format!(
            "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: 2\n  deadline:\n{inf}  lifespan:\n{inf}  liveliness: 1\n  liveliness_lease_duration:\n{inf}  avoid_ros_namespace_conventions: false\n"
        )
    }
}

/// `pkg/msg/Type` from an rmw_zenoh key chunk `pkg::msg::dds_::Type_`.
pub fn type_from_rmw_zenoh_key(key: &str) -> Option<String> {
    key.split('/').find_map(|chunk| {
        let (pkg, rest) = chunk.split_once("::msg::dds_::")?;
        let ty = rest.strip_suffix('_')?;
        let ok = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        (ok(pkg) && ok(ty)).then(|| format!("{pkg}/msg/{ty}"))
    })
}

/// One `--type KEYEXPR=TYPE` override.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeOverride {
    /// Key expression the override applies to (may contain wildcards).
    pub key_expr: String,
    /// ROS type of the payloads on matching keys.
    pub ros_type: String,
}

impl std::str::FromStr for TypeOverride {
    type Err = RecorderError;

    /// Parses `KEYEXPR=pkg/msg/Type`, checking both halves.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad =
            |why: &str| RecorderError::Config(format!("type override {s:?}: {why} (expected KEYEXPR=pkg/msg/Type)"));
        let (k, t) = s.split_once('=').ok_or_else(|| bad("no '='"))?;
        KeyExpr::try_from(k.to_owned()).map_err(RecorderError::key_expr("type override", k))?;
        let info = TypeInfo::of(t.trim()).map_err(|_| {
            let known: Vec<&str> = msg::definitions().iter().map(|(n, _)| *n).collect();
            bad(&format!("type {t:?} is not embedded in dynav-proto (known: {})", known.join(", ")))
        })?;
        Ok(TypeOverride { key_expr: k.to_owned(), ros_type: info.ros_type })
    }
}

/// How a key's type was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TypeSource {
    /// A `--type` override.
    Override,
    /// dynav's key space.
    DynavKey,
    /// The type chunk of an rmw_zenoh key.
    RmwZenohKey,
}

/// What is known about one key: its type (if any) and QoS.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyInfo {
    /// Type facts, `None` when the type is unknown (the channel is then schema-less).
    pub ty: Option<TypeInfo>,
    /// Where the type came from.
    pub source: Option<TypeSource>,
    /// Why the type is unknown (for the report), when it is.
    pub unknown_reason: Option<String>,
    /// Reliability class.
    pub reliability: Reliability,
}

/// Resolves keys to [`KeyInfo`], caching schemas per type.
#[derive(Debug, Default)]
pub struct TypeResolver {
    overrides: Vec<(KeyExpr<'static>, String)>,
    cache: HashMap<String, Option<TypeInfo>>,
}

impl TypeResolver {
    /// A resolver with the given overrides (first match wins).
    ///
    /// # Errors
    /// [`RecorderError::KeyExpr`] for an invalid key expression.
    pub fn new(overrides: &[TypeOverride]) -> Result<Self, RecorderError> {
        let overrides = overrides
            .iter()
            .map(|o| {
                KeyExpr::try_from(o.key_expr.clone())
                    .map(|k| (k, o.ros_type.clone()))
                    .map_err(RecorderError::key_expr("type override", &o.key_expr))
            })
            .collect::<Result<_, _>>()?;
        Ok(TypeResolver { overrides, cache: HashMap::new() })
    }

    fn type_info(&mut self, ros_type: &str) -> Option<TypeInfo> {
        self.cache.entry(ros_type.to_owned()).or_insert_with(|| TypeInfo::of(ros_type).ok()).clone()
    }

    /// Everything known about a concrete key.
    pub fn resolve(&mut self, key: &str) -> KeyInfo {
        let reliability = Reliability::of_key(key);
        let candidate: Option<(String, TypeSource)> = self
            .overrides
            .iter()
            .find(|(ke, _)| KeyExpr::try_from(key).is_ok_and(|k| ke.includes(&k)))
            .map(|(_, t)| (t.clone(), TypeSource::Override))
            .or_else(|| match Key::parse(key) {
                Ok(k) => k.ros_type().map(|t| (t.to_owned(), TypeSource::DynavKey)),
                Err(_) => None,
            })
            .or_else(|| type_from_rmw_zenoh_key(key).map(|t| (t, TypeSource::RmwZenohKey)));
        match candidate {
            Some((t, source)) => match self.type_info(&t) {
                Some(info) => KeyInfo { ty: Some(info), source: Some(source), unknown_reason: None, reliability },
                None => KeyInfo {
                    ty: None,
                    source: Some(source),
                    unknown_reason: Some(format!("type {t} has no embedded .msg definition")),
                    reliability,
                },
            },
            None => {
                let reason = match Key::parse(key) {
                    Ok(Key::Policy { topic: PolicyTopic::Info, .. }) => {
                        "dynav/policy/*/info is a queryable, its puts have no fixed type".to_owned()
                    }
                    Ok(k) => format!("dynav key {k} has no message type defined yet"),
                    Err(e) => format!("{e}; pass --type KEYEXPR=pkg/msg/Type to record it typed"),
                };
                KeyInfo { ty: None, source: None, unknown_reason: Some(reason), reliability }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dynav_proto::cdr;
    use dynav_proto::msg::builtin_interfaces::Time;
    use dynav_proto::msg::dynav_msgs::{ActExchange, ActReply, ActRequest, PolicyUpdate};
    use dynav_proto::msg::geometry_msgs::Point;
    use dynav_proto::msg::nav_msgs::Odometry;
    use dynav_proto::msg::sensor_msgs::PointCloud2;
    use dynav_proto::msg::std_msgs::Header;
    use dynav_proto::RosMessage;

    #[test]
    fn leading_headers_are_found_through_nesting() {
        for t in [
            "sensor_msgs/msg/PointCloud2",
            "nav_msgs/msg/Odometry",
            "sensor_msgs/msg/Image",
            "geometry_msgs/msg/AccelStamped",
            "geometry_msgs/msg/PointStamped",
            "dynav_msgs/msg/AgentStatus",
            "dynav_msgs/msg/ActRequest",
            "dynav_msgs/msg/ActReply",
            "dynav_msgs/msg/ActExchange",
            "dynav_msgs/msg/PolicyUpdate",
            "std_msgs/msg/Header",
        ] {
            assert!(TypeInfo::of(t).expect(t).leading_header, "{t}");
        }
        for t in ["geometry_msgs/msg/Point", "builtin_interfaces/msg/Time", "sensor_msgs/msg/PointField"] {
            assert!(!TypeInfo::of(t).expect(t).leading_header, "{t}");
        }
        assert!(TypeInfo::of("nope/msg/Nothing").is_err());
        assert_eq!(TypeInfo::of("nav_msgs/Odometry").expect("short name").ros_type, "nav_msgs/msg/Odometry");
    }

    #[test]
    fn stamp_is_read_without_decoding() {
        let stamp = 1_700_000_123_456_789_012u64;
        let cloud = PointCloud2::from_xyz(Header::new(stamp, "agent0/body"), &[[1.0, 2.0, 3.0]]);
        assert_eq!(header_stamp_ns(&cdr::encode(&cloud).expect("cdr")), Some(stamp));
        let odom = Odometry { header: Header::new(42, "world"), ..Default::default() };
        assert_eq!(header_stamp_ns(&odom.to_cdr().expect("cdr")), Some(42));
        let mut req = ActRequest::new(Header::new(7_000_000_001, "world"), "p", 0, 0);
        req.push(1, &[1.0; 1296], [0.0; 4], [1.0, 2.0]).expect("push");
        let ex = ActExchange { request: req, reply: ActReply::default() };
        assert_eq!(header_stamp_ns(&ex.to_cdr().expect("cdr")), Some(7_000_000_001));
        let be = cdr::encode_with(&Header::new(5_000_000_003, "x"), cdr::Endianness::Big).expect("cdr");
        assert_eq!(header_stamp_ns(&be), Some(5_000_000_003));
        let upd = PolicyUpdate { header: Header::new(9, ""), ..Default::default() };
        assert_eq!(header_stamp_ns(&upd.to_cdr().expect("cdr")), Some(9));
        // Negative stamps, bad nanoseconds, short or foreign payloads give no stamp.
        let neg = Header { stamp: Time { sec: -1, nanosec: 0 }, frame_id: String::new() };
        assert_eq!(header_stamp_ns(&cdr::encode(&neg).expect("cdr")), None);
        let bad = Header { stamp: Time { sec: 1, nanosec: 1_000_000_000 }, frame_id: String::new() };
        assert_eq!(header_stamp_ns(&cdr::encode(&bad).expect("cdr")), None);
        assert_eq!(header_stamp_ns(&[0, 1, 0, 0, 1, 2, 3]), None);
        assert_eq!(header_stamp_ns(b"{\"json\": true, \"x\": 1}"), None);
        let _ = Point::default();
    }

    #[test]
    fn keys_resolve_to_types_and_qos() {
        let mut r =
            TypeResolver::new(&["lidar/**=sensor_msgs/msg/PointCloud2".parse().expect("override")]).expect("resolver");
        let k = r.resolve("dynav/agent/3/points");
        assert_eq!(k.ty.as_ref().map(|t| t.ros_type.as_str()), Some("sensor_msgs/msg/PointCloud2"));
        assert_eq!(k.source, Some(TypeSource::DynavKey));
        assert_eq!(k.reliability, Reliability::BestEffort);
        let k = r.resolve("dynav/policy/paper/exchange");
        assert_eq!(k.ty.as_ref().map(|t| t.ros_type.as_str()), Some(ActExchange::TYPE_NAME));
        assert_eq!(k.reliability, Reliability::Reliable);
        let k = r.resolve("lidar/front/points");
        assert_eq!(k.source, Some(TypeSource::Override));
        let k = r.resolve("0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_abc");
        assert_eq!(k.ty.as_ref().map(|t| t.ros_type.as_str()), Some("nav_msgs/msg/Odometry"));
        assert_eq!(k.source, Some(TypeSource::RmwZenohKey));
        let k = r.resolve("0/imu/sensor_msgs::msg::dds_::Imu_/RIHS01_abc");
        assert!(k.ty.is_none());
        assert!(k.unknown_reason.as_deref().unwrap_or_default().contains("no embedded .msg"), "{k:?}");
        let k = r.resolve("dynav/train/stats");
        assert_eq!(k.ty.as_ref().map(|t| t.ros_type.as_str()), Some("dynav_msgs/msg/TrainStats"));
        let k = r.resolve("dynav/lab/notes");
        assert!(k.ty.is_none() && k.unknown_reason.is_some());
        let k = r.resolve("somewhere/else");
        assert!(k.unknown_reason.as_deref().unwrap_or_default().contains("--type"), "{k:?}");
    }

    #[test]
    fn overrides_are_checked() {
        assert!("a/b=nav_msgs/msg/Odometry".parse::<TypeOverride>().is_ok());
        assert!("a/b".parse::<TypeOverride>().is_err());
        assert!("a/b=nope/msg/X".parse::<TypeOverride>().expect_err("unknown").to_string().contains("not embedded"));
        assert!("a//b=nav_msgs/msg/Odometry".parse::<TypeOverride>().is_err());
    }

    #[test]
    fn qos_yaml_is_rosbag2_shaped() {
        let y = Reliability::BestEffort.offered_qos_profiles();
        assert!(y.starts_with("- history: 1\n  depth: 5\n  reliability: 2\n"), "{y}");
        assert_eq!(y.matches("sec: 9223372036").count(), 3);
        assert!(Reliability::Reliable.offered_qos_profiles().contains("reliability: 1\n"));
    }
}
