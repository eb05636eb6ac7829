//! Sensors: PointCloud2 (lidar frame) and Odometry (W) on the configured ROS 2 keys, goals on
//! `dynav/agent/{id}/goal`, each a Zenoh subscriber whose callback writes the shared inputs. Each
//! sub-scan goes into the obstacle-map encoder with the attitude and position of the newest
//! odometry (only while it is fresh) and wakes the policy loop; a goal outside the geofence is
//! refused and counted. Payloads that do not decode are logged and dropped.

use super::{BridgeError, OdomState, Shared};
use crate::config::BridgeConfig;
use crate::failsafe::FailsafeConfig;
use dynav_proto::bus::ZenohContext;
use dynav_proto::msg::geometry_msgs::PointStamped;
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::RosMessage;
use dynav_proto::{cdr, keys};
use nalgebra::{UnitQuaternion, Vector3 as V3};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::pubsub::Subscriber;

/// Subscribes to the odometry, the lidar points and the goal, in that order.
///
/// # Errors
/// [`BridgeError`] if the goal key cannot be built or a subscriber cannot be declared.
pub(super) async fn subscribe(
    session: &zenoh::Session,
    cfg: &BridgeConfig,
    shared: &Arc<Shared>,
) -> Result<Vec<Subscriber<()>>, BridgeError> {
    let pc2_key = cfg.ros.layout.key_expr(&cfg.ros.points_topic, PointCloud2::TYPE_NAME);
    let odom_key = cfg.ros.layout.key_expr(&cfg.ros.odom_topic, Odometry::TYPE_NAME);
    let goal_key = keys::agent_goal(cfg.agent_id)?;
    let twist_body = cfg.ros.twist_frame == "body";
    let odom_timeout = Duration::from_millis(cfg.failsafe.odom_timeout_ms);
    let fence = cfg.failsafe.clone();
    let subs = vec![
        subscriber(session, &odom_key, shared, move |sh, p| on_odometry(sh, p, twist_body)).await?,
        subscriber(session, &pc2_key, shared, move |sh, p| on_points(sh, p, odom_timeout)).await?,
        subscriber(session, &goal_key, shared, move |sh, p| on_goal(sh, p, &fence)).await?,
    ];
    tracing::info!(points = %pc2_key, odom = %odom_key, "bridge listening for the ROS 2 sensors");
    Ok(subs)
}

/// A subscriber on `key` that hands each payload, with the shared state, to `handle`.
async fn subscriber(
    session: &zenoh::Session,
    key: &str,
    shared: &Arc<Shared>,
    handle: impl Fn(&Shared, &[u8]) + Send + Sync + 'static,
) -> Result<Subscriber<()>, BridgeError> {
    let sh = shared.clone();
    Ok(session
        .declare_subscriber(key.to_owned())
        .callback(move |s| handle(&sh, &s.payload().to_bytes()))
        .await
        .zenoh(|| format!("subscribe to {key}"))?)
}

/// An odometry message: the newest odometry, if it decodes and is finite.
fn on_odometry(sh: &Shared, payload: &[u8], twist_body: bool) {
    if let Some(o) = decode::<Odometry>(payload, "Odometry").and_then(|o| odom_state(&o, twist_body)) {
        if let Ok(mut g) = sh.inputs.lock() {
            g.odom = Some(o);
        }
    }
}

/// A lidar sub-scan: into the encoder with the newest odometry, then the policy loop is woken.
fn on_points(sh: &Shared, payload: &[u8], odom_timeout: Duration) {
    let Some(cloud) = decode::<PointCloud2>(payload, "PointCloud2") else { return };
    let points = match cloud.read_xyz() {
        Ok(p) => p,
        Err(e) => {
            tracing::warn!("dropping a point cloud without float x, y, z: {e}");
            return;
        }
    };
    if let Ok(mut g) = sh.inputs.lock() {
        // A sub-scan is rotated with the newest attitude: only while it is fresh.
        let Some(o) = g.odom.filter(|o| o.at.elapsed() <= odom_timeout) else { return };
        let pos = V3::new(o.pos[0], o.pos[1], o.pos[2]);
        g.encoder.push(&points, &o.att, &pos);
        let now = Instant::now();
        if let Some(before) = g.lidar_at {
            match g.column_clock.tick(now.duration_since(before).as_secs_f32()) {
                Some(ClockChange::Off { period_s }) => tracing::warn!(
                    "lidar sub-scans arrive every {:.1} ms, but the policy reads map columns {:.1} ms apart \
                     (control_hz): the speeds it reads from the map's history are wrong",
                    period_s * 1e3,
                    g.column_clock.expected_s() * 1e3
                ),
                Some(ClockChange::Back { period_s }) => {
                    tracing::info!("lidar sub-scans are back at {:.1} ms, the map's column period", period_s * 1e3)
                }
                None => {}
            }
        }
        g.lidar_at = Some(now);
        if g.lidar_frame.as_deref() != Some(cloud.header.frame_id.as_str()) {
            g.lidar_frame = Some(cloud.header.frame_id.clone());
        }
        sh.stats.scans.fetch_add(1, Ordering::Relaxed);
    }
    sh.scan_ready.notify_one();
}

/// A goal: taken if it is finite and inside the geofence, else refused and counted.
fn on_goal(sh: &Shared, payload: &[u8], fence: &FailsafeConfig) {
    let Some(g) = decode::<PointStamped>(payload, "PointStamped") else { return };
    let goal = [g.point.x as f32, g.point.y as f32];
    if !goal.iter().all(|v| v.is_finite()) || !fence.inside(goal) {
        tracing::warn!(?goal, "goal refused: outside the geofence {:?}..{:?}", fence.fence_min, fence.fence_max);
        sh.stats.goals_refused.fetch_add(1, Ordering::Relaxed);
        return;
    }
    if let Ok(mut g) = sh.inputs.lock() {
        if g.goal != Some(goal) {
            tracing::info!(?goal, "new goal");
        }
        g.goal = Some(goal);
    }
}

fn decode<T: RosMessage>(payload: &[u8], what: &str) -> Option<T> {
    match cdr::decode::<T>(payload) {
        Ok(m) => Some(m),
        Err(e) => {
            tracing::warn!("dropping a {what} that does not decode: {e}");
            None
        }
    }
}

fn odom_state(o: &Odometry, twist_body: bool) -> Option<OdomState> {
    let p = &o.pose.pose.position;
    let q = &o.pose.pose.orientation;
    let quat = nalgebra::Quaternion::new(q.w as f32, q.x as f32, q.y as f32, q.z as f32);
    if !(quat.norm() > 0.5 && quat.norm().is_finite()) {
        return None;
    }
    let att = UnitQuaternion::from_quaternion(quat);
    let l = &o.twist.twist.linear;
    let mut vel = V3::new(l.x as f32, l.y as f32, l.z as f32);
    if twist_body {
        vel = att * vel;
    }
    let pos = [p.x as f32, p.y as f32, p.z as f32];
    (pos.iter().all(|v| v.is_finite()) && vel.iter().all(|v| v.is_finite())).then_some(OdomState {
        at: Instant::now(),
        pos,
        vel: [vel.x, vel.y, vel.z],
        att,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dynav_proto::msg::geometry_msgs::{Point, Pose, Quaternion, Twist, Vector3};
    use dynav_proto::msg::std_msgs::Header;

    fn shared() -> Arc<Shared> {
        Shared::new(&BridgeConfig::default(), crate::bridge::BridgeMetrics::default()).unwrap()
    }

    fn goal(x: f64, y: f64) -> Vec<u8> {
        cdr::encode(&PointStamped { header: Header::new(0, "world"), point: Point::new(x, y, 1.0) }).unwrap()
    }

    fn odometry(orientation: Quaternion, vel: [f64; 3]) -> Vec<u8> {
        let pose = Pose { position: Point::new(1.0, 2.0, 3.0), orientation };
        let twist = Twist { linear: Vector3::new(vel[0], vel[1], vel[2]), angular: Vector3::default() };
        cdr::encode(&Odometry::new(Header::new(0, "camera_init"), "body", pose, twist)).unwrap()
    }

    #[test]
    fn goals_outside_the_fence_or_not_finite_are_refused_and_counted() {
        let (sh, fence) = (shared(), FailsafeConfig::default());
        on_goal(&sh, &goal(60.0, 0.0), &fence);
        on_goal(&sh, &goal(f64::NAN, 0.0), &fence);
        on_goal(&sh, b"not cdr", &fence);
        assert_eq!(sh.inputs.lock().unwrap().goal, None);
        assert_eq!(sh.stats.goals_refused.load(Ordering::Relaxed), 2, "a payload that does not decode is not a goal");
        on_goal(&sh, &goal(10.0, -5.0), &fence);
        assert_eq!(sh.inputs.lock().unwrap().goal, Some([10.0, -5.0]));
    }

    #[test]
    fn body_frame_twist_is_turned_into_w_and_a_zero_quaternion_is_dropped() {
        let sh = shared();
        on_odometry(&sh, &odometry(Quaternion::new(0.0, 0.0, 0.0, 0.0), [1.0, 0.0, 0.0]), true);
        assert!(sh.inputs.lock().unwrap().odom.is_none());
        // Yaw +90 degrees: body x is W's y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        on_odometry(&sh, &odometry(Quaternion::new(0.0, 0.0, h, h), [1.0, 0.0, 0.0]), true);
        let o = sh.inputs.lock().unwrap().odom.unwrap();
        assert_eq!(o.pos, [1.0, 2.0, 3.0]);
        assert!(o.vel[0].abs() < 1e-6 && (o.vel[1] - 1.0).abs() < 1e-6 && o.vel[2].abs() < 1e-6, "{:?}", o.vel);
        // A world-frame twist is taken as it is.
        on_odometry(&sh, &odometry(Quaternion::new(0.0, 0.0, h, h), [1.0, 0.0, 0.0]), false);
        assert_eq!(sh.inputs.lock().unwrap().odom.unwrap().vel, [1.0, 0.0, 0.0]);
    }

    #[test]
    fn a_sub_scan_is_encoded_only_with_fresh_odometry() {
        let sh = shared();
        let cloud = cdr::encode(&PointCloud2::from_xyz(Header::new(0, "body"), &[[2.0, 0.0, 0.0]])).unwrap();
        let timeout = Duration::from_millis(200);
        on_points(&sh, &cloud, timeout);
        assert_eq!(sh.stats.scans.load(Ordering::Relaxed), 0);
        assert!(sh.inputs.lock().unwrap().lidar_at.is_none());
        on_odometry(&sh, &odometry(Quaternion::IDENTITY, [0.0; 3]), false);
        on_points(&sh, &cloud, timeout);
        assert_eq!(sh.stats.scans.load(Ordering::Relaxed), 1);
        let g = sh.inputs.lock().unwrap();
        assert!(g.lidar_at.is_some());
        // The point 2 m ahead (sector 0) is in the newest column; everything else is free.
        let map = g.encoder.map();
        assert!(map.iter().any(|&v| (v - 0.2).abs() < 1e-6), "{map:?}");
        assert_eq!(map.iter().filter(|&&v| v < 1.0).count(), 1);
    }
}

/// A change of [`ColumnClock`]'s verdict.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ClockChange {
    /// The sub-scans' mean period left the tolerance around the column period.
    Off {
        /// Mean period, s.
        period_s: f32,
    },
    /// It came back within it.
    Back {
        /// Mean period, s.
        period_s: f32,
    },
}

/// Watches the period between lidar sub-scans: each one is a column of the map, and a policy
/// reads the map's history as columns `1 / control_hz` apart (its observation spec). The mean
/// is an exponential average of the gaps (gaps over [`Self::MAX_GAP_S`] are dropouts, which the
/// failsafe handles, and do not count).
#[derive(Debug, Clone)]
pub(crate) struct ColumnClock {
    expected_s: f32,
    mean_s: Option<f32>,
    samples: u32,
    off: bool,
}

impl ColumnClock {
    /// Relative deviation of the mean period that counts as another rate.
    pub const TOLERANCE: f32 = 0.2;
    /// Gaps judged before the first verdict.
    pub const WARMUP: u32 = 20;
    /// Longer gaps are dropouts, not the rate.
    pub const MAX_GAP_S: f32 = 1.0;
    const ALPHA: f32 = 0.1;

    /// A clock for columns `expected_s` apart.
    pub fn new(expected_s: f32) -> Self {
        Self { expected_s, mean_s: None, samples: 0, off: false }
    }

    /// The column period the policy reads, s.
    pub fn expected_s(&self) -> f32 {
        self.expected_s
    }

    /// Takes the gap since the previous sub-scan (s); returns the verdict when it changes.
    pub fn tick(&mut self, gap_s: f32) -> Option<ClockChange> {
        if !(0.0..=Self::MAX_GAP_S).contains(&gap_s) {
            return None;
        }
        let mean = self.mean_s.map_or(gap_s, |m| m + Self::ALPHA * (gap_s - m));
        self.mean_s = Some(mean);
        self.samples = self.samples.saturating_add(1);
        if self.samples < Self::WARMUP {
            return None;
        }
        let off = (mean - self.expected_s).abs() > Self::TOLERANCE * self.expected_s;
        if off == self.off {
            return None;
        }
        self.off = off;
        Some(if off { ClockChange::Off { period_s: mean } } else { ClockChange::Back { period_s: mean } })
    }
}

#[cfg(test)]
mod clock_tests {
    use super::*;

    #[test]
    fn the_column_clock_flags_sub_scans_at_another_rate_once_and_their_return() {
        let mut c = ColumnClock::new(0.05);
        // 20 Hz with jitter: never flagged.
        for k in 0..200 {
            assert_eq!(c.tick(0.05 + if k % 2 == 0 { 0.004 } else { -0.004 }), None);
        }
        // A 10 Hz lidar: flagged once, within a few dozen gaps.
        let flagged: Vec<_> = (0..100).filter_map(|_| c.tick(0.1)).collect();
        assert_eq!(flagged.len(), 1, "{flagged:?}");
        assert!(matches!(flagged[0], ClockChange::Off { period_s } if period_s > 0.06));
        // Dropouts do not count; back at 20 Hz: one all-clear.
        assert_eq!(c.tick(3.0), None);
        let back: Vec<_> = (0..100).filter_map(|_| c.tick(0.05)).collect();
        assert_eq!(back.len(), 1, "{back:?}");
        assert!(matches!(back[0], ClockChange::Back { .. }));
        // A 10 Hz lidar from the start: flagged when the warm-up ends, not before.
        let mut slow = ColumnClock::new(0.05);
        let first = (1..=100).find(|_| slow.tick(0.1).is_some());
        assert_eq!(first, Some(ColumnClock::WARMUP));
    }
}
