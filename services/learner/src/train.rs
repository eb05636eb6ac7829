//! Training-run configuration (`[run]`, `[net]`, `[ppo]`, `[workers]`, `[eval]`,
//! `[checkpoint]`) and the errors of training. The embedded default is
//! `services/learner/config/train.toml` ([`DEFAULT_TRAIN_TOML`]).

use crate::config::NetConfig;
use crate::ppo::PpoConfig;
use dynav_sim::scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The embedded default training configuration.
pub const DEFAULT_TRAIN_TOML: &str = include_str!("../config/train.toml");

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration is invalid.
    #[error("config: {0}")]
    Config(String),
    /// The bus failed.
    #[error("bus: {0}")]
    Bus(String),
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
    /// A checkpoint is unreadable or does not fit the config.
    #[error("checkpoint {path}: {detail}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
    /// The network could not be built or exported.
    #[error("network: {0}")]
    Net(String),
    /// The policy server could not be reached in time.
    #[error("policy: {0}")]
    Policy(String),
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
    /// Training scenario: `train` or `1`..`5`.
    pub scenario: String,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            name: "default".into(),
            policy: "dynav-default".into(),
            seed: 1,
            total_env_steps: 3_000_000,
            scenario: "train".into(),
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
    /// Benchmark scenarios (1..=5).
    pub scenarios: Vec<u8>,
    /// Envs per scenario.
    pub envs: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { every_updates: 40, episodes: 10, seed: 1000, scenarios: vec![1, 2, 3, 4, 5], envs: 10 }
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
    /// [`TrainError::Config`] with the parser's or the validator's message.
    pub fn from_toml(text: &str) -> Result<Self, TrainError> {
        let c: TrainConfig = toml::from_str(text).map_err(|e| TrainError::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// Reads a TOML file.
    ///
    /// # Errors
    /// As [`TrainConfig::from_toml`], or [`TrainError::Io`].
    pub fn from_file(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        Self::from_toml(&text).map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))
    }

    /// The config as TOML (written beside a run's outputs).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise the config: {e}\n"))
    }

    /// The training scenario.
    ///
    /// # Errors
    /// [`TrainError::Config`] if `[run] scenario` names none.
    pub fn scenario(&self) -> Result<Scenario, TrainError> {
        self.run.scenario.parse::<Scenario>().map_err(|e| TrainError::Config(format!("[run] scenario: {e}")))
    }

    /// Checks every section.
    ///
    /// # Errors
    /// [`TrainError::Config`] naming the first problem.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Config(m));
        self.ppo.validate().map_err(|e| TrainError::Config(e.to_string()))?;
        self.net.validate().map_err(|e| TrainError::Config(e.to_string()))?;
        self.scenario()?;
        dynav_proto::keys::validate_chunk("policy name", &self.run.policy)
            .map_err(|e| TrainError::Config(format!("[run] policy: {e}")))?;
        if self.run.total_env_steps == 0 {
            return bad("[run] total_env_steps must be at least 1".into());
        }
        if self.workers.envs == 0 || self.workers.act_timeout_ms == 0 {
            return bad("[workers] envs and act_timeout_ms must be at least 1".into());
        }
        if self.eval.episodes == 0 || self.eval.envs == 0 {
            return bad("[eval] episodes and envs must be at least 1".into());
        }
        if let Some(s) = self.eval.scenarios.iter().find(|s| !(1..=5).contains(*s)) {
            return bad(format!("[eval] scenarios: {s} is not a benchmark scenario (1..=5)"));
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_config_is_the_default_and_round_trips() {
        let c = TrainConfig::embedded().unwrap();
        assert_eq!(c.ppo, PpoConfig::default(), "train.toml writes out PpoConfig's defaults");
        assert_eq!(c.run, RunConfig::default());
        assert_eq!(c.workers, WorkersConfig::default());
        assert_eq!(c.eval, EvalConfig::default());
        assert_eq!(c.net.label(), "tiny");
        assert_eq!(TrainConfig::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn bad_configs_say_what_is_wrong() {
        let e = TrainConfig::from_toml("[ppo]\nbatch = 3\n").unwrap_err().to_string();
        assert!(e.contains("unknown field `batch`"), "{e}");
        let e = TrainConfig::from_toml("[ppo]\nminibatch = 4096\nbuffer = 1024\n").unwrap_err().to_string();
        assert!(e.contains("buffer (1024) must hold at least one minibatch (4096)"), "{e}");
        let e = TrainConfig::from_toml("[eval]\nscenarios = [6]\n").unwrap_err().to_string();
        assert!(e.contains("6 is not a benchmark scenario"), "{e}");
        let e = TrainConfig::from_toml("[run]\nscenario = \"moon\"\n").unwrap_err().to_string();
        assert!(e.contains("[run] scenario"), "{e}");
        let e = TrainConfig::from_toml("[run]\npolicy = \"a/b\"\n").unwrap_err().to_string();
        assert!(e.contains("[run] policy"), "{e}");
    }
}
