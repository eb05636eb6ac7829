//! `dynav record`: a Zenoh subscriber that writes every sample to MCAP ([`run`]).
//!
//! Zenoh delivers samples on its own threads; the subscriber callback only stamps each sample
//! with its receive time and queues it. The calling thread drains the queue into the
//! [`McapSink`]. The queue is bounded in bytes ([`RecordConfig::queue_bytes`]); when the writer
//! falls that far behind, the callback waits (backpressure: reliable publishers slow down,
//! best-effort ones drop at their side), and the wait is counted in the report. Nothing is
//! dropped inside the recorder.
//!
//! Act traffic: queries and replies are not pub/sub samples, so no subscriber sees them. The
//! policy server publishes a copy of each answered request with its reply on
//! `dynav/policy/{name}/exchange` (`dynav_msgs/ActExchange`), which `dynav/**` records like any
//! other key; replaying against a new policy ([`crate::replay`]) reads the observations from it.
//!
//! Metrics and health (the writer is OK) go to [`RecordConfig::metrics`] ([`crate::metrics`]).

use crate::metrics::RecorderMetrics;
use crate::summary::{ChannelStats, FileSummary};
use crate::types::TypeOverride;
use crate::writer::{McapSink, WriterOptions};
use crate::{RecorderError, Stop};
use dynav_proto::bus::{BusConfig, ZenohContext};
use dynav_proto::keys::{Key, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActExchange, PolicyStatus};
use dynav_proto::msg::std_msgs::now_ns;
use dynav_proto::RosMessage;
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use zenoh::key_expr::KeyExpr;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

/// Everything `dynav record` needs.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// Key expressions to subscribe to.
    pub keys: Vec<String>,
    /// Output file (with splitting, `<stem>_<n>.<ext>` beside it).
    pub out: PathBuf,
    /// How the files are written.
    pub writer: WriterOptions,
    /// `--type` overrides for keys outside dynav's key space.
    pub types: Vec<TypeOverride>,
    /// How to join the bus.
    pub bus: BusConfig,
    /// Most bytes of payload queued between Zenoh and the writer before Zenoh is made to wait.
    pub queue_bytes: usize,
    /// Stop by itself after this long (default: until stopped).
    pub duration: Option<Duration>,
    /// Extra `dynav.session` metadata (e.g. the command line).
    pub extra_metadata: BTreeMap<String, String>,
    /// Live counters (messages and bytes written so far), for progress displays and tests.
    pub progress: Progress,
    /// Where the recorder records its Prometheus metrics and health (register it to expose them;
    /// the default is registered nowhere).
    pub metrics: RecorderMetrics,
}

/// Counters a running recorder updates as it writes; clone it to watch a recording.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    messages: Arc<AtomicU64>,
    bytes: Arc<AtomicU64>,
}

impl Progress {
    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages.load(Ordering::Relaxed)
    }
    /// Payload bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }
    fn add(&self, bytes: usize) {
        self.messages.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
    }
}

impl RecordConfig {
    /// Defaults: `dynav/**`, zstd, a loopback peer, 512 MiB of queue, no time limit.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        Self {
            keys: vec![dynav_proto::keys::ALL.to_owned()],
            out: out.into(),
            writer: WriterOptions::default(),
            types: Vec::new(),
            bus: BusConfig::default(),
            queue_bytes: 512 << 20,
            duration: None,
            extra_metadata: BTreeMap::new(),
            progress: Progress::default(),
            metrics: RecorderMetrics::default(),
        }
    }
}

/// A key recorded without a type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownKey {
    /// The key.
    pub key: String,
    /// Why its type is unknown.
    pub reason: String,
    /// Message encoding guessed from the payload.
    pub encoding: String,
    /// Messages recorded.
    pub count: u64,
}

/// What a recording did.
#[derive(Debug, Clone, Default)]
pub struct RecordReport {
    /// The files written.
    pub files: Vec<FileSummary>,
    /// Per-key statistics.
    pub channels: Vec<ChannelStats>,
    /// Messages written.
    pub messages: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// Keys recorded as raw bytes because their type is unknown.
    pub unknown_keys: Vec<UnknownKey>,
    /// Zenoh delete samples (no payload), not recorded.
    pub deletes_ignored: u64,
    /// Times the Zenoh callback had to wait for the writer (queue full).
    pub backpressure_waits: u64,
    /// Largest queue, bytes.
    pub peak_queue_bytes: u64,
    /// Policies seen on the bus, with the versions that answered or were announced.
    pub policies: BTreeMap<String, BTreeSet<u64>>,
    /// Wall time recorded, seconds.
    pub wall_s: f64,
}

impl RecordReport {
    /// A summary for the terminal.
    pub fn format(&self) -> String {
        let mut s = String::new();
        for f in &self.files {
            s.push_str(&format!(
                "wrote {}: {} messages, {} chunks, {}\n",
                f.path.display(),
                f.messages,
                f.chunks,
                crate::format_bytes(f.bytes_on_disk)
            ));
        }
        let mb_s = self.bytes as f64 / 1e6 / self.wall_s.max(1e-9);
        s.push_str(&format!(
            "{} messages on {} keys, {} of payload in {:.1} s ({mb_s:.2} MB/s); queue peak {}, {} backpressure waits\n",
            self.messages,
            self.channels.len(),
            crate::format_bytes(self.bytes),
            self.wall_s,
            crate::format_bytes(self.peak_queue_bytes),
            self.backpressure_waits,
        ));
        for (name, versions) in &self.policies {
            let v: Vec<String> = versions.iter().map(u64::to_string).collect();
            s.push_str(&format!("policy {name}: versions {}\n", v.join(", ")));
        }
        if self.deletes_ignored > 0 {
            s.push_str(&format!("{} Zenoh delete samples ignored (no payload)\n", self.deletes_ignored));
        }
        for u in &self.unknown_keys {
            s.push_str(&format!(
                "recorded without a type (raw bytes, encoding {:?}): {} x{}: {}\n",
                u.encoding, u.key, u.count, u.reason
            ));
        }
        s
    }
}

struct Item {
    log_ns: u64,
    sample: Sample,
}

#[derive(Default)]
struct QueueState {
    items: VecDeque<Item>,
    bytes: usize,
    closed: bool,
}

/// The byte-bounded queue between Zenoh's threads and the writer.
struct Queue {
    state: Mutex<QueueState>,
    not_empty: Condvar,
    not_full: Condvar,
    cap: usize,
    waits: AtomicU64,
    peak: AtomicU64,
    metrics: RecorderMetrics,
}

impl Queue {
    fn new(cap: usize, metrics: RecorderMetrics) -> Self {
        Queue {
            state: Mutex::new(QueueState::default()),
            not_empty: Condvar::new(),
            not_full: Condvar::new(),
            cap,
            waits: AtomicU64::new(0),
            peak: AtomicU64::new(0),
            metrics,
        }
    }

    fn push(&self, item: Item) {
        let size = item.sample.payload().len();
        let Ok(mut st) = self.state.lock() else { return };
        if !st.closed && !st.items.is_empty() && st.bytes + size > self.cap {
            self.waits.fetch_add(1, Ordering::Relaxed);
            self.metrics.waited();
            while !st.closed && !st.items.is_empty() && st.bytes + size > self.cap {
                st = match self.not_full.wait(st) {
                    Ok(s) => s,
                    Err(_) => return,
                };
            }
        }
        st.bytes += size;
        st.items.push_back(item);
        self.peak.fetch_max(st.bytes as u64, Ordering::Relaxed);
        self.metrics.queued(st.bytes);
        drop(st);
        self.not_empty.notify_one();
    }

    /// Everything queued, waiting up to `timeout` for something.
    fn pop_all(&self, timeout: Duration, out: &mut VecDeque<Item>) {
        let Ok(mut st) = self.state.lock() else { return };
        if st.items.is_empty() {
            st = match self.not_empty.wait_timeout(st, timeout) {
                Ok((s, _)) => s,
                Err(_) => return,
            };
        }
        std::mem::swap(&mut st.items, out);
        st.bytes = 0;
        self.metrics.queued(0);
        drop(st);
        self.not_full.notify_all();
    }

    /// Makes pushes stop waiting (used at shutdown, so that nothing in flight is lost).
    fn close(&self) {
        if let Ok(mut st) = self.state.lock() {
            st.closed = true;
        }
        self.not_full.notify_all();
    }
}

/// Tracks which policies (and versions) answered or announced themselves.
#[derive(Default)]
struct PolicyWatch {
    seen: BTreeMap<String, BTreeSet<u64>>,
    last_decode: HashMap<String, Instant>,
}

impl PolicyWatch {
    fn observe(&mut self, key: &str, payload: &[u8]) {
        let Ok(Key::Policy { name, topic }) = Key::parse(key) else { return };
        match topic {
            PolicyTopic::Exchange => {
                // An exchange carries every observation of a batch: decode one per second.
                let due = self.last_decode.get(key).is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
                if due {
                    self.last_decode.insert(key.to_owned(), Instant::now());
                    if let Ok(ex) = ActExchange::from_cdr(payload) {
                        if ex.reply.is_ok() {
                            let policy = if ex.reply.policy.is_empty() { name.clone() } else { ex.reply.policy };
                            self.seen.entry(policy).or_default().insert(ex.reply.policy_version);
                        }
                    }
                }
                self.seen.entry(name).or_default();
            }
            PolicyTopic::Status => {
                if let Ok(st) = PolicyStatus::from_cdr(payload) {
                    if st.event == PolicyStatus::EVENT_SERVING || st.event == PolicyStatus::EVENT_LOADED {
                        self.seen.entry(name).or_default().insert(st.version);
                    }
                }
            }
            _ => {
                self.seen.entry(name).or_default();
            }
        }
    }

    fn metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let names: Vec<&str> = self.seen.keys().map(String::as_str).collect();
        m.insert("policies".to_owned(), names.join(","));
        for (name, versions) in &self.seen {
            let v: Vec<String> = versions.iter().map(u64::to_string).collect();
            m.insert(format!("policy.{name}.versions"), v.join(","));
        }
        m
    }
}

fn session_metadata(cfg: &RecordConfig) -> BTreeMap<String, String> {
    let w = &cfg.writer;
    let mut m = BTreeMap::new();
    m.insert("dynav_version".into(), crate::DYNAV_VERSION.into());
    m.insert("hostname".into(), crate::hostname());
    m.insert("started_at".into(), crate::format_utc(now_ns()));
    m.insert("keys".into(), cfg.keys.join(" "));
    m.insert("compression".into(), w.compression.to_string());
    m.insert("compression_level".into(), w.compression_level.to_string());
    m.insert("chunk_size".into(), w.chunk_size.to_string());
    m.insert("flush_interval_s".into(), format!("{}", w.flush_interval.as_secs_f64()));
    if let Some(b) = w.split.max_bytes {
        m.insert("split_size".into(), b.to_string());
    }
    if let Some(d) = w.split.max_duration {
        m.insert("split_duration_s".into(), format!("{}", d.as_secs_f64()));
    }
    m.insert(
        "bus".into(),
        format!("mode={} listen=[{}] connect=[{}]", cfg.bus.mode, cfg.bus.listen.join(","), cfg.bus.connect.join(",")),
    );
    if !cfg.types.is_empty() {
        let t: Vec<String> = cfg.types.iter().map(|o| format!("{}={}", o.key_expr, o.ros_type)).collect();
        m.insert("type_overrides".into(), t.join(" "));
    }
    let config: Vec<String> =
        m.iter().filter(|(k, _)| *k != "hostname" && *k != "started_at").map(|(k, v)| format!("{k}={v}")).collect();
    m.insert("config".into(), config.join("; "));
    for (k, v) in &cfg.extra_metadata {
        m.insert(k.clone(), v.clone());
    }
    m
}

/// Records until `stop` (or [`RecordConfig::duration`]), then finishes the file(s).
///
/// # Errors
/// [`RecorderError::Config`] or [`RecorderError::KeyExpr`] for bad settings or an existing
/// output, [`RecorderError::Open`] if the session cannot be opened, [`RecorderError::Bus`] if a
/// subscriber cannot be declared, I/O and MCAP errors of the output.
pub fn run(cfg: RecordConfig, stop: Stop) -> Result<RecordReport, RecorderError> {
    let metrics = cfg.metrics.clone();
    let result = record(cfg, stop);
    match &result {
        Ok(_) => metrics.finished(),
        Err(e) => {
            metrics.failed(e);
            metrics.session().set_open(false);
        }
    }
    result
}

fn record(cfg: RecordConfig, stop: Stop) -> Result<RecordReport, RecorderError> {
    if cfg.keys.is_empty() {
        return Err(RecorderError::Config("no key expression to record".into()));
    }
    for k in &cfg.keys {
        zenoh::key_expr::KeyExpr::try_from(k.as_str()).map_err(RecorderError::key_expr("keys", k))?;
    }
    let mut sink = McapSink::new(&cfg.out, cfg.writer.clone(), &cfg.types, session_metadata(&cfg))?;
    let session = crate::bus::open_session(&cfg.bus)?;
    cfg.metrics.session().set_open(true);
    let queue = Arc::new(Queue::new(cfg.queue_bytes.max(1 << 20), cfg.metrics.clone()));
    let mut subscribers = Vec::new();
    let mut earlier: Vec<KeyExpr<'static>> = Vec::new();
    for k in &cfg.keys {
        let q = queue.clone();
        // A sample matching several key expressions reaches several subscribers: only the
        // first of them records it.
        let before = earlier.clone();
        let sub = session
            .declare_subscriber(k.clone())
            .callback(move |sample| {
                if !before.iter().any(|ke| ke.intersects(sample.key_expr())) {
                    q.push(Item { log_ns: now_ns(), sample });
                }
            })
            .wait()
            .zenoh(|| format!("subscribe to {k}"))?;
        subscribers.push(sub);
        earlier.push(KeyExpr::try_from(k.clone()).map_err(RecorderError::key_expr("keys", k))?);
    }
    tracing::info!(keys = %cfg.keys.join(" "), out = %cfg.out.display(), "recording");
    cfg.metrics.writing();
    let started = Instant::now();
    let mut report = RecordReport::default();
    let mut policies = PolicyWatch::default();
    let mut batch = VecDeque::new();
    let mut draining = false;
    loop {
        let timeout = sink.next_tick_in().clamp(Duration::from_millis(1), Duration::from_millis(100));
        queue.pop_all(timeout, &mut batch);
        let had = !batch.is_empty();
        for item in batch.drain(..) {
            if item.sample.kind() == SampleKind::Delete {
                report.deletes_ignored += 1;
                cfg.metrics.delete_dropped();
                continue;
            }
            let key = item.sample.key_expr().as_str();
            let payload = item.sample.payload().to_bytes();
            if sink.knows(key) {
                sink.write(key, item.log_ns, &payload, None)?;
            } else {
                let encoding = item.sample.encoding().to_string();
                sink.write(key, item.log_ns, &payload, Some(&encoding))?;
            }
            cfg.progress.add(payload.len());
            cfg.metrics.wrote(payload.len());
            if key.starts_with("dynav/policy/") {
                policies.observe(key, &payload);
            }
        }
        sink.tick()?;
        if draining {
            if !had {
                break;
            }
            continue;
        }
        let timed_out = cfg.duration.is_some_and(|d| started.elapsed() >= d);
        if stop.is_stopped() || timed_out {
            // Let in-flight callbacks finish without waiting, stop new samples, then drain.
            queue.close();
            for s in subscribers.drain(..) {
                if let Err(e) = s.undeclare().wait() {
                    tracing::warn!("undeclaring a subscriber: {e}");
                }
            }
            draining = true;
        }
    }
    report.wall_s = started.elapsed().as_secs_f64();
    report.messages = sink.messages();
    let mut end = policies.metadata();
    end.insert("wall_s".into(), format!("{:.3}", report.wall_s));
    let unknown: Vec<String> = sink.channels().filter(|c| c.ros_type.is_none()).map(|c| c.key.clone()).collect();
    end.insert("untyped_keys".into(), unknown.join(" "));
    let (files, channels) = sink.finish(end)?;
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {e}");
    }
    cfg.metrics.session().set_open(false);
    report.bytes = channels.iter().map(|c| c.bytes).sum();
    report.unknown_keys = channels
        .iter()
        .filter(|c| c.ros_type.is_none())
        .map(|c| UnknownKey {
            key: c.key.clone(),
            reason: c.unknown_reason.clone().unwrap_or_default(),
            encoding: c.message_encoding.clone(),
            count: c.count,
        })
        .collect();
    report.files = files;
    report.channels = channels;
    report.backpressure_waits = queue.waits.load(Ordering::Relaxed);
    report.peak_queue_bytes = queue.peak.load(Ordering::Relaxed);
    report.policies = policies.seen;
    Ok(report)
}
