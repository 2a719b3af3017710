"""`vvstrack ros`: the live node against a real ROS 1 master, and its behaviour on bad or fast input.

The ROS 1 test runs the real ``roscore``, ``rosbag play`` and a rospy subscriber written independently
of the node (``tests/ros1_listener.py``); it needs Debian's ROS 1 packages (``.ci/run`` installs them)
and skips, saying so, where they are absent. The other tests drive the node through a fake transport.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.ros_node import Incoming, LatestImage, RosNode
from vvstrack.sim.scenario import oblique_view

from .conftest import PRINTER_MARKERS, camera_file
from .test_ros import FRAME_ID, expected_root_poses, frames, image_messages, read_csv, write_ros1_bag

CAMERA = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
VVSTRACK = Path(sys.executable).with_name("vvstrack")


class FakeTransport:
    """The node's transport without ROS: the test calls the callbacks, publications are recorded."""

    version = 0
    image_topic, info_topic = "/camera/image_raw", "/camera/camera_info"

    def __init__(self) -> None:
        self.published: list[tuple] = []
        self.closed = False

    def subscribe(self, on_image, on_info) -> None:  # type: ignore[no-untyped-def]
        self.on_image, self.on_info = on_image, on_info

    def publish(self, message, status, stamp_ns, frame_id) -> None:  # type: ignore[no-untyped-def]
        self.published.append((message, dict(status), stamp_ns, frame_id))

    def is_shutdown(self) -> bool:
        return False

    def close(self) -> None:
        self.closed = True


@pytest.fixture(scope="module")
def recording(printer: vt.ArticulatedModel) -> list:
    return frames(printer, CAMERA, 12)


def messages(recording: list) -> list[tuple[object, object]]:
    types = get_typestore(Stores.ROS1_NOETIC)
    return [image_messages(types, CAMERA, stamp, image) for stamp, image, _ in recording]


def run_node(node: RosNode, feed) -> None:  # type: ignore[no-untyped-def]
    """Run the node in a thread while ``feed(transport)`` calls its callbacks, then stop it."""
    thread = threading.Thread(target=node.run)
    thread.start()
    while not hasattr(node.transport, "on_image"):
        time.sleep(0.01)
    try:
        feed(node.transport)
    finally:
        node.stop.set()
        thread.join(10.0)
    assert not thread.is_alive() and node.transport.closed


def test_latest_image_keeps_the_newest_and_counts_the_rest() -> None:
    slot = LatestImage()
    assert slot.take(0.01) is None
    for k in range(5):
        slot.put(Incoming("sensor_msgs/msg/Image", k, 0.0))
    assert slot.take(0.01).message == 4 and (slot.received, slot.dropped) == (5, 4)
    assert slot.take(0.01) is None


def test_a_fast_camera_is_dropped_and_counted_never_queued(printer: vt.ArticulatedModel, recording: list) -> None:
    """Twelve images offered at once: the node tracks the newest ones it can and counts every other."""
    log = io.StringIO()
    node = RosNode(printer, FakeTransport(), CAMERA, log=log)

    def feed(transport: FakeTransport) -> None:
        for image, _ in messages(recording):
            transport.on_image("sensor_msgs/msg/Image", image, "")
        time.sleep(1.0)

    run_node(node, feed)
    published = node.transport.published
    assert node.latest.received == 12 and 1 <= len(published) < 12
    assert len(published) + node.latest.dropped == 12
    assert published[-1][2] == recording[-1][0]  # the newest image is the one tracked last
    assert f"{node.latest.dropped} of 12 images dropped" in log.getvalue()


def test_bad_images_and_topics_are_one_line_each_and_the_node_goes_on(
    printer: vt.ArticulatedModel, recording: list
) -> None:
    log = io.StringIO()
    node = RosNode(printer, FakeTransport(), log=log)  # the camera comes from CameraInfo
    good = messages(recording)

    def feed(transport: FakeTransport) -> None:
        transport.on_image("sensor_msgs/msg/Image", good[0][0], "")  # before any CameraInfo: waits, says so
        time.sleep(0.3)
        transport.on_info(good[0][1])
        for _ in range(3):  # one line however often it comes
            transport.on_image("std_msgs/String", None, "is a std_msgs/String topic, not sensor_msgs/Image")
            time.sleep(0.05)
        image, _ = good[1]
        for broken in (
            dataclasses.replace(image, step=10),  # too short for its rows
            dataclasses.replace(image, encoding="yuv422_yuy2_weird"),
        ):
            transport.on_image("sensor_msgs/msg/Image", broken, "")
            time.sleep(0.3)
        for image, _ in good[2:5]:
            transport.on_image("sensor_msgs/msg/Image", image, "")
            time.sleep(0.3)
        small = dataclasses.replace(good[5][1], width=320, height=240)
        transport.on_info(small)  # the camera changes resolution mid-run
        transport.on_image("sensor_msgs/msg/Image", good[5][0], "")  # still 640 x 480: skipped, said once
        time.sleep(0.3)

    run_node(node, feed)
    lines = log.getvalue().splitlines()
    assert sum("waiting for a CameraInfo" in line for line in lines) == 1
    assert sum("std_msgs/String" in line for line in lines) == 1
    assert sum("Image.step" in line for line in lines) == 1 and sum("Image.encoding" in line for line in lines) == 1
    assert sum("camera changed from 640 x 480 to 320 x 240" in line for line in lines) == 1
    assert sum("images are 640 x 480, the camera 320 x 240" in line for line in lines) == 1
    stamps = [stamp for _, _, stamp, _ in node.transport.published]
    assert stamps == [recording[k][0] for k in (2, 3, 4)]  # the good ones, every one, and nothing else
    assert all(message is not None for message, *_ in node.transport.published)


def test_the_node_refuses_smooth_mode(printer: vt.ArticulatedModel) -> None:
    with pytest.raises(vt.InputError, match="smooth is offline"):
        RosNode(printer, FakeTransport(), CAMERA, mode="smooth", log=io.StringIO())


def test_filter_mode_node_publishes_velocity_estimates(printer: vt.ArticulatedModel, recording: list) -> None:
    """--mode filter: every estimate the node publishes carries the twist and the joint rates."""
    node = RosNode(printer, FakeTransport(), CAMERA, mode="filter", log=io.StringIO())

    def feed(transport: FakeTransport) -> None:
        for image, _ in messages(recording)[:4]:
            transport.on_image("sensor_msgs/msg/Image", image, "")
            time.sleep(0.3)

    run_node(node, feed)
    published = [message for message, *_ in node.transport.published]
    assert len(published) == 4 and all(message is not None and message.twist is not None for message in published)
    assert all(len(m.joints[2]) == len(m.joints[1]) == 1 and len(m.twist[2]) == 36 for m in published)


def test_ros1_transport_publishes_the_twist(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """Ros1Transport.publish with Debian's message classes: the twist and rates, as rosbags decodes them."""
    from vvstrack.io.ros1 import Ros1Transport, import_ros1
    from vvstrack.io.ros_bag import estimate_message

    try:
        modules = import_ros1()
    except vt.InputError as error:
        pytest.skip(str(error))

    class Publisher:
        def __init__(self) -> None:
            self.sent: list[object] = []

        def publish(self, message: object) -> None:
            self.sent.append(message)

    transport = Ros1Transport.__new__(Ros1Transport)  # no master: its message classes, publishers recorded
    transport._rospy, transport._std = modules["rospy"], modules["std_msgs.msg"]
    transport._sensor, transport._geometry = modules["sensor_msgs.msg"], modules["geometry_msgs.msg"]
    transport._tf, transport._diagnostic = modules["tf2_msgs.msg"], modules["diagnostic_msgs.msg"]
    keys = ("pose", "pose_cov", "joints", "twist", "tf", "status", "virtual")
    transport._publishers = {key: Publisher() for key in keys}
    estimator = vt.Estimator(printer, camera, mode="filter", pixel_sigma=0.5)
    for k in range(3):
        q = oblique_view(printer)
        q[7] = 0.01 * k
        state = estimator.update(camera.project(printer.marker_positions(q)), k / 30.0)
    message = estimate_message(printer, state, "cam", "printer", 123_000_000_456)
    transport.publish(message, {"name": "vvstrack/printer", "status": "ok"}, 123_000_000_456, "cam")
    types = get_typestore(Stores.ROS1_NOETIC)

    def decoded(key: str, msgtype: str) -> object:
        (sent,) = transport._publishers[key].sent
        buffer = io.BytesIO()
        sent.serialize(buffer)
        return types.deserialize_ros1(buffer.getvalue(), msgtype)

    twist = decoded("twist", "geometry_msgs/msg/TwistWithCovarianceStamped")
    assert twist.header.frame_id == "cam" and (twist.header.stamp.sec, twist.header.stamp.nanosec) == (123, 456)
    t = twist.twist.twist
    values = [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]
    np.testing.assert_allclose(values, state.velocity_camera, rtol=0, atol=0)
    np.testing.assert_allclose(twist.twist.covariance, message.twist[2], rtol=0, atol=0)
    joints = decoded("joints", "sensor_msgs/msg/JointState")
    assert list(joints.name) == ["rack"] and list(joints.velocity) == [state.velocity[printer.velocity_index["rack"]]]


# -- a real ROS 1 master ------------------------------------------------------------------------------


def tracked_reference(
    folder: Path, bag: Path, model: vt.ArticulatedModel, mode: str = "converge"
) -> tuple[Path, list[dict[str, str]], list[np.ndarray]]:
    """What `vvstrack track` makes of a bag (the camera file, its estimates rows, the root poses they give)."""
    camera = camera_file(folder, CAMERA)
    assert main(["track", "--markers", str(PRINTER_MARKERS), "--input", str(bag), "--camera", str(camera),
                 "--out", str(folder / "track"), "--no-bag", "--mode", mode]) == 0  # fmt: skip
    rows = read_csv(folder / "track" / "estimates.csv")
    return camera, rows, expected_root_poses(model, rows)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return int(s.getsockname()[1])


def _wait_for(condition, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("roscore") is None or shutil.which("rosbag") is None,
                    reason="Debian's ROS 1 packages are not installed (.ci/run installs them)")  # fmt: skip
def test_ros1_node_publishes_what_track_writes(tmp_path: Path, printer: vt.ArticulatedModel, recording: list) -> None:
    """roscore, rosbag play, vvstrack ros, a rospy listener: the poses of `vvstrack track`, the images' stamps."""
    bag = tmp_path / "input.bag"
    write_ros1_bag(bag, CAMERA, recording)
    camera, rows, expected = tracked_reference(tmp_path, bag, printer)

    port = _free_port()
    env = {**os.environ, "ROS_MASTER_URI": f"http://localhost:{port}", "ROS_HOME": str(tmp_path / "ros")}
    processes: list[subprocess.Popen] = []

    def start(*command: str, name: str) -> subprocess.Popen:
        log = (tmp_path / f"{name}.log").open("w")
        process = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        processes.append(process)
        return process

    def nodes() -> list[str]:
        run = subprocess.run(["rosnode", "list"], env=env, capture_output=True, text=True, check=False)
        return run.stdout.split()

    try:
        start("roscore", "-p", str(port), name="roscore")
        _wait_for(lambda: "/rosout" in nodes(), 30.0, "roscore")
        out = tmp_path / "listener.json"
        listener = start(sys.executable, str(Path(__file__).with_name("ros1_listener.py")), str(out),
                         "/vvstrack/printer", "printer/printer", name="listener")  # fmt: skip
        node = start(str(VVSTRACK), "ros", "--markers", str(PRINTER_MARKERS), "--camera", str(camera),
                     "--image-topic", "/camera/image_raw", "--ros", "1", "--record", str(tmp_path / "record"),
                     name="node")  # fmt: skip
        _wait_for(lambda: {"/vvstrack", "/vvstrack_test_listener"} <= set(nodes()), 60.0, "the node and listener")
        # 4 frames/s: slower than the node, so none is dropped; -d: subscribers connect before the first image
        player = start("rosbag", "play", "-q", "-d", "2", "-r", "0.12", "-k", str(bag), name="player")
        _wait_for(lambda: (tmp_path / "record" / "estimates.csv").exists()
                  and len(read_csv(tmp_path / "record" / "estimates.csv")) >= len(recording), 60.0,
                  "the node's estimates")  # fmt: skip
        time.sleep(1.0)
        player.send_signal(signal.SIGINT)
        node.send_signal(signal.SIGINT)
        assert node.wait(20.0) == 0
        listener.send_signal(signal.SIGINT)
        assert listener.wait(20.0) == 0
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
                try:
                    process.wait(10.0)
                except subprocess.TimeoutExpired:
                    os.killpg(process.pid, signal.SIGKILL)
                    process.wait()
    node_log = (tmp_path / "node.log").read_text()
    n = len(recording)
    assert f"stopped: {n} frames (" in node_log and f"0 of {n} images dropped" in node_log
    leftover = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True, check=False).stdout
    assert leftover.strip() == "", "a process of the test is still running"

    record = json.loads(out.read_text())
    stamps = [stamp for stamp, _, _ in recording]
    assert [pose[0] for pose in record["pose"]] == stamps  # the images' stamps, to the nanosecond
    assert all(pose[1] == FRAME_ID for pose in record["pose"])
    for pose, reference in zip(record["pose"], expected):
        np.testing.assert_allclose(pose[2:5], reference[:3], atol=1e-9)
        assert abs(abs(float(np.dot(pose[5:], reference[3:]))) - 1.0) < 1e-9
    for lookup, pose in zip(record["lookups"], record["pose"]):  # tf2_ros: the same transform at each stamp
        assert lookup[0] == pose[0]
        np.testing.assert_allclose(lookup[1:], pose[2:], atol=1e-12)
    assert [tf[1:] for tf in record["tf"]] == [[FRAME_ID, "printer/printer"]] * len(stamps)
    assert [joints[1] for joints in record["joints"]] == [["rack"]] * len(stamps)
    rack = [joints[2][0] for joints in record["joints"]]
    np.testing.assert_allclose(rack, [float(row["rack"]) for row in rows], atol=1e-12)
    assert [status[2]["status"] for status in record["status"]] == [row["status"] for row in rows]
    assert [status[1] for status in record["status"]] == [{"ok": 0, "degraded": 1}[row["status"]] for row in rows]
    assert [int(status[2]["n_markers"]) for status in record["status"]] == [int(row["n_markers"]) for row in rows]
    for _, _, values in record["status"]:  # the stages add up to the frame's processing
        stages = sum(float(values[f"{stage}_ms"]) for stage in ("detect", "name", "estimate"))
        assert 0 < stages <= float(values["process_ms"]) + 1e-3 and float(values["latency_ms"]) >= stages
    assert len(record["pose_cov"]) == len(stamps)
    # the recording equals what track wrote
    recorded = read_csv(tmp_path / "record" / "estimates.csv")
    for ours, theirs in zip(recorded, rows):
        assert abs(float(ours["x"]) - float(theirs["x"])) < 1e-9 and ours["status"] == theirs["status"]
