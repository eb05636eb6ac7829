//! Training-run configuration (`[run]`, `[net]`, `[ppo]`, `[workers]`, `[eval]`,
//! `[checkpoint]`) and the errors of training. The embedded default is
//! `services/learner/config/train.toml` ([`DEFAULT_TRAIN_TOML`]).

use crate::config::NetConfig;
use crate::ppo::{PpoConfig, PpoConfigError};
use dynav_proto::bus::{OpenError, ZenohError};
use dynav_proto::{CdrError, KeyError};
use dynav_sim::scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The embedded default training configuration.
pub const DEFAULT_TRAIN_TOML: &str = include_str!("../config/train.toml");

/// Errors of a training run.
///
/// Variants that wrap another library's error keep it as their
/// [`source`](std::error::Error::source); their own message says what was being done.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration is invalid.
    #[error("config: {0}")]
    Config(String),
    /// A training config is not TOML of the config's shape.
    #[error("config: not TOML of the training config's shape")]
    Toml(#[from] toml::de::Error),
    /// The `[ppo]` section is invalid.
    #[error("config: invalid [ppo] section")]
    Ppo(#[from] PpoConfigError),
    /// The `[net]` section is invalid.
    #[error("config: invalid [net] section")]
    NetConfig(#[from] crate::config::ConfigError),
    /// `[run] scenario` names no scenario.
    #[error("config: [run] scenario {value:?}")]
    Scenario {
        /// The value.
        value: String,
        /// Why it is not a scenario.
        #[source]
        source: dynav_sim::SimError,
    },
    /// `[run] policy` cannot be a policy name.
    #[error("config: [run] policy {value:?}")]
    PolicyName {
        /// The value.
        value: String,
        /// Why it cannot.
        #[source]
        source: KeyError,
    },
    /// A config file is invalid.
    #[error("config file {path}")]
    ConfigFile {
        /// The file.
        path: String,
        /// What is wrong with it.
        #[source]
        source: Box<TrainError>,
    },
    /// The Zenoh session could not be opened.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// A Zenoh call failed (declaring, publishing, subscribing, receiving).
    #[error(transparent)]
    Bus(#[from] ZenohError),
    /// A Zenoh key could not be built.
    #[error("cannot build a zenoh key")]
    Key(#[from] KeyError),
    /// A message could not be CDR-encoded.
    #[error("cannot encode the {what} as CDR")]
    Encode {
        /// Which message.
        what: &'static str,
        /// Why.
        #[source]
        source: CdrError,
    },
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] dynav_sim::SimError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A thread or a socket could not be set up.
    #[error("{what}")]
    System {
        /// What was being done.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// A log line could not be serialised.
    #[error("cannot serialise a {kind} log line")]
    LogLine {
        /// The line's kind.
        kind: String,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// A checkpoint is unreadable or does not fit the config.
    #[error("checkpoint {path}: {detail}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
    /// A checkpoint's JSON header cannot be encoded or decoded.
    #[error("checkpoint {path}: {what}")]
    CheckpointHeader {
        /// The file.
        path: String,
        /// What was being done.
        what: &'static str,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },
    /// A checkpoint's arrays do not fit the network of its config.
    #[error("checkpoint {path} does not fit the network")]
    CheckpointFit {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: crate::ppo::ParamCountError,
    },
    /// The network could not be built or run.
    #[error("cannot build the network")]
    Net(#[from] crate::net::NetError),
    /// The network could not be exported to ONNX.
    #[error("cannot export the network to ONNX")]
    Export(#[from] crate::export::ExportError),
    /// A parameter vector does not fit the network.
    #[error("the parameters do not fit the network")]
    Params(#[from] crate::ppo::ParamCountError),
    /// ONNX Runtime could not be loaded (for the in-process policy server).
    #[error("cannot load ONNX Runtime")]
    Runtime(#[from] dynav_policy::runtime::RuntimeError),
    /// The in-process policy server could not start.
    #[error("the policy server could not start")]
    Server(#[from] dynav_policy::server::ServerError),
    /// A policy client could not be created (the policy name cannot form a key).
    #[error("cannot create a client of the policy")]
    Client(#[from] dynav_policy::ClientError),
    /// A policy model run in this process failed (the evaluation's timing inference).
    #[error("the policy model failed")]
    Model(#[from] dynav_policy::model::ModelError),
    /// The evaluation harness (or the act query it shares with the workers) failed.
    #[error(transparent)]
    Eval(#[from] dynav_eval::EvalError),
    /// An act request could not be built from a batch.
    #[error("cannot build an act request")]
    Request(#[source] dynav_proto::ProtoError),
}

impl TrainError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        TrainError::Io { path: path.display().to_string(), source }
    }
}

/// `[run]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Run name.
    pub name: String,
    /// Policy name served and updated.
    pub policy: String,
    /// Seed of the network, the minibatch RNG, the envs and the sampling.
    pub seed: u64,
    /// Env steps learned from before the run ends.
    pub total_env_steps: u64,
    /// Training scenario: `train`, `mix` or `1`..`5`.
    pub scenario: String,
    /// Start from this checkpoint's network weights (and value-target statistics) instead of a
    /// fresh network: a fine-tuning run. Its optimiser, counters and schedules start fresh; its
    /// `[net]` must equal this run's. Relative paths are taken from the working directory.
    /// Ignored on resume (the run's own checkpoint holds the weights then).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init_from: Option<String>,
    /// Curriculum (issue 10 item 5): the workers raise the difficulty of the `mix` scenario's
    /// wandering worlds linearly from 0 to 1 over this many env steps of the run (by the policy
    /// version they fly: `version x buffer / curriculum_env_steps`), from the sim config's
    /// `[mix] curriculum_*` starts to its ranges. 0 = no curriculum (the worlds as configured).
    #[serde(skip_serializing_if = "is_zero")]
    pub curriculum_env_steps: u64,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            name: "default".into(),
            policy: "dynav-default".into(),
            seed: 1,
            total_env_steps: 3_000_000,
            scenario: "train".into(),
            init_from: None,
            curriculum_env_steps: 0,
        }
    }
}

/// `[workers]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkersConfig {
    /// Workers `dynav train` runs in-process.
    pub count: usize,
    /// Envs per worker.
    pub envs: usize,
    /// Threads stepping one worker's envs.
    pub env_threads: usize,
    /// Deadline of one act query, ms.
    pub act_timeout_ms: u64,
}

impl Default for WorkersConfig {
    fn default() -> Self {
        Self { count: 2, envs: 16, env_threads: 1, act_timeout_ms: 5000 }
    }
}

/// `[eval]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Evaluate after every this many updates (0 = never during training).
    pub every_updates: u64,
    /// Episodes per scenario.
    pub episodes: usize,
    /// Base of the fixed seed set.
    pub seed: u64,
    /// Scenarios: benchmark numbers 1..=5, or any name `dynav eval --scenarios` takes
    /// (`"train"`, `"mix"`, `"s3"`, `"dodge-fly-4"`). `"train"` flies the training arena of the
    /// run's sim config, so a sanity-stage run logs its own world's deterministic success.
    pub scenarios: Vec<EvalScenario>,
    /// Envs per scenario.
    pub envs: usize,
}

/// One entry of `[eval] scenarios`: a benchmark number or a scenario's name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum EvalScenario {
    /// A benchmark scenario, 1..=5.
    Benchmark(i64),
    /// A name, as `dynav eval --scenarios` takes it.
    Name(String),
}

impl EvalScenario {
    /// The scenario it names.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a number outside 1..=5 or a name that is no scenario.
    pub fn scenario(&self) -> Result<Scenario, TrainError> {
        let bad = |why: String| TrainError::Config(format!("[eval] scenarios: {why}"));
        match self {
            Self::Benchmark(n) => match u8::try_from(*n) {
                Ok(n @ 1..=5) => Ok(Scenario::Benchmark(n)),
                _ => Err(bad(format!("{n} is not a benchmark scenario (1..=5)"))),
            },
            Self::Name(name) => name.parse().map_err(|e| bad(format!("{name:?}: {e}"))),
        }
    }
}

impl From<u8> for EvalScenario {
    fn from(n: u8) -> Self {
        Self::Benchmark(i64::from(n))
    }
}

impl EvalConfig {
    /// One evaluation set per `[eval] scenarios` entry, on `sim`: the fixed episodes every
    /// periodic evaluation of a run flies. Entries that name no scenario are left out
    /// ([`TrainConfig::validate`] refuses them).
    pub fn sets(&self, sim: &std::sync::Arc<dynav_sim::config::SimConfig>) -> Vec<dynav_eval::EvalSet> {
        self.scenarios
            .iter()
            .filter_map(|s| s.scenario().ok())
            .map(|s| dynav_eval::EvalSet::new(sim.clone(), s, self.episodes, self.envs, self.seed))
            .collect()
    }

    /// The run log's `"kind":"eval"` line of `results` (the learning curve reads it).
    pub fn log_line(
        &self,
        policy_version: u64,
        env_steps: u64,
        results: &[dynav_eval::ScenarioResult],
    ) -> serde_json::Value {
        serde_json::json!({
            "kind": "eval",
            "policy_version": policy_version,
            "env_steps": env_steps,
            "episodes_per_scenario": self.episodes,
            "seed": self.seed,
            "results": results,
        })
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every_updates: 40,
            episodes: 10,
            seed: 1000,
            scenarios: (1..=5).map(EvalScenario::from).collect(),
            envs: 10,
        }
    }
}

/// `[checkpoint]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Checkpoint after every this many updates (and on SIGINT and at the end).
    pub every_updates: u64,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self { every_updates: 10 }
    }
}

/// A whole training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// `[run]`.
    pub run: RunConfig,
    /// `[net]`.
    pub net: NetConfig,
    /// `[ppo]`.
    pub ppo: PpoConfig,
    /// `[workers]`.
    pub workers: WorkersConfig,
    /// `[eval]`.
    pub eval: EvalConfig,
    /// `[checkpoint]`.
    pub checkpoint: CheckpointConfig,
    /// `[distill]`: DAgger from a hand-written pilot (`dynav train distill`); absent in a plain
    /// PPO config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distill: Option<crate::distill::DistillConfig>,
    /// `[dqn]`: the Double-DQN baseline (`dynav train dqn`, with `[net] head = "q"`); absent in a
    /// PPO config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dqn: Option<crate::dqn::DqnConfig>,
}

/// Checks that the network's constants that describe the simulator's observation match it:
/// the range-rate channel's column period (`1 / timing.control_hz`, one sub-scan per decision)
/// and `d_max` (the encoder's), within 0.1 %.
///
/// # Errors
/// [`TrainError::Config`] naming both values when they differ.
pub fn check_net_against_sim(net: &NetConfig, sim: &dynav_sim::config::SimConfig) -> Result<(), TrainError> {
    let Some(r) = &net.range_rate else { return Ok(()) };
    let (d_max, period) = (sim.encoder.d_max, 1.0 / sim.timing.control_hz);
    if r.same_unit(&crate::config::RangeRate { column_s: period, d_max, ..*r }) {
        return Ok(());
    }
    Err(TrainError::Config(format!(
        "[net] range_rate reads map columns of {} s and {} m, but the sim config's encoder gives columns of {period} s \
         (1 / timing.control_hz) and d_max {d_max} m: the rates would be wrong",
        r.column_s, r.d_max
    )))
}

impl TrainConfig {
    /// The embedded default.
    ///
    /// # Errors
    /// Never for the shipped file (a test holds it to that).
    pub fn embedded() -> Result<Self, TrainError> {
        Self::from_toml(DEFAULT_TRAIN_TOML)
    }

    /// Parses and validates a TOML text.
    ///
    /// # Errors
    /// [`TrainError::Toml`] with the parser's message, or the validator's error.
    pub fn from_toml(text: &str) -> Result<Self, TrainError> {
        let c: TrainConfig = toml::from_str(text)?;
        c.validate()?;
        Ok(c)
    }

    /// Reads a TOML file.
    ///
    /// # Errors
    /// [`TrainError::ConfigFile`] wrapping [`TrainConfig::from_toml`]'s error, or
    /// [`TrainError::Io`].
    pub fn from_file(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        Self::from_toml(&text)
            .map_err(|e| TrainError::ConfigFile { path: path.display().to_string(), source: Box::new(e) })
    }

    /// The config as TOML (written beside a run's outputs).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise the config: {e}\n"))
    }

    /// The training scenario.
    ///
    /// # Errors
    /// [`TrainError::Scenario`] if `[run] scenario` names none.
    pub fn scenario(&self) -> Result<Scenario, TrainError> {
        self.run
            .scenario
            .parse::<Scenario>()
            .map_err(|source| TrainError::Scenario { value: self.run.scenario.clone(), source })
    }

    /// The policy versions over which the workers' curriculum difficulty goes from 0 to 1
    /// (`[run] curriculum_env_steps` in PPO updates of `[ppo] buffer` env steps), or `None`
    /// without a curriculum.
    #[must_use]
    pub fn curriculum_versions(&self) -> Option<u64> {
        (self.run.curriculum_env_steps > 0)
            .then(|| self.run.curriculum_env_steps.div_ceil((self.ppo.buffer as u64).max(1)).max(1))
    }

    /// Checks every section.
    ///
    /// # Errors
    /// The first problem: [`TrainError::Ppo`], [`TrainError::NetConfig`],
    /// [`TrainError::Scenario`], [`TrainError::PolicyName`] or [`TrainError::Config`].
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Config(m));
        self.ppo.validate()?;
        self.net.validate()?;
        self.scenario()?;
        dynav_proto::keys::validate_chunk("policy name", &self.run.policy)
            .map_err(|source| TrainError::PolicyName { value: self.run.policy.clone(), source })?;
        if self.run.total_env_steps == 0 {
            return bad("[run] total_env_steps must be at least 1".into());
        }
        if self.run.curriculum_env_steps > 0 && self.scenario()? != Scenario::Mix {
            return bad(format!(
                "[run] curriculum_env_steps ramps the \"mix\" scenario's worlds; scenario {:?} has none",
                self.run.scenario
            ));
        }
        if self.workers.envs == 0 || self.workers.act_timeout_ms == 0 {
            return bad("[workers] envs and act_timeout_ms must be at least 1".into());
        }
        if self.eval.episodes == 0 || self.eval.envs == 0 {
            return bad("[eval] episodes and envs must be at least 1".into());
        }
        for s in &self.eval.scenarios {
            s.scenario()?;
        }
        if let Some(d) = &self.distill {
            d.validate()?;
        }
        if let Some(d) = &self.dqn {
            d.validate()?;
        }
        if (self.net.head == crate::config::Head::Q) != self.dqn.is_some() {
            return bad(
                "[net] head = \"q\" and a [dqn] section go together: a Q network is trained by `dynav train dqn`, \
                 a Gaussian one by PPO or distillation"
                    .into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The error and its sources, as anyhow's `{:#}` prints them.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut s = e.to_string();
        let mut next = e.source();
        while let Some(c) = next {
            s.push_str(": ");
            s.push_str(&c.to_string());
            next = c.source();
        }
        s
    }

    #[test]
    fn the_embedded_config_is_the_default_and_round_trips() {
        let c = TrainConfig::embedded().unwrap();
        assert_eq!(c.ppo, PpoConfig::default(), "train.toml writes out PpoConfig's defaults");
        assert_eq!(c.run, RunConfig::default());
        assert_eq!(c.workers, WorkersConfig::default());
        assert_eq!(c.eval, EvalConfig::default());
        assert_eq!(c.net.label(), "tiny");
        // The recipe flies the goal frame; an absent key still means the world frame (older
        // configs and checkpoints).
        assert_eq!(c.net.frame, crate::config::Frame::Goal);
        assert_eq!(
            TrainConfig::from_toml("[net]\npreset = \"tiny\"\n").unwrap().net.frame,
            crate::config::Frame::World
        );
        assert_eq!(TrainConfig::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn eval_scenarios_take_benchmark_numbers_and_names() {
        let c = TrainConfig::from_toml("[eval]\nscenarios = [1, \"train\", \"s5\", \"dodge-fly-4\"]\n").unwrap();
        let sim = std::sync::Arc::new(dynav_sim::config::SimConfig::default());
        let got: Vec<Scenario> = c.eval.sets(&sim).iter().map(|s| s.scenario).collect();
        assert_eq!(got[..3], [Scenario::Benchmark(1), Scenario::Training, Scenario::Benchmark(5)]);
        assert_eq!(got[3].to_string(), "dodge-fly-4");
        // The resolved config a run writes keeps numbers as numbers and reads back the same.
        let text = toml::to_string(&c).unwrap();
        assert!(text.contains("scenarios = [1, \"train\", \"s5\", \"dodge-fly-4\"]"), "{text}");
        assert_eq!(TrainConfig::from_toml(&text).unwrap(), c);
        let d = toml::to_string(&TrainConfig::default()).unwrap();
        assert!(d.contains("scenarios = [1, 2, 3, 4, 5]"), "{d}");
    }

    #[test]
    fn bad_configs_say_what_is_wrong() {
        let e = chain(&TrainConfig::from_toml("[ppo]\nbatch = 3\n").unwrap_err());
        assert!(e.contains("unknown field `batch`"), "{e}");
        let e = chain(&TrainConfig::from_toml("[ppo]\nminibatch = 4096\nbuffer = 1024\n").unwrap_err());
        assert!(e.contains("[ppo]") && e.contains("buffer (1024) must hold at least one minibatch (4096)"), "{e}");
        let e = chain(&TrainConfig::from_toml("[eval]\nscenarios = [6]\n").unwrap_err());
        assert!(e.contains("6 is not a benchmark scenario"), "{e}");
        let e = chain(&TrainConfig::from_toml("[eval]\nscenarios = [1, \"moon\"]\n").unwrap_err());
        assert!(e.contains("[eval] scenarios: \"moon\"") && e.contains("unknown scenario"), "{e}");
        let e = TrainConfig::from_toml("[run]\nscenario = \"moon\"\n").unwrap_err();
        assert!(e.to_string().contains("[run] scenario \"moon\""), "{e}");
        assert!(matches!(e, TrainError::Scenario { .. }) && chain(&e).contains("unknown scenario"), "{}", chain(&e));
        let e = TrainConfig::from_toml("[run]\npolicy = \"a/b\"\n").unwrap_err();
        assert!(e.to_string().contains("[run] policy"), "{e}");
        assert!(std::error::Error::source(&e).is_some_and(|s| s.to_string().contains("'/'")), "{}", chain(&e));
    }

    #[test]
    fn the_curriculum_ramps_over_whole_updates_of_the_mix_only() {
        assert_eq!(TrainConfig::default().curriculum_versions(), None);
        let c =
            TrainConfig::from_toml("[run]\nscenario = \"mix\"\ncurriculum_env_steps = 512000\n[ppo]\nbuffer = 10240\n")
                .unwrap();
        assert_eq!(c.curriculum_versions(), Some(50));
        let c = TrainConfig::from_toml("[run]\nscenario = \"mix\"\ncurriculum_env_steps = 1\n").unwrap();
        assert_eq!(c.curriculum_versions(), Some(1));
        let e = TrainConfig::from_toml("[run]\ncurriculum_env_steps = 512000\n").unwrap_err();
        assert!(e.to_string().contains("curriculum_env_steps") && e.to_string().contains("\"train\""), "{e}");
    }

    #[test]
    fn a_bad_config_file_names_the_file_and_keeps_the_cause() {
        let dir = std::env::temp_dir().join(format!("dynav-train-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        std::fs::write(&path, "[ppo]\nbatch = 3\n").unwrap();
        let e = TrainConfig::from_file(&path).unwrap_err();
        let _ = std::fs::remove_dir_all(&dir);
        assert!(e.to_string().contains("bad.toml"), "{e}");
        assert!(chain(&e).contains("unknown field `batch`"), "{}", chain(&e));
    }
}
