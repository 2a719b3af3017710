"""Marker detectors: each returns :class:`Detections` for an image."""

from .rings import Detections, RingDetector, grey_image

__all__ = ["Detections", "RingDetector", "grey_image"]
