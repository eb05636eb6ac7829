//! `dynav bench record`: recorder throughput and replay timing, printed as a table ([`run`]).
//!
//! The traffic is synthetic and deterministic: ~90 KB `PointCloud2` lidar sub-scans (7,500
//! points on walls and obstacles at 1-40 m with centimetre range noise, so the floats compress
//! like real lidar data, not like zeros) plus small messages (`Odometry`, `AccelStamped`,
//! `AgentStatus`) at 25 per cloud, i.e. the 200 clouds/s + 5,000 small msg/s mix.
//!
//! Rows (DESIGN §11: ratios against a baseline run in the same process), in this order:
//! 1. **writer**: the recorder's write path ([`McapSink`]: key lookup, stamp extraction,
//!    statistics, time-bounded chunking) against the mcap crate alone writing the same
//!    messages with the same compression, for zstd (levels 1 and 3), lz4 and none; MB/s of
//!    message payload. Then the read-back rate of [`crate::inspect`] against the mcap crate's
//!    `MessageReader`.
//! 2. **stream**: the target stream published over Zenoh (TCP loopback, a second session in
//!    this process) into [`record::run`] for a few seconds: achieved publish rates, every
//!    published message counted in the file, queue peak.
//! 3. **replay**: an evenly spaced schedule of the mix, then the stream's recording, replayed
//!    in real time into a subscriber: scheduling error p50/p99/max and the received count.
//! 4. **max**: clouds published as fast as the publisher can (blocking congestion control, so
//!    the bus never drops) into the recorder, zstd: the sustained record rate with no loss. It
//!    runs last, since the gigabytes it pushes through Zenoh disturb timings for a while after.

use crate::record::{self, RecordConfig};
use crate::replay::{self, ReplayConfig};
use crate::writer::{Compression, McapSink, WriterOptions};
use crate::{RecorderError, Stop};
use dynav_proto::bus::{free_loopback_port, BusConfig, ZenohContext};
use dynav_proto::msg::dynav_msgs::AgentStatus;
use dynav_proto::msg::geometry_msgs::{Accel, AccelStamped, Point, Pose, Quaternion, Twist, Vector3};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::PointCloud2;
use dynav_proto::msg::std_msgs::Header;
use dynav_proto::{keys, RosMessage};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Payload megabytes per writer measurement.
    pub writer_mb: u64,
    /// Seconds of the target stream.
    pub stream_s: f64,
    /// Seconds of the flat-out stream.
    pub max_s: f64,
    /// Clouds per second of the target stream.
    pub clouds_hz: f64,
    /// Small messages per cloud.
    pub small_per_cloud: usize,
    /// Scratch directory (default: the system temp dir).
    pub dir: Option<PathBuf>,
    /// Writer options of the recorder in the Zenoh rows (compression zstd by default).
    pub writer: WriterOptions,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            writer_mb: 400,
            stream_s: 8.0,
            max_s: 6.0,
            clouds_hz: 200.0,
            small_per_cloud: 25,
            dir: None,
            writer: WriterOptions::default(),
        }
    }
}

pub use dynav_proto::table::{format as format_table, Row};

/// A deterministic generator (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// A lidar-like sub-scan of `n` points: rays in a 360 x (-7..52) deg fan hitting a 20 m room
/// with a few boxes, with 2 cm range noise.
pub fn synthetic_cloud(seed: u64, n: usize, stamp_ns: u64, frame: &str) -> PointCloud2 {
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut pts = Vec::with_capacity(n);
    for _ in 0..n {
        let az = rng.f32() * std::f32::consts::TAU;
        let el = (-7.0 + rng.f32() * 59.0).to_radians();
        let (dx, dy, dz) = (az.cos() * el.cos(), az.sin() * el.cos(), el.sin());
        // Walls of a 20 m square room centred on the sensor, ceiling at 6 m, floor at -1.5 m.
        let mut t = f32::INFINITY;
        for (d, half) in [(dx, 10.0f32), (dy, 10.0)] {
            if d.abs() > 1e-6 {
                t = t.min(half / d.abs());
            }
        }
        if dz > 1e-6 {
            t = t.min(6.0 / dz);
        } else if dz < -1e-6 {
            t = t.min(1.5 / -dz);
        }
        // A few obstacles: a ray at certain azimuths hits something nearer.
        let sector = (az / std::f32::consts::TAU * 36.0) as u32;
        if sector % 5 == (seed % 5) as u32 {
            t = t.min(2.0 + (sector % 7) as f32);
        }
        let r = (t + (rng.f32() - 0.5) * 0.04).clamp(0.1, 40.0);
        pts.push([dx * r, dy * r, dz * r]);
    }
    PointCloud2::from_xyz(Header::new(stamp_ns, frame), &pts)
}

fn small_message(i: u64, stamp: u64) -> Result<(String, Vec<u8>), RecorderError> {
    let agent = i % 50;
    Ok(match i % 3 {
        0 => {
            let o = Odometry::new(
                Header::new(stamp, "world"),
                format!("agent{agent}/body"),
                Pose {
                    position: Point::new(i as f64 * 0.01, -(i as f64) * 0.02, 1.5),
                    orientation: Quaternion::new(0.0, 0.0, 0.1, 0.995),
                },
                Twist { linear: Vector3::new(1.0, 0.5, 0.0), angular: Vector3::default() },
            );
            (keys::agent_odom(agent)?, o.to_cdr()?)
        }
        1 => {
            let a = AccelStamped {
                header: Header::new(stamp, "world"),
                accel: Accel { linear: Vector3::new(0.3, -0.2, 0.0), angular: Vector3::default() },
            };
            (keys::agent_accel_cmd(agent)?, a.to_cdr()?)
        }
        _ => {
            let s = AgentStatus {
                header: Header::new(stamp, "world"),
                agent_id: agent as u32,
                scenario: "bench".into(),
                ..Default::default()
            };
            (keys::agent_status(agent)?, s.to_cdr()?)
        }
    })
}

/// The message mix: (key, payload) for one cloud and its small messages.
struct Mix {
    clouds: Vec<(String, Vec<u8>)>,
    small: Vec<(String, Vec<u8>)>,
}

impl Mix {
    fn new(distinct: usize, small_per_cloud: usize) -> Result<Self, RecorderError> {
        let mut clouds = Vec::with_capacity(distinct);
        for i in 0..distinct {
            let agent = i % 50;
            let c = synthetic_cloud(i as u64, 7500, 1_000_000 * i as u64, &format!("agent{agent}/body"));
            clouds.push((keys::agent_points(agent)?, c.to_cdr()?));
        }
        let small = (0..(distinct * small_per_cloud) as u64)
            .map(|i| small_message(i, 1_000_000 * i))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Mix { clouds, small })
    }

    /// Messages in file order: each cloud followed by its small messages.
    fn iter(&self, per_cloud: usize) -> impl Iterator<Item = &(String, Vec<u8>)> {
        self.clouds
            .iter()
            .enumerate()
            .flat_map(move |(i, c)| std::iter::once(c).chain(self.small[i * per_cloud..(i + 1) * per_cloud].iter()))
    }

    fn bytes_per_round(&self) -> u64 {
        self.clouds.iter().chain(&self.small).map(|(_, p)| p.len() as u64).sum()
    }
}

fn baseline_write(
    path: &Path,
    mix: &Mix,
    per_cloud: usize,
    rounds: u64,
    opts: &WriterOptions,
) -> Result<f64, RecorderError> {
    let file = std::fs::File::create(path).map_err(RecorderError::io(path))?;
    let mut w = mcap::WriteOptions::new().profile("ros2").chunk_size(Some(opts.chunk_size)).compression(
        match opts.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        },
    );
    if opts.compression != Compression::None {
        w = w.compression_level(opts.compression_level);
    }
    let mut w = w.create(std::io::BufWriter::with_capacity(1 << 20, file)).map_err(RecorderError::mcap(path))?;
    let mut ids: BTreeMap<String, u16> = BTreeMap::new();
    let started = Instant::now();
    let mut bytes = 0u64;
    let mut t = 1_000_000_000u64;
    for _ in 0..rounds {
        for (key, payload) in mix.iter(per_cloud) {
            let id = match ids.get(key) {
                Some(&id) => id,
                None => {
                    let schema = w.add_schema("x/msg/X", "ros2msg", b"uint8 x\n").map_err(RecorderError::mcap(path))?;
                    let id = w.add_channel(schema, key, "cdr", &BTreeMap::new()).map_err(RecorderError::mcap(path))?;
                    ids.insert(key.clone(), id);
                    id
                }
            };
            t += 1000;
            let h = mcap::records::MessageHeader { channel_id: id, sequence: 0, log_time: t, publish_time: t };
            w.write_to_known_channel(&h, payload).map_err(RecorderError::mcap(path))?;
            bytes += payload.len() as u64;
        }
    }
    w.finish().map_err(RecorderError::mcap(path))?;
    drop(w);
    Ok(bytes as f64 / 1e6 / started.elapsed().as_secs_f64())
}

fn baseline_read(path: &Path) -> Result<f64, RecorderError> {
    let file = std::fs::File::open(path).map_err(RecorderError::io(path))?;
    let started = Instant::now();
    let mut bytes = 0u64;
    for m in mcap::io::MessageReader::new(std::io::BufReader::with_capacity(1 << 20, file)) {
        bytes += m.map_err(RecorderError::mcap(path))?.data.len() as u64;
    }
    Ok(bytes as f64 / 1e6 / started.elapsed().as_secs_f64())
}

fn sink_write(
    path: &Path,
    mix: &Mix,
    per_cloud: usize,
    rounds: u64,
    opts: &WriterOptions,
) -> Result<f64, RecorderError> {
    let mut sink = McapSink::new(path, WriterOptions { overwrite: true, ..opts.clone() }, &[], BTreeMap::new())?;
    let started = Instant::now();
    let mut bytes = 0u64;
    let mut t = 1_000_000_000u64;
    for _ in 0..rounds {
        for (key, payload) in mix.iter(per_cloud) {
            t += 1000;
            sink.write(key, t, payload, None)?;
            bytes += payload.len() as u64;
        }
    }
    sink.finish(BTreeMap::new())?;
    Ok(bytes as f64 / 1e6 / started.elapsed().as_secs_f64())
}

struct StreamResult {
    published: u64,
    published_bytes: u64,
    recorded: u64,
    recorded_bytes: u64,
    in_file: u64,
    wall_s: f64,
    clouds_hz: f64,
    small_hz: f64,
    peak_queue: u64,
    waits: u64,
}

/// Publishes the mix over Zenoh into a recorder. `clouds_hz = None` publishes flat out (clouds
/// only) for `secs`.
fn stream(
    file: &Path,
    mix: &Mix,
    per_cloud: usize,
    clouds_hz: Option<f64>,
    secs: f64,
    writer: &WriterOptions,
) -> Result<StreamResult, RecorderError> {
    let port = free_loopback_port()
        .map_err(|source| RecorderError::System { what: "no free loopback TCP port for the bench".into(), source })?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut cfg = RecordConfig::new(file);
    cfg.writer = WriterOptions { overwrite: true, ..writer.clone() };
    cfg.bus = BusConfig::peer(vec![endpoint.clone()], vec![]);
    let progress = cfg.progress.clone();
    let stop = Stop::new();
    let rec_stop = stop.clone();
    let recorder = std::thread::spawn(move || record::run(cfg, rec_stop));
    let session = crate::bus::open_session(&BusConfig::peer(vec![], vec![endpoint]))?;
    let mut publishers: BTreeMap<String, zenoh::pubsub::Publisher<'static>> = BTreeMap::new();
    for (key, _) in mix.clouds.iter().chain(&mix.small) {
        if !publishers.contains_key(key) {
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .zenoh(|| format!("declare a publisher on {key}"))?;
            publishers.insert(key.clone(), p);
        }
    }
    // Wait until the recorder's subscription has reached this session.
    let deadline = Instant::now() + Duration::from_secs(10);
    for p in publishers.values() {
        while !p.matching_status().wait().is_ok_and(|m| m.matching()) {
            if Instant::now() > deadline {
                stop.stop();
                return Err(RecorderError::Bench("the recorder did not subscribe within 10 s".into()));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let put = |key: &str, payload: &[u8]| -> Result<(), RecorderError> {
        match publishers.get(key) {
            Some(p) => Ok(p.put(payload.to_vec()).wait().zenoh(|| format!("publish on {key}"))?),
            None => Ok(()),
        }
    };
    let (mut published, mut bytes, mut clouds, mut small) = (0u64, 0u64, 0u64, 0u64);
    let started = Instant::now();
    let mut i = 0usize;
    while started.elapsed().as_secs_f64() < secs {
        let c = &mix.clouds[i % mix.clouds.len()];
        if let Some(hz) = clouds_hz {
            let due = started + Duration::from_secs_f64(i as f64 / hz);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            put(&c.0, &c.1)?;
            published += 1;
            clouds += 1;
            bytes += c.1.len() as u64;
            let base = (i % mix.clouds.len()) * per_cloud;
            for (k, p) in &mix.small[base..base + per_cloud] {
                put(k, p)?;
                published += 1;
                small += 1;
                bytes += p.len() as u64;
            }
        } else {
            put(&c.0, &c.1)?;
            published += 1;
            clouds += 1;
            bytes += c.1.len() as u64;
        }
        i += 1;
    }
    let pub_s = started.elapsed().as_secs_f64();
    // Let the recorder catch up (everything published must arrive), then stop it.
    let deadline = Instant::now() + Duration::from_secs(20);
    while progress.messages() < published && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    let wall_s = started.elapsed().as_secs_f64();
    stop.stop();
    let report = recorder.join().map_err(|_| RecorderError::Panicked("recorder"))??;
    drop(publishers);
    let _ = session.close().wait();
    let inspected = crate::inspect::inspect(file)?;
    Ok(StreamResult {
        published,
        published_bytes: bytes,
        recorded: report.messages,
        recorded_bytes: report.bytes,
        in_file: inspected.messages(),
        wall_s,
        clouds_hz: clouds as f64 / pub_s,
        small_hz: small as f64 / pub_s,
        peak_queue: report.peak_queue_bytes,
        waits: report.backpressure_waits,
    })
}

fn replay_timing(file: &Path) -> Result<(replay::ReplayReport, u64), RecorderError> {
    let port = free_loopback_port()
        .map_err(|source| RecorderError::System { what: "no free loopback TCP port for the bench".into(), source })?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let sub_session = crate::bus::open_session(&BusConfig::peer(vec![endpoint.clone()], vec![]))?;
    let received = Arc::new(AtomicU64::new(0));
    let r2 = received.clone();
    let sub = sub_session
        .declare_subscriber(keys::ALL)
        .callback(move |_s| {
            r2.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .zenoh(|| format!("subscribe to {}", keys::ALL))?;
    let mut cfg = ReplayConfig::new(file);
    cfg.bus = BusConfig::peer(vec![], vec![endpoint]);
    let report = replay::run(cfg, Stop::new())?;
    let deadline = Instant::now() + Duration::from_secs(10);
    while received.load(Ordering::Relaxed) < report.published && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(sub);
    let _ = sub_session.close().wait();
    Ok((report, received.load(Ordering::Relaxed)))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Runs the benchmark; `progress` is told what runs next.
///
/// # Errors
/// I/O, MCAP and Zenoh errors.
pub fn run(opts: &Options, mut progress: impl FnMut(&str)) -> Result<Vec<Row>, RecorderError> {
    let dir =
        opts.dir.clone().unwrap_or_else(std::env::temp_dir).join(format!("dynav-bench-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(RecorderError::io(&dir))?;
    let result = run_in(opts, &dir, &mut progress);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn run_in(opts: &Options, dir: &Path, progress: &mut impl FnMut(&str)) -> Result<Vec<Row>, RecorderError> {
    let per_cloud = opts.small_per_cloud;
    progress("generating the message mix");
    let mix = Mix::new(128, per_cloud)?;
    let round = mix.bytes_per_round();
    let cloud_bytes = mix.clouds.first().map_or(0, |c| c.1.len());
    let small_avg = mix.small.iter().map(|s| s.1.len()).sum::<usize>() / mix.small.len().max(1);
    let rounds = (opts.writer_mb * 1_000_000).div_ceil(round).max(1);
    let mut rows = vec![Row::new(
        "message mix: one cloud",
        cloud_bytes as f64,
        "B",
        format!("PointCloud2 of 7500 points + {per_cloud} small messages of {small_avg} B on average; 128 distinct clouds, 50 agents' keys"),
    )];
    let level = opts.writer.compression_level;
    for (compression, level) in
        [(Compression::Zstd, level), (Compression::Zstd, 3), (Compression::Lz4, level), (Compression::None, 0)]
    {
        // Both sides leave the data in the page cache (no fsync), like the mcap crate alone.
        let w = WriterOptions { compression, compression_level: level, sync: false, ..opts.writer.clone() };
        progress(&format!("writer, {compression} level {level}: mcap crate alone vs recorder write path, 3 runs each"));
        let (mut bases, mut ours) = (Vec::new(), Vec::new());
        for _ in 0..3 {
            bases.push(baseline_write(&dir.join("baseline.mcap"), &mix, per_cloud, rounds, &w)?);
            ours.push(sink_write(&dir.join("sink.mcap"), &mix, per_cloud, rounds, &w)?);
        }
        let (base, ours) = (median(&mut bases), median(&mut ours));
        let size = std::fs::metadata(dir.join("sink.mcap")).map(|m| m.len()).unwrap_or(0);
        let name = match compression {
            Compression::None => "writer, no compression".to_owned(),
            c => format!("writer, {c} level {level}"),
        };
        rows.push(Row::new(
            name,
            ours,
            "MB/s",
            format!(
                "mcap crate alone {base:.0} MB/s -> ratio {:.2} (medians of 3); {:.0} MB of messages, file {:.2}x smaller",
                ours / base,
                (rounds * round) as f64 / 1e6,
                (rounds * round) as f64 / size.max(1) as f64
            ),
        ));
        if compression == Compression::Zstd && level == opts.writer.compression_level {
            progress("reading it back: inspect (the scanner of replay and recovery) vs the mcap crate's MessageReader");
            let (mut bases, mut ours) = (Vec::new(), Vec::new());
            for _ in 0..3 {
                bases.push(baseline_read(&dir.join("sink.mcap"))?);
                let t = Instant::now();
                let r = crate::inspect::inspect(&dir.join("sink.mcap"))?;
                ours.push(r.message_bytes() as f64 / 1e6 / t.elapsed().as_secs_f64());
            }
            let (base, ours) = (median(&mut bases), median(&mut ours));
            rows.push(Row::new(
                format!("read back (inspect), {compression} level {level}"),
                ours,
                "MB/s",
                format!(
                    "mcap crate's MessageReader {base:.0} MB/s -> ratio {:.2} (medians of 3); with every CRC checked",
                    ours / base
                ),
            ));
        }
    }
    progress(&format!(
        "zenoh stream: {} clouds/s + {} small msg/s for {} s",
        opts.clouds_hz,
        opts.clouds_hz * per_cloud as f64,
        opts.stream_s
    ));
    let stream_file = dir.join("stream.mcap");
    let s = stream(&stream_file, &mix, per_cloud, Some(opts.clouds_hz), opts.stream_s, &opts.writer)?;
    rows.push(Row::new(
        format!("stream {} clouds/s + {} small/s: lost", opts.clouds_hz, opts.clouds_hz * per_cloud as f64),
        s.published.saturating_sub(s.in_file) as f64,
        "messages",
        format!(
            "{} published -> {} written (recorder count) -> {} in the file; achieved {:.1} clouds/s + {:.0} small/s ({:.1} MB/s); queue peak {}, {} backpressure waits",
            s.published,
            s.recorded,
            s.in_file,
            s.clouds_hz,
            s.small_hz,
            s.published_bytes as f64 / 1e6 / s.wall_s,
            crate::format_bytes(s.peak_queue),
            s.waits
        ),
    ));
    // Replay: an evenly spaced schedule of the same mix (the replayer's own precision), then the
    // stream's recording (its receive times include the bursts in which Zenoh delivered it).
    let even = dir.join("even.mcap");
    {
        let w = WriterOptions { overwrite: true, sync: false, ..opts.writer.clone() };
        let mut sink = McapSink::new(&even, w, &[], BTreeMap::new())?;
        let period = 1e9 / opts.clouds_hz;
        let gap = period / (per_cloud + 1) as f64;
        let n = (opts.stream_s * opts.clouds_hz) as usize;
        for (k, (key, payload)) in
            std::iter::repeat_with(|| mix.iter(per_cloud)).flatten().take(n * (per_cloud + 1)).enumerate()
        {
            let (i, j) = (k / (per_cloud + 1), k % (per_cloud + 1));
            let t = 1_000_000_000 + (i as f64 * period + j as f64 * gap) as u64;
            sink.write(key, t, payload, None)?;
        }
        sink.finish(BTreeMap::new())?;
    }
    // The rows above leave gigabytes of page cache being written back; timing the replay while
    // the kernel does that measures the disk, so let it finish first.
    progress("waiting for the page cache to reach the disk (sync) before timing the replay");
    let _ = std::process::Command::new("sync").status();
    for (what, file) in [("evenly spaced schedule", &even), ("the stream's recording", &stream_file)] {
        progress(&format!("replay in real time: {what}"));
        let (r, received) = replay_timing(file)?;
        rows.push(Row::new(
            format!("replay timing error p99, {what}"),
            r.timing.p99_us,
            "us",
            format!(
                "p50 {:.0} us, max {:.0} us over {} messages at {:.0} msg/s; a subscriber received {} of {}",
                r.timing.p50_us,
                r.timing.max_us,
                r.timing.samples,
                r.published as f64 / r.wall_s.max(1e-9),
                received,
                r.published
            ),
        ));
    }
    // Last: what it leaves behind (gigabytes through Zenoh's buffers) disturbs timings after it.
    progress(&format!("zenoh flat out: clouds as fast as possible for {} s, {}", opts.max_s, opts.writer.compression));
    let max_file = dir.join("max.mcap");
    let m = stream(&max_file, &mix, per_cloud, None, opts.max_s, &opts.writer)?;
    rows.push(Row::new(
        format!("sustained record rate over zenoh, {}", opts.writer.compression),
        m.recorded_bytes as f64 / 1e6 / m.wall_s,
        "MB/s",
        format!(
            "target >= 150; clouds published flat out: {} -> {} in the file (lost {}), {:.0} clouds/s; publisher, zenoh and recorder share the cores",
            m.published,
            m.in_file,
            m.published.saturating_sub(m.in_file),
            m.clouds_hz
        ),
    ));
    let _ = std::fs::remove_file(&max_file);
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::header_stamp_ns;

    #[test]
    fn synthetic_clouds_are_lidar_sized_and_deterministic() {
        let a = synthetic_cloud(3, 7500, 5, "f");
        assert_eq!(a.data.len(), 7500 * 12);
        assert_eq!(a, synthetic_cloud(3, 7500, 5, "f"));
        assert_ne!(a.data, synthetic_cloud(4, 7500, 5, "f").data);
        let bytes = a.to_cdr().expect("cdr");
        assert!((90_000..91_000).contains(&bytes.len()), "{}", bytes.len());
        assert_eq!(header_stamp_ns(&bytes), Some(5));
    }
}
