#!/usr/bin/python3
"""Independent reader for the bags qlio writes: the test oracle of tests/dataset/bag_peer_test.cpp.

Run with Debian's python (/usr/bin/python3 -E), which has python3-rosbag and python3-genpy.
Opens the bags with rosbag, checks every connection's MD5 against genpy's dynamic MD5 of the
stored message definition (and against the stock sensor_msgs types when python3-sensor-msgs is
installed), decodes every message with genpy dynamic classes built from the stored definitions
and prints everything as one JSON document on stdout.

usage: read_bag.py [--no-sensor-msgs] BAG [BAG ...]
  --no-sensor-msgs  decode PointCloud2 points with struct instead of sensor_msgs.point_cloud2
"""

import json
import struct
import sys

import genpy.dynamic
import rosbag

try:
    import sensor_msgs.msg
    from sensor_msgs import point_cloud2
except ImportError:  # python3-sensor-msgs is optional
    sensor_msgs = None
    point_cloud2 = None

OUSTER_FIELDS = ["x", "y", "z", "intensity", "t", "reflectivity", "ambient", "range", "ring"]
STRUCT_CODES = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


def stamp_ns(stamp):
    return stamp.secs * 1_000_000_000 + stamp.nsecs


def header_json(header):
    return {"seq": header.seq, "stamp_ns": stamp_ns(header.stamp), "frame_id": header.frame_id}


def points_by_struct(cloud, names):
    fields = {f.name: f for f in cloud.fields}
    points = []
    for row in range(cloud.height):
        for col in range(cloud.width):
            base = row * cloud.row_step + col * cloud.point_step
            point = []
            for name in names:
                f = fields[name]
                point.append(struct.unpack_from("<" + STRUCT_CODES[f.datatype], cloud.data,
                                                base + f.offset)[0])
            points.append(point)
    return points


def cloud_points(cloud, use_sensor_msgs):
    present = [n for n in OUSTER_FIELDS if any(f.name == n for f in cloud.fields)]
    if use_sensor_msgs:
        rows = [list(p) for p in point_cloud2.read_points(cloud, field_names=present,
                                                          skip_nans=False)]
    else:
        rows = points_by_struct(cloud, present)
    index = {n: i for i, n in enumerate(present)}
    return [[row[index[n]] if n in index else 0 for n in OUSTER_FIELDS] for row in rows]


def point_cloud2_json(msg, use_sensor_msgs):
    return {
        "header": header_json(msg.header),
        "height": msg.height,
        "width": msg.width,
        "fields": [{"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count}
                   for f in msg.fields],
        "is_bigendian": bool(msg.is_bigendian),
        "point_step": msg.point_step,
        "row_step": msg.row_step,
        "data_bytes": len(msg.data),
        "is_dense": bool(msg.is_dense),
        "points": cloud_points(msg, use_sensor_msgs),
    }


def custom_msg_json(msg):
    return {
        "header": header_json(msg.header),
        "timebase": msg.timebase,
        "point_num": msg.point_num,
        "lidar_id": msg.lidar_id,
        "rsvd": list(bytearray(msg.rsvd)),
        "points": [[p.offset_time, p.x, p.y, p.z, p.reflectivity, p.tag, p.line]
                   for p in msg.points],
    }


def vector3(v):
    return [v.x, v.y, v.z]


def imu_json(msg):
    return {
        "header": header_json(msg.header),
        "orientation": [msg.orientation.x, msg.orientation.y, msg.orientation.z,
                        msg.orientation.w],
        "orientation_covariance": list(msg.orientation_covariance),
        "angular_velocity": vector3(msg.angular_velocity),
        "angular_velocity_covariance": list(msg.angular_velocity_covariance),
        "linear_acceleration": vector3(msg.linear_acceleration),
        "linear_acceleration_covariance": list(msg.linear_acceleration_covariance),
    }


def stock_type(datatype):
    """The installed sensor_msgs class for a type, or None."""
    if sensor_msgs is None or not datatype.startswith("sensor_msgs/"):
        return None
    return getattr(sensor_msgs.msg, datatype.split("/")[1], None)


def connection_json(conn, cls):
    stock = stock_type(conn.datatype)
    return {
        "topic": conn.topic,
        "type": conn.datatype,
        "md5": conn.md5sum,
        "dynamic_md5": cls._md5sum,
        "stock_md5": stock._md5sum if stock else None,
        "definition_is_stock": (stock._full_text == conn.msg_def) if stock else None,
    }


def read_bag(path, use_sensor_msgs):
    decoders = {
        "sensor_msgs/PointCloud2": lambda m: point_cloud2_json(m, use_sensor_msgs),
        "livox_ros_driver/CustomMsg": custom_msg_json,
        "sensor_msgs/Imu": imu_json,
    }
    connections, messages, classes = [], [], {}
    with rosbag.Bag(path) as bag:
        for conn in bag._get_connections():
            cls = genpy.dynamic.generate_dynamic(conn.datatype, conn.msg_def)[conn.datatype]
            classes[(conn.datatype, conn.md5sum)] = cls
            connections.append(connection_json(conn, cls))
        for topic, raw, t in bag.read_messages(raw=True):
            datatype, data, md5, _, _ = raw
            msg = classes[(datatype, md5)]().deserialize(data)
            messages.append({"topic": topic, "type": datatype, "record_time_ns": t.to_nsec(),
                             "message": decoders[datatype](msg)})
    return {"path": path, "connections": connections, "messages": messages}


def main(argv):
    use_sensor_msgs = point_cloud2 is not None and "--no-sensor-msgs" not in argv
    paths = [a for a in argv if not a.startswith("--")]
    result = {"used_sensor_msgs": use_sensor_msgs,
              "bags": [read_bag(p, use_sensor_msgs) for p in paths]}
    json.dump(result, sys.stdout, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main(sys.argv[1:])
