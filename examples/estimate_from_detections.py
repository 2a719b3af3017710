# /// script
# requires-python = ">=3.10"
# dependencies = ["vvstrack"]
# ///
"""Estimate the printer's configuration from detections your own detector named, read from a CSV file.

Usage: ``python estimate_from_detections.py [DETECTIONS.csv]`` (columns ``t,marker,u,v``). With no file,
a 6 s recording of the paper's drawer experiment is simulated (0.5 px noise) and written first.
"""

from __future__ import annotations

import sys
import tempfile
from collections import Counter
from pathlib import Path

import vvstrack as vt
from vvstrack.data import load_printer
from vvstrack.io import DetectionsWriter, read_detections
from vvstrack.sim import simulate


def main(argv: list[str]) -> int:
    """Run the example on ``argv`` (the script's arguments); returns the exit status."""
    model, camera = load_printer()  # your own: vt.ArticulatedModel.from_markers_file("obj.markers.yaml")
    if argv:
        path = Path(argv[0])
    else:
        path = Path(tempfile.mkdtemp()) / "detections.csv"
        with DetectionsWriter(path) as writer:
            for frame in simulate(model, camera, seconds=6.0, noise_px=0.5):
                writer.write(frame.t, [(name, u, v) for name, (u, v) in frame.detections.items()])
    estimator = vt.Estimator(model, camera)  # the pixel noise is measured from the fits
    counts: Counter[str] = Counter()
    for frame in read_detections(path, model.marker_names):
        state = estimator.update(frame.named, frame.t)  # marker name -> (u, v) [px]
        counts[str(state.status)] += 1
    print(f"frames: {sum(counts.values())}, ok: {counts['ok']}")
    rack, sigma = state.joints["rack"], state.standard_deviations["rack"]  # [m]
    print(f"drawer opening at t = {state.t:.2f} s: {rack:.3f} m (+- {sigma:.4f})")
    print(f"measured pixel noise: {estimator.pixel_sigma:.2f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
