//! MAVLink: one fixed autopilot address and (system, component) id, optionally signed; anything
//! else is dropped, counted and logged. The receive thread keeps the autopilot's state from its
//! heartbeats for the setpoint loop (no heartbeat within its timeout is a failsafe there).

use super::{BridgeError, Shared, Vehicle};
use crate::config::BridgeConfig;
use dynav_proto::mav::{Dropped, Link};
use mavlink::dialects::common::{MavMessage, MavModeFlag};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Opens the link to the configured autopilot only.
///
/// # Errors
/// [`BridgeError`] if the link settings are bad or the socket cannot be opened.
pub(super) fn open_link(cfg: &BridgeConfig) -> Result<Arc<Link>, BridgeError> {
    let link = Arc::new(Link::open(cfg.mavlink.link()?)?);
    tracing::info!(
        listen = %cfg.mavlink.listen,
        peer = %link.peer(),
        signed = link.signed(),
        "MAVLink link open to the autopilot {}/{}",
        cfg.mavlink.target_system,
        cfg.mavlink.target_component
    );
    Ok(link)
}

/// Starts the MAVLink receive thread.
///
/// # Errors
/// [`BridgeError::Io`] if the thread cannot be started.
pub(super) fn spawn_receive(
    link: &Arc<Link>,
    shared: &Arc<Shared>,
) -> Result<std::thread::JoinHandle<()>, BridgeError> {
    let (link, sh) = (link.clone(), shared.clone());
    std::thread::Builder::new()
        .name("dynav-bridge-mav-rx".into())
        .spawn(move || mav_receive(&link, &sh))
        .map_err(|source| BridgeError::Io { what: "cannot start the MAVLink receive thread".into(), source })
}

/// The MAVLink receive thread: heartbeats of the configured autopilot update the shared
/// `vehicle`; dropped traffic is logged (the first of each kind, then every 100th) and counted by
/// the link.
fn mav_receive(link: &Link, sh: &Shared) {
    let mut logged = 0u64;
    while !sh.stop.load(Ordering::Relaxed) {
        match link.recv() {
            Ok(r) => {
                for d in r.dropped {
                    logged += 1;
                    if logged == 1 || logged.is_multiple_of(100) {
                        let why = match d {
                            Dropped::ForeignAddress(a) => format!("a datagram from {a}, not the autopilot's address"),
                            Dropped::ForeignId(s, c) => format!("frames from system {s} component {c}"),
                            Dropped::Unsigned => "frames not signed with the link's key".into(),
                        };
                        tracing::warn!(dropped_so_far = logged, "MAVLink: dropped {why}");
                    }
                }
                for (_, m) in r.messages {
                    match m {
                        MavMessage::HEARTBEAT(hb) => {
                            sh.stats.heartbeats.fetch_add(1, Ordering::Relaxed);
                            if let Ok(mut v) = sh.vehicle.lock() {
                                *v = Vehicle {
                                    armed: hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                                    custom_mode: hb.custom_mode,
                                    heard_at: Some(Instant::now()),
                                };
                            }
                        }
                        MavMessage::COMMAND_ACK(a) => {
                            tracing::info!(command = ?a.command, result = ?a.result, "autopilot ack");
                        }
                        _ => {}
                    }
                }
            }
            Err(e) => {
                tracing::warn!("mavlink receive: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}
