//! `dynav sim`: K simulated agents as a Zenoh service (DESIGN §1, §8).
//!
//! Every decision (20 Hz of simulated time) each agent publishes its lidar sub-scan
//! (`dynav/agent/{id}/points`, PointCloud2 in the body frame), odometry (`odom`, nav_msgs/Odometry
//! in `world`, with the twist in `world` as Fast-LIO publishes it), the obstacle map (`obs_map`,
//! sensor_msgs/Image 32FC1) and the acceleration it applied (`accel_cmd`); the goal (`goal`) at
//! each episode start; and its `status` (dynav_msgs/AgentStatus) at each episode start and end
//! and at 1 Hz in between. Actions come from the `act` queryable of the policy named in the
//! config, one batched request for all agents per decision, or from the built-in
//! [`GoalSeeker`] when none is named. A policy that does not answer in time makes the agents
//! brake (the command opposes the velocity) for that decision, and the summary counts it.
//!
//! Its Prometheus metrics and health (stepping) are in [`metrics`] ([`ServiceConfig::metrics`]).

pub mod metrics;

use crate::config::SimConfig;
use crate::controller::GoalSeeker;
use crate::env::{EpisodeMetrics, Outcome, COMMAND_LEN, STATE_LEN};
use crate::impact::DynamicHits;
use crate::scenario::Scenario;
use crate::vec_env::VecEnv;
use crate::world::Surface;
use crate::SimError;
use dynav_policy::PolicyClient;
use dynav_proto::bus::{BusConfig, ZenohContext};
use dynav_proto::cdr;
use dynav_proto::keys;
use dynav_proto::msg::dynav_msgs::{ActRequest, AgentStatus};
use dynav_proto::msg::geometry_msgs::{
    Accel, AccelStamped, Point, PointStamped, Pose, TransformStamped, Twist, Vector3 as RosVector3,
};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::{Image, PointCloud2};
use dynav_proto::msg::std_msgs::Header;
use dynav_proto::msg::tf2_msgs::TFMessage;
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use metrics::SimMetrics;

/// Frame of odometry and goals.
pub const WORLD_FRAME: &str = "world";

/// Everything `dynav sim` needs.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Simulator configuration.
    pub sim: SimConfig,
    /// Scenario every agent flies.
    pub scenario: Scenario,
    /// Number of agents.
    pub agents: u32,
    /// Base seed.
    pub seed: u64,
    /// Policy to ask for actions (`dynav/policy/{name}/act`); `None` = the goal seeker.
    pub policy: Option<String>,
    /// Stop after this many finished episodes (all agents together).
    pub episodes: Option<u64>,
    /// Real-time factor (1 = wall clock, 0 = as fast as possible).
    pub rate: f64,
    /// How to join the bus.
    pub bus: BusConfig,
    /// Deadline of one policy query.
    pub policy_timeout: Duration,
    /// Where the service records its metrics and health (register it to expose them; the default
    /// is registered nowhere).
    pub metrics: SimMetrics,
}

impl ServiceConfig {
    /// Defaults: scenario 1, 4 agents, goal seeker, loopback peer, real time.
    pub fn new(sim: SimConfig) -> Self {
        Self {
            sim,
            scenario: Scenario::Benchmark(1),
            agents: 4,
            seed: 0,
            policy: None,
            episodes: None,
            rate: 1.0,
            bus: BusConfig::default(),
            policy_timeout: Duration::from_millis(500),
            metrics: SimMetrics::default(),
        }
    }
}

/// The service's stop request (dynav's one stop type, from `dynav-proto`), shared with signal
/// handlers: [`run`] finishes at the next decision step after [`Stop::stop`].
pub use dynav_proto::stop::Stop;

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// Finished episodes: (agent id, metrics).
    pub episodes: Vec<(u32, EpisodeMetrics)>,
    /// Decisions taken (per agent).
    pub decisions: u64,
    /// Decisions whose policy query failed or timed out.
    pub policy_failures: u64,
    /// Messages published.
    pub published: u64,
    /// Wall time, seconds.
    pub wall_s: f64,
}

/// Aggregates of a set of episodes, as in Table III.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Aggregate {
    /// Episodes.
    pub episodes: usize,
    /// Fraction that succeeded.
    pub success_rate: f64,
    /// Fraction that collided.
    pub collision_rate: f64,
    /// Fraction that hit a static obstacle.
    pub static_collision_rate: f64,
    /// Fraction that hit a dynamic obstacle.
    pub dynamic_collision_rate: f64,
    /// Fraction that hit an arena wall.
    pub wall_collision_rate: f64,
    /// Fraction that ran out of time.
    pub timeout_rate: f64,
    /// Fraction that ran out of time after coming within the goal's reach radius (reached it,
    /// never held it).
    pub timeout_after_reaching_rate: f64,
    /// Fraction that collided after coming within the goal's reach radius.
    pub collision_after_reaching_rate: f64,
    /// Mean horizontal speed at the first entry into the goal's reach radius, m/s, over the
    /// successful episodes that entered it (`None` without any: no success, or a scenario with no
    /// goal to reach, such as the ball-dodge trials).
    pub reach_speed_success: Option<f64>,
    /// Mean seconds from the first entry into the reach radius to success, over the same
    /// episodes (`hold_s` less one physics step for a drone that stops at once; more for one
    /// that loiters or leaves the radius and comes back).
    pub reach_to_success_s: Option<f64>,
    /// Mean arrival speed over the episodes that collided after reaching the goal (`None`
    /// without any).
    pub reach_speed_collided: Option<f64>,
    /// Mean seconds from the first entry into the reach radius to the hit, over the same
    /// episodes.
    pub reach_to_collision_s: Option<f64>,
    /// Mean average speed over successful episodes, m/s.
    pub average_speed: f64,
    /// Mean `R_l` over successful episodes.
    pub path_ratio: f64,
    /// Mean flight time of successful episodes, s.
    pub time_s: f64,
    /// The geometry of the dynamic hits: who closed the gap and from where.
    pub dynamic_hits: DynamicHits,
}

/// Aggregates episodes (speed, `R_l` and time over the successful ones, as the paper does).
pub fn aggregate<'a>(episodes: impl IntoIterator<Item = &'a EpisodeMetrics>) -> Aggregate {
    let (mut n, mut ok, mut col, mut v, mut r, mut t) = (0usize, 0usize, 0usize, 0.0, 0.0, 0.0);
    let (mut hits, mut timeouts, mut reached_timeouts, mut reached_collisions) = ([0usize; 3], 0usize, 0usize, 0usize);
    let mut impacts = Vec::new();
    // Sums over the successes, and over the collisions after reaching: arrival speed, and
    // (collisions) time from arrival to the hit.
    let (mut ok_reach_v, mut ok_reach_t, mut ok_reached) = (0.0, 0.0, 0usize);
    let (mut col_reach_v, mut col_reach_t) = (0.0, 0.0);
    for m in episodes {
        n += 1;
        match m.outcome {
            Outcome::Success => {
                ok += 1;
                if let Some(r) = m.first_reach {
                    ok_reach_v += r.speed as f64;
                    ok_reach_t += r.until_end_s as f64;
                    ok_reached += 1;
                }
                v += m.average_speed as f64;
                r += m.path_ratio as f64;
                t += m.time_s as f64;
            }
            Outcome::Collision => {
                col += 1;
                if let Some(r) = m.first_reach {
                    reached_collisions += 1;
                    col_reach_v += r.speed as f64;
                    col_reach_t += r.until_end_s as f64;
                }
                match m.hit {
                    Some(Surface::Static) => hits[0] += 1,
                    Some(Surface::Dynamic) => {
                        hits[1] += 1;
                        impacts.extend(m.impact);
                    }
                    Some(Surface::Wall) => hits[2] += 1,
                    None => {}
                }
            }
            Outcome::Timeout => {
                timeouts += 1;
                reached_timeouts += usize::from(m.reached_goal());
            }
        }
    }
    let okf = ok.max(1) as f64;
    let mean = |sum: f64, count: usize| (count > 0).then(|| sum / count as f64);
    let rate = |k: usize| k as f64 / n.max(1) as f64;
    let dynamic_hits = DynamicHits::of(impacts.iter());
    Aggregate {
        episodes: n,
        success_rate: rate(ok),
        collision_rate: rate(col),
        static_collision_rate: rate(hits[0]),
        dynamic_collision_rate: rate(hits[1]),
        wall_collision_rate: rate(hits[2]),
        timeout_rate: rate(timeouts),
        timeout_after_reaching_rate: rate(reached_timeouts),
        collision_after_reaching_rate: rate(reached_collisions),
        reach_speed_success: mean(ok_reach_v, ok_reached),
        reach_to_success_s: mean(ok_reach_t, ok_reached),
        reach_speed_collided: mean(col_reach_v, reached_collisions),
        reach_to_collision_s: mean(col_reach_t, reached_collisions),
        average_speed: v / okf,
        path_ratio: r / okf,
        time_s: t / okf,
        dynamic_hits,
    }
}

/// Formats episode rows and their aggregate.
pub fn format_episodes(episodes: &[(u32, EpisodeMetrics)]) -> String {
    let mut s = String::from("agent  scenario  seed                  outcome    steps  time_s  path_m  speed_m/s  R_l    min_clear_m  return\n");
    for (id, m) in episodes {
        s.push_str(&format!(
            "{:<5}  {:<8}  {:<20}  {:<9}  {:>5}  {:>6.2}  {:>6.2}  {:>9.2}  {:>5.2}  {:>11.2}  {:>7.2}\n",
            id,
            m.scenario.to_string(),
            m.seed,
            m.outcome.as_str(),
            m.steps,
            m.time_s,
            m.path_length,
            m.average_speed,
            m.path_ratio,
            m.min_clearance,
            m.episode_return
        ));
    }
    let a = aggregate(episodes.iter().map(|(_, m)| m));
    s.push_str(&format!(
        "episodes {}  success {:.1}%  collision {:.1}%  (successful: mean speed {:.2} m/s, mean R_l {:.2}, mean time {:.2} s)\n",
        a.episodes,
        a.success_rate * 100.0,
        a.collision_rate * 100.0,
        a.average_speed,
        a.path_ratio,
        a.time_s
    ));
    s
}

impl Summary {
    /// A table for the terminal.
    pub fn format_table(&self) -> String {
        let mut s = format_episodes(&self.episodes);
        s.push_str(&format!(
            "decisions {} per agent, {} messages published, {} policy failures, {:.2} s wall\n",
            self.decisions, self.published, self.policy_failures, self.wall_s
        ));
        s
    }
}

/// Opens a Zenoh session with dynav's bus settings.
pub async fn open_session(bus: &BusConfig) -> Result<zenoh::Session, SimError> {
    Ok(dynav_proto::bus::open(bus).await?)
}

struct AgentKeys {
    points: zenoh::pubsub::Publisher<'static>,
    odom: zenoh::pubsub::Publisher<'static>,
    obs_map: zenoh::pubsub::Publisher<'static>,
    accel: zenoh::pubsub::Publisher<'static>,
    goal: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    scene: zenoh::pubsub::Publisher<'static>,
    flight: zenoh::pubsub::Publisher<'static>,
    tf: zenoh::pubsub::Publisher<'static>,
}

async fn publisher(
    session: &zenoh::Session,
    key: Result<String, dynav_proto::keys::KeyError>,
    command: bool,
) -> Result<zenoh::pubsub::Publisher<'static>, SimError> {
    use zenoh::qos::{CongestionControl, Priority};
    let key = key?;
    let b = session.declare_publisher(key.clone());
    let b = if command {
        b.congestion_control(CongestionControl::Block).priority(Priority::InteractiveHigh).express(true)
    } else {
        b.congestion_control(CongestionControl::Drop).priority(Priority::DataHigh)
    };
    Ok(b.await.zenoh(|| format!("declare a publisher on {key}"))?)
}

async fn put<T: serde::Serialize>(p: &zenoh::pubsub::Publisher<'static>, msg: &T) -> Result<(), SimError> {
    let bytes = cdr::encode(msg)?;
    Ok(p.put(bytes).await.zenoh(|| format!("publish on {}", p.key_expr()))?)
}

fn status_of(
    id: u32,
    episode: u32,
    stamp: u64,
    scenario: Scenario,
    event: u8,
    m: Option<&EpisodeMetrics>,
) -> AgentStatus {
    let mut s = AgentStatus {
        header: Header::new(stamp, WORLD_FRAME),
        agent_id: id,
        episode,
        event,
        mode: AgentStatus::MODE_NOMINAL,
        scenario: scenario.to_string(),
        ..Default::default()
    };
    if let Some(m) = m {
        s.seed = m.seed;
        s.steps = m.steps;
        s.episode_time = m.time_s;
        s.path_length = m.path_length;
        s.average_speed = m.average_speed;
        s.path_ratio = m.path_ratio;
        s.min_clearance = m.min_clearance;
        s.episode_return = m.episode_return;
        s.detail = m.outcome.as_str().to_string();
    }
    s
}

/// Asks the policy for one action per agent (m/s^2); the error says why it failed.
async fn ask_policy(client: &PolicyClient, batch: &crate::vec_env::Batch, stamp: u64) -> Result<Vec<[f32; 2]>, String> {
    let n = batch.rewards.len();
    let map_len = batch.maps.len() / n;
    let mut req = ActRequest::new(Header::new(stamp, WORLD_FRAME), client.name(), ActRequest::MODE_DETERMINISTIC, 0);
    for i in 0..n {
        let s = &batch.states[i * STATE_LEN..(i + 1) * STATE_LEN];
        let c = &batch.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN];
        req.push(i as u32, &batch.maps[i * map_len..(i + 1) * map_len], [s[0], s[1], s[2], s[3]], [c[0], c[1]])
            .map_err(|e| e.to_string())?;
    }
    let rep = client.act(&req).await.map_err(|e| e.to_string())?;
    Ok((0..n).filter_map(|i| rep.accel_of(i)).collect())
}

/// Runs the service until `stop` or the episode budget. Returns what happened.
pub async fn run(cfg: ServiceConfig, stop: Stop) -> Result<Summary, SimError> {
    let metrics = cfg.metrics.clone();
    let session = open_session(&cfg.bus).await?;
    metrics.session().set_open(true);
    let summary = run_on(&session, cfg, stop).await;
    let _ = session.close().await;
    metrics.session().set_open(false);
    summary
}

/// Runs the service on an open session.
pub async fn run_on(session: &zenoh::Session, cfg: ServiceConfig, stop: Stop) -> Result<Summary, SimError> {
    let metrics = cfg.metrics.clone();
    let summary = serve(session, cfg, stop).await;
    metrics.ended(summary.is_ok());
    summary
}

/// The longest wall time between two steps of a healthy run: 5 s, plus the policy deadline (a
/// decision waits for it), plus one decision period at `rate`.
fn stall_limit(cfg: &ServiceConfig) -> Duration {
    let period = if cfg.rate > 0.0 { 1.0 / (cfg.sim.timing.control_hz as f64 * cfg.rate) } else { 0.0 };
    let period = if period.is_finite() { period.min(3600.0) } else { 0.0 };
    Duration::from_secs(5) + cfg.policy_timeout + Duration::from_secs_f64(period)
}

async fn serve(session: &zenoh::Session, cfg: ServiceConfig, stop: Stop) -> Result<Summary, SimError> {
    if cfg.agents == 0 {
        return Err(SimError::Config("agents must be at least 1".into()));
    }
    let sim = Arc::new(cfg.sim.clone());
    let n = cfg.agents as usize;
    let threads = n.min(std::thread::available_parallelism().map(|p| p.get()).unwrap_or(1));
    let mut venv = VecEnv::new(sim.clone(), cfg.scenario, n, cfg.seed, threads)?;
    let mut pubs = Vec::with_capacity(n);
    for id in 0..cfg.agents {
        pubs.push(AgentKeys {
            points: publisher(session, keys::agent_points(id), false).await?,
            odom: publisher(session, keys::agent_odom(id), false).await?,
            obs_map: publisher(session, keys::agent_obs_map(id), false).await?,
            accel: publisher(session, keys::agent_accel_cmd(id), true).await?,
            goal: publisher(session, keys::agent_goal(id), true).await?,
            status: publisher(session, keys::agent_status(id), true).await?,
            scene: publisher(session, keys::agent_scene(id), false).await?,
            flight: publisher(session, keys::agent_flight(id), false).await?,
            tf: publisher(session, keys::agent_tf(id), false).await?,
        });
    }
    let client = match &cfg.policy {
        Some(p) => Some(
            PolicyClient::new(session, p, cfg.policy_timeout)
                .map_err(|e| SimError::Policy { name: p.clone(), source: Box::new(e) })?,
        ),
        None => None,
    };
    tracing::info!(
        agents = n,
        scenario = %cfg.scenario,
        pilot = cfg.policy.as_deref().unwrap_or("goal-seeker"),
        "dynav sim running"
    );
    let ctl = GoalSeeker::default();
    let a_max = sim.drone.a_max;
    let dt_ns = (1e9 / sim.timing.control_hz as f64).round() as u64;
    let mut summary = Summary::default();
    let mut episode = vec![0u32; n];
    let mut stamp: u64 = 0;
    let started = Instant::now();
    let status_every = sim.timing.control_hz.round().max(1.0) as u64;
    let metrics = &cfg.metrics;
    metrics.running(n, stall_limit(&cfg));

    // Announce the first episode of every agent.
    for (i, p) in pubs.iter().enumerate() {
        publish_start(p, &venv, i, 0, stamp, cfg.scenario, &mut summary).await?;
    }
    while !stop.is_stopped() && cfg.episodes.is_none_or(|max| (summary.episodes.len() as u64) < max) {
        let actions: Vec<[f32; 2]> = match &client {
            Some(client) => match ask_policy(client, venv.batch(), stamp).await {
                Ok(acc) => acc.iter().map(|a| [a[0] / a_max, a[1] / a_max]).collect(),
                Err(e) => {
                    summary.policy_failures += 1;
                    metrics.policy_failure();
                    tracing::warn!("policy query failed, braking this decision: {e}");
                    let b = venv.batch();
                    (0..n).map(|i| [-b.states[i * STATE_LEN] / a_max, -b.states[i * STATE_LEN + 1] / a_max]).collect()
                }
            },
            None => {
                let b = venv.batch();
                (0..n)
                    .map(|i| {
                        ctl.act(
                            &b.states[i * STATE_LEN..(i + 1) * STATE_LEN],
                            &b.commands[i * COMMAND_LEN..(i + 1) * COMMAND_LEN],
                            a_max,
                        )
                    })
                    .collect()
            }
        };
        let finished = venv.step(&actions)?.finished.clone();
        stamp += dt_ns;
        summary.decisions += 1;
        metrics.stepped(n);
        for (i, m) in finished {
            metrics.episode(m.outcome);
            let event = match m.outcome {
                Outcome::Success => AgentStatus::EVENT_SUCCESS,
                Outcome::Collision => AgentStatus::EVENT_COLLISION,
                Outcome::Timeout => AgentStatus::EVENT_TIMEOUT,
            };
            put(&pubs[i].status, &status_of(i as u32, episode[i], stamp, cfg.scenario, event, Some(&m))).await?;
            summary.published += 1;
            tracing::info!(
                agent = i,
                episode = episode[i],
                outcome = m.outcome.as_str(),
                time_s = m.time_s,
                "episode finished"
            );
            summary.episodes.push((i as u32, m));
            episode[i] += 1;
            publish_start(&pubs[i], &venv, i, episode[i], stamp, cfg.scenario, &mut summary).await?;
        }
        for (i, p) in pubs.iter().enumerate() {
            publish_state(p, &venv, i, stamp, &mut summary).await?;
            if summary.decisions % status_every == 0 {
                let env = venv.env(i);
                let mut s = status_of(i as u32, episode[i], stamp, cfg.scenario, AgentStatus::EVENT_RUNNING, None);
                s.seed = env.seed();
                s.steps = env.steps();
                s.episode_time = env.time();
                let d = env.drone();
                s.goal_distance = ((env.goal()[0] - d.pos[0]).powi(2) + (env.goal()[1] - d.pos[1]).powi(2)).sqrt();
                put(&p.status, &s).await?;
                summary.published += 1;
            }
        }
        if cfg.rate > 0.0 {
            let due = Duration::from_secs_f64(stamp as f64 * 1e-9 / cfg.rate);
            let now = started.elapsed();
            if due > now {
                tokio::time::sleep(due - now).await;
            }
        } else {
            tokio::task::yield_now().await;
        }
    }
    summary.wall_s = started.elapsed().as_secs_f64();
    tracing::info!(episodes = summary.episodes.len(), "dynav sim finished");
    Ok(summary)
}

async fn publish_start(
    p: &AgentKeys,
    venv: &VecEnv,
    i: usize,
    episode: u32,
    stamp: u64,
    scenario: Scenario,
    summary: &mut Summary,
) -> Result<(), SimError> {
    let env = venv.env(i);
    let g = env.goal();
    let goal = PointStamped {
        header: Header::new(stamp, WORLD_FRAME),
        point: Point::new(g[0] as f64, g[1] as f64, env.drone().pos[2] as f64),
    };
    put(&p.goal, &goal).await?;
    let mut s = status_of(i as u32, episode, stamp, scenario, AgentStatus::EVENT_RESET, None);
    s.seed = env.seed();
    put(&p.status, &s).await?;
    summary.published += 2;
    Ok(())
}

async fn publish_state(
    p: &AgentKeys,
    venv: &VecEnv,
    i: usize,
    stamp: u64,
    summary: &mut Summary,
) -> Result<(), SimError> {
    let env = venv.env(i);
    let d = env.drone();
    let body = format!("agent{i}/body");
    let cloud = PointCloud2::from_xyz(Header::new(stamp, body.clone()), env.points());
    put(&p.points, &cloud).await?;
    let att = d.attitude();
    let odom = Odometry::new(
        Header::new(stamp, WORLD_FRAME),
        body.clone(),
        Pose {
            position: Point::new(d.pos[0] as f64, d.pos[1] as f64, d.pos[2] as f64),
            orientation: att.cast::<f64>().into(),
        },
        Twist {
            linear: RosVector3::new(d.vel[0] as f64, d.vel[1] as f64, d.vel[2] as f64),
            angular: RosVector3::default(),
        },
    );
    put(&p.odom, &odom).await?;
    let tf =
        TFMessage { transforms: vec![TransformStamped::from_pose(odom.header.clone(), body.clone(), &odom.pose.pose)] };
    put(&p.tf, &tf).await?;
    let cfg = env.config();
    let img = Image::from_mono_f32(
        Header::new(stamp, format!("agent{i}/horizontal")),
        cfg.encoder.sectors as u32,
        cfg.encoder.history as u32,
        env.map(),
    )
    .map_err(|source| SimError::Message { what: "obs_map image", source })?;
    put(&p.obs_map, &img).await?;
    // What the step applied: the action clipped per axis and governed (`[drone] speed_limit`).
    let applied = env.applied_command();
    let acc = AccelStamped {
        header: Header::new(stamp, WORLD_FRAME),
        accel: Accel {
            linear: RosVector3::new(applied[0] as f64, applied[1] as f64, 0.0),
            angular: RosVector3::default(),
        },
    };
    put(&p.accel, &acc).await?;
    put(&p.flight, &crate::scene::flight_state(env, i as u32, applied, stamp)).await?;
    summary.published += 6;
    // The scene is the heaviest message (a marker per obstacle): built only while someone
    // listens (a viewer, a recorder).
    if p.scene.matching_status().await.map(|s| s.matching()).unwrap_or(true) {
        put(&p.scene, &crate::scene::scene(env, stamp)).await?;
        summary.published += 1;
    }
    Ok(())
}

/// `dynav demo`: runs the sim service with `agents` agents on scenario 1, flown by `policy` (a
/// policy server reachable through `bus`, e.g. by `bus.connect`) or, with `None`, by the
/// straight-to-goal controller; in a second Zenoh session of the same process it collects every
/// episode's final status from the bus. Returns the episodes as the bus reported them, checked
/// against the service's own record.
pub async fn demo(
    bus: BusConfig,
    agents: u32,
    episodes: u64,
    seed: u64,
    rate: f64,
    policy: Option<String>,
) -> Result<Summary, SimError> {
    let port = dynav_proto::bus::free_loopback_port()
        .map_err(|source| SimError::Io { what: "no free loopback TCP port for the demo".into(), source })?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let sim_bus = BusConfig { listen: vec![endpoint.clone()], ..bus };
    let sim_session = open_session(&sim_bus).await?;
    let watcher = open_session(&BusConfig::peer(vec![], vec![endpoint])).await?;
    let sub = watcher
        .declare_subscriber(keys::every_agent(keys::AgentTopic::Status))
        .await
        .zenoh(|| format!("subscribe to {}", keys::every_agent(keys::AgentTopic::Status)))?;
    // Wait until the watcher's subscription has reached the simulator's session.
    let probe = keys::agent_status(0)?;
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let m = sim_session
            .declare_publisher(probe.clone())
            .await
            .zenoh(|| format!("declare the demo's probe publisher on {probe}"))?
            .matching_status()
            .await
            .zenoh(|| format!("ask whether {probe} has subscribers"))?;
        if m.matching() {
            break;
        }
        if Instant::now() > deadline {
            return Err(SimError::Demo("the demo's watcher session did not connect within 10 s".into()));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut cfg = ServiceConfig::new(SimConfig::default());
    cfg.agents = agents;
    cfg.episodes = Some(episodes);
    cfg.seed = seed;
    cfg.rate = rate;
    cfg.policy = policy;
    cfg.policy_timeout = Duration::from_secs(2);
    let collector = tokio::spawn(async move {
        let mut seen = Vec::new();
        while let Ok(sample) = sub.recv_async().await {
            if let Ok(s) = cdr::decode::<AgentStatus>(&sample.payload().to_bytes()) {
                if matches!(
                    s.event,
                    AgentStatus::EVENT_SUCCESS | AgentStatus::EVENT_COLLISION | AgentStatus::EVENT_TIMEOUT
                ) {
                    seen.push(s);
                }
            }
        }
        seen
    });
    let summary = run_on(&sim_session, cfg, Stop::new()).await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = sim_session.close().await;
    let _ = watcher.close().await;
    let seen = collector.await?;
    let on_bus = summary
        .episodes
        .iter()
        .filter(|(id, m)| seen.iter().any(|s| s.agent_id == *id && s.seed == m.seed && s.steps == m.steps))
        .count();
    if on_bus != summary.episodes.len() {
        return Err(SimError::Demo(format!(
            "only {on_bus} of {} finished episodes arrived on dynav/agent/*/status",
            summary.episodes.len()
        )));
    }
    tracing::info!("all {} episode results were received over Zenoh", on_bus);
    Ok(summary)
}
