//! `dynav replay FILE`: republishes a recording on the bus with its original timing ([`run`]).
//!
//! Each message goes out on its channel's topic (the Zenoh key it was recorded from; a ROS
//! topic from another recorder without its leading `/`, as zenoh-bridge-ros2dds maps it) at
//! `start + (log_time - first_log_time) / rate`; `rate = 0` publishes as fast as possible.
//! Publishers block rather than drop (a replay is for looking at, so nothing is lost on the way
//! out), commands and status at high priority as the services publish them (but not
//! `express`: batching keeps small puts from waiting on the link, which keeps the schedule). The scheduling
//! error of every publication (actual - intended send time) is measured and summarised.
//!
//! The file is streamed (a reader thread decompresses ahead, a bounded queue of messages in
//! memory) in file order, which is log-time order
//! for files the recorder wrote; a message earlier than its predecessor is sent at once and
//! counted.

use crate::reader::{scan, Problem, ScanOutcome, Visitor};
use crate::types::Reliability;
use crate::{RecorderError, Stop};
use dynav_proto::bus::{BusConfig, ZenohContext, ZenohError};
use mcap::records::{Channel, MessageHeader};
use std::collections::{BTreeMap, HashMap};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::key_expr::KeyExpr;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Everything `dynav replay` needs.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// The recording.
    pub file: PathBuf,
    /// Speed factor: 1 = as recorded, 2 = twice as fast, 0 = as fast as possible.
    pub rate: f64,
    /// Start over at the end, until stopped.
    pub looped: bool,
    /// Replay only topics matching one of these key expressions (empty: all).
    pub keys: Vec<String>,
    /// Skip the first part of the recording (offset from its first message).
    pub start: Option<Duration>,
    /// Stop at this offset from its first message.
    pub end: Option<Duration>,
    /// How to join the bus.
    pub bus: BusConfig,
    /// How long to wait, before the first message, for a subscriber to match (so that the
    /// first messages are not published into the void while declarations propagate).
    pub settle: Duration,
}

impl ReplayConfig {
    /// Defaults: real time, once, every topic, a loopback peer, 2 s settle.
    pub fn new(file: impl Into<PathBuf>) -> Self {
        Self {
            file: file.into(),
            rate: 1.0,
            looped: false,
            keys: Vec::new(),
            start: None,
            end: None,
            bus: BusConfig::default(),
            settle: Duration::from_secs(2),
        }
    }
}

/// Summary statistics of the scheduling error.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimingStats {
    /// Publications measured.
    pub samples: u64,
    /// Median |error|, microseconds.
    pub p50_us: f64,
    /// 99th percentile |error|, microseconds.
    pub p99_us: f64,
    /// Largest |error|, microseconds.
    pub max_us: f64,
    /// Mean signed error (positive = late), microseconds.
    pub mean_us: f64,
}

impl TimingStats {
    /// From signed errors in nanoseconds.
    pub fn from_errors(errors: &mut [i64]) -> Self {
        if errors.is_empty() {
            return TimingStats::default();
        }
        let mean = errors.iter().map(|&e| e as f64).sum::<f64>() / errors.len() as f64;
        let mut abs: Vec<u64> = errors.iter().map(|e| e.unsigned_abs()).collect();
        abs.sort_unstable();
        let q = |p: f64| abs[((abs.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
        TimingStats {
            samples: abs.len() as u64,
            p50_us: q(0.5),
            p99_us: q(0.99),
            max_us: abs[abs.len() - 1] as f64 / 1e3,
            mean_us: mean / 1e3,
        }
    }
}

/// What a replay did.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Messages published.
    pub published: u64,
    /// Payload bytes published.
    pub bytes: u64,
    /// Per topic: (messages, bytes).
    pub per_topic: BTreeMap<String, (u64, u64)>,
    /// Passes over the file.
    pub loops: u64,
    /// Messages left out by the key filter or the time window.
    pub skipped: u64,
    /// Messages earlier than their predecessor (sent at once).
    pub out_of_order: u64,
    /// Scheduling error (none when `rate = 0`).
    pub timing: TimingStats,
    /// Recorded time covered, seconds (one pass).
    pub recorded_s: f64,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// Damage found in the file (what could be read was replayed).
    pub problems: Vec<String>,
    /// No subscriber matched within the settle time.
    pub no_subscriber: bool,
    /// Topics that are not Zenoh keys (even without a leading `/`), left out.
    pub unreplayable_topics: Vec<String>,
}

impl ReplayReport {
    /// A summary for the terminal.
    pub fn format(&self) -> String {
        let mut s = format!(
            "replayed {} messages ({}) on {} topics in {:.2} s wall for {:.2} s recorded, {} pass(es); {} skipped, {} out of order\n",
            self.published,
            crate::format_bytes(self.bytes),
            self.per_topic.len(),
            self.wall_s,
            self.recorded_s,
            self.loops,
            self.skipped,
            self.out_of_order
        );
        if self.timing.samples > 0 {
            s.push_str(&format!(
                "timing error (actual - scheduled send time) over {} messages: p50 {:.0} us, p99 {:.0} us, max {:.0} us, mean {:+.0} us\n",
                self.timing.samples, self.timing.p50_us, self.timing.p99_us, self.timing.max_us, self.timing.mean_us
            ));
        }
        if self.no_subscriber {
            s.push_str("note: no subscriber matched before the first message\n");
        }
        for t in &self.unreplayable_topics {
            s.push_str(&format!("not replayed (not a Zenoh key): {t}\n"));
        }
        for p in &self.problems {
            s.push_str(&format!("file problem: {p}\n"));
        }
        s
    }
}

struct Player<'a> {
    cfg: &'a ReplayConfig,
    session: &'a zenoh::Session,
    stop: &'a Stop,
    filters: Vec<KeyExpr<'static>>,
    publishers: HashMap<u16, Option<(String, zenoh::pubsub::Publisher<'static>)>>,
    first_log: Option<u64>,
    /// Wall instant that the window start maps to.
    origin: Option<Instant>,
    /// Log time that `origin` stands for.
    origin_log: u64,
    last_log: u64,
    window_end_log: u64,
    errors: Vec<i64>,
    report: ReplayReport,
    error: Option<RecorderError>,
    settled: bool,
}

const MAX_TIMING_SAMPLES: usize = 10_000_000;

impl Player<'_> {
    fn publisher_for(&mut self, c: &Channel) -> Result<(), RecorderError> {
        // A ROS topic (`/lidar/points`, from another recorder) goes out on the key that
        // zenoh-bridge-ros2dds uses for it: the name without its leading slash.
        let Ok(key) = KeyExpr::try_from(c.topic.trim_start_matches('/').to_owned()) else {
            tracing::warn!(topic = c.topic.as_str(), "not replayed: the topic is not a valid Zenoh key");
            self.report.unreplayable_topics.push(c.topic.clone());
            self.publishers.insert(c.id, None);
            return Ok(());
        };
        let wanted = self.filters.is_empty() || self.filters.iter().any(|f| f.includes(&key));
        if !wanted {
            self.publishers.insert(c.id, None);
            return Ok(());
        }
        let best_effort = c.metadata.get("offered_qos_profiles").is_some_and(|q| q.contains("reliability: 2"))
            || Reliability::of_key(&c.topic) == Reliability::BestEffort;
        let b = self.session.declare_publisher(key).congestion_control(CongestionControl::Block);
        let b = if best_effort { b.priority(Priority::DataHigh) } else { b.priority(Priority::InteractiveHigh) };
        let p = b.wait().zenoh(|| format!("declare a publisher on {}", c.topic))?;
        self.publishers.insert(c.id, Some((p.key_expr().to_string(), p)));
        Ok(())
    }

    fn settle(&mut self, id: u16) {
        self.settled = true;
        let Some(Some((_, p))) = self.publishers.get(&id) else { return };
        let deadline = Instant::now() + self.cfg.settle;
        loop {
            if p.matching_status().wait().is_ok_and(|m| m.matching()) {
                return;
            }
            if Instant::now() >= deadline || self.stop.is_stopped() {
                self.report.no_subscriber = true;
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// What the reading thread hands to the publishing one.
enum Event {
    Channel(Channel),
    Message(MessageHeader, Vec<u8>),
}

/// Reads the file on its own thread, so that decompressing the next chunk never delays a
/// publication.
struct Feeder(mpsc::SyncSender<Event>);

impl Visitor for Feeder {
    fn channel(&mut self, c: &Channel) {
        let _ = self.0.send(Event::Channel(c.clone()));
    }
    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> ControlFlow<()> {
        match self.0.send(Event::Message(*h, data.to_vec())) {
            Ok(()) => ControlFlow::Continue(()),
            Err(_) => ControlFlow::Break(()),
        }
    }
}

/// One pass over the file: a reader thread scans ahead (up to 1024 messages), this thread
/// publishes on schedule.
fn play_pass(file: &Path, player: &mut Player<'_>) -> Result<ScanOutcome, RecorderError> {
    let (tx, rx) = mpsc::sync_channel(1024);
    let path = file.to_owned();
    let reader = std::thread::Builder::new()
        .name("replay-reader".into())
        .spawn(move || scan(&path, &mut Feeder(tx)))
        .map_err(RecorderError::io(file))?;
    for event in &rx {
        let flow = match event {
            Event::Channel(c) => {
                player.channel(&c);
                ControlFlow::Continue(())
            }
            Event::Message(h, data) => player.message(&h, &data),
        };
        if flow.is_break() {
            break;
        }
    }
    drop(rx);
    reader.join().map_err(|_| RecorderError::Panicked("replay reader"))?
}

/// Sleeps until `due`: coarse sleeps, then a short spin for the last stretch.
fn sleep_until(due: Instant, stop: &Stop) {
    const SPIN: Duration = Duration::from_micros(200);
    loop {
        let now = Instant::now();
        if now >= due {
            return;
        }
        let left = due - now;
        if left > Duration::from_millis(50) {
            if stop.wait_timeout(left - Duration::from_millis(20)) {
                return;
            }
        } else if left > SPIN {
            std::thread::sleep(left - SPIN);
        } else {
            std::hint::spin_loop();
        }
    }
}

impl Visitor for Player<'_> {
    fn channel(&mut self, c: &Channel) {
        if self.publishers.contains_key(&c.id) || self.error.is_some() {
            return;
        }
        if let Err(e) = self.publisher_for(c) {
            self.error = Some(e);
        }
    }

    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> ControlFlow<()> {
        if self.error.is_some() || self.stop.is_stopped() {
            return ControlFlow::Break(());
        }
        let first = *self.first_log.get_or_insert(h.log_time);
        let start_log = first.saturating_add(self.cfg.start.map_or(0, |d| d.as_nanos() as u64));
        let end_log = self.cfg.end.map(|d| first.saturating_add(d.as_nanos() as u64));
        if h.log_time < start_log {
            self.report.skipped += 1;
            return ControlFlow::Continue(());
        }
        if end_log.is_some_and(|e| h.log_time > e) {
            return ControlFlow::Break(());
        }
        let Some(Some(_)) = self.publishers.get(&h.channel_id) else {
            self.report.skipped += 1;
            return ControlFlow::Continue(());
        };
        if !self.settled {
            self.settle(h.channel_id);
        }
        if h.log_time < self.last_log {
            self.report.out_of_order += 1;
        }
        self.last_log = self.last_log.max(h.log_time);
        self.window_end_log = self.window_end_log.max(h.log_time);
        let origin = match self.origin {
            Some(o) => o,
            None => {
                self.origin_log = h.log_time;
                let o = Instant::now();
                self.origin = Some(o);
                o
            }
        };
        let due = if self.cfg.rate > 0.0 {
            let offset = h.log_time.saturating_sub(self.origin_log) as f64 * 1e-9 / self.cfg.rate;
            let due = origin + Duration::from_secs_f64(offset);
            sleep_until(due, self.stop);
            Some(due)
        } else {
            None
        };
        let now = Instant::now();
        if let Some(due) = due {
            let err = if now >= due { (now - due).as_nanos() as i64 } else { -((due - now).as_nanos() as i64) };
            if self.errors.len() < MAX_TIMING_SAMPLES {
                self.errors.push(err);
            }
        }
        let Some(Some((topic, p))) = self.publishers.get(&h.channel_id) else { return ControlFlow::Continue(()) };
        if let Err(source) = p.put(data.to_vec()).wait() {
            self.error = Some(ZenohError { what: format!("publish on {topic}"), source }.into());
            return ControlFlow::Break(());
        }
        self.report.published += 1;
        self.report.bytes += data.len() as u64;
        let e = self.report.per_topic.entry(topic.clone()).or_default();
        e.0 += 1;
        e.1 += data.len() as u64;
        ControlFlow::Continue(())
    }
}

/// Replays the file once (or until `stop` with [`ReplayConfig::looped`]).
///
/// # Errors
/// [`RecorderError::Config`] for bad settings, I/O, MCAP and Zenoh errors.
pub fn run(cfg: ReplayConfig, stop: Stop) -> Result<ReplayReport, RecorderError> {
    if !(cfg.rate >= 0.0 && cfg.rate.is_finite()) {
        return Err(RecorderError::Config(format!("rate {} must be >= 0", cfg.rate)));
    }
    if let (Some(s), Some(e)) = (cfg.start, cfg.end) {
        if e <= s {
            return Err(RecorderError::Config("end must be after start".into()));
        }
    }
    let filters = cfg
        .keys
        .iter()
        .map(|k| KeyExpr::try_from(k.clone()).map_err(RecorderError::key_expr("keys", k)))
        .collect::<Result<Vec<_>, _>>()?;
    if !cfg.file.exists() {
        return Err(RecorderError::Io {
            path: cfg.file.clone(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let session = crate::bus::open_session(&cfg.bus)?;
    let started = Instant::now();
    let mut player = Player {
        cfg: &cfg,
        session: &session,
        stop: &stop,
        filters,
        publishers: HashMap::new(),
        first_log: None,
        origin: None,
        origin_log: 0,
        last_log: 0,
        window_end_log: 0,
        errors: Vec::new(),
        report: ReplayReport::default(),
        error: None,
        settled: false,
    };
    loop {
        let outcome = play_pass(&cfg.file, &mut player)?;
        if let Some(e) = player.error.take() {
            return Err(e);
        }
        player.report.loops += 1;
        if player.report.loops == 1 {
            player.report.problems = outcome.problems.iter().map(Problem::to_string).collect();
            let start_log = player.first_log.unwrap_or(0).saturating_add(cfg.start.map_or(0, |d| d.as_nanos() as u64));
            player.report.recorded_s = player.window_end_log.saturating_sub(start_log) as f64 * 1e-9;
        }
        if !cfg.looped || stop.is_stopped() || player.report.published == 0 {
            break;
        }
        // The next pass starts where this one ended on the wall clock, as one continuous stream.
        if let Some(origin) = player.origin {
            let span = player.window_end_log.saturating_sub(player.origin_log) as f64 * 1e-9 / cfg.rate.max(1e-12);
            let period = if cfg.rate > 0.0 { Duration::from_secs_f64(span) } else { Duration::ZERO };
            player.origin = Some(if cfg.rate > 0.0 { origin + period } else { Instant::now() });
        }
        let origin_log = player.first_log.unwrap_or(0).saturating_add(cfg.start.map_or(0, |d| d.as_nanos() as u64));
        player.origin_log = origin_log;
        player.last_log = 0;
        player.window_end_log = 0;
    }
    let mut report = std::mem::take(&mut player.report);
    report.timing = TimingStats::from_errors(&mut player.errors);
    report.wall_s = started.elapsed().as_secs_f64();
    drop(player);
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {e}");
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_stats_are_percentiles_of_absolute_errors() {
        let mut e: Vec<i64> = (1..=100).map(|i| i * 1000).collect();
        e[0] = -500_000;
        let t = TimingStats::from_errors(&mut e);
        assert_eq!(t.samples, 100);
        assert_eq!(t.max_us, 500.0);
        assert_eq!(t.p99_us, 100.0);
        assert!((t.p50_us - 51.0).abs() < 1.01, "{t:?}");
        assert_eq!(TimingStats::from_errors(&mut []), TimingStats::default());
    }
}
