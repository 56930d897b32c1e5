"""A second, independent DDS implementation (Eclipse Cyclone DDS) against the ms3l bridge: reads
/tf, /tf_static and /sonar/left by their ROS 2 wire names and types, which an rclpy node cannot
(no tf2_msgs wheel). Discovery on 127.0.0.1 unicast only (no multicast). Prints JSON.

    python cyclone.py --seconds 6 [--domain 0]
"""

import argparse
import json
import os
import time
from dataclasses import dataclass

# Before cyclonedds is imported: loopback only, unicast discovery at the well-known ports.
os.environ.setdefault("CYCLONEDDS_URI", """<CycloneDDS><Domain id="any">
<General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
<AllowMulticast>false</AllowMulticast></General>
<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
<Peers><Peer address="127.0.0.1"/></Peers></Discovery>
</Domain></CycloneDDS>""")

from cyclonedds.core import Qos, Policy  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.annotations import final  # noqa: E402
from cyclonedds.idl.types import float32, float64, int32, sequence, uint8, uint32  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@final
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@final
@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@final
@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3
    rotation: Quaternion


@final
@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@final
@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped]


@final
@dataclass
class Range(IdlStruct, typename="sensor_msgs::msg::dds_::Range_"):
    header: Header
    radiation_type: uint8
    field_of_view: float32
    min_range: float32
    max_range: float32
    range: float32
    variance: float32


def tf_summary(m):
    return [{"parent": t.header.frame_id, "child": t.child_frame_id,
             "stamp_ns": t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec,
             "xyz": [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z],
             "q": [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                   t.transform.rotation.w]} for t in m.transforms]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    a = ap.parse_args()
    dp = DomainParticipant(a.domain)
    reliable = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(50))
    latched = Qos(Policy.Reliability.Reliable(duration(seconds=1)),
                  Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
    readers = {
        "/tf": (DataReader(dp, Topic(dp, "rt/tf", TFMessage), qos=reliable), tf_summary),
        "/tf_static": (DataReader(dp, Topic(dp, "rt/tf_static", TFMessage), qos=latched), tf_summary),
        "/sonar/left": (DataReader(dp, Topic(dp, "rt/sonar/left", Range)),
                        lambda m: {"frame_id": m.header.frame_id, "range": str(m.range),
                                   "fov": m.field_of_view, "max": m.max_range}),
    }
    seen = {k: {"count": 0} for k in readers}
    start = time.monotonic()
    while time.monotonic() - start < a.seconds:
        for name, (reader, summary) in readers.items():
            for m in reader.take(N=100):
                if not isinstance(m, IdlStruct):
                    continue
                e = seen[name]
                e["count"] += 1
                e["last"] = summary(m)
        time.sleep(0.02)
    print(json.dumps({"topics": seen}))


if __name__ == "__main__":
    main()
