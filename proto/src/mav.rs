//! MAVLink v2 over UDP, as PX4 speaks it for offboard control: the messages the bridge sends
//! (HEARTBEAT, SET_POSITION_TARGET_LOCAL_NED acceleration setpoints, COMMAND_LONG for the mode
//! and arming) and those the autopilot sends (HEARTBEAT with PX4's custom mode, COMMAND_ACK,
//! LOCAL_POSITION_NED, ATTITUDE). Framing is the `mavlink` crate's (common dialect); the socket
//! is ours, so both ends (the bridge, and the virtual drone standing in for PX4) share it.

use mavlink::dialects::common as mav;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader};
use std::net::{SocketAddr, UdpSocket};
use std::sync::Mutex;
use std::time::Duration;

/// `type_mask` of an acceleration-only setpoint: position, velocity, yaw and yaw rate ignored
/// (1+2+4+8+16+32+1024+2048 = 3135); afx, afy, afz used; not a force.
pub const ACCEL_ONLY: u16 = 3135;
/// PX4's custom main mode OFFBOARD.
pub const PX4_MAIN_OFFBOARD: u32 = 6;
/// PX4's custom main mode AUTO (sub mode LOITER = 3 is where the offboard-loss failsafe goes).
pub const PX4_MAIN_AUTO: u32 = 4;
/// PX4 sub mode AUTO_LOITER.
pub const PX4_SUB_LOITER: u32 = 3;

/// PX4's `custom_mode` of main mode `main` and sub mode `sub` (bits 16-23 and 24-31).
pub fn px4_custom_mode(main: u32, sub: u32) -> u32 {
    ((main & 0xff) << 16) | ((sub & 0xff) << 24)
}

/// The main mode in a PX4 `custom_mode`.
pub fn px4_main_mode(custom_mode: u32) -> u32 {
    (custom_mode >> 16) & 0xff
}

/// Errors of the MAVLink link.
#[derive(Debug, thiserror::Error)]
pub enum MavError {
    /// The socket failed.
    #[error("mavlink udp {addr}: {source}")]
    Io {
        /// Local or peer address.
        addr: String,
        /// Why.
        source: std::io::Error,
    },
    /// A message could not be encoded.
    #[error("mavlink encode: {0}")]
    Encode(String),
}

/// One end of a MAVLink UDP link. It sends to a fixed peer (`udpout`) or, if none is given, to
/// whoever sent the last datagram (`udpin`, as PX4's offboard link does).
#[derive(Debug)]
pub struct Link {
    socket: UdpSocket,
    peer: Mutex<Option<SocketAddr>>,
    fixed_peer: bool,
    header: Mutex<MavHeader>,
}

impl Link {
    /// Binds `local` (e.g. `0.0.0.0:14540`); sends to `peer` if given, else replies to the last
    /// sender. Sends as `system_id`/`component_id`.
    ///
    /// # Errors
    /// [`MavError::Io`] if the socket cannot be bound.
    pub fn bind(local: &str, peer: Option<SocketAddr>, system_id: u8, component_id: u8) -> Result<Self, MavError> {
        let socket = UdpSocket::bind(local).map_err(|e| MavError::Io { addr: local.to_string(), source: e })?;
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(|e| MavError::Io { addr: local.to_string(), source: e })?;
        Ok(Self {
            socket,
            fixed_peer: peer.is_some(),
            peer: Mutex::new(peer),
            header: Mutex::new(MavHeader { system_id: system_id.into(), component_id, sequence: 0 }),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    /// The peer datagrams go to, if known.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer.lock().ok().and_then(|p| *p)
    }

    /// Sends `msg`; returns false (and sends nothing) while no peer is known.
    ///
    /// # Errors
    /// [`MavError`] on encoding or socket errors.
    pub fn send(&self, msg: &MavMessage) -> Result<bool, MavError> {
        let Some(peer) = self.peer() else { return Ok(false) };
        let mut buf = Vec::with_capacity(64);
        {
            let mut h = self.header.lock().map_err(|_| MavError::Encode("header lock poisoned".into()))?;
            mavlink::write_v2_msg(&mut buf, *h, msg).map_err(|e| MavError::Encode(e.to_string()))?;
            h.sequence = h.sequence.wrapping_add(1);
        }
        self.socket.send_to(&buf, peer).map_err(|e| MavError::Io { addr: peer.to_string(), source: e })?;
        Ok(true)
    }

    /// Receives the messages of one datagram (waits up to 50 ms); empty on timeout. Frames that
    /// do not parse (unknown ids or enum values) are skipped.
    ///
    /// # Errors
    /// [`MavError::Io`] on socket errors other than the timeout.
    pub fn recv(&self) -> Result<Vec<(MavHeader, MavMessage)>, MavError> {
        let mut buf = [0u8; 2048];
        let (n, from) = match self.socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                return Ok(Vec::new())
            }
            Err(e) => return Err(MavError::Io { addr: "recv".into(), source: e }),
        };
        if !self.fixed_peer {
            if let Ok(mut p) = self.peer.lock() {
                *p = Some(from);
            }
        }
        let mut out = Vec::new();
        let mut reader = MavlinkReader::new(&buf[..n]);
        loop {
            match reader.read_any_message::<MavMessage>() {
                Ok(m) => out.push(m),
                Err(MessageReadError::Parse(_)) => continue,
                Err(_) => break,
            }
        }
        Ok(out)
    }
}

/// The bridge's acceleration setpoint: `accel_ned` (m/s^2, NED, without gravity) to
/// `target`, in `MAV_FRAME_LOCAL_NED` with `type_mask` [`ACCEL_ONLY`].
pub fn accel_setpoint(time_boot_ms: u32, target: (u8, u8), accel_ned: [f32; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: mav::PositionTargetTypemask::from_bits_retain(ACCEL_ONLY),
        afx: accel_ned[0],
        afy: accel_ned[1],
        afz: accel_ned[2],
        ..mav::SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
    })
}

/// A heartbeat of an onboard computer (the bridge).
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mav::MavModeFlag::empty(),
        system_status: mav::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A PX4 heartbeat (the virtual drone's): quadrotor, `custom_mode`, armed or not.
pub fn px4_heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    let mut base = mav::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        custom_mode,
        mavtype: mav::MavType::MAV_TYPE_QUADROTOR,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: if armed { mav::MavState::MAV_STATE_ACTIVE } else { mav::MavState::MAV_STATE_STANDBY },
        mavlink_version: 3,
    })
}

/// COMMAND_LONG `MAV_CMD_DO_SET_MODE` to PX4 OFFBOARD.
pub fn set_offboard(target: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
        target_system: target.0,
        target_component: target.1,
        command: mav::MavCmd::MAV_CMD_DO_SET_MODE,
        confirmation: 0,
        param1: 1.0,
        param2: PX4_MAIN_OFFBOARD as f32,
        ..mav::COMMAND_LONG_DATA::DEFAULT
    })
}

/// COMMAND_LONG `MAV_CMD_COMPONENT_ARM_DISARM`.
pub fn arm(target: (u8, u8), on: bool) -> MavMessage {
    MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
        target_system: target.0,
        target_component: target.1,
        command: mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        confirmation: 0,
        param1: if on { 1.0 } else { 0.0 },
        ..mav::COMMAND_LONG_DATA::DEFAULT
    })
}

/// COMMAND_ACK for `command` with `accepted` or denied.
pub fn ack(command: mav::MavCmd, accepted: bool) -> MavMessage {
    MavMessage::COMMAND_ACK(mav::COMMAND_ACK_DATA {
        command,
        result: if accepted { mav::MavResult::MAV_RESULT_ACCEPTED } else { mav::MavResult::MAV_RESULT_DENIED },
    })
}

/// LOCAL_POSITION_NED from ENU position and velocity.
pub fn local_position(time_boot_ms: u32, pos_enu: [f32; 3], vel_enu: [f32; 3]) -> MavMessage {
    let p = crate::frames::enu_to_ned(pos_enu);
    let v = crate::frames::enu_to_ned(vel_enu);
    MavMessage::LOCAL_POSITION_NED(mav::LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: p[0],
        y: p[1],
        z: p[2],
        vx: v[0],
        vy: v[1],
        vz: v[2],
    })
}

/// ATTITUDE (roll, pitch, NED yaw), radians.
pub fn attitude(time_boot_ms: u32, roll: f32, pitch: f32, yaw_ned: f32) -> MavMessage {
    MavMessage::ATTITUDE(mav::ATTITUDE_DATA { time_boot_ms, roll, pitch, yaw: yaw_ned, ..mav::ATTITUDE_DATA::DEFAULT })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn setpoints_round_trip_over_udp_with_px4_fields() {
        let a = Link::bind("127.0.0.1:0", None, 1, 1).unwrap();
        let b = Link::bind("127.0.0.1:0", a.local_addr(), 255, 191).unwrap();
        assert!(!a.send(&px4_heartbeat(0, false)).unwrap(), "udpin: no peer before the first datagram");
        assert!(b.send(&accel_setpoint(7, (1, 1), [1.0, -2.0, 0.5])).unwrap());
        let got = (0..20).flat_map(|_| a.recv().unwrap()).next().unwrap();
        assert_eq!(got.0.system_id, 255);
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = got.1 else { panic!("{got:?}") };
        assert_eq!(sp.type_mask.bits(), 3135);
        assert_eq!(sp.coordinate_frame, mav::MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((sp.afx, sp.afy, sp.afz, sp.time_boot_ms), (1.0, -2.0, 0.5, 7));
        // a learnt its peer from the datagram and can answer.
        assert!(a.send(&px4_heartbeat(px4_custom_mode(PX4_MAIN_OFFBOARD, 0), true)).unwrap());
        let got = (0..20).flat_map(|_| b.recv().unwrap()).next().unwrap();
        let MavMessage::HEARTBEAT(hb) = got.1 else { panic!() };
        assert_eq!(px4_main_mode(hb.custom_mode), 6);
        assert_eq!(hb.custom_mode, 0x60000);
        assert!(hb.base_mode.contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }
}
