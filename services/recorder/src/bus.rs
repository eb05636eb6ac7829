//! Joining the bus with dynav's settings ([`dynav_proto::bus::BusConfig`]: explicit endpoints,
//! multicast scouting off), from the recorder's blocking threads.

use crate::RecorderError;
use dynav_proto::bus::{BusConfig, OpenError};
use zenoh::Wait;

/// Opens a Zenoh session (blocking; the async form is [`dynav_proto::bus::open`]).
///
/// # Errors
/// [`RecorderError::Open`] for an invalid configuration or a session that cannot be opened.
pub fn open_session(bus: &BusConfig) -> Result<zenoh::Session, RecorderError> {
    let config = dynav_proto::bus::zenoh_config(bus)?;
    Ok(zenoh::open(config).wait().map_err(OpenError::Open)?)
}
