//! MAVLink v2 over UDP, as PX4 speaks it for offboard control: the messages the bridge sends
//! (HEARTBEAT, SET_POSITION_TARGET_LOCAL_NED acceleration setpoints, COMMAND_LONG for the mode
//! and arming) and those the autopilot sends (HEARTBEAT with PX4's custom mode, COMMAND_ACK,
//! LOCAL_POSITION_NED, ATTITUDE). Framing is the `mavlink` crate's (common dialect); the socket
//! is ours, so both ends (the bridge, and the virtual drone standing in for PX4) share it.
//!
//! A [`Link`] talks to one configured peer and nothing else: datagrams from other addresses,
//! frames with other system/component ids and (with [`Signing`]) frames not signed with the
//! shared key are dropped and counted.

use mavlink::dialects::common as mav;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader, SigningConfig, SigningData};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// `type_mask` of an acceleration-only setpoint: position, velocity, yaw and yaw rate ignored
/// (1+2+4+8+16+32+1024+2048 = 3135); afx, afy, afz used; not a force.
pub const ACCEL_ONLY: u16 = 3135;
/// `type_mask` of a velocity-only setpoint: position, acceleration, force, yaw and yaw rate
/// ignored (1+2+4+64+128+256+1024+2048 = 3527); vx, vy, vz used.
pub const VELOCITY_ONLY: u16 = 3527;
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
    /// A signing key that is not 32 bytes of hex.
    #[error("mavlink signing key: {0}")]
    Key(String),
}

/// MAVLink 2 message signing of a link: the 32-byte secret shared with the autopilot and this
/// end's link id. With signing on, everything sent is signed and only frames signed with the same
/// key (and a newer timestamp than the last one of their stream) are accepted.
#[derive(Clone, PartialEq, Eq)]
pub struct Signing {
    /// The shared secret.
    pub key: [u8; 32],
    /// Link id written into our signatures.
    pub link_id: u8,
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the secret.
        f.debug_struct("Signing").field("key", &"<32 bytes>").field("link_id", &self.link_id).finish()
    }
}

impl Signing {
    /// Parses a key written as 64 hex digits (surrounding whitespace ignored).
    ///
    /// # Errors
    /// [`MavError::Key`] if it is not exactly 32 bytes of hex.
    pub fn from_hex(text: &str, link_id: u8) -> Result<Self, MavError> {
        let t = text.trim();
        if t.len() != 64 || !t.is_ascii() {
            return Err(MavError::Key(format!("expected 64 hex digits (32 bytes), got {} characters", t.len())));
        }
        let mut key = [0u8; 32];
        for (i, b) in key.iter_mut().enumerate() {
            *b = u8::from_str_radix(&t[2 * i..2 * i + 2], 16)
                .map_err(|_| MavError::Key(format!("not hex at position {}", 2 * i)))?;
        }
        Ok(Self { key, link_id })
    }
}

/// Who a link talks to, and what it accepts from there.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkConfig {
    /// Local UDP address to bind, e.g. `127.0.0.1:14540`.
    pub local: String,
    /// The one peer: every datagram goes there, and datagrams from any other address are dropped.
    pub peer: SocketAddr,
    /// Our system id.
    pub system_id: u8,
    /// Our component id.
    pub component_id: u8,
    /// Accept frames only from this (system id, component id); `None`: any id the peer uses.
    pub accept_from: Option<(u8, u8)>,
    /// MAVLink 2 signing; `None`: unsigned.
    pub signing: Option<Signing>,
}

/// What a link received and dropped.
#[derive(Debug, Default)]
pub struct LinkStats {
    /// Frames accepted.
    pub accepted: AtomicU64,
    /// Datagrams from an address other than the peer (dropped whole).
    pub foreign_datagrams: AtomicU64,
    /// Frames from the peer's address with another system or component id (dropped).
    pub foreign_frames: AtomicU64,
    /// Frames unsigned, wrongly signed or replayed while signing is on (dropped).
    pub unsigned_frames: AtomicU64,
}

/// Why a datagram or frame was dropped, as [`Link::recv`] reports it once per kind and datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dropped {
    /// From an address other than the peer.
    ForeignAddress(SocketAddr),
    /// From the peer's address with another (system, component) id.
    ForeignId(u32, u8),
    /// Not signed with our key (or a replayed signature).
    Unsigned,
}

/// What one datagram brought: the accepted messages, and what was dropped from it.
#[derive(Debug, Clone, Default)]
pub struct Received {
    /// Accepted messages with their headers.
    pub messages: Vec<(MavHeader, MavMessage)>,
    /// Why the rest was dropped (once per kind).
    pub dropped: Vec<Dropped>,
}

/// One end of a MAVLink UDP link to one fixed peer (`udpout`). It never learns its peer from
/// traffic: a link that replied to whoever sent the last datagram could be redirected by a single
/// spoofed packet.
pub struct Link {
    socket: UdpSocket,
    cfg: LinkConfig,
    signing: Option<SigningData>,
    header: Mutex<MavHeader>,
    stats: LinkStats,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link").field("cfg", &self.cfg).field("stats", &self.stats).finish()
    }
}

impl Link {
    /// Binds `cfg.local` and talks to `cfg.peer` only.
    ///
    /// # Errors
    /// [`MavError::Io`] if the socket cannot be bound.
    pub fn open(cfg: LinkConfig) -> Result<Self, MavError> {
        let socket = UdpSocket::bind(&cfg.local).map_err(|e| MavError::Io { addr: cfg.local.clone(), source: e })?;
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(|e| MavError::Io { addr: cfg.local.clone(), source: e })?;
        let signing =
            cfg.signing.as_ref().map(|s| SigningData::from_config(SigningConfig::new(s.key, s.link_id, true, false)));
        let header = MavHeader { system_id: cfg.system_id.into(), component_id: cfg.component_id, sequence: 0 };
        Ok(Self { socket, cfg, signing, header: Mutex::new(header), stats: LinkStats::default() })
    }

    /// The bound address.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    /// The peer datagrams go to.
    pub fn peer(&self) -> SocketAddr {
        self.cfg.peer
    }

    /// Counters of what was received and dropped.
    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// True if this link signs and checks signatures.
    pub fn signed(&self) -> bool {
        self.signing.is_some()
    }

    /// Sends `msg` to the peer (signed if signing is on).
    ///
    /// # Errors
    /// [`MavError`] on encoding or socket errors.
    pub fn send(&self, msg: &MavMessage) -> Result<(), MavError> {
        let mut buf = Vec::with_capacity(80);
        {
            let mut h = self.header.lock().map_err(|_| MavError::Encode("header lock poisoned".into()))?;
            mavlink::write_v2_msg_signed(&mut buf, *h, msg, self.signing.as_ref())
                .map_err(|e| MavError::Encode(e.to_string()))?;
            h.sequence = h.sequence.wrapping_add(1);
        }
        self.socket
            .send_to(&buf, self.cfg.peer)
            .map_err(|e| MavError::Io { addr: self.cfg.peer.to_string(), source: e })?;
        Ok(())
    }

    /// Receives the accepted messages of one datagram (waits up to 50 ms; empty on timeout), and
    /// what was dropped from it. Frames that do not parse (unknown ids or enum values) are skipped.
    ///
    /// # Errors
    /// [`MavError::Io`] on socket errors other than the timeout.
    pub fn recv(&self) -> Result<Received, MavError> {
        let mut buf = [0u8; 2048];
        let (n, from) = match self.socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                return Ok(Received::default())
            }
            Err(e) => return Err(MavError::Io { addr: "recv".into(), source: e }),
        };
        if from != self.cfg.peer {
            self.stats.foreign_datagrams.fetch_add(1, Ordering::Relaxed);
            return Ok(Received { messages: Vec::new(), dropped: vec![Dropped::ForeignAddress(from)] });
        }
        let data = &buf[..n];
        let mut dropped = Vec::new();
        // Every frame of the datagram, signature unchecked ...
        let all = read_frames(data, None);
        // ... and those whose signature holds (the reader skips the others silently).
        let frames = match &self.signing {
            Some(s) => {
                let good = read_frames(data, Some(s));
                let bad = all.len().saturating_sub(good.len());
                if bad > 0 {
                    self.stats.unsigned_frames.fetch_add(bad as u64, Ordering::Relaxed);
                    dropped.push(Dropped::Unsigned);
                }
                good
            }
            None => all,
        };
        let mut out = Vec::with_capacity(frames.len());
        for (h, m) in frames {
            if let Some((sys, comp)) = self.cfg.accept_from {
                if h.system_id != u32::from(sys) || h.component_id != comp {
                    self.stats.foreign_frames.fetch_add(1, Ordering::Relaxed);
                    if !dropped.contains(&Dropped::ForeignId(h.system_id, h.component_id)) {
                        dropped.push(Dropped::ForeignId(h.system_id, h.component_id));
                    }
                    continue;
                }
            }
            self.stats.accepted.fetch_add(1, Ordering::Relaxed);
            out.push((h, m));
        }
        Ok(Received { messages: out, dropped })
    }
}

fn read_frames(data: &[u8], signing: Option<&SigningData>) -> Vec<(MavHeader, MavMessage)> {
    let mut out = Vec::new();
    let mut reader = MavlinkReader::new(data);
    loop {
        match reader.read_any_message_signed::<MavMessage>(signing) {
            Ok(m) => out.push(m),
            Err(MessageReadError::Parse(_)) => continue,
            Err(_) => break,
        }
    }
    out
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

/// A zero-velocity setpoint to `target` (`MAV_FRAME_LOCAL_NED`, `type_mask` [`VELOCITY_ONLY`]):
/// the autopilot holds still with its own estimator. It carries no state of the sender's, so it
/// is what a sender without a fresh estimate of its own may still command.
pub fn velocity_hold(time_boot_ms: u32, target: (u8, u8)) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: mav::PositionTargetTypemask::from_bits_retain(VELOCITY_ONLY),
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

    fn cfg(peer: SocketAddr, id: (u8, u8)) -> LinkConfig {
        LinkConfig {
            local: "127.0.0.1:0".into(),
            peer,
            system_id: id.0,
            component_id: id.1,
            accept_from: None,
            signing: None,
        }
    }

    /// Binds two links to each other (a's peer is b and b's peer is a).
    fn pair(a_id: (u8, u8), b_id: (u8, u8), a_accept: Option<(u8, u8)>) -> (Link, Link) {
        let sa = UdpSocket::bind("127.0.0.1:0").unwrap();
        let sb = UdpSocket::bind("127.0.0.1:0").unwrap();
        let (pa, pb) = (sa.local_addr().unwrap(), sb.local_addr().unwrap());
        drop((sa, sb));
        let a = Link::open(LinkConfig { local: pa.to_string(), accept_from: a_accept, ..cfg(pb, a_id) }).unwrap();
        let b = Link::open(LinkConfig { local: pb.to_string(), ..cfg(pa, b_id) }).unwrap();
        (a, b)
    }

    fn recv_some(l: &Link) -> (Vec<(MavHeader, MavMessage)>, Vec<Dropped>) {
        let (mut got, mut dropped) = (Vec::new(), Vec::new());
        for _ in 0..10 {
            let r = l.recv().unwrap();
            got.extend(r.messages);
            dropped.extend(r.dropped);
            if !got.is_empty() || !dropped.is_empty() {
                break;
            }
        }
        (got, dropped)
    }

    #[test]
    fn setpoints_round_trip_over_udp_with_px4_fields() {
        let (a, b) = pair((1, 1), (255, 191), None);
        b.send(&accel_setpoint(7, (1, 1), [1.0, -2.0, 0.5])).unwrap();
        let got = recv_some(&a).0.remove(0);
        assert_eq!(got.0.system_id, 255);
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = got.1 else { panic!("{got:?}") };
        assert_eq!(sp.type_mask.bits(), 3135);
        assert_eq!(sp.coordinate_frame, mav::MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((sp.afx, sp.afy, sp.afz, sp.time_boot_ms), (1.0, -2.0, 0.5, 7));
        a.send(&px4_heartbeat(px4_custom_mode(PX4_MAIN_OFFBOARD, 0), true)).unwrap();
        let got = recv_some(&b).0.remove(0);
        let MavMessage::HEARTBEAT(hb) = got.1 else { panic!() };
        assert_eq!(px4_main_mode(hb.custom_mode), 6);
        assert_eq!(hb.custom_mode, 0x60000);
        assert!(hb.base_mode.contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }

    #[test]
    fn velocity_hold_is_zero_velocity_with_only_the_velocity_bits_used() {
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = velocity_hold(3, (1, 1)) else { panic!() };
        assert_eq!(sp.type_mask.bits(), 3527);
        // bits 3-5 (vx, vy, vz) clear: used; every other field ignored.
        assert_eq!(sp.type_mask.bits() & (8 | 16 | 32), 0);
        assert_eq!((sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn a_foreign_sender_neither_redirects_the_link_nor_is_believed() {
        let (bridge, autopilot) = pair((1, 191), (1, 1), Some((1, 1)));
        let intruder = UdpSocket::bind("127.0.0.1:0").unwrap();
        intruder.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        let there = bridge.local_addr().unwrap();
        // One junk byte, then a well-formed "armed, OFFBOARD" heartbeat from the intruder.
        intruder.send_to(&[0xfe], there).unwrap();
        let mut hb = Vec::new();
        let h = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        mavlink::write_v2_msg(&mut hb, h, &px4_heartbeat(px4_custom_mode(PX4_MAIN_OFFBOARD, 0), true)).unwrap();
        intruder.send_to(&hb, there).unwrap();
        let (got, dropped) = recv_some(&bridge);
        assert!(got.is_empty());
        assert!(matches!(dropped[..], [Dropped::ForeignAddress(_)]), "{dropped:?}");
        let (got, _) = recv_some(&bridge);
        assert!(got.is_empty(), "the spoofed heartbeat was believed");
        assert_eq!(bridge.stats().foreign_datagrams.load(Ordering::Relaxed), 2);
        // The stream still goes to the autopilot only.
        bridge.send(&velocity_hold(1, (1, 1))).unwrap();
        assert_eq!(recv_some(&autopilot).0.len(), 1);
        let mut buf = [0u8; 64];
        assert!(intruder.recv_from(&mut buf).is_err(), "the intruder received a setpoint");
        // From the autopilot's address but another system id (e.g. a GCS behind the same router).
        let (gcs_bridge, gcs) = pair((1, 191), (255, 190), Some((1, 1)));
        gcs.send(&px4_heartbeat(0, true)).unwrap();
        let (got, dropped) = recv_some(&gcs_bridge);
        assert!(got.is_empty());
        assert_eq!(dropped, vec![Dropped::ForeignId(255, 190)]);
        assert_eq!(gcs_bridge.stats().foreign_frames.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn with_signing_only_frames_signed_with_the_shared_key_are_accepted() {
        let key = Signing::from_hex(&"0f".repeat(32), 0).unwrap();
        let other = Signing::from_hex(&"a0".repeat(32), 0).unwrap();
        let opened = |signing: Option<Signing>, peer_signing: Option<Signing>| {
            let (a, b) = pair((1, 191), (1, 1), Some((1, 1)));
            let (ca, cb) = (a.cfg.clone(), b.cfg.clone());
            drop((a, b));
            let a = Link::open(LinkConfig { signing, ..ca }).unwrap();
            let b = Link::open(LinkConfig { signing: peer_signing, ..cb }).unwrap();
            (a, b)
        };
        // Same key: accepted, both ways.
        let (a, b) = opened(Some(key.clone()), Some(key.clone()));
        b.send(&px4_heartbeat(0, false)).unwrap();
        assert_eq!(recv_some(&a).0.len(), 1);
        a.send(&velocity_hold(1, (1, 1))).unwrap();
        assert_eq!(recv_some(&b).0.len(), 1);
        // Unsigned sender: dropped and counted.
        let (a, b) = opened(Some(key.clone()), None);
        b.send(&px4_heartbeat(0, true)).unwrap();
        let (got, dropped) = recv_some(&a);
        assert!(got.is_empty());
        assert_eq!(dropped, vec![Dropped::Unsigned]);
        assert_eq!(a.stats().unsigned_frames.load(Ordering::Relaxed), 1);
        // Another key: dropped too.
        let (a, b) = opened(Some(key), Some(other));
        b.send(&px4_heartbeat(0, true)).unwrap();
        assert!(recv_some(&a).0.is_empty());
        assert_eq!(a.stats().unsigned_frames.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn signing_keys_are_64_hex_digits_and_never_printed() {
        assert!(Signing::from_hex("00", 0).is_err());
        assert!(Signing::from_hex(&"zz".repeat(32), 0).is_err());
        let k = Signing::from_hex(&format!("  {}\n", "ab".repeat(32)), 3).unwrap();
        assert_eq!(k.key, [0xab; 32]);
        assert!(!format!("{k:?}").contains("ab"), "{k:?}");
    }
}
