//! Batching and replying: per policy, an inference thread and a replier thread.
//!
//! The inference thread takes everything queued (up to `max_batch` observations, waiting at most
//! `max_wait` after the first request of a batch for more) and runs the batch as one inference.
//! If requests wait behind it, it hands the result to the replier thread, which answers every
//! request of that batch (and copies each exchange to `dynav/policy/{name}/exchange` while
//! someone subscribes) while the next batch runs; if none wait, it answers them itself, which
//! saves the replies a thread wake-up. A request that would take the batch over `max_batch`
//! starts the next batch. A swap queued behind requests ends the batch being formed and is
//! applied right after it runs, so models are only swapped between batches and a batch never
//! mixes two versions.

use super::info::info_of;
use super::metrics::PolicyMetrics;
use super::{encode, Job, PolicyStats, ServerConfig, ServerError, Work};
use crate::model::{Outputs, PolicyModel};
use crate::sampling;
use dynav_proto::bus::ZenohContext;
use dynav_proto::keys::{self, PolicyTopic};
use dynav_proto::msg::dynav_msgs::{ActExchange, ActReply, ActRequest, PolicyInfo};
use dynav_proto::msg::std_msgs::{now_ns, Header};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The policy the two threads serve, with the handles they share with its [`super::Served`].
pub(super) struct Policy {
    /// Name it is served under.
    pub(super) name: String,
    /// The model served first.
    pub(super) model: PolicyModel,
    /// Its counters.
    pub(super) stats: Arc<PolicyStats>,
    /// What `info` reports; the inference thread rewrites it on every swap.
    pub(super) info: Arc<Mutex<PolicyInfo>>,
    /// Its Prometheus metrics.
    pub(super) metrics: PolicyMetrics,
}

/// Declares the exchange publisher of `policy` and starts its replier and inference threads (in
/// that order; returned so they can be joined). The returned sender is the inference thread's
/// queue, of `cfg.queue_capacity` entries; dropping every clone of it ends both threads.
pub(super) async fn spawn(
    session: &zenoh::Session,
    cfg: &ServerConfig,
    policy: Policy,
) -> Result<(SyncSender<Work>, Vec<std::thread::JoinHandle<()>>), ServerError> {
    let exchange_key = keys::policy(&policy.name, PolicyTopic::Exchange)?;
    let exchange = session
        .declare_publisher(exchange_key.clone())
        .await
        .zenoh(|| format!("declare a publisher on {exchange_key}"))?;
    let (jobs_tx, jobs_rx) = mpsc::sync_channel(cfg.queue_capacity);
    let (done_tx, done_rx) = mpsc::channel();
    let name = policy.name.clone();
    let answers = Arc::new(Answers {
        name: name.clone(),
        stats: policy.stats.clone(),
        metrics: policy.metrics.clone(),
        exchange,
        recording: Mutex::new((Instant::now() - Duration::from_secs(1), false)),
    });
    let replier = Replier { done: done_rx, answers: answers.clone() };
    let worker = Worker {
        name: policy.name,
        model: policy.model,
        jobs: jobs_rx,
        stats: policy.stats,
        info: policy.info,
        metrics: policy.metrics,
        done: done_tx,
        answers,
        max_batch: cfg.max_batch,
        max_wait: cfg.max_wait,
        idle_spin: cfg.idle_spin,
        maps: Vec::new(),
        states: Vec::new(),
        commands: Vec::new(),
    };
    let spawn_error = |thread: &str| {
        let what = format!("cannot start the {thread} thread of policy {name:?}");
        move |source: std::io::Error| ServerError::Io { what, source }
    };
    let threads = vec![
        std::thread::Builder::new()
            .name(format!("dynav-reply-{name}"))
            .spawn(move || replier.run())
            .map_err(spawn_error("reply"))?,
        std::thread::Builder::new()
            .name(format!("dynav-infer-{name}"))
            .spawn(move || worker.run())
            .map_err(spawn_error("inference"))?,
    ];
    Ok((jobs_tx, threads))
}

/// The inference thread of one policy.
struct Worker {
    name: String,
    model: PolicyModel,
    jobs: Receiver<Work>,
    stats: Arc<PolicyStats>,
    info: Arc<Mutex<PolicyInfo>>,
    metrics: PolicyMetrics,
    done: mpsc::Sender<Done>,
    /// Answers a batch on this thread when nothing waits behind it.
    answers: Arc<Answers>,
    max_batch: usize,
    max_wait: Duration,
    /// How long the idle thread polls the queue before it sleeps ([`ServerConfig::idle_spin`]).
    idle_spin: Duration,
    /// The model's inputs for the batch being run, reused from batch to batch.
    maps: Vec<f32>,
    states: Vec<f32>,
    commands: Vec<f32>,
}

/// What every reply of one batch shares: the model version that answered it and when.
#[derive(Debug, Clone, Copy)]
struct Ran {
    version: u64,
    a_max: f32,
    started: Instant,
    inference_ns: u64,
}

/// One finished batch, handed from the inference thread to the replier thread so that the next
/// batch's inference overlaps with encoding and sending this one's replies.
struct Done {
    jobs: Vec<Job>,
    result: Result<Outputs, String>,
    ran: Ran,
}

/// A batch as [`Worker::gather`] formed it.
struct Batch {
    jobs: Vec<Job>,
    /// Observations in `jobs`.
    n: usize,
    /// A swap that ended the batch: applied once the batch has run.
    swap: Option<Box<PolicyModel>>,
}

/// The replier thread: answers the batches the inference thread hands it.
struct Replier {
    done: Receiver<Done>,
    answers: Arc<Answers>,
}

impl Replier {
    fn run(self) {
        while let Ok(d) = self.done.recv() {
            self.answers.answer(d);
        }
    }
}

/// Answering one finished batch: what the replier thread and, for a batch nothing waits behind,
/// the inference thread itself do.
struct Answers {
    name: String,
    stats: Arc<PolicyStats>,
    metrics: PolicyMetrics,
    exchange: zenoh::pubsub::Publisher<'static>,
    /// When the exchange's subscribers were last looked up, and whether there were any.
    recording: Mutex<(Instant, bool)>,
}

impl Answers {
    /// Whether someone records the exchange, looked up at most every 200 ms.
    fn recording(&self) -> bool {
        let Ok(mut r) = self.recording.lock() else { return false };
        if r.0.elapsed() > Duration::from_millis(200) {
            r.1 = self.exchange.matching_status().wait().map(|m| m.matching()).unwrap_or(false);
            r.0 = Instant::now();
        }
        r.1
    }

    /// Replies to every request of `d` (and copies each exchange while someone records them).
    fn answer(&self, d: Done) {
        let recording = self.recording();
        let mut offset = 0usize;
        for job in d.jobs {
            let k = job.request.batch as usize;
            let reply = match &d.result {
                Ok(out) => {
                    self.stats.requests.fetch_add(1, Ordering::Relaxed);
                    self.stats.observations.fetch_add(k as u64, Ordering::Relaxed);
                    self.metrics.requests.inc();
                    self.metrics.observations.inc_by(k as u64);
                    let r = reply_for(&self.name, &d.ran, &job, out, offset);
                    self.metrics.queue_wait.observe(r.queue_ns as f64 * 1e-9);
                    offset += k;
                    r
                }
                Err(e) => {
                    self.stats.errors.fetch_add(1, Ordering::Relaxed);
                    self.metrics.error(ActReply::STATUS_INTERNAL);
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

impl Worker {
    fn run(mut self) {
        let mut carry: Option<Job> = None;
        loop {
            let first = match carry.take() {
                Some(j) => j,
                None => match self.next_work() {
                    Ok(Work::Job(j)) => j,
                    Ok(Work::Swap(m)) => {
                        self.swap(*m);
                        continue;
                    }
                    Err(_) => return,
                },
            };
            let batch = self.gather(first, &mut carry);
            self.serve(batch.jobs, batch.n);
            if let Some(m) = batch.swap {
                self.swap(*m);
            }
        }
    }

    /// The next work from the queue: polled for up to `idle_spin` (yielding the core between
    /// polls), then waited for.
    fn next_work(&self) -> Result<Work, mpsc::RecvError> {
        if !self.idle_spin.is_zero() {
            let until = Instant::now() + self.idle_spin;
            loop {
                match self.jobs.try_recv() {
                    Ok(w) => return Ok(w),
                    Err(TryRecvError::Disconnected) => return Err(mpsc::RecvError),
                    Err(TryRecvError::Empty) if Instant::now() >= until => break,
                    Err(TryRecvError::Empty) => std::thread::yield_now(),
                }
            }
        }
        self.jobs.recv()
    }

    /// Forms a batch that starts with `first`: takes what is queued until the batch holds
    /// `max_batch` observations, `max_wait` has passed since `first` was received, a swap comes
    /// or the queue ends. A request that does not fit goes into `carry` (it starts the next batch).
    fn gather(&self, first: Job, carry: &mut Option<Job>) -> Batch {
        let mut n: usize = first.request.batch as usize;
        let deadline = first.received + self.max_wait;
        let mut jobs = vec![first];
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
                *carry = Some(j);
                break;
            }
            n += j.request.batch as usize;
            jobs.push(j);
        }
        Batch { jobs, n, swap }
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
        self.metrics.swaps.inc();
        self.metrics.set_version(version);
        tracing::debug!(policy = %self.name, version, "swapped in");
    }

    /// Runs the `n` observations of `batch` as one inference and hands the result to the replier.
    fn serve(&mut self, batch: Vec<Job>, n: usize) {
        // These requests leave the queue (a carried one was counted there until now).
        self.metrics.queue_depth.dec_by(batch.len() as i64);
        self.maps.clear();
        self.states.clear();
        self.commands.clear();
        for j in &batch {
            self.maps.extend_from_slice(&j.request.obstacle_map);
            self.states.extend_from_slice(&j.request.state);
            self.commands.extend_from_slice(&j.request.command);
        }
        let started = Instant::now();
        let result = self.model.run(n, &self.maps, &self.states, &self.commands).map_err(|e| e.to_string());
        let inference_ns = started.elapsed().as_nanos() as u64;
        let meta = self.model.meta();
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        self.metrics.inference.observe(inference_ns as f64 * 1e-9);
        self.metrics.batch.observe(n as f64);
        let ran = Ran { version: meta.version, a_max: meta.a_max, started, inference_ns };
        let done = Done { jobs: batch, result, ran };
        // With nothing queued (the queue-depth gauge counts admitted requests not yet in a
        // batch, a carried one included), handing the replies to the replier thread would only
        // add a thread wake-up to their latency; with requests waiting, the replier answers this
        // batch while the next one runs.
        if self.metrics.queue_depth.get() <= 0 {
            self.answers.answer(done);
        } else {
            let _ = self.done.send(done);
        }
    }
}

/// The reply to `job`, whose observations are rows `offset..offset + batch` of the batch's
/// outputs `out`: actions scaled by `a_max` (the mean, or sampled from the request's seed when it
/// asks for `MODE_STOCHASTIC`), their log-probabilities, values and timings.
fn reply_for(name: &str, ran: &Ran, job: &Job, out: &Outputs, offset: usize) -> ActReply {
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
        accel.extend_from_slice(&[a[0] * ran.a_max, a[1] * ran.a_max]);
        log_prob.push(lp);
    }
    ActReply {
        header: Header::new(now_ns(), job.request.header.frame_id.clone()),
        status: ActReply::STATUS_OK,
        error: String::new(),
        policy: name.to_string(),
        policy_version: ran.version,
        batch: job.request.batch,
        agent_ids: job.request.agent_ids.clone(),
        accel,
        log_prob,
        value: out.value[offset..offset + k].to_vec(),
        queue_ns: ran.started.saturating_duration_since(job.received).as_nanos() as u64,
        inference_ns: ran.inference_ns,
    }
}
