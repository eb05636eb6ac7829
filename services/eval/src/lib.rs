//! # dynav-eval: the evaluation harness
//!
//! Every method faces the same episodes: a served ONNX policy ([`harness::evaluate`],
//! [`harness::evaluate_model_file`]) or a hand-written pilot ([`harness::evaluate_pilot`]) flies
//! an [`harness::EvalSet`] (a scenario, a fixed seed set, deterministic actions), and gets the
//! same [`harness::ScenarioResult`]: success with its 95 % Wilson interval, collisions by what
//! was hit, timeouts, the measured per-decision processing time t_p, v_a and R_l. Scenarios are
//! the benchmark's five (Table III, and its obstacle-speed sweep for Table IV) and the ball-dodge
//! trials. [`report`] makes the tables with the paper's numbers beside ours, [`plot`] the
//! trajectory and density pictures; `dynav eval` and `dynav report` wire them, and the learner
//! calls [`harness::evaluate`] for its periodic evaluations.
//!
//! [`ask`] is how a batch of observations becomes one act query (also the rollout workers'
//! way), [`serve_model`] how a model file is served in process.

pub mod ask;
pub mod harness;
pub mod plot;
pub mod report;

pub use harness::{evaluate, evaluate_model_file, evaluate_pilot, EvalSet, Evaluation, Progress, ScenarioResult};

use dynav_policy::server::{self, ModelSource, Server, ServerConfig};
use std::path::Path;

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The envs could not be built.
    #[error(transparent)]
    Sim(#[from] dynav_sim::SimError),
    /// A Zenoh session could not be opened.
    #[error(transparent)]
    Open(#[from] dynav_proto::bus::OpenError),
    /// ONNX Runtime could not be loaded.
    #[error(transparent)]
    Runtime(#[from] dynav_policy::runtime::RuntimeError),
    /// The policy server could not serve the model.
    #[error(transparent)]
    Server(#[from] dynav_policy::server::ServerError),
    /// The policy client could not be set up.
    #[error(transparent)]
    Client(#[from] dynav_policy::ClientError),
    /// The model (for the in-process timing) could not be loaded or run.
    #[error(transparent)]
    Model(#[from] dynav_policy::model::ModelError),
    /// A batch could not be put into an act request.
    #[error("cannot build the act request")]
    Request(#[source] dynav_proto::ProtoError),
}

/// Starts a policy server for `name` from `model` on `session`, without file watching (updates
/// come over the bus, if any).
///
/// # Errors
/// [`EvalError::Runtime`] if ONNX Runtime cannot be loaded, [`EvalError::Server`] if the model
/// cannot be served.
pub async fn serve_model(session: &zenoh::Session, name: &str, model: &Path) -> Result<Server, EvalError> {
    dynav_policy::runtime::environment(None)?;
    let mut cfg = ServerConfig::new(vec![ModelSource { name: name.to_string(), path: model.to_path_buf() }]);
    cfg.watch = None;
    Ok(server::start(session, cfg).await?)
}
