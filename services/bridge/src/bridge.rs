//! The bridge service.
//!
//! * Sensors: PointCloud2 (lidar frame) and Odometry (W) on the configured ROS 2 keys, goals on
//!   `dynav/agent/{id}/goal`. Each sub-scan goes into the obstacle-map encoder with the attitude
//!   and position of the newest odometry — the same encoder, and the same call, as the simulator.
//! * Policy loop: one `act` query per lidar sub-scan (at least every `1 / control_hz`),
//!   deterministic, with the failsafe's deadline.
//! * Setpoint loop (`mavlink.setpoint_hz`, a thread of its own so a slow query never thins the
//!   stream): the failsafe decides between the policy's acceleration and braking to hover, the
//!   altitude hold adds the vertical component, and the result goes to PX4 in NED; without fresh
//!   odometry it sends a zero-velocity setpoint instead (see [`crate::failsafe`]). Offboard entry,
//!   only with `offboard.auto_engage` and only while every input is fresh: stream to a heard
//!   autopilot first, then OFFBOARD and arm, repeated until the heartbeat shows both.
//! * MAVLink: one fixed autopilot address and (system, component) id, optionally signed; anything
//!   else is dropped, counted and logged. No autopilot heartbeat within its timeout is a failsafe.
//! * Out: `dynav/agent/{id}/status` (AgentStatus: mode and, in `detail`, the failsafe reason; on
//!   every transition and at 2 Hz), `accel_cmd` (the command actually sent, ENU), `obs_map`.

use crate::config::BridgeConfig;
use crate::failsafe::{EngageGate, Failsafe, Mode, OdomSample, PolicyReply, Reason, Setpoint, Tick, Transition};
use dynav_policy::PolicyClient;
use dynav_proto::bus::{ZenohContext, ZenohError};
use dynav_proto::encoder::ObstacleEncoder;
use dynav_proto::frames::enu_to_ned;
use dynav_proto::mav::{self, Dropped, Link};
use dynav_proto::msg::dynav_msgs::{ActRequest, AgentStatus};
use dynav_proto::msg::geometry_msgs::{Accel, AccelStamped, PointStamped, Vector3};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::{Image, PointCloud2};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use dynav_proto::msg::RosMessage;
use dynav_proto::{cdr, keys};
use mavlink::dialects::common::{MavMessage, MavModeFlag};
use nalgebra::{UnitQuaternion, Vector3 as V3};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Errors of the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The obstacle-map encoder settings are invalid.
    #[error("invalid bridge config: encoder settings")]
    Encoder(#[source] dynav_proto::ProtoError),
    /// A client of the configured policy could not be created (its name cannot form a key).
    #[error("cannot create a client of policy {name:?}")]
    Client {
        /// The policy name.
        name: String,
        /// Why.
        #[source]
        source: dynav_policy::ClientError,
    },
    /// A Zenoh call failed (declaring a subscriber or a publisher).
    #[error(transparent)]
    Bus(#[from] ZenohError),
    /// A Zenoh key could not be built.
    #[error("cannot build a zenoh key")]
    Key(#[from] keys::KeyError),
    /// A thread of the bridge could not be started.
    #[error("{what}")]
    Io {
        /// What was being done.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// MAVLink failed.
    #[error(transparent)]
    Mav(#[from] mav::MavError),
    /// The policy does not fit this bridge.
    #[error("policy: {0}")]
    Policy(String),
}

#[derive(Debug, Clone, Copy)]
struct OdomState {
    at: Instant,
    pos: [f32; 3],
    vel: [f32; 3],
    att: UnitQuaternion<f32>,
}

#[derive(Debug)]
struct Shared {
    odom: Option<OdomState>,
    lidar_at: Option<Instant>,
    encoder: ObstacleEncoder,
    goal: Option<[f32; 2]>,
    /// The newest finished policy query: when it was asked, and its answer (m/s^2, W).
    policy: Option<(Instant, Result<[f32; 2], Reason>)>,
    /// A query in flight since.
    inflight: Option<Instant>,
    /// The horizontal command last sent (the state's `a_prev`).
    cmd_prev: [f32; 2],
}

/// Counters of a bridge run.
#[derive(Debug, Default)]
pub struct BridgeStats {
    /// Setpoints sent to the autopilot.
    pub setpoints: AtomicU64,
    /// Policy queries answered in time.
    pub policy_ok: AtomicU64,
    /// Policy queries that failed or missed the deadline.
    pub policy_missed: AtomicU64,
    /// Times nominal flight was left.
    pub engagements: AtomicU64,
    /// Lidar sub-scans encoded.
    pub scans: AtomicU64,
    /// Goals refused (outside the fence).
    pub goals_refused: AtomicU64,
    /// Autopilot heartbeats believed.
    pub heartbeats: AtomicU64,
    /// OFFBOARD + arm requests sent.
    pub engage_requests: AtomicU64,
}

/// The autopilot as its heartbeats describe it.
#[derive(Debug, Clone, Copy, Default)]
struct Vehicle {
    armed: bool,
    custom_mode: u32,
    heard_at: Option<Instant>,
}

/// A running bridge.
#[derive(Debug)]
pub struct Bridge {
    stop: Arc<AtomicBool>,
    stats: Arc<BridgeStats>,
    link: Arc<Link>,
    transitions: Arc<Mutex<Vec<(Instant, Transition)>>>,
    threads: Vec<std::thread::JoinHandle<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Bridge {
    /// Counters.
    pub fn stats(&self) -> &Arc<BridgeStats> {
        &self.stats
    }

    /// The MAVLink link (its counters of dropped datagrams and frames).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Every mode transition so far.
    pub fn transitions(&self) -> Vec<(Instant, Transition)> {
        self.transitions.lock().map(|t| t.clone()).unwrap_or_default()
    }

    /// Stops the loops and waits for them.
    pub async fn shutdown(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.tasks.drain(..) {
            let _ = t.await;
        }
        for t in self.threads.drain(..) {
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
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

/// Starts the bridge on `session`: subscribes to the sensors, opens the MAVLink link, checks
/// the served policy's observation spec against the encoder, and starts the loops.
///
/// # Errors
/// [`BridgeError`] if the config is bad, the key or the socket cannot be opened, or the policy's
/// observation spec differs from the bridge's encoder.
pub async fn start(session: &zenoh::Session, cfg: BridgeConfig) -> Result<Bridge, BridgeError> {
    cfg.validate()?;
    let id = cfg.agent_id;
    let deadline = Duration::from_millis(cfg.failsafe.policy_deadline_ms);
    let client_error = |source| BridgeError::Client { name: cfg.policy.clone(), source };
    let client = PolicyClient::new(session, &cfg.policy, deadline).map_err(client_error)?;
    // The policy must see what it was trained on.
    match tokio::time::timeout(
        Duration::from_secs(3),
        PolicyClient::new(session, &cfg.policy, Duration::from_secs(2)).map_err(client_error)?.info(),
    )
    .await
    {
        Ok(Ok(info)) => {
            let ours = dynav_proto::obs::obs_spec_hash(&cfg.encoder);
            if !info.obs_spec_hash.is_empty() && info.obs_spec_hash != ours {
                return Err(BridgeError::Policy(format!(
                    "policy {:?} expects observation spec {} ({}), the bridge's encoder gives {ours}",
                    cfg.policy, info.obs_spec_hash, info.obs_spec
                )));
            }
            tracing::info!(policy = %cfg.policy, version = info.version, "policy observation spec matches the encoder");
        }
        _ => {
            tracing::warn!(policy = %cfg.policy, "policy info not available yet: the spec is not checked; flying on when it answers")
        }
    }
    let encoder = ObstacleEncoder::new(cfg.encoder.clone()).map_err(BridgeError::Encoder)?;
    let shared = Arc::new(Mutex::new(Shared {
        odom: None,
        lidar_at: None,
        encoder,
        goal: cfg.goal,
        policy: None,
        inflight: None,
        cmd_prev: [0.0; 2],
    }));
    let stats = Arc::new(BridgeStats::default());
    let stop = Arc::new(AtomicBool::new(false));
    // A decision per lidar sub-scan (the paper's control rate is the sub-scan rate); the policy
    // loop also wakes on its own period, so a silent lidar still reaches the failsafe.
    let scan_ready = Arc::new(tokio::sync::Notify::new());
    let transitions = Arc::new(Mutex::new(Vec::new()));

    // Sensors.
    let pc2_key = cfg.ros.layout.key_expr(&cfg.ros.points_topic, PointCloud2::TYPE_NAME);
    let odom_key = cfg.ros.layout.key_expr(&cfg.ros.odom_topic, Odometry::TYPE_NAME);
    let goal_key = keys::agent_goal(id)?;
    let mut subs = Vec::new();
    let twist_body = cfg.ros.twist_frame == "body";
    {
        let sh = shared.clone();
        subs.push(
            session
                .declare_subscriber(odom_key.clone())
                .callback(move |s| {
                    if let Some(o) =
                        decode::<Odometry>(&s.payload().to_bytes(), "Odometry").and_then(|o| odom_state(&o, twist_body))
                    {
                        if let Ok(mut g) = sh.lock() {
                            g.odom = Some(o);
                        }
                    }
                })
                .await
                .zenoh(|| format!("subscribe to {odom_key}"))?,
        );
    }
    {
        let (sh, st, ready) = (shared.clone(), stats.clone(), scan_ready.clone());
        let odom_timeout = Duration::from_millis(cfg.failsafe.odom_timeout_ms);
        subs.push(
            session
                .declare_subscriber(pc2_key.clone())
                .callback(move |s| {
                    let Some(cloud) = decode::<PointCloud2>(&s.payload().to_bytes(), "PointCloud2") else { return };
                    let points = match cloud.read_xyz() {
                        Ok(p) => p,
                        Err(e) => {
                            tracing::warn!("dropping a point cloud without float x, y, z: {e}");
                            return;
                        }
                    };
                    if let Ok(mut g) = sh.lock() {
                        // A sub-scan is rotated with the newest attitude: only while it is fresh.
                        let Some(o) = g.odom.filter(|o| o.at.elapsed() <= odom_timeout) else { return };
                        let pos = V3::new(o.pos[0], o.pos[1], o.pos[2]);
                        g.encoder.push(&points, &o.att, &pos);
                        g.lidar_at = Some(Instant::now());
                        st.scans.fetch_add(1, Ordering::Relaxed);
                    }
                    ready.notify_one();
                })
                .await
                .zenoh(|| format!("subscribe to {pc2_key}"))?,
        );
    }
    {
        let (sh, st, fence) = (shared.clone(), stats.clone(), cfg.failsafe.clone());
        subs.push(
            session
                .declare_subscriber(goal_key.clone())
                .callback(move |s| {
                    let Some(g) = decode::<PointStamped>(&s.payload().to_bytes(), "PointStamped") else { return };
                    let goal = [g.point.x as f32, g.point.y as f32];
                    if !goal.iter().all(|v| v.is_finite()) || !fence.inside(goal) {
                        tracing::warn!(
                            ?goal,
                            "goal refused: outside the geofence {:?}..{:?}",
                            fence.fence_min,
                            fence.fence_max
                        );
                        st.goals_refused.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                    if let Ok(mut sh) = sh.lock() {
                        if sh.goal != Some(goal) {
                            tracing::info!(?goal, "new goal");
                        }
                        sh.goal = Some(goal);
                    }
                })
                .await
                .zenoh(|| format!("subscribe to {goal_key}"))?,
        );
    }
    tracing::info!(points = %pc2_key, odom = %odom_key, "bridge listening for the ROS 2 sensors");

    // Publishers.
    let publ = |key: Result<String, dynav_proto::KeyError>, command: bool| -> Result<_, BridgeError> {
        let key = key?;
        let b = session.declare_publisher(key.clone());
        let b = if command {
            b.congestion_control(CongestionControl::Block).priority(Priority::InteractiveHigh).express(true)
        } else {
            b.congestion_control(CongestionControl::Drop).priority(Priority::DataHigh)
        };
        Ok(b.wait().zenoh(|| format!("declare a publisher on {key}"))?)
    };
    let status_pub = publ(keys::agent_status(id), true)?;
    let accel_pub = publ(keys::agent_accel_cmd(id), false)?;
    let map_pub = publ(keys::agent_obs_map(id), false)?;

    // MAVLink: the configured autopilot only.
    let link = Arc::new(Link::open(cfg.mavlink.link()?)?);
    tracing::info!(
        listen = %cfg.mavlink.listen,
        peer = %link.peer(),
        signed = link.signed(),
        "MAVLink link open to the autopilot {}/{}",
        cfg.mavlink.target_system,
        cfg.mavlink.target_component
    );
    let vehicle = Arc::new(Mutex::new(Vehicle::default()));
    let mut threads = Vec::new();
    {
        let (link, vehicle, stop, st) = (link.clone(), vehicle.clone(), stop.clone(), stats.clone());
        threads.push(
            std::thread::Builder::new()
                .name("dynav-bridge-mav-rx".into())
                .spawn(move || mav_receive(&link, &vehicle, &stop, &st))
                .map_err(|source| BridgeError::Io { what: "cannot start the MAVLink receive thread".into(), source })?,
        );
    }

    // Policy loop.
    let mut tasks = Vec::new();
    {
        let (sh, st, stop) = (shared.clone(), stats.clone(), stop.clone());
        let period = Duration::from_secs_f32(1.0 / cfg.control_hz);
        let policy = cfg.policy.clone();
        let a_max = cfg.a_max;
        let ready = scan_ready.clone();
        tasks.push(tokio::spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                let _ = tokio::time::timeout(period, ready.notified()).await;
                let req = {
                    let Ok(g) = sh.lock() else { break };
                    let (Some(o), Some(goal), Some(_)) = (g.odom, g.goal, g.lidar_at) else { continue };
                    let mut req = ActRequest::new(
                        Header::new(now_ns(), "world"),
                        policy.clone(),
                        ActRequest::MODE_DETERMINISTIC,
                        0,
                    );
                    let state = [o.vel[0], o.vel[1], g.cmd_prev[0], g.cmd_prev[1]];
                    let command = [goal[0] - o.pos[0], goal[1] - o.pos[1]];
                    if req.push(id, g.encoder.map(), state, command).is_err() {
                        continue;
                    }
                    req
                };
                let asked = Instant::now();
                if let Ok(mut g) = sh.lock() {
                    g.inflight = Some(asked);
                }
                let answer = match tokio::time::timeout(deadline, client.act(&req)).await {
                    Ok(Ok(r)) => match r.accel_of(0) {
                        // Per axis, as the simulator clips a policy's action.
                        Some(a) if asked.elapsed() <= deadline => {
                            Ok([a[0].clamp(-a_max, a_max), a[1].clamp(-a_max, a_max)])
                        }
                        Some(_) => Err(Reason::PolicyDeadline),
                        None => Err(Reason::PolicyError("empty reply".into())),
                    },
                    Ok(Err(dynav_policy::ClientError::Timeout { .. })) | Err(_) => Err(Reason::PolicyDeadline),
                    Ok(Err(e)) => Err(Reason::PolicyError(e.to_string())),
                };
                if answer.is_ok() {
                    st.policy_ok.fetch_add(1, Ordering::Relaxed);
                } else {
                    st.policy_missed.fetch_add(1, Ordering::Relaxed);
                }
                if let Ok(mut g) = sh.lock() {
                    g.inflight = None;
                    g.policy = Some((asked, answer));
                }
            }
        }));
    }

    // Setpoint loop.
    {
        let (sh, st, stop, link, vehicle, tr) =
            (shared.clone(), stats.clone(), stop.clone(), link.clone(), vehicle.clone(), transitions.clone());
        let cfg2 = cfg.clone();
        threads.push(
            std::thread::Builder::new()
                .name("dynav-bridge-setpoints".into())
                .spawn(move || {
                    setpoint_loop(&cfg2, &sh, &st, &stop, &link, &vehicle, &tr, &status_pub, &accel_pub, &map_pub)
                })
                .map_err(|source| BridgeError::Io { what: "cannot start the setpoint thread".into(), source })?,
        );
    }
    Ok(Bridge { stop, stats, link, transitions, threads, tasks, _subs: subs })
}

fn status_msg(id: u32, mode: &Mode, engaged: bool, detail: String) -> AgentStatus {
    AgentStatus {
        header: Header::new(now_ns(), "world"),
        agent_id: id,
        event: AgentStatus::EVENT_RUNNING,
        mode: match (engaged, mode) {
            (false, _) => AgentStatus::MODE_DISARMED,
            (true, Mode::Nominal) => AgentStatus::MODE_NOMINAL,
            (true, Mode::Hover(_)) => AgentStatus::MODE_FAILSAFE_HOVER,
        },
        scenario: "flight".into(),
        detail,
        ..AgentStatus::default()
    }
}

fn put<T: serde::Serialize>(p: &zenoh::pubsub::Publisher<'_>, msg: &T) {
    match cdr::encode(msg) {
        Ok(b) => {
            if let Err(e) = p.put(b).wait() {
                tracing::debug!("publish on {}: {e}", p.key_expr());
            }
        }
        Err(e) => tracing::warn!("encode for {}: {e}", p.key_expr()),
    }
}

/// The MAVLink receive thread: heartbeats of the configured autopilot update `vehicle`; dropped
/// traffic is logged (the first of each kind, then every 100th) and counted by the link.
fn mav_receive(link: &Link, vehicle: &Mutex<Vehicle>, stop: &AtomicBool, st: &BridgeStats) {
    let mut logged = 0u64;
    while !stop.load(Ordering::Relaxed) {
        match link.recv() {
            Ok(r) => {
                for d in r.dropped {
                    logged += 1;
                    if logged == 1 || logged.is_multiple_of(100) {
                        let why = match d {
                            Dropped::ForeignAddress(a) => format!("a datagram from {a}, not the autopilot's address"),
                            Dropped::ForeignId(s, c) => format!("frames from system {s} component {c}"),
                            Dropped::Unsigned => "frames not signed with the link's key".into(),
                        };
                        tracing::warn!(dropped_so_far = logged, "MAVLink: dropped {why}");
                    }
                }
                for (_, m) in r.messages {
                    match m {
                        MavMessage::HEARTBEAT(hb) => {
                            st.heartbeats.fetch_add(1, Ordering::Relaxed);
                            if let Ok(mut v) = vehicle.lock() {
                                *v = Vehicle {
                                    armed: hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                                    custom_mode: hb.custom_mode,
                                    heard_at: Some(Instant::now()),
                                };
                            }
                        }
                        MavMessage::COMMAND_ACK(a) => {
                            tracing::info!(command = ?a.command, result = ?a.result, "autopilot ack");
                        }
                        _ => {}
                    }
                }
            }
            Err(e) => {
                tracing::warn!("mavlink receive: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn setpoint_loop(
    cfg: &BridgeConfig,
    sh: &Mutex<Shared>,
    st: &BridgeStats,
    stop: &AtomicBool,
    link: &Link,
    vehicle: &Mutex<Vehicle>,
    tr: &Mutex<Vec<(Instant, Transition)>>,
    status_pub: &zenoh::pubsub::Publisher<'_>,
    accel_pub: &zenoh::pubsub::Publisher<'_>,
    map_pub: &zenoh::pubsub::Publisher<'_>,
) {
    let period = Duration::from_secs_f32(1.0 / cfg.mavlink.setpoint_hz);
    let control = Duration::from_secs_f32(1.0 / cfg.control_hz);
    let target = (cfg.mavlink.target_system, cfg.mavlink.target_component);
    let hold_ms = (control + period).as_millis() as u64;
    let mut fs = Failsafe::new(cfg.failsafe.clone(), cfg.altitude, hold_ms);
    let mut gate = EngageGate::new((cfg.offboard.stream_before_s * 1e3) as u64, (cfg.offboard.retry_s * 1e3) as u64);
    let started = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut last_heartbeat = Instant::now() - Duration::from_secs(2);
    let mut last_map = Instant::now();
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        next += period;
        let now = Instant::now();
        let ms = |t: Instant| now.saturating_duration_since(t).as_millis() as u64;
        let v = vehicle.lock().map(|v| *v).unwrap_or_default();
        let tick = {
            let Ok(g) = sh.lock() else { return };
            Tick {
                odom: g.odom.map(|o| OdomSample { age_ms: ms(o.at), position: o.pos, velocity: o.vel }),
                lidar_age_ms: g.lidar_at.map(ms),
                heartbeat_age_ms: v.heard_at.map(ms),
                has_goal: g.goal.is_some(),
                policy: g.policy.as_ref().map(|(asked, r)| PolicyReply { asked_ms: ms(*asked), answer: r.clone() }),
                inflight_ms: g.inflight.map(ms),
            }
        };
        let heard = tick.heartbeat_age_ms.is_some_and(|a| a <= cfg.failsafe.heartbeat_timeout_ms);
        let (setpoint, change) = fs.decide(&tick);
        let engaged = heard && v.armed && mav::px4_main_mode(v.custom_mode) == mav::PX4_MAIN_OFFBOARD;
        let t_ms = started.elapsed().as_millis() as u32;
        let (msg, h) = match setpoint {
            Setpoint::Accel(a) => (mav::accel_setpoint(t_ms, target, enu_to_ned(a)), [a[0], a[1]]),
            Setpoint::HoldVelocity => (mav::velocity_hold(t_ms, target), [0.0; 2]),
        };
        if let Ok(mut g) = sh.lock() {
            g.cmd_prev = h;
        }
        let streamed = match link.send(&msg) {
            Ok(()) => {
                st.setpoints.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(e) => {
                tracing::warn!("setpoint: {e}");
                false
            }
        };
        if last_heartbeat.elapsed() >= Duration::from_secs(1) {
            let _ = link.send(&mav::companion_heartbeat());
            last_heartbeat = Instant::now();
        }
        // Offboard entry: only when asked to, with every input fresh, after streaming to a heard
        // autopilot long enough; repeated until the heartbeat shows it.
        let nominal = fs.mode() == &Mode::Nominal;
        if gate.poll(ms(started), heard, streamed, nominal, engaged) && cfg.offboard.auto_engage {
            tracing::info!(armed = v.armed, mode = mav::px4_main_mode(v.custom_mode), "requesting OFFBOARD and arming");
            let _ = link.send(&mav::set_offboard(target));
            let _ = link.send(&mav::arm(target, true));
            st.engage_requests.fetch_add(1, Ordering::Relaxed);
        }
        let detail_of = |m: &Mode| match m {
            Mode::Nominal => "nominal: flying on policy commands".to_string(),
            Mode::Hover(Reason::StaleOdometry) => {
                format!("failsafe hover: {} (the autopilot holds zero velocity)", Reason::StaleOdometry)
            }
            Mode::Hover(r) => format!("failsafe hover: {r}"),
        };
        if let Some(c) = &change {
            if matches!(c.from, Mode::Nominal) {
                st.engagements.fetch_add(1, Ordering::Relaxed);
            }
            let detail = detail_of(&c.to);
            tracing::info!(from = ?c.from, to = ?c.to, "{detail}");
            if let Ok(mut t) = tr.lock() {
                t.push((now, c.clone()));
            }
            put(status_pub, &status_msg(cfg.agent_id, fs.mode(), engaged, detail));
            last_status = Instant::now();
        } else if last_status.elapsed() >= Duration::from_millis(500) {
            put(status_pub, &status_msg(cfg.agent_id, fs.mode(), engaged, detail_of(fs.mode())));
            last_status = Instant::now();
        }
        if let Setpoint::Accel(a) = setpoint {
            put(
                accel_pub,
                &AccelStamped {
                    header: Header::new(now_ns(), "world"),
                    accel: Accel {
                        linear: Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64),
                        angular: Vector3::default(),
                    },
                },
            );
        }
        if last_map.elapsed() >= control {
            last_map = Instant::now();
            let img = sh.lock().ok().and_then(|g| {
                let c = g.encoder.config();
                Image::from_mono_f32(
                    Header::new(now_ns(), "horizontal"),
                    c.sectors as u32,
                    c.history as u32,
                    g.encoder.map(),
                )
                .ok()
            });
            if let Some(img) = img {
                put(map_pub, &img);
            }
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}
