//! `--foxglove ADDR`: the live view of a command's bus traffic in Foxglove (`dynav sim`, `sitl`,
//! `replay`, `bridge`, and `dynav-bridge`), off by default.
//!
//! With the flag, the command runs a Foxglove WebSocket server on ADDR ([`dynav_viz::ws`], on a
//! thread and small tokio runtime of its own, so that neither a viewer nor the service waits for
//! the other) and the forwarder of [`dynav_viz::bus`], which advertises every typed dynav key it
//! sees as a `cdr` channel with its `ros2msg` schema and streams the samples unchanged. Foxglove
//! connects to `ws://ADDR` ("Foxglove WebSocket" connection).
//!
//! Where the forwarder subscribes:
//!
//! * [`FoxgloveArgs::serve_on`]: on the command's own Zenoh session (`dynav sim`, `dynav bridge`):
//!   Zenoh delivers a session's own puts to its local subscribers, and the forwarder sees
//!   whatever else reaches the session too.
//! * [`FoxgloveArgs::serve_beside`]: on a session of its own that the command's session reaches,
//!   for commands whose session is opened by a library (`dynav replay`): a peer on a free
//!   loopback port that the command's peer connects to, or, for a command in client mode, a
//!   client of the same router.

use anyhow::{Context, Result};
use clap::Args;
use dynav_proto::bus::{self, BusConfig};
use dynav_proto::stop::Stop;
use dynav_viz::{Forwarder, FoxgloveServer, ServerOptions};
use std::net::SocketAddr;
use zenoh::Wait;

/// The `--foxglove` flag.
#[derive(Args, Debug, Clone, Default, PartialEq, Eq)]
pub struct FoxgloveArgs {
    /// Serve the bus live to Foxglove on this address, e.g. 127.0.0.1:8765 (default: off): a
    /// Foxglove WebSocket server (ws://ADDR, subprotocol foxglove.websocket.v1) with a channel
    /// for every typed dynav topic seen on the bus (point clouds, odometry, obstacle maps,
    /// commands, goals, status, ...), as ROS 2 CDR with the ros2msg schemas.
    #[arg(long = "foxglove", value_name = "ADDR")]
    pub foxglove: Option<SocketAddr>,
}

/// A running Foxglove server and its forwarder; dropping it stops both (and closes the
/// forwarder's own session, if it has one). Drop it outside async code (Zenoh's rule for
/// undeclaring synchronously).
#[derive(Debug)]
pub struct Foxglove {
    addr: SocketAddr,
    forwarder: Option<Forwarder>,
    server: Option<FoxgloveServer>,
    session: Option<zenoh::Session>,
}

impl Foxglove {
    /// The address the server listens on (the port the OS chose for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The server's counters (clients, messages sent and dropped).
    pub fn stats(&self) -> dynav_viz::Stats {
        self.server.as_ref().map(FoxgloveServer::stats).unwrap_or_default()
    }

    /// Also forwards the keys of `key_expr`, outside dynav's key space, as messages of
    /// `ros_type` (the bridge's ROS 2 sensor topics), seen on `session`.
    ///
    /// # Errors
    /// If the type has no embedded schema or Zenoh refuses the subscriber.
    pub fn add_typed(&mut self, session: &zenoh::Session, key_expr: &str, ros_type: &str) -> Result<()> {
        match self.forwarder.as_mut() {
            Some(f) => f.add_typed(session, key_expr, ros_type).context("--foxglove"),
            None => Ok(()),
        }
    }

    /// The forwarder's counters (samples seen, forwarded, skipped; channels).
    pub fn forward_stats(&self) -> dynav_viz::bus::ForwardStats {
        self.forwarder.as_ref().map(Forwarder::stats).unwrap_or_default()
    }
}

impl Drop for Foxglove {
    fn drop(&mut self) {
        drop(self.forwarder.take());
        drop(self.server.take());
        if let Some(s) = self.session.take() {
            if let Err(e) = s.close().wait() {
                tracing::debug!("closing the Foxglove forwarder's session: {e}");
            }
        }
    }
}

impl FoxgloveArgs {
    /// With `--foxglove ADDR`: serves on ADDR what `session` sees, until `stop` is asked for or
    /// the returned guard is dropped; without it, nothing (`None`). `service` names the server
    /// to the viewer (`dynav sim`). It returns once the address is bound.
    ///
    /// Call it outside async code (or on a multi-thread runtime): it declares a Zenoh
    /// subscriber synchronously.
    ///
    /// # Errors
    /// If the address cannot be listened on, or Zenoh refuses the subscriber.
    pub fn serve_on(&self, session: &zenoh::Session, service: &str, stop: &Stop) -> Result<Option<Foxglove>> {
        let Some(addr) = self.foxglove else { return Ok(None) };
        start(addr, service, session, None, stop).map(Some)
    }

    /// With `--foxglove ADDR`: serves on ADDR what a session of its own sees, one that the
    /// command's session, opened afterwards from `bus`, reaches: for a peer, the forwarder's
    /// session listens on a free loopback port that is added to `bus`'s connect endpoints; for
    /// a client, the forwarder's session is a client of the same router(s), with the same TLS
    /// settings. Without the flag, nothing (`None`) and `bus` is left as it is.
    ///
    /// # Errors
    /// If the address cannot be listened on, the forwarder's session does not open, or Zenoh
    /// refuses the subscriber.
    pub fn serve_beside(&self, bus: &mut BusConfig, service: &str, stop: &Stop) -> Result<Option<Foxglove>> {
        let Some(addr) = self.foxglove else { return Ok(None) };
        let (own, reach) = if bus.mode == "client" {
            (BusConfig { listen: vec![], acl: None, ..bus.clone() }, None)
        } else {
            let port = bus::free_loopback_port().context("--foxglove: no free loopback port for its Zenoh session")?;
            let ep = format!("tcp/127.0.0.1:{port}");
            (BusConfig::peer(vec![ep.clone()], vec![]), Some(ep))
        };
        let config = bus::zenoh_config(&own).context("--foxglove: the forwarder's Zenoh settings")?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("--foxglove: cannot open the forwarder's Zenoh session")?;
        let guard = start(addr, service, &session, Some(session.clone()), stop)?;
        if let Some(ep) = reach {
            bus.connect.push(ep);
        }
        Ok(Some(guard))
    }
}

fn start(
    addr: SocketAddr,
    service: &str,
    session: &zenoh::Session,
    own: Option<zenoh::Session>,
    stop: &Stop,
) -> Result<Foxglove> {
    let mut options = ServerOptions::new(service);
    options.metadata.insert("service".into(), service.into());
    options.metadata.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    options.stop = Some(stop.clone());
    let server = FoxgloveServer::start_with(addr, options).context("--foxglove")?;
    let forwarder = Forwarder::start(session, server.handle()).context("--foxglove")?;
    let addr = server.addr();
    tracing::info!("Foxglove WebSocket server on ws://{addr} (every typed dynav topic, ROS 2 CDR)");
    Ok(Foxglove { addr, forwarder: Some(forwarder), server: Some(server), session: own })
}

/// `dynav view`: the bus, live, in Foxglove, and nothing else: a viewer's own participant (e.g.
/// a client of the ground router, with an `observers` certificate when the router enforces
/// access control) that serves what it sees on a local Foxglove WebSocket. Watch a drone or a
/// cluster from the ground without a viewer port on the drone and without a second copy of the
/// streams over Wi-Fi per viewer.
#[derive(Args, Debug, Clone)]
pub struct ViewArgs {
    #[command(flatten)]
    pub zenoh: crate::ZenohArgs,
    /// Where to serve the Foxglove WebSocket, e.g. 127.0.0.1:8765.
    #[arg(long = "foxglove", value_name = "ADDR", default_value = "127.0.0.1:8765")]
    pub foxglove: SocketAddr,
}

/// Runs `dynav view` until SIGINT or SIGTERM.
///
/// # Errors
/// If the session does not open or the address cannot be listened on.
pub fn run_view(args: ViewArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let stop = crate::signals::stop_on_signals("stopping", crate::signals::Repeat::Abort);
    let session = rt.block_on(bus::open(&args.zenoh.to_bus()))?;
    let fox = FoxgloveArgs { foxglove: Some(args.foxglove) }.serve_on(&session, "dynav view", &stop)?;
    if let Some(f) = &fox {
        eprintln!("dynav view: Foxglove WebSocket on ws://{} (Ctrl-C or SIGTERM stops)", f.addr());
    }
    stop.wait();
    let (stats, forwarded) = fox.as_ref().map(|f| (f.stats(), f.forward_stats())).unwrap_or_default();
    drop(fox);
    rt.block_on(async {
        let _ = session.close().await;
    });
    eprintln!(
        "dynav view: {} channels, {} samples forwarded, {} messages sent to viewers, {} dropped for slow viewers",
        forwarded.channels, forwarded.forwarded, stats.sent, stats.dropped
    );
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        foxglove: FoxgloveArgs,
    }

    #[test]
    fn the_flag_is_off_by_default_and_takes_an_address() {
        assert_eq!(Cli::try_parse_from(["x"]).unwrap().foxglove.foxglove, None);
        let a = Cli::try_parse_from(["x", "--foxglove", "127.0.0.1:8765"]).unwrap().foxglove.foxglove;
        assert_eq!(a, Some("127.0.0.1:8765".parse().unwrap()));
        for bad in ["8765", "localhost", "ws://127.0.0.1:8765"] {
            assert!(Cli::try_parse_from(["x", "--foxglove", bad]).is_err(), "{bad}");
        }
        let mut bus = BusConfig::loopback_peer();
        let before = bus.clone();
        assert!(FoxgloveArgs::default().serve_beside(&mut bus, "x", &Stop::new()).unwrap().is_none());
        assert_eq!(bus, before, "nothing changes without the flag");
    }

    /// Beside a peer: the forwarder's session listens, the command's connects to it, and what
    /// the command publishes is served.
    #[test]
    fn beside_a_peer_the_commands_session_reaches_the_forwarder() {
        let args = FoxgloveArgs { foxglove: Some("127.0.0.1:0".parse().unwrap()) };
        let mut bus = BusConfig::loopback_peer();
        let stop = Stop::new();
        let fox = args.serve_beside(&mut bus, "test", &stop).unwrap().unwrap();
        assert_ne!(fox.addr().port(), 0);
        assert_eq!(bus.connect.len(), 1, "{bus:?}");
        assert!(bus.connect[0].starts_with("tcp/127.0.0.1:"));
        let session = zenoh::open(bus::zenoh_config(&bus).unwrap()).wait().unwrap();
        let t0 = std::time::Instant::now();
        while fox.forward_stats().channels == 0 {
            assert!(t0.elapsed() < std::time::Duration::from_secs(20), "the forwarder saw nothing");
            session.put("dynav/train/stats", vec![0u8, 1, 0, 0]).wait().unwrap();
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        assert_eq!(fox.stats().channels, 1);
        session.close().wait().unwrap();
        stop.stop();
        drop(fox);
    }
}
