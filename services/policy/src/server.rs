//! `dynav serve`: the policy server (DESIGN §1, §7, §8).
//!
//! For every served policy `{name}`:
//! * `dynav/policy/{name}/act` (queryable): `ActRequest` -> `ActReply`. Queries are decoded and
//!   checked in the queryable's Zenoh callback and queued; a dedicated inference thread per
//!   policy takes everything queued (up to `max_batch` observations, waiting at most `max_wait`
//!   for more after the first) and runs one batch; it answers the batch itself when nothing
//!   waits behind it, and otherwise a replier thread answers every request of that batch while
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
//!
//! Each job is a submodule: `admission` (the act queryable's callback: decode, check, queue or
//! refuse), `batching` (the inference thread that forms and runs batches and swaps models between
//! them, and the replier thread that answers them while the next one runs), `reload` (updates,
//! the file watch, the swap checks and the status events), `info` (the info queryable and the
//! catch-alls) and [`metrics`] (the Prometheus metrics and the health that `dynav serve
//! --metrics` exposes). Each served policy
//! has one `Served` state that its jobs share behind an `Arc`, and the server's `Shared`
//! state holds them all. This module holds the shared state, the public API, [`start`], which
//! builds the state and starts each job, and [`run`].

mod admission;
mod batching;
mod info;
pub mod metrics;
mod reload;

pub use metrics::ServerMetrics;

use crate::model::{ModelError, ModelOptions, PolicyModel};
use dynav_proto::bus::{BusConfig, OpenError, ZenohError};
use dynav_proto::cdr;
use dynav_proto::keys::{self, KeyError, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActReply, ActRequest, PolicyInfo, PolicyStatus};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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
    /// How long an idle inference thread polls its queue (yielding the core between polls)
    /// before it sleeps until the next request (0 = it sleeps at once). A request that comes
    /// within it skips the thread's wake-up, at the price of that much CPU after each batch.
    pub idle_spin: Duration,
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
    /// Where the server records its metrics and health (register it to expose them; the default
    /// is registered nowhere).
    pub metrics: ServerMetrics,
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
            idle_spin: Duration::ZERO,
            max_request_batch: 4096,
            queue_capacity: 4096,
            options: ModelOptions::default(),
            watch: Some(Duration::from_millis(500)),
            max_version_step: 1_000_000,
            metrics: ServerMetrics::default(),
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

/// One admitted act query: decoded, checked, waiting for its batch.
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

/// The state of one served policy that its jobs share: admission queues into `jobs`, reload
/// checks against `info` and `accepted` and queues swaps into `jobs`, the info queryable reads
/// `info` and `stats`. The inference and replier threads hold their own handles to `stats` and
/// `info`, never this struct: dropping the last `Served` drops `jobs`, which ends them.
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
    metrics: metrics::PolicyMetrics,
}

/// The state the server's jobs share.
struct Shared {
    /// Every served policy, by name.
    policies: HashMap<String, Arc<Served>>,
    /// Set by [`Server::shutdown`]; the file watchers end on it.
    stop: AtomicBool,
}

/// A running server: its counters, and the means to stop it.
pub struct Server {
    shared: Arc<Shared>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    threads: Vec<std::thread::JoinHandle<()>>,
    metrics: ServerMetrics,
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server").field("policies", &self.shared.policies.keys().collect::<Vec<_>>()).finish()
    }
}

impl Server {
    /// Counters of policy `name`.
    pub fn stats(&self, name: &str) -> Option<Arc<PolicyStats>> {
        self.shared.policies.get(name).map(|s| s.stats.clone())
    }

    /// Version being served for `name`.
    pub fn version(&self, name: &str) -> Option<u64> {
        self.shared.policies.get(name).and_then(|s| s.info.lock().ok().map(|i| i.version))
    }

    /// Stops every task and thread and waits for them.
    pub async fn shutdown(self) {
        let Server { shared, tasks, threads, metrics } = self;
        metrics.set_stopped();
        shared.stop.store(true, Ordering::SeqCst);
        for t in tasks {
            t.abort();
            let _ = t.await;
        }
        // Dropping the job senders ends the inference threads.
        drop(shared);
        let _ = tokio::task::spawn_blocking(move || {
            for t in threads {
                let _ = t.join();
            }
        })
        .await;
    }
}

/// Declares a queryable on `key` (`complete` as given; `what` names it in the error) and starts
/// the task that hands each of its queries to `answer`, until the queryable closes.
async fn answer_queries<F, Fut>(
    session: &zenoh::Session,
    key: String,
    complete: bool,
    what: &str,
    mut answer: F,
) -> Result<tokio::task::JoinHandle<()>, ServerError>
where
    F: FnMut(zenoh::query::Query) -> Fut + Send + 'static,
    Fut: std::future::Future<Output = ()> + Send,
{
    use dynav_proto::bus::ZenohContext;
    let q =
        session.declare_queryable(key.clone()).complete(complete).await.zenoh(|| format!("declare {what} on {key}"))?;
    Ok(tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            answer(query).await;
        }
    }))
}

fn encode<T: serde::Serialize>(msg: &T) -> Vec<u8> {
    // Encoding our own well-formed messages cannot fail; an empty payload would be refused by
    // every decoder, which is the honest outcome if it ever did.
    cdr::encode(msg).unwrap_or_default()
}

fn error_reply(policy: &str, status: u8, message: String) -> Vec<u8> {
    encode(&ActReply::error(Header::new(now_ns(), ""), status, policy, message))
}

/// Loads the model of `src` at start-up (on a blocking thread); it must load and meet the
/// contract.
async fn load(src: &ModelSource, opts: &ModelOptions) -> Result<PolicyModel, ServerError> {
    let opts = opts.clone();
    let path = src.path.clone();
    let model = tokio::task::spawn_blocking(move || PolicyModel::from_file(&path, &opts)).await?.map_err(|source| {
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
    Ok(model)
}

impl Served {
    /// Loads the model of `src`, declares its status publisher, starts its inference and replier
    /// threads (returned, to be joined) and announces it (`EVENT_SERVING`).
    async fn open(
        session: &zenoh::Session,
        cfg: &ServerConfig,
        src: &ModelSource,
    ) -> Result<(Served, Vec<std::thread::JoinHandle<()>>), ServerError> {
        let model = load(src, &cfg.options).await?;
        let info = Arc::new(Mutex::new(info::info_of(&src.name, &model, cfg.max_request_batch)));
        let accepted = Mutex::new(model.meta().version);
        let status = reload::declare_status(session, &src.name).await?;
        let stats = Arc::new(PolicyStats::default());
        let pm = cfg.metrics.policy(&src.name);
        pm.set_version(model.meta().version);
        let policy = batching::Policy {
            name: src.name.clone(),
            model,
            stats: stats.clone(),
            info: info.clone(),
            metrics: pm.clone(),
        };
        let (jobs, threads) = batching::spawn(session, cfg, policy).await?;
        let s = Served {
            name: src.name.clone(),
            jobs,
            accepted,
            max_version_step: cfg.max_version_step,
            stats,
            info,
            status,
            path: src.path.clone(),
            metrics: pm,
        };
        let version = s.info.lock().map(|i| i.version).unwrap_or(0);
        let detail = format!("serving {} version {version}", src.path.display());
        reload::publish_status(&s, PolicyStatus::EVENT_SERVING, version, detail);
        Ok((s, threads))
    }
}

/// Starts serving on `session`. Every model given must load and meet the contract.
pub async fn start(session: &zenoh::Session, cfg: ServerConfig) -> Result<Server, ServerError> {
    if cfg.models.is_empty() {
        return Err(ServerError::Config("no model to serve (models is empty)".into()));
    }
    if cfg.max_batch == 0 || cfg.queue_capacity == 0 || cfg.max_request_batch == 0 {
        return Err(ServerError::Config("max_batch, queue_capacity and max_request_batch must be >= 1".into()));
    }
    let mut policies = HashMap::new();
    let mut threads = Vec::new();
    for src in &cfg.models {
        if policies.contains_key(&src.name) {
            return Err(ServerError::Config(format!("policy name {:?} given twice", src.name)));
        }
        keys::validate_chunk("policy name", &src.name)
            .map_err(|source| ServerError::PolicyName { name: src.name.clone(), source })?;
        let (served, started) = Served::open(session, &cfg, src).await?;
        threads.extend(started);
        policies.insert(src.name.clone(), Arc::new(served));
    }
    let shared = Arc::new(Shared { policies, stop: AtomicBool::new(false) });
    let mut tasks = Vec::new();
    for src in &cfg.models {
        let s =
            shared.policies.get(&src.name).ok_or_else(|| ServerError::Config("internal: policy vanished".into()))?;
        tasks.push(admission::spawn(session, s, cfg.max_request_batch).await?);
        tasks.push(info::spawn(session, s).await?);
    }
    // Catch-alls for names this server does not serve (incomplete: real servers win): an answer
    // naming what is served, not silence until the client's timeout.
    tasks.push(info::catch_all(session, &shared, PolicyTopic::Act).await?);
    tasks.push(info::catch_all(session, &shared, PolicyTopic::Info).await?);
    tasks.push(reload::spawn_updates(session, &shared, &cfg.options).await?);
    if let Some(every) = cfg.watch {
        tasks.extend(reload::spawn_watchers(&shared, every, &cfg.options));
    }
    cfg.metrics.set_serving();
    Ok(Server { shared, tasks, threads, metrics: cfg.metrics })
}

/// Opens a session and serves until `stop` is asked for (awaits [`dynav_proto::stop::Stop::wait_async`]).
pub async fn run(cfg: ServerConfig, stop: dynav_proto::stop::Stop) -> Result<(), ServerError> {
    let session = dynav_proto::bus::open(&cfg.bus).await?;
    let metrics = cfg.metrics.clone();
    metrics.session().set_open(true);
    let names: Vec<String> = cfg.models.iter().map(|m| m.name.clone()).collect();
    let server = match start(&session, cfg).await {
        Ok(s) => s,
        Err(e) => {
            let _ = session.close().await;
            metrics.session().set_open(false);
            return Err(e);
        }
    };
    tracing::info!(policies = ?names, "dynav serve ready");
    stop.wait_async().await;
    for name in &names {
        if let Some(s) = server.shared.policies.get(name) {
            let version = s.info.lock().map(|i| i.version).unwrap_or(0);
            reload::publish_status(s, PolicyStatus::EVENT_STOPPED, version, "server stopping".into());
        }
    }
    server.shutdown().await;
    let _ = session.close().await;
    metrics.session().set_open(false);
    Ok(())
}
