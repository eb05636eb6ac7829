//! Setpoint loop (`mavlink.setpoint_hz`, a thread of its own so a slow query never thins the
//! stream): the failsafe decides between the policy's acceleration and braking to hover, the
//! altitude hold adds the vertical component, and the result goes to PX4 in NED; without fresh
//! odometry it sends a zero-velocity setpoint instead (see [`crate::failsafe`]). Offboard entry,
//! only with `offboard.auto_engage` and only while every input is fresh: stream to a heard
//! autopilot first, then OFFBOARD and arm, repeated until the heartbeat shows both. It also sends
//! the companion heartbeat (1 Hz) and publishes `status` (on every transition and at 2 Hz),
//! `accel_cmd` (the command actually sent, ENU), and at the control rate `obs_map`, `flight`
//! (speed, command, nearest return), `scene` (the drone, its velocity and its goal: the bridge
//! knows no obstacles, the point cloud shows what it sees) and `tf` (world -> the lidar's frame,
//! from the odometry, which places the cloud in a 3-D viewer).

use super::metrics::Ages;
use super::{BridgeError, Inputs, Shared};
use crate::config::BridgeConfig;
use crate::failsafe::{EngageGate, Failsafe, Mode, OdomSample, PolicyReply, Reason, Setpoint, Tick};
use dynav_proto::bus::ZenohContext;
use dynav_proto::frames::enu_to_ned;
use dynav_proto::mav::{self, Link};
use dynav_proto::msg::dynav_msgs::AgentStatus;
use dynav_proto::msg::dynav_msgs::FlightState;
use dynav_proto::msg::geometry_msgs::{Accel, AccelStamped, Pose, TransformStamped, Vector3};
use dynav_proto::msg::sensor_msgs::Image;
use dynav_proto::msg::std_msgs::{now_ns, Header};
use dynav_proto::msg::tf2_msgs::TFMessage;
use dynav_proto::msg::visualization_msgs::{Marker, MarkerArray};
use dynav_proto::{cdr, keys, scene};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// What the setpoint loop publishes on the bus.
#[derive(Debug)]
pub(super) struct Outputs {
    /// `dynav/agent/{id}/status`, a command.
    status: Publisher<'static>,
    /// `dynav/agent/{id}/accel_cmd`, a stream.
    accel: Publisher<'static>,
    /// `dynav/agent/{id}/obs_map`, a stream.
    map: Publisher<'static>,
    /// `dynav/agent/{id}/flight`, a stream.
    flight: Publisher<'static>,
    /// `dynav/agent/{id}/scene`, a stream.
    scene: Publisher<'static>,
    /// `dynav/agent/{id}/tf`, a stream.
    tf: Publisher<'static>,
}

impl Outputs {
    /// Declares the publishers of agent `id`.
    ///
    /// # Errors
    /// [`BridgeError`] if a key cannot be built or a publisher cannot be declared.
    pub(super) fn declare(session: &zenoh::Session, id: u32) -> Result<Self, BridgeError> {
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
        Ok(Self {
            status: publ(keys::agent_status(id), true)?,
            accel: publ(keys::agent_accel_cmd(id), false)?,
            map: publ(keys::agent_obs_map(id), false)?,
            flight: publ(keys::agent_flight(id), false)?,
            scene: publ(keys::agent_scene(id), false)?,
            tf: publ(keys::agent_tf(id), false)?,
        })
    }
}

/// Starts the setpoint loop on a thread of its own.
///
/// # Errors
/// [`BridgeError::Io`] if the thread cannot be started.
pub(super) fn spawn(
    cfg: BridgeConfig,
    shared: &Arc<Shared>,
    link: &Arc<Link>,
    out: Outputs,
) -> Result<std::thread::JoinHandle<()>, BridgeError> {
    let (sh, link) = (shared.clone(), link.clone());
    std::thread::Builder::new()
        .name("dynav-bridge-setpoints".into())
        .spawn(move || setpoint_loop(&cfg, &sh, &link, &out))
        .map_err(|source| BridgeError::Io { what: "cannot start the setpoint thread".into(), source })
}

fn setpoint_loop(cfg: &BridgeConfig, sh: &Shared, link: &Link, out: &Outputs) {
    let period = Duration::from_secs_f32(1.0 / cfg.mavlink.setpoint_hz);
    let control = Duration::from_secs_f32(1.0 / cfg.control_hz);
    let target = (cfg.mavlink.target_system, cfg.mavlink.target_component);
    let hold_ms = (control + period).as_millis() as u64;
    let mut fs = Failsafe::new(cfg.failsafe.clone(), cfg.altitude, hold_ms);
    let mut gate = EngageGate::new((cfg.offboard.stream_before_s * 1e3) as u64, (cfg.offboard.retry_s * 1e3) as u64);
    let st = &sh.stats;
    let started = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut last_heartbeat = Instant::now() - Duration::from_secs(2);
    let mut last_map = Instant::now();
    let mut next = Instant::now();
    while !sh.stop.load(Ordering::Relaxed) {
        next += period;
        let now = Instant::now();
        let ms = |t: Instant| now.saturating_duration_since(t).as_millis() as u64;
        let v = sh.vehicle.lock().map(|v| *v).unwrap_or_default();
        let (tick, policy_ok_at) = {
            let Ok(g) = sh.inputs.lock() else { break };
            let tick = Tick {
                odom: g.odom.map(|o| OdomSample { age_ms: ms(o.at), position: o.pos, velocity: o.vel }),
                lidar_age_ms: g.lidar_at.map(ms),
                heartbeat_age_ms: v.heard_at.map(ms),
                has_goal: g.goal.is_some(),
                policy: g.policy.as_ref().map(|(asked, r)| PolicyReply { asked_ms: ms(*asked), answer: r.clone() }),
                inflight_ms: g.inflight.map(ms),
            };
            (tick, g.policy_ok_at)
        };
        let heard = tick.heartbeat_age_ms.is_some_and(|a| a <= cfg.failsafe.heartbeat_timeout_ms);
        let (setpoint, change) = fs.decide(&tick);
        sh.metrics.set_mode(Some(fs.mode()));
        // Seconds; while nothing has arrived, the time since the bridge started.
        let age_s = |age_ms: Option<u64>| age_ms.unwrap_or_else(|| ms(started)) as f64 / 1e3;
        sh.metrics.set_ages(Ages {
            odometry: age_s(tick.odom.as_ref().map(|o| o.age_ms)),
            lidar: age_s(tick.lidar_age_ms),
            policy: age_s(policy_ok_at.map(ms)),
            heartbeat: age_s(tick.heartbeat_age_ms),
        });
        let engaged = heard && v.armed && mav::px4_main_mode(v.custom_mode) == mav::PX4_MAIN_OFFBOARD;
        let t_ms = started.elapsed().as_millis() as u32;
        let (msg, h) = match setpoint {
            Setpoint::Accel(a) => (mav::accel_setpoint(t_ms, target, enu_to_ned(a)), [a[0], a[1]]),
            Setpoint::HoldVelocity => (mav::velocity_hold(t_ms, target), [0.0; 2]),
        };
        if let Ok(mut g) = sh.inputs.lock() {
            g.cmd_prev = h;
        }
        let streamed = match link.send(&msg) {
            Ok(()) => {
                st.setpoints.fetch_add(1, Ordering::Relaxed);
                sh.metrics.setpoint_sent();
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
        if let Some(c) = &change {
            if matches!(c.from, Mode::Nominal) {
                st.engagements.fetch_add(1, Ordering::Relaxed);
                sh.metrics.engaged();
            }
            let detail = detail_of(&c.to);
            tracing::info!(from = ?c.from, to = ?c.to, "{detail}");
            if let Ok(mut t) = sh.transitions.lock() {
                t.push((now, c.clone()));
            }
            put(&out.status, &status_msg(cfg.agent_id, fs.mode(), engaged, detail));
            last_status = Instant::now();
        } else if last_status.elapsed() >= Duration::from_millis(500) {
            put(&out.status, &status_msg(cfg.agent_id, fs.mode(), engaged, detail_of(fs.mode())));
            last_status = Instant::now();
        }
        if let Setpoint::Accel(a) = setpoint {
            put(&out.accel, &accel_msg(a));
        }
        if last_map.elapsed() >= control {
            last_map = Instant::now();
            if let Ok(g) = sh.inputs.lock() {
                if let Some(img) = map_image(&g) {
                    put(&out.map, &img);
                }
                if let Some((flight, view)) = flight_and_scene(cfg, &g) {
                    put(&out.flight, &flight);
                    put(&out.scene, &view);
                }
                if let Some(tf) = lidar_transform(&g) {
                    put(&out.tf, &tf);
                }
            }
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    sh.metrics.set_mode(None);
}

/// The status `detail` of a mode.
fn detail_of(m: &Mode) -> String {
    match m {
        Mode::Nominal => "nominal: flying on policy commands".to_string(),
        Mode::Hover(Reason::StaleOdometry) => {
            format!("failsafe hover: {} (the autopilot holds zero velocity)", Reason::StaleOdometry)
        }
        Mode::Hover(r) => format!("failsafe hover: {r}"),
    }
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

/// The acceleration command sent (ENU, m/s^2).
fn accel_msg(a: [f32; 3]) -> AccelStamped {
    AccelStamped {
        header: Header::new(now_ns(), "world"),
        accel: Accel { linear: Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64), angular: Vector3::default() },
    }
}

/// The obstacle map as a 32FC1 image (rows = sectors, columns = age).
fn map_image(g: &Inputs) -> Option<Image> {
    let c = g.encoder.config();
    Image::from_mono_f32(Header::new(now_ns(), "horizontal"), c.sectors as u32, c.history as u32, g.encoder.map()).ok()
}

/// The flight state and the scene (drone, velocity, goal) from the newest odometry; `None`
/// before the first.
fn flight_and_scene(cfg: &BridgeConfig, g: &Inputs) -> Option<(FlightState, MarkerArray)> {
    let o = g.odom.as_ref()?;
    let h = Header::new(now_ns(), "world");
    let flight = scene::Flight {
        position: o.pos,
        velocity: [o.vel[0], o.vel[1]],
        accel_cmd: g.cmd_prev,
        nearest_return: g.encoder.config().nearest_return(g.encoder.map()),
        clearance: f32::NAN,
        goal: g.goal,
    }
    .state(h.clone(), cfg.agent_id);
    let mut markers = vec![Marker::delete_all(&h)];
    markers.extend(scene::drone(&h, o.pos, [o.vel[0], o.vel[1]], scene::DRONE_RADIUS));
    if let Some(goal) = g.goal {
        markers.push(scene::goal(&h, goal, cfg.altitude.altitude, scene::GOAL_RADIUS));
    }
    Some((flight, MarkerArray { markers }))
}

/// World -> the newest sub-scan's frame, from the newest odometry (the lidar taken at the body's
/// pose, as the encoder takes it); `None` before both.
fn lidar_transform(g: &Inputs) -> Option<TFMessage> {
    let (o, frame) = (g.odom.as_ref()?, g.lidar_frame.as_ref()?);
    let pose = Pose { position: scene::point(o.pos), orientation: o.att.cast::<f64>().into() };
    Some(TFMessage {
        transforms: vec![TransformStamped::from_pose(Header::new(now_ns(), "world"), frame.clone(), &pose)],
    })
}

fn put<T: serde::Serialize>(p: &Publisher<'_>, msg: &T) {
    match cdr::encode(msg) {
        Ok(b) => {
            if let Err(e) = p.put(b).wait() {
                tracing::debug!("publish on {}: {e}", p.key_expr());
            }
        }
        Err(e) => tracing::warn!("encode for {}: {e}", p.key_expr()),
    }
}
