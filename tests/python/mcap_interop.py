#!/usr/bin/env python3
"""Third-party readers of a dynav recording, for the recorder's interoperability tests.

    mcap_interop.py mcap FILE       Python `mcap` + `mcap-ros2-support`: decode every message
    mcap_interop.py rosbags PATH    `rosbags` AnyReader on a bare .mcap or a bag folder

Prints one JSON report on stdout: per topic the schema, the count, decode errors and a summary
of field values (first and last message); the Rust test judges it. Only the schemas stored in
the file are used to decode (no type definitions from dynav's sources).
"""

from __future__ import annotations

import json
import struct
import sys
import traceback
from pathlib import Path

import numpy as np


def stamp_ns(h) -> int:
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def summarise(msgtype: str, m) -> dict:
    """Field values a test can check, for each type dynav records."""
    out: dict = {}
    if hasattr(m, "header"):
        out["stamp_ns"] = stamp_ns(m.header)
        out["frame_id"] = m.header.frame_id
    if msgtype.endswith("PointCloud2"):
        data = bytes(m.data)
        out.update(
            width=m.width,
            height=m.height,
            point_step=m.point_step,
            fields=[f.name for f in m.fields],
            data_len=len(data),
            first_point=list(struct.unpack_from("<3f", data, 0)) if len(data) >= 12 else [],
        )
    elif msgtype.endswith("Odometry"):
        p, q = m.pose.pose.position, m.pose.pose.orientation
        out.update(
            child_frame_id=m.child_frame_id,
            position=[p.x, p.y, p.z],
            quat_norm=float(np.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)),
            velocity=[m.twist.twist.linear.x, m.twist.twist.linear.y],
        )
    elif msgtype.endswith("Image"):
        data = np.frombuffer(bytes(m.data), dtype=np.float32)
        out.update(height=m.height, width=m.width, encoding=m.encoding, n=int(data.size),
                   min=float(data.min()) if data.size else 0.0, max=float(data.max()) if data.size else 0.0)
    elif msgtype.endswith("AccelStamped"):
        a = m.accel.linear
        out.update(accel=[a.x, a.y, a.z])
    elif msgtype.endswith("PointStamped"):
        out.update(point=[m.point.x, m.point.y, m.point.z])
    elif msgtype.endswith("AgentStatus"):
        out.update(agent_id=m.agent_id, event=m.event, mode=m.mode, scenario=m.scenario, episode=m.episode)
    elif msgtype.endswith("ActExchange"):
        q, r = m.request, m.reply
        out.update(
            stamp_ns=stamp_ns(q.header),
            request_policy=q.policy,
            batch=q.batch,
            agent_ids=[int(x) for x in q.agent_ids],
            obstacle_map_len=len(q.obstacle_map),
            obstacle_map_first=float(q.obstacle_map[0]) if len(q.obstacle_map) else None,
            state=[float(x) for x in q.state],
            command=[float(x) for x in q.command],
            reply_status=r.status,
            reply_policy=r.policy,
            policy_version=r.policy_version,
            accel=[float(x) for x in r.accel],
        )
    elif msgtype.endswith("PolicyStatus"):
        out.update(policy=m.policy, event=m.event, version=m.version, detail=m.detail)
    return out


def topic_entry(report: dict, topic: str, schema: str) -> dict:
    return report["topics"].setdefault(topic, {"schema": schema, "count": 0, "errors": [], "first": None, "last": None})


def read_mcap(path: str) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    report: dict = {"topics": {}, "errors": [], "stamp_mismatches": 0, "publish_after_log": 0, "metadata": {}}
    factory = DecoderFactory()
    decoders: dict = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        report["profile"] = header.profile
        summary = reader.get_summary()
        report["summary_messages"] = summary.statistics.message_count if summary and summary.statistics else None
        for md in reader.iter_metadata():
            report["metadata"][md.name] = dict(md.metadata)
        for schema, channel, message in reader.iter_messages():
            e = topic_entry(report, channel.topic, schema.name if schema else "")
            e["count"] += 1
            e["encoding"] = channel.message_encoding
            e["qos"] = channel.metadata.get("offered_qos_profiles", "")
            if message.publish_time > message.log_time:
                report["publish_after_log"] += 1
            if schema is None:
                e.setdefault("raw", []).append(message.data.hex())
                continue
            try:
                dec = decoders.get(channel.id)
                if dec is None:
                    dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                m = dec(message.data)
                s = summarise(schema.name, m)
                if "stamp_ns" in s and s["stamp_ns"] != message.publish_time:
                    report["stamp_mismatches"] += 1
                if e["first"] is None:
                    e["first"] = s
                e["last"] = s
            except Exception as exc:  # noqa: BLE001 - every failure goes into the report
                e["errors"].append(f"{type(exc).__name__}: {exc}")
    return report


def read_rosbags(path: str) -> dict:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    report: dict = {"topics": {}, "errors": [], "connections": []}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        report["message_count"] = reader.message_count
        for c in reader.connections:
            report["connections"].append({"topic": c.topic, "msgtype": c.msgtype, "msgcount": c.msgcount})
        typed = [c for c in reader.connections if c.msgtype != "__schemaless__"]
        for conn, _t, raw in reader.messages(connections=typed):
            e = topic_entry(report, conn.topic, conn.msgtype)
            e["count"] += 1
            try:
                m = reader.deserialize(raw, conn.msgtype)
                s = summarise(conn.msgtype, m)
                if e["first"] is None:
                    e["first"] = s
                e["last"] = s
            except Exception as exc:  # noqa: BLE001
                e["errors"].append(f"{type(exc).__name__}: {exc}")
    return report


def main() -> int:
    mode, path = sys.argv[1], sys.argv[2]
    try:
        report = read_mcap(path) if mode == "mcap" else read_rosbags(path)
    except Exception:  # noqa: BLE001
        report = {"topics": {}, "errors": [traceback.format_exc()]}
    json.dump(report, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
