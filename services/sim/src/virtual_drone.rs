//! The virtual drone (`dynav sim --virtual-drone`): the simulator standing in for the real
//! aircraft, so the whole flight stack (bridge, policy server, the link between them) runs
//! without hardware.
//!
//! * ROS 2 side, as zenoh-bridge-ros2dds carries it (key = topic name): the lidar sub-scan on
//!   `livox/lidar` (sensor_msgs/PointCloud2 in the lidar frame with livox_ros_driver2's
//!   `xfer_format` 0 fields) and Fast-LIO's odometry on `Odometry` (pose in `camera_init`,
//!   twist in the world frame as Fast-LIO fills it), at the control rate; the episode's goal on
//!   `dynav/agent/{id}/goal` once a second.
//! * MAVLink side, as PX4 speaks it to an offboard computer (UDP, PX4 SITL's ports by default):
//!   HEARTBEAT (quadrotor, PX4 custom mode, armed flag) at 1 Hz, LOCAL_POSITION_NED and
//!   ATTITUDE at the control rate, COMMAND_LONG arm/disarm and DO_SET_MODE answered with
//!   COMMAND_ACK, SET_POSITION_TARGET_LOCAL_NED acceleration setpoints (frame LOCAL_NED, type
//!   mask 3135) flown by the simulated inner loop, and velocity setpoints (type mask 3527)
//!   tracked with the simulator's own state, as PX4 tracks them with its EKF. OFFBOARD is
//!   granted only while setpoints stream (PX4's rule); when they stop for longer than
//!   `offboard_loss_s` (COM_OF_LOSS_T) it falls back to AUTO_LOITER and brakes to hover.
//! * Episodes: the world stays frozen until the vehicle is armed in OFFBOARD; after an episode
//!   ends the next one is set up and held frozen for `settle_s` (so the bridge's map history
//!   fills with the new scene, as it would while a real drone hovers at its start), then flies.

use crate::config::SimConfig;
use crate::env::{Env, EpisodeMetrics};
use crate::scenario::Scenario;
use crate::vec_env::episode_seed;
use crate::SimError;
use dynav_proto::bus::ZenohContext;
use dynav_proto::frames::{ned_to_enu, yaw_enu_to_ned};
use dynav_proto::mav::{self, Link};
use dynav_proto::msg::geometry_msgs::{Point, PointStamped, Pose, Quaternion, Twist, Vector3};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::std_msgs::{now_ns, Header};
use dynav_proto::stop::Stop;
use dynav_proto::{cdr, keys};
use mavlink::dialects::common::{MavCmd, MavFrame, MavMessage};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Settings of the virtual drone.
#[derive(Debug, Clone)]
pub struct VirtualDroneConfig {
    /// The simulator.
    pub sim: SimConfig,
    /// Scenario flown.
    pub scenario: Scenario,
    /// Seed: episode k has seed `episode_seed(seed, agent_id, k)`.
    pub seed: u64,
    /// Episodes to fly (`None` = until stopped).
    pub episodes: Option<u64>,
    /// Agent id (the goal key `dynav/agent/{id}/goal`).
    pub agent_id: u32,
    /// Key of the lidar topic (zenoh-bridge-ros2dds layout).
    pub points_key: String,
    /// Key of the odometry topic.
    pub odom_key: String,
    /// Local MAVLink UDP address (PX4 SITL binds 14580).
    pub mavlink_listen: String,
    /// Where the offboard computer listens (PX4 SITL sends to 14540); the only address whose
    /// datagrams are accepted.
    pub mavlink_peer: SocketAddr,
    /// MAVLink 2 signing of the link (`None`: unsigned).
    pub mavlink_signing: Option<mav::Signing>,
    /// COM_OF_LOSS_T: setpoints older than this end OFFBOARD, s.
    pub offboard_loss_s: f32,
    /// Frozen time at the start of every episode after the first, s.
    pub settle_s: f32,
    /// Speed relative to real time.
    pub rate: f64,
}

impl VirtualDroneConfig {
    /// Defaults: scenario 1, PX4 SITL's ports, COM_OF_LOSS_T 1 s, 2 s settle, real time.
    pub fn new(sim: SimConfig) -> Self {
        Self {
            sim,
            scenario: Scenario::Benchmark(1),
            seed: 0,
            episodes: None,
            agent_id: 0,
            points_key: "livox/lidar".into(),
            odom_key: "Odometry".into(),
            mavlink_listen: "127.0.0.1:14580".into(),
            mavlink_peer: SocketAddr::from(([127, 0, 0, 1], 14540)),
            mavlink_signing: None,
            offboard_loss_s: 1.0,
            settle_s: 2.0,
            rate: 1.0,
        }
    }
}

/// What a virtual-drone session did.
#[derive(Debug, Clone, Default)]
pub struct VirtualDroneSummary {
    /// Finished episodes.
    pub episodes: Vec<EpisodeMetrics>,
    /// Setpoints received.
    pub setpoints: u64,
    /// Times OFFBOARD was lost for lack of setpoints.
    pub offboard_losses: u64,
    /// Horizontal speed when the session ended, m/s.
    pub final_speed: f32,
}

/// What an offboard setpoint asks for (ENU).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    /// An acceleration, m/s^2.
    Accel([f32; 3]),
    /// A velocity, m/s, tracked with the autopilot's own estimate.
    Velocity([f32; 3]),
}

#[derive(Debug, Default)]
struct Autopilot {
    armed: bool,
    main_mode: u32,
    sub_mode: u32,
    /// Newest setpoint: when, and what.
    setpoint: Option<(Instant, Target)>,
    setpoints: u64,
}

fn handle(ap: &Mutex<Autopilot>, link: &Link, msg: MavMessage, loss: Duration) {
    let Ok(mut a) = ap.lock() else { return };
    match msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
            let bits = sp.type_mask.bits();
            let target = match bits {
                mav::ACCEL_ONLY => Some(Target::Accel(ned_to_enu([sp.afx, sp.afy, sp.afz]))),
                mav::VELOCITY_ONLY => Some(Target::Velocity(ned_to_enu([sp.vx, sp.vy, sp.vz]))),
                _ => None,
            };
            match target {
                Some(t) if sp.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED => {
                    a.setpoint = Some((Instant::now(), t));
                    a.setpoints += 1;
                }
                _ => {
                    tracing::warn!(type_mask = bits, frame = ?sp.coordinate_frame, "virtual drone ignores a setpoint that is neither an acceleration nor a velocity in LOCAL_NED")
                }
            }
        }
        MavMessage::COMMAND_LONG(c) => {
            let ok = match c.command {
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                    a.armed = c.param1 > 0.5;
                    tracing::info!(armed = a.armed, "virtual drone: arm command");
                    true
                }
                MavCmd::MAV_CMD_DO_SET_MODE if (c.param1 as u32) & 1 == 1 => {
                    let main = c.param2 as u32;
                    let streaming = a.setpoint.is_some_and(|(t, _)| t.elapsed() <= loss);
                    if main == mav::PX4_MAIN_OFFBOARD && !streaming {
                        tracing::warn!("virtual drone: OFFBOARD refused, no setpoint stream");
                        false
                    } else {
                        (a.main_mode, a.sub_mode) = (main, c.param3 as u32);
                        tracing::info!(main_mode = main, "virtual drone: mode change");
                        true
                    }
                }
                _ => false,
            };
            drop(a);
            let _ = link.send(&mav::ack(c.command, ok));
        }
        _ => {}
    }
}

/// The autopilot's own velocity loop (PX4's, simplified): `a = 1.5 (v_sp - v)`, at most 3 m/s^2.
/// Holding zero velocity is the brake of AUTO_LOITER.
fn autopilot_velocity_loop(v_sp: [f32; 2], v: [f32; 2]) -> [f32; 2] {
    crate::controller::track_velocity(v_sp, v, 1.5, 3.0)
}

fn put<T: serde::Serialize>(p: &zenoh::pubsub::Publisher<'_>, msg: &T) {
    if let Ok(b) = cdr::encode(msg) {
        if let Err(e) = p.put(b).wait() {
            tracing::debug!("virtual drone publish on {}: {e}", p.key_expr());
        }
    }
}

/// Runs the virtual drone on `session` until `stop` or the episode budget. Blocking.
///
/// # Errors
/// [`SimError`] if the env, the keys or the MAVLink socket cannot be set up.
pub fn run(session: &zenoh::Session, cfg: &VirtualDroneConfig, stop: &Stop) -> Result<VirtualDroneSummary, SimError> {
    let link = Arc::new(Link::open(mav::LinkConfig {
        local: cfg.mavlink_listen.clone(),
        peer: cfg.mavlink_peer,
        system_id: 1,
        component_id: 1,
        accept_from: None,
        signing: cfg.mavlink_signing.clone(),
    })?);
    let declare =
        |key: &str| session.declare_publisher(key.to_owned()).wait().zenoh(|| format!("declare a publisher on {key}"));
    let points_pub = declare(&cfg.points_key)?;
    let odom_pub = declare(&cfg.odom_key)?;
    let goal_pub = declare(&keys::agent_goal(cfg.agent_id)?)?;
    let ap = Arc::new(Mutex::new(Autopilot::default()));
    let loss = Duration::from_secs_f32(cfg.offboard_loss_s);
    let rx_stop = Stop::new();
    let rx = {
        let (ap, link, rx_stop) = (ap.clone(), link.clone(), rx_stop.clone());
        std::thread::Builder::new()
            .name("dynav-vdrone-mav".into())
            .spawn(move || {
                while !rx_stop.is_stopped() {
                    match link.recv() {
                        Ok(r) => r.messages.into_iter().for_each(|(_, m)| handle(&ap, &link, m, loss)),
                        Err(e) => {
                            tracing::warn!("virtual drone mavlink: {e}");
                            std::thread::sleep(Duration::from_millis(100));
                        }
                    }
                }
            })
            .map_err(|source| SimError::Io { what: "cannot start the MAVLink thread".into(), source })?
    };
    let result = fly(cfg, &ap, &link, &points_pub, &odom_pub, &goal_pub, stop);
    rx_stop.stop();
    let _ = rx.join();
    result
}

#[allow(clippy::too_many_arguments)]
fn fly(
    cfg: &VirtualDroneConfig,
    ap: &Mutex<Autopilot>,
    link: &Link,
    points_pub: &zenoh::pubsub::Publisher<'_>,
    odom_pub: &zenoh::pubsub::Publisher<'_>,
    goal_pub: &zenoh::pubsub::Publisher<'_>,
    stop: &Stop,
) -> Result<VirtualDroneSummary, SimError> {
    // The virtual drone is the vehicle and its autopilot: it flies the setpoints it is sent.
    // Governing the policy's command (`[drone] speed_limit`) is the bridge's job, as on a real
    // drone, so it is off here (else SITL would govern twice and hide a bridge without it).
    let mut vehicle = cfg.sim.clone();
    vehicle.drone.speed_limit = 0.0;
    let sim = Arc::new(vehicle);
    let a_max = sim.drone.a_max;
    let mut episode = 0u64;
    let mut env = Env::new(sim.clone(), cfg.scenario, episode_seed(cfg.seed, cfg.agent_id as u64, 0))?;
    let period = Duration::from_secs_f64(1.0 / sim.timing.control_hz as f64 / cfg.rate.max(1e-3));
    let loss = Duration::from_secs_f32(cfg.offboard_loss_s);
    let mut summary = VirtualDroneSummary::default();
    let started = Instant::now();
    let mut flying = false;
    let mut settle_until: Option<Instant> = None;
    let mut last_hb = Instant::now() - Duration::from_secs(2);
    let mut last_goal = Instant::now() - Duration::from_secs(2);
    let mut next = Instant::now();
    tracing::info!(scenario = %cfg.scenario, mavlink = %cfg.mavlink_listen, peer = %cfg.mavlink_peer, "virtual drone up");
    while !stop.is_stopped() && cfg.episodes.is_none_or(|n| (summary.episodes.len() as u64) < n) {
        next += period;
        let (armed, offboard, setpoint) = {
            let Ok(mut a) = ap.lock() else { break };
            // PX4's offboard-loss failsafe.
            if a.main_mode == mav::PX4_MAIN_OFFBOARD && a.setpoint.is_none_or(|(t, _)| t.elapsed() > loss) {
                tracing::warn!("virtual drone: offboard signal lost for {loss:?}: AUTO_LOITER");
                (a.main_mode, a.sub_mode) = (mav::PX4_MAIN_AUTO, mav::PX4_SUB_LOITER);
                summary.offboard_losses += 1;
            }
            (a.armed, a.main_mode == mav::PX4_MAIN_OFFBOARD, a.setpoint)
        };
        if !flying && armed && offboard && settle_until.is_none_or(|t| Instant::now() >= t) {
            flying = true;
            tracing::info!(episode, seed = env.seed(), "virtual drone: episode starts");
        }
        if flying && armed {
            let v = env.drone().vel;
            let a = match setpoint {
                Some((_, Target::Accel(acc))) if offboard => [acc[0], acc[1]],
                Some((_, Target::Velocity(vs))) if offboard => autopilot_velocity_loop([vs[0], vs[1]], [v[0], v[1]]),
                _ => autopilot_velocity_loop([0.0; 2], [v[0], v[1]]),
            };
            let info = env.step([a[0] / a_max, a[1] / a_max]);
            if let Some(m) = info.metrics {
                tracing::info!(episode, outcome = m.outcome.as_str(), steps = m.steps, "virtual drone: episode ends");
                summary.episodes.push(m);
                episode += 1;
                env.reset(episode_seed(cfg.seed, cfg.agent_id as u64, episode))?;
                flying = false;
                settle_until = Some(Instant::now() + Duration::from_secs_f32(cfg.settle_s));
                last_goal = Instant::now() - Duration::from_secs(2);
            }
        }
        // Sensors, as the drone's ROS 2 drivers publish them: the pose of the scan first, so the
        // bridge encodes the sub-scan with the attitude it was taken at.
        let stamp = now_ns();
        let d = env.drone();
        let att = d.attitude();
        let t0 = stamp as f64 * 1e-9;
        put(
            odom_pub,
            &Odometry::new(
                Header::new(stamp, "camera_init"),
                "body",
                Pose {
                    position: Point::new(d.pos[0] as f64, d.pos[1] as f64, d.pos[2] as f64),
                    orientation: Quaternion::new(att.i as f64, att.j as f64, att.k as f64, att.w as f64),
                },
                Twist {
                    linear: Vector3::new(d.vel[0] as f64, d.vel[1] as f64, d.vel[2] as f64),
                    angular: Vector3::default(),
                },
            ),
        );
        put(points_pub, &PointCloud2::from_livox(Header::new(stamp, "livox_frame"), env.points(), t0, 5e-6));
        if last_goal.elapsed() >= Duration::from_secs(1) {
            let g = env.goal();
            put(
                goal_pub,
                &PointStamped {
                    header: Header::new(stamp, "camera_init"),
                    point: Point::new(g[0] as f64, g[1] as f64, d.pos[2] as f64),
                },
            );
            last_goal = Instant::now();
        }
        // Telemetry, as PX4 sends it.
        let t_ms = started.elapsed().as_millis() as u32;
        let (roll, pitch, yaw) = att.euler_angles();
        let _ = link.send(&mav::local_position(t_ms, d.pos, d.vel));
        let _ = link.send(&mav::attitude(t_ms, roll, -pitch, yaw_enu_to_ned(yaw)));
        if last_hb.elapsed() >= Duration::from_secs(1) {
            let (main, sub) = ap.lock().map(|a| (a.main_mode, a.sub_mode)).unwrap_or((0, 0));
            let _ = link.send(&mav::px4_heartbeat(mav::px4_custom_mode(main, sub), armed));
            last_hb = Instant::now();
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    summary.setpoints = ap.lock().map(|a| a.setpoints).unwrap_or(0);
    let v = env.drone().vel;
    summary.final_speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
    Ok(summary)
}
