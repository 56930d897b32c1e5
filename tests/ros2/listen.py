"""A real ROS 2 node (rclpy, Fast DDS) against the running ms3l bridge.

Subscribes to every bridged topic it has message packages for, optionally drives the robot with
/cmd_vel (and the e-stop), and prints one JSON object: per topic the message count, the receive
span, the type seen in the graph and a summary of the last message with its stamp (so the caller
can compare values with what ms3l published at that stamp), and the node names in the graph.

    python listen.py --seconds 6 [--namespace /] [--cmd-vel V W] [--cmd-vel-s S] [--estop-at S]
"""

import argparse
import hashlib
import json
import math
import time

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy, DurabilityPolicy
from sensor_msgs.msg import Image, CameraInfo, Range
from nav_msgs.msg import Odometry
from geometry_msgs.msg import Twist
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool, String


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def image_summary(m):
    return {
        "stamp_ns": stamp_ns(m.header), "frame_id": m.header.frame_id, "width": m.width,
        "height": m.height, "encoding": m.encoding, "step": m.step, "bytes": len(m.data),
        "sha256": hashlib.sha256(bytes(m.data)).hexdigest(),
    }


def info_summary(m):
    return {"stamp_ns": stamp_ns(m.header), "width": m.width, "height": m.height,
            "k": list(m.k), "frame_id": m.header.frame_id}


def range_summary(m):
    r = m.range
    return {"stamp_ns": stamp_ns(m.header), "frame_id": m.header.frame_id,
            "range": None if math.isnan(r) else ("inf" if math.isinf(r) else r),
            "fov": m.field_of_view, "min": m.min_range, "max": m.max_range,
            "radiation_type": m.radiation_type}


def odom_summary(m):
    q = m.pose.pose.orientation
    return {"stamp_ns": stamp_ns(m.header), "frame_id": m.header.frame_id,
            "child_frame_id": m.child_frame_id, "x": m.pose.pose.position.x,
            "y": m.pose.pose.position.y, "yaw": 2 * math.atan2(q.z, q.w),
            "v": m.twist.twist.linear.x, "w": m.twist.twist.angular.z}


def twist_summary(m):
    return {"v": m.linear.x, "w": m.angular.z}


def diag_summary(m):
    s = m.status[0]
    return {"level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else s.level,
            "name": s.name, "message": s.message, "values": {kv.key: kv.value for kv in s.values}}


def clock_summary(m):
    return {"ns": m.clock.sec * 1_000_000_000 + m.clock.nanosec}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--namespace", default="/")
    ap.add_argument("--cmd-vel", type=float, nargs=2, default=None)
    ap.add_argument("--cmd-vel-s", type=float, default=None, help="stop publishing after S s")
    ap.add_argument("--estop-at", type=float, default=None, help="e-stop after S s")
    ap.add_argument("--mode", default=None, help="control mode to switch to (ms3l/mode)")
    ap.add_argument("--mode-at", type=float, default=0.0, help="... after S s")
    a = ap.parse_args()
    ns = "" if a.namespace == "/" else a.namespace
    # SIGINT is Python's KeyboardInterrupt (the report is printed), not rclpy's shutdown.
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node("ms3l_check")
    seen = {}

    def sub(topic, ty, summary, qos):
        def cb(m):
            e = seen.setdefault(topic, {"count": 0, "first_s": None})
            now = time.monotonic()
            e["count"] += 1
            e["first_s"] = e["first_s"] or now
            e["last_s"] = now
            e["last"] = summary(m)
            if "first" not in e:
                e["first"] = e["last"]
        node.create_subscription(ty, topic, cb, qos)

    sensor = qos_profile_sensor_data
    reliable = QoSProfile(depth=10)
    sub(ns + "/camera/image_raw", Image, image_summary, sensor)
    sub(ns + "/camera/camera_info", CameraInfo, info_summary, sensor)
    sub(ns + "/camera/depth/image_raw", Image, image_summary, sensor)
    sub(ns + "/camera/depth/camera_info", CameraInfo, info_summary, sensor)
    sub(ns + "/sonar/left", Range, range_summary, sensor)
    sub(ns + "/sonar/right", Range, range_summary, sensor)
    sub(ns + "/odom", Odometry, odom_summary, reliable)
    sub(ns + "/cmd_vel_executed", Twist, twist_summary, reliable)
    sub("/diagnostics", DiagnosticArray, diag_summary, reliable)
    sub("/clock", Clock, clock_summary, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    cmd = node.create_publisher(Twist, ns + "/cmd_vel", 10)
    estop = node.create_publisher(Bool, ns + "/ms3l/estop", 10)
    node.mode_pub = node.create_publisher(String, ns + "/ms3l/mode", 10)
    start = time.monotonic()
    node.sent = 0
    node.last_cmd_ns = None  # CLOCK_MONOTONIC, as ms3l stamps
    node.estop_ns = None
    try:
        drive(a, node, cmd, estop, start)
    except KeyboardInterrupt:  # stopped by the caller: report what came so far
        pass
    report(node, seen)


def drive(a, node, cmd, estop, start):
    estopped = False
    moded = False
    while time.monotonic() - start < a.seconds:
        rclpy.spin_once(node, timeout_sec=0.05)
        t = time.monotonic() - start
        if a.cmd_vel is not None and (a.cmd_vel_s is None or t < a.cmd_vel_s):
            tw = Twist()
            tw.linear.x, tw.angular.z = a.cmd_vel
            cmd.publish(tw)
            node.sent += 1
            node.last_cmd_ns = time.monotonic_ns()
        if a.estop_at is not None and t >= a.estop_at and not estopped:
            estop.publish(Bool(data=True))
            estopped = True
            node.estop_ns = time.monotonic_ns()
        if a.mode is not None and t >= a.mode_at and not moded:
            node.mode_pub.publish(String(data=a.mode))
            moded = True


def report(node, seen):
    graph = {
        "nodes": [f"{n_ns.rstrip('/')}/{n}" for n, n_ns in node.get_node_names_and_namespaces()],
        "topics": {name: types for name, types in node.get_topic_names_and_types()},
    }
    for e in seen.values():
        span = e["last_s"] - e["first_s"]
        e["hz"] = (e["count"] - 1) / span if span > 0 else 0.0
        del e["first_s"], e["last_s"]
    print(json.dumps({"topics": seen, "graph": graph, "cmd_vel_sent": node.sent,
                      "last_cmd_ns": node.last_cmd_ns, "estop_ns": node.estop_ns}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
