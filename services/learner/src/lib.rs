//! dynav-learner: the policy network (burn) and its ONNX export to the policy contract
//! (DESIGN §7). PPO, rollout workers and checkpoints come next (issue 4, items 3-5).
//!
//! * [`config`]: [`NetConfig`], the network's sizes as a named [`Preset`] (`paper`, `small`,
//!   `tiny`) with optional overrides, TOML-friendly.
//! * [`net`]: [`PolicyNet`], a burn Module: an IMPALA-style ResNet encoder on the 36x36 obstacle
//!   map, a dense layer, the scaled state and command, an MLP, a tanh-mean actor with a learned
//!   log-std and a critic. Seeded initialisation: the same config and seed give the same weights.
//! * [`export`]: the ONNX ModelProto of a network, meeting `dynav_policy::spec` (dynamic batch,
//!   named inputs and outputs, metadata); ONNX Runtime and the burn forward pass agree.
//!
//! **Default preset.** [`DEFAULT_PRESET`] is `small` for now. Issue 4 asks for the largest
//! preset that meets the training-time target (90 % success on scenario 1 within 2 h on 2
//! cores); that is to be confirmed by training-time measurements once PPO runs, and the default
//! may change then.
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

pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod curve;
pub mod eval;
pub mod export;
pub mod learner;
pub mod local;
pub mod net;
pub mod ppo;
pub mod train;
pub mod worker;

pub use config::{ConfigError, NetConfig, Preset, DEFAULT_PRESET};
pub use export::{export_onnx, to_model_proto, write_onnx, ExportError, ExportMeta};
pub use net::{HostOutput, NetError, NetOutput, PolicyNet, COMMAND_SCALE, VELOCITY_SCALE};

/// The burn device the learner runs on by default: the `flex` CPU backend, without autodiff.
pub fn cpu_device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}
