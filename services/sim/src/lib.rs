//! dynav-sim: the training world (DESIGN §5, §6).
pub mod config;
pub mod reward;
pub mod world;

/// Errors of the simulator library.
///
/// Variants that wrap another library's error keep it as their
/// [`source`](std::error::Error::source); their own message says what was being done.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A configuration value is missing, malformed or out of range.
    #[error("invalid sim config: {0}")]
    Config(String),
    /// A sim config is not valid TOML or does not have the config's shape.
    #[error("invalid sim config: not TOML of the sim config's shape")]
    Toml(#[from] toml::de::Error),
    /// The obstacle-map encoder settings (`encoder.*`) are invalid.
    #[error("invalid sim config: encoder settings")]
    Encoder(#[source] dynav_proto::ProtoError),
    /// A message could not be built from the simulator's state.
    #[error("cannot build the {what} message")]
    Message {
        /// Which message.
        what: &'static str,
        /// Why.
        #[source]
        source: dynav_proto::ProtoError,
    },
    /// A file, socket or thread could not be set up.
    #[error("{what}")]
    Io {
        /// What was being done.
        what: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The env thread pool could not be started.
    #[error("cannot start the env thread pool")]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
    /// The Zenoh session could not be opened.
    #[error(transparent)]
    Open(#[from] dynav_proto::bus::OpenError),
    /// A Zenoh call failed (declaring, publishing, subscribing).
    #[error(transparent)]
    Bus(#[from] dynav_proto::bus::ZenohError),
    /// A Zenoh key could not be built (an id or name that cannot be a key chunk).
    #[error("cannot build a zenoh key")]
    Key(#[from] dynav_proto::KeyError),
    /// A message could not be CDR-encoded.
    #[error("cannot encode a message as CDR")]
    Encode(#[from] dynav_proto::CdrError),
    /// The MAVLink link could not be opened.
    #[error(transparent)]
    Mav(#[from] dynav_proto::mav::MavError),
    /// The policy client could not be created (the configured policy name cannot form a key).
    #[error("invalid sim service config: policy {name:?}")]
    Policy {
        /// The policy name.
        name: String,
        /// Why.
        #[source]
        source: Box<dynav_policy::ClientError>,
    },
    /// A spawned task panicked or was cancelled.
    #[error("a background task of the sim service failed")]
    Task(#[from] tokio::task::JoinError),
    /// `dynav demo` did not see on the bus what the simulator did.
    #[error("demo: {0}")]
    Demo(String),
}
pub mod bench;
pub mod controller;
pub mod dynamics;
pub mod env;
pub mod impact;
pub mod lidar;
pub mod planner;
pub mod privileged;
pub mod scenario;
pub mod scene;
pub mod service;
pub mod tracker;
pub mod vec_env;
pub mod virtual_drone;
