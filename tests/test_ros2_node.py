"""`vvstrack ros --ros 2`: ROS 2 topics over DDS (cyclonedds), checked without any ROS 2 install.

The test's DDS types are generated from ``rosbags``' ROS 2 Humble message definitions, not taken from
the node's hand-written ones; both are checked byte for byte against ``rosbags``' CDR serializer. No
ROS 2 node was available to test against: what is tested is the DDS side of the ROS 2 conventions
(topic names, type names, CDR layout, QoS that match).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import vvstrack as vt

from .conftest import PRINTER_MARKERS
from .test_ros import FRAME_ID, frames, image_messages, write_ros2_bag
from .test_ros_node import tracked_reference

cyclonedds = pytest.importorskip("cyclonedds", reason="the ros extra (cyclonedds) is not installed")

STORE = get_typestore(Stores.ROS2_HUMBLE)
CAMERA = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
VVSTRACK = Path(sys.executable).with_name("vvstrack")
#: Cyclone DDS on the loopback interface only, with unicast discovery: works without multicast.
LOOPBACK = (
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<Peers><Peer address='127.0.0.1'/></Peers></Discovery></Domain></CycloneDDS>"
)


def generated_types() -> dict[str, type]:
    """DDS types of every ROS 2 message rosbags knows, built from its field definitions."""
    import cyclonedds.idl.types as t
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl.annotations import final
    from rosbags.typesys.base import Nodetype

    integers = {f"{sign}int{bits}": getattr(t, f"{sign}int{bits}") for sign in ("", "u") for bits in (8, 16, 32, 64)}
    base = {"bool": bool, "byte": t.uint8, "char": t.uint8, "string": str, "float32": t.float32, "float64": t.float64}
    base.update(integers)
    built: dict[str, type] = {}

    def kind(node: tuple) -> object:
        nodetype, detail = node
        if nodetype == Nodetype.BASE:
            return base[detail[0]]
        if nodetype == Nodetype.NAME:
            return build(detail)
        subtype, length = detail
        return t.array[kind(subtype), length] if nodetype == Nodetype.ARRAY else t.sequence[kind(subtype)]

    def build(msgtype: str) -> type:
        if msgtype not in built:
            package, _, name = msgtype.split("/")
            fields = {field: kind(node) for field, node in STORE.fielddefs[msgtype][1]}
            built[msgtype] = final(make_idl_struct(name, f"{package}::msg::dds_::{name}_", fields))
        return built[msgtype]

    for msgtype in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/JointState",
                    "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
                    "geometry_msgs/msg/TwistWithCovarianceStamped",
                    "tf2_msgs/msg/TFMessage", "diagnostic_msgs/msg/DiagnosticArray",
                    "sensor_msgs/msg/CompressedImage", "std_msgs/msg/String"):  # fmt: skip
        build(msgtype)
    return built


def sample(msgtype: str, rng: np.random.Generator) -> object:
    """A rosbags message of ``msgtype`` with random values in every field (sequences of 0-3 items)."""
    from rosbags.typesys.base import Nodetype

    def value(node: tuple) -> object:
        nodetype, detail = node
        if nodetype == Nodetype.NAME:
            return sample(detail, rng)
        if nodetype == Nodetype.BASE:
            name = detail[0]
            if name == "string":
                return "".join(rng.choice(list("abcxyz/_")) for _ in range(int(rng.integers(0, 9))))
            if name == "bool":
                return bool(rng.integers(2))
            if name.startswith("float"):
                return float(rng.normal())
            return int(rng.integers(0, 100))
        subtype, length = detail
        count = length if nodetype == Nodetype.ARRAY else int(rng.integers(0, 4))
        items = [value(subtype) for _ in range(count)]
        if subtype[0] == Nodetype.BASE and subtype[1][0] not in ("string", "bool"):
            dtype = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "byte": np.uint8,
                     "uint32": np.uint32, "int32": np.int32}[subtype[1][0]]  # fmt: skip
            return np.array(items, dtype=dtype)
        return items

    return STORE.types[msgtype](**{field: value(node) for field, node in STORE.fielddefs[msgtype][1]})


@pytest.mark.parametrize("msgtype", sorted(__import__("vvstrack.io.ros2_dds", fromlist=["TYPES"]).TYPES))
def test_the_node_types_encode_byte_for_byte_as_rosbags(msgtype: str) -> None:
    """Every type the node sends or receives: rosbags' CDR, decoded by it and encoded again, is the same bytes."""
    from vvstrack.io.ros2_dds import TYPES

    rng = np.random.default_rng(sorted(TYPES).index(msgtype))
    ours, independent = TYPES[msgtype], generated_types()[msgtype]
    for _ in range(20):
        message = sample(msgtype, rng)
        cdr = bytes(STORE.serialize_cdr(message, msgtype))
        assert ours.deserialize(cdr).serialize(use_version_2=False) == cdr
        assert independent.deserialize(cdr).serialize(use_version_2=False) == cdr
        assert ours.__idl_typename__ == independent.__idl_typename__


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["converge", "filter"])
def test_ros2_node_publishes_what_track_writes(
    tmp_path: Path, printer: vt.ArticulatedModel, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    """Images published over DDS -> vvstrack ros --ros 2 -> poses, TF, joints and status read over DDS.

    In filter mode also the twist and the joint rates, those of `vvstrack track --mode filter`.
    """
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    from cyclonedds._clayer import ddspy_write
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    recording = frames(printer, CAMERA, 12)
    bag = tmp_path / "input"
    write_ros2_bag(bag, CAMERA, recording)
    camera, rows, expected = tracked_reference(tmp_path, bag, printer, mode)

    types = generated_types()
    participant = DomainParticipant(17)
    reliability, volatile = Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile
    reliable = Qos(reliability, volatile, Policy.History.KeepLast(100))
    driver = Qos(reliability, volatile, Policy.History.KeepLast(5))  # a camera driver's writer

    def reader(topic: str, msgtype: str) -> DataReader:
        return DataReader(participant, Topic(participant, topic, types[msgtype]), qos=reliable)

    readers = {
        "pose": reader("rt/vvstrack/printer/pose", "geometry_msgs/msg/PoseStamped"),
        "tf": reader("rt/tf", "tf2_msgs/msg/TFMessage"),
        "status": reader("rt/vvstrack/printer/status", "diagnostic_msgs/msg/DiagnosticArray"),
        "joints": reader("rt/vvstrack/printer/joint_states", "sensor_msgs/msg/JointState"),
        "twist": reader("rt/vvstrack/printer/twist", "geometry_msgs/msg/TwistWithCovarianceStamped"),
    }
    images = DataWriter(
        participant, Topic(participant, "rt/camera/image_raw", types["sensor_msgs/msg/Image"]), qos=driver
    )
    log = (tmp_path / "node.log").open("w")
    node = subprocess.Popen([str(VVSTRACK), "ros", "--markers", str(PRINTER_MARKERS), "--camera", str(camera),
                             "--image-topic", "/camera/image_raw", "--ros", "2", "--mode", mode],
                            env=dict(os.environ), stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    received: dict[str, list] = {key: [] for key in readers}
    try:
        deadline = time.monotonic() + 60.0
        while len(images.get_matched_subscriptions()) < 1 or len(readers["pose"].get_matched_publications()) < 1:
            assert time.monotonic() < deadline, "the node's reader and writers never matched"
            time.sleep(0.1)
        time.sleep(0.5)
        # a writer of another type on the image topic (another participant): the node says so, once
        other = DomainParticipant(17)
        wrong = Topic(other, "rt/camera/image_raw", types["std_msgs/msg/String"])
        wrong_writer = DataWriter(other, wrong, qos=driver)
        for stamp, image, _ in recording:
            message, _info = image_messages(STORE, CAMERA, stamp, image)
            ddspy_write(images._ref, bytes(STORE.serialize_cdr(message, "sensor_msgs/msg/Image")))
            time.sleep(0.25)  # 4 frames/s: slower than the node, none dropped
        deadline = time.monotonic() + 30.0
        while len(received["pose"]) < len(recording) and time.monotonic() < deadline:
            for key, r in readers.items():
                received[key] += r.take(100)
            time.sleep(0.1)
        time.sleep(0.5)
        for key, r in readers.items():
            received[key] += r.take(100)
        node.send_signal(signal.SIGINT)
        assert node.wait(20.0) == 0
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()
    text = (tmp_path / "node.log").read_text()
    assert f"0 of {len(recording)} images dropped" in text, text
    assert text.count("is published as std_msgs::msg::dds_::String_, not sensor_msgs::msg::dds_::Image_") == 1, text
    del wrong_writer, wrong, other
    stamps = [stamp for stamp, _, _ in recording]
    poses = received["pose"]
    assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in poses] == stamps
    assert all(p.header.frame_id == FRAME_ID for p in poses)
    for pose, reference in zip(poses, expected):
        position, o = pose.pose.position, pose.pose.orientation
        np.testing.assert_allclose([position.x, position.y, position.z], reference[:3], atol=1e-9)
        assert abs(abs(float(np.dot([o.x, o.y, o.z, o.w], reference[3:]))) - 1.0) < 1e-9
    transforms = [m.transforms[0] for m in received["tf"]]
    assert [(t.header.frame_id, t.child_frame_id) for t in transforms] == [(FRAME_ID, "printer/printer")] * len(stamps)
    for transform, pose in zip(transforms, poses):
        assert transform.transform.translation.x == pose.pose.position.x
    assert [m.status[0].message for m in received["status"]] == [row["status"] for row in rows]
    assert [list(m.name) for m in received["joints"]] == [["rack"]] * len(stamps)
    if mode == "converge":  # no velocity estimate: no twist, no rates
        assert received["twist"] == [] and all(list(m.velocity) == [] for m in received["joints"])
        return
    twists = received["twist"]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in twists] == stamps
    assert all(m.header.frame_id == FRAME_ID for m in twists)
    names = ("vx", "vy", "vz", "wx", "wy", "wz")
    for message, joints, row in zip(twists, received["joints"], rows):
        linear, angular = message.twist.twist.linear, message.twist.twist.angular
        values = [linear.x, linear.y, linear.z, angular.x, angular.y, angular.z]
        np.testing.assert_allclose(values, [float(row[name]) for name in names], rtol=0, atol=1e-9)
        stds = np.sqrt(np.diag(np.reshape(message.twist.covariance, (6, 6))))
        np.testing.assert_allclose(stds, [float(row[f"std_{name}"]) for name in names], rtol=1e-6)
        np.testing.assert_allclose(list(joints.velocity), [float(row["v_rack"])], rtol=0, atol=1e-9)
