"""ROS bags in and out: MCAP and ROS 1 round trips, damaged inputs, covariance in ROS order and frame."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pinocchio as pin
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.io.ros_bag import root_pose_in_camera
from vvstrack.io.sources import decode_image
from vvstrack.sim.scenario import oblique_view
from vvstrack.sim.synthetic import model_rings, render_rings

from .conftest import PRINTER_MARKERS, camera_file

START_NS = 1_700_000_000_123_456_789
PERIOD_NS = 33_333_333
FRAME_ID = "camera_color_optical_frame"


def frames(model: vt.ArticulatedModel, camera: vt.Camera, count: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(stamp [ns], BGR image, true configuration) of a drawer opening."""
    rng = np.random.default_rng(0)
    out = []
    for k in range(count):
        q = oblique_view(model)
        q[7] = 0.01 * k
        q[8] = 0.20
        grey = render_rings(camera, model_rings(model, q), blur_px=1.0, noise=2.0, rng=rng)
        out.append((START_NS + k * PERIOD_NS, cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), q))
    return out


def image_messages(types: object, camera: vt.Camera, stamp: int, image: np.ndarray) -> tuple[object, object]:
    T = types.types  # type: ignore[attr-defined]
    time = T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
    ros1 = "seq" in T["std_msgs/msg/Header"].__dataclass_fields__
    header = T["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=time, frame_id=FRAME_ID)
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    message = T["sensor_msgs/msg/Image"](
        header=header, height=480, width=640, encoding="rgb8", is_bigendian=0, step=640 * 3, data=rgb.reshape(-1)
    )
    K = camera.matrix
    matrices = {"d": np.zeros(5), "k": K.reshape(-1), "r": np.eye(3).reshape(-1)}
    matrices["p"] = np.hstack((K, np.zeros((3, 1)))).reshape(-1)
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header,
        height=480,
        width=640,
        distortion_model="plumb_bob",
        **{(name.upper() if ros1 else name): value for name, value in matrices.items()},
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
    return message, info


def write_ros2_bag(path: Path, camera: vt.Camera, data: list) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    types = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        images = writer.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=types)
        infos = writer.add_connection("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=types)
        for stamp, image, _ in data:
            message, info = image_messages(types, camera, stamp, image)
            writer.write(infos, stamp, types.serialize_cdr(info, info.__msgtype__))
            writer.write(images, stamp, types.serialize_cdr(message, message.__msgtype__))


def write_ros1_bag(path: Path, camera: vt.Camera, data: list) -> None:
    from rosbags.rosbag1 import Writer

    types = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as writer:
        images = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=types)
        infos = writer.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=types)
        for stamp, image, _ in data:
            message, info = image_messages(types, camera, stamp, image)
            writer.write(infos, stamp, types.serialize_ros1(info, info.__msgtype__))
            writer.write(images, stamp, types.serialize_ros1(message, message.__msgtype__))


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def expected_root_poses(model: vt.ArticulatedModel, rows: list[dict[str, str]]) -> list[np.ndarray]:
    """Root link poses (x, y, z, qx, qy, qz, qw) from the CSV's F_o poses."""
    T_o_root = pin.SE3(model.base_frame[:3, :3].copy(), model.base_frame[:3, 3].copy()).inverse()
    poses = []
    for row in rows:
        T_c_o = pin.XYZQUATToSE3(np.array([float(row[c]) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]))
        poses.append(pin.SE3ToXYZQUAT(T_c_o * T_o_root))
    return poses


def same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    return abs(abs(float(np.dot(a[3:], b[3:]))) - 1.0) < 1e-9


def check_output_bag(out: Path, model: vt.ArticulatedModel, stamps: list[int], frame_id: str) -> None:
    rows = read_csv(out / "estimates.csv")
    assert [row["status"] for row in rows] == ["ok"] * len(stamps)
    expected = expected_root_poses(model, rows)
    poses, seen_stamps, joint_names, virtual_names, children = [], [], set(), set(), set()
    with AnyReader([out / "rosbag"]) as reader:
        topics = {c.topic for c in reader.connections}
        assert {"/vvstrack/printer/pose", "/vvstrack/printer/pose_with_covariance", "/tf"} <= topics
        for connection, stamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            if connection.topic == "/vvstrack/printer/pose":
                assert message.header.frame_id == frame_id
                p, o = message.pose.position, message.pose.orientation
                poses.append(np.array([p.x, p.y, p.z, o.x, o.y, o.z, o.w]))
                seen_stamps.append(message.header.stamp.sec * 10**9 + message.header.stamp.nanosec)
                assert stamp == seen_stamps[-1]
            elif connection.topic == "/vvstrack/printer/joint_states":
                joint_names.update(message.name)
            elif connection.topic == "/vvstrack/printer/virtual_joint_states":
                virtual_names.update(message.name)
            elif connection.topic == "/tf":
                children.update(t.child_frame_id for t in message.transforms)
                assert all(t.header.frame_id == frame_id for t in message.transforms)
    assert seen_stamps == stamps  # the input's own stamps, to the nanosecond
    assert len(poses) == len(expected)
    for pose, reference in zip(poses, expected):
        np.testing.assert_allclose(pose[:3], reference[:3], atol=1e-12)
        assert same_rotation(pose, reference)
    assert joint_names == {"rack"} and virtual_names == {"drawer_marker_distance"}
    assert children == {"printer/printer"}


@pytest.fixture(scope="module")
def recording(printer: vt.ArticulatedModel) -> list:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    return frames(printer, camera, 10)


def test_ros2_mcap_round_trip(tmp_path: Path, printer: vt.ArticulatedModel, recording: list) -> None:
    """Images and camera_info in an MCAP bag -> track (camera from the bag) -> an MCAP bag of poses."""
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros2_bag(tmp_path / "input", camera, recording)
    out = tmp_path / "out"
    assert (
        main(["track", "--markers", str(PRINTER_MARKERS), "--input", str(tmp_path / "input"), "--out", str(out)]) == 0
    )
    stamps = [stamp for stamp, _, _ in recording]
    check_output_bag(out, printer, stamps, FRAME_ID)
    rows = read_csv(out / "estimates.csv")
    for row, (_, _, q) in zip(rows, recording):
        assert abs(float(row["rack"]) - q[7]) < 0.002
    # the same bag read with the mcap library itself (container) and rosbags' CDR decoder
    from mcap.reader import make_reader

    types = get_typestore(Stores.ROS2_HUMBLE)
    (mcap_file,) = (out / "rosbag").glob("*.mcap")
    with mcap_file.open("rb") as handle:
        poses = [
            types.deserialize_cdr(message.data, schema.name)
            for schema, channel, message in make_reader(handle).iter_messages(topics=["/vvstrack/printer/pose"])
        ]
    expected = expected_root_poses(printer, rows)
    assert len(poses) == len(expected)
    for message, reference in zip(poses, expected):
        p = message.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], reference[:3], atol=1e-12)


def test_ros1_bag_round_trip(tmp_path: Path, printer: vt.ArticulatedModel, recording: list) -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros1_bag(tmp_path / "input.bag", camera, recording)
    out = tmp_path / "out"
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--input", str(tmp_path / "input.bag"), "--out", str(out)]
    assert main([*argv, "--camera-frame", "head_camera_optical"]) == 0
    check_output_bag(out, printer, [stamp for stamp, _, _ in recording], "head_camera_optical")


def test_video_to_bag_and_overlay(tmp_path: Path, printer: vt.ArticulatedModel, recording: list) -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    camera_yaml = camera_file(tmp_path, camera)
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for _, image, _ in recording:
        writer.write(image)
    writer.release()
    out = tmp_path / "out"
    argv = [
        "track",
        "--markers",
        str(PRINTER_MARKERS),
        "--camera",
        str(camera_yaml),
        "--input",
        str(video),
    ]
    assert main([*argv, "--overlay", "--out", str(out)]) == 0
    stamps = [int(round(k / 30.0 * 1e9)) for k in range(len(recording))]
    check_output_bag(out, printer, stamps, "camera_optical_frame")
    capture = cv2.VideoCapture(str(out / "overlay.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(recording)


def test_truncated_mcap_bag_keeps_what_came_before(
    tmp_path: Path, printer: vt.ArticulatedModel, recording: list, capsys: pytest.CaptureFixture[str]
) -> None:
    """An MCAP bag cut in the middle (no summary, no end magic): the images before the cut are tracked."""
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros2_bag(tmp_path / "input", camera, recording)
    (mcap_file,) = (tmp_path / "input").glob("*.mcap")
    data = mcap_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    code = main(["track", "--markers", str(PRINTER_MARKERS), "--input", str(cut), "--out", str(out)])
    error = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(error) == 1 and "cut.mcap: bag: cut short or corrupt after image" in error[0]
    rows = read_csv(out / "estimates.csv")
    assert 0 < len(rows) < len(recording)
    assert all(row["status"] == "ok" for row in rows)
    check_output_bag(out, printer, [stamp for stamp, _, _ in recording[: len(rows)]], FRAME_ID)


def test_truncated_ros1_bag_is_refused_clearly(
    tmp_path: Path, recording: list, capsys: pytest.CaptureFixture[str]
) -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros1_bag(tmp_path / "input.bag", camera, recording)
    data = (tmp_path / "input.bag").read_bytes()
    (tmp_path / "cut.bag").write_bytes(data[: len(data) // 2])
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--input", str(tmp_path / "cut.bag")]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "cut.bag: bag: cannot be opened" in error[0] and "rosbag reindex" in error[0]


def test_truncated_video_keeps_what_came_before(
    tmp_path: Path, printer: vt.ArticulatedModel, recording: list, capsys: pytest.CaptureFixture[str]
) -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for _, image, _ in recording * 3:
        writer.write(image)
    writer.release()
    data = video.read_bytes()
    (tmp_path / "cut.avi").write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--camera", str(camera_file(tmp_path, camera))]
    code = main([*argv, "--input", str(tmp_path / "cut.avi"), "--out", str(out)])
    error = capsys.readouterr().err.strip().splitlines()
    assert code == 2, error
    assert len(error) == 1 and "cut.avi" in error[0]
    rows = read_csv(out / "estimates.csv")
    assert 0 < len(rows) < 30
    assert all(row["status"] == "ok" for row in rows[:-1])  # the last frame may be the damaged one
    published = sum(row["status"] in ("ok", "degraded") for row in rows)  # lost frames publish nothing
    with AnyReader([out / "rosbag"]) as reader:
        assert sum(1 for c, _, _ in reader.messages() if c.topic == "/vvstrack/printer/pose") == published


def test_pose_covariance_in_ros_order_and_frame(
    tmp_path: Path, printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    """Monte Carlo: tangent perturbations drawn from the estimator's covariance move the root link pose
    in F_c with the covariance the PoseWithCovarianceStamped carries (x, y, z, rot x, y, z of F_c)."""
    q = oblique_view(printer)
    pixels = camera.project(printer.marker_positions(q))
    state = vt.Estimator(printer, camera, pixel_sigma=0.5).update(pixels, 0.0)
    placement, covariance = root_pose_in_camera(printer, state)
    rng = np.random.default_rng(0)
    C = state.covariance
    samples = rng.multivariate_normal(np.zeros(len(C)), C, size=40000)
    T_o_root = pin.SE3(printer.base_frame[:3, :3].copy(), printer.base_frame[:3, 3].copy()).inverse()
    q_pin = printer.pinocchio_from_configuration(state.q)
    deltas = []
    for dv in samples:
        moved = pin.integrate(printer.model, q_pin, dv)
        T = pin.XYZQUATToSE3(moved[:7]) * T_o_root
        deltas.append(
            np.concatenate((T.translation - placement.translation, pin.log3(T.rotation @ placement.rotation.T)))
        )
    empirical = np.cov(np.array(deltas).T)
    scale = np.sqrt(np.outer(np.diag(covariance), np.diag(covariance)))
    np.testing.assert_allclose(empirical / scale, covariance / scale, atol=0.03)
    # and the bag carries exactly that matrix, row-major, in the camera frame
    from vvstrack.io.ros_bag import PoseBagWriter

    with PoseBagWriter(tmp_path / "bag", printer, "cam") as bag:
        bag.write(state)
    with AnyReader([tmp_path / "bag"]) as reader:
        (connection,) = [c for c in reader.connections if c.topic.endswith("pose_with_covariance")]
        (message,) = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=[connection])]
    assert message.header.frame_id == "cam"
    np.testing.assert_allclose(message.pose.covariance.reshape(6, 6), covariance, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "rgb8", "bgra8", "mono16"])
def test_image_encodings(encoding: str) -> None:
    types = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(1)
    bgr = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    channels = {"mono8": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "mono16": 1}[encoding]
    if encoding == "mono8":
        pixels, expected = bgr[:, :, 0], bgr[:, :, 0]
    elif encoding == "mono16":
        pixels = bgr[:, :, 0].astype(np.uint16) * 257
        expected = bgr[:, :, 0]
    elif encoding == "rgb8":
        pixels, expected = bgr[:, :, ::-1], bgr
    elif encoding == "bgra8":
        pixels, expected = np.dstack((bgr, np.full((6, 8), 255, np.uint8))), bgr
    else:
        pixels, expected = bgr, bgr
    data = np.ascontiguousarray(pixels).view(np.uint8).reshape(-1)
    T = types.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="c")
    step = 8 * channels * (2 if encoding == "mono16" else 1)
    message = T["sensor_msgs/msg/Image"](
        header=header, height=6, width=8, encoding=encoding, is_bigendian=0, step=step, data=data
    )
    np.testing.assert_array_equal(decode_image(message, "sensor_msgs/msg/Image", "test"), expected)
    ok, png = cv2.imencode(".png", bgr)
    compressed = T["sensor_msgs/msg/CompressedImage"](header=header, format="png", data=png.reshape(-1))
    np.testing.assert_array_equal(decode_image(compressed, "sensor_msgs/msg/CompressedImage", "test"), bgr)


def test_interrupted_run_keeps_valid_files(
    tmp_path: Path, printer: vt.ArticulatedModel, recording: list, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """Ctrl-C at the 6th frame: exit 130, five rows in the CSV, the output bag closed and readable."""
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros2_bag(tmp_path / "input", camera, recording)
    original = vt.Tracker.process
    calls = []

    def interrupted(self: vt.Tracker, image: np.ndarray, t: float) -> vt.State:
        calls.append(t)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return original(self, image, t)

    monkeypatch.setattr(vt.Tracker, "process", interrupted)
    out = tmp_path / "out"
    code = main(["track", "--markers", str(PRINTER_MARKERS), "--input", str(tmp_path / "input"), "--out", str(out)])
    assert code == 130
    assert "interrupted" in capsys.readouterr().err
    assert len(read_csv(out / "estimates.csv")) == 5
    check_output_bag(out, printer, [stamp for stamp, _, _ in recording[:5]], FRAME_ID)


def test_live_camera_that_does_not_exist_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["detect", "--input", "57", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "camera 57: --input: cannot be opened" in capsys.readouterr().err


def test_detect_reads_bags(tmp_path: Path, recording: list) -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros2_bag(tmp_path / "input", camera, recording)
    assert main(["detect", "--input", str(tmp_path / "input"), "--diameter", "0.04", "--out", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "detections.csv")
    assert len(rows) == 6 * len(recording) and "z" in rows[0]  # the bag's CameraInfo gives the 3D


def test_a_second_run_replaces_its_bag(tmp_path: Path, printer: vt.ArticulatedModel, recording: list) -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros2_bag(tmp_path / "input", camera, recording[:3])
    argv = [
        "track",
        "--markers",
        str(PRINTER_MARKERS),
        "--input",
        str(tmp_path / "input"),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(argv) == 0
    assert main(argv) == 0
    check_output_bag(tmp_path / "o", printer, [stamp for stamp, _, _ in recording[:3]], FRAME_ID)
    (tmp_path / "p" / "rosbag").mkdir(parents=True)
    (tmp_path / "p" / "rosbag" / "mine.txt").write_text("keep me")
    assert main([*argv[:-1], str(tmp_path / "p")]) == 2
    assert (tmp_path / "p" / "rosbag" / "mine.txt").read_text() == "keep me"
    assert not (tmp_path / "p" / "estimates.csv").exists()


def _moving_states(model: vt.ArticulatedModel, camera: vt.Camera, mode: str, count: int = 8) -> list[vt.State]:
    """The estimates of a printer turning and moving while its drawer opens (noiseless pixels)."""
    estimator = vt.Estimator(model, camera, mode=mode, pixel_sigma=0.5)
    states = []
    for k in range(count):
        q = oblique_view(model)
        q[0] += 0.003 * k
        q[3:7] = pin.Quaternion(pin.exp3(np.array([0.0, 0.01 * k, 0.0])) @ pin.Quaternion(q[3:7]).matrix()).coeffs()
        q[7] = 0.005 * k
        states.append(estimator.update(camera.project(model.marker_positions(q)), k / 30.0))
    return states


def _read_bag(path: Path) -> dict[str, list]:
    with AnyReader([path]) as reader:
        messages: dict[str, list] = {c.topic: [] for c in reader.connections}
        for connection, stamp, raw in reader.messages():
            messages[connection.topic].append((stamp, reader.deserialize(raw, connection.msgtype)))
    return messages


def test_filter_mode_bag_carries_the_twist_and_joint_rates(
    tmp_path: Path, printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    """TwistWithCovarianceStamped: F_o's twist in F_c, its covariance row-major in ROS order; JointState's rates."""
    from vvstrack.io.ros_bag import PoseBagWriter

    states = _moving_states(printer, camera, "filter")
    with PoseBagWriter(tmp_path / "bag", printer, "cam") as bag:
        for state in states:
            bag.write(state)
    messages = _read_bag(tmp_path / "bag")
    twists, joints = messages["/vvstrack/printer/twist"], messages["/vvstrack/printer/joint_states"]
    published = [state for state in states if state.status.has_estimate]
    assert len(twists) == len(joints) == len(published) == len(states)
    for state, (stamp, message), (_, joint_state) in zip(published, twists, joints):
        assert message.header.frame_id == "cam"
        assert stamp == message.header.stamp.sec * 10**9 + message.header.stamp.nanosec == round(state.t * 1e9)
        twist = message.twist.twist
        linear = np.array([twist.linear.x, twist.linear.y, twist.linear.z])
        angular = np.array([twist.angular.x, twist.angular.y, twist.angular.z])
        R = pin.Quaternion(np.asarray(state.quaternion)).matrix()  # (x, y, z, w): F_o in F_c, independently
        np.testing.assert_allclose(linear, R @ state.velocity[:3], rtol=0, atol=1e-15)
        np.testing.assert_allclose(angular, R @ state.velocity[3:6], rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.concatenate([linear, angular]), state.velocity_camera, rtol=0, atol=0)
        covariance = message.twist.covariance.reshape(6, 6)
        B = np.zeros((6, 6))
        B[:3, :3] = B[3:, 3:] = R
        expected = B @ state.velocity_covariance[:6, :6] @ B.T
        scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
        np.testing.assert_allclose(covariance / scale, expected / scale, rtol=0, atol=1e-12)
        deviations = state.velocity_standard_deviations
        stds = [deviations[name] for name in ("vx", "vy", "vz", "wx", "wy", "wz")]
        np.testing.assert_allclose(np.sqrt(np.diag(covariance)), stds, rtol=1e-12)
        assert list(joint_state.name) == ["rack"]
        rack = state.velocity[printer.velocity_index["rack"]]
        np.testing.assert_allclose(joint_state.velocity, [rack], rtol=0, atol=0)
        assert len(joint_state.velocity) == len(joint_state.position)
    assert twists[-1][1].twist.twist.linear.x != 0.0 and joints[-1][1].velocity[0] > 0.0  # it moves
    (_, virtual), *_ = messages["/vvstrack/printer/virtual_joint_states"]
    assert list(virtual.name) == ["drawer_marker_distance"] and len(virtual.velocity) == 1


def test_converge_mode_bag_has_no_twist_and_no_joint_rates(
    tmp_path: Path, printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    """A velocity that is a difference of fits is no estimate: no twist topic, JointState.velocity empty."""
    from vvstrack.io.ros_bag import PoseBagWriter

    states = _moving_states(printer, camera, "converge", count=3)
    assert states[-1].velocity is not None and states[-1].velocity_covariance is None
    with PoseBagWriter(tmp_path / "bag", printer, "cam") as bag:
        for state in states:
            bag.write(state)
    messages = _read_bag(tmp_path / "bag")
    assert "/vvstrack/printer/twist" not in messages
    assert [len(m.velocity) for _, m in messages["/vvstrack/printer/joint_states"]] == [0, 0, 0]


def test_unknown_twist_variances_are_minus_one(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """A never-measured rate (infinite variance) is -1 in the message, as ROS marks an unknown variance."""
    from vvstrack.io.ros_bag import estimate_message

    state = _moving_states(printer, camera, "filter", count=2)[-1]
    C = state.velocity_covariance.copy()
    C[3:6, :] = C[:, 3:6] = np.inf
    message = estimate_message(printer, state._replace(velocity_covariance=C), "cam", "printer")
    covariance = np.array(message.twist[2]).reshape(6, 6)
    assert np.all(covariance[3:, :] == -1.0) and np.all(covariance[:, 3:] == -1.0)
    assert np.all(np.diag(covariance)[:3] > 0.0)


def test_track_smooth_bag_twist_is_the_estimates_files(tmp_path: Path, printer: vt.ArticulatedModel, recording: list):
    """`track --mode smooth` on a bag: the twist topic and joint rates are the estimates file's velocity columns."""
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    write_ros2_bag(tmp_path / "input", camera, recording)
    out = tmp_path / "out"
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--input", str(tmp_path / "input"), "--out", str(out)]
    assert main([*argv, "--mode", "smooth"]) == 0
    check_output_bag(out, printer, [stamp for stamp, _, _ in recording], FRAME_ID)
    rows = read_csv(out / "estimates.csv")
    messages = _read_bag(out / "rosbag")
    twists, joints = messages["/vvstrack/printer/twist"], messages["/vvstrack/printer/joint_states"]
    assert len(twists) == len(joints) == len(rows)
    for row, (_, message), (_, joint_state) in zip(rows, twists, joints):
        twist, covariance = message.twist.twist, message.twist.covariance.reshape(6, 6)
        values = [twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z]
        names = ("vx", "vy", "vz", "wx", "wy", "wz")
        np.testing.assert_allclose(values, [float(row[name]) for name in names], rtol=0, atol=1e-15)
        stds = [float(row[f"std_{name}"]) for name in names]
        np.testing.assert_allclose(np.sqrt(np.diag(covariance)), stds, rtol=1e-12)
        np.testing.assert_allclose(joint_state.velocity, [float(row["v_rack"])], rtol=0, atol=1e-15)
