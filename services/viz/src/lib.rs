//! # dynav-viz: the dynav bus, live, in Foxglove
//!
//! A [Foxglove](https://foxglove.dev) WebSocket server ([`ws::FoxgloveServer`]) and the forwarder
//! that feeds it from Zenoh ([`bus::Forwarder`]): every dynav key whose ROS 2 type is known —
//! the agents' point clouds, odometry, obstacle maps, commands, goals, status, and whatever
//! topic the key space gains — is advertised as a `cdr` channel with its `ros2msg` schema, and
//! its samples are streamed to the subscribed viewers byte for byte. Foxglove (the desktop app
//! or the browser) opens `ws://HOST:PORT` and decodes them as it decodes a ROS 2 bag.
//!
//! The command line starts it with `--foxglove ADDR` (`dynav sim`, `sitl`, `replay`, `bridge`,
//! and `dynav-bridge`; see `dynav_cli::foxglove`).
//!
//! ```no_run
//! use dynav_viz::{bus::Forwarder, ws::FoxgloveServer};
//! # fn example(session: &zenoh::Session) -> Result<(), dynav_viz::VizError> {
//! let server = FoxgloveServer::start("127.0.0.1:8765".parse().expect("addr"), "dynav")?;
//! let forwarder = Forwarder::start(session, server.handle())?;
//! // ... until the service ends; dropping them stops both.
//! # Ok(()) }
//! ```
//!
//! ## The protocol subset served
//!
//! Foxglove WebSocket protocol v1 (`foxglove.websocket.v1`, foxglove/ws-protocol `docs/spec.md`):
//!
//! * Handshake: a client must offer the subprotocol `foxglove.websocket.v1`; the server selects
//!   it. Any other WebSocket or HTTP request is refused with `400 Bad Request` and a one-line
//!   reason. Client messages are limited to 1 MiB.
//! * Server to client, text: `serverInfo` on connect (`name`, `capabilities: []` — none of the
//!   optional capabilities, `supportedEncodings: []`, `metadata`, `sessionId`), then one
//!   `advertise` of every channel (possibly empty), then an `advertise` per new channel and an
//!   `unadvertise` per withdrawn one; `status` (level 0 info, 1 warning, 2 error) answering the
//!   client's mistakes.
//! * Server to client, binary: Message Data only (opcode `0x01`, subscription id `u32` LE,
//!   timestamp in nanoseconds `u64` LE, the payload). No Time, services, parameters, assets or
//!   connection graph.
//! * Client to server: `subscribe` (`subscriptions: [{id, channelId}]`) and `unsubscribe`
//!   (`subscriptionIds`). A subscription to an unknown channel, a reused subscription id, a
//!   second subscription to one channel or a malformed message gets a `status` error; an
//!   unknown subscription id a warning; every other operation (client advertise, parameters,
//!   connection graph, assets, binary client messages) a warning that it is not supported. None
//!   of these ends the connection.
//! * Latest message: the server keeps the last message of each channel and sends it to a
//!   client as it subscribes (as ROS's foxglove_bridge does for latched topics), so that a
//!   viewer connecting mid-run sees the current goal and map at once; publishing thus copies
//!   each payload once even when nobody subscribes (`ServerOptions::latch = false` turns it off).
//! * Flow control: each client has a bounded queue (1024 messages and 64 MiB by default,
//!   [`ws::ServerOptions`]); a client that reads too slowly loses the messages that do not fit,
//!   counted in [`ws::Stats::dropped`] and logged at most once a second per client. Publishing
//!   never waits for a client. Advertise and status messages are never dropped.

pub mod bus;
pub mod ws;

pub use bus::Forwarder;
pub use ws::{Channel, ChannelId, FoxgloveServer, ServerHandle, ServerOptions, Stats};

/// Errors of the Foxglove server and forwarder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VizError {
    /// The server's address cannot be listened on.
    #[error("cannot listen on {addr} for the Foxglove WebSocket server")]
    Bind {
        /// The address.
        addr: std::net::SocketAddr,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The server's thread or runtime did not start.
    #[error("cannot start the Foxglove WebSocket server's thread")]
    Start(#[source] std::io::Error),
    /// Zenoh refused the forwarder's subscriber.
    #[error("cannot subscribe to the bus for Foxglove: {0}")]
    Subscribe(String),
}
