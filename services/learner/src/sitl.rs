//! Software in the loop: a benchmark scenario flown through the whole flight stack. Virtual
//! drones (the simulator behind a MAVLink autopilot and ROS 2 sensor topics) are each flown by a
//! drone bridge, and the bridges ask one policy server, started here or reached at an endpoint.
//! Optionally the same policy is evaluated directly on the same seeds, so that what the flight
//! stack costs shows as a difference in success rate.
//!
//! Topology (all on loopback): the policy server's session listens on a ground port; the
//! virtual drones' session listens on a drone port and reaches the ground; the bridges' session
//! reaches both (Zenoh peers do not route for each other).

use crate::train::TrainError;
use dynav_bridge::bridge::{self, BridgeError};
use dynav_bridge::config::{BridgeConfig, ConfigError};
use dynav_bridge::failsafe::Mode;
use dynav_bridge::ros::RosLayout;
use dynav_eval::{evaluate, serve_model, EvalSet};
use dynav_policy::PolicyClient;
use dynav_proto::bus::{self, BusConfig, OpenError, TlsConfig};
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::env::EpisodeMetrics;
use dynav_sim::scenario::Scenario;
use dynav_sim::service::{aggregate, Aggregate};
use dynav_sim::virtual_drone::{self, VirtualDroneConfig};
use dynav_sim::SimError;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// Where the policy comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicySource {
    /// Serve this ONNX model from a policy server started here.
    Serve(PathBuf),
    /// Ask the policy `name` of the server at a Zenoh `endpoint` (e.g. across an impaired link).
    Remote {
        /// The server's endpoint, e.g. `tcp/127.0.0.1:7447`.
        endpoint: String,
        /// The policy name.
        name: String,
        /// The certificates for a `tls/` endpoint (mutual authentication; `None` for `tcp/`).
        tls: Option<TlsConfig>,
    },
}

/// What to fly.
#[derive(Debug, Clone)]
pub struct SitlConfig {
    /// The simulator (the drones' physics, lidar and encoder; the bridges take `a_max` and the
    /// encoder from it).
    pub sim: SimConfig,
    /// A benchmark scenario.
    pub scenario: Scenario,
    /// Episodes in all, shared out over the drones.
    pub episodes: usize,
    /// Virtual drones (each with its bridge) flying at once; at most `episodes`.
    pub drones: usize,
    /// Base of the seed set (the same seeds as `dynav eval --seed`).
    pub seed: u64,
    /// The policy.
    pub policy: PolicySource,
    /// The bridge config every bridge starts from (ids, keys, ports, goal and engagement are set
    /// per drone).
    pub bridge: BridgeConfig,
    /// Also evaluate the same policy directly on the same seeds.
    pub compare: bool,
}

/// What the flights did.
#[derive(Debug, Clone)]
pub struct SitlSummary {
    /// The policy name flown.
    pub policy: String,
    /// Every finished episode, with the drone that flew it.
    pub episodes: Vec<(u32, EpisodeMetrics)>,
    /// Their aggregate.
    pub through_bridge: Aggregate,
    /// The direct evaluation on the same seeds (with `compare`; `None` if stopped first).
    pub direct: Option<Direct>,
    /// Times a bridge's failsafe left Nominal, in all.
    pub failsafe_engagements: u64,
    /// Nominal-to-hover transitions by reason.
    pub hover_reasons: BTreeMap<String, u64>,
    /// Policy replies the bridges missed.
    pub policy_missed: u64,
    /// Times a virtual drone left OFFBOARD for lack of setpoints.
    pub offboard_losses: u64,
    /// Each drone's horizontal speed when it finished, m/s.
    pub final_speeds: Vec<f32>,
}

/// The same policy evaluated directly (no bridge, no MAVLink) on the same seeds.
#[derive(Debug, Clone)]
pub struct Direct {
    /// Their aggregate.
    pub summary: Aggregate,
    /// The episodes.
    pub episodes: Vec<EpisodeMetrics>,
}

/// Why a SITL run failed.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// The scenario is not a benchmark scenario.
    #[error("SITL flies a benchmark scenario (1..5), not {0}")]
    Scenario(Scenario),
    /// No free loopback port.
    #[error("no free loopback port for the SITL sessions")]
    Port(#[source] std::io::Error),
    /// A Zenoh session did not open.
    #[error("cannot open the {which} Zenoh session")]
    Bus {
        /// Which session.
        which: &'static str,
        /// Why.
        #[source]
        source: OpenError,
    },
    /// ONNX Runtime could not be loaded for the policy server.
    #[error("cannot load ONNX Runtime")]
    Runtime(#[source] dynav_policy::runtime::RuntimeError),
    /// The model to serve is unreadable or breaks the policy contract.
    #[error("the model {path}")]
    Model {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: dynav_policy::model::ModelError,
    },
    /// The policy server did not start, or the direct evaluation failed.
    #[error("the policy side failed")]
    Policy(#[source] TrainError),
    /// No client of the policy could be made (its name cannot form a key).
    #[error("cannot create a client of the policy")]
    Client(#[source] dynav_policy::ClientError),
    /// The base bridge config has a bad MAVLink section.
    #[error("the bridge config")]
    BridgeConfig(#[source] ConfigError),
    /// A bridge did not start.
    #[error("bridge {id} did not start")]
    Bridge {
        /// Its agent id.
        id: u32,
        /// Why.
        #[source]
        source: BridgeError,
    },
    /// A virtual drone failed.
    #[error("virtual drone {id} failed")]
    Drone {
        /// Its agent id.
        id: u32,
        /// Why.
        #[source]
        source: SimError,
    },
    /// A virtual drone's thread panicked.
    #[error("virtual drone {0} panicked")]
    Panicked(u32),
}

/// The ground session of a SITL run: the session the flight stack asks for the policy. [`run`]
/// opens one to serve a model; `dynav sitl --foxglove` opens one for its Foxglove forwarder to
/// subscribe on (the virtual drones' and the bridges' sessions reach it because it is their
/// policy endpoint), flies [`run`] with [`Ground::policy`], then [`Ground::close`]s it.
pub struct Ground {
    /// The session (listening on a free loopback port).
    pub session: zenoh::Session,
    server: Option<dynav_policy::server::Server>,
    endpoint: String,
    name: String,
}

impl std::fmt::Debug for Ground {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ground").field("serves", &self.server.is_some()).finish_non_exhaustive()
    }
}

impl Ground {
    /// Opens the ground session on a free loopback port. A model to serve is served on it; a
    /// remote server is reached through it as a Zenoh router, so that the bridges' queries pass
    /// on to the server.
    ///
    /// # Errors
    /// [`SitlError`] if no port is free, the session does not open or the model cannot be served.
    pub async fn open(policy: &PolicySource) -> Result<Ground, SitlError> {
        let port = bus::free_loopback_port().map_err(SitlError::Port)?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        match policy {
            PolicySource::Serve(model) => {
                let bus_error = |source| SitlError::Bus { which: "policy server", source };
                let name = model_name(model)?;
                let session = bus::open(&BusConfig::peer(vec![endpoint.clone()], vec![])).await.map_err(bus_error)?;
                let server = serve_model(&session, &name, model).await.map_err(|e| SitlError::Policy(e.into()))?;
                Ok(Ground { session, server: Some(server), endpoint, name })
            }
            PolicySource::Remote { endpoint: remote, name, tls } => {
                let bus_error = |source| SitlError::Bus { which: "ground router", source };
                let bus_cfg =
                    BusConfig { tls: tls.clone(), ..BusConfig::peer(vec![endpoint.clone()], vec![remote.clone()]) };
                let mut config = bus::zenoh_config(&bus_cfg).map_err(bus_error)?;
                config
                    .insert_json5("mode", "\"router\"")
                    .map_err(|source| bus_error(OpenError::Insert { key: "mode", value: "router".into(), source }))?;
                let session = zenoh::open(config).await.map_err(|e| bus_error(OpenError::Open(e)))?;
                Ok(Ground { session, server: None, endpoint, name: name.clone() })
            }
        }
    }

    /// The policy source the flight stack then uses: this session's endpoint and the policy name.
    pub fn policy(&self) -> PolicySource {
        PolicySource::Remote { endpoint: self.endpoint.clone(), name: self.name.clone(), tls: None }
    }

    /// Stops the policy server it carries and closes the session.
    pub async fn close(self) {
        if let Some(s) = self.server {
            s.shutdown().await;
        }
        let _ = self.session.close().await;
    }
}

/// Flies `cfg` until every drone has flown its episodes or `stop` is set (the drones then finish
/// at once; the summary holds what finished).
///
/// # Errors
/// [`SitlError`] naming the part that failed.
pub async fn run(cfg: &SitlConfig, stop: &Stop) -> Result<SitlSummary, SitlError> {
    let Scenario::Benchmark(_) = cfg.scenario else { return Err(SitlError::Scenario(cfg.scenario)) };
    let drones = cfg.drones.clamp(1, cfg.episodes.max(1));
    let port = || bus::free_loopback_port().map_err(SitlError::Port);
    let open = |which: &'static str, b: BusConfig| async move {
        bus::open(&b).await.map_err(|source| SitlError::Bus { which, source })
    };
    let (ground, policy, policy_ep, tls) = match &cfg.policy {
        PolicySource::Remote { endpoint, name, tls } => (None, name.clone(), endpoint.clone(), tls.clone()),
        PolicySource::Serve(_) => {
            let g = Ground::open(&cfg.policy).await?;
            let (name, endpoint) = (g.name.clone(), g.endpoint.clone());
            (Some(g), name, endpoint, None)
        }
    };
    let drone_ep = format!("tcp/127.0.0.1:{}", port()?);
    // The certificates, where the policy endpoint is TLS, apply to that link only: the two
    // sessions reach each other over loopback TCP.
    let with_tls = |b: BusConfig| BusConfig { tls: tls.clone(), ..b };
    let drone_session =
        open("virtual drones'", with_tls(BusConfig::peer(vec![drone_ep.clone()], vec![policy_ep.clone()]))).await?;
    let bridge_session = open("bridges'", with_tls(BusConfig::peer(vec![], vec![policy_ep.clone(), drone_ep]))).await?;
    let mut bridges = Vec::new();
    let mut handles = Vec::new();
    for k in 0..drones {
        let id = k as u32;
        let quota = cfg.episodes / drones + usize::from(k < cfg.episodes % drones);
        let (bport, vport) = (udp_port()?, udp_port()?);
        let bc = bridge_config(cfg, &policy, id, bport, vport);
        let signing = bc.mavlink.link().map_err(SitlError::BridgeConfig)?.signing;
        bridges.push(bridge::start(&bridge_session, bc).await.map_err(|source| SitlError::Bridge { id, source })?);
        let mut vc = VirtualDroneConfig::new(cfg.sim.clone());
        vc.scenario = cfg.scenario;
        vc.seed = cfg.seed;
        vc.episodes = Some(quota as u64);
        vc.agent_id = id;
        vc.points_key = format!("uav{k}/livox/lidar");
        vc.odom_key = format!("uav{k}/Odometry");
        vc.mavlink_listen = format!("127.0.0.1:{vport}");
        vc.mavlink_peer = std::net::SocketAddr::from(([127, 0, 0, 1], bport));
        vc.mavlink_signing = signing;
        let (session, stop) = (drone_session.clone(), stop.clone());
        handles.push(std::thread::spawn(move || virtual_drone::run(&session, &vc, &stop)));
    }
    let mut summary = SitlSummary {
        policy: policy.clone(),
        episodes: Vec::new(),
        through_bridge: aggregate(std::iter::empty()),
        direct: None,
        failsafe_engagements: 0,
        hover_reasons: BTreeMap::new(),
        policy_missed: 0,
        offboard_losses: 0,
        final_speeds: Vec::new(),
    };
    let mut failure = None;
    for (k, h) in handles.into_iter().enumerate() {
        let id = k as u32;
        let joined = tokio::task::spawn_blocking(move || h.join()).await;
        match joined {
            Ok(Ok(Ok(s))) => {
                summary.offboard_losses += s.offboard_losses;
                summary.final_speeds.push(s.final_speed);
                summary.episodes.extend(s.episodes.into_iter().map(|m| (id, m)));
            }
            Ok(Ok(Err(source))) => failure = failure.or(Some(SitlError::Drone { id, source })),
            Ok(Err(_)) | Err(_) => failure = failure.or(Some(SitlError::Panicked(id))),
        }
    }
    for b in bridges {
        for (_, t) in b.transitions() {
            if let (Mode::Nominal, Mode::Hover(r)) = (&t.from, &t.to) {
                *summary.hover_reasons.entry(r.to_string()).or_default() += 1;
            }
        }
        summary.failsafe_engagements += b.stats().engagements.load(Ordering::Relaxed);
        summary.policy_missed += b.stats().policy_missed.load(Ordering::Relaxed);
        b.shutdown().await;
    }
    summary.through_bridge = aggregate(summary.episodes.iter().map(|(_, m)| m));
    if cfg.compare && failure.is_none() && !stop.is_stopped() {
        summary.direct = direct(cfg, &bridge_session, &policy, drones, stop).await?;
    }
    let _ = bridge_session.close().await;
    let _ = drone_session.close().await;
    if let Some(g) = ground {
        g.close().await;
    }
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

fn udp_port() -> Result<u16, SitlError> {
    bus::free_loopback_udp_port().map_err(SitlError::Port)
}

/// The policy name a model file declares.
fn model_name(model: &std::path::Path) -> Result<String, SitlError> {
    dynav_policy::runtime::environment(None).map_err(SitlError::Runtime)?;
    let m = dynav_policy::model::PolicyModel::from_file(model, &Default::default())
        .map_err(|source| SitlError::Model { path: model.display().to_string(), source })?;
    Ok(m.meta().name.clone())
}

/// Drone `id`'s bridge: the base config with its own agent id, ROS 2 namespace and MAVLink ports,
/// and the sim config's `a_max`, encoder and speed governor;
/// no goal of its own (the virtual drone publishes each episode's); it engages by itself once
/// every input is fresh, because a virtual drone has no operator.
fn bridge_config(cfg: &SitlConfig, policy: &str, id: u32, bport: u16, vport: u16) -> BridgeConfig {
    let mut bc = cfg.bridge.clone();
    bc.agent_id = id;
    bc.policy = policy.to_string();
    bc.goal = None;
    bc.ros.layout = RosLayout::Ros2dds { namespace: format!("uav{id}") };
    bc.mavlink.listen = format!("127.0.0.1:{bport}");
    bc.mavlink.peer = format!("127.0.0.1:{vport}");
    bc.offboard.auto_engage = true;
    bc.a_max = cfg.sim.drone.a_max;
    bc.encoder = cfg.sim.encoder.clone();
    // One decision per sub-scan, at the rate the virtual drones scan (the map's column period).
    bc.control_hz = cfg.sim.timing.control_hz;
    // The bridge governs the policy's command as the simulator's step does in direct evaluation.
    bc.speed_limit = cfg.sim.drone.speed_limit;
    bc
}

/// The same policy evaluated directly (no bridge, no MAVLink) on the same seeds.
async fn direct(
    cfg: &SitlConfig,
    session: &zenoh::Session,
    policy: &str,
    envs: usize,
    stop: &Stop,
) -> Result<Option<Direct>, SitlError> {
    let client = PolicyClient::new(session, policy, Duration::from_secs(5)).map_err(SitlError::Client)?;
    let (h, sim) = (tokio::runtime::Handle::current(), Arc::new(cfg.sim.clone()));
    let set = EvalSet::new(sim, cfg.scenario, cfg.episodes, envs, cfg.seed);
    let stop = stop.clone();
    let r = tokio::task::spawn_blocking(move || evaluate(&client, &h, &set, &stop, None))
        .await
        .map_err(|_| SitlError::Panicked(u32::MAX))?
        .map_err(|e| SitlError::Policy(e.into()))?;
    Ok(r.map(|e| Direct { summary: e.result.summary, episodes: e.episodes }))
}
