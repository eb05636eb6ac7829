"""An independent MAVLink peer for the bridge tests: pymavlink plays PX4's onboard link.

Usage: fake_px4.py LISTEN_PORT SECONDS [KEY_HEX]
Listens on 127.0.0.1:LISTEN_PORT (as PX4 SITL's onboard link binds 14580) and answers whoever
streams to it: PX4-like heartbeats at 5 Hz, COMMAND_ACK for COMMAND_LONG (entering OFFBOARD and
arming as asked). Records every SET_POSITION_TARGET_LOCAL_NED and prints a JSON summary on
stdout. With KEY_HEX (64 hex digits) it signs everything it sends with that MAVLink 2 key and
accepts only frames signed with it (pymavlink's signing; unsigned frames are rejected).
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

port, seconds = int(sys.argv[1]), float(sys.argv[2])
key = bytes.fromhex(sys.argv[3]) if len(sys.argv) > 3 else None
m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common")
mav = m.mav
if key is not None:
    m.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None, link_id=1)
armed, main_mode = False, 4  # AUTO (loiter) until asked
setpoints, commands = [], []
t0 = time.monotonic()
last_hb = -1.0
while time.monotonic() - t0 < seconds:
    now = time.monotonic() - t0
    if now - last_hb >= 0.2 and m.clients:  # udpin answers the addresses it heard from
        base = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, base, main_mode << 16,
                           mavutil.mavlink.MAV_STATE_ACTIVE)
        last_hb = now
    msg = m.recv_match(blocking=True, timeout=0.02)
    if msg is None:
        continue
    t = msg.get_type()
    if t == "SET_POSITION_TARGET_LOCAL_NED":
        setpoints.append({"t": now, "id": msg.get_msgId(), "type_mask": msg.type_mask, "frame": msg.coordinate_frame,
                          "afx": msg.afx, "afy": msg.afy, "afz": msg.afz, "vx": msg.vx, "vy": msg.vy, "vz": msg.vz,
                          "target": [msg.target_system, msg.target_component],
                          "v2": m.WIRE_PROTOCOL_VERSION == "2.0", "signed": bool(msg.get_signed())})
    elif t == "COMMAND_LONG":
        commands.append({"t": now, "command": msg.command, "param1": msg.param1, "param2": msg.param2})
        if msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            main_mode = int(msg.param2)
        elif msg.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            armed = msg.param1 > 0.5
        mav.command_ack_send(msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED)

print(json.dumps({"setpoints": setpoints, "commands": commands, "armed": armed, "main_mode": main_mode}))
