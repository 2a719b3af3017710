"""ROS 2 transport of the live node: plain DDS topics with ROS 2's conventions, through ``cyclonedds``.

No ROS 2 client library is needed: a ROS 2 topic ``/a/b`` is the DDS topic ``rt/a/b`` whose type is
named ``<package>::msg::dds_::<Type>_`` and encoded in plain (XCDR1) CDR, which is what
``rmw_cyclonedds_cpp`` uses. The types below are the ROS 2 Humble definitions of the messages the node
sends and receives; the tests check their encoding byte for byte against ``rosbags``' CDR serializer.

QoS: images are read best effort, volatile, keep last 1 (it matches a camera driver's sensor-data
writer, best effort or reliable); estimates, ``/tf`` and the status are written reliable, volatile,
keep last 10 (what RViz and tf2 listeners read).

Images are taken as serialized CDR and decoded by ``rosbags`` into NumPy arrays: ``cyclonedds`` would
decode their pixels into a Python list, about 10 ms per 640 x 480 frame. That uses
``cyclonedds._clayer.ddspy_take``, the raw take behind ``DataReader.take``; the ``ros`` extra pins the
``cyclonedds`` release it was tested with.
"""

# no `from __future__ import annotations`: cyclonedds reads the message fields' annotations as types
import os
from dataclasses import dataclass, field
from typing import Any, Callable

from ..exceptions import InputError
from .ros_bag import EstimateMessage, diagnostic_level

try:  # the types and the transport exist where cyclonedds is installed (the `ros` extra)
    import cyclonedds.idl.types as t
    from cyclonedds._clayer import ddspy_take
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    from cyclonedds.core import InstanceState, Listener, Policy, Qos, SampleState, ViewState
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.annotations import final
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
except ImportError:  # pragma: no cover - the transport refuses to start, naming the extra
    IdlStruct = None

if IdlStruct is not None:

    @final
    @dataclass
    class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
        """ROS 2 ``builtin_interfaces/msg/Time``."""

        sec: t.int32 = 0
        nanosec: t.uint32 = 0

    @final
    @dataclass
    class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
        """ROS 2 ``std_msgs/msg/Header``."""

        stamp: Time = field(default_factory=Time)
        frame_id: str = ""

    @final
    @dataclass
    class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
        """ROS 2 ``sensor_msgs/msg/RegionOfInterest``."""

        x_offset: t.uint32 = 0
        y_offset: t.uint32 = 0
        height: t.uint32 = 0
        width: t.uint32 = 0
        do_rectify: bool = False

    @final
    @dataclass
    class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
        """ROS 2 ``sensor_msgs/msg/CameraInfo``."""

        header: Header = field(default_factory=Header)
        height: t.uint32 = 0
        width: t.uint32 = 0
        distortion_model: str = ""
        d: t.sequence[t.float64] = field(default_factory=list)
        k: t.array[t.float64, 9] = field(default_factory=lambda: [0.0] * 9)
        r: t.array[t.float64, 9] = field(default_factory=lambda: [0.0] * 9)
        p: t.array[t.float64, 12] = field(default_factory=lambda: [0.0] * 12)
        binning_x: t.uint32 = 0
        binning_y: t.uint32 = 0
        roi: RegionOfInterest = field(default_factory=RegionOfInterest)

    @final
    @dataclass
    class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
        """ROS 2 ``sensor_msgs/msg/Image``."""

        header: Header = field(default_factory=Header)
        height: t.uint32 = 0
        width: t.uint32 = 0
        encoding: str = ""
        is_bigendian: t.uint8 = 0
        step: t.uint32 = 0
        data: t.sequence[t.uint8] = field(default_factory=list)

    @final
    @dataclass
    class CompressedImage(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
        """ROS 2 ``sensor_msgs/msg/CompressedImage``."""

        header: Header = field(default_factory=Header)
        format: str = ""
        data: t.sequence[t.uint8] = field(default_factory=list)

    @final
    @dataclass
    class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
        """ROS 2 ``geometry_msgs/msg/Point``."""

        x: t.float64 = 0.0
        y: t.float64 = 0.0
        z: t.float64 = 0.0

    @final
    @dataclass
    class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
        """ROS 2 ``geometry_msgs/msg/Vector3``."""

        x: t.float64 = 0.0
        y: t.float64 = 0.0
        z: t.float64 = 0.0

    @final
    @dataclass
    class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
        """ROS 2 ``geometry_msgs/msg/Quaternion``."""

        x: t.float64 = 0.0
        y: t.float64 = 0.0
        z: t.float64 = 0.0
        w: t.float64 = 1.0

    @final
    @dataclass
    class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
        """ROS 2 ``geometry_msgs/msg/Pose``."""

        position: Point = field(default_factory=Point)
        orientation: Quaternion = field(default_factory=Quaternion)

    @final
    @dataclass
    class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
        """ROS 2 ``geometry_msgs/msg/PoseStamped``."""

        header: Header = field(default_factory=Header)
        pose: Pose = field(default_factory=Pose)

    @final
    @dataclass
    class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
        """ROS 2 ``geometry_msgs/msg/PoseWithCovariance``."""

        pose: Pose = field(default_factory=Pose)
        covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)

    @final
    @dataclass
    class PoseWithCovarianceStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"):
        """ROS 2 ``geometry_msgs/msg/PoseWithCovarianceStamped``."""

        header: Header = field(default_factory=Header)
        pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)

    @final
    @dataclass
    class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
        """ROS 2 ``geometry_msgs/msg/Twist``."""

        linear: Vector3 = field(default_factory=Vector3)
        angular: Vector3 = field(default_factory=Vector3)

    @final
    @dataclass
    class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
        """ROS 2 ``geometry_msgs/msg/TwistWithCovariance``."""

        twist: Twist = field(default_factory=Twist)
        covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)

    @final
    @dataclass
    class TwistWithCovarianceStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovarianceStamped_"):
        """ROS 2 ``geometry_msgs/msg/TwistWithCovarianceStamped``."""

        header: Header = field(default_factory=Header)
        twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)

    @final
    @dataclass
    class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
        """ROS 2 ``geometry_msgs/msg/Transform``."""

        translation: Vector3 = field(default_factory=Vector3)
        rotation: Quaternion = field(default_factory=Quaternion)

    @final
    @dataclass
    class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
        """ROS 2 ``geometry_msgs/msg/TransformStamped``."""

        header: Header = field(default_factory=Header)
        child_frame_id: str = ""
        transform: Transform = field(default_factory=Transform)

    @final
    @dataclass
    class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
        """ROS 2 ``tf2_msgs/msg/TFMessage``."""

        transforms: t.sequence[TransformStamped] = field(default_factory=list)

    @final
    @dataclass
    class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
        """ROS 2 ``sensor_msgs/msg/JointState``."""

        header: Header = field(default_factory=Header)
        name: t.sequence[str] = field(default_factory=list)
        position: t.sequence[t.float64] = field(default_factory=list)
        velocity: t.sequence[t.float64] = field(default_factory=list)
        effort: t.sequence[t.float64] = field(default_factory=list)

    @final
    @dataclass
    class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
        """ROS 2 ``diagnostic_msgs/msg/KeyValue``."""

        key: str = ""
        value: str = ""

    @final
    @dataclass
    class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
        """ROS 2 ``diagnostic_msgs/msg/DiagnosticStatus``."""

        level: t.uint8 = 0
        name: str = ""
        message: str = ""
        hardware_id: str = ""
        values: t.sequence[KeyValue] = field(default_factory=list)

    @final
    @dataclass
    class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
        """ROS 2 ``diagnostic_msgs/msg/DiagnosticArray``."""

        header: Header = field(default_factory=Header)
        status: t.sequence[DiagnosticStatus] = field(default_factory=list)

    #: ROS 2 message type -> its DDS type, for the messages the node sends or receives.
    TYPES = {
        "sensor_msgs/msg/Image": Image,
        "sensor_msgs/msg/CompressedImage": CompressedImage,
        "sensor_msgs/msg/CameraInfo": CameraInfo,
        "sensor_msgs/msg/JointState": JointState,
        "geometry_msgs/msg/PoseStamped": PoseStamped,
        "geometry_msgs/msg/PoseWithCovarianceStamped": PoseWithCovarianceStamped,
        "geometry_msgs/msg/TwistWithCovarianceStamped": TwistWithCovarianceStamped,
        "tf2_msgs/msg/TFMessage": TFMessage,
        "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
    }


def dds_topic(ros_topic: str) -> str:
    """The DDS topic of a ROS 2 topic (``/a/b`` -> ``rt/a/b``)."""
    return "rt/" + ros_topic.lstrip("/")


class Ros2Transport:
    """A DDS participant speaking ROS 2: image and CameraInfo topics in; the estimate, ``/tf``, a status out.

    ``twist`` is written for the estimates that carry a velocity (filter mode); its writer always exists.

    The image type follows ROS's image_transport naming: a topic ending in ``/compressed`` carries
    ``CompressedImage``, any other ``Image``. The domain is ``ROS_DOMAIN_ID`` (default 0); Cyclone DDS
    reads its configuration (network interface, peers) from ``CYCLONEDDS_URI`` as ROS 2 does.

    Args:
        image_topic: the images (ROS name).
        info_topic: the CameraInfo (None: not subscribed).
        object_name: the topics' prefix, ``/vvstrack/<object_name>/...``.
        has_virtual: publish ``virtual_joint_states`` too.
    """

    version = 2

    def __init__(self, image_topic: str, info_topic: str | None, object_name: str, has_virtual: bool) -> None:
        if IdlStruct is None:
            raise InputError("install", "vvstrack ros --ros 2", "needs cyclonedds: pip install 'vvstrack[ros]'")
        from rosbags.typesys import Stores, get_typestore

        self.image_topic, self.info_topic = image_topic, info_topic
        self._types = get_typestore(Stores.ROS2_HUMBLE)
        try:
            domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
        except ValueError:
            problem = f"must be an integer, got {os.environ['ROS_DOMAIN_ID']!r}"
            raise InputError("environment", "ROS_DOMAIN_ID", problem) from None
        self._participant = participant = DomainParticipant(domain)
        self._closed = False
        self._image_type = (
            "sensor_msgs/msg/CompressedImage" if image_topic.endswith("/compressed") else "sensor_msgs/msg/Image"
        )
        # images and camera info: best effort matches a driver's writer, reliable or not; the newest only
        self._reader_qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1))
        writer_qos = Qos(
            Policy.Reliability.Reliable(duration(milliseconds=100)),
            Policy.Durability.Volatile,
            Policy.History.KeepLast(10),
        )
        base = f"/vvstrack/{object_name}"
        outputs = {
            "pose": (f"{base}/pose", PoseStamped),
            "pose_cov": (f"{base}/pose_with_covariance", PoseWithCovarianceStamped),
            "joints": (f"{base}/joint_states", JointState),
            "twist": (f"{base}/twist", TwistWithCovarianceStamped),
            "tf": ("/tf", TFMessage),
            "status": (f"{base}/status", DiagnosticArray),
        }
        if has_virtual:
            outputs["virtual"] = (f"{base}/virtual_joint_states", JointState)
        self._writers = {
            key: DataWriter(participant, Topic(participant, dds_topic(name), kind), qos=writer_qos)
            for key, (name, kind) in outputs.items()
        }
        self._readers: list[Any] = []

    def subscribe(self, on_image: Callable[[str, Any, str], None], on_info: Callable[[Any], None]) -> None:
        """Call ``on_image(msgtype, message, problem)`` per image, ``on_info(message)`` per CameraInfo."""
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        msgtype, types = self._image_type, self._types

        def images(reader: Any) -> None:
            samples = ddspy_take(reader._ref, mask, 8)  # serialized samples: rosbags decodes them with NumPy
            for data, info in samples if not isinstance(samples, int) else ():
                if not info.valid_data:
                    continue
                try:
                    message = types.deserialize_cdr(bytes(data), msgtype)
                except Exception as error:  # a damaged sample: reported, the node goes on
                    on_image(msgtype, None, f"cannot be decoded as {msgtype} ({error})")
                    continue
                on_image(msgtype, message, "")

        def infos(reader: Any) -> None:
            for sample in reader.take(8):
                if getattr(sample, "sample_info", None) is not None and sample.sample_info.valid_data:
                    on_info(sample)

        image_topic, expected = dds_topic(self.image_topic), TYPES[msgtype].__idl_typename__

        def publications(reader: Any) -> None:  # a writer of another type on the image topic never matches: say so
            for endpoint in reader.take(16):
                type_name = getattr(endpoint, "type_name", None)
                if getattr(endpoint, "topic_name", None) == image_topic and type_name and type_name != expected:
                    on_image(type_name, None, f"is published as {type_name}, not {expected}")

        participant, qos = self._participant, self._reader_qos
        topic = Topic(participant, image_topic, TYPES[msgtype])
        self._readers.append(DataReader(participant, topic, qos=qos, listener=Listener(on_data_available=images)))
        listener = Listener(on_data_available=publications)
        self._readers.append(BuiltinDataReader(participant, BuiltinTopicDcpsPublication, listener=listener))
        if self.info_topic:
            topic = Topic(participant, dds_topic(self.info_topic), CameraInfo)
            self._readers.append(DataReader(participant, topic, qos=qos, listener=Listener(on_data_available=infos)))

    def publish(self, message: EstimateMessage | None, status: dict[str, object], stamp_ns: int, frame_id: str) -> None:
        """Publish an estimate (None: only the status) and the status of its frame."""
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        header = Header(Time(sec, nanosec), frame_id)
        if message is not None:
            (x, y, z), (qx, qy, qz, qw) = message.position, message.orientation
            pose = Pose(Point(x, y, z), Quaternion(qx, qy, qz, qw))
            self._writers["pose"].write(PoseStamped(header, pose))
            covariance = PoseWithCovariance(pose, list(message.covariance))
            self._writers["pose_cov"].write(PoseWithCovarianceStamped(header, covariance))
            self._writers["joints"].write(JointState(header, *map(list, message.joints), []))
            if message.twist is not None:  # filter mode: the velocity estimate
                linear, angular, twist_covariance = message.twist
                twist = Twist(Vector3(*linear), Vector3(*angular))
                self._writers["twist"].write(
                    TwistWithCovarianceStamped(header, TwistWithCovariance(twist, list(twist_covariance)))
                )
            if "virtual" in self._writers:
                self._writers["virtual"].write(JointState(header, *map(list, message.virtual_joints), []))
            transform = Transform(Vector3(x, y, z), Quaternion(qx, qy, qz, qw))
            self._writers["tf"].write(TFMessage([TransformStamped(header, message.child_frame, transform)]))
        level = diagnostic_level(str(status["status"]))
        values = [KeyValue(str(key), str(value)) for key, value in status.items()]
        report = DiagnosticStatus(level, str(status["name"]), str(status["status"]), "vvstrack", values)
        self._writers["status"].write(DiagnosticArray(header, [report]))

    def is_shutdown(self) -> bool:
        """DDS has no master that could stop the node."""
        return False

    def close(self) -> None:
        """Leave the DDS domain (readers, writers and the participant)."""
        if self._closed:
            return
        self._closed = True
        self._readers.clear()
        self._writers.clear()
        del self._participant
