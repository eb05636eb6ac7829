//! The Zenoh -> Foxglove forwarder: every typed dynav key becomes a channel, every sample a
//! Message Data frame, its CDR payload unchanged.
//!
//! [`Forwarder::start`] subscribes to [`keys::ALL`] (`dynav/**`). On the first sample of a key it
//! decides, once, what the key is:
//!
//! * a key whose ROS 2 type dynav knows ([`keys::Key::parse`], [`keys::Key::ros_type`]) and whose
//!   schema is embedded ([`msg::schema_text`]) is advertised as a channel: topic `/` + the key
//!   (`/dynav/agent/0/points`), encoding `cdr`, schema name the full type
//!   (`sensor_msgs/msg/PointCloud2`), schema encoding `ros2msg`, schema the full `.msg` text with
//!   its dependencies (what the recorder writes into MCAP);
//! * anything else is skipped: keys outside dynav's key space, keys without a type, queryable
//!   keys (`act`, `info`), and `dynav/policy/{name}/update` (whole ONNX models).
//!
//! Nothing here names a topic: a topic added to the key space with its type and schema is
//! forwarded as it is.
//!
//! A forwarded message's timestamp is the wall-clock time the forwarder received it (the
//! protocol's receive time): one time base for every channel, whatever the publisher stamps its
//! headers with (the simulator stamps simulated time). Header stamps stay in the payloads, for
//! plots against them.

use crate::ws::{Channel, ChannelId, ServerHandle};
use crate::VizError;
use dynav_proto::keys::{self, Key, PolicyTopic};
use dynav_proto::msg;
use dynav_proto::msg::std_msgs::now_ns;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

/// The message encoding of every forwarded channel (ROS 2 CDR).
pub const ENCODING: &str = "cdr";
/// The schema encoding of every forwarded channel (rosbag2's `.msg` text).
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// What the forwarder has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ForwardStats {
    /// Samples received from the bus.
    pub samples: u64,
    /// Samples handed to the server (to the subscribed clients, and as the channel's last).
    pub forwarded: u64,
    /// Samples of skipped keys (untyped, queryable, policy updates, foreign).
    pub skipped: u64,
    /// Channels advertised.
    pub channels: u64,
}

/// The forwarder; dropping it undeclares its subscriber.
#[derive(Debug)]
pub struct Forwarder {
    inner: Arc<Inner>,
    subscriber: Option<zenoh::pubsub::Subscriber<()>>,
    /// Subscribers of [`Forwarder::add_typed`].
    typed: Vec<zenoh::pubsub::Subscriber<()>>,
}

#[derive(Debug)]
struct Inner {
    server: ServerHandle,
    routes: Mutex<HashMap<String, Route>>,
    samples: AtomicU64,
    forwarded: AtomicU64,
    skipped: AtomicU64,
    channels: AtomicU64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Route {
    Forward { id: ChannelId },
    Skip,
}

/// The channel of a key whose payload type is known from elsewhere (not from dynav's key space).
///
/// # Errors
/// If the type has no embedded schema.
pub fn channel_for_typed_key(key: &str, ros_type: &str) -> Result<Channel, String> {
    let schema = msg::schema_text(ros_type).map_err(|e| e.to_string())?;
    Ok(Channel {
        topic: format!("/{key}"),
        encoding: ENCODING.into(),
        schema_name: ros_type.into(),
        schema,
        schema_encoding: Some(SCHEMA_ENCODING.into()),
    })
}

/// What a key becomes: the channel to advertise.
///
/// # Errors
/// Why the key is not forwarded (not a dynav key, queryable, a policy update, no type or no
/// embedded schema).
pub fn channel_for_key(key: &str) -> Result<Channel, String> {
    let parsed = Key::parse(key).map_err(|e| e.to_string())?;
    if parsed.is_queryable() {
        return Err("a queryable key".into());
    }
    if let Key::Policy { topic: PolicyTopic::Update, .. } = parsed {
        return Err("policy updates (whole ONNX models) are not forwarded".into());
    }
    let ty = parsed.ros_type().ok_or("its payload has no message type")?;
    channel_for_typed_key(key, ty)
}

impl Forwarder {
    /// Subscribes to `dynav/**` on `session` and forwards to `server` until dropped. The
    /// session may be the one the service publishes on (Zenoh delivers a session's own puts to
    /// its local subscribers) or another on the same bus.
    ///
    /// Blocks briefly (Zenoh's synchronous API): call it outside async code or from a
    /// multi-thread tokio runtime.
    ///
    /// # Errors
    /// [`VizError::Subscribe`] if Zenoh refuses the subscriber.
    pub fn start(session: &zenoh::Session, server: ServerHandle) -> Result<Forwarder, VizError> {
        let inner = Arc::new(Inner {
            server,
            routes: Mutex::new(HashMap::new()),
            samples: AtomicU64::new(0),
            forwarded: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
            channels: AtomicU64::new(0),
        });
        let cb = inner.clone();
        let subscriber = session
            .declare_subscriber(keys::ALL)
            .callback(move |sample| cb.on_sample(&sample))
            .wait()
            .map_err(|e| VizError::Subscribe(e.to_string()))?;
        Ok(Forwarder { inner, subscriber: Some(subscriber), typed: Vec::new() })
    }

    /// Also forwards the keys of `key_expr`, which lie outside dynav's key space, as messages of
    /// `ros_type`: the bridge's ROS 2 sensor topics (the lidar's point cloud and the odometry
    /// through zenoh-bridge-ros2dds or rmw_zenoh), whose type the key does not name.
    ///
    /// # Errors
    /// [`VizError::Subscribe`] if the type has no embedded schema or Zenoh refuses the
    /// subscriber.
    pub fn add_typed(&mut self, session: &zenoh::Session, key_expr: &str, ros_type: &str) -> Result<(), VizError> {
        msg::schema_text(ros_type).map_err(|e| VizError::Subscribe(format!("{key_expr}: {e}")))?;
        let (cb, ty) = (self.inner.clone(), ros_type.to_owned());
        let subscriber = session
            .declare_subscriber(key_expr.to_owned())
            .callback(move |sample| cb.on_sample_typed(&sample, &ty))
            .wait()
            .map_err(|e| VizError::Subscribe(format!("{key_expr}: {e}")))?;
        self.typed.push(subscriber);
        Ok(())
    }

    /// What it has done so far.
    pub fn stats(&self) -> ForwardStats {
        let i = &self.inner;
        ForwardStats {
            samples: i.samples.load(Ordering::Relaxed),
            forwarded: i.forwarded.load(Ordering::Relaxed),
            skipped: i.skipped.load(Ordering::Relaxed),
            channels: i.channels.load(Ordering::Relaxed),
        }
    }
}

impl Drop for Forwarder {
    fn drop(&mut self) {
        for s in self.typed.drain(..) {
            if let Err(e) = s.undeclare().wait() {
                tracing::debug!("foxglove forwarder: undeclaring a typed subscriber: {e}");
            }
        }
        if let Some(s) = self.subscriber.take() {
            if let Err(e) = s.undeclare().wait() {
                tracing::debug!("foxglove forwarder: undeclaring its subscriber: {e}");
            }
        }
    }
}

impl Inner {
    fn route(&self, key: &str, ros_type: Option<&str>) -> Route {
        let mut routes = self.routes.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(r) = routes.get(key) {
            return *r;
        }
        let channel = match ros_type {
            Some(ty) => channel_for_typed_key(key, ty),
            None => channel_for_key(key),
        };
        let route = match channel {
            Ok(channel) => {
                tracing::debug!("foxglove: advertising {} ({})", channel.topic, channel.schema_name);
                let id = self.server.advertise(channel);
                self.channels.fetch_add(1, Ordering::Relaxed);
                Route::Forward { id }
            }
            Err(why) => {
                tracing::debug!("foxglove: not forwarding {key}: {why}");
                Route::Skip
            }
        };
        routes.insert(key.to_owned(), route);
        route
    }

    fn on_sample(&self, sample: &Sample) {
        self.forward(sample, None);
    }

    fn on_sample_typed(&self, sample: &Sample, ros_type: &str) {
        self.forward(sample, Some(ros_type));
    }

    fn forward(&self, sample: &Sample, ros_type: Option<&str>) {
        if sample.kind() != SampleKind::Put {
            return;
        }
        self.samples.fetch_add(1, Ordering::Relaxed);
        let Route::Forward { id } = self.route(sample.key_expr().as_str(), ros_type) else {
            self.skipped.fetch_add(1, Ordering::Relaxed);
            return;
        };
        if !self.server.wants(id) {
            return;
        }
        let payload = sample.payload().to_bytes();
        self.server.publish(id, now_ns(), &payload);
        self.forwarded.fetch_add(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::ws::tests::{connect, next_binary, next_json, send};
    use crate::ws::{message_data_frame, FoxgloveServer};
    use dynav_proto::cdr;
    use dynav_proto::keys::AgentTopic;
    use dynav_proto::msg::geometry_msgs::{Point, PointStamped};
    use dynav_proto::msg::std_msgs::Header;
    use dynav_proto::msg::RosMessage;
    use serde_json::{json, Value};
    use std::time::Duration;

    #[test]
    fn every_typed_key_becomes_a_cdr_channel_with_its_full_schema() {
        let ch = channel_for_key("dynav/agent/0/points").unwrap();
        assert_eq!(ch.topic, "/dynav/agent/0/points");
        assert_eq!(ch.encoding, "cdr");
        assert_eq!(ch.schema_name, "sensor_msgs/msg/PointCloud2");
        assert_eq!(ch.schema_encoding.as_deref(), Some("ros2msg"));
        assert_eq!(ch.schema, msg::schema_text("sensor_msgs/msg/PointCloud2").unwrap());
        assert!(ch.schema.contains("MSG: std_msgs/Header"), "with its dependencies");
        // Every agent topic the key space has, whatever they are.
        for topic in AgentTopic::ALL {
            let key = keys::agent(3, topic).unwrap();
            let ch = channel_for_key(&key).unwrap_or_else(|e| panic!("{key}: {e}"));
            assert_eq!(ch.schema_name, topic.ros_type());
            assert_eq!(ch.topic, format!("/{key}"));
        }
        for key in ["dynav/train/stats", "dynav/policy/p/status", "dynav/policy/p/exchange", "dynav/train/rollout/w"] {
            assert!(channel_for_key(key).is_ok(), "{key}");
        }
        for key in [
            "dynav/policy/p/update",
            "dynav/policy/p/act",
            "dynav/policy/p/info",
            "dynav/agent/0/no_such_topic",
            "dynav/unknown",
            "uav0/livox/lidar",
        ] {
            assert!(channel_for_key(key).is_err(), "{key} is skipped");
        }
    }

    /// A key outside dynav's key space (the bridge's ROS 2 lidar topic) is forwarded only once
    /// it is given a type, and then as that type.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_typed_foreign_key_is_forwarded_as_its_type() {
        use dynav_proto::msg::sensor_msgs::PointCloud2;
        assert!(channel_for_key("uav0/livox/lidar").is_err());
        let ch = channel_for_typed_key("uav0/livox/lidar", PointCloud2::TYPE_NAME).unwrap();
        assert_eq!((ch.topic.as_str(), ch.schema_name.as_str()), ("/uav0/livox/lidar", PointCloud2::TYPE_NAME));
        assert!(channel_for_typed_key("x", "no_such/msg/Type").is_err());

        let session = dynav_proto::bus::open(&dynav_proto::bus::BusConfig::loopback_peer()).await.unwrap();
        let server = FoxgloveServer::start("127.0.0.1:0".parse().unwrap(), "typed test").unwrap();
        let mut fwd = Forwarder::start(&session, server.handle()).unwrap();
        assert!(fwd.add_typed(&session, "uav0/**", "no_such/msg/Type").is_err());
        fwd.add_typed(&session, "uav0/livox/lidar", PointCloud2::TYPE_NAME).unwrap();
        let mut ws = connect(server.addr()).await;
        assert_eq!(next_json(&mut ws).await["op"], "serverInfo");
        assert_eq!(next_json(&mut ws).await["channels"], json!([]));
        let cloud = cdr::encode(&PointCloud2::from_xyz(Header::new(1, "livox_frame"), &[[1.0, 2.0, 0.0]])).unwrap();
        session.put("uav0/livox/lidar", cloud).await.unwrap();
        let adv = next_json(&mut ws).await;
        assert_eq!(adv["channels"][0]["topic"], "/uav0/livox/lidar", "{adv}");
        assert_eq!(adv["channels"][0]["schemaName"], PointCloud2::TYPE_NAME);
        assert_eq!(fwd.stats().channels, 1);
        drop(fwd);
        session.close().await.unwrap();
    }

    /// The forwarder on the very session that publishes (what `dynav sim` and `dynav bridge`
    /// do): Zenoh hands a session's own puts to its local subscriber.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn samples_of_the_same_session_reach_a_foxglove_client_unchanged() {
        let session = dynav_proto::bus::open(&dynav_proto::bus::BusConfig::loopback_peer()).await.unwrap();
        let server = FoxgloveServer::start("127.0.0.1:0".parse().unwrap(), "bus test").unwrap();
        let fwd = Forwarder::start(&session, server.handle()).unwrap();
        let mut ws = connect(server.addr()).await;
        assert_eq!(next_json(&mut ws).await["op"], "serverInfo");
        assert_eq!(next_json(&mut ws).await["channels"], json!([]));

        let goal = PointStamped { header: Header::new(7_000_000_001, "world"), point: Point::new(4.0, -2.5, 1.2) };
        let payload = cdr::encode(&goal).unwrap();
        session.put("dynav/policy/p/update", vec![0u8; 64]).await.unwrap();
        session.put("dynav/elsewhere/x", vec![1u8]).await.unwrap();
        session.put("dynav/agent/7/goal", payload.clone()).await.unwrap();
        let adv = next_json(&mut ws).await;
        let channels = adv["channels"].as_array().unwrap();
        assert_eq!(channels.len(), 1, "only the typed key: {adv}");
        let ch = &channels[0];
        assert_eq!(ch["topic"], "/dynav/agent/7/goal");
        assert_eq!(ch["schemaName"], PointStamped::TYPE_NAME);
        assert_eq!(ch["encoding"], "cdr");
        assert_eq!(ch["schemaEncoding"], "ros2msg");
        assert_eq!(ch["schema"].as_str(), Some(PointStamped::schema_text().as_str()));
        let id = ch["id"].as_u64().unwrap();
        send(&mut ws, json!({"op": "subscribe", "subscriptions": [{"id": 5, "channelId": id}]})).await;
        let cid = ChannelId(u32::try_from(id).unwrap());
        let t0 = std::time::Instant::now();
        while !server.is_subscribed(cid) {
            assert!(t0.elapsed() < Duration::from_secs(10));
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // The sample that made the channel is its last message: it comes at once, stamped with
        // the wall-clock time it was received (not the header's simulated 7 s).
        let frame = next_binary(&mut ws).await;
        let stamp = u64::from_le_bytes(frame[5..13].try_into().unwrap());
        assert_eq!(frame, message_data_frame(5, stamp, &payload));
        let now = now_ns();
        assert!(stamp <= now && now - stamp < 60_000_000_000, "receive time {stamp}, now {now}");
        let later = PointStamped { header: Header::new(8_000_000_002, "world"), ..goal };
        let later = cdr::encode(&later).unwrap();
        session.put("dynav/agent/7/goal", later.clone()).await.unwrap();
        let frame = next_binary(&mut ws).await;
        let next = u64::from_le_bytes(frame[5..13].try_into().unwrap());
        assert_eq!(frame, message_data_frame(5, next, &later));
        assert!(next >= stamp);
        let s = fwd.stats();
        assert_eq!((s.samples, s.forwarded, s.skipped, s.channels), (4, 2, 2, 1), "{s:?}");
        // No more advertise: the next text message would be a status, if any.
        assert!(tokio::time::timeout(Duration::from_millis(300), next_json(&mut ws)).await.map(|v: Value| v).is_err());
        drop(fwd);
        session.close().await.unwrap();
    }
}
