"""An independent MAVLink peer for the bridge tests: pymavlink plays PX4's offboard link.

Usage: fake_px4.py BRIDGE_PORT SECONDS
Sends PX4-like heartbeats to 127.0.0.1:BRIDGE_PORT, answers COMMAND_LONG with COMMAND_ACK
(entering OFFBOARD and arming as asked), records every SET_POSITION_TARGET_LOCAL_NED and prints
a JSON summary on stdout.
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

port, seconds = int(sys.argv[1]), float(sys.argv[2])
m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common")
mav = m.mav
armed, main_mode = False, 4  # AUTO (loiter) until asked
setpoints, commands = [], []
t0 = time.monotonic()
last_hb = -1.0
while time.monotonic() - t0 < seconds:
    now = time.monotonic() - t0
    if now - last_hb >= 0.2:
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
                          "afx": msg.afx, "afy": msg.afy, "afz": msg.afz, "target": [msg.target_system, msg.target_component],
                          "v2": m.WIRE_PROTOCOL_VERSION == "2.0"})
    elif t == "COMMAND_LONG":
        commands.append({"t": now, "command": msg.command, "param1": msg.param1, "param2": msg.param2})
        if msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            main_mode = int(msg.param2)
        elif msg.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            armed = msg.param1 > 0.5
        mav.command_ack_send(msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED)

print(json.dumps({"setpoints": setpoints, "commands": commands, "armed": armed, "main_mode": main_mode}))
