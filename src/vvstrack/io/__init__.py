"""Sources and sinks: files in, files out."""

from .csv_files import DetectionFrame, DetectionsWriter, EstimatesWriter, read_detections, read_estimates

__all__ = ["DetectionFrame", "DetectionsWriter", "EstimatesWriter", "read_detections", "read_estimates"]
