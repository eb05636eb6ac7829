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
//!
//! Each job is a submodule: `sensors` (the three subscribers), `policy_loop`, `setpoint` (the
//! setpoint loop and the publishers it writes) and `autopilot` (the MAVLink link and its receive
//! thread); [`metrics`] holds what `dynav bridge --metrics` exposes (failsafe state, link ages,
//! setpoints) and the health (not in failsafe). They share one `Shared` state behind an `Arc`; this module holds it, the public API
//! and [`start`], which builds the state and starts each job.

mod autopilot;
pub mod metrics;
mod policy_loop;
mod sensors;
mod setpoint;

use crate::config::BridgeConfig;
use crate::failsafe::{Reason, Transition};
use dynav_proto::bus::ZenohError;
use dynav_proto::encoder::ObstacleEncoder;
use dynav_proto::keys;
use dynav_proto::mav::{self, Link};
use dynav_proto::stop::Stop;
use nalgebra::UnitQuaternion;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub use metrics::BridgeMetrics;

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

/// What a bridge did: its counters when it stopped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeSummary {
    /// Setpoints sent.
    pub setpoints: u64,
    /// Policy answers received in time.
    pub policy_ok: u64,
    /// Policy answers missed.
    pub policy_missed: u64,
    /// Failsafe engagements.
    pub engagements: u64,
    /// Lidar sub-scans encoded.
    pub scans: u64,
    /// Goals refused.
    pub goals_refused: u64,
    /// Autopilot heartbeats believed.
    pub heartbeats: u64,
    /// OFFBOARD + arm requests sent.
    pub engage_requests: u64,
}

impl BridgeStats {
    /// The counters now.
    pub fn summary(&self) -> BridgeSummary {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        BridgeSummary {
            setpoints: get(&self.setpoints),
            policy_ok: get(&self.policy_ok),
            policy_missed: get(&self.policy_missed),
            engagements: get(&self.engagements),
            scans: get(&self.scans),
            goals_refused: get(&self.goals_refused),
            heartbeats: get(&self.heartbeats),
            engage_requests: get(&self.engage_requests),
        }
    }
}

/// The service convention (`run(config, stop) -> Result<Summary>`): starts the bridge on
/// `session` recording into `metrics`, calls `started` once it runs, flies until `stop`, shuts
/// down and returns what it did. [`start`] and [`Bridge::shutdown`] remain for callers that run
/// several bridges (SITL).
///
/// # Errors
/// As [`start`].
pub async fn run(
    session: &zenoh::Session,
    cfg: BridgeConfig,
    metrics: BridgeMetrics,
    stop: &Stop,
    started: impl FnOnce(&Bridge),
) -> Result<BridgeSummary, BridgeError> {
    let b = start_with_metrics(session, cfg, metrics).await?;
    started(&b);
    stop.wait_async().await;
    let summary = b.stats().summary();
    b.shutdown().await;
    Ok(summary)
}

/// A running bridge.
#[derive(Debug)]
pub struct Bridge {
    shared: Arc<Shared>,
    link: Arc<Link>,
    threads: Vec<std::thread::JoinHandle<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Bridge {
    /// Counters.
    pub fn stats(&self) -> &Arc<BridgeStats> {
        &self.shared.stats
    }

    /// The MAVLink link (its counters of dropped datagrams and frames).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Every mode transition so far.
    pub fn transitions(&self) -> Vec<(Instant, Transition)> {
        self.shared.transitions.lock().map(|t| t.clone()).unwrap_or_default()
    }

    /// Stops the loops and waits for them.
    pub async fn shutdown(mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for t in self.tasks.drain(..) {
            let _ = t.await;
        }
        for t in self.threads.drain(..) {
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
    }
}

/// The newest odometry as the sensors decoded it.
#[derive(Debug, Clone, Copy)]
struct OdomState {
    at: Instant,
    pos: [f32; 3],
    vel: [f32; 3],
    att: UnitQuaternion<f32>,
}

/// What the sensors write and the policy and setpoint loops read, under one lock (so a sub-scan
/// is encoded with the odometry it was read with, and a query sees one consistent state).
#[derive(Debug)]
struct Inputs {
    odom: Option<OdomState>,
    lidar_at: Option<Instant>,
    /// The frame of the newest sub-scan (what the `tf` transform places in the world).
    lidar_frame: Option<String>,
    encoder: ObstacleEncoder,
    goal: Option<[f32; 2]>,
    /// The newest finished policy query: when it was asked, and its answer (m/s^2, W).
    policy: Option<(Instant, Result<[f32; 2], Reason>)>,
    /// A query in flight since.
    inflight: Option<Instant>,
    /// When the newest reply within its deadline arrived.
    policy_ok_at: Option<Instant>,
    /// The horizontal command last sent (the state's `a_prev`).
    cmd_prev: [f32; 2],
    /// The sub-scans' period against the map's column period the policy reads.
    column_clock: sensors::ColumnClock,
}

/// The autopilot as its heartbeats describe it.
#[derive(Debug, Clone, Copy, Default)]
struct Vehicle {
    armed: bool,
    custom_mode: u32,
    heard_at: Option<Instant>,
}

/// The state the bridge's jobs share, each part behind its own lock.
#[derive(Debug)]
struct Shared {
    /// Sensors, goal and the policy's answer.
    inputs: Mutex<Inputs>,
    /// Written by the MAVLink receive thread, read by the setpoint loop.
    vehicle: Mutex<Vehicle>,
    /// Every mode transition so far (the setpoint loop records them).
    transitions: Mutex<Vec<(Instant, Transition)>>,
    /// Counters.
    stats: Arc<BridgeStats>,
    /// The Prometheus metrics.
    metrics: BridgeMetrics,
    /// A decision per lidar sub-scan (the paper's control rate is the sub-scan rate); the policy
    /// loop also wakes on its own period, so a silent lidar still reaches the failsafe.
    scan_ready: tokio::sync::Notify,
    /// Set by [`Bridge::shutdown`]; every loop ends on it.
    stop: AtomicBool,
}

impl Shared {
    /// The state before any input: no odometry, lidar or policy reply; the configured goal.
    fn new(cfg: &BridgeConfig, metrics: BridgeMetrics) -> Result<Arc<Self>, BridgeError> {
        let encoder = ObstacleEncoder::new(cfg.encoder.clone()).map_err(BridgeError::Encoder)?;
        Ok(Arc::new(Self {
            inputs: Mutex::new(Inputs {
                odom: None,
                lidar_at: None,
                lidar_frame: None,
                encoder,
                goal: cfg.goal,
                policy: None,
                inflight: None,
                policy_ok_at: None,
                cmd_prev: [0.0; 2],
                column_clock: sensors::ColumnClock::new(1.0 / cfg.control_hz),
            }),
            vehicle: Mutex::new(Vehicle::default()),
            transitions: Mutex::new(Vec::new()),
            stats: Arc::new(BridgeStats::default()),
            metrics,
            scan_ready: tokio::sync::Notify::new(),
            stop: AtomicBool::new(false),
        }))
    }
}

/// Starts the bridge on `session`: subscribes to the sensors, opens the MAVLink link, checks
/// the served policy's observation spec against the encoder, and starts the loops.
///
/// # Errors
/// [`BridgeError`] if the config is bad, the key or the socket cannot be opened, or the policy's
/// observation spec differs from the bridge's encoder.
pub async fn start(session: &zenoh::Session, cfg: BridgeConfig) -> Result<Bridge, BridgeError> {
    start_with_metrics(session, cfg, BridgeMetrics::default()).await
}

/// [`start`], recording the bridge's metrics and health into `metrics`.
///
/// # Errors
/// As [`start`].
pub async fn start_with_metrics(
    session: &zenoh::Session,
    cfg: BridgeConfig,
    metrics: BridgeMetrics,
) -> Result<Bridge, BridgeError> {
    cfg.validate()?;
    let client = policy_loop::connect(session, &cfg).await?;
    let shared = Shared::new(&cfg, metrics)?;
    let subs = sensors::subscribe(session, &cfg, &shared).await?;
    let outputs = setpoint::Outputs::declare(session, cfg.agent_id)?;
    let link = autopilot::open_link(&cfg)?;
    let receive = autopilot::spawn_receive(&link, &shared)?;
    let policy = policy_loop::spawn(client, &cfg, &shared);
    let setpoints = match setpoint::spawn(cfg, &shared, &link, outputs) {
        Ok(t) => t,
        Err(e) => {
            // Nothing may keep running for a bridge that did not start.
            shared.stop.store(true, Ordering::Relaxed);
            policy.abort();
            return Err(e);
        }
    };
    Ok(Bridge { shared, link, threads: vec![receive, setpoints], tasks: vec![policy], _subs: subs })
}
