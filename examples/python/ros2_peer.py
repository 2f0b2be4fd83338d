"""A ROS 2 peer without ROS: Cyclone DDS (the PyPI wheel, the DDS that
ROS 2's rmw_cyclonedds uses) with the standard message types written out
in IDL, under ROS 2's DDS names (`rt/<topic>`,
`sensor_msgs::msg::dds_::JointState_`). It reads what `sprout-ros2`
publishes and sends it goals, as a ROS 2 node would.

    pip install cyclonedds==11.0.1
    python3 examples/python/ros2_peer.py listen --seconds 30
    python3 examples/python/ros2_peer.py goal 0.15 0.3 0.8

`listen` prints `{"matched": [...]}` once every topic has a publisher,
then one JSON line per message, `{"topic": ..., "message": {...}}`, until
`--seconds` pass or nothing came for `--idle` seconds. `goal` waits for
sprout-ros2's goal subscription, publishes one `PointStamped` and waits
until the markers show it as the goal (the reference took it), or
`--no-wait`.

Keep DDS on loopback, as Sprout's tests do, with a `CYCLONEDDS_URI` that
names 127.0.0.1 and turns multicast off (docs/ros2.md); on a lab network
leave it unset or name the lab's interface.
"""

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


def ros(package, name):
    return f"{package}::msg::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename=ros("builtin_interfaces", "Time")):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Duration(IdlStruct, typename=ros("builtin_interfaces", "Duration")):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename=ros("std_msgs", "Header")):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename=ros("sensor_msgs", "JointState")):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class Point(IdlStruct, typename=ros("geometry_msgs", "Point")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class PointStamped(IdlStruct, typename=ros("geometry_msgs", "PointStamped")):
    header: Header = field(default_factory=Header)
    point: Point = field(default_factory=Point)


@dataclass
class Quaternion(IdlStruct, typename=ros("geometry_msgs", "Quaternion")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename=ros("geometry_msgs", "Pose")):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename=ros("geometry_msgs", "PoseStamped")):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Path(IdlStruct, typename=ros("nav_msgs", "Path")):
    header: Header = field(default_factory=Header)
    poses: sequence[PoseStamped] = field(default_factory=list)


@dataclass
class Vector3(IdlStruct, typename=ros("geometry_msgs", "Vector3")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class ColorRGBA(IdlStruct, typename=ros("std_msgs", "ColorRGBA")):
    r: float32 = 0.0
    g: float32 = 0.0
    b: float32 = 0.0
    a: float32 = 0.0


@dataclass
class CompressedImage(IdlStruct, typename=ros("sensor_msgs", "CompressedImage")):
    header: Header = field(default_factory=Header)
    format: str = ""
    data: sequence[uint8] = field(default_factory=list)


@dataclass
class UVCoordinate(IdlStruct, typename=ros("visualization_msgs", "UVCoordinate")):
    u: float32 = 0.0
    v: float32 = 0.0


@dataclass
class MeshFile(IdlStruct, typename=ros("visualization_msgs", "MeshFile")):
    filename: str = ""
    data: sequence[uint8] = field(default_factory=list)


@dataclass
class Marker(IdlStruct, typename=ros("visualization_msgs", "Marker")):
    header: Header = field(default_factory=Header)
    ns: str = ""
    id: int32 = 0
    type: int32 = 0
    action: int32 = 0
    pose: Pose = field(default_factory=Pose)
    scale: Vector3 = field(default_factory=Vector3)
    color: ColorRGBA = field(default_factory=ColorRGBA)
    lifetime: Duration = field(default_factory=Duration)
    frame_locked: bool = False
    points: sequence[Point] = field(default_factory=list)
    colors: sequence[ColorRGBA] = field(default_factory=list)
    texture_resource: str = ""
    texture: CompressedImage = field(default_factory=CompressedImage)
    uv_coordinates: sequence[UVCoordinate] = field(default_factory=list)
    text: str = ""
    mesh_resource: str = ""
    mesh_file: MeshFile = field(default_factory=MeshFile)
    mesh_use_embedded_materials: bool = False


@dataclass
class MarkerArray(IdlStruct, typename=ros("visualization_msgs", "MarkerArray")):
    markers: sequence[Marker] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename=ros("diagnostic_msgs", "KeyValue")):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename=ros("diagnostic_msgs", "DiagnosticStatus")):
    level: uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename=ros("diagnostic_msgs", "DiagnosticArray")):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


# What sprout-ros2 publishes: topic (under the namespace) and type.
TOPICS = {
    "joint_states": JointState,
    "tip": PointStamped,
    "reference_tip": PointStamped,
    "predicted_path": Path,
    "growth_plan": Path,
    "markers": MarkerArray,
    "/diagnostics": DiagnosticArray,
}

# sprout-ros2's QoS: reliable, volatile, keep last; a reader keeps more
# so that a burst of a lockstep run is not overwritten before it is read.
QOS = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(1000))


def dds_name(namespace, topic):
    if topic.startswith("/"):
        return "rt" + topic
    return "rt" + namespace.rstrip("/") + "/" + topic


def listen(args):
    dp = DomainParticipant(args.domain_id)
    readers = {}
    for topic, kind in TOPICS.items():
        t = Topic(dp, dds_name(args.namespace, topic), kind, qos=QOS)
        readers[topic] = DataReader(dp, t, qos=QOS)
    deadline = time.monotonic() + args.seconds
    matched = False
    last = None
    while time.monotonic() < deadline:
        if not matched and all(r.get_matched_publications() for r in readers.values()):
            matched = True
            print(json.dumps({"matched": sorted(readers)}), flush=True)
        got = False
        for topic, r in readers.items():
            for m in r.take(N=1000):
                got = True
                if not isinstance(m, IdlStruct):
                    continue  # an instance-state change (the writer left), no data
                print(json.dumps({"topic": topic, "message": asdict(m)}), flush=True)
        if got:
            last = time.monotonic()
        elif last is not None and time.monotonic() - last > args.idle:
            break
        else:
            time.sleep(0.01)


def goal(args):
    dp = DomainParticipant(args.domain_id)
    t = Topic(dp, dds_name(args.namespace, "goal"), PointStamped, qos=QOS)
    w = DataWriter(dp, t, qos=QOS)
    mt = Topic(dp, dds_name(args.namespace, "markers"), MarkerArray, qos=QOS)
    markers = DataReader(dp, mt, qos=QOS)
    deadline = time.monotonic() + args.wait
    while not w.get_matched_subscriptions():
        if time.monotonic() > deadline:
            sys.exit(f"no subscriber of {dds_name(args.namespace, 'goal')} within {args.wait} s")
        time.sleep(0.02)
    # Discovery is two-sided: the subscriber may not know this writer yet
    # when this writer already knows it.
    time.sleep(0.5)
    target = [args.x, args.y, args.z]
    w.write(PointStamped(header=Header(frame_id=args.frame_id), point=Point(*target)))
    w.wait_for_acks(duration(seconds=5))
    if args.no_wait:
        time.sleep(0.5)
        return
    # Taken when the markers show it as the goal (the reference's windows
    # end there).
    while time.monotonic() < deadline:
        for m in markers.take(N=100):
            if not isinstance(m, IdlStruct):
                continue
            for mk in m.markers:
                p = mk.pose.position
                if mk.ns == "goal" and max(abs(a - b) for a, b in zip([p.x, p.y, p.z], target)) < 1e-9:
                    print(json.dumps({"goal": target, "taken": True}), flush=True)
                    return
        time.sleep(0.02)
    sys.exit(f"goal {target} sent, but the markers never showed it within {args.wait} s")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--domain-id", type=int, default=0)
    p.add_argument("--namespace", default="/sprout")
    sub = p.add_subparsers(dest="command", required=True)
    lp = sub.add_parser("listen", help="print what sprout-ros2 publishes")
    lp.add_argument("--seconds", type=float, default=60.0)
    lp.add_argument("--idle", type=float, default=2.0,
                    help="stop this long after the last message")
    gp = sub.add_parser("goal", help="send a tip goal")
    gp.add_argument("x", type=float)
    gp.add_argument("y", type=float)
    gp.add_argument("z", type=float)
    gp.add_argument("--frame-id", default="sprout_base")
    gp.add_argument("--wait", type=float, default=20.0)
    gp.add_argument("--no-wait", action="store_true",
                    help="do not wait for the goal to show in the markers")
    a = p.parse_args()
    listen(a) if a.command == "listen" else goal(a)
