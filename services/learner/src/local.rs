//! A whole training run in one process (`dynav train`, and `dynav bench train`): the learner
//! and a policy server on one Zenoh session listening on a free loopback port, and the rollout
//! workers on a second session connected to it, as remote workers would be (Zenoh peers do not
//! route for each other, so the workers must reach the learner and the server directly).

use crate::learner::{Learner, LearnerSummary};
use crate::train::TrainError;
use crate::worker::{run_worker, WorkerSpec};
use dynav_proto::bus;
use dynav_proto::stop::Stop;
use dynav_sim::config::SimConfig;
use dynav_sim::vec_env::episode_seed;
use std::sync::Arc;
use std::time::Duration;

/// Runs `learner` with a policy server and `workers` rollout workers in this process until the
/// budget or `stop`. `announce` gets a one-line description of the setup once it is up.
///
/// # Errors
/// [`TrainError`] from the bus, the server or the learner.
pub fn run_local(
    learner: Learner,
    sim: Arc<SimConfig>,
    workers: usize,
    stop: Stop,
    rt: &tokio::runtime::Runtime,
    announce: impl FnOnce(&str),
) -> Result<LearnerSummary, TrainError> {
    let cfg = learner.config().clone();
    let n_workers = workers.max(1);
    let (learner_session, worker_session, endpoint) = rt.block_on(bus::loopback_pair())?;
    let srv = rt.block_on(dynav_eval::serve_model(&learner_session, &cfg.run.policy, &learner.run_dir().model()))?;
    announce(&format!(
        "run {:?} in {}, preset {}, {} workers x {} envs on {}{}, policy server and learner on {endpoint}; budget {} env steps",
        cfg.run.name,
        learner.run_dir().dir.display(),
        cfg.net.label(),
        n_workers,
        cfg.workers.envs,
        cfg.run.scenario,
        match cfg.curriculum_versions() {
            Some(n) => format!(" (curriculum over {n} policy versions)"),
            None => String::new(),
        },
        cfg.run.total_env_steps,
    ));
    let scenario = cfg.scenario()?;
    // Together the workers fill one buffer per version, then wait for the update.
    let per_version =
        (cfg.ppo.buffer as u64).div_ceil((cfg.workers.envs * cfg.ppo.time_horizon * n_workers) as u64).max(1);
    let mut handles = Vec::new();
    for i in 0..n_workers {
        let spec = WorkerSpec {
            name: format!("w{i}"),
            policy: cfg.run.policy.clone(),
            envs: cfg.workers.envs,
            env_threads: cfg.workers.env_threads,
            // Fresh episodes after a resume: the seed moves with the version.
            seed: episode_seed(cfg.run.seed, i as u64, learner.version()),
            time_horizon: cfg.ppo.time_horizon,
            act_timeout: Duration::from_millis(cfg.workers.act_timeout_ms),
            scenario,
            max_chunks: None,
            chunks_per_version: Some(per_version),
            curriculum_versions: cfg.curriculum_versions(),
            metrics: Default::default(),
        };
        let (session, sim, stop, handle) = (worker_session.clone(), sim.clone(), stop.clone(), rt.handle().clone());
        let h = std::thread::Builder::new()
            .name(format!("dynav-worker-{i}"))
            .spawn(move || run_worker(&session, &spec, sim, &stop, &handle))
            .map_err(|source| TrainError::System { what: format!("cannot start the worker thread {i}"), source })?;
        handles.push(h);
    }
    let result = learner.run(&learner_session, &stop, rt.handle());
    stop.stop();
    for h in handles {
        match h.join() {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => tracing::warn!(error = &e as &dyn std::error::Error, "a rollout worker failed"),
            Err(_) => tracing::warn!("a worker thread panicked"),
        }
    }
    rt.block_on(async {
        srv.shutdown().await;
        let _ = worker_session.close().await;
        let _ = learner_session.close().await;
    });
    result
}
