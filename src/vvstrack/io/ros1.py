"""ROS 1 transport of the live node: images and camera info in, estimates out, through a real ROS master.

Debian's ROS 1 packages (``ros-core``, ``python3-rospy``, the message packages) install for the system
Python under ``/usr/lib/python3/dist-packages``; a virtual environment made from another interpreter
of the same Python version reads them from there (pure Python, plus a few extensions built for that
version). That folder is appended to ``sys.path`` only when ``vvstrack ros`` needs rospy, after the
environment's own packages, so NumPy and OpenCV stay the environment's.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any, Callable

from ..exceptions import InputError
from .ros_bag import EstimateMessage, diagnostic_level

#: Where Debian installs its ROS 1 Python packages.
DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
DEBIAN_PACKAGES = (
    "ros-core python3-rospy python3-sensor-msgs python3-geometry-msgs python3-tf2-msgs python3-diagnostic-msgs"
)
_MODULES = ("rospy", "std_msgs.msg", "sensor_msgs.msg", "geometry_msgs.msg", "tf2_msgs.msg", "diagnostic_msgs.msg")


def import_ros1() -> dict[str, Any]:
    """Rospy and the message modules, from the environment or Debian's packages.

    Raises:
        InputError: they are not installed (naming the Debian packages to install).
    """
    try:
        return {name: importlib.import_module(name) for name in _MODULES}
    except ImportError:
        pass
    if os.path.isdir(DEBIAN_DIST_PACKAGES) and DEBIAN_DIST_PACKAGES not in sys.path:
        sys.path.append(DEBIAN_DIST_PACKAGES)
    try:
        return {name: importlib.import_module(name) for name in _MODULES}
    except ImportError as error:
        raise InputError(
            "install", "vvstrack ros --ros 1", f"needs ROS 1 ({error.name}): sudo apt-get install {DEBIAN_PACKAGES}"
        ) from None


class Ros1Transport:
    """A rospy node: an image topic and a CameraInfo topic in; an estimate's topics, ``/tf`` and a status out.

    ``twist`` is advertised always and published for the estimates that carry a velocity (filter mode).

    The image topic is read untyped (``rospy.AnyMsg``) and decoded by the type its publisher announces,
    so a topic of another type is reported, not a crash.

    Args:
        node_name: the ROS node's name.
        image_topic: the images.
        info_topic: the CameraInfo (None: not subscribed).
        object_name: the topics' prefix, ``/vvstrack/<object_name>/...``.
        has_virtual: publish ``virtual_joint_states`` too.
    """

    version = 1

    def __init__(
        self, node_name: str, image_topic: str, info_topic: str | None, object_name: str, has_virtual: bool
    ) -> None:
        modules = import_ros1()
        self._rospy = rospy = modules["rospy"]
        self._std = modules["std_msgs.msg"]
        self._sensor = modules["sensor_msgs.msg"]
        self._geometry = modules["geometry_msgs.msg"]
        self._tf = modules["tf2_msgs.msg"]
        self._diagnostic = modules["diagnostic_msgs.msg"]
        self.image_topic, self.info_topic = image_topic, info_topic
        rospy.init_node(node_name, anonymous=False, disable_signals=True)  # the node handles SIGINT, SIGTERM
        base = f"/vvstrack/{object_name}"
        publisher = rospy.Publisher
        self._publishers = {
            "pose": publisher(f"{base}/pose", self._geometry.PoseStamped, queue_size=10),
            "pose_cov": publisher(
                f"{base}/pose_with_covariance", self._geometry.PoseWithCovarianceStamped, queue_size=10
            ),
            "joints": publisher(f"{base}/joint_states", self._sensor.JointState, queue_size=10),
            "twist": publisher(f"{base}/twist", self._geometry.TwistWithCovarianceStamped, queue_size=10),
            "tf": publisher("/tf", self._tf.TFMessage, queue_size=10),
            "status": publisher(f"{base}/status", self._diagnostic.DiagnosticArray, queue_size=10),
        }
        if has_virtual:
            self._publishers["virtual"] = publisher(
                f"{base}/virtual_joint_states", self._sensor.JointState, queue_size=10
            )
        self._subscribers: list[Any] = []

    def subscribe(self, on_image: Callable[[str, Any, str], None], on_info: Callable[[Any], None]) -> None:
        """Call ``on_image(msgtype, message, problem)`` per image, ``on_info(message)`` per CameraInfo.

        ``problem`` says why a message is not an image (else it is empty).
        """
        rospy = self._rospy
        types = {"sensor_msgs/Image": self._sensor.Image, "sensor_msgs/CompressedImage": self._sensor.CompressedImage}

        def image(raw: Any) -> None:
            msgtype = raw._connection_header.get("type", "?")
            if msgtype not in types:
                on_image(msgtype, None, f"is a {msgtype} topic, not sensor_msgs/Image or CompressedImage")
                return
            try:
                message = types[msgtype]().deserialize(raw._buff)
            except Exception as error:  # a damaged message from a publisher: reported, the node goes on
                on_image(msgtype, None, f"cannot be deserialized as {msgtype} ({error})")
                return
            on_image(msgtype.replace("/", "/msg/"), message, "")

        # queue_size 1: rospy keeps only the newest message while the callback is busy
        self._subscribers.append(rospy.Subscriber(self.image_topic, rospy.AnyMsg, image, queue_size=1, buff_size=2**25))
        if self.info_topic:
            self._subscribers.append(rospy.Subscriber(self.info_topic, self._sensor.CameraInfo, on_info, queue_size=1))

    def publish(self, message: EstimateMessage | None, status: dict[str, object], stamp_ns: int, frame_id: str) -> None:
        """Publish an estimate (None: only the status) and the status of its frame."""
        rospy, geometry, sensor = self._rospy, self._geometry, self._sensor
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        header = self._std.Header(0, rospy.Time(sec, nanosec), frame_id)
        if message is not None:
            (x, y, z), (qx, qy, qz, qw) = message.position, message.orientation
            pose = geometry.Pose(geometry.Point(x, y, z), geometry.Quaternion(qx, qy, qz, qw))
            self._publishers["pose"].publish(geometry.PoseStamped(header, pose))
            with_covariance = geometry.PoseWithCovariance(pose, list(message.covariance))
            self._publishers["pose_cov"].publish(geometry.PoseWithCovarianceStamped(header, with_covariance))
            self._publishers["joints"].publish(sensor.JointState(header, *message.joints, []))
            if message.twist is not None:  # filter mode: the velocity estimate
                linear, angular, twist_covariance = message.twist
                twist = geometry.Twist(geometry.Vector3(*linear), geometry.Vector3(*angular))
                with_covariance = geometry.TwistWithCovariance(twist, list(twist_covariance))
                self._publishers["twist"].publish(geometry.TwistWithCovarianceStamped(header, with_covariance))
            if "virtual" in self._publishers:
                self._publishers["virtual"].publish(sensor.JointState(header, *message.virtual_joints, []))
            transform = geometry.Transform(geometry.Vector3(x, y, z), geometry.Quaternion(qx, qy, qz, qw))
            stamped = geometry.TransformStamped(header, message.child_frame, transform)
            self._publishers["tf"].publish(self._tf.TFMessage([stamped]))
        diagnostic = self._diagnostic
        level = diagnostic_level(str(status["status"]))
        values = [diagnostic.KeyValue(str(key), str(value)) for key, value in status.items()]
        report = diagnostic.DiagnosticStatus(level, str(status["name"]), str(status["status"]), "vvstrack", values)
        self._publishers["status"].publish(diagnostic.DiagnosticArray(header, [report]))

    def is_shutdown(self) -> bool:
        """The ROS master shut the node down."""
        return bool(self._rospy.is_shutdown())

    def close(self) -> None:
        """Unregister and shut the node down."""
        for subscriber in self._subscribers:
            subscriber.unregister()
        for publisher in self._publishers.values():
            publisher.unregister()
        self._rospy.signal_shutdown("vvstrack ros: stopped")
