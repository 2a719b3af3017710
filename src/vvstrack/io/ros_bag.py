"""Estimates as ROS 2 messages in an MCAP bag, written with ``rosbags`` (no ROS install needed).

Topics (``<object>`` is the URDF's robot name):

- ``/vvstrack/<object>/pose`` geometry_msgs/PoseStamped: the URDF root link in the camera's optical
  frame (what an mc_rtc ObjectObserver or any ROS 2 consumer reads);
- ``/vvstrack/<object>/pose_with_covariance`` geometry_msgs/PoseWithCovarianceStamped: the same with
  its 6 x 6 covariance in ROS order (x, y, z, rotation about x, y, z of the camera frame);
- ``/vvstrack/<object>/joint_states`` sensor_msgs/JointState: the URDF joints by name;
- ``/vvstrack/<object>/virtual_joint_states`` sensor_msgs/JointState: the markers file's virtual joints;
- ``/tf`` tf2_msgs/TFMessage: camera frame -> ``<object>/<root link>``.

Frames whose estimate is lost or ambiguous publish nothing. The bag is closed (and valid) however the
run ends.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from types import TracebackType

import numpy as np
import pinocchio as pin

from ..estimate import State
from ..estimate.bounds import camera_frame_pose_covariance
from ..exceptions import InputError
from ..model import ArticulatedModel


def root_pose_in_camera(model: ArticulatedModel, state: State) -> tuple[pin.SE3, np.ndarray]:
    """The URDF root link's pose in F_c and its (6, 6) covariance in ROS order, from an estimate."""
    T_c_o = pin.XYZQUATToSE3(np.asarray(state.q[:7], dtype=float))
    T_o_root = model.base_in_root.inverse()
    covariance = camera_frame_pose_covariance(state.quaternion, state.covariance, offset=T_o_root.translation)
    return T_c_o * T_o_root, covariance


def _nanoseconds(t: float) -> int:
    """A timestamp [s] as ROS time [ns] (0 to 2^63 ns, about 292 years).

    Raises:
        InputError: a time a ROS stamp cannot hold.
    """
    if not (math.isfinite(t) and 0.0 <= t < 9.2e9):
        raise InputError("argument", "t", f"{t} s cannot be a ROS timestamp (0 to 9.2e9 s)")
    return int(round(t * 1e9))


class PoseBagWriter:
    """Writes each estimate to a ROS 2 bag folder with MCAP storage.

    Args:
        path: the bag folder to create (a bag already there, from an earlier run, is replaced).
        model: the articulated model (joint names, root link, base frame).
        camera_frame: ``frame_id`` of the camera (its optical frame).
        object_name: prefix of the topics and of the TF child frame (default: the URDF robot name).

    Raises:
        InputError: the path exists and is not a ROS 2 bag.
    """

    def __init__(
        self, path: str | Path, model: ArticulatedModel, camera_frame: str, object_name: str | None = None
    ) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if self.path.exists():
            if not (self.path / "metadata.yaml").exists():
                raise InputError(self.path, "bag", "exists and is not a ROS 2 bag; choose another --out")
            shutil.rmtree(self.path)  # a bag of an earlier run into the same folder, like its CSV files
        self.model = model
        self.camera_frame = camera_frame
        self.object_name = object_name or model.robot_name
        self.child_frame = f"{self.object_name}/{model.root_link}"
        self._types = get_typestore(Stores.ROS2_HUMBLE)
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        virtual = {joint.name for joint in model.virtual_joints}
        self._real = [name for name in model.joint_names if name not in virtual]
        self._virtual = [name for name in model.joint_names if name in virtual]
        base = f"/vvstrack/{self.object_name}"
        add = self._writer.add_connection
        self._connections = {
            "pose": add(f"{base}/pose", "geometry_msgs/msg/PoseStamped", typestore=self._types),
            "pose_cov": add(
                f"{base}/pose_with_covariance", "geometry_msgs/msg/PoseWithCovarianceStamped", typestore=self._types
            ),
            "joints": add(f"{base}/joint_states", "sensor_msgs/msg/JointState", typestore=self._types),
            "virtual": add(f"{base}/virtual_joint_states", "sensor_msgs/msg/JointState", typestore=self._types),
            "tf": add("/tf", "tf2_msgs/msg/TFMessage", typestore=self._types),
        }
        self.count = 0

    def write(self, state: State, stamp_ns: int | None = None) -> None:
        """Write one estimate (nothing for a lost or ambiguous one), stamped ``stamp_ns`` or ``state.t``."""
        if not state.status.has_estimate:
            return
        T = self._types.types
        ns = _nanoseconds(state.t) if stamp_ns is None else int(stamp_ns)
        header = T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
            frame_id=self.camera_frame,
        )
        placement, covariance = root_pose_in_camera(self.model, state)
        x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(placement)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )
        finite = np.where(np.isfinite(covariance), covariance, -1.0)  # ROS: -1 marks an unknown variance
        messages = {
            "pose": T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
            "pose_cov": T["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=header,
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=finite.reshape(-1)),
            ),
            "joints": self._joint_state(header, state, self._real),
            "virtual": self._joint_state(header, state, self._virtual),
            "tf": T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    T["geometry_msgs/msg/TransformStamped"](
                        header=header,
                        child_frame_id=self.child_frame,
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                            rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                        ),
                    )
                ]
            ),
        }
        for key, message in messages.items():
            if key == "virtual" and not self._virtual:
                continue
            data = self._types.serialize_cdr(message, message.__msgtype__)
            self._writer.write(self._connections[key], ns, data)
        self.count += 1

    def _joint_state(self, header: object, state: State, names: list[str]) -> object:
        T = self._types.types
        joints = state.joints
        velocity = np.zeros(0)
        if state.velocity is not None:
            velocity = np.array([state.velocity[self.model.velocity_index[name]] for name in names])
        return T["sensor_msgs/msg/JointState"](
            header=header,
            name=list(names),
            position=np.array([joints[name] for name in names], dtype=float),
            velocity=velocity.astype(float),
            effort=np.zeros(0),
        )

    def close(self) -> None:
        """Finish the bag (metadata written): it stays readable even after an interruption."""
        self._writer.close()

    def __enter__(self) -> PoseBagWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
