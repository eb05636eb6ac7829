//! `dynav serve`: the policy server (DESIGN §1, §7, §8).
//!
//! For every served policy `{name}`:
//! * `dynav/policy/{name}/act` (queryable): `ActRequest` -> `ActReply`. Queries are decoded and
//!   checked on a Zenoh-facing task and queued; a dedicated inference thread per policy takes
//!   everything queued (up to `max_batch` observations, waiting at most `max_wait` for more after
//!   the first) and runs one batch; a replier thread answers every request of that batch while
//!   the next one runs. Between batches the inference thread swaps in a new model if one is
//!   ready, so each reply comes from one whole model version.
//! * `dynav/policy/{name}/info` (queryable): `PolicyInfo`.
//! * `dynav/policy/{name}/update` (subscribed): `PolicyUpdate` with new ONNX bytes; checked and
//!   swapped in, or refused with the reason on `dynav/policy/{name}/status`.
//! * the model file is watched; a changed file is loaded the same way.
//! * `dynav/policy/{name}/exchange`: a copy of each answered request and its reply
//!   (`ActExchange`), published only while someone (a recorder) subscribes.
//!
//! A query for a policy this server does not serve gets a `STATUS_UNKNOWN_POLICY` reply from a
//! catch-all queryable, which is declared incomplete so that Zenoh prefers any server that does
//! serve the name.

use crate::model::{ModelError, ModelOptions, Outputs, PolicyModel};
use crate::sampling;
use dynav_proto::bus::{BusConfig, OpenError, ZenohContext, ZenohError};
use dynav_proto::cdr;
use dynav_proto::keys::{self, Key, KeyError, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActExchange, ActReply, ActRequest, PolicyInfo, PolicyStatus, PolicyUpdate};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use zenoh::Wait;

/// Errors that stop the server from starting.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A model given at start-up cannot be served.
    #[error("model {name} ({path}): {source}")]
    Model {
        /// Policy name.
        name: String,
        /// File.
        path: String,
        /// Why.
        source: ModelError,
    },
    /// Bad configuration.
    #[error("invalid server config: {0}")]
    Config(String),
    /// A policy name given at start-up cannot be part of a key.
    #[error("invalid server config: policy name {name:?}")]
    PolicyName {
        /// The name.
        name: String,
        /// Why.
        #[source]
        source: KeyError,
    },
    /// A Zenoh key could not be built.
    #[error("cannot build a zenoh key")]
    Key(#[from] KeyError),
    /// A thread of the server could not be started.
    #[error("{what}")]
    Io {
        /// What was being done.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// A blocking task (loading a model) panicked or was cancelled.
    #[error("a model-loading task failed")]
    Task(#[from] tokio::task::JoinError),
    /// The Zenoh session could not be opened.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// A Zenoh call failed (declaring a publisher, a queryable, a subscriber).
    #[error(transparent)]
    Bus(#[from] ZenohError),
}

/// One policy to serve.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSource {
    /// Name it is served under.
    pub name: String,
    /// ONNX file.
    pub path: PathBuf,
}

/// Server settings.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Policies to serve.
    pub models: Vec<ModelSource>,
    /// How to join the bus.
    pub bus: BusConfig,
    /// Most observations in one inference batch.
    pub max_batch: usize,
    /// Longest wait for more requests after the first one of a batch (0 = take what is queued).
    pub max_wait: Duration,
    /// Largest batch one request may carry.
    pub max_request_batch: u32,
    /// Requests queued per policy before new ones are answered `STATUS_OVERLOADED`.
    pub queue_capacity: usize,
    /// ONNX Runtime settings.
    pub options: ModelOptions,
    /// Poll interval of the model-file watcher (`None` = do not watch).
    pub watch: Option<Duration>,
    /// Largest version step one update may take over the served version. A learner counts one
    /// version per update, so a far larger jump is a corrupt or hostile update — accepted, it would
    /// make every legitimate update "not newer" until a restart.
    pub max_version_step: u64,
}

impl ServerConfig {
    /// Defaults for serving `models`: greedy batching up to 256 observations, 1 intra-op thread,
    /// file watching every 500 ms, loopback peer.
    pub fn new(models: Vec<ModelSource>) -> Self {
        Self {
            models,
            bus: BusConfig::default(),
            max_batch: 256,
            max_wait: Duration::ZERO,
            max_request_batch: 4096,
            queue_capacity: 4096,
            options: ModelOptions::default(),
            watch: Some(Duration::from_millis(500)),
            max_version_step: 1_000_000,
        }
    }
}

/// Counters of one served policy.
#[derive(Debug, Default)]
pub struct PolicyStats {
    /// Requests answered with actions.
    pub requests: AtomicU64,
    /// Observations answered.
    pub observations: AtomicU64,
    /// Inference batches run.
    pub batches: AtomicU64,
    /// Requests answered with an error status.
    pub errors: AtomicU64,
    /// Model swaps done.
    pub swaps: AtomicU64,
    /// Models refused.
    pub refused: AtomicU64,
}

struct Job {
    query: zenoh::query::Query,
    request: ActRequest,
    received: Instant,
}

/// What the inference thread is handed, in order: requests, and models to swap in. A swap
/// travels with the requests so that it is applied as soon as it arrives (not at the next
/// request), after everything queued before it.
// Requests are nearly all of the traffic: boxing them to shrink the rare swap's variant would
// only add an allocation per request.
#[allow(clippy::large_enum_variant)]
enum Work {
    Job(Job),
    Swap(Box<PolicyModel>),
}

struct Served {
    name: String,
    jobs: SyncSender<Work>,
    /// The newest version accepted for swapping (it may not be served yet).
    accepted: Mutex<u64>,
    max_version_step: u64,
    stats: Arc<PolicyStats>,
    info: Arc<Mutex<PolicyInfo>>,
    status: zenoh::pubsub::Publisher<'static>,
    path: PathBuf,
}

/// A running server: its counters, and the means to stop it.
pub struct Server {
    served: Arc<HashMap<String, Arc<Served>>>,
    stop: Arc<AtomicBool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server").field("policies", &self.served.keys().collect::<Vec<_>>()).finish()
    }
}

impl Server {
    /// Counters of policy `name`.
    pub fn stats(&self, name: &str) -> Option<Arc<PolicyStats>> {
        self.served.get(name).map(|s| s.stats.clone())
    }

    /// Version being served for `name`.
    pub fn version(&self, name: &str) -> Option<u64> {
        self.served.get(name).and_then(|s| s.info.lock().ok().map(|i| i.version))
    }

    /// Stops every task and thread and waits for them.
    pub async fn shutdown(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.tasks.drain(..) {
            t.abort();
            let _ = t.await;
        }
        // Dropping the job senders ends the inference threads.
        self.served = Arc::new(HashMap::new());
        let threads = std::mem::take(&mut self.threads);
        let _ = tokio::task::spawn_blocking(move || {
            for t in threads {
                let _ = t.join();
            }
        })
        .await;
    }
}

fn encode<T: serde::Serialize>(msg: &T) -> Vec<u8> {
    // Encoding our own well-formed messages cannot fail; an empty payload would be refused by
    // every decoder, which is the honest outcome if it ever did.
    cdr::encode(msg).unwrap_or_default()
}

fn error_reply(policy: &str, status: u8, message: String) -> Vec<u8> {
    encode(&ActReply::error(Header::new(now_ns(), ""), status, policy, message))
}

fn publish_status(s: &Served, event: u8, version: u64, detail: String) {
    match event {
        PolicyStatus::EVENT_REFUSED => tracing::warn!(policy = %s.name, version, "{detail}"),
        _ => tracing::info!(policy = %s.name, version, "{detail}"),
    }
    let msg = PolicyStatus { header: Header::new(now_ns(), ""), policy: s.name.clone(), event, version, detail };
    if let Err(e) = s.status.put(encode(&msg)).wait() {
        tracing::warn!("cannot publish status: {e}");
    }
}

fn info_of(name: &str, m: &PolicyModel, max_batch: u32) -> PolicyInfo {
    let meta = m.meta();
    PolicyInfo {
        header: Header::default(),
        policy: name.to_string(),
        version: meta.version,
        preset: meta.preset.clone(),
        a_max: meta.a_max,
        obs_spec: meta.obs_spec.clone(),
        obs_spec_hash: meta.obs_spec_hash.clone(),
        onnx_sha256: m.sha256().to_string(),
        input_names: m.input_names().to_vec(),
        output_names: m.output_names().to_vec(),
        max_batch,
        served_requests: 0,
        served_observations: 0,
    }
}

/// Checks that `new` may replace the model described by `current` (and, for updates, that it is
/// the version the update claims).
fn check_swap(
    current: &PolicyInfo,
    accepted: u64,
    max_step: u64,
    new: &PolicyModel,
    claimed: Option<u64>,
) -> Result<(), String> {
    let meta = new.meta();
    if meta.obs_spec_hash != current.obs_spec_hash {
        return Err(format!(
            "observation spec hash {} differs from the served model's {} ({} vs {})",
            meta.obs_spec_hash, current.obs_spec_hash, meta.obs_spec, current.obs_spec
        ));
    }
    if let Some(v) = claimed {
        if v != meta.version {
            return Err(format!("the update says version {v} but the model's metadata says {}", meta.version));
        }
    }
    if meta.version <= accepted {
        return Err(format!("version {} is not newer than the served version {accepted}", meta.version));
    }
    if meta.version - accepted > max_step {
        return Err(format!(
            "version {} jumps more than {max_step} versions past the served version {accepted}",
            meta.version
        ));
    }
    if (meta.a_max - current.a_max).abs() > 1e-6 {
        return Err(format!("a_max {} differs from the served model's {}", meta.a_max, current.a_max));
    }
    Ok(())
}

/// Starts serving on `session`. Every model given must load and meet the contract.
pub async fn start(session: &zenoh::Session, cfg: ServerConfig) -> Result<Server, ServerError> {
    if cfg.models.is_empty() {
        return Err(ServerError::Config("no model to serve (models is empty)".into()));
    }
    if cfg.max_batch == 0 || cfg.queue_capacity == 0 || cfg.max_request_batch == 0 {
        return Err(ServerError::Config("max_batch, queue_capacity and max_request_batch must be >= 1".into()));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let mut served = HashMap::new();
    let mut threads = Vec::new();
    let mut exact_queryables = Vec::new();
    for src in &cfg.models {
        if served.contains_key(&src.name) {
            return Err(ServerError::Config(format!("policy name {:?} given twice", src.name)));
        }
        keys::validate_chunk("policy name", &src.name)
            .map_err(|source| ServerError::PolicyName { name: src.name.clone(), source })?;
        let opts = cfg.options.clone();
        let path = src.path.clone();
        let model =
            tokio::task::spawn_blocking(move || PolicyModel::from_file(&path, &opts)).await?.map_err(|source| {
                ServerError::Model { name: src.name.clone(), path: src.path.display().to_string(), source }
            })?;
        if model.meta().name != src.name {
            tracing::info!(
                "model {} was made as {:?} and is served as {:?}",
                src.path.display(),
                model.meta().name,
                src.name
            );
        }
        let info = Arc::new(Mutex::new(info_of(&src.name, &model, cfg.max_request_batch)));
        let model_version = model.meta().version;
        let key = |t| keys::policy(&src.name, t);
        // Status events are rare and an operator (or a test) must see every one: block rather
        // than drop them when the act traffic fills the transmit queue (a put drops by default).
        let status_key = key(PolicyTopic::Status)?;
        let status = session
            .declare_publisher(status_key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .zenoh(|| format!("declare a publisher on {status_key}"))?;
        let exchange_key = key(PolicyTopic::Exchange)?;
        let exchange = session
            .declare_publisher(exchange_key.clone())
            .await
            .zenoh(|| format!("declare a publisher on {exchange_key}"))?;
        let (jobs_tx, jobs_rx) = mpsc::sync_channel(cfg.queue_capacity);
        let stats = Arc::new(PolicyStats::default());
        let (done_tx, done_rx) = mpsc::channel();
        let worker = Worker {
            name: src.name.clone(),
            model,
            jobs: jobs_rx,
            stats: stats.clone(),
            info: info.clone(),
            done: done_tx,
            max_batch: cfg.max_batch,
            max_wait: cfg.max_wait,
        };
        let spawn_error = |thread: &str| {
            let what = format!("cannot start the {thread} thread of policy {:?}", src.name);
            move |source: std::io::Error| ServerError::Io { what, source }
        };
        let replier = Replier { name: src.name.clone(), done: done_rx, stats: stats.clone(), exchange };
        threads.push(
            std::thread::Builder::new()
                .name(format!("dynav-reply-{}", src.name))
                .spawn(move || replier.run())
                .map_err(spawn_error("reply"))?,
        );
        threads.push(
            std::thread::Builder::new()
                .name(format!("dynav-infer-{}", src.name))
                .spawn(move || worker.run())
                .map_err(spawn_error("inference"))?,
        );
        exact_queryables.push((src.name.clone(), key(PolicyTopic::Act)?, key(PolicyTopic::Info)?));
        let accepted = Mutex::new(model_version);
        let s = Served {
            name: src.name.clone(),
            jobs: jobs_tx,
            accepted,
            max_version_step: cfg.max_version_step,
            stats,
            info,
            status,
            path: src.path.clone(),
        };
        let version = s.info.lock().map(|i| i.version).unwrap_or(0);
        publish_status(
            &s,
            PolicyStatus::EVENT_SERVING,
            version,
            format!("serving {} version {version}", src.path.display()),
        );
        served.insert(src.name.clone(), Arc::new(s));
    }
    let served = Arc::new(served);
    let mut tasks = Vec::new();
    let limit = cfg.max_request_batch;

    for (name, act_key, info_key) in exact_queryables {
        let q = session
            .declare_queryable(act_key.clone())
            .complete(true)
            .await
            .zenoh(|| format!("declare a queryable on {act_key}"))?;
        let s = served.get(&name).cloned().ok_or_else(|| ServerError::Config("internal: policy vanished".into()))?;
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                admit(&s, query, limit).await;
            }
        }));
        let q = session
            .declare_queryable(info_key.clone())
            .complete(true)
            .await
            .zenoh(|| format!("declare a queryable on {info_key}"))?;
        let s = served.get(&name).cloned().ok_or_else(|| ServerError::Config("internal: policy vanished".into()))?;
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let mut info = s.info.lock().map(|i| i.clone()).unwrap_or_default();
                info.header = Header::new(now_ns(), "");
                info.served_requests = s.stats.requests.load(Ordering::Relaxed);
                info.served_observations = s.stats.observations.load(Ordering::Relaxed);
                let _ = query.reply(query.key_expr().clone(), encode(&info)).await;
            }
        }));
    }

    // Catch-alls for names this server does not serve (incomplete: real servers win): an answer
    // naming what is served, not silence until the client's timeout.
    tasks.push(catch_all(session, &served, PolicyTopic::Act).await?);
    tasks.push(catch_all(session, &served, PolicyTopic::Info).await?);

    // Updates published by the learner.
    let update_keys = keys::every_policy(PolicyTopic::Update);
    let updates =
        session.declare_subscriber(update_keys.clone()).await.zenoh(|| format!("subscribe to {update_keys}"))?;
    let s3 = served.clone();
    let opts = cfg.options.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(sample) = updates.recv_async().await {
            let Ok(Key::Policy { name, .. }) = Key::parse(sample.key_expr().as_str()) else { continue };
            let Some(s) = s3.get(&name).cloned() else { continue };
            let bytes = sample.payload().to_bytes().into_owned();
            let opts = opts.clone();
            let _ = tokio::task::spawn_blocking(move || apply_update(&s, &bytes, &opts)).await;
        }
    }));

    // File watchers.
    if let Some(every) = cfg.watch {
        for s in served.values().cloned() {
            let opts = cfg.options.clone();
            let stop = stop.clone();
            tasks.push(tokio::spawn(async move {
                let stamp = |p: &PathBuf| std::fs::metadata(p).ok().map(|m| (m.modified().ok(), m.len()));
                let mut seen = stamp(&s.path);
                let mut pending: Option<(Option<SystemTime>, u64)> = None;
                while !stop.load(Ordering::SeqCst) {
                    tokio::time::sleep(every).await;
                    let now = stamp(&s.path);
                    if now == seen || now.is_none() {
                        pending = None;
                        continue;
                    }
                    // Load only once the file stopped changing for one interval (writers finish).
                    if pending != now {
                        pending = now;
                        continue;
                    }
                    seen = now;
                    pending = None;
                    let s = s.clone();
                    let opts = opts.clone();
                    let _ = tokio::task::spawn_blocking(move || apply_file(&s, &opts)).await;
                }
            }));
        }
    }
    Ok(Server { served, stop, tasks, threads })
}

/// Answers `dynav/policy/*/{topic}` queries for names this server does not serve: `act` with an
/// `ActReply` of status `STATUS_UNKNOWN_POLICY`, anything else with a Zenoh error reply.
async fn catch_all(
    session: &zenoh::Session,
    served: &Arc<HashMap<String, Arc<Served>>>,
    topic: PolicyTopic,
) -> Result<tokio::task::JoinHandle<()>, ServerError> {
    let key = keys::every_policy(topic);
    let q = session
        .declare_queryable(key.clone())
        .complete(false)
        .await
        .zenoh(|| format!("declare the catch-all queryable on {key}"))?;
    let served = served.clone();
    Ok(tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            let name = match Key::parse(query.key_expr().as_str()) {
                Ok(Key::Policy { name, .. }) => name,
                _ => continue,
            };
            if served.contains_key(&name) {
                continue; // its own queryable answers
            }
            let mut have: Vec<&String> = served.keys().collect();
            have.sort();
            let msg = format!("no policy named {name:?} is served here (this server serves {have:?})");
            let _ = if topic == PolicyTopic::Act {
                query.reply(query.key_expr().clone(), error_reply(&name, ActReply::STATUS_UNKNOWN_POLICY, msg)).await
            } else {
                query.reply_err(msg.into_bytes()).await
            };
        }
    }))
}

fn apply_candidate(s: &Served, model: Result<PolicyModel, ModelError>, claimed: Option<u64>, what: &str) {
    let current = match s.info.lock() {
        Ok(i) => i.clone(),
        Err(_) => return,
    };
    let model = match model {
        Ok(m) => m,
        Err(e) => {
            s.stats.refused.fetch_add(1, Ordering::Relaxed);
            publish_status(
                s,
                PolicyStatus::EVENT_REFUSED,
                claimed.unwrap_or(0),
                format!("refused {what}: {e}; still serving version {}", current.version),
            );
            return;
        }
    };
    // Checked and queued under one lock, so two candidates cannot both pass against the same
    // version and swap in out of order.
    let Ok(mut accepted) = s.accepted.lock() else { return };
    if let Err(e) = check_swap(&current, *accepted, s.max_version_step, &model, claimed) {
        s.stats.refused.fetch_add(1, Ordering::Relaxed);
        publish_status(
            s,
            PolicyStatus::EVENT_REFUSED,
            model.meta().version,
            format!("refused {what}: {e}; still serving version {}", current.version),
        );
        return;
    }
    let version = model.meta().version;
    if s.jobs.send(Work::Swap(Box::new(model))).is_err() {
        return; // shutting down
    }
    *accepted = version;
    drop(accepted);
    publish_status(s, PolicyStatus::EVENT_LOADED, version, format!("loaded {what}: version {version}"));
}

fn apply_update(s: &Served, payload: &[u8], opts: &ModelOptions) {
    let update: PolicyUpdate = match cdr::decode(payload) {
        Ok(u) => u,
        Err(e) => {
            s.stats.refused.fetch_add(1, Ordering::Relaxed);
            publish_status(s, PolicyStatus::EVENT_REFUSED, 0, format!("refused an update: not a PolicyUpdate: {e}"));
            return;
        }
    };
    let what = format!("update version {}", update.version);
    let digest = crate::runtime::sha256_bytes(&update.onnx);
    if !update.sha256.is_empty() && !update.sha256.eq_ignore_ascii_case(&digest) {
        s.stats.refused.fetch_add(1, Ordering::Relaxed);
        publish_status(
            s,
            PolicyStatus::EVENT_REFUSED,
            update.version,
            format!("refused {what}: SHA-256 {digest} of the ONNX bytes does not match the update's {}", update.sha256),
        );
        return;
    }
    apply_candidate(s, PolicyModel::from_bytes(&update.onnx, opts), Some(update.version), &what);
}

fn apply_file(s: &Served, opts: &ModelOptions) {
    let what = format!("changed file {}", s.path.display());
    apply_candidate(s, PolicyModel::from_file(&s.path, opts), None, &what);
}

/// Decodes and checks one act query; queues it or answers the error.
async fn admit(s: &Served, query: zenoh::query::Query, limit: u32) {
    let received = Instant::now();
    let refuse = |status: u8, msg: String| {
        s.stats.errors.fetch_add(1, Ordering::Relaxed);
        error_reply(&s.name, status, msg)
    };
    let bytes = match query.payload() {
        Some(p) => p.to_bytes(),
        None => {
            let r = refuse(ActReply::STATUS_BAD_REQUEST, "empty query: the payload must be a CDR ActRequest".into());
            let _ = query.reply(query.key_expr().clone(), r).await;
            return;
        }
    };
    let checked = cdr::decode::<ActRequest>(&bytes)
        .map_err(|e| format!("malformed ActRequest: {e}"))
        .and_then(|r| r.validate().map(|_| r).map_err(|e| e.to_string()))
        .and_then(|r| {
            if r.batch > limit {
                Err(format!("batch {} exceeds this server's limit of {limit} observations per request", r.batch))
            } else if !r.policy.is_empty() && r.policy != s.name {
                Err(format!("request names policy {:?} but was sent to {:?}", r.policy, s.name))
            } else {
                Ok(r)
            }
        });
    let request = match checked {
        Ok(r) => r,
        Err(msg) => {
            let r = refuse(ActReply::STATUS_BAD_REQUEST, msg);
            let _ = query.reply(query.key_expr().clone(), r).await;
            return;
        }
    };
    let (status, msg, work) = match s.jobs.try_send(Work::Job(Job { query, request, received })) {
        Ok(()) => return,
        Err(TrySendError::Full(w)) => (ActReply::STATUS_OVERLOADED, "the server's queue is full; retry later", w),
        Err(TrySendError::Disconnected(w)) => (ActReply::STATUS_INTERNAL, "the server is shutting down", w),
    };
    if let Work::Job(job) = work {
        let r = refuse(status, msg.into());
        let _ = job.query.reply(job.query.key_expr().clone(), r).await;
    }
}

struct Worker {
    name: String,
    model: PolicyModel,
    jobs: Receiver<Work>,
    stats: Arc<PolicyStats>,
    info: Arc<Mutex<PolicyInfo>>,
    done: mpsc::Sender<Done>,
    max_batch: usize,
    max_wait: Duration,
}

/// One finished batch, handed from the inference thread to the replier thread so that the next
/// batch's inference overlaps with encoding and sending this one's replies.
struct Done {
    jobs: Vec<Job>,
    result: Result<Outputs, String>,
    version: u64,
    a_max: f32,
    started: Instant,
    inference_ns: u64,
}

struct Replier {
    name: String,
    done: Receiver<Done>,
    stats: Arc<PolicyStats>,
    exchange: zenoh::pubsub::Publisher<'static>,
}

impl Replier {
    fn run(self) {
        let mut exchange_check = Instant::now() - Duration::from_secs(1);
        let mut recording = false;
        while let Ok(d) = self.done.recv() {
            if exchange_check.elapsed() > Duration::from_millis(200) {
                recording = self.exchange.matching_status().wait().map(|m| m.matching()).unwrap_or(false);
                exchange_check = Instant::now();
            }
            let mut offset = 0usize;
            for job in d.jobs {
                let k = job.request.batch as usize;
                let reply = match &d.result {
                    Ok(out) => {
                        self.stats.requests.fetch_add(1, Ordering::Relaxed);
                        self.stats.observations.fetch_add(k as u64, Ordering::Relaxed);
                        let r = reply_for(&self.name, d.version, d.a_max, &job, out, offset, d.started, d.inference_ns);
                        offset += k;
                        r
                    }
                    Err(e) => {
                        self.stats.errors.fetch_add(1, Ordering::Relaxed);
                        ActReply::error(Header::new(now_ns(), ""), ActReply::STATUS_INTERNAL, &self.name, e.clone())
                    }
                };
                if let Err(e) = job.query.reply(job.query.key_expr().clone(), encode(&reply)).wait() {
                    tracing::debug!("reply failed (client gone?): {e}");
                }
                if recording {
                    let ex = ActExchange { request: job.request, reply };
                    let _ = self.exchange.put(encode(&ex)).wait();
                }
            }
        }
    }
}

impl Worker {
    fn run(mut self) {
        let mut carry: Option<Job> = None;
        let (mut maps, mut states, mut commands) = (Vec::new(), Vec::new(), Vec::new());
        loop {
            let first = match carry.take() {
                Some(j) => j,
                None => match self.jobs.recv() {
                    Ok(Work::Job(j)) => j,
                    Ok(Work::Swap(m)) => {
                        self.swap(*m);
                        continue;
                    }
                    Err(_) => return,
                },
            };
            let mut batch = vec![first];
            let mut n: usize = batch[0].request.batch as usize;
            let deadline = batch[0].received + self.max_wait;
            let mut swap = None;
            while n < self.max_batch {
                let next = match self.jobs.try_recv() {
                    Ok(w) => Some(w),
                    Err(TryRecvError::Disconnected) => None,
                    Err(TryRecvError::Empty) => {
                        let left = deadline.saturating_duration_since(Instant::now());
                        if left.is_zero() {
                            None
                        } else {
                            self.jobs.recv_timeout(left).ok()
                        }
                    }
                };
                let j = match next {
                    Some(Work::Job(j)) => j,
                    // The batch so far was asked of the model served until now.
                    Some(Work::Swap(m)) => {
                        swap = Some(m);
                        break;
                    }
                    None => break,
                };
                if n + j.request.batch as usize > self.max_batch {
                    carry = Some(j);
                    break;
                }
                n += j.request.batch as usize;
                batch.push(j);
            }
            self.serve(batch, n, &mut maps, &mut states, &mut commands);
            if let Some(m) = swap {
                self.swap(*m);
            }
        }
    }

    /// Serves `m` from now on; `info` reports it at once.
    fn swap(&mut self, m: PolicyModel) {
        let version = m.meta().version;
        if let Ok(mut info) = self.info.lock() {
            let max_batch = info.max_batch;
            *info = info_of(&self.name, &m, max_batch);
        }
        self.model = m;
        self.stats.swaps.fetch_add(1, Ordering::Relaxed);
        tracing::debug!(policy = %self.name, version, "swapped in");
    }

    fn serve(
        &mut self,
        batch: Vec<Job>,
        n: usize,
        maps: &mut Vec<f32>,
        states: &mut Vec<f32>,
        commands: &mut Vec<f32>,
    ) {
        maps.clear();
        states.clear();
        commands.clear();
        for j in &batch {
            maps.extend_from_slice(&j.request.obstacle_map);
            states.extend_from_slice(&j.request.state);
            commands.extend_from_slice(&j.request.command);
        }
        let started = Instant::now();
        let result = self.model.run(n, maps, states, commands).map_err(|e| e.to_string());
        let inference_ns = started.elapsed().as_nanos() as u64;
        let meta = self.model.meta();
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        let _ = self.done.send(Done {
            jobs: batch,
            result,
            version: meta.version,
            a_max: meta.a_max,
            started,
            inference_ns,
        });
    }
}

#[allow(clippy::too_many_arguments)]
fn reply_for(
    name: &str,
    version: u64,
    a_max: f32,
    job: &Job,
    out: &Outputs,
    offset: usize,
    started: Instant,
    inference_ns: u64,
) -> ActReply {
    let k = job.request.batch as usize;
    let stochastic = job.request.mode == ActRequest::MODE_STOCHASTIC;
    let mut accel = Vec::with_capacity(2 * k);
    let mut log_prob = Vec::with_capacity(k);
    for i in 0..k {
        let o = offset + i;
        let mean = [out.accel_mean[2 * o], out.accel_mean[2 * o + 1]];
        let (a, lp) = if stochastic {
            sampling::sample(mean, out.log_std, &mut sampling::observation_rng(job.request.seed, i as u64))
        } else {
            (mean, sampling::log_prob(mean, mean, out.log_std))
        };
        accel.extend_from_slice(&[a[0] * a_max, a[1] * a_max]);
        log_prob.push(lp);
    }
    ActReply {
        header: Header::new(now_ns(), job.request.header.frame_id.clone()),
        status: ActReply::STATUS_OK,
        error: String::new(),
        policy: name.to_string(),
        policy_version: version,
        batch: job.request.batch,
        agent_ids: job.request.agent_ids.clone(),
        accel,
        log_prob,
        value: out.value[offset..offset + k].to_vec(),
        queue_ns: started.saturating_duration_since(job.received).as_nanos() as u64,
        inference_ns,
    }
}

/// Opens a session and serves until `stop` is asked for (awaits [`dynav_proto::stop::Stop::wait_async`]).
pub async fn run(cfg: ServerConfig, stop: dynav_proto::stop::Stop) -> Result<(), ServerError> {
    let session = dynav_proto::bus::open(&cfg.bus).await?;
    let names: Vec<String> = cfg.models.iter().map(|m| m.name.clone()).collect();
    let server = start(&session, cfg).await?;
    tracing::info!(policies = ?names, "dynav serve ready");
    stop.wait_async().await;
    for name in &names {
        if let Some(s) = server.served.get(name) {
            let version = s.info.lock().map(|i| i.version).unwrap_or(0);
            publish_status(s, PolicyStatus::EVENT_STOPPED, version, "server stopping".into());
        }
    }
    server.shutdown().await;
    let _ = session.close().await;
    Ok(())
}
