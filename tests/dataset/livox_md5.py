#!/usr/bin/python3
"""Computes livox_ros_driver/CustomMsg's MD5 and full definition the ROS way (genmsg), for
tests/dataset/bag_peer_test.cpp to compare with dataset/ros_messages.hpp.

Run with Debian's python (/usr/bin/python3 -E). The .msg texts are those of Livox-SDK's
livox_ros_driver (msg/CustomMsg.msg, msg/CustomPoint.msg); std_msgs/Header comes from the
installed python3-std-msgs. Prints {"md5": ..., "definition": ..., "point_md5": ...} as JSON.
"""

import json
import os
import sys
import tempfile

import genmsg
import genmsg.msg_loader as loader
from std_msgs.msg import Header

CUSTOM_MSG = """# Livox publish pointcloud msg format.

Header header             # ROS standard message header
uint64 timebase           # The time of first point
uint32 point_num          # Total number of pointclouds
uint8  lidar_id           # Lidar device id number
uint8[3]  rsvd            # Reserved use
CustomPoint[] points      # Pointcloud data

"""

CUSTOM_POINT = """# Livox costom pointcloud format.

uint32 offset_time      # offset time relative to the base time
float32 x               # X axis, unit:m
float32 y               # Y axis, unit:m
float32 z               # Z axis, unit:m
uint8 reflectivity      # reflectivity, 0~255
uint8 tag               # livox tag
uint8 line              # laser number in lidar

"""


def write(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)


def compute():
    """genmsg's md5 and full text of livox_ros_driver/CustomMsg (and CustomPoint's md5)."""
    with tempfile.TemporaryDirectory() as root:
        write(os.path.join(root, "livox_ros_driver", "msg", "CustomMsg.msg"), CUSTOM_MSG)
        write(os.path.join(root, "livox_ros_driver", "msg", "CustomPoint.msg"), CUSTOM_POINT)
        write(os.path.join(root, "std_msgs", "msg", "Header.msg"), Header._full_text)
        search_path = {pkg: [os.path.join(root, pkg, "msg")]
                       for pkg in ("livox_ros_driver", "std_msgs")}
        context = genmsg.MsgContext.create_default()
        spec = loader.load_msg_by_type(context, "livox_ros_driver/CustomMsg", search_path)
        loader.load_depends(context, spec, search_path)
        point = context.get_registered("livox_ros_driver/CustomPoint")
        return {"md5": genmsg.compute_md5(context, spec),
                "definition": genmsg.compute_full_text(context, spec),
                "point_md5": genmsg.compute_md5(context, point)}


def main():
    json.dump(compute(), sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
