"""The live node at camera rate: ``vvstrack ros --ros 2`` fed 640 x 480 images at 30 Hz over DDS.

The demo's 300 MuJoCo frames (or exact ring renders without OpenGL, see ``bench/tracker.py``) are
published as ``sensor_msgs/Image`` (bgr8) on the loopback interface at 30 frames/s, as a camera driver
would; the node runs in its own process (one Python thread tracking) and this script reads its
``status`` topic. Prints how many images the node dropped, its median and 95th-percentile latency
(image arrival to publication, as the node measures it), its per-frame processing time, and, as the
peer measured in the same run, ``cv2.aruco`` detection on the same frames (single thread). Run:
``make bench`` (skipped, saying so, without the ``ros`` extra).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from tracker import demo_frames  # bench/ is the script's folder on sys.path
from vvstrack.data import load_printer, printer_markers_path

RATE_HZ = 30.0
LOOPBACK = (
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<Peers><Peer address='127.0.0.1'/></Peers></Discovery></Domain></CycloneDDS>"
)


def aruco_ms(frames: list[np.ndarray]) -> float:
    """Median thread CPU time of ArUco detection on the frames [ms]."""
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    times = []
    for image in frames:
        start = time.thread_time()
        detector.detectMarkers(image)
        times.append(time.thread_time() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    try:
        from cyclonedds._clayer import ddspy_write
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration
        from rosbags.typesys import Stores, get_typestore

        from vvstrack.io.ros2_dds import DiagnosticArray, Image
    except ImportError as error:
        print(f"bench/ros_node.py: skipped, the ros extra is not installed ({error})")
        return
    os.environ.update(CYCLONEDDS_URI=LOOPBACK, ROS_DOMAIN_ID="23", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    model, camera = load_printer()
    frames, kind = demo_frames(model, camera)
    frames = [image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) for image in frames]
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    folder = Path("/tmp") / f"vvstrack-bench-ros-{os.getpid()}"
    folder.mkdir(exist_ok=True)
    camera_path = folder / "camera.yaml"
    camera_path.write_text(camera.to_ros_yaml())

    participant = DomainParticipant(23)
    reliable = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
                   Policy.History.KeepLast(1000))  # fmt: skip
    images = DataWriter(participant, Topic(participant, "rt/camera/image_raw", Image), qos=reliable)
    status = DataReader(participant, Topic(participant, "rt/vvstrack/printer/status", DiagnosticArray), qos=reliable)
    node = subprocess.Popen(
        [str(Path(sys.executable).with_name("vvstrack")), "ros", "--markers", str(printer_markers_path()),
         "--camera", str(camera_path), "--image-topic", "/camera/image_raw", "--ros", "2"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    reports = []
    try:
        deadline = time.monotonic() + 60.0
        while not (images.get_matched_subscriptions() and status.get_matched_publications()):
            if time.monotonic() > deadline:
                raise SystemExit("bench/ros_node.py: the node never matched")
            time.sleep(0.1)
        time.sleep(0.5)
        start = time.monotonic()
        for k, image in enumerate(frames):
            stamp = 1_700_000_000_000_000_000 + int(k * 1e9 / RATE_HZ)
            header = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="camera"
            )
            message = T["sensor_msgs/msg/Image"](header=header, height=image.shape[0], width=image.shape[1],
                                                 encoding="bgr8", is_bigendian=0, step=image.shape[1] * 3,
                                                 data=image.reshape(-1))  # fmt: skip
            ddspy_write(images._ref, bytes(store.serialize_cdr(message, "sensor_msgs/msg/Image")))
            reports += status.take(100)
            time.sleep(max(0.0, start + (k + 1) / RATE_HZ - time.monotonic()))
        time.sleep(1.0)
        reports += status.take(1000)
    finally:
        node.send_signal(signal.SIGINT)
        _, log = node.communicate(timeout=30)
    values = [{v.key: v.value for v in report.status[0].values} for report in reports]
    latency = np.array([float(v["latency_ms"]) for v in values])
    process = np.array([float(v["process_ms"]) for v in values])
    dropped = int(values[-1]["dropped"]) if values else len(frames)
    peer = aruco_ms(frames)
    print(f"vvstrack ros --ros 2, {len(frames)} frames 640 x 480 bgr8 at {RATE_HZ:g} Hz over DDS ({kind})")
    print(f"  tracked {len(values)}, dropped {dropped} ({100.0 * dropped / len(frames):.1f} %)")
    p95 = np.percentile(latency, 95)
    print(f"  latency (arrival to publication): median {np.median(latency):.2f} ms, 95 % {p95:.2f} ms")
    print(f"  processing per frame: median {np.median(process):.2f} ms = {np.median(process) / peer:.2f} x "
          f"cv2.aruco detection on the same frames ({peer:.2f} ms), {100 * np.median(process) * RATE_HZ / 1e3:.0f} % "
          "of one core at 30 Hz")  # fmt: skip
    print("  " + log.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
