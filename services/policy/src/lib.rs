//! dynav-policy: the policy contract, ONNX inference through `ort`, the batching policy server
//! with hot reload, and the `PolicyClient` (DESIGN §7, §8).
//!
//! Without the default `runtime` feature the crate is only the contract ([`spec`]), the action
//! distribution ([`sampling`]) and the client ([`client`]): what a simulator or a drone-side
//! bridge needs to ask a remote server, free of any inference or training framework.

pub mod client;
pub mod sampling;
pub mod spec;

#[cfg(feature = "runtime")]
pub mod bench;
#[cfg(feature = "runtime")]
pub mod model;
#[cfg(feature = "runtime")]
pub mod runtime;
#[cfg(feature = "runtime")]
pub mod server;

pub use client::{ClientError, PolicyClient};
