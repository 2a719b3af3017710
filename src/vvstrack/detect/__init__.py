"""Marker detectors: each returns :class:`Detections` for an image."""

from .detections import Detections
from .rings import RingDetector, RingDetectorOptions, grey_image

__all__ = ["Detections", "RingDetector", "RingDetectorOptions", "grey_image"]
