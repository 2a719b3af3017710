"""``vvstrack ros``: the tracker as a live node beside a camera driver.

Images arrive on the transport's threads and wait in a one-image slot; the node's loop takes the
newest, tracks it and publishes its estimate stamped with the image's stamp, in its ``frame_id``. An
image that arrives while another is still waiting replaces it and is counted as dropped: when the
node falls behind it drops frames instead of queueing them, and it says how many. A bad image, a
topic of the wrong type or a camera that changes resolution is one logged line, and the node goes on.
SIGINT and SIGTERM stop it cleanly: the recording (``--record``) is closed complete.
"""

from __future__ import annotations

import signal
import threading
import time
from collections import Counter, deque
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, TextIO

import numpy as np

from .camera import Camera
from .estimate import Estimator
from .exceptions import InputError
from .io.ros_bag import EstimateMessage, estimate_message
from .io.sources import camera_from_info, decode_image, stamp_ns
from .model import ArticulatedModel
from .track import Tracker, TrackResult


class Transport(Protocol):
    """What the node needs of ROS 1 or ROS 2."""

    version: int
    image_topic: str
    info_topic: str | None

    def subscribe(self, on_image: Callable[[str, Any, str], None], on_info: Callable[[Any], None]) -> None:
        """Call ``on_image(msgtype, message, problem)`` per image message, ``on_info(message)`` per CameraInfo."""

    def publish(self, message: EstimateMessage | None, status: dict[str, object], stamp_ns: int, frame_id: str) -> None:
        """Publish one frame's estimate (None: nothing to publish but its status)."""

    def is_shutdown(self) -> bool:
        """The middleware stopped the node."""
        return False

    def close(self) -> None:
        """Leave the graph."""


@dataclass(frozen=True)
class Incoming:
    """An image message as it arrived."""

    msgtype: str
    message: Any
    received: float  # time.monotonic() at arrival [s]


class LatestImage:
    """A one-image slot: a new image replaces the one not yet taken (counted as dropped)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._item: Incoming | None = None
        self.received = 0
        self.dropped = 0

    def put(self, item: Incoming) -> None:
        """Offer an image (the transport's thread)."""
        with self._lock:
            self.received += 1
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self._ready.set()

    def take(self, timeout: float) -> Incoming | None:
        """The newest image, waiting at most ``timeout`` [s] for one (None if none came)."""
        if not self._ready.wait(timeout):
            return None
        with self._lock:
            item, self._item = self._item, None
            self._ready.clear()
        return item


class Recording:
    """What ``vvstrack track`` writes, for the node's frames: estimates and detections CSV, and the bag.

    The bag opens with the first frame, whose ``frame_id`` names the camera frame.
    """

    def __init__(self, folder: Path, model: ArticulatedModel, files: ExitStack) -> None:
        from .io.csv_files import DetectionsWriter, EstimatesWriter

        folder.mkdir(parents=True, exist_ok=True)
        self.folder, self.model, self._files = folder, model, files
        self._estimates = files.enter_context(
            EstimatesWriter(folder / "estimates.csv", model.joint_names, model.mimic_joints)
        )
        self._detections = files.enter_context(
            DetectionsWriter(folder / "detections.csv", TrackResult.DETECTION_COLUMNS)
        )
        self._bag: Any = None

    def write(self, result: TrackResult, frame_id: str, stamp: int) -> None:
        """One frame's estimate, its detections and its bag messages (stamped ``stamp`` [ns])."""
        from .io.ros_bag import PoseBagWriter

        if self._bag is None:
            self._bag = self._files.enter_context(PoseBagWriter(self.folder / "rosbag", self.model, frame_id))
        self._estimates.write(result.state)
        if len(result.detections):
            self._detections.write(result.state.t, *result.detection_rows())
        self._bag.write(result.state, stamp)


class RosNode:
    """The tracker on a live topic.

    Args:
        model: the articulated model.
        transport: ROS 1 or ROS 2 (subscribed by :meth:`run`).
        camera: the camera (None: from the first CameraInfo).
        mode: the estimator's mode: converge, paper or filter (its estimates carry a velocity: the
            ``twist`` topic and ``JointState.velocity`` are published too). Smooth mode is offline only.
        pixel_sigma: the detector's noise if known [px].
        locked_joints: joint name -> value, not estimated (beside the model's own locked joints).
        record: a folder for the estimates, detections and bag ``vvstrack track`` writes, or None.
        log: where the node's lines go.
    """

    def __init__(
        self,
        model: ArticulatedModel,
        transport: Transport,
        camera: Camera | None = None,
        *,
        mode: str = "converge",
        pixel_sigma: float | None = None,
        locked_joints: Mapping[str, float] | None = None,
        record: Path | None = None,
        log: TextIO,
    ) -> None:
        if mode == "smooth":  # the smoother needs the whole recording, and keeps every frame of it
            raise InputError("argument", "mode", "smooth is offline (vvstrack track --mode smooth); live: filter")
        self.model = model
        self.transport = transport
        self.fixed_camera = camera
        self.camera = camera
        self.mode = mode
        self.pixel_sigma = pixel_sigma
        self.locked_joints = dict(locked_joints or {})
        self.record = record
        self.log = log
        self.latest = LatestImage()
        self.stop = threading.Event()
        self.counts: Counter[str] = Counter()
        self.tracker: Tracker | None = None if camera is None else self._tracker(camera)
        self._warned: set[str] = set()
        self._latency: deque[float] = deque(maxlen=10_000)  # arrival to publication of the last frames [s]
        self._done: deque[float] = deque(maxlen=30)  # when the last frames were tracked (the rate)
        self._lock = threading.Lock()

    def _tracker(self, camera: Camera) -> Tracker:
        estimator = Estimator(
            self.model, camera, mode=self.mode, pixel_sigma=self.pixel_sigma, locked_joints=self.locked_joints
        )
        return Tracker(self.model, camera, estimator=estimator)

    def say(self, line: str, key: str | None = None) -> None:
        """One line on the log (once per ``key`` if given: a repeated problem is not repeated)."""
        if key is not None:
            if key in self._warned:
                return
            self._warned.add(key)
        print(f"vvstrack ros: {line}", file=self.log, flush=True)

    # -- transport callbacks (their threads) -----------------------------------------------------------

    def on_image(self, msgtype: str, message: Any, problem: str) -> None:
        """An image message arrived (or a message that is not one: ``problem``)."""
        if problem:
            self.say(f"{self.transport.image_topic} {problem}; ignored", key=problem)
            return
        self.latest.put(Incoming(msgtype, message, time.monotonic()))

    def on_info(self, message: Any) -> None:
        """A CameraInfo arrived: the camera of the tracker, unless ``--camera`` gave one."""
        if self.fixed_camera is not None:
            return
        try:
            camera = camera_from_info(message, self.transport.info_topic or "camera_info")
        except InputError as error:
            self.say(f"{error}; camera info ignored", key=str(error))
            return
        with self._lock:
            if self.camera is not None and (camera.width, camera.height) == (self.camera.width, self.camera.height):
                if np.array_equal(camera.matrix, self.camera.matrix):
                    return
            if self.camera is not None:
                self.say(
                    f"the camera changed from {self.camera.width} x {self.camera.height} to "
                    f"{camera.width} x {camera.height}: tracking starts again with it"
                )
            self.camera = camera
            self.tracker = self._tracker(camera)

    # -- the loop ------------------------------------------------------------------------------------

    def run(self, seconds: float | None = None) -> int:
        """Track until stopped (SIGINT, SIGTERM, the transport's shutdown, or ``seconds``); returns the exit status."""
        previous = {}
        if threading.current_thread() is threading.main_thread():  # signals reach the main thread only
            previous = {sig: signal.signal(sig, lambda *_: self.stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
        deadline = None if seconds is None else time.monotonic() + seconds
        self.transport.subscribe(self.on_image, self.on_info)
        self.say(f"ROS {self.transport.version}: tracking {self.transport.image_topic}")
        started = time.monotonic()
        try:
            with ExitStack() as files:
                recording = None if self.record is None else Recording(self.record, self.model, files)
                while not self.stop.is_set() and not self.transport.is_shutdown():
                    if deadline is not None and time.monotonic() > deadline:
                        break
                    item = self.latest.take(0.1)
                    if item is not None:
                        self._process(item, recording)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.transport.close()
        elapsed = max(time.monotonic() - started, 1e-9)
        frames = sum(self.counts.values())
        latency = f"{1e3 * float(np.median(self._latency)):.1f} ms" if self._latency else "-"
        summary = ", ".join(f"{count} {status}" for status, count in sorted(self.counts.items())) or "no frame"
        self.say(
            f"stopped: {frames} frames ({summary}), {self.latest.dropped} of {self.latest.received} images dropped, "
            f"{frames / elapsed:.1f} frames/s, median latency {latency}"
        )
        return 0

    def _process(self, item: Incoming, recording: Recording | None) -> None:
        message = item.message
        topic = self.transport.image_topic
        with self._lock:
            tracker, camera = self.tracker, self.camera
        if tracker is None or camera is None:
            self.say(f"waiting for a CameraInfo on {self.transport.info_topic}", key="no camera")
            return
        stamp = stamp_ns(message.header)
        frame_id = message.header.frame_id or "camera_optical_frame"
        try:
            image = decode_image(message, item.msgtype, f"{topic}@{stamp}")
        except InputError as error:
            self.say(f"{error}; image skipped", key=f"decode {error.problem}")
            return
        if image.shape[:2] != (camera.height, camera.width):
            self.say(
                f"{topic}: images are {image.shape[1]} x {image.shape[0]}, the camera {camera.width} x "
                f"{camera.height}; skipped until they agree",
                key=f"size {image.shape[:2]}",
            )
            return
        t = stamp * 1e-9
        if tracker.estimator.state is not None and t <= tracker.estimator.state.t:
            self.say(f"{topic}: a stamp went back in time ({t:.9f} s); tracking starts again")
            with self._lock:
                tracker = self.tracker = self._tracker(camera)
        start = time.perf_counter()
        before = dict(tracker.timing)
        result = tracker.process(image, t)
        state = result.state
        self._done.append(time.monotonic())
        rate = (len(self._done) - 1) / (self._done[-1] - self._done[0]) if len(self._done) > 1 else 0.0
        self.counts[str(state.status)] += 1
        estimate = estimate_message(self.model, state, frame_id, self.model.robot_name, stamp)
        status = {
            "name": f"vvstrack/{self.model.robot_name}",
            "status": str(state.status),
            "error_px": f"{state.error_px:.4f}",
            "n_markers": state.n_markers if state.status.has_estimate else 0,
            **{f"{stage}_ms": f"{1e3 * (tracker.timing[stage] - before[stage]):.3f}" for stage in before},
            "process_ms": f"{1e3 * (time.perf_counter() - start):.3f}",
            "latency_ms": f"{1e3 * (time.monotonic() - item.received):.3f}",
            "age_ms": f"{1e-6 * (time.time_ns() - stamp):.3f}",
            "rate_hz": f"{rate:.2f}",
            "dropped": self.latest.dropped,
            "reasons": "; ".join(state.reasons),
        }
        self.transport.publish(estimate, status, stamp, frame_id)
        self._latency.append(time.monotonic() - item.received)
        if recording is not None:
            recording.write(result, frame_id, stamp)
