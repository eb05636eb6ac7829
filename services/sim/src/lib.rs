//! dynav-sim: the training world (DESIGN §5, §6).
pub mod config;
pub mod reward;
pub mod world;

/// Errors of the simulator library.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A configuration value is missing, malformed or out of range.
    #[error("invalid sim config: {0}")]
    Config(String),
    /// The Zenoh bus could not be joined or used.
    #[error("bus: {0}")]
    Bus(String),
}
pub mod bench;
pub mod controller;
pub mod dynamics;
pub mod env;
pub mod lidar;
pub mod planner;
pub mod scenario;
pub mod service;
pub mod vec_env;
pub mod virtual_drone;
