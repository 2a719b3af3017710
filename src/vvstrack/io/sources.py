"""Image sources: an image, a folder of images, a video, a ROS 1 / ROS 2 bag, a live camera.

Timestamps: a bag's header stamps; a folder's ``timestamps.csv`` (columns ``file,t``) when present; a
video's own frame rate; a live camera's arrival time; else ``index / fps`` with the ``fps`` the caller
gives (the command line's ``--fps``). A frame that cannot be decoded ends the stream with one
:class:`InputError` naming it, after the frames before it.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

import cv2
import numpy as np

from .._fields import read_text_file
from ..exceptions import InputError

if TYPE_CHECKING:
    from ..camera import Camera

os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's own messages would add lines to ours
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")


#: Frame rates a recording can have [frames / s].
FPS_RANGE = (1e-3, 1e5)


def check_fps(fps: float) -> float:
    """A frame rate in :data:`FPS_RANGE` [1/s].

    Raises:
        InputError: naming ``--fps``.
    """
    if not (math.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise InputError(
            "argument", "--fps", f"must be between {FPS_RANGE[0]:g} and {FPS_RANGE[1]:g} frames/s, got {fps}"
        )
    return float(fps)


@dataclass(frozen=True)
class Frame:
    """One image of a source.

    Attributes:
        t: timestamp [s].
        image: (H, W) or (H, W, 3) BGR uint8.
        name: where it came from (file name, or ``video.mp4#12``).
        stamp_ns: the message's own timestamp [ns] for bag frames (kept exact for the output bag).
    """

    t: float
    image: np.ndarray
    name: str
    stamp_ns: int | None = None


def _natural_key(path: Path) -> list[object]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


@contextmanager
def quiet_opencv() -> Iterator[None]:
    """OpenCV's own log lines off while a file is decoded: the one-line error says what went wrong."""
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(previous)


def _read_image(path: Path) -> np.ndarray:
    with quiet_opencv():
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "image", "cannot be decoded (corrupt or not an image)")
    return image


def _folder_timestamps(folder: Path, files: list[Path]) -> dict[str, float] | None:
    """The folder's ``timestamps.csv`` (``file,t``), checked: finite, one per image, increasing in image order."""
    path = folder / "timestamps.csv"
    if not path.exists():
        return None
    text = read_text_file(path)
    stamps: dict[str, float] = {}
    try:
        reader = csv.DictReader(io.StringIO(text, newline=""))
        if reader.fieldnames is None or not {"file", "t"} <= set(reader.fieldnames):
            raise InputError(path, "header", "expected columns 'file' and 't'")
        for row in reader:
            line = reader.line_num
            name, value = (row.get("file") or "").strip(), (row.get("t") or "").strip()
            if name in stamps:
                raise InputError(path, f"line {line}, column file", f"{name[:60]!r} has a second timestamp")
            try:
                stamps[name] = float(value)
            except ValueError:
                raise InputError(path, f"line {line}, column t", f"{value[:40]!r} is not a number") from None
            if not math.isfinite(stamps[name]) or abs(stamps[name]) > 1e10:
                raise InputError(path, f"line {line}, column t", f"{value[:40]!r} is not a finite time in seconds")
    except csv.Error as error:
        raise InputError(path, "file", f"not a CSV file ({error})") from None
    missing = [f.name for f in files if f.name not in stamps]
    if missing:
        raise InputError(path, "file", f"no timestamp for {missing[0]} ({len(missing)} images without one)")
    ordered = [stamps[f.name] for f in files]
    for previous, current, image in zip(ordered, ordered[1:], files[1:]):
        if not current > previous:
            raise InputError(
                path, f"file {image.name}", f"t = {current} does not come after the image before ({previous})"
            )
    return stamps


class FrameSource:
    """Frames of an image, an image folder or a video, in order, with timestamps.

    Args:
        path: the input.
        fps: frames per second when the input carries no timestamps.

    Raises:
        InputError: the input does not exist, holds no image, or cannot be read.
    """

    def __init__(self, path: str | Path, fps: float = 30.0) -> None:
        check_fps(fps)
        self.path = Path(path)
        self.fps = float(fps)
        self.camera = None  # only bags carry their camera
        self.frame_id = ""
        if not self.path.exists():
            raise InputError(self.path, "--input", "does not exist")
        if self.path.is_dir():
            self.files = sorted(
                (f for f in self.path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key
            )
            if not self.files:
                raise InputError(self.path, "--input", f"no image files ({', '.join(IMAGE_SUFFIXES)}) in the folder")
            self.timestamps = _folder_timestamps(self.path, self.files)
            self.kind = "folder"
        elif self.path.suffix.lower() in IMAGE_SUFFIXES:
            self.files = [self.path]
            self.timestamps = None
            self.kind = "image"
        else:
            with quiet_opencv():
                capture = cv2.VideoCapture(str(self.path))
            if not capture.isOpened():
                raise InputError(self.path, "--input", "not an image, an image folder or a video OpenCV can open")
            capture.release()
            self.files = []
            self.timestamps = None
            self.kind = "video"

    def __len__(self) -> int:
        """Number of frames (a video's count is the container's estimate)."""
        if self.kind != "video":
            return len(self.files)
        capture = cv2.VideoCapture(str(self.path))
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        capture.release()
        return max(count, 0)

    def __iter__(self) -> Iterator[Frame]:
        if self.kind != "video":
            for index, path in enumerate(self.files):
                t = self.timestamps[path.name] if self.timestamps is not None else index / self.fps
                yield Frame(t, _read_image(path), path.name)
            return
        capture = cv2.VideoCapture(str(self.path))
        rate = capture.get(cv2.CAP_PROP_FPS)
        rate = rate if rate and math.isfinite(rate) and 0 < rate < 1000 else self.fps
        expected = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        index = 0
        try:
            while True:
                ok, image = capture.read()
                if not ok:
                    break
                yield Frame(index / rate, image, f"{self.path.name}#{index}")
                index += 1
        finally:
            capture.release()
        if index == 0:
            raise InputError(self.path, "video", "no frame could be decoded")
        if expected > 0 and index < expected - 1:
            raise InputError(self.path, "video", f"stopped at frame {index} of {expected}: truncated or corrupt")


BAG_SUFFIXES = (".bag", ".mcap", ".db3")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


def stamp_ns(header: Any) -> int:
    """A ROS header's stamp [ns]: ROS 2's (sec, nanosec), ROS 1's (secs, nsecs) from rospy."""
    stamp = header.stamp
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def camera_from_info(message: Any, where: str) -> Camera:
    """The camera of a CameraInfo message: ROS 2's ``k``, ``d`` or ROS 1's ``K``, ``D``.

    Raises:
        InputError: a bad matrix or an unknown distortion model, naming ``where``.
    """
    from ..camera import Camera

    k = message.k if hasattr(message, "k") else message.K
    d = message.d if hasattr(message, "d") else message.D
    return Camera.from_camera_info(k, d, message.distortion_model, message.width, message.height, where)


def decode_image(message: Any, msgtype: str, where: str) -> np.ndarray:
    """BGR or grey uint8 pixels of a sensor_msgs Image or CompressedImage.

    Raises:
        InputError: an encoding that is not supported, or a step and size that cannot hold the pixels.
    """
    if msgtype.endswith("CompressedImage"):
        with quiet_opencv():
            image = cv2.imdecode(np.frombuffer(bytes(message.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise InputError(where, "CompressedImage", f"cannot decode its {message.format!r} data")
        return image
    encoding = message.encoding.lower()
    height, width, step = message.height, message.width, message.step
    data = np.frombuffer(bytes(message.data), np.uint8)
    channels = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3, "bgra8": 4, "rgba8": 4, "mono16": 2, "16uc1": 2}
    if encoding.startswith("bayer_"):
        channels[encoding] = 1
    if encoding not in channels:
        raise InputError(where, "Image.encoding", f"{encoding!r} ({width} x {height}) is not supported")
    if step < width * channels[encoding] or data.size < height * step:
        raise InputError(
            where,
            "Image.step",
            f"{step} bytes per row and {data.size} bytes do not hold {width} x {height} {encoding} pixels",
        )
    rows = data[: height * step].reshape(height, step)
    if channels[encoding] == 2:
        pixels = rows[:, : 2 * width].copy().view(">u2" if message.is_bigendian else "<u2").astype(np.uint16)
        return (pixels >> 8).astype(np.uint8)
    pixels = rows[:, : width * channels[encoding]].reshape(height, width, channels[encoding])
    conversions = {
        "rgb8": cv2.COLOR_RGB2BGR,
        "rgba8": cv2.COLOR_RGBA2BGR,
        "bgra8": cv2.COLOR_BGRA2BGR,
        "bayer_rggb8": cv2.COLOR_BayerRG2BGR,
        "bayer_bggr8": cv2.COLOR_BayerBG2BGR,
        "bayer_gbrg8": cv2.COLOR_BayerGB2BGR,
        "bayer_grbg8": cv2.COLOR_BayerGR2BGR,
    }
    if encoding in conversions:
        return cv2.cvtColor(
            np.ascontiguousarray(pixels if pixels.shape[2] > 1 else pixels[:, :, 0]), conversions[encoding]
        )
    return np.ascontiguousarray(pixels[:, :, 0] if pixels.shape[2] == 1 else pixels)


def is_bag(path: str | Path) -> bool:
    """A ROS 1 bag, a ROS 2 bag folder (metadata.yaml) or a ROS 2 storage file (.mcap, .db3)."""
    path = Path(path)
    return path.suffix.lower() in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").exists())


class BagSource:
    """Frames of a ROS 1 or ROS 2 bag (sqlite3 or MCAP) read with ``rosbags``, without a ROS install.

    Args:
        path: the bag (file or ROS 2 bag folder).
        image_topic: the image topic (needed when the bag has several).

    Attributes:
        camera: the first ``CameraInfo`` of the image's camera on the bag, or None.
        frame_id: the images' ``header.frame_id`` (the camera's optical frame).

    Raises:
        InputError: not a bag rosbags can open, no image topic, several without ``image_topic``.
    """

    kind = "bag"

    def __init__(self, path: str | Path, image_topic: str | None = None) -> None:
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise InputError(self.path, "--input", "does not exist")
        try:
            self._reader = AnyReader([self.path])
            self._reader.open()
        except Exception as error:  # rosbags raises its own types for every kind of damage
            hint = " (a ROS 1 bag cut short needs 'rosbag reindex')" if self.path.suffix == ".bag" else ""
            raise InputError(self.path, "bag", f"cannot be opened ({error}){hint}") from None
        images = [c for c in self._reader.connections if c.msgtype in IMAGE_TYPES]
        topics = sorted({c.topic for c in images})
        if not topics:
            self._reader.close()
            raise InputError(self.path, "--image-topic", "the bag has no sensor_msgs Image or CompressedImage topic")
        if image_topic is None and len(topics) > 1:
            self._reader.close()
            raise InputError(self.path, "--image-topic", f"the bag has several image topics, choose one of {topics}")
        topic = image_topic or topics[0]
        if topic not in topics:
            self._reader.close()
            raise InputError(self.path, "--image-topic", f"{topic!r} is not an image topic of the bag ({topics})")
        self.topic = topic
        self._images = [c for c in images if c.topic == topic]
        self.camera, self.frame_id = self._camera_info()
        self._count = sum(c.msgcount for c in self._images)

    def _camera_info(self) -> tuple[object, str]:
        namespace = self.topic.rsplit("/", 1)[0]
        infos = [c for c in self._reader.connections if c.msgtype == "sensor_msgs/msg/CameraInfo"]
        infos.sort(key=lambda c: (not c.topic.startswith(namespace + "/"), c.topic))
        frame_id = ""
        for connection, _, raw in self._reader.messages(connections=self._images):
            frame_id = self._reader.deserialize(raw, connection.msgtype).header.frame_id
            break
        for connection, _, raw in self._reader.messages(connections=infos[:1]):
            info = self._reader.deserialize(raw, connection.msgtype)
            camera = camera_from_info(info, f"{self.path}:{connection.topic}")
            return camera, frame_id or info.header.frame_id
        return None, frame_id

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[Frame]:
        index = 0
        try:
            for connection, _, raw in self._reader.messages(connections=self._images):
                message = self._reader.deserialize(raw, connection.msgtype)
                ns = stamp_ns(message.header)
                image = decode_image(message, connection.msgtype, f"{self.path}:{self.topic}#{index}")
                yield Frame(ns * 1e-9, image, f"{self.topic}#{index}", ns)
                index += 1
        except InputError:
            raise
        except Exception as error:  # a truncated or corrupt bag: what came before stays processed
            raise InputError(self.path, "bag", f"unreadable after message {index} of {self.topic} ({error})") from None
        finally:
            self._reader.close()
        if index == 0:
            raise InputError(self.path, self.topic, "no image could be read")


class LiveSource:
    """Frames of a live camera (OpenCV device index), timestamped on arrival with a monotonic clock."""

    kind = "live"

    def __init__(self, index: int) -> None:
        self.path = Path(f"camera{index}")
        self.index = index
        with quiet_opencv():  # our one line says it
            self._capture = cv2.VideoCapture(index)
        if not self._capture.isOpened():
            raise InputError(f"camera {index}", "--input", "cannot be opened (no such device, or busy)")

    def __len__(self) -> int:
        return 0  # unknown: runs until interrupted

    def __iter__(self) -> Iterator[Frame]:
        import time

        start = time.monotonic()
        index = 0
        try:
            while True:
                ok, image = self._capture.read()
                if not ok:
                    break
                yield Frame(time.monotonic() - start, image, f"camera{self.index}#{index}")
                index += 1
        finally:
            self._capture.release()


class McapStreamSource:
    """Frames of an MCAP file read record by record (the ``mcap`` library), for a file cut short.

    A truncated MCAP file has lost its summary and end magic, so index-based readers refuse it; read in
    order, every message before the damage is still there. Messages are decoded as ROS 2 CDR.

    Raises:
        InputError: no image topic before the damage, or several without ``image_topic``.
    """

    kind = "bag"

    def __init__(self, path: Path, image_topic: str | None = None) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self.file = path if path.is_file() else sorted(path.glob("*.mcap"))[0]
        self._types = get_typestore(Stores.ROS2_HUMBLE)
        self._image_topic = image_topic
        self.camera = None
        self.frame_id = ""
        self.topic = ""
        for _ in self._frames(probe=True):
            break
        if not self.topic:
            raise InputError(self.path, "--image-topic", "no image message could be read before the damage")

    def __len__(self) -> int:
        return 0

    def _frames(self, probe: bool = False) -> Iterator[Frame]:
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        index = 0
        with self.file.open("rb") as handle:
            try:
                for record in StreamReader(handle, skip_magic=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record.name
                    elif isinstance(record, Channel):
                        channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                    elif isinstance(record, Message) and record.channel_id in channels:
                        topic, msgtype = channels[record.channel_id]
                        if msgtype == "sensor_msgs/msg/CameraInfo" and self.camera is None:
                            info = self._types.deserialize_cdr(record.data, msgtype)
                            self.camera = camera_from_info(info, f"{self.path}:{topic}")
                        if msgtype not in IMAGE_TYPES or (self._image_topic and topic != self._image_topic):
                            continue
                        if self.topic and topic != self.topic:
                            raise InputError(
                                self.path, "--image-topic", f"several image topics, choose one: {self.topic}, {topic}"
                            )
                        self.topic = topic
                        message = self._types.deserialize_cdr(record.data, msgtype)
                        self.frame_id = self.frame_id or message.header.frame_id
                        if probe:
                            return
                        ns = stamp_ns(message.header)
                        image = decode_image(message, msgtype, f"{self.path}:{topic}#{index}")
                        yield Frame(ns * 1e-9, image, f"{topic}#{index}", ns)
                        index += 1
            except InputError:
                raise
            except Exception as error:  # the damage: everything before it has been yielded
                if not probe:
                    raise InputError(
                        self.path, "bag", f"cut short or corrupt after image {index} ({type(error).__name__})"
                    ) from None

    def __iter__(self) -> Iterator[Frame]:
        yield from self._frames()


def open_source(
    spec: str, fps: float = 30.0, image_topic: str | None = None
) -> FrameSource | BagSource | McapStreamSource | LiveSource:
    """The source ``--input`` names: a camera index, a bag, a video, an image folder or an image."""
    if spec.isdigit() and not Path(spec).exists():
        return LiveSource(int(spec))
    if is_bag(spec):
        path = Path(spec)
        mcap = path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap")))
        try:
            return BagSource(spec, image_topic)
        except InputError as error:
            if not (mcap and error.field == "bag"):
                raise
            return McapStreamSource(path, image_topic)  # an MCAP file cut short: read it in order
    return FrameSource(spec, fps)
