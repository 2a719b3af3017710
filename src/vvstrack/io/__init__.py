"""Sources and sinks: files, recordings and cameras in; CSV, ROS 2 bags and overlay videos out."""

from .csv_files import (
    DetectionFrame,
    DetectionsWriter,
    EstimatesTable,
    EstimatesWriter,
    read_detections,
    read_estimates,
    read_table,
)
from .overlay import Overlay, OverlayVideo
from .ros_bag import PoseBagWriter, root_pose_in_camera
from .sources import BagSource, Frame, FrameSource, LiveSource, McapStreamSource, open_source

__all__ = [
    "BagSource",
    "DetectionFrame",
    "DetectionsWriter",
    "EstimatesTable",
    "EstimatesWriter",
    "Frame",
    "FrameSource",
    "LiveSource",
    "McapStreamSource",
    "Overlay",
    "OverlayVideo",
    "PoseBagWriter",
    "open_source",
    "read_detections",
    "read_estimates",
    "read_table",
    "root_pose_in_camera",
]
