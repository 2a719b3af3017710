"""Estimates as ROS 2 messages in an MCAP bag, written with ``rosbags`` (no ROS install needed).

Topics (``<object>`` is the URDF's robot name):

- ``/vvstrack/<object>/pose`` geometry_msgs/PoseStamped: the URDF root link in the camera's optical
  frame (what an mc_rtc ObjectObserver or any ROS 2 consumer reads);
- ``/vvstrack/<object>/pose_with_covariance`` geometry_msgs/PoseWithCovarianceStamped: the same with
  its 6 x 6 covariance in ROS order (x, y, z, rotation about x, y, z of the camera frame);
- ``/vvstrack/<object>/twist`` geometry_msgs/TwistWithCovarianceStamped (filter and smooth modes,
  whose states carry a velocity estimate): the velocity of F_o's origin and F_o's angular velocity,
  both in the camera's optical frame, with their 6 x 6 covariance in ROS order (linear x, y, z, then
  angular x, y, z);
- ``/vvstrack/<object>/joint_states`` sensor_msgs/JointState: the URDF joints by name (their rates in
  ``velocity`` in filter and smooth modes, else an empty list);
- ``/vvstrack/<object>/virtual_joint_states`` sensor_msgs/JointState: the markers file's virtual joints;
- ``/tf`` tf2_msgs/TFMessage: camera frame -> ``<object>/<root link>``.

Frames whose estimate is lost or ambiguous publish nothing. The bag is closed (and valid) however the
run ends.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Sequence

import numpy as np
import pinocchio as pin

from ..estimate import State
from ..estimate.bounds import camera_frame_pose_covariance
from ..exceptions import InputError
from ..model import ArticulatedModel
from ..rotations import matrix_from_quaternion_xyzw


def root_pose_in_camera(model: ArticulatedModel, state: State) -> tuple[pin.SE3, np.ndarray]:
    """The URDF root link's pose in F_c and its (6, 6) covariance in ROS order, from an estimate."""
    T_c_o = pin.XYZQUATToSE3(np.asarray(state.q[:7], dtype=float))
    T_o_root = model.base_in_root.inverse()
    covariance = camera_frame_pose_covariance(state.quaternion, state.covariance, offset=T_o_root.translation)
    return T_c_o * T_o_root, covariance


def twist_in_camera(state: State) -> tuple[np.ndarray, np.ndarray] | None:
    """F_o's twist in F_c and its (6, 6) covariance in ROS order, or None without a velocity estimate.

    The twist is :attr:`State.velocity_camera`: ``(R v, R w)`` of the base twist ``(v, w)`` in F_o, the
    velocity of F_o's origin then F_o's angular velocity, both in F_c. Its covariance is
    ``B C B^T``, ``B = diag(R, R)``, C the base block of :attr:`State.velocity_covariance` (so its
    diagonal is :attr:`State.velocity_standard_deviations` squared). A block of C that is not finite
    (a rate never measured) gives NaN there.
    """
    velocity = state.velocity_camera
    if velocity is None or state.velocity_covariance is None:
        return None
    R = matrix_from_quaternion_xyzw(state.quaternion)
    C = np.asarray(state.velocity_covariance, dtype=float)[:6, :6]
    covariance = np.full((6, 6), np.nan)
    for a in (0, 3):
        for b in (0, 3):
            block = C[a : a + 3, b : b + 3]
            if np.all(np.isfinite(block)):
                covariance[a : a + 3, b : b + 3] = R @ block @ R.T
    return np.asarray(velocity, dtype=float), covariance


def nanoseconds(t: float) -> int:
    """A timestamp [s] as ROS time [ns] (0 to 2^63 ns, about 292 years).

    Raises:
        InputError: a time a ROS stamp cannot hold.
    """
    if not (math.isfinite(t) and 0.0 <= t < 9.2e9):
        raise InputError("argument", "t", f"{t} s cannot be a ROS timestamp (0 to 9.2e9 s)")
    return int(round(t * 1e9))


@dataclass(frozen=True)
class EstimateMessage:
    """What one estimate publishes, whatever the ROS version or the transport (bag, ROS 1, DDS).

    Attributes:
        stamp_ns: the image's stamp [ns].
        frame_id: the camera's optical frame.
        child_frame: ``<object>/<root link>``, the TF child frame.
        position: (x, y, z) of the root link in the camera frame [m].
        orientation: (x, y, z, w) of the root link in the camera frame.
        covariance: 36 values, row-major, ROS order (x, y, z, rotation about x, y, z); -1 marks an
            unknown variance.
        joints: (names, positions, velocities) of the URDF joints (velocities empty without a
            velocity estimate: converge and paper modes).
        virtual_joints: the same for the markers file's virtual joints.
        twist: ``(linear, angular, covariance)`` of F_o in the camera frame (velocity of its origin
            [m/s], angular velocity [rad/s], 36 covariance values row-major in ROS order, -1 where
            unknown), or None without a velocity estimate.
    """

    stamp_ns: int
    frame_id: str
    child_frame: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    covariance: tuple[float, ...]
    joints: tuple[list[str], list[float], list[float]]
    virtual_joints: tuple[list[str], list[float], list[float]]
    twist: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, ...]] | None = None

    @property
    def sec_nanosec(self) -> tuple[int, int]:
        """The stamp as (sec, nanosec)."""
        return self.stamp_ns // 1_000_000_000, self.stamp_ns % 1_000_000_000


def diagnostic_level(status: str) -> int:
    """The ``diagnostic_msgs/DiagnosticStatus`` level of an estimate's status: OK 0, WARN 1 (degraded), ERROR 2."""
    return {"ok": 0, "degraded": 1}.get(status, 2)


def estimate_message(
    model: ArticulatedModel, state: State, frame_id: str, object_name: str, stamp_ns: int | None = None
) -> EstimateMessage | None:
    """The message of an estimate, stamped ``stamp_ns`` or ``state.t`` (None when lost or ambiguous)."""
    if not state.status.has_estimate:
        return None
    ns = nanoseconds(state.t) if stamp_ns is None else int(stamp_ns)
    placement, covariance = root_pose_in_camera(model, state)
    x, y, z, qx, qy, qz, qw = (float(value) for value in pin.SE3ToXYZQUAT(placement))
    finite = np.where(np.isfinite(covariance), covariance, -1.0)  # ROS: -1 marks an unknown variance
    virtual = {joint.name for joint in model.virtual_joints}
    joints = state.joints

    def joint_state(names: list[str]) -> tuple[list[str], list[float], list[float]]:
        """Names, positions and velocities; a mimic joint follows its joint (``multiplier`` times)."""
        drivers = {name: model.mimic_joints.get(name, (name, 1.0, 0.0)) for name in names}
        velocity = []
        if state.velocity is not None and state.velocity_covariance is not None:  # an estimate, not a difference
            velocity = [s * float(state.velocity[model.velocity_index[d]]) for d, s, _ in drivers.values()]
        return names, [s * joints[d] + o for d, s, o in drivers.values()], velocity

    twist = None
    if (in_camera := twist_in_camera(state)) is not None:
        rates, twist_covariance = in_camera
        vx, vy, vz, wx, wy, wz = (float(value) for value in rates)
        unknown = np.where(np.isfinite(twist_covariance), twist_covariance, -1.0)
        twist = ((vx, vy, vz), (wx, wy, wz), tuple(float(value) for value in unknown.reshape(-1)))
    return EstimateMessage(
        ns,
        frame_id,
        f"{object_name}/{model.root_link}",
        (x, y, z),
        (qx, qy, qz, qw),
        tuple(float(value) for value in finite.reshape(-1)),
        joint_state([name for name in model.joint_names if name not in virtual] + list(model.mimic_joints)),
        joint_state([name for name in model.joint_names if name in virtual]),
        twist,
    )


class PoseBagWriter:
    """Writes each estimate to a ROS 2 bag folder with MCAP storage.

    Args:
        path: the bag folder to create (a bag already there, from an earlier run, is replaced).
        model: the articulated model (joint names, root link, base frame), or several: each gets its
            topics ``/vvstrack/<robot name>/...`` and :meth:`write` names the object.
        camera_frame: ``frame_id`` of the camera (its optical frame).
        object_name: prefix of the first object's topics and TF child frame (default: its URDF robot name).

    Raises:
        InputError: the path exists and is not a ROS 2 bag.
    """

    def __init__(
        self,
        path: str | Path,
        model: ArticulatedModel | Sequence[ArticulatedModel],
        camera_frame: str,
        object_name: str | None = None,
    ) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if self.path.exists():
            if not (self.path / "metadata.yaml").exists():
                raise InputError(self.path, "bag", "exists and is not a ROS 2 bag; choose another --out")
            shutil.rmtree(self.path)  # a bag of an earlier run into the same folder, like its CSV files
        models = list(model) if isinstance(model, (list, tuple)) else [model]
        self.model = models[0]
        self.camera_frame = camera_frame
        self.object_name = object_name or self.model.robot_name
        self._types = get_typestore(Stores.ROS2_HUMBLE)
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        add = self._writer.add_connection
        tf = add("/tf", "tf2_msgs/msg/TFMessage", typestore=self._types)
        #: per object name: its model and its topics' connections
        self._objects: dict[str, tuple[ArticulatedModel, dict[str, object]]] = {}
        for k, each in enumerate(models):
            name = self.object_name if k == 0 else each.robot_name
            base = f"/vvstrack/{name}"
            connections = {
                "pose": add(f"{base}/pose", "geometry_msgs/msg/PoseStamped", typestore=self._types),
                "pose_cov": add(
                    f"{base}/pose_with_covariance", "geometry_msgs/msg/PoseWithCovarianceStamped", typestore=self._types
                ),
                "joints": add(f"{base}/joint_states", "sensor_msgs/msg/JointState", typestore=self._types),
                "tf": tf,
            }
            if each.virtual_joints:
                connections["virtual"] = add(
                    f"{base}/virtual_joint_states", "sensor_msgs/msg/JointState", typestore=self._types
                )
            self._objects[name] = (each, connections)
        self.count = 0

    def write(self, state: State, stamp_ns: int | None = None, object_name: str | None = None) -> None:
        """Write one estimate of an object (default: the first; nothing for a lost or ambiguous one)."""
        name = object_name or self.object_name
        model, connections = self._objects[name]
        message = estimate_message(model, state, self.camera_frame, name, stamp_ns)
        if message is None:
            return
        T = self._types.types
        sec, nanosec = message.sec_nanosec
        header = T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=message.frame_id
        )
        (x, y, z), (qx, qy, qz, qw) = message.position, message.orientation
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )
        messages = {
            "pose": T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
            "pose_cov": T["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=header,
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.array(message.covariance)),
            ),
            "joints": self._joint_state(header, message.joints),
            "virtual": self._joint_state(header, message.virtual_joints),
            "tf": T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    T["geometry_msgs/msg/TransformStamped"](
                        header=header,
                        child_frame_id=message.child_frame,
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                            rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                        ),
                    )
                ]
            ),
        }
        if message.twist is not None:
            if "twist" not in connections:  # the first estimate with a velocity (filter and smooth modes)
                connections["twist"] = self._writer.add_connection(
                    f"/vvstrack/{name}/twist", "geometry_msgs/msg/TwistWithCovarianceStamped", typestore=self._types
                )
            linear, angular, twist_covariance = message.twist
            messages["twist"] = T["geometry_msgs/msg/TwistWithCovarianceStamped"](
                header=header,
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=T["geometry_msgs/msg/Vector3"](*linear),
                        angular=T["geometry_msgs/msg/Vector3"](*angular),
                    ),
                    covariance=np.array(twist_covariance),
                ),
            )
        for key, ros_message in messages.items():
            if key not in connections:
                continue
            data = self._types.serialize_cdr(ros_message, ros_message.__msgtype__)
            self._writer.write(connections[key], message.stamp_ns, data)
        self.count += 1

    def _joint_state(self, header: object, joints: tuple[list[str], list[float], list[float]]) -> object:
        T = self._types.types
        names, positions, velocities = joints
        return T["sensor_msgs/msg/JointState"](
            header=header,
            name=list(names),
            position=np.array(positions, dtype=float),
            velocity=np.array(velocities, dtype=float),
            effort=np.zeros(0),
        )

    def close(self) -> None:
        """Finish the bag (metadata written): it stays readable even after an interruption."""
        self._writer.close()

    def __enter__(self) -> PoseBagWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
