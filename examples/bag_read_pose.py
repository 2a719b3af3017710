# /// script
# requires-python = ">=3.10"
# dependencies = ["vvstrack"]
# ///
"""Track a ROS 2 bag of camera images with ``vvstrack track``, then read the pose topic back with rosbags.

Usage: ``python bag_read_pose.py [BAG] [--out results]``. With no bag, a ROS 2 bag (MCAP) of 10 rendered
images and the camera's ``CameraInfo`` is written first; the camera comes from the bag.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from vvstrack.cli import main as vvstrack
from vvstrack.data import load_printer, printer_markers_path
from vvstrack.sim import model_rings, oblique_view, render_rings


def write_bag(path: Path, frames: int = 10) -> None:
    """Images of the printer (its drawer opening 1 cm per frame) and the camera's CameraInfo, at 30 Hz."""
    model, camera = load_printer()
    types = get_typestore(Stores.ROS2_HUMBLE)
    T = types.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        images = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=types)
        infos = writer.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=types)
        for k in range(frames):
            stamp = 1_700_000_000_000_000_000 + k * 33_333_333  # [ns]
            header = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
                frame_id="camera_optical_frame",
            )
            q = oblique_view(model)
            q[7], q[8] = 0.01 * k, 0.20  # rack, drawer_marker_distance [m]
            bgr = cv2.cvtColor(render_rings(camera, model_rings(model, q)), cv2.COLOR_GRAY2BGR)
            image = T["sensor_msgs/msg/Image"](header=header, height=camera.height, width=camera.width,
                                               encoding="bgr8", is_bigendian=0, step=3 * camera.width,
                                               data=bgr.reshape(-1))  # fmt: skip
            K = camera.matrix
            info = T["sensor_msgs/msg/CameraInfo"](
                header=header, height=camera.height, width=camera.width, distortion_model="plumb_bob",
                d=np.zeros(5), k=K.reshape(-1), r=np.eye(3).reshape(-1), p=np.hstack((K, np.zeros((3, 1)))).reshape(-1),
                binning_x=0, binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )  # fmt: skip
            writer.write(infos, stamp, types.serialize_cdr(info, info.__msgtype__))
            writer.write(images, stamp, types.serialize_cdr(image, image.__msgtype__))


def main(argv: list[str]) -> int:
    """Run the example on ``argv`` (the script's arguments); returns the exit status."""
    out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else Path(tempfile.mkdtemp()) / "results"
    bags = [a for i, a in enumerate(argv) if not a.startswith("--") and (i == 0 or argv[i - 1] != "--out")]
    bag = Path(bags[0]) if bags else Path(tempfile.mkdtemp()) / "camera_bag"
    if not bags:
        write_bag(bag)
    code = vvstrack(["track", "--markers", str(printer_markers_path()), "--input", str(bag), "--out", str(out)])
    if code != 0:
        return code
    with AnyReader([out / "rosbag"]) as reader:
        connections = [c for c in reader.connections if c.topic == "/vvstrack/printer/pose"]
        poses = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
    p = poses[-1].pose.position
    print(f"poses on /vvstrack/printer/pose: {len(poses)}, frame {poses[-1].header.frame_id}")
    print(f"last root-link position in the camera frame: ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
