//! dynav-learner: the policy network (burn) and its ONNX export to the policy contract
//! (DESIGN §7), PPO, the learner service and its rollout workers, checkpoints, evaluation.
//!
//! * [`config`]: [`NetConfig`], the network's sizes as a named [`Preset`] (`paper`, `small`,
//!   `tiny`) with optional overrides, TOML-friendly.
//! * [`net`]: [`PolicyNet`], a burn Module: an IMPALA-style ResNet encoder on the 36x36 obstacle
//!   map, a dense layer, the scaled state and command, an MLP, a tanh-mean actor with a learned
//!   log-std and a critic. Seeded initialisation: the same config and seed give the same weights.
//! * [`export`]: the ONNX ModelProto of a network, meeting `dynav_policy::spec` (dynamic batch,
//!   named inputs and outputs, metadata); ONNX Runtime and the burn forward pass agree.
//! * [`ppo`]: GAE, the clipped losses, Adam on flat parameters with a global gradient clip,
//!   [`ppo::Trainer`]; ML-Agents' defaults.
//! * [`worker`]: SEED-style rollout workers (VecEnv + the policy server's `act`, stochastic),
//!   publishing `RolloutChunk`s; [`learner`]: the learner service (chunks in, PPO updates,
//!   `PolicyUpdate` and `TrainStats` out, checkpoints, JSONL log, periodic evaluation);
//!   [`local`]: all of it in one process; [`train`]: the training config.
//! * evaluation is `dynav_eval`'s harness (the learner calls it for its periodic evaluations);
//!   [`checkpoint`]: the checkpoint file; [`curve`]: the learning-curve SVG; [`bench`]: the
//!   learner and whole-loop throughput table; [`distill`]: DAgger from a hand-written pilot into
//!   the network, the start of a PPO fine-tune; [`dqn`]: the Double-DQN baseline (replay buffer,
//!   target network, double-Q targets) on the same network with a Q head.
//!
//! **Default preset.** [`DEFAULT_PRESET`] is `tiny`, the preset whose training run met the
//! training-time target on this project's 2-core machine (models/dynav-default/README.md).
//!
//! **Inputs.** The network takes raw SI observations and scales them itself by fixed constants
//! (the exported graph does the same with a `Mul` by a constant): velocity / [`VELOCITY_SCALE`]
//! (6 m/s), previous acceleration / `a_max`, command / [`COMMAND_SCALE`] (10 m). The map is
//! already in [0, 1].
//!
//! **Backend.** burn 0.22's `flex` CPU backend (pure Rust, SIMD and rayon threads; set
//! `RAYON_NUM_THREADS`). Use `Device::flex()` for inference and `Device::flex().autodiff()` for
//! training; `model.valid()` drops the autodiff graph. This crate is for the learner side only:
//! nothing drone-side (proto, policy client, bridge) depends on it.

pub mod atomic;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod curve;
pub mod distill;
pub mod dqn;
pub mod export;
pub mod learner;
pub mod local;
pub mod metrics;
pub mod net;
pub mod ppo;
pub mod probe;
pub mod sitl;
pub mod train;
pub mod worker;

pub use config::{ConfigError, NetConfig, Preset, DEFAULT_PRESET};
pub use export::{export_onnx, to_model_proto, write_model_file, write_onnx, ExportError, ExportMeta};
pub use net::{HostOutput, NetError, NetOutput, PolicyNet, COMMAND_SCALE, VELOCITY_SCALE};

/// The burn device the learner runs on by default: the `flex` CPU backend, without autodiff.
pub fn cpu_device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}
