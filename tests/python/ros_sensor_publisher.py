"""Publishes rosbags-serialised sensor messages as a ROS 2 system would put them on Zenoh.

Usage: ros_sensor_publisher.py ENDPOINT LAYOUT SCENE_JSON
LAYOUT: "ros2dds" (zenoh-bridge-ros2dds: key = topic name) or "rmw_zenoh" (key
`<domain>/<topic>/<dds type>/<type hash>` and the 33-byte attachment: sequence number i64,
source timestamp i64, GID length 16, GID).
SCENE_JSON: {"points": [[x, y, z], ...] (lidar frame), "position": [x, y, z],
"orientation": [x, y, z, w], "velocity": [vx, vy, vz], "frames": K}
Publishes an odometry message, then K clouds (each after a fresh odometry), 60 ms apart.
Prints {"published": n} on stdout.
"""
import json
import struct
import sys
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

PC2_HASH = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
ODOM_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"


def main() -> int:
    endpoint, layout, scene_path = sys.argv[1], sys.argv[2], sys.argv[3]
    scene = json.loads(open(scene_path).read())
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    PointField = T["sensor_msgs/msg/PointField"]
    PointCloud2 = T["sensor_msgs/msg/PointCloud2"]

    def header(frame: str):
        ns = time.time_ns()
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    # livox_ros_driver2 xfer_format 0: x y z intensity (f32), tag line (u8), timestamp (f64), 26 bytes.
    pts = scene["points"]
    data = bytearray()
    for i, (x, y, z) in enumerate(pts):
        data += struct.pack("<ffffBBd", x, y, z, 50.0, 0x10, i % 4, 1.7e9 + i * 1e-5)
    fields = [PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in
              [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("tag", 16, 2), ("line", 17, 2),
               ("timestamp", 18, 8)]]

    def cloud():
        return PointCloud2(header=header("livox_frame"), height=1, width=len(pts), fields=fields, is_bigendian=False,
                           point_step=26, row_step=26 * len(pts), data=np.frombuffer(bytes(data), dtype=np.uint8),
                           is_dense=True)

    def odom():
        P = T["geometry_msgs/msg/Point"]
        Q = T["geometry_msgs/msg/Quaternion"]
        V = T["geometry_msgs/msg/Vector3"]
        pos, ori, vel = scene["position"], scene["orientation"], scene["velocity"]
        return T["nav_msgs/msg/Odometry"](
            header=header("camera_init"), child_frame_id="body",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](position=P(x=pos[0], y=pos[1], z=pos[2]),
                                                 orientation=Q(x=ori[0], y=ori[1], z=ori[2], w=ori[3])),
                covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V(x=vel[0], y=vel[1], z=vel[2]), angular=V(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36)))

    if layout == "ros2dds":
        pc2_key, odom_key = "livox/lidar", "Odometry"
    else:
        pc2_key = f"0/livox/lidar/sensor_msgs::msg::dds_::PointCloud2_/{PC2_HASH}"
        odom_key = f"0/Odometry/nav_msgs::msg::dds_::Odometry_/{ODOM_HASH}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK) for k in (pc2_key, odom_key)}
    gid = bytes(range(16))
    seq = {pc2_key: 0, odom_key: 0}

    def put(key: str, payload: bytes) -> None:
        seq[key] += 1
        if layout == "rmw_zenoh":
            att = struct.pack("<qqB", seq[key], time.time_ns(), 16) + gid
            assert len(att) == 33
            pubs[key].put(payload, attachment=att)
        else:
            pubs[key].put(payload)

    time.sleep(0.5)  # let the declarations reach the bridge
    n = 0
    for _ in range(int(scene["frames"])):
        put(odom_key, bytes(store.serialize_cdr(odom(), "nav_msgs/msg/Odometry")))
        time.sleep(0.03)
        put(pc2_key, bytes(store.serialize_cdr(cloud(), "sensor_msgs/msg/PointCloud2")))
        n += 2
        time.sleep(0.03)
    time.sleep(0.3)
    session.close()
    print(json.dumps({"published": n}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
