//! `dynav bench policy`: the policy server's cost over bare ONNX Runtime, in one run.
//!
//! Per model and intra-op thread count: bare ort inference at batch 1 (p50/p99), the act round
//! trip over Zenoh loopback at batch 1 through [`PolicyClient`] (p50/p99, and its overhead over
//! bare inference), ort's raw batched throughput at batch = agents, and the samples/s the server
//! sustains for that many concurrent agents asking one observation each (as a ratio of raw).

use crate::client::PolicyClient;
use crate::model::{ModelError, ModelOptions, PolicyModel};
use crate::server::{self, ModelSource, ServerConfig, ServerError};
use dynav_proto::bus::{free_loopback_port, BusConfig};
use dynav_proto::msg::dynav_msgs::{ActRequest, OBS_MAP_LEN};
use dynav_proto::msg::std_msgs::Header;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Errors of the benchmark.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The server failed.
    #[error(transparent)]
    Server(#[from] ServerError),
    /// A request failed.
    #[error("request failed: {0}")]
    Client(#[from] crate::client::ClientError),
    /// A Zenoh session could not be opened.
    #[error(transparent)]
    Open(#[from] dynav_proto::bus::OpenError),
    /// A socket could not be set up.
    #[error("{what}")]
    Io {
        /// What was being done.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The benchmark's act request could not be built.
    #[error("cannot build the bench's act request")]
    Request(#[source] dynav_proto::ProtoError),
    /// The benchmark could not set itself up (e.g. its client never reached its server).
    #[error("bench: {0}")]
    Setup(String),
}

/// Benchmark settings.
#[derive(Debug, Clone)]
pub struct Options {
    /// Round trips per latency figure.
    pub requests: usize,
    /// Concurrent agents of the throughput figure.
    pub agents: usize,
    /// Time per throughput figure.
    pub duration: Duration,
    /// The server's `max_wait` for the concurrent-agents figure (0 = greedy batching).
    pub max_wait: Duration,
    /// The server's `idle_spin` ([`ServerConfig::idle_spin`]) for every figure over a link.
    pub idle_spin: Duration,
    /// A Zenoh config overlay (JSON5, [`BusConfig::zenoh_config`]) for both sessions, e.g. a
    /// deployment's transport settings.
    pub zenoh_config: Option<PathBuf>,
    /// The links the server is measured over, each in turn (the bare figures once; none: only
    /// the bare figures).
    pub links: Vec<Link>,
}

/// How the bench's client reaches its server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// TCP on 127.0.0.1, a free port: what a simulator or learner on the same host uses today.
    Tcp,
    /// A Unix-domain socket in the temp directory (`dynav_proto::bus::UNIX_SOCKET_PREFIX`):
    /// same-host processes without the loopback TCP stack.
    Unix,
}

impl Link {
    /// The server's endpoint, and for a Unix socket the private directory that holds it
    /// (removed, with the socket and Zenoh's lock file, when the guard drops: on every return).
    fn endpoint(self, run: usize) -> Result<(String, Option<SocketDir>), BenchError> {
        match self {
            Link::Tcp => {
                let port = free_loopback_port().map_err(|source| BenchError::Io {
                    what: "no free loopback TCP port for the bench".into(),
                    source,
                })?;
                Ok((format!("tcp/127.0.0.1:{port}"), None))
            }
            Link::Unix => {
                use std::os::unix::fs::DirBuilderExt;
                let dir = std::env::temp_dir().join(format!("dynav-bench-{}-{run}", std::process::id()));
                // One left by a killed run of this process id: nothing in it is in use.
                let _ = std::fs::remove_dir_all(&dir);
                std::fs::DirBuilder::new().mode(0o700).create(&dir).map_err(|source| BenchError::Io {
                    what: format!("cannot create the bench's socket directory {}", dir.display()),
                    source,
                })?;
                let endpoint = dynav_proto::bus::unix_socket_endpoint(&dir.join("policy.sock"));
                Ok((endpoint, Some(SocketDir(dir))))
            }
        }
    }
}

/// A directory removed with everything in it when dropped.
struct SocketDir(PathBuf);

impl Drop for SocketDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub use dynav_proto::table::{format as format_table, Row};

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v.get(i).copied().unwrap_or(f64::NAN)
}

fn observations(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let maps = (0..n * OBS_MAP_LEN).map(|_| rng.random_range(0.0..1.0f32)).collect();
    let states = (0..n * 4).map(|_| rng.random_range(-3.0..3.0f32)).collect();
    let cmds = (0..n * 2).map(|_| rng.random_range(-8.0..8.0f32)).collect();
    (maps, states, cmds)
}

async fn open(bus: &BusConfig) -> Result<zenoh::Session, BenchError> {
    Ok(dynav_proto::bus::open(bus).await?)
}

/// Measures every model with 1 and 2 intra-op threads: the bare figures once, then the server
/// over each link asked for.
pub async fn run(models: &[PathBuf], opts: &Options, mut progress: impl FnMut(&str)) -> Result<Vec<Row>, BenchError> {
    if opts.zenoh_config.is_some() {
        // A bad overlay is reported before anything is measured.
        let bus = BusConfig { zenoh_config: opts.zenoh_config.clone(), ..BusConfig::loopback_peer() };
        dynav_proto::bus::zenoh_config(&bus)?;
    }
    let mut rows = Vec::new();
    for path in models {
        let label = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_string();
        for threads in [1usize, 2] {
            progress(&format!("{label}, {threads} intra-op thread(s)"));
            let mopts = ModelOptions { intra_threads: threads, ..Default::default() };
            let tag = format!("{label} t={threads}");
            let bare = bare_figures(path, &mopts, &tag, opts, &mut rows)?;
            for &link in &opts.links {
                let ltag = match link {
                    Link::Tcp => tag.clone(),
                    Link::Unix => format!("{tag} unix"),
                };
                let served = Served { path, mopts: &mopts, link, threads, tag: &ltag, bare: &bare };
                served.measure(opts, &mut rows).await?;
            }
        }
    }
    Ok(rows)
}

/// ONNX Runtime alone: what the server's figures are ratios of.
struct Bare {
    /// Batch-1 inference p50, in microseconds.
    p50: f64,
    /// Samples/s at batch = agents.
    throughput: f64,
}

/// Bare inference at batch 1 (p50/p99) and ort's raw batched throughput at batch = agents.
fn bare_figures(
    path: &std::path::Path,
    mopts: &ModelOptions,
    tag: &str,
    opts: &Options,
    rows: &mut Vec<Row>,
) -> Result<Bare, BenchError> {
    let mut model = PolicyModel::from_file(path, mopts)?;
    let (m1, s1, c1) = observations(1, 1);
    for _ in 0..50 {
        model.run(1, &m1, &s1, &c1)?;
    }
    let mut bare: Vec<f64> = Vec::with_capacity(opts.requests);
    for _ in 0..opts.requests {
        let t0 = Instant::now();
        model.run(1, &m1, &s1, &c1)?;
        bare.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let p50 = percentile(&mut bare, 0.5);
    rows.push(Row::new(format!("{tag}: bare ort b=1 p50"), p50, "us", "baseline"));
    rows.push(Row::new(format!("{tag}: bare ort b=1 p99"), percentile(&mut bare, 0.99), "us", ""));
    let n = opts.agents.max(1);
    let (mb, sb, cb) = observations(n, 2);
    model.run(n, &mb, &sb, &cb)?;
    let t0 = Instant::now();
    let mut runs = 0u64;
    while t0.elapsed() < opts.duration {
        model.run(n, &mb, &sb, &cb)?;
        runs += 1;
    }
    let throughput = (runs * n as u64) as f64 / t0.elapsed().as_secs_f64();
    rows.push(Row::new(format!("{tag}: bare ort b={n} throughput"), throughput, "samples/s", "baseline"));
    Ok(Bare { p50, throughput })
}

/// The server, in this process, measured over one link against the bare figures.
struct Served<'a> {
    path: &'a std::path::Path,
    mopts: &'a ModelOptions,
    link: Link,
    /// The intra-op threads; with the process id it names this measurement's socket directory
    /// (removed before the next measurement opens its own).
    threads: usize,
    /// The rows' prefix.
    tag: &'a str,
    bare: &'a Bare,
}

impl Served<'_> {
    /// Starts a server and a client over the link, then the batch-1 round trip with its split,
    /// and the concurrent-agents figures; stops both sessions whatever the outcome.
    async fn measure(&self, opts: &Options, rows: &mut Vec<Row>) -> Result<(), BenchError> {
        let (ep, _socket_dir) = self.link.endpoint(self.threads)?;
        let overlay = |mut bus: BusConfig| {
            bus.zenoh_config = opts.zenoh_config.clone();
            bus
        };
        let srv_session = open(&overlay(BusConfig::peer(vec![ep.clone()], vec![]))).await?;
        let cli_session = match open(&overlay(BusConfig::peer(vec![], vec![ep]))).await {
            Ok(s) => s,
            Err(e) => {
                let _ = srv_session.close().await;
                return Err(e);
            }
        };
        let result = self.measure_sessions(&srv_session, &cli_session, opts, rows).await;
        let _ = cli_session.close().await;
        let _ = srv_session.close().await;
        result
    }

    async fn measure_sessions(
        &self,
        srv_session: &zenoh::Session,
        cli_session: &zenoh::Session,
        opts: &Options,
        rows: &mut Vec<Row>,
    ) -> Result<(), BenchError> {
        let n = opts.agents.max(1);
        let mut cfg = ServerConfig::new(vec![ModelSource { name: "bench".into(), path: self.path.to_path_buf() }]);
        cfg.options = self.mopts.clone();
        cfg.watch = None;
        cfg.max_batch = n;
        cfg.max_wait = opts.max_wait;
        cfg.idle_spin = opts.idle_spin;
        let srv = server::start(srv_session, cfg).await?;
        let result = async {
            let client = PolicyClient::new(cli_session, "bench", Duration::from_secs(2))?;
            self.round_trip(srv_session, cli_session, &client, opts, rows).await?;
            // Concurrent agents: one observation per request, then the same agents as 4 rollout
            // workers of n/4 observations per request (how SEED-style workers ask).
            for (clients, per) in [(n, 1usize), (4.min(n), n.div_ceil(4.min(n)))] {
                self.concurrent(&srv, &client, clients, per, opts, rows).await?;
            }
            Ok(())
        }
        .await;
        srv.shutdown().await;
        result
    }

    /// The act round trip at batch 1, its overhead over bare inference and that overhead's split
    /// (Zenoh echo, codecs, the server's own).
    async fn round_trip(
        &self,
        srv_session: &zenoh::Session,
        cli_session: &zenoh::Session,
        client: &PolicyClient,
        opts: &Options,
        rows: &mut Vec<Row>,
    ) -> Result<(), BenchError> {
        let tag = self.tag;
        let (m1, s1, c1) = observations(1, 1);
        let mut req = ActRequest::new(Header::default(), "bench", ActRequest::MODE_DETERMINISTIC, 0);
        req.push(0, &m1, [s1[0], s1[1], s1[2], s1[3]], [c1[0], c1[1]]).map_err(BenchError::Request)?;
        let act = || async { client.act(&req).await.map(drop).map_err(BenchError::from) };
        let mut rt = timed_round_trips("the bench client never reached the server", opts.requests, act).await?;
        let floor = zenoh_floor(srv_session, cli_session, client, &req, opts.requests).await?;
        let rt_p50 = percentile(&mut rt, 0.5);
        let overhead = rt_p50 - self.bare.p50;
        rows.push(Row::new(format!("{tag}: act round trip b=1 p50"), rt_p50, "us", ""));
        rows.push(Row::new(format!("{tag}: act round trip b=1 p99"), percentile(&mut rt, 0.99), "us", ""));
        rows.push(Row::new(format!("{tag}: round trip overhead p50"), overhead, "us", "target <= 150"));
        rows.push(Row::new(
            format!("{tag}:   of which zenoh echo p50"),
            floor.echo_p50,
            "us",
            "same payloads, a callback queryable that answers at once",
        ));
        rows.push(Row::new(
            format!("{tag}:   of which CDR + checks"),
            floor.codec_us,
            "us",
            "encode, decode and validate request and reply, one thread",
        ));
        rows.push(Row::new(
            format!("{tag}:   the server's own hand-offs"),
            overhead - floor.echo_p50 - floor.codec_us,
            "us",
            "the rest: queues, thread wake-ups",
        ));
        Ok(())
    }

    /// `clients` concurrent clients asking `per` observations each, flat out for the options'
    /// duration: samples/s served, as a ratio of bare batched throughput, and the mean batch the
    /// server formed.
    async fn concurrent(
        &self,
        srv: &server::Server,
        client: &PolicyClient,
        clients: usize,
        per: usize,
        opts: &Options,
        rows: &mut Vec<Row>,
    ) -> Result<(), BenchError> {
        let (tag, n) = (self.tag, opts.agents.max(1));
        let counters = |srv: &server::Server| {
            srv.stats("bench").map(|s| (s.batches.load(Ordering::Relaxed), s.observations.load(Ordering::Relaxed)))
        };
        let served = Arc::new(AtomicU64::new(0));
        let failed = Arc::new(AtomicU64::new(0));
        // Every request is built before any client starts, so that a bad one fails the figure
        // with no client left asking.
        let (mp, sp, cp) = observations(per, 3);
        let mut requests = Vec::with_capacity(clients);
        for c in 0..clients {
            let mut r = ActRequest::new(Header::default(), "bench", ActRequest::MODE_DETERMINISTIC, 0);
            for i in 0..per {
                r.push(
                    (c * per + i) as u32,
                    &mp[i * OBS_MAP_LEN..(i + 1) * OBS_MAP_LEN],
                    [sp[4 * i], sp[4 * i + 1], sp[4 * i + 2], sp[4 * i + 3]],
                    [cp[2 * i], cp[2 * i + 1]],
                )
                .map_err(BenchError::Request)?;
            }
            requests.push(r);
        }
        let before = counters(srv);
        let stop_at = Instant::now() + opts.duration;
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for r in requests {
            let client = client.clone();
            let (served, failed) = (served.clone(), failed.clone());
            tasks.push(tokio::spawn(async move {
                while Instant::now() < stop_at {
                    match client.act(&r).await {
                        Ok(_) => served.fetch_add(per as u64, Ordering::Relaxed),
                        Err(_) => failed.fetch_add(1, Ordering::Relaxed),
                    };
                }
            }));
        }
        for t in tasks {
            let _ = t.await;
        }
        let rate = served.load(Ordering::Relaxed) as f64 / t0.elapsed().as_secs_f64();
        let (batches, obs) = match (before, counters(srv)) {
            (Some(b), Some(a)) => (a.0 - b.0, a.1 - b.1),
            _ => (0, 0),
        };
        let what = format!("{clients} clients x b={per}");
        rows.push(Row::new(
            format!("{tag}: served, {what}"),
            rate,
            "samples/s",
            format!(
                "max_batch {n}, max_wait {} us, idle_spin {} us",
                opts.max_wait.as_micros(),
                opts.idle_spin.as_micros()
            ),
        ));
        rows.push(Row::new(
            format!("{tag}:   ratio to bare b={n} throughput"),
            rate / self.bare.throughput,
            "x",
            "target >= 0.9",
        ));
        rows.push(Row::new(
            format!("{tag}:   mean batch formed"),
            obs as f64 / batches.max(1) as f64,
            "obs",
            format!("{} failed requests", failed.load(Ordering::Relaxed)),
        ));
        Ok(())
    }
}

/// What the act round trip costs without the server: Zenoh alone and the message codecs.
struct Floor {
    /// Round trip p50 of a query carrying the request's bytes to a callback queryable that
    /// answers with a reply's bytes at once, over the same two sessions.
    echo_p50: f64,
    /// Mean time to encode, decode and validate one request and its reply.
    codec_us: f64,
}

async fn zenoh_floor(
    srv: &zenoh::Session,
    cli: &zenoh::Session,
    client: &PolicyClient,
    req: &ActRequest,
    requests: usize,
) -> Result<Floor, BenchError> {
    use dynav_proto::cdr;
    use dynav_proto::msg::dynav_msgs::ActReply;
    let setup = |what: &str, e: String| BenchError::Setup(format!("{what}: {e}"));
    let mut named = req.clone();
    named.policy = client.name().to_string();
    let req_bytes = cdr::encode(&named).map_err(|e| setup("encode the request", e.to_string()))?;
    let reply = client.act(req).await?;
    let reply_bytes = cdr::encode(&reply).map_err(|e| setup("encode the reply", e.to_string()))?;
    // Codecs: everything both ends do to the two messages, on one thread.
    let t0 = Instant::now();
    let n = requests.max(1);
    for _ in 0..n {
        let b = cdr::encode(&named).map_err(|e| setup("encode", e.to_string()))?;
        let r: ActRequest = cdr::decode(&b).map_err(|e| setup("decode", e.to_string()))?;
        r.validate().map_err(|e| setup("validate", e.to_string()))?;
        let b = cdr::encode(&reply).map_err(|e| setup("encode", e.to_string()))?;
        let r: ActReply = cdr::decode(&b).map_err(|e| setup("decode", e.to_string()))?;
        r.validate().map_err(|e| setup("validate", e.to_string()))?;
    }
    let codec_us = t0.elapsed().as_secs_f64() * 1e6 / n as f64;
    // Zenoh alone.
    let key = "dynav/bench/echo";
    let answer = reply_bytes.clone();
    let _echo = srv
        .declare_queryable(key)
        .callback(move |q| {
            use zenoh::Wait;
            let _ = q.reply(q.key_expr().clone(), answer.clone()).wait();
        })
        .await
        .map_err(|e| setup("declare the echo queryable", e.to_string()))?;
    let ask = || async {
        let replies = cli
            .get(key)
            .payload(req_bytes.clone())
            .target(zenoh::query::QueryTarget::BestMatching)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .await
            .map_err(|e| setup("echo query", e.to_string()))?;
        match replies.recv_async().await {
            Ok(r) if r.result().is_ok() => Ok(()),
            _ => Err(setup("echo query", "no reply".into())),
        }
    };
    let mut rt = timed_round_trips("echo: the echo queryable never answered", n, ask).await?;
    Ok(Floor { echo_p50: percentile(&mut rt, 0.5), codec_us })
}

/// One measurement of round trips, the same for every row: wait until `ask` first succeeds
/// (retrying every 20 ms, at most 10 s: the peers are still connecting; `unreached` says what
/// failed), 50 warm-up round trips, then `n` timed ones. Returns each timed round trip in
/// microseconds.
async fn timed_round_trips<F, Fut>(unreached: &str, n: usize, ask: F) -> Result<Vec<f64>, BenchError>
where
    F: Fn() -> Fut,
    Fut: std::future::Future<Output = Result<(), BenchError>>,
{
    let deadline = Instant::now() + Duration::from_secs(10);
    while ask().await.is_err() {
        if Instant::now() > deadline {
            return Err(BenchError::Setup(format!("{unreached} within 10 s")));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    for _ in 0..50 {
        ask().await?;
    }
    let mut rt = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = Instant::now();
        ask().await?;
        rt.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    Ok(rt)
}
