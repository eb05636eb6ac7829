//! Supervised probes of the network's reading of the obstacle map (no RL): can a network of a
//! given configuration learn, from the observation alone, what an avoiding policy must know?
//!
//! Observations are recorded from simulator episodes flown by a smooth random walk biased
//! towards the goal. Labels come from the newest map column and the command:
//!
//! * **nearest**: range of the nearest obstacle in the newest column (m) and its bearing (the
//!   sector's centre, as a unit vector, zero when nothing is within `d_max`); the network's actor
//!   head regresses the bearing vector, its value head the range;
//! * **blocked**: whether the sector towards the goal or one of its two neighbours holds an
//!   obstacle closer than 3 m; the value head regresses 0/1;
//! * **contact**: time to contact along the current velocity, the newest range in the sector the
//!   velocity points into divided by the speed, capped at [`CONTACT_HORIZON_S`]; the value head
//!   regresses it;
//! * **velocity**: the world-frame velocity of the obstacle nearest to the drone (the
//!   simulator's ground truth; zero for a static one), where one is within `d_max`, and its
//!   speed along the line of sight. They are only readable from the map's history; the actor
//!   head regresses the velocity, the value head the radial speed.
//!
//! The network is trained with Adam on the mean squared error of those outputs and scored on
//! held-out episodes of other seeds: range MAE, bearing error, blocked accuracy against always
//! answering the majority class, contact-time MAE and obstacle-velocity error against always
//! answering the held-out mean.

use crate::config::NetConfig;
use crate::net::PolicyNet;
use crate::ppo::{flatten_params, gradient_step, observation_tensors, Adam};
use crate::train::TrainError;
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dynav_proto::msg::dynav_msgs::{COMMAND_LEN, OBS_MAP_COLS, OBS_MAP_LEN, OBS_MAP_ROWS, STATE_LEN};
use dynav_sim::config::SimConfig;
use dynav_sim::env::Env;
use dynav_sim::scenario::Scenario;
use dynav_sim::world::World;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f32::consts::TAU;
use std::sync::Arc;

/// Obstacles closer than this, towards the goal, make the path "blocked", m.
pub const BLOCKED_RANGE_M: f32 = 3.0;

/// Times to contact are capped here (also when nothing is ahead or the drone is still), s.
pub const CONTACT_HORIZON_S: f32 = 3.0;

/// The velocity probe regresses obstacle velocities divided by this, m/s.
const VELOCITY_SCALE: f32 = 4.0;

/// Recorded observations with their labels.
#[derive(Debug, Clone, Default)]
pub struct ProbeData {
    /// `[S, 1296]` maps.
    pub maps: Vec<f32>,
    /// `[S, 4]` states.
    pub states: Vec<f32>,
    /// `[S, 2]` commands.
    pub commands: Vec<f32>,
    /// Nearest range in the newest column, m (`d_max` when none).
    pub range: Vec<f32>,
    /// Bearing unit vector of the nearest obstacle (0 when none), `[S, 2]`.
    pub bearing: Vec<f32>,
    /// 1 if the way to the goal is blocked within [`BLOCKED_RANGE_M`].
    pub blocked: Vec<f32>,
    /// Time to contact along the velocity, s (see [`time_to_contact`]).
    pub contact: Vec<f32>,
    /// World-frame velocity of the nearest obstacle, m/s, `[S, 2]` (zero where none is in range).
    pub obstacle_vel: Vec<f32>,
    /// The nearest obstacle's own speed along the line of sight, m/s (see [`NearestMotion`]).
    pub obstacle_radial: Vec<f32>,
    /// 1 where an obstacle is within `d_max` (the velocity label counts), else 0.
    pub obstacle_near: Vec<f32>,
}

impl ProbeData {
    /// Samples held.
    pub fn len(&self) -> usize {
        self.range.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.range.is_empty()
    }
}

/// The labels of one observation: `(range m, bearing [x, y], blocked 0/1)`.
pub fn labels(map: &[f32], command: [f32; 2], d_max: f32) -> (f32, [f32; 2], f32) {
    let sectors = OBS_MAP_ROWS;
    let newest = |s: usize| map[s * OBS_MAP_COLS];
    let (arg, min) =
        (0..sectors).map(|s| (s, newest(s))).fold((0, f32::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
    let width = TAU / sectors as f32;
    let bearing = if min < 1.0 {
        let th = (arg as f32 + 0.5) * width;
        [th.cos(), th.sin()]
    } else {
        [0.0, 0.0]
    };
    let th_goal = command[1].atan2(command[0]).rem_euclid(TAU);
    let g = ((th_goal / width) as usize).min(sectors - 1);
    let near = BLOCKED_RANGE_M / d_max;
    let blocked = [sectors - 1, 0, 1].iter().any(|&k| newest((g + k) % sectors) < near);
    (min.min(1.0) * d_max, bearing, if blocked { 1.0 } else { 0.0 })
}

/// Time to contact along the velocity `vel` (m/s, H) from the newest map column: the range in
/// the sector the velocity points into over the speed, s, capped at [`CONTACT_HORIZON_S`] (also
/// when that sector is free or the drone is still).
pub fn time_to_contact(map: &[f32], vel: [f32; 2], d_max: f32) -> f32 {
    let speed = vel[0].hypot(vel[1]);
    let width = TAU / OBS_MAP_ROWS as f32;
    let s = ((vel[1].atan2(vel[0]).rem_euclid(TAU) / width) as usize).min(OBS_MAP_ROWS - 1);
    let r = map[s * OBS_MAP_COLS];
    if speed < 1e-3 || r >= 1.0 {
        return CONTACT_HORIZON_S;
    }
    (r * d_max / speed).min(CONTACT_HORIZON_S)
}

/// Columns the hand reader differences by default ([`hand_radial`]), as the range-rate
/// channel's default lag.
pub const HAND_LAG: usize = 3;

/// The newest column's nearest sector and its range (map units; the first on a tie), or `None`
/// when the column is free.
fn nearest_sector(map: &[f32]) -> Option<(usize, f32)> {
    let (s, newest) =
        (0..OBS_MAP_ROWS)
            .map(|s| (s, map[s * OBS_MAP_COLS]))
            .fold((0, f32::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
    (newest < 1.0).then_some((s, newest))
}

/// A hand-written reader of the nearest obstacle's radial speed (m/s, positive away): in the
/// newest column's nearest sector `s`, the range rate over `lag` columns `column_s` apart, with
/// the drone's own motion along the sector's centre taken out and clamped to ±6 m/s: the
/// range-rate channel's formula (`[net] range_rate`) with its `neighbours` rule (the older
/// return of sectors `s - neighbours ..= s + neighbours` closest to the newer range). 0 where
/// the older ranges are all free.
pub fn hand_radial(map: &[f32], vel: [f32; 2], d_max: f32, column_s: f32, lag: usize, neighbours: usize) -> f32 {
    let lag = lag.clamp(1, OBS_MAP_COLS - 1);
    let Some((s, newest)) = nearest_sector(map) else { return 0.0 };
    let offsets = std::iter::once(0).chain(crate::net::neighbour_offsets(neighbours.min(OBS_MAP_ROWS / 2)));
    let older = offsets
        .map(|o| map[(s as isize + o).rem_euclid(OBS_MAP_ROWS as isize) as usize * OBS_MAP_COLS + lag])
        .filter(|&r| r < 1.0)
        .fold(None, |best: Option<f32>, r| match best {
            Some(b) if (newest - b).abs() <= (newest - r).abs() => Some(b),
            _ => Some(r),
        });
    let Some(older) = older else { return 0.0 };
    let th = (s as f32 + 0.5) * TAU / OBS_MAP_ROWS as f32;
    ((newest - older) * d_max / (lag as f32 * column_s) + vel[0] * th.cos() + vel[1] * th.sin()).clamp(-6.0, 6.0)
}

/// A second hand-written reader of the nearest obstacle's radial speed (m/s, positive away),
/// which follows a surface rather than a sector: in each of the newest `columns` columns, the
/// nearest range among the sectors `s - half_width ..= s + half_width` around the newest column's
/// nearest sector `s` (columns with no return there are skipped), and the least-squares slope of
/// those ranges over their ages (`column_s` apart). For a still convex obstacle the rate of its
/// nearest distance is minus the drone's velocity along the bearing of that point, so the
/// drone's own motion is added back at the fit's mean age `t_m` (the mean age of the columns
/// used): the velocity then (the state's velocity less its last command times `t_m`, `state =
/// [v_x, v_y, a_x, a_y]`, m/s and m/s²; the command stands in for the achieved acceleration)
/// along the centre of the sector that held the nearest range in the used column closest to
/// `t_m` (the newer on a tie). Clamped to ±6 m/s; 0 where fewer than two columns hold a return,
/// or the newest holds none.
pub fn hand_radial_fit(
    map: &[f32],
    state: [f32; 4],
    d_max: f32,
    column_s: f32,
    columns: usize,
    half_width: usize,
) -> f32 {
    let columns = columns.clamp(2, OBS_MAP_COLS);
    let half_width = half_width.min(OBS_MAP_ROWS / 2);
    let Some((s, _)) = nearest_sector(map) else { return 0.0 };
    // (age as a time, s, range, m, the sector holding it): the sector itself first, then -1,
    // +1, ... on a tie.
    let points: Vec<(f32, f32, usize)> = (0..columns)
        .filter_map(|k| {
            let (r, j) = std::iter::once(0)
                .chain(crate::net::neighbour_offsets(half_width))
                .map(|o| {
                    let j = (s as isize + o).rem_euclid(OBS_MAP_ROWS as isize) as usize;
                    (map[j * OBS_MAP_COLS + k], j)
                })
                .fold((f32::INFINITY, s), |a, b| if b.0 < a.0 { b } else { a });
            (r < 1.0).then_some((-(k as f32) * column_s, r * d_max, j))
        })
        .collect();
    if points.len() < 2 {
        return 0.0;
    }
    let n = points.len() as f32;
    let t_mid = points.iter().map(|p| p.0).sum::<f32>() / n;
    let r_mid = points.iter().map(|p| p.1).sum::<f32>() / n;
    let (num, den) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), &(t, r, _)| (a + (t - t_mid) * (r - r_mid), b + (t - t_mid) * (t - t_mid)));
    let slope = num / den;
    let bearing_sector = points
        .iter()
        .fold(
            (f32::INFINITY, s),
            |a, &(t, _, j)| if (t - t_mid).abs() < a.0 - 1e-6 { ((t - t_mid).abs(), j) } else { a },
        )
        .1;
    let th = (bearing_sector as f32 + 0.5) * TAU / OBS_MAP_ROWS as f32;
    let v = [state[0] + state[2] * t_mid, state[1] + state[3] * t_mid];
    (slope + v[0] * th.cos() + v[1] * th.sin()).clamp(-6.0, 6.0)
}

/// How well a hand-written reader ([`hand_radial`], [`hand_radial_fit`]) reads the radial speed
/// of the moving nearest obstacles of `d` (speed above 0.1 m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandScore {
    /// Mean absolute error, m/s.
    pub mae_ms: f32,
    /// The same for answering 0, m/s.
    pub zero_ms: f32,
    /// Share of those samples read within 0.5 m/s.
    pub within_half: f32,
    /// Mean absolute reading where the nearest obstacle is static (the truth is 0), m/s.
    pub static_mae_ms: f32,
}

/// Scores [`hand_radial`] at `lag` and `neighbours` on `d`, recorded with `d_max` and
/// `column_s`.
pub fn hand_radial_error(d: &ProbeData, lag: usize, neighbours: usize, d_max: f32, column_s: f32) -> HandScore {
    hand_reader_error(d, |map, state| hand_radial(map, [state[0], state[1]], d_max, column_s, lag, neighbours))
}

/// Scores a hand-written reader of the nearest obstacle's radial speed, `read(map, state)`, on
/// `d`'s moving nearest obstacles (speed above 0.1 m/s) and its static ones.
pub fn hand_reader_error(d: &ProbeData, read: impl Fn(&[f32], [f32; 4]) -> f32) -> HandScore {
    let moving: Vec<usize> =
        (0..d.len()).filter(|&i| d.obstacle_vel[2 * i].hypot(d.obstacle_vel[2 * i + 1]) > 0.1).collect();
    let n = moving.len().max(1) as f32;
    let read = |i: usize| {
        let map = &d.maps[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN];
        let st = &d.states[i * STATE_LEN..(i + 1) * STATE_LEN];
        read(map, [st[0], st[1], st[2], st[3]])
    };
    let errors: Vec<f32> = moving.iter().map(|&i| (read(i) - d.obstacle_radial[i]).abs()).collect();
    let still: Vec<f32> = (0..d.len())
        .filter(|&i| d.obstacle_near[i] > 0.5 && d.obstacle_vel[2 * i] == 0.0 && d.obstacle_vel[2 * i + 1] == 0.0)
        .map(|i| read(i).abs())
        .collect();
    HandScore {
        mae_ms: errors.iter().sum::<f32>() / n,
        zero_ms: moving.iter().map(|&i| d.obstacle_radial[i].abs()).sum::<f32>() / n,
        within_half: errors.iter().filter(|&&e| e < 0.5).count() as f32 / n,
        static_mae_ms: still.iter().sum::<f32>() / still.len().max(1) as f32,
    }
}

/// What the velocity probe asks about the obstacle nearest to the drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearestMotion {
    /// Its velocity, m/s, world frame (zero for a static obstacle).
    pub vel: [f32; 2],
    /// Its own speed along the horizontal line of sight from the drone, m/s, positive away
    /// from the drone: what the range-rate channel reads once the drone's motion is taken out.
    pub radial: f32,
}

/// The motion of the obstacle whose surface is nearest to the drone at `pos` (static or
/// dynamic, at the flight height; the arena's walls count as static ones, as they do in the
/// map), or `None` when no surface is within `d_max`.
pub fn nearest_obstacle_motion(world: &World, pos: [f32; 3], d_max: f32) -> Option<NearestMotion> {
    let p = [pos[0], pos[1]];
    let mut best = (world.static_distance(p), NearestMotion { vel: [0.0, 0.0], radial: 0.0 });
    for (i, o) in world.dynamics.iter().enumerate() {
        let d = world.dynamic_distance(i, p, pos[2]);
        if d < best.0 {
            let los = [o.pos[0] - p[0], o.pos[1] - p[1]];
            let n = los[0].hypot(los[1]);
            let radial = if n > 1e-6 { (o.vel[0] * los[0] + o.vel[1] * los[1]) / n } else { 0.0 };
            best = (d, NearestMotion { vel: o.vel, radial });
        }
    }
    (best.0 <= d_max).then_some(best.1)
}

/// Records `samples` observations (every second decision) from episodes of `scenario` with
/// seeds from `seed`.
///
/// # Errors
/// [`TrainError::Sim`] if the environment cannot be built.
pub fn record(sim: &Arc<SimConfig>, scenario: Scenario, samples: usize, seed: u64) -> Result<ProbeData, TrainError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut env = Env::new(sim.clone(), scenario, seed)?;
    let mut d = ProbeData::default();
    let (mut map, mut state, mut cmd) = (vec![0.0; OBS_MAP_LEN], [0.0; STATE_LEN], [0.0; COMMAND_LEN]);
    let mut a = [0.0f32; 2];
    let mut episode = 0u64;
    let mut k = 0u64;
    while d.len() < samples {
        env.observe(&mut map, &mut state, &mut cmd);
        if k % 2 == 1 {
            let (r, b, bl) = labels(&map, cmd, sim.encoder.d_max);
            d.maps.extend_from_slice(&map);
            d.states.extend_from_slice(&state);
            d.commands.extend_from_slice(&cmd);
            d.range.push(r);
            d.bearing.extend_from_slice(&b);
            d.blocked.push(bl);
            d.contact.push(time_to_contact(&map, [state[0], state[1]], sim.encoder.d_max));
            let near = nearest_obstacle_motion(env.world(), env.drone().pos, sim.encoder.d_max);
            d.obstacle_vel.extend_from_slice(&near.map_or([0.0, 0.0], |m| m.vel));
            d.obstacle_radial.push(near.map_or(0.0, |m| m.radial));
            d.obstacle_near.push(if near.is_some() { 1.0 } else { 0.0 });
        }
        k += 1;
        // A smooth random walk, pulled towards the goal.
        let n = cmd[0].hypot(cmd[1]).max(1e-3);
        for (i, ai) in a.iter_mut().enumerate() {
            *ai = (0.8 * *ai + 0.35 * rng.random_range(-1.0..1.0f32) + 0.15 * cmd[i] / n).clamp(-1.0, 1.0);
        }
        if env.step(a).done() {
            episode += 1;
            env.reset(seed.wrapping_mul(1_000_003).wrapping_add(episode))?;
            a = [0.0; 2];
        }
    }
    Ok(d)
}

/// Which probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Probe {
    /// Range and bearing of the nearest obstacle.
    Nearest,
    /// Way to the goal blocked within 3 m.
    Blocked,
    /// Time to contact along the velocity.
    Contact,
    /// Velocity of the nearest obstacle.
    Velocity,
}

/// Scores of one probe on the held-out data.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProbeScore {
    /// Nearest: mean absolute range error, m.
    pub range_mae_m: f32,
    /// Nearest: the same for always answering the mean range.
    pub range_mae_baseline_m: f32,
    /// Nearest: mean bearing error where an obstacle is in range, degrees.
    pub bearing_error_deg: f32,
    /// Blocked: accuracy.
    pub blocked_accuracy: f32,
    /// Blocked: accuracy of always answering the majority class.
    pub blocked_baseline: f32,
    /// Contact: mean absolute error of the time to contact, s.
    pub contact_mae_s: f32,
    /// Contact: the same for always answering the mean.
    pub contact_mae_baseline_s: f32,
    /// Velocity: mean length of the velocity error where an obstacle is in range, m/s.
    pub velocity_error_ms: f32,
    /// Velocity: the same for always answering the mean velocity.
    pub velocity_error_baseline_ms: f32,
    /// Velocity: the same over moving obstacles only (the label's speed above 0.1 m/s), m/s.
    pub velocity_error_moving_ms: f32,
    /// Velocity: the mean speed of those moving obstacles (the error of answering zero), m/s.
    pub moving_speed_ms: f32,
    /// Velocity: mean absolute error of the moving obstacles' radial speed, m/s.
    pub radial_error_moving_ms: f32,
    /// Velocity: their mean absolute radial speed (the error of answering zero), m/s.
    pub moving_radial_ms: f32,
    /// Training samples per second (forward + backward + Adam).
    pub samples_per_s: f32,
}

fn batch_tensors(d: &ProbeData, idx: &[usize], dev: &Device) -> (Tensor<4>, Tensor<2>, Tensor<2>) {
    observation_tensors(&d.maps, &d.states, &d.commands, idx, dev)
}

/// Trains a fresh network of `cfg` on `train` for `epochs` and scores it on `test`.
///
/// # Errors
/// [`TrainError::Net`] if the network cannot be built, [`TrainError::Params`] if the trained
/// parameters do not fit it.
pub fn run(
    cfg: &NetConfig,
    probe: Probe,
    train: &ProbeData,
    test: &ProbeData,
    epochs: usize,
    seed: u64,
) -> Result<ProbeScore, TrainError> {
    let dev = Device::flex().autodiff();
    let mut net = PolicyNet::new(cfg, 6.0, seed, &dev)?;
    let mut params = flatten_params(&net);
    let mut adam = Adam::new(params.len(), 0.9, 0.999, 1e-8);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37);
    let mut idx: Vec<usize> = (0..train.len()).collect();
    let mb = 256.min(train.len().max(1));
    let started = std::time::Instant::now();
    let mut seen = 0usize;
    let d_max = 10.0f32;
    for _ in 0..epochs {
        idx.shuffle(&mut rng);
        for chunk in idx.chunks_exact(mb) {
            let n = chunk.len();
            let (m, s, c) = batch_tensors(train, chunk, &dev);
            let (mu, _, value) = net.forward_heads(m, s, c);
            let t2 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [n, 2]), &dev);
            let t1 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [n, 1]), &dev);
            let loss = match probe {
                Probe::Nearest => {
                    let b: Vec<f32> =
                        chunk.iter().flat_map(|&i| [train.bearing[2 * i], train.bearing[2 * i + 1]]).collect();
                    let r: Vec<f32> = chunk.iter().map(|&i| train.range[i] / d_max).collect();
                    (mu - t2(b)).powi_scalar(2).mean() + (value - t1(r)).powi_scalar(2).mean()
                }
                Probe::Blocked => {
                    let y: Vec<f32> = chunk.iter().map(|&i| train.blocked[i]).collect();
                    (value - t1(y)).powi_scalar(2).mean()
                }
                Probe::Contact => {
                    let y: Vec<f32> = chunk.iter().map(|&i| train.contact[i] / CONTACT_HORIZON_S).collect();
                    (value - t1(y)).powi_scalar(2).mean()
                }
                Probe::Velocity => {
                    let y: Vec<f32> = chunk
                        .iter()
                        .flat_map(|&i| [train.obstacle_vel[2 * i], train.obstacle_vel[2 * i + 1]])
                        .map(|v| v / VELOCITY_SCALE)
                        .collect();
                    let w: Vec<f32> = chunk.iter().flat_map(|&i| [train.obstacle_near[i]; 2]).collect();
                    let count = w.iter().sum::<f32>().max(1.0);
                    let r: Vec<f32> = chunk.iter().map(|&i| train.obstacle_radial[i] / VELOCITY_SCALE).collect();
                    let w1: Vec<f32> = chunk.iter().map(|&i| train.obstacle_near[i]).collect();
                    ((mu - t2(y)) * t2(w)).powi_scalar(2).sum() / count
                        + ((value - t1(r)) * t1(w1)).powi_scalar(2).sum() / (count / 2.0)
                }
            };
            let grads = loss.backward();
            net = gradient_step(net, &grads, &mut params, &mut adam, 1.0, 1e-3)?.0;
            seen += n;
        }
    }
    let samples_per_s = seen as f32 / started.elapsed().as_secs_f32().max(1e-9);
    // Score on the held-out set.
    let eval = net.valid();
    let cpu = Device::flex();
    let mut score = ProbeScore { samples_per_s, ..ProbeScore::default() };
    let all: Vec<usize> = (0..test.len()).collect();
    let (mut abs, mut base_abs, mut ang, mut n_ang, mut correct) = (0.0f64, 0.0f64, 0.0f64, 0usize, 0usize);
    let (mut moving_err, mut moving_speed, mut n_moving) = (0.0f64, 0.0f64, 0usize);
    let (mut radial_err, mut radial_abs) = (0.0f64, 0.0f64);
    let mean_range = test.range.iter().sum::<f32>() / test.len().max(1) as f32;
    let mean_contact = test.contact.iter().sum::<f32>() / test.len().max(1) as f32;
    let n_near = test.obstacle_near.iter().sum::<f32>();
    let mean_vel = [0, 1].map(|k| {
        (0..test.len()).map(|i| test.obstacle_vel[2 * i + k] * test.obstacle_near[i]).sum::<f32>() / n_near.max(1.0)
    });
    for chunk in all.chunks(512) {
        let (m, s, c) = batch_tensors(test, chunk, &cpu);
        let (mu, _, value) = eval.forward_heads(m, s, c);
        let mu = mu.into_data().try_into_vec::<f32>().unwrap_or_default();
        let value = value.into_data().try_into_vec::<f32>().unwrap_or_default();
        for (j, &i) in chunk.iter().enumerate() {
            match probe {
                Probe::Nearest => {
                    abs += (value[j] * d_max - test.range[i]).abs() as f64;
                    base_abs += (mean_range - test.range[i]).abs() as f64;
                    let (bx, by) = (test.bearing[2 * i], test.bearing[2 * i + 1]);
                    if bx != 0.0 || by != 0.0 {
                        let d = (mu[2 * j + 1].atan2(mu[2 * j]) - by.atan2(bx)).rem_euclid(TAU);
                        ang += d.min(TAU - d).to_degrees() as f64;
                        n_ang += 1;
                    }
                }
                Probe::Blocked => {
                    if (value[j] > 0.5) == (test.blocked[i] > 0.5) {
                        correct += 1;
                    }
                }
                Probe::Contact => {
                    let t = (value[j] * CONTACT_HORIZON_S).clamp(0.0, CONTACT_HORIZON_S);
                    abs += (t - test.contact[i]).abs() as f64;
                    base_abs += (mean_contact - test.contact[i]).abs() as f64;
                }
                Probe::Velocity if test.obstacle_near[i] > 0.5 => {
                    let (vx, vy) = (test.obstacle_vel[2 * i], test.obstacle_vel[2 * i + 1]);
                    let e = (mu[2 * j] * VELOCITY_SCALE - vx).hypot(mu[2 * j + 1] * VELOCITY_SCALE - vy);
                    abs += e as f64;
                    base_abs += (mean_vel[0] - vx).hypot(mean_vel[1] - vy) as f64;
                    if vx.hypot(vy) > 0.1 {
                        moving_err += e as f64;
                        moving_speed += vx.hypot(vy) as f64;
                        n_moving += 1;
                        let r = test.obstacle_radial[i];
                        radial_err += (value[j] * VELOCITY_SCALE - r).abs() as f64;
                        radial_abs += r.abs() as f64;
                    }
                }
                Probe::Velocity => {}
            }
        }
    }
    let n = test.len().max(1) as f64;
    match probe {
        Probe::Nearest => {
            score.range_mae_m = (abs / n) as f32;
            score.range_mae_baseline_m = (base_abs / n) as f32;
            score.bearing_error_deg = (ang / n_ang.max(1) as f64) as f32;
        }
        Probe::Blocked => {
            score.blocked_accuracy = (correct as f64 / n) as f32;
            let pos = test.blocked.iter().filter(|&&b| b > 0.5).count() as f64 / n;
            score.blocked_baseline = pos.max(1.0 - pos) as f32;
        }
        Probe::Contact => {
            score.contact_mae_s = (abs / n) as f32;
            score.contact_mae_baseline_s = (base_abs / n) as f32;
        }
        Probe::Velocity => {
            let near = f64::from(n_near.max(1.0));
            score.velocity_error_ms = (abs / near) as f32;
            score.velocity_error_baseline_ms = (base_abs / near) as f32;
            score.velocity_error_moving_ms = (moving_err / n_moving.max(1) as f64) as f32;
            score.moving_speed_ms = (moving_speed / n_moving.max(1) as f64) as f32;
            score.radial_error_moving_ms = (radial_err / n_moving.max(1) as f64) as f32;
            score.moving_radial_ms = (radial_abs / n_moving.max(1) as f64) as f32;
        }
    }
    Ok(score)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_by_hand() {
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        assert_eq!(labels(&m, [5.0, 0.0], 10.0), (10.0, [0.0, 0.0], 0.0), "nothing in range");
        // Sector 9 (90-100 deg) at 2 m, an older column nearer (ignored).
        m[9 * OBS_MAP_COLS] = 0.2;
        m[3 * OBS_MAP_COLS + 5] = 0.05;
        let (r, b, blocked) = labels(&m, [0.0, 5.0], 10.0);
        assert!((r - 2.0).abs() < 1e-6);
        assert!((b[0] - 95f32.to_radians().cos()).abs() < 1e-6 && (b[1] - 95f32.to_radians().sin()).abs() < 1e-6);
        assert_eq!(blocked, 1.0, "the goal at 90 deg is sector 9");
        // Goal at 120 deg (sector 12): sector 9 is not a neighbour.
        let c = [120f32.to_radians().cos(), 120f32.to_radians().sin()];
        assert_eq!(labels(&m, c, 10.0).2, 0.0);
        // Wrap: goal at 355 deg (sector 35), obstacle in sector 0 at 1 m.
        let mut w = vec![1.0f32; OBS_MAP_LEN];
        w[0] = 0.1;
        let c = [355f32.to_radians().cos(), 355f32.to_radians().sin()];
        assert_eq!(labels(&w, c, 10.0).2, 1.0);
    }

    #[test]
    fn time_to_contact_by_hand() {
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        assert_eq!(time_to_contact(&m, [4.0, 0.0], 10.0), CONTACT_HORIZON_S, "nothing ahead");
        // 2 m ahead in sector 0 (0-10 deg), flying at 4 m/s along +x: 0.5 s.
        m[0] = 0.2;
        assert!((time_to_contact(&m, [4.0, 0.0], 10.0) - 0.5).abs() < 1e-6);
        // The same obstacle while flying along +y (sector 9, free), or hovering.
        assert_eq!(time_to_contact(&m, [0.0, 4.0], 10.0), CONTACT_HORIZON_S);
        assert_eq!(time_to_contact(&m, [0.0, 0.0], 10.0), CONTACT_HORIZON_S);
        // Far ahead at a crawl: capped.
        assert_eq!(time_to_contact(&m, [0.1, 0.0], 10.0), CONTACT_HORIZON_S);
        // An older column does not count: only the newest one.
        let mut old = vec![1.0f32; OBS_MAP_LEN];
        old[1] = 0.05;
        assert_eq!(time_to_contact(&old, [4.0, 0.0], 10.0), CONTACT_HORIZON_S);
        // Sector 35 (350-360 deg) at 1 m, flying at 355 deg and 2 m/s: 0.5 s.
        let mut w = vec![1.0f32; OBS_MAP_LEN];
        w[35 * OBS_MAP_COLS] = 0.1;
        let th = 355f32.to_radians();
        assert!((time_to_contact(&w, [2.0 * th.cos(), 2.0 * th.sin()], 10.0) - 0.5).abs() < 1e-5);
    }

    #[test]
    fn nearest_obstacle_motion_takes_the_nearest_surface() {
        use dynav_sim::world::StaticShape;
        let mut w = World::new(40.0);
        assert_eq!(nearest_obstacle_motion(&w, [0.0, 0.0, 1.5], 10.0), None, "only walls, 20 m away");
        let wall = NearestMotion { vel: [0.0, 0.0], radial: 0.0 };
        assert_eq!(
            nearest_obstacle_motion(&w, [0.0, 17.0, 1.5], 10.0),
            Some(wall),
            "a wall 3 m away is a still surface"
        );
        // A static cylinder whose surface is 3 m away, a ball 4.5 m away moving at (1, -2).
        w.add_static(StaticShape::Cylinder { r: 0.5 }, [3.5, 0.0], 0.0, 3.0);
        w.add_dynamic([0.0, 5.0], 1.5, [1.0, -2.0], 0.5);
        let still = NearestMotion { vel: [0.0, 0.0], radial: 0.0 };
        assert_eq!(nearest_obstacle_motion(&w, [0.0, 0.0, 1.5], 10.0), Some(still), "the static one");
        // From (0, 3) the ball's surface is 1.5 m away, the cylinder's 4.1 m. The ball is
        // straight ahead along +y and comes at the drone at 2 m/s.
        let m = nearest_obstacle_motion(&w, [0.0, 3.0, 1.5], 10.0).expect("the ball");
        assert_eq!(m.vel, [1.0, -2.0]);
        assert!((m.radial + 2.0).abs() < 1e-6, "{m:?}");
        // From (-2, 5) it is along +x and moves away at 1 m/s.
        let m = nearest_obstacle_motion(&w, [-2.0, 5.0, 1.5], 10.0).expect("the ball");
        assert!((m.radial - 1.0).abs() < 1e-6, "{m:?}");
        // Nothing within a 1 m range.
        assert_eq!(nearest_obstacle_motion(&w, [0.0, 3.0, 1.5], 1.0), None);
    }

    #[test]
    fn hand_radial_by_hand() {
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        assert_eq!(hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 1), 0.0, "nothing in range");
        // Sector 0 (centre 5 deg): 4.0 m now, 4.6 m three columns (0.15 s) ago: closing at
        // 4 m/s. The drone flies along +x at 3 m/s, 2.989 m/s of it towards the sector: the
        // obstacle itself comes at 1.011 m/s.
        m[0] = 0.40;
        m[HAND_LAG] = 0.46;
        let want = -4.0 + 3.0 * 5f32.to_radians().cos();
        assert!((hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 0) - want).abs() < 1e-4);
        // Over one column (4.2 m 0.05 s ago) the same: 4 m/s closing.
        m[1] = 0.42;
        assert!((hand_radial(&m, [3.0, 0.0], 10.0, 0.05, 1, 0) - want).abs() < 1e-4);
        // Clamped at 6 m/s, as the channel.
        assert_eq!(hand_radial(&m, [0.0, 0.0], 10.0, 0.005, 1, 0), -6.0);
        // A neighbour with a nearer older return does not replace the sector's own, closer one.
        m[35 * OBS_MAP_COLS + HAND_LAG] = 0.30;
        assert!((hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 1) - want).abs() < 1e-4);
        m[35 * OBS_MAP_COLS + HAND_LAG] = 1.0;
        // Three columns ago the obstacle was in the neighbouring sector 35 (across the wrap):
        // with 1 neighbour still the one differenced, without none is.
        m[HAND_LAG] = 1.0;
        m[35 * OBS_MAP_COLS + HAND_LAG] = 0.46;
        assert!((hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 1) - want).abs() < 1e-4);
        assert_eq!(hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 0), 0.0);
        // Two sectors away only 2 neighbours reach it.
        m[35 * OBS_MAP_COLS + HAND_LAG] = 1.0;
        m[34 * OBS_MAP_COLS + HAND_LAG] = 0.46;
        assert_eq!(hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 1), 0.0);
        assert!((hand_radial(&m, [3.0, 0.0], 10.0, 0.05, HAND_LAG, 2) - want).abs() < 1e-4);
    }

    #[test]
    fn hand_radial_fit_by_hand() {
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        let st = [3.0, 0.0, 2.0, 0.0];
        assert_eq!(hand_radial_fit(&m, st, 10.0, 0.05, 3, 0), 0.0, "nothing in range");
        // Sector 0 (centre 5 deg) at 4.0, 4.2 and 4.4 m over the newest three columns: closing
        // at 4 m/s. The window's middle age is 0.05 s, when the drone flew at 3 - 2 * 0.05 =
        // 2.9 m/s along +x.
        m[0] = 0.40;
        m[1] = 0.42;
        m[2] = 0.44;
        let want = -4.0 + 2.9 * 5f32.to_radians().cos();
        assert!((hand_radial_fit(&m, st, 10.0, 0.05, 3, 0) - want).abs() < 1e-4);
        // K is at least 2: the newest two columns, at a middle age of 0.025 s.
        let two = -4.0 + 2.95 * 5f32.to_radians().cos();
        assert!((hand_radial_fit(&m, st, 10.0, 0.05, 1, 0) - two).abs() < 1e-4);
        // Only one column with a return: no slope.
        m[1] = 1.0;
        m[2] = 1.0;
        assert_eq!(hand_radial_fit(&m, st, 10.0, 0.05, 3, 0), 0.0);
        // The older returns in the neighbouring sector 35 (across the wrap) count with w = 1:
        // 4.0 and 4.4 m at ages 0 and 0.1 s, the same 4 m/s.
        m[35 * OBS_MAP_COLS + 2] = 0.44;
        assert_eq!(hand_radial_fit(&m, st, 10.0, 0.05, 3, 0), 0.0);
        assert!((hand_radial_fit(&m, st, 10.0, 0.05, 3, 1) - want).abs() < 1e-4);
        // Of two returns in one column the nearer counts: sector 0 at 5.0 m 0.1 s ago does not
        // replace sector 35's 4.4 m (it would read -10 m/s).
        m[2] = 0.50;
        assert!((hand_radial_fit(&m, st, 10.0, 0.05, 3, 1) - want).abs() < 1e-4);
        // The nearest point moves across sectors 0, 1 and 2 over the three columns (4.0, 4.2
        // and 4.4 m): the drone's motion is taken along the middle column's sector 1 (15 deg).
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        m[0] = 0.40;
        m[OBS_MAP_COLS + 1] = 0.42;
        m[2 * OBS_MAP_COLS + 2] = 0.44;
        let across = -4.0 + 2.9 * 15f32.to_radians().cos();
        assert!((hand_radial_fit(&m, st, 10.0, 0.05, 3, 2) - across).abs() < 1e-4);
        // A still obstacle that the drone closes on at its own speed reads 0.
        let mut m = vec![1.0f32; OBS_MAP_LEN];
        let v = 2.9 * 5f32.to_radians().cos();
        for (k, cell) in m.iter_mut().take(5).enumerate() {
            let age = 0.05 * k as f32;
            *cell = (4.0 + v * age - 0.5 * 2.0 * 5f32.to_radians().cos() * age * age) / 10.0;
        }
        let st = [2.9, 0.0, 2.0, 0.0];
        let still = hand_radial_fit(&m, st, 10.0, 0.05, 5, 0);
        assert!(still.abs() < 1e-3, "{still}");
    }

    #[test]
    fn recorded_labels_are_consistent() {
        let sim = Arc::new(SimConfig::default());
        let d = record(&sim, Scenario::Benchmark(2), 200, 3).expect("record");
        assert_eq!(d.len(), 200);
        assert_eq!(d.contact.len(), 200);
        assert_eq!(d.obstacle_vel.len(), 400);
        assert_eq!(d.obstacle_near.len(), 200);
        assert_eq!(d.obstacle_radial.len(), 200);
        assert!((0..200).all(|i| {
            let speed = d.obstacle_vel[2 * i].hypot(d.obstacle_vel[2 * i + 1]);
            d.obstacle_radial[i].abs() <= speed + 1e-5
        }));
        assert!(d.contact.iter().all(|&t| (0.0..=CONTACT_HORIZON_S).contains(&t)));
        // Scenario 2 has 20 moving obstacles: some labels move, none where nothing is near.
        let moving = (0..200).filter(|&i| d.obstacle_vel[2 * i].hypot(d.obstacle_vel[2 * i + 1]) > 0.1).count();
        assert!(moving > 0, "no moving obstacle was ever the nearest");
        assert!((0..200).all(|i| d.obstacle_near[i] > 0.5 || d.obstacle_vel[2 * i..2 * i + 2] == [0.0, 0.0]));
    }
}
