#!/usr/bin/python3
"""Writes bags with Debian's python3-rosbag, for tests/dataset/bag_peer_test.cpp to read with
qlio's BagSource: the other direction of the peer check.

Run with Debian's python (/usr/bin/python3 -E); needs python3-sensor-msgs.
  ouster.bag: sensor_msgs/PointCloud2 in a newer ouster-ros layout (ring uint16, other order
              and offsets than qlio writes), bz2-compressed, plus sensor_msgs/Imu
  livox.bag:  livox_ros_driver/CustomMsg (a genpy dynamic class from the .msg texts), lz4
Prints what was written as JSON: {"clouds": [...], "livox": [...], "imu": [...]}.

usage: write_bag.py OUT_DIR
"""

import json
import os
import struct
import sys

import genpy.dynamic
import rosbag
import rospy
from sensor_msgs.msg import Imu, PointCloud2, PointField
from std_msgs.msg import Header

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import livox_md5  # noqa: E402  (the Livox .msg texts and genmsg's full text)

T0_SEC = 1_700_000_100
ROWS, COLS = 4, 8
# name, offset, datatype (ouster-ros 0.10+ "original" layout: ring is uint16)
OUSTER_LAYOUT = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6),
                 ("reflectivity", 24, 4), ("ring", 26, 4), ("ambient", 28, 4), ("range", 32, 6)]
POINT_STEP = 48


def f32(v):
    return struct.unpack("<f", struct.pack("<f", v))[0]


def ouster_point(k, i):
    return {"x": f32(0.1 * i + k), "y": f32(-0.2 * i), "z": f32(0.05 * i - 1.0),
            "intensity": f32(3.5 * i), "t": 3_125_000 * (i % COLS) + k, "reflectivity": 7 * i,
            "ring": i // COLS, "ambient": 1000 + i, "range": 2000 + 13 * i}


def pack_point(p):
    codes = {7: "f", 6: "I", 4: "H"}
    out = bytearray(POINT_STEP)
    for name, offset, datatype in OUSTER_LAYOUT:
        struct.pack_into("<" + codes[datatype], out, offset, p[name])
    return bytes(out)


def write_ouster(path):
    clouds, imus = [], []
    with rosbag.Bag(path, "w", compression="bz2") as bag:
        for k in range(3):
            stamp = rospy.Time(T0_SEC, (k + 1) * 100_000_000)
            msg = PointCloud2()
            msg.header = Header(seq=k, stamp=stamp, frame_id="os_sensor")
            msg.height, msg.width = ROWS, COLS
            msg.fields = [PointField(n, o, d, 1) for n, o, d in OUSTER_LAYOUT]
            msg.is_bigendian, msg.point_step, msg.row_step = False, POINT_STEP, POINT_STEP * COLS
            points = [ouster_point(k, i) for i in range(ROWS * COLS)]
            msg.data = b"".join(pack_point(p) for p in points)
            msg.is_dense = True
            bag.write("/os_cloud_node/points", msg, stamp)
            clouds.append({"stamp_ns": stamp.to_nsec(), "points": points})
        for i in range(50):
            stamp = rospy.Time(T0_SEC, 2_500_000 * i)
            msg = Imu()
            msg.header = Header(seq=i, stamp=stamp, frame_id="vn100")
            msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = 0.01 * i, 0, -1
            msg.linear_acceleration.x, msg.linear_acceleration.z = 0.5, 9.81 + 0.001 * i
            bag.write("/vn100/imu", msg, stamp)
            imus.append({"stamp_ns": stamp.to_nsec(), "gyro": [0.01 * i, 0.0, -1.0],
                         "acc": [0.5, 0.0, 9.81 + 0.001 * i]})
    return clouds, imus


def custom_msg_classes():
    definition = livox_md5.compute()["definition"]
    return genpy.dynamic.generate_dynamic("livox_ros_driver/CustomMsg", definition)


def write_livox(path):
    classes = custom_msg_classes()
    msg_type, point_type = classes["livox_ros_driver/CustomMsg"], classes[
        "livox_ros_driver/CustomPoint"]
    scans = []
    with rosbag.Bag(path, "w", compression="lz4") as bag:
        for k in range(2):
            start = rospy.Time(T0_SEC, 10_000_000 + 100_000_000 * k)
            msg = msg_type()
            msg.header = Header(seq=k, stamp=start, frame_id="livox_frame")
            msg.timebase = start.to_nsec()
            points = [[10_000 * i, f32(5.0 + i), f32(0.25 * i), f32(-0.5), (31 * i) % 256, i % 3,
                       i % 2] for i in range(20)]
            msg.points = [point_type(offset_time=p[0], x=p[1], y=p[2], z=p[3], reflectivity=p[4],
                                     tag=p[5], line=p[6]) for p in points]
            msg.point_num = len(points)
            msg.lidar_id = 1
            msg.rsvd = [0, 0, 0]
            bag.write("/livox/lidar", msg, start + rospy.Duration(0, 100_000_000))
            scans.append({"stamp_ns": start.to_nsec(), "points": points})
    return scans


def main(out_dir):
    clouds, imus = write_ouster(os.path.join(out_dir, "ouster.bag"))
    livox = write_livox(os.path.join(out_dir, "livox.bag"))
    json.dump({"clouds": clouds, "imu": imus, "livox": livox}, sys.stdout, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main(sys.argv[1])
