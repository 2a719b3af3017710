# /// script
# requires-python = ">=3.10"
# dependencies = ["vvstrack[demo]"]
# ///
"""Track a video of the printer with the Tracker (rings detected, named, estimated) and plot the drawer.

Usage: ``python track_video_plot_drawer.py [VIDEO] [--out drawer.png]``. With no video, 60 frames of the
drawer opening by 10 cm are rendered (exact ring images, blur and noise) and written as an MJPG video.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.sim import model_rings, oblique_view, render_rings  # noqa: E402


def synthetic_video(model: vt.ArticulatedModel, camera: vt.Camera, path: Path, frames: int = 60) -> None:
    """The drawer opening from 0 to 10 cm in front of the camera, at 30 frames/s."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (camera.width, camera.height))
    for k in range(frames):
        q = oblique_view(model)
        q[7] = 0.10 * k / (frames - 1)  # rack [m]
        q[8] = 0.20  # drawer_marker_distance [m]
        writer.write(cv2.cvtColor(render_rings(camera, model_rings(model, q)), cv2.COLOR_GRAY2BGR))
    writer.release()


def main(argv: list[str]) -> int:
    """Run the example on ``argv`` (the script's arguments); returns the exit status."""
    model, camera = load_printer()
    out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else Path("drawer.png")
    videos = [a for i, a in enumerate(argv) if not a.startswith("--") and (i == 0 or argv[i - 1] != "--out")]
    video = Path(videos[0]) if videos else Path(tempfile.mkdtemp()) / "drawer.avi"
    if not videos:
        synthetic_video(model, camera, video)
    tracker = vt.Tracker(model, camera)
    capture = cv2.VideoCapture(str(video))
    times, openings = [], []
    index = 0
    while True:
        ok, image = capture.read()
        if not ok:
            break
        result = tracker.process(image, index / 30.0)  # t [s]
        if result.status == "ok":
            times.append(result.state.t)
            openings.append(result.state.joints["rack"])
        index += 1
    figure, axis = plt.subplots(figsize=(6, 3))
    axis.plot(times, [1e3 * x for x in openings])
    axis.set_xlabel("time [s]")
    axis.set_ylabel("drawer opening [mm]")
    figure.tight_layout()
    figure.savefig(out, dpi=100)
    print(f"frames: {index}, ok: {len(openings)}")
    print(f"drawer from {openings[0]:.3f} m to {openings[-1]:.3f} m; plot in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
