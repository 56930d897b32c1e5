"""Reads a rosbag2 folder written by `ms3l export rosbag2` with rosbags (pure Python, its own
CDR decoder and the bag's own message definitions) and prints JSON: per topic the type and count,
and the first image's size, encoding and SHA-256 and the first label.

    python read_bag.py BAG
"""

import hashlib
import json
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore


def main():
    bag = Path(sys.argv[1])
    out = {"topics": {}, "first": {}}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        for c in reader.connections:
            out["topics"][c.topic] = {"type": c.msgtype, "count": c.msgcount}
        for c, t, raw in reader.messages():
            if c.topic in out["first"]:
                continue
            m = reader.deserialize(raw, c.msgtype)
            if c.msgtype == "sensor_msgs/msg/Image":
                out["first"][c.topic] = {"width": m.width, "height": m.height, "encoding": m.encoding,
                                         "step": m.step, "sha256": hashlib.sha256(bytes(m.data)).hexdigest(),
                                         "stamp_ns": m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                         "log_time_ns": t}
            elif c.msgtype == "geometry_msgs/msg/TwistStamped":
                out["first"][c.topic] = {"v": m.twist.linear.x, "w": m.twist.angular.z}
            elif c.msgtype == "sensor_msgs/msg/Range":
                out["first"][c.topic] = {"range": str(m.range), "frame_id": m.header.frame_id}
            elif c.msgtype == "std_msgs/msg/String":
                out["first"][c.topic] = {"data": json.loads(m.data)}
            elif c.msgtype == "tf2_msgs/msg/TFMessage":
                out["first"][c.topic] = {"children": [x.child_frame_id for x in m.transforms]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
