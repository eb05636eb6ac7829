#!/usr/bin/env python3
"""Third-party Zenoh peer for dynav's tests: subscribes with Python `eclipse-zenoh`, decodes every
sample with `rosbags` (its own Humble typestore plus dynav_msgs from proto/msg) and prints a JSON
report on stdout.

    zenoh_listener.py ENDPOINT KEYEXPR SECONDS MSG_DIR [MIN_PER_KEY [AGENTS]]

Runs until SECONDS have passed or every key seen so far has MIN_PER_KEY samples and at least one
key per (agent, topic) pair of the AGENTS (default 4) agents is present; the Rust test judges
the report.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from rosbags_roundtrip import load_typestore  # noqa: E402

TYPES = {
    "points": "sensor_msgs/msg/PointCloud2",
    "odom": "nav_msgs/msg/Odometry",
    "obs_map": "sensor_msgs/msg/Image",
    "accel_cmd": "geometry_msgs/msg/AccelStamped",
    "goal": "geometry_msgs/msg/PointStamped",
    "status": "dynav_msgs/msg/AgentStatus",
    "scene": "visualization_msgs/msg/MarkerArray",
    "flight": "dynav_msgs/msg/FlightState",
    "tf": "tf2_msgs/msg/TFMessage",
}


def summarise(topic: str, msg) -> dict:
    if topic == "scene":
        ns: dict = {}
        for m in msg.markers:
            ns[m.ns] = ns.get(m.ns, 0) + 1
        first = msg.markers[0] if msg.markers else None
        return {
            "markers": len(msg.markers),
            "namespaces": ns,
            "first_action": int(first.action) if first else None,
            "frames": sorted({m.header.frame_id for m in msg.markers}),
            "drone": [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in msg.markers if m.ns == "drone"],
        }
    if topic == "tf":
        return {
            "transforms": [
                {"parent": t.header.frame_id, "child": t.child_frame_id, "translation": [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z]}
                for t in msg.transforms
            ]
        }
    h = msg.header
    out = {"stamp_ns": h.stamp.sec * 1_000_000_000 + h.stamp.nanosec, "frame_id": h.frame_id}
    if topic == "points":
        pts = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, msg.point_step // 4)
        out.update(
            width=msg.width,
            height=msg.height,
            point_step=msg.point_step,
            fields=[f.name for f in msg.fields],
            max_range=float(np.linalg.norm(pts[:, :3], axis=1).max()) if len(pts) else 0.0,
        )
    elif topic == "odom":
        p = msg.pose.pose.position
        q = msg.pose.pose.orientation
        out.update(child_frame_id=msg.child_frame_id, position=[p.x, p.y, p.z], quat_norm=float(np.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)))
    elif topic == "obs_map":
        data = np.frombuffer(bytes(msg.data), dtype=np.float32)
        out.update(height=msg.height, width=msg.width, encoding=msg.encoding, step=msg.step, min=float(data.min()), max=float(data.max()), n=int(data.size))
    elif topic == "accel_cmd":
        a = msg.accel.linear
        out.update(accel=[a.x, a.y, a.z])
    elif topic == "goal":
        out.update(point=[msg.point.x, msg.point.y, msg.point.z])
    elif topic == "status":
        out.update(agent_id=msg.agent_id, event=int(msg.event), scenario=msg.scenario, episode=msg.episode)
    elif topic == "flight":
        out.update(
            agent_id=msg.agent_id,
            speed=float(msg.speed),
            accel_cmd=float(msg.accel_cmd),
            nearest_return=float(msg.nearest_return),
            clearance=float(msg.clearance),
            goal_distance=float(msg.goal_distance),
        )
    return out


def main() -> int:
    endpoint, keyexpr, seconds, msg_dir = sys.argv[1], sys.argv[2], float(sys.argv[3]), Path(sys.argv[4])
    min_per_key = int(sys.argv[5]) if len(sys.argv) > 5 else 5
    agents = int(sys.argv[6]) if len(sys.argv) > 6 else 4
    # Every topic of every agent but the goal (published once per episode).
    expected_keys = agents * (len(TYPES) - 1)
    store = load_typestore(msg_dir)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    lock = threading.Lock()
    report: dict = {"keys": {}, "errors": [], "events": {}}

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        parts = key.split("/")
        topic = parts[-1] if len(parts) == 4 else "?"
        with lock:
            entry = report["keys"].setdefault(key, {"count": 0, "bytes": 0})
            entry["count"] += 1
            payload = sample.payload.to_bytes()
            entry["bytes"] += len(payload)
            if topic not in TYPES:
                report["errors"].append(f"unexpected key {key}")
                return
            try:
                msg = store.deserialize_cdr(payload, TYPES[topic])
            except Exception as exc:  # noqa: BLE001 - every failure is a finding
                report["errors"].append(f"{key}: rosbags cannot decode: {exc!r}")
                return
            if "last" not in entry or topic == "status":
                entry["last"] = summarise(topic, msg)
            if topic == "status":
                report["events"].setdefault(str(msg.event), 0)
                report["events"][str(msg.event)] += 1

    session = zenoh.open(conf)
    sub = session.declare_subscriber(keyexpr, on_sample)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        time.sleep(0.1)
        with lock:
            counts = [v["count"] for k, v in report["keys"].items() if not k.endswith("/goal")]
            if len(counts) >= expected_keys and min(counts) >= min_per_key:
                break
    sub.undeclare()
    session.close()
    with lock:
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
